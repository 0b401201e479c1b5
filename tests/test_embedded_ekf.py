"""Embedded EKF on synthetic IMU + flow + range + mag with a known trajectory."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from harness.autopilots.embedded.ekf import Ekf, EkfError, EkfParams, FusionStatus
from uavsar.measurements import FlowMeasurement, RangeMeasurement

G = 9.80665
DT = 1.0 / 250.0
FIELD_N = np.array([0.21, 0.0, 0.42])


def make_truth(duration_s: float = 20.0):
    """Hover at 1.5 m, then sinusoidal lateral passes (0.5 m/s peak), gentle roll/pitch/yaw motion.

    Returns times (K,), p_N (K,3), v_N (K,3), R_NB (K,3,3), omega_B (K,3), f_B (K,3).
    """
    t = np.arange(0.0, duration_s, DT)
    w = 2 * np.pi / 8.0
    ramp = np.clip(t / 2.0, 0, 1)
    p = np.stack([0.2 * np.sin(0.5 * w * t) * ramp, 0.5 / w * np.sin(w * t) * ramp, -1.5 + 0.05 * np.sin(0.3 * t)], axis=1)
    v = np.gradient(p, DT, axis=0)
    a = np.gradient(v, DT, axis=0)
    eul = np.stack([0.05 * np.sin(0.7 * t), 0.04 * np.cos(0.5 * t), 0.3 + 0.2 * np.sin(0.2 * t)], axis=1)
    rot = Rotation.from_euler("ZYX", eul[:, ::-1])
    R = rot.as_matrix()
    d = (rot[:-1].inv() * rot[1:]).as_rotvec() / DT
    omega = np.vstack([d, d[-1:]])
    # rates apply over the step that ends at k: use the midpoint rate for sample k
    f_B = np.einsum("kji,kj->ki", R, a - np.array([0.0, 0.0, G]))
    return t, p, v, R, omega, f_B


def flow_at(k, p, v, R, omega, rng, v_noise=0.02, d_noise=0.01, quality=200, t=None):
    v_B = R[k].T @ v[k]
    d = -p[k, 2] / R[k, 2, 2]
    vm = v_B + rng.normal(0, v_noise, 3)
    dm = d + rng.normal(0, d_noise)
    T = 0.1
    pr, qr, rr = omega[k]
    return FlowMeasurement(t_s=float(t[k]), integration_time_s=T,
                           integrated_x_rad=T * (pr - vm[1] / dm), integrated_y_rad=T * (qr + vm[0] / dm),
                           integrated_xgyro_rad=T * pr, integrated_ygyro_rad=T * qr, integrated_zgyro_rad=T * rr,
                           quality=quality, distance_m=dm, valid=True)


def range_at(k, p, R, rng, t, noise=0.02):
    d = -p[k, 2] / R[k, 2, 2] + rng.normal(0, noise)
    return RangeMeasurement(float(t[k]), d, 0.2, 20.0, 100, True, "", noise**2)


MATCHED = EkfParams(flow_noise_min_rad_s=0.013, flow_noise_max_rad_s=0.013,
                    accel_noise_m_s2_rt_hz=6e-3, gyro_noise_rad_s_rt_hz=5e-4)
"""Filter noise matched to the synthetic sensors: 0.02 m/s flow velocity noise / 1.5 m = 0.013 rad/s."""


def run_filter(seed=0, latency_s=0.06, duration_s=20.0, outlier_at=None, params=None):
    rng = np.random.default_rng(seed)
    t, p, v, R, omega, f_B = make_truth(duration_s)
    bg = np.array([0.003, -0.002, 0.001])
    ba = np.array([0.05, -0.03, 0.04])
    ekf = Ekf(params or EkfParams(), p0_N=p[0])
    ekf.v_N = v[0].copy()
    gyro_n, acc_n = 3.4e-4 * math.sqrt(250), 4e-3 * math.sqrt(250)
    lag = int(round(latency_s / DT))
    err_v, nees, results = [], [], []
    for k in range(len(t)):
        if k % 10 == 0:
            ekf.fuse_mag(t[k], R[k].T @ FIELD_N + rng.normal(0, 0.003, 3))
        ekf.predict(t[k], omega[k] + bg + rng.normal(0, gyro_n, 3), f_B[k] + ba + rng.normal(0, acc_n, 3))
        km = k - lag
        if km >= 0 and km % 25 == 0 and ekf.aligned:
            if ekf.landed:
                ekf.set_landed(False)
            fm = flow_at(km, p, v, R, omega, rng, t=t)
            if outlier_at is not None and abs(t[km] - outlier_at) < 1e-9:
                fm = replace(fm, integrated_y_rad=fm.integrated_y_rad + 0.2)  # +0.3 m/s forward at 1.5 m
            results.append(ekf.fuse_flow(fm))
            ekf.fuse_range(range_at(km, p, R, rng, t))
        if ekf.aligned and t[k] > 5.0:
            e = ekf.v_N - v[k]
            err_v.append(e)
            P = ekf.P[3:5, 3:5]
            nees.append(float(e[:2] @ np.linalg.solve(P, e[:2])))
    return ekf, np.array(err_v), np.array(nees), results, (t, p, v, R)


def test_velocity_recovered_and_covariance_consistent():
    ekf, err_v, nees, results, _ = run_filter(seed=1, params=MATCHED)
    # flow velocity noise 0.02 m/s per axis at 10 Hz: after filtering, the horizontal velocity
    # error stays well below the 0.05 m/s MAE limit of the missions
    mae = np.mean(np.abs(err_v[:, :2]))
    assert mae < 0.02, mae
    assert np.max(np.abs(err_v[:, 2])) < 0.1
    # NEES of the 2-D horizontal velocity averages 2 for a consistent filter (measured 1.65);
    # allow 0.7..5 (the samples are strongly correlated over the 15 s, so the mean is noisy)
    assert 0.7 < np.mean(nees) < 5.0, np.mean(nees)
    s = ekf.snapshot()
    assert s.healthy and s.flow_ok and s.range_ok
    assert all(r.accepted for r in results[5:])


def test_gate_rejects_an_outlier():
    ekf, err_v, _, results, _ = run_filter(seed=2, duration_s=12.0, outlier_at=8.0)
    bad = [r for r in results if abs(r.t_s - 8.0) < 1e-9]
    assert bad and bad[0].status is FusionStatus.REJECTED_GATE and bad[0].test_ratio > 1.0
    assert sum(r.status is FusionStatus.REJECTED_GATE for r in results) == 1
    assert np.mean(np.abs(err_v[:, :2])) < 0.02


def test_delay_compensation_matters():
    """With 100 ms latency the history buffer keeps the error as small as with none."""
    _, err0, _, _, _ = run_filter(seed=3, latency_s=0.0, duration_s=14.0)
    _, err1, _, _, _ = run_filter(seed=3, latency_s=0.1, duration_s=14.0)
    assert np.mean(np.abs(err1[:, :2])) < 1.5 * np.mean(np.abs(err0[:, :2])) + 0.003


def test_quality_invalid_and_timeout_health():
    ekf, _, _, _, (t, p, v, R) = run_filter(seed=4, duration_s=6.0)
    rng = np.random.default_rng(0)
    k = len(t) - 30
    fm = flow_at(k, p, v, R, np.zeros((len(t), 3)), rng, t=t)
    assert ekf.fuse_flow(replace(fm, quality=0)).status is FusionStatus.LOW_QUALITY
    assert ekf.fuse_flow(replace(fm, valid=False)).status is FusionStatus.INVALID
    assert ekf.fuse_flow(replace(fm, t_s=t[k] - 5.0)).status is FusionStatus.TOO_OLD
    rm = range_at(k, p, R, rng, t)
    assert ekf.fuse_range(replace(rm, distance_m=50.0)).status is FusionStatus.OUT_OF_RANGE
    # no aiding for 2 s in the air: unhealthy (flow and range timeouts of 1.5 s)
    t_end = ekf.t_s
    for i in range(1, 501):
        ekf.predict(t_end + i * DT, np.zeros(3), np.array([0.0, 0.0, -G]))
    s = ekf.snapshot()
    assert not s.healthy and not s.flow_ok and "flow timeout" in s.reason
    # the next flow after the timeout resets the velocity
    k2 = len(t) - 1
    r = ekf.fuse_flow(replace(flow_at(k2, p, v, R, np.zeros((len(t), 3)), rng, t=t), t_s=ekf.t_s))
    assert r.status is FusionStatus.RESET


def test_alignment_at_rest_and_bad_input():
    ekf = Ekf(EkfParams())
    roll, pitch = 0.05, -0.03
    R = Rotation.from_euler("ZYX", [0.7, pitch, roll]).as_matrix()
    ekf.fuse_mag(0.0, R.T @ FIELD_N)
    for k in range(30):
        ekf.predict(k * DT, np.zeros(3), R.T @ np.array([0.0, 0.0, -G]))
    e = ekf.snapshot().euler_rad
    np.testing.assert_allclose(e, [roll, pitch, 0.7], atol=1e-6)
    assert ekf.snapshot().healthy  # landed: no aiding needed
    with pytest.raises(EkfError, match="not finite"):
        ekf.predict(1.0, np.array([np.nan, 0, 0]), np.zeros(3))
    with pytest.raises(EkfError, match="flow_quality_min"):
        EkfParams(flow_quality_min=300)


def test_radar_velocity_update_tilted_platform_forward_radar_recovers_velocity_and_gyro_bias():
    """Truth in the loop: a platform rolled 20 deg and pitched -10 deg moving at constant velocity,
    a forward radar with a lever arm and a yawed mount, a gyro bias of 0.01 rad/s on x and y. The
    alignment (gravity over the first second) gets the tilt; the radar-velocity update keeps the
    velocity and makes the gyro bias observable through the tilt it would otherwise integrate."""
    from scipy.spatial.transform import Rotation

    from harness.autopilots.embedded.ekf import Ekf, EkfParams, FusionStatus
    from uavsar.measurements import RadarVelocityMeasurement

    rng = np.random.default_rng(3)
    R_NB = Rotation.from_euler("xyz", [20, -10, 35], degrees=True).as_matrix()
    R_BR = Rotation.from_euler("z", 30, degrees=True).as_matrix()  # radar forward, yawed 30 deg
    l_BR = np.array([0.1, 0.05, -0.05])
    v_N = np.array([0.5, -0.3, 0.1])  # constant: the IMU sees only gravity, the first scan sets the velocity
    b_g = np.array([0.01, -0.01, 0.0])
    params = EkfParams(radar_pos_B_m=tuple(l_BR), radar_q_BR_xyzw=tuple(Rotation.from_matrix(R_BR).as_quat()),
                       align_duration_s=1.0, align_gyro_bias=False, init_gyro_bias_std_rad_s=0.02,
                       radar_velocity_noise_m_s=0.02)
    ekf = Ekf(params, p0_N=np.zeros(3))
    ekf.set_landed(False)
    statuses = []
    for k in range(200 * 40):
        t = k / 200
        f_B = R_NB.T @ np.array([0.0, 0.0, -G]) + rng.normal(0, 0.02, 3)
        ekf.predict(t, b_g + rng.normal(0, 0.002, 3), f_B)
        if k % 20 == 0 and t > 1.1:
            z = R_BR.T @ (R_NB.T @ v_N) + rng.normal(0, 0.02, 3)
            r = ekf.fuse_radar_velocity(RadarVelocityMeasurement(t, z, np.eye(3) * 1e-4, True))
            statuses.append(r.status)
    # 0.02 m/s radar noise at 10 Hz with a well-estimated bias: the velocity is good to ~0.02 m/s;
    # 0.05 leaves margin for the slow tilt-bias coupling
    # yaw is unobserved (no magnetometer): compare in the body, and the tilt (gravity's direction)
    R_est = ekf.snapshot().R_NB
    np.testing.assert_allclose(R_est.T @ ekf.v_N, R_NB.T @ v_N, atol=0.05)
    np.testing.assert_allclose(R_est.T[:, 2], R_NB.T[:, 2], atol=0.01)  # 0.6 deg
    # the tilt axes' gyro bias (x, y) is observed only through the tilt it integrates (a constant
    # velocity, no rotation: the weakest case); after 38 s the filter has taken at least half of it
    # out (measured: error 0.0048 of the initial 0.0141 rad/s), yaw's is not asserted
    assert np.linalg.norm(ekf.b_g[:2] - b_g[:2]) < 0.5 * np.linalg.norm(b_g[:2])
    assert statuses[0] is FusionStatus.INITIALISED
    assert sum(s is FusionStatus.FUSED for s in statuses) >= 0.97 * (len(statuses) - 1)
    assert FusionStatus.RESET not in statuses
