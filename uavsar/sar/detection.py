"""Detection before learning: 2-D CFAR on the synthetic-array image, and the point cloud it gives.

A model-free baseline for ``bench pointcloud`` (and an input channel the U-Net may use).

Design
------
The detector works on the power :math:`z = |I|^2` of a range-angle (`PolarImage`) or Cartesian
(`CartesianImage`) image. Under noise only, a coherent image pixel is a sum of many independent
complex-Gaussian samples, so :math:`z` is exponential with the local mean :math:`\\mu`. Each cell is
compared with a multiple of a noise estimate from a *training ring* around it: a rectangle of
``guard + train`` cells either side, minus the guard rectangle of ``guard`` cells either side (the
target's own main lobe: the synthetic beam is 0.67 deg, 3 cells of a 0.25 deg grid; a range bin
with the Hann window spreads over 2-3 bins of the native axis).

- **CA-CFAR** (cell averaging, Finn & Johnson 1968): :math:`\\hat\\mu = \\frac1N \\sum_{ring} z`,
  threshold :math:`\\alpha \\hat\\mu` with

  .. math:: P_{fa} = \\left(1 + \\frac{\\alpha}{N}\\right)^{-N} \\;\\Rightarrow\\;
            \\alpha = N \\left(P_{fa}^{-1/N} - 1\\right) .

- **OS-CFAR** (ordered statistic, Rohling 1983): :math:`\\hat\\mu = z_{(k)}`, the k-th smallest of the
  N ring cells (robust to a second target or a sidelobe in the ring, which masks CA), with

  .. math:: P_{fa} = \\prod_{i=0}^{k-1} \\frac{N - i}{N - i + \\alpha}

  solved for :math:`\\alpha` by bisection (monotone).

Both design values are exact for independent exponential cells. Cells of an image sampled finer
than its resolution (0.25 deg against a 0.67 deg beam, up-sampled range) are correlated: the ring
then holds fewer independent cells than N and the realised false-alarm rate is higher than the
design; ``tests/test_detection.py`` measures both. Image edges use mirrored cells (``reflect``).

Vectorised: box sums by `scipy.ndimage.uniform_filter` (CA), the ring's order statistic by
`scipy.ndimage.rank_filter` with the ring as footprint (OS), a maximum filter for peak grouping.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy import ndimage

from uavsar.sar.beamformers import CartesianImage, PolarImage


class DetectionError(ValueError):
    """Bad CFAR parameters or image."""


class CfarKind(str, Enum):
    """CFAR noise estimator."""

    CA = "ca"
    OS = "os"


@dataclass(frozen=True)
class CfarConfig:
    """A 2-D CFAR detector.

    Parameters
    ----------
    kind : ``CA`` (cell averaging) or ``OS`` (ordered statistic).
    guard : guard cells either side along (axis 0, axis 1) of the image (range, angle or x, y).
    train : training cells either side beyond the guard, along both axes.
    pfa : design probability of false alarm per cell (independent exponential cells).
    os_rank_fraction : OS-CFAR uses the ``k = round(fraction * N)``-th smallest ring cell (0.75: Rohling's choice).
    peaks_only : keep only detections that are the maximum of their guard rectangle (one per target).
    row_dynamic_range_db : sidelobe blanking: drop detections more than this below the strongest
        cell of their row (axis 0: a range row of a range-angle image), None = off. A target's
        angular sidelobes stand above the noise wherever its SNR exceeds the beamformer's peak
        sidelobe level (80 dB SNR against -32 dB for the Taylor taper): CFAR rightly calls them
        returns. Set it a little under the PSL of the beamformer in use.
    """

    kind: CfarKind = CfarKind.CA
    guard: tuple[int, int] = (2, 3)
    train: tuple[int, int] = (4, 8)
    pfa: float = 1e-4
    os_rank_fraction: float = 0.75
    peaks_only: bool = True
    row_dynamic_range_db: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", CfarKind(getattr(self.kind, "value", self.kind)))
        g, t = tuple(int(x) for x in self.guard), tuple(int(x) for x in self.train)
        if len(g) != 2 or len(t) != 2 or min(g) < 0 or min(t) < 0 or self.n_train_for(g, t) < 4:
            raise DetectionError(f"guard/train must be two counts >= 0 with >= 4 training cells, got {self.guard}, {self.train}")
        object.__setattr__(self, "guard", g)
        object.__setattr__(self, "train", t)
        if not 0.0 < self.pfa < 0.5:
            raise DetectionError(f"pfa must be in (0, 0.5), got {self.pfa}")
        if not 0.0 < self.os_rank_fraction < 1.0:
            raise DetectionError(f"os_rank_fraction must be in (0, 1), got {self.os_rank_fraction}")
        if self.row_dynamic_range_db is not None and not self.row_dynamic_range_db > 0:
            raise DetectionError(f"row_dynamic_range_db must be > 0 dB or None, got {self.row_dynamic_range_db}")

    @staticmethod
    def n_train_for(guard: tuple[int, int], train: tuple[int, int]) -> int:
        outer = (2 * (guard[0] + train[0]) + 1) * (2 * (guard[1] + train[1]) + 1)
        return outer - (2 * guard[0] + 1) * (2 * guard[1] + 1)

    @property
    def n_train(self) -> int:
        """N, the cells of the training ring."""
        return self.n_train_for(self.guard, self.train)

    @property
    def os_rank(self) -> int:
        """k (1-based) of the OS-CFAR order statistic."""
        return int(np.clip(round(self.os_rank_fraction * self.n_train), 1, self.n_train))

    @property
    def alpha(self) -> float:
        """Threshold factor on the noise estimate for the design ``pfa`` (module docstring)."""
        N = self.n_train
        if self.kind is CfarKind.CA:
            return float(N * (self.pfa ** (-1.0 / N) - 1.0))
        k = self.os_rank
        i = np.arange(k)
        log_pfa = np.log(self.pfa)
        lo, hi = 0.0, 1.0
        while np.sum(np.log((N - i) / (N - i + hi))) > log_pfa:  # bracket (doubling, a few steps)
            hi *= 2.0
        for _ in range(100):  # bisection on a scalar
            mid = 0.5 * (lo + hi)
            if np.sum(np.log((N - i) / (N - i + mid))) > log_pfa:
                lo = mid
            else:
                hi = mid
        return float(0.5 * (lo + hi))

    def ring_footprint(self) -> np.ndarray:
        """Boolean footprint of the training ring (outer rectangle minus guard rectangle)."""
        (g0, g1), (t0, t1) = self.guard, self.train
        fp = np.ones((2 * (g0 + t0) + 1, 2 * (g1 + t1) + 1), dtype=bool)
        fp[t0 : t0 + 2 * g0 + 1, t1 : t1 + 2 * g1 + 1] = False
        return fp


@dataclass(frozen=True)
class CfarResult:
    """Detections ``det`` (bool, image shape), the noise estimate and the threshold (power units)."""

    det: np.ndarray
    noise: np.ndarray
    threshold: np.ndarray


def cfar_2d(power: np.ndarray, config: CfarConfig = CfarConfig()) -> CfarResult:
    """2-D CFAR on a power image ``power`` (n0, n1) (e.g. :math:`|I|^2` of ``img_RA``).

    Non-finite cells (outside the field of view) are never detected; in their neighbours' training
    they stand in at the image's median power (not zero, which would lower the threshold there).
    """
    z = np.asarray(power, dtype=np.float64)
    if z.ndim != 2 or min(z.shape) < 3:
        raise DetectionError(f"expected a 2-D power image, got shape {z.shape}")
    bad = ~np.isfinite(z)
    if bad.all():
        raise DetectionError("power image has no finite cell")
    if bad.any():
        z = np.where(bad, np.median(z[~bad]), z)
    (g0, g1), (t0, t1) = config.guard, config.train
    if config.kind is CfarKind.CA:
        so = (2 * (g0 + t0) + 1, 2 * (g1 + t1) + 1)
        si = (2 * g0 + 1, 2 * g1 + 1)
        outer = ndimage.uniform_filter(z, so, mode="reflect") * (so[0] * so[1])
        inner = ndimage.uniform_filter(z, si, mode="reflect") * (si[0] * si[1])
        noise = (outer - inner) / config.n_train
    else:
        noise = ndimage.rank_filter(z, rank=config.os_rank - 1, footprint=config.ring_footprint(), mode="reflect")
    thr = config.alpha * noise
    det = (z > thr) & ~bad
    if config.peaks_only:
        det &= z >= ndimage.maximum_filter(z, size=(2 * g0 + 1, 2 * g1 + 1), mode="reflect")
    if config.row_dynamic_range_db is not None:
        det &= z >= z.max(axis=1, keepdims=True) * 10 ** (-config.row_dynamic_range_db / 10)
    return CfarResult(det, noise, thr)


@dataclass(frozen=True)
class PointCloud2D:
    """Detections as points in the radar frame: ``xy_P2`` [m] (x boresight, y left), their power
    ``power_P`` and signal-to-noise estimate ``snr_db_P`` (power over the CFAR noise estimate)."""

    xy_P2: np.ndarray
    power_P: np.ndarray
    snr_db_P: np.ndarray


def detections_to_points(image: PolarImage | CartesianImage, result: CfarResult,
                         origin_R: np.ndarray | None = None) -> PointCloud2D:
    """The detected cells of ``image`` as a 2-D point cloud.

    Range-angle cell (r, theta) -> :math:`(r\\cos\\theta, r\\sin\\theta)`; Cartesian pixel -> its centre.
    Both are in the image frame (radar axes, origin at the aperture centre); ``origin_R`` (the
    aperture's `SyntheticAperture.origin_R`) moves them into the radar frame at the window's start.
    """
    det = np.asarray(result.det, dtype=bool)
    if isinstance(image, PolarImage):
        if det.shape != image.img_RA.shape:
            raise DetectionError(f"detections {det.shape} do not match the image {image.img_RA.shape}")
        ir, ia = np.nonzero(det)
        r, th = np.asarray(image.range_m)[ir], np.asarray(image.angle_rad)[ia]
        xy = np.stack([r * np.cos(th), r * np.sin(th)], axis=1)
        z = np.abs(image.img_RA[ir, ia]) ** 2
    elif isinstance(image, CartesianImage):
        if det.shape != image.img_XY.shape:
            raise DetectionError(f"detections {det.shape} do not match the image {image.img_XY.shape}")
        ix, iy = np.nonzero(det)
        xy = np.stack([image.grid.x_m[ix], image.grid.y_m[iy]], axis=1)
        z = np.abs(image.img_XY[ix, iy]) ** 2
    else:
        raise DetectionError(f"expected a PolarImage or CartesianImage, got {type(image).__name__}")
    if origin_R is not None:
        xy = xy + np.asarray(origin_R, dtype=float)[None, :2]
    snr = 10 * np.log10(np.maximum(z, 1e-300) / np.maximum(result.noise[det], 1e-300))
    return PointCloud2D(xy.astype(float), z.astype(float), snr.astype(float))


def detect_points(image: PolarImage | CartesianImage, config: CfarConfig = CfarConfig(),
                  origin_R: np.ndarray | None = None) -> PointCloud2D:
    """CFAR on :math:`|I|^2` of ``image``, then `detections_to_points`."""
    img = image.img_RA if isinstance(image, PolarImage) else getattr(image, "img_XY", None)
    if img is None:
        raise DetectionError(f"expected a PolarImage or CartesianImage, got {type(image).__name__}")
    return detections_to_points(image, cfar_2d(np.abs(img) ** 2, config), origin_R)
