"""Flow and range for ekf2: PX4 v1.15 sign convention, gyro integration, invalid inputs."""

from __future__ import annotations

import numpy as np
import pytest

from uavsar.altimeter import AltitudeEstimate
from uavsar.ego_velocity import VelocityEstimate
from uavsar.flow import (
    R_BR_FORWARD,
    FlowIntegrator,
    FlowReason,
    distance_along_axis_m,
    flow_angles_rad,
    radar_to_body_velocity,
    range_measurement,
)


def make_test_velocity(v_R, *, valid=True, quality=0.8) -> VelocityEstimate:
    """Test helper: a velocity estimate as the ego-velocity solver would return it."""
    v = np.asarray(v_R, float) if valid else np.full(3, np.nan)
    cov = np.eye(3) * 1e-4 if valid else np.full((3, 3), np.nan)
    return VelocityEstimate(v, cov, np.ones(20, bool), quality if valid else 0.0, valid,
                            "" if valid else "too_few_points", 20, 1.0, "fake")


def make_test_altitude(range_m, *, valid=True, t_s=0.0) -> AltitudeEstimate:
    """Test helper: an altimeter output."""
    r = range_m if valid else float("nan")
    return AltitudeEstimate(t_s, r, r, 40.0, 0.9 if valid else 0.0, valid, "" if valid else "no_return_above_threshold",
                            0.003, 0.2, 3.7)


def _feed(integ: FlowIntegrator, t0, t1, rate_B, f_hz=250.0):
    t = np.arange(t0, t1, 1 / f_hz)
    integ.add_gyro(t, np.tile(rate_B, (len(t), 1)))


def test_pure_rotation_flow_equals_gyro():
    """Hovering while rotating: integrated_x == integrated_xgyro, integrated_y == integrated_ygyro."""
    integ = FlowIntegrator()
    rate = np.array([0.3, -0.2, 0.5])
    _feed(integ, 0.0, 0.1, rate)
    integ.emit(0.1, make_test_velocity((0, 0, 0)), 1.0)  # first interval
    _feed(integ, 0.1, 0.2, rate)
    m = integ.emit(0.2, make_test_velocity((0, 0, 0)), 1.0)
    assert m.valid and m.integration_time_s == pytest.approx(0.1)
    assert m.integrated_x_rad == pytest.approx(m.integrated_xgyro_rad)
    assert m.integrated_y_rad == pytest.approx(m.integrated_ygyro_rad)
    # zero-order hold of a constant rate: exact integral rate * T
    np.testing.assert_allclose([m.integrated_xgyro_rad, m.integrated_ygyro_rad, m.integrated_zgyro_rad], rate * 0.1, atol=1e-12)


@pytest.mark.parametrize("v_B", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.4, -0.7, 0.0)])
def test_px4_v115_translation_signs(v_B):
    """integrated_x = int(p - v_y/d), integrated_y = int(q + v_x/d) for a down sensor at d = h / cos(tilt)."""
    p, q = 0.05, -0.1
    d = distance_along_axis_m(2.0, np.deg2rad(10.0))
    T = 0.1
    v_R = np.diag([1.0, -1.0, -1.0]) @ np.asarray(v_B)  # the forward radar sees v_B through R_BR^T
    integ = FlowIntegrator()
    _feed(integ, 0.0, T, (p, q, 0.0))
    m = integ.emit(T, make_test_velocity(v_R), d)
    assert m.valid
    assert m.integrated_x_rad == pytest.approx((p - v_B[1] / d) * T)
    assert m.integrated_y_rad == pytest.approx((q + v_B[0] / d) * T)
    np.testing.assert_allclose(m.v_B_m_s, v_B, atol=1e-12)
    # forward flight gives positive integrated_y; flying right gives negative integrated_x
    if v_B == (1.0, 0.0, 0.0):
        assert m.integrated_y_rad - m.integrated_ygyro_rad > 0
    if v_B == (0.0, 1.0, 0.0):
        assert m.integrated_x_rad - m.integrated_xgyro_rad < 0


def test_radar_to_body_rotation_and_lever_arm():
    assert np.array_equal(R_BR_FORWARD, np.diag([1.0, -1.0, -1.0]))
    v_B, cov_B = radar_to_body_velocity(np.array([0.5, 0.2, 0.1]), covariance_R=np.diag([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(v_B, [0.5, -0.2, -0.1])  # left -> -right, up -> -down
    np.testing.assert_allclose(cov_B, np.diag([1.0, 2.0, 3.0]))
    # yawing at 1 rad/s with the radar 0.2 m ahead: the radar moves right at 0.2 m/s, the body origin not at all
    v_B, _ = radar_to_body_velocity(np.array([0.0, -0.2, 0.0]), omega_B_rad_s=[0, 0, 1.0], p_BR_B_m=[0.2, 0, 0])
    np.testing.assert_allclose(v_B, 0.0, atol=1e-12)


def test_invalid_inputs_never_give_numbers():
    integ = FlowIntegrator()
    _feed(integ, 0.0, 0.1, (0.1, 0.0, 0.0))
    m = integ.emit(0.1, make_test_velocity(None, valid=False), 1.0)
    assert not m.valid and m.quality == 0 and np.isnan(m.integrated_x_rad) and np.isnan(m.integrated_y_rad)
    assert m.reason.startswith(FlowReason.VELOCITY_INVALID.value)
    assert m.integrated_xgyro_rad == pytest.approx(0.01)  # the gyro part is still true
    _feed(integ, 0.1, 0.2, (0.1, 0.0, 0.0))
    m = integ.emit(0.2, make_test_velocity((0.3, 0, 0)), make_test_altitude(1.0, valid=False))
    assert not m.valid and m.quality == 0 and m.reason.startswith(FlowReason.RANGE_INVALID.value)
    m = integ.emit(0.2, make_test_velocity((0.3, 0, 0)), 1.0)  # zero-length interval
    assert not m.valid and m.reason == FlowReason.NO_INTERVAL.value
    _feed(integ, 0.2, 0.3, (0.0, 0.0, 0.0))
    assert not integ.emit(0.3, make_test_velocity((0.3, 0, 0)), 0.0).valid


def test_gyro_samples_after_emit_carry_over():
    """A sample stamped after the radar frame belongs to the next interval; the integral is exact."""
    integ = FlowIntegrator()
    integ.add_gyro(np.array([0.0, 0.05, 0.12]), np.array([[1.0, 0, 0], [2.0, 0, 0], [4.0, 0, 0]]))
    m = integ.emit(0.1, make_test_velocity((0, 0, 0)), 1.0)
    assert m.integrated_xgyro_rad == pytest.approx(1.0 * 0.05 + 2.0 * 0.05)
    m = integ.emit(0.2, make_test_velocity((0, 0, 0)), 1.0)
    assert m.integrated_xgyro_rad == pytest.approx(2.0 * 0.02 + 4.0 * 0.08)
    with pytest.raises(ValueError, match="gyro"):
        integ.add_gyro(0.3, [np.nan, 0, 0])


def test_flow_angles_formula():
    assert flow_angles_rad(np.array([1.0, 2.0, 0.0]), 2.0, np.array([0.1, 0.2, 0.0]), 0.1) == pytest.approx((0.0, 0.25))


def test_range_measurement_semantics():
    rm = range_measurement(make_test_altitude(1.234, t_s=3.0))
    assert rm.valid and rm.distance_m == 1.234 and rm.t_s == 3.0 and 1 <= rm.quality <= 100
    assert rm.min_distance_m == 0.2 and rm.max_distance_m == 3.7 and rm.covariance_m2 == pytest.approx(0.003**2)
    bad = range_measurement(make_test_altitude(1.0, valid=False))
    assert not bad.valid and bad.quality == 0 and np.isnan(bad.distance_m) and bad.reason
    out = range_measurement(make_test_altitude(3.0), max_distance_m=2.5)
    assert not out.valid and out.quality == 0


def test_mean_rate_over_a_window_is_the_held_rates_average_and_keeps_the_interval():
    """Zero-order hold: 0.1 rad/s about x until t = 0.5 s, then 0.3 rad/s; the mean over
    [0.4, 0.6] is 0.2 exactly, and asking for it does not close the flow interval."""
    integ = FlowIntegrator()
    t = np.arange(0.0, 1.0, 0.004)
    w = np.zeros((t.size, 3))
    w[:, 0] = np.where(t < 0.5, 0.1, 0.3)
    integ.add_gyro(t, w)
    np.testing.assert_allclose(integ.mean_rate(0.4, 0.6), [0.2, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(integ.mean_rate(0.1, 0.3), [0.1, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(integ.mean_rate(0.7, 0.7), w[-1])  # an empty window: the held rate
    integral, T = integ._integrate(1.0)
    assert T == pytest.approx(1.0) and integral[0] == pytest.approx(0.1 * 0.5 + 0.3 * 0.5, abs=1e-9)
