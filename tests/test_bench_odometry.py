"""A small run of ``uavsar bench odometry``: two emulated trajectories, recovered against truth.

The full benchmark (22 trajectories, real data) runs as ``uavsar bench odometry --json``; its
numbers are in docs/odometry.md.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from harness.bench.odometry import (
    Trajectory,
    TrajectoryKind,
    add_spurious_detections,
    bench_odometry,
    best_solver_for,
    default_trajectories,
)
from harness.world.frames import MOUNT_FORWARD
from uavsar.ego_velocity import EgoSolver
from uavsar.radar_config import iwr1843, iwr6843_ods


def test_default_set_covers_the_issue():
    trajs = default_trajectories()
    assert len(trajs) >= 20
    assert {t.scene for t in trajs} == {"lab", "arena"}
    assert {t.kind for t in trajs} == set(TrajectoryKind)
    speeds = [np.hypot(*t.v_W_m_s[:2]) for t in trajs if t.kind is TrajectoryKind.LATERAL]
    assert min(speeds) == pytest.approx(0.3) and max(speeds) == pytest.approx(0.7)


def test_trajectory_truth_velocity_in_radar_frame():
    """Lateral pass to the left at 0.5 m/s, heading +x: the front radar (y left) moves along +y_R."""
    t = Trajectory("t", TrajectoryKind.LATERAL, "lab", (0.0, 0.0), 1.5, (0.0, 0.5, 0.0))
    pose = t.radar_pose_fn(MOUNT_FORWARD)
    p, R = pose(np.array([0.0, 0.1]))
    v_R = R[0].T @ ((p[1] - p[0]) / 0.1)
    assert np.allclose(v_R, [0.0, 0.5, 0.0], atol=1e-12)
    assert p[0, 2] == pytest.approx(1.5)  # forward mount is level with the body origin


def test_spurious_fraction_and_solver_choice(rng):
    det = np.zeros((90, 5))
    out = add_spurious_detections(det, iwr1843(), 0.10, rng)
    assert out.shape[0] == 100 and np.all(out[90:, 2] == 0.0)  # azimuth-only radar: z = 0
    assert np.all(np.abs(out[90:, 3]) <= iwr1843().max_velocity_m_s)
    assert best_solver_for(iwr1843()) is EgoSolver.MLESAC_WLS_GROUND  # no elevation -> floor-aware
    assert best_solver_for(iwr6843_ods()) is EgoSolver.MLESAC_WLS_3D


def test_small_benchmark_recovers_truth(tmp_path):
    trajs = {t.name: t for t in default_trajectories(n_frames=2)}
    run = [trajs["lab-lateral-0.5"], trajs["arena-yaw-0.3-lateral"]]
    res = bench_odometry(trajectories=run, realdata_dir=tmp_path, progress=False, timing_repeats=5)
    json.dumps(res)
    assert res["n_frames"] == 4 and res["best_solver"] == "mlesac_wls_ground"
    assert "error" in res["realdata"]
    for name in ("lab-lateral-0.5", "arena-yaw-0.3-lateral"):
        r = res["by_trajectory"][name]
        assert r["altitude_valid_fraction"] == 1.0 and r["velocity_valid_fraction_mlesac_wls_2d"] == 1.0
        # Level translation: ~70 static inliers, Doppler bin 0.024 m/s -> LSQ noise < 0.005 m/s;
        # 10 % spurious points and the walker are rejected. 0.04 m/s is the issue's target.
        assert r["velocity_mae_m_s_best"] < 0.04
        # The 3-D solver is degenerate on an azimuth-only cloud: flagged, never a value.
        assert r["velocity_valid_fraction_mlesac_wls_3d"] == 0.0
        # Altitude: the tracked return lies *beyond* the nearest floor point (bias > 0): the floor's
        # glistening zone spreads the return over h (1 + ~s^2), s the rms facet slope (tiles
        # tan 3 deg: +0.4 cm at 1.5 m; concrete tan 5 deg: +1.2 cm). See docs/odometry.md.
        assert r["altitude_bias_m_zoom"] > 0
    lab = res["by_trajectory"]["lab-lateral-0.5"]
    # The paper's RANSAC on a clean lateral pass meets its 0.063 m/s; with a yaw rate, the walker
    # and spurious points it does not always (measured 0.065 here, 0.34 in the full run).
    assert lab["velocity_valid_fraction_ransac_lsq_2d"] == 1.0 and lab["velocity_mae_m_s_ransac"] < 0.063
    assert lab["altitude_mae_m_zoom"] < 0.035
    assert res["by_trajectory"]["arena-yaw-0.3-lateral"]["altitude_mae_m_zoom"] < 0.08
    # a time is reported, not asserted: the 5 ms target is the benchmark's (`uavsar bench odometry`)
    assert math.isfinite(res["frame_ms"]) and res["frame_ms"] > 0
