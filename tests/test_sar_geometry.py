"""Synthetic-array geometry: element positions from per-frame velocities, and bad windows."""

from __future__ import annotations

import numpy as np
import pytest

from harness.bench.imaging import emulate_window
from uavsar.radar_config import iwr1843
from uavsar.sar.beamformers import range_compress
from uavsar.sar.geometry import build_aperture, wavenumber_two_way_rad_m
from uavsar.sar.reasons import RejectReason, WindowRejectedError


@pytest.fixture(scope="module")
def radar():
    return iwr1843()


def zeros_window(radar, n=5):
    return [np.zeros(radar.adc_shape, dtype=np.complex64) for _ in range(n)], 0.1 * np.arange(n)


def test_element_positions_match_a_per_element_integration(radar):
    """Every (frame, loop, TX, RX) sits at a_f + v_f t_ct + (p_tx + p_rx)/2, a_f integrated frame by frame.

    Exact arithmetic on both sides: tolerance 1e-12 m (float64 rounding).
    """
    frames, t0 = zeros_window(radar)
    v = np.array([[0.01, 0.30, 0.0], [0.02, 0.32, -0.01], [0.0, 0.35, 0.0], [-0.01, 0.33, 0.01], [0.0, 0.31, 0.0]])
    ap = build_aperture(radar, frames, t0, v)
    arr = radar.array
    t_ct = radar.chirp_times_s()
    want = np.zeros((5, radar.frame.n_loops, arr.n_tx, arr.n_rx, 3))
    a = np.zeros(3)
    for f in range(5):
        for c in range(radar.frame.n_loops):
            for t in range(arr.n_tx):
                for r in range(arr.n_rx):
                    want[f, c, t, r] = a + v[f] * t_ct[c, t] + 0.5 * (arr.tx_pos_m[t] + arr.rx_pos_m[r])
        if f < 4:
            a = a + v[f] * (t0[f + 1] - t0[f])
    want = want.reshape(-1, 3)
    np.testing.assert_allclose(ap.q_N3 + ap.origin_R, want, atol=1e-12)
    np.testing.assert_allclose(ap.origin_R, want.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(ap.q_N3.mean(axis=0), 0.0, atol=1e-12)


def test_aperture_length_is_motion_plus_the_physical_array(radar):
    """0.3 m/s from the first to the last chirp (0.4 s + 79.6 ms) plus the 7 lambda/4 phase-centre span."""
    frames, t0 = zeros_window(radar)
    ap = build_aperture(radar, frames, t0, np.tile([0.0, 0.3, 0.0], (5, 1)))
    t_ct = radar.chirp_times_s()
    motion = 0.3 * (0.4 + t_ct.max() - t_ct.min())
    # the TX2 channels fire 400 us later, so the array span adds to the motion span
    span = (radar.array.virtual_pos_m[:, 1].max() - radar.array.virtual_pos_m[:, 1].min()) / 2
    assert ap.aperture_length_m == pytest.approx(motion + span, abs=1e-9)
    assert 0.14 < ap.aperture_length_m < 0.16


def test_carrier_phase_of_every_element_is_kappa_times_range(radar, rng):
    """Truth in the loop: after the centred range FFT, element i's phase at the target bin is
    kappa |s - q_i| (mod 2 pi), for all 4000 elements of a 0.5 s pass.

    Tolerance 0.15 rad: the emulator evaluates the beat tone at block-mean delays (3 mm of motion
    per block at 0.3 m/s: 0.07 rad at mid-window) plus intra-chirp Doppler (0.02 rad); the
    bistatic-to-monostatic step is below 1e-3 rad at 4 m.
    """
    tgt = np.array([4.0, 1.2, 0.1])
    win = emulate_window(radar, tgt, rng, v_R_m_s=(0.02, 0.4, 0.0))
    ap = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)
    y = range_compress(ap.x_NS, radar, n_fft=8 * 90)
    R = np.linalg.norm(ap.target_in_image_frame(tgt) - ap.q_N3, axis=1)
    k = int(np.argmax(np.abs(y).sum(axis=0)))
    err = np.angle(y[:, k] * np.exp(-1j * wavenumber_two_way_rad_m(radar) * R))
    assert np.max(np.abs(err - np.angle(np.mean(np.exp(1j * err))))) < 0.15


def test_accepts_adc_frame_objects(radar, rng):
    win = emulate_window(radar, np.array([3.0, 0.0, 0.0]), rng)

    class Frame:  # a fake AdcFrame-like holder, only the attribute matters
        def __init__(self, cube):
            self.adc_CVS = cube

    ap = build_aperture(radar, [Frame(c) for c in win.frames], win.t0_s, win.v_true_FR_m_s)
    assert ap.n_elements == 5 * 100 * 8


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda fr, t, v: (fr[:2] + [None] + fr[3:], t, v), RejectReason.DROPPED_FRAME),
        (lambda fr, t, v: (fr[:1] + [fr[1][:99]] + fr[2:], t, v), RejectReason.CHIRP_COUNT_MISMATCH),
        (lambda fr, t, v: (fr[:1] + [fr[1][:, :4]] + fr[2:], t, v), RejectReason.SHAPE_MISMATCH),
        (lambda fr, t, v: (fr[:1] + [fr[1][0]] + fr[2:], t, v), RejectReason.SHAPE_MISMATCH),
        (lambda fr, t, v: (fr[:4], t, v), RejectReason.WRONG_FRAME_COUNT),
        (lambda fr, t, v: (fr, t[:4], v), RejectReason.WRONG_FRAME_COUNT),
        (lambda fr, t, v: (fr, t, v[:4]), RejectReason.WRONG_FRAME_COUNT),
        (lambda fr, t, v: (fr, t, np.where(np.arange(5)[:, None] == 2, np.nan, v)), RejectReason.NON_FINITE_VELOCITY),
        (lambda fr, t, v: (fr, np.array([0, 0.1, 0.3, 0.4, 0.5]), v), RejectReason.FRAME_GAP),
        (lambda fr, t, v: (fr, t[::-1], v), RejectReason.FRAME_GAP),
        (lambda fr, t, v: (fr, np.array([0, 0.1, np.nan, 0.3, 0.4]), v), RejectReason.NON_FINITE_TIME),
    ],
)
def test_bad_windows_are_rejected_with_their_reason(radar, mutate, reason):
    frames, t0 = zeros_window(radar)
    v = np.tile([0.0, 0.4, 0.0], (5, 1))
    fr, t, vv = mutate(frames, t0, v)
    with pytest.raises(WindowRejectedError) as info:
        build_aperture(radar, fr, t, vv)
    assert info.value.reason is reason
    assert reason.value in str(info.value)


def test_nan_samples_are_rejected(radar):
    frames, t0 = zeros_window(radar)
    frames[3] = frames[3].copy()
    frames[3][5, 2, 7] = np.nan
    with pytest.raises(WindowRejectedError, match="frame 3") as info:
        build_aperture(radar, frames, t0, np.tile([0.0, 0.4, 0.0], (5, 1)))
    assert info.value.reason is RejectReason.NON_FINITE_ADC
