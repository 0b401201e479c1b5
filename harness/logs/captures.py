"""Captures users bring, read as frames: raw ADC in the DCA1000 byte layout (or ``.npz``/``.npy``
holding ``adc_CVS``), and point clouds as CSV, NPZ or a ROS bag, with the radar's chirp profile
from a preset or a TI mmWave SDK ``.cfg``.

Point clouds in the radar frame (x boresight, y left, z up; radial
velocity positive receding) as

- CSV with a header naming at least ``frame, t_s, x, y, z, v`` (optional ``snr``), one row per
  detection, rows of a frame together;
- NPZ with one ``(N, 4 or 5)`` array ``[x, y, z, v, (snr)]`` per frame (keys in natural order,
  e.g. ``frame_0, frame_1, ...``; an optional ``t_s`` array of the frame times);
- a ROS 1/2 bag: a ``sensor_msgs/PointCloud2`` topic with fields x, y, z, velocity (and
  intensity or snr), stamped with the bag's record time from the first scan.

A file that cannot be read at all raises `CaptureError` with the reason.
"""

from __future__ import annotations

import csv
import re
import warnings
from pathlib import Path

import numpy as np

from radar_emulator.dca1000 import Dca1000Error, DcaLayout, read_dca1000
from uavsar.radar_config import RadarConfig, RadarConfigError, preset
from uavsar.ticfg import TiCfgError, load_ti_cfg

__all__ = ["CaptureError", "DEFAULT_BAG_TOPIC", "radar_from_args", "read_adc_frames", "read_point_clouds"]


DEFAULT_BAG_TOPIC = "/ti_mmwave/radar_scan_pcl"
"""The ti_mmwave_rospkg driver's point-cloud topic, used when a bag is given without ``topic``."""

_CSV_REQUIRED = ("frame", "t_s", "x", "y", "z", "v")


class CaptureError(ValueError):
    """A capture file that cannot be read (missing, wrong size, wrong columns, unknown radar)."""


def radar_from_args(radar: str | RadarConfig = "iwr6843-ods", cfg: str | Path | None = None) -> RadarConfig:
    """The radar preset by name, with its chirp and frame profile replaced by a TI ``.cfg`` if given."""
    try:
        base = radar if isinstance(radar, RadarConfig) else preset(radar)
        return base if cfg is None else load_ti_cfg(cfg, base=base)
    except (RadarConfigError, TiCfgError) as e:
        raise CaptureError(str(e)) from None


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
        raise CaptureError(f"no such capture: {p}")
    if p.suffix.lower() in (".npz", ".npy"):
        try:
            data = np.load(p, allow_pickle=False)
            if isinstance(data, np.lib.npyio.NpzFile):
                keys = list(data.keys())
                key = "adc_CVS" if "adc_CVS" in keys else (keys[0] if len(keys) == 1 else None)
                if key is None:
                    raise CaptureError(f"{p.name}: no 'adc_CVS' array (arrays: {keys})")
                data = data[key]
        except (OSError, ValueError) as e:
            raise CaptureError(f"{p.name}: cannot read NumPy file: {e}") from None
        a = np.asarray(data)
        if a.ndim == 3:
            a = a[None]
        if a.ndim != 4:
            raise CaptureError(f"{p.name}: ADC array must be (C, V, S) or (F, C, V, S), got shape {a.shape}")
        return a
    try:
        return read_dca1000(p, radar, layout)
    except Dca1000Error as e:
        raise CaptureError(str(e)) from None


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
            raise CaptureError(f"{p.name}: empty CSV (expected a header {', '.join(_CSV_REQUIRED)}[, snr])")
        names = [h.strip().lower() for h in header]
        missing = [c for c in _CSV_REQUIRED if c not in names]
        if missing:
            raise CaptureError(f"{p.name}: CSV lacks columns {missing}; header is {header}")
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
        raise CaptureError(f"{p.name}: cannot read NPZ: {e}") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise CaptureError(f"{p.name}: expected an NPZ archive of per-frame (N, 4|5) arrays")
    keys = sorted((k for k in data.keys() if k != "t_s"), key=_natural_key)
    t = np.asarray(data["t_s"], float).reshape(-1) if "t_s" in data.keys() else None
    if t is not None and t.size != len(keys):
        raise CaptureError(f"{p.name}: t_s has {t.size} entries for {len(keys)} frames")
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
                raise CaptureError(f"{p.name}: no topic {topic!r}; topics: {topics}")
            for conn, t_ns, raw in reader.messages(connections=conns):
                pts = decode_pointcloud2(reader.deserialize(raw, conn.msgtype))
                names = set(pts.dtype.names or ())
                if not {"x", "y", "z", "velocity"} <= names:
                    raise CaptureError(f"{topic}: PointCloud2 lacks x, y, z, velocity (has {sorted(names)})")
                snr = next((k for k in ("snr", "intensity") if k in names), None)
                fields = ["x", "y", "z", "velocity"] + ([snr] if snr else [])
                arr = np.column_stack([pts[k].astype(np.float64) for k in fields]).reshape(-1, len(fields))
                out.append((t_ns * 1e-9, arr))
    except CaptureError:
        raise
    except (RealDataError, OSError, ValueError, KeyError) as e:  # rosbags raises its own *Error subclasses of these
        raise CaptureError(f"{p.name}: cannot read bag: {e}") from None
    except Exception as e:  # rosbags' reader errors do not share a public base class
        raise CaptureError(f"{p.name}: cannot read bag: {type(e).__name__}: {e}") from None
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
        raise CaptureError(f"no such point-cloud file: {p}")
    suffix = p.suffix.lower()
    if suffix == ".csv":
        return _read_csv(p)
    if suffix == ".npz":
        return _read_npz(p, frame_period_s)
    return _read_bag(p, topic or DEFAULT_BAG_TOPIC)
