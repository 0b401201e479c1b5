"""Autofocus: refine what the odometry got wrong about the synthetic array, from the radar data.

Why
---
The element positions of the 5-frame window come from the autopilot's per-frame velocity
(`uavsar.sar.geometry`). At :math:`\\kappa = 4\\pi/\\lambda \\approx 3255` rad/m a 5 mm/s error held
for one 100 ms frame moves the array by 0.5 mm, 1.6 rad of two-way phase: frame-to-frame velocity
noise breaks the coherence of the aperture (split beams, peaks jumping by degrees).

Model
-----
Frame ``f``'s velocity is off by :math:`\\delta\\mathbf v_f`; element ``i`` of frame ``f`` (time
:math:`t_i` after the frame start) is then off by

.. math:: \\delta\\mathbf q_i = \\delta\\mathbf A_f + \\delta\\mathbf v_f t_i - \\overline{\\delta\\mathbf q},
          \\qquad \\delta\\mathbf A_f = \\sum_{g<f} \\delta\\mathbf v_g (t_{0,g+1} - t_{0,g}),

(the mean is subtracted because the image frame is centred on the aperture), and an unknown
per-frame carrier phase :math:`\\phi_f` (LO re-lock, a common phase the geometry cannot explain) is
added. For a pixel :math:`\\mathbf p` with direction :math:`\\mathbf u_{pf}` from frame ``f``'s centre,
:math:`|\\mathbf p - \\mathbf q_i - \\delta\\mathbf q_i| \\approx |\\mathbf p - \\mathbf q_i| -
\\mathbf u_{pf}\\cdot\\delta\\mathbf q_i` (mm against metres), so the backprojected image is

.. math:: I_p(\\delta\\mathbf v, \\phi) = \\sum_b Z_{pb}\\, e^{j\\psi_{pb}}, \\qquad
          \\psi_{pb} = \\kappa\\, \\mathbf u_{pf(b)} \\cdot \\delta\\mathbf q_b + \\phi_{f(b)} ,

with :math:`Z_{pb} = \\sum_{i \\in b} y_i(R_{pi}) e^{-j\\kappa R_{pi}}` the nominal per-element
backprojection summed over *blocks* ``b`` of a few chirp loops (4 ms: the phase drift inside a block
is under 0.3 rad at 20 mm/s). ``Z`` is computed **once**, at a few hundred pixels on angular cuts
through the strongest scatterers (range-compress once, then one gather per pixel and element);
every iteration after that costs a (P x B) complex exponential.

Sharpness (Fienup's intensity-squared sharpness, each scatterer's cut normalised by its own
energy at the odometry's geometry so that every scatterer votes alike and a bright mover cannot
outvote the static scene):

.. math:: S = \\sum_k \\frac{\\sum_{p \\in k} |I_p|^4}{\\left(\\sum_{p \\in k} |I^{(0)}_p|^2\\right)^2}

is maximised over the frame-to-frame velocity deviations (x, y) and the per-frame phases by
L-BFGS with the analytic gradient and a weak Gaussian prior from the odometry's stated noise.

What sharpness cannot see
-------------------------
A velocity error common to all frames moves the whole aperture rigidly: a boresight error
:math:`\\delta v_x` *rotates* the image by :math:`\\delta v_x / v_y` rad, a scale error stretches it
in cross-range (:math:`\\sin\\theta' = \\sin\\theta / (1 + b)`); both leave it exactly as sharp, so
the window-mean velocity is held at the odometry's (gauge) by the sharpness stage. The
``SHARPNESS_DOPPLER`` kind adds the second opinion that can see it: the Doppler-azimuth relation of
the static scene (the ODS-style method), here the synthetic (Doppler-derived) angle of each
strong scatterer against its angle from the physical 8-element array (which needs no motion):

.. math:: v_y (\\sin\\theta^{phys}_k - \\sin\\theta^{syn}_k) \\approx \\sin\\theta^{syn}_k\\, \\delta \\bar v_y
          + \\cos\\theta^{syn}_k\\, \\delta \\bar v_x ,

least squares over the scatterers (``x`` alone when they span too little angle). Vertical velocity
is not observable in the azimuth image plane and is left at the odometry's.

The check
---------
The refinement is *refused* (the odometry's velocity kept, phases zero, and the reason said) when no
scatterer stands ``min_peak_db`` above the scene's median, when the refined window is not sharper
(re-evaluated exactly, not on the linearised model), or when it moves any frame's velocity, or the
window mean, by more than ``n_sigma`` of the odometry's stated uncertainty.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
import scipy.optimize

from uavsar.sar.beamformers import RangeWindow, cexp, range_compress, sub_steering_MKJ
from uavsar.sar.geometry import SyntheticAperture, build_aperture, wavenumber_two_way_rad_m

log = logging.getLogger(__name__)


class AutofocusError(ValueError):
    """Bad autofocus configuration or input."""


class AutofocusKind(str, Enum):
    """Registered autofocus stages (``form_image(..., autofocus=...)``)."""

    NONE = "none"
    SHARPNESS = "sharpness"
    """Frame-to-frame velocity deviations and per-frame phases by image sharpness."""
    SHARPNESS_DOPPLER = "sharpness_doppler"
    """SHARPNESS, plus the window-mean velocity from the Doppler-azimuth second opinion."""


class AutofocusRefusal(str, Enum):
    """Why a refinement was not applied."""

    NO_STRONG_SCATTERER = "no_strong_scatterer"
    NOT_SHARPER = "not_sharper"
    BEYOND_ODOMETRY_UNCERTAINTY = "beyond_odometry_uncertainty"


@dataclass(frozen=True)
class OdometryUncertainty:
    """What the autopilot says about its velocity, radar frame, per axis [m/s].

    Parameters
    ----------
    frame_sigma_m_s : (3,) standard deviation of each frame's velocity error (white, frame to frame).
    bias_sigma_m_s : (3,) standard deviation of an error common to the whole window (bias).
    """

    frame_sigma_m_s: tuple[float, float, float] = (0.02, 0.02, 0.02)
    bias_sigma_m_s: tuple[float, float, float] = (0.01, 0.01, 0.01)

    def __post_init__(self) -> None:
        for name in ("frame_sigma_m_s", "bias_sigma_m_s"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise AutofocusError(f"{name} must be three finite values > 0 [m/s], got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))

    @classmethod
    def from_covariance(cls, P_33: np.ndarray, bias_fraction: float = 0.5) -> OdometryUncertainty:
        """From the autopilot's velocity covariance (radar frame, m^2/s^2): its diagonal is the
        per-frame variance; ``bias_fraction`` of its standard deviation is taken as the window bias."""
        P = np.asarray(P_33, dtype=float)
        if P.shape != (3, 3) or not np.all(np.isfinite(P)):
            raise AutofocusError(f"velocity covariance must be a finite (3, 3) matrix, got shape {P.shape}")
        s = np.sqrt(np.maximum(np.diag(P), 1e-12))
        return cls(tuple(s), tuple(np.maximum(bias_fraction * s, 1e-6)))

    def window_mean_sigma_m_s(self, n_frames: int) -> np.ndarray:
        """Standard deviation of the window-mean velocity error, :math:`\\sqrt{\\sigma_b^2 + \\sigma_f^2 / F}`."""
        return np.sqrt(np.square(self.bias_sigma_m_s) + np.square(self.frame_sigma_m_s) / n_frames)


@dataclass(frozen=True)
class AutofocusConfig:
    """Parameters of the autofocus stage.

    Parameters
    ----------
    odometry : the odometry's stated velocity uncertainty (prior and refusal bound).
    n_sigma : refuse a refinement moving a velocity by more than this many sigma.
    max_scatterers : strong scatterers used (one angular cut through each).
    min_peak_db : a strong scatterer stands this far above the median of its range row on the
        detection map [dB] (floor and wall speckle: under ~10 dB).
    min_range_m : nearer scatterers are ignored (the array's near field, the radar's own leakage).
    cut_half_width_deg, cut_step_deg : each cut spans +- half width around the detection, in steps.
    detect_step_deg : angle grid of the detection map (per-frame sub-aperture beams, incoherent).
    loops_per_block : chirp loops summed into one block of the model.
    range_upsample : range FFT zero padding (nearest-bin look-up, as the backprojection).
    prior_weight : weight of the Gaussian prior on the frame-to-frame deviations against
        :math:`-\\log S` (0.1: a 1-sigma deviation costs 5 % of a doubling of sharpness).
    min_gain : the refined window's sharpness must reach this fraction of the odometry's (exact
        re-evaluation; slightly under 1 because a mean-velocity change is sharpness-neutral).
    max_dynamic_range_db : scatterers more than this below the strongest are dropped (they are
        mostly sidelobes of the strongest's frame beams).
    max_phys_syn_deg : in the Doppler-azimuth fit, scatterers whose physical and synthetic angles
        differ by more than this are outliers (a mover, a sidelobe, two returns in one beam).
    max_iter : BFGS iterations per start.
    group_half_width_deg : each detection is looked at on the odometry's coherent image over
        +- this angle; all its peaks within ``group_db`` of the strongest share one cut, spanning
        them plus ``cut_half_width_deg`` either side (a pair is focused as a pair, never pulled into
        the middle of a cut that ends on its members).
    group_db : peaks this far below a group's strongest still belong to it [dB].
    """

    odometry: OdometryUncertainty = field(default_factory=OdometryUncertainty)
    n_sigma: float = 3.0
    max_scatterers: int = 5
    min_peak_db: float = 15.0
    min_range_m: float = 0.8
    cut_half_width_deg: float = 1.6
    cut_step_deg: float = 0.2
    detect_step_deg: float = 1.0
    loops_per_block: int = 5
    range_upsample: int = 4
    prior_weight: float = 0.1
    min_gain: float = 0.98
    max_dynamic_range_db: float = 25.0
    max_phys_syn_deg: float = 2.0
    max_iter: int = 40
    group_half_width_deg: float = 3.0
    group_db: float = 10.0

    def __post_init__(self) -> None:
        if not self.n_sigma > 0 or self.max_scatterers < 1 or self.loops_per_block < 1 or self.range_upsample < 1:
            raise AutofocusError(f"bad autofocus configuration {self}")
        if not (0 < self.cut_step_deg < self.cut_half_width_deg <= 10 and 0 < self.detect_step_deg <= 5):
            raise AutofocusError(f"bad cut/detection grid in {self}")
        if self.prior_weight < 0 or self.max_iter < 1 or not np.isfinite(self.min_peak_db):
            raise AutofocusError(f"bad prior/iterations/threshold in {self}")
        if not (0 < self.group_half_width_deg <= 10 and self.group_db > 0):
            raise AutofocusError(f"bad grouping (group_half_width_deg, group_db) in {self}")


@dataclass(frozen=True)
class AutofocusResult:
    """What the autofocus did to one window.

    Attributes
    ----------
    kind : the stage that ran.
    v_odometry_FR_m_s : (F, 3) the odometry's velocities [m/s].
    v_refined_FR_m_s : (F, 3) the refined velocities (= odometry when refused) [m/s].
    phase_F_rad : (F,) per-frame phase corrections applied (zero mean; zeros when refused) [rad].
    sharpness_before, sharpness_after : normalised sharpness S at the odometry's and the refined
        geometry, evaluated exactly on the same pixels (``after`` is what the refinement reached even
        when refused; NaN without scatterers).
    refused : True when the odometry's geometry was kept.
    reason : why (None when applied).
    detail : a sentence for the log.
    scatterers_RA : (K, 2) range [m] and angle [rad] of the strong scatterers used.
    doppler_dv_R_m_s : (3,) the Doppler-azimuth second opinion on the window-mean error (NaN if not run).
    aperture : the aperture to image (refined, or the input when refused).
    """

    kind: AutofocusKind
    v_odometry_FR_m_s: np.ndarray
    v_refined_FR_m_s: np.ndarray
    phase_F_rad: np.ndarray
    sharpness_before: float
    sharpness_after: float
    refused: bool
    reason: AutofocusRefusal | None
    detail: str
    scatterers_RA: np.ndarray
    doppler_dv_R_m_s: np.ndarray
    aperture: SyntheticAperture
    iterations: int = 0

    @property
    def sharpness_gain(self) -> float:
        """``sharpness_after / sharpness_before`` of the applied geometry (1 when refused)."""
        if self.refused or not np.isfinite(self.sharpness_before) or self.sharpness_before <= 0:
            return 1.0
        return float(self.sharpness_after / self.sharpness_before)

    @property
    def dv_window_R_m_s(self) -> np.ndarray:
        """Change of the window-mean velocity, refined - odometry (3,) [m/s]."""
        return (self.v_refined_FR_m_s - self.v_odometry_FR_m_s).mean(axis=0)

    def summary(self) -> dict:
        """JSON-able summary (for logs and the benchmark)."""
        return {
            "kind": self.kind.value,
            "refused": self.refused,
            "reason": None if self.reason is None else self.reason.value,
            "detail": self.detail,
            "dv_window_R_m_s": self.dv_window_R_m_s.tolist(),
            "dv_frames_R_m_s": (self.v_refined_FR_m_s - self.v_odometry_FR_m_s).tolist(),
            "phase_F_rad": self.phase_F_rad.tolist(),
            "sharpness_before": self.sharpness_before,
            "sharpness_after": self.sharpness_after,
            "sharpness_gain": self.sharpness_gain,
            "n_scatterers": int(self.scatterers_RA.shape[0]),
        }


# ----------------------------------------------------------------------------------------------
# building blocks


def frames_of(aperture: SyntheticAperture) -> list[np.ndarray]:
    """The aperture's ADC cubes ``adc_CVS``, one per frame (views, no copy)."""
    F, C, V = aperture.n_frames, aperture.n_loops, aperture.n_virtual
    return list(aperture.x_NS.reshape(F, C, V, -1))


def refined_aperture(aperture: SyntheticAperture, v_FR_m_s: np.ndarray, phase_F_rad: np.ndarray | None = None) -> SyntheticAperture:
    """The same window rebuilt with velocities ``v_FR_m_s`` and frame ``f`` multiplied by
    :math:`e^{j\\phi_f}` (a constant phase per element commutes with the range FFT)."""
    F = aperture.n_frames
    # the geometry only: the samples were validated when ``aperture`` was built, so the window is
    # rebuilt on zero-strided stand-in cubes and the samples are taken over (or phase-rotated) once
    blank_CVS = np.broadcast_to(np.zeros((1, 1, 1), dtype=np.complex64), aperture.radar.adc_shape)
    ap = build_aperture(aperture.radar, [blank_CVS] * F, aperture.t0_s, v_FR_m_s, n_frames=F)
    x = aperture.x_NS
    if phase_F_rad is not None and np.any(phase_F_rad):
        x = (x.reshape(F, -1, x.shape[1]) * cexp(np.asarray(phase_F_rad))[:, None, None]).reshape(x.shape)
    return SyntheticAperture(
        ap.radar, x, ap.q_N3, ap.tx_N3, ap.rx_N3, ap.origin_R, ap.t0_s, ap.v_FR_m_s,
        ap.n_frames, ap.n_loops, ap.n_virtual,
    )


@dataclass(frozen=True)
class StrongScatterers:
    """Strong scatterers found on the detection map: range [m], angle [rad] (image frame), power [dB
    above the map's median], and the range-compressed elements they were found on."""

    range_m: np.ndarray
    angle_rad: np.ndarray
    peak_db: np.ndarray
    median_db: float


def _frame_centres(aperture: SyntheticAperture) -> np.ndarray:
    return aperture.q_N3.reshape(aperture.n_frames, -1, 3).mean(axis=1)


def detect_strong_scatterers(aperture: SyntheticAperture, y_NR: np.ndarray, config: AutofocusConfig) -> StrongScatterers:
    """Strong point-like returns, robust to the odometry's errors.

    The range profile :math:`\\sum_i |y_i(r)|^2` picks candidate range bins (local maxima); at those
    bins every frame is beamformed far-field as its own sub-aperture (2-3 cm long: coherent whatever
    the frame-to-frame errors), and the frames' powers are summed at the angle under which each of
    them sees the image-frame point :math:`(r, \\theta)` (near field: a frame 6 cm off the centre sees
    a point at 1.5 m 2 deg away). Peaks of that map, ``min_peak_db`` above the median of their range row, are returned
    strongest first, at most ``max_scatterers``, at least 10 deg or 15 cm apart.
    """
    radar = aperture.radar
    kappa = wavenumber_two_way_rad_m(radar)
    F = aperture.n_frames
    Rf = y_NR.shape[1]
    r_axis = np.arange(Rf) * (radar.chirp.max_range_m / Rf)
    y_f = y_NR.view(np.float32)  # (N, 2 Rf): re, im interleaved
    prof_2 = np.ones(y_f.shape[0], dtype=np.float32) @ np.square(y_f)
    prof = (prof_2[0::2] + prof_2[1::2]).astype(float)
    ok = (r_axis >= config.min_range_m) & (r_axis <= 0.97 * radar.chirp.max_range_m)
    nb = config.range_upsample
    loc = np.ones(Rf, dtype=bool)
    for s in range(1, nb + 1):  # local maximum over +- one native bin (loop over shifts, not samples)
        loc &= prof >= np.roll(prof, s)
        loc &= prof >= np.roll(prof, -s)
    cand = np.flatnonzero(ok & loc)
    if cand.size == 0:
        return StrongScatterers(np.zeros(0), np.zeros(0), np.zeros(0), float("nan"))
    cand = cand[np.argsort(prof[cand])[::-1][: 2 * config.max_scatterers + 2]]
    # per-frame sub-aperture beams at those bins, on a fine-enough grid for the frame beams
    th = np.deg2rad(np.arange(-75.0, 75.0 + 1e-9, config.detect_step_deg))
    C, V = aperture.n_loops, aperture.n_virtual
    dec = max(1, C // 25)  # every dec-th loop: each loop fills its own 8-element array, no grating lobes
    q_FJ3 = aperture.q_N3.reshape(F, C, V, 3)[:, ::dec].reshape(F, -1, 3)
    c_F3 = aperture.q_N3.reshape(F, -1, 3).mean(axis=1)
    E_FKJ = sub_steering_MKJ(q_FJ3 - c_F3[:, None, :], th, kappa, q_FJ3.shape[1] // V, V)
    y_FJr = y_NR.reshape(F, C, V, Rf)[:, ::dec][..., cand].reshape(F, -1, cand.size)
    b_FKr = np.matmul(E_FKJ, y_FJr)
    p_FKr = b_FKr.real**2 + b_FKr.imag**2
    # frame f sees the image point (r, theta) at angle theta_f: interpolate its beam there
    r_c = r_axis[cand]
    P_rK3 = np.stack([r_c[:, None] * np.cos(th)[None, :], r_c[:, None] * np.sin(th)[None, :], np.zeros((cand.size, th.size))], -1)
    d = P_rK3[None] - c_F3[:, None, None, :]
    th_FrK = np.arctan2(d[..., 1], d[..., 0])
    fk = (th_FrK - th[0]) / (th[1] - th[0])
    k0 = np.clip(np.floor(fk).astype(int), 0, th.size - 2)
    w = np.clip(fk - k0, 0.0, 1.0)
    f_idx = np.arange(F)[:, None, None]
    r_idx = np.arange(cand.size)[None, :, None]
    pmap = ((1 - w) * p_FKr[f_idx, k0, r_idx] + w * p_FKr[f_idx, k0 + 1, r_idx]).sum(axis=0)  # (r, K)
    med = float(np.median(pmap))
    med_r = np.median(pmap, axis=1, keepdims=True)
    if not med > 0 or not np.all(med_r > 0):
        return StrongScatterers(np.zeros(0), np.zeros(0), np.zeros(0), float("nan"))
    # against the median of its own range row: an extended return (the floor, a wall) fills its row
    # with speckle whose peaks stand only a few dB above the row's median; a point stands 20-40 dB
    db = 10 * np.log10(np.maximum(pmap, 1e-30) / med_r)
    floor_db = max(config.min_peak_db, float(db.max()) - config.max_dynamic_range_db)
    peak = (db >= np.roll(db, 1, axis=1)) & (db >= np.roll(db, -1, axis=1)) & (db >= floor_db)
    peak[:, [0, -1]] = False
    ir, ik = np.nonzero(peak)
    order = np.argsort(db[ir, ik])[::-1]
    keep_r, keep_a, keep_db = [], [], []
    for j in order:  # non-maximum suppression over a handful of candidates
        r, a = r_c[ir[j]], th[ik[j]]
        # the frame beams' sidelobes (rect taper, -13 dB) of a stronger scatterer at the same range
        if any(abs(r - r2) < 0.15 and abs(a - a2) < np.deg2rad(10.0) for r2, a2 in zip(keep_r, keep_a)):
            continue
        keep_r.append(r)
        keep_a.append(a)
        keep_db.append(db[ir[j], ik[j]])
        if len(keep_r) == config.max_scatterers:
            break
    return StrongScatterers(np.array(keep_r), np.array(keep_a), np.array(keep_db), 10 * np.log10(med))


def pixel_contributions(aperture: SyntheticAperture, y_NR: np.ndarray, p_P3: np.ndarray, loops_per_block: int) -> tuple[np.ndarray, np.ndarray]:
    """Nominal backprojection contributions summed per block: ``Z_PB`` (P, B) complex64, and the
    block times from the frame start ``t_B`` [s].

    :math:`Z_{pb} = \\frac1N \\sum_{i\\in b} y_i(|\\mathbf p - \\mathbf q_i|)\\, e^{-j\\kappa |\\mathbf p - \\mathbf q_i|}`,
    nearest bin of the up-sampled range profile (as `Backprojection`); blocks are ``loops_per_block``
    consecutive loops of one frame (all their virtual channels).
    """
    radar = aperture.radar
    F, C, V = aperture.n_frames, aperture.n_loops, aperture.n_virtual
    if C % loops_per_block:
        raise AutofocusError(f"loops_per_block {loops_per_block} must divide the {C} chirp loops")
    kappa = wavenumber_two_way_rad_m(radar)
    Rf = y_NR.shape[1]
    q = aperture.q_N3
    p = np.asarray(p_P3, dtype=float)
    # |p - q|^2 = |p|^2 - 2 p.q + |q|^2 as one matrix product (float64: no cancellation trouble at mm)
    R2 = (p * p).sum(axis=1)[:, None] - 2.0 * (p @ q.T) + (q * q).sum(axis=1)[None, :]
    R = np.sqrt(np.maximum(R2, 0.0))
    ir = (R * (Rf / radar.chirp.max_range_m) + 0.5).astype(np.int32)
    np.minimum(ir, Rf - 1, out=ir)
    ir += (np.arange(q.shape[0], dtype=np.int32) * Rf)[None, :]
    z = np.take(y_NR.reshape(-1), ir)
    # phase relative to the pixel's range from the origin: a constant per pixel, |I_p| unchanged,
    # and small enough for float32 cos/sin
    R -= np.linalg.norm(p, axis=1)[:, None]
    R *= -kappa
    z *= cexp(R)
    nb = C // loops_per_block
    Z = z.reshape(p.shape[0], F * nb, loops_per_block * V).sum(axis=-1) * np.float32(1.0 / aperture.n_elements)
    t_CT = radar.chirp_times_s()
    t_B = np.tile(t_CT.mean(axis=1).reshape(nb, loops_per_block).mean(axis=1), F)
    return Z, t_B


def displacement_map_BF(aperture: SyntheticAperture, t_B: np.ndarray) -> np.ndarray:
    """Linear map from per-frame velocity errors to block displacement errors, ``M_BF`` [s]:
    :math:`\\delta\\mathbf q_b = \\sum_g M_{bg}\\, \\delta\\mathbf v_g` (see the module docstring),
    mean over blocks removed (the image frame is centred on the aperture)."""
    F = aperture.n_frames
    B = t_B.size
    nb = B // F
    f_B = np.repeat(np.arange(F), nb)
    dt = np.diff(aperture.t0_s)
    M = np.zeros((B, F))
    for g in range(F - 1):  # loop over frames (5), building a 125 x 5 matrix once
        M[f_B > g, g] = dt[g]
    M[np.arange(B), f_B] += t_B
    return M - M.mean(axis=0, keepdims=True)


def _null_basis(F: int, degree: int) -> np.ndarray:
    """Orthonormal basis (F, F - degree - 1) of the per-frame vectors orthogonal to the
    polynomials of ``degree`` in the frame index (0: zero sum; 1: also no linear trend)."""
    f = np.arange(F, dtype=float) - (F - 1) / 2.0
    P = np.vander(f, degree + 1, increasing=True)
    U, _, _ = np.linalg.svd(np.eye(F) - P @ np.linalg.pinv(P))
    return U[:, : F - degree - 1]


@dataclass(frozen=True)
class _Problem:
    """The small model on the pixels: everything the iterations need."""

    Z_PB: np.ndarray  # (P, B) complex
    u_PF2: np.ndarray  # (P, F, 2) in-plane direction (x, y) of each pixel from each frame's centre
    M_BF: np.ndarray  # (B, F)
    f_B: np.ndarray  # (B,)
    cut_P: np.ndarray  # (P,) scatterer index of each pixel
    w_K: np.ndarray  # (K,) 1 / energy^2 of each cut at the odometry's geometry
    kappa: float
    Q_FG: np.ndarray  # velocity deviations: zero-mean basis (F, F-1)
    Q_FH: np.ndarray  # phases: zero mean, no trend (F, F-2) (a phase trend only rotates the image)
    sigma_2: np.ndarray  # (2,) per-frame sigma x, y
    prior_weight: float
    U_PL: np.ndarray = field(init=False, repr=False)  # (P, 3F): [u_x per frame, u_y per frame, 1 per frame]

    def __post_init__(self) -> None:
        P, F, _ = self.u_PF2.shape
        U = np.concatenate([self.u_PF2[:, :, 0], self.u_PF2[:, :, 1], np.ones((P, F))], axis=1)
        object.__setattr__(self, "U_PL", np.ascontiguousarray(U))

    def _rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Row of ``U_PL`` that block b's x, y and phase terms use."""
        F = self.u_PF2.shape[1]
        return self.f_B, F + self.f_B, 2 * F + self.f_B

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        G = self.Q_FG.shape[1]
        dv_F2 = self.Q_FG @ theta[: 2 * G].reshape(G, 2)
        phi_F = self.Q_FH @ theta[2 * G :]
        return dv_F2, phi_F

    def sharpness(self, I_P: np.ndarray) -> float:
        e = I_P.real**2 + I_P.imag**2
        return float(np.dot(np.bincount(self.cut_P, e * e, minlength=self.w_K.size), self.w_K))

    def image(self, theta: np.ndarray, dv_mean_2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dv_F2, phi_F = self.unpack(theta)
        dq_B2 = self.M_BF @ (dv_F2 + dv_mean_2[None, :])
        # psi_pb = kappa u_{p f(b)} . dq_b + phi_{f(b)} as one (P, 3F) x (3F, B) product, D block-sparse
        B = self.f_B.size
        rx, ry, rp = self._rows()
        b = np.arange(B)
        D = np.zeros((self.U_PL.shape[1], B))
        D[rx, b] = self.kappa * dq_B2[:, 0]
        D[ry, b] = self.kappa * dq_B2[:, 1]
        D[rp, b] = phi_F[self.f_B]
        psi = self.U_PL @ D
        W = self.Z_PB * cexp(psi)
        return W.sum(axis=1), W

    def loss_grad(self, theta: np.ndarray, dv_mean_2: np.ndarray) -> tuple[float, np.ndarray]:
        I, W = self.image(theta, dv_mean_2)
        e = I.real**2 + I.imag**2
        S = float(np.dot(np.bincount(self.cut_P, e * e, minlength=self.w_K.size), self.w_K))
        dv_F2, _ = self.unpack(theta)
        prior = 0.5 * self.prior_weight * float(np.sum((dv_F2 / self.sigma_2) ** 2))
        if not S > 0:
            return prior, np.zeros_like(theta)
        # d(-log S)/d psi_pb = -(4 w |I|^2 / S) Re(conj(I) j W) = (4 w |I|^2 / S) Im(conj(I) W)
        c_P = (4.0 / S) * self.w_K[self.cut_P] * e
        Gm = c_P[:, None] * (np.conj(I)[:, None] * W).imag
        T = self.U_PL.T @ Gm  # (3F, B): sum_p u_x Gm, sum_p u_y Gm, sum_p Gm, for every frame row
        rx, ry, rp = self._rows()
        b = np.arange(self.f_B.size)
        g_B2 = self.kappa * np.stack([T[rx, b], T[ry, b]], axis=1)
        g_F2 = self.M_BF.T @ g_B2 + self.prior_weight * dv_F2 / self.sigma_2**2
        g_phi_F = np.bincount(self.f_B, T[rp, b], minlength=self.Q_FG.shape[0])
        grad = np.concatenate([(self.Q_FG.T @ g_F2).reshape(-1), self.Q_FH.T @ g_phi_F])
        return -np.log(S) + prior, grad


def _arc_points(range_m: float, angles_rad: np.ndarray) -> np.ndarray:
    return np.stack([range_m * np.cos(angles_rad), range_m * np.sin(angles_rad), np.zeros_like(angles_rad)], axis=-1)


def _peaks_within(mag: np.ndarray, drop_db: float) -> np.ndarray:
    """Local maxima of a cut (ends excluded) within ``drop_db`` of its maximum."""
    loc = np.flatnonzero((mag[1:-1] > mag[:-2]) & (mag[1:-1] >= mag[2:])) + 1
    return loc[mag[loc] >= mag.max() * 10 ** (-drop_db / 20)]


def cut_spans(aperture: SyntheticAperture, y_NR: np.ndarray, sc: StrongScatterers, config: AutofocusConfig) -> np.ndarray:
    """Angular span (K, 2) [rad] of the cut through each detection, from the odometry's coherent image.

    The detection map (frame beams, 3 deg wide) sees a pair of targets 2-4 deg apart as one blob
    between them. The coherent image of the odometry's geometry (5 mm/s errors blur it by a
    fraction of a degree, not by degrees) is evaluated over ``+- group_half_width_deg`` (0.1 deg
    steps); the cut spans all its peaks within ``group_db`` of the strongest, plus
    ``cut_half_width_deg`` either side. A fixed cut centred between the members ended on them: the
    sharpness could then grow by pulling both into the cut's middle (issue #23: autofocus resolved
    fewer pairs than the raw odometry). Now every member sits a half-width inside its cut.
    """
    hw = np.deg2rad(config.cut_half_width_deg)
    off = np.deg2rad(np.arange(-config.group_half_width_deg, config.group_half_width_deg + 1e-9, 0.1))
    a_KA = sc.angle_rad[:, None] + off[None, :]
    pts = np.concatenate([_arc_points(r, a) for r, a in zip(sc.range_m, a_KA)])  # a handful of arcs
    Z, _ = pixel_contributions(aperture, y_NR, pts, config.loops_per_block)
    mag_KA = np.abs(Z.sum(axis=1)).reshape(a_KA.shape)
    out = np.empty((sc.range_m.size, 2))
    for k in range(sc.range_m.size):  # a handful of detections
        pk = _peaks_within(mag_KA[k], config.group_db)
        ang = a_KA[k, pk] if pk.size else sc.angle_rad[k : k + 1]
        out[k] = ang.min() - hw, ang.max() + hw
    return out


def _cut_points(sc: StrongScatterers, config: AutofocusConfig, spans_K2: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (P, 3) of the angular cuts through every scatterer (image plane z = 0), their cut
    index (P,) and angle (P,) [rad]; cut k spans ``spans_K2[k]`` (default: +- the half width)."""
    if spans_K2 is None:
        hw = np.deg2rad(config.cut_half_width_deg)
        spans_K2 = np.stack([sc.angle_rad - hw, sc.angle_rad + hw], axis=1)
    step = np.deg2rad(config.cut_step_deg)
    angs = [np.arange(lo, hi + 1e-9, step) for lo, hi in spans_K2]
    p = np.concatenate([_arc_points(r, a) for r, a in zip(sc.range_m, angs)])
    cut = np.repeat(np.arange(sc.range_m.size), [a.size for a in angs])
    return p, cut, np.concatenate(angs)


def physical_array_angles(aperture: SyntheticAperture, y_NR: np.ndarray, sc: StrongScatterers, config: AutofocusConfig) -> np.ndarray:
    """Angle [rad] of each scatterer seen by the physical 8-element array alone (no motion).

    Delay-and-sum over the V virtual channels of every chirp (TX-time displacement removed with
    the odometry's velocity, 0.1 mm), power summed over chirps at the scatterer's range bin from
    each frame's centre, on a 0.5 deg grid +- 8 deg around the synthetic angle (the beam is 13 deg wide); the
    peak is refined by a parabola through its neighbours (log power).
    """
    radar = aperture.radar
    kappa = wavenumber_two_way_rad_m(radar)
    F, C, V = aperture.n_frames, aperture.n_loops, aperture.n_virtual
    Rf = y_NR.shape[1]
    q_FCV3 = aperture.q_N3.reshape(F, C, V, 3)
    d_V3 = (q_FCV3 - q_FCV3.mean(axis=2, keepdims=True))[F // 2, C // 2]
    c_F3 = q_FCV3.mean(axis=(1, 2))
    out = np.full(sc.range_m.size, np.nan)
    step = np.deg2rad(0.5)
    for k in range(sc.range_m.size):  # a handful of scatterers
        s = sc.range_m[k] * np.array([np.cos(sc.angle_rad[k]), np.sin(sc.angle_rad[k]), 0.0])
        dvec = s[None, :] - c_F3
        r_F = np.linalg.norm(dvec, axis=1)
        ir = np.clip(np.rint(r_F * Rf / radar.chirp.max_range_m).astype(int), 0, Rf - 1)
        th_F = np.arctan2(dvec[:, 1], dvec[:, 0])
        offs = np.arange(-16, 17) * step
        y_FCV = y_NR.reshape(F, C, V, Rf)[np.arange(F), :, :, ir]  # (F, C, V)
        # each frame's own direction: steer around th_F + offs, sum power over frames and chirps
        ang = th_F[:, None] + offs[None, :]
        ph = kappa * (np.cos(ang)[..., None] * d_V3[None, None, :, 0] + np.sin(ang)[..., None] * d_V3[None, None, :, 1])
        E_FKV = cexp(ph)
        b = np.matmul(E_FKV, y_FCV.astype(np.complex64).transpose(0, 2, 1))  # (F, K, C)
        pw = (b.real**2 + b.imag**2).sum(axis=(0, 2))
        j = int(np.argmax(pw))
        if 0 < j < offs.size - 1:
            l, c, r = np.log(pw[j - 1 : j + 2])
            den = l - 2 * c + r
            frac = 0.5 * (l - r) / den if den < 0 else 0.0
        else:
            continue  # on the edge of the search: no angle
        # back to the image-frame angle of the point (offset from each frame's direction is common)
        out[k] = sc.angle_rad[k] + (offs[j] + frac * step)
    return out


def doppler_mean_velocity_error(
    aperture: SyntheticAperture, y_NR: np.ndarray, sc: StrongScatterers, theta_syn_K: np.ndarray, config: AutofocusConfig
) -> np.ndarray:
    """The Doppler-azimuth second opinion: window-mean velocity error (3,) [m/s], z = 0 (NaN if < 1 scatterer).

    The synthetic angle is where the assumed motion explains the scatterer's phase history (its
    Doppler); the physical array's angle is independent of the motion. With the platform moving along
    radar y at :math:`v_y`, :math:`v_y(\\sin\\theta^{phys} - \\sin\\theta^{syn}) = \\sin\\theta^{syn}\\, \\delta v_y +
    \\cos\\theta^{syn}\\, \\delta v_x` for every static scatterer; solved by least squares, ``x`` only
    when the scatterers span less than 0.3 in sine.
    """
    n = theta_syn_K.size
    if n == 0:
        return np.full(3, np.nan)
    th_phys = physical_array_angles(aperture, y_NR, sc, config)
    v = aperture.v_FR_m_s.mean(axis=0)
    speed = float(np.hypot(v[0], v[1]))
    if speed < 1e-3:
        return np.full(3, np.nan)
    # rotate into the motion's frame: along-track axis a, cross-track c (in the azimuth plane)
    psi = np.arctan2(v[1], v[0])  # direction of motion, pi/2 for pure +y
    rel_syn = theta_syn_K - psi + np.pi / 2
    rel_phys = th_phys - psi + np.pi / 2
    with np.errstate(invalid="ignore"):
        good = np.isfinite(rel_phys) & np.isfinite(rel_syn) & (np.abs(th_phys - theta_syn_K) <= np.deg2rad(config.max_phys_syn_deg))
    if not np.any(good):
        return np.full(3, np.nan)
    rel_syn, rel_phys = rel_syn[good], rel_phys[good]
    lhs = speed * (np.sin(rel_phys) - np.sin(rel_syn))
    # error along track (scale), and across track (rotation): lhs = sin * d_along + cos * d_cross
    A = np.stack([np.sin(rel_syn), np.cos(rel_syn)], axis=1)
    if rel_syn.size < 3 or np.ptp(np.sin(rel_syn)) < 0.5:
        d_along, d_cross = 0.0, float(np.median(lhs / np.cos(rel_syn)))
    else:
        d_along, d_cross = np.linalg.lstsq(A, lhs, rcond=None)[0]
    # back to radar axes: along-track unit (cos psi, sin psi), cross-track = along rotated by -90 deg
    e_a = np.array([np.cos(psi), np.sin(psi)])
    e_c = np.array([np.sin(psi), -np.cos(psi)])
    # with an estimate biased by dv the image is formed from v + dv: the error to remove is -dv
    dv = -(d_along * e_a + d_cross * e_c)
    return np.array([dv[0], dv[1], 0.0])


# ----------------------------------------------------------------------------------------------
# the stage


def autofocus(
    aperture: SyntheticAperture,
    kind: AutofocusKind = AutofocusKind.SHARPNESS,
    config: AutofocusConfig = AutofocusConfig(),
    *,
    range_window: RangeWindow = RangeWindow.HANN,
) -> AutofocusResult:
    """Refine a window's per-frame velocities and phases from its own data (see the module docstring).

    Parameters
    ----------
    aperture : the window built from the odometry's velocities.
    kind : ``NONE`` (returns the input), ``SHARPNESS``, ``SHARPNESS_DOPPLER``.
    config : thresholds, the odometry's uncertainty, the grid of the cuts.
    range_window : range taper of the range compression (as the beamformer's).

    Returns
    -------
    AutofocusResult
        The refined velocities and phases, sharpness before and after, refused + reason, and the
        aperture to image.
    """
    kind = AutofocusKind(getattr(kind, "value", kind))
    v0 = np.array(aperture.v_FR_m_s, dtype=float)
    F = aperture.n_frames
    nan3 = np.full(3, np.nan)

    def result(refused, reason, detail, sb=float("nan"), sa=float("nan"), sc_RA=np.zeros((0, 2)), v=v0, phi=None,
               ap=aperture, dop=nan3, it=0):
        phi = np.zeros(F) if phi is None else phi
        r = AutofocusResult(kind, v0, v, phi, sb, sa, refused, reason, detail, sc_RA, dop, ap, it)
        (log.info if refused else log.debug)("autofocus %s: %s", "refused" if refused else "applied", detail)
        return r

    if kind is AutofocusKind.NONE:
        return result(False, None, "autofocus off", sb=float("nan"), sa=float("nan"))
    if F < 2:
        raise AutofocusError(f"autofocus needs a window of >= 2 frames, got {F}")
    if aperture.n_loops % config.loops_per_block:
        raise AutofocusError(f"loops_per_block {config.loops_per_block} must divide the {aperture.n_loops} chirp loops")
    radar = aperture.radar
    kappa = wavenumber_two_way_rad_m(radar)
    n_fft = radar.chirp.n_samples * config.range_upsample
    y_NR = range_compress(aperture.x_NS, radar, n_fft=n_fft, window=range_window)

    sc = detect_strong_scatterers(aperture, y_NR, config)
    if sc.range_m.size == 0:
        return result(True, AutofocusRefusal.NO_STRONG_SCATTERER,
                      f"no scatterer {config.min_peak_db:.0f} dB above the median of its range "
                      f"(beyond {config.min_range_m} m): velocity left at the odometry's")
    sc_RA = np.stack([sc.range_m, sc.angle_rad], axis=1)
    spans = cut_spans(aperture, y_NR, sc, config)
    p_P3, cut_P, ang_P = _cut_points(sc, config, spans)
    Z, t_B = pixel_contributions(aperture, y_NR, p_P3, config.loops_per_block)
    I0 = Z.sum(axis=1)
    # normalise each cut by its coherent upper bound sum_p (sum_b |Z_pb|)^2, which no geometry
    # changes: pulling a neighbour's energy into a weak cut cannot pay
    E_K = np.bincount(cut_P, np.abs(Z).sum(axis=1) ** 2, minlength=sc.range_m.size)
    w_K = 1.0 / np.maximum(E_K, 1e-30) ** 2
    B = t_B.size
    nb = B // F
    f_B = np.repeat(np.arange(F), nb)
    c_F3 = _frame_centres(aperture)
    d = p_P3[:, None, :2] - c_F3[None, :, :2]
    u_PF2 = d / np.linalg.norm(d, axis=-1, keepdims=True)
    prob = _Problem(
        Z.astype(np.complex128), u_PF2, displacement_map_BF(aperture, t_B), f_B, cut_P, w_K, kappa,
        _null_basis(F, 0), _null_basis(F, 1), np.asarray(config.odometry.frame_sigma_m_s[:2]), config.prior_weight,
    )
    s_before = prob.sharpness(I0)

    # second opinion on the window mean (the part sharpness cannot see)
    dv_mean = np.zeros(3)
    dop = nan3
    # initialisation (phase-gradient style): align the frames' sub-images at the strongest pixel
    G, H = F - 1, F - 2
    Zf = np.stack([Z[:, f_B == f].sum(axis=1) for f in range(F)], axis=1)  # (P, F), 5 frames
    k0 = cut_P == 0
    j = int(np.argmax(np.abs(I0[k0])))
    phi0 = -np.angle(Zf[np.flatnonzero(k0)[j]])
    theta0 = np.concatenate([np.zeros(2 * G), prob.Q_FH.T @ np.unwrap(phi0 - phi0[0])])
    # two starts (the odometry, and PGA-aligned phases), one run from the better of them
    th_zero = np.zeros(2 * G + H)
    th_init = min((th_zero, theta0), key=lambda t: prob.loss_grad(t, dv_mean[:2])[0])
    # BFGS: 11 parameters, so its dense update is cheaper than L-BFGS-B's per-call overhead. It runs
    # on the velocity deviations in units of the odometry's sigma (phases in rad): both then move by
    # O(1) per step, so BFGS's unit initial Hessian fits and its line searches need few evaluations
    scale = np.concatenate([np.tile(prob.sigma_2, G), np.ones(H)])

    def loss_grad_scaled(xi: np.ndarray) -> tuple[float, np.ndarray]:
        f, g = prob.loss_grad(xi * scale, dv_mean[:2])
        return f, g * scale

    best = scipy.optimize.minimize(loss_grad_scaled, th_init / scale, jac=True, method="BFGS",
                                   options={"maxiter": config.max_iter, "gtol": 1e-3})
    best.x = best.x * scale
    dv_F2, phi_F = prob.unpack(best.x)

    if kind is AutofocusKind.SHARPNESS_DOPPLER:
        # synthetic angles of the scatterers after the sharpness stage (peak of each focused cut)
        I1, _ = prob.image(best.x, np.zeros(2))
        mag = np.abs(I1)
        theta_syn = np.full(sc.range_m.size, np.nan)
        for k in range(sc.range_m.size):  # a handful of cuts
            mk, ak = mag[cut_P == k], ang_P[cut_P == k]
            pk = _peaks_within(mk, config.group_db)
            # two targets in the physical array's 13 deg beam bias its angle: only a lone peak votes
            if pk.size <= 1 or np.ptp(ak[pk]) < np.deg2rad(1.0):
                theta_syn[k] = ak[int(np.argmax(mk))]
        dop = doppler_mean_velocity_error(aperture, y_NR, sc, theta_syn, config)
        if np.all(np.isfinite(dop)):
            dv_mean = dop

    v1 = v0.copy()
    v1[:, :2] += dv_F2 + dv_mean[None, :2]
    ap1 = refined_aperture(aperture, v1, phi_F)
    # sharpness of the refined window on the same pixels, from the model (its linearisation is
    # exact to a correlation of 1 - 1e-6 at 5 mm/s against a rebuilt aperture: tests/test_autofocus.py)
    theta_all = best.x
    s_after = prob.sharpness(prob.image(theta_all, dv_mean[:2])[0])
    # the refined image frame is centred on the refined aperture: the same pixels, up to < 1 mm
    dv_frames = v1 - v0
    sig_f = np.asarray(config.odometry.frame_sigma_m_s)
    sig_m = config.odometry.window_mean_sigma_m_s(F)
    z_frames = np.abs(dv_frames - dv_frames.mean(axis=0)) / sig_f
    z_mean = np.abs(dv_frames.mean(axis=0)) / sig_m
    common = dict(sb=s_before, sa=s_after, sc_RA=sc_RA, dop=dop, it=int(best.nit))
    if not s_after > config.min_gain * s_before:
        return result(True, AutofocusRefusal.NOT_SHARPER,
                      f"refined window not sharper (sharpness {s_after:.3g} vs {s_before:.3g} at the odometry's): kept the odometry",
                      **common)
    if z_frames.max() > config.n_sigma or z_mean.max() > config.n_sigma:
        return result(True, AutofocusRefusal.BEYOND_ODOMETRY_UNCERTAINTY,
                      f"refinement moves a frame velocity by {z_frames.max():.1f} sigma and the window mean by "
                      f"{z_mean.max():.1f} sigma (limit {config.n_sigma:g}): kept the odometry", **common)
    detail = (f"{sc.range_m.size} scatterers, sharpness x{s_after / s_before:.2f}, window-mean velocity "
              f"change {np.round(dv_frames.mean(axis=0) * 1e3, 1).tolist()} mm/s, frame deviations up to "
              f"{np.abs(dv_frames - dv_frames.mean(axis=0)).max() * 1e3:.1f} mm/s")
    return result(False, None, detail, v=v1, phi=phi_F, ap=ap1, **common)
