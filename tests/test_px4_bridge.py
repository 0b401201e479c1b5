"""HIL bridge against a FAKE PX4 client written here (no PX4 needed).

``FakePx4`` does what PX4 v1.15's simulator_mavlink does on the link: connects to the bridge's
TCP port, sends a HEARTBEAT and the SET_MESSAGE_INTERVAL request for HIL_STATE_QUATERNION,
and answers every HIL_SENSOR with one HIL_ACTUATOR_CONTROLS (optionally after a delay, or
stopping after N to provoke a stall). It records every message it gets so the tests can check
lockstep and message contents against the simulation's truth.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from harness.autopilots.px4 import units
from harness.autopilots.px4.bridge import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    FlowNoiseModel,
    HilBridge,
    LinkClosedError,
    LockstepStallError,
    PortInUseError,
    distance_sensor_msg,
    hil_optical_flow_msg,
    hil_state_quaternion_msg,
)
from harness.world.sim import AidingMode, SimConfig, Simulation
from uavsar.measurements import FlowMeasurement, RangeMeasurement


class FakePx4(threading.Thread):
    """FAKE PX4 simulator_mavlink client for unit tests (not PX4: a scripted stand-in)."""

    def __init__(self, port: int, *, answer_limit: int | None = None, delay_s: float = 0.0,
                 motors: float = 0.3, armed: bool = True) -> None:
        super().__init__(daemon=True)
        self.port, self.answer_limit, self.delay_s = port, answer_limit, delay_s
        self.motors, self.armed = motors, armed
        self.received: list = []
        self.answers = 0
        self.stop = threading.Event()
        self.sock: socket.socket | None = None

    def run(self) -> None:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        deadline = time.monotonic() + 5.0
        while True:  # PX4 retries connect() until the simulator listens
            try:
                s = socket.create_connection(("127.0.0.1", self.port), timeout=0.2)
                break
            except OSError:
                if time.monotonic() > deadline:
                    return
                time.sleep(0.01)
        self.sock = s
        s.settimeout(0.05)
        s.sendall(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(mav))
        s.sendall(mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                       mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 5000,
                                                       0, 0, 0, 0, 0).pack(mav))
        while not self.stop.is_set():
            try:
                data = s.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            if not data:
                return
            for m in mav.parse_buffer(data) or []:
                self.received.append(m)
                if m.get_type() != "HIL_SENSOR":
                    continue
                if self.answer_limit is not None and self.answers >= self.answer_limit:
                    continue
                if self.delay_s:
                    time.sleep(self.delay_s)
                ctrl = [self.motors] * 4 + [0.0] * 12
                s.sendall(mavlink.MAVLink_hil_actuator_controls_message(
                    m.time_usec, ctrl, 128 if self.armed else 0, 1).pack(mav))
                self.answers += 1
        s.close()

    def of_type(self, t: str) -> list:
        return [m for m in self.received if m.get_type() == t]


@pytest.fixture
def bridge():
    b = HilBridge(port=0, stall_timeout_s=0.5)
    b.listen()
    yield b
    b.close()


def _fly(bridge: HilBridge, fake: FakePx4, n_steps: int, sim: Simulation) -> list:
    fake.start()
    bridge.accept(timeout_s=5.0)
    motors = np.zeros(4)
    cmds = []
    steps = []
    for _ in range(n_steps):
        step = sim.step(motors)
        steps.append(step)
        bridge.send_step(step)
        cmd = bridge.receive_actuators()
        cmds.append(cmd)
        if cmd is not None:
            motors = cmd.motors
    time.sleep(0.1)
    fake.stop.set()
    fake.join(2.0)
    return cmds, steps


def test_lockstep_one_answer_per_sensor_and_message_contents(bridge):
    sim = Simulation(SimConfig(aiding=AidingMode.TRUTH, seed=1, flow_min_distance_m=0.03, truth_range_min_m=0.03))
    fake = FakePx4(bridge.port, motors=0.3)
    n = 60  # 0.24 s: two radar frames (10 Hz), 12 baro/mag samples (50 Hz)
    cmds, steps = _fly(bridge, fake, n, sim)
    sensors = fake.of_type("HIL_SENSOR")
    # lockstep: every HIL_SENSOR sent, each answered once, answers taken in order
    assert len(sensors) == n == bridge.stats.sensors_sent
    assert bridge.stats.actuators_received == n
    assert all(c is not None for c in cmds[1:])
    assert bridge.lockstep
    # time_usec is simulation time, strictly increasing by the physics step (4000 us at 250 Hz)
    t_us = np.array([m.time_usec for m in sensors])
    assert np.all(np.diff(t_us) == 4000)
    assert t_us[0] == units.s_to_us(steps[0].state.t_s)
    # contents equal the simulation's samples (float32 on the wire: 1e-6 relative)
    for m, st in zip(sensors, steps):
        np.testing.assert_allclose([m.xacc, m.yacc, m.zacc], st.imu.accel_B_m_s2, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose([m.xgyro, m.ygyro, m.zgyro], st.imu.gyro_B_rad_s, rtol=1e-6, atol=1e-7)
        assert m.fields_updated & (FIELDS_ACCEL | FIELDS_GYRO) == FIELDS_ACCEL | FIELDS_GYRO
        assert bool(m.fields_updated & FIELDS_MAG == FIELDS_MAG) == (st.mag is not None)
        assert bool(m.fields_updated & FIELDS_BARO == FIELDS_BARO) == (st.baro is not None)
        if st.baro is not None:  # abs_pressure in hPa
            assert m.abs_pressure == pytest.approx(st.baro.pressure_Pa / 100.0, rel=1e-6)
        if st.mag is not None:  # gauss
            np.testing.assert_allclose([m.xmag, m.ymag, m.zmag], st.mag.mag_B_gauss, rtol=1e-6, atol=1e-7)
    # motors: the fake's 0.3 reaches the simulation, and the answer is marked armed
    assert cmds[-1].armed and cmds[-1].lockstep
    np.testing.assert_allclose(cmds[-1].motors, 0.3, rtol=1e-6)
    # radar: one flow + one distance per frame (on the ground, truth aiding: both valid)
    frames = [s.radar for s in steps if s.radar is not None]
    flows, dists = fake.of_type("HIL_OPTICAL_FLOW"), fake.of_type("DISTANCE_SENSOR")
    assert len(frames) == 2 and len(flows) + bridge.stats.flow_skipped == 2 and len(dists) + bridge.stats.range_skipped == 2
    for d in dists:
        assert d.orientation == 25 and d.signal_quality >= 1
    for f in flows:
        assert all(math.isfinite(x) for x in (f.integrated_x, f.integrated_y, f.integrated_xgyro, f.distance))
        assert f.integration_time_us == pytest.approx(100_000, abs=4001) and 1 <= f.quality <= 255
    # ground truth at the 5 ms interval the fake asked for: about one per 1.25 steps
    states = fake.of_type("HIL_STATE_QUATERNION")
    assert len(states) >= n * 4 // 5 - 2
    q = states[-1].attitude_quaternion
    assert abs(np.linalg.norm(q) - 1.0) < 1e-6


def test_stall_is_a_clear_error_not_a_hang(bridge):
    sim = Simulation(SimConfig(aiding=AidingMode.TRUTH, seed=2))
    fake = FakePx4(bridge.port, answer_limit=5)
    fake.start()
    bridge.accept(timeout_s=5.0)
    motors = np.zeros(4)
    t0 = time.monotonic()
    with pytest.raises(LockstepStallError, match="no HIL_ACTUATOR_CONTROLS"):
        for _ in range(50):
            bridge.send_step(sim.step(motors))
            bridge.receive_actuators()
    # an error, not a hang: the deadline is 0.5 s of wall time, and even a host oversubscribed 4x
    # ends it within seconds (a hang would never end)
    assert time.monotonic() - t0 < 30.0
    fake.stop.set()
    fake.join(2.0)


def test_dead_px4_raises_the_alive_check_error():
    class FakeDied(RuntimeError):
        pass

    calls = {"n": 0}

    def alive() -> None:  # a stand-in for Px4Runner.poll: "PX4 exited" after a few checks
        calls["n"] += 1
        if calls["n"] > 3:
            raise FakeDied("PX4 exited with code -9")

    b = HilBridge(port=0, stall_timeout_s=5.0, alive_check=alive)
    b.listen()
    try:
        with pytest.raises(FakeDied):
            b.accept(timeout_s=5.0)  # nobody connects; the alive check fires every 0.2 s
    finally:
        b.close()


def test_link_closed_by_px4(bridge):
    sim = Simulation(SimConfig(aiding=AidingMode.TRUTH, seed=3))
    fake = FakePx4(bridge.port, answer_limit=2)
    fake.start()
    bridge.accept(timeout_s=5.0)
    for _ in range(2):
        bridge.send_step(sim.step(np.zeros(4)))
        bridge.receive_actuators()
    fake.stop.set()
    fake.join(2.0)
    with pytest.raises((LinkClosedError, LockstepStallError)):
        for _ in range(20):
            bridge.send_step(sim.step(np.zeros(4)))
            bridge.receive_actuators()


def test_port_taken_is_a_clear_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(PortInUseError, match=f"{port} is taken"):
            HilBridge(port=port).listen()


def test_invalid_measurements_are_never_numbers():
    nan = float("nan")
    bad_flow = FlowMeasurement(1.0, 0.1, nan, nan, 0.0, 0.0, 0.0, 0, nan, False, "velocity_invalid")
    assert hil_optical_flow_msg(1.0, bad_flow) is None
    nan_but_flagged_valid = FlowMeasurement(1.0, 0.1, nan, 0.0, 0.0, 0.0, 0.0, 200, 1.5, True)
    assert hil_optical_flow_msg(1.0, nan_but_flagged_valid) is None  # never NaN on the wire
    # an invalid range goes as MAVLink's "invalid": current outside [min, max], signal_quality 1, never a number
    inv = distance_sensor_msg(1.0, RangeMeasurement(1.0, nan, 0.1, 10.0, 0, False, "below minimum range"))
    assert inv.current_distance < inv.min_distance and inv.signal_quality == 1 and inv.covariance == 255
    assert distance_sensor_msg(1.0, RangeMeasurement(1.0, nan, 0.0, 0.0, 0, False, "dropped")) is None
    ok = distance_sensor_msg(1.0, RangeMeasurement(1.0, 1.234, 0.05, 10.0, 80, True, "", 0.0004))
    assert (ok.current_distance, ok.min_distance, ok.max_distance, ok.covariance, ok.signal_quality) == (123, 5, 1000, 4, 80)
    flow = hil_optical_flow_msg(2.0, FlowMeasurement(1.95, 0.1, 0.01, -0.02, 0.001, 0.002, 0.003, 200, 1.5, True), 1.94)
    assert flow.time_delta_distance_us == 60_000 and flow.quality == 200 and flow.distance == pytest.approx(1.5)


def test_state_quaternion_saturates_int16():
    from harness.world.vehicle import VehicleState

    s = VehicleState(t_s=1.0, p_N=np.zeros(3), v_N=np.array([400.0, -400.0, 1.0]), q_NB=np.array([0, 0, 0, 1.0]),
                     omega_B=np.zeros(3), specific_force_B=np.array([0.0, 0.0, -1e4]), a_N=np.zeros(3),
                     on_ground=False, rotor_speed_rad_s=np.zeros(4), lat_deg=47.4, lon_deg=8.5, alt_m=488.0)
    m = hil_state_quaternion_msg(s)
    assert (m.vx, m.vy, m.vz) == (32767, -32768, 100)
    assert m.zacc == -32768 and m.lat == 474000000 and m.alt == 488000
    assert list(m.attitude_quaternion) == [1.0, 0.0, 0.0, 0.0]  # w, x, y, z


def test_flow_quality_encodes_ekf2_noise():
    nm = FlowNoiseModel(0.05, 0.5, 1)
    assert nm.quality(0.01) == 255 and nm.quality(0.9) == 1
    # ekf2's blend sigma = w N_min + (1 - w) N_max with w = (q - 1) / 254 must return the input
    for sigma in (0.1, 0.2, 0.34, 0.45):
        q = nm.quality(sigma)
        w = (q - 1) / 254
        assert w * 0.05 + (1 - w) * 0.5 == pytest.approx(sigma, abs=0.45 / 254)
    # landed radar: 0.02 m/s over 0.058 m -> 0.34 rad/s; at 1.5 m the best quality
    cov = np.eye(3) * 0.02**2
    assert nm.quality_for(cov, 0.058) == nm.quality(0.02 / 0.058)
    assert nm.quality_for(cov, 1.5) == 255


def test_units_round_and_saturate():
    assert units.deg_to_e7(47.397742) == 473977420
    assert units.m_to_cm_u16(-1.0) == 0 and units.m_to_cm_u16(1e6) == 65535
    assert units.m2_to_cm2_u8(float("nan")) == 255
    with pytest.raises(units.MavlinkUnitError):
        units.s_to_us(float("nan"))


class _FakeLockstepBridge:
    """FAKE of `HilBridge` for the lockstep loop alone (unit test only): records the flow of
    every radar frame sent and answers with a scripted actuator command by vehicle time."""

    def __init__(self, script, ev_R_BR=None):
        self.script, self.flows, self._t = script, [], 0.0
        self.ev_R_BR = ev_R_BR
        self.velocities: list = []

    def send_step(self, step):
        self._t = float(step.state.t_s)
        if step.radar is not None:
            self.flows.append((self._t, step.radar.flow))
            self.velocities.append((self._t, step.radar.velocity))

    def receive_actuators(self):
        from harness.autopilots.px4.bridge import ActuatorCommand

        armed, u = next((a, u) for t_end, a, u in self.script if self._t < t_end)
        controls = np.zeros(16)
        controls[:4] = u
        return ActuatorCommand(int(self._t * 1e6), controls, armed, True)


def test_landed_flow_covers_the_spool_up_on_the_ground_and_stops_at_lift_off():
    """Disarmed, then armed with motors below lift-off (the vehicle on its feet, the down radar
    inside its minimum range): flow from the landed height, so ekf2 need not dead-reckon from
    arming to the first valid range of the climb. From the first lift-off command on, never
    again, even if the thrust drops below hover (a descent in the air)."""
    from harness.flight.px4 import Px4Lockstep

    sim = Simulation(SimConfig(aiding=AidingMode.TRUTH, seed=4, truth_range_min_m=0.2))
    u_hover = sim.vehicle.params.hover_throttle
    script = [(1.0, False, 0.0), (2.0, True, 0.5 * u_hover), (2.6, True, 1.15 * u_hover), (9.0, True, 0.7 * u_hover)]
    bridge = _FakeLockstepBridge(script)
    loop = Px4Lockstep(sim, bridge, max_sim_s=3.2, truth_every=10, landed_range_m=0.06)
    loop.run()  # until the vehicle-time limit
    assert "vehicle-time limit" in str(loop.error)
    landed = [(t, f) for t, f in bridge.flows if f.valid and f.reason.startswith("landed")]
    t_landed = [t for t, _ in landed]
    assert any(t < 1.0 for t in t_landed) and any(1.2 < t < 2.0 for t in t_landed)  # disarmed and spooling up
    assert not any(t > 2.05 for t in t_landed)  # lift-off thrust latched it off
    assert all(f.distance_m == 0.06 for _, f in landed)


def test_ev_velocity_odometry_is_the_radar_velocity_in_body_frd_with_its_covariance():
    """ODOMETRY as PX4 v1.15.3's simulator and MAVLink receivers read it (docs/px4.md): BODY_FRD
    velocity, VISION (not NAIVE, which drops the covariance; not 4 = GPS, which PX4 refuses), the
    covariance's diagonal at [0], [6], [11], no pose."""
    from harness.autopilots.px4.bridge import ev_velocity_odometry_msg
    from harness.world.frames import MOUNT_FORWARD

    R_BR = MOUNT_FORWARD.R_BR
    v_R = np.array([0.8, -0.3, 0.1])
    C_R = np.diag([1e-4, 4e-4, 9e-4])
    m = ev_velocity_odometry_msg(12.5, v_R, C_R, R_BR, 0.73)
    mav = mavlink.MAVLink(None)
    back = mav.parse_char(m.pack(mav))  # through the wire format (float32)
    assert back.get_type() == "ODOMETRY" and back.time_usec == 12_500_000
    assert back.child_frame_id == mavlink.MAV_FRAME_BODY_FRD and back.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION
    np.testing.assert_allclose([back.vx, back.vy, back.vz], R_BR @ v_R, atol=1e-6)
    C_B = R_BR @ C_R @ R_BR.T
    np.testing.assert_allclose([back.velocity_covariance[i] for i in (0, 6, 11)], np.diag(C_B), rtol=1e-6)
    assert all(math.isnan(x) for x in (back.x, back.y, back.z, back.q[0], back.pose_covariance[0]))
    assert back.quality == 73
    # not a number: nothing is sent; a covariance that is not positive definite goes as NaN (ekf2's parameter)
    assert ev_velocity_odometry_msg(1.0, [np.nan, 0, 0], C_R, R_BR, 1.0) is None
    bad = ev_velocity_odometry_msg(1.0, v_R, -C_R, R_BR, 1.0)
    assert math.isnan(bad.velocity_covariance[0])


def test_velocity_aiding_sends_odometry_instead_of_flow(bridge):
    sim = Simulation(SimConfig(aiding=AidingMode.TRUTH, seed=2, flow_min_distance_m=0.03, truth_range_min_m=0.03))
    bridge.ev_R_BR = sim.config.front_mount.R_BR
    fake = FakePx4(bridge.port, motors=0.3)
    _, steps = _fly(bridge, fake, 60, sim)
    frames = [s.radar for s in steps if s.radar is not None]
    odo = fake.of_type("ODOMETRY")
    assert len(frames) == 2 and not fake.of_type("HIL_OPTICAL_FLOW") and bridge.stats.flow_sent == 0
    assert len(odo) + bridge.stats.ev_skipped == 2 == len(fake.of_type("DISTANCE_SENSOR")) + bridge.stats.range_skipped
    for m, fr in zip(odo, (f for f in frames if f.velocity.valid)):
        np.testing.assert_allclose([m.vx, m.vy, m.vz], sim.config.front_mount.R_BR @ fr.velocity.v_R_m_s, atol=1e-6)


def test_landed_velocity_on_its_feet_only():
    """Velocity aiding's twin of the landed flow: a scan with no velocity while the vehicle stands on
    its feet becomes the mount's velocity at rest (omega x lever arm), flagged; never once the motors
    could lift it. A radar outage over the whole run makes every scan one with no velocity."""
    from harness.flight.px4 import Px4Lockstep
    from harness.world.sim import Fault

    sim = Simulation(SimConfig(aiding=AidingMode.TRUTH, seed=4, faults=(Fault("radar_outage", 0.0),)))
    u_hover = sim.vehicle.params.hover_throttle
    script = [(1.0, False, 0.0), (2.0, True, 1.15 * u_hover), (9.0, True, 0.7 * u_hover)]
    bridge = _FakeLockstepBridge(script, ev_R_BR=sim.config.front_mount.R_BR)
    loop = Px4Lockstep(sim, bridge, max_sim_s=3.0, truth_every=10, landed_range_m=0.06)
    loop.run()
    landed = [(t, v) for t, v in bridge.velocities if v is not None and v.valid]
    assert landed and all(v.reason.startswith("landed") and v.zero_velocity for _, v in landed)
    assert max(t for t, _ in landed) < 1.05 and loop.landed_velocity_frames == len(landed)  # lift-off at 1.0 s
    assert all(np.linalg.norm(v.v_R_m_s) < 0.01 for _, v in landed)  # at rest: only omega x l, tiny
    assert not any(f.valid for _, f in bridge.flows)  # the flow is not what carries it
