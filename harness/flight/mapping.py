"""The map of a flight's pass: its windows' point clouds in one log-odds occupancy grid, against the lidar's.

Every window `harness.flight.pointcloud.FlightPointClouds` took (accepted windows 0.5 s apart: no two
share a radar frame, so each is an independent look) gives two point clouds in its image frame: the
U-Net's and the CFAR baseline's (`uavsar.pointcloud.detector.cfar_points`). Each is placed in the
world with the **autopilot's** pose at the window's start (its odometry, moved into the scene's
frame by the offset measured on the ground before take-off, `harness.flight.record.est_to_truth_offset`)
and integrated into a `uavsar.mapping.OccupancyGrid` with the radar's free space along each beam.

Truth: the emulated lidar's slice (`harness.dataset.masks.lidar_truth`, as the point-cloud figures)
taken from each window's **true** image origin, placed with the true pose; its map is the cells
holding a lidar point. Both maps share one grid (0.2 m cells). `uavsar.mapping.score_map` gives
the precision and recall of the radar map's occupied cells, a cell counting as matched when a cell
of the other map lies within one cell (0.2 m, the issue's "at 0.2 m"), and exactly (no tolerance).
``*_single_looks``: the same for the cells any window's points fell in (no log-odds, no free space):
what one window hallucinates and repeated looks are to remove.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from harness.dataset.masks import MaskPreset, lidar_truth, visible_lidar
from harness.flight.record import FlightRecord, est_to_truth_offset, estimate_pose_at, truth_pose_at
from harness.world.frames import Mount, R_WB_from_R_NB, ned_to_enu, radar_pose_W
from uavsar.mapping.occupancy import (
    MapGeometry,
    OccupancyConfig,
    OccupancyGrid,
    boresight_heading_rad,
    radar_frame_to_world,
    score_map,
)

MAP_TARGETS = {"precision": 0.9, "recall": 0.6}
"""The issue's targets for the map of ``./dev fly``'s pass (occupied cells, 0.2 m)."""
TOLERANCE_CELLS = 1
"""A map cell matches a truth cell within this many cells (Chebyshev; 1 cell = 0.2 m)."""


@dataclass(frozen=True)
class PassMaps:
    """The maps of a pass on one grid: U-Net and CFAR log-odds grids, the lidar's occupied cells
    (``lidar_XY``, and its part lit by the radar ``lidar_lit_XY``), the image origins of the windows
    as the autopilot placed them and as they were (``sensors_W2``, ``truth_sensors_W2``), the last
    window's start ``t_s``."""

    geometry: MapGeometry
    unet: OccupancyGrid
    cfar: OccupancyGrid
    lidar_XY: np.ndarray
    lidar_lit_XY: np.ndarray
    sensors_W2: np.ndarray
    truth_sensors_W2: np.ndarray
    t_s: float


def _image_origins(p_N: np.ndarray, q_NB: np.ndarray, start_W: np.ndarray, mount: Mount,
                   origin_R_W3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World image origins (N, 3) and radar attitudes (N, 3, 3) from NED body poses."""
    p_WR, R_WR = radar_pose_W(ned_to_enu(p_N) + np.asarray(start_W, float), R_WB_from_R_NB(Rotation.from_quat(q_NB).as_matrix()), mount)
    return p_WR + np.einsum("nij,nj->ni", R_WR, origin_R_W3), R_WR


def pass_maps(rec: FlightRecord, taken: list, cfar_points: list[np.ndarray], scene, start_W: np.ndarray, mount: Mount,
              seed: int, config: OccupancyConfig | None = None) -> tuple[dict, PassMaps | None]:
    """Maps and figures of a pass (module docstring); ``({"windows": 0, ...}, None)`` without windows.

    ``taken``: `FlightPointClouds.taken`; ``cfar_points``: `FlightPointClouds.cfar_points`;
    ``config`` None: `OccupancyConfig`'s defaults."""
    config = config or OccupancyConfig()
    out: dict = {"windows": len(taken), "resolution_m": config.resolution_m,
                 "tolerance_m": TOLERANCE_CELLS * config.resolution_m, "pose": "autopilot odometry",
                 "truth": "lidar slice from the true poses", "targets": MAP_TARGETS, "no_truth": [],
                 "config": asdict(config)}
    if not taken or not rec.truth_t_s or not rec.est_t_s:
        return out, None
    t = np.array([w[0] for w in taken], float)
    origin_R = np.array([w[3] for w in taken], float).reshape(-1, 3)
    p_est, q_est = estimate_pose_at(rec, t)
    o_est, R_est = _image_origins(p_est - est_to_truth_offset(rec), q_est, start_W, mount, origin_R)
    p_tru, q_tru = truth_pose_at(rec, t)
    o_tru, R_tru = _image_origins(p_tru, q_tru, start_W, mount, origin_R)
    geom = MapGeometry.around(np.vstack([o_est[:, :2], o_tru[:, :2]]), config.max_range_m + config.resolution_m,
                              config.resolution_m)
    unet, cfar = OccupancyGrid(geom, config), OccupancyGrid(geom, config)
    single = {"unet": np.zeros(geom.shape, bool), "cfar": np.zeros(geom.shape, bool)}
    lidar_W, lit_W = [], []
    rule = MaskPreset.PAPER.value
    for k, (t0, x, pts, _) in enumerate(taken):
        heading = boresight_heading_rad(R_est[k])
        for name, grid, p in (("unet", unet, pts), ("cfar", cfar, cfar_points[k])):
            p_W = radar_frame_to_world(p, o_est[k], R_est[k])
            grid.integrate(p_W, o_est[k, :2], heading)
            single[name] |= geom.rasterise(p_W)
        try:
            lid = lidar_truth(scene, o_tru[k], R_tru[k], t0 + 0.25, np.random.default_rng([int(seed), 4000 + k]))
        except ValueError as exc:  # a truth pose the lidar refuses (inside a solid, below the floor)
            out["no_truth"].append(f"t={t0:.2f} s: {exc}")
            continue
        lidar_W.append(radar_frame_to_world(lid, o_tru[k], R_tru[k]))
        lit_W.append(radar_frame_to_world(visible_lidar(x, lid, rule), o_tru[k], R_tru[k]))
    lidar = geom.rasterise(np.vstack(lidar_W) if lidar_W else np.zeros((0, 2)))
    lit = geom.rasterise(np.vstack(lit_W) if lit_W else np.zeros((0, 2)))
    for name, grid in (("unet", unet), ("cfar", cfar)):
        s = score_map(grid.occupied(), lidar, TOLERANCE_CELLS).as_dict()
        s["recall_vs_lit_lidar"] = score_map(grid.occupied(), lit, TOLERANCE_CELLS).recall
        one = score_map(single[name], lidar, TOLERANCE_CELLS)
        s["precision_single_looks"], s["recall_single_looks"] = one.precision, one.recall
        s["cells_single_looks"] = one.occupied_cells
        s["meets_targets"] = bool(s["precision"] >= MAP_TARGETS["precision"] and s["recall"] >= MAP_TARGETS["recall"])
        out[name] = s
    out["lidar_cells"], out["lidar_lit_cells"] = int(lidar.sum()), int(lit.sum())
    out["grid_cells"] = [geom.n_x, geom.n_y]
    out["origin_m"] = [geom.x0_m, geom.y0_m]
    out["pose_error_m_mean"] = float(np.mean(np.linalg.norm(o_est[:, :2] - o_tru[:, :2], axis=1)))
    return out, PassMaps(geom, unet, cfar, lidar, lit, o_est[:, :2], o_tru[:, :2], float(t[-1]))
