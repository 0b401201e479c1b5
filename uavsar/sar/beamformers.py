"""Beamformers for the synthetic array, in one registry.

Signal model
------------
Element ``i`` (two-way phase centre :math:`\\mathbf q_i`, see `uavsar.sar.geometry`) records, after
the range FFT referenced to the middle ADC sample (`range_compress`), for a point target at
:math:`\\mathbf s`

.. math:: y_i(r) = A\\, K(r - R_i)\\, e^{j \\kappa R_i}, \\qquad R_i = |\\mathbf s - \\mathbf q_i|,
          \\qquad \\kappa = 4 \\pi / \\lambda ,

with :math:`K` the real, symmetric range kernel of the window and :math:`\\lambda` taken at the centre
of the ADC window. The **4 pi** (not 2 pi) is the round trip: moving the radar by :math:`\\delta`
changes the path by :math:`2\\delta`, so a synthetic aperture of length :math:`L` acts like a
one-way aperture of :math:`2L`.

1. ``DAS_FAR_FIELD`` (the paper's eq. 3): far-field steering :math:`R_i \\approx R - \\mathbf u \\cdot
   \\mathbf q_i`, :math:`\\mathbf u(\\theta) = (\\cos\\theta, \\sin\\theta, 0)`,

   .. math:: I(r, \\theta) = \\frac1N \\sum_i y_i(r)\\, e^{+j \\kappa\\, \\mathbf u(\\theta) \\cdot \\mathbf q_i}

   computed as one matrix product over the raw samples, then the windowed range FFT: a 90 x 90
   range-angle image (`AngleGrid.paper`: -90..+88 deg in 2 deg steps, 90 angles; 90 range bins
   0..12.16 m of the 12.29 m span).
2. ``BACKPROJECTION`` (near field): :math:`I(\\mathbf p) = \\frac1N \\sum_i y_i(|\\mathbf p - \\mathbf q_i|)
   e^{-j\\kappa |\\mathbf p - \\mathbf q_i|}` on the Cartesian grid, computed by *factorised*
   backprojection: the aperture is cut into ``M`` sub-apertures (whole frames, or blocks of loops
   when the motion is fast), each short enough that its own far field starts before
   ``far_field_min_range_m`` (edge phase error :math:`\\kappa \\ell^2 / 2R \\le \\pi / 8`, i.e.
   :math:`\\ell \\le \\sqrt{\\pi R_{min} / 4\\kappa}` from its centre :math:`\\mathbf c_m`); each
   sub-aperture is beamformed far-field on a fine direction-sine grid and range-compressed on an
   up-sampled range axis (matrix product + FFT), and every pixel then sums the ``M`` sub-beams
   interpolated at its own direction and range from :math:`\\mathbf c_m` with the exact phase
   :math:`e^{-j\\kappa |\\mathbf p - \\mathbf c_m|}`. Range migration across the full aperture and
   the wavefront curvature between sub-apertures are exact; the far-field distance of the full
   0.15 m aperture (two-way :math:`4 L^2/\\lambda \\approx 23` m; :math:`2L^2/\\lambda \\approx 11.6` m
   one-way) is longer than any room, which is why this beamformer exists.

No Python loop over elements, angles or pixels: matrix products, FFTs and gathers.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from functools import cached_property
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.fft

from uavsar.radar_config import RadarConfig
from uavsar.sar.geometry import SyntheticAperture, wavenumber_two_way_rad_m
from uavsar.sar.tapers import NO_WEIGHTING, ApertureWeighting, Taper, channel_weights_V, weighted_aperture


class BeamformerError(ValueError):
    """Bad beamformer parameters or inputs."""


# ----------------------------------------------------------------------------------------------
# grids and images


class RangeWindow(str, Enum):
    """Fast-time taper of the range FFT."""

    HANN = "hann"
    HAMMING = "hamming"
    RECT = "rect"


def window_S(kind: RangeWindow, n: int) -> np.ndarray:
    """Symmetric window of length ``n`` (float32)."""
    if kind is RangeWindow.HANN:
        w = np.hanning(n)
    elif kind is RangeWindow.HAMMING:
        w = np.hamming(n)
    else:
        w = np.ones(n)
    return w.astype(np.float32)


def range_compress(x_S: np.ndarray, radar: RadarConfig, *, n_fft: int | None = None, window: RangeWindow = RangeWindow.HANN) -> np.ndarray:
    """Windowed range FFT along the last axis, referenced to the middle sample.

    .. math:: Y[m] = \\frac{1}{\\sum_n w_n} \\sum_n w_n x_n e^{-j 2\\pi m (n - n_c) / N_{fft}},
              \\qquad n_c = (S - 1)/2 ,

    so a tone :math:`e^{j(\\phi + 2\\pi \\beta n)}` gives :math:`Y[m] = e^{j(\\phi + 2\\pi\\beta n_c)} K(m)`
    with a real kernel :math:`K`: the phase of a target is the carrier phase at the window's centre
    frequency in every bin, and interpolating :math:`Y` in range does not rotate it.
    Bin ``m`` is range :math:`m\\, d_{max} / N_{fft}`. Unit-amplitude tone -> peak 1.
    """
    x = np.asarray(x_S)
    S = x.shape[-1]
    if S != radar.chirp.n_samples:
        raise BeamformerError(f"last axis must be the {radar.chirp.n_samples} samples, got shape {x.shape}")
    n = n_fft or S
    w = window_S(window, S)
    spec = scipy.fft.fft(x * w, n=n, axis=-1)  # keeps complex64 (numpy's would upcast)
    m = np.arange(n)
    corr = (np.exp(1j * (2 * np.pi * m * ((S - 1) / 2.0) / n)) / w.sum()).astype(np.complex64)
    spec *= corr
    return spec.astype(np.complex64, copy=False)


def range_axis_m(radar: RadarConfig, n_fft: int | None = None) -> np.ndarray:
    """Range of each bin of an ``n_fft``-point range FFT [m]."""
    return radar.range_axis_m(n_fft)


@dataclass(frozen=True)
class AngleGrid:
    """Uniform azimuth grid ``theta_k = lo + k step``, k = 0..n-1 [deg]; 0 = boresight, + = left."""

    lo_deg: float
    step_deg: float
    n: int

    def __post_init__(self) -> None:
        if self.n < 1 or not self.step_deg > 0:
            raise BeamformerError(f"angle grid needs n >= 1 and step > 0, got n={self.n}, step={self.step_deg}")
        if self.lo_deg < -90.0 - 1e-9 or self.hi_deg > 90.0 + 1e-9:
            raise BeamformerError(f"angles must lie in [-90, 90] deg, got {self.lo_deg}..{self.hi_deg}")

    @property
    def hi_deg(self) -> float:
        return self.lo_deg + (self.n - 1) * self.step_deg

    @property
    def angles_deg(self) -> np.ndarray:
        return self.lo_deg + self.step_deg * np.arange(self.n)

    @property
    def angles_rad(self) -> np.ndarray:
        return np.deg2rad(self.angles_deg)

    @classmethod
    def paper(cls) -> "AngleGrid":
        """-90..+88 deg in 2 deg steps: 90 angles, so the image is 90 x 90 (one edge of the
        symmetric -90..+90 span is dropped, as an FFT grid would)."""
        return cls(-90.0, 2.0, 90)

    @classmethod
    def around(cls, centre_deg: float, half_width_deg: float, step_deg: float) -> "AngleGrid":
        """A fine grid ``centre +- half_width`` (clipped to [-90, 90])."""
        lo = max(-90.0, centre_deg - half_width_deg)
        hi = min(90.0, centre_deg + half_width_deg)
        return cls(lo, step_deg, int(np.floor((hi - lo) / step_deg + 1e-9)) + 1)


@dataclass(frozen=True)
class CartesianGrid:
    """The model's Cartesian grid in the image frame (x boresight rows, y left columns), z = ``z_m``.

    Default: x = 0, 0.1, ..., 12.2 m (123 rows); y pixel centres at +-0.05, ..., +-12.25 m
    (246 columns, symmetric about boresight, none on it); shape (123, 246).
    """

    x0_m: float = 0.0
    dx_m: float = 0.1
    nx: int = 123
    dy_m: float = 0.1
    ny: int = 246
    z_m: float = 0.0

    def __post_init__(self) -> None:
        if self.nx < 1 or self.ny < 1 or not (self.dx_m > 0 and self.dy_m > 0):
            raise BeamformerError(f"bad Cartesian grid {self}")

    @property
    def x_m(self) -> np.ndarray:
        return self.x0_m + self.dx_m * np.arange(self.nx)

    @property
    def y_m(self) -> np.ndarray:
        return (np.arange(self.ny) - (self.ny - 1) / 2.0) * self.dy_m

    @property
    def shape(self) -> tuple[int, int]:
        return (self.nx, self.ny)

    def points_XY3(self) -> np.ndarray:
        """Pixel centres (nx, ny, 3) [m]."""
        X, Y = np.meshgrid(self.x_m, self.y_m, indexing="ij")
        return np.stack([X, Y, np.full_like(X, self.z_m)], axis=-1)


@dataclass(frozen=True)
class PolarImage:
    """Range-angle image ``img_RA`` (range bins, angles): complex (coherent) or real magnitude."""

    img_RA: np.ndarray
    range_m: np.ndarray
    angle_rad: np.ndarray


@dataclass(frozen=True)
class CartesianImage:
    """Cartesian image ``img_XY`` (x rows, y columns) on ``grid``, complex or real magnitude."""

    img_XY: np.ndarray
    grid: CartesianGrid


# ----------------------------------------------------------------------------------------------
# steering


def cexp(phase: np.ndarray) -> np.ndarray:
    """``exp(j phase)`` as complex64 via float32 cos/sin.

    Phases here are at most ``kappa * 17 m ~ 3e4`` rad, where a float32 carries 2e-3 rad: well
    inside the pi/8 budget of coherent summation, and float32 cos/sin reduce such arguments exactly.
    """
    ph = np.asarray(phase, dtype=np.float32)
    out = np.empty(ph.shape, dtype=np.complex64)
    np.cos(ph, out=out.real)
    np.sin(ph, out=out.imag)
    return out


def _az_phase(q_N3: np.ndarray, angles_rad: np.ndarray, kappa_rad_m: float) -> np.ndarray:
    """:math:`\\kappa\\, \\mathbf u(\\theta_k) \\cdot \\mathbf q_i` for q (..., N, 3) -> (..., K, N) float32."""
    q = np.asarray(q_N3, dtype=float)
    kqx = (kappa_rad_m * q[..., 0]).astype(np.float32)[..., None, :]
    kqy = (kappa_rad_m * q[..., 1]).astype(np.float32)[..., None, :]
    c = np.cos(angles_rad).astype(np.float32)[:, None]
    s = np.sin(angles_rad).astype(np.float32)[:, None]
    out = c * kqx
    out += s * kqy
    return out


def steering_KN(q_N3: np.ndarray, angles_rad: np.ndarray, kappa_rad_m: float) -> np.ndarray:
    """Far-field steering matrix :math:`E_{ki} = e^{+j\\kappa\\, \\mathbf u(\\theta_k)\\cdot\\mathbf q_i}`, (K, N) complex64.

    In-plane steering (:math:`u_z = 0`): the image is the azimuth plane of the image frame.
    """
    return cexp(_az_phase(q_N3, angles_rad, kappa_rad_m))


# ----------------------------------------------------------------------------------------------
# beamformers


class BeamformerKind(str, Enum):
    """Registered beamformers."""

    DAS_FAR_FIELD = "das_far_field"
    BACKPROJECTION = "backprojection"
    MVDR = "mvdr"
    MVDR_ROBUST = "mvdr_robust"


@runtime_checkable
class Beamformer(Protocol):
    """A configured beamformer: aperture in, coherent image out."""

    kind: BeamformerKind

    def __call__(self, aperture: SyntheticAperture) -> PolarImage | CartesianImage: ...


@dataclass(frozen=True)
class DelayAndSum:
    """Far-field delay-and-sum, the paper's eq. (3), then the windowed range FFT.

    Parameters
    ----------
    angles : azimuth grid (default: the paper's 90 angles).
    window : range taper.
    n_fft : range FFT length (default: the sample count, 90 bins).
    weighting : element weights (`uavsar.sar.tapers`; default none: every weight 1).
    """

    angles: AngleGrid = AngleGrid.paper()
    window: RangeWindow = RangeWindow.HANN
    n_fft: int | None = None
    weighting: ApertureWeighting = NO_WEIGHTING
    kind: BeamformerKind = BeamformerKind.DAS_FAR_FIELD

    def __call__(self, aperture: SyntheticAperture) -> PolarImage:
        aperture = weighted_aperture(aperture, self.weighting)
        radar = aperture.radar
        kappa = wavenumber_two_way_rad_m(radar)
        th = self.angles.angles_rad
        E_KN = steering_KN(aperture.q_N3, th, kappa)
        b_KS = (E_KN @ aperture.x_NS) * np.float32(1.0 / aperture.n_elements)
        img_KR = range_compress(b_KS, radar, n_fft=self.n_fft, window=self.window)
        return PolarImage(img_KR.T, range_axis_m(radar, self.n_fft or radar.chirp.n_samples), th)


def _sub_aperture_count(aperture: SyntheticAperture, max_radius_m: float) -> int:
    """Smallest divisor ``n`` of the loop count such that every block of ``C / n`` loops of a frame
    has all its phase centres within ``max_radius_m`` of the block centroid."""
    F, C, V = aperture.n_frames, aperture.n_loops, aperture.n_virtual
    q = aperture.q_N3.reshape(F, C, V, 3)
    for n in (d for d in range(1, C + 1) if C % d == 0):
        blocks = q.reshape(F, n, (C // n) * V, 3)
        centre = blocks.mean(axis=2, keepdims=True)
        if np.sqrt(((blocks - centre) ** 2).sum(-1)).max() <= max_radius_m:
            return n
    return C


def sub_steering_MKJ(rel_MJ3: np.ndarray, angles_rad: np.ndarray, kappa_rad_m: float, L: int, V: int) -> np.ndarray:
    """Steering matrices of M sub-apertures, (M, K, J = L V) complex64, for element offsets
    ``rel_MJ3`` from each sub-aperture centre (L loops of V virtual channels each).

    With the motion constant within a sub-aperture the offsets separate, :math:`\\mathbf q_{lv} =
    \\mathbf a_l + \\mathbf b_v` (loop start + channel offset incl. its TX-time displacement), and so
    does the steering, :math:`E_{k,lv} = e^{j\\kappa \\mathbf u_k\\cdot\\mathbf a_l} e^{j\\kappa \\mathbf u_k\\cdot\\mathbf b_v}`:
    K (L + V) complex exponentials and one product instead of K L V exponentials. Used when the
    separation holds to 1e-3 rad of phase; the direct form otherwise.
    """
    M = rel_MJ3.shape[0]
    rel = rel_MJ3.reshape(M, L, V, 3)
    a_ML3 = rel[:, :, 0, :]
    b_MV3 = rel[:, 0, :, :] - rel[:, :1, 0, :]
    resid = rel - a_ML3[:, :, None, :] - b_MV3[:, None, :, :]
    if L * V > 2 * (L + V) and kappa_rad_m * float(np.abs(resid).max()) <= 1e-3:
        A_MKL = cexp(_az_phase(a_ML3, angles_rad, kappa_rad_m))
        B_MKV = cexp(_az_phase(b_MV3, angles_rad, kappa_rad_m))
        return np.multiply(A_MKL[:, :, :, None], B_MKV[:, :, None, :]).reshape(M, angles_rad.size, L * V)
    return cexp(_az_phase(rel_MJ3, angles_rad, kappa_rad_m))


@dataclass(frozen=True)
class Backprojection:
    """Near-field backprojection (factorised), onto the Cartesian grid or arbitrary points.

    Parameters
    ----------
    grid : output grid of ``__call__``.
    theta_step_deg : angle step of the sub-aperture beams at boresight (linear interpolation
        between them); the beams are uniform in :math:`\\sin\\theta` with step
        :math:`\\le \\sin(\\theta_{step})` (`sine_grid`), where a sub-aperture's beam has a constant width.
        A sub-aperture within 15.5 mm of its centre has a main lobe of about 7 deg null to null at
        boresight; 1 deg keeps the interpolation loss at the peak near 3 %.
    range_upsample : zero-padding factor of the range FFT (nearest-bin lookup; 4 -> 3.4 cm steps,
        at most 1/8 of a range bin off: amplitude loss about 1 % on the Hann kernel, no phase error
        because the kernel is real).
    far_field_min_range_m : nearest range at which each sub-aperture is in its own far field
        (sets the sub-aperture length; see the module docstring).
    window : range taper.
    weighting : element weights (`uavsar.sar.tapers`; default none: every weight 1).
    """

    grid: CartesianGrid = CartesianGrid()
    theta_step_deg: float = 1.0
    range_upsample: int = 4
    far_field_min_range_m: float = 1.0
    window: RangeWindow = RangeWindow.HANN
    weighting: ApertureWeighting = NO_WEIGHTING
    kind: BeamformerKind = BeamformerKind.BACKPROJECTION

    def __post_init__(self) -> None:
        if not 0 < self.theta_step_deg <= 10 or self.range_upsample < 1 or not self.far_field_min_range_m > 0:
            raise BeamformerError(f"bad backprojection parameters {self}")

    @cached_property
    def _grid_points(self) -> np.ndarray:
        return self.grid.points_XY3().reshape(-1, 3).astype(np.float32)

    def _grid_in_range(self, max_range_m: float) -> np.ndarray:
        """Flat indices of the grid pixels within ``max_range_m`` of the image origin (the others
        are beyond the unambiguous range of every sub-aperture, to within the aperture's size)."""
        key = ("_in_range", round(max_range_m, 6))
        cache = self.__dict__.setdefault("_cache", {})
        if key not in cache:
            p = self._grid_points
            cache[key] = np.flatnonzero(np.linalg.norm(p, axis=1) <= max_range_m + 0.1)
        return cache[key]

    def sine_grid(self) -> np.ndarray:
        """Direction sines :math:`s_k = -1 + k\\,\\Delta s` of the sub-aperture beams, k = 0..K-1, covering
        [-1, 1] with :math:`\\Delta s \\le \\sin(\\theta_{step})`.

        A sub-aperture's beam has a constant width in :math:`\\sin\\theta` (:math:`\\lambda / 2\\ell`), so a
        uniform sine grid samples it as finely at 60 deg as at boresight with 36 % fewer beams than
        a uniform 1 deg grid; and a pixel's grid position is then :math:`dy / \\rho`, no arctangent.
        """
        K = int(np.ceil(2.0 / np.sin(np.deg2rad(self.theta_step_deg)) - 1e-9)) + 1
        return np.linspace(-1.0, 1.0, K)

    def sub_beams(self, aperture: SyntheticAperture) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stage 1: sub-aperture beams ``b_MKR`` (M sub-apertures, K directions, up-sampled ranges),
        their centres ``c_M3`` and the beam directions [rad] (``arcsin`` of `sine_grid`)."""
        aperture = weighted_aperture(aperture, self.weighting)
        radar = aperture.radar
        kappa = wavenumber_two_way_rad_m(radar)
        F, C, V = aperture.n_frames, aperture.n_loops, aperture.n_virtual
        S = radar.chirp.n_samples
        n_sub = _sub_aperture_count(aperture, np.sqrt(np.pi * self.far_field_min_range_m / (4.0 * kappa)))
        M, L = F * n_sub, C // n_sub
        J = L * V
        q_MJ3 = aperture.q_N3.reshape(M, J, 3)
        c_M3 = q_MJ3.mean(axis=1)
        th = np.arcsin(self.sine_grid())
        E_MKJ = sub_steering_MKJ(q_MJ3 - c_M3[:, None, :], th, kappa, L, V)
        b_MKS = np.matmul(E_MKJ, aperture.x_NS.reshape(M, J, S))
        b_MKS *= np.float32(1.0 / aperture.n_elements)
        b_MKR = range_compress(b_MKS, radar, n_fft=S * self.range_upsample, window=self.window)
        return b_MKR, c_M3, th

    def at_points(self, aperture: SyntheticAperture, p_P3: np.ndarray) -> np.ndarray:
        """Stage 2: the coherent image at image-frame points ``p_P3`` (..., 3) [m] -> complex64 (...),
        the sum over sub-apertures of `sub_aperture_contributions`."""
        return self.sub_aperture_contributions(aperture, p_P3).sum(axis=0)

    def sub_aperture_contributions(self, aperture: SyntheticAperture, p_P3: np.ndarray) -> np.ndarray:
        """Each sub-aperture's part of the image at image-frame points ``p_P3`` (..., 3) [m] ->
        complex64 (M, ...); `at_points` is their sum.

        Pixel ``p`` seen from sub-aperture centre :math:`\\mathbf c_m`: range :math:`R = |\\mathbf p - \\mathbf c_m|`
        (nearest up-sampled bin), direction sine :math:`dy / \\sqrt{dx^2 + dy^2}` (linear between the
        two neighbouring beams, looked up as one 16-byte gather of the pair (beam, next - beam)),
        phase :math:`e^{-j\\kappa R}`; behind the radar or beyond the unambiguous range: zero.
        """
        p = np.asarray(p_P3, dtype=np.float32)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        b_MKR, c_M3, _ = self.sub_beams(aperture)
        M, K, Rf = b_MKR.shape
        radar = aperture.radar
        kappa = np.float32(wavenumber_two_way_rad_m(radar))
        c32 = c_M3.astype(np.float32)
        dx = p[None, :, 0] - c32[:, 0, None]
        dy = p[None, :, 1] - c32[:, 1, None]
        dz = p[None, :, 2] - c32[:, 2, None]
        rho2 = dx * dx
        rho2 += dy * dy
        R = dz
        R *= dz
        R += rho2
        np.sqrt(R, out=R)
        np.sqrt(rho2, out=rho2)
        np.maximum(rho2, np.float32(1e-6), out=rho2)
        # grid position of the direction sine: (s + 1) / ds
        fk = dy
        fk /= rho2
        fk += np.float32(1.0)
        fk *= np.float32((K - 1) / 2.0)
        k0 = fk.astype(np.int32)  # fk >= 0: trunc = floor
        np.clip(k0, 0, K - 2, out=k0)
        w = fk
        w -= k0
        ir = R * np.float32(Rf / radar.chirp.max_range_m)
        ir += np.float32(0.5)
        ir = ir.astype(np.int32)
        # outside the field of view (behind the radar, beyond the unambiguous range): a zero sample
        outside = (dx < 0) | (ir >= Rf)
        base = k0
        base += (np.arange(M, dtype=np.int32) * (K - 1))[:, None]
        base *= Rf
        base += ir
        base[outside] = M * (K - 1) * Rf
        # table of (beam k, beam k+1 - beam k) pairs: one complex128-sized gather per sample
        table = np.empty(M * (K - 1) * Rf + 1, dtype=np.complex128)
        table[-1] = 0.0
        pair = table[:-1].view(np.complex64).reshape(M, K - 1, Rf, 2)
        pair[..., 0] = b_MKR[:, :-1]
        np.subtract(b_MKR[:, 1:], b_MKR[:, :-1], out=pair[..., 1])
        g = np.take(table, base).view(np.complex64).reshape(M, -1, 2)
        v = g[..., 1] * w
        v += g[..., 0]
        R *= -kappa
        v *= cexp(R)
        return v.reshape((M, *shape))

    def __call__(self, aperture: SyntheticAperture) -> CartesianImage:
        idx = self._grid_in_range(aperture.radar.chirp.max_range_m)
        flat = np.zeros(self.grid.nx * self.grid.ny, dtype=np.complex64)
        flat[idx] = self.at_points(aperture, self._grid_points[idx])
        return CartesianImage(flat.reshape(self.grid.shape), self.grid)


# ----------------------------------------------------------------------------------------------
# adaptive beamforming (MVDR / Capon) on the synthetic array


def _solve_rcb_lambda(z2_XP: np.ndarray, gam_XP: np.ndarray, eps: float, n_iter: int = 60) -> np.ndarray:
    """Lagrange multiplier of the robust Capon beamformer for every pixel, by bisection in log lambda.

    Solves :math:`g(\\lambda) = \\sum_m |z_m|^2 / (1 + \\lambda\\gamma_m)^2 = \\epsilon` (monotone decreasing)
    between Li, Stoica & Wang's bounds (2003, eq. 33),
    :math:`(\\|\\bar a\\| - \\sqrt\\epsilon) / (\\gamma_{max}\\sqrt\\epsilon) \\le \\lambda \\le
    (\\|\\bar a\\| - \\sqrt\\epsilon) / (\\gamma_{min}\\sqrt\\epsilon)`; 60 halvings of the log interval, all
    pixels at once.
    """
    na = np.sqrt(z2_XP.sum(axis=-1))
    se = np.sqrt(eps)
    lo = np.log((na - se) / (gam_XP.max(axis=-1) * se))
    hi = np.log((na - se) / (gam_XP.min(axis=-1) * se))
    for _ in range(n_iter):  # bisection steps, vectorised over pixels
        mid = 0.5 * (lo + hi)
        g = (z2_XP / (1.0 + np.exp(mid)[..., None] * gam_XP) ** 2).sum(axis=-1)
        big = g > eps  # lambda too small
        lo = np.where(big, mid, lo)
        hi = np.where(big, hi, mid)
    return np.exp(0.5 * (lo + hi))


@dataclass(frozen=True)
class Capon:
    """MVDR (Capon) beamformer on the synthetic array, frames as sub-arrays, spatially smoothed.

    Each frame ``f`` of the window is a sub-aperture (30 mm at 0.3 m/s, in its own far field beyond
    ~1 m); its contribution to pixel :math:`\\mathbf p` is the exact near-field backprojection over
    its elements (`Backprojection.sub_aperture_contributions`),

    .. math:: g_f(\\mathbf p) = \\frac1N \\sum_{i \\in f} y_i(|\\mathbf p - \\mathbf q_i|)\\, e^{-j\\kappa |\\mathbf p - \\mathbf q_i|},
              \\qquad I_{DAS}(\\mathbf p) = \\sum_f g_f(\\mathbf p) .

    In this pixel-focused domain a target at :math:`\\mathbf p` has the steering vector
    :math:`\\mathbf 1` (all frames in phase, near field included), and one at a neighbouring
    :math:`\\mathbf p'` the progression :math:`e^{-j\\kappa(\\mathbf u' - \\mathbf u)\\cdot\\mathbf c_f}`,
    linear in ``f`` for frames one period apart (constant velocity): the frame array is uniform, so
    it can be **spatially smoothed**.

    The covariance of a pixel: one range bin gives one snapshot, and two targets at one range
    are *coherent* (their snapshots over neighbouring range bins are proportional), which makes
    plain MVDR cancel them. Hence sub-arrays of ``P = subarray_frames`` consecutive frames
    (``F - P + 1`` shifts), forward-backward averaging, and the ``+- range_snapshots`` neighbouring
    native range bins (noise averaging):

    .. math:: \\hat R = \\frac{1}{2 S} \\sum_{s, r'} \\left(\\mathbf g_s \\mathbf g_s^H + J \\mathbf g_s^* \\mathbf g_s^T J\\right)
              + \\delta I, \\qquad \\delta = \\ell\\, \\mathrm{tr}(\\hat R)/P ,

    full rank with ``S = (F - P + 1)(2 n_r + 1)`` snapshots. Weights and image (Capon 1969):

    .. math:: \\mathbf w = \\frac{\\hat R^{-1} \\mathbf 1}{\\mathbf 1^H \\hat R^{-1} \\mathbf 1}, \\qquad
              I(\\mathbf p) = F \\cdot \\frac{1}{F - P + 1} \\sum_s \\mathbf w^H \\mathbf g_s(\\mathbf p) ,

    the factor ``F`` putting it on the DAS scale (a unit target has a unit peak in both). The
    sub-array is ``P/F`` of the aperture (4/5: 120 mm), traded for the smoothing. Cost: a
    backprojection gather per frame and snapshot row, plus one P x P solve per pixel.

    Parameters
    ----------
    angles : azimuth grid of the output.
    n_range : output range samples over the unambiguous range (None: the native bins).
    subarray_frames : P, frames per sub-array (2 <= P <= F; F - P + 1 >= 2 so that two coherent
        targets are decorrelated).
    range_snapshots : neighbouring native range bins on either side used as snapshots.
    forward_backward : forward-backward averaging (doubles the snapshots; valid for the uniform
        frame array's conjugate-symmetric steering).
    loading : diagonal loading :math:`\\ell` relative to the mean eigenvalue (1e-2: -20 dB).
    weighting : element weights applied first (`uavsar.sar.tapers`).
    range_upsample : range up-sampling of the sub-aperture beams (as `Backprojection`).
    """

    angles: AngleGrid = AngleGrid(-60.0, 0.25, 481)
    n_range: int | None = None
    subarray_frames: int = 4
    range_snapshots: int = 1
    forward_backward: bool = True
    loading: float = 1e-2
    weighting: ApertureWeighting = NO_WEIGHTING
    range_upsample: int = 8
    kind: BeamformerKind = BeamformerKind.MVDR

    def __post_init__(self) -> None:
        if self.subarray_frames < 2 or self.range_snapshots < 0 or not self.loading > 0 or self.range_upsample < 1:
            raise BeamformerError(f"bad MVDR parameters {self}")
        if self.n_range is not None and self.n_range < 2:
            raise BeamformerError(f"n_range must be >= 2, got {self.n_range}")

    def _check(self, aperture: SyntheticAperture) -> None:
        F = aperture.n_frames
        if not 2 <= F - self.subarray_frames + 1:
            raise BeamformerError(
                f"MVDR needs >= 2 sub-arrays: {self.subarray_frames}-frame sub-arrays in a {F}-frame window give "
                f"{F - self.subarray_frames + 1}"
            )

    def frame_contributions(self, aperture: SyntheticAperture, p_P3: np.ndarray) -> np.ndarray:
        """:math:`g_f(\\mathbf p)` (F, ...) complex64 at image-frame points ``p_P3`` (..., 3)."""
        bp = Backprojection(range_upsample=self.range_upsample, weighting=self.weighting)
        g = bp.sub_aperture_contributions(aperture, p_P3)
        F = aperture.n_frames
        return g.reshape(F, g.shape[0] // F, *g.shape[1:]).sum(axis=1)

    def _weights(self, R_XPP: np.ndarray) -> np.ndarray:
        """MVDR weights (X, P) for covariances (X, P, P), steering vector 1."""
        ones = np.ones((*R_XPP.shape[:-1], 1), dtype=R_XPP.dtype)
        Ri1 = np.linalg.solve(R_XPP, ones)[..., 0]
        return Ri1 / np.maximum(Ri1.sum(axis=-1, keepdims=True).real, 1e-300)

    def image(self, aperture: SyntheticAperture, range_m: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
        """The complex MVDR image (J ranges, K angles) at ranges ``range_m`` and angles ``angles_rad``
        (image frame, azimuth plane z = 0)."""
        self._check(aperture)
        radar = aperture.radar
        F, P = aperture.n_frames, self.subarray_frames
        n = self.range_snapshots
        dr = radar.chirp.max_range_m / radar.chirp.n_samples
        rr = np.asarray(range_m, dtype=float)[None, :] + dr * np.arange(-n, n + 1)[:, None]  # (2n+1, J)
        th = np.asarray(angles_rad, dtype=float)
        pts = np.stack(
            [rr[..., None] * np.cos(th), rr[..., None] * np.sin(th), np.zeros(rr.shape + th.shape)], axis=-1
        )
        g = self.frame_contributions(aperture, pts).astype(np.complex128)  # (F, 2n+1, J, K)
        S = F - P + 1
        X = np.lib.stride_tricks.sliding_window_view(g, P, axis=0)  # (S, 2n+1, J, K, P)
        Xs = np.moveaxis(X, (0, 1), (-2, -1)).reshape(*X.shape[2:4], P, S * (2 * n + 1))  # (J, K, P, snaps)
        R = Xs @ np.conj(np.swapaxes(Xs, -1, -2)) / Xs.shape[-1]
        if self.forward_backward:
            R = 0.5 * (R + np.conj(R[..., ::-1, ::-1]))
        tr = np.trace(R, axis1=-2, axis2=-1).real / P
        R = R + (self.loading * tr + 1e-30)[..., None, None] * np.eye(P)
        w = self._weights(R)  # (J, K, P)
        centre = X[:, n]  # (S, J, K, P): the pixel's own range row
        y = np.einsum("jkp,sjkp->jk", np.conj(w), centre) * (F / S)
        return y.astype(np.complex64)

    def __call__(self, aperture: SyntheticAperture) -> PolarImage:
        r = range_axis_m(aperture.radar, self.n_range or aperture.radar.chirp.n_samples)
        th = self.angles.angles_rad
        return PolarImage(self.image(aperture, r, th), r, th)


@dataclass(frozen=True)
class RobustCapon(Capon):
    """Robust Capon beamformer (Li, Stoica & Wang, IEEE TSP 51(7), 2003): MVDR with a spherical
    uncertainty set on the steering vector, on the same smoothed covariance as `Capon`.

    Plain MVDR treats a target slightly off its assumed steering vector (between grid angles, a
    residual odometry phase error of a frame, the range look-up) as interference and suppresses it
    (signal self-nulling). The robust beamformer finds the steering vector within
    :math:`\\|\\mathbf a - \\mathbf 1\\|^2 \\le \\epsilon` that maximises the output power,

    .. math:: \\hat{\\mathbf a} = \\mathbf 1 - (I + \\lambda \\hat R)^{-1} \\mathbf 1, \\qquad
              \\sum_m \\frac{|z_m|^2}{(1 + \\lambda\\gamma_m)^2} = \\epsilon, \\quad
              \\mathbf z = U^H \\mathbf 1, \\ \\hat R = U \\Gamma U^H ,

    (a diagonal loading :math:`1/\\lambda` chosen per pixel from the data), then the Capon weights on
    :math:`\\hat{\\mathbf a}` rescaled to :math:`\\|\\hat{\\mathbf a}\\|^2 = P` (their eq. 36):
    :math:`\\mathbf w = \\frac{\\|\\hat{\\mathbf a}\\|}{\\sqrt P} \\frac{\\hat R^{-1}\\hat{\\mathbf a}}{\\hat{\\mathbf a}^H\\hat R^{-1}\\hat{\\mathbf a}}`.
    The set's size comes from a per-frame phase error of standard deviation ``steering_phase_sigma_rad``:
    :math:`E\\|e^{j\\phi} - 1\\|^2 = 2P(1 - e^{-\\sigma^2/2})`.

    Parameters
    ----------
    steering_phase_sigma_rad : assumed per-frame steering phase error (0.3 rad: 0.1 mm of frame
        position, a tenth of the autofocus' residual at 5 mm/s odometry noise is far less).
    (others as `Capon`; ``loading`` here only keeps :math:`\\hat R` invertible.)
    """

    steering_phase_sigma_rad: float = 0.3
    loading: float = 1e-6
    kind: BeamformerKind = BeamformerKind.MVDR_ROBUST

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.steering_phase_sigma_rad < 1.0:
            raise BeamformerError(f"steering_phase_sigma_rad must be in (0, 1) rad, got {self.steering_phase_sigma_rad}")

    @property
    def epsilon(self) -> float:
        """:math:`\\epsilon = 2P(1 - e^{-\\sigma^2/2})` (< P: the set excludes a = 0)."""
        return 2.0 * self.subarray_frames * (1.0 - np.exp(-0.5 * self.steering_phase_sigma_rad**2))

    def _weights(self, R_XPP: np.ndarray) -> np.ndarray:
        P = R_XPP.shape[-1]
        gam, U = np.linalg.eigh(R_XPP)
        gam = np.maximum(gam, 1e-12 * gam[..., -1:])
        z = np.conj(U).sum(axis=-2)  # U^H 1
        z2 = z.real**2 + z.imag**2
        lam = _solve_rcb_lambda(z2, gam, self.epsilon)[..., None]
        f = lam / (1.0 + lam * gam)  # R^-1 a_hat = U (f z)
        den = (z2 * f * f * gam).sum(axis=-1, keepdims=True)  # a_hat^H R^-1 a_hat
        norm_a = np.sqrt((z2 * (f * gam) ** 2).sum(axis=-1, keepdims=True))
        w = (U @ (f * z / den)[..., None])[..., 0]
        return w * (norm_a / np.sqrt(P))


BEAMFORMERS: dict[BeamformerKind, type] = {
    BeamformerKind.DAS_FAR_FIELD: DelayAndSum,
    BeamformerKind.BACKPROJECTION: Backprojection,
    BeamformerKind.MVDR: Capon,
    BeamformerKind.MVDR_ROBUST: RobustCapon,
}
"""The registry: kind -> configurable beamformer class (frozen dataclass, callable on an aperture)."""


def make_beamformer(kind: BeamformerKind | str, **params) -> Beamformer:
    """A beamformer by kind (``"das_far_field"``, ``"backprojection"``, ``"mvdr"``, ``"mvdr_robust"``) with its parameters."""
    try:
        key = BeamformerKind(getattr(kind, "value", kind))
    except ValueError:
        raise BeamformerError(f"unknown beamformer {kind!r}; known: {', '.join(k.value for k in BeamformerKind)}") from None
    return BEAMFORMERS[key](**params)


def physical_array_image(
    radar: RadarConfig,
    adc_CVS: np.ndarray,
    angles: AngleGrid = AngleGrid.paper(),
    window: RangeWindow = RangeWindow.HANN,
    channel_taper: Taper = Taper.RECT,
) -> PolarImage:
    """The physical array's range-angle image of one frame (the paper's left panel of Fig. 10).

    Delay-and-sum over the V virtual channels of each chirp (static phase centres
    :math:`(\\mathbf p_{tx} + \\mathbf p_{rx})/2` about their centroid), then power averaged over the
    C chirps (non-coherent, so platform motion during the frame does not matter). Returns the
    magnitude :math:`\\sqrt{\\overline{|I|^2}}` (real). ``channel_taper`` weights the V channels
    (`uavsar.sar.tapers`; normalised to mean 1, so a unit target keeps a unit peak).
    """
    x = np.asarray(adc_CVS)
    C, V, S = radar.adc_shape
    if x.shape != (C, V, S):
        raise BeamformerError(f"adc_CVS must be {(C, V, S)}, got {x.shape}")
    arr = radar.array
    q_V3 = 0.5 * (arr.tx_pos_m[:, None, :] + arr.rx_pos_m[None, :, :]).reshape(-1, 3)
    q_V3 = q_V3 - q_V3.mean(axis=0)
    E_KV = steering_KN(q_V3, angles.angles_rad, wavenumber_two_way_rad_m(radar)) * np.float32(1.0 / V)
    if Taper(getattr(channel_taper, "value", channel_taper)) is not Taper.RECT:
        c_V = channel_weights_V(q_V3, ApertureWeighting(channels=channel_taper, equalise_density=False))
        E_KV = E_KV * (c_V / c_V.mean()).astype(np.float32)[None, :]
    b_KCS = np.einsum("kv,cvs->kcs", E_KV, x.astype(np.complex64, copy=False), optimize=True)
    y_KCR = range_compress(b_KCS, radar, window=window)
    mag_KR = np.sqrt(np.mean(np.abs(y_KCR) ** 2, axis=1))
    return PolarImage(mag_KR.T.astype(np.float32), range_axis_m(radar), angles.angles_rad)
