"""Raw ADC capture files in the DCA1000EVM byte layout (what mmWave Studio / DCA1000 CLI save).

The file is a headerless stream of little-endian int16 words, frames back to back; see
``docs/dca1000.md`` for the layout and the TI sources. Two layouts (:class:`DcaLayout`):

``NON_INTERLEAVED`` (xWR16xx / xWR18xx / xWR68xx, LVDS 2 or 4 lanes; the default)
    Chirps in firing order (loop c, then TDM TX slot tx), within a chirp RX0's S samples, then
    RX1's, ...: i.e. complex samples in the C-order of ``frames_FCVS`` (V = tx * n_rx + rx). That
    complex stream is written two samples at a time as ``I(n), I(n+1), Q(n), Q(n+1)``.
``INTERLEAVED`` (xWR12xx / xWR14xx, 4 lanes)
    Within a chirp, sample by sample: ``I(rx0) .. I(rx n_rx-1), Q(rx0) .. Q(rx n_rx-1)``.

Each complex sample takes 4 bytes, so one frame is ``C V S * 4`` bytes.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from uavsar.radar_config import RadarConfig

INT16_MIN, INT16_MAX = -32768, 32767

__all__ = [
    "MAX_FRAMES",
    "MAX_FRAME_BYTES",
    "MAX_IN_MEMORY_BYTES",
    "Dca1000Error",
    "Dca1000WriteResult",
    "DcaCapture",
    "DcaLayout",
    "expected_bytes",
    "frames_to_words",
    "open_dca1000",
    "read_dca1000",
    "words_to_frames",
    "write_dca1000",
]


class Dca1000Error(ValueError):
    """A DCA1000 capture that does not match the expected layout or size, or samples out of range."""


class DcaLayout(str, Enum):
    """Byte layout of the capture (see the module docstring)."""

    NON_INTERLEAVED = "non-interleaved"
    INTERLEAVED = "interleaved"


@dataclass(frozen=True)
class Dca1000WriteResult:
    """What :func:`write_dca1000` wrote: path, bytes, frames, and how many I/Q words were clipped."""

    path: Path
    n_bytes: int
    n_frames: int
    n_saturated: int


def _frame_shape(radar_or_shape: RadarConfig | tuple[int, int, int]) -> tuple[int, int, int]:
    if isinstance(radar_or_shape, RadarConfig):
        return radar_or_shape.adc_shape
    shape = tuple(int(v) for v in radar_or_shape)
    if len(shape) != 3 or min(shape) < 1:
        raise Dca1000Error(f"frame shape must be (C, V, S) with positive sizes, got {radar_or_shape!r}")
    return shape  # type: ignore[return-value]


def _n_rx(radar_or_shape, n_rx: int | None, n_virtual: int) -> int:
    if isinstance(radar_or_shape, RadarConfig):
        n_rx = radar_or_shape.array.n_rx
    if n_rx is None or n_rx < 1 or n_virtual % n_rx:
        raise Dca1000Error(f"the interleaved layout needs n_rx dividing V={n_virtual}, got n_rx={n_rx}")
    return int(n_rx)


def _quantise(x: np.ndarray, saturate: bool) -> tuple[np.ndarray, int]:
    r = np.rint(x)
    over = (r < INT16_MIN) | (r > INT16_MAX)
    n_sat = int(over.sum())
    if n_sat and not saturate:
        raise Dca1000Error(
            f"{n_sat} I/Q values outside int16 [{INT16_MIN}, {INT16_MAX}] (max |value| {np.abs(r).max():.0f}); "
            "scale the cube or pass saturate=True"
        )
    return np.clip(r, INT16_MIN, INT16_MAX).astype("<i2"), n_sat


def frames_to_words(
    frames_FCVS: np.ndarray, layout: DcaLayout = DcaLayout.NON_INTERLEAVED, n_rx: int | None = None, saturate: bool = True
) -> tuple[np.ndarray, int]:
    """Cube (F, C, V, S) complex -> the file's int16 word stream (little-endian) and the clip count.

    Values are rounded to the nearest integer and, with ``saturate``, clipped to int16 (each
    clipped I or Q word counts once); without it, an out-of-range value raises.
    """
    x = np.asarray(frames_FCVS)
    if x.ndim != 4:
        raise Dca1000Error(f"frames_FCVS must be (F, C, V, S), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise Dca1000Error("frames_FCVS has non-finite samples")
    i_w, n_i = _quantise(np.real(x), saturate)
    q_w, n_q = _quantise(np.imag(x), saturate)
    layout = DcaLayout(layout)
    if layout is DcaLayout.NON_INTERLEAVED:
        i_f, q_f = i_w.reshape(-1), q_w.reshape(-1)
        if i_f.size % 2:  # the pairing runs over the whole stream; an odd tail gets a zero partner
            i_f, q_f = np.append(i_f, 0).astype("<i2"), np.append(q_f, 0).astype("<i2")
        words = np.stack([i_f.reshape(-1, 2), q_f.reshape(-1, 2)], axis=1).reshape(-1)
    else:
        f, c, v, s = x.shape
        r = _n_rx(None, n_rx, v)
        t = v // r
        # (F, C, T, R, S) -> (F, C, T, S, [I|Q], R)
        i5 = i_w.reshape(f, c, t, r, s).transpose(0, 1, 2, 4, 3)
        q5 = q_w.reshape(f, c, t, r, s).transpose(0, 1, 2, 4, 3)
        words = np.stack([i5, q5], axis=-2).reshape(-1)
    return words.astype("<i2", copy=False), n_i + n_q


def words_to_frames(
    words: np.ndarray, frame_shape: tuple[int, int, int], layout: DcaLayout = DcaLayout.NON_INTERLEAVED, n_rx: int | None = None
) -> np.ndarray:
    """Inverse of :func:`frames_to_words`: int16 stream -> (F, C, V, S) complex64."""
    c, v, s = frame_shape
    w = np.asarray(words).astype(np.float32)
    layout = DcaLayout(layout)
    n_complex = w.size // 2
    per_frame = c * v * s
    n_frames = n_complex // per_frame
    if layout is DcaLayout.NON_INTERLEAVED:
        quads = w[: (w.size // 4) * 4].reshape(-1, 2, 2)  # (pairs, [I|Q], 2 samples)
        z = (quads[:, 0, :] + 1j * quads[:, 1, :]).reshape(-1)[: n_frames * per_frame]  # drops a pad sample
    else:
        r = _n_rx(None, n_rx, v)
        t = v // r
        six = w[: n_frames * per_frame * 2].reshape(n_frames, c, t, s, 2, r)
        z = (six[..., 0, :] + 1j * six[..., 1, :]).transpose(0, 1, 2, 4, 3)
    return np.asarray(z, dtype=np.complex64).reshape(n_frames, c, v, s)


def expected_bytes(frame_shape: tuple[int, int, int], n_frames: int, layout: DcaLayout = DcaLayout.NON_INTERLEAVED) -> int:
    """File size of ``n_frames`` frames: ``4 C V S`` bytes per frame (I and Q int16), plus, in the
    non-interleaved layout, 4 bytes for a zero-padded last pair when ``F C V S`` is odd."""
    n = n_frames * int(np.prod(frame_shape))
    pad = DcaLayout(layout) is DcaLayout.NON_INTERLEAVED and n % 2
    return 4 * (n + int(pad))


def write_dca1000(
    path: str | Path,
    frames_FCVS: np.ndarray,
    radar: RadarConfig | None = None,
    layout: DcaLayout = DcaLayout.NON_INTERLEAVED,
    saturate: bool = True,
) -> Dca1000WriteResult:
    """Write ADC frames as a DCA1000 raw capture (``adc_data.bin``-style, no header).

    Parameters
    ----------
    path : output file (overwritten).
    frames_FCVS : (F, C, V, S) or one frame (C, V, S), complex, in ADC LSB (I and Q each become an
        int16 word: rounded, clipped to [-32768, 32767] when ``saturate``).
    radar : when given, the frame shape must be ``radar.adc_shape`` and it supplies ``n_rx`` for
        the interleaved layout.
    layout : byte layout (:class:`DcaLayout`).
    saturate : clip out-of-range values and count them (True) or raise :class:`Dca1000Error`.
    """
    x = np.asarray(frames_FCVS)
    if x.ndim == 3:
        x = x[None]
    if x.ndim != 4:
        raise Dca1000Error(f"frames_FCVS must be (F, C, V, S) or (C, V, S), got shape {np.shape(frames_FCVS)}")
    n_rx = None
    if radar is not None:
        if x.shape[1:] != radar.adc_shape:
            raise Dca1000Error(f"frame shape {x.shape[1:]} does not match {radar.name}'s adc_shape {radar.adc_shape}")
        n_rx = radar.array.n_rx
    words, n_sat = frames_to_words(x, layout, n_rx, saturate)
    path = Path(path)
    data = words.tobytes()
    path.write_bytes(data)
    return Dca1000WriteResult(path=path, n_bytes=len(data), n_frames=int(x.shape[0]), n_saturated=n_sat)


MAX_FRAME_BYTES = 256 * 2**20
"""Largest frame read [bytes] (256 MiB, ``4 C V S``). One frame is held in memory at a time, as
complex64 (twice its bytes); the presets' frames are 0.29 MB (IWR1843) and 0.30 MB (IWR6843-ODS),
so a larger one is a wrong chirp profile (or a ``.cfg`` far beyond the devices' chirp RAM)."""

MAX_FRAMES = 1_000_000
"""Most frames one capture may hold: 27.8 h at 10 Hz (the DCA1000 CLI splits its recordings into
1 GB files anyway). It bounds the work a file can ask for; pass ``n_frames`` to read the first
frames of a longer one."""

MAX_IN_MEMORY_BYTES = 2 * 2**30
"""Largest ``frames_FCVS`` (complex64) :func:`read_dca1000` builds at once [bytes] (2 GiB, about 3,500
ODS frames); larger captures are read frame by frame with :func:`open_dca1000`."""


@dataclass(frozen=True)
class DcaCapture:
    """A DCA1000 raw capture whose size has been checked, read one frame at a time.

    Built by :func:`open_dca1000`. ``n_frames`` frames of ``frame_shape`` (C, V, S); a frame is
    decoded from exactly the bytes that hold it (in the non-interleaved layout with ``C V S`` odd,
    the I/Q pairs straddle frames, so the pair holding a frame's first or last sample is read too).
    Memory does not grow with the file.
    """

    path: Path
    frame_shape: tuple[int, int, int]
    layout: DcaLayout
    n_rx: int | None
    n_frames: int

    @property
    def samples_per_frame(self) -> int:
        """``P = C V S`` complex samples."""
        return int(np.prod(self.frame_shape))

    def byte_range(self, k: int) -> tuple[int, int, int]:
        """``(offset, n_bytes, skip)``: where frame ``k``'s words lie, and how many leading complex
        samples of the decoded span belong to frame ``k - 1`` (0 or 1, non-interleaved only)."""
        p = self.samples_per_frame
        if self.layout is DcaLayout.INTERLEAVED or p % 2 == 0:
            return 4 * k * p, 4 * p, 0
        q0, q1 = (k * p) // 2, (k * p + p - 1) // 2  # first and last pair (of 8 bytes) holding the frame
        return 8 * q0, 8 * (q1 - q0 + 1), k * p - 2 * q0

    def frame(self, k: int, fh=None) -> np.ndarray:
        """Frame ``k`` as ``adc_CVS`` (C, V, S) complex64 [LSB]; ``fh`` an open binary handle to reuse."""
        if not 0 <= k < self.n_frames:
            raise IndexError(f"{self.path.name}: frame {k} out of range 0..{self.n_frames - 1}")
        off, n, skip = self.byte_range(k)
        if fh is None:
            with open(self.path, "rb") as f:
                return self.frame(k, f)
        fh.seek(off)
        buf = fh.read(n)
        if len(buf) != n:
            raise Dca1000Error(
                f"{self.path.name}: frame {k} at byte offset {off}: read {len(buf)} of {n} bytes "
                "(the file changed while it was read)"
            )
        words = np.frombuffer(buf, dtype="<i2")
        c, v, s = self.frame_shape
        if self.layout is DcaLayout.INTERLEAVED:
            return words_to_frames(words, self.frame_shape, self.layout, self.n_rx)[0]
        w = words.astype(np.float32).reshape(-1, 2, 2)  # (pairs, [I|Q], 2 samples)
        z = (w[:, 0, :] + 1j * w[:, 1, :]).reshape(-1)[skip : skip + c * v * s]
        return np.asarray(z, dtype=np.complex64).reshape(c, v, s)

    def frames(self) -> Iterator[np.ndarray]:
        """Every frame in file order, each read when it is asked for (one open handle)."""
        with open(self.path, "rb") as fh:
            for k in range(self.n_frames):
                yield self.frame(k, fh)

    def __iter__(self) -> Iterator[np.ndarray]:
        return self.frames()

    def __len__(self) -> int:
        return self.n_frames


def open_dca1000(
    path: str | Path,
    radar_or_shape: RadarConfig | tuple[int, int, int],
    layout: DcaLayout = DcaLayout.NON_INTERLEAVED,
    n_frames: int | None = None,
    n_rx: int | None = None,
) -> DcaCapture:
    """Check a DCA1000 raw capture's size against the frame shape; read nothing else yet.

    Parameters
    ----------
    path : capture file.
    radar_or_shape : a RadarConfig (frame = ``adc_shape``) or a frame shape (C, V, S).
    layout : byte layout (:class:`DcaLayout`).
    n_frames : frames expected; None = as many whole frames as the file holds.
    n_rx : RX count for the interleaved layout when a bare shape is given.

    Raises
    ------
    Dca1000Error
        A file that is not a whole number of frames, or shorter than ``n_frames`` frames (the
        message gives the bytes found and the bytes expected), a frame over `MAX_FRAME_BYTES`, or
        more than `MAX_FRAMES` frames.
    """
    path = Path(path)
    if not path.is_file():
        raise Dca1000Error(f"no such capture: {path}")
    shape = _frame_shape(radar_or_shape)
    layout = DcaLayout(layout)
    if layout is DcaLayout.INTERLEAVED:
        n_rx = _n_rx(radar_or_shape, n_rx, shape[1])
    per_frame = 4 * int(np.prod(shape))
    if per_frame > MAX_FRAME_BYTES:
        raise Dca1000Error(
            f"{path.name}: a frame of C, V, S = {shape} is {per_frame} bytes, over the limit of "
            f"{MAX_FRAME_BYTES} (MAX_FRAME_BYTES): check the chirp profile"
        )
    size = os.path.getsize(path)
    if n_frames is None:
        n_frames = size // per_frame
        if n_frames == 0 or size != expected_bytes(shape, n_frames, layout):
            raise Dca1000Error(
                f"{path.name}: {size} bytes is not a whole number of frames of {per_frame} bytes "
                f"(C, V, S = {shape}); {max(n_frames, 1)} frame(s) would be "
                f"{expected_bytes(shape, max(n_frames, 1), layout)} bytes: truncated or wrong shape"
            )
    else:
        if isinstance(n_frames, bool) or int(n_frames) != n_frames or n_frames < 1:
            raise Dca1000Error(f"n_frames must be an integer >= 1, got {n_frames!r}")
        n_frames = int(n_frames)
        need = expected_bytes(shape, n_frames, layout) if n_frames <= MAX_FRAMES else 0
        if need and size < need:
            raise Dca1000Error(
                f"{path.name}: truncated, {size} bytes but {n_frames} frame(s) of C, V, S = {shape} need {need} bytes"
            )
    if n_frames > MAX_FRAMES:
        raise Dca1000Error(
            f"{path.name}: {size} bytes hold {n_frames} frames of {per_frame} bytes, over the limit of "
            f"{MAX_FRAMES} (MAX_FRAMES): read the first frames with n_frames, or split the capture"
        )
    return DcaCapture(path, shape, layout, n_rx, n_frames)


def read_dca1000(
    path: str | Path,
    radar_or_shape: RadarConfig | tuple[int, int, int],
    layout: DcaLayout = DcaLayout.NON_INTERLEAVED,
    n_frames: int | None = None,
    n_rx: int | None = None,
) -> np.ndarray:
    """Read a whole DCA1000 raw capture into ``frames_FCVS`` (F, C, V, S) complex64 [LSB].

    Parameters as :func:`open_dca1000`, which streams frames instead; this one refuses a cube over
    `MAX_IN_MEMORY_BYTES`.

    Raises
    ------
    Dca1000Error
        As :func:`open_dca1000`, or a cube too large to hold at once.
    """
    cap = open_dca1000(path, radar_or_shape, layout, n_frames, n_rx)
    need = 8 * cap.samples_per_frame * cap.n_frames
    if need > MAX_IN_MEMORY_BYTES:
        raise Dca1000Error(
            f"{cap.path.name}: {cap.n_frames} frames are {need} bytes as complex64, over the limit of "
            f"{MAX_IN_MEMORY_BYTES} (MAX_IN_MEMORY_BYTES): read it frame by frame with open_dca1000"
        )
    out = np.empty((cap.n_frames, *cap.frame_shape), dtype=np.complex64)
    for k, frame in enumerate(cap.frames()):
        out[k] = frame
    return out
