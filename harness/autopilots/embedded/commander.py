"""Commander of the embedded autopilot: arming, flight modes, take-off, hold, land, offboard,
mission, return, failsafes; it turns the mode into setpoints for :class:`Controller`.

Flight modes carry PX4's custom main/sub mode numbers (``px4_custom_mode.h``: MANUAL 1,
ALTCTL 2, POSCTL 3, AUTO 4 with sub-modes TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6,
ACRO 5, OFFBOARD 6, STABILIZED 7), so the heartbeat's ``custom_mode``
``= main << 16 | sub << 24`` reads as the same flight mode in MAVSDK as on PX4.

Behaviour follows PX4 (v1.15) where a mission script can see it:

* arming needs a healthy estimator and the vehicle on the ground (``COM_ARM_*``); without a
  take-off within ``disarm_preflight_s`` it disarms (COM_DISARM_PRFLT).
* take-off climbs to ``takeoff_alt_m`` (MIS_TAKEOFF_ALT) above home and switches to HOLD
  (AUTO.LOITER); HOLD stops at the braking point and holds position.
* LAND descends at ``land_speed_m_s`` (MPC_LAND_SPEED), detects touch-down (low thrust and no
  vertical motion for ``land_detect_s``) and disarms.
* OFFBOARD needs a setpoint younger than ``offboard_timeout_s`` to start; losing the stream for
  that long switches to HOLD (COM_OF_LOSS_T, COM_OBL_RC_ACT = hold). The timeout is measured in
  simulation time *and* in wall-clock time (both must exceed it), so a simulation faster or
  slower than real time never fails a script that streams at a steady wall-clock rate.
* MISSION flies the uploaded items (take-off, waypoints with acceptance radius and hold time,
  loiter-time, land, return, change speed) and holds after the last one.
* RTL returns to home at ``max(current height, rtl_min_alt_m)`` and lands.
* estimator failsafe: unhealthy in the air for ``failsafe_delay_s`` triggers HOLD or LAND
  (``failsafe_action``; a vehicle already landing keeps landing); events are kept in
  :attr:`Commander.events`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from enum import Enum, IntEnum
from typing import Callable

import numpy as np

from harness.autopilots.embedded.control import Setpoint, TrajectorySmoother
from harness.autopilots.embedded.ekf import EkfState

__all__ = [
    "CommanderError",
    "FlightMode",
    "LandedState",
    "CommandResult",
    "FailsafeAction",
    "MissionCommand",
    "MissionItem",
    "CommanderParams",
    "Commander",
]


class CommanderError(ValueError):
    """Bad commander parameters or mission items."""


class FlightMode(Enum):
    """Flight modes as PX4 custom (main, sub) modes."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    MISSION = (4, 4)
    RTL = (4, 5)
    LAND = (4, 6)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def main_mode(self) -> int:
        return self.value[0]

    @property
    def sub_mode(self) -> int:
        return self.value[1]

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode as PX4 packs it: ``main << 16 | sub << 24``."""
        return (self.value[0] << 16) | (self.value[1] << 24)

    @classmethod
    def from_px4(cls, main_mode: int, sub_mode: int = 0) -> "FlightMode":
        """The mode for PX4's (main, sub); AUTO without a sub-mode is HOLD (loiter)."""
        main_mode, sub_mode = int(main_mode), int(sub_mode)
        if main_mode == 4 and sub_mode == 0:
            return cls.HOLD
        for m in cls:
            if m.value == (main_mode, sub_mode if main_mode == 4 else 0):
                return m
        raise CommanderError(f"no PX4 flight mode with main {main_mode}, sub {sub_mode}")


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class CommandResult(IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class FailsafeAction(str, Enum):
    """What an unhealthy estimator in the air triggers."""

    HOLD = "hold"
    LAND = "land"


class MissionCommand(IntEnum):
    """MAV_CMD values the mission executor understands."""

    NAV_WAYPOINT = 16
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_CHANGE_SPEED = 178


@dataclass(frozen=True)
class MissionItem:
    """One mission item in the local frame (the MAVLink face converts lat/lon with the EKF origin).

    ``p_N`` is the target position NED [m] (NaN components keep the current value);
    ``hold_s`` the hold time at a waypoint or the loiter time; ``acceptance_radius_m`` (NaN:
    the default); ``speed_m_s`` for DO_CHANGE_SPEED.
    """

    command: MissionCommand
    p_N: tuple[float, float, float] = (float("nan"),) * 3
    hold_s: float = 0.0
    acceptance_radius_m: float = float("nan")
    speed_m_s: float = float("nan")
    yaw_rad: float = float("nan")

    def __post_init__(self) -> None:
        object.__setattr__(self, "command", MissionCommand(self.command))
        p = tuple(float(v) for v in self.p_N)
        if len(p) != 3:
            raise CommanderError(f"MissionItem.p_N must have 3 values, got {self.p_N!r}")
        object.__setattr__(self, "p_N", p)
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0):
            raise CommanderError(f"MissionItem.hold_s must be >= 0, got {self.hold_s}")


@dataclass(frozen=True)
class CommanderParams:
    """Commander settings (PX4 parameter names in brackets).

    Attributes
    ----------
    takeoff_alt_m : float
        Take-off height above home (MIS_TAKEOFF_ALT).
    takeoff_speed_m_s, land_speed_m_s : float
        (MPC_TKO_SPEED, MPC_LAND_SPEED).
    cruise_speed_m_s : float
        Horizontal speed of hold/mission/return moves (MPC_XY_CRUISE).
    accel_m_s2, jerk_m_s3 : float
        Limits of the smoothed references (MPC_ACC_HOR, MPC_JERK_AUTO).
    acceptance_radius_m : float
        Waypoint acceptance radius (NAV_ACC_RAD).
    offboard_timeout_s : float
        (COM_OF_LOSS_T).
    disarm_preflight_s, disarm_land_s : float
        Auto-disarm without take-off / after touch-down (COM_DISARM_PRFLT, COM_DISARM_LAND).
    land_detect_s : float
        Touch-down must hold this long (low thrust, no vertical speed).
    rtl_min_alt_m : float
        Lowest return height above home (RTL_RETURN_ALT).
    failsafe_action : FailsafeAction
        On an unhealthy estimator in the air (COM_POS_FS_* like).
    failsafe_delay_s : float
        How long the estimator must stay unhealthy.
    max_offboard_speed_m_s : float
        Speed limit of offboard references (MPC_XY_VEL_MAX).
    """

    takeoff_alt_m: float = 2.5
    takeoff_speed_m_s: float = 0.7
    land_speed_m_s: float = 0.5
    cruise_speed_m_s: float = 1.0
    accel_m_s2: float = 1.0
    jerk_m_s3: float = 3.0
    acceptance_radius_m: float = 0.15
    offboard_timeout_s: float = 1.0
    disarm_preflight_s: float = 10.0
    disarm_land_s: float = 0.5
    land_detect_s: float = 0.7
    rtl_min_alt_m: float = 1.0
    failsafe_action: FailsafeAction = FailsafeAction.HOLD
    failsafe_delay_s: float = 0.5
    max_offboard_speed_m_s: float = 2.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "failsafe_action", FailsafeAction(self.failsafe_action))
        for f in fields(self):
            if f.name == "failsafe_action":
                continue
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise CommanderError(f"CommanderParams.{f.name} must be a finite number > 0, got {v!r}")


class _Dual:
    """A deadline in simulation and wall-clock time: expired when both have passed."""

    def __init__(self) -> None:
        self.t_sim = -math.inf
        self.t_wall = -math.inf

    def mark(self, t_sim: float, t_wall: float) -> None:
        self.t_sim, self.t_wall = t_sim, t_wall

    def older_than(self, dt: float, t_sim: float, t_wall: float) -> bool:
        return (t_sim - self.t_sim > dt) and (t_wall - self.t_wall > dt)


class Commander:
    """Flight modes and their setpoints. Thread-safety is the caller's (the autopilot's lock).

    Parameters
    ----------
    params : CommanderParams
    hover_thrust_N : float
        Weight of the vehicle (``m g``), for the land detector.
    wall_clock : callable
        Wall-clock seconds (``time.monotonic``); used only together with simulation time.
    """

    def __init__(self, params: CommanderParams, hover_thrust_N: float,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self.params = params
        self.hover_thrust_N = float(hover_thrust_N)
        self._wall = wall_clock
        self.smoother = TrajectorySmoother(params.accel_m_s2, params.jerk_m_s3, params.cruise_speed_m_s)
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed_state = LandedState.ON_GROUND
        self.home_N: np.ndarray | None = None
        self.t_s = 0.0
        self.events: list[tuple[float, str]] = []
        self.mission: list[MissionItem] = []
        self.mission_current = 0
        self.mission_reached: list[int] = []
        self.mission_finished = False
        self._est: EkfState | None = None
        self._offboard_sp: Setpoint | None = None
        self._offboard_latched: Setpoint | None = None
        self._offboard_seen = _Dual()
        self._armed_at = _Dual()
        self._target: np.ndarray | None = None
        self._yaw_target = float("nan")
        self._phase = ""
        self._t_phase = 0.0
        self._land_timer = 0.0
        self._unhealthy_timer = 0.0
        self._failsafe = False
        self._speed = params.cruise_speed_m_s
        self.last_thrust_N = 0.0
        self.takeoff_alt_m = params.takeoff_alt_m

    # ------------------------------------------------------------------ helpers
    def _log(self, text: str) -> None:
        self.events.append((self.t_s, text))

    @property
    def in_air(self) -> bool:
        return self.landed_state in (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING)

    def _p(self) -> np.ndarray:
        return self._est.p_N.copy() if self._est is not None else np.zeros(3)

    def _yaw(self) -> float:
        if self._est is None:
            return 0.0
        R = self._est.R_NB
        return math.atan2(R[1, 0], R[0, 0])

    def _enter(self, mode: FlightMode, phase: str = "") -> None:
        if mode is not self.mode:
            self._log(f"mode {self.mode.name} -> {mode.name}")
        self.mode = mode
        self._phase = phase
        self._t_phase = self.t_s
        if self._est is not None:
            self.smoother.reset(self._est.p_N, self._est.v_N if self.in_air else None)

    def _start_hold(self) -> None:
        self._enter(FlightMode.HOLD)
        p = self._p()
        v = self._est.v_N if self._est is not None else np.zeros(3)
        speed = float(np.linalg.norm(v))
        stop = p + v * speed / (2.0 * self.params.accel_m_s2) if self.in_air else p
        self._target = stop
        self._yaw_target = self._yaw()

    # ------------------------------------------------------------------ commands
    def arm(self, force: bool = False) -> CommandResult:
        """Arm (pre-arm checks unless ``force``)."""
        if self.armed:
            return CommandResult.ACCEPTED
        est = self._est
        if not force:
            if est is None or not est.healthy:
                self._log(f"arming denied: estimator not healthy ({est.reason if est else 'no estimate'})")
                return CommandResult.DENIED
            if self.landed_state is not LandedState.ON_GROUND:
                return CommandResult.DENIED
        self.armed = True
        self.home_N = self._p()
        self._armed_at.mark(self.t_s, self._wall())
        self._log("armed")
        if self.mode not in (FlightMode.HOLD, FlightMode.OFFBOARD, FlightMode.MISSION):
            self._enter(FlightMode.HOLD)
        self._target = self._p()
        return CommandResult.ACCEPTED

    def disarm(self, force: bool = False) -> CommandResult:
        """Disarm; refused in the air unless ``force`` (PX4 needs force, 21196, in the air)."""
        if not self.armed:
            return CommandResult.ACCEPTED
        if self.in_air and not force:
            return CommandResult.DENIED
        self.armed = False
        self.landed_state = LandedState.ON_GROUND
        self._log("disarmed")
        self._enter(FlightMode.HOLD)
        return CommandResult.ACCEPTED

    def takeoff(self, alt_m: float | None = None) -> CommandResult:
        """Take off to ``alt_m`` (default MIS_TAKEOFF_ALT) above home; needs armed, on ground."""
        if not self.armed:
            return CommandResult.DENIED
        if alt_m is not None and math.isfinite(alt_m) and alt_m > 0:
            self.takeoff_alt_m = float(alt_m)
        if self.in_air and self.landed_state is not LandedState.TAKEOFF:
            return CommandResult.DENIED
        self._begin_takeoff(self.takeoff_alt_m)
        self._enter(FlightMode.TAKEOFF)
        return CommandResult.ACCEPTED

    def _begin_takeoff(self, alt_m: float) -> None:
        home = self.home_N if self.home_N is not None else self._p()
        p = self._p()
        self._target = np.array([p[0], p[1], home[2] - alt_m])
        self._yaw_target = self._yaw()
        if self.landed_state is LandedState.ON_GROUND:
            self.landed_state = LandedState.TAKEOFF

    def land(self) -> CommandResult:
        if not self.armed:
            return CommandResult.DENIED
        if self.mode is FlightMode.LAND:  # a repeat (MAVSDK resends a command whose ack is late)
            return CommandResult.ACCEPTED
        self._enter(FlightMode.LAND)
        self._target = self._p()
        self._yaw_target = self._yaw()
        self._land_timer = 0.0
        return CommandResult.ACCEPTED

    def hold(self) -> CommandResult:
        self._start_hold()
        return CommandResult.ACCEPTED

    def rtl(self) -> CommandResult:
        if not self.armed or self.home_N is None:
            return CommandResult.DENIED
        if not self.in_air:
            return CommandResult.DENIED
        self._enter(FlightMode.RTL, "climb")
        home = self.home_N
        z = min(self._p()[2], home[2] - self.params.rtl_min_alt_m)
        self._target = np.array([self._p()[0], self._p()[1], z])
        self._yaw_target = self._yaw()
        return CommandResult.ACCEPTED

    def start_mission(self) -> CommandResult:
        if not self.mission:
            return CommandResult.DENIED
        if self.mission_finished or self.mission_current >= len(self.mission):
            self.mission_current = 0
        self.mission_finished = False
        self._enter(FlightMode.MISSION)
        self._start_item()
        return CommandResult.ACCEPTED

    def set_mode(self, mode: FlightMode) -> CommandResult:
        """DO_SET_MODE: HOLD, OFFBOARD, MISSION, TAKEOFF, LAND, RTL (others are unsupported).

        The mode the vehicle is already in is accepted and changes nothing (as PX4 does): MAVSDK
        resends a command whose acknowledgement comes late, and re-entering OFFBOARD or HOLD
        would restart the setpoint smoother from the estimate at a moment set by the link."""
        if mode is self.mode and mode in (FlightMode.HOLD, FlightMode.OFFBOARD, FlightMode.LAND,
                                          FlightMode.RTL, FlightMode.MISSION):
            return CommandResult.ACCEPTED
        if mode is FlightMode.HOLD:
            return self.hold()
        if mode is FlightMode.OFFBOARD:
            if self._offboard_sp is None or self._offboard_seen.older_than(self.params.offboard_timeout_s, self.t_s, self._wall()):
                return CommandResult.DENIED
            self._enter(FlightMode.OFFBOARD)
            return CommandResult.ACCEPTED
        if mode is FlightMode.MISSION:
            return self.start_mission()
        if mode is FlightMode.TAKEOFF:
            return self.takeoff()
        if mode is FlightMode.LAND:
            return self.land()
        if mode is FlightMode.RTL:
            return self.rtl()
        if mode is FlightMode.POSCTL:
            return self.hold()
        return CommandResult.UNSUPPORTED

    @property
    def offboard_setpoint(self) -> Setpoint | None:
        """The last offboard setpoint received."""
        return self._offboard_sp

    def latch_offboard_setpoint(self, sp: Setpoint | None) -> None:
        """Lockstep: fly ``sp`` whatever arrives until the next latch (None: the last received).

        MAVSDK's offboard plugin repeats the last setpoint from its own thread; a repeat of the
        previous value can leave after a newer one and overwrite it for a moment, at a time that
        depends on the machine's load. Arrivals still feed the offboard timeout."""
        self._offboard_latched = sp

    def set_offboard_setpoint(self, sp: Setpoint) -> None:
        """A setpoint from SET_POSITION_TARGET_LOCAL_NED (stamped now, sim and wall time)."""
        self._offboard_sp = sp
        self._offboard_seen.mark(self.t_s, self._wall())

    def upload_mission(self, items: list[MissionItem]) -> None:
        if self.mode is FlightMode.MISSION:
            self._start_hold()
        self.mission = list(items)
        self.mission_current = 0
        self.mission_reached = []
        self.mission_finished = False

    def set_mission_current(self, seq: int) -> CommandResult:
        if not 0 <= seq < max(len(self.mission), 1):
            return CommandResult.DENIED
        self.mission_current = int(seq)
        self.mission_finished = False
        if self.mode is FlightMode.MISSION:
            self._start_item()
        return CommandResult.ACCEPTED

    # ------------------------------------------------------------------ mission
    def _start_item(self) -> None:
        if self.mission_current >= len(self.mission):
            self.mission_finished = True
            self._log("mission finished")
            self._start_hold()
            return
        it = self.mission[self.mission_current]
        self._phase = "go"
        self._t_phase = self.t_s
        p = self._p()
        tgt = np.where(np.isfinite(it.p_N), it.p_N, p)
        if it.command is MissionCommand.NAV_TAKEOFF:
            if not self.in_air:
                alt = (self.home_N[2] - tgt[2]) if (self.home_N is not None and math.isfinite(it.p_N[2])) else self.takeoff_alt_m
                self._begin_takeoff(alt)
                self.smoother.reset(p)
            else:
                self._target = np.array([p[0], p[1], tgt[2]])
        elif it.command is MissionCommand.NAV_LAND:
            self._target = np.array([tgt[0], tgt[1], p[2]])
        elif it.command is MissionCommand.NAV_RETURN_TO_LAUNCH:
            self.rtl()
            return
        elif it.command is MissionCommand.DO_CHANGE_SPEED:
            if math.isfinite(it.speed_m_s) and it.speed_m_s > 0:
                self._speed = it.speed_m_s
            self._advance_item()
            return
        else:
            self._target = tgt
        if math.isfinite(it.yaw_rad):
            self._yaw_target = it.yaw_rad

    def _advance_item(self) -> None:
        self.mission_reached.append(self.mission_current)
        self.mission_current += 1
        self._start_item()

    def _mission_step(self, dt: float) -> Setpoint | None:
        it = self.mission[self.mission_current] if self.mission_current < len(self.mission) else None
        if it is None:
            return None
        p = self._p()
        rad = it.acceptance_radius_m if math.isfinite(it.acceptance_radius_m) and it.acceptance_radius_m > 0 else self.params.acceptance_radius_m
        reached = np.linalg.norm(self._target - p) < rad and np.linalg.norm(self.smoother.p - self._target) < 0.02
        if it.command is MissionCommand.NAV_LAND and self._phase == "go" and reached:
            self._phase = "land"
            self._land_timer = 0.0
        if it.command is MissionCommand.NAV_LAND and self._phase == "land":
            return self._land_setpoint(dt)
        if self._phase == "go" and reached:
            self._phase = "hold"
            self._t_phase = self.t_s
            if self.landed_state is LandedState.TAKEOFF:
                self.landed_state = LandedState.IN_AIR
        hold = it.hold_s if it.command in (MissionCommand.NAV_WAYPOINT, MissionCommand.NAV_LOITER_TIME) else 0.0
        if self._phase == "hold" and self.t_s - self._t_phase >= hold:
            self._advance_item()
            if self.mode is not FlightMode.MISSION:
                return None
        return self._goto_setpoint(dt)

    # ------------------------------------------------------------------ setpoints
    def _goto_setpoint(self, dt: float, v_max: float | None = None) -> Setpoint:
        p, v, a = self.smoother.step(dt, p_target=self._target, v_max_m_s=v_max or self._speed)
        return Setpoint.make(p_N=p, v_N=v, a_N=a, yaw_rad=self._yaw_target)

    def _land_setpoint(self, dt: float) -> Setpoint:
        c = self.params
        if self.landed_state is not LandedState.ON_GROUND:
            self.landed_state = LandedState.LANDING
        p_ref, v_ref, a_ref = self.smoother.step(dt, v_target=np.array([0.0, 0.0, c.land_speed_m_s]))
        sp = Setpoint.make(p_N=[self._target[0], self._target[1], np.nan], v_N=[0.0, 0.0, v_ref[2]],
                           a_N=[0.0, 0.0, a_ref[2]], yaw_rad=self._yaw_target)
        est = self._est
        if est is not None and self._phase != "landed":
            still = abs(est.v_N[2]) < 0.15 and float(np.hypot(est.v_N[0], est.v_N[1])) < 0.3
            low = self.last_thrust_N < 0.75 * self.hover_thrust_N
            self._land_timer = self._land_timer + dt if (still and low) else 0.0
            if self._land_timer >= c.land_detect_s:
                self.landed_state = LandedState.ON_GROUND
                self._log("touch-down")
                self._phase = "landed"
                self._t_phase = self.t_s
        return sp

    def step(self, t_s: float, dt_s: float, est: EkfState) -> tuple[Setpoint | None, bool]:
        """Advance the mode logic to ``t_s``.

        Returns
        -------
        (setpoint, integrate)
            ``setpoint`` None means motors off (disarmed) or idle (armed on the ground): see
            :attr:`armed`. ``integrate`` is False while the vehicle is on the ground.
        """
        c = self.params
        self.t_s = float(t_s)
        self._est = est
        wall = self._wall()
        if not self.armed:
            self.landed_state = LandedState.ON_GROUND
            return None, False
        # estimator failsafe
        # (not during the take-off climb: flow and range start only above the radar's minimum range)
        if self.landed_state in (LandedState.IN_AIR, LandedState.LANDING) and not est.healthy:
            self._unhealthy_timer += dt_s
            if self._unhealthy_timer >= c.failsafe_delay_s and not self._failsafe:
                self._failsafe = True
                # a vehicle already coming down keeps landing (flow and range end below the radars'
                # minimum range, before the land detector has seen the touch-down): holding there
                # would dead-reckon it across the floor
                action = FailsafeAction.LAND if self.landed_state is LandedState.LANDING else c.failsafe_action
                self._log(f"failsafe: estimator unhealthy ({est.reason}) -> {action.value}")
                self.land() if action is FailsafeAction.LAND else self._start_hold()
        else:
            self._unhealthy_timer = 0.0
            if est.healthy and self._failsafe:
                self._failsafe = False
                self._log("estimator healthy again")
        # offboard loss. A latched setpoint (lockstep: the harness holds the mission's last one until
        # the mission moves the clock again) is a live stream by definition: only the mission can
        # stop it, never the pace of MAVSDK's own 20 Hz repeats against the vehicle clock
        if self._offboard_latched is not None:
            self._offboard_seen.mark(self.t_s, wall)
        if self.mode is FlightMode.OFFBOARD and self._offboard_seen.older_than(c.offboard_timeout_s, self.t_s, wall):
            self._log("offboard setpoints lost -> HOLD")
            self._start_hold()
        sp: Setpoint | None = None
        mode = self.mode
        if mode is FlightMode.TAKEOFF:
            sp = self._goto_setpoint(dt_s, v_max=c.takeoff_speed_m_s)
            if abs(est.p_N[2] - self._target[2]) < 0.1 and np.linalg.norm(self.smoother.p - self._target) < 0.02:
                self.landed_state = LandedState.IN_AIR
                self._log("take-off complete")
                self._start_hold()
        elif mode is FlightMode.LAND:
            sp = self._land_setpoint(dt_s)
        elif mode is FlightMode.HOLD:
            if self.landed_state is LandedState.ON_GROUND:
                sp = None
            else:
                sp = self._goto_setpoint(dt_s)
        elif mode is FlightMode.OFFBOARD:
            o = self._offboard_latched if self._offboard_latched is not None else self._offboard_sp
            wants_air = o is not None and (
                (math.isfinite(o.v_N[2]) and o.v_N[2] < -0.1)
                or (math.isfinite(o.p_N[2]) and self.home_N is not None and o.p_N[2] < self.home_N[2] - 0.2))
            if self.landed_state is LandedState.ON_GROUND and not wants_air:
                sp = None
            else:
                if self.landed_state is LandedState.ON_GROUND:
                    self.landed_state = LandedState.TAKEOFF
                    self.smoother.reset(est.p_N)
                sp = self._offboard_reference(dt_s, o)
                if self.landed_state is LandedState.TAKEOFF and self.home_N is not None and est.p_N[2] < self.home_N[2] - 0.3:
                    self.landed_state = LandedState.IN_AIR
        elif mode is FlightMode.MISSION:
            if self.landed_state is LandedState.ON_GROUND and self._phase not in ("go", "hold") :
                sp = None
            else:
                sp = self._mission_step(dt_s)
                if sp is None and self.mode is not FlightMode.MISSION:
                    return self.step(t_s, 0.0, est)
        elif mode is FlightMode.RTL:
            sp = self._rtl_step(dt_s)
        if self.landed_state is LandedState.ON_GROUND and mode in (FlightMode.MISSION,) and self.mission_current < len(self.mission) \
                and self.mission[self.mission_current].command is not MissionCommand.NAV_TAKEOFF and self._phase != "landed":
            sp = None
        # touch-down -> disarm; no take-off -> disarm
        if self._phase == "landed" and self.t_s - self._t_phase >= c.disarm_land_s:
            self.disarm(force=True)
            if mode is FlightMode.MISSION and self.mission_current < len(self.mission):
                self.mission_reached.append(self.mission_current)
                self.mission_current += 1
                self.mission_finished = self.mission_current >= len(self.mission)
            return None, False
        if self.landed_state is LandedState.ON_GROUND and self._phase != "landed" and sp is None \
                and self._armed_at.older_than(c.disarm_preflight_s, self.t_s, wall) and self.t_s - self._t_phase > c.disarm_preflight_s:
            self._log("no take-off: auto-disarm")
            self.disarm()
            return None, False
        if self._phase == "landed":
            return None, False
        integrate = self.landed_state in (LandedState.IN_AIR, LandedState.LANDING) or (
            self.home_N is not None and est.p_N[2] < self.home_N[2] - 0.15)
        return sp, integrate

    def _offboard_reference(self, dt: float, o: Setpoint) -> Setpoint:
        """Offboard setpoints through the jerk-limited smoother (position-locked velocity tracking).

        A full position setpoint is a target for the smoother; otherwise the velocity (NaN = 0)
        is, and the reference position integrates it, so velocity legs do not drift in the
        estimate. PX4 passes offboard setpoints unsmoothed; the smoothing removes the velocity
        overshoot of a step and makes reversals jerk-limited.
        """
        if np.all(np.isfinite(o.p_N)):
            ff = np.where(np.isfinite(o.v_N), o.v_N, 0.0)
            p, v, a = self.smoother.step(dt, p_target=o.p_N, v_max_m_s=self.params.max_offboard_speed_m_s, v_ff=ff)
        else:
            v_t = np.where(np.isfinite(o.v_N), o.v_N, 0.0)
            p, v, a = self.smoother.step(dt, v_target=v_t, v_max_m_s=self.params.max_offboard_speed_m_s)
            if np.any(np.isfinite(o.p_N)):
                p = np.where(np.isfinite(o.p_N), o.p_N, p)
        return Setpoint.make(p_N=p, v_N=v, a_N=a, yaw_rad=o.yaw_rad, yaw_rate_rad_s=o.yaw_rate_rad_s)

    def _rtl_step(self, dt: float) -> Setpoint:
        p = self._p()
        if self._phase == "climb" and np.linalg.norm(self.smoother.p - self._target) < 0.02:
            self._phase = "return"
            self._target = np.array([self.home_N[0], self.home_N[1], self._target[2]])
        elif self._phase == "return" and np.linalg.norm(self.smoother.p - self._target) < 0.02 \
                and np.linalg.norm(p[:2] - self._target[:2]) < self.params.acceptance_radius_m:
            self._phase = "land"
            self._land_timer = 0.0
        if self._phase == "land" or self._phase == "landed":
            return self._land_setpoint(dt)
        return self._goto_setpoint(dt)
