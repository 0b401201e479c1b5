"""Point clouds of a flight's accepted windows against the lidar truth (`harness.flight.pointcloud`)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from harness.dataset.build import N_FRAMES, scene_parts
from harness.dataset.masks import lidar_truth
from harness.dataset.scenes import SceneKind
from harness.flight.checks import evaluate_checks
from harness.flight.pointcloud import FlightPointClouds
from harness.flight.record import FlightRecord
from harness.world.frames import MOUNT_FORWARD, R_NB_from_R_WB, R_WB_level, enu_to_ned
from harness.world.pose_history import mounted_pose
from missions.common import Check
from radar_emulator.adc import Impairments
from radar_emulator.emulator import RadarEmulator
from uavsar.pointcloud.infer import PointCloudModel
from uavsar.pointcloud.metrics import modified_hausdorff_m
from uavsar.radar_config import iwr1843
from uavsar.sar.geometry import build_aperture


def _window(scene_seed: int, kind: SceneKind, t0: float):
    """One emulated lateral-pass window of an unseen scene: its aperture (true velocity) and the
    truth record of the body pose around it, in NED about ``start_W``."""
    scene, pass_, scat = scene_parts(scene_seed, kind)
    radar = iwr1843()
    R_WB = R_WB_level(pass_["yaw_rad"])
    v_W = np.array([0.0, pass_["v_y_m_s"], 0.0])
    p_WB0 = np.array([pass_["x_m"], pass_["y0_m"], pass_["height_m"]])
    pose = mounted_pose(p_WB0, v_W, R_WB, MOUNT_FORWARD)
    emu = RadarEmulator(radar, scat, np.random.default_rng(scene_seed), Impairments())
    period = radar.frame.frame_period_s
    frames = [emu.frame(pose, t0 + f * period) for f in range(N_FRAMES)]
    R_WR = R_WB @ MOUNT_FORWARD.R_BR
    ap = build_aperture(radar, frames, [fr.t0_s for fr in frames], np.tile(R_WR.T @ v_W, (N_FRAMES, 1)))
    start_W = np.array([1.0, -2.0, scene.floor.z_m])
    rec = FlightRecord()
    q_NB = Rotation.from_matrix(R_NB_from_R_WB(R_WB)).as_quat()
    for t in np.arange(t0 - 0.2, t0 + 0.8, 0.004):
        rec.add_truth(t, enu_to_ned(p_WB0 + v_W * t - start_W), enu_to_ned(v_W), q_NB, False)
    p_WL = pose(np.array([t0]))[0][0] + R_WR @ ap.origin_R
    return scene, radar, ap, rec, start_W, p_WL, R_WR


def test_the_truth_is_the_lidar_at_the_window_origin_and_the_clouds_are_near_it():
    """The flight's truth for a window is the lidar slice from the true image origin: the same cloud
    (to the lidar's 2 cm noise) the dataset's own truth gives for that pose. The U-Net's points of
    the window lie near it (MHD against the lit lidar 0.1-0.6 m here), and truth taken 1.5 m off
    the true pose is farther (the pose chain NED -> world -> radar -> image origin is what is tested)."""
    scene, radar, ap, rec, start_W, p_WL, R_WR = _window(90011, SceneKind.LAB, 1.0)
    fpc = FlightPointClouds(radar, PointCloudModel())
    fpc(1.0, ap)
    fpc(1.2, ap)  # within 0.5 s of the last one taken: ignored
    figures, clouds = fpc.evaluate(rec, scene, start_W, MOUNT_FORWARD, seed=0)
    assert figures["windows_taken"] == figures["windows"] == len(clouds) == 1 and figures["empty_clouds"] == 0
    ref = lidar_truth(scene, p_WL, R_WR, 1.25, np.random.default_rng(5))
    assert modified_hausdorff_m(clouds[0].lidar_Q2, ref) < 0.05
    assert 0.05 < figures["mhd_mean_m_vs_visible_lidar"] < 0.6, figures

    shifted = FlightRecord()
    for t, p, v, q in zip(rec.truth_t_s, rec.truth_p_N, rec.truth_v_N, rec.truth_q_NB):
        shifted.add_truth(t, p + np.array([1.5, 0.0, 0.0]), v, q, False)
    off, _ = fpc.evaluate(shifted, scene, start_W, MOUNT_FORWARD, seed=0)
    assert off["mhd_mean_m"] > figures["mhd_mean_m"] + 0.2, (off, figures)

    # a truth pose the lidar cannot take (5 m below the floor): that window has no truth, no crash
    buried = FlightRecord()
    for t, p, v, q in zip(rec.truth_t_s, rec.truth_p_N, rec.truth_v_N, rec.truth_q_NB):
        buried.add_truth(t, p + np.array([0.0, 0.0, 5.0]), v, q, False)
    none, clouds = fpc.evaluate(buried, scene, start_W, MOUNT_FORWARD, seed=0)
    assert clouds == [] and len(none["no_truth"]) == 1 and none["mhd_mean_m"] is None, none


def test_max_windows_spreads_the_windows_evenly():
    scene, radar, ap, rec, start_W, _, _ = _window(90012, SceneKind.ARENA, 1.0)
    fpc = FlightPointClouds(radar, PointCloudModel(), spacing_s=0.1, max_windows=3)
    for t in (1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6):
        fpc(t, ap)
    figures, clouds = fpc.evaluate(rec, scene, start_W, MOUNT_FORWARD, seed=0)
    assert figures["windows_taken"] == 7 and [c.t0_s for c in clouds] == [1.0, 1.3, 1.6]
    with pytest.raises(ValueError):
        FlightPointClouds(radar, PointCloudModel(), spacing_s=0.0)


def test_a_missing_checkpoint_skips_the_point_clouds_and_their_check():
    from harness.flight.fly import FlyConfig, _point_cloud_collector

    fn, why = _point_cloud_collector(FlyConfig(pointcloud_checkpoint="/nonexistent/unet.pt"), iwr1843())
    assert fn is None and "no U-Net checkpoint" in why and "uavsar train" in why
    assert _point_cloud_collector(FlyConfig(pointcloud_checkpoint="none"), iwr1843()) == (None, "disabled")
    checks = (Check("pc", "imaging.pointcloud.mhd_mean_m_vs_visible_lidar", "<=", 0.5, when_present=True),
              Check("acc", "sar.acceptance_rate", ">=", 0.5))
    absent = evaluate_checks({"imaging": {"pointcloud": {"skipped": why}}, "sar": {}}, checks)
    assert absent[0]["passed"] and "absent" in absent[0]["skipped"]
    assert not absent[1]["passed"] and "skipped" not in absent[1]  # an ordinary check still fails on an absent figure
    bad = evaluate_checks({"imaging": {"pointcloud": {"mhd_mean_m_vs_visible_lidar": 0.7}}, "sar": {"acceptance_rate": 0.6}}, checks)
    assert not bad[0]["passed"] and bad[1]["passed"]
