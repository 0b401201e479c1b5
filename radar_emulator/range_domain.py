"""Range-domain synthesis: a frame's range spectra made directly, without the ADC samples.

Everything the flight chain reads of the front radar is its range spectrum (the on-chip chain's
first step is a windowed range FFT, ``radar_emulator.onchip.range_fft``). The FFT is linear, so the
spectrum of the sample-domain model of ``radar_emulator.adc`` is a sum over scatterers of each
one's *windowed range response*: a tone ``a e^{j(phi + 2 pi f t_n)}`` with ``t_n = n / f_s``, windowed
by ``w_n`` (unit coherent gain) and transformed with ``M`` points, gives in bin ``m``

.. math::

    X[m] = a e^{j\\phi} D(m - \\beta), \\qquad \\beta = f M / f_s,\\qquad
    D(\\nu) = \\sum_n w_n e^{-j 2\\pi n \\nu / M}
           = e^{-j 2\\pi n_c \\nu / M} R(\\nu),\\quad n_c = (S - 1) / 2,

with ``R(nu) = sum_n w_n cos(x_n nu)``, ``x_n = 2 pi (n - n_c) / M``, real for a symmetric window
(the window's transform about its centre). ``R`` and its derivatives are tabulated once per window
(1/256 of a bin, linear interpolation: < 1e-5 of the peak) over the band of ``2 L + 1`` bins around
the tone, ``L = half_band_bins`` (by default the narrowest band outside which the window's response
stays below ``tail_db`` = -60 dB of its peak: 7 bins for the 90-point Hann; a rectangular window
gets every bin). ``D`` is ``M``-periodic: a band reaching past the last bin lands at the first ones.

Per chirp ``(c, t)``, RX ``r`` and scatterer ``k`` the carrier phasor is the sample path's, exact
(``radar_emulator.adc.carrier_phasors``); the window's centre phase ``2 pi n_c beta / M`` and the
scatterer's own phase are added to the carrier phase before its cos and sin, so what is left is a
*real* kernel. The beat frequency drifts over the frame as in the sample path's model
(``radar_emulator.adc.beat_model``): ``beta_k(t) = beta_k + r_k (t - t_mid)``. Around an expansion
time ``t_b`` the kernel is expanded in the shift ``delta = r_k (t - t_b)``,

.. math::

    R(m - \\beta_k(t_b) - \\delta) = \\sum_{j \\le J} \\frac{(-\\delta)^j}{j!} R^{(j)}(m - \\beta_k(t_b)),

and ``delta^j = r_k^j (t - t_b)^j`` separates into a scatterer factor (folded into the real
right-hand matrix with the amplitude) and a chirp factor (applied to the product's rows). The
order ``J`` and the number of chirp blocks (each with its own ``t_b``) are the cheapest that keep
the remainder's bound ``mu_{J+1} |delta|^{J+1} / (J + 1)!`` under ``drift_tol`` = 3e-4 of the peak
for the frame's fastest scatterer (:func:`drift_plan`): order 0 and one block at hover, order 2
and 2-3 blocks at 0.5-1 m/s. The cube is then, per block of chirps and block of range bins, one
real matrix product ``[cos; sin](c t r, k) @ R(k, (j, m))`` over the scatterers whose band reaches
those bins (sorted by bin, a contiguous slice; blocks merged while one product is cheaper than
two): about ``2 (J + 1) (w + 2 L)`` multiplies per (row, scatterer) for bins spread over ``w``,
against the sample path's ``3 S``. Python loops remain over the few chirp blocks and products,
none over chirps, channels, scatterers or bins.

Impairments:

* thermal noise: the sample path's own white noise (same generator, same draw), windowed and
  transformed: the same statistics *and* the same realisation;
* quantisation: not done (there are no samples to round); its rounding noise (``1/12`` LSB^2 per
  I and Q, 0.5 % of the thermal noise's power at 4 LSB rms) is added to the thermal noise's
  variance. Clipping cannot happen when the sum of the tones' amplitudes plus 8 noise sigmas stays
  inside the ADC's range; when it does not, the frame is made by the sample path (same draws) and
  transformed, so saturation is the oracle's;
* phase noise: a per-chirp common phase, exact in either domain;
* floor ghosts and dropped frames: the sample path's (``prepare_frame``), the same draws.

The sample-domain path stays the oracle and the one that writes DCA1000 files.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache
from math import factorial

import numpy as np

from radar_emulator.adc import (
    EmulatorError,
    Impairments,
    beat_model,
    carrier_phasors,
    prepare_frame,
    synthesize_adc,
    thermal_noise,
)
from radar_emulator.onchip import Window, range_fft, window_coeffs
from uavsar.radar_config import C_M_S, RadarConfig

_TABLE_STEPS_PER_BIN = 256
NOISE_SIGMAS_FOR_CLIPPING = 8.0
"""Noise excursion allowed for in the clipping bound (P(|n| > 8 sigma) ~ 1e-15 per I or Q value)."""


@dataclass(frozen=True)
class RangeSynthesis:
    """How the range-domain path makes a frame.

    ``window``, ``n_fft``: the range FFT the consumer would have done (``n_fft`` None: the samples).
    ``half_band_bins``: half-width of each scatterer's response [bins of the ``n_fft``-point FFT];
    None: the narrowest outside which the window's response stays below ``tail_db`` of its peak
    (Hann, 90 points: 7 bins; at most every bin).
    ``drift_tol``: largest remainder of the drift expansion, relative to the response's peak; the
    order (up to ``max_taylor_order``) and the number of chirp blocks are the cheapest that meet it
    for the frame's fastest scatterer (module doc). ``bin_block``: the finest block of output bins of
    one matrix product (neighbouring blocks are merged where one product is cheaper).
    """

    window: Window = Window.HANN
    n_fft: int | None = None
    half_band_bins: int | None = None
    tail_db: float = -60.0
    drift_tol: float = 3e-4
    max_taylor_order: int = 4
    bin_block: int = 4

    def __post_init__(self) -> None:
        object.__setattr__(self, "window", Window(self.window))
        if (self.half_band_bins is not None and self.half_band_bins < 1) or not 0 < self.drift_tol < 1:
            raise EmulatorError("half_band_bins must be >= 1 (or None) and drift_tol in (0, 1)")
        if not self.tail_db < 0:
            raise EmulatorError(f"tail_db must be < 0, got {self.tail_db}")
        if self.max_taylor_order < 0 or self.bin_block < 1:
            raise EmulatorError("max_taylor_order must be >= 0 and bin_block >= 1")
        if self.n_fft is not None and self.n_fft < 1:
            raise EmulatorError(f"n_fft must be >= 1, got {self.n_fft}")


@dataclass(frozen=True)
class RangeFrame:
    """One emulated frame in the range domain: ``rng_CVR`` (C loops, V virtual channels, R bins),
    complex64, what ``onchip.range_fft(adc_CVS, window, n_fft)`` of the sample path gives (None when
    the frame was dropped). ``fallback``: made by the sample path because it could clip."""

    radar: str
    t0_s: float
    rng_CVR: np.ndarray | None
    n_scatterers: int
    window: Window
    n_fft: int
    saturated: int = 0
    dropped: bool = False
    fallback: bool = False


@lru_cache(maxsize=16)
def _kernel_table(window: Window, n_samples: int, n_fft: int, half_band: int, n_band: int, order: int) -> np.ndarray:
    """The kernel's orders over a band, by where the band starts: ``tab[i, l, j] = R^{(j)}(nu_i + l)``
    with ``nu_i = -half_band - 1/2 + i / steps`` (steps + 1, n_band, order + 1) float32."""
    w = window_coeffs(window, n_samples)
    x = 2 * np.pi * (np.arange(n_samples) - (n_samples - 1) / 2) / n_fft
    nu = (-half_band - 0.5 + np.arange(_TABLE_STEPS_PER_BIN + 1) / _TABLE_STEPS_PER_BIN)[:, None] + np.arange(n_band)
    arg = nu[..., None] * x
    # d^j/dnu^j cos(x nu) = x^j cos(x nu + j pi / 2)
    tab = np.stack([(np.cos(arg + j * np.pi / 2) * (w * x**j)).sum(axis=-1) for j in range(order + 1)], axis=-1)
    tab = tab.astype(np.float32)
    tab.setflags(write=False)
    return tab


@lru_cache(maxsize=16)
def _auto_half_band(window: Window, n_samples: int, n_fft: int, tail_db: float) -> int:
    """Smallest ``L`` with ``|R(nu)| <= 10^(tail_db / 20) R(0)`` for every ``|nu| > L`` (up to half the FFT)."""
    w = window_coeffs(window, n_samples)
    x = 2 * np.pi * (np.arange(n_samples) - (n_samples - 1) / 2) / n_fft
    nu = np.arange(0, n_fft / 2 + 1e-9, 1.0 / 16)
    mag = np.abs(np.cos(np.outer(nu, x)) @ w)
    above = np.flatnonzero(mag > 10 ** (tail_db / 20) * mag[0])
    return int(min(np.ceil(nu[above[-1]]) if above.size else 1, n_fft // 2))


def _band_values(tab: np.ndarray, nu0: np.ndarray, half_band: int) -> np.ndarray:
    """Every order of the kernel at ``nu0_k + l`` over the table's band (K, n_band, order + 1) float32,
    ``nu0`` in ``[-half_band - 1/2, -half_band + 1/2]``: linear interpolation between the table's two
    neighbouring bands."""
    u = np.clip((nu0 + half_band + 0.5) * _TABLE_STEPS_PER_BIN, 0.0, _TABLE_STEPS_PER_BIN)
    i0 = np.minimum(u.astype(np.int64), _TABLE_STEPS_PER_BIN - 1)
    f = (u - i0).astype(np.float32)[:, None, None]
    lo = tab[i0]
    return lo + (tab[i0 + 1] - lo) * f


_DEFAULT_IMPAIRMENTS = Impairments()
_DEFAULT_PARAMS = RangeSynthesis()


def synthesize_range(
    radar: RadarConfig,
    pose_fn,
    t0_s: float,
    scatterers,
    rng: np.random.Generator,
    impairments: Impairments = _DEFAULT_IMPAIRMENTS,
    params: RangeSynthesis = _DEFAULT_PARAMS,
) -> RangeFrame:
    """One frame's range spectra ``rng_CVR`` (C, V, n_fft) complex64, straight from the scatterers.

    Same arguments and draws of ``rng`` as ``radar_emulator.adc.synthesize_adc``; the result is
    that of ``onchip.range_fft(synthesize_adc(...).adc_CVS, params.window, params.n_fft)`` to the
    approximations in the module docstring.
    """
    C, V, S = radar.adc_shape
    M = int(params.n_fft or S)
    if M < S:
        raise EmulatorError(f"range n_fft={M} is shorter than the {S} samples per chirp")
    state = rng.bit_generator.state  # for the sample path, should this frame be able to clip
    fsu = prepare_frame(radar, pose_fn, t0_s, scatterers, rng, impairments)
    if fsu is None:
        return RangeFrame(radar.name, float(t0_s), None, 0, params.window, M, dropped=True)
    T, Rn = radar.array.n_tx, radar.array.n_rx
    K = fsu.pos.shape[0]
    sigma = radar.rf.noise_rms_lsb
    if impairments.quantize:
        lim = 2 ** (radar.rf.adc_bits - 1) - 1
        noise_reach = NOISE_SIGMAS_FOR_CLIPPING * sigma if impairments.thermal_noise else 0.5
        if float(np.sum(fsu.a_K, dtype=np.float64)) + noise_reach > lim:
            rng.bit_generator.state = state
            fr = synthesize_adc(radar, pose_fn, t0_s, scatterers, rng, impairments)
            spec = None if fr.adc_CVS is None else range_fft(fr.adc_CVS, params.window, M)
            return RangeFrame(radar.name, float(t0_s), spec, fr.n_scatterers, params.window, M, fr.saturated,
                              fr.dropped, fallback=True)
        sigma = float(np.sqrt(sigma**2 + 1.0 / 12.0))  # rounding noise of the ADC, uniform, 1/12 LSB^2

    X = np.zeros((C, V, M), dtype=np.complex64)
    if K:
        X = _signal(radar, fsu, t0_s, params, M)
    if impairments.phase_noise_rad_rms > 0:
        jitter = rng.normal(0.0, impairments.phase_noise_rad_rms, size=(C, T))
        X *= np.exp(1j * np.repeat(jitter, Rn, axis=1)).astype(np.complex64)[:, :, None]
    if impairments.thermal_noise:
        X += range_fft(thermal_noise((C, V, S), sigma, rng), params.window, M)
    return RangeFrame(radar.name, float(t0_s), X, K, params.window, M)


_PACK_COST = 24.0
"""What each (row, scatterer) element of a product's left matrix costs to read and pack, in
multiply-adds: a product over ``n`` scatterers and ``w`` columns costs about ``n (w + 24)``."""


def _product_blocks(bmono: np.ndarray, bmin: np.ndarray, edges: list[int], reach: float, M: int, periods,
                    order: int) -> list[tuple[int, int, int, int]]:
    """The matrix products of one block of chirps: ``(m_lo, m_hi, a, b)``, bins ``[m_lo, m_hi)`` from
    scatterers ``[a, b)`` (sorted by bin). A bin block's scatterers are those whose band reaches it
    directly or across the transform's period (``periods``), each once: ``Rd`` holds every
    scatterer's whole contribution to each bin, so any superset of them, without repeats, is exact.
    Starting from the ``edges`` blocks, neighbours are merged while one product over the union
    costs less than two (``_PACK_COST``): scatterers crowding a few metres get a few wide products,
    spread ones many narrow ones."""
    e = np.asarray(edges)
    qs = np.asarray(list(periods))[:, None]
    a_QE = np.searchsorted(bmono, e[None, :-1] + qs * M - reach, side="left")
    b_QE = np.maximum(a_QE, np.searchsorted(bmin, e[None, 1:] - 1 + qs * M + reach, side="right"))
    out: list[tuple[int, int, int, int]] = []
    cur = None
    for ie, (m_lo, m_hi) in enumerate(itertools.pairwise(edges)):
        spans = sorted((int(a), int(b)) for a, b in zip(a_QE[:, ie], b_QE[:, ie]) if b > a)
        union: list[list[int]] = []
        for a, b in spans:
            if union and a <= union[-1][1]:
                union[-1][1] = max(union[-1][1], b)
            else:
                union.append([a, b])
        if len(union) != 1:
            if cur is not None:
                out.append(cur)
                cur = None
            out.extend((m_lo, m_hi, a, b) for a, b in union)
            continue
        a, b = union[0]
        if cur is not None:
            ca, cb = cur[2], cur[3]
            na, nb_ = min(ca, a), max(cb, b)
            w_cur, w_new = (order + 1) * (cur[1] - cur[0]), (order + 1) * (m_hi - m_lo)
            cost_apart = (cb - ca) * (w_cur + _PACK_COST) + (b - a) * (w_new + _PACK_COST)
            if (nb_ - na) * (w_cur + w_new + _PACK_COST) <= cost_apart:
                cur = (cur[0], m_hi, na, nb_)
                continue
            out.append(cur)
        cur = (m_lo, m_hi, a, b)
    if cur is not None:
        out.append(cur)
    return out


_BLOCK_COST = 0.15
"""Relative overhead of one more block of chirps (a copy of the phasors, more, smaller products),
against one more order of the expansion (one more column per bin of every product)."""


@lru_cache(maxsize=64)
def drift_plan(window: Window, n_samples: int, n_fft: int, drift_bins: float, tol: float, max_order: int) -> tuple[int, int]:
    """Expansion order ``J`` and chirp blocks ``nb`` for a frame whose fastest scatterer's bin moves
    ``drift_bins`` over the frame: the cheapest ``(J + 1) (1 + 0.15 (nb - 1))`` whose remainder bound
    ``mu_{J+1} (drift / 2 nb)^{J+1} / (J + 1)!`` is at most ``tol``, with
    ``mu_j = sum_n w_n |x_n|^j >= |R^{(j)}|``."""
    w = window_coeffs(window, n_samples)
    x = np.abs(2 * np.pi * (np.arange(n_samples) - (n_samples - 1) / 2) / n_fft)
    best = (np.inf, max_order, 1)
    for J in range(max_order + 1):
        mu = float(np.sum(w * x ** (J + 1)))
        shift_ok = (tol * factorial(J + 1) / mu) ** (1.0 / (J + 1)) if mu > 0 else np.inf
        nb = max(1, int(np.ceil(drift_bins / (2 * shift_ok))))
        cost = (J + 1) * (1 + _BLOCK_COST * (nb - 1))
        if cost < best[0]:
            best = (cost, J, nb)
    return best[1], best[2]


def _signal(radar: RadarConfig, fsu, t0_s: float, params: RangeSynthesis, M: int) -> np.ndarray:
    """The noiseless range cube (C, V, M) complex64 of the scatterers in ``fsu``."""
    import torch

    C, V, S = radar.adc_shape
    T, Rn = radar.array.n_tx, radar.array.n_rx
    TR = T * Rn
    fs_hz = radar.chirp.sample_rate_hz
    n_c = (S - 1) / 2.0
    Lb = params.half_band_bins or _auto_half_band(params.window, S, M, params.tail_db)
    Lb = int(min(Lb, M // 2))
    n_band = min(2 * Lb + 1, M)  # at most one period: every bin once
    # pre-sort by the range at the mid chirp: the slices below need the bins nearly sorted
    d_mid = np.linalg.norm(fsu.pos - fsu.p_CT3[C // 2, 0], axis=1)
    order = np.argsort(d_mid, kind="stable")
    pos, vel, psi, a_K = fsu.pos[order], fsu.vel[order], fsu.psi[order], fsu.a_K[order]
    model: dict = {}

    def centre_phase(path_ref_K: np.ndarray, dpath_CTK: np.ndarray):
        # 2 pi n_c beta_k(t) / M + psi_k: the constant part reduced in float64 on the K values, the
        # drift (under a few rad over the frame) in float32 on the (C, T, K) ones
        f_mid, fdot, t_mid = beat_model(radar, path_ref_K, dpath_CTK, fsu.t_CT, fsu.f_a)
        model.update(beta=f_mid * M / fs_hz, rate=fdot * M / fs_hz, t_mid=t_mid)
        k_c = 2 * np.pi * n_c / fs_hz
        const = torch.from_numpy(np.mod(k_c * f_mid + psi, 2 * np.pi).astype(np.float32))
        dt = torch.from_numpy((fsu.t_CT - t_mid).astype(np.float32))[..., None]
        return torch.addcmul(const, dt, torch.from_numpy((k_c * fdot).astype(np.float32)))

    P_3VK, _, _ = carrier_phasors(radar.array, fsu.p_CT3, fsu.R_CT33, fsu.t_CT - t0_s, pos, vel, fsu.f_a / C_M_S,
                                  extra_phase=centre_phase, gauss=False)
    K = pos.shape[0]
    beta, rate = model["beta"], model["rate"]  # [bins], [bins/s]
    dtm_CT = fsu.t_CT - model["t_mid"]  # (C, T) [s]
    r_abs = float(np.abs(rate).max())
    J, nb = drift_plan(params.window, S, M, r_abs * float(np.ptp(dtm_CT)), params.drift_tol, params.max_taylor_order)
    nb = min(nb, C)
    tab = _kernel_table(params.window, S, M, Lb, n_band, J)
    bounds = np.linspace(0, C, nb + 1).round().astype(int).tolist()

    # every block of chirps at once: its expansion time, each scatterer's band of bins about its
    # bin then, and the kernel's orders there times the scatterer's factor a_k r_k^j / j!
    t_B = np.array([0.5 * (dtm_CT[c0:c1].max() + dtm_CT[c0:c1].min()) for c0, c1 in itertools.pairwise(bounds)])
    beta_BK = beta[None, :] + rate[None, :] * t_B[:, None]
    m0_BK = np.rint(beta_BK).astype(np.int64) - Lb
    powers = np.arange(J + 1)
    coef_K1J = (a_K.astype(float)[:, None] * rate[:, None] ** powers / [factorial(j) for j in powers])[:, None, :]
    vals = _band_values(tab, (m0_BK - beta_BK).reshape(-1), Lb).reshape(nb, K, n_band, J + 1)
    vals *= coef_K1J.astype(np.float32)
    bins = m0_BK[..., None] + np.arange(n_band)  # (nb, K, n_band), unwrapped
    # D is M-periodic: a band reaching across the period lands at bin mod M, where R picks up
    # (-1)^((S - 1) q); those bins are reached from the scatterers a period away
    q_lo, q_hi = int(m0_BK.min()) // M, int(m0_BK.max() + n_band - 1) // M
    periods = range(q_lo, q_hi + 1)
    if q_lo < 0 or q_hi > 0:
        q = np.floor_divide(bins, M)
        if (S - 1) % 2:
            vals *= np.where(q % 2 == 0, 1.0, -1.0).astype(np.float32)[..., None]
        bins = bins - q * M
    Rd = np.zeros((nb * K * M, J + 1), dtype=np.float32)
    Rd[(np.arange(nb * K).reshape(nb, K, 1) * M + bins).reshape(-1)] = vals.reshape(-1, J + 1)
    Rd = Rd.reshape(nb, K, M, J + 1)
    Rt = torch.from_numpy(Rd).transpose(2, 3)  # (nb, K, J + 1, M) view: a product's columns are (order, bin)

    # rows of the products: (plane, chirp, TX, RX) as carrier_phasors leaves them; one block of
    # chirps takes both planes in one product, several take one plane at a time
    P2 = torch.from_numpy(P_3VK[:2]).view(2, C * TR, K)
    Y = torch.zeros((2, C * TR, M))
    edges = list(range(0, M, params.bin_block)) + [M]
    bmono = np.maximum.accumulate(beta)
    bmin = np.minimum.accumulate(beta[::-1])[::-1]
    for ib, (c0, c1) in enumerate(itertools.pairwise(bounds)):
        rows = (c1 - c0) * TR
        # each row's chirp factor (-(t - t_b))^j of the orders; rows (plane, chirp, TX, RX), or
        # (chirp, TX, RX) for one plane at a time
        w_CTj = (-(dtm_CT[c0:c1] - t_B[ib]))[..., None] ** powers  # (Cb, T, J + 1)
        w_rows = np.broadcast_to(w_CTj[None, :, :, None], (2 if nb == 1 else 1, c1 - c0, T, Rn, J + 1))
        wj = torch.from_numpy(w_rows.reshape(-1, J + 1).astype(np.float32))
        if nb == 1:
            pairs = [(P2.view(2 * rows, K), Y.view(2 * rows, M))]
        else:
            pairs = [(P2[p, c0 * TR:c1 * TR], Y[p, c0 * TR:c1 * TR]) for p in range(2)]
        reach = Lb + 0.5 + r_abs * abs(t_B[ib])  # band half-width about beta_b, and |beta_b - beta|
        for m_lo, m_hi, a, b in _product_blocks(bmono, bmin, edges, reach, M, periods, J):
            right = Rt[ib, a:b, :, m_lo:m_hi].reshape(b - a, -1)
            for left, y in pairs:
                prod = torch.mm(left[:, a:b], right).view(-1, J + 1, m_hi - m_lo)
                y_blk = y[:, m_lo:m_hi]
                y_blk.add_(prod[:, 0])
                for j in range(1, J + 1):
                    y_blk.addcmul_(prod[:, j], wj[:, j:j + 1])
    out = np.empty((C, V, M), dtype=np.complex64)
    out.real, out.imag = Y[0].numpy().reshape(C, V, M), Y[1].numpy().reshape(C, V, M)
    out *= np.exp(-2j * np.pi * n_c * np.arange(M) / M).astype(np.complex64)
    return out
