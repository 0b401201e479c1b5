"""Embedded autopilot: the default backend without PX4 (EKF, control cascade, commander, MAVLink face).

See ``docs/embedded.md``. The simulation loop drives :class:`EmbeddedAutopilot`; MAVSDK scripts
drive it through :class:`MavlinkFace` exactly as they drive PX4.
"""

from harness.autopilots.embedded.autopilot import AutopilotParams, EmbeddedAutopilot, Odometry
from harness.autopilots.embedded.commander import (CommanderParams, CommandResult, FailsafeAction, FlightMode,
                                        LandedState, MissionCommand, MissionItem)
from harness.autopilots.embedded.control import ControlParams, Controller, Setpoint, TrajectorySmoother
from harness.autopilots.embedded.ekf import Ekf, EkfParams, EkfState, FusionResult, FusionStatus

__all__ = [
    "AutopilotParams", "EmbeddedAutopilot", "Odometry",
    "CommanderParams", "CommandResult", "FailsafeAction", "FlightMode", "LandedState", "MissionCommand", "MissionItem",
    "ControlParams", "Controller", "Setpoint", "TrajectorySmoother",
    "Ekf", "EkfParams", "EkfState", "FusionResult", "FusionStatus",
]
