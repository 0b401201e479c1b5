"""The embedded autopilot: EKF + commander + control cascade, driven by the simulation loop.

The simulation loop calls, for every physics step (250 Hz)::

    out = sim.step(u)
    ap.on_imu(out.imu)
    if out.baro is not None: ap.on_baro(out.baro)
    if out.mag is not None:  ap.on_mag(out.mag)
    if out.radar is not None:   # flow, or the radar's 3-D velocity (AutopilotParams.radar_aiding)
        ap.on_flow(out.radar.flow); ap.on_range(out.radar.range)
    u = ap.motor_command(out.state.t_s)

Everything runs in simulation time; the only wall-clock use is in the commander's offboard and
auto-disarm timeouts (both clocks must expire, see :mod:`harness.autopilots.embedded.commander`). All
entry points take one lock, so the MAVLink face's thread (:func:`harness.autopilots.embedded.mavlink_face.attach_mavlink`)
can send commands and read telemetry while the loop runs.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from harness.autopilots.embedded.commander import Commander, CommanderParams, CommandResult, FlightMode, LandedState
from harness.autopilots.embedded.consistency import fusion_summary
from harness.autopilots.embedded.control import Controller, ControlParams, Setpoint
from harness.autopilots.embedded.ekf import Ekf, EkfParams, EkfState, FusionResult
from harness.world.vehicle import G0_M_S2, GeoOrigin, VehicleParams
from uavsar.ego_velocity import radar_velocity_measurement
from uavsar.measurements import FlowMeasurement, RadarAiding, RadarVelocityMeasurement, RangeMeasurement

__all__ = ["AutopilotParams", "Odometry", "EmbeddedAutopilot"]


@dataclass(frozen=True)
class AutopilotParams:
    """All settings of the embedded autopilot.

    ``origin`` is the geodetic origin of the EKF's NED frame (MAVLink global positions and
    lat/lon mission items are converted with it); it should be the vehicle's ``GeoOrigin``.
    ``radar_aiding``: how the front radar's velocity reaches the EKF (`RadarAiding`: as flow, the
    paper's form, or as its 3-D velocity with ``ekf.radar_pos_B_m`` / ``ekf.radar_q_BR_xyzw``).
    """

    ekf: EkfParams = field(default_factory=EkfParams)
    control: ControlParams = field(default_factory=ControlParams)
    commander: CommanderParams = field(default_factory=CommanderParams)
    origin: GeoOrigin = field(default_factory=GeoOrigin)
    radar_aiding: RadarAiding = RadarAiding.FLOW

    def __post_init__(self) -> None:
        object.__setattr__(self, "radar_aiding", RadarAiding(self.radar_aiding))
        for name, typ in (("ekf", EkfParams), ("control", ControlParams), ("commander", CommanderParams), ("origin", GeoOrigin)):
            if not isinstance(getattr(self, name), typ):
                raise TypeError(f"AutopilotParams.{name} must be a {typ.__name__}, got {type(getattr(self, name)).__name__}")


@dataclass(frozen=True)
class Odometry:
    """The autopilot's estimate and status at ``t_s`` (NED/FRD; ``q_NB`` **x, y, z, w**).

    ``position_cov_m2`` and ``velocity_cov_m2_s2`` are 3 x 3 blocks of the EKF covariance;
    ``P`` the full 15 x 15 error covariance.
    """

    t_s: float
    p_N: np.ndarray
    v_N: np.ndarray
    q_NB: np.ndarray
    omega_B: np.ndarray
    position_cov_m2: np.ndarray
    velocity_cov_m2_s2: np.ndarray
    P: np.ndarray
    healthy: bool
    health_reason: str
    aligned: bool
    flow_ok: bool
    range_ok: bool
    armed: bool
    mode: FlightMode
    landed_state: LandedState
    home_N: np.ndarray | None
    thrust_N: float
    motor_cmd: np.ndarray

    @property
    def euler_rad(self) -> np.ndarray:
        from harness.autopilots.embedded.ekf import euler_from_R, quat_to_R
        return euler_from_R(quat_to_R(self.q_NB))


class EmbeddedAutopilot:
    """EKF, commander and controller behind one lock.

    Parameters
    ----------
    params : AutopilotParams
    vehicle_params : VehicleParams
        The airframe (mass, inertia, rotors: the mixer and hover thrust come from it).
    rng : numpy.random.Generator or None
        Unused by the deterministic autopilot itself; kept for the backend interface.
    wall_clock : callable
        Wall-clock seconds for the dual-clock timeouts (``time.monotonic``). In lockstep the harness
        passes the vehicle clock: nothing about a flight may depend on the host's speed.
    """

    def __init__(self, params: AutopilotParams | None = None, vehicle_params: VehicleParams | None = None,
                 rng: np.random.Generator | None = None, wall_clock: Callable[[], float] = time.monotonic) -> None:
        self.params = params if params is not None else AutopilotParams()
        self.vehicle_params = vehicle_params if vehicle_params is not None else VehicleParams()
        self.rng = rng
        self.lock = threading.RLock()
        self.ekf = Ekf(self.params.ekf)
        self.controller = Controller(self.params.control, self.vehicle_params)
        self.commander = Commander(self.params.commander, self.vehicle_params.mass_kg * G0_M_S2, wall_clock)
        self._omega_B = np.zeros(3)
        self._t_ctrl: float | None = None
        self._u = np.zeros(4)
        self._snap: EkfState = self.ekf.snapshot()
        self.face = None
        self.fusion_log: list[FusionResult] = []
        self.keep_fusion_log = False
        self._fusion: dict[str, dict[str, list]] = {}  # sensor -> {"status": [...], "nis": [...]}: every update

    # ------------------------------------------------------------------ sensors
    def on_imu(self, sample) -> None:
        """IMU sample with ``t_s``, ``gyro_B_rad_s`` (3,), ``accel_B_m_s2`` (3,) (harness.world.sensors.ImuSample)."""
        with self.lock:
            self.ekf.predict(float(sample.t_s), sample.gyro_B_rad_s, sample.accel_B_m_s2)
            self._omega_B = np.asarray(sample.gyro_B_rad_s, float) - self.ekf.b_g

    def on_baro(self, sample) -> FusionResult:
        """Barometer sample with ``t_s`` and ``pressure_altitude_m`` (harness.world.sensors.BaroSample)."""
        with self.lock:
            return self._log(self.ekf.fuse_baro(float(sample.t_s), float(sample.pressure_altitude_m)))

    def on_mag(self, sample) -> FusionResult:
        """Magnetometer sample with ``t_s`` and ``mag_B_gauss`` (3,) (harness.world.sensors.MagSample)."""
        with self.lock:
            return self._log(self.ekf.fuse_mag(float(sample.t_s), sample.mag_B_gauss))

    def on_flow(self, meas: FlowMeasurement) -> FusionResult:
        """Radar flow (10 Hz, stamped at its validity time, delivered late)."""
        with self.lock:
            return self._log(self.ekf.fuse_flow(meas))

    def on_radar_velocity(self, meas: RadarVelocityMeasurement) -> FusionResult:
        """The front radar's 3-D velocity in its own frame (10 Hz, stamped at its validity time)."""
        with self.lock:
            return self._log(self.ekf.fuse_radar_velocity(meas))

    def on_range(self, meas: RangeMeasurement) -> FusionResult:
        """Downward range (10 Hz)."""
        with self.lock:
            return self._log(self.ekf.fuse_range(meas))

    def _log(self, r: FusionResult) -> FusionResult:
        f = self._fusion.setdefault(r.sensor, {"status": [], "nis": []})
        f["status"].append(r.status.value)
        f["nis"].append(r.nis)
        if self.keep_fusion_log:
            self.fusion_log.append(r)
        return r

    def step(self, out) -> np.ndarray:
        """Feed one ``harness.world.sim.SensorStep`` (IMU, and baro, mag, radar flow and range when present)
        and return the motor commands for the next physics step."""
        self.on_imu(out.imu)
        if out.baro is not None:
            self.on_baro(out.baro)
        if out.mag is not None:
            self.on_mag(out.mag)
        if out.radar is not None:
            if self.params.radar_aiding is RadarAiding.VELOCITY:
                if out.radar.velocity is not None:  # None: no frame at all (an outage)
                    self.on_radar_velocity(radar_velocity_measurement(out.radar.t_mid_s, out.radar.velocity))
            else:
                self.on_flow(out.radar.flow)
            self.on_range(out.radar.range)
        return self.motor_command(out.state.t_s)

    def fusion_summary(self) -> dict:
        """Per aiding source (``flow``, ``radar_velocity``, ``range``, ``baro``, ``mag``): status
        counts, the share of valid measurements fused, and the NIS of the tested updates against
        its chi-square band (`harness.autopilots.embedded.consistency.fusion_summary`, as replays
        report it)."""
        with self.lock:
            return fusion_summary({k: self._fusion[k] for k in sorted(self._fusion)})

    # ------------------------------------------------------------------ control
    def motor_command(self, t_s: float) -> np.ndarray:
        """Run the commander and the control cascade at ``t_s``; motor commands (4,) in 0..1."""
        with self.lock:
            dt = 0.004 if self._t_ctrl is None else max(0.0, float(t_s) - self._t_ctrl)
            self._t_ctrl = float(t_s)
            est = self.ekf.snapshot()
            self._snap = est
            com = self.commander
            com.last_thrust_N = self.controller.last_thrust_N
            sp, integrate = com.step(float(t_s), dt, est)
            self.ekf.set_landed(com.landed_state is LandedState.ON_GROUND)
            if not com.armed:
                self.controller.reset()
                self._u = np.zeros(4)
            elif sp is None:
                self._u = self.controller.idle()
            else:
                self._u = self.controller.update(dt if dt > 0 else 0.004, sp, est.p_N, est.v_N, est.q_NB,
                                                 self._omega_B, integrate)
            return self._u.copy()

    # ------------------------------------------------------------------ commands (thread-safe)
    def arm(self, force: bool = False) -> CommandResult:
        with self.lock:
            r = self.commander.arm(force)
            if r is CommandResult.ACCEPTED:
                self.controller.reset()
            return r

    def disarm(self, force: bool = False) -> CommandResult:
        with self.lock:
            return self.commander.disarm(force)

    def takeoff(self, alt_m: float | None = None) -> CommandResult:
        with self.lock:
            return self.commander.takeoff(alt_m)

    def land(self) -> CommandResult:
        with self.lock:
            return self.commander.land()

    def hold(self) -> CommandResult:
        with self.lock:
            return self.commander.hold()

    def return_to_launch(self) -> CommandResult:
        with self.lock:
            return self.commander.rtl()

    def set_mode(self, mode: FlightMode) -> CommandResult:
        with self.lock:
            return self.commander.set_mode(mode)

    def offboard_setpoint(self) -> Setpoint | None:
        """The offboard setpoint the commander holds (None before the first)."""
        with self.lock:
            return self.commander.offboard_setpoint

    def latch_offboard_setpoint(self, sp: Setpoint | None) -> None:
        """See :meth:`Commander.latch_offboard_setpoint`."""
        with self.lock:
            self.commander.latch_offboard_setpoint(sp)

    def set_offboard_setpoint(self, sp: Setpoint) -> None:
        with self.lock:
            self.commander.set_offboard_setpoint(sp)

    # ------------------------------------------------------------------ outputs
    def odometry(self) -> Odometry:
        """The latest estimate and status (a frozen copy)."""
        with self.lock:
            s = self.ekf.snapshot()
            c = self.commander
            return Odometry(
                t_s=s.t_s, p_N=s.p_N, v_N=s.v_N, q_NB=s.q_NB, omega_B=self._omega_B.copy(),
                position_cov_m2=s.P[0:3, 0:3].copy(), velocity_cov_m2_s2=s.P[3:6, 3:6].copy(), P=s.P,
                healthy=s.healthy, health_reason=s.reason, aligned=s.aligned, flow_ok=s.flow_ok,
                range_ok=s.range_ok, armed=c.armed, mode=c.mode, landed_state=c.landed_state,
                home_N=None if c.home_N is None else c.home_N.copy(), thrust_N=self.controller.last_thrust_N,
                motor_cmd=self._u.copy(),
            )

    @property
    def events(self) -> list[tuple[float, str]]:
        """Commander events ``(t_s, text)``: mode changes, failsafes, arming."""
        with self.lock:
            return list(self.commander.events)

    def close(self) -> None:
        """Stop the MAVLink face, if one is attached (anything with ``stop()`` in ``face``)."""
        if self.face is not None:
            self.face.stop()
            self.face = None
