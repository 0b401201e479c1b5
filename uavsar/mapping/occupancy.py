"""A 2-D log-odds occupancy grid from radar point clouds, with the radar's free space along each beam.

A pass of a synthetic-array radar gives one 2-D point cloud per accepted window (the U-Net's or a
detector's), in the radar frame at the window's image origin. Placed in the world frame with the
autopilot's pose, the clouds of a whole pass accumulate into one map (`OccupancyGrid`).

Inverse sensor model (per scan, Thrun, Burgard & Fox, *Probabilistic Robotics*, ch. 9)
------------------------------------------------------------------------------------------
The field of view (``|bearing| <= fov_half_deg`` about boresight, range ``min_range_m`` ..
``max_range_m``) is cut into beams ``beam_width_deg`` wide. A beam's first return is the nearest
point of the scan in it, at range :math:`r_b`. For every cell :math:`c` at range :math:`r_c` and
bearing :math:`\\beta_c` from the sensor:

- a cell that holds a point of the scan: :math:`l_c \\mathrel{+}= l_{hit}` (once per scan, however
  many points fall in it: a dense cloud must not count as many looks);
- a cell of beam :math:`b(\\beta_c)` with :math:`r_c < r_b - m` (``hit_margin_m``: the return's own
  cell and the half cell before it stay uncleared): :math:`l_c \\mathrel{+}= l_{miss}` (the beam went
  through it);
- a beam with no return gives no evidence unless ``empty_beam_free_m`` is set (then free up to that
  range): a specular radar sees no echo from a wall at grazing incidence, so "nothing came back"
  does not mean "nothing is there".

Log-odds are clamped to ``[l_min, l_max]`` after every scan, so that a cell can change its mind
after a bounded number of looks; a cell is *occupied* when :math:`l_c > l_{occ}`, *free* when
:math:`l_c < 0`, unknown while untouched. The defaults are OctoMap's (Hornung et al. 2013):
:math:`p_{hit} = 0.7`, :math:`p_{miss} = 0.4`, clamping 0.12 .. 0.97, threshold 0.5. With them a
cell hit once is cleared by three passes of a beam through it: one window's hallucination is
removed by the looks of the windows after it, a wall seen from many windows stays.

The free-space test is vectorised over the cells: each cell's range and bearing from the sensor,
its beam's first-return range looked up by index (`numpy.minimum.at` builds the per-beam minimum);
no Python loop over cells, beams or points. One scan on a 150 x 150 grid is about 1 ms.

Layout: arrays ``*_XY`` are (n_x, n_y), axis 0 along world x (east), axis 1 along world y
(north); cell (i, j) spans ``[x0 + i res, x0 + (i+1) res) x [y0 + j res, y0 + (j+1) res)``.
A ROS ``nav_msgs/OccupancyGrid`` is row-major in y (``data[j * width + i]``): `ros_occupancy_YX`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage


class MappingError(ValueError):
    """Bad map parameters or input (shape, non-finite pose)."""


def logit(p: float) -> float:
    """:math:`\\log(p / (1 - p))`."""
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class OccupancyConfig:
    """Inverse sensor model and log-odds update (module docstring).

    Parameters
    ----------
    resolution_m : cell side [m].
    p_hit, p_miss : probability a cell is occupied given a return in it / a beam through it.
    p_min, p_max : clamping of each cell's probability.
    p_occupied : a cell is occupied above this probability.
    fov_half_deg : half the field of view about boresight [deg] (the lidar slice's and the model's 75).
    min_range_m, max_range_m : ranges the radar images [m] (the model grid reaches 12.29 m).
    beam_width_deg : angular width of a beam of the free-space model [deg].
    hit_margin_m : free space ends this far before a beam's first return [m].
    empty_beam_free_m : free range of a beam with no return [m]; None: such beams say nothing.
    """

    resolution_m: float = 0.2
    p_hit: float = 0.7
    p_miss: float = 0.4
    p_min: float = 0.12
    p_max: float = 0.97
    p_occupied: float = 0.5
    fov_half_deg: float = 75.0
    min_range_m: float = 0.3
    max_range_m: float = 12.29
    beam_width_deg: float = 1.0
    hit_margin_m: float = 0.3
    empty_beam_free_m: float | None = None

    def __post_init__(self) -> None:
        if not (self.resolution_m > 0 and math.isfinite(self.resolution_m)):
            raise MappingError(f"resolution_m must be > 0, got {self.resolution_m}")
        for name in ("p_hit", "p_miss", "p_min", "p_max", "p_occupied"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise MappingError(f"{name} must be in (0, 1), got {v}")
        if not (self.p_miss < 0.5 < self.p_hit and self.p_min < self.p_occupied < self.p_max):
            raise MappingError("need p_miss < 0.5 < p_hit and p_min < p_occupied < p_max")
        if not (0 < self.fov_half_deg <= 180 and 0 < self.beam_width_deg <= 2 * self.fov_half_deg):
            raise MappingError(f"bad field of view {self.fov_half_deg} / beam width {self.beam_width_deg} deg")
        if not (0 <= self.min_range_m < self.max_range_m and self.hit_margin_m >= 0):
            raise MappingError("need 0 <= min_range_m < max_range_m and hit_margin_m >= 0")
        if self.empty_beam_free_m is not None and not self.empty_beam_free_m > 0:
            raise MappingError(f"empty_beam_free_m must be > 0 or None, got {self.empty_beam_free_m}")

    @property
    def l_hit(self) -> float:
        """:math:`\\mathrm{logit}(p_{hit})` (0.85 for 0.7)."""
        return logit(self.p_hit)

    @property
    def l_miss(self) -> float:
        """:math:`\\mathrm{logit}(p_{miss})` (-0.41 for 0.4)."""
        return logit(self.p_miss)

    @property
    def n_beams(self) -> int:
        """Beams across the field of view, :math:`\\lceil 2\\,\\mathrm{fov} / w \\rceil`."""
        return int(math.ceil(2 * self.fov_half_deg / self.beam_width_deg - 1e-9))


@dataclass(frozen=True)
class MapGeometry:
    """Where the cells lie: lower-left corner ``(x0_m, y0_m)`` of cell (0, 0), cell side, cells."""

    x0_m: float
    y0_m: float
    resolution_m: float
    n_x: int
    n_y: int

    def __post_init__(self) -> None:
        if not (self.n_x >= 1 and self.n_y >= 1 and self.resolution_m > 0
                and math.isfinite(self.x0_m) and math.isfinite(self.y0_m)):
            raise MappingError(f"bad map geometry {self}")

    @classmethod
    def around(cls, sensors_S2: np.ndarray, reach_m: float, resolution_m: float, max_cells: int = 4_000_000) -> MapGeometry:
        """The grid covering every sensor position ``sensors_S2`` [m] plus ``reach_m`` on each side,
        snapped to multiples of ``resolution_m`` (so maps of one place share their cells)."""
        s = np.asarray(sensors_S2, float).reshape(-1, 2)
        if s.shape[0] == 0 or not np.all(np.isfinite(s)):
            raise MappingError(f"need finite sensor positions, got shape {np.shape(sensors_S2)}")
        lo = np.floor((s.min(axis=0) - reach_m) / resolution_m) * resolution_m
        hi = np.ceil((s.max(axis=0) + reach_m) / resolution_m) * resolution_m
        n = np.maximum(np.round((hi - lo) / resolution_m).astype(int), 1)
        if n[0] * n[1] > max_cells:
            raise MappingError(f"a {n[0]} x {n[1]} map exceeds {max_cells} cells: the poses span too far")
        return cls(float(lo[0]), float(lo[1]), float(resolution_m), int(n[0]), int(n[1]))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_x, self.n_y)

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates along x (n_x,) and y (n_y,) [m]."""
        r = self.resolution_m
        return self.x0_m + (np.arange(self.n_x) + 0.5) * r, self.y0_m + (np.arange(self.n_y) + 0.5) * r

    def cell_of(self, p_N2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices (i, j) of points (N, 2) [m] and which of them lie on the map."""
        p = np.asarray(p_N2, float).reshape(-1, 2)
        ij = np.floor((p - [self.x0_m, self.y0_m]) / self.resolution_m)
        ok = np.all(np.isfinite(ij), axis=1) & (ij[:, 0] >= 0) & (ij[:, 0] < self.n_x) & (ij[:, 1] >= 0) & (ij[:, 1] < self.n_y)
        ij = np.where(ok[:, None], ij, 0).astype(np.int64)
        return ij[:, 0], ij[:, 1], ok

    def rasterise(self, p_N2: np.ndarray) -> np.ndarray:
        """Boolean (n_x, n_y): the cells holding at least one of the points."""
        i, j, ok = self.cell_of(p_N2)
        out = np.zeros(self.shape, bool)
        out[i[ok], j[ok]] = True
        return out


def radar_frame_to_world(points_P2: np.ndarray, p_WS_W: np.ndarray, R_WS: np.ndarray) -> np.ndarray:
    """Points (P, 2) ``[x, y]`` of a 2-D scan in the sensor frame (x boresight, y left, z up, at
    height 0) -> the world's horizontal plane (P, 2): :math:`(p_{WS} + R_{WS}\\,[x, y, 0]^T)_{xy}`."""
    p = np.asarray(points_P2, float).reshape(-1, 2)
    R = np.asarray(R_WS, float)
    if R.shape != (3, 3):
        raise MappingError(f"R_WS must be (3, 3), got {R.shape}")
    return (np.asarray(p_WS_W, float).reshape(3)[:2] + p @ R[:2, :2].T).astype(float)


def boresight_heading_rad(R_WS: np.ndarray) -> float:
    """Heading of the sensor's boresight (its x axis) in the world's horizontal plane [rad]."""
    R = np.asarray(R_WS, float)
    return float(math.atan2(R[1, 0], R[0, 0]))


class OccupancyGrid:
    """Log-odds occupancy grid (module docstring); `integrate` one scan at a time."""

    def __init__(self, geometry: MapGeometry, config: OccupancyConfig = OccupancyConfig()) -> None:
        if abs(geometry.resolution_m - config.resolution_m) > 1e-12:
            raise MappingError(f"geometry resolution {geometry.resolution_m} != config {config.resolution_m}")
        self.geometry, self.config = geometry, config
        self.logodds_XY = np.zeros(geometry.shape, np.float64)
        self.touched_XY = np.zeros(geometry.shape, bool)
        self.scans = 0
        xc, yc = geometry.centres()
        self._cx, self._cy = np.meshgrid(xc, yc, indexing="ij")

    def integrate(self, points_W2: np.ndarray, sensor_W2: np.ndarray, heading_rad: float) -> None:
        """One scan: its points ``points_W2`` (P, 2) in the world [m], seen from ``sensor_W2`` (2,)
        with boresight heading ``heading_rad``. Points outside the field of view or the map are
        dropped (a point cloud's grid reaches beyond the radar's 75 deg)."""
        cfg, g = self.config, self.geometry
        s = np.asarray(sensor_W2, float).reshape(-1)
        p = np.asarray(points_W2, float).reshape(-1, 2)
        if s.shape != (2,) or not np.all(np.isfinite(s)) or not math.isfinite(heading_rad):
            raise MappingError(f"sensor pose must be finite, got {sensor_W2!r}, heading {heading_rad!r}")
        p = p[np.all(np.isfinite(p), axis=1)]
        fov = math.radians(cfg.fov_half_deg)
        w = math.radians(cfg.beam_width_deg)
        # the points' beams and ranges
        d = p - s
        r_p = np.hypot(d[:, 0], d[:, 1])
        b_p = _wrap(np.arctan2(d[:, 1], d[:, 0]) - heading_rad)
        keep = (np.abs(b_p) <= fov) & (r_p >= cfg.min_range_m) & (r_p <= cfg.max_range_m)
        p, r_p, b_p = p[keep], r_p[keep], b_p[keep]
        first_B = np.full(cfg.n_beams, np.inf)
        np.minimum.at(first_B, np.clip(((b_p + fov) / w).astype(int), 0, cfg.n_beams - 1), r_p)
        empty = ~np.isfinite(first_B)
        first_B[empty] = 0.0 if cfg.empty_beam_free_m is None else cfg.empty_beam_free_m + cfg.hit_margin_m
        # the cells' beams and ranges (only the box the field of view can reach)
        i0, i1, j0, j1 = self._window(s, cfg.max_range_m)
        cx, cy = self._cx[i0:i1, j0:j1] - s[0], self._cy[i0:i1, j0:j1] - s[1]
        r_c = np.hypot(cx, cy)
        b_c = _wrap(np.arctan2(cy, cx) - heading_rad)
        in_fov = (np.abs(b_c) <= fov) & (r_c >= cfg.min_range_m) & (r_c <= cfg.max_range_m)
        beam_c = np.clip(((b_c + fov) / w).astype(int), 0, cfg.n_beams - 1)
        free = in_fov & (r_c < first_B[beam_c] - cfg.hit_margin_m)
        hit = np.zeros(g.shape, bool)
        i, j, ok = g.cell_of(p)
        hit[i[ok], j[ok]] = True
        sub = self.logodds_XY[i0:i1, j0:j1]
        sub[free & ~hit[i0:i1, j0:j1]] += cfg.l_miss
        self.touched_XY[i0:i1, j0:j1] |= free
        self.logodds_XY[hit] += cfg.l_hit
        self.touched_XY |= hit
        np.clip(self.logodds_XY, logit(cfg.p_min), logit(cfg.p_max), out=self.logodds_XY)
        self.scans += 1

    def _window(self, s: np.ndarray, reach_m: float) -> tuple[int, int, int, int]:
        g = self.geometry
        lo = np.floor((s - reach_m - [g.x0_m, g.y0_m]) / g.resolution_m).astype(int)
        hi = np.ceil((s + reach_m - [g.x0_m, g.y0_m]) / g.resolution_m).astype(int) + 1
        return (int(np.clip(lo[0], 0, g.n_x)), int(np.clip(hi[0], 0, g.n_x)),
                int(np.clip(lo[1], 0, g.n_y)), int(np.clip(hi[1], 0, g.n_y)))

    def probabilities(self) -> np.ndarray:
        """Occupancy probability (n_x, n_y); 0.5 where nothing was seen."""
        return 1.0 / (1.0 + np.exp(-self.logodds_XY))

    def occupied(self) -> np.ndarray:
        """Boolean (n_x, n_y): cells above ``p_occupied``."""
        return self.logodds_XY > logit(self.config.p_occupied)

    def ros_occupancy_YX(self) -> np.ndarray:
        """int8 (n_y, n_x) in ROS's convention: 0..100 the probability in percent, -1 unknown."""
        occ = np.round(100.0 * self.probabilities()).astype(np.int8)
        occ[~self.touched_XY] = -1
        return np.ascontiguousarray(occ.T)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class MapScore:
    """Occupied cells of a map against a truth map on the same cells.

    ``precision``: fraction of the map's occupied cells with a truth-occupied cell within
    ``tolerance_cells`` (Chebyshev distance, cells); ``recall``: fraction of the truth's occupied
    cells with an occupied map cell within it. ``*_exact``: the same with no tolerance."""

    precision: float
    recall: float
    precision_exact: float
    recall_exact: float
    occupied_cells: int
    truth_cells: int
    tolerance_cells: int

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def score_map(occupied_XY: np.ndarray, truth_XY: np.ndarray, tolerance_cells: int = 1) -> MapScore:
    """Precision and recall of ``occupied_XY`` against ``truth_XY`` (both boolean, one shape).

    An empty map has no precision (nan), an empty truth no recall (nan)."""
    a, t = np.asarray(occupied_XY, bool), np.asarray(truth_XY, bool)
    if a.shape != t.shape or a.ndim != 2:
        raise MappingError(f"maps must be 2-D of one shape, got {a.shape} and {t.shape}")
    if tolerance_cells < 0:
        raise MappingError(f"tolerance_cells must be >= 0, got {tolerance_cells}")
    k = 2 * int(tolerance_cells) + 1
    near_t = ndimage.maximum_filter(t, size=k, mode="constant") if tolerance_cells else t
    near_a = ndimage.maximum_filter(a, size=k, mode="constant") if tolerance_cells else a
    na, nt = int(a.sum()), int(t.sum())
    frac = lambda num, den: float(num) / den if den else float("nan")
    return MapScore(frac((a & near_t).sum(), na), frac((t & near_a).sum(), nt), frac((a & t).sum(), na),
                    frac((t & a).sum(), nt), na, nt, int(tolerance_cells))
