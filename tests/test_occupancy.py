"""The pass map's occupancy grid (`uavsar.mapping.occupancy`) on scenes whose truth the test makes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavsar.mapping.occupancy import (
    MapGeometry,
    MappingError,
    OccupancyConfig,
    OccupancyGrid,
    boresight_heading_rad,
    radar_frame_to_world,
    score_map,
)

WALL_X_M = 6.0  # a room: back wall x = 6 m (y -3..3 m), side walls y = +-3 m (x 0..6 m); the
# sensor flies along y at x = 0 facing +x, so every beam of its field of view ends on a wall
CFG = OccupancyConfig()


def _wall_points(rng: np.random.Generator, n: int = 120, sigma_m: float = 0.03) -> np.ndarray:
    y = rng.uniform(-3.0, 3.0, n)
    return np.stack([WALL_X_M + rng.normal(0, sigma_m, n), y], axis=1)


def _room_points(rng: np.random.Generator) -> np.ndarray:
    side = rng.uniform(0.0, WALL_X_M, (2, 120))
    sides = [np.stack([side[k], np.full(120, sgn * 3.0) + rng.normal(0, 0.03, 120)], axis=1) for k, sgn in ((0, 1), (1, -1))]
    return np.vstack([_wall_points(rng), *sides])


def _room_truth(geom: MapGeometry) -> np.ndarray:
    t = np.linspace(0.0, 1.0, 600)
    return geom.rasterise(np.vstack([np.stack([np.full(600, WALL_X_M), -3 + 6 * t], axis=1),
                                     np.stack([WALL_X_M * t, np.full(600, 3.0)], axis=1),
                                     np.stack([WALL_X_M * t, np.full(600, -3.0)], axis=1)]))


def _scan_oracle(grid: OccupancyGrid, points_W2: np.ndarray, sensor_W2: np.ndarray, heading: float) -> np.ndarray:
    """The inverse sensor model written cell by cell (slow, obvious): the expected log-odds change."""
    cfg, g = grid.config, grid.geometry
    fov, w = math.radians(cfg.fov_half_deg), math.radians(cfg.beam_width_deg)
    first = np.full(cfg.n_beams, np.inf)
    hit = np.zeros(g.shape, bool)
    for p in points_W2:
        d = p - sensor_W2
        r, b = math.hypot(*d), (math.atan2(d[1], d[0]) - heading + math.pi) % (2 * math.pi) - math.pi
        if abs(b) <= fov and cfg.min_range_m <= r <= cfg.max_range_m:
            k = min(int((b + fov) / w), cfg.n_beams - 1)
            first[k] = min(first[k], r)
            i, j = int(math.floor((p[0] - g.x0_m) / g.resolution_m)), int(math.floor((p[1] - g.y0_m) / g.resolution_m))
            if 0 <= i < g.n_x and 0 <= j < g.n_y:
                hit[i, j] = True
    delta = np.where(hit, cfg.l_hit, 0.0)
    xc, yc = g.centres()
    for i in range(g.n_x):
        for j in range(g.n_y):
            d = np.array([xc[i], yc[j]]) - sensor_W2
            r, b = math.hypot(*d), (math.atan2(d[1], d[0]) - heading + math.pi) % (2 * math.pi) - math.pi
            if abs(b) <= fov and cfg.min_range_m <= r <= cfg.max_range_m and not hit[i, j]:
                r_first = first[min(int((b + fov) / w), cfg.n_beams - 1)]
                if math.isfinite(r_first) and r < r_first - cfg.hit_margin_m:
                    delta[i, j] = cfg.l_miss
    return delta


def test_one_scan_matches_the_cell_by_cell_model():
    rng = np.random.default_rng(1)
    geom = MapGeometry.around(np.zeros((1, 2)), 7.0, 0.2)
    grid = OccupancyGrid(geom, OccupancyConfig(max_range_m=7.0))
    pts = np.vstack([_wall_points(rng, 60), [[3.0, 1.0]]])
    heading = 0.05
    expect = _scan_oracle(grid, pts, np.array([0.1, -0.2]), heading)
    grid.integrate(pts, np.array([0.1, -0.2]), heading)
    np.testing.assert_allclose(grid.logodds_XY, expect, atol=1e-12)
    assert np.any(expect < 0) and np.any(expect > 0)


def test_repeated_looks_keep_the_walls_and_remove_what_one_look_hallucinates():
    """30 looks along a 3 m lateral pass in a room with a post; every look adds 5 spurious points
    anywhere inside the room (a window's phantoms, never twice in one place). The map keeps the
    walls and the post (recall) and no phantom (precision), while the union of the looks' cells is
    full of them. (A phantom with nothing behind it, no return farther along its beam, could not
    be cleared: the model takes no evidence from a beam without a return.)"""
    rng = np.random.default_rng(7)
    post = np.array([3.0, -1.0])
    sensors = np.stack([np.zeros(30), np.linspace(-1.5, 1.5, 30)], axis=1)
    geom = MapGeometry.around(sensors, CFG.max_range_m, CFG.resolution_m)
    grid = OccupancyGrid(geom, CFG)
    union = np.zeros(geom.shape, bool)
    for s in sensors:
        spurious = np.stack([rng.uniform(1.0, WALL_X_M - 0.8, 5), rng.uniform(-2.5, 2.5, 5)], axis=1)
        pts = np.vstack([_room_points(rng), post + rng.normal(0, 0.03, (6, 2)), spurious])
        grid.integrate(pts, s, 0.0)
        union |= geom.rasterise(pts)
    truth = _room_truth(geom) | geom.rasterise(post[None])
    s_map, s_union = score_map(grid.occupied(), truth), score_map(union, truth)
    # precision 1.0 would need every phantom cleared; one left of the 150 placed is 0.99
    assert s_map.precision >= 0.97, s_map
    # the walls' cells in the field of view are hit in most looks: their recall within one cell is ~1
    assert s_map.recall >= 0.95, s_map
    assert s_union.precision < 0.7, s_union  # 150 phantoms against ~90 truth cells (0.58 here)
    # and the phantoms' cells are free now: seen, below 0.5
    p = grid.probabilities()
    free = grid.touched_XY & ~grid.occupied()
    assert free.sum() > 600 and np.all(p[free] <= 0.5)  # most of the 30 x 30 cells inside the room


def test_a_beam_stops_at_its_first_return_and_an_empty_beam_says_nothing():
    geom = MapGeometry.around(np.zeros((1, 2)), 10.0, 0.2)
    grid = OccupancyGrid(geom, OccupancyConfig(beam_width_deg=2.0))
    grid.integrate(np.array([[4.1, 0.1]]), np.zeros(2), 0.0)  # cell centres: one beam holds the return and the first four
    i, j, _ = geom.cell_of(np.array([[2.1, 0.1], [3.9, 0.1], [4.1, 0.1], [5.1, 0.1], [2.1, 1.1]]))
    lo = grid.logodds_XY[i, j]
    assert lo[0] == pytest.approx(CFG.l_miss)  # in front of the return: free
    assert lo[1] == 0.0  # within the hit margin: untouched
    assert lo[2] == pytest.approx(CFG.l_hit)  # the return
    assert lo[3] == 0.0  # behind it: unseen
    assert lo[4] == 0.0  # another beam (26 deg off), no return in it: no evidence
    empty = OccupancyGrid(geom, OccupancyConfig(beam_width_deg=2.0, empty_beam_free_m=3.0))
    empty.integrate(np.array([[4.1, 0.1]]), np.zeros(2), 0.0)
    assert empty.logodds_XY[i[4], j[4]] == pytest.approx(CFG.l_miss)


def test_clamping_lets_a_cell_change_its_mind():
    geom = MapGeometry(0.0, -1.0, 0.2, 40, 10)
    grid = OccupancyGrid(geom)
    for _ in range(20):
        grid.integrate(np.array([[4.1, 0.1]]), np.zeros(2), 0.0)
    i, j, _ = geom.cell_of(np.array([[4.1, 0.1]]))
    assert grid.logodds_XY[i, j] == pytest.approx(math.log(0.97 / 0.03))
    # the cell is vacated: a return 2 m farther; after ceil((l_max - 0) / |l_miss|) = 9 looks it is free
    for _ in range(9):
        grid.integrate(np.array([[6.15, 0.15]]), np.zeros(2), 0.0)  # on the same ray
    assert not grid.occupied()[i, j]


def test_frames_and_ros_layout():
    c, s = math.cos(0.3), math.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    p = radar_frame_to_world(np.array([[2.0, 0.0], [0.0, 1.0]]), np.array([1.0, 2.0, 1.5]), R)
    np.testing.assert_allclose(p, [[1 + 2 * c, 2 + 2 * s], [1 - s, 2 + c]])
    assert boresight_heading_rad(R) == pytest.approx(0.3)
    geom = MapGeometry(-1.0, -2.0, 0.5, 4, 3)
    grid = OccupancyGrid(geom, OccupancyConfig(resolution_m=0.5))
    grid.logodds_XY[3, 1], grid.touched_XY[3, 1] = 3.0, True
    ros = grid.ros_occupancy_YX()
    assert ros.shape == (3, 4) and ros.dtype == np.int8 and ros[1, 3] == 95 and (ros == -1).sum() == 11


def test_bad_input_is_refused():
    with pytest.raises(MappingError):
        OccupancyConfig(p_hit=0.4)
    with pytest.raises(MappingError):
        OccupancyConfig(resolution_m=0.0)
    with pytest.raises(MappingError):
        MapGeometry.around(np.array([[np.nan, 0.0]]), 5.0, 0.2)
    with pytest.raises(MappingError):
        MapGeometry.around(np.array([[0.0, 0.0], [1e5, 0.0]]), 5.0, 0.2)  # 1e5 m of poses: refused, not allocated
    grid = OccupancyGrid(MapGeometry(0.0, 0.0, 0.2, 10, 10))
    with pytest.raises(MappingError):
        grid.integrate(np.zeros((1, 2)), np.array([np.nan, 0.0]), 0.0)
    with pytest.raises(MappingError):
        OccupancyGrid(MapGeometry(0.0, 0.0, 0.1, 10, 10))  # geometry and config disagree on the cell
    with pytest.raises(MappingError):
        score_map(np.zeros((3, 3), bool), np.zeros((3, 4), bool))
    empty = score_map(np.zeros((3, 3), bool), np.zeros((3, 3), bool))
    assert math.isnan(empty.precision) and math.isnan(empty.recall)
