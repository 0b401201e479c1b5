"""``uavsar bench emulator``: one IWR1843 and one IWR6843-ODS frame timed against the frame period.
"""

from __future__ import annotations

import numpy as np

from harness.bench.timing import alternating_ms, time_ms
from harness.world.threads import one_core


def bench_emulator(repeats: int = 20, n_scatterers: int = 2000, seed: int = 0) -> dict:
    """One IWR1843 frame (100 x 8 x 90, ``n_scatterers`` scatterers) and one IWR6843-ODS frame.

    The front radar's scatterers are those the lab scene shows from its start pose (topped up
    with random points in the field of view if the scene shows fewer); the down radar sees the
    lab floor from 1.5 m. ``front_frame_ms`` is ADC synthesis of the 2,000 scatterers;
    ``front_frame_with_visibility_ms`` adds the scene's visibility and occlusion query.

    ``range_domain``: the front radar's two paths side by side, called in turn (``samples_ms``:
    ADC synthesis; ``range_ms``: the range spectra made directly, ``radar_emulator.range_domain``;
    ``speedup``: the median per-pair ratio samples / range), on the benchmark's scatterers at
    0.5 m/s (``bench_*``), on the flight preset's 800 the lab shows (``flight_*``) at 0.5 m/s and
    hovering, and for the flight's whole front chain, emulation plus the on-chip point cloud
    (``flight_chain_*``: the range path skips the chain's range FFT).
    """
    from harness.world.frames import MOUNT_DOWN, MOUNT_FORWARD, R_WB_level
    from harness.world.pose_history import mounted_pose
    from radar_emulator.adc import Impairments, PointScatterers, synthesize_adc
    from radar_emulator.emulator import EmulatorParams, RadarEmulator
    from radar_emulator.scatterers import SceneScatterers
    from radar_emulator.scene import load_scene
    from uavsar.radar_config import iwr1843, iwr6843_ods

    rng = np.random.default_rng(seed)
    scene = load_scene("lab")
    scat = SceneScatterers(scene, np.random.default_rng(seed))
    start = scene.start
    yaw = float(start.yaw_rad) if start else 0.0
    R_WB = R_WB_level(yaw)
    p_WB = np.array([*(start.position_xy if start else (0.0, 0.0)), 1.5])
    v_W = 0.5 * np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    front, down = iwr1843(), iwr6843_ods()
    pose_f = mounted_pose(p_WB, v_W, R_WB, MOUNT_FORWARD)
    pose_d = mounted_pose(p_WB, v_W, R_WB, MOUNT_DOWN)
    emu_f = RadarEmulator(front, scat, rng, Impairments(), EmulatorParams(max_scatterers=n_scatterers))
    emu_d = RadarEmulator(down, scat, rng, Impairments(), EmulatorParams(max_scatterers=n_scatterers))
    vis = emu_f.visible(pose_f, 0.0)
    pos, amp = np.asarray(vis.pos_W), np.asarray(vis.amp)
    if len(amp) < n_scatterers:  # top up to the benchmark's count with points in front of the radar
        k = n_scatterers - len(amp)
        p_R, R_WR = pose_f(np.array([0.0]))
        local = np.c_[rng.uniform(1, 11, k), rng.uniform(-4, 4, k), rng.uniform(-1, 1, k)]
        pos = np.vstack([pos, local @ R_WR[0].T + p_R[0]])
        amp = np.concatenate([amp, np.full(k, np.median(amp) if len(amp) else 0.1)])
    pts = PointScatterers(pos[:n_scatterers], amp[:n_scatterers], None, rng.uniform(0, 2 * np.pi, n_scatterers))
    # the frame's largest product alone (3 real (800 x 2000) @ (2000 x 90) float32 matmuls): how fast
    # this host's core is right now; the same code has measured 24 and 32 ms here with this figure
    # at 7.6 and 10.0 ms
    P = np.ones((3, front.adc_shape[0] * front.adc_shape[1], n_scatterers), np.float32)
    B = np.ones((3, n_scatterers, front.adc_shape[2]), np.float32)
    with one_core():
        t_gemm = time_ms(lambda: np.matmul(P, B), repeats)
        t_front = time_ms(lambda: synthesize_adc(front, pose_f, 0.0, pts, rng), repeats)
        t_front_vis = time_ms(lambda: emu_f.frame(pose_f, 0.0), repeats)
        t_down = time_ms(lambda: emu_d.frame(pose_d, 0.0), repeats)
    range_domain = _range_domain_side_by_side(front, scat, pose_f, p_WB, R_WB, pts, repeats, seed)
    period_ms = front.frame.frame_period_s * 1e3
    return {
        "front_frame_ms": t_front["median"],
        "front_frame_ms_p90": t_front["p90"],
        "front_frame_cpu_ms": t_front["cpu_median"],
        "front_frame_with_visibility_ms": t_front_vis["median"],
        "host_sgemm_ms": t_gemm["median"],
        "front_frame_to_sgemm_ratio": t_front["median"] / t_gemm["median"],
        "down_frame_ms": t_down["median"],
        "down_scatterers": int(emu_d.frame(pose_d, 0.0).n_scatterers),
        "frame_period_ms": period_ms,
        "front_frame_to_period_ratio": t_front["median"] / period_ms,
        "both_frames_to_period_ratio": (t_front_vis["median"] + t_down["median"]) / period_ms,
        "scatterers": int(n_scatterers),
        "front_adc_shape": list(front.adc_shape),
        "down_adc_shape": list(down.adc_shape),
        "target_front_frame_ms": 30.0,
        "meets_target": bool(t_front["median"] <= 30.0),
        "repeats": repeats,
        "threads": 1,
        "range_domain": range_domain,
    }


def _range_domain_side_by_side(front, scat, pose_f, p_WB, R_WB, pts, repeats: int, seed: int) -> dict:
    from harness.world.frames import MOUNT_FORWARD
    from harness.world.pose_history import mounted_pose
    from radar_emulator.adc import synthesize_adc
    from radar_emulator.emulator import EmulatorParams, RadarEmulator
    from radar_emulator.onchip import PointCloudParams, point_cloud, point_cloud_from_range
    from radar_emulator.range_domain import synthesize_range

    rng = np.random.default_rng(seed + 1)
    pc = PointCloudParams()
    vis = RadarEmulator(front, scat, rng, params=EmulatorParams(max_scatterers=800)).visible(pose_f, 0.0)
    pose_h = mounted_pose(p_WB, np.zeros(3), R_WB, MOUNT_FORWARD)
    out: dict = {}
    with one_core():
        for tag, pose, sc in (("bench", pose_f, pts), ("flight", pose_f, vis), ("flight_hover", pose_h, vis)):
            r = alternating_ms(lambda pose=pose, sc=sc: synthesize_adc(front, pose, 0.0, sc, rng),
                               lambda pose=pose, sc=sc: synthesize_range(front, pose, 0.0, sc, rng), repeats)
            out[f"{tag}_samples_ms"], out[f"{tag}_range_ms"], out[f"{tag}_speedup"] = r["a_median"], r["b_median"], r["ratio_median"]
        r = alternating_ms(lambda: point_cloud(synthesize_adc(front, pose_f, 0.0, vis, rng).adc_CVS, front, pc),
                           lambda: point_cloud_from_range(synthesize_range(front, pose_f, 0.0, vis, rng).rng_CVR, front, pc),
                           repeats)
    out["flight_chain_samples_ms"], out["flight_chain_range_ms"], out["flight_chain_speedup"] = (
        r["a_median"], r["b_median"], r["ratio_median"])
    out["flight_scatterers"] = len(vis.amp)
    return out
