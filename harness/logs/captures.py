"""Captures users bring, read as frames: raw ADC in the DCA1000 byte layout (or ``.npz``/``.npy``
holding ``adc_CVS``), and point clouds as CSV, NPZ or a ROS bag, with the radar's chirp profile
from a preset or a TI mmWave SDK ``.cfg``.

Point clouds in the radar frame (x boresight, y left, z up; radial
velocity positive receding) as

- CSV with a header naming at least ``frame, t_s, x, y, z, v`` (optional ``snr``; other columns
  are ignored), one row per detection, the rows of a frame together and frames in increasing
  order of their number; parsed by Python's `csv` module (quoted fields honoured);
- NPZ with one ``(N, 4 or 5)`` array ``[x, y, z, v, (snr)]`` per frame (keys in natural order,
  e.g. ``frame_0, frame_1, ...``; an optional ``t_s`` array of the frame times);
- a ROS 1/2 bag: a ``sensor_msgs/PointCloud2`` topic with fields x, y, z, velocity (and
  intensity or snr), stamped with the bag's record time from the first scan.

Every reader streams: it checks what it can up front (size, header, topic), then reads a frame
when the caller asks for it, so memory does not grow with the file; and it stops at the limits
below (``docs/reliability.md``). A file that cannot be read raises `CaptureError` naming the file,
the place in it (line, byte offset, frame or array) and what was expected; when the damage is
found part-way, the frames before it have already been handed out.
"""

from __future__ import annotations

import csv
import math
import operator
import re
import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, NamedTuple

import numpy as np

from radar_emulator.dca1000 import (
    MAX_FRAME_BYTES,
    MAX_FRAMES,
    MAX_IN_MEMORY_BYTES,
    Dca1000Error,
    DcaLayout,
    open_dca1000,
)
from uavsar.radar_config import RadarConfig, RadarConfigError, preset
from uavsar.ticfg import TiCfgError, load_ti_cfg

__all__ = [
    "DEFAULT_BAG_TOPIC",
    "MAX_CLOUD_FRAMES",
    "MAX_CSV_LINE_CHARS",
    "MAX_POINTS_PER_FRAME",
    "CaptureError",
    "CloudFrame",
    "radar_from_args",
    "read_adc_frames",
    "read_point_clouds",
]


DEFAULT_BAG_TOPIC = "/ti_mmwave/radar_scan_pcl"
"""The ti_mmwave_rospkg driver's point-cloud topic, used when a bag is given without ``topic``."""

MAX_CLOUD_FRAMES = MAX_FRAMES
"""Most point-cloud frames one file may hold (1,000,000: 27.8 h at 10 Hz), as for raw ADC: it
bounds the work (and the output) one file can ask for."""

MAX_POINTS_PER_FRAME = 100_000
"""Most detections in one point-cloud frame. TI's demo firmware reports a few hundred at most
(the real ti_mmwave_rospkg bag: 87), and the robust solvers' cost grows with the count; a frame
of more is not a radar point cloud (rows of several frames under one frame number, say)."""

MAX_CSV_LINE_CHARS = 65_536
"""Longest CSV line read [characters]. A line is read whole before it is split; a detection row is
under 200 characters, so this bounds the memory a file without line breaks could take."""

_CSV_REQUIRED = ("frame", "t_s", "x", "y", "z", "v")
_NUMERIC_KINDS = "biufc"
_INT64_MAX = 2**63 - 1

# What zipfile, zlib and numpy's header parser raise on damaged archives (none shares a base class
# with the others beyond Exception).
_ARCHIVE_ERRORS = (
    OSError, EOFError, ValueError, TypeError, KeyError, SyntaxError, OverflowError, RuntimeError,
    NotImplementedError, zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error,
)


def _short(text: str, n: int = 60) -> str:
    """``repr(text)`` cut to ``n`` characters (a message quotes a cell, not a line)."""
    r = repr(text)
    return r if len(r) <= n else r[: n - 3] + "..."


class CaptureError(ValueError):
    """A capture file that cannot be read (missing, wrong size, wrong columns, unknown radar); the
    message names the file, the place in it and what was expected."""


class CloudFrame(NamedTuple):
    """One point-cloud frame: the file's own ``frame`` number, its time ``t_s`` [s] and
    ``points`` (N, 4 or 5) ``[x, y, z, v, (snr)]`` as the file gives them (not yet checked for
    NaN: the estimators flag such frames)."""

    frame: int
    t_s: float
    points: np.ndarray


def radar_from_args(radar: str | RadarConfig = "iwr6843-ods", cfg: str | Path | None = None) -> RadarConfig:
    """The radar preset by name, with its chirp and frame profile replaced by a TI ``.cfg`` if given."""
    try:
        base = radar if isinstance(radar, RadarConfig) else preset(radar)
        return base if cfg is None else load_ti_cfg(cfg, base=base)
    except (RadarConfigError, TiCfgError) as e:
        raise CaptureError(str(e)) from None


# --------------------------------------------------------------------------------------------
# NumPy arrays (.npy, and the members of .npz archives), read without unpickling or loading whole
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _NpyHeader:
    """What a ``.npy`` header declares: ``shape``, ``dtype``, ``fortran_order``."""

    shape: tuple[int, ...]
    dtype: np.dtype
    fortran_order: bool

    @property
    def n_bytes(self) -> int:
        return math.prod(self.shape) * self.dtype.itemsize


def _npy_header(fh: IO[bytes], where: str) -> _NpyHeader:
    """Read the magic and header of a ``.npy`` stream; refuse object, structured and text arrays."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, fortran, dtype = fmt.read_array_header_2_0(fh)
        else:
            raise CaptureError(f"{where}: .npy format version {version[0]}.{version[1]} (1.0 and 2.0 are read)")
    except CaptureError:
        raise
    except _ARCHIVE_ERRORS as e:
        raise CaptureError(f"{where}: not a NumPy array ({type(e).__name__}: {e})") from None
    dtype = np.dtype(dtype)
    if dtype.hasobject:
        raise CaptureError(f"{where}: holds Python objects (pickled data is never loaded); expected a numeric array")
    if dtype.fields is not None or dtype.subdtype is not None or dtype.kind not in _NUMERIC_KINDS:
        raise CaptureError(f"{where}: dtype {dtype.str} is not a plain numeric dtype")
    return _NpyHeader(tuple(int(n) for n in shape), dtype, bool(fortran))


def _read_exact(fh: IO[bytes], n: int, where: str) -> bytes:
    try:
        buf = fh.read(n)
    except _ARCHIVE_ERRORS as e:
        raise CaptureError(f"{where}: unreadable data ({type(e).__name__}: {e})") from None
    if len(buf) != n:
        raise CaptureError(f"{where}: truncated, {len(buf)} of {n} bytes")
    return buf


def _native(a: np.ndarray) -> np.ndarray:
    return a if a.dtype.isnative else a.astype(a.dtype.newbyteorder("="))


def _read_npy_body(fh: IO[bytes], h: _NpyHeader, where: str) -> np.ndarray:
    """The whole array after its header (the caller has bounded ``h.n_bytes``)."""
    a = np.frombuffer(_read_exact(fh, h.n_bytes, where), dtype=h.dtype)
    return _native(a.reshape(h.shape, order="F" if h.fortran_order else "C").copy())


def _iter_npy_frames(fh: IO[bytes], h: _NpyHeader, where: str) -> Iterator[np.ndarray]:
    """Sub-arrays ``a[k]`` of a (F, ...) C-order array, each read from exactly its bytes."""
    per = math.prod(h.shape[1:]) * h.dtype.itemsize
    for k in range(h.shape[0]):
        buf = _read_exact(fh, per, f"{where}: frame {k} at byte {k * per} of the data")
        yield _native(np.frombuffer(buf, dtype=h.dtype).reshape(h.shape[1:]).copy())


def _open_zip(p: Path) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(p)
    except _ARCHIVE_ERRORS as e:
        size = p.stat().st_size
        raise CaptureError(f"{p.name}: not an NPZ (zip) archive ({size} bytes; {type(e).__name__}: {e})") from None


def _npz_members(zf: zipfile.ZipFile, p: Path) -> dict[str, zipfile.ZipInfo]:
    """Array name -> zip entry; every entry must be a ``.npy`` file (as ``np.savez`` writes)."""
    infos = zf.infolist()
    if len(infos) > MAX_CLOUD_FRAMES + 1:
        raise CaptureError(f"{p.name}: {len(infos)} arrays, over the limit of {MAX_CLOUD_FRAMES} (MAX_CLOUD_FRAMES)")
    out: dict[str, zipfile.ZipInfo] = {}
    for info in infos:
        if info.is_dir():
            continue
        if not info.filename.endswith(".npy"):
            raise CaptureError(f"{p.name}: entry {_short(info.filename)} is not a .npy array (np.savez writes only those)")
        name = info.filename[: -len(".npy")]
        if name in out:
            raise CaptureError(f"{p.name}: array {_short(name)} appears twice")
        out[name] = info
    return out


# --------------------------------------------------------------------------------------------
# altitude: raw ADC frames
# --------------------------------------------------------------------------------------------
def _check_adc_header(h: _NpyHeader, where: str) -> tuple[int, ...]:
    """``(F, C, V, S)`` of an ADC array declared ``(C, V, S)`` or ``(F, C, V, S)``, within the limits."""
    shape = h.shape if len(h.shape) == 4 else (1, *h.shape) if len(h.shape) == 3 else None
    if shape is None:
        raise CaptureError(f"{where}: ADC array must be (C, V, S) or (F, C, V, S), got shape {h.shape}")
    per_frame = math.prod(shape[1:]) * h.dtype.itemsize
    if per_frame > MAX_FRAME_BYTES:
        raise CaptureError(f"{where}: a frame of shape {shape[1:]} is {per_frame} bytes, over the limit of "
                           f"{MAX_FRAME_BYTES} (MAX_FRAME_BYTES)")
    if shape[0] > MAX_FRAMES:
        raise CaptureError(f"{where}: {shape[0]} frames, over the limit of {MAX_FRAMES} (MAX_FRAMES)")
    if h.fortran_order and shape[0] > 1 and h.n_bytes > MAX_IN_MEMORY_BYTES:
        raise CaptureError(f"{where}: a Fortran-order array of {h.n_bytes} bytes cannot be read frame by frame and "
                           f"is over {MAX_IN_MEMORY_BYTES} bytes (MAX_IN_MEMORY_BYTES); save it in C order")
    return shape


def _adc_from_stream(fh: IO[bytes], h: _NpyHeader, where: str) -> Iterator[np.ndarray]:
    if h.fortran_order:
        a = _read_npy_body(fh, h, where)
        yield from (a if a.ndim == 4 else a[None])
    elif len(h.shape) == 3:
        yield _read_npy_body(fh, h, where)
    else:
        yield from _iter_npy_frames(fh, h, where)


def _npy_adc(p: Path) -> Iterator[np.ndarray]:
    with p.open("rb") as fh:
        h = _npy_header(fh, p.name)
    _check_adc_header(h, p.name)

    def frames() -> Iterator[np.ndarray]:
        with p.open("rb") as fh:
            _npy_header(fh, p.name)
            yield from _adc_from_stream(fh, h, p.name)

    return frames()


def _npz_adc(p: Path) -> Iterator[np.ndarray]:
    with _open_zip(p) as zf:
        members = _npz_members(zf, p)
        keys = list(members)
        key = "adc_CVS" if "adc_CVS" in members else (keys[0] if len(keys) == 1 else None)
        if key is None:
            raise CaptureError(f"{p.name}: no 'adc_CVS' array (arrays: {_short(keys[:20], 200)})")
        where = f"{p.name}: {key[:60]}"
        with _zip_member(zf, members[key], where) as fh:
            h = _npy_header(fh, where)
    _check_adc_header(h, where)

    def frames() -> Iterator[np.ndarray]:
        with _open_zip(p) as zf, _zip_member(zf, _npz_members(zf, p)[key], where) as fh:
            _npy_header(fh, where)
            yield from _adc_from_stream(fh, h, where)

    return frames()


def _zip_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str) -> IO[bytes]:
    try:
        return zf.open(info)
    except _ARCHIVE_ERRORS as e:
        raise CaptureError(f"{where}: cannot open the archive entry ({type(e).__name__}: {e})") from None


def _dca_frames(p: Path, radar: RadarConfig, layout: DcaLayout) -> Iterator[np.ndarray]:
    try:
        cap = open_dca1000(p, radar, layout)
    except Dca1000Error as e:
        raise CaptureError(str(e)) from None

    def frames() -> Iterator[np.ndarray]:
        try:
            yield from cap.frames()
        except (Dca1000Error, OSError) as e:
            raise CaptureError(f"{p.name}: {e}") from None

    return frames()


def read_adc_frames(
    path: str | Path, radar: RadarConfig, layout: DcaLayout = DcaLayout.NON_INTERLEAVED
) -> Iterator[np.ndarray]:
    """ADC frames ``adc_CVS`` (C, V, S), one at a time, from a DCA1000 capture or an NPZ/NPY.

    A ``.npz`` must hold ``adc_CVS`` (or a single array); ``.npy`` one array; either
    ``(C, V, S)`` (one frame) or ``(F, C, V, S)``, of a numeric dtype (never unpickled). Anything
    else is read as a DCA1000 raw capture (complex64) whose frame size is ``radar.adc_shape``.
    Shape mismatches inside a NumPy file are left to the altimeter, which flags the frames
    ``wrong_shape``.

    The file's size, header and limits (`MAX_FRAMES`, `MAX_FRAME_BYTES`) are checked before this
    returns; each frame is then read from the file when the iterator reaches it.

    Raises
    ------
    CaptureError
        Missing file, wrong size, a header that is not a numeric array, a limit exceeded; or, while
        iterating, a file cut or changed under the reader (the message gives the frame and offset).
    """
    p = Path(path)
    if not p.is_file():
        raise CaptureError(f"no such capture: {p}")
    suffix = p.suffix.lower()
    if suffix == ".npy":
        return _npy_adc(p)
    if suffix == ".npz":
        return _npz_adc(p)
    return _dca_frames(p, radar, layout)


# --------------------------------------------------------------------------------------------
# velocity: point clouds
# --------------------------------------------------------------------------------------------
def _natural_key(name: str) -> tuple:
    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", name))


def _limited_lines(fh: IO[str], p: Path) -> Iterator[str]:
    """The file's lines, refusing one longer than `MAX_CSV_LINE_CHARS` before it is read whole."""
    n = 0
    while True:
        try:
            line = fh.readline(MAX_CSV_LINE_CHARS + 1)
        except UnicodeDecodeError as e:
            raise CaptureError(f"{p.name}: line {n + 1} (or the block read with it) is not UTF-8 text: {e.reason}") from None
        if not line:
            return
        n += 1
        if len(line) > MAX_CSV_LINE_CHARS:
            raise CaptureError(f"{p.name}: line {n} is longer than {MAX_CSV_LINE_CHARS} characters "
                               "(MAX_CSV_LINE_CHARS): not a point-cloud CSV")
        yield line


@dataclass(frozen=True)
class _CsvLayout:
    n_fields: int
    frame_col: int
    value_cols: tuple[int, ...]
    """Columns of t_s, x, y, z, v (and snr), in that order."""
    names: tuple[str, ...]


def _csv_rows(p: Path) -> Iterator[tuple[int, list[str]]]:
    """``(line number, fields)`` of every non-blank record, header first; damage as CaptureError."""
    try:
        with p.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(_limited_lines(fh, p))
            for row in reader:
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue
                yield reader.line_num, row
    except csv.Error as e:
        raise CaptureError(f"{p.name}: line {reader.line_num + 1}: not CSV ({e})") from None
    except OSError as e:
        raise CaptureError(f"{p.name}: cannot read: {e}") from None


def _csv_layout(p: Path, header: list[str] | None) -> _CsvLayout:
    expected = f"a header {', '.join(_CSV_REQUIRED)}[, snr]"
    if header is None:
        raise CaptureError(f"{p.name}: empty CSV (expected {expected})")
    names = tuple(h.strip().lower() for h in header)
    missing = [c for c in _CSV_REQUIRED if c not in names]
    if missing:
        raise CaptureError(f"{p.name}: line 1: CSV lacks columns {missing}; header is {_short(header[:20], 200)} "
                           f"(expected {expected})")
    twice = sorted({c for c in (*_CSV_REQUIRED, "snr") if names.count(c) > 1})
    if twice:
        raise CaptureError(f"{p.name}: line 1: columns {twice} appear more than once in the header")
    cols = tuple(names.index(c) for c in _CSV_REQUIRED[1:]) + ((names.index("snr"),) if "snr" in names else ())
    return _CsvLayout(len(names), names.index("frame"), cols, names)


def _frame_number(cell: str, p: Path, line: int) -> int:
    """The integer in a frame cell (``12`` or ``12.0``), in int64."""
    text = cell.strip()
    try:
        k = int(text)
    except ValueError:
        try:
            f = float(text)
        except ValueError:
            what = "empty" if not text else f"{_short(cell)} is not an integer"
            raise CaptureError(f"{p.name}: line {line}: frame cell {what}; every row needs its frame number") from None
        if not (math.isfinite(f) and f.is_integer()):
            raise CaptureError(f"{p.name}: line {line}: frame cell {_short(cell)} is not an integer") from None
        k = int(f)
    if abs(k) > _INT64_MAX:
        raise CaptureError(f"{p.name}: line {line}: frame number {_short(cell)} does not fit in 64 bits")
    return k


def _csv_values(rows: list[list[str]], lines: list[int], lay: _CsvLayout, p: Path) -> np.ndarray:
    """``[t_s, x, y, z, v, (snr)]`` (n, 5 or 6) float64 of one frame's rows (vectorised)."""
    get = operator.itemgetter(*lay.value_cols)
    try:
        return np.array(list(map(get, rows)), dtype=np.float64)
    except ValueError:
        pass
    for row, line in zip(rows, lines):  # find the cell to name it (only on the way to a refusal)
        for c in lay.value_cols:
            try:
                float(row[c])
            except ValueError:
                what = "empty" if not row[c].strip() else f"{_short(row[c])} is not a number"
                raise CaptureError(f"{p.name}: line {line}: column {_short(lay.names[c])} {what}") from None
    raise AssertionError("unreachable: numpy refused a value that float() accepts")  # pragma: no cover


def _csv_frames(p: Path) -> Iterator[CloudFrame]:
    rows_iter = _csv_rows(p)
    first = next(rows_iter, None)
    lay = _csv_layout(p, None if first is None else first[1])
    rows: list[list[str]] = []
    lines: list[int] = []
    frame: int | None = None
    key: str | None = None
    n_frames = 0

    def finish() -> CloudFrame:
        vals = _csv_values(rows, lines, lay, p)
        t_s = float(vals[0, 0])
        if not math.isfinite(t_s):
            raise CaptureError(f"{p.name}: line {lines[0]}: t_s {t_s!r} of frame {frame} is not finite")
        return CloudFrame(int(frame), t_s, vals[:, 1:])

    for line, row in rows_iter:
        if len(row) != lay.n_fields:
            raise CaptureError(f"{p.name}: line {line}: {len(row)} fields, the header has {lay.n_fields}")
        cell = row[lay.frame_col]
        if cell != key:
            k = _frame_number(cell, p, line)
            if frame is not None and k < frame:
                raise CaptureError(
                    f"{p.name}: line {line}: frame {k} after frame {frame}: the rows of a frame must be together "
                    "and frames in increasing order (sort the file by frame)"
                )
            if frame is not None and k > frame:
                yield finish()
                rows, lines = [], []
            if k != frame:
                n_frames += 1
                if n_frames > MAX_CLOUD_FRAMES:
                    raise CaptureError(f"{p.name}: line {line}: more than {MAX_CLOUD_FRAMES} frames (MAX_CLOUD_FRAMES)")
            frame, key = k, cell
        rows.append(row)
        lines.append(line)
        if len(rows) > MAX_POINTS_PER_FRAME:
            raise CaptureError(f"{p.name}: line {line}: frame {frame} has more than {MAX_POINTS_PER_FRAME} rows "
                               "(MAX_POINTS_PER_FRAME)")
    if rows:
        yield finish()


def _read_csv(p: Path) -> Iterator[CloudFrame]:
    """Check the header now; the rows are parsed (one pass) as the frames are asked for."""
    rows = _csv_rows(p)
    first = next(rows, None)
    rows.close()
    _csv_layout(p, None if first is None else first[1])
    return _csv_frames(p)


def _npz_frame_numbers(keys: list[str]) -> list[int]:
    """The integer ending every key (``frame_12`` -> 12) when all have distinct ones, else positions."""
    nums = [re.search(r"(\d+)$", k) for k in keys]
    if all(nums):
        vals = [int(m.group(1)) for m in nums]
        if len(set(vals)) == len(vals) and max(vals, default=0) <= _INT64_MAX:
            return vals
    return list(range(len(keys)))


def _npz_cloud_array(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str) -> np.ndarray:
    with _zip_member(zf, info, where) as fh:
        h = _npy_header(fh, where)
        if h.dtype.kind not in "iuf":
            raise CaptureError(f"{where}: dtype {h.dtype.str}; expected a real (int or float) array")
        if math.prod(h.shape) > 5 * MAX_POINTS_PER_FRAME:
            raise CaptureError(f"{where}: shape {h.shape} has more than {MAX_POINTS_PER_FRAME} detections "
                               "(MAX_POINTS_PER_FRAME)")
        return _read_npy_body(fh, h, where)


def _read_npz(p: Path, frame_period_s: float) -> Iterator[CloudFrame]:
    with _open_zip(p) as zf:
        members = _npz_members(zf, p)
        keys = sorted((k for k in members if k != "t_s"), key=_natural_key)
        if len(keys) > MAX_CLOUD_FRAMES:
            raise CaptureError(f"{p.name}: {len(keys)} frames, over the limit of {MAX_CLOUD_FRAMES} (MAX_CLOUD_FRAMES)")
        t = None
        if "t_s" in members:
            where = f"{p.name}: t_s"
            with _zip_member(zf, members["t_s"], where) as fh:
                h = _npy_header(fh, where)
                if h.dtype.kind not in "iuf" or math.prod(h.shape) != len(keys):
                    raise CaptureError(f"{where}: {math.prod(h.shape)} entries of dtype {h.dtype.str} for "
                                       f"{len(keys)} frames; expected one real time per frame")
                t = _read_npy_body(fh, h, where).astype(np.float64).reshape(-1)
            bad = np.flatnonzero(~np.isfinite(t))
            if bad.size:
                raise CaptureError(f"{where}[{bad[0]}] is {t[bad[0]]!r}; frame times must be finite")
    if not (math.isfinite(frame_period_s) and frame_period_s > 0):
        raise CaptureError(f"frame period must be finite and > 0, got {frame_period_s!r}")
    numbers = _npz_frame_numbers(keys)

    def frames() -> Iterator[CloudFrame]:
        with _open_zip(p) as zf:
            infos = _npz_members(zf, p)
            for i, k in enumerate(keys):
                pts = _npz_cloud_array(zf, infos[k], f"{p.name}: {k[:60]}")
                yield CloudFrame(numbers[i], float(t[i]) if t is not None else i * frame_period_s, pts)

    return frames()


def _bag_error(p: Path, e: Exception) -> CaptureError:
    return CaptureError(f"{p.name}: cannot read bag ({p.stat().st_size if p.is_file() else 'folder'}"
                        f"{' bytes' if p.is_file() else ''}): {type(e).__name__}: {e}")


def _bag_points(pts: np.ndarray, where: str) -> np.ndarray:
    names = set(pts.dtype.names or ())
    if not {"x", "y", "z", "velocity"} <= names:
        raise CaptureError(f"{where}: PointCloud2 lacks x, y, z, velocity (has {sorted(names)})")
    if pts.shape[0] > MAX_POINTS_PER_FRAME:
        raise CaptureError(f"{where}: {pts.shape[0]} points, over the limit of {MAX_POINTS_PER_FRAME} (MAX_POINTS_PER_FRAME)")
    snr = next((k for k in ("snr", "intensity") if k in names), None)
    fields = ["x", "y", "z", "velocity"] + ([snr] if snr else [])
    return np.column_stack([pts[k].astype(np.float64) for k in fields]).reshape(-1, len(fields))


def _read_bag(p: Path, topic: str) -> Iterator[CloudFrame]:
    from rosbags.highlevel import AnyReader

    from radar_emulator.realdata import RealDataError, decode_pointcloud2

    try:  # open now: a bag that cannot be opened, or lacks the topic, is refused before any frame
        with AnyReader([p]) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                topics = sorted({c.topic for c in reader.connections})
                raise CaptureError(f"{p.name}: no topic {topic!r}; topics: {topics[:50]}")
            n = sum(int(getattr(c, "msgcount", 0) or 0) for c in conns)
            if n > MAX_CLOUD_FRAMES:
                raise CaptureError(f"{p.name}: {topic} has {n} scans, over the limit of {MAX_CLOUD_FRAMES} (MAX_CLOUD_FRAMES)")
    except CaptureError:
        raise
    except Exception as e:  # noqa: BLE001 - rosbags' reader errors share no public base class
        raise _bag_error(p, e) from None

    def frames() -> Iterator[CloudFrame]:
        t0 = None
        try:
            with AnyReader([p]) as reader:
                conns = [c for c in reader.connections if c.topic == topic]
                for k, (conn, t_ns, raw) in enumerate(reader.messages(connections=conns)):
                    where = f"{p.name}: {topic} scan {k}"
                    try:
                        pts = decode_pointcloud2(reader.deserialize(raw, conn.msgtype))
                    except RealDataError as e:
                        raise CaptureError(f"{where}: {e}") from None
                    t0 = t_ns * 1e-9 if t0 is None else t0
                    yield CloudFrame(k, t_ns * 1e-9 - t0, _bag_points(pts, where))
        except CaptureError:
            raise
        except Exception as e:  # noqa: BLE001 - as above (truncated chunks, bad CDR, ...)
            raise _bag_error(p, e) from None

    return frames()


def read_point_clouds(
    path: str | Path, *, topic: str | None = None, frame_period_s: float = 0.1
) -> Iterator[CloudFrame]:
    """Frames `CloudFrame` ``(frame, t_s, points (N, 4 or 5))`` from a CSV, an NPZ or a ROS bag.

    The format follows the suffix: ``.csv``, ``.npz``; anything else (``.bag``, ``.mcap``, a
    rosbag2 folder) is opened as a bag, reading ``topic`` (default `DEFAULT_BAG_TOPIC`). See the
    module docstring for the formats. ``frame`` is the file's own number: the CSV's frame column,
    the integer ending the NPZ keys (``frame_12`` -> 12; positions when the keys lack distinct
    ones), the scan's index on the bag topic.

    The header (CSV), archive directory (NPZ) or topic (bag) is checked before this returns; the
    frames are read as the iterator reaches them, at most `MAX_CLOUD_FRAMES` of at most
    `MAX_POINTS_PER_FRAME` detections.

    Raises
    ------
    CaptureError
        A file that is missing or not of its format, a CSV row with an empty or non-numeric cell
        or out of frame order, a limit exceeded; the message names the file and the line, array
        or scan.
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
