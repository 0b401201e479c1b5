"""TI-style on-chip signal processing: range FFT, Doppler FFT, CFAR, angle FFT, point cloud.

What the mmWave SDK's out-of-box demo does on the chip, written as pure vectorised functions on the
ADC cube ``adc_CVS`` (chirp loops C, virtual channels V = tx * n_rx + rx, samples S; complex).

Signal model (``docs/conventions.md``): a point target at range ``R`` in direction ``u`` (radar
frame, x boresight, y left, z up), moving with radial velocity ``v`` (positive = receding), gives on
virtual channel ``v`` with element position ``p_v = p_tx + p_rx`` and ADC sample time ``t``

.. math::

    x(c, v, t) = a \\exp\\bigl(j 2\\pi f_b t + j 4\\pi R(t_{c,tx}) / \\lambda
                 - j 2\\pi\\, u \\cdot p_v / \\lambda\\bigr),
    \\qquad f_b = 2 S R / c,\\quad R(t) = R_0 + v t,

with ``t_{c,tx}`` the start of chirp (loop c, TX slot tx) from ``RadarConfig.chirp_times_s``.
Hence: range is at positive beat frequency (range bin ``k = f_b N / f_s``); a receding target has a
positive Doppler frequency (above the centre of the fft-shifted Doppler axis); the spatial
frequency across the array along an axis with element spacing ``d`` is ``-u_axis d / lambda``
cycles per element. Since TX slot ``tx`` fires ``tx T_c`` after slot 0, a moving target carries an
extra phase ``2 pi k tx / (D n_tx)`` on the channels of that TX (``k`` the signed Doppler bin of a
``D``-point Doppler FFT), which :func:`tdm_phase_compensation` removes before the angle FFT.

Bad input policy: :func:`point_cloud` raises :class:`OnChipInputError` (a ``ValueError``) for a
wrong shape, a non-complex dtype, or NaN / inf samples; an all-zero cube (no signal at all, e.g. a
dropped frame) gives an *empty* :class:`PointCloud` with ``reason`` set.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from functools import lru_cache

import numpy as np
import scipy.fft
from scipy import integrate, ndimage, optimize, special

from uavsar.radar_config import AntennaArray, RadarConfig


class OnChipInputError(ValueError):
    """An ADC cube or parameter the on-chip chain cannot process (message says what is wrong)."""


# --------------------------------------------------------------------------------------------
# Windows and FFTs
# --------------------------------------------------------------------------------------------
class Window(str, Enum):
    """FFT window. ``HANNING`` is an alias of ``HANN``."""

    HANN = "hann"
    HANNING = "hann"
    HAMMING = "hamming"
    BLACKMAN = "blackman"
    RECT = "rect"


def window_coeffs(window: Window, n: int) -> np.ndarray:
    """Window of length ``n`` normalised to unit coherent gain, ``sum(w) = 1``, (n,) float64.

    With this normalisation a tone of amplitude ``a`` on an FFT bin gives ``|X_k| = a``; white
    noise of variance ``sigma^2`` per sample gives ``sigma^2 sum(w^2)`` per bin.
    """
    window = Window(window)
    if n < 1:
        raise OnChipInputError(f"window length must be >= 1, got {n}")
    if window is Window.RECT:
        w = np.ones(n)
    elif window is Window.HANN:
        w = np.hanning(n + 2)[1:-1] if n > 1 else np.ones(1)  # TI-style: no zero end points
    elif window is Window.HAMMING:
        w = np.hamming(n)
    else:
        w = np.blackman(n + 2)[1:-1] if n > 1 else np.ones(1)
    return w / w.sum()


def _check_complex(x: np.ndarray, name: str, min_ndim: int) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim < min_ndim:
        raise OnChipInputError(f"{name} must have at least {min_ndim} axes, got shape {x.shape}")
    if not np.iscomplexobj(x):
        raise OnChipInputError(f"{name} must be complex (I/Q samples), got dtype {x.dtype}")
    return x


def range_fft(adc_CVS: np.ndarray, window: Window = Window.HANNING, n_fft: int | None = None) -> np.ndarray:
    """Range FFT along the last (fast-time sample) axis.

    Parameters
    ----------
    adc_CVS : (..., S) complex ADC samples (usually (C, V, S)).
    window : fast-time window, normalised to unit coherent gain (:func:`window_coeffs`).
    n_fft : FFT length (>= S, zero-padded); default S.

    Returns
    -------
    rng_CVR : (..., R) complex64, ``R = n_fft``; bin ``k`` is range ``k d_max / n_fft`` with
        ``d_max = f_s c / (2 S)`` (``RadarConfig.range_axis_m``): the beat tone ``f_b = 2 S R / c``
        of complex sampling lands at positive frequency.
    """
    x = _check_complex(adc_CVS, "adc_CVS", 1)
    n_s = x.shape[-1]
    n = n_s if n_fft is None else int(n_fft)
    if n < n_s:
        raise OnChipInputError(f"range n_fft={n} is shorter than the {n_s} samples per chirp")
    w = window_coeffs(window, n_s).astype(np.float32)
    return scipy.fft.fft((x * w).astype(np.complex64, copy=False), n=n, axis=-1)


def doppler_fft(rng_CVR: np.ndarray, window: Window = Window.HANNING, n_fft: int | None = None) -> np.ndarray:
    """Doppler FFT along the chirp-loop axis (axis -3), fft-shifted.

    Parameters
    ----------
    rng_CVR : (..., C, V, R) complex range spectra.
    window : slow-time window (unit coherent gain).
    n_fft : Doppler FFT length D (>= C); default C.

    Returns
    -------
    rd_DVR : (..., D, V, R) complex64. Layout: Doppler first (the FFT axis stays in place), then
        virtual channel, then range. Bin ``d`` has radial velocity
        ``(d - D // 2) 2 v_max / D`` (``RadarConfig.velocity_axis_m_s(D)``), zero velocity at
        ``D // 2``, positive = receding: the carrier phase ``4 pi (R_0 + v t) / lambda`` advances by
        ``4 pi v T_c,TDM / lambda`` per loop, a positive frequency for ``v > 0``.
    """
    x = _check_complex(rng_CVR, "rng_CVR", 3)
    n_c = x.shape[-3]
    n = n_c if n_fft is None else int(n_fft)
    if n < n_c:
        raise OnChipInputError(f"Doppler n_fft={n} is shorter than the {n_c} chirp loops")
    w = window_coeffs(window, n_c).astype(np.float32)[:, None, None]
    spec = scipy.fft.fft((x * w).astype(np.complex64, copy=False), n=n, axis=-3)
    return scipy.fft.fftshift(spec, axes=-3)


def remove_static_clutter(x_CVR: np.ndarray) -> np.ndarray:
    """Subtract the mean over chirp loops (axis -3): removes the zero-Doppler (static) return.

    Works on the ADC cube ``adc_CVS`` or on range spectra ``rng_CVR`` alike (the range FFT is
    linear). A static target, and anything else at exactly zero Doppler, disappears.
    """
    x = np.asarray(x_CVR)
    if x.ndim < 3:
        raise OnChipInputError(f"expected (..., C, V, R), got shape {x.shape}")
    return x - x.mean(axis=-3, keepdims=True)


def tdm_phase_compensation(
    x_NV: np.ndarray, doppler_bin_signed_N: np.ndarray, n_tx: int, n_doppler: int
) -> np.ndarray:
    """Remove the Doppler-induced phase of TDM-MIMO from the virtual-channel snapshots.

    TX slot ``tx`` fires ``tx T_c`` after slot 0 of its loop; a target in signed Doppler bin ``k``
    of a ``D``-point Doppler FFT advances ``2 pi k / D`` per loop of ``n_tx T_c``, so the channels
    of slot ``tx`` carry the extra phase ``2 pi k tx / (D n_tx)``:

    .. math:: \\tilde x_{n, v} = x_{n, v} \\exp\\left(-j 2 \\pi k_n \\lfloor v / n_{rx} \\rfloor / (D n_{tx})\\right)

    Parameters
    ----------
    x_NV : (N, V) complex snapshots (one range-Doppler cell across the V virtual channels).
    doppler_bin_signed_N : (N,) signed Doppler bin ``k = d - D // 2`` (may be fractional).
    n_tx : number of TDM TX slots; ``V`` must be a multiple of it (``n_rx = V / n_tx``).
    n_doppler : Doppler FFT length ``D``.
    """
    x = np.asarray(x_NV)
    if x.ndim != 2 or x.shape[1] % n_tx:
        raise OnChipInputError(f"x_NV must be (N, V) with V a multiple of n_tx={n_tx}, got shape {x.shape}")
    k = np.asarray(doppler_bin_signed_N, dtype=float).reshape(-1)
    if k.shape[0] != x.shape[0]:
        raise OnChipInputError(f"{k.shape[0]} Doppler bins for {x.shape[0]} snapshots")
    n_rx = x.shape[1] // n_tx
    tx_V = np.repeat(np.arange(n_tx), n_rx)
    phase_NV = -2.0 * np.pi * k[:, None] * tx_V[None, :] / (n_doppler * n_tx)
    return x * np.exp(1j * phase_NV).astype(np.complex64)


# --------------------------------------------------------------------------------------------
# CFAR
# --------------------------------------------------------------------------------------------
class CfarKind(str, Enum):
    """Cell-averaging or ordered-statistic CFAR."""

    CA = "ca"
    OS = "os"


@dataclass(frozen=True)
class CfarParams:
    """2-D CFAR over the range-Doppler power map.

    The training region of a cell is the rectangle of half-widths ``guard + train`` (range,
    Doppler) minus the guard rectangle of half-widths ``guard``. The range axis is reflected at
    its ends, the Doppler axis wraps (it is circular).

    Parameters
    ----------
    kind : CA (mean of the training cells) or OS (the ``os_rank_fraction`` quantile of them).
    guard_cells : (range, Doppler) guard half-widths [cells].
    train_cells : (range, Doppler) training half-widths beyond the guard [cells].
    pfa : design false-alarm probability per cell on noise; the threshold factor is solved for it
        from the noise statistics of the map (see :func:`cfar_alpha`).
    os_rank_fraction : OS-CFAR rank ``k = round(fraction N_train)`` (Rohling suggests ~3/4).
    """

    kind: CfarKind = CfarKind.CA
    guard_cells: tuple[int, int] = (2, 2)
    train_cells: tuple[int, int] = (6, 4)
    pfa: float = 1e-5
    os_rank_fraction: float = 0.75

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", CfarKind(self.kind))
        g, t = tuple(int(v) for v in self.guard_cells), tuple(int(v) for v in self.train_cells)
        if len(g) != 2 or len(t) != 2 or min(g) < 0 or min(t) < 0 or sum(t) == 0:
            raise OnChipInputError(f"guard_cells {self.guard_cells} / train_cells {self.train_cells} must be 2 ints >= 0 (train not all 0)")
        object.__setattr__(self, "guard_cells", g)
        object.__setattr__(self, "train_cells", t)
        if not 0.0 < self.pfa < 1.0:
            raise OnChipInputError(f"pfa must be in (0, 1), got {self.pfa}")
        if not 0.0 < self.os_rank_fraction <= 1.0:
            raise OnChipInputError(f"os_rank_fraction must be in (0, 1], got {self.os_rank_fraction}")

    @property
    def n_train(self) -> int:
        """Number of training cells ``(2(g_r+t_r)+1)(2(g_d+t_d)+1) - (2 g_r+1)(2 g_d+1)``."""
        (gr, gd), (tr, td) = self.guard_cells, self.train_cells
        return (2 * (gr + tr) + 1) * (2 * (gd + td) + 1) - (2 * gr + 1) * (2 * gd + 1)

    @property
    def os_rank(self) -> int:
        """1-based rank of the OS-CFAR statistic among the sorted training cells."""
        return int(np.clip(round(self.os_rank_fraction * self.n_train), 1, self.n_train))


def _ca_log_pfa(t: float, n_train: int, n_looks: int) -> float:
    """log P_fa of CA-CFAR on Gamma(L)-distributed cells: test ``X > t sum(Z_i)``.

    ``X ~ Gamma(L)``, ``Z = sum_i Z_i ~ Gamma(N L)``, so
    ``P_fa = sum_{k<L} t^k / k! Gamma(NL+k) / Gamma(NL) (1+t)^-(NL+k)``
    (for L = 1 the classic ``(1 + alpha/N)^-N`` with ``alpha = N t``).
    """
    nl = n_train * n_looks
    k = np.arange(n_looks)
    log_terms = k * np.log(t) - special.gammaln(k + 1) + special.gammaln(nl + k) - special.gammaln(nl) - (nl + k) * np.log1p(t)
    return float(special.logsumexp(log_terms))


def _os_pfa(alpha: float, n_train: int, rank: int, n_looks: int) -> float:
    """P_fa of OS-CFAR on Gamma(L) cells: ``P(X > alpha Y_(k))``, ``Y_(k)`` the k-th smallest.

    With ``U = F(Y_(k)) ~ Beta(k, N - k + 1)``: ``P_fa = E[Q_L(alpha F^-1(U))]``.
    """
    def integrand(u: float) -> float:
        y = special.gammaincinv(n_looks, u)
        return special.gammaincc(n_looks, alpha * y) * np.exp(
            special.xlogy(rank - 1, u) + special.xlog1py(n_train - rank, -u) - special.betaln(rank, n_train - rank + 1)
        )

    return float(integrate.quad(integrand, 0.0, 1.0, limit=200, epsabs=1e-14)[0])


@lru_cache(maxsize=64)
def cfar_alpha(kind: CfarKind, n_train: int, pfa: float, n_looks: int = 1, os_rank: int = 1) -> float:
    """Threshold factor on the noise statistic for a design ``pfa``.

    CA: threshold ``= alpha * mean(training)``; OS: threshold ``= alpha * Y_(os_rank)``. The cells
    of the map are taken as the mean of ``n_looks`` independent exponential powers (Gamma(L)
    noise), which is what averaging ``|X|^2`` over L virtual channels of white noise gives.
    """
    kind = CfarKind(kind)
    if kind is CfarKind.CA:
        f = lambda t: _ca_log_pfa(t, n_train, n_looks) - np.log(pfa)  # noqa: E731
        t = optimize.brentq(f, 1e-9, 1e3)
        return float(t * n_train)
    f = lambda a: np.log(max(_os_pfa(a, n_train, os_rank, n_looks), 1e-300)) - np.log(pfa)  # noqa: E731
    return float(optimize.brentq(f, 1e-6, 1e4))


@lru_cache(maxsize=64)
def _os_noise_mean_factor(n_train: int, rank: int, n_looks: int) -> float:
    """``E[Y_(k)]`` for unit-mean Gamma(L) cells (divides the OS statistic to estimate the mean)."""
    val = integrate.quad(
        lambda u: special.gammaincinv(n_looks, u)
        * np.exp(special.xlogy(rank - 1, u) + special.xlog1py(n_train - rank, -u) - special.betaln(rank, n_train - rank + 1)),
        0.0,
        1.0,
        limit=200,
    )[0]
    return float(val / n_looks)


@dataclass(frozen=True)
class CfarResult:
    """CFAR output on a (R, D) map: detections, threshold, noise-mean estimate, SNR [dB]."""

    mask_RD: np.ndarray
    threshold_RD: np.ndarray
    noise_RD: np.ndarray
    snr_db_RD: np.ndarray


def _pad_rd(p_RD: np.ndarray, hr: int, hd: int) -> np.ndarray:
    p = np.pad(p_RD, ((hr, hr), (0, 0)), mode="symmetric")
    return np.pad(p, ((0, 0), (hd, hd)), mode="wrap")


def cfar_2d(power_RD: np.ndarray, params: CfarParams = CfarParams(), n_looks: int = 1) -> CfarResult:
    """2-D CA- or OS-CFAR on a non-negative power map (range, Doppler).

    CA uses box sums (``scipy.ndimage.uniform_filter``: outer box minus guard box); OS sorts the
    training cells of each cell's sliding window (``np.partition`` on a strided view).

    Parameters
    ----------
    power_RD : (R, D) non-negative power map (mean over ``n_looks`` channels of ``|X|^2``).
    params : window shape, kind and design P_fa.
    n_looks : number of independent powers averaged per cell (sets the noise distribution).

    Returns
    -------
    CfarResult with ``mask_RD`` (cell > threshold), ``threshold_RD``, ``noise_RD`` (estimate of the
    noise mean) and ``snr_db_RD = 10 log10(P / noise)``.
    """
    p = np.asarray(power_RD, dtype=np.float64)
    if p.ndim != 2:
        raise OnChipInputError(f"power_RD must be (R, D), got shape {p.shape}")
    (gr, gd), (tr, td) = params.guard_cells, params.train_cells
    hr, hd = gr + tr, gd + td
    n_r, n_d = p.shape
    if 2 * hr + 1 > n_r or 2 * hd + 1 > n_d:
        raise OnChipInputError(f"CFAR window {2 * hr + 1} x {2 * hd + 1} does not fit the map {p.shape}")
    n_train = params.n_train
    if params.kind is CfarKind.CA:
        mode = ("reflect", "wrap")
        outer = ndimage.uniform_filter(p, size=(2 * hr + 1, 2 * hd + 1), mode=mode) * ((2 * hr + 1) * (2 * hd + 1))
        inner = ndimage.uniform_filter(p, size=(2 * gr + 1, 2 * gd + 1), mode=mode) * ((2 * gr + 1) * (2 * gd + 1))
        noise = np.maximum(outer - inner, 0.0) / n_train
        alpha = cfar_alpha(CfarKind.CA, n_train, params.pfa, n_looks)
        threshold = alpha * noise
    else:
        win = np.lib.stride_tricks.sliding_window_view(_pad_rd(p, hr, hd), (2 * hr + 1, 2 * hd + 1))
        keep = np.ones((2 * hr + 1, 2 * hd + 1), dtype=bool)
        keep[tr : tr + 2 * gr + 1, td : td + 2 * gd + 1] = False
        train = win.reshape(n_r, n_d, -1)[:, :, keep.ravel()]
        k = params.os_rank
        stat = np.partition(train, k - 1, axis=-1)[:, :, k - 1]
        alpha = cfar_alpha(CfarKind.OS, n_train, params.pfa, n_looks, k)
        threshold = alpha * stat
        noise = stat / _os_noise_mean_factor(n_train, k, n_looks)
    with np.errstate(divide="ignore", invalid="ignore"):
        snr_db = 10.0 * np.log10(p / noise)
    return CfarResult(mask_RD=p > threshold, threshold_RD=threshold, noise_RD=noise, snr_db_RD=snr_db)


class PeakGrouping(str, Enum):
    """Which neighbours a detection must beat to be kept (TI's ``peakGrouping`` options)."""

    NONE = "none"
    RANGE = "range"
    """Local maxima along range only: one detection per Doppler bin per range lobe (a compact
    target's 5-bin range lobe becomes one point; targets spread over Doppler keep their bins)."""
    DOPPLER = "doppler"
    """Local maxima along Doppler only (TI's ``peakGroupingCfg`` with only the Doppler direction
    enabled): a return's Doppler main lobe (the Hann window spreads a tone over +/-2 bins) becomes
    the one cell at its Doppler peak; the range bins and angles of an extended object stay."""
    RANGE_DOPPLER = "range_doppler"
    """3 x 3 local maxima: about one detection per object."""


def local_maxima_RD(power_RD: np.ndarray, mask_RD: np.ndarray | None = None,
                    grouping: PeakGrouping = PeakGrouping.RANGE_DOPPLER) -> np.ndarray:
    """Peak grouping: keep cells that are the maximum of their neighbourhood (3 x 3, 3 along range or 3 along Doppler).

    Range ends are clamped, the Doppler axis wraps. Returns a boolean (R, D) mask (and-ed with
    ``mask_RD`` when given).
    """
    p = np.asarray(power_RD)
    size = {PeakGrouping.RANGE_DOPPLER: (3, 3), PeakGrouping.RANGE: (3, 1), PeakGrouping.DOPPLER: (1, 3)}[PeakGrouping(grouping)]
    peak = p >= ndimage.maximum_filter(p, size=size, mode=("nearest", "wrap"))
    return peak if mask_RD is None else peak & mask_RD


# --------------------------------------------------------------------------------------------
# Angle estimation from the array geometry
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VirtualGrid:
    """The virtual array placed on a regular (azimuth y, elevation z) grid.

    ``index_V2`` is each channel's (az, el) grid index; ``spacing_m`` the grid step per axis
    (``nan`` on an axis with a single row: no angle information there); ``shape`` the grid size.
    ``select_VG`` maps channel snapshots onto the flattened grid (duplicates averaged).
    """

    index_V2: np.ndarray
    spacing_m: tuple[float, float]
    shape: tuple[int, int]
    select_VG: np.ndarray

    @property
    def has_azimuth(self) -> bool:
        return self.shape[0] > 1

    @property
    def has_elevation(self) -> bool:
        return self.shape[1] > 1


def _axis_grid(coord_V: np.ndarray, tol_m: float) -> tuple[np.ndarray, float]:
    span = coord_V - coord_V.min()
    steps = np.unique(np.round(span / tol_m) * tol_m)
    steps = steps[steps > tol_m]
    if steps.size == 0:
        return np.zeros(coord_V.shape[0], dtype=int), float("nan")
    d = steps.min()
    idx = np.round(span / d)
    if np.max(np.abs(idx * d - span)) > tol_m:
        raise OnChipInputError(f"virtual positions {coord_V} do not lie on a regular grid of step {d:.6g} m")
    return idx.astype(int), float(d)


def virtual_grid(array: AntennaArray, wavelength_m: float) -> VirtualGrid:
    """Place ``array.virtual_pos_m`` on a regular (y, z) grid (step = smallest spacing per axis).

    The x coordinate (along boresight) is ignored. An axis on which all virtual elements share
    one coordinate gives no angle (IWR1843 preset: no elevation -> ``z = 0``).
    """
    pos = array.virtual_pos_m
    tol = 1e-3 * wavelength_m
    iy, dy = _axis_grid(pos[:, 1], tol)
    iz, dz = _axis_grid(pos[:, 2], tol)
    shape = (int(iy.max()) + 1, int(iz.max()) + 1)
    flat = iy * shape[1] + iz
    sel = np.zeros((pos.shape[0], shape[0] * shape[1]))
    sel[np.arange(pos.shape[0]), flat] = 1.0
    sel /= np.maximum(sel.sum(axis=0, keepdims=True), 1.0)
    return VirtualGrid(index_V2=np.stack([iy, iz], axis=1), spacing_m=(dy, dz), shape=shape, select_VG=sel)


def estimate_direction(
    x_NV: np.ndarray, grid: VirtualGrid, wavelength_m: float, n_fft_az: int = 64, n_fft_el: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """Direction cosines from a zero-padded 1-D or 2-D FFT over the filled virtual grid.

    The snapshot on grid cell (m_y, m_z) is ``exp(-j 2 pi (u_y m_y d_y + u_z m_z d_z) / lambda)``;
    the FFT peak at spatial frequency ``f`` (cycles per element, in [-1/2, 1/2)) gives
    ``u = -f lambda / d`` per axis; ``u_x = sqrt(1 - u_y^2 - u_z^2)`` (in front of the radar).
    Empty grid cells (ODS corner) are zeros. Unambiguous only for ``d <= lambda / 2``.

    Parameters
    ----------
    x_NV : (N, V) complex snapshots (after TDM compensation).
    grid : from :func:`virtual_grid`.
    n_fft_az, n_fft_el : FFT lengths per axis (an axis without extent uses length 1).

    Returns
    -------
    u_N3 : (N, 3) unit direction vectors in the radar frame.
    peak_power_N : (N,) |FFT|^2 at the peak (beamformed power).
    """
    x = np.asarray(x_NV)
    n = x.shape[0]
    ny, nz = grid.shape
    fy = max(n_fft_az, ny) if grid.has_azimuth else 1
    fz = max(n_fft_el, nz) if grid.has_elevation else 1
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0)
    g = (x @ grid.select_VG.astype(x.dtype)).reshape(n, ny, nz)
    spec = np.abs(scipy.fft.fft2(g, s=(fy, fz), axes=(1, 2))) ** 2
    flat = spec.reshape(n, -1).argmax(axis=1)
    ky, kz = np.unravel_index(flat, (fy, fz))
    f_y = ((ky + fy // 2) % fy - fy // 2) / fy
    f_z = ((kz + fz // 2) % fz - fz // 2) / fz
    u_y = -f_y * wavelength_m / grid.spacing_m[0] if grid.has_azimuth else np.zeros(n)
    u_z = -f_z * wavelength_m / grid.spacing_m[1] if grid.has_elevation else np.zeros(n)
    norm = np.hypot(u_y, u_z)
    scale = np.where(norm > 1.0, 1.0 / np.maximum(norm, 1e-12), 1.0)  # outside the visible region
    u_y, u_z = u_y * scale, u_z * scale
    u_x = np.sqrt(np.clip(1.0 - u_y**2 - u_z**2, 0.0, 1.0))
    return np.stack([u_x, u_y, u_z], axis=1), spec.reshape(n, -1)[np.arange(n), flat]


# --------------------------------------------------------------------------------------------
# Point cloud
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PointCloudParams:
    """Parameters of the on-chip point-cloud chain.

    Parameters
    ----------
    range_window, doppler_window : FFT windows.
    n_fft_range, n_fft_doppler : FFT lengths (None: samples / loops).
    n_fft_az, n_fft_el : zero-padded angle FFT lengths.
    cfar : CFAR parameters.
    peak_grouping : `PeakGrouping` (True = RANGE_DOPPLER, False = NONE). Default NONE: 3 x 3
        grouping leaves about one detection per object (10-30 a frame, too few for a 10-sample
        RANSAC); grouping along range only leaves 15-30, and flights on them were measurably worse
        (the flight-regression suite failed 4 of 8 with RANGE, 1 of 8 with NONE). Without grouping a
        strong moving target (a walker) yields a cluster of 15-25 detections; the ego-velocity
        solvers' prior (the previous frame's estimate) resolves the ambiguity that can cause.
    remove_static_clutter : subtract the mean over chirps (drops zero-Doppler returns).
    tdm_compensation : correct the TDM-MIMO Doppler phase before the angle FFT.
    min_range_m, max_range_m : range gate (removes the DC / antenna-coupling bins near 0).
    max_points : keep at most this many detections, strongest SNR first.
    """

    range_window: Window = Window.HANN
    doppler_window: Window = Window.HANN
    n_fft_range: int | None = None
    n_fft_doppler: int | None = None
    n_fft_az: int = 64
    n_fft_el: int = 32
    cfar: CfarParams = field(default_factory=CfarParams)
    peak_grouping: PeakGrouping | bool = PeakGrouping.NONE
    remove_static_clutter: bool = False
    tdm_compensation: bool = True
    min_range_m: float = 0.25
    max_range_m: float = float("inf")
    max_points: int = 256

    def __post_init__(self) -> None:
        object.__setattr__(self, "range_window", Window(self.range_window))
        object.__setattr__(self, "doppler_window", Window(self.doppler_window))
        if self.max_points < 1:
            raise OnChipInputError(f"max_points must be >= 1, got {self.max_points}")
        if not (0.0 <= self.min_range_m < self.max_range_m):
            raise OnChipInputError(f"need 0 <= min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}")
        if self.n_fft_az < 1 or self.n_fft_el < 1:
            raise OnChipInputError("angle FFT lengths must be >= 1")


@dataclass(frozen=True)
class PointCloud:
    """On-chip output of one frame.

    ``detections_N5``: (N, 5) float64 ``[x, y, z, radial_velocity_m_s, snr_db]`` in the radar frame
    (x boresight, y left, z up; velocity positive = receding), strongest first.
    ``rd_power_RD``: (R, D) mean over virtual channels of ``|rd|^2`` (fft-shifted Doppler), for
    plots; ``range_axis_m`` (R,), ``velocity_axis_m_s`` (D,). ``rd_index_N2``: (range, Doppler)
    bin of each detection. ``reason``: why the cloud is empty when it is for a known cause.
    """

    detections_N5: np.ndarray
    rd_power_RD: np.ndarray
    range_axis_m: np.ndarray
    velocity_axis_m_s: np.ndarray
    rd_index_N2: np.ndarray
    n_cfar_detections: int
    reason: str = ""

    @property
    def n_points(self) -> int:
        return int(self.detections_N5.shape[0])

    @property
    def rd_power_db_RD(self) -> np.ndarray:
        """``10 log10`` of the power map (floored at 1e-30)."""
        return 10.0 * np.log10(np.maximum(self.rd_power_RD, 1e-30))


def _validate_cube(cube: np.ndarray, radar: RadarConfig, shape: tuple[int, ...] | None = None,
                   name: str = "adc_CVS", axes: str = "(loops C, virtual V, samples S)",
                   what: str = "samples", kind: str = "complex (I/Q samples)") -> np.ndarray:
    """``cube`` as an array of ``shape`` (default ``radar.adc_shape``), complex and finite, or OnChipInputError."""
    x = np.asarray(cube)
    want = radar.adc_shape if shape is None else shape
    if x.shape != want:
        raise OnChipInputError(f"{name} shape {x.shape} does not match {radar.name}'s {axes} = {want}")
    if not np.iscomplexobj(x):
        raise OnChipInputError(f"{name} must be {kind}, got dtype {x.dtype}")
    if not np.all(np.isfinite(x)):
        raise OnChipInputError(f"{name} has {int(np.sum(~np.isfinite(x)))} non-finite {what} (NaN/inf)")
    return x


def point_cloud(adc_CVS: np.ndarray, radar: RadarConfig, params: PointCloudParams = PointCloudParams()) -> PointCloud:
    """The on-chip chain: range FFT -> (clutter removal) -> Doppler FFT -> CFAR -> peaks -> angle.

    Detection ``n`` at range bin ``r``, Doppler bin ``d`` and direction ``u`` (from
    :func:`estimate_direction` on the TDM-compensated snapshot ``rd[d, :, r]``) is placed at
    ``p = r_r u`` with radial velocity from ``RadarConfig.velocity_axis_m_s``; its SNR is the
    cell's power over the CFAR noise estimate.

    Raises
    ------
    OnChipInputError
        Wrong shape (must equal ``radar.adc_shape``), non-complex dtype, non-finite samples.
        An all-zero cube returns an empty cloud with ``reason="all-zero input"``.
    """
    x = _validate_cube(adc_CVS, radar)
    return _point_cloud_of_spectra(range_fft(x, params.range_window, params.n_fft_range), radar, params, not np.any(x))


def point_cloud_from_range(rng_CVR: np.ndarray, radar: RadarConfig, params: PointCloudParams = PointCloudParams()) -> PointCloud:
    """The on-chip chain from its range spectra on: what :func:`point_cloud` does after its range FFT.

    ``rng_CVR`` (C, V, R) complex: ``range_fft(adc_CVS, params.range_window, params.n_fft_range)``,
    e.g. as ``radar_emulator.range_domain.synthesize_range`` makes it without the samples (the
    caller keeps the window and FFT length the same as ``params``'). Same errors as
    :func:`point_cloud`; an all-zero input gives an empty cloud.
    """
    C, V, S = radar.adc_shape
    x = _validate_cube(rng_CVR, radar, (C, V, int(params.n_fft_range or S)), "rng_CVR",
                       "(loops C, virtual V, bins R)", "values", "complex")
    return _point_cloud_of_spectra(x.astype(np.complex64, copy=False), radar, params, not np.any(x))


def _point_cloud_of_spectra(rng: np.ndarray, radar: RadarConfig, params: PointCloudParams, all_zero: bool) -> PointCloud:
    if params.remove_static_clutter:
        rng = remove_static_clutter(rng)
    rd_DVR = doppler_fft(rng, params.doppler_window, params.n_fft_doppler)
    n_d, n_v, n_r = rd_DVR.shape
    power_RD = np.mean(np.abs(rd_DVR) ** 2, axis=1).T.astype(np.float64)
    r_axis = radar.range_axis_m(n_r)
    v_axis = radar.velocity_axis_m_s(n_d)
    if all_zero:
        return PointCloud(np.zeros((0, 5)), power_RD, r_axis, v_axis, np.zeros((0, 2), int), 0, "all-zero input")
    cf = cfar_2d(power_RD, params.cfar, n_looks=n_v)
    mask = cf.mask_RD & ((r_axis >= params.min_range_m) & (r_axis <= params.max_range_m))[:, None]
    n_cfar = int(mask.sum())
    grouping = params.peak_grouping
    grouping = {True: PeakGrouping.RANGE_DOPPLER, False: PeakGrouping.NONE}.get(grouping, grouping)
    if PeakGrouping(grouping) is not PeakGrouping.NONE:
        mask = local_maxima_RD(power_RD, mask, PeakGrouping(grouping))
    ir, idop = np.nonzero(mask)
    snr = cf.snr_db_RD[ir, idop]
    order = np.argsort(-snr, kind="stable")[: params.max_points]
    ir, idop, snr = ir[order], idop[order], snr[order]
    snap_NV = rd_DVR[idop, :, ir]
    if params.tdm_compensation:
        snap_NV = tdm_phase_compensation(snap_NV, idop - n_d // 2, radar.array.n_tx, n_d)
    grid = virtual_grid(radar.array, radar.wavelength_m)
    u_N3, _ = estimate_direction(snap_NV, grid, radar.wavelength_m, params.n_fft_az, params.n_fft_el)
    det = np.column_stack([r_axis[ir][:, None] * u_N3, v_axis[idop], snr]) if ir.size else np.zeros((0, 5))
    reason = "" if ir.size else "no CFAR detections"
    return PointCloud(det, power_RD, r_axis, v_axis, np.stack([ir, idop], axis=1), n_cfar, reason)
