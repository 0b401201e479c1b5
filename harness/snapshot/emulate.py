"""``uavsar emulate``: one frame of each radar and a lidar scan at a scene's start pose."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from harness.outputs.files import atomic_path, atomic_savez, atomic_write_text, prepare_out_dir
from harness.outputs.plots import detections_over_scene_png, range_doppler_png
from harness.world.frames import MOUNT_DOWN, MOUNT_FORWARD, R_WB_level
from harness.world.pose_history import mounted_pose
from radar_emulator.adc import Impairments
from radar_emulator.emulator import RadarEmulator
from uavsar.radar_config import iwr1843, iwr6843_ods

OUTPUTS = ("summary.json", "front_frame.npz", "down_frame.npz", "lidar_scan.npy")
"""What ``run_emulate`` writes (PNGs and CSVs beside them); any of them in ``out`` needs ``force``."""


def run_emulate(scene: str, out: Path, seed: int = 0, altitude_m: float = 1.5, speed_m_s: float = 0.5,
                force: bool = False) -> dict:
    """Emulate the scene from its start pose; write frames (NPZ), point cloud, lidar scan and PNGs
    (each file atomically); an ``out`` holding an earlier snapshot is refused unless ``force``."""
    from radar_emulator.lidar import LidarConfig, scan
    from radar_emulator.onchip import PointCloudParams, point_cloud
    from radar_emulator.scatterers import SceneScatterers
    from radar_emulator.scene import load_scene

    sc = load_scene(scene)
    out = prepare_out_dir(out, OUTPUTS, force, what="emulate outputs")
    ss = np.random.SeedSequence(seed)
    rng_scene, rng_front, rng_down, rng_lidar = (np.random.default_rng(s) for s in ss.spawn(4))
    scat = SceneScatterers(sc, rng_scene)

    start_xy = np.asarray(sc.start.position_xy if sc.start else (0.0, 0.0), float)
    yaw = float(sc.start.yaw_rad if sc.start else 0.0)
    R_WB = R_WB_level(yaw)
    p_WB = np.array([start_xy[0], start_xy[1], sc.floor.z_m + altitude_m])
    v_W = speed_m_s * np.array([-np.sin(yaw), np.cos(yaw), 0.0])  # to the vehicle's left

    summary: dict = {"scene": sc.name, "seed": seed, "altitude_m": altitude_m, "speed_m_s": speed_m_s, "out": str(out)}
    clouds = {}
    for radar, mount, rng in ((iwr1843(), MOUNT_FORWARD, rng_front), (iwr6843_ods(), MOUNT_DOWN, rng_down)):
        emu = RadarEmulator(radar, scat, rng, Impairments())
        pose = mounted_pose(p_WB, v_W, R_WB, mount)
        frame = emu.frame(pose, 0.0)
        tag = "front" if mount is MOUNT_FORWARD else "down"
        atomic_savez(out / f"{tag}_frame.npz", adc_CVS=frame.adc_CVS, t0_s=frame.t0_s, radar=radar.name)
        pc = point_cloud(frame.adc_CVS, radar, PointCloudParams())
        clouds[tag] = (radar, pose, pc)
        range_doppler_png(
            out / f"{tag}_range_doppler.png", pc.rd_power_RD, pc.range_axis_m, pc.velocity_axis_m_s,
            f"{radar.name} ({tag}) range-Doppler",
        )
        with atomic_path(out / f"{tag}_points.csv", suffix=".csv") as tmp:
            np.savetxt(tmp, pc.detections_N5, delimiter=",", header="x,y,z,v,snr_db", comments="")
        summary[f"{tag}_scatterers"] = frame.n_scatterers
        summary[f"{tag}_saturated"] = frame.saturated
        summary[f"{tag}_detections"] = pc.n_points

    lidar_pose_p = p_WB + np.array([0.0, 0.0, 0.1])
    R_WL = R_WB @ np.diag([1.0, -1.0, -1.0])  # lidar x fwd, y left, z up
    pts_L = scan(sc, lidar_pose_p, R_WL, 0.0, rng_lidar, LidarConfig())
    with atomic_path(out / "lidar_scan.npy", suffix=".npy") as tmp:
        np.save(tmp, pts_L)
    lidar_W = pts_L @ R_WL.T + lidar_pose_p
    summary["lidar_points"] = int(len(pts_L))

    radar, pose, pc = clouds["front"]
    p_R, R_WR = pose(np.array([0.0]))
    det = pc.detections_N5
    pts_W = det[:, :3] @ R_WR[0].T + p_R[0]
    detections_over_scene_png(
        out / "detections_top_view.png", sc, pts_W, det[:, 4], p_WB[:2], yaw, lidar_W,
        title=f"{sc.name}: IWR1843 detections and lidar (truth) from the start pose",
    )
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return summary

