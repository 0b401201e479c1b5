"""The simulator end of PX4's ``simulator_mavlink`` link, in lockstep.

PX4 (v1.15, external-simulator model ``none_iris``) is the TCP *client*: it connects to
``4560 + instance`` and retries until the simulator listens. On this link

* the simulator sends ``HIL_SENSOR`` (IMU every physics step; mag and baro when sampled), whose
  ``time_usec`` sets PX4's clock (lockstep: PX4's time stands still between two of them);
* PX4 answers each ``HIL_SENSOR`` with one ``HIL_ACTUATOR_CONTROLS`` (motor commands 0..1 in
  ``controls[0:4]``, ``mode`` bit 128 when armed, ``flags`` bit 0 = lockstep) once its modules
  run; before the first answer the simulator free-runs at the speed factor's pace;
* radar aiding goes as ``HIL_OPTICAL_FLOW`` (10 Hz) and ``DISTANCE_SENSOR`` (orientation 25,
  downward), or, with ``ev_R_BR`` (``--radar-aiding velocity``), the front radar's velocity as
  external-vision ``ODOMETRY`` in BODY_FRD (`ev_velocity_odometry_msg`) instead of the flow;
  ground truth as ``HIL_STATE_QUATERNION`` at the interval PX4 asks for with
  ``MAV_CMD_SET_MESSAGE_INTERVAL`` (5 ms). No ``HIL_GPS``: the flight is GPS-denied.

``HIL_SENSOR.fields_updated`` groups count only when all their bits are set: accel 0x7,
gyro 0x38, mag 0x1C0, baro 0x1A00 (abs_pressure in hPa, pressure_alt, temperature); mag in
gauss. An invalid radar measurement sends nothing (PX4's ekf2 would take a quality-0 flow
sample on the ground as a valid zero, and a DISTANCE_SENSOR ``signal_quality`` of 0 means
"unknown", not "invalid").

Failures are errors, never hangs: :class:`PortInUseError` when the port is taken,
:class:`LockstepStallError` when no actuator message comes within ``stall_timeout_s`` of wall
time, :class:`Px4ConnectError` when PX4 does not connect, and whatever ``alive_check`` raises
(the runner's "PX4 died" error) while waiting.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from harness.world.frames import quat_xyzw_to_wxyz
from harness.autopilots.px4 import units
from harness.autopilots.px4.discover import SIM_PORT_BASE
from uavsar.measurements import FlowMeasurement, RangeMeasurement

log = logging.getLogger(__name__)

FIELDS_ACCEL = 0x7
FIELDS_GYRO = 0x38
FIELDS_MAG = 0x1C0
FIELDS_BARO = 0x1A00
"""abs_pressure (0x200) | pressure_alt (0x800) | temperature (0x1000)."""
MODE_FLAG_ARMED = 128
LOCKSTEP_FLAG = 1
MAV_SENSOR_ROTATION_PITCH_270 = 25
MAV_DISTANCE_SENSOR_RADAR = 3


class BridgeError(RuntimeError):
    """Base class of the bridge's errors."""


class PortInUseError(BridgeError):
    """The simulator port is taken (another simulator or PX4 instance)."""


class Px4ConnectError(BridgeError):
    """PX4 did not connect to the simulator port in time."""


class LockstepStallError(BridgeError):
    """PX4 stopped answering HIL_SENSOR with HIL_ACTUATOR_CONTROLS."""


class LinkClosedError(BridgeError):
    """PX4 closed the simulator connection."""


@dataclass(frozen=True)
class ActuatorCommand:
    """One HIL_ACTUATOR_CONTROLS: ``controls`` (16,), ``motors`` the first four (PX4 quad-X order)."""

    time_usec: int
    controls: np.ndarray
    armed: bool
    lockstep: bool

    @property
    def motors(self) -> np.ndarray:
        return np.clip(np.nan_to_num(self.controls[:4], nan=0.0), 0.0, 1.0)


@dataclass
class BridgeStats:
    sensors_sent: int = 0
    actuators_received: int = 0
    flow_sent: int = 0
    flow_skipped: int = 0
    range_sent: int = 0
    range_skipped: int = 0
    state_sent: int = 0
    ev_sent: int = 0
    ev_skipped: int = 0
    wall_waiting_s: float = 0.0
    max_wait_s: float = 0.0
    lockstep_since_usec: int | None = None
    hil_state_interval_us: int | None = None
    other_messages: dict = field(default_factory=dict)


@dataclass(frozen=True)
class FlowNoiseModel:
    r"""ekf2's optical-flow noise model (v1.15 ``Ekf::calcOptFlowMeasVar``), used to set ``quality``.

    ekf2 takes the flow-rate noise as a linear blend of ``EKF2_OF_N_MIN`` (quality 255) and
    ``EKF2_OF_N_MAX`` (quality ``EKF2_OF_QMIN``):

    .. math:: \sigma = w N_{min} + (1 - w) N_{max}, \quad w = (q - q_{min}) / (255 - q_{min}).

    A radar's flow-rate noise is its velocity noise over the distance, ``sigma_v / d``: large
    on the ground (0.02 m/s over 0.058 m is 0.34 rad/s), small in the air (0.013 rad/s at
    1.5 m). Inverting the blend gives the quality that tells ekf2 that noise, so it neither
    rejects good landed flow nor under-weights the flow in the air.
    """

    n_min_rad_s: float = 0.05
    n_max_rad_s: float = 0.3
    q_min: int = 1
    sigma_v_floor_m_s: float = 0.01

    def __post_init__(self) -> None:
        if not (0 < self.n_min_rad_s < self.n_max_rad_s):
            raise ValueError(f"FlowNoiseModel needs 0 < n_min < n_max, got {self.n_min_rad_s}, {self.n_max_rad_s}")
        if not (1 <= self.q_min <= 254):
            raise ValueError(f"FlowNoiseModel.q_min must be 1..254 (0 would make invalid flow valid), got {self.q_min}")

    def quality(self, sigma_rad_s: float) -> int:
        """The quality 1..255 whose ekf2 noise is ``sigma_rad_s`` (saturating at both ends)."""
        if not math.isfinite(sigma_rad_s):
            return self.q_min
        w = (self.n_max_rad_s - sigma_rad_s) / (self.n_max_rad_s - self.n_min_rad_s)
        return int(round(self.q_min + (255 - self.q_min) * min(max(w, 0.0), 1.0)))

    def quality_for(self, velocity_cov: np.ndarray | None, distance_m: float) -> int:
        """Quality for a radar velocity covariance (3, 3) [m^2/s^2] (horizontal axes 0, 1) at ``distance_m``."""
        var = float("nan") if velocity_cov is None else 0.5 * (float(velocity_cov[0, 0]) + float(velocity_cov[1, 1]))
        sv = math.sqrt(var) if math.isfinite(var) and var >= 0 else self.sigma_v_floor_m_s
        sv = max(sv, self.sigma_v_floor_m_s)
        if not (math.isfinite(distance_m) and distance_m > 0):
            return self.q_min
        return self.quality(sv / distance_m)


# ----------------------------------------------------------------------------- message builders
def hil_sensor_msg(t_s: float, imu, baro=None, mag=None) -> mavlink.MAVLink_hil_sensor_message:
    """HIL_SENSOR for one physics step; mag / baro only when freshly sampled.

    ``imu.accel_B_m_s2`` / ``imu.gyro_B_rad_s`` are body FRD; ``mag.mag_B_gauss`` FRD [gauss];
    ``baro.pressure_Pa`` goes as ``abs_pressure`` [hPa].
    """
    a = np.asarray(imu.accel_B_m_s2, float)
    g = np.asarray(imu.gyro_B_rad_s, float)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(g))):
        raise BridgeError(f"IMU sample not finite at t={t_s:.4f} s: accel {a}, gyro {g}")
    fields = FIELDS_ACCEL | FIELDS_GYRO
    m = np.zeros(3)
    p_hpa = alt = temp = 0.0
    if mag is not None:
        m = np.asarray(mag.mag_B_gauss, float)
        fields |= FIELDS_MAG
    if baro is not None:
        p_hpa = units.pa_to_hpa(baro.pressure_Pa)
        alt = float(baro.pressure_altitude_m)
        temp = float(baro.temperature_degC)
        fields |= FIELDS_BARO
    return mavlink.MAVLink_hil_sensor_message(
        units.s_to_us(t_s), *map(float, a), *map(float, g), *map(float, m), p_hpa, 0.0, alt, temp, fields, 0)


def hil_optical_flow_msg(t_s: float, flow: FlowMeasurement, range_t_s: float | None = None,
                         temperature_degC: float = 20.0) -> mavlink.MAVLink_hil_optical_flow_message | None:
    """HIL_OPTICAL_FLOW for a valid radar flow; None for an invalid one (nothing is sent).

    ``integrated_x/y`` [rad] and the gyro integrals follow PX4 v1.15's sign convention (see
    :mod:`uavsar.flow`); ``distance`` [m] along the sensor axis, ``-1`` when unknown;
    ``time_delta_distance_us`` is the age of that distance.
    """
    vals = (flow.integrated_x_rad, flow.integrated_y_rad, flow.integrated_xgyro_rad, flow.integrated_ygyro_rad,
            flow.integrated_zgyro_rad, flow.integration_time_s)
    if not flow.valid or flow.quality <= 0 or not all(math.isfinite(v) for v in vals) or flow.integration_time_s <= 0:
        return None
    d = float(flow.distance_m) if math.isfinite(flow.distance_m) and flow.distance_m >= 0 else -1.0
    age_us = 0 if range_t_s is None else min(max(units.s_to_us(max(t_s - range_t_s, 0.0)), 0), 2**32 - 1)
    return mavlink.MAVLink_hil_optical_flow_message(
        units.s_to_us(t_s), 0, units.clamp_int(flow.integration_time_s * 1e6, 0, 2**32 - 1),
        float(flow.integrated_x_rad), float(flow.integrated_y_rad), float(flow.integrated_xgyro_rad),
        float(flow.integrated_ygyro_rad), float(flow.integrated_zgyro_rad),
        units.clamp_int(temperature_degC * 100, units.INT16_MIN, units.INT16_MAX), int(min(max(flow.quality, 1), 255)),
        age_us, d)


def distance_sensor_msg(t_s: float, rng: RangeMeasurement) -> mavlink.MAVLink_distance_sensor_message | None:
    """DISTANCE_SENSOR (radar, downward, orientation 25).

    Valid: distances in cm (uint16), ``covariance`` in cm^2 (255 = unknown), ``signal_quality``
    1..100. Invalid (no echo, below the minimum range): MAVLink's own "invalid" encoding,
    ``current_distance`` outside ``[min, max]`` (0 cm) and ``signal_quality`` 1 ("invalid
    signal"; 0 would mean "unknown" and count as usable). PX4 never fuses it, but sees the
    sensor alive, so ekf2 substitutes ``EKF2_MIN_RNG`` while landed (``range_height_control``).
    None when even the limits are unknown.
    """
    lo, hi = float(rng.min_distance_m), float(rng.max_distance_m)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        return None
    valid = rng.valid and rng.quality > 0 and math.isfinite(rng.distance_m) and lo <= rng.distance_m <= hi
    cur = units.m_to_cm_u16(rng.distance_m) if valid else 0
    q = int(min(max(rng.quality, 2), 100)) if valid else 1
    cov = units.m2_to_cm2_u8(rng.covariance_m2) if valid else units.UINT8_MAX
    return mavlink.MAVLink_distance_sensor_message(
        units.s_to_ms_u32(t_s), units.m_to_cm_u16(lo), units.m_to_cm_u16(hi), cur, MAV_DISTANCE_SENSOR_RADAR, 0,
        MAV_SENSOR_ROTATION_PITCH_270, cov, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0], q)


def ev_velocity_odometry_msg(t_s: float, v_R_m_s, cov_R_m2_s2, R_BR: np.ndarray, quality: float,
                             reset_counter: int = 0) -> mavlink.MAVLink_odometry_message | None:
    """External-vision ODOMETRY carrying the front radar's velocity alone (docs/px4.md, "External-vision
    velocity"), or None for a velocity that is not a number (nothing is sent).

    The radar measures its mount's velocity in its own frame; ekf2 is given it in body FRD,
    ``v_B = R_BR v_R`` with ``C_B = R_BR C_R R_BR^T`` (``child_frame_id`` BODY_FRD: ekf2 rotates
    it by its own attitude and removes ``omega x EKF2_EV_POS``). Position, attitude and rates are
    NaN (not fused; a radar has none); ``estimator_type`` VISION so PX4 keeps the covariance
    (NAIVE drops it). ``velocity_covariance`` is the 21-element upper triangle; PX4 reads its
    diagonal ``[0]``, ``[6]``, ``[11]``. ``quality`` 0..1 (the solver's fit) goes as 1..100.
    A covariance that is not finite and positive definite is sent as NaN, and ekf2 then uses
    ``EKF2_EVV_NOISE`` for all three axes, as PX4 documents.
    """
    v_B = np.asarray(R_BR, float) @ np.asarray(v_R_m_s, float)
    if v_B.shape != (3,) or not np.all(np.isfinite(v_B)):
        return None
    cov = np.asarray(cov_R_m2_s2, float)
    tri = [float("nan")] * 21
    if cov.shape == (3, 3) and np.all(np.isfinite(cov)):
        c_B = R_BR @ cov @ R_BR.T
        c_B = 0.5 * (c_B + c_B.T)
        if np.all(np.linalg.eigvalsh(c_B) > 0):
            tri = [0.0] * 21
            for (i, j), k in zip(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), (0, 1, 2, 6, 7, 11)):
                tri[k] = float(c_B[i, j])
    q = round(100 * quality) if math.isfinite(quality) else 0
    nan = float("nan")
    return mavlink.MAVLink_odometry_message(
        units.s_to_us(t_s), mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_BODY_FRD, nan, nan, nan, [nan, 0.0, 0.0, 0.0],
        *map(float, v_B), nan, nan, nan, [nan] * 21, tri, int(reset_counter) % 256, mavlink.MAV_ESTIMATOR_TYPE_VISION,
        min(max(q, 1), 100))


def hil_state_quaternion_msg(state) -> mavlink.MAVLink_hil_state_quaternion_message:
    """HIL_STATE_QUATERNION (ground truth) from a ``VehicleState``; int16 fields saturate."""
    q_wxyz = quat_xyzw_to_wxyz(np.asarray(state.q_NB, float))
    w = np.asarray(state.omega_B, float)
    v = np.asarray(state.v_N, float)
    f = np.asarray(state.specific_force_B, float)
    lat = state.lat_deg if math.isfinite(state.lat_deg) else 0.0
    lon = state.lon_deg if math.isfinite(state.lon_deg) else 0.0
    alt = state.alt_m if math.isfinite(state.alt_m) else 0.0
    spd = float(np.linalg.norm(v - np.asarray(state.wind_N_m_s, float)))
    return mavlink.MAVLink_hil_state_quaternion_message(
        units.s_to_us(state.t_s), [float(x) for x in q_wxyz], *map(float, w), units.deg_to_e7(lat),
        units.deg_to_e7(lon), units.m_to_mm_i32(alt), *(units.m_s_to_cm_s_i16(x) for x in v),
        units.m_s_to_cm_s_u16(spd), units.m_s_to_cm_s_u16(spd), *(units.m_s2_to_mg_i16(x) for x in f))


# ----------------------------------------------------------------------------- the bridge
class HilBridge:
    """TCP server for one PX4's simulator_mavlink, in lockstep.

    Parameters
    ----------
    instance : int
        PX4 instance; the port is ``4560 + instance`` unless ``port`` is given (0 = any free port).
    host : str
        Interface to listen on (``0.0.0.0`` for PX4 in another container).
    stall_timeout_s : float
        Wall time to wait for HIL_ACTUATOR_CONTROLS once lockstep runs.
    speed_factor : float
        Pace of the free-running phase before PX4's first actuator message.
    alive_check : callable, optional
        Called about every 0.2 s while waiting (the runner's ``poll``): raises if PX4 died.
    flow_noise : FlowNoiseModel, optional
        When given, a valid flow's ``quality`` is set from the radar velocity covariance and the
        distance (see :class:`FlowNoiseModel`); otherwise the estimator's quality is sent.
    ev_R_BR : (3, 3) array, optional
        The front radar's mount rotation: send its velocity as external-vision ODOMETRY
        (`ev_velocity_odometry_msg`) instead of HIL_OPTICAL_FLOW.
    ev_elevation_var_m2_s2 : float, optional
        For a radar without elevation (an azimuth-only front radar, the ``ground`` and planar
        solvers): the least variance its radar-frame z velocity is sent with. Such a v_z is an
        inference from the floor-or-level hypothesis, not a measurement, and its fit covariance
        does not count a wrong assignment: in a PX4 climb at 0.45 m/s the ground solver said
        +0.13 m/s with sigma 0.05, ekf2 believed it, rejected the range finder and flew 0.7 m
        too high. With the solver's own prior variance (``planar_vz_var_m2_s2``) the height is the
        range finder's again, as with flow. ekf2 reads only the diagonal, so the floor goes on the
        body axes the radar's z maps to.
    send_truth : bool
        Send HIL_STATE_QUATERNION (ground truth) when PX4 asks for it. False for a field log,
        which has no truth: nothing is made up for it (PX4 then has no ``*_groundtruth`` topics).
    """

    def __init__(self, instance: int = 0, *, port: int | None = None, host: str = "127.0.0.1",
                 stall_timeout_s: float = 5.0, speed_factor: float = 1.0, physics_dt_s: float = 0.004,
                 alive_check: Callable[[], None] | None = None, flow_noise: FlowNoiseModel | None = None,
                 ev_R_BR: np.ndarray | None = None, ev_elevation_var_m2_s2: float | None = None,
                 send_truth: bool = True) -> None:
        if stall_timeout_s <= 0 or speed_factor <= 0 or physics_dt_s <= 0:
            raise ValueError("stall_timeout_s, speed_factor and physics_dt_s must be > 0")
        self.port = SIM_PORT_BASE + instance if port is None else port
        self.host = host
        self.stall_timeout_s = stall_timeout_s
        self.speed_factor = speed_factor
        self.physics_dt_s = physics_dt_s
        self.alive_check = alive_check
        self.flow_noise = flow_noise
        self.ev_R_BR = None if ev_R_BR is None else np.asarray(ev_R_BR, float)
        self.ev_elevation_var_m2_s2 = ev_elevation_var_m2_s2
        self.send_truth = send_truth
        self.stats = BridgeStats()
        self._mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
        self._mav.robust_parsing = True
        self._srv: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._rx: list = []
        self._next_state_t_s = 0.0
        self.last_actuators: ActuatorCommand | None = None
        self.px4_heartbeat_seen = False

    # ---- connection ----
    def listen(self) -> int:
        """Bind and listen; returns the port (useful with ``port=0``)."""
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.host, self.port))
        except OSError as e:
            s.close()
            raise PortInUseError(f"simulator port {self.host}:{self.port} is taken ({e.strerror}): another "
                                 f"simulator or PX4 instance is using it; stop it or use another instance") from None
        s.listen(1)
        self._srv = s
        self.port = s.getsockname()[1]
        log.info("HIL bridge listening on %s:%d", self.host, self.port)
        return self.port

    def accept(self, timeout_s: float = 60.0) -> None:
        """Wait (wall time) for PX4 to connect."""
        if self._srv is None:
            self.listen()
        deadline = time.monotonic() + timeout_s
        while True:
            self._check_alive()
            r, _, _ = select.select([self._srv], [], [], 0.2)
            if r:
                conn, addr = self._srv.accept()
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                conn.setblocking(False)
                self._conn = conn
                log.info("PX4 connected from %s:%d", *addr)
                return
            if time.monotonic() > deadline:
                raise Px4ConnectError(f"PX4 did not connect to the simulator port {self.port} within {timeout_s:.0f} s")

    def close(self) -> None:
        for s in (self._conn, self._srv):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self._conn = self._srv = None

    def __enter__(self) -> "HilBridge":
        self.listen()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def lockstep(self) -> bool:
        return self.stats.lockstep_since_usec is not None

    # ---- io ----
    def _check_alive(self) -> None:
        if self.alive_check is not None:
            self.alive_check()

    def _send(self, msg) -> None:
        if self._conn is None:
            raise BridgeError("bridge not connected")
        buf = msg.pack(self._mav)
        view = memoryview(buf)
        deadline = time.monotonic() + self.stall_timeout_s
        while view:
            try:
                n = self._conn.send(view)
                view = view[n:]
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise LockstepStallError(f"PX4 stopped reading the simulator link ({self.stall_timeout_s:.1f} s)")
                select.select([], [self._conn], [], 0.05)
            except (BrokenPipeError, ConnectionResetError):
                self._check_alive()
                raise LinkClosedError("PX4 closed the simulator connection") from None

    def _read(self, wait_s: float) -> None:
        r, _, _ = select.select([self._conn], [], [], max(wait_s, 0.0))
        if not r:
            return
        try:
            data = self._conn.recv(65536)
        except BlockingIOError:
            return
        except ConnectionResetError:
            data = b""
        if not data:
            self._check_alive()
            raise LinkClosedError("PX4 closed the simulator connection")
        msgs = self._mav.parse_buffer(data) or []
        for m in msgs:
            self._handle(m)

    def _handle(self, m) -> None:
        t = m.get_type()
        if t == "HIL_ACTUATOR_CONTROLS":
            cmd = ActuatorCommand(int(m.time_usec), np.array(m.controls, float), bool(m.mode & MODE_FLAG_ARMED),
                                  bool(m.flags & LOCKSTEP_FLAG))
            self._rx.append(cmd)
            self.stats.actuators_received += 1
            if self.stats.lockstep_since_usec is None:
                self.stats.lockstep_since_usec = cmd.time_usec
                log.info("lockstep running (first HIL_ACTUATOR_CONTROLS at PX4 t=%.3f s, lockstep flag %s)",
                         cmd.time_usec * 1e-6, cmd.lockstep)
        elif t == "COMMAND_LONG" and int(m.command) == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if int(m.param1) == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                self.stats.hil_state_interval_us = int(m.param2) if m.param2 > 0 else None
        elif t == "HEARTBEAT":
            self.px4_heartbeat_seen = True
        else:
            self.stats.other_messages[t] = self.stats.other_messages.get(t, 0) + 1

    # ---- one lockstep exchange ----
    def send_step(self, step) -> None:
        """Send what one physics step produced (``harness.world.sim.SensorStep``)."""
        s = step.state
        t = float(s.t_s)
        self._send(hil_sensor_msg(t, step.imu, step.baro, step.mag))
        self.stats.sensors_sent += 1
        if step.radar is not None:
            if self.ev_R_BR is not None:
                self._send_ev_velocity(t, step.radar.velocity)
            else:
                self._send_flow(t, step.radar)
            ds = distance_sensor_msg(t, step.radar.range)
            if ds is not None:
                self._send(ds)
            if ds is None or not step.radar.range.valid:
                self.stats.range_skipped += 1  # sent as "invalid" (or not at all), never as a number
            else:
                self.stats.range_sent += 1
        iv = self.stats.hil_state_interval_us
        if iv and self.send_truth and t + 1e-9 >= self._next_state_t_s:
            self._send(hil_state_quaternion_msg(s))
            self.stats.state_sent += 1
            # keep the phase of the schedule (a 5 ms interval at 4 ms steps: 4 of every 5 steps)
            self._next_state_t_s = max(self._next_state_t_s + iv * 1e-6, t - iv * 1e-6)

    def _send_ev_velocity(self, t: float, vel) -> None:
        ev = None
        if vel is not None and vel.valid:
            cov = np.array(vel.covariance, float)
            if self.ev_elevation_var_m2_s2 is not None and cov.shape == (3, 3):
                cov[2, 2] = max(cov[2, 2], float(self.ev_elevation_var_m2_s2))
            ev = ev_velocity_odometry_msg(t, vel.v_R_m_s, cov, self.ev_R_BR, float(vel.quality))
        if ev is None:
            self.stats.ev_skipped += 1
        else:
            self._send(ev)
            self.stats.ev_sent += 1

    def _send_flow(self, t: float, radar) -> None:
        flow = radar.flow
        if self.flow_noise is not None and flow.valid:
            cov = getattr(radar.velocity, "covariance", None)
            flow = replace(flow, quality=self.flow_noise.quality_for(
                None if cov is None else np.asarray(cov, float), flow.distance_m))
        fl = hil_optical_flow_msg(t, flow, radar.range.t_s if radar.range.valid else None)
        if fl is None:
            self.stats.flow_skipped += 1
        else:
            self._send(fl)
            self.stats.flow_sent += 1

    def receive_actuators(self) -> ActuatorCommand | None:
        """The answer to the last HIL_SENSOR.

        In lockstep: block (wall deadline ``stall_timeout_s``) until HIL_ACTUATOR_CONTROLS comes.
        Before it: wait at most one physics step of wall time at the speed factor's pace and
        return None if PX4 has not answered yet (it is still booting).
        """
        t0 = time.monotonic()
        if not self.lockstep:
            budget = self.physics_dt_s / self.speed_factor
            while not self._rx:
                left = budget - (time.monotonic() - t0)
                if left <= 0:
                    break
                self._read(left)
            self._check_alive()
        else:
            next_alive = t0 + 0.2
            while not self._rx:
                now = time.monotonic()
                if now - t0 > self.stall_timeout_s:
                    self._check_alive()
                    raise LockstepStallError(
                        f"lockstep stall: no HIL_ACTUATOR_CONTROLS from PX4 within {self.stall_timeout_s:.1f} s of wall "
                        f"time after HIL_SENSOR #{self.stats.sensors_sent} (PX4 hung or is too slow)")
                if now > next_alive:
                    self._check_alive()
                    next_alive = now + 0.2
                self._read(0.05)
        dt = time.monotonic() - t0
        self.stats.wall_waiting_s += dt
        self.stats.max_wait_s = max(self.stats.max_wait_s, dt)
        if not self._rx:
            return None
        cmd = self._rx.pop(0)
        if self._rx:  # more than one answer queued: keep the newest, PX4 is ahead of us
            cmd = self._rx.pop()
            self._rx.clear()
        self.last_actuators = cmd
        return cmd
