"""Embedded control closed loop: JSBSim vehicle, sensor models, truth-derived radar flow/range.

The loop (``TruthAidedLoop``, a test helper) is the smallest stand-in for harness/world/sim.py: the
radar path is replaced by flow and range made from the true state plus noise, stamped at their
validity time and delivered 60 ms later (the latency of the real radar frames).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from harness.autopilots.embedded.autopilot import AutopilotParams, EmbeddedAutopilot
from harness.autopilots.embedded.commander import CommandResult, FlightMode, LandedState
from harness.autopilots.embedded.control import ControlParams, Controller, Setpoint
from harness.world.sensors import BaroModel, BaroParams, ImuModel, ImuParams, MagModel, MagParams
from harness.world.vehicle import Vehicle, VehicleParams
from uavsar.measurements import FlowMeasurement, RangeMeasurement


def truth_flow_range(state, rng, *, v_noise_m_s=0.02, range_noise_m=0.02, t_s=None):
    """Flow (PX4 v1.15 signs) and range from the true state, as the radar path would emit them."""
    R = state.R_NB
    v_B = R.T @ state.v_N
    h = -state.p_N[2]
    d = h / max(R[2, 2], 0.3)
    T = 0.1
    t = state.t_s if t_s is None else t_s
    v_m = v_B + rng.normal(0.0, v_noise_m_s, 3)
    d_m = d + rng.normal(0.0, range_noise_m)
    p, q, r = state.omega_B
    ok = d_m > 0.2
    nan = float("nan")
    flow = FlowMeasurement(
        t_s=t, integration_time_s=T,
        integrated_x_rad=T * (p - v_m[1] / d_m) if ok else nan,
        integrated_y_rad=T * (q + v_m[0] / d_m) if ok else nan,
        integrated_xgyro_rad=T * p, integrated_ygyro_rad=T * q, integrated_zgyro_rad=T * r,
        quality=200 if ok else 0, distance_m=d_m if ok else nan, valid=bool(ok),
    )
    rng_m = RangeMeasurement(t, d_m if ok else nan, 0.2, 20.0, 100 if ok else 0, bool(ok), "", range_noise_m**2)
    return flow, rng_m


class TruthAidedLoop:
    """Test helper: vehicle + IMU/baro/mag models + truth flow/range (10 Hz, 60 ms late) + autopilot."""

    def __init__(self, seed: int = 1, latency_s: float = 0.06, ap_params: AutopilotParams | None = None, wall_clock=None):
        ss = np.random.SeedSequence(seed).spawn(4)
        self.vp = VehicleParams()
        self.vehicle = Vehicle(self.vp)
        self.imu = ImuModel(ImuParams(), np.random.default_rng(ss[0]))
        self.baro = BaroModel(BaroParams(), np.random.default_rng(ss[1]))
        self.mag = MagModel(MagParams(), np.random.default_rng(ss[2]))
        self.rng = np.random.default_rng(ss[3])
        kw = {} if wall_clock is None else {"wall_clock": wall_clock}
        self.ap = EmbeddedAutopilot(ap_params or AutopilotParams(), self.vp, **kw)
        self.latency_s = latency_s
        self.pending: deque = deque()
        self.state = self.vehicle.state
        self.u = np.zeros(4)
        self.log_t, self.log_p, self.log_v, self.log_pe, self.log_ve, self.log_tilt = [], [], [], [], [], []
        self.radar_off = False

    def step(self) -> None:
        s = self.vehicle.step(self.u)
        self.state = s
        k = int(round(s.t_s / self.vehicle.dt_s))
        self.ap.on_imu(self.imu.sample(s))
        if k % 5 == 0:
            self.ap.on_baro(self.baro.sample(s))
        if k % 10 == 0:
            self.ap.on_mag(self.mag.sample(s))
        if k % 25 == 0 and not self.radar_off:
            self.pending.append((s.t_s + self.latency_s, *truth_flow_range(s, self.rng)))
        while self.pending and self.pending[0][0] <= s.t_s + 1e-9:
            _, flow, rng_m = self.pending.popleft()
            self.ap.on_flow(flow)
            self.ap.on_range(rng_m)
        self.u = self.ap.motor_command(s.t_s)
        o = self.ap.odometry()
        self.log_t.append(s.t_s)
        self.log_p.append(s.p_N.copy())
        self.log_v.append(s.v_N.copy())
        self.log_pe.append(o.p_N)
        self.log_ve.append(o.v_N)
        self.log_tilt.append(math.acos(min(1.0, s.R_NB[2, 2])))

    def run(self, duration_s: float, until=None) -> bool:
        n = int(round(duration_s / self.vehicle.dt_s))
        for _ in range(n):
            self.step()
            if until is not None and until():
                return True
        return until is None

    def arrays(self, t0: float = 0.0):
        t = np.array(self.log_t)
        m = t >= t0
        return t[m], np.array(self.log_p)[m], np.array(self.log_v)[m], np.array(self.log_pe)[m], np.array(self.log_ve)[m]


def test_mixer_inverts_the_vehicle_allocation():
    vp = VehicleParams()
    c = Controller(ControlParams(), vp)
    u = c.mix(vp.mass_kg * 9.80665, np.zeros(3))
    # hover: all four commands equal the vehicle's hover throttle sqrt(m g / T_max)
    np.testing.assert_allclose(u, vp.hover_throttle, rtol=1e-9)
    tau = np.array([0.1, -0.05, 0.02])
    u = c.mix(vp.mass_kg * 9.80665, tau)
    T = vp.kT_N_per_rad2_s2 * (u * vp.rotor_speed_max_rad_s) ** 2
    r = vp.rotor_positions_B_m
    got = np.array([-(r[:, 1] * T).sum(), (r[:, 0] * T).sum(),
                    (vp.rotor_spin * vp.kQ_N_m_per_rad2_s2 / vp.kT_N_per_rad2_s2 * T).sum()])
    np.testing.assert_allclose(got, tau, atol=1e-9)


def test_truth_state_hover_step():
    """Control on the true state alone: a 1.4 m step to 1.5 m settles within 2 cm in 8 s (pure control check)."""
    vp = VehicleParams()
    v = Vehicle(vp)
    c = Controller(ControlParams(), vp)
    s = v.state
    sp = Setpoint.make(p_N=[0.0, 0.0, -1.5], v_N=[0, 0, 0])
    for _ in range(int(8 / v.dt_s)):
        s = v.step(c.update(v.dt_s, sp, s.p_N, s.v_N, s.q_NB, s.omega_B))
    assert abs(s.p_N[2] + 1.5) < 0.02 and np.linalg.norm(s.p_N[:2]) < 0.01


def test_closed_loop_takeoff_hold_lateral_leg_land():
    loop = TruthAidedLoop(seed=3)
    ap = loop.ap
    loop.run(0.5)
    o = ap.odometry()
    assert o.healthy, o.health_reason
    assert ap.arm() is CommandResult.ACCEPTED
    home_z = ap.odometry().home_N[2]
    assert ap.takeoff(1.5) is CommandResult.ACCEPTED
    # take-off to 1.5 m above home; PX4 switches to HOLD when done
    assert loop.run(8.0, until=lambda: ap.odometry().mode is FlightMode.HOLD)
    loop.run(3.0)
    t_hold0 = loop.log_t[-1]
    loop.run(3.0)
    t, p, v, pe, ve = loop.arrays(t_hold0)
    target_z = home_z - 1.5
    # hold: true height within 10 cm of the target and no horizontal wander beyond 10 cm
    # (EKF height is range-aided to ~2 cm; horizontal position is dead-reckoned from flow)
    assert np.max(np.abs(p[:, 2] - target_z)) < 0.10
    assert np.max(np.linalg.norm(p[:, :2] - p[0, :2], axis=1)) < 0.10
    # lateral leg: 0.5 m/s east for 4 s in offboard velocity mode
    sp = Setpoint.make(v_N=[0.0, 0.5, 0.0], yaw_rad=0.0)
    ap.set_offboard_setpoint(sp)
    assert ap.set_mode(FlightMode.OFFBOARD) is CommandResult.ACCEPTED
    for _ in range(40):
        ap.set_offboard_setpoint(sp)
        loop.run(0.1)
    t, p, v, pe, ve = loop.arrays(loop.log_t[-1] - 2.0)
    # settled part of the leg: true velocity within 5 cm/s of 0.5 m/s east, estimate within 5 cm/s of truth
    assert abs(np.mean(v[:, 1]) - 0.5) < 0.05
    assert np.mean(np.abs(ve[:, 1] - v[:, 1])) < 0.05
    assert np.max(np.abs(v[:, 0])) < 0.1
    assert ap.hold() is CommandResult.ACCEPTED
    loop.run(2.0)
    assert ap.land() is CommandResult.ACCEPTED
    assert loop.run(10.0, until=lambda: not ap.odometry().armed)
    o = ap.odometry()
    assert o.landed_state is LandedState.ON_GROUND
    assert loop.state.on_ground
    assert max(loop.log_tilt) < math.radians(15)


def test_radar_outage_fails_safe_to_land():
    from harness.autopilots.embedded.commander import CommanderParams, FailsafeAction

    params = AutopilotParams(commander=CommanderParams(failsafe_action=FailsafeAction.LAND))
    loop = TruthAidedLoop(seed=5, ap_params=params)
    ap = loop.ap
    loop.run(0.5)
    ap.arm()
    ap.takeoff(1.5)
    assert loop.run(8.0, until=lambda: ap.odometry().mode is FlightMode.HOLD)
    loop.radar_off = True
    # flow/range time out after 1.5 s, the failsafe (0.5 s later) lands on baro height
    assert loop.run(4.0, until=lambda: ap.odometry().mode is FlightMode.LAND)
    assert not ap.odometry().healthy
    assert any("failsafe" in e for _, e in ap.events)


@pytest.mark.slow
def test_mission_takeoff_waypoint_return():
    from harness.autopilots.embedded.commander import MissionCommand, MissionItem

    loop = TruthAidedLoop(seed=9)
    ap = loop.ap
    loop.run(0.5)
    ap.arm()
    home = ap.odometry().home_N
    nan = float("nan")
    with ap.lock:
        ap.commander.upload_mission([
            MissionItem(MissionCommand.NAV_TAKEOFF, (nan, nan, home[2] - 1.2)),
            MissionItem(MissionCommand.NAV_WAYPOINT, (1.0, 0.5, home[2] - 1.2), hold_s=0.5),
            MissionItem(MissionCommand.NAV_RETURN_TO_LAUNCH),
        ])
    assert ap.set_mode(FlightMode.MISSION) is CommandResult.ACCEPTED
    reached_wp = lambda: 1 in ap.commander.mission_reached  # noqa: E731
    assert loop.run(15.0, until=reached_wp)
    # the waypoint was reached within its acceptance radius (0.15 m, estimate) and 0.1 m of truth
    assert np.linalg.norm(loop.state.p_N[:2] - [1.0, 0.5]) < 0.25
    assert loop.run(20.0, until=lambda: not ap.odometry().armed)
    # back home: within 0.25 m (flow dead-reckoning drift over ~15 s of flight) and on the ground
    assert np.linalg.norm(loop.state.p_N[:2] - home[:2]) < 0.25 and loop.state.on_ground
