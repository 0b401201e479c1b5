"""Point-cloud ground truth: the lidar's slice in the radar's field of view, and the masks made from it.

Ground truth: one lidar scan from the middle of the aperture (the image-frame origin, radar axes),
keeping the slice ``-0.25 m < z < 0.5 m`` inside the radar's field of view (|azimuth| <= 75 deg,
range <= 12.29 m) and on the model grid. The mask marks the model-grid cells whose radar input is
``>= threshold`` and that lie within ``radius_m`` of a lidar point (`MaskPreset`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.spatial import cKDTree

from radar_emulator.lidar import LidarConfig, scan
from radar_emulator.scene import Scene
from uavsar.pointcloud.grid import MODEL_GRID, ModelGrid

SLICE_Z_M = (-0.25, 0.5)
"""Ground-truth slice relative to the radar [m] (the paper)."""
FOV_HALF_DEG = 75.0
"""Radar azimuth field of view used for the truth (the emulator's ``az_half_fov_deg``)."""
TRUTH_LIDAR = LidarConfig(az_fov_deg=180.0, el_min_deg=-20.0, el_max_deg=20.0, az_res_deg=0.5, el_res_deg=0.5)
"""Forward half of a Mid-360-like scan, finer than the real one (0.5 deg) so the thin 0.75 m slice
holds several rings even at 10 m; -20..20 deg covers the slice from 0.7 m outwards."""


class DatasetError(ValueError):
    """A dataset that cannot be built or read (bad arguments, missing manifest, inconsistent shard)."""


@dataclass(frozen=True)
class MaskRule:
    """Mask = radar input ``>= threshold`` and within ``radius_m`` of a lidar point.

    With ``surface_m`` the mask is the lidar's own surfaces instead: every cell within
    ``surface_m`` of a lidar point that the radar lights (a point within ``radius_m`` of a cell
    ``>= threshold``, `visible_lidar`), whatever that cell's own input.
    """

    threshold: float
    radius_m: float
    surface_m: float | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.threshold <= 1 or not self.radius_m > 0 or not (self.surface_m is None or self.surface_m > 0):
            raise DatasetError(f"bad mask rule {self}")


class MaskPreset(Enum):
    """The paper (>= 0.05 within 1 m), the authors' reference code (>= 0.25 within 0.65 m), and
    ``LIDAR_SURFACE`` (not the paper's): the cells within 0.15 m of a lidar point the paper's rule
    calls lit. 0.15 m is half a cell's diagonal (0.136 m) plus a little of the lidar's 2 cm noise,
    so a point marks its own cell and a neighbour it lies on the edge of. A network trained on it
    draws the surfaces themselves rather than the lit blobs around them (docs/pointcloud.md)."""

    PAPER = MaskRule(0.05, 1.0)
    REFERENCE_CODE = MaskRule(0.25, 0.65)
    LIDAR_SURFACE = MaskRule(0.05, 1.0, 0.15)


def mask_preset(preset: MaskPreset | str) -> MaskPreset:
    """A `MaskPreset` from itself or its name (``paper``, ``reference_code``, ``lidar_surface``)."""
    if isinstance(preset, MaskPreset):
        return preset
    try:
        return MaskPreset[str(preset).upper()]
    except KeyError:
        raise DatasetError(f"unknown mask preset {preset!r}; known: {', '.join(p.name.lower() for p in MaskPreset)}") from None


def lidar_slice(points_L3: np.ndarray, grid: ModelGrid = MODEL_GRID, max_range_m: float = 12.29) -> np.ndarray:
    """The truth slice: ``-0.25 < z < 0.5`` m, |azimuth| <= 75 deg, range <= max, on the grid -> (P, 2) [m]."""
    p = np.asarray(points_L3, dtype=float).reshape(-1, 3)
    r = np.hypot(p[:, 0], p[:, 1])
    az = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    keep = (p[:, 2] > SLICE_Z_M[0]) & (p[:, 2] < SLICE_Z_M[1]) & (np.abs(az) <= FOV_HALF_DEG) & (r <= max_range_m)
    q = p[keep, :2]
    return q[grid.contains(q)].astype(np.float32)


def lidar_truth(scene: Scene, p_WL_W: np.ndarray, R_WR: np.ndarray, t_s: float, rng: np.random.Generator) -> np.ndarray:
    """The truth cloud of one synthetic-array scan: a `TRUTH_LIDAR` scan from ``p_WL_W`` (the
    image frame's origin) in radar axes ``R_WR`` at scene time ``t_s``, cut to `lidar_slice`, (P, 2) [m]."""
    return lidar_slice(scan(scene, p_WL_W, R_WR, t_s, rng, TRUTH_LIDAR))


def make_mask(input_XY: np.ndarray, lidar_P2: np.ndarray, rule: MaskRule, grid: ModelGrid = MODEL_GRID) -> np.ndarray:
    """uint8 mask: cells with ``input >= rule.threshold`` whose centre is within ``rule.radius_m`` of a
    lidar point; with ``rule.surface_m``, the cells within that of a lit lidar point (`MaskRule`)."""
    mask = np.zeros(grid.shape, dtype=np.uint8)
    if rule.surface_m is not None:
        lidar_P2, radius, lit = visible_lidar(input_XY, lidar_P2, rule, grid), rule.surface_m, True
    else:
        radius, lit = rule.radius_m, np.asarray(input_XY) >= rule.threshold
    if len(lidar_P2) == 0:
        return mask
    d, _ = cKDTree(np.asarray(lidar_P2, float)).query(grid.centres_XY2().reshape(-1, 2), k=1, distance_upper_bound=radius)
    mask[np.isfinite(d).reshape(grid.shape) & lit] = 1
    return mask


def visible_lidar(input_XY: np.ndarray, lidar_P2: np.ndarray, rule: MaskRule, grid: ModelGrid = MODEL_GRID) -> np.ndarray:
    """The truth cloud of the metrics: lidar slice points within ``rule.radius_m`` of a cell whose
    radar input is ``>= rule.threshold`` (the mask rule read the other way round), (P, 2) [m].

    It drops what the radar cannot see at all (walls at grazing incidence, shadowed objects), which
    no radar-only method can recover, and keeps the lidar's continuous positions (not cell centres)."""
    lid = np.asarray(lidar_P2, float).reshape(-1, 2)
    bright = grid.centres_XY2()[np.asarray(input_XY) >= rule.threshold]
    if len(lid) == 0 or len(bright) == 0:
        return np.zeros((0, 2), np.float32)
    d, _ = cKDTree(bright).query(lid, k=1, distance_upper_bound=rule.radius_m)
    return lid[np.isfinite(d)].astype(np.float32)
