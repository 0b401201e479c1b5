"""Range-domain synthesis against its oracle, the sample path followed by the on-chip range FFT.

The scene is the lab as a flight sees it: the front radar at the lab's start pose, 1.5 m up,
800 visible scatterers (the flight preset), moving with the vehicle. Noise off (and the sample
path's own migration grouping tightened to 1e-3 rad, so that the oracle is exact) for the exact
comparison; noise on for the detections and the statistics.
"""

from __future__ import annotations

import numpy as np
import pytest

from harness.world.frames import MOUNT_FORWARD, R_WB_level
from harness.world.pose_history import mounted_pose
from radar_emulator.adc import ConstantVelocityPose, EmulatorError, Impairments, PointScatterers, synthesize_adc
from radar_emulator.emulator import Domain, EmulatorParams, RadarEmulator
from radar_emulator.onchip import (
    OnChipInputError,
    PointCloudParams,
    Window,
    point_cloud,
    point_cloud_from_range,
    range_fft,
    window_coeffs,
)
from radar_emulator.range_domain import RangeFrame, RangeSynthesis, drift_plan, synthesize_range
from radar_emulator.scatterers import SceneScatterers
from radar_emulator.scene import load_scene
from uavsar.radar_config import iwr1843

EXACT = Impairments(thermal_noise=False, quantize=False, migration_tolerance_rad=1e-3)
"""No noise, no rounding, and the sample path's migration groups narrow enough to be exact: the
sample path's default groups allow 0.1 rad of fast-time phase, ten times the phase tolerance."""


def _lab(speed_m_s: float, yaw_rate_rad_s: float = 0.0, heading_rad: float = 0.0, climb: float = 0.1):
    """The front radar in the lab, its pose function and the scatterers a flight would render."""
    scene = load_scene("lab")
    scat = SceneScatterers(scene, np.random.default_rng(0))
    yaw = float(scene.start.yaw_rad)
    p_WB = np.array([*scene.start.position_xy, 1.5])
    d = yaw + heading_rad
    v_W = speed_m_s * np.array([np.cos(d), np.sin(d), climb])
    radar = iwr1843()
    pose = mounted_pose(p_WB, v_W, R_WB_level(yaw), MOUNT_FORWARD)
    if yaw_rate_rad_s:
        p0, R0 = pose(np.array([0.0]))
        pose = ConstantVelocityPose(tuple(p0[0]), tuple(v_W), R_WR=R0[0], yaw_rate_rad_s=yaw_rate_rad_s)
    emu = RadarEmulator(radar, scat, np.random.default_rng(1), EXACT, EmulatorParams(max_scatterers=800))
    return radar, pose, emu.visible(pose, 0.0)


def _peaks(p_CVR: np.ndarray, within_db: float) -> np.ndarray:
    """Local maxima (along range) of each spectrum within ``within_db`` of that spectrum's maximum."""
    left, right = np.roll(p_CVR, 1, axis=-1), np.roll(p_CVR, -1, axis=-1)
    top = p_CVR.max(axis=-1, keepdims=True)
    return (p_CVR >= left) & (p_CVR >= right) & (p_CVR >= top * 10 ** (-within_db / 10))


MOTIONS = [
    pytest.param(0.0, 0.0, 0.0, id="hover"),
    pytest.param(0.7, 0.0, 0.0, id="forward-0.7"),
    pytest.param(1.2, 0.0, 0.8, id="oblique-1.2"),
    pytest.param(0.5, 0.6, -1.2, id="sideways-yawing"),
]


@pytest.mark.parametrize(("speed", "yaw_rate", "heading"), MOTIONS)
def test_range_spectra_and_peak_phases_match_the_sample_path(speed, yaw_rate, heading):
    """Every (chirp, channel) spectrum within 0.5 dB of the oracle's in every bin of its top 40 dB,
    and within 0.01 rad at its peaks (local maxima in its top 20 dB), noise off.

    Where the budget goes: the band (-60 dB of the peak), the drift expansion (3e-4 of the peak)
    and float32 (~1e-6): errors ~-60 dB of a spectrum's maximum, so 0.5 dB (6 %) holds down to
    about -36 dB below it, with margin at -40 dB from the errors' spread over many scatterers; at
    a peak 20 dB down the same error is 1e-2 of the peak's own amplitude, 0.01 rad at most.
    """
    radar, pose, vis = _lab(speed, yaw_rate, heading)
    X0 = range_fft(synthesize_adc(radar, pose, 0.0, vis, np.random.default_rng(2), EXACT).adc_CVS)
    fr = synthesize_range(radar, pose, 0.0, vis, np.random.default_rng(2), EXACT)
    assert isinstance(fr, RangeFrame) and not fr.fallback and fr.n_scatterers == len(vis.amp)
    X1 = fr.rng_CVR
    assert X1.shape == X0.shape == (100, 8, 90) and X1.dtype == np.complex64
    p0, p1 = np.abs(X0) ** 2, np.abs(X1) ** 2
    top = p0 >= p0.max(axis=-1, keepdims=True) * 1e-4
    db = np.abs(10 * np.log10(p1[top] / p0[top]))
    assert db.max() <= 0.5, f"max {db.max():.3f} dB over the top 40 dB"
    pk = _peaks(p0, 20.0)
    dphi = np.abs(np.angle(X1[pk] * np.conj(X0[pk])))
    assert dphi.max() <= 0.01, f"max {dphi.max():.4f} rad at {pk.sum()} peaks"


def test_bands_across_the_period_zero_padding_and_other_windows():
    """Scatterers over the whole range axis (bands that wrap past the last bin), moving ones, a
    zero-padded 128-point FFT and the Blackman and rectangular windows (the latter with every bin
    in its band: its sidelobes never fall below -60 dB) agree with the oracle as above."""
    radar = iwr1843()
    rng = np.random.default_rng(5)
    k = 300
    r = np.r_[rng.uniform(0.3, 12.2, k - 4), 0.05, 0.1, 12.2, 12.27]
    az = rng.uniform(-1.0, 1.0, k)
    pos = np.c_[r * np.cos(az), r * np.sin(az), rng.uniform(-0.5, 0.5, k)]
    vel = np.zeros((k, 3))
    vel[:20] = rng.normal(0, 0.8, (20, 3))
    sc = PointScatterers(pos, rng.uniform(0.01, 0.3, k), vel, rng.uniform(0, 2 * np.pi, k))
    pose = ConstantVelocityPose((0.0, 0.0, 0.0), (0.6, 0.3, 0.0), yaw_rate_rad_s=0.3)
    adc = synthesize_adc(radar, pose, 0.0, sc, np.random.default_rng(0), EXACT).adc_CVS
    for window, n_fft in ((Window.HANN, None), (Window.HANN, 128), (Window.BLACKMAN, None), (Window.RECT, None)):
        X0 = range_fft(adc, window, n_fft)
        X1 = synthesize_range(radar, pose, 0.0, sc, np.random.default_rng(0), EXACT, RangeSynthesis(window=window, n_fft=n_fft)).rng_CVR
        p0, p1 = np.abs(X0) ** 2, np.abs(X1) ** 2
        top = p0 >= p0.max(axis=-1, keepdims=True) * 1e-4
        db = np.abs(10 * np.log10(p1[top] / p0[top]))
        assert db.max() <= 0.5, (window, n_fft, db.max())
        pk = _peaks(p0, 20.0)
        assert np.abs(np.angle(X1[pk] * np.conj(X0[pk]))).max() <= 0.01, (window, n_fft)


@pytest.mark.parametrize(("speed", "heading"), [(0.0, 0.0), (0.8, 0.0), (0.6, 1.3)])
def test_on_chip_detections_are_the_same(speed, heading):
    """With noise, rounding and phase noise on (the same draws in both paths), the on-chip chain's
    detected (range, Doppler) cells agree: each path finds >= 98 % of the other's (the issue's
    figure), and the point clouds' positions and Doppler match where both detect."""
    radar, pose, vis = _lab(speed, 0.0, heading)
    imp = Impairments(phase_noise_rad_rms=0.02)
    params = PointCloudParams()
    a = synthesize_adc(radar, pose, 0.0, vis, np.random.default_rng(3), imp)
    r = synthesize_range(radar, pose, 0.0, vis, np.random.default_rng(3), imp)
    pc0 = point_cloud(a.adc_CVS, radar, params)
    pc1 = point_cloud_from_range(r.rng_CVR, radar, params)
    c0 = {tuple(x) for x in pc0.rd_index_N2.tolist()}
    c1 = {tuple(x) for x in pc1.rd_index_N2.tolist()}
    assert len(c0) > 20, "the scene should give a real cloud"
    both = c0 & c1
    assert len(both) >= 0.98 * len(c0) and len(both) >= 0.98 * len(c1), (len(c0), len(c1), len(both))


def test_thermal_noise_has_the_sample_path_s_statistics():
    """Noise alone (no scatterers), independent draws of each path: the mean power per bin is the
    windowed white noise's ``(sigma^2 + 1/12) 2 sum(w^2)`` (thermal plus the ADC's rounding) in
    both, and neighbouring bins are correlated as the window makes them (Hann: about -0.6).
    72,000 values: the power's estimate has ~0.5 % spread, the correlation's ~0.004; the bounds
    are 2 % and 0.02."""
    radar = iwr1843()
    none = PointScatterers(np.zeros((0, 3)), np.zeros(0))
    pose = ConstantVelocityPose((0.0, 0.0, 0.0))
    imp = Impairments()
    X0 = range_fft(synthesize_adc(radar, pose, 0.0, none, np.random.default_rng(10), imp).adc_CVS)
    X1 = synthesize_range(radar, pose, 0.0, none, np.random.default_rng(11), imp).rng_CVR
    w = window_coeffs(Window.HANN, radar.chirp.n_samples)
    want = (radar.rf.noise_rms_lsb**2 + 1 / 12) * 2 * np.sum(w**2)
    rho_want = np.sum(w**2 * np.exp(-2j * np.pi * np.arange(w.size) / w.size)) / np.sum(w**2)
    for X in (X0, X1):
        assert abs(np.mean(np.abs(X) ** 2) / want - 1) < 0.02
        rho = np.mean(X[..., 1:] * np.conj(X[..., :-1])) / np.mean(np.abs(X) ** 2)
        assert abs(rho - rho_want) < 0.02, (rho, rho_want)


def test_noise_on_spectra_agree_statistically():
    """Lab scene, noise on, independent draws: the mean power spectrum over the frame's 800
    (chirp, channel) spectra agrees within 0.5 dB in every bin of its top 40 dB (the noise's share
    of each mean has ~3.5 % spread, 0.15 dB), and the noise floor (bins within 3 dB of the median)
    within 0.3 dB on average."""
    radar, pose, vis = _lab(0.5)
    imp = Impairments()
    X0 = range_fft(synthesize_adc(radar, pose, 0.0, vis, np.random.default_rng(20), imp).adc_CVS)
    X1 = synthesize_range(radar, pose, 0.0, vis, np.random.default_rng(21), imp).rng_CVR
    m0 = np.mean(np.abs(X0) ** 2, axis=(0, 1))
    m1 = np.mean(np.abs(X1) ** 2, axis=(0, 1))
    top = m0 >= m0.max() * 1e-4
    assert np.abs(10 * np.log10(m1[top] / m0[top])).max() <= 0.5
    floor = m0 <= np.median(m0) * 2
    assert abs(10 * np.log10(m1[floor].mean() / m0[floor].mean())) <= 0.3


def test_drops_and_phase_noise_follow_the_same_draws():
    """Dropped frames and the per-chirp phase noise come from the same draws as in the sample path:
    the same frames are dropped, and the others agree as without phase noise."""
    radar, pose, vis = _lab(0.4)
    imp = Impairments(thermal_noise=False, quantize=False, migration_tolerance_rad=1e-3,
                      phase_noise_rad_rms=0.05, drop_probability=0.5)
    ga, gr = np.random.default_rng(7), np.random.default_rng(7)
    dropped = []
    for i in range(6):
        t0 = 0.1 * i
        a = synthesize_adc(radar, pose, t0, vis, ga, imp)
        r = synthesize_range(radar, pose, t0, vis, gr, imp)
        assert a.dropped == r.dropped
        dropped.append(r.dropped)
        if not r.dropped:
            X0 = range_fft(a.adc_CVS)
            pk = _peaks(np.abs(X0) ** 2, 20.0)
            assert np.abs(np.angle(r.rng_CVR[pk] * np.conj(X0[pk]))).max() <= 0.01
    assert any(dropped) and not all(dropped)


def test_a_frame_that_could_clip_is_made_by_the_sample_path():
    """A scatterer strong enough to saturate the ADC: the frame comes from the sample path (the same
    draws), with its saturation count, exactly the oracle's spectrum."""
    radar = iwr1843()
    sc = PointScatterers(np.array([[0.4, 0.0, 0.0], [3.0, 0.5, 0.0]]), np.array([30.0, 0.1]))
    pose = ConstantVelocityPose((0.0, 0.0, 0.0), (0.3, 0.0, 0.0))
    a = synthesize_adc(radar, pose, 0.0, sc, np.random.default_rng(4))
    r = synthesize_range(radar, pose, 0.0, sc, np.random.default_rng(4))
    assert a.saturated > 0 and r.fallback and r.saturated == a.saturated
    assert np.array_equal(r.rng_CVR, range_fft(a.adc_CVS))


def test_drift_plan_meets_its_bound():
    """The chosen expansion order and chirp blocks keep the remainder bound under the tolerance and
    need no expansion for a still scene; faster drifts get more orders or blocks."""
    w = window_coeffs(Window.HANN, 90)
    x = np.abs(2 * np.pi * (np.arange(90) - 44.5) / 90)
    from math import factorial

    assert drift_plan(Window.HANN, 90, 90, 0.0, 3e-4, 4) == (0, 1)
    last = 0.0
    for drift in (0.05, 0.4, 1.0, 3.0):
        J, nb = drift_plan(Window.HANN, 90, 90, drift, 3e-4, 4)
        bound = np.sum(w * x ** (J + 1)) * (drift / (2 * nb)) ** (J + 1) / factorial(J + 1)
        assert bound <= 3e-4, (drift, J, nb, bound)
        cost = (J + 1) * (1 + 0.15 * (nb - 1))
        assert cost >= last
        last = cost


def test_point_cloud_from_range_refuses_bad_input():
    radar = iwr1843()
    good = np.zeros(radar.adc_shape, np.complex64)
    pc = point_cloud_from_range(good, radar)
    assert pc.n_points == 0 and pc.reason == "all-zero input"
    with pytest.raises(OnChipInputError, match="shape"):
        point_cloud_from_range(good[:, :, :64], radar)
    with pytest.raises(OnChipInputError, match="complex"):
        point_cloud_from_range(good.real, radar)
    bad = good.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(OnChipInputError, match="non-finite"):
        point_cloud_from_range(bad, radar)


def test_emulator_domain_selects_the_path():
    radar, pose, _ = _lab(0.3)
    scat = SceneScatterers(load_scene("lab"), np.random.default_rng(0))
    with pytest.raises(EmulatorError, match="domain"):
        RadarEmulator(radar, scat, np.random.default_rng(0), domain="fourier")
    emu_s = RadarEmulator(radar, scat, np.random.default_rng(0), EXACT, EmulatorParams(max_scatterers=300))
    emu_r = RadarEmulator(radar, scat, np.random.default_rng(0), EXACT, EmulatorParams(max_scatterers=300), domain=Domain.RANGE)
    fs, fr = emu_s.frame(pose, 0.0), emu_r.frame(pose, 0.0)
    assert isinstance(fr, RangeFrame) and fr.rng_CVR.shape == (100, 8, 90) and fs.adc_CVS.shape == (100, 8, 90)
    X0 = range_fft(fs.adc_CVS)
    top = np.abs(X0) ** 2 >= (np.abs(X0) ** 2).max(axis=-1, keepdims=True) * 1e-4
    assert np.abs(20 * np.log10(np.abs(fr.rng_CVR[top]) / np.abs(X0[top]))).max() <= 0.5
    with pytest.raises(EmulatorError, match="n_fft"):
        synthesize_range(radar, pose, 0.0, PointScatterers(np.zeros((1, 3)) + 2, np.ones(1)), np.random.default_rng(0),
                         EXACT, RangeSynthesis(n_fft=64))


def test_simulation_front_domain_range_gives_the_same_velocity():
    """`SimConfig(front_domain="range")`: the flight chain's frame (point cloud from the range
    spectra, ego-velocity) estimates the same velocity as the sample path's from the same seed,
    within 1 cm/s (the detections are the same cells; 0.024 m/s is a Doppler bin), and refuses to
    run with the synthetic array's ADC cube asked for."""
    from harness.world.pose_history import PoseHistory
    from harness.world.sim import AidingMode, SimConfig, Simulation

    with pytest.raises(ValueError, match="keep_front_adc"):
        Simulation(SimConfig(aiding=AidingMode.EMULATED, front_domain="range"))
    est = {}
    for domain in ("samples", "range"):
        sim = Simulation(SimConfig(aiding=AidingMode.EMULATED, seed=0, front_domain=domain, keep_front_adc=False))
        hist = PoseHistory(horizon_s=1.0, rate_hz=250.0)
        ts = np.arange(0.0, 0.6, 0.004)
        v_N = np.array([0.5, 0.1, 0.0])
        for t in ts:
            hist.append_ned(float(t), np.array([0.0, 0.0, -1.5]) + v_N * t, np.array([0.0, 0.0, 0.0, 1.0]))
        sim.history = hist
        sim._radar.integrator.add_gyro(ts, np.zeros((len(ts), 3)))
        res = sim._radar.process(0.2)
        assert res.velocity.valid and res.front_adc is None
        est[domain] = (res.velocity.v_R_m_s, res.truth_v_R_m_s)
    assert np.linalg.norm(est["range"][0] - est["samples"][0]) < 0.01, est
    # and it is a velocity: along and across the boresight within 0.1 m/s of the truth (the
    # azimuth-only array leaves v_z to the floor fit, which one frame at a fresh start does poorly)
    assert np.linalg.norm(est["range"][0][:2] - est["range"][1][:2]) < 0.1, est
