"""``uavsar estimate altitude|velocity FILE``: run the odometry estimators on a user's own captures.

Altitude (down radar): raw ADC frames in the DCA1000 byte layout (``radar_emulator.dca1000``),
chirp profile from the radar preset or a TI mmWave SDK ``.cfg`` (``uavsar.ticfg``); also an
``.npz``/``.npy`` holding ``adc_CVS`` as ``(C, V, S)`` or ``(F, C, V, S)`` (what ``uavsar emulate``
writes). Every frame goes through one `AltitudeTracker`, frame ``k`` stamped ``k T_frame``.

Velocity (front radar): point clouds in the radar frame (x boresight, y left, z up; radial
velocity positive receding) as

- CSV with a header naming at least ``frame, t_s, x, y, z, v`` (optional ``snr``), one row per
  detection, rows of a frame together, frames in increasing order;
- NPZ with one ``(N, 4 or 5)`` array ``[x, y, z, v, (snr)]`` per frame (keys in natural order,
  e.g. ``frame_0, frame_1, ...``; an optional ``t_s`` array of the frame times);
- a ROS 1/2 bag: a ``sensor_msgs/PointCloud2`` topic with fields x, y, z, velocity (and
  intensity or snr), stamped with the bag's record time from the first scan.

Each function yields one JSON-ready ``dict`` per frame: the file's frame number (the CSV's
``frame`` column, the number ending an NPZ key, the scan's index in a bag, the frame's index in an
ADC capture), the estimate, ``quality``, ``valid``, ``reason``; NaN values come out as ``None``
(JSON ``null``). Bad frames are flagged there, never raised (a cloud with NaN or inf in a
detection is ``not_finite``); a file that cannot be read raises
`harness.logs.captures.CaptureError` naming the file and the place, before the first row when the
damage is in its size or header, at the frame where it is found otherwise. Frames are read one at
a time (`harness.logs.captures`), so memory does not grow with the file.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from harness.logs.captures import CaptureError, radar_from_args, read_adc_frames, read_point_clouds
from harness.outputs.jsonio import jsonable as _jsonable
from radar_emulator.dca1000 import DcaLayout
from uavsar.altimeter import AltimeterParams, AltitudeEstimate, AltitudeTracker
from uavsar.ego_velocity import (
    BEST_SOLVER,
    EgoReason,
    EgoSolver,
    EgoVelocityParams,
    VelocityEstimate,
    estimate_ego_velocity,
    invalid_estimate,
)
from uavsar.radar_config import RadarConfig

__all__ = ["estimate_altitude_file", "estimate_velocity_file"]


def _altitude_row(k: int, est: AltitudeEstimate) -> dict:
    return {
        "frame": k,
        "t_s": est.t_s,
        "range_m": _jsonable(est.range_m),
        "range_fft_m": _jsonable(est.range_fft_m),
        "sigma_m": _jsonable(est.sigma_m),
        "snr_db": _jsonable(est.snr_db),
        "quality": float(est.quality),
        "valid": bool(est.valid),
        "reason": est.reason,
        "n_candidates": int(est.n_candidates),
    }


def estimate_altitude_file(
    path: str | Path,
    radar: str | RadarConfig = "iwr6843-ods",
    cfg: str | Path | None = None,
    *,
    layout: DcaLayout = DcaLayout.NON_INTERLEAVED,
    params: AltimeterParams | None = None,
    initial_range_m: float | None = None,
    frame_period_s: float | None = None,
) -> Iterator[dict]:
    """Altitude of every frame of a capture, through one ground tracker.

    Parameters
    ----------
    path : DCA1000 raw capture (or NPZ/NPY with ``adc_CVS``).
    radar : preset name (``iwr6843-ods``, ``iwr1843``) or a `RadarConfig`.
    cfg : TI mmWave SDK ``.cfg`` whose profileCfg/chirpCfg/frameCfg/channelCfg replace the
        preset's chirp and frame (antenna geometry from the preset when the counts match).
    layout : DCA1000 byte layout.
    params : altimeter settings (window, gates, limits).
    initial_range_m : seed of the tracker's first lock (e.g. the landing-gear height).
    frame_period_s : time between frames; default the profile's frame period.

    Yields
    ------
    dict
        ``frame, t_s, range_m`` (ZoomFFT, slant range to the tracked return [m]),
        ``range_fft_m`` (coarse bin), ``sigma_m, snr_db, quality, valid, reason, n_candidates``.
    """
    cfg_radar = radar_from_args(radar, cfg)
    dt = cfg_radar.frame.frame_period_s if frame_period_s is None else float(frame_period_s)
    if not (math.isfinite(dt) and dt > 0):
        raise CaptureError(f"frame period must be finite and > 0, got {dt!r}")
    frames = read_adc_frames(path, cfg_radar, layout)  # checked now, read frame by frame below
    tracker = AltitudeTracker(cfg_radar, params, initial_range_m=initial_range_m)
    for k, adc_CVS in enumerate(frames):
        yield _altitude_row(k, tracker.update(adc_CVS, k * dt))


def _non_finite(pts: np.ndarray, solver: str) -> VelocityEstimate | None:
    """A flagged no-estimate for a cloud with NaN or inf in any detection, else None.

    The solvers would drop such rows; a sensor that writes NaN is broken there, so the frame is
    flagged (``not_finite``, with the count) rather than estimated from the rest unannounced.
    """
    a = np.asarray(pts)
    if a.ndim != 2 or a.dtype.kind not in "iuf" or a.size == 0:
        return None  # wrong shapes and empty clouds: the solver's own reasons
    bad = ~np.all(np.isfinite(a), axis=1)
    n_bad = int(bad.sum())
    if not n_bad:
        return None
    first = int(np.flatnonzero(bad)[0])
    return invalid_estimate(a.shape[0], EgoReason.NOT_FINITE, solver,
                            f"{n_bad} of {a.shape[0]} detections have NaN or inf (first: detection {first})")


def _velocity_row(k: int, t_s: float, n_points: int, est: VelocityEstimate) -> dict:
    sig = np.sqrt(np.clip(np.diag(est.covariance), 0.0, None)) if est.valid else np.full(3, np.nan)
    v = est.v_R_m_s
    return {
        "frame": k,
        "t_s": _jsonable(t_s),
        "n_points": int(n_points),
        "vx_m_s": _jsonable(v[0]),
        "vy_m_s": _jsonable(v[1]),
        "vz_m_s": _jsonable(v[2]),
        "sigma_vx_m_s": _jsonable(sig[0]),
        "sigma_vy_m_s": _jsonable(sig[1]),
        "sigma_vz_m_s": _jsonable(sig[2]),
        "quality": float(est.quality),
        "valid": bool(est.valid),
        "reason": est.reason,
        "n_inliers": int(est.n_inliers),
        "inlier_ratio": float(est.inlier_ratio),
        "zero_velocity": bool(est.zero_velocity),
        "solver": est.solver,
    }


def estimate_velocity_file(
    path: str | Path,
    radar: str | RadarConfig = "iwr1843",
    topic: str | None = None,
    solver: EgoSolver | str = BEST_SOLVER,
    *,
    params: EgoVelocityParams | None = None,
    seed: int = 0,
) -> Iterator[dict]:
    """Ego-velocity (radar frame) of every point cloud in a file.

    Parameters
    ----------
    path : CSV, NPZ or bag (see `read_point_clouds`).
    radar : preset whose Doppler resolution sets the hover detector
        (``doppler_resolution_m_s = lambda / (2 N_loops T_c,TDM)``) and whose frame period stamps
        NPZ frames without ``t_s``.
    topic : bag topic (default `DEFAULT_BAG_TOPIC`).
    solver : an `EgoSolver` or its name.
    params : solver settings; default the paper's thresholds with the preset's Doppler resolution.
    seed : seeds the robust solvers' sampling (``SeedSequence(seed)``), so a run repeats.

    Yields
    ------
    dict
        ``frame`` (the file's own number, see `read_point_clouds`), ``t_s, n_points, vx_m_s, vy_m_s, vz_m_s`` (radar frame), their 1-sigma,
        ``quality, valid, reason, n_inliers, inlier_ratio, zero_velocity, solver``.
    """
    cfg = radar_from_args(radar)
    try:
        key = EgoSolver(getattr(solver, "value", solver))
    except ValueError:
        raise CaptureError(
            f"unknown solver {solver!r}; known: {', '.join(s.value for s in EgoSolver)}"
        ) from None
    params = params or EgoVelocityParams(doppler_resolution_m_s=cfg.velocity_resolution_m_s)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    for frame, t_s, pts in read_point_clouds(path, topic=topic, frame_period_s=cfg.frame.frame_period_s):
        est = _non_finite(pts, key.value) or estimate_ego_velocity(pts, key, params, rng)
        n = int(pts.shape[0]) if getattr(pts, "ndim", 0) >= 1 else 0
        yield _velocity_row(frame, t_s, n, est)
