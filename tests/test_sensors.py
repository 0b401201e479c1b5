"""IMU, barometer and magnetometer: noise statistics against the configured densities.

Tolerances are 5 standard errors of the estimator from the sample count: the sample variance
of n Gaussian samples has relative standard error sqrt(2 / n).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from harness.world.sensors import (
    BaroModel,
    BaroParams,
    ImuModel,
    ImuParams,
    MagModel,
    MagParams,
    SensorError,
    isa_altitude_m,
    isa_pressure_Pa,
)
from harness.world.vehicle import VehicleState

RATE_HZ = 250.0


def make_state(t_s: float = 0.0, f_B=(0.0, 0.0, -9.81), omega_B=(0.0, 0.0, 0.0), q_NB=(0, 0, 0, 1),
               alt_m: float = 488.0) -> VehicleState:
    """A fake ground-truth state (a unit-test stand-in for Vehicle.state)."""
    return VehicleState(t_s=t_s, p_N=np.zeros(3), v_N=np.zeros(3), q_NB=np.array(q_NB, float),
                        omega_B=np.array(omega_B, float), specific_force_B=np.array(f_B, float),
                        a_N=np.zeros(3), on_ground=False, rotor_speed_rad_s=np.zeros(4), alt_m=alt_m)


def _imu_run(params: ImuParams, n: int, seed: int):
    imu = ImuModel(params, np.random.default_rng(seed))
    f_B = np.array([0.1, -0.2, -9.81])
    w_B = np.array([0.01, 0.02, -0.03])
    out = [imu.sample(make_state(k / RATE_HZ, f_B, w_B)) for k in range(n)]
    acc = np.array([s.accel_B_m_s2 for s in out]) - f_B
    gyr = np.array([s.gyro_B_rad_s for s in out]) - w_B
    ba = np.array([s.accel_bias_B_m_s2 for s in out])
    bg = np.array([s.gyro_bias_B_rad_s for s in out])
    return acc, gyr, ba, bg


def test_imu_white_noise_matches_density():
    p = ImuParams(accel_bias_rw_m_s3_rt_hz=0.0, gyro_bias_rw_rad_s2_rt_hz=0.0,
                  accel_bias_init_m_s2=0.0, gyro_bias_init_rad_s=0.0)
    n = 20000
    acc, gyr, _, _ = _imu_run(p, n, 1)
    tol = 5 * math.sqrt(2 / (3 * n)) / 2  # relative std error of a std from 3n samples, 5 sigma
    assert np.std(acc) == pytest.approx(p.accel_noise_density_m_s2_rt_hz * math.sqrt(RATE_HZ), rel=tol)
    assert np.std(gyr) == pytest.approx(p.gyro_noise_density_rad_s_rt_hz * math.sqrt(RATE_HZ), rel=tol)
    assert np.abs(acc.mean(axis=0)).max() < 5 * p.accel_noise_std_m_s2 / math.sqrt(n)


def test_imu_allan_deviation_of_white_noise_is_density_over_sqrt_tau():
    p = ImuParams(accel_bias_rw_m_s3_rt_hz=0.0, gyro_bias_rw_rad_s2_rt_hz=0.0,
                  accel_bias_init_m_s2=0.0, gyro_bias_init_rad_s=0.0)
    n, m = 25000, 25  # tau = 0.1 s clusters, K = 1000 per axis
    _, gyr, _, _ = _imu_run(p, n, 2)
    means = gyr[: n // m * m].reshape(-1, m, 3).mean(axis=1)
    avar = 0.5 * np.mean(np.diff(means, axis=0) ** 2)
    tau = m / RATE_HZ
    k = means.shape[0] - 1
    tol = 5 * math.sqrt(1 / (2 * 3 * k))  # relative error of the Allan deviation, 5 sigma
    assert math.sqrt(avar) == pytest.approx(p.gyro_noise_density_rad_s_rt_hz / math.sqrt(tau), rel=tol)


def test_imu_bias_random_walk_grows_as_K_sqrt_t():
    p = ImuParams(accel_noise_density_m_s2_rt_hz=0.0, gyro_noise_density_rad_s_rt_hz=0.0)
    n = 100000  # 400 s
    acc, _, ba, bg = _imu_run(p, n, 3)
    np.testing.assert_allclose(acc, ba, atol=1e-12)  # without white noise the error is the bias
    for lag_s, bias, K in ((1.0, ba, p.accel_bias_rw_m_s3_rt_hz), (4.0, ba, p.accel_bias_rw_m_s3_rt_hz),
                           (1.0, bg, p.gyro_bias_rw_rad_s2_rt_hz)):
        step = int(lag_s * RATE_HZ)
        inc = bias[step::step] - bias[:-step:step]
        tol = 5 * math.sqrt(2 / inc.size)  # relative std error of a variance, 5 sigma
        assert np.var(inc) == pytest.approx(K**2 * lag_s, rel=tol)


def test_imu_is_reproducible_and_rejects_time_going_back():
    a = _imu_run(ImuParams(), 50, 9)[0]
    b = _imu_run(ImuParams(), 50, 9)[0]
    np.testing.assert_array_equal(a, b)
    imu = ImuModel(ImuParams(), np.random.default_rng(0))
    imu.sample(make_state(1.0))
    with pytest.raises(SensorError, match="backwards"):
        imu.sample(make_state(0.5))
    with pytest.raises(SensorError, match="rng"):
        ImuModel(ImuParams(), rng=None)
    with pytest.raises(SensorError, match="rate_hz"):
        ImuParams(rate_hz=0.0)


def test_isa_pressure_at_known_altitudes():
    # ICAO standard atmosphere table: 0 m 101325 Pa, 1000 m 89874.6 Pa, 5000 m 54019.9 Pa,
    # 11000 m 22632.1 Pa
    np.testing.assert_allclose(isa_pressure_Pa([0.0, 1000.0, 5000.0, 11000.0]),
                               [101325.0, 89874.6, 54019.9, 22632.1], rtol=5e-6)  # table rounding, R = 287.05287
    np.testing.assert_allclose(isa_altitude_m(isa_pressure_Pa(488.0)), 488.0, atol=1e-9)
    with pytest.raises(SensorError, match="11000"):
        isa_pressure_Pa(20000.0)


def test_baro_noise_drift_and_temperature():
    p = BaroParams(noise_std_Pa=1.2, drift_rw_Pa_rt_s=0.0)
    baro = BaroModel(p, np.random.default_rng(4))
    n = 5000
    s = [baro.sample(make_state(k / 50.0, alt_m=488.0)) for k in range(n)]
    pr = np.array([x.pressure_Pa for x in s])
    assert pr.mean() == pytest.approx(float(isa_pressure_Pa(488.0)), abs=5 * 1.2 / math.sqrt(n))
    assert pr.std() == pytest.approx(1.2, rel=5 * math.sqrt(1 / (2 * n)))
    # pressure altitude of the noisy readings: 1.2 Pa is ~0.1 m at 488 m (dp/dh = -11.5 Pa/m)
    assert np.std([x.pressure_altitude_m for x in s]) == pytest.approx(1.2 / 11.5, rel=0.1)
    # ISA 488 m: 288.15 - 3.172 = 284.98 K = 11.83 degC, plus the 5 K board offset
    assert np.mean([x.temperature_degC for x in s]) == pytest.approx(16.83, abs=0.01)
    # drift: offset increments over 1 s have variance K^2 * 1 s
    drift = BaroModel(BaroParams(noise_std_Pa=0.0, drift_rw_Pa_rt_s=0.05), np.random.default_rng(5))
    off = np.array([drift.sample(make_state(float(k))).offset_Pa for k in range(4000)])
    inc = np.diff(off)
    assert np.var(inc) == pytest.approx(0.05**2, rel=5 * math.sqrt(2 / inc.size))


def test_mag_rotates_the_earth_field_into_body():
    p = MagParams(noise_std_gauss=0.0)
    mag = MagModel(p, np.random.default_rng(6))
    # nose east (yaw +90 deg): north field points to the body's left (-y_B)
    q = Rotation.from_euler("z", 90, degrees=True).as_quat()
    np.testing.assert_allclose(mag.sample(make_state(q_NB=q)).mag_B_gauss, [0.0, -0.21, 0.42], atol=1e-12)
    noisy = MagModel(MagParams(noise_std_gauss=0.005), np.random.default_rng(7))
    m = np.array([noisy.sample(make_state(k / 100.0)).mag_B_gauss for k in range(4000)])
    np.testing.assert_allclose(m.mean(axis=0), [0.21, 0.0, 0.42], atol=5 * 0.005 / math.sqrt(4000))
    assert (m - m.mean(axis=0)).std() == pytest.approx(0.005, rel=5 * math.sqrt(2 / (3 * 4000)) / 2)
    with pytest.raises(SensorError, match="field_N_gauss"):
        MagParams(field_N_gauss=(0.2, 0.0))
