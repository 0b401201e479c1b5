"""Amplitude tapers for the synthetic array: along the aperture and across the physical channels.

Why the synthetic array needs more than a window
------------------------------------------------
A 5-frame window is not a uniformly filled aperture. Within a frame the platform moves 24 mm
(80 ms of chirps at 0.3 m/s) and the 8 virtual channels add their 6.75 mm phase-centre span; then
the radar idles for 20 ms (6 mm). Along the track the element density :math:`\\rho(s)` is a train
of 5 trapezoids with a period :math:`d = v T_{frame}` = 30 mm and dips between them. That periodic
modulation is what sets the untapered image's sidelobes: the 5-frame array factor's own sidelobes
(-12 dB near 1.1 deg) and grating-like lobes at :math:`\\sin\\theta = \\lambda / (2 d)` (3.7 deg,
-12.6 dB). A taper applied to the elements as they are (weight :math:`T(s_i)`) multiplies the
illumination :math:`\\rho(s) T(s)` and leaves the modulation, so the sidelobes stay near -13.5 dB
(measured; `harness.bench.imaging.bench_sidelobes`).

Density equalisation
--------------------
Weighting each element by the inverse of the local density makes the illumination the taper
itself (the density compensation of non-uniform Fourier imaging):

.. math:: w_i = \\frac{T(x_i)\\, c_{v(i)}}{\\hat\\rho(s_i)}, \\qquad
          \\hat\\rho(s) = \\sum_j c_{v(j)}\\, G_\\sigma(s - s_j), \\qquad \\sigma = \\lambda / 4 ,

with :math:`s_i = \\mathbf q_i \\cdot \\hat{\\mathbf v}` the element's along-track position,
:math:`x_i = (s_i - s_{min}) / (s_{max} - s_{min})`, :math:`c_v` the channel taper and
:math:`G_\\sigma` a unit-area Gaussian. :math:`\\sigma = \\lambda/4` is the right smoothing scale:
density structure finer than :math:`\\lambda/2` (the 0.24 mm loop step, the 0.97 mm channel pitch)
has its grating lobes outside visible space (:math:`\\sin\\theta = \\lambda / 2p > 1`), and the Gaussian's
transfer function at the 30 mm frame period is :math:`e^{-2\\pi^2 \\sigma^2 / d^2} = 0.98`, so the
modulation that matters is kept and equalised. The weights are normalised to mean 1, so a unit
target keeps a unit peak; the SNR cost is the taper efficiency
:math:`\\eta = (\\sum w)^2 / (N \\sum w^2)`.

Tapers
------
- ``HAMMING``: :math:`T(x) = 0.54 - 0.46 \\cos 2\\pi x` (first sidelobe -43 dB on a filled aperture,
  main lobe 1.47x wider than uniform).
- ``TAYLOR``: :math:`T(x) = 1 + 2 \\sum_{m=1}^{\\bar n - 1} F_m \\cos(2\\pi m (x - 1/2))` with Taylor's
  coefficients (Carrara, Goodman & Majewski, *Spotlight SAR*, eq. D.2; ``scipy.signal.windows.taylor``
  samples the same function); default :math:`\\bar n = 5`, design sidelobe level 35 dB.
- ``RECT``: no taper (the default everywhere: flights image exactly as before).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from uavsar.sar.geometry import SyntheticAperture, wavenumber_two_way_rad_m


class TaperError(ValueError):
    """Bad taper parameters."""


class Taper(str, Enum):
    """Amplitude taper of a (normalised) aperture coordinate ``x`` in [0, 1]."""

    RECT = "rect"
    HAMMING = "hamming"
    TAYLOR = "taylor"


def taylor_coefficients(nbar: int, sll_db: float) -> np.ndarray:
    """Taylor's coefficients :math:`F_m`, m = 1..nbar-1.

    .. math:: A = \\frac{\\operatorname{arccosh} 10^{SLL/20}}{\\pi}, \\quad
              \\sigma^2 = \\frac{\\bar n^2}{A^2 + (\\bar n - 1/2)^2}, \\quad
              F_m = \\frac{(-1)^{m+1} \\prod_{n=1}^{\\bar n-1} \\left(1 - \\frac{m^2}{\\sigma^2 (A^2 + (n - 1/2)^2)}\\right)}
                         {2 \\prod_{n \\ne m} \\left(1 - \\frac{m^2}{n^2}\\right)}
    """
    A = np.arccosh(10.0 ** (sll_db / 20.0)) / np.pi
    s2 = nbar**2 / (A**2 + (nbar - 0.5) ** 2)
    m = np.arange(1, nbar)
    n = np.arange(1, nbar)
    num = np.prod(1.0 - m[:, None] ** 2 / (s2 * (A**2 + (n[None, :] - 0.5) ** 2)), axis=1)
    ratio = 1.0 - m[:, None] ** 2 / n[None, :] ** 2
    ratio[np.arange(m.size), np.arange(m.size)] = 1.0
    den = 2.0 * np.prod(ratio, axis=1)
    return np.where(m % 2 == 1, 1.0, -1.0) * num / den


def taper_values(kind: Taper, x: np.ndarray, *, taylor_nbar: int = 5, taylor_sll_db: float = 35.0) -> np.ndarray:
    """The taper at normalised positions ``x`` (any shape, values in [0, 1]); peak 1 at x = 1/2."""
    x = np.asarray(x, dtype=float)
    kind = Taper(getattr(kind, "value", kind))
    if kind is Taper.RECT:
        return np.ones_like(x)
    if kind is Taper.HAMMING:
        return 0.54 - 0.46 * np.cos(2.0 * np.pi * x)
    F = taylor_coefficients(taylor_nbar, taylor_sll_db)
    m = np.arange(1, taylor_nbar)
    w = 1.0 + 2.0 * np.cos(2.0 * np.pi * m * (x[..., None] - 0.5)) @ F
    return w / (1.0 + 2.0 * F.sum())


@dataclass(frozen=True)
class ApertureWeighting:
    """Element weights of a synthetic aperture (see the module docstring).

    Parameters
    ----------
    along : taper along the synthetic aperture (along-track position of each phase centre).
    channels : taper across the V virtual channels (their position along the physical array).
    equalise_density : divide by the local element density first (what makes an along-track
        taper reach its design sidelobes on the gapped 5-frame aperture).
    taylor_nbar, taylor_sll_db : Taylor parameters (both tapers).
    """

    along: Taper = Taper.RECT
    channels: Taper = Taper.RECT
    equalise_density: bool = True
    taylor_nbar: int = 5
    taylor_sll_db: float = 35.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "along", Taper(getattr(self.along, "value", self.along)))
        object.__setattr__(self, "channels", Taper(getattr(self.channels, "value", self.channels)))
        if not 2 <= self.taylor_nbar <= 20 or not 13.0 <= self.taylor_sll_db <= 80.0:
            raise TaperError(f"Taylor taper needs 2 <= nbar <= 20 and 13 <= sll <= 80 dB, got {self}")
        if self.along is Taper.TAYLOR or self.channels is Taper.TAYLOR:
            A2 = (np.arccosh(10.0 ** (self.taylor_sll_db / 20.0)) / np.pi) ** 2
            if self.taylor_nbar**2 / (A2 + (self.taylor_nbar - 0.5) ** 2) < 1.0 - 1e-9:
                raise TaperError(f"Taylor nbar {self.taylor_nbar} too small for {self.taylor_sll_db} dB (sigma < 1)")

    @property
    def is_identity(self) -> bool:
        """No weighting at all (every element weight 1): the beamformers skip it."""
        return self.along is Taper.RECT and self.channels is Taper.RECT and not self.equalise_density

    def values(self, kind: Taper, x: np.ndarray) -> np.ndarray:
        return taper_values(kind, x, taylor_nbar=self.taylor_nbar, taylor_sll_db=self.taylor_sll_db)


NO_WEIGHTING = ApertureWeighting(Taper.RECT, Taper.RECT, equalise_density=False)
"""The beamformers' default: every element weight 1 (flights image as before)."""


def channel_weights_V(aperture_or_qV3, weighting: ApertureWeighting) -> np.ndarray:
    """Channel taper :math:`c_v` over the physical array's phase centres (V,), from their position
    along the array's long axis (x = 0 and 1 at the end elements, as a sampled symmetric window)."""
    if isinstance(aperture_or_qV3, SyntheticAperture):
        ap = aperture_or_qV3
        q = ap.q_N3.reshape(ap.n_frames, ap.n_loops, ap.n_virtual, 3)[0, 0]
    else:
        q = np.asarray(aperture_or_qV3, dtype=float)
    q = q - q.mean(axis=0)
    axis = np.linalg.svd(q, full_matrices=False)[2][0]
    s = q @ axis
    span = float(np.ptp(s))
    x = (s - s.min()) / span if span > 0 else np.full(s.shape, 0.5)
    return weighting.values(weighting.channels, x)


def along_track_position_N(aperture: SyntheticAperture) -> np.ndarray:
    """:math:`s_i = \\mathbf q_i \\cdot \\hat{\\mathbf v}` [m], the unit vector of the window's mean in-plane
    velocity (radar +y when the radar does not move)."""
    v = aperture.v_FR_m_s.mean(axis=0).copy()
    v[2] = 0.0
    nv = float(np.linalg.norm(v))
    d = v / nv if nv > 1e-6 else np.array([0.0, 1.0, 0.0])
    return aperture.q_N3 @ d


def smoothed_density(s_N: np.ndarray, c_N: np.ndarray, sigma_m: float) -> np.ndarray:
    """:math:`\\hat\\rho(s_i) = \\sum_j c_j G_\\sigma(s_i - s_j)` [1/m] at every element, (N,).

    Histogram on a grid of :math:`\\sigma / 8`, one convolution with the sampled Gaussian (+- 5 sigma),
    linear interpolation back to the elements: O(N + L/h), no N x N matrix.
    """
    h = sigma_m / 8.0
    lo = float(s_N.min()) - 6.0 * sigma_m
    n_bins = int(np.ceil((float(s_N.max()) + 6.0 * sigma_m - lo) / h)) + 1
    idx = np.clip(((s_N - lo) / h).astype(np.int64), 0, n_bins - 1)
    hist = np.bincount(idx, weights=c_N, minlength=n_bins)
    t = np.arange(-40, 41) * h
    g = np.exp(-0.5 * (t / sigma_m) ** 2)
    g /= g.sum() * h
    dens = np.convolve(hist, g, mode="same")
    centres = lo + (np.arange(n_bins) + 0.5) * h
    return np.interp(s_N, centres, dens)


def element_weights_N(aperture: SyntheticAperture, weighting: ApertureWeighting) -> np.ndarray:
    """Weights (N,) float64, mean 1, of every element of ``aperture`` (module docstring).

    The along-track taper is a function of position, not of element index, so it is the same
    aperture function whatever the speed, the TDM offsets or the frame gaps.
    """
    F, C, V = aperture.n_frames, aperture.n_loops, aperture.n_virtual
    c_N = np.broadcast_to(channel_weights_V(aperture, weighting), (F, C, V)).reshape(-1)
    s = along_track_position_N(aperture)
    span = float(np.ptp(s))
    x = (s - s.min()) / span if span > 0 else np.full(s.shape, 0.5)
    w = weighting.values(weighting.along, x) * c_N
    if weighting.equalise_density and span > 0:
        lam = 4.0 * np.pi / wavenumber_two_way_rad_m(aperture.radar)
        w = w / smoothed_density(s, c_N, lam / 4.0)
    return w / w.mean()


def taper_efficiency(w_N: np.ndarray) -> float:
    """SNR factor of a weighting against uniform weights, :math:`(\\sum w)^2 / (N \\sum w^2)` (<= 1)."""
    w = np.asarray(w_N, dtype=float)
    return float(w.sum() ** 2 / (w.size * np.sum(w * w)))


def weighted_aperture(aperture: SyntheticAperture, weighting: ApertureWeighting) -> SyntheticAperture:
    """``aperture`` with every element's samples scaled by its weight (the same object when the
    weighting is the identity)."""
    if weighting.is_identity:
        return aperture
    w = element_weights_N(aperture, weighting).astype(np.float32)
    return SyntheticAperture(
        aperture.radar, aperture.x_NS * w[:, None], aperture.q_N3, aperture.tx_N3, aperture.rx_N3,
        aperture.origin_R, aperture.t0_s, aperture.v_FR_m_s, aperture.n_frames, aperture.n_loops, aperture.n_virtual,
    )
