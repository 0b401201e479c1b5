"""Autofocus: truth in the loop on emulated windows with known odometry errors."""

from __future__ import annotations

import numpy as np
import pytest

from harness.bench.imaging import emulate_window, measure_backprojection, target_at
from radar_emulator.adc import IDEAL, ConstantVelocityPose, Impairments, PointScatterers
from radar_emulator.emulator import RadarEmulator
from radar_emulator.scatterers import SceneScatterers
from radar_emulator.scene import Floor, Scene
from uavsar.radar_config import iwr1843
from uavsar.sar import AutofocusConfig, AutofocusKind, AutofocusRefusal, OdometryUncertainty, build_aperture, form_image
from uavsar.sar.autofocus import AutofocusError, autofocus
from uavsar.sar.beamformers import BeamformerKind, CartesianImage

RADAR = iwr1843()
TARGETS = [(8.0, 20.0), (5.0, -10.0), (3.0, 35.0), (6.5, 0.0)]


@pytest.fixture(scope="module")
def points():
    rng = np.random.default_rng(3)
    tg = np.array([target_at(RADAR, r, a) for r, a in TARGETS])
    return emulate_window(RADAR, tg, rng, impairments=IDEAL), tg


def _angle(m) -> float:
    return float(np.rad2deg(np.arctan2(m.peak_XY_m[1], m.peak_XY_m[0])))


def _measure(ap, tgt):
    return measure_backprojection(ap, ap.target_in_image_frame(tgt), 3.0, 0.01)


def test_known_velocity_error_is_estimated(points):
    win, tg = points
    rng = np.random.default_rng(7)
    err = np.array([0.005, 0.0, 0.0]) + rng.normal(0.0, 0.005, (5, 3))  # 5 mm/s x bias + 5 mm/s noise
    ap_t = build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s)
    ap_r = build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s + err)
    cfg = AutofocusConfig(odometry=OdometryUncertainty((0.005,) * 3, (0.006,) * 3))
    res = autofocus(ap_r, AutofocusKind.SHARPNESS_DOPPLER, cfg)
    assert not res.refused, res.detail
    # window-mean boresight error: the Doppler-azimuth fit on 4 targets; physical-array angles are
    # good to ~0.1-0.3 deg at 20-35 deg (13 deg beam), i.e. 0.5-1.5 mm/s at 0.3 m/s -> 2 mm/s
    assert abs(res.dv_window_R_m_s[0] + err[:, 0].mean()) < 0.002
    assert res.sharpness_gain > 1.0
    m_t, m_r, m_a = _measure(ap_t, tg[0]), _measure(ap_r, tg[0]), _measure(res.aperture, tg[0])
    # the beam is back within 10 % of the true-velocity beam (0.70 deg) and the peak within 0.3 deg
    # (the target; 0.3 deg is under half the beam) of where the true velocity puts it
    assert abs(m_a.hpbw_deg / m_t.hpbw_deg - 1.0) < 0.10
    assert abs(_angle(m_a) - _angle(m_t)) < 0.3
    assert abs(_angle(m_a) - _angle(m_t)) < abs(_angle(m_r) - _angle(m_t))


def test_frame_deviations_restore_focus(points):
    """Sharpness alone (no Doppler): zero-mean per-frame errors, 10 mm/s; the beam is restored."""
    win, tg = points
    err = np.random.default_rng(11).normal(0.0, 0.01, (5, 3))
    err -= err.mean(axis=0)
    ap_t = build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s)
    ap_r = build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s + err)
    res = autofocus(ap_r, AutofocusKind.SHARPNESS, AutofocusConfig(odometry=OdometryUncertainty((0.01,) * 3)))
    assert not res.refused, res.detail
    assert np.allclose(res.dv_window_R_m_s, 0.0, atol=1e-9)  # the gauge: the window mean is the odometry's
    m_t, m_a = _measure(ap_t, tg[0]), _measure(res.aperture, tg[0])
    assert abs(m_a.hpbw_deg / m_t.hpbw_deg - 1.0) < 0.10
    assert abs(_angle(m_a) - _angle(m_t)) < 0.3


def test_empty_room_leaves_velocity_unchanged():
    """Floor only, nothing standing: no strong scatterer, the odometry's velocity is kept, and why."""
    rng = np.random.default_rng(0)
    scene = Scene(name="empty", floor=Floor())
    emu = RadarEmulator(RADAR, SceneScatterers(scene, rng), rng, Impairments())
    pose = ConstantVelocityPose((0.0, -0.075, 1.5), (0.0, 0.3, 0.0))
    t0 = RADAR.frame.frame_period_s * np.arange(5)
    frames = [emu.frame(pose, float(t)).adc_CVS for t in t0]
    v = np.tile([0.0, 0.3, 0.0], (5, 1)) + rng.normal(0, 0.005, (5, 3))
    ap = build_aperture(RADAR, frames, t0, v)
    res = autofocus(ap, AutofocusKind.SHARPNESS_DOPPLER)
    assert res.refused and res.reason is AutofocusRefusal.NO_STRONG_SCATTERER
    assert "no scatterer" in res.detail
    np.testing.assert_array_equal(res.v_refined_FR_m_s, v)
    assert res.aperture is ap


def test_walking_person_does_not_defocus_static_scene():
    """A bright scatterer walking at 1 m/s among static targets: the static target stays focused."""
    rng = np.random.default_rng(5)
    static = np.array([target_at(RADAR, r, a) for r, a in TARGETS])
    walker = np.array([[4.0, 0.5, 0.0], [4.0, 0.55, 0.3], [4.05, 0.5, -0.3]])  # a person's torso, head, legs
    sc = PointScatterers(
        np.vstack([static, walker]), np.r_[np.ones(len(static)), np.full(len(walker), 3.0)],
        np.vstack([np.zeros_like(static), np.tile([0.0, -1.0, 0.0], (len(walker), 1))]),
    )
    win = emulate_window(RADAR, None, rng, scatterers=sc, impairments=IDEAL)
    err = np.random.default_rng(2).normal(0.0, 0.005, (5, 3))
    ap_t = build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s)
    ap_r = build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s + err)
    cfg = AutofocusConfig(odometry=OdometryUncertainty((0.005,) * 3, (0.006,) * 3))
    res = autofocus(ap_r, AutofocusKind.SHARPNESS_DOPPLER, cfg)
    m_t, m_r, m_a = _measure(ap_t, static[0]), _measure(ap_r, static[0]), _measure(res.aperture, static[0])
    # not dragged out of focus: beam within 20 % of the truth's, no worse than the raw window's peak
    assert abs(m_a.hpbw_deg / m_t.hpbw_deg - 1.0) < 0.20
    assert abs(_angle(m_a) - _angle(m_t)) <= max(0.3, abs(_angle(m_r) - _angle(m_t)))


def test_refusal_beyond_odometry_uncertainty(points):
    win, _ = points
    err = np.random.default_rng(1).normal(0.0, 0.01, (5, 3))
    ap_r = build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s + err)
    cfg = AutofocusConfig(odometry=OdometryUncertainty((1e-4,) * 3, (1e-4,) * 3), prior_weight=0.0)
    res = autofocus(ap_r, AutofocusKind.SHARPNESS, cfg)
    assert res.refused and res.reason is AutofocusRefusal.BEYOND_ODOMETRY_UNCERTAINTY
    assert "sigma" in res.detail
    np.testing.assert_array_equal(res.v_refined_FR_m_s, ap_r.v_FR_m_s)
    assert np.all(res.phase_F_rad == 0)


def test_form_image_pipeline(points):
    win, _ = points
    ap = build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s)
    out = form_image(ap, BeamformerKind.BACKPROJECTION, autofocus=AutofocusKind.NONE)
    assert isinstance(out.image, CartesianImage) and out.autofocus.aperture is ap and not out.autofocus.refused
    out2 = form_image(ap, BeamformerKind.BACKPROJECTION, autofocus="sharpness")
    assert out2.autofocus.kind is AutofocusKind.SHARPNESS
    assert set(out2.autofocus.summary()) >= {"refused", "reason", "dv_window_R_m_s", "phase_F_rad", "sharpness_gain"}


def test_bad_config_is_named():
    with pytest.raises(AutofocusError, match="frame_sigma_m_s"):
        OdometryUncertainty((0.0, 0.01, 0.01))
    with pytest.raises(AutofocusError):
        AutofocusConfig(loops_per_block=0)
    with pytest.raises(AutofocusError, match="covariance"):
        OdometryUncertainty.from_covariance(np.eye(2))


def test_refined_aperture_matches_a_full_rebuild(points):
    """`refined_aperture` (geometry rebuilt, samples taken over and phase-rotated) equals building the
    window from the frames again and rotating frame f by exp(j phi_f) (float32 rounding: 1e-6)."""
    from uavsar.sar.autofocus import frames_of, refined_aperture

    win, _ = points
    ap = build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s)
    v1 = win.v_true_FR_m_s + np.array([0.004, -0.002, 0.0])
    phi = np.array([0.0, 0.5, -1.0, 2.0, 0.3])
    got = refined_aperture(ap, v1, phi)
    full = build_aperture(RADAR, frames_of(ap), ap.t0_s, v1)
    np.testing.assert_allclose(got.q_N3, full.q_N3, atol=1e-12)
    np.testing.assert_allclose(got.tx_N3, full.tx_N3, atol=1e-12)
    rot = np.repeat(np.exp(1j * phi), ap.n_loops * ap.n_virtual)[:, None]
    np.testing.assert_allclose(got.x_NS, full.x_NS * rot, atol=1e-6 * np.abs(full.x_NS).max())
    assert refined_aperture(ap, v1).x_NS is ap.x_NS  # no phases: the samples are shared, not copied


def test_autofocus_keeps_close_pairs_apart():
    """Issue #23: pairs 2 and 4 deg apart at 3 m (3 and 6 synthetic beams) and a lone boresight
    target, 5 mm/s odometry noise + 2 % bias, 3 draws. The autofocus must not merge pairs: at least
    as many resolved as with the raw odometry and at most one fewer than with the true velocity
    (measured at seed 0 over 6 draws: true 12/12, raw 10/12, autofocus 11/12; before the grouped cuts
    the issue measured 3/6 against 4/6 raw); the lone target's azimuth error median <= 0.2 deg."""
    from harness.bench.autofocus import bench_pairs, pairs_window

    ss = np.random.SeedSequence(0).spawn(2)
    win, tg = pairs_window(RADAR, np.random.default_rng(ss[0]))
    out = bench_pairs(win, tg, np.random.default_rng(ss[1]), 0.005, 3, AutofocusKind.SHARPNESS_DOPPLER)
    assert out["resolved_true_velocity"] == out["n_pairs"] == 6
    assert out["resolved_autofocus"] >= out["resolved_raw"]
    assert out["resolved_autofocus"] >= out["resolved_true_velocity"] - 1
    assert out["single_azimuth_error_deg_autofocus"]["median"] <= 0.2 < out["single_azimuth_error_deg_raw"]["median"]
