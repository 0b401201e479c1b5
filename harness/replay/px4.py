"""Replay one of our flight logs through PX4 SITL's ekf2 (``replay(LOG, ekf="px4")``).

The log's IMU goes to PX4 as ``HIL_SENSOR`` in lockstep (one message, then wait for PX4's
``HIL_ACTUATOR_CONTROLS``), exactly as :mod:`harness.flight.px4` streams a live simulation:

* IMU: every logged ``/imu`` sample (body FRD), at its own time stamps;
* baro: the log has none -- a *constant* pressure (ISA at the geodetic origin's altitude,
  :class:`harness.world.vehicle.GeoOrigin`) at 50 Hz so the sensor exists, with ``EKF2_BARO_CTRL 0``
  so ekf2 never fuses it (height comes from the range finder, ``EKF2_HGT_REF 2``);
* mag: the log has none -- the Earth field of :class:`harness.world.sensors.MagParams` rotated into
  body axes by the truth attitude, ``m_B = R_NB^T m_N`` (noise-free), at 50 Hz;
* flow and range: the log's ``/aiding/flow`` and ``/aiding/range`` as they were sent, each at the
  first IMU step at or after its stamp (a flow paired with the latest range within 0.2 s);
  an invalid flow while the truth stands on its feet becomes the backend's *landed flow*
  (:meth:`harness.flight.px4._Lockstep._landed_flow`: distance = the parameter file's
  ``EKF2_MIN_RNG``, the logged radar velocity or zero), so ekf2 keeps a local position;
* pre-roll: before the log, the first IMU sample (the vehicle at rest on its feet) is repeated
  with landed flow and an "invalid" range until lockstep runs, MAVSDK receives ekf2's ODOMETRY,
  and ``Px4ReplayConfig.preroll_s`` more seconds of PX4 time have passed, so ekf2 has aligned.

PX4 time is ``t_px4 = t_log + offset`` (the pre-roll needs the clock to start before the log);
the ODOMETRY recorded (``backend.record_odometry``) is shifted back into log time and compared
with ``/truth/odometry`` by :func:`harness.replay.figures.odometry_figures`.

ekf2 runs disarmed throughout: its land detector says "landed" all the time, so its on-ground
range substitution and ``EKF2_OF_QMIN_GND`` flow gating stay in force in the air as well.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from harness.replay.figures import err_stats, interp_truth, odometry_figures
from harness.replay.inputs import ReplayError

log = logging.getLogger(__name__)

__all__ = ["Px4ReplayConfig", "Px4ReplayError", "replay_px4", "replay_run_dir", "run_lockstep_session"]

SENSOR_RATE_HZ = 50.0
"""Baro and mag rate of the synthesised samples (as ``SimConfig.baro_rate_hz`` / ``mag_rate_hz``)."""
FLOW_RANGE_PAIR_S = 0.2
"""A flow is sent with the latest range at most this old (the radars run at 10 Hz)."""
LANDED_HEIGHT_MARGIN_M = 0.03
"""The truth is "on its feet" while its height is within this of the first truth sample's."""


class Px4ReplayError(RuntimeError):
    """The PX4 replay failed (PX4 died, lockstep stalled, no ODOMETRY); ``partial`` holds what was recorded."""

    def __init__(self, msg: str, partial: dict | None = None) -> None:
        super().__init__(msg)
        self.partial = partial


@dataclass(frozen=True)
class Px4ReplayConfig:
    """PX4 replay settings.

    ``instance``: PX4 instance (ports 4560 + i, 14540 + i); ``preroll_s``: PX4 seconds of the
    repeated first sample after ODOMETRY arrives (ekf2's tilt alignment and flow start take a
    few seconds); ``preroll_wall_timeout_s``: wall limit for PX4 to boot and MAVSDK to see it;
    ``stall_timeout_s``: lockstep stall limit (wall); ``odometry_rate_hz``: ODOMETRY rate asked;
    ``run_dir``: PX4's run folder (None: ``runs/px4-replay-<time>``); ``extra_params``: PX4
    parameters after the GPS-denied file and :func:`hover_params` (field logs: after
    :func:`harness.replay.px4_field.field_px4_params`); ``field_preroll_s``: field logs' pre-roll,
    PX4 seconds from the lockstep's first step (a fixed PX4 time, not counted from when MAVSDK
    first hears ODOMETRY, which depends on the host; longer only if no ODOMETRY has come by then,
    and the result says so).
    """

    instance: int = 6
    preroll_s: float = 8.0
    field_preroll_s: float = 12.0
    preroll_wall_timeout_s: float = 90.0
    stall_timeout_s: float = 10.0
    odometry_rate_hz: float = 50.0
    run_dir: Path | None = None
    extra_params: tuple = ()

    def __post_init__(self) -> None:
        if not (isinstance(self.instance, int) and 0 <= self.instance <= 9):
            raise ValueError(f"Px4ReplayConfig.instance must be 0..9, got {self.instance!r}")
        for name in ("preroll_s", "field_preroll_s", "preroll_wall_timeout_s", "stall_timeout_s", "odometry_rate_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Px4ReplayConfig.{name} must be a finite number > 0, got {v!r}")


# ----------------------------------------------------------------------------- replay step objects
@dataclass(frozen=True)
class _Imu:
    accel_B_m_s2: np.ndarray
    gyro_B_rad_s: np.ndarray


@dataclass(frozen=True)
class _Mag:
    mag_B_gauss: np.ndarray


@dataclass(frozen=True)
class _Baro:
    pressure_Pa: float
    pressure_altitude_m: float
    temperature_degC: float = 20.0


@dataclass(frozen=True)
class _State:
    """What ``HilBridge.send_step`` reads of a ``VehicleState`` (HIL_STATE_QUATERNION)."""

    t_s: float
    p_N: np.ndarray
    v_N: np.ndarray
    q_NB: np.ndarray
    omega_B: np.ndarray
    specific_force_B: np.ndarray
    lat_deg: float
    lon_deg: float
    alt_m: float
    wind_N_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class _Radar:
    """The part of ``harness.world.sim.RadarFrameResult`` the bridge sends."""

    flow: object
    range: object
    velocity: object = None


@dataclass(frozen=True)
class ReplayStep:
    """A ``harness.world.sim.SensorStep`` made from a log sample (PX4 time in ``state.t_s``)."""

    state: _State
    imu: _Imu
    baro: _Baro | None = None
    mag: _Mag | None = None
    radar: _Radar | None = None


@dataclass(frozen=True)
class _LogStreams:
    """The log resampled onto its IMU stamps (arrays with trailing axis letters)."""

    t_s: np.ndarray
    accel_T3: np.ndarray
    gyro_T3: np.ndarray
    state_p_T3: np.ndarray
    state_v_T3: np.ndarray
    state_q_T4: np.ndarray
    mag_T3: np.ndarray
    landed_T: np.ndarray
    radar_at: dict  # IMU index -> (flow, range)
    range_limits_m: tuple[float, float]
    baro_at: dict | None = None
    """IMU index -> the log's own barometer sample due then (a ULog's); None: the synthesised constant."""
    mag_at: dict | None = None
    """IMU index -> the log's own magnetometer sample (body FRD, gauss) due then; None: synthesised."""


def _landed_flow(flow, gyro_B_rad_s: np.ndarray | None, d_m: float, t_s: float, dt_s: float = 0.1):
    """Landed flow as ``backend._Lockstep._landed_flow`` makes it: distance ``d_m``, the radar's
    body velocity when it had one (else zero: a disarmed multicopter on its feet is at rest).
    ``flow`` None: a pre-roll flow from the constant gyro ``gyro_B_rad_s`` over ``dt_s``."""
    from uavsar.flow import flow_angles_rad
    from uavsar.measurements import FlowMeasurement

    if flow is None:
        g = np.asarray(gyro_B_rad_s, float) * dt_s
        flow = FlowMeasurement(t_s, dt_s, 0.0, 0.0, *map(float, g), 0, float("nan"), False)
    gyro = np.array([flow.integrated_xgyro_rad, flow.integrated_ygyro_rad, flow.integrated_zgyro_rad])
    if flow.valid or not flow.integration_time_s > 0 or not np.all(np.isfinite(gyro)):
        return flow
    v_B = np.asarray(flow.v_B_m_s, float)
    how = "radar velocity"
    if not np.all(np.isfinite(v_B)):
        v_B, how = np.zeros(3), "zero velocity (at rest)"
    ix, iy = flow_angles_rad(v_B, d_m, gyro, flow.integration_time_s)
    return replace(flow, integrated_x_rad=ix, integrated_y_rad=iy, distance_m=d_m, valid=True, quality=1,
                   reason=f"landed: distance = landed sensor height, {how}", v_B_m_s=tuple(float(x) for x in v_B))


def load_streams(log_path: str | Path, landed_range_m: float):
    """Read ``/imu``, ``/aiding/flow``, ``/aiding/range``, ``/truth/odometry`` and resample the
    truth (attitude by slerp) onto the IMU stamps; returns ``(_LogStreams, truth dict)``."""
    from harness.logs.reader import FlightLogReader
    from harness.logs.schema import Topic
    from harness.world.sensors import MagParams

    reader = FlightLogReader(Path(log_path))
    reader.require([Topic.IMU, Topic.FLOW, Topic.TRUTH_ODOMETRY], optional=[Topic.RANGE])
    d = reader.read()
    imu = d[Topic.IMU.value]
    if len(imu) < 2:
        raise ReplayError(f"{len(imu)} IMU samples in {log_path}: nothing to replay")
    odo = d[Topic.TRUTH_ODOMETRY.value]
    truth = {"t_s": np.array([o.t_s for o in odo]), "p_N": np.array([o.p_N for o in odo]).reshape(-1, 3),
             "v_N": np.array([o.v_N for o in odo]).reshape(-1, 3),
             "q_NB": np.array([o.q_NB_xyzw for o in odo]).reshape(-1, 4)}
    if truth["t_s"].size < 2:
        raise ReplayError(f"{truth['t_s'].size} truth samples in {log_path}: the PX4 replay needs the truth "
                          "attitude for its synthesised magnetometer")
    t = np.array([r.t_s for r in imu], float)
    if np.any(np.diff(t) <= 0):
        raise ReplayError(f"IMU stamps of {log_path} are not increasing: PX4's lockstep clock cannot go back")
    tr = interp_truth(truth, t)
    m_N = np.asarray(MagParams().field_N_gauss, float)
    mag = np.einsum("kji,j->ki", tr["R_NB"], m_N)  # m_B = R_NB^T m_N
    q = _slerp_q(truth, t)
    h = -tr["p_N"][:, 2]
    landed = h <= -truth["p_N"][0, 2] + LANDED_HEIGHT_MARGIN_M

    flows = [r.flow for r in d[Topic.FLOW.value]]
    ranges = [r.range for r in d.get(Topic.RANGE.value, [])]
    r_t = np.array([r.t_s for r in ranges], float)
    limits = (float(ranges[0].min_distance_m), float(ranges[0].max_distance_m)) if ranges else (0.03, 10.0)
    radar_at: dict = {}
    for fl in flows:
        k = int(np.searchsorted(t, fl.t_s, side="left"))
        if k >= t.size:
            continue
        j = int(np.searchsorted(r_t, fl.t_s, side="right")) - 1
        rng = ranges[j] if j >= 0 and fl.t_s - r_t[j] <= FLOW_RANGE_PAIR_S else _invalid_range(fl.t_s, limits)
        if not fl.valid and landed[k]:
            fl = _landed_flow(fl, None, landed_range_m, fl.t_s)
        radar_at[k] = (fl, rng)
    streams = _LogStreams(t, np.array([r.accel_B_m_s2 for r in imu], float).reshape(-1, 3),
                          np.array([r.gyro_B_rad_s for r in imu], float).reshape(-1, 3),
                          tr["p_N"], tr["v_N"], q, mag, landed, radar_at, limits)
    return streams, truth


def load_ulog_streams(ulog_path: str | Path, radar_log: str | Path, landed_range_m: float):
    """A PX4 ULog's own IMU, barometer and magnetometer (`harness.logs.ulog.read_ulog`: what PX4
    received, at their stamps), with the radar's flow and range from our flight log ``radar_log``
    (the same clock: PX4's lockstep time is the simulation's), re-indexed onto the ULog's IMU
    stamps. Returns ``(_LogStreams, truth, ekf2, params)``: the truth of ``radar_log``, the ULog's
    own ekf2 estimate (``t_s``, ``v_N``; None without one) to draw and score the new one against,
    and the flight's ``EKF2_*`` parameters, so the replay runs the same filter."""
    from harness.logs.ulog import UlogError, read_ulog

    base, truth = load_streams(radar_log, landed_range_m)
    try:
        u = read_ulog(ulog_path)
    except UlogError as e:
        raise ReplayError(str(e)) from None
    if u.imu is None or u.imu.t_s.size < 2:
        raise ReplayError(f"{Path(ulog_path).name}: no IMU (sensor_combined / vehicle_imu): nothing to replay")
    t0 = u.t0_us * 1e-6
    t = u.imu.t_s + t0
    keep = (t >= base.t_s[0]) & (t <= base.t_s[-1])
    if keep.sum() < 2:
        raise ReplayError(f"{Path(ulog_path).name}: its IMU ({t[0]:.1f}-{t[-1]:.1f} s) does not overlap "
                          f"{Path(radar_log).name} ({base.t_s[0]:.1f}-{base.t_s[-1]:.1f} s): not the same flight")
    t = t[keep]
    tr = interp_truth(truth, t)
    q = _slerp_q(truth, t)
    landed = -tr["p_N"][:, 2] <= -truth["p_N"][0, 2] + LANDED_HEIGHT_MARGIN_M

    def at(ts: np.ndarray, rows) -> dict:  # each sample at the first IMU step at or after its stamp
        k = np.searchsorted(t, ts, side="left")
        return {int(i): r for i, r in zip(k, rows) if i < t.size}

    radar_at = {}
    for fl, rng in base.radar_at.values():
        k = int(np.searchsorted(t, fl.t_s, side="left"))
        if k < t.size:
            radar_at[k] = (fl, rng)
    baro_at = None
    if u.baro is not None:
        b = u.baro
        # the ISA pressure altitude where the log has none (HIL_SENSOR carries both; ekf2 reads the pressure)
        alt = b.alt_m if b.alt_m is not None else 44330.77 * (1.0 - (b.pressure_pa / 101325.0) ** 0.190263)
        baro_at = at(b.t_s + t0, [_Baro(float(p), float(a), float(c)) for p, a, c in zip(b.pressure_pa, alt, b.temperature_c)])
    mag_at = at(u.mag.t_s + t0, list(u.mag.mag_B_gauss)) if u.mag is not None else None
    streams = _LogStreams(t, u.imu.accel_B_m_s2[keep], u.imu.gyro_B_rad_s[keep], tr["p_N"], tr["v_N"], q,
                          np.zeros((t.size, 3)), landed, radar_at, base.range_limits_m,
                          baro_at=baro_at if baro_at is not None else {}, mag_at=mag_at)
    e = u.ekf2
    ekf2 = None if e is None else {"t_s": e.t_s + t0, "v_N": e.v_N, "topic": e.topic}
    params = tuple(sorted((k, v) for k, v in u.params.items() if k.startswith("EKF2_")))
    return streams, truth, ekf2, params


def _slerp_q(truth: dict, t: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    tc = np.clip(t, truth["t_s"][0], truth["t_s"][-1])
    return Slerp(truth["t_s"], Rotation.from_quat(truth["q_NB"]))(tc).as_quat()


def _invalid_range(t_s: float, limits: tuple[float, float]):
    from uavsar.measurements import RangeMeasurement

    return RangeMeasurement(t_s, float("nan"), limits[0], limits[1], 0, False, "replay: no range")


# ----------------------------------------------------------------------------- the lockstep thread
class _ReplayLockstep(threading.Thread):
    """Pre-roll, then the log, one HIL_SENSOR per IMU sample, each answered by PX4."""

    def __init__(self, s: _LogStreams, bridge, cfg: Px4ReplayConfig, landed_range_m: float) -> None:
        super().__init__(name="px4-replay-lockstep", daemon=True)
        from harness.world.sensors import isa_pressure_Pa
        from harness.world.vehicle import GeoOrigin

        self.s, self.bridge, self.cfg, self.landed_range_m = s, bridge, cfg, landed_range_m
        geo = GeoOrigin()
        self.geo = geo
        p = float(isa_pressure_Pa(geo.alt_m))
        self.baro = _Baro(p, float(geo.alt_m))
        self.odometry_ready = threading.Event()
        self.stop_event = threading.Event()
        self.error: BaseException | None = None
        self.t_s = 0.0  # PX4 time of the last step sent
        self.offset_s = math.nan  # t_px4 - t_log
        self.preroll_steps = 0
        self.wall_s = 0.0
        self.done = False
        self._n_sent = 0
        dt = float(np.median(np.diff(s.t_s)))
        self.sensor_every = max(1, round(1.0 / (dt * SENSOR_RATE_HZ)))

    def _step(self, t_px4: float, k: int, radar) -> ReplayStep:
        s = self.s
        sensors = self._n_sent % self.sensor_every == 0
        self._n_sent += 1
        if s.baro_at is not None:  # the log's own sensors: each sample at its stamp (the first one held in the pre-roll)
            pre = not math.isfinite(self.offset_s)
            baro = (s.baro_at.get(k) if not pre else (self._first(s.baro_at) if sensors else None))
            mag = (s.mag_at.get(k) if not pre else (self._first(s.mag_at) if sensors else None)) if s.mag_at else None
            state = _State(t_px4, s.state_p_T3[k], s.state_v_T3[k], s.state_q_T4[k], s.gyro_T3[k], s.accel_T3[k],
                           self.geo.lat_deg, self.geo.lon_deg, float(self.geo.alt_m - s.state_p_T3[k, 2]))
            return ReplayStep(state, _Imu(s.accel_T3[k], s.gyro_T3[k]), baro, None if mag is None else _Mag(mag), radar)
        state = _State(t_px4, s.state_p_T3[k], s.state_v_T3[k], s.state_q_T4[k], s.gyro_T3[k], s.accel_T3[k],
                       self.geo.lat_deg, self.geo.lon_deg, float(self.geo.alt_m - s.state_p_T3[k, 2]))
        return ReplayStep(state, _Imu(s.accel_T3[k], s.gyro_T3[k]), self.baro if sensors else None,
                          _Mag(s.mag_T3[k]) if sensors else None, radar)

    @staticmethod
    def _first(at: dict):
        return at[min(at)] if at else None

    def _exchange(self, step: ReplayStep) -> None:
        self.bridge.send_step(step)
        self.bridge.receive_actuators()
        self.t_s = float(step.state.t_s)

    def run(self) -> None:
        s = self.s
        dt = float(np.median(np.diff(s.t_s)))
        t0 = time.monotonic()
        try:
            # pre-roll: the first (landed) sample until ekf2 runs and MAVSDK hears it
            t_px4, t_ready, next_flow = dt, math.inf, 0.1
            deadline = t0 + self.cfg.preroll_wall_timeout_s
            while not self.stop_event.is_set():
                if self.odometry_ready.is_set() and not math.isfinite(t_ready):
                    t_ready = t_px4
                if t_px4 >= t_ready + self.cfg.preroll_s:
                    break
                if time.monotonic() > deadline:
                    raise Px4ReplayError(f"pre-roll: no ODOMETRY from PX4 within {self.cfg.preroll_wall_timeout_s:.0f} s "
                                         f"of wall time (lockstep {'running' if self.bridge.lockstep else 'never started'})")
                radar = None
                if t_px4 >= next_flow:
                    fl = _landed_flow(None, s.gyro_T3[0], self.landed_range_m, t_px4)
                    radar = _Radar(fl, _invalid_range(t_px4, s.range_limits_m))
                    next_flow += 0.1
                self._exchange(self._step(t_px4, 0, radar))
                self.preroll_steps += 1
                t_px4 += dt
            self.offset_s = t_px4 - float(s.t_s[0])
            for k in range(s.t_s.size):
                if self.stop_event.is_set():
                    return
                radar = s.radar_at.get(k)
                if radar is not None:
                    fl, rng = radar
                    radar = _Radar(replace(fl, t_s=fl.t_s + self.offset_s), replace(rng, t_s=rng.t_s + self.offset_s))
                self._exchange(self._step(float(s.t_s[k]) + self.offset_s, k, radar))
            self.done = True
        except BaseException as e:  # noqa: BLE001 - handed to the asyncio side
            self.error = e
        finally:
            self.wall_s = time.monotonic() - t0


async def run_lockstep_session(runner, bridge, thread, cfg: Px4ReplayConfig, after_start=None):
    """One PX4 replay session: ``bridge`` listens, ``runner`` starts PX4 (``after_start(runner)`` is
    called once PX4 runs, before its start is checked), PX4 connects, the lockstep ``thread`` starts
    (it needs ``odometry_ready``, ``t_s``, ``error`` and ``stop_event``), our MAVSDK system is found
    and ekf2's ODOMETRY recorded (``backend.record_odometry``) until the thread ends; then everything
    is torn down in order. Returns ``(rows, OdometryStats, error)``: the error is handed back, not
    raised, so the caller can keep what was recorded."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    from harness.autopilots.mavsdk_calls import install_call_executor
    from harness.autopilots.px4 import session as be
    from harness.autopilots.px4.discover import OFFBOARD_PORT_BASE
    from missions.common import Drone

    rows: list = []
    stats = be.OdometryStats()
    sdk = None
    task = None
    error: BaseException | None = None
    executor = install_call_executor()
    try:
        bridge.listen()
        runner.start()
        if after_start is not None:
            after_start(runner)
        runner.started_ok()
        await asyncio.get_running_loop().run_in_executor(None, bridge.accept, 60.0)
        thread.start()
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await sdk.add_any_connection(f"udpin://0.0.0.0:{OFFBOARD_PORT_BASE + cfg.instance}")
        drone = Drone(await be.our_autopilot(sdk, be.PX4_SYS_ID_BASE + cfg.instance, thread))
        await be.set_rate(drone.telemetry.set_rate_odometry(cfg.odometry_rate_hz))
        task = asyncio.create_task(be.record_odometry(drone.telemetry, rows, lambda: thread.t_s, stats))
        while thread.is_alive():
            if rows and not thread.odometry_ready.is_set():
                thread.odometry_ready.set()
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.3)  # the last ODOMETRY in flight
        if thread.error is not None:
            raise thread.error
    except BaseException as e:  # noqa: BLE001 - handed back with what was recorded
        error = e
    finally:
        await be.tear_down([task] if task is not None else [], thread, cfg.stall_timeout_s + 5.0, sdk, runner, bridge,
                           executor=executor)
    return rows, stats, error


def replay_run_dir(cfg: Px4ReplayConfig) -> Path:
    """PX4's run folder of a replay: ``cfg.run_dir``, else ``runs/px4-replay-<time>`` (created)."""
    from harness.autopilots.px4 import session as be

    default = be.default_run_dir()
    run_dir = (Path(cfg.run_dir) if cfg.run_dir else default.with_name(default.name.replace("px4-", "px4-replay-"))).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


async def _replay_async(log_path: Path, install, cfg: Px4ReplayConfig, ulog_path: Path | None = None) -> dict:
    from harness.autopilots.px4 import session as be
    from harness.autopilots.px4.bridge import FlowNoiseModel, HilBridge
    from harness.autopilots.px4.runner import Px4RunConfig, Px4Runner, read_params
    from harness.world.sim import SimConfig, Simulation

    run_dir = replay_run_dir(cfg)
    file_params = read_params(install.params_file())
    landed = float(file_params.get("EKF2_MIN_RNG", 0.06)) or 0.06  # the landed flow's distance, as the backend
    ekf2_ref, flight_params = None, ()
    if ulog_path is None:
        streams, truth = load_streams(log_path, landed)
    else:
        streams, truth, ekf2_ref, flight_params = load_ulog_streams(ulog_path, log_path, landed)
    be.check_instance_ports(cfg.instance)
    hover = be.hover_params(Simulation(SimConfig()))
    no_baro = () if streams.baro_at else (("EKF2_BARO_CTRL", 0),)  # a synthesised constant is never fused
    # a ULog's flight: ekf2 with the flight's own EKF2_* parameters (the ULog's), so it is the same filter
    runner = Px4Runner(install, run_dir, Px4RunConfig(
        instance=cfg.instance, extra_params=(*hover, *no_baro, *flight_params, *tuple(cfg.extra_params))))
    bridge = HilBridge(cfg.instance, stall_timeout_s=cfg.stall_timeout_s, physics_dt_s=float(np.median(np.diff(streams.t_s))),
                       alive_check=runner.poll, flow_noise=FlowNoiseModel(0.05, 0.5, 1))
    thread = _ReplayLockstep(streams, bridge, cfg, landed)

    def flow_noise_from_params(r) -> None:
        bridge.flow_noise = FlowNoiseModel(float(r.params.get("EKF2_OF_N_MIN", 0.15)),
                                           float(r.params.get("EKF2_OF_N_MAX", 0.5)),
                                           int(r.params.get("EKF2_OF_QMIN", 1)) or 1)

    rows, stats, error = await run_lockstep_session(runner, bridge, thread, cfg, flow_noise_from_params)
    a = np.array(rows, float).reshape(-1, 11)
    off = thread.offset_s if math.isfinite(thread.offset_s) else 0.0
    keep = a[:, 0] - off >= streams.t_s[0] - 1e-9 if math.isfinite(thread.offset_s) else np.zeros(a.shape[0], bool)
    a = a[keep]
    result = {
        "px4": {"run_dir": str(run_dir), "version": str(install.version), "console_log": str(runner.log_path),
                "ulogs": [str(u) for u in runner.ulogs()], "time_offset_s": off, "preroll_steps": thread.preroll_steps,
                "lockstep_wall_s": thread.wall_s, "bridge": {k: v for k, v in vars(bridge.stats).items() if k != "other_messages"},
                "odometry_stats": vars(stats), "landed_range_m": landed, "completed": thread.done},
        "ekf": {"t_s": (a[:, 0] - off).tolist(), "p_N_m": a[:, 1:4].tolist(), "v_N_m_s": a[:, 4:7].tolist(),
                "q_NB": a[:, 7:11].tolist()},
        "n_imu": int(streams.t_s.size), "n_flow": len(streams.radar_at),
        "inputs": {"imu": "ULog" if ulog_path else "flight log /imu",
                   "baro": "ULog" if streams.baro_at else "synthesised: a constant ISA pressure, not fused (EKF2_BARO_CTRL 0)",
                   "mag": "ULog" if streams.mag_at else "synthesised: the simulated Earth field rotated by the truth attitude",
                   "radar": "flight log /aiding/flow and /aiding/range"},
    }
    if error is not None:
        raise Px4ReplayError(f"PX4 replay failed: {type(error).__name__}: {error} (logs in {run_dir})", result) from error
    if a.shape[0] == 0:
        raise Px4ReplayError(f"PX4 replay: no ODOMETRY inside the log's time span (logs in {run_dir})", result)
    return result | {"truth": truth, "ekf2_ref": ekf2_ref}


def replay_px4(log_path: str | Path, px4_path=None, config: Px4ReplayConfig = Px4ReplayConfig(),
               score_window_s: tuple[float, float] | None = None, ulog_path: str | Path | None = None) -> dict:
    """Replay our flight log ``log_path`` through PX4 SITL's ekf2 (see the module doc).

    Returns a dict: ``ekf`` (ekf2's ODOMETRY in log time: ``t_s``, ``p_N_m``, ``v_N_m_s``),
    ``odometry`` (:func:`harness.replay.figures.odometry_figures` against ``/truth/odometry``: velocity MAE
    per NED axis over the in-flight window, altitude MAE), ``odometry_errors`` (velocity error
    stats per axis), ``px4`` (run folder, bridge and ODOMETRY counts, time offset).

    Raises
    ------
    harness.autopilots.px4.discover.Px4NotFound
        No PX4 at ``px4_path`` (or on the usual places).
    harness.replay.inputs.ReplayError, MissingTopicError
        A log without ``/imu``, ``/aiding/flow`` or ``/truth/odometry``.
    Px4ReplayError
        PX4 died, lockstep stalled, no ODOMETRY (``.partial`` holds what was recorded).
    """
    from harness.autopilots.px4.discover import Px4Install, find_px4

    install = px4_path if isinstance(px4_path, Px4Install) else find_px4(px4_path)
    res = asyncio.run(_replay_async(Path(log_path), install, config, None if ulog_path is None else Path(ulog_path)))
    truth = res.pop("truth")
    ref = res.pop("ekf2_ref")
    t, p, v = (np.asarray(res["ekf"][k], float).reshape(-1, *([] if k == "t_s" else [3])) for k in ("t_s", "p_N_m", "v_N_m_s"))
    res["odometry"] = odometry_figures(t, p, v, truth, score_window_s)
    vt = np.column_stack([np.interp(t, truth["t_s"], truth["v_N"][:, k]) for k in range(3)])
    pt = np.column_stack([np.interp(t, truth["t_s"], truth["p_N"][:, k]) for k in range(3)])
    # position: raw difference (ekf2's local origin is where it initialised: x, y from its start)
    res["odometry_errors"] = {"velocity_N": {ax: err_stats(v[:, i] - vt[:, i]) for i, ax in enumerate("xyz")},
                              "position_N": {ax: err_stats(p[:, i] - pt[:, i]) for i, ax in enumerate("xyz")}}
    res["ekf"]["p_N_truth_m"] = pt.tolist()
    res["duration_s"] = float(truth["t_s"][-1] - truth["t_s"][0])
    if ref is not None and ref["t_s"].size > 1:  # the ULog's own ekf2 beside the new one, over the scored window
        a, b = res["odometry"]["window_s"]
        m = (t >= max(a, ref["t_s"][0])) & (t <= min(b, ref["t_s"][-1]))
        vr = np.column_stack([np.interp(t[m], ref["t_s"], ref["v_N"][:, k]) for k in range(3)])
        d = v[m] - vr
        res["against_flight_ekf2"] = {"topic": ref["topic"], "n": int(m.sum()), "window_s": [a, b],
                                      "velocity_rms_m_s_axes": np.sqrt(np.mean(d**2, axis=0)).tolist() if m.any() else [],
                                      "t_s": t[m].tolist(), "v_N_flight_m_s": vr.tolist()}
    return res
