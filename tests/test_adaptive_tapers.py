"""Tapers and the adaptive (MVDR) beamformers: truth in the loop on emulated point targets (#23)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from harness.bench.imaging import emulate_window, hpbw_deg, pair_resolved, pslr_db, target_at, weak_target_found
from radar_emulator.adc import Impairments
from uavsar.radar_config import iwr1843
from uavsar.sar.beamformers import (
    AngleGrid,
    Backprojection,
    BeamformerError,
    BeamformerKind,
    Capon,
    DelayAndSum,
    RobustCapon,
    make_beamformer,
    physical_array_image,
)
from uavsar.sar.geometry import build_aperture, wavenumber_two_way_rad_m
from uavsar.sar.tapers import (
    NO_WEIGHTING,
    ApertureWeighting,
    Taper,
    TaperError,
    element_weights_N,
    taper_efficiency,
    taper_values,
    weighted_aperture,
)

RADAR = iwr1843()
KAPPA = wavenumber_two_way_rad_m(RADAR)
HPBW_SYN_DEG = 0.67  # two-way synthetic beam, 5 frames at 0.3 m/s (tests/test_beamformers.py)


def _aperture(targets, amp=None, seed=1, impairments=None):
    win = emulate_window(RADAR, np.atleast_2d(targets), np.random.default_rng(seed), amp=amp,
                         impairments=impairments or Impairments())
    return build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s)


def _bp_cut(ap, r_m, angles_deg):
    a = np.deg2rad(angles_deg)
    return np.abs(Backprojection(range_upsample=8).at_points(ap, np.stack([r_m * np.cos(a), r_m * np.sin(a), 0 * a], -1)))


@pytest.fixture(scope="module")
def boresight():
    tgt = target_at(RADAR, 10.0, 0.0)
    win = emulate_window(RADAR, tgt, np.random.default_rng(0))
    return build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s)


def _das_cut(ap, weighting):
    g = AngleGrid.around(0.037, 8.0, 0.01)  # +-8 deg: the frame-gap lobes at 3.7 deg included
    m = np.abs(DelayAndSum(angles=g, n_fft=720, weighting=weighting)(ap).img_RA)
    return m[int(np.argmax(m.max(axis=1)))], g.angles_deg


def test_taylor_and_hamming_are_the_textbook_windows():
    n = 64
    x_mid = (np.arange(n) + 0.5) / n
    np.testing.assert_allclose(taper_values(Taper.TAYLOR, x_mid, taylor_nbar=5, taylor_sll_db=35.0),
                               scipy.signal.windows.taylor(n, 5, 35.0), atol=1e-12)
    np.testing.assert_allclose(taper_values(Taper.HAMMING, np.arange(n) / (n - 1)), np.hamming(n), atol=1e-12)
    with pytest.raises(TaperError, match="nbar"):
        ApertureWeighting(Taper.TAYLOR, taylor_nbar=2, taylor_sll_db=60.0)


def test_default_weighting_leaves_the_beamformers_unchanged(boresight):
    """The defaults are the identity (flights image as before): no weighting object changes the
    samples, and an explicit all-ones weighting gives the same image to float32 rounding."""
    assert DelayAndSum().weighting == NO_WEIGHTING and Backprojection().weighting == NO_WEIGHTING
    assert weighted_aperture(boresight, NO_WEIGHTING) is boresight
    ones = ApertureWeighting(Taper.RECT, Taper.RECT, equalise_density=False)
    assert ones.is_identity
    eq = ApertureWeighting(Taper.RECT, Taper.RECT, equalise_density=True)  # not the identity: density only
    w = element_weights_N(boresight, eq)
    assert w.mean() == pytest.approx(1.0) and w.std() > 0.1


def test_density_equalised_tapers_bring_the_peak_sidelobe_below_minus_25_db(boresight):
    """Untapered: the 5-frame array's sidelobes and the frame-gap lobes at 3.7 deg, -11 to -12 dB.
    A taper on the elements as they are leaves the gap modulation (PSL still above -16 dB); with
    the density equalised Hamming and Taylor (35 dB, nbar 5) reach < -25 dB (measured -34.6 and
    -32.3). Width cost against the untapered 0.666 deg: Hamming 1.47x, Taylor 1.34x (filled-aperture
    theory 1.47x and 1.35x) within 10 %; SNR cost under 3 dB."""
    m0, a = _das_cut(boresight, NO_WEIGHTING)
    psl0, hp0 = pslr_db(m0), hpbw_deg(m0, a)
    assert -13.0 < psl0 < -10.0 and hp0 == pytest.approx(HPBW_SYN_DEG, rel=0.05)
    raw = _das_cut(boresight, ApertureWeighting(Taper.HAMMING, equalise_density=False))[0]
    assert pslr_db(raw) > -16.0
    for taper, ratio in [(Taper.HAMMING, 1.47), (Taper.TAYLOR, 1.34)]:
        wt = ApertureWeighting(taper, equalise_density=True)
        m, _ = _das_cut(boresight, wt)
        assert pslr_db(m) < -25.0
        assert hpbw_deg(m, a) / hp0 == pytest.approx(ratio, rel=0.10)
        assert 10 * np.log10(taper_efficiency(element_weights_N(boresight, wt))) > -3.0
        assert m.max() == pytest.approx(m0.max(), rel=0.05)  # mean-1 weights: a unit target keeps its peak


def test_channel_taper_on_the_physical_array(boresight):
    """8 virtual channels: rect -13 dB first sidelobe; Hamming below -25 dB, beam 1.3-1.6x wider."""
    g = AngleGrid.around(0.0, 60.0, 0.05)
    frame = boresight.x_NS.reshape(5, 100, 8, 90)[2]
    cut = {}
    for t in (Taper.RECT, Taper.HAMMING):
        img = np.abs(physical_array_image(RADAR, frame, g, channel_taper=t).img_RA)
        cut[t] = img[int(np.argmax(img.max(axis=1)))]
    assert -14.5 < pslr_db(cut[Taper.RECT]) < -12.0
    assert pslr_db(cut[Taper.HAMMING]) < -25.0
    assert 1.3 < hpbw_deg(cut[Taper.HAMMING], g.angles_deg) / hpbw_deg(cut[Taper.RECT], g.angles_deg) < 1.6


def test_mvdr_resolves_a_half_degree_pair_that_das_does_not():
    """Two equal targets at 8 m, 10 and 10.5 deg (0.75 of the 0.67 deg beam), eight relative phases
    (range offsets of a fraction of a wavelength). Resolved: a peak within 0.1 deg (a fifth of the
    separation) of each, 3 dB dip. Focused DAS (backprojection) never (it merges them, or in
    anti-phase shows two peaks pushed 0.25 deg outwards); MVDR in >= 6 of 8 (measured 7: not when
    exactly in phase, the coherent case smoothing over 2 sub-arrays cannot decorrelate)."""
    ang = AngleGrid.around(10.25 + 0.0037, 2.0, 0.02)
    n_das = n_mvdr = 0
    for ph in np.arange(8) * np.pi / 4:
        ap = _aperture([target_at(RADAR, 8.0, 10.0), target_at(RADAR, 8.0 + ph / KAPPA, 10.5)])
        n_das += pair_resolved(ang.angles_deg, _bp_cut(ap, 8.0, ang.angles_deg), (10.0, 10.5), 0.1)
        y = np.abs(Capon().image(ap, np.array([8.0]), ang.angles_rad))[0]
        n_mvdr += pair_resolved(ang.angles_deg, y, (10.0, 10.5), 0.1)
    assert n_das == 0
    assert n_mvdr >= 6


def test_mvdr_finds_a_20_db_weaker_neighbour_that_das_hides():
    """A target 20 dB weaker 1.1 deg beside a strong one (on the strong one's first DAS sidelobe,
    -12 dB): DAS's strongest side peak is not the weak target at its level; MVDR's is, within
    0.15 deg and 3 dB, for four relative phases."""
    ang = AngleGrid.around(10.5 + 0.0037, 3.0, 0.02)
    for ph in np.arange(4) * np.pi / 2:
        ap = _aperture([target_at(RADAR, 8.0, 10.0), target_at(RADAR, 8.0 + ph / KAPPA, 11.1)], amp=np.array([1.0, 0.1]))
        das = _bp_cut(ap, 8.0, ang.angles_deg)
        y = np.abs(Capon().image(ap, np.array([8.0]), ang.angles_rad))[0]
        assert not weak_target_found(ang.angles_deg, das, 10.0, 11.1, -20.0, 0.15)
        assert weak_target_found(ang.angles_deg, y, 10.0, 11.1, -20.0, 0.15)


def test_robust_capon_keeps_a_target_between_grid_angles():
    """Plain MVDR at high SNR suppresses a target its look direction misses by a fraction of the
    beam (self-nulling: on a 0.25 deg grid the peak drops); the robust Capon beamformer's
    uncertainty set keeps its amplitude within 3 dB of DAS, and its peak on the right grid angle."""
    ap = _aperture(target_at(RADAR, 8.0, 10.125), amp=np.array([3.0]))
    g = AngleGrid(8.0, 0.25, 17)
    das = np.abs(Backprojection(range_upsample=8).at_points(
        ap, np.stack([8 * np.cos(g.angles_rad), 8 * np.sin(g.angles_rad), 0 * g.angles_rad], -1)))
    mv = np.abs(Capon().image(ap, np.array([8.0]), g.angles_rad))[0]
    rc = np.abs(RobustCapon().image(ap, np.array([8.0]), g.angles_rad))[0]
    assert mv.max() < 0.7 * das.max()
    assert rc.max() > 10 ** (-3 / 20) * das.max()
    assert abs(g.angles_deg[int(np.argmax(rc))] - 10.125) <= 0.125 + 1e-9


def test_mvdr_registry_and_image():
    ap = _aperture(target_at(RADAR, 6.0, -5.0))
    for kind in (BeamformerKind.MVDR, BeamformerKind.MVDR_ROBUST):
        bf = make_beamformer(kind, angles=AngleGrid(-10.0, 0.25, 41))
        img = bf(ap)
        assert img.img_RA.shape == (90, 41)
        ir, ia = np.unravel_index(int(np.argmax(np.abs(img.img_RA))), img.img_RA.shape)
        assert abs(img.range_m[ir] - 6.0) <= RADAR.chirp.max_range_m / 90
        assert abs(np.rad2deg(img.angle_rad[ia]) + 5.0) <= 0.25
    with pytest.raises(BeamformerError, match="sub-arrays"):
        Capon(subarray_frames=5)(ap)
    with pytest.raises(BeamformerError):
        Capon(loading=0.0)
    with pytest.raises(BeamformerError, match="steering_phase"):
        RobustCapon(steering_phase_sigma_rad=1.5)
