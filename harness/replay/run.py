"""Replay a recorded flight or field log through the radar estimators and an EKF.

``replay(LOG, ekf=...)`` reads

- our flight logs (``.mcap`` or a ROS 2 bag folder / ``.db3`` written by
  :class:`harness.logs.writer.FlightLogWriter`): ``/imu`` (body FRD), ``/radar/front/points``
  (forward radar frame, mount ``harness.world.frames.R_BR_forward``), ``/radar/down/adc`` (raw ADC, run
  through the altimeter), ``/truth/odometry``, ``/sar/window`` ...;
- field logs (ROS 1 ``.bag``, or ROS 2 bags without our ``/imu``): ti_mmwave_rospkg point clouds
  and sensor_msgs/Imu, with the YAML field map of :mod:`harness.logs.fieldlog`.

Per radar scan it runs :func:`uavsar.ego_velocity.estimate_ego_velocity` (radar frame), rotates
the result into body FRD (``v_B = R_BR v_R``, lever arm removed by the flow integrator) and forms
the flow sent to the autopilot (:class:`uavsar.flow.FlowIntegrator` over the recorded gyro); the
down radar's ADC, when logged, goes through :class:`uavsar.altimeter.AltitudeTracker` into a
range measurement. Both feed an EKF stepped by every recorded IMU sample:

- ``ekf="embedded"``: :class:`harness.autopilots.embedded.ekf.Ekf` (any object with the
  :class:`ReplayEkf` protocol can be passed as ``ekf``).
- ``ekf="px4"``: PX4 SITL's ekf2: the log's IMU as HIL_SENSOR in lockstep with its logged flow and
  range (:mod:`harness.replay.px4`); :class:`Px4ReplayUnavailable` without PX4.

Without a range (a field log with point clouds only) the flow is formed at a *nominal* distance
``ReplayConfig.nominal_distance_m``, and the same distance goes to the EKF with it, so the EKF
recovers exactly the radar's body velocity ``v = d * flow_rate``: the distance cancels.

Where the log has ground truth the result compares radar velocity, EKF velocity and position,
and altitude with it.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from harness.autopilots.embedded.consistency import fusion_summary
from harness.logs.schema import AdcRecord
from harness.replay.figures import err_stats, interp_truth, odometry_figures
from harness.replay.inputs import (
    Aiding,
    EkfBackend,
    ImuNoise,
    Px4ReplayUnavailable,
    ReplayConfig,
    ReplayError,
    ReplayInputs,
    imu_noise_from_still,
    is_our_log,
    load_inputs,
)
from harness.replay.px4 import Px4ReplayConfig, replay_px4
from uavsar.ego_velocity import (
    BEST_SOLVER,
    EgoSolver,
    EgoVelocityParams,
    estimate_ego_velocity,
    radar_velocity_measurement,
)
from uavsar.measurements import RangeMeasurement

log = logging.getLogger(__name__)


__all__ = ["ImuNoise", "ReplayEkf", "imu_noise_from_still", "make_embedded_ekf", "replay", "resolve_aiding", "run_replay"]


@runtime_checkable
class ReplayEkf(Protocol):
    """What replay needs of an EKF (``harness.autopilots.embedded.ekf.Ekf`` has it).

    ``predict`` takes body-FRD rates [rad/s] and specific force [m/s^2]; ``fuse_*`` return an
    object with ``status`` (an Enum whose value names the outcome); ``snapshot()`` one with
    ``t_s``, ``p_N`` (3,), ``v_N`` (3,), ``q_NB`` (4, x y z w).
    """

    def predict(self, t_s: float, gyro_B_rad_s: np.ndarray, accel_B_m_s2: np.ndarray) -> None: ...
    def fuse_flow(self, meas) -> Any: ...
    def fuse_range(self, meas: RangeMeasurement) -> Any: ...
    def snapshot(self) -> Any: ...


# ----------------------------------------------------------------------------------- EKF
GYRO_NOISE_FLOOR_RAD_S_RT_HZ = 1.0e-3
"""Lowest gyro noise density the replay's EKF is given [rad/s/sqrt(Hz)]. A still second measures
the sensor's white noise only (an ADIS16448: 2e-4, its datasheet's 0.66 deg/sqrt(h)); in motion a
MEMS gyro adds g-sensitivity, scale-factor and misalignment errors and the 200 Hz strapdown its
coning error, together a few 1e-3 of the rate: PX4's EKF2_GYR_NOISE default is 1.5e-2 rad/s
(a per-sample figure at ekf2's 100 Hz, 1.5e-3 as a density). The floor is that class of figure,
below ekf2's."""
ACCEL_NOISE_FLOOR_M_S2_RT_HZ = 1.0e-2
"""Lowest accelerometer noise density [m/s^2/sqrt(Hz)] (the ADIS16448's white noise is 2.3e-3;
in motion vibration, the lever arm between accelerometer and rotation centre and the sampling of
a hand-held or flying rig's jerk dominate; PX4's EKF2_ACC_NOISE 0.35 m/s^2 per sample at 100 Hz is
3.5e-2 as a density). Same reasoning as the gyro floor."""
EXTRINSIC_ROTATION_STD_RAD = math.radians(2.0)
"""The radar-to-IMU rotation's error a hand-eye calibration leaves, about 2 degrees (rio's ego-velocity
estimator models 2 degrees, ``model_noise_offset_deg``): a velocity of the radar of speed ``|v|``
is then wrong by ``|v| sin(2 deg)`` across it, the EKF's ``radar_velocity_noise_rel``."""
def resolve_aiding(inp: ReplayInputs, cfg: ReplayConfig) -> Aiding:
    """``cfg.aiding``, or by default VELOCITY where the log has no down-looking range, else FLOW."""
    if cfg.aiding is not None:
        return cfg.aiding
    return Aiding.FLOW if inp.adc else Aiding.VELOCITY


def velocity_ekf_params(inp: ReplayInputs, cfg: ReplayConfig, base=None, doppler_resolution_m_s: float | None = None):
    """EKF parameters for radar-velocity aiding on ``inp``: the radar mount from the log, alignment
    over ``cfg.align_s`` with the gyro bias, the IMU noise estimated there and floored
    (:data:`GYRO_NOISE_FLOOR_RAD_S_RT_HZ`, :data:`ACCEL_NOISE_FLOOR_M_S2_RT_HZ`); the radar's noise
    floor one Doppler bin of the solver (``doppler_resolution_m_s``, None: the replay's solver
    parameters; a bin's quantisation is common to every detection of a scan, so no fit averages it
    away) and the relative term :data:`EXTRINSIC_ROTATION_STD_RAD`. Returns ``(params, ImuNoise)``."""
    from dataclasses import replace

    from harness.autopilots.embedded.ekf import EkfParams, radar_extrinsics

    noise = imu_noise_from_still(inp.imu_t_s, inp.gyro_B_rad_s, inp.accel_B_m_s2, cfg.align_s)
    if doppler_resolution_m_s is None:
        doppler_resolution_m_s = _resolve(inp, cfg).ego_params.doppler_resolution_m_s
    params = replace(
        base if base is not None else EkfParams(),
        **radar_extrinsics(inp.p_BR_B_m, inp.R_BR),
        align_duration_s=cfg.align_s, align_gyro_bias=True,
        gyro_noise_rad_s_rt_hz=max(noise.gyro_rad_s_rt_hz, GYRO_NOISE_FLOOR_RAD_S_RT_HZ),
        accel_noise_m_s2_rt_hz=max(noise.accel_m_s2_rt_hz, ACCEL_NOISE_FLOOR_M_S2_RT_HZ),
        radar_velocity_noise_m_s=float(doppler_resolution_m_s),
        radar_velocity_noise_rel=math.sin(EXTRINSIC_ROTATION_STD_RAD),
    )
    return params, noise


def _backend(ekf: EkfBackend | str) -> EkfBackend:
    try:
        return EkfBackend(getattr(ekf, "value", ekf))
    except ValueError:
        raise ReplayError(f"unknown ekf {ekf!r}; use one of {[b.value for b in EkfBackend]}") from None


def _make_ekf(ekf: EkfBackend | str | ReplayEkf, px4_path, cfg: ReplayConfig,
              inp: ReplayInputs | None = None) -> tuple[ReplayEkf, str]:
    if not isinstance(ekf, (str, EkfBackend)):
        if not isinstance(ekf, ReplayEkf):
            raise ReplayError(f"ekf object {type(ekf).__name__} lacks predict / fuse_flow / fuse_range / snapshot")
        return ekf, type(ekf).__name__
    backend = _backend(ekf)
    if backend is EkfBackend.PX4:
        raise ReplayError("ekf='px4' is replayed by replay() itself (harness.replay.px4), not stepped here")
    return make_embedded_ekf(cfg, inp=inp), backend.value


def make_embedded_ekf(cfg: ReplayConfig = ReplayConfig(), source: str = "flight_log", inp: ReplayInputs | None = None):
    """A fresh :class:`harness.autopilots.embedded.ekf.Ekf` as ``uavsar fly`` builds it: the range finder at
    the down radar's mount (``MOUNT_DOWN.p_BR_B``) and the landed height of the vehicle at rest
    (``VehicleParams.rest_height_m``); ``cfg.ekf_params`` overrides. Given the inputs and radar-velocity
    aiding (:func:`resolve_aiding`), the parameters are :func:`velocity_ekf_params` on top of those."""
    from harness.autopilots.embedded.ekf import Ekf, EkfParams
    from harness.world.frames import MOUNT_DOWN
    from harness.world.vehicle import VehicleParams

    if inp is not None:
        source = inp.source
    if cfg.ekf_params is not None:
        return Ekf(cfg.ekf_params, p0_N=np.zeros(3))
    ours = source == "flight_log"
    h0 = VehicleParams().rest_height_m
    base = EkfParams(range_pos_B_m=tuple(float(x) for x in MOUNT_DOWN.p_BR_B), landed_height_m=h0) if ours else EkfParams()
    p0 = np.array([0.0, 0.0, -h0]) if ours else np.zeros(3)  # our logs start on the feet
    if inp is not None and resolve_aiding(inp, cfg) is Aiding.VELOCITY:
        base, _ = velocity_ekf_params(inp, cfg, base)
    return Ekf(base, p0_N=p0)


def _find_px4_or_raise(px4_path):
    """The PX4 install for ``--ekf px4``, or Px4ReplayUnavailable saying exactly what is missing."""
    try:
        from harness.autopilots.px4.discover import Px4Install, find_px4

        return px4_path if isinstance(px4_path, Px4Install) else find_px4(px4_path)
    except ImportError as e:
        raise Px4ReplayUnavailable(f"--ekf px4 needs the PX4 bridge (harness.autopilots.px4): {e}") from None
    except Exception as e:  # noqa: BLE001 - Px4NotFound and version errors carry their own message
        raise Px4ReplayUnavailable(f"--ekf px4: no usable PX4 SITL ({type(e).__name__}: {e}); "
                                   "pass --px4 PATH or use --ekf embedded") from None


def _replay_px4(log_path: Path, px4_path, cfg: ReplayConfig, px4_config=None) -> dict:
    """``ekf="px4"``: our flight logs stream their IMU, flow and range through PX4 SITL's ekf2 in
    lockstep (:func:`harness.replay.px4.replay_px4`); field logs their IMU, barometer and the radar
    as external-vision velocity, beside the embedded EKF on the same scans
    (:func:`harness.replay.px4_field.replay_field_px4`, :func:`_replay_field_px4`)."""
    log_path = Path(log_path)
    if not log_path.exists():
        raise ReplayError(f"no such log: {log_path}")
    if not is_our_log(log_path) or not _has_our_imu(log_path):
        return _replay_field_px4(log_path, px4_path, cfg, px4_config)
    install = _find_px4_or_raise(px4_path)
    res = replay_px4(log_path, install, px4_config or Px4ReplayConfig(), cfg.score_window_s)
    return {"source": "flight_log", **res}


def _has_our_imu(path: Path) -> bool:
    """An MCAP / ROS 2 bag with our ``/imu`` (else it is a field log read with a field map)."""
    import warnings

    from harness.logs.reader import FlightLogReader, LogWarning
    from harness.logs.schema import Topic

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        return Topic.IMU.value in FlightLogReader(path).topics


def _replay_embedded(inp: ReplayInputs, cfg: ReplayConfig) -> tuple[ReplayInputs, dict]:
    """The embedded EKF on ``inp`` as ``replay(ekf="embedded")`` runs it (the trigger lag calibrated
    first where it applies); returns the inputs with that lag and the result."""
    if cfg.scan_trigger_lag is None and inp.trigger_t_s is not None and resolve_aiding(inp, cfg) is Aiding.VELOCITY:
        inp = calibrate_trigger_lag(inp, cfg)
    return inp, run_replay(inp, make_embedded_ekf(cfg, inp=inp), cfg)


def _replay_field_px4(log_path: Path, px4_path, cfg: ReplayConfig, px4_config=None) -> dict:
    """A field log through ekf2: the log is read and its IMU checked for the lockstep first (bad
    input is refused whether PX4 is there or not), then PX4 is found, the embedded replay runs (it
    calibrates the scan-to-trigger lag and estimates every scan's velocity, which ekf2 then gets
    unchanged), then PX4. The result is ekf2's, with the embedded EKF's beside it (``embedded``,
    ``comparison``)."""
    from harness.replay.px4_field import imu_step_clock, replay_field_px4

    inp = load_inputs(log_path, cfg)
    if inp.source != "field_log":
        raise ReplayError(f"{log_path}: not a field log")
    if resolve_aiding(inp, cfg) is not Aiding.VELOCITY:
        raise Px4ReplayUnavailable(f"--ekf px4 on a field log sends the radar's velocity as ekf2 external vision; "
                                   f"--aiding {cfg.aiding.value} needs a down range the log does not have: use --aiding velocity")
    imu_step_clock(inp.field_run.imu_t_s, inp.field_run.log.imu.stamp_s, log_path.name)
    install = _find_px4_or_raise(px4_path)
    inp, emb = _replay_embedded(inp, cfg)
    for line in inp.issues.get("messages", []):
        log.warning("%s: %s", log_path.name, line)
    return replay_field_px4(inp, emb, install, px4_config, cfg.align_s, log_path.name)


@dataclass(frozen=True)
class _Resolved:
    solver: EgoSolver
    ego_params: EgoVelocityParams
    use_height: bool
    use_prior: bool
    landed_at_start: bool
    landed_from_range: bool


def _resolve(inp: ReplayInputs, cfg: ReplayConfig) -> _Resolved:
    """The settings a replay of ``inp`` uses (our logs: the flight's; field logs: the paper's)."""
    ours = inp.source == "flight_log"
    if ours:
        from harness.world.sim import SimConfig
        from uavsar.radar_config import iwr1843

        solver = cfg.solver or EgoSolver(SimConfig().ego_solver)
        params = cfg.ego_params or EgoVelocityParams(doppler_resolution_m_s=iwr1843().velocity_resolution_m_s)
    else:
        solver, params = cfg.solver or BEST_SOLVER, cfg.ego_params or EgoVelocityParams()
    landed0 = ours if cfg.landed_at_start is None else cfg.landed_at_start
    from_range = (ours and bool(inp.adc)) if cfg.landed_from_range is None else (cfg.landed_from_range and bool(inp.adc))
    return _Resolved(solver, params, use_height=bool(inp.adc), use_prior=ours, landed_at_start=landed0,
                     landed_from_range=from_range)


def _status(res) -> str:
    s = getattr(res, "status", res)
    return str(getattr(s, "value", s))


# ----------------------------------------------------------------------------------- core
def _radar_for(rec: AdcRecord):
    from uavsar.radar_config import RadarPreset, preset

    for p in RadarPreset:
        cfg = preset(p)
        if rec.radar_name.lower() in (p.value, cfg.name.lower()):
            return cfg
    raise ReplayError(f"ADC of radar {rec.radar_name!r}: no matching preset ({[p.value for p in RadarPreset]})")


def _altitudes(adc: tuple[AdcRecord, ...]) -> dict | None:
    if not adc:
        return None
    from uavsar.altimeter import AltitudeTracker

    tracker = AltitudeTracker(_radar_for(adc[0]))
    ests = [tracker.update(a.adc_CVS, a.t_s) for a in adc]
    return {"t_s": np.array([e.t_s for e in ests]), "zoom_m": np.array([e.range_m for e in ests]),
            "fft_m": np.array([e.range_fft_m for e in ests]), "estimates": ests}


MOVING_SPEED_M_S = 0.1
"""A scan is of the moving part of a recording when the radar's speed is above this (about four
Doppler bins of the IWR6843 / IWR1843 presets): the consistency figures are taken from the first
to the last such scan, the rig's still start and end left out."""



def consistency(out: dict, inp: ReplayInputs, fusion: dict, aiding: Aiding, valid: np.ndarray,
                v_B: np.ndarray, ekf_v_B: np.ndarray) -> dict:
    """EKF against the radar over the moving part (:data:`MOVING_SPEED_M_S`), where a log has no truth.

    ``prior_rms_m_s``: velocity aiding: RMS per body axis of ``R_BR (h(x^-) - z)``, the EKF's own
    prediction of the radar's velocity (lever arm included, at the scan's validity time, before the
    scan is fused) less the radar's, over the tested scans (the acceptance figure); ``snapshot_rms_m_s``:
    RMS per body axis of the EKF's body velocity when the scan arrives less the radar's body velocity
    (lever arm not removed, and the radar's velocity is of its validity time, a scan's latency earlier).
    ``nan_free``: no NaN in the EKF's trajectory."""
    t = inp.scan_t_s
    speed = np.linalg.norm(np.where(valid[:, None], v_B, 0.0), axis=1)
    fast = np.flatnonzero(valid & (speed > MOVING_SPEED_M_S))
    res: dict = {"moving_speed_m_s": MOVING_SPEED_M_S,
                 "nan_free": bool(np.all(np.isfinite(np.array(out["ekf"]["p_N_m"], float)))
                                  and np.all(np.isfinite(np.array(out["ekf"]["v_N_m_s"], float))))}
    if fast.size == 0:
        res["moving_window_s"] = []
        return res
    t0, t1 = float(t[fast[0]]), float(t[fast[-1]])
    res["moving_window_s"] = [t0, t1]
    mov = valid & (t >= t0) & (t <= t1)
    if ekf_v_B.shape[0] == t.size:
        d = ekf_v_B[mov] - v_B[mov]
        res["snapshot_rms_m_s"] = {ax: float(np.sqrt(np.nanmean(d[:, i] ** 2))) for i, ax in enumerate("xyz")}
    rv = fusion.get("radar_velocity")
    if aiding is Aiding.VELOCITY and rv:
        ft = np.array(rv["t_s"], float)
        status = np.array(rv["status"])
        ok = np.isin(status, ["fused", "rejected_gate"]) & (ft >= t0 - 0.1) & (ft <= t1 + 0.1)
        y = np.array([v if len(v) == 3 else [np.nan] * 3 for v in rv["innovation"]], float).reshape(-1, 3)
        d = -(y[ok] @ np.asarray(inp.R_BR, float).T)
        res["prior_rms_m_s"] = {ax: float(np.sqrt(np.mean(d[:, i] ** 2))) if d.size else float("nan")
                                for i, ax in enumerate("xyz")}
        res["prior_n"] = int(ok.sum())
    return res


def _parameters(ekf, inp: ReplayInputs, cfg: ReplayConfig, rs, aiding: Aiding) -> dict:
    """What the replay ran with: the aiding, the solver, the EKF's parameters, the IMU noise the
    alignment second measured (velocity aiding)."""
    from dataclasses import asdict, is_dataclass

    par: dict = {"aiding": aiding.value, "solver": rs.solver.value, "ego_velocity": asdict(rs.ego_params),
                 "R_BR": np.asarray(inp.R_BR).tolist(), "p_BR_B_m": np.asarray(inp.p_BR_B_m).tolist(),
                 "scan_time": (f"trigger - {inp.trigger_lag} + half exposure" if inp.scan_valid_t_s is not None
                               else "arrival"),
                 "trigger_lag": inp.trigger_lag, "trigger_lag_nis_median": inp.trigger_lag_nis}
    ep = getattr(ekf, "params", None)
    if is_dataclass(ep):
        par["ekf"] = asdict(ep)
    if aiding is Aiding.VELOCITY:
        par["imu_still"] = asdict(imu_noise_from_still(inp.imu_t_s, inp.gyro_B_rad_s, inp.accel_B_m_s2, cfg.align_s))
    return par


TRIGGER_LAGS = (0, 1, 2)
"""Candidate scan-to-trigger lags of :func:`calibrate_trigger_lag` (a radar pipeline holds a frame or two)."""


def calibrate_trigger_lag(inp: ReplayInputs, cfg: ReplayConfig) -> ReplayInputs:
    """Which trigger a scan belongs to: replay with each of :data:`TRIGGER_LAGS` and keep the lag
    whose radar-velocity updates have the least median NIS (a wrong lag shifts the radar a scan
    period against the IMU, and during motion the innovations grow with the acceleration times the
    shift). A discrete temporal calibration, made on the log itself as rio's filter makes its
    continuous one; the figures of every candidate go into the result (``trigger_lag_nis``)."""
    from dataclasses import replace

    from harness.replay.inputs import scan_validity_times

    scores: dict[int, float] = {}
    best = None
    for lag in TRIGGER_LAGS:
        cand = replace(inp, trigger_lag=lag, scan_valid_t_s=scan_validity_times(
            inp.scan_t_s, inp.trigger_t_s, inp.radar_frame_s, inp.radar_rate_hz, lag))
        res = run_replay(cand, make_embedded_ekf(cfg, inp=cand), cfg)
        f = res["fusion"].get("radar_velocity", {})
        scores[lag] = float(f.get("nis_median", float("nan")))
        if math.isfinite(scores[lag]) and (best is None or scores[lag] < scores[best[0]]):
            best = (lag, cand)
    chosen = best[1] if best is not None else inp
    return replace(chosen, trigger_lag_nis=scores)


def run_replay(inp: ReplayInputs, ekf: ReplayEkf, cfg: ReplayConfig = ReplayConfig()) -> dict:
    """Run the estimators and the EKF over ``inp``; return the result dict (see :func:`replay`)."""
    from uavsar.flow import FlowIntegrator, range_measurement

    if inp.imu_t_s.size < 2:
        raise ReplayError(f"{inp.imu_t_s.size} IMU samples: nothing to integrate")
    if inp.scan_t_s.size == 0:
        raise ReplayError("no radar scans in the log")
    rng = np.random.default_rng(cfg.seed)
    rs = _resolve(inp, cfg)
    aiding = resolve_aiding(inp, cfg)
    if aiding is Aiding.VELOCITY and not hasattr(ekf, "fuse_radar_velocity"):
        raise ReplayError(f"aiding velocity: ekf {type(ekf).__name__} has no fuse_radar_velocity; use aiding flow")
    scan_valid_t = inp.scan_t_s if inp.scan_valid_t_s is None else np.asarray(inp.scan_valid_t_s, float)
    fusion: dict[str, dict[str, list]] = {}

    def record(res) -> None:
        name = getattr(res, "sensor", "flow")
        f = fusion.setdefault(name, {"t_s": [], "status": [], "innovation": [], "innovation_var": [], "nis": []})
        f["t_s"].append(float(getattr(res, "t_s", float("nan"))))
        f["status"].append(_status(res))
        f["innovation"].append(np.asarray(getattr(res, "innovation", []), float).tolist())
        f["innovation_var"].append(np.asarray(getattr(res, "innovation_var", []), float).tolist())
        f["nis"].append(float(getattr(res, "nis", float("nan"))))
    alt = _altitudes(inp.adc)
    ranges: list[RangeMeasurement] = [range_measurement(e) for e in alt["estimates"]] if alt else []
    flow_int = FlowIntegrator(R_BR=inp.R_BR, p_BR_B_m=inp.p_BR_B_m, max_distance_m=1e3)

    # events: radar scans and range measurements, merged with the IMU stream by time
    ev_t = np.concatenate([inp.scan_t_s, [r.t_s for r in ranges]]) if ranges else inp.scan_t_s.copy()
    ev_kind = np.concatenate([np.zeros(inp.scan_t_s.size, int), np.ones(len(ranges), int)])
    ev_idx = np.concatenate([np.arange(inp.scan_t_s.size), np.arange(len(ranges))])
    order = np.lexsort((-ev_kind, ev_t))  # by time; a range before a scan at equal t
    imu_end = np.searchsorted(inp.imu_t_s, ev_t[order], side="right")  # IMU samples up to each event

    if hasattr(ekf, "set_landed"):
        ekf.set_landed(rs.landed_at_start)
    n_scan = inp.scan_t_s.size
    v_R = np.full((n_scan, 3), np.nan)
    v_B = np.full((n_scan, 3), np.nan)
    cov_R = np.full((n_scan, 3, 3), np.nan)
    quality = np.full(n_scan, np.nan)
    valid = np.zeros(n_scan, bool)
    inlier_ratio = np.full(n_scan, np.nan)
    n_points = np.zeros(n_scan, int)
    reasons: Counter = Counter()
    ekf_t, ekf_p, ekf_v, ekf_q = [], [], [], []
    bias_g, bias_a, bias_g_std, bias_a_std = [], [], [], []
    flow_status: Counter = Counter()
    range_status: Counter = Counter()
    last_range: RangeMeasurement | None = None
    last_valid_range_t = -math.inf
    prior: np.ndarray | None = None
    prior_t = -math.inf
    from harness.world.frames import MOUNT_DOWN, MOUNT_FORWARD, mounted_height_m

    i_imu = 0
    for k, ei in enumerate(order):
        j = imu_end[k]
        if j > i_imu:
            flow_int.add_gyro(inp.imu_t_s[i_imu:j], inp.gyro_B_rad_s[i_imu:j])
            for m in range(i_imu, j):  # the EKF is a stateful filter stepped per IMU sample
                ekf.predict(float(inp.imu_t_s[m]), inp.gyro_B_rad_s[m], inp.accel_B_m_s2[m])
            i_imu = j
        t = float(ev_t[ei])
        if ev_kind[ei] == 1:
            last_range = ranges[ev_idx[ei]]
            if last_range.valid:
                last_valid_range_t = last_range.t_s
            res = ekf.fuse_range(last_range)
            range_status[_status(res)] += 1
            record(res)
            continue
        s = ev_idx[ei]
        pts = inp.scans_N5[s]
        n_points[s] = pts.shape[0]
        h_radar = None
        if rs.use_height and last_range is not None and last_range.valid and t - last_range.t_s < 0.5:
            # as in flight: the front radar's height from the down radar's range, level attitude
            h_radar = mounted_height_m(last_range.distance_m, np.eye(3), MOUNT_DOWN, MOUNT_FORWARD)
        use_prior = rs.use_prior and prior is not None and t - prior_t <= 0.5
        est = estimate_ego_velocity(pts, rs.solver, rs.ego_params, rng, radar_height_m=h_radar,
                                    prior_v_R_m_s=prior if use_prior else None)
        if est.valid:
            prior, prior_t = np.asarray(est.v_R_m_s, float), t
        reasons[est.reason.split(":")[0] or "ok"] += 1
        inlier_ratio[s] = est.inlier_ratio if est.n_inliers or est.valid else np.nan
        if est.valid:
            valid[s] = True
            v_R[s] = est.v_R_m_s
            v_B[s] = inp.R_BR @ est.v_R_m_s
            cov_R[s] = est.covariance
            quality[s] = est.quality
        if last_range is not None and last_range.valid and t - last_range.t_s < 0.5:
            dist: Any = last_range
        elif ranges:
            dist = float("nan")  # a range is logged but none valid now: the flow is invalid, as in flight
        else:
            dist = cfg.nominal_distance_m
        flow = flow_int.emit(t, est, dist)
        if aiding is Aiding.FLOW:
            res = ekf.fuse_flow(flow)
            flow_status[_status(res)] += 1
        else:
            res = ekf.fuse_radar_velocity(radar_velocity_measurement(float(scan_valid_t[s]), est))
        record(res)
        if hasattr(ekf, "set_landed"):
            # zero-velocity updates: the radar sees the rig at rest -> the EKF's on-ground fusion
            # (flow only: a radar velocity of zero is itself the measurement, fusing it twice would
            # make the filter twice as sure)
            landed = bool(cfg.zero_velocity_updates and aiding is Aiding.FLOW and est.valid and est.zero_velocity)
            if rs.landed_from_range and t - last_valid_range_t > cfg.landed_range_gap_s:
                landed = True  # no floor echo beyond the minimum range: on its feet
            ekf.set_landed(landed)
        snap = ekf.snapshot()
        ekf_t.append(t)
        ekf_p.append(np.asarray(snap.p_N, float))
        ekf_v.append(np.asarray(snap.v_N, float))
        ekf_q.append(np.asarray(snap.q_NB, float))
        if hasattr(snap, "gyro_bias_B_rad_s") and hasattr(snap, "P"):
            Pd = np.sqrt(np.maximum(np.diag(np.asarray(snap.P, float))[9:15], 0.0))
            bias_g.append(np.asarray(snap.gyro_bias_B_rad_s, float))
            bias_a.append(np.asarray(snap.accel_bias_B_m_s2, float))
            bias_g_std.append(Pd[:3])
            bias_a_std.append(Pd[3:])
    # the rest of the IMU
    for m in range(i_imu, inp.imu_t_s.size):
        ekf.predict(float(inp.imu_t_s[m]), inp.gyro_B_rad_s[m], inp.accel_B_m_s2[m])

    ekf_t_a = np.array(ekf_t)
    ekf_p_a, ekf_v_a, ekf_q_a = np.array(ekf_p), np.array(ekf_v), np.array(ekf_q)
    from scipy.spatial.transform import Rotation

    ekf_v_B = Rotation.from_quat(ekf_q_a).inv().apply(ekf_v_a) if len(ekf_q_a) else np.zeros((0, 3))
    ir = inlier_ratio[np.isfinite(inlier_ratio)]
    out: dict = {
        "source": inp.source,
        "n_imu": int(inp.imu_t_s.size),
        "n_scans": int(n_scan),
        "duration_s": float(max(inp.imu_t_s[-1], inp.scan_t_s[-1]) - min(inp.imu_t_s[0], inp.scan_t_s[0])),
        "issues": inp.issues,
        "velocity": {
            "t_s": inp.scan_t_s.tolist(), "v_B_radar_m_s": v_B.tolist(), "v_R_radar_m_s": v_R.tolist(),
            "cov_R_radar_m2_s2": cov_R.tolist(), "quality": quality.tolist(),
            "valid": valid.tolist(), "inlier_ratio": inlier_ratio.tolist(), "n_points": n_points.tolist(),
            "v_B_ekf_m_s": ekf_v_B.tolist(), "reasons": dict(reasons),
        },
        "inlier_ratio_stats": {"n": int(ir.size), "mean": float(ir.mean()) if ir.size else float("nan"),
                               "median": float(np.median(ir)) if ir.size else float("nan"),
                               "p10": float(np.percentile(ir, 10)) if ir.size else float("nan")},
        "valid_fraction": float(valid.mean()),
        "ekf": {"t_s": ekf_t_a.tolist(), "p_N_m": ekf_p_a.tolist(), "v_N_m_s": ekf_v_a.tolist(),
                "flow_status": dict(flow_status), "range_status": dict(range_status)},
        "aiding": aiding.value,
    }
    out["velocity"]["t_valid_s"] = scan_valid_t.tolist()
    if bias_g:
        out["ekf"]["gyro_bias_B_rad_s"] = np.array(bias_g).tolist()
        out["ekf"]["gyro_bias_std_rad_s"] = np.array(bias_g_std).tolist()
        out["ekf"]["accel_bias_B_m_s2"] = np.array(bias_a).tolist()
        out["ekf"]["accel_bias_std_m_s2"] = np.array(bias_a_std).tolist()
    out["fusion"] = fusion_summary(fusion, valid if aiding is Aiding.VELOCITY else None)
    out["fusion_timeline"] = fusion
    out["consistency"] = consistency(out, inp, fusion, aiding, valid, v_B, ekf_v_B)
    out["parameters"] = _parameters(ekf, inp, cfg, rs, aiding)
    if inp.truth is not None and inp.truth["t_s"].size:
        tr = interp_truth(inp.truth, inp.scan_t_s)
        ok = tr["inside"]
        err = np.where(ok[:, None], v_B - tr["v_B"], np.nan)
        e_ekf_v = np.where(ok[:, None], ekf_v_a - tr["v_N"], np.nan)
        e_ekf_p = np.where(ok[:, None], ekf_p_a - tr["p_N"], np.nan)
        out["velocity"]["v_B_truth_m_s"] = np.where(ok[:, None], tr["v_B"], np.nan).tolist()
        out["velocity_error_stats"] = {ax: err_stats(err[:, i]) for i, ax in enumerate("xyz")}
        out["velocity_error_stats"]["norm"] = err_stats(np.linalg.norm(err, axis=1))
        out["odometry_errors"] = {
            "velocity_N": {ax: err_stats(e_ekf_v[:, i]) for i, ax in enumerate("xyz")},
            "position_N": {ax: err_stats(e_ekf_p[:, i]) for i, ax in enumerate("xyz")},
            "horizontal_position_final_m": float(np.linalg.norm(e_ekf_p[ok][-1, :2])) if ok.any() else float("nan"),
        }
        out["ekf"]["p_N_truth_m"] = tr["p_N"].tolist()
        out["odometry"] = odometry_figures(ekf_t_a, ekf_p_a, ekf_v_a, inp.truth, cfg.score_window_s)
    if alt is not None:
        a = {"t_s": alt["t_s"].tolist(), "zoom_m": alt["zoom_m"].tolist(), "fft_m": alt["fft_m"].tolist(),
             "valid_fraction": float(np.mean([e.valid for e in alt["estimates"]]))}
        if inp.truth is not None and inp.truth["t_s"].size:
            tr = interp_truth(inp.truth, alt["t_s"])
            from harness.world.frames import MOUNT_DOWN

            # the range along the down radar's boresight to a flat floor at NED z = 0
            axis_N = np.einsum("kij,j->ki", tr["R_NB"], MOUNT_DOWN.R_BR[:, 0])
            p_R = tr["p_N"] + np.einsum("kij,j->ki", tr["R_NB"], MOUNT_DOWN.p_BR_B)
            truth_m = np.where(tr["inside"] & (axis_N[:, 2] > 0.1), -p_R[:, 2] / np.maximum(axis_N[:, 2], 0.1), np.nan)
            a["truth_m"] = truth_m.tolist()
            a["table_ii"] = {"fft": err_stats(alt["fft_m"] - truth_m), "zoom": err_stats(alt["zoom_m"] - truth_m)}
        out["altitude"] = a
    if inp.sar_windows:
        out["sar"] = {"t_s": [w.t_s for w in inp.sar_windows], "accepted": [w.accepted for w in inp.sar_windows],
                      "reason": [w.reason for w in inp.sar_windows],
                      "accepted_fraction": float(np.mean([w.accepted for w in inp.sar_windows]))}
    if inp.sar_points and inp.truth_points:
        from scipy.spatial import cKDTree

        truth_pts = np.vstack([p.points_N5[:, :3] for p in inp.truth_points])
        pred = np.vstack([p.points_N5[:, :3] for p in inp.sar_points])
        dist, _ = cKDTree(truth_pts).query(pred)
        out["point_cloud"] = {"error_m": dist.tolist(), "table_iii": err_stats(dist)}
    return out


def replay(
    log_path: str | Path,
    ekf: EkfBackend | str | ReplayEkf = EkfBackend.EMBEDDED,
    px4_path: str | Path | None = None,
    config: ReplayConfig | str | Path | None = None,
    out: str | Path | None = None,
    px4_config=None,
    force: bool = False,
    radar_log: str | Path | None = None,
) -> dict:
    """Replay a log through the estimators and an EKF; write the report when ``out`` is given.

    Parameters
    ----------
    log_path : our ``.mcap`` / ROS 2 bag, or a field log (ROS 1 ``.bag``, ROS 2 bag).
    ekf : ``"embedded"``, ``"px4"`` or an object with the :class:`ReplayEkf` protocol.
    px4_path : PX4 install for ``ekf="px4"`` (else found as ``harness.autopilots.px4.discover.find_px4`` does).
    config : a :class:`ReplayConfig`, or the path of a field-map YAML (= ``ReplayConfig(field_map=...)``).
    out : report folder (``report.html``, ``report.json``, PNGs), or None for no report.
    px4_config : :class:`harness.replay.px4.Px4ReplayConfig` for ``ekf="px4"`` (instance,
        pre-roll, run folder); None: its defaults (instance 6).
    force : write the report into an ``out`` that holds an earlier one (else `OutputError`,
        raised before the replay starts).
    radar_log : with a PX4 ULog as ``log_path`` (``.ulg``, ``ekf="px4"``): our flight log whose radar
        flow and range go with the ULog's own IMU, barometer and magnetometer through SITL ekf2; the
        ULog's ekf2 estimate is scored beside the new one (``against_flight_ekf2``).

    Returns
    -------
    dict
        JSON-ready: ``velocity`` timeline (radar body velocity, validity, inlier ratio), ``ekf``
        trajectory and fusion counts, ``issues`` (log damage with counts), and where the log has
        them ``velocity_error_stats``, ``odometry_errors``, ``altitude`` (with ``table_ii``),
        ``sar``, ``point_cloud`` (``table_iii``); ``report`` (paths) when ``out`` is given.
        ``ekf="px4"``: ``ekf`` (ekf2's ODOMETRY in log time), ``odometry`` (velocity / altitude
        MAE against the truth), ``odometry_errors`` and ``px4`` (run folder, bridge counts).

    Raises
    ------
    ReplayError, MissingTopicError, LogError
        Unreadable log, missing IMU or radar topic, bad configuration.
    Px4ReplayUnavailable
        ``ekf="px4"`` without a usable PX4 SITL, or on a field log.
    harness.replay.px4.Px4ReplayError
        ``ekf="px4"``: PX4 died, lockstep stalled, or no ODOMETRY came.
    """
    cfg = config if isinstance(config, ReplayConfig) else ReplayConfig(field_map=config)
    if out is not None:
        from harness.outputs.files import prepare_out_dir
        from harness.replay.report import REPORT_FILES

        prepare_out_dir(out, REPORT_FILES, force, what="replay report", create=False)
    is_ulog = str(log_path).lower().endswith(".ulg")
    if is_ulog or radar_log is not None:
        if not (is_ulog and radar_log is not None):
            raise ReplayError(f"{Path(log_path).name}: a PX4 ULog is replayed with the radar of our flight log: "
                              "uavsar replay FLIGHT.ulg --radar FLIGHT.mcap --ekf px4 (and --radar only with a .ulg)")
        if getattr(ekf, "value", ekf) != EkfBackend.PX4.value:
            raise ReplayError(f"{Path(log_path).name}: a ULog is replayed through PX4's ekf2 only (--ekf px4)")
        if not Path(log_path).is_file() or not Path(radar_log).exists():
            raise ReplayError(f"no such log: {log_path if not Path(log_path).is_file() else radar_log}")
        install = _find_px4_or_raise(px4_path)
        result = {"log": str(log_path), "radar_log": str(radar_log), "ekf_backend": EkfBackend.PX4.value,
                  "source": "ulog", **replay_px4(radar_log, install, px4_config or Px4ReplayConfig(), cfg.score_window_s,
                                                 ulog_path=log_path)}
    elif isinstance(ekf, (str, EkfBackend)) and getattr(ekf, "value", ekf) == EkfBackend.PX4.value:
        result = {"log": str(log_path), "ekf_backend": EkfBackend.PX4.value,
                  **_replay_px4(Path(log_path), px4_path, cfg, px4_config)}
    elif isinstance(ekf, (str, EkfBackend)):
        _backend(ekf)  # an unknown name is refused before the log is read
        inp, result = _replay_embedded(load_inputs(log_path, cfg), cfg)
        result = {"log": str(log_path), "ekf_backend": EkfBackend.EMBEDDED.value, **result}
        for line in inp.issues.get("messages", []):
            log.warning("%s: %s", Path(log_path).name, line)
    else:
        inp = load_inputs(log_path, cfg)
        engine, name = _make_ekf(ekf, px4_path, cfg, inp)
        result = run_replay(inp, engine, cfg)
        result = {"log": str(log_path), "ekf_backend": name, **result}
        for line in inp.issues.get("messages", []):
            log.warning("%s: %s", Path(log_path).name, line)
    if out is not None:
        from harness.replay.report import write_report

        result["report"] = {k: str(v) for k, v in write_report(result, out).items()}
    return result
