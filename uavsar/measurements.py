"""Messages between the radar estimators and an autopilot backend (PX4 or embedded).

These are the contract of the 10 Hz radar-aiding path: the estimators produce them, the PX4
bridge turns them into HIL_OPTICAL_FLOW / DISTANCE_SENSOR, the embedded EKF fuses them.
A measurement with ``valid=False`` must never reach an autopilot as a number: the bridge sends
nothing (or quality 0) for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class RadarAiding(str, Enum):
    """How the front radar's ego-velocity reaches an EKF.

    ``FLOW``: as optical flow with the down radar's range (the paper's form, what PX4 flights
    send); ``VELOCITY``: as what it is, the 3-D velocity of the radar's mount in the radar frame
    (:class:`RadarVelocityMeasurement`) with the solver's covariance (no down range, no level
    platform needed; a down range is still fused for height where there is one).
    """

    FLOW = "flow"
    VELOCITY = "velocity"


@dataclass(frozen=True)
class FlowMeasurement:
    """Optical-flow-sensor semantics (PX4 OPTICAL_FLOW_RAD / HIL_OPTICAL_FLOW), body FRD axes.

    ``integrated_x_rad`` / ``integrated_y_rad``: flow angles accumulated over
    ``integration_time_s`` about body x / y (PX4 v1.15 sign convention, see ``uavsar.flow``);
    ``integrated_*gyro_rad``: the gyro integrals over the same interval; ``quality`` 0 (bad) .. 255;
    ``distance_m``: distance to the surface along the sensor axis, or NaN when unknown.
    """

    t_s: float
    integration_time_s: float
    integrated_x_rad: float
    integrated_y_rad: float
    integrated_xgyro_rad: float
    integrated_ygyro_rad: float
    integrated_zgyro_rad: float
    quality: int
    distance_m: float
    valid: bool
    reason: str = ""
    v_B_m_s: tuple[float, float, float] = (float("nan"), float("nan"), float("nan"))
    """The radar velocity estimate the flow was made from (body FRD) [m/s], for logs."""


@dataclass(frozen=True)
class RangeMeasurement:
    """Downward range finder (DISTANCE_SENSOR, orientation 25 = MAV_SENSOR_ROTATION_PITCH_270)."""

    t_s: float
    distance_m: float
    min_distance_m: float
    max_distance_m: float
    quality: int
    """0..100 (MAVLink DISTANCE_SENSOR signal_quality; 0 = invalid)."""
    valid: bool
    reason: str = ""
    covariance_m2: float = float("nan")


@dataclass(frozen=True)
class RadarVelocityMeasurement:
    """The front radar's ego-velocity as what it is: the velocity of its mount in the radar frame.

    ``v_R_m_s`` (3,) [m/s], radar axes (x boresight, y left, z up); ``covariance_m2_s2`` (3, 3)
    [m^2/s^2] from the ego-velocity solver's fit (:class:`uavsar.ego_velocity.VelocityEstimate`);
    ``t_s`` the time the velocity is valid at (mid-scan). ``valid=False``: NaN, never fused.
    """

    t_s: float
    v_R_m_s: np.ndarray
    covariance_m2_s2: np.ndarray
    valid: bool
    reason: str = ""
    quality: float = float("nan")


@dataclass(frozen=True)
class Estimate:
    """A generic estimator output: value, covariance, quality, validity and the reason when invalid."""

    value: np.ndarray
    covariance: np.ndarray
    quality: float
    valid: bool
    reason: str = ""
    extra: dict = field(default_factory=dict)
