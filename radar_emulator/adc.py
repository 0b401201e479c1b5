"""FMCW ADC synthesis for TDM-MIMO radars with per-chirp motion.

The IF signal of one point scatterer at bistatic delay ``tau = (d_tx + d_rx) / c`` is, for ADC
sample ``n`` at fast time ``t_n`` after the ADC window opens,

.. math::

    s_n = A \\exp\\left(j 2\\pi \\left[f_a \\tau + (S \\tau + f_D) t_n\\right] + j \\psi\\right)

with ``f_a = f_0 + S t_adc`` the carrier at the first sample, ``S`` the slope, ``f_D = 2 \\dot R f_a / c``
the Doppler shift within the chirp, and ``psi`` the scatterer's own phase. The carrier term
``f_a tau`` is evaluated *exactly* for every (chirp, TX, RX, scatterer) from the antenna positions at
that chirp's time: this is what makes Doppler and the synthetic-array phase right to a small fraction
of a wavelength. The fast-time term (beat frequency) is the scatterer's at the frame's middle plus a
linear drift over the frame (range migration), continuous from chirp to chirp; the residual video
phase ``-pi S tau^2`` (< 1e-4 cycles at 12 m) is dropped.

The cube is then a matrix product: ``adc[c, v, n] = sum_k P[c, v, k] B[k, n]`` with ``P`` the
per-chirp carrier phasors and ``B`` the beat tones, done per group of scatterers with similar
range rates so each group's drift is one (chirp, sample) phasor; no Python loop over chirps,
channels, samples or scatterers (a loop over the few range-rate groups remains).

Amplitude: the radar equation ``P_r = P_t G_t G_r lambda^2 sigma / ((4 pi)^3 d_tx^2 d_rx^2)`` against
thermal noise ``k T_0 F f_s`` per complex sample, with the receiver gain set so that noise has
``rf.noise_rms_lsb`` rms per I and Q component; then int16 quantisation with saturation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Protocol

import numpy as np

from uavsar.radar_config import C_M_S, RadarConfig

if TYPE_CHECKING:
    import torch

K_BOLTZMANN = 1.380649e-23
T0_K = 290.0


class EmulatorError(ValueError):
    """Bad input to the emulator (non-finite poses, wrong shapes, impossible settings)."""


class PoseFn(Protocol):
    def __call__(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Radar pose at times ``t_s`` (N,): ``p_WR_W`` (N, 3) [m] and ``R_WR`` (N, 3, 3)."""
        ...


@dataclass(frozen=True)
class ConstantVelocityPose:
    """Radar moving with constant world velocity and fixed orientation: ``p(t) = p0 + v (t - t_ref)``."""

    p0_W: tuple[float, float, float]
    v_W_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    R_WR: np.ndarray | None = None
    t_ref_s: float = 0.0
    yaw_rate_rad_s: float = 0.0
    """Rotation about world z at this rate (z-up), applied on top of ``R_WR``."""

    def __call__(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t_s, dtype=float).reshape(-1) - self.t_ref_s
        p = np.asarray(self.p0_W, float)[None, :] + t[:, None] * np.asarray(self.v_W_m_s, float)[None, :]
        R0 = np.eye(3) if self.R_WR is None else np.asarray(self.R_WR, float)
        if self.yaw_rate_rad_s == 0.0:
            return p, np.broadcast_to(R0, (t.size, 3, 3))
        a = self.yaw_rate_rad_s * t
        ca, sa = np.cos(a), np.sin(a)
        Rz = np.zeros((t.size, 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = ca, -sa, sa, ca, 1.0
        return p, Rz @ R0


@dataclass(frozen=True)
class Impairments:
    """Optional non-idealities of the emulated radar.

    ``phase_noise_rad_rms``: per-chirp common phase jitter (LO phase noise, integrated) [rad rms].
    ``multipath_gain_db``: strength of double-bounce ghosts via the floor (radar -> floor -> vehicle
    -> floor -> radar, seen by the down radar at twice the altitude) [dB relative to the direct path].
    ``drop_probability``: chance that a frame is lost (the frame comes back with ``adc_CVS = None``).
    """

    thermal_noise: bool = True
    quantize: bool = True
    phase_noise_rad_rms: float = 0.0
    multipath_gain_db: float | None = None
    drop_probability: float = 0.0
    migration_tolerance_rad: float = 0.1
    """Largest fast-time phase error allowed in modelling each scatterer's range migration."""

    def __post_init__(self) -> None:
        if self.phase_noise_rad_rms < 0 or not np.isfinite(self.phase_noise_rad_rms):
            raise EmulatorError(f"phase_noise_rad_rms must be >= 0, got {self.phase_noise_rad_rms}")
        if not 0.0 <= self.drop_probability <= 1.0:
            raise EmulatorError(f"drop_probability must be in [0, 1], got {self.drop_probability}")
        if not self.migration_tolerance_rad > 0:
            raise EmulatorError(f"migration_tolerance_rad must be > 0, got {self.migration_tolerance_rad}")


IDEAL = Impairments(thermal_noise=False, quantize=False)
"""No noise, no quantisation: the analytic signal, for truth-in-the-loop tests."""


@dataclass(frozen=True)
class PointScatterers:
    """Point scatterers for one frame: position at ``t_ref_s`` and constant velocity, world frame.

    ``amp`` is ``sqrt(RCS)`` [m] as seen from the radar; ``phase_rad`` the scatterer's own phase.
    Anything with these attributes (e.g. ``radar_emulator.scatterers.Scatterers``) is accepted.
    """

    pos_W: np.ndarray
    amp: np.ndarray
    vel_W: np.ndarray | None = None
    phase_rad: np.ndarray | None = None


@dataclass(frozen=True)
class AdcFrame:
    """One emulated frame: the cube ``adc_CVS`` (None when the frame was dropped) and its facts."""

    radar: str
    t0_s: float
    adc_CVS: np.ndarray | None
    n_scatterers: int
    saturated: int
    dropped: bool = False


def _gain_pattern_lin(radar: RadarConfig, u_R: np.ndarray) -> np.ndarray:
    """One-way power gain (linear) for unit directions ``u_R`` (..., 3) in the radar frame.

    Gaussian main lobe in dB: ``G = G_0 - 12 (az / theta_az)^2 - 12 (el / theta_el)^2`` with the
    full -3 dB beamwidths ``theta``; nothing behind the radar.
    """
    arr = radar.array
    az = np.arctan2(u_R[..., 1], u_R[..., 0])
    el = np.arcsin(np.clip(u_R[..., 2], -1.0, 1.0))
    g_db = arr.gain_dbi - 12.0 * (np.rad2deg(az) / arr.az_beamwidth_deg) ** 2 - 12.0 * (
        np.rad2deg(el) / arr.el_beamwidth_deg
    ) ** 2
    return np.where(u_R[..., 0] > 0, 10.0 ** (g_db / 10.0), 0.0)


def _as_arrays(scat) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    pos = np.asarray(scat.pos_W, dtype=float).reshape(-1, 3)
    k = pos.shape[0]
    amp = np.asarray(scat.amp, dtype=float).reshape(-1)
    vel = getattr(scat, "vel_W", None)
    vel = np.zeros((k, 3)) if vel is None else np.asarray(vel, dtype=float).reshape(-1, 3)
    ph = getattr(scat, "phase_rad", None)
    ph = np.zeros(k) if ph is None else np.asarray(ph, dtype=float).reshape(-1)
    if amp.shape[0] != k or vel.shape[0] != k or ph.shape[0] != k:
        raise EmulatorError(
            f"scatterer arrays disagree: pos {pos.shape}, amp {amp.shape}, vel {vel.shape}, phase {ph.shape}"
        )
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(amp)) and np.all(np.isfinite(vel))):
        raise EmulatorError("scatterer positions, amplitudes and velocities must be finite")
    return pos, amp, vel, ph


def signal_scale(radar: RadarConfig) -> float:
    """ADC amplitude [LSB] of a unit-power-ratio tone: ``a = sqrt(2 P_r / N_0) * noise_rms_lsb``.

    Multiply by ``sqrt(P_r)`` [sqrt(W)] to get the tone's complex amplitude in LSB.
    """
    n0_w = K_BOLTZMANN * T0_K * 10 ** (radar.rf.noise_figure_db / 10) * radar.chirp.sample_rate_hz
    return float(np.sqrt(2.0 / n0_w) * radar.rf.noise_rms_lsb)


@dataclass(frozen=True)
class FrameSetup:
    """What both synthesis paths (samples here, range bins in ``radar_emulator.range_domain``) share
    for one frame: chirp times, the radar's per-chirp poses, the scatterers (with their floor
    ghosts) and each one's amplitude [LSB] from the radar equation at the frame's mid chirp."""

    t_CT: np.ndarray
    """Absolute start of each (loop, TX) ADC window (C, T) [s]."""
    p_CT3: np.ndarray
    R_CT33: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    psi: np.ndarray
    a_K: np.ndarray
    """Tone amplitude of each scatterer (K,) float32 [LSB]."""
    f_a: float
    """Carrier at the first ADC sample [Hz]."""


def prepare_frame(radar: RadarConfig, pose_fn, t0_s: float, scatterers, rng: np.random.Generator,
                  impairments: Impairments) -> FrameSetup | None:
    """Validate a frame's inputs and set it up; None when the frame is dropped (one draw of ``rng``
    when ``drop_probability > 0``, the first draw of the frame in both paths)."""
    if not np.isfinite(t0_s):
        raise EmulatorError(f"frame time must be finite, got {t0_s}")
    if impairments.drop_probability > 0 and rng.random() < impairments.drop_probability:
        return None
    C = radar.frame.n_loops
    T = radar.array.n_tx
    t_CT = t0_s + radar.chirp_times_s()  # (C, T)
    p_N3, R_N33 = pose_fn(t_CT.reshape(-1))
    p_N3 = np.asarray(p_N3, dtype=float)
    R_N33 = np.asarray(R_N33, dtype=float)
    if p_N3.shape != (C * T, 3) or R_N33.shape[-2:] != (3, 3):
        raise EmulatorError(f"pose_fn must return (N, 3) and (N, 3, 3) for N={C * T}, got {p_N3.shape}, {R_N33.shape}")
    if not (np.all(np.isfinite(p_N3)) and np.all(np.isfinite(R_N33))):
        bad = np.flatnonzero(~np.isfinite(p_N3).all(axis=1) | ~np.isfinite(R_N33.reshape(R_N33.shape[0], -1)).all(axis=1))
        t_bad = t_CT.reshape(-1)[bad[0]] if bad.size else t0_s
        raise EmulatorError(f"{radar.name}: radar pose is not finite at t={t_bad:.6f} s")
    R_N33 = np.broadcast_to(R_N33, (C * T, 3, 3))

    pos, amp, vel, psi = _as_arrays(scatterers)
    if impairments.multipath_gain_db is not None and pos.shape[0]:
        pos, amp, vel, psi = _floor_ghosts(pos, amp, vel, psi, p_N3.mean(axis=0), impairments.multipath_gain_db)
    p_CT3 = p_N3.reshape(C, T, 3)
    R_CT33 = R_N33.reshape(C, T, 3, 3)
    # amplitude from the radar equation at the frame's mid chirp (direction in the radar frame)
    mid = C // 2
    p_mid, R_mid = p_CT3[mid, 0], R_CT33[mid, 0]
    rel = pos - p_mid
    d_mid = np.maximum(np.linalg.norm(rel, axis=1), 1e-3)
    u_R = (rel / d_mid[:, None]) @ R_mid
    g = _gain_pattern_lin(radar, u_R)
    p_t_w = 10 ** (radar.rf.tx_power_dbm / 10) * 1e-3
    lam = radar.wavelength_m
    p_r = p_t_w * g * g * lam**2 * amp**2 / ((4 * np.pi) ** 3 * d_mid**4)
    a_K = (np.sqrt(p_r) * signal_scale(radar)).astype(np.float32)
    f_a = radar.chirp.start_freq_hz + radar.chirp.slope_hz_per_s * radar.chirp.adc_start_time_s
    return FrameSetup(t_CT, p_CT3, R_CT33, pos, vel, psi, a_K, float(f_a))


def synthesize_adc(
    radar: RadarConfig,
    pose_fn: PoseFn | Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    t0_s: float,
    scatterers,
    rng: np.random.Generator,
    impairments: Impairments = Impairments(),
) -> AdcFrame:
    """Synthesise one frame's ADC cube ``adc_CVS`` (C loops, V virtual channels, S samples), complex64.

    Parameters
    ----------
    radar : the radar preset.
    pose_fn : radar pose at absolute times (N,) -> ``p_WR_W`` (N, 3), ``R_WR`` (N, 3, 3).
    t0_s : frame start [s]; chirp times follow ``radar.chirp_times_s()``.
    scatterers : ``pos_W`` (K, 3) at ``t0_s``, ``amp`` (K,) = sqrt(RCS) [m], optional ``vel_W`` (K, 3)
        and ``phase_rad`` (K,).
    rng : noise source.
    impairments : thermal noise, quantisation, phase noise, ghosts, drops.
    """
    fs = prepare_frame(radar, pose_fn, t0_s, scatterers, rng, impairments)
    if fs is None:
        return AdcFrame(radar.name, float(t0_s), None, 0, 0, dropped=True)
    C, V, S = radar.adc_shape
    T, Rn = radar.array.n_tx, radar.array.n_rx
    K = fs.pos.shape[0]
    adc = np.zeros((C, V, S), dtype=np.complex64)
    if K:
        # order the scatterers by range rate, so that _beat_tones' groups are contiguous slices
        span = fs.t_CT[-1, -1] - fs.t_CT[0, 0]
        d0 = np.linalg.norm(fs.pos - fs.p_CT3[0, 0], axis=1)
        d1 = np.linalg.norm(fs.pos + fs.vel * span - fs.p_CT3[-1, -1], axis=1)
        order = np.argsort(d1 - d0, kind="stable")
        pos, vel, psi, a_K = fs.pos[order], fs.vel[order], fs.psi[order], fs.a_K[order]
        P_3VK, path_ref_K, dpath_CTK = carrier_phasors(radar.array, fs.p_CT3, fs.R_CT33, fs.t_CT - t0_s, pos, vel,
                                                       fs.f_a / C_M_S)
        adc = _beat_tones(radar, P_3VK=P_3VK, path_ref_K=path_ref_K, dpath_CTK=dpath_CTK, t_CT=fs.t_CT, a_K=a_K, psi_K=psi,
                          f_a=fs.f_a, tol_rad=impairments.migration_tolerance_rad)

    if impairments.phase_noise_rad_rms > 0:
        jitter = rng.normal(0.0, impairments.phase_noise_rad_rms, size=(C, T))
        adc *= np.exp(1j * np.repeat(jitter, Rn, axis=1)).astype(np.complex64)[:, :, None]
    if impairments.thermal_noise:
        adc += thermal_noise(adc.shape, radar.rf.noise_rms_lsb, rng)
    saturated = 0
    if impairments.quantize:
        adc, saturated = quantize_int16(adc, radar.rf.adc_bits)
    return AdcFrame(radar.name, float(t0_s), adc, K, saturated)


def _f32(x: np.ndarray) -> torch.Tensor:
    """A float32 torch tensor on ``x``'s data (a copy only when ``x`` is not contiguous float32)."""
    import torch

    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))


def thermal_noise(shape: tuple[int, ...], sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Complex white Gaussian noise, ``sigma`` rms per I and Q, complex64 of ``shape``.

    Drawn by torch's generator seeded from ``rng`` (one draw of it per frame, so a run stays
    reproducible from its seed): 1.2 against numpy's 2.4 ms for a front-radar frame on one core here.
    """
    import torch

    gen = torch.Generator().manual_seed(int(rng.integers(2**63 - 1)))
    noise = torch.randn((*shape, 2), generator=gen).mul_(float(sigma))
    return noise.numpy().view(np.complex64)[..., 0]


def beat_model(radar: RadarConfig, path_ref_K: np.ndarray, dpath_CTK: np.ndarray, t_CT: np.ndarray,
               f_a: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Each scatterer's beat frequency as a linear drift over the frame, ``f_k(t) = f_k + fdot_k (t - t_mid)``.

    ``f_k = S path_k / c + f_D,k`` at the frame's middle ``t_mid`` (the mean chirp time), with the
    two-way path ``path_ref_K + dpath_CTK`` averaged over the chirps and the Doppler shift
    ``f_D = rate f_a / c`` from the path rate between the first and the last loop;
    ``fdot_k = S rate_k / c`` [Hz/s]. Returns ``(f_mid_K, fdot_K, t_mid)``.
    """
    C = t_CT.shape[0]
    K = path_ref_K.shape[0]
    slope = radar.chirp.slope_hz_per_s
    t_mid = float(t_CT.mean())
    path_mid = path_ref_K + dpath_CTK.mean(axis=(0, 1))
    span_s = t_CT[-1].mean() - t_CT[0].mean()
    rate = (dpath_CTK[-1].mean(axis=0) - dpath_CTK[0].mean(axis=0)) / span_s if C > 1 else np.zeros(K)
    f_mid = slope * path_mid / C_M_S + rate * f_a / C_M_S
    fdot = slope * rate / C_M_S  # [Hz/s]
    return f_mid, fdot, t_mid


def _beat_tones(radar: RadarConfig, *, P_3VK, path_ref_K, dpath_CTK, t_CT, a_K, psi_K, f_a: float,
                tol_rad: float) -> np.ndarray:
    """``adc[c, v, n] = sum_k P[c, v, k] a_k exp(j (2 pi f_k(t_c) t_n + psi_k))`` with range migration.

    Each scatterer's beat frequency drifts linearly over the frame,
    ``f_k(t_c) = f_k + fdot_k (t_c - t_mid)``, ``fdot_k = S (d path_k / dt) / c`` (its two-way path
    rate), on top of ``f_k = S path_k / c + f_D,k`` at the frame's middle, with ``path = 2 d_t``
    (TX-to-scatterer and back: ``path_ref_K + dpath_CTK`` [m], as ``carrier_phasors`` gives it). The
    scatterer's own phase ``psi_k`` is constant, so it rides on the tones (K, S) rather than on the
    carrier phasors (C, V, K). Scatterers are grouped by ``fdot``: one matrix product per group
    with the tones at the middle of the frame, then the group's drift applied as a (chirp, sample)
    phasor. Groups are narrow enough that the drift of any member differs from its group's by at
    most ``tol_rad`` of fast-time phase anywhere in the frame, so the phase stays continuous from
    chirp to chirp (no block edges, hence no Doppler spurs).

    ``P_3VK`` holds ``(Re P, Im P, Re P + Im P)`` of the carrier phasors (3, C*V, K) float32: each
    complex product ``P B`` is done with three real ones (Gauss),
    ``Re = Pr Br - Pi Bi``, ``Im = (Pr + Pi)(Br + Bi) - Pr Br - Pi Bi``, 3/4 of the multiplies of a
    complex product. Its rounding error is at most ``2 |P| |B|`` per term in float32 (~1e-7
    relative), far below the 0.01 rad phase tolerance of the tests.
    """
    _, CV, K = P_3VK.shape
    C, T = t_CT.shape
    V = CV // C
    S = radar.chirp.n_samples
    t_n = radar.sample_times_s()
    f_mid, fdot, t_mid = beat_model(radar, path_ref_K, dpath_CTK, t_CT, f_a)
    dt_CT = t_CT - t_mid

    import torch  # MKL's sgemm: 9.0 against numpy's (OpenBLAS) 11.4 ms for the frame's products here

    # tone phases in float32: at most S cycles, so ~3e-5 rad of rounding
    ph_KS = torch.addcmul(_f32(np.mod(psi_K, 2 * np.pi))[:, None], _f32(2 * np.pi * f_mid)[:, None], _f32(t_n)[None, :])
    B = torch.empty((3, K, S))
    a_t = _f32(a_K)[:, None]
    torch.cos(ph_KS, out=B[0]).mul_(a_t)
    torch.sin(ph_KS, out=B[1]).mul_(a_t)
    torch.add(B[0], B[1], out=B[2])
    # contiguous groups (the caller sorted the scatterers by range rate) whose fdot spread w keeps
    # 2 pi (w / 2) max|dt| t_n[-1] <= tol
    reach = 2 * np.pi * np.abs(dt_CT).max() * t_n[-1]
    width = 2 * tol_rad / reach if reach > 0 else np.inf
    if np.isfinite(width):
        # the pre-sort is by an approximate rate: keep the ids monotonic so groups stay contiguous
        g = np.maximum.accumulate(np.floor((fdot - fdot.min()) / width).astype(np.int64))
    else:
        g = np.zeros(K, np.int64)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(g)) + 1])
    bounds = list(zip(starts.tolist(), starts[1:].tolist() + [K]))
    # accumulate real and imaginary parts apart (contiguous float32); a group's drift
    # exp(j 2 pi fdot dt_c t_n) multiplies its (C, T, R, S) block, broadcast over the RX
    acc = torch.zeros((2, C, T, V // T, S))
    o = torch.empty((3, C, T, V // T, S))
    dt_tn = _f32(2 * np.pi * dt_CT[:, :, None, None] * t_n)  # (C, T, 1, S) [rad per Hz/s]
    P_t = torch.from_numpy(P_3VK)
    for a, b in bounds:
        torch.matmul(P_t[:, :, a:b], B[:, a:b], out=o.view(3, CV, S))
        fd = float(fdot[a:b].mean())
        if fd == 0.0:  # Re = o0 - o1, Im = o2 - o0 - o1
            acc[0].add_(o[0]).sub_(o[1])
            acc[1].add_(o[2]).sub_(o[0]).sub_(o[1])
            continue
        # (Re + j Im) (cr + j ci) with Re and Im as above, regrouped by o0, o1, o2
        ph = dt_tn * fd
        cr, ci = torch.cos(ph), torch.sin(ph)
        cp, cm = cr + ci, cr - ci
        acc[0].addcmul_(o[0], cp).addcmul_(o[1], cm, value=-1.0).addcmul_(o[2], ci, value=-1.0)
        acc[1].addcmul_(o[0], cm, value=-1.0).addcmul_(o[1], cp, value=-1.0).addcmul_(o[2], cr)
    adc = np.empty((C, V, S), dtype=np.complex64)
    adc.real, adc.imag = acc[0].numpy().reshape(C, V, S), acc[1].numpy().reshape(C, V, S)
    return adc


def carrier_phasors(arr, p_CT3, R_CT33, dt_CT, pos, vel, inv_lambda_a, *, extra_phase=None, gauss: bool = True):
    """Carrier phasors ``exp(j 2 pi path / lambda_a)`` for every (chirp, TX, RX, scatterer).

    Distances are written against a reference: the TX antenna ``p_ref`` at the middle chirp and the
    scatterer ``s_ref`` at that time, ``g = s_ref - p_ref`` (float64, K values). At chirp time
    ``tau`` from there, the TX at ``p_ref + q`` and the scatterer at ``s_ref + v tau``, so
    ``w = s - p_tx = g + v tau - q`` and

    * the TX-to-scatterer distance is ``d_t = |g| + D_t`` with the exact
      ``D_t = n_t / (|g| + sqrt(|g|^2 + n_t))``, ``n_t = |w|^2 - |g|^2 = |v tau - q|^2 + 2 g . (v tau - q)``;
    * each RX path ``d_r = d_t + D_r`` with the exact identity ``D_r = n_r / (2 d_t + D_r)``,
      ``n_r = |delta|^2 - 2 delta . w``, ``delta = p_rx - p_tx``, solved with one fixed-point step
      from ``D_r ~ n_r / (2 d_t)`` (error ~ ``D_r (|delta| / 2 d_t)^2``, under 10 um at 0.3 m).

    ``n_t`` and ``n_r`` are sums of products of a (chirp, antenna) factor and a scatterer factor
    (``tau``, ``q``, ``delta`` against ``g``, ``v``), so each is one small matrix product, for a
    moving scene as for a static one. Everything per (chirp, antenna, scatterer) is float32 and
    holds only the excursions ``D`` (centimetres: ``2 pi D / lambda`` is at most a few hundred
    radians, ~2e-5 rad resolution); the large part ``2 |g| / lambda_a`` (thousands of cycles) is
    reduced modulo one cycle in float64 on the K values. In the square root and the fixed point
    the rounding only enters through a denominator ``~2 d``, relative 1e-7.

    Returns ``(cos, sin, cos + sin)`` of the phases (3, C*T*R, K) float32 (the real form that
    ``_beat_tones``' three-product complex multiply wants), ``2 |g|`` (K,) float64 and the
    TX-and-back excursion ``2 D_t`` (C, T, K) float32 [m]: the TX-and-back path is their sum.
    The (C, T, R, K) passes run in torch on the returned buffer (fused multiply-add and
    divide-add; its cos and sin take 1.3 ms against numpy's 1.9 for 1.6 M values on one core here).

    ``extra_phase(path_ref_K, dpath_CTK) -> (C, T, K)`` [rad] (array or tensor), when given, is added to every
    phasor's phase (broadcast over the RX); ``gauss=False`` leaves the third plane undefined
    (the range-domain path multiplies by a real matrix and needs only cos and sin).
    """
    import torch

    C, T = p_CT3.shape[:2]
    K = pos.shape[0]
    Rn = arr.rx_pos_m.shape[0]
    k_rad = 2 * np.pi * inv_lambda_a
    tx_W = p_CT3 + np.einsum("ctij,tj->cti", R_CT33, arr.tx_pos_m)  # (C, T, 3)
    rx_W = p_CT3[:, :, None, :] + np.einsum("ctij,rj->ctri", R_CT33, arr.rx_pos_m)  # (C, T, R, 3)
    delta = rx_W - tx_W[:, :, None, :]  # (C, T, R, 3), small
    mid = C // 2
    p_ref, tau = tx_W[mid, 0], dt_CT - dt_CT[mid, 0]  # (3,), (C, T)
    g = pos + vel * dt_CT[mid, 0] - p_ref  # (K, 3)
    g_abs = np.sqrt(np.einsum("ki,ki->k", g, g))
    q = tx_W - p_ref  # (C, T, 3)
    tq = tau[..., None] * q
    # n_t = tau^2 |v|^2 - 2 tau v.q + |q|^2 + 2 tau g.v - 2 g.q
    lhs_t = np.concatenate([tau[..., None] ** 2, -2.0 * tq, np.einsum("cti,cti->ct", q, q)[..., None],
                            2.0 * tau[..., None], -2.0 * q], axis=-1).reshape(C * T, 9)
    rhs_t = np.vstack([np.einsum("ki,ki->k", vel, vel)[None], vel.T, np.ones((1, K)),
                       np.einsum("ki,ki->k", g, vel)[None], g.T])
    # n_r = |delta|^2 + 2 delta.q - 2 delta.g - 2 tau delta.v
    lhs_r = np.concatenate([(np.einsum("ctri,ctri->ctr", delta, delta)
                             + 2.0 * np.einsum("ctri,cti->ctr", delta, q))[..., None],
                            -2.0 * delta, -2.0 * tau[:, :, None, None] * delta], axis=-1).reshape(C * T * Rn, 7)
    rhs_r = np.vstack([np.ones((1, K)), g.T, vel.T])

    D_t = torch.matmul(_f32(lhs_t), _f32(rhs_t)).reshape(C, T, K)  # n_t, then D_t
    root = torch.add(D_t, _f32(g_abs**2)).clamp_(min=0.0).sqrt_().add_(_f32(g_abs))  # |g| + d_t
    D_t.div_(root)  # D_t [m]
    two_d = torch.add(_f32(2.0 * g_abs), D_t, alpha=2.0)[:, :, None, :]  # 2 d_t [m] (C, T, 1, K)
    inv_2d = torch.reciprocal(two_d)
    cyc = 2.0 * g_abs * inv_lambda_a  # 2 |g| / lambda_a [cycles], float64
    base = torch.add(_f32(2 * np.pi * (cyc - np.rint(cyc))), D_t, alpha=2.0 * k_rad)  # [rad] (C, T, K)
    if extra_phase is not None:  # a (C, T, K) phase [rad] the caller derives from the paths
        base.add_(torch.as_tensor(extra_phase(2.0 * g_abs, 2.0 * D_t.numpy()), dtype=torch.float32))
    base = base[:, :, None, :]

    P_3CTRK = np.empty((3, C, T, Rn, K), dtype=np.float32)
    P = torch.from_numpy(P_3CTRK)
    n_r = P[2]  # n_r, then the phase, then cos + sin
    torch.matmul(_f32(lhs_r), _f32(rhs_r), out=n_r.view(C * T * Rn, K))
    den = torch.addcmul(two_d, n_r, inv_2d, out=P[1])  # 2 d_t + D_r (first step) [m]
    torch.addcdiv(base, n_r, den, value=k_rad, out=n_r)  # k (2 D_t + D_r) plus the reduced 2 |g| [rad]
    torch.cos(n_r, out=P[0])
    torch.sin(n_r, out=P[1])
    if gauss:
        torch.add(P[0], P[1], out=n_r)
    return P_3CTRK.reshape(3, C * T * Rn, K), 2.0 * g_abs, D_t.mul_(2.0).numpy()


def _floor_ghosts(pos, amp, vel, psi, p_radar, gain_db):
    """Double-bounce ghosts (radar -> surface -> vehicle -> surface -> radar): each scatterer again at
    twice its distance along the same line of sight, attenuated by ``gain_db``."""
    rel = pos - p_radar
    ghost = p_radar + 2.0 * rel
    g = 10 ** (gain_db / 20.0)
    return (
        np.concatenate([pos, ghost]),
        np.concatenate([amp, amp * g * 4.0]),  # x4 undoes the extra R^-2 of a point at twice the range
        np.concatenate([vel, 2.0 * vel]),
        np.concatenate([psi, psi + np.pi]),
    )


def quantize_int16(adc: np.ndarray, bits: int = 16) -> tuple[np.ndarray, int]:
    """Round I and Q to integers and saturate at the ``bits``-bit two's-complement range.

    Returns the quantised cube (complex64 holding integer values) and the number of saturated
    I or Q values.
    """
    lim = 2 ** (bits - 1)
    if adc.dtype == np.complex64 and adc.flags.c_contiguous:  # in place on a copy, as interleaved I/Q
        iq = np.rint(adc.view(np.float32))
        sat = int(np.count_nonzero(iq < -lim) + np.count_nonzero(iq > lim - 1))
        np.clip(iq, -lim, lim - 1, out=iq)
        return iq.view(np.complex64), sat
    re, im = np.rint(adc.real), np.rint(adc.imag)
    sat = int(np.count_nonzero((re < -lim) | (re > lim - 1)) + np.count_nonzero((im < -lim) | (im > lim - 1)))
    re = np.clip(re, -lim, lim - 1)
    im = np.clip(im, -lim, lim - 1)
    return (re + 1j * im).astype(np.complex64), sat
