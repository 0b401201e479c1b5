"""``uavsar estimate altitude|velocity FILE``: run the odometry estimators on a user's own captures.

Altitude (down radar): raw ADC frames in the DCA1000 byte layout (``radar_emulator.dca1000``),
chirp profile from the radar preset or a TI mmWave SDK ``.cfg`` (``uavsar.ticfg``); also an
``.npz``/``.npy`` holding ``adc_CVS`` as ``(C, V, S)`` or ``(F, C, V, S)`` (what ``uavsar emulate``
writes). Every frame goes through one `AltitudeTracker`, frame ``k`` stamped ``k T_frame``.

Velocity (front radar): point clouds in the radar frame (x boresight, y left, z up; radial
velocity positive receding) as

- CSV with a header naming at least ``frame, t_s, x, y, z, v`` (optional ``snr``), one row per
  detection, rows of a frame together;
- NPZ with one ``(N, 4 or 5)`` array ``[x, y, z, v, (snr)]`` per frame (keys in natural order,
  e.g. ``frame_0, frame_1, ...``; an optional ``t_s`` array of the frame times);
- a ROS 1/2 bag: a ``sensor_msgs/PointCloud2`` topic with fields x, y, z, velocity (and
  intensity or snr), stamped with the bag's record time from the first scan.

Each function yields one JSON-ready ``dict`` per frame: the estimate, ``quality``, ``valid``,
``reason``; NaN values come out as ``None`` (JSON ``null``). Bad frames are flagged there, never
raised; a file that cannot be read at all raises `EstimateInputError` with the reason.
"""

from __future__ import annotations

import csv
import math
import re
import warnings
from pathlib import Path
from typing import Iterator

import numpy as np

from harness.outputs.jsonio import jsonable as _jsonable
from radar_emulator.dca1000 import Dca1000Error, DcaLayout, read_dca1000
from uavsar.altimeter import AltimeterParams, AltitudeEstimate, AltitudeTracker
from uavsar.ego_velocity import (
    BEST_SOLVER,
    EgoSolver,
    EgoVelocityParams,
    VelocityEstimate,
    estimate_ego_velocity,
)
from uavsar.radar_config import RadarConfig, RadarConfigError, preset
from uavsar.ticfg import TiCfgError, load_ti_cfg

__all__ = [
    "EstimateInputError",
    "radar_from_args",
    "read_adc_frames",
    "read_point_clouds",
    "estimate_altitude_file",
    "estimate_velocity_file",
    "DEFAULT_BAG_TOPIC",
]

DEFAULT_BAG_TOPIC = "/ti_mmwave/radar_scan_pcl"
"""The ti_mmwave_rospkg driver's point-cloud topic, used when a bag is given without ``topic``."""

_CSV_REQUIRED = ("frame", "t_s", "x", "y", "z", "v")


class EstimateInputError(ValueError):
    """A capture file that cannot be read (missing, wrong size, wrong columns, unknown radar)."""


def radar_from_args(radar: str | RadarConfig = "iwr6843-ods", cfg: str | Path | None = None) -> RadarConfig:
    """The radar preset by name, with its chirp and frame profile replaced by a TI ``.cfg`` if given."""
    try:
        base = radar if isinstance(radar, RadarConfig) else preset(radar)
        return base if cfg is None else load_ti_cfg(cfg, base=base)
    except (RadarConfigError, TiCfgError) as e:
        raise EstimateInputError(str(e)) from None


# --------------------------------------------------------------------------------------------
# altitude
# --------------------------------------------------------------------------------------------
def read_adc_frames(path: str | Path, radar: RadarConfig, layout: DcaLayout = DcaLayout.NON_INTERLEAVED) -> np.ndarray:
    """ADC frames ``frames_FCVS`` (F, C, V, S) complex64 from a DCA1000 capture or an NPZ/NPY.

    A ``.npz`` must hold ``adc_CVS`` (or a single array); ``.npy`` one array; either
    ``(C, V, S)`` (one frame) or ``(F, C, V, S)``. Anything else is read as a DCA1000 raw
    capture whose frame size is ``radar.adc_shape``. Shape mismatches inside a NumPy file are
    left to the altimeter, which flags the frames ``wrong_shape``.
    """
    p = Path(path)
    if not p.is_file():
        raise EstimateInputError(f"no such capture: {p}")
    if p.suffix.lower() in (".npz", ".npy"):
        try:
            data = np.load(p, allow_pickle=False)
            if isinstance(data, np.lib.npyio.NpzFile):
                keys = list(data.keys())
                key = "adc_CVS" if "adc_CVS" in keys else (keys[0] if len(keys) == 1 else None)
                if key is None:
                    raise EstimateInputError(f"{p.name}: no 'adc_CVS' array (arrays: {keys})")
                data = data[key]
        except (OSError, ValueError) as e:
            raise EstimateInputError(f"{p.name}: cannot read NumPy file: {e}") from None
        a = np.asarray(data)
        if a.ndim == 3:
            a = a[None]
        if a.ndim != 4:
            raise EstimateInputError(f"{p.name}: ADC array must be (C, V, S) or (F, C, V, S), got shape {a.shape}")
        return a
    try:
        return read_dca1000(p, radar, layout)
    except Dca1000Error as e:
        raise EstimateInputError(str(e)) from None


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
    frames = read_adc_frames(path, cfg_radar, layout)
    dt = cfg_radar.frame.frame_period_s if frame_period_s is None else float(frame_period_s)
    if not (math.isfinite(dt) and dt > 0):
        raise EstimateInputError(f"frame period must be finite and > 0, got {dt!r}")
    tracker = AltitudeTracker(cfg_radar, params, initial_range_m=initial_range_m)
    for k in range(frames.shape[0]):
        yield _altitude_row(k, tracker.update(frames[k], k * dt))


# --------------------------------------------------------------------------------------------
# velocity
# --------------------------------------------------------------------------------------------
def _natural_key(name: str) -> tuple:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def _read_csv(p: Path) -> list[tuple[float, np.ndarray]]:
    with p.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise EstimateInputError(f"{p.name}: empty CSV (expected a header {', '.join(_CSV_REQUIRED)}[, snr])")
        names = [h.strip().lower() for h in header]
        missing = [c for c in _CSV_REQUIRED if c not in names]
        if missing:
            raise EstimateInputError(f"{p.name}: CSV lacks columns {missing}; header is {header}")
        cols = [names.index(c) for c in _CSV_REQUIRED] + ([names.index("snr")] if "snr" in names else [])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # empty file body, rows with missing cells: handled below
        table = np.genfromtxt(p, delimiter=",", skip_header=1, usecols=cols, ndmin=2, invalid_raise=False)
    table = np.asarray(table, float).reshape(-1, len(cols))  # non-numeric cells are NaN: flagged downstream
    if not len(table):
        return []
    frame = table[:, 0]
    keys, first = np.unique(np.where(np.isfinite(frame), frame, -1), return_index=True)
    order = np.argsort(first)
    out = []
    for key in keys[order]:
        sel = (np.where(np.isfinite(frame), frame, -1) == key)
        t = table[sel, 1]
        t_s = float(t[np.isfinite(t)][0]) if np.any(np.isfinite(t)) else float("nan")
        out.append((t_s, table[sel, 2:]))
    return out


def _read_npz(p: Path, frame_period_s: float) -> list[tuple[float, np.ndarray]]:
    try:
        data = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise EstimateInputError(f"{p.name}: cannot read NPZ: {e}") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise EstimateInputError(f"{p.name}: expected an NPZ archive of per-frame (N, 4|5) arrays")
    keys = sorted((k for k in data.keys() if k != "t_s"), key=_natural_key)
    t = np.asarray(data["t_s"], float).reshape(-1) if "t_s" in data.keys() else None
    if t is not None and t.size != len(keys):
        raise EstimateInputError(f"{p.name}: t_s has {t.size} entries for {len(keys)} frames")
    return [(float(t[i]) if t is not None else i * frame_period_s, np.asarray(data[k])) for i, k in enumerate(keys)]


def _read_bag(p: Path, topic: str) -> list[tuple[float, np.ndarray]]:
    from rosbags.highlevel import AnyReader

    from radar_emulator.realdata import RealDataError, decode_pointcloud2

    out: list[tuple[float, np.ndarray]] = []
    try:
        with AnyReader([p]) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                topics = sorted({c.topic for c in reader.connections})
                raise EstimateInputError(f"{p.name}: no topic {topic!r}; topics: {topics}")
            for conn, t_ns, raw in reader.messages(connections=conns):
                pts = decode_pointcloud2(reader.deserialize(raw, conn.msgtype))
                names = set(pts.dtype.names or ())
                if not {"x", "y", "z", "velocity"} <= names:
                    raise EstimateInputError(f"{topic}: PointCloud2 lacks x, y, z, velocity (has {sorted(names)})")
                snr = next((k for k in ("snr", "intensity") if k in names), None)
                fields = ["x", "y", "z", "velocity"] + ([snr] if snr else [])
                arr = np.column_stack([pts[k].astype(np.float64) for k in fields]).reshape(-1, len(fields))
                out.append((t_ns * 1e-9, arr))
    except EstimateInputError:
        raise
    except (RealDataError, OSError, ValueError, KeyError) as e:  # rosbags raises its own *Error subclasses of these
        raise EstimateInputError(f"{p.name}: cannot read bag: {e}") from None
    except Exception as e:  # rosbags' reader errors do not share a public base class
        raise EstimateInputError(f"{p.name}: cannot read bag: {type(e).__name__}: {e}") from None
    t0 = out[0][0] if out else 0.0
    return [(t - t0, a) for t, a in out]


def read_point_clouds(
    path: str | Path, *, topic: str | None = None, frame_period_s: float = 0.1
) -> list[tuple[float, np.ndarray]]:
    """Frames ``(t_s, points (N, 4 or 5))`` from a CSV, an NPZ or a ROS bag (see the module doc).

    The format follows the suffix: ``.csv``, ``.npz``; anything else (``.bag``, ``.mcap``, a
    rosbag2 folder) is opened as a bag, reading ``topic`` (default `DEFAULT_BAG_TOPIC`).
    """
    p = Path(path)
    if not p.exists():
        raise EstimateInputError(f"no such point-cloud file: {p}")
    suffix = p.suffix.lower()
    if suffix == ".csv":
        return _read_csv(p)
    if suffix == ".npz":
        return _read_npz(p, frame_period_s)
    return _read_bag(p, topic or DEFAULT_BAG_TOPIC)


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
        ``frame, t_s, n_points, vx_m_s, vy_m_s, vz_m_s`` (radar frame), their 1-sigma,
        ``quality, valid, reason, n_inliers, inlier_ratio, zero_velocity, solver``.
    """
    cfg = radar_from_args(radar)
    try:
        key = EgoSolver(getattr(solver, "value", solver))
    except ValueError:
        raise EstimateInputError(
            f"unknown solver {solver!r}; known: {', '.join(s.value for s in EgoSolver)}"
        ) from None
    params = params or EgoVelocityParams(doppler_resolution_m_s=cfg.velocity_resolution_m_s)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    for k, (t_s, pts) in enumerate(read_point_clouds(path, topic=topic, frame_period_s=cfg.frame.frame_period_s)):
        est = estimate_ego_velocity(pts, key, params, rng)
        n = int(pts.shape[0]) if getattr(pts, "ndim", 0) >= 1 else 0
        yield _velocity_row(k, t_s, n, est)
