"""On-chip chain: truth in the loop with a slow, obvious point-target synthesiser (test helper).

Resolution cells from the presets (``uavsar.radar_config``):
- IWR1843: range bin c / (2 B) = 0.137 m (B = 25 MHz/us * 43.9 us = 1.10 GHz), v_max = 1.22 m/s,
  velocity bin 2 v_max / 100 = 0.0243 m/s; 8-element lambda/2 ULA, angle FFT of 64 points:
  one FFT bin is 2/64 = 0.031 in u_y = sin(az) cos(el) (the Rayleigh cell is 2/8 = 0.25).
- IWR6843-ODS: range bin 0.0625 m (B = 2.4 GHz), d_max = 3.94 m, v_max = 1.65 m/s, velocity bin
  0.033 m/s; 4 x 4 lambda/2 grid (minus a 2 x 2 corner), angle FFT 64 (az) x 32 (el): bins of
  0.031 in u_y and 0.0625 in u_z.
"""

from __future__ import annotations


import numpy as np
import pytest

from radar_emulator.onchip import (
    CfarKind,
    CfarParams,
    OnChipInputError,
    PointCloudParams,
    Window,
    cfar_2d,
    cfar_alpha,
    doppler_fft,
    point_cloud,
    range_fft,
    tdm_phase_compensation,
    virtual_grid,
    window_coeffs,
)
from uavsar.radar_config import C_M_S, RadarConfig, iwr1843, iwr6843_ods


def oracle_point_targets_adc_CVS(
    radar: RadarConfig,
    targets: list[tuple[float, float, float, float, float]],
    noise_rms_lsb: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """TEST HELPER (oracle), deliberately slow and obvious: point targets -> ADC cube (C, V, S).

    ``targets``: (range_m, az_rad, el_rad, radial_velocity_m_s, amplitude_lsb). Per chirp (loop c,
    TX slot tx) starting at ``t_c = chirp_times_s()[c, tx]`` the target sits at ``R = R0 + v t_c``;
    the beat tone is ``2 S R / c``; the carrier phase ``4 pi R / lambda``; the virtual channel adds
    the far-field phase ``-2 pi u . (p_tx + p_rx) / lambda`` (radar_config's AntennaArray sign).
    """
    n_c, n_v, n_s = radar.adc_shape
    lam = radar.wavelength_m
    t_chirp = radar.chirp_times_s()
    t_fast = radar.sample_times_s()
    p_v = radar.array.virtual_pos_m
    n_rx = radar.array.n_rx
    adc = np.zeros(radar.adc_shape, dtype=np.complex128)
    for r0, az, el, vel, amp in targets:
        u = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        for c in range(n_c):
            for v in range(n_v):
                tx = v // n_rx
                r = r0 + vel * t_chirp[c, tx]
                f_b = 2.0 * radar.chirp.slope_hz_per_s * r / C_M_S
                phase = 2 * np.pi * f_b * t_fast + 4 * np.pi * r / lam - 2 * np.pi * (u @ p_v[v]) / lam
                adc[c, v, :] += amp * np.exp(1j * phase)
    noise = noise_rms_lsb * (rng.standard_normal(adc.shape) + 1j * rng.standard_normal(adc.shape))
    return (adc + noise).astype(np.complex64)


def _match(pc, radar, r0, az, el, vel):
    """Detection nearest the truth in (range, velocity) cells; returns errors."""
    det = pc.detections_N5
    rng_m = np.linalg.norm(det[:, :3], axis=1)
    cells = np.hypot((rng_m - r0) / radar.chirp.range_bin_m, (det[:, 3] - vel) / radar.velocity_resolution_m_s)
    d = det[np.argmin(cells)]
    u = d[:3] / np.linalg.norm(d[:3])
    u_true = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return np.linalg.norm(d[:3]) - r0, d[3] - vel, u - u_true


IWR_TARGETS = [(3.0, np.deg2rad(20.0), 0.0, 0.5, 30.0), (6.2, np.deg2rad(-35.0), 0.0, -0.8, 30.0), (9.1, 0.0, 0.0, 0.0, 30.0)]


@pytest.mark.parametrize("window", [Window.HANN, Window.BLACKMAN])
def test_iwr1843_targets_recovered_within_one_cell(rng, window):
    radar = iwr1843()
    adc = oracle_point_targets_adc_CVS(radar, IWR_TARGETS, 4.0, rng)
    pc = point_cloud(adc, radar, PointCloudParams(range_window=window, doppler_window=window))
    assert pc.n_points >= len(IWR_TARGETS)
    for r0, az, el, vel, _ in IWR_TARGETS:
        dr, dv, du = _match(pc, radar, r0, az, el, vel)
        # one cell: range bin 0.137 m, velocity bin 0.024 m/s; the target is between bins, so the
        # peak bin is within half a cell plus the 4 cm it moves during the 80 ms frame.
        assert abs(dr) <= radar.chirp.range_bin_m
        assert abs(dv) <= radar.velocity_resolution_m_s
        # u_y within one 64-point angle-FFT bin (2/64): the peak bin is within half a bin of truth.
        assert abs(du[1]) <= 2 / 64
        assert du[2] == 0.0  # no elevation aperture on this preset: z = 0
    # SNR: a = 30 LSB over sigma = 4*sqrt(2) LSB, coherent gain of 100 x 90 x 8 samples
    # gives >> 30 dB; the strongest detection must be one of the targets and well above CFAR.
    assert pc.detections_N5[0, 4] > 30.0


ODS_TARGETS = [(1.5, np.deg2rad(25.0), np.deg2rad(-15.0), 0.4, 40.0), (2.6, np.deg2rad(-30.0), np.deg2rad(20.0), -0.6, 40.0)]


def test_ods_azimuth_and_elevation_recovered(rng):
    radar = iwr6843_ods()
    adc = oracle_point_targets_adc_CVS(radar, ODS_TARGETS, 4.0, rng)
    pc = point_cloud(adc, radar)
    for r0, az, el, vel, _ in ODS_TARGETS:
        dr, dv, du = _match(pc, radar, r0, az, el, vel)
        assert abs(dr) <= radar.chirp.range_bin_m  # 0.0625 m
        assert abs(dv) <= radar.velocity_resolution_m_s  # 0.033 m/s
        assert abs(du[1]) <= 2 / 64  # one azimuth FFT bin
        assert abs(du[2]) <= 2 / 32  # one elevation FFT bin


def test_virtual_grid_from_geometry():
    ods = iwr6843_ods()
    g = virtual_grid(ods.array, ods.wavelength_m)
    assert g.shape == (4, 4) and g.has_elevation
    filled = np.zeros(g.shape, bool)
    filled[g.index_V2[:, 0], g.index_V2[:, 1]] = True
    assert filled.sum() == 12 and not filled[:2, 2:].any()  # the empty 2 x 2 corner
    g18 = virtual_grid(iwr1843().array, iwr1843().wavelength_m)
    assert g18.shape == (8, 1) and not g18.has_elevation


def test_tdm_compensation_fixes_angle_of_moving_target(rng):
    radar = iwr1843()
    # v = 0.9 m/s is Doppler bin k = 37 of 100: TX2's channels carry an extra 2 pi 37 / 200 = 67 deg.
    target = [(5.0, 0.0, 0.0, 0.9, 30.0)]
    adc = oracle_point_targets_adc_CVS(radar, target, 4.0, rng)
    good = _match(point_cloud(adc, radar), radar, 5.0, 0.0, 0.0, 0.9)[2]
    bad = _match(point_cloud(adc, radar, PointCloudParams(tdm_compensation=False)), radar, 5.0, 0.0, 0.0, 0.9)[2]
    assert abs(good[1]) <= 1 / 64  # within half an FFT bin once compensated
    # uncompensated, the 67 deg step between the two array halves pulls the peak 2 FFT bins off
    assert abs(bad[1]) >= 1.9 / 64


def test_tdm_phase_compensation_formula():
    x = np.ones((1, 8), np.complex64)
    out = tdm_phase_compensation(x, np.array([25.0]), n_tx=2, n_doppler=100)
    np.testing.assert_allclose(np.angle(out[0, 4:]), -2 * np.pi * 25 / 200, atol=1e-6)
    np.testing.assert_allclose(np.angle(out[0, :4]), 0.0, atol=1e-7)


def test_doppler_sign_receding_is_positive(rng):
    radar = iwr1843()
    adc = oracle_point_targets_adc_CVS(radar, [(4.0, 0.0, 0.0, 0.6, 30.0)], 0.0, rng)
    rd = doppler_fft(range_fft(adc))
    d, _, r = np.unravel_index(np.argmax(np.abs(rd)), rd.shape)
    assert radar.velocity_axis_m_s(rd.shape[0])[d] == pytest.approx(0.6, abs=radar.velocity_resolution_m_s)
    assert radar.range_axis_m(rd.shape[2])[r] == pytest.approx(4.0, abs=radar.chirp.range_bin_m)


def test_window_unit_coherent_gain():
    for w in Window:
        assert window_coeffs(w, 90).sum() == pytest.approx(1.0)
    assert Window.HANNING is Window.HANN


@pytest.mark.parametrize("kind", [CfarKind.CA, CfarKind.OS])
def test_cfar_false_alarm_rate_on_noise(rng, kind):
    """On white noise with RECT windows the (R, D) cells are independent Gamma(V) powers, the model
    the threshold is solved for, so the false-alarm rate must match the design (Poisson count of
    ~90 expected over 9 frames of 100 x 100 cells: +-3 sigma is +-30 %, allow x0.6 .. x1.5)."""
    shape = (100, 8, 100)
    params = CfarParams(kind=kind, guard_cells=(2, 2), train_cells=(4, 4), pfa=1e-3)
    n_fa, n_cells = 0, 0
    for _ in range(9):
        noise = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(np.complex64)
        rd = doppler_fft(range_fft(noise, Window.RECT), Window.RECT)
        p_RD = np.mean(np.abs(rd) ** 2, axis=1).T
        res = cfar_2d(p_RD, params, n_looks=8)
        n_fa += int(res.mask_RD.sum())
        n_cells += res.mask_RD.size
    rate = n_fa / n_cells
    assert 0.6e-3 < rate < 1.5e-3, rate
    # and the noise estimate is unbiased: median SNR of noise cells near 10 log10 of the Gamma(8) median
    assert abs(np.median(res.snr_db_RD)) < 0.5


def test_cfar_alpha_closed_forms():
    n, pfa = 40, 1e-4
    # CA, one look: alpha = N (P_fa^(-1/N) - 1)
    assert cfar_alpha(CfarKind.CA, n, pfa, 1) == pytest.approx(n * (pfa ** (-1 / n) - 1), rel=1e-6)
    # OS, one look (Rohling): P_fa = prod_{i<k} (N - i) / (N - i + alpha)
    k = 30
    alpha = cfar_alpha(CfarKind.OS, n, pfa, 1, k)
    i = np.arange(k)
    assert np.prod((n - i) / (n - i + alpha)) == pytest.approx(pfa, rel=1e-4)


def test_bad_input():
    radar = iwr1843()
    good = np.zeros(radar.adc_shape, np.complex64)
    with pytest.raises(OnChipInputError, match="shape"):
        point_cloud(good[:, :4], radar)
    with pytest.raises(OnChipInputError, match="complex"):
        point_cloud(good.real, radar)
    bad = good.copy()
    bad[3, 2, 1] = np.nan
    with pytest.raises(OnChipInputError, match="non-finite"):
        point_cloud(bad, radar)
    empty = point_cloud(good, radar)
    assert empty.n_points == 0 and empty.detections_N5.shape == (0, 5) and empty.reason == "all-zero input"
    with pytest.raises(OnChipInputError, match="n_fft"):
        range_fft(good, n_fft=10)


def test_noise_only_frame_gives_few_points(rng):
    radar = iwr1843()
    adc = oracle_point_targets_adc_CVS(radar, [], 4.0, rng)
    pc = point_cloud(adc, radar)
    # design P_fa 1e-5 over 9000 cells: ~0.1 expected (window-correlated cells raise it a little)
    assert pc.n_points <= 3


def test_doppler_peak_grouping_keeps_one_doppler_cell_per_range_lobe(rng):
    """A strong target's Doppler main lobe spreads over neighbouring Doppler cells; without grouping
    they are detections a bin off the target's Doppler, at the same range. ``PeakGrouping.DOPPLER``
    keeps only the Doppler peak of each range bin (within half a bin of the truth), and the range
    lobe (several range bins) stays."""
    from radar_emulator.onchip import PeakGrouping

    radar = iwr1843()
    r0, vel = 3.0, 0.31
    adc = oracle_point_targets_adc_CVS(radar, [(r0, np.deg2rad(10.0), 0.0, vel, 300.0)], 4.0, rng)
    res = radar.velocity_resolution_m_s

    def near(det):
        det = det[np.abs(np.linalg.norm(det[:, :3], axis=1) - r0) < 3 * radar.chirp.range_bin_m]
        return np.round(np.linalg.norm(det[:, :3], axis=1) / radar.chirp.range_bin_m).astype(int), det[:, 3]

    bins, dop = near(point_cloud(adc, radar, PointCloudParams()).detections_N5)
    assert np.any(np.abs(dop - vel) > 0.75 * res)  # main-lobe neighbours, without grouping
    assert any(np.unique(dop[bins == b]).size > 1 for b in np.unique(bins))
    bins, dop = near(point_cloud(adc, radar, PointCloudParams(peak_grouping=PeakGrouping.DOPPLER)).detections_N5)
    assert np.unique(bins).size >= 2  # the range lobe is not grouped
    assert all(np.unique(dop[bins == b]).size == 1 for b in np.unique(bins))
    assert np.all(np.abs(dop - vel) <= 0.6 * res)
