"""The simulation's truth for the radar figures: what each radar itself sees, lever arm included."""

from __future__ import annotations

import numpy as np
import pytest

from harness.world.frames import MOUNT_FORWARD
from harness.world.pose_history import PoseHistory
from harness.world.sim import AidingMode, SimConfig, Simulation


def test_front_radar_truth_velocity_includes_the_lever_arm_in_a_pure_yaw():
    """A vehicle yawing in place at r rad/s: its CG stands still, the front radar (12 cm ahead)
    moves sideways at r * 0.12 m/s. That is what its Doppler measures and what the truth for the
    radar velocity error (and the truth-aided flow) must be; the CG's velocity would be 0."""
    sim = Simulation(SimConfig(aiding=AidingMode.TRUTH, seed=0))
    rate = 0.5  # rad/s about NED down (turning right)
    hist = PoseHistory(horizon_s=1.0, rate_hz=250.0)
    p_N = np.array([1.0, -0.5, -1.5])
    for t in np.arange(0.0, 0.6, 0.004):
        psi = rate * t
        hist.append_ned(float(t), p_N, np.array([0.0, 0.0, np.sin(psi / 2), np.cos(psi / 2)]))
    sim.history = hist
    v_R, v_B, _ = sim._radar._truth(0.3)
    lever = float(np.linalg.norm(MOUNT_FORWARD.p_BR_B))
    assert np.linalg.norm(v_B) < 1e-6  # the CG does not move
    assert abs(np.linalg.norm(v_R) - rate * lever) < 1e-4  # 0.06 m/s
    assert abs(v_R[0]) < 1e-4  # across the boresight, not along it
    # turning right in FRD carries the nose to the right: the radar's y (left) is negative
    assert v_R[1] < 0


def test_down_radar_velocity_fused_into_the_front_estimate():
    """`SimConfig.down_velocity`: the frame's velocity is the fusion of both radars (both named
    in ``extra['sources']``), expressed at the front radar, within 0.05 m/s of the truth for a
    level vehicle drifting sideways at 0.2 m/s 1.5 m over the lab floor. The down radar needs the
    benchmark's 2,000 scatterers: the flight preset's 400 give it about 10 detections, too few
    for a fit (``docs/odometry.md``)."""
    sim = Simulation(SimConfig(aiding=AidingMode.EMULATED, seed=0, down_velocity=True, max_scatterers_down=2000))
    yaw = 0.0
    v_N = np.array([0.0, 0.2, 0.0])  # to the vehicle's right (east, facing north)
    hist = PoseHistory(horizon_s=1.0, rate_hz=250.0)
    x0 = np.array([0.0, 0.0, -1.5])
    q = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
    ts = np.arange(0.0, 0.6, 0.004)
    for t in ts:
        hist.append_ned(float(t), x0 + v_N * t, q)
    sim.history = hist
    sim._radar.integrator.add_gyro(ts, np.zeros((len(ts), 3)))
    res = sim._radar.process(0.2)
    v = res.velocity
    assert v.valid and v.extra["sources"] == ["front", "down"], (v.reason, v.extra)
    assert np.linalg.norm(v.v_R_m_s - res.truth_v_R_m_s) < 0.05, (v.v_R_m_s, res.truth_v_R_m_s)
    assert "down_velocity_ms" in res.process_ms
    assert sim._radar.emu_down.radar.frame.n_loops == sim._radar.down.frame.n_loops  # its Doppler needs them all


def test_down_radar_renders_only_the_loops_its_consumers_read():
    """Without `down_velocity` only the altimeter (its first ``n_chirps`` loops) and the flight
    log (``keep_down_adc_loops``) read the down radar's cube: the emulator renders those 8 of the
    preset's 100 loops, at the preset's chirp timing, and the altimeter on them still finds the
    floor within 2 cm of the truth 1.5 m below (its range resolution is 4.3 cm)."""
    sim = Simulation(SimConfig(aiding=AidingMode.EMULATED, seed=1))
    rp = sim._radar
    assert rp.down.frame.n_loops == 100
    assert rp.emu_down.radar.frame.n_loops == max(rp.tracker.params.n_chirps, sim.config.keep_down_adc_loops) == 8
    assert rp.emu_down.radar.chirp == rp.down.chirp and rp.emu_down.radar.frame.frame_period_s == rp.down.frame.frame_period_s
    hist = PoseHistory(horizon_s=1.0, rate_hz=250.0)
    ts = np.arange(0.0, 0.6, 0.004)
    for t in ts:
        hist.append_ned(float(t), np.array([0.5, 0.3, -1.5]), np.array([0.0, 0.0, 0.0, 1.0]))
    sim.history = hist
    rp.integrator.add_gyro(ts, np.zeros((len(ts), 3)))
    res = rp.process(0.2)
    assert res.down_adc.shape == (8, rp.down.array.n_virtual, rp.down.chirp.n_samples)
    assert res.altitude.valid, res.altitude
    assert abs(res.altitude.range_m - res.truth_range_m) < 0.02, (res.altitude.range_m, res.truth_range_m)
    full = Simulation(SimConfig(aiding=AidingMode.EMULATED, seed=1, down_loops=100))
    assert full._radar.emu_down.radar.frame.n_loops == 100
    with pytest.raises(ValueError, match="down_velocity needs all 100 loops"):
        Simulation(SimConfig(aiding=AidingMode.EMULATED, seed=1, down_velocity=True, down_loops=8))
    with pytest.raises(ValueError, match="down_loops must be >= 1"):
        Simulation(SimConfig(aiding=AidingMode.EMULATED, seed=1, down_loops=0))
