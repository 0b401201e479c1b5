"""The model-free baseline: CFAR on the model's own input, its detections as a point cloud.

The U-Net sees the normalised image `uavsar.sar.imaging.model_input`: dB above the noise floor
(the 30th percentile), clipped to ``[low_db, high_db]`` and mapped to [0, 1] (`LevelsPreset.PAPER`:
20..50 dB). That map is undone here, :math:`z = 10^{(\\mathrm{low} + (\\mathrm{high} - \\mathrm{low})\\,x) / 10}`
(power over the floor; cells clipped at ``low_db`` stay there), cells outside the field of view
(range beyond the grid's reach, or behind the radar) are marked non-finite, and `uavsar.sar.detection.cfar_2d`
runs on it. The baseline so works on exactly what the network gets, in the bench (whose dataset
keeps only model inputs) and in a flight.

Walls are extended targets: a cell-averaging ring on a wall holds the wall and masks it, so the
baseline is OS-CFAR (Rohling's k = 0.75 N ignores up to a quarter of the ring), every detected cell
kept (no peak grouping: a map wants the wall's cells, not one peak per wall). Guard one cell
(0.19 m, about the 0.67 deg beam at 10 m and the range resolution's 4 cm up to a few cells of
blur), training three cells beyond: a ring of 9 x 9 - 3 x 3 = 72 cells.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from uavsar.pointcloud.grid import MODEL_GRID, ModelGrid
from uavsar.pointcloud.infer import check_input, mask_to_points
from uavsar.sar.detection import CfarConfig, CfarKind, cfar_2d
from uavsar.sar.imaging import ImagingLevels, LevelsPreset

CFAR_BASELINE = CfarConfig(kind=CfarKind.OS, guard=(1, 1), train=(3, 3), pfa=1e-3, peaks_only=False)
"""The baseline's detector; its ``pfa`` is chosen on validation scenes (`CFAR_PFAS`) by the bench."""
CFAR_PFAS = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5, 1e-6)
"""Design false-alarm rates the bench chooses among on the validation scenes."""
GRID_REACH_M = 12.29
"""Range of the model grid's field of view [m] (the lidar slice's and the range axis' last bin)."""


def model_input_power(x_XY: np.ndarray, levels: ImagingLevels | LevelsPreset = LevelsPreset.PAPER,
                      grid: ModelGrid = MODEL_GRID, reach_m: float = GRID_REACH_M) -> np.ndarray:
    """Power over the noise floor (linear) of a model input; NaN outside the field of view."""
    x = check_input(x_XY, grid).astype(np.float64)
    lv = getattr(levels, "value", levels)
    z = 10.0 ** ((lv.low_db + (lv.high_db - lv.low_db) * x) / 10.0)
    c = grid.centres_XY2()
    z[(c[..., 0] < 0) | (np.hypot(c[..., 0], c[..., 1]) > reach_m)] = np.nan
    return z


def cfar_points(x_XY: np.ndarray, config: CfarConfig = CFAR_BASELINE, *, pfa: float | None = None,
                levels: ImagingLevels | LevelsPreset = LevelsPreset.PAPER, grid: ModelGrid = MODEL_GRID) -> np.ndarray:
    """The CFAR baseline's point cloud of a model input: detected cell centres (N, 2) ``[x, y]`` [m]
    in the radar frame (as `PointCloudModel.points`); an all-zero input gives an empty cloud."""
    x = check_input(x_XY, grid)
    if not np.any(x):
        return np.zeros((0, 2), np.float32)
    cfg = config if pfa is None else replace(config, pfa=float(pfa))
    return mask_to_points(cfar_2d(model_input_power(x, levels, grid), cfg).det, grid)
