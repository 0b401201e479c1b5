"""``uavsar bench perf``: the real-time factor of the embedded closed loop, stage by stage.

A lateral pass is flown in simulation time on the embedded autopilot (no MAVLink, no mission
process: the same setpoint profile as ``missions/lateral_pass.py``, fed straight to the
commander), with both radars emulated, the estimators, the synthetic array (gate + delay-and-sum
image of every accepted window) and the U-Net on each accepted window, all on one core. The
result is the real-time factor and a per-stage breakdown in milliseconds per radar frame, and
``front_chain_ms_per_frame``: the front radar's own chain (its emulation with visibility, the
on-chip point cloud, ego-velocity, the synthetic array, the U-Net), whose ratio to the frame
period, ``realtime_factor_bound_front_chain``, bounds the real-time factor even with the
autopilot, the physics and the down radar free.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.spatial.transform import Rotation

from harness.world.threads import one_core


def _profile(t: float, t0: float, p0: np.ndarray, left: np.ndarray, h: float, speed: float, leg: float, ramp: float):
    """Take-off then left-right passes: position and velocity setpoints (NED) at time ``t``."""
    climb_s = 4.0
    if t < t0 + climb_s:
        u = (t - t0) / climb_s
        s = 0.5 - 0.5 * math.cos(math.pi * u)
        return p0 + np.array([0, 0, -(h - 0.12) * s]), np.zeros(3)
    t -= t0 + climb_s
    top = p0 + np.array([0, 0, -(h - 0.12)])
    cruise = (leg - speed * ramp) / speed
    T = 2 * ramp + cruise + 1.0  # one pass plus a 1 s hold
    k, tau = divmod(t, T)
    sign = 1.0 if int(k) % 2 == 0 else -1.0
    start = top - sign * left * leg / 2
    if tau < ramp:
        v = speed * (0.5 - 0.5 * math.cos(math.pi * tau / ramp))
        s = speed * (tau / 2 - ramp / (2 * math.pi) * math.sin(math.pi * tau / ramp))
    elif tau < ramp + cruise:
        v, s = speed, speed * ramp / 2 + speed * (tau - ramp)
    elif tau < 2 * ramp + cruise:
        x = tau - ramp - cruise
        v = speed * (0.5 + 0.5 * math.cos(math.pi * x / ramp))
        s = speed * ramp / 2 + speed * cruise + speed * (x / 2 + ramp / (2 * math.pi) * math.sin(math.pi * x / ramp))
    else:
        v, s = 0.0, leg
    return start + sign * left * s, sign * left * v


def bench_perf(sim_s: float = 30.0, seed: int = 0) -> dict:
    from harness.autopilots.embedded.autopilot import AutopilotParams, EmbeddedAutopilot
    from harness.autopilots.embedded.commander import FlightMode
    from harness.autopilots.embedded.control import Setpoint
    from harness.autopilots.embedded.ekf import EkfParams
    from harness.world.sim import AidingMode, SimConfig, Simulation
    from uavsar.radar_config import iwr1843
    from uavsar.sar.beamformers import BeamformerKind, make_beamformer
    from uavsar.sar.gate import GatePreset, accept_window
    from uavsar.sar.imaging import model_input

    radar = iwr1843()
    sim = Simulation(SimConfig(scene="lab", seed=seed, aiding=AidingMode.EMULATED))
    ekf = EkfParams(range_pos_B_m=tuple(float(x) for x in sim.config.down_mount.p_BR_B),
                    landed_height_m=sim.vehicle.params.rest_height_m)
    ap = EmbeddedAutopilot(AutopilotParams(ekf=ekf, origin=sim.vehicle.origin), vehicle_params=sim.vehicle.params)
    das = make_beamformer(BeamformerKind.DAS_FAR_FIELD)
    try:
        from uavsar.pointcloud.infer import PointCloudModel

        unet = PointCloudModel()
        unet_note = ""
    except Exception as exc:  # a missing checkpoint is reported, not fatal for the timing
        unet, unet_note = None, f"U-Net not run: {exc}"
    stages = {k: 0.0 for k in ("physics_and_sensors", "emulate_front", "emulate_down", "altimeter", "pointcloud",
                               "ego_velocity", "down_velocity", "autopilot", "synthetic_array", "unet")}
    frames, windows, accepted = 0, 0, 0
    recent: list = []
    yaw = float(ap.odometry().euler_rad[2])
    left = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    p0 = None
    armed = False
    u = np.zeros(4)
    with one_core():
        t_start = time.perf_counter()
        while sim.t_s < sim_s:
            t = time.perf_counter()
            out = sim.step(u)
            dt_step = time.perf_counter() - t
            radar_ms = 0.0
            if out.radar is not None:
                pm = out.radar.process_ms
                for key, stage in (("emulate_front_ms", "emulate_front"), ("emulate_down_ms", "emulate_down"), ("altimeter_ms", "altimeter"),
                                   ("pointcloud_ms", "pointcloud"), ("ego_velocity_ms", "ego_velocity"),
                                   ("down_velocity_ms", "down_velocity")):
                    stages[stage] += pm.get(key, 0.0) / 1e3
                    radar_ms += pm.get(key, 0.0)
            stages["physics_and_sensors"] += max(dt_step - radar_ms / 1e3, 0.0)
            t = time.perf_counter()
            od = ap.odometry()
            if p0 is None and od.aligned and sim.t_s > 1.0:
                p0 = od.p_N.copy()
            if p0 is not None:
                p_sp, v_sp = _profile(sim.t_s, 1.5, p0, left, 1.5, 0.5, 2.5, 1.0)
                ap.set_offboard_setpoint(Setpoint.make(p_N=p_sp, v_N=v_sp, yaw_rad=yaw))
                if not armed and sim.t_s > 1.5:
                    ap.set_mode(FlightMode.OFFBOARD)
                    armed = ap.arm().name == "ACCEPTED"
            u = ap.step(out)
            stages["autopilot"] += time.perf_counter() - t
            if out.radar is not None and out.radar.front_adc is not None:
                frames += 1
                v_R = sim.config.front_mount.R_BR.T @ (Rotation.from_quat(od.q_NB).as_matrix().T @ od.v_N)
                recent = (recent + [(out.radar, v_R)])[-5:]
                if len(recent) == 5:
                    t = time.perf_counter()
                    apert, dec = accept_window(radar, [r.front_adc for r, _ in recent], [r.t0_s for r, _ in recent],
                                               np.array([v for _, v in recent]), GatePreset.PAPER)
                    windows += 1
                    img = None
                    if dec.accepted and apert is not None:
                        accepted += 1
                        img = das(apert)
                    stages["synthetic_array"] += time.perf_counter() - t
                    if img is not None and unet is not None:
                        t = time.perf_counter()
                        unet.points(model_input(img, radar))
                        stages["unet"] += time.perf_counter() - t
        wall = time.perf_counter() - t_start
    n_frames = max(int(round(sim.t_s / radar.frame.frame_period_s)), 1)
    per_frame = {k: v * 1e3 / n_frames for k, v in stages.items()}
    front_chain = sum(per_frame[k] for k in ("emulate_front", "pointcloud", "ego_velocity", "synthetic_array", "unet"))
    return {
        "realtime_factor_embedded": sim.t_s / wall,
        "sim_s": sim.t_s,
        "wall_s": wall,
        "frames": n_frames,
        "windows": windows,
        "accepted_windows": accepted,
        "ms_per_frame": per_frame,
        "ms_per_frame_total": sum(per_frame.values()),
        # the front radar's chain: what the loop costs with the autopilot, the physics and the down
        # radar free; 100 / it bounds the real-time factor of this design on this host
        "front_chain_ms_per_frame": front_chain,
        "realtime_factor_bound_front_chain": radar.frame.frame_period_s * 1e3 / front_chain if front_chain > 0 else None,
        "frame_period_ms": radar.frame.frame_period_s * 1e3,
        "emulator_preset": {"front_scatterers": sim.config.max_scatterers_front, "down_scatterers": sim.config.max_scatterers_down,
                            "down_loops": sim._radar.emu_down.radar.frame.n_loops,
                            "visibility_refresh_frames": sim.config.visibility_refresh_frames},
        "target_realtime_factor": 5.0,
        "meets_target": bool(sim.t_s / wall >= 5.0),
        "threads": 1,
        "note": unet_note,
    }
