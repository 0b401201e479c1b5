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

from harness.logs.schema import AdcRecord
from harness.replay.figures import err_stats, interp_truth, odometry_figures
from harness.replay.inputs import (
    EkfBackend,
    Px4ReplayUnavailable,
    ReplayConfig,
    ReplayError,
    ReplayInputs,
    is_our_log,
    load_inputs,
)
from harness.replay.px4 import Px4ReplayConfig, replay_px4
from uavsar.ego_velocity import BEST_SOLVER, EgoSolver, EgoVelocityParams, estimate_ego_velocity
from uavsar.measurements import RangeMeasurement

log = logging.getLogger(__name__)


__all__ = ["ReplayEkf", "make_embedded_ekf", "replay", "run_replay"]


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
def _make_ekf(ekf: EkfBackend | str | ReplayEkf, px4_path, cfg: ReplayConfig) -> tuple[ReplayEkf, str]:
    if not isinstance(ekf, (str, EkfBackend)):
        if not isinstance(ekf, ReplayEkf):
            raise ReplayError(f"ekf object {type(ekf).__name__} lacks predict / fuse_flow / fuse_range / snapshot")
        return ekf, type(ekf).__name__
    try:
        backend = EkfBackend(getattr(ekf, "value", ekf))
    except ValueError:
        raise ReplayError(f"unknown ekf {ekf!r}; use one of {[b.value for b in EkfBackend]}") from None
    if backend is EkfBackend.PX4:
        raise ReplayError("ekf='px4' is replayed by replay() itself (harness.replay.px4), not stepped here")
    return make_embedded_ekf(cfg), backend.value


def make_embedded_ekf(cfg: ReplayConfig = ReplayConfig(), source: str = "flight_log"):
    """A fresh :class:`harness.autopilots.embedded.ekf.Ekf` as ``uavsar fly`` builds it: the range finder at
    the down radar's mount (``MOUNT_DOWN.p_BR_B``) and the landed height of the vehicle at rest
    (``VehicleParams.rest_height_m``); ``cfg.ekf_params`` overrides."""
    from harness.autopilots.embedded.ekf import Ekf, EkfParams
    from harness.world.frames import MOUNT_DOWN
    from harness.world.vehicle import VehicleParams

    if cfg.ekf_params is not None:
        return Ekf(cfg.ekf_params, p0_N=np.zeros(3))
    if source != "flight_log":
        return Ekf(EkfParams(), p0_N=np.zeros(3))
    h0 = VehicleParams().rest_height_m
    params = EkfParams(range_pos_B_m=tuple(float(x) for x in MOUNT_DOWN.p_BR_B), landed_height_m=h0)
    return Ekf(params, p0_N=np.array([0.0, 0.0, -h0]))  # our logs start on the feet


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
    """``ekf="px4"``: the log's IMU, flow and range streamed through PX4 SITL's ekf2 in lockstep
    (:func:`harness.replay.px4.replay_px4`); our flight logs only (the synthesised
    magnetometer needs the truth attitude)."""
    install = _find_px4_or_raise(px4_path)
    log_path = Path(log_path)
    if not log_path.exists():
        raise ReplayError(f"no such log: {log_path}")
    if not is_our_log(log_path):
        raise Px4ReplayUnavailable(f"--ekf px4 replays our flight logs (.mcap / ROS 2 bag with /imu, /aiding/flow, "
                                   f"/truth/odometry); {log_path} is a field log: use --ekf embedded")
    res = replay_px4(log_path, install, px4_config or Px4ReplayConfig(), cfg.score_window_s)
    return {"source": "flight_log", **res}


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


def run_replay(inp: ReplayInputs, ekf: ReplayEkf, cfg: ReplayConfig = ReplayConfig()) -> dict:
    """Run the estimators and the EKF over ``inp``; return the result dict (see :func:`replay`)."""
    from uavsar.flow import FlowIntegrator, range_measurement

    if inp.imu_t_s.size < 2:
        raise ReplayError(f"{inp.imu_t_s.size} IMU samples: nothing to integrate")
    if inp.scan_t_s.size == 0:
        raise ReplayError("no radar scans in the log")
    rng = np.random.default_rng(cfg.seed)
    rs = _resolve(inp, cfg)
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
    valid = np.zeros(n_scan, bool)
    inlier_ratio = np.full(n_scan, np.nan)
    n_points = np.zeros(n_scan, int)
    reasons: Counter = Counter()
    ekf_t, ekf_p, ekf_v, ekf_q = [], [], [], []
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
            range_status[_status(ekf.fuse_range(last_range))] += 1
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
        if last_range is not None and last_range.valid and t - last_range.t_s < 0.5:
            dist: Any = last_range
        elif ranges:
            dist = float("nan")  # a range is logged but none valid now: the flow is invalid, as in flight
        else:
            dist = cfg.nominal_distance_m
        flow = flow_int.emit(t, est, dist)
        flow_status[_status(ekf.fuse_flow(flow))] += 1
        if hasattr(ekf, "set_landed"):
            # zero-velocity updates: the radar sees the rig at rest -> the EKF's on-ground fusion
            landed = bool(cfg.zero_velocity_updates and est.valid and est.zero_velocity)
            if rs.landed_from_range and t - last_valid_range_t > cfg.landed_range_gap_s:
                landed = True  # no floor echo beyond the minimum range: on its feet
            ekf.set_landed(landed)
        snap = ekf.snapshot()
        ekf_t.append(t)
        ekf_p.append(np.asarray(snap.p_N, float))
        ekf_v.append(np.asarray(snap.v_N, float))
        ekf_q.append(np.asarray(snap.q_NB, float))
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
            "valid": valid.tolist(), "inlier_ratio": inlier_ratio.tolist(), "n_points": n_points.tolist(),
            "v_B_ekf_m_s": ekf_v_B.tolist(), "reasons": dict(reasons),
        },
        "inlier_ratio_stats": {"n": int(ir.size), "mean": float(ir.mean()) if ir.size else float("nan"),
                               "median": float(np.median(ir)) if ir.size else float("nan"),
                               "p10": float(np.percentile(ir, 10)) if ir.size else float("nan")},
        "valid_fraction": float(valid.mean()),
        "ekf": {"t_s": ekf_t_a.tolist(), "p_N_m": ekf_p_a.tolist(), "v_N_m_s": ekf_v_a.tolist(),
                "flow_status": dict(flow_status), "range_status": dict(range_status)},
    }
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
    if isinstance(ekf, (str, EkfBackend)) and getattr(ekf, "value", ekf) == EkfBackend.PX4.value:
        result = {"log": str(log_path), "ekf_backend": EkfBackend.PX4.value,
                  **_replay_px4(Path(log_path), px4_path, cfg, px4_config)}
    else:
        engine, name = _make_ekf(ekf, px4_path, cfg)
        inp = load_inputs(log_path, cfg)
        result = run_replay(inp, engine, cfg)
        result = {"log": str(log_path), "ekf_backend": name, **result}
        for line in inp.issues.get("messages", []):
            log.warning("%s: %s", Path(log_path).name, line)
    if out is not None:
        from harness.replay.report import write_report

        result["report"] = {k: str(v) for k, v in write_report(result, out).items()}
    return result
