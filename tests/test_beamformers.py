"""Beamformers: truth in the loop on emulated point targets, against the per-element oracles."""

from __future__ import annotations

import numpy as np
import pytest

from harness.bench.imaging import (
    bench_near_field,
    emulate_window,
    hpbw_deg,
    measure_backprojection,
    measure_das,
    target_at,
)
from uavsar.radar_config import iwr1843
from uavsar.sar.beamformers import (
    AngleGrid,
    Backprojection,
    Beamformer,
    BeamformerError,
    BeamformerKind,
    CartesianImage,
    DelayAndSum,
    PolarImage,
    _sub_aperture_count,
    make_beamformer,
    physical_array_image,
    range_compress,
)
from uavsar.sar.geometry import build_aperture, wavenumber_two_way_rad_m
from uavsar.sar.oracle import backprojection_loop, das_loop

# Two-way synthetic beam of the 0.15 m aperture: 0.886 lambda / (2 L) = 0.65 deg (measured 0.67).
HPBW_SYN_DEG = 0.67


@pytest.fixture(scope="module")
def radar():
    return iwr1843()


def window(radar, targets, seed=7, v=(0.0, 0.3, 0.0), **kw):
    win = emulate_window(radar, targets, np.random.default_rng(seed), v_R_m_s=v, **kw)
    return build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)


def test_range_compress_unit_tone_and_centred_phase(radar):
    """A unit tone at an integer bin gives |Y| = 1 there and the phase of the middle sample."""
    S = radar.chirp.n_samples
    n = np.arange(S)
    x = np.exp(1j * (0.7 + 2 * np.pi * 17 * n / S)).astype(np.complex64)
    y = range_compress(x, radar)
    assert abs(y[17]) == pytest.approx(1.0, rel=1e-5)
    mid_phase = 0.7 + 2 * np.pi * 17 * (S - 1) / 2 / S
    assert np.angle(y[17] * np.exp(-1j * mid_phase)) == pytest.approx(0.0, abs=1e-4)
    # half-way between bins on an 8x axis: the same phase (a real kernel)
    x2 = np.exp(1j * (0.7 + 2 * np.pi * 17.5 * n / S)).astype(np.complex64)
    y2 = range_compress(x2, radar, n_fft=8 * S)
    mid2 = 0.7 + 2 * np.pi * 17.5 * (S - 1) / 2 / S
    assert np.angle(y2[140] * np.exp(-1j * mid2)) == pytest.approx(0.0, abs=1e-4)
    with pytest.raises(BeamformerError, match="90 samples"):
        range_compress(np.zeros(64), radar)


def test_das_image_shape_and_axes(radar):
    ap = window(radar, [5.0, 0.0, 0.0])
    img = DelayAndSum()(ap)
    assert isinstance(img, PolarImage)
    assert img.img_RA.shape == (90, 90)
    assert np.rad2deg(img.angle_rad[[0, -1]]) == pytest.approx([-90.0, 88.0])
    assert img.range_m[-1] == pytest.approx(89 * radar.chirp.max_range_m / 90)


def test_das_matches_the_per_element_oracle(radar):
    """Vectorised eq. (3) = the loop over elements and angles (float32 vs float64: 1e-4 of the peak)."""
    ap = window(radar, np.array([[4.0, 1.0, 0.0], [7.0, -2.5, 0.0]]))
    grid = AngleGrid(-30.0, 6.0, 11)
    got = DelayAndSum(angles=grid)(ap).img_RA
    want = das_loop(ap, grid)
    assert np.max(np.abs(got - want)) < 1e-4 * np.max(np.abs(want))


def test_factorised_backprojection_matches_exact_backprojection(radar):
    """Factorised BP vs exact bistatic per-element BP on a patch around a 2 m target.

    The sub-apertures' far-field and angle-interpolation errors (<= pi/8 edge phase, ~3 % on the
    peak) bound the difference: peak within 5 %, same peak pixel, normalised correlation > 0.99.
    """
    tgt = np.array([2.0, 0.6, 0.0])
    ap = window(radar, tgt)
    t = ap.target_in_image_frame(tgt)
    xs = t[0] + np.linspace(-0.2, 0.2, 9)
    ys = t[1] + np.linspace(-0.03, 0.03, 25)
    P = np.stack(np.meshgrid(xs, ys, indexing="ij") + (np.zeros((9, 25)),), axis=-1)
    got = Backprojection().at_points(ap, P)
    want = backprojection_loop(ap, P, range_upsample=4)
    assert np.unravel_index(np.argmax(np.abs(got)), got.shape) == np.unravel_index(np.argmax(np.abs(want)), want.shape)
    assert np.abs(got).max() == pytest.approx(np.abs(want).max(), rel=0.05)
    corr = np.abs(np.vdot(got, want)) / (np.linalg.norm(got) * np.linalg.norm(want))
    assert corr > 0.99


@pytest.mark.parametrize(
    "r_m, a_deg", [(3.0, -40.0), (5.0, -10.0), (9.0, 4.0), (6.0, 30.0), (11.0, 55.0)]
)
def test_point_targets_come_back_at_their_angle_and_range(radar, r_m, a_deg):
    """DAS (far field) and BP recover a point target's direction within a quarter of the synthetic
    beamwidth, scaled by 1/cos(angle) (the beam widens off boresight) and by the defocus of DAS
    at short range (x2 below 4 m); range within a quarter range bin (3.4 cm)."""
    tgt = target_at(radar, r_m, a_deg)
    ap = window(radar, tgt)
    truth = ap.target_in_image_frame(tgt)
    tol_deg = 0.25 * HPBW_SYN_DEG / np.cos(np.deg2rad(a_deg))
    for m, extra in [(measure_das(ap, truth, 3.0, 0.01), 2.0 if r_m < 4 else 1.0), (measure_backprojection(ap, truth, 3.0, 0.01), 1.0)]:
        ang = np.rad2deg(np.arctan2(m.peak_XY_m[1], m.peak_XY_m[0]))
        rng_m = np.hypot(*m.peak_XY_m)
        assert abs(ang - a_deg) < tol_deg * extra
        assert abs(rng_m - r_m) < radar.chirp.max_range_m / 90 / 4


def test_several_targets_in_one_das_image(radar):
    """Three targets on the paper's 90 x 90 grid (on grid angles: the 2 deg grid is coarser than
    the 0.67 deg beam, so off-grid targets scallop): each target's range row peaks within one
    angle cell of it."""
    pts = [(4.0, -30.0), (7.0, 0.0), (10.0, 24.0)]
    tg = np.stack([target_at(radar, r, a) for r, a in pts])
    ap = window(radar, tg, amp=np.array([1.0, 2.0, 4.0]))  # equalise the r^-2 fall-off roughly
    img = np.abs(DelayAndSum()(ap).img_RA)
    rbin = radar.chirp.max_range_m / 90
    for r, a in pts:
        i, j = int(round(r / rbin)), int(round((a + 90) / 2))
        rows = img[i - 1 : i + 2]
        jj = np.unravel_index(int(np.argmax(rows)), rows.shape)[1]
        assert abs(jj - j) <= 1


def test_beamwidths_physical_and_synthetic(radar):
    """Physical 8 x lambda/2 array: 0.886 * 2/8 rad = 12.7 deg (5 %); synthetic at 0.3 m/s over 0.5 s:
    <= 1.5 deg (the issue's target; two-way theory 0.65 deg) and >= 9 x narrower."""
    tgt = target_at(radar, 10.0, 0.0)
    win = emulate_window(radar, tgt, np.random.default_rng(3))
    ap = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)
    g = AngleGrid.around(0.0, 40.0, 0.05)
    phys = physical_array_image(radar, win.frames[0], g)
    ir = int(np.argmax(np.abs(phys.img_RA).max(axis=1)))
    hp_phys = hpbw_deg(phys.img_RA[ir], g.angles_deg)
    assert hp_phys == pytest.approx(np.rad2deg(0.886 * 2 / 8), rel=0.05)
    hp_syn = measure_das(ap, ap.target_in_image_frame(tgt), 2.0, 0.01).hpbw_deg
    assert hp_syn <= 1.5
    assert hp_syn == pytest.approx(np.rad2deg(0.886 * radar.wavelength_m / (2 * ap.aperture_length_m)), rel=0.08)
    assert hp_phys / hp_syn >= 9.0


def test_backprojection_beats_far_field_das_in_the_near_field(radar):
    """At 1.5 m the far-field steering defocuses (edge phase error ~6 rad): BP's cross-range width
    must be measurably narrower (< 0.6 x); at 8 m both are focused and BP must be no worse (2 %).
    Peak errors: BP within 1.5 cm at both ranges (half a 1.7 cm look-up step in range plus the
    5 mm measurement grid, with margin) and no worse than DAS + 5 mm."""
    nf = bench_near_field(radar, np.random.default_rng(11))
    near, far = nf["1.5m"], nf["8m"]
    assert near["backprojection_cross_range_width_m"] < 0.6 * near["das_cross_range_width_m"]
    assert far["backprojection_cross_range_width_m"] <= 1.02 * far["das_cross_range_width_m"]
    for row in (near, far):
        assert row["backprojection_peak_error_m"] < 0.015
        assert row["backprojection_peak_error_m"] <= row["das_peak_error_m"] + 0.005


def test_fast_motion_splits_frames_into_sub_apertures_and_still_focuses(radar):
    """At 0.7 m/s a frame's phase centres span 62 mm: more than one sub-aperture per frame, and a
    target at 1.5 m still comes back within 1.5 cm (as in the near-field test) with the two-way
    beamwidth of the longer aperture."""
    v = (0.0, 0.7, 0.0)
    tgt = target_at(radar, 1.5, -15.0, v)
    ap = window(radar, tgt, v=v)
    kappa = wavenumber_two_way_rad_m(radar)
    assert _sub_aperture_count(ap, np.sqrt(np.pi * 1.0 / (4 * kappa))) > 1
    truth = ap.target_in_image_frame(tgt)
    m = measure_backprojection(ap, truth, 2.0, 0.005)
    assert np.hypot(m.peak_XY_m[0] - truth[0], m.peak_XY_m[1] - truth[1]) < 0.015
    assert m.hpbw_deg < 1.15 * np.rad2deg(0.886 * radar.wavelength_m / (2 * ap.aperture_length_m)) / np.cos(np.deg2rad(15))


def test_backprojection_grid_image(radar):
    ap = window(radar, np.array([6.0, -3.0, 0.0]))
    img = Backprojection()(ap)
    assert isinstance(img, CartesianImage) and img.img_XY.shape == (123, 246)
    i, j = np.unravel_index(np.argmax(np.abs(img.img_XY)), img.img_XY.shape)
    t = ap.target_in_image_frame(np.array([6.0, -3.0, 0.0]))
    assert abs(img.grid.x_m[i] - t[0]) <= 0.1 and abs(img.grid.y_m[j] - t[1]) <= 0.1


def test_registry(radar):
    for kind in BeamformerKind:
        bf = make_beamformer(kind)
        assert isinstance(bf, Beamformer) and bf.kind is kind
    assert isinstance(make_beamformer("das_far_field", angles=AngleGrid(-10, 1, 21)), DelayAndSum)
    with pytest.raises(BeamformerError, match="unknown beamformer 'music'"):
        make_beamformer("music")
    with pytest.raises(BeamformerError):
        AngleGrid(-100.0, 1.0, 10)
    with pytest.raises(BeamformerError):
        physical_array_image(radar, np.zeros((10, 8, 90)))


def test_separable_sub_steering_matches_direct_form(radar):
    """The factorised steering (loop start x channel offset) equals the direct K x J exponentials.

    Tolerance 1e-4 on unit-modulus entries: float32 phases of up to kappa * 0.2 m ~ 600 rad carry
    ~5e-5 rad of rounding; the factorisation itself is exact for constant motion in a frame.
    """
    from uavsar.sar.beamformers import _az_phase, cexp, sub_steering_MKJ

    ap = window(radar, np.array([[5.0, 0.0, 0.0]]), v=(0.05, 0.3, 0.01))
    kappa = wavenumber_two_way_rad_m(radar)
    F, C, V = ap.n_frames, ap.n_loops, ap.n_virtual
    q = ap.q_N3.reshape(F, C * V, 3)
    rel = q - q.mean(axis=1, keepdims=True)
    th = np.arcsin(Backprojection().sine_grid())
    got = sub_steering_MKJ(rel, th, kappa, C, V)
    want = cexp(_az_phase(rel, th, kappa))
    assert got.shape == (F, th.size, C * V)
    assert np.max(np.abs(got - want)) < 1e-4
    # a geometry that does not separate (jittered elements) falls back to the direct form exactly
    jit = rel + np.random.default_rng(0).normal(0.0, 1e-4, rel.shape)
    np.testing.assert_array_equal(sub_steering_MKJ(jit, th, kappa, C, V), cexp(_az_phase(jit, th, kappa)))


def test_sine_grid_covers_the_half_plane():
    """Beams uniform in sin(theta) over [-1, 1], no coarser than sin(step) (1 deg -> 116 beams)."""
    s = Backprojection().sine_grid()
    assert s[0] == -1.0 and s[-1] == 1.0
    assert np.all(np.diff(s) <= np.sin(np.deg2rad(1.0)) + 1e-12) and s.size == 116
