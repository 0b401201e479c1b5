"""The map of a pass (`harness.flight.mapping`): placement with the autopilot's pose, and a flight's map."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_flight_pointcloud import _window

from harness.dataset.scenes import SceneKind
from harness.flight.fly import Backend, FlyConfig, fly
from harness.flight.mapping import pass_maps
from harness.flight.pointcloud import FlightPointClouds
from harness.flight.record import FlightRecord
from harness.logs.reader import FlightLogReader
from harness.world.frames import MOUNT_FORWARD
from missions.common import Phase
from uavsar.pointcloud.infer import LIDAR_SURFACE_CHECKPOINT, PointCloudModel


def _with_estimate(rec: FlightRecord, shift_N: np.ndarray, t_takeoff_s: float) -> FlightRecord:
    """``rec``'s truth as the autopilot's estimate, off by ``shift_N`` after ``t_takeoff_s`` (before it the
    two agree, so the ground alignment `est_to_truth_offset` measures no offset)."""
    out = FlightRecord()
    for t, p, v, q in zip(rec.truth_t_s, rec.truth_p_N, rec.truth_v_N, rec.truth_q_NB):
        out.add_truth(t, p, v, q, False)
        out.add_estimate(t, p + (shift_N if t > t_takeoff_s else 0.0), v, q, True)
    out.phases = [Phase("takeoff", rec.truth_t_s[0], t_takeoff_s)]
    return out


def test_the_map_is_placed_with_the_autopilots_pose():
    """One window of an unseen scene mapped with an exact estimate matches the lidar's map far better
    than with an estimate 1 m off (five cells): the points go where the autopilot says the radar was."""
    scene, radar, ap, rec, start_W, _, _ = _window(90013, SceneKind.LAB, 1.0)
    fpc = FlightPointClouds(radar, PointCloudModel(LIDAR_SURFACE_CHECKPOINT))
    fpc(1.0, ap)
    good, maps = pass_maps(_with_estimate(rec, np.zeros(3), 0.9), fpc.taken, fpc.cfar_points, scene, start_W, MOUNT_FORWARD, 0)
    off, _ = pass_maps(_with_estimate(rec, np.array([1.0, 0.0, 0.0]), 0.9), fpc.taken, fpc.cfar_points, scene, start_W,
                       MOUNT_FORWARD, 0)
    assert good["windows"] == 1 and good["lidar_cells"] > 20 and maps.lidar_XY.sum() == good["lidar_cells"]
    assert good["pose_error_m_mean"] < 1e-9 and off["pose_error_m_mean"] == pytest.approx(1.0, abs=1e-6)
    # the surface model's points lie within 0.2 m of the lidar for most cells of a single look
    # (0.56 of the cells over a whole flight, see docs/pointcloud.md); 1 m off, few do
    assert good["unet"]["precision_single_looks"] > off["unet"]["precision_single_looks"] + 0.2, (good["unet"], off["unet"])
    assert good["unet"]["precision_single_looks"] > 0.3, good["unet"]


@pytest.mark.flight
def test_a_lateral_pass_leaves_its_map_in_the_report_the_png_and_the_log(tmp_path):
    cfg = FlyConfig(mission="lateral_pass", backend=Backend.EMBEDDED, out=tmp_path, seed=2, instance=8,
                    mission_params={"passes": 2}, progress=False, max_rtf=8.0)
    report = fly(cfg)
    assert report["status"] == "completed", report["status"]
    m = json.loads((tmp_path / "report.json").read_text())["imaging"]["map"]
    assert m["windows"] >= 5 and m["lidar_cells"] > 50 and (tmp_path / "pass_map.png").exists(), m
    for name in ("unet", "cfar"):
        s = m[name]
        assert 0.0 <= s["precision"] <= 1.0 and 0.0 <= s["recall"] <= 1.0 and s["truth_cells"] == m["lidar_cells"], s
        # the radar sees the lab's back wall and shelves in every window: a map without them is broken
        # (seed 0 of ./dev fly: recall 0.95 U-Net, 0.86 CFAR)
        assert s["recall"] >= 0.4, s
    maps = FlightLogReader(tmp_path / "flight.mcap").read(["/map/unet", "/map/cfar", "/map/lidar"])
    nx, ny = m["grid_cells"]
    for topic, key in (("/map/unet", "unet"), ("/map/cfar", "cfar"), ("/map/lidar", None)):
        (g,) = maps[topic]
        assert g.occupancy_YX.shape == (ny, nx) and g.frame_id == "world_enu"
        assert g.resolution_m == pytest.approx(0.2) and np.allclose(g.origin_xy_m, m["origin_m"])
        occupied = int(np.sum(g.occupancy_YX > 50))
        assert occupied == (m[key]["occupied_cells"] if key else m["lidar_cells"]), topic
