"""The JSBSim quadrotor: hover, climb, ground contact, mixer signs, free fall, wind, speed.

Truth in the loop: each test compares the simulated motion with a closed-form or a simple
numerical solution of the same physics (rigid body, first-order motors, quadratic drag).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from harness.world.vehicle import G0_M_S2, MODELS_DIR, Vehicle, VehicleError, VehicleParams, VehicleState
from harness.world.wind import WindParams

P = VehicleParams()
HOVER = P.hover_throttle


def _fly(v: Vehicle, cmd, seconds: float) -> list[VehicleState]:
    n = int(round(seconds / v.dt_s))
    cmd = np.asarray(cmd, dtype=float)
    return [v.step(cmd) for _ in range(n)]


def test_derived_params_and_model_file_agree():
    assert math.isclose(P.hover_throttle, math.sqrt(P.mass_kg * G0_M_S2 / P.max_thrust_N))
    assert 0.5 < P.hover_throttle < 0.65  # an X500 on 10 in props hovers near 60 %
    root = ET.parse(MODELS_DIR / "aircraft" / "x500" / "x500.xml").getroot()
    mb = root.find("mass_balance")
    assert float(mb.find("emptywt").text) == P.mass_kg
    assert tuple(float(mb.find(n).text) for n in ("ixx", "iyy", "izz")) == P.inertia_kg_m2
    # rotor hubs: structural frame (x aft, y right, z up) = (-x_B, y_B, -z_B)
    for el, p_B in zip(root.find("external_reactions").findall("force"), P.rotor_positions_B_m):
        loc = [float(el.find("location").find(a).text) for a in "xyz"]
        np.testing.assert_allclose(loc, [-p_B[0], p_B[1], -p_B[2]], atol=1e-4)
    for el, p_B in zip(root.find("ground_reactions").findall("contact"), P.feet_B_m):
        loc = [float(el.find("location").find(a).text) for a in "xyz"]
        np.testing.assert_allclose(loc, [-p_B[0], p_B[1], -p_B[2]], atol=1e-9)
        assert float(el.find("spring_coeff").text) == P.ground_spring_N_m
        assert float(el.find("damping_coeff").text) == P.ground_damping_N_s_m
    props = {e.text.strip(): float(e.get("value")) for e in root.find("aerodynamics").findall("property")}
    assert math.isclose(props["aero/x500/cda-ft2"] * 0.3048**2, P.drag_cda_m2, rel_tol=1e-5)
    assert math.isclose(props["aero/x500/rate-damping-lbsft_s"] * 4.4482216152605 * 0.3048, P.rate_damping_N_m_s,
                        rel_tol=1e-3)


def test_hover_at_derived_throttle_holds_position():
    v = Vehicle(start_N=(3.0, -2.0, -10.0), yaw_rad=0.7)
    s0 = v.reset(throttle=HOVER)
    np.testing.assert_allclose(s0.p_N, [3.0, -2.0, -10.0], atol=1e-6)
    np.testing.assert_allclose(s0.euler_rad[2], 0.7, atol=1e-9)
    states = _fly(v, np.full(4, HOVER), 5.0)
    drift = max(np.linalg.norm(s.p_N - s0.p_N) for s in states)
    # hover throttle uses g0; JSBSim's local gravity at 47.4 deg differs by ~1e-3 m/s^2:
    # 0.5 * 1e-3 * 5^2 = 1.3 cm at most
    assert drift < 0.03
    assert not any(s.on_ground for s in states)
    assert abs(states[-1].t_s - 5.0) < 1e-9


def test_full_throttle_climbs_off_the_ground():
    v = Vehicle()
    assert v.state.on_ground
    states = _fly(v, np.ones(4), 1.0)
    # (T_max - m g) / m = 18.2 m/s^2 -> 9.1 m in 1 s without motor lag and drag; both take < 20 %
    assert 7.0 < states[-1].height_m < 9.2
    assert not states[-1].on_ground
    assert states[-1].v_N[2] < -14.0


def test_zero_throttle_on_the_ground_stays_at_rest():
    v = Vehicle(start_N=(1.0, 2.0, 0.0))
    s0 = v.state
    assert s0.on_ground and math.isclose(s0.height_m, P.rest_height_m, abs_tol=1e-6)
    states = _fly(v, np.zeros(4), 5.0)
    z = np.array([s.p_N for s in states])
    assert np.abs(z - s0.p_N).max() < 1e-4  # no sinking, no bounce, no creep (0.1 mm)
    assert max(np.linalg.norm(s.v_N) for s in states) < 1e-4
    assert all(s.on_ground for s in states)
    # the accelerometer at rest reads -g (gravity less the centrifugal part, 9.807 at 47 deg)
    np.testing.assert_allclose(states[-1].specific_force_B, [0, 0, -9.807], atol=5e-3)


def test_landing_settles_without_bouncing():
    v = Vehicle(start_N=(0.0, 0.0, -0.5))
    states = _fly(v, np.zeros(4), 3.0)
    h = np.array([s.height_m for s in states])
    g = np.array([s.on_ground for s in states])
    k0 = int(np.argmax(g))
    # free fall of 0.38 m first (t = sqrt(2 * 0.38 / g) = 0.28 s)
    assert 0.26 < states[k0].t_s < 0.30
    assert g[k0:].all()  # never leaves the ground again
    assert h[k0:].max() <= P.rest_height_m + 1e-3
    assert abs(h[-1] - P.rest_height_m) < 1e-4


def _rate_oracle(cmd: np.ndarray, seconds: float, axis: int) -> float:
    """Rigid-body rate about one body axis from the same motor model (explicit Euler at 2 kHz)."""
    dt = 1.0 / 2000.0
    omega = np.full(4, HOVER * P.rotor_speed_max_rad_s)
    omega_cmd = cmd * P.rotor_speed_max_rad_s
    rate = 0.0
    r_B = P.rotor_positions_B_m
    for _ in range(int(round(seconds / dt))):
        omega += (omega_cmd - omega) * dt / P.tau_motor_s
        T = P.kT_N_per_rad2_s2 * omega**2
        if axis == 0:
            M = np.sum(-r_B[:, 1] * T)  # (r x (0, 0, -T))_x = -y T
        elif axis == 1:
            M = np.sum(r_B[:, 0] * T)  # (r x (0, 0, -T))_y = x T
        else:
            M = np.sum(P.rotor_spin * P.kQ_N_m_per_rad2_s2 * omega**2)
        rate += (M - P.rate_damping_N_m_s * rate) / P.inertia_kg_m2[axis] * dt
    return rate


@pytest.mark.parametrize(
    "axis, delta",
    [
        (0, np.array([-1.0, 1.0, 1.0, -1.0])),  # more thrust on the left -> roll right (+p)
        (1, np.array([1.0, -1.0, 1.0, -1.0])),  # more thrust in front -> pitch up (+q)
        (2, np.array([1.0, 1.0, -1.0, -1.0])),  # CCW rotors faster -> yaw right (+r)
    ],
)
def test_differential_command_gives_px4_signed_rates(axis, delta):
    """PX4's Quadrotor X mixer adds +roll to the left motors, +pitch to the front, +yaw to CCW."""
    cmd = HOVER + 0.03 * delta
    v = Vehicle(start_N=(0.0, 0.0, -20.0))
    v.reset(throttle=HOVER)
    s = _fly(v, cmd, 0.2)[-1]
    expected = _rate_oracle(cmd, 0.2, axis)
    assert s.omega_B[axis] > 0
    # 3 %: JSBSim's integrators and discrete motor update vs the 2 kHz Euler oracle
    assert s.omega_B[axis] == pytest.approx(expected, rel=0.03)
    others = np.delete(s.omega_B, axis)
    assert np.abs(others).max() < 1e-3 * abs(s.omega_B[axis]) + 1e-6


def test_free_fall_matches_g():
    v = Vehicle(VehicleParams(drag_cda_m2=0.0), start_N=(0.0, 0.0, -10.0))
    states = _fly(v, np.zeros(4), 1.6)
    falling = [s for s in states if not s.on_ground and s.t_s > 0.02]
    a_down = np.mean([s.a_N[2] for s in falling])
    assert a_down == pytest.approx(G0_M_S2, rel=0.01)
    assert max(np.linalg.norm(s.specific_force_B) for s in falling) < 1e-3  # accelerometer reads 0
    t_contact = next(s.t_s for s in states if s.on_ground)
    t_expected = math.sqrt(2 * (10.0 - P.leg_height_m) / G0_M_S2)
    assert t_contact == pytest.approx(t_expected, rel=0.01)  # one 4 ms step is 0.3 %


def test_steady_wind_pushes_downwind_with_quadratic_drag():
    w = 5.0
    v = Vehicle(wind=WindParams(steady_N_m_s=(0.0, w, 0.0)), start_N=(0.0, 0.0, -10.0))
    v.reset(throttle=HOVER)
    states = _fly(v, np.full(4, HOVER), 2.0)
    s = states[-1]
    assert s.p_N[1] > 0.1 and s.v_N[1] > 0
    assert abs(s.p_N[0]) < 1e-3
    # dv/dt = k (w - v)^2, k = rho CdA / (2 m)  ->  v(t) = w - w / (1 + k w t)
    rho = 1.1678  # ISA density at 498 m
    k = rho * P.drag_cda_m2 / (2 * P.mass_kg)
    v_expected = w - w / (1 + k * w * s.t_s)
    assert s.v_N[1] == pytest.approx(v_expected, rel=0.03)  # 3 %: ISA rho and attitude coupling


def test_gusts_are_deterministic_for_a_seed():
    wind = WindParams(steady_N_m_s=(2.0, 0.0, 0.0), gust_sigma_N_m_s=(1.0, 1.0, 0.3), gust_tau_s=1.0)

    def run(seed: int) -> np.ndarray:
        v = Vehicle(wind=wind, rng=np.random.default_rng(seed), start_N=(0.0, 0.0, -10.0))
        v.reset(throttle=HOVER)
        return np.array([np.r_[s.p_N, s.wind_N_m_s] for s in _fly(v, np.full(4, HOVER), 1.0)])

    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3
    assert np.std(a[:, 3]) > 0.05  # the gust moves


def test_bad_input_is_a_clear_error():
    v = Vehicle()
    with pytest.raises(VehicleError, match=r"shape \(4,\)"):
        v.step(np.zeros(3))
    with pytest.raises(VehicleError, match="finite"):
        v.step(np.array([0.5, np.nan, 0.5, 0.5]))
    with pytest.raises(VehicleError, match="rng"):
        Vehicle(wind=WindParams(gust_sigma_N_m_s=(1.0, 1.0, 1.0)))
    with pytest.raises(VehicleError, match="cannot hover"):
        VehicleParams(mass_kg=10.0)
    with pytest.raises(VehicleError, match="mass_kg"):
        VehicleParams(mass_kg=-1.0)
    with pytest.raises(VehicleError, match="exceeds 1/250"):
        Vehicle(dt_s=0.01, substeps=1)


def test_attitude_outputs_are_consistent_with_scipy():
    from scipy.spatial.transform import Rotation

    v = Vehicle(start_N=(0.0, 0.0, -20.0), yaw_rad=-2.5)
    v.reset(throttle=HOVER)
    s = _fly(v, HOVER + 0.02 * np.array([-1.0, 2.0, 1.0, -2.0]), 0.4)[-1]
    assert np.abs(s.omega_B).min() > 1e-3  # a tumbling, non-trivial attitude
    R = Rotation.from_quat(s.q_NB)
    np.testing.assert_allclose(s.R_NB, R.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(s.euler_rad, R.as_euler("ZYX")[::-1], atol=1e-9)
    assert math.isclose(np.linalg.norm(s.q_NB), 1.0, abs_tol=1e-12) and s.q_NB[3] >= 0
