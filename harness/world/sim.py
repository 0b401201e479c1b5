"""The simulation loop shared by both autopilot backends.

One ``Simulation`` owns the vehicle (JSBSim, 250 Hz), its IMU, barometer and magnetometer, and the
radar-aiding path (10 Hz): at the end of every radar frame both radars are rendered from the true
per-chirp poses of that frame, the estimators run (altimeter on the down radar's ADC cube,
ego-velocity on the front radar's on-chip point cloud), and the result becomes a
``FlowMeasurement`` and a ``RangeMeasurement`` for the autopilot. A backend (PX4 through the HIL
bridge, or the embedded autopilot) calls :meth:`Simulation.step` with its motor commands and
forwards what comes back.

Aiding modes: ``emulated`` runs the full emulator and estimators (the point of the harness);
``truth`` makes the same messages from the true state plus noise (a fast reference to compare
against, and for tests of the autopilot side alone).

Timing of a radar frame ``k``: its chirps run over ``[t_k, t_k + 80 ms]``; it is rendered and
processed when the physics reaches ``t_k + T_frame``, and its measurements are stamped with the
middle of the chirps (``t_k + 40 ms``): a 60 ms latency the autopilot must allow for (ekf2:
``EKF2_OF_DELAY``, ``EKF2_RNG_DELAY``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from harness.world.frames import (
    MOUNT_DOWN,
    MOUNT_FORWARD,
    Mount,
    ned_to_enu,
    q_WB_from_q_NB,
    radar_pose_W,
    yaw_N_from_yaw_W,
)
from harness.world.pose_history import PoseHistory
from harness.world.sensors import BaroModel, BaroParams, ImuModel, ImuParams, MagModel, MagParams
from harness.world.vehicle import Vehicle, VehicleParams, VehicleState
from radar_emulator.adc import AdcFrame, Impairments
from radar_emulator.scene import SceneError
from uavsar.measurements import FlowMeasurement, RangeMeasurement

log = logging.getLogger(__name__)


class AidingMode(str, Enum):
    EMULATED = "emulated"
    TRUTH = "truth"


@dataclass(frozen=True)
class Fault:
    """A fault injected over ``[t_start_s, t_end_s)``.

    kinds: ``radar_outage`` (no radar frames), ``spurious`` (extra random detections in the front
    cloud, ``value`` = count per frame), ``imu_bias_step`` (``value`` added to the accelerometer x
    bias in m/s^2 from ``t_start_s`` on).
    """

    kind: str
    t_start_s: float
    t_end_s: float = float("inf")
    value: float = 0.0

    def active(self, t_s: float) -> bool:
        return self.t_start_s <= t_s < self.t_end_s


@dataclass(frozen=True)
class SimConfig:
    scene: str = "lab"
    seed: int = 0
    aiding: AidingMode = AidingMode.EMULATED
    physics_rate_hz: float = 250.0
    baro_rate_hz: float = 50.0
    mag_rate_hz: float = 50.0
    front_impairments: Impairments = field(default_factory=Impairments)
    down_impairments: Impairments = field(default_factory=Impairments)
    max_scatterers_front: int = 800
    max_scatterers_down: int = 400
    visibility_refresh_frames: int = 3
    """Flight preset of the emulator: fewer scatterers than the benchmark's 2,000 and the visible
    set re-queried every 3 frames (or on 0.25 m / 5 deg of motion); see EmulatorParams."""
    ego_solver: str = "mlesac_wls_ground"
    """Floor-aware 3-D fit: the IWR1843 preset's array has no elevation (every detection at z = 0),
    so the planar fit of the authors' reference code reads climbs into forward speed; with the
    front radar's height from the altimeter the floor returns make v_z observable."""
    down_velocity: bool = False
    """Fuse the down radar's ego-velocity (its floor returns, 2-D array) with the front radar's
    (`uavsar.velocity_fusion`): the front radar's azimuth-only array observes the lateral
    velocity poorly at hover; the down radar's floor returns observe both horizontal axes."""
    down_ego_solver: str = "mlesac_wls_3d"
    truth_velocity_noise_m_s: float = 0.02
    truth_range_noise_m: float = 0.01
    front_mount: Mount = MOUNT_FORWARD
    down_mount: Mount = MOUNT_DOWN
    faults: tuple[Fault, ...] = ()
    keep_front_adc: bool = True
    """Keep each front ADC cube in the frame results (the synthetic array needs them)."""
    front_domain: str = "samples"
    """How the front radar's frames are made: ``"samples"`` (the ADC cube, the oracle) or
    ``"range"`` (its range spectra directly, ``radar_emulator.range_domain``; the on-chip chain
    then starts after its range FFT). ``"range"`` has no ADC cube for the synthetic array, so it
    needs ``keep_front_adc=False``. Flights use ``"samples"``: see docs/radars.md."""
    keep_down_adc_loops: int = 8
    """Keep the first loops of each down-radar cube in the frame results (for the flight log)."""
    down_loops: int | None = None
    """Chirp loops the down radar's emulator renders per frame. Default: the loops its consumers
    read, no more: the altimeter's ``n_chirps`` and ``keep_down_adc_loops`` (8 of the preset's 100),
    all of them with ``down_velocity`` (its Doppler needs the whole frame). The frame period and
    chirp timing stay the preset's; a real IWR6843 can be configured so, too."""
    flow_min_distance_m: float = 0.1
    """Shortest range the flow conversion accepts [m] (a landed X500's down radar sees ~0.058 m)."""
    truth_range_min_m: float = 0.05
    """Shortest range the truth-aiding altimeter reports [m]."""


@dataclass(frozen=True)
class RadarFrameResult:
    """Everything one radar frame produced, with the truth at its mid time."""

    t0_s: float
    t_mid_s: float
    flow: FlowMeasurement
    range: RangeMeasurement
    front_adc: np.ndarray | None
    front_points: np.ndarray
    altitude: object | None
    velocity: object | None
    truth_v_R_m_s: np.ndarray
    """True velocity of the front radar in its own frame at the frame's mid time [m/s]."""
    truth_range_m: float
    """True distance from the down radar to the floor along its boresight [m]."""
    truth_v_B_m_s: np.ndarray
    process_ms: dict = field(default_factory=dict)
    note: str = ""
    down_adc: np.ndarray | None = None


@dataclass(frozen=True)
class SensorStep:
    """What one physics step gives the autopilot."""

    state: VehicleState
    imu: object
    baro: object | None = None
    mag: object | None = None
    radar: RadarFrameResult | None = None


class Simulation:
    """Vehicle, sensors and radar aiding, advanced one physics step at a time."""

    def __init__(self, config: SimConfig = SimConfig(), vehicle_params: VehicleParams | None = None) -> None:
        from radar_emulator.scene import load_scene

        self.config = config
        seeds = np.random.SeedSequence(config.seed).spawn(8)
        self._rng = [np.random.default_rng(s) for s in seeds]
        self.scene = load_scene(config.scene)
        start = self.scene.start
        self.start_W = np.array([*(start.position_xy if start else (0.0, 0.0)), self.scene.floor.z_m])
        yaw_W = float(start.yaw_rad) if start else 0.0
        self.dt_s = 1.0 / config.physics_rate_hz
        self.vehicle = Vehicle(vehicle_params, dt_s=self.dt_s, rng=self._rng[0], yaw_rad=float(yaw_N_from_yaw_W(yaw_W)))
        self.imu = ImuModel(ImuParams(rate_hz=config.physics_rate_hz), self._rng[1])
        self.baro = BaroModel(BaroParams(), self._rng[2])
        self.mag = MagModel(MagParams(), self._rng[3])
        self.history = PoseHistory(horizon_s=1.0, rate_hz=config.physics_rate_hz)
        self.frames: list[RadarFrameResult] = []
        self._state = self.vehicle.state
        self._record_pose(self._state)
        self._radar = _RadarPipeline(self, self._rng[4], self._rng[5], self._rng[6])
        self._frame_period_s = self._radar.front.frame.frame_period_s
        self._next_frame_t0 = 0.0
        self._next_baro = 0.0
        self._next_mag = 0.0
        self.wall_s = 0.0

    # ---- truth helpers ----
    @property
    def state(self) -> VehicleState:
        return self._state

    @property
    def t_s(self) -> float:
        return self._state.t_s

    @property
    def radar_age_at_send_s(self) -> float:
        """Age of a radar frame's measurements when the autopilot gets them: they are stamped at the
        chirps' middle and handed over at the end of the frame period (60 ms for the 100 ms frame)."""
        return float(self._frame_period_s - 0.5 * self._radar.front.chirp_loop_time_s)

    def p_W(self, state: VehicleState | None = None) -> np.ndarray:
        """Body origin in the scene's world frame (ENU, z up, floor at the scene's floor height)."""
        s = state or self._state
        return ned_to_enu(np.asarray(s.p_N)) + self.start_W

    def height_above_floor_m(self, state: VehicleState | None = None) -> float:
        return float(-(state or self._state).p_N[2])

    def _record_pose(self, s: VehicleState) -> None:
        self.history.append(s.t_s, self.p_W(s), q_WB_from_q_NB(s.q_NB))

    # ---- stepping ----
    def step(self, motor_cmd: np.ndarray) -> SensorStep:
        """Advance one physics step with ``motor_cmd`` (4,) in 0..1, PX4 quad-X order."""
        t_wall = time.perf_counter()
        cmd = np.asarray(motor_cmd, float).reshape(4)
        if not np.all(np.isfinite(cmd)):
            raise ValueError(f"motor command not finite: {cmd}")
        s = self.vehicle.step(np.clip(cmd, 0.0, 1.0))
        self._state = s
        self._record_pose(s)
        imu = self.imu.sample(s)
        step_bias = sum(f.value for f in self.config.faults if f.kind == "imu_bias_step" and f.active(s.t_s))
        if step_bias:
            delta = np.array([step_bias, 0.0, 0.0])
            imu = replace(imu, accel_B_m_s2=imu.accel_B_m_s2 + delta, accel_bias_B_m_s2=imu.accel_bias_B_m_s2 + delta)
        self._radar.add_gyro(imu)
        baro = mag = None
        if s.t_s + 1e-9 >= self._next_baro:
            baro = self.baro.sample(s)
            self._next_baro += 1.0 / self.config.baro_rate_hz
        if s.t_s + 1e-9 >= self._next_mag:
            mag = self.mag.sample(s)
            self._next_mag += 1.0 / self.config.mag_rate_hz
        radar = None
        if s.t_s + 1e-9 >= self._next_frame_t0 + self._frame_period_s:
            t0 = self._next_frame_t0
            self._next_frame_t0 += self._frame_period_s
            radar = self._radar.process(t0)
            if radar is not None:
                self.frames.append(radar)
        self.wall_s += time.perf_counter() - t_wall
        return SensorStep(s, imu, baro, mag, radar)


class _RadarPipeline:
    """Both radars, their estimators, and the flow conversion."""

    def __init__(self, sim: Simulation, rng_front, rng_down, rng_est) -> None:
        from radar_emulator.emulator import EmulatorParams, RadarEmulator
        from radar_emulator.onchip import PointCloudParams
        from radar_emulator.scatterers import SceneScatterers
        from uavsar.altimeter import AltimeterParams, AltitudeTracker
        from uavsar.ego_velocity import EgoVelocityParams
        from uavsar.flow import FlowIntegrator
        from uavsar.radar_config import iwr1843, iwr6843_ods

        cfg = sim.config
        self.sim = sim
        self.front, self.down = iwr1843(), iwr6843_ods()
        self.rng_est = rng_est
        self.rng_truth = rng_down
        self.integrator = FlowIntegrator(R_BR=cfg.front_mount.R_BR, p_BR_B_m=cfg.front_mount.p_BR_B,
                                         min_distance_m=cfg.flow_min_distance_m)
        self.pc_params = PointCloudParams()
        self.ego_params = EgoVelocityParams(doppler_resolution_m_s=self.front.velocity_resolution_m_s)
        self.down_ego_params = EgoVelocityParams(doppler_resolution_m_s=self.down.velocity_resolution_m_s)
        self.tracker = AltitudeTracker(self.down, AltimeterParams(), initial_range_m=None)
        self._last_v: np.ndarray | None = None  # previous valid ego-velocity: resolves ambiguous frames
        self._last_v_t = -np.inf
        self.front_range = False
        if cfg.aiding is AidingMode.EMULATED:
            scat = SceneScatterers(sim.scene, np.random.default_rng(np.random.SeedSequence(cfg.seed).spawn(9)[8]))
            from radar_emulator.emulator import Domain
            from radar_emulator.range_domain import RangeSynthesis

            domain = Domain(cfg.front_domain)
            self.front_range = domain is Domain.RANGE
            if self.front_range and cfg.keep_front_adc:
                raise ValueError("front_domain='range' makes no ADC cube for the synthetic array: "
                                 "it needs keep_front_adc=False")
            self.emu_front = RadarEmulator(self.front, scat, rng_front, cfg.front_impairments, EmulatorParams(max_scatterers=cfg.max_scatterers_front, refresh_frames=cfg.visibility_refresh_frames),
                                           domain=domain, range_synthesis=RangeSynthesis(window=self.pc_params.range_window,
                                                                                         n_fft=self.pc_params.n_fft_range))
            down_rendered = _with_loops(self.down, _down_loops(cfg, self.tracker.params))
            if cfg.down_velocity and down_rendered.frame.n_loops != self.down.frame.n_loops:
                raise ValueError(f"down_velocity needs all {self.down.frame.n_loops} loops of the down radar's frame, "
                                 f"got down_loops={cfg.down_loops}")
            self.emu_down = RadarEmulator(down_rendered, scat, rng_down, cfg.down_impairments, EmulatorParams(max_scatterers=cfg.max_scatterers_down, az_half_fov_deg=60.0, el_half_fov_deg=60.0, refresh_frames=cfg.visibility_refresh_frames))

    def add_gyro(self, imu) -> None:
        self.integrator.add_gyro(imu.t_s, np.asarray(imu.gyro_B_rad_s))

    def _truth(self, t_mid: float):
        sim, cfg = self.sim, self.sim.config
        dt = 0.01
        # the frame's middle and a central difference around it, in one history query
        t_3 = np.array([t_mid, max(t_mid - dt, sim.t_s - 0.99), min(t_mid + dt, sim.history.t_last_s)])
        span = max(float(t_3[2] - t_3[1]), 1e-9)
        p_3, R_3 = sim.history.body_pose(t_3)
        R_WB = R_3[0]
        v_B = R_WB.T @ ((p_3[2] - p_3[1]) / span)
        # the front radar's own velocity, in its frame: its lever arm turns with the body
        # (v_R = R_BR^T (v_B + omega x p_BR)), which is what its Doppler sees
        q_3, R_WR_3 = radar_pose_W(p_3, R_3, cfg.front_mount)
        v_R = R_WR_3[0].T @ ((q_3[2] - q_3[1]) / span)
        # down radar: distance along its boresight to the floor plane
        p_R, R_WR = radar_pose_W(p_3[0], R_WB, cfg.down_mount)
        bore = R_WR[:, 0]
        h = p_R[2] - sim.scene.floor.z_m
        rng_true = h / max(-bore[2], 1e-6)
        return v_R, v_B, rng_true

    def _fuse_down(self, front_vel, down_adc: np.ndarray, t0: float, timings: dict):
        """The front estimate fused with the down radar's ego-velocity (body rate from the gyro
        over the frame's chirps, for the lever arms); the down estimate alone where the front
        has none."""
        from radar_emulator.onchip import point_cloud
        from uavsar.ego_velocity import estimate_ego_velocity
        from uavsar.velocity_fusion import fuse_front_down

        cfg = self.sim.config
        t = time.perf_counter()
        pc = point_cloud(down_adc, self.down, self.pc_params)
        down_vel = estimate_ego_velocity(pc.detections_N5, cfg.down_ego_solver, self.down_ego_params, self.rng_est)
        omega = self.integrator.mean_rate(t0, t0 + self.front.chirp_loop_time_s)
        fused = fuse_front_down(front_vel, down_vel, cfg.front_mount, cfg.down_mount, omega)
        timings["down_velocity_ms"] = (time.perf_counter() - t) * 1e3
        return fused

    def process(self, t0: float) -> RadarFrameResult | None:
        from uavsar.ego_velocity import estimate_ego_velocity
        from uavsar.flow import range_measurement

        sim, cfg = self.sim, self.sim.config
        t_mid = t0 + 0.5 * self.front.chirp_loop_time_s
        t_emit = t0 + self.front.frame.frame_period_s
        if t0 < sim.history.t_first_s - 1e-9:  # frame started before the history: skip it
            return None
        v_R_true, v_B_true, rng_true = self._truth(t_mid)
        outage = any(f.kind == "radar_outage" and f.active(t0) for f in cfg.faults)
        timings: dict = {}
        front_adc = down_adc = None
        pts = np.zeros((0, 5))
        alt = vel = None
        note = ""
        if outage:
            # no frames at all: the gyro interval keeps growing, nothing goes to the autopilot
            note = "radar_outage"
            nan = float("nan")
            flow = FlowMeasurement(t_mid, 0.0, nan, nan, nan, nan, nan, 0, nan, False, "radar_outage")
            rng_m = RangeMeasurement(t_mid, nan, 0.0, 0.0, 0, False, "radar_outage")
        elif cfg.aiding is AidingMode.TRUTH:
            from uavsar.ego_velocity import VelocityEstimate

            noise = self.rng_truth.normal(0.0, cfg.truth_velocity_noise_m_s, 3)
            sig = cfg.truth_velocity_noise_m_s
            vel = VelocityEstimate(v_R_true + noise, np.eye(3) * sig**2, np.zeros(0, bool), 1.0, True, "", 0, 1.0, "truth")
            d = rng_true + self.rng_truth.normal(0.0, cfg.truth_range_noise_m)
            lo, hi = cfg.truth_range_min_m, self.down.chirp.max_range_m
            ok = lo <= d <= hi
            rng_m = RangeMeasurement(t_mid, d if ok else float("nan"), lo, hi, 100 if ok else 0, ok, "" if ok else "out of range", cfg.truth_range_noise_m**2)
            flow = self.integrator.emit(t_emit, vel, rng_m)
            flow = replace(flow, t_s=t_mid)
        else:
            t = time.perf_counter()
            fpose = sim.history.radar_pose_fn(cfg.front_mount)
            dpose = sim.history.radar_pose_fn(cfg.down_mount)
            try:  # a radar inside the floor or a solid (a hard landing, a crash) renders nothing: a flagged frame
                ff = self.emu_front.frame(fpose, t0)  # AdcFrame, or RangeFrame with front_domain="range"
                t_front = time.perf_counter()
                df: AdcFrame = self.emu_down.frame(dpose, t0)
            except SceneError as exc:
                ff = df = None
                note = f"radar_blocked: {exc}"
            if ff is None:
                nan = float("nan")
                flow = FlowMeasurement(t_mid, 0.0, nan, nan, nan, nan, nan, 0, nan, False, "radar_blocked")
                rng_m = RangeMeasurement(t_mid, nan, 0.0, 0.0, 0, False, "radar_blocked")
            else:
                front_cube = ff.rng_CVR if self.front_range else ff.adc_CVS
                t_down = time.perf_counter()
                timings["emulate_front_ms"] = (t_front - t) * 1e3
                timings["emulate_down_ms"] = (t_down - t_front) * 1e3
                timings["emulate_ms"] = (t_down - t) * 1e3
                t = time.perf_counter()
                alt = self.tracker.update(df.adc_CVS, t_mid) if df.adc_CVS is not None else None
                if df.adc_CVS is not None and cfg.keep_down_adc_loops > 0:
                    down_adc = df.adc_CVS[: cfg.keep_down_adc_loops].copy()
                if alt is None:
                    nan = float("nan")
                    rng_m = RangeMeasurement(t_mid, nan, 0.0, 0.0, 0, False, "dropped frame")
                else:
                    rng_m = range_measurement(alt)
                timings["altimeter_ms"] = (time.perf_counter() - t) * 1e3
                t = time.perf_counter()
                if front_cube is not None:
                    from radar_emulator.onchip import point_cloud, point_cloud_from_range

                    if self.front_range:  # the spectra the on-chip chain's range FFT would make
                        pc = point_cloud_from_range(ff.rng_CVR, self.front, self.pc_params)
                    else:
                        pc = point_cloud(ff.adc_CVS, self.front, self.pc_params)
                    pts = pc.detections_N5
                    n_spur = int(sum(f.value for f in cfg.faults if f.kind == "spurious" and f.active(t0)))
                    if n_spur:
                        pts = np.vstack([pts, _spurious(self.rng_est, n_spur, self.front.chirp.max_range_m, self.front.max_velocity_m_s)])
                    timings["pointcloud_ms"] = (time.perf_counter() - t) * 1e3
                    t = time.perf_counter()
                    h_front = None
                    if alt is not None and alt.valid and np.isfinite(alt.range_m):
                        from harness.world.frames import mounted_height_m

                        h_front = mounted_height_m(alt.range_m, np.eye(3), cfg.down_mount, cfg.front_mount)
                    prior = self._last_v if (self._last_v is not None and t_mid - self._last_v_t <= 0.5) else None
                    vel = estimate_ego_velocity(pts, cfg.ego_solver, self.ego_params, self.rng_est, radar_height_m=h_front,
                                                prior_v_R_m_s=prior)
                    timings["ego_velocity_ms"] = (time.perf_counter() - t) * 1e3
                    if cfg.down_velocity and df.adc_CVS is not None:
                        vel = self._fuse_down(vel, df.adc_CVS, t0, timings)
                    if vel.valid:
                        self._last_v, self._last_v_t = np.asarray(vel.v_R_m_s, float), t_mid
                    front_adc = ff.adc_CVS if cfg.keep_front_adc and not self.front_range else None
                else:
                    from uavsar.ego_velocity import EgoReason, invalid_estimate

                    vel = invalid_estimate(0, EgoReason.TOO_FEW_POINTS, cfg.ego_solver, "dropped frame")
                flow = replace(self.integrator.emit(t_emit, vel, rng_m), t_s=t_mid)
        return RadarFrameResult(
            t0_s=t0, t_mid_s=t_mid, flow=flow, range=rng_m, front_adc=front_adc, front_points=pts,
            altitude=alt, velocity=vel, truth_v_R_m_s=v_R_true, truth_range_m=float(rng_true),
            truth_v_B_m_s=v_B_true, process_ms=timings, note=note, down_adc=down_adc,
        )


def _down_loops(cfg: SimConfig, altimeter_params) -> int | None:
    """Loops of each down frame that anything reads (None: all of them); see ``SimConfig.down_loops``."""
    if cfg.down_loops is not None:
        return int(cfg.down_loops)
    if cfg.down_velocity:
        return None
    return max(int(altimeter_params.n_chirps), int(cfg.keep_down_adc_loops), 1)


def _with_loops(radar, n_loops: int | None):
    """``radar`` with ``n_loops`` chirp loops per frame (same chirp, timing and frame period)."""
    if n_loops is None or n_loops >= radar.frame.n_loops:
        return radar
    if n_loops < 1:
        raise ValueError(f"down_loops must be >= 1, got {n_loops}")
    return replace(radar, frame=replace(radar.frame, n_loops=int(n_loops)))


def _spurious(rng: np.random.Generator, n: int, max_range_m: float, v_max_m_s: float) -> np.ndarray:
    """Random detections in the field of view with random Doppler (a burst of clutter)."""
    r = rng.uniform(0.5, max_range_m, n)
    az = rng.uniform(-np.pi / 3, np.pi / 3, n)
    return np.c_[r * np.cos(az), r * np.sin(az), rng.uniform(-0.5, 0.5, n), rng.uniform(-v_max_m_s, v_max_m_s, n), rng.uniform(10, 20, n)]
