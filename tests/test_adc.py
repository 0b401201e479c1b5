"""FMCW ADC synthesis: truth in the loop against slow, obvious per-element formulas."""

from __future__ import annotations

import numpy as np
import pytest

from radar_emulator.adc import (
    IDEAL,
    AdcFrame,
    ConstantVelocityPose,
    EmulatorError,
    Impairments,
    PointScatterers,
    synthesize_adc,
)
from uavsar.radar_config import C_M_S, iwr1843, iwr6843_ods


def oracle_phase(radar, pose, t0_s, target_W, target_vel_W=(0.0, 0.0, 0.0)):
    """Slow reference: carrier phase 2 pi f_a (d_tx + d_rx) / c of every (loop, TX, RX), one loop each,
    for a target at ``target_W`` at ``t0_s`` moving at ``target_vel_W``."""
    f_a = radar.chirp.start_freq_hz + radar.chirp.slope_hz_per_s * radar.chirp.adc_start_time_s
    times = t0_s + radar.chirp_times_s()
    C, T = times.shape
    out = np.zeros((C, T * radar.array.n_rx))
    for c in range(C):
        for t in range(T):
            p, R = pose(np.array([times[c, t]]))
            target = np.asarray(target_W, float) + np.asarray(target_vel_W, float) * (times[c, t] - t0_s)
            tx = p[0] + R[0] @ radar.array.tx_pos_m[t]
            for r in range(radar.array.n_rx):
                rx = p[0] + R[0] @ radar.array.rx_pos_m[r]
                path = np.linalg.norm(target - tx) + np.linalg.norm(target - rx)
                out[c, t * radar.array.n_rx + r] = 2 * np.pi * f_a * path / C_M_S
    return out


def wrap(x):
    return np.angle(np.exp(1j * x))


@pytest.mark.parametrize("make", [iwr1843, iwr6843_ods])
def test_phase_history_matches_analytic_over_half_a_second(make, rng):
    """Across a 0.5 s window (5 frames) the carrier phase of every element equals 4 pi R / lambda.

    Tolerance 0.01 rad: the fixed-point RX-path step is accurate to ~1e-6 m at 2 m (~2e-3 rad) and
    float32 phases carry ~1e-5 rad; 0.01 rad is 1/600 of a cycle, 6 um of path at 77 GHz.
    """
    radar = make()
    target = np.array([2.0, 0.7, -0.3]) if radar.name == "IWR1843" else np.array([0.3, -0.2, -1.5])
    R_WR = np.eye(3) if radar.name == "IWR1843" else np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0.0]])
    pose = ConstantVelocityPose((0.0, 0.0, 0.0), (0.05, 0.5, 0.02), R_WR=R_WR)
    sc = PointScatterers(target[None, :], np.array([1.0]))
    for frame in range(5):
        t0 = frame * radar.frame.frame_period_s
        got = synthesize_adc(radar, pose, t0, sc, rng, IDEAL).adc_CVS
        want = oracle_phase(radar, pose, t0, target)
        err = wrap(np.angle(got[:, :, 0]) - want)
        assert np.max(np.abs(err)) < 0.01, f"frame {frame}: max phase error {np.max(np.abs(err)):.4f} rad"


CASES = {  # (radar offset in the world [m], radar velocity, yaw rate [rad/s], target in the radar frame, target velocity)
    "walker": ((0.0, 0.0, 0.0), (0.3, 0.5, -0.1), 0.0, (1.2, 0.4, 0.1), (-1.1, 0.9, 0.0)),
    "close": ((0.0, 0.0, 0.0), (0.0, 0.5, 0.0), 0.0, (0.5, -0.2, 0.05), (0.0, 0.0, 0.0)),
    "yawing": ((0.0, 0.0, 0.0), (0.1, 0.3, 0.0), 0.8, (3.0, -1.0, 0.2), (0.0, 0.0, 0.0)),
    "far_from_origin": ((120.0, -80.0, 3.0), (0.2, 0.5, 0.0), 0.2, (6.0, 2.0, -0.5), (0.4, 0.0, 0.0)),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("make", [iwr1843, iwr6843_ods])
def test_carrier_phase_of_moving_targets_turning_radars_and_far_coordinates(make, case, rng):
    """The carrier phase of every (loop, TX, RX) against the per-element oracle for what the
    straight test above leaves out: a target walking at 1.4 m/s, one at 0.5 m, a radar yawing at
    0.8 rad/s, a scene 140 m from the origin. Tolerance 2e-3 rad: the RX fixed-point step errs by
    ``D_r (|delta| / 2 d)^2``, ~1e-7 m at 0.5 m (2e-4 rad at 77 GHz), and float32 holds the path
    excursions to ~1e-4 rad; measured 1.2e-4 rad at most (the close target)."""
    radar = make()
    off, v, yaw_rate, target_R, tv = CASES[case]
    R_WR = np.eye(3) if radar.name == "IWR1843" else np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0.0]])
    pose = ConstantVelocityPose(off, v, R_WR=R_WR, yaw_rate_rad_s=yaw_rate)
    target = np.asarray(off) + R_WR @ np.asarray(target_R)
    sc = PointScatterers(target[None, :], np.array([1.0]), np.asarray(tv, float)[None, :])
    t0 = 0.3
    got = synthesize_adc(radar, pose, t0, sc, rng, IDEAL).adc_CVS
    err = wrap(np.angle(got[:, :, 0]) - oracle_phase(radar, pose, t0, target, tv))
    assert np.max(np.abs(err)) < 2e-3, f"{case}: max phase error {np.max(np.abs(err)):.4f} rad"


def test_fast_time_phase_is_the_beat_tone(rng):
    """Within a chirp the phase advances at 2 S R / c (+ Doppler): the range FFT finds the range."""
    radar = iwr1843()
    r_true = 4.321
    sc = PointScatterers(np.array([[r_true, 0.0, 0.0]]), np.array([1.0]))
    adc = synthesize_adc(radar, ConstantVelocityPose((0, 0, 0)), 0.0, sc, rng, IDEAL).adc_CVS
    ph = np.unwrap(np.angle(adc[0, 0]))
    slope_cycles_per_sample = np.polyfit(np.arange(ph.size), ph, 1)[0] / (2 * np.pi)
    r_est = slope_cycles_per_sample * radar.chirp.sample_rate_hz * C_M_S / (2 * radar.chirp.slope_hz_per_s)
    # TX-RX offsets shift the mean path by < 1 cm; the fit itself is exact for a pure tone
    assert abs(r_est - r_true) < 0.01


def test_point_target_range_and_velocity_within_a_cell(rng):
    radar = iwr1843()
    v_radial = -0.4  # radar flies towards the target at 0.4 m/s
    sc = PointScatterers(np.array([[6.0, 0.0, 0.0]]), np.array([1.0]))
    adc = synthesize_adc(radar, ConstantVelocityPose((0, 0, 0), (0.4, 0, 0)), 0.0, sc, rng).adc_CVS
    rd = np.fft.fftshift(np.fft.fft(np.fft.fft(adc[:, 0, :], axis=-1), axis=0), axes=0)
    i, j = np.unravel_index(np.argmax(np.abs(rd)), rd.shape)
    assert abs(radar.range_axis_m()[j] - 6.0) <= radar.chirp.range_resolution_m
    assert abs(radar.velocity_axis_m_s()[i] - v_radial) <= radar.velocity_resolution_m_s


def test_azimuth_of_a_moving_target_through_tdm(rng):
    """The 8-element virtual array's phase slope gives the target's azimuth (far field)."""
    radar = iwr1843()
    az = np.deg2rad(20.0)
    tgt = 8.0 * np.array([np.cos(az), np.sin(az), 0.0])
    sc = PointScatterers(tgt[None], np.array([1.0]))
    adc = synthesize_adc(radar, ConstantVelocityPose((0, 0, 0)), 0.0, sc, rng, IDEAL).adc_CVS
    y = radar.array.virtual_pos_m[:, 1]
    ph = np.unwrap(np.angle(adc[0, :, 0]))
    # path shortens by u.p_v: phase = const - 2 pi sin(az) y / lambda
    slope = np.polyfit(y, ph, 1)[0]
    az_est = np.arcsin(-slope * radar.wavelength_m / (2 * np.pi))
    assert abs(np.rad2deg(az_est) - 20.0) < 0.5


def test_moving_scatterer_has_its_own_doppler(rng):
    radar = iwr1843()
    sc = PointScatterers(np.array([[5.0, 0.0, 0.0]]), np.array([1.0]), vel_W=np.array([[0.8, 0.0, 0.0]]))
    adc = synthesize_adc(radar, ConstantVelocityPose((0, 0, 0)), 0.0, sc, rng, IDEAL).adc_CVS
    rd = np.fft.fftshift(np.fft.fft(np.fft.fft(adc[:, 0, :], axis=-1), axis=0), axes=0)
    i, _ = np.unravel_index(np.argmax(np.abs(rd)), rd.shape)
    assert abs(radar.velocity_axis_m_s()[i] - 0.8) <= radar.velocity_resolution_m_s


def test_thermal_noise_level_and_quantisation(rng):
    radar = iwr1843()
    empty = PointScatterers(np.zeros((0, 3)), np.zeros(0))
    frame = synthesize_adc(radar, ConstantVelocityPose((0, 0, 0)), 0.0, empty, rng)
    adc = frame.adc_CVS
    assert adc.shape == radar.adc_shape and adc.dtype == np.complex64
    assert np.all(adc.real == np.rint(adc.real))
    # rms per I/Q equals the configured receiver noise (72,000 samples: 1 % is > 3 sigma)
    assert abs(np.std(adc.real) - radar.rf.noise_rms_lsb) / radar.rf.noise_rms_lsb < 0.02


def test_saturation_is_counted_and_clipped(rng):
    radar = iwr6843_ods()
    sc = PointScatterers(np.array([[0.3, 0.0, 0.0]]), np.array([1e4]))
    frame = synthesize_adc(radar, ConstantVelocityPose((0, 0, 0)), 0.0, sc, rng)
    assert frame.saturated > 0
    assert frame.adc_CVS.real.max() <= 32767 and frame.adc_CVS.real.min() >= -32768


def test_snr_follows_the_radar_equation(rng):
    """A 1 m^2 target at 5 m and at 10 m: the tone power falls by 12 dB (R^-4)."""
    radar = iwr1843()
    powers = []
    for r in (5.0, 10.0):
        sc = PointScatterers(np.array([[r, 0.0, 0.0]]), np.array([1.0]))
        adc = synthesize_adc(radar, ConstantVelocityPose((0, 0, 0)), 0.0, sc, rng, IDEAL).adc_CVS
        powers.append(np.mean(np.abs(adc) ** 2))
    assert abs(10 * np.log10(powers[0] / powers[1]) - 12.04) < 0.1


def test_bad_input_is_a_clear_error(rng):
    radar = iwr1843()
    sc = PointScatterers(np.array([[5.0, 0.0, 0.0]]), np.array([1.0]))

    def nan_pose(t):
        p, R = ConstantVelocityPose((0, 0, 0))(t)
        p = p.copy()
        p[10] = np.nan
        return p, R

    with pytest.raises(EmulatorError, match="not finite"):
        synthesize_adc(radar, nan_pose, 0.0, sc, rng)
    with pytest.raises(EmulatorError, match="finite"):
        synthesize_adc(radar, ConstantVelocityPose((0, 0, 0)), 0.0, PointScatterers(np.array([[np.nan, 0, 0]]), np.array([1.0])), rng)
    with pytest.raises(EmulatorError, match="disagree"):
        synthesize_adc(radar, ConstantVelocityPose((0, 0, 0)), 0.0, PointScatterers(np.zeros((2, 3)), np.ones(3)), rng)
    with pytest.raises(EmulatorError):
        Impairments(drop_probability=2.0)


def test_dropped_frames(rng):
    radar = iwr1843()
    sc = PointScatterers(np.array([[5.0, 0.0, 0.0]]), np.array([1.0]))
    frame = synthesize_adc(radar, ConstantVelocityPose((0, 0, 0)), 0.0, sc, rng, Impairments(drop_probability=1.0))
    assert isinstance(frame, AdcFrame) and frame.dropped and frame.adc_CVS is None


def test_floor_multipath_ghost_at_twice_the_range(rng):
    radar = iwr6843_ods()
    R_WR = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0.0]])  # boresight down
    sc = PointScatterers(np.array([[0.0, 0.0, 0.0]]), np.array([1.0]))
    pose = ConstantVelocityPose((0, 0, 1.2), R_WR=R_WR)
    adc = synthesize_adc(radar, pose, 0.0, sc, rng, Impairments(thermal_noise=False, quantize=False, multipath_gain_db=-6)).adc_CVS
    spec = np.abs(np.fft.fft(adc[0, 0], 4 * radar.chirp.n_samples))
    rng_axis = radar.range_axis_m(4 * radar.chirp.n_samples)
    near = spec[np.abs(rng_axis - 1.2) < 0.1].max()
    far = spec[np.abs(rng_axis - 2.4) < 0.1].max()
    floor = np.median(spec)
    assert near > far > 10 * floor


def test_doppler_spectrum_of_a_migrating_scatterer_has_no_block_edges(rng):
    """A scatterer receding fast enough to migrate in range: its Doppler spectrum is one clean line.

    The velocity sits on a Doppler bin, so with a Hann window over the loops an ideal line leaks
    nothing beyond +-1 bin; a phase or beat-frequency step between chirp blocks (grouping done in
    slow time instead of by range rate) would put spurs at -20 to -30 dB. Other scatterers with
    spread range rates force several range-rate groups. -40 dB beyond +-3 bins leaves room for the
    physical spread from the range migration itself (a few cm over the frame, < 0.01 of a cycle of
    beat phase change per chirp).
    """
    radar = iwr1843()
    v_axis = radar.velocity_axis_m_s()
    v_t = float(v_axis[np.argmin(np.abs(v_axis - 0.7 * v_axis.max()))])
    pos = np.array([[5.0, 0.0, 0.0], [9.0, 1.0, 0.0], [2.5, -0.5, 0.0]])
    vel = np.array([[v_t, 0.0, 0.0], [-2.0, 0.5, 0.0], [1.0, 0.0, 0.3]])
    sc = PointScatterers(pos, np.array([1.0, 0.3, 0.05]), vel_W=vel)
    adc = synthesize_adc(radar, ConstantVelocityPose((0, 0, 0)), 0.0, sc, rng, IDEAL).adc_CVS
    C, _, S = adc.shape
    rp = np.fft.fft(adc[:, 0, :] * np.hanning(S)[None, :], axis=-1)
    j = int(np.argmin(np.abs(radar.range_axis_m() - 5.0)))
    dop = np.abs(np.fft.fft(rp[:, j] * np.hanning(C)))
    i = int(np.argmax(dop))
    off = np.abs(((np.arange(C) - i + C // 2) % C) - C // 2)
    side_db = 20 * np.log10(dop[off > 3].max() / dop[i])
    assert side_db < -40.0, f"Doppler sidelobe {side_db:.1f} dB beyond +-3 bins"
