"""Benchmark of the synthetic-array imaging: beamwidths, speed, odometry sensitivity, near field.

``bench_imaging() -> dict`` (for ``uavsar bench imaging --json``). Everything is measured on
emulated windows (``radar_emulator.adc``, ideal receiver unless stated) of the IWR1843 moving to
its left, 5 frames (0.5 s). See ``docs/sar.md`` for what each number means.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from radar_emulator.adc import IDEAL, ConstantVelocityPose, Impairments, PointScatterers, synthesize_adc
from uavsar.radar_config import RadarConfig, iwr1843
from uavsar.sar.beamformers import AngleGrid, Backprojection, CartesianGrid, DelayAndSum, physical_array_image
from uavsar.sar.geometry import SyntheticAperture, build_aperture
from uavsar.sar.imaging import normalised_image
from uavsar.sar.oracle import backprojection_loop, das_loop

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------------------------
# emulated windows


@dataclass(frozen=True)
class EmulatedWindow:
    """Five emulated frames and their truth: cubes, start times, true radar-frame velocity per frame."""

    radar: RadarConfig
    frames: list
    t0_s: np.ndarray
    v_true_FR_m_s: np.ndarray


def emulate_window(
    radar: RadarConfig,
    targets_R: np.ndarray,
    rng: np.random.Generator,
    *,
    v_R_m_s: tuple[float, float, float] = (0.0, 0.3, 0.0),
    amp: np.ndarray | None = None,
    n_frames: int = 5,
    t_start_s: float = 0.0,
    impairments: Impairments = IDEAL,
    scatterers=None,
) -> EmulatedWindow:
    """Emulate ``n_frames`` consecutive frames of a radar in constant-velocity motion.

    The world frame is the radar frame at ``t_start_s`` (``R_WR`` = identity: looking along world
    +x, moving along +y is moving to the radar's left). ``targets_R`` (K, 3) are static point
    scatterers [m] with amplitudes ``amp`` (sqrt RCS, default 1 m); ``scatterers`` (anything with
    ``pos_W``/``amp``) replaces them.
    """
    sc = scatterers
    if sc is None:
        pos = np.atleast_2d(np.asarray(targets_R, dtype=float))
        sc = PointScatterers(pos, np.ones(pos.shape[0]) if amp is None else np.asarray(amp, dtype=float))
    pose = ConstantVelocityPose((0.0, 0.0, 0.0), tuple(float(x) for x in v_R_m_s), t_ref_s=t_start_s)
    t0 = t_start_s + radar.frame.frame_period_s * np.arange(n_frames)
    frames = [synthesize_adc(radar, pose, float(t), sc, rng, impairments).adc_CVS for t in t0]
    return EmulatedWindow(radar, frames, t0, np.tile(np.asarray(v_R_m_s, dtype=float), (n_frames, 1)))


def aperture_centre_R(radar: RadarConfig, v_R_m_s, n_frames: int = 5) -> np.ndarray:
    """Where the image-frame origin (aperture centroid) lies in the start radar frame, for constant v."""
    zeros = [np.zeros(radar.adc_shape, dtype=np.complex64)] * n_frames
    t0 = radar.frame.frame_period_s * np.arange(n_frames)
    return build_aperture(radar, zeros, t0, np.tile(np.asarray(v_R_m_s, float), (n_frames, 1))).origin_R


def target_at(radar: RadarConfig, range_m: float, angle_deg: float, v_R_m_s=(0.0, 0.3, 0.0)) -> np.ndarray:
    """A point at ``range_m``, ``angle_deg`` from the aperture centre, in the start radar frame."""
    a = np.deg2rad(angle_deg)
    return aperture_centre_R(radar, v_R_m_s) + range_m * np.array([np.cos(a), np.sin(a), 0.0])


# ----------------------------------------------------------------------------------------------
# measurements on beam cuts


def hpbw_deg(mag: np.ndarray, angles_deg: np.ndarray) -> float:
    """Half-power (-3 dB) width of the lobe around the maximum of ``mag`` (linear magnitude) [deg].

    Crossings located by linear interpolation of the power in dB between grid points; NaN when
    the lobe does not fall 3 dB inside the cut.
    """
    p = 20 * np.log10(np.maximum(np.abs(mag), 1e-30))
    i = int(np.argmax(p))
    level = p[i] - 3.0103
    below = p < level
    left = np.flatnonzero(below[:i])
    right = np.flatnonzero(below[i:])
    if left.size == 0 or right.size == 0:
        return float("nan")
    l1 = left[-1]
    r1 = i + right[0]

    def cross(a: int, b: int) -> float:
        return angles_deg[a] + (level - p[a]) * (angles_deg[b] - angles_deg[a]) / (p[b] - p[a])

    return float(cross(r1 - 1, r1) - cross(l1, l1 + 1))


def pslr_db(mag: np.ndarray) -> float:
    """Peak sidelobe ratio of a cut [dB, <= 0]: highest local maximum outside the main lobe (bounded by
    the first minima either side of the peak) relative to the peak; -inf if there is none."""
    m = np.abs(mag)
    i = int(np.argmax(m))
    lo = i
    while lo > 0 and m[lo - 1] <= m[lo]:
        lo -= 1
    hi = i
    while hi < m.size - 1 and m[hi + 1] <= m[hi]:
        hi += 1
    side = np.concatenate([m[:lo], m[hi + 1 :]])
    if side.size == 0 or side.max() <= 0:
        return float("-inf")
    return float(20 * np.log10(side.max() / m[i]))


def _arc(range_m: float, angles_deg: np.ndarray) -> np.ndarray:
    a = np.deg2rad(angles_deg)
    return np.stack([range_m * np.cos(a), range_m * np.sin(a), np.zeros_like(a)], axis=-1)


@dataclass(frozen=True)
class PeakMeasure:
    """A point target's image: peak (image frame) [m], angular and cross-range -3 dB width, PSLR."""

    peak_XY_m: tuple[float, float]
    hpbw_deg: float
    cross_range_width_m: float
    pslr_db: float


def measure_das(ap: SyntheticAperture, truth_img: np.ndarray, half_width_deg: float, step_deg: float) -> PeakMeasure:
    """Far-field DAS on a fine angle grid around the truth's direction, 8x range up-sampling."""
    r0 = float(np.hypot(truth_img[0], truth_img[1]))
    a0 = float(np.rad2deg(np.arctan2(truth_img[1], truth_img[0])))
    # grid centre off the truth by a fraction of a step, so that an exact hit is not by construction
    grid = AngleGrid.around(a0 + 0.37 * step_deg, half_width_deg, step_deg)
    img = DelayAndSum(angles=grid, n_fft=8 * ap.radar.chirp.n_samples)(ap)
    mag = np.abs(img.img_RA)
    ir, ia = np.unravel_index(int(np.argmax(mag)), mag.shape)
    r, th = img.range_m[ir], img.angle_rad[ia]
    w = hpbw_deg(mag[ir], grid.angles_deg)
    return PeakMeasure((float(r * np.cos(th)), float(r * np.sin(th))), w, float(r * np.deg2rad(w)), pslr_db(mag[ir]))


def measure_backprojection(
    ap: SyntheticAperture, truth_img: np.ndarray, half_width_deg: float, step_deg: float, bp: Backprojection | None = None
) -> PeakMeasure:
    """Backprojection on a fine polar patch around the truth (ranges +-0.3 m at 5 mm, fine angles).

    Range up-sampling 8x (1.7 cm look-up steps), as the DAS measurement's 720-point range FFT, so
    both peak positions are quantised alike (+-0.85 cm in range).
    """
    bp = bp or Backprojection(range_upsample=8)
    r0 = float(np.hypot(truth_img[0], truth_img[1]))
    a0 = float(np.rad2deg(np.arctan2(truth_img[1], truth_img[0])))
    ang = AngleGrid.around(a0 + 0.37 * step_deg, half_width_deg, step_deg).angles_deg
    rr = r0 + 0.37 * 0.005 + np.arange(-0.3, 0.3001, 0.005)
    pts = np.stack([_arc(r, ang) for r in rr])  # (nr, na, 3), building the patch only
    mag = np.abs(bp.at_points(ap, pts))
    ir, ia = np.unravel_index(int(np.argmax(mag)), mag.shape)
    r, th = rr[ir], np.deg2rad(ang[ia])
    w = hpbw_deg(mag[ir], ang)
    return PeakMeasure((float(r * np.cos(th)), float(r * np.sin(th))), w, float(r * np.deg2rad(w)), pslr_db(mag[ir]))


def _err_m(m: PeakMeasure, truth_img: np.ndarray) -> float:
    return float(np.hypot(m.peak_XY_m[0] - truth_img[0], m.peak_XY_m[1] - truth_img[1]))


# ----------------------------------------------------------------------------------------------
# the benchmark


def _best_ms(fn, repeats: int, clock=time.perf_counter) -> float:
    """Best of ``repeats`` calls after one warm-up [ms]; ``clock`` wall (default) or process CPU time."""
    fn()
    best = np.inf
    for _ in range(repeats):
        t = clock()
        fn()
        best = min(best, clock() - t)
    return float(best * 1e3)


def bench_beamwidth(radar: RadarConfig, rng: np.random.Generator, speed_m_s: float = 0.3, range_m: float = 10.0) -> dict:
    """HPBW of the physical 8-element array and of the 5-frame synthetic array, target at boresight."""
    v = (0.0, speed_m_s, 0.0)
    tgt = target_at(radar, range_m, 0.0, v)
    win = emulate_window(radar, tgt, rng, v_R_m_s=v)
    ap = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)
    truth = ap.target_in_image_frame(tgt)
    fine_phys = AngleGrid.around(0.0, 45.0, 0.05)
    phys = physical_array_image(radar, win.frames[2], fine_phys)
    ir = int(np.argmax(np.abs(phys.img_RA).max(axis=1)))
    hp_phys = hpbw_deg(phys.img_RA[ir], fine_phys.angles_deg)
    das = measure_das(ap, truth, 3.0, 0.005)
    bpm = measure_backprojection(ap, truth, 3.0, 0.005)
    lam = radar.wavelength_m
    L = ap.aperture_length_m
    return {
        "hpbw_deg_physical": hp_phys,
        "hpbw_deg_synthetic": das.hpbw_deg,
        "hpbw_deg_synthetic_backprojection": bpm.hpbw_deg,
        "hpbw_ratio": hp_phys / das.hpbw_deg,
        "hpbw_angle_grid_deg": 0.005,
        "hpbw_target_range_m": range_m,
        "hpbw_speed_m_s": speed_m_s,
        "aperture_length_m": L,
        "hpbw_deg_eq4_one_way": float(np.rad2deg(0.886 * lam / L)),
        "hpbw_deg_two_way_theory": float(np.rad2deg(0.886 * lam / (2 * L))),
        "pslr_db_synthetic": das.pslr_db,
    }


def bench_timing(radar: RadarConfig, rng: np.random.Generator, repeats: int = 15) -> dict:
    """One 5-frame image from the five ADC cubes to the normalised 123 x 246 image, one core."""
    tgts = np.array([[3.0, 1.0, 0.0], [6.0, -2.0, 0.0], [9.0, 0.5, 0.0]])
    win = emulate_window(radar, tgts, rng, impairments=Impairments())
    grid = CartesianGrid()
    das, bp = DelayAndSum(), Backprojection(grid=grid)

    def run(beamformer):
        ap = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)
        return normalised_image(beamformer(ap), radar, grid)

    ap = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)
    with threadpool_limits(1):
        ms_das = _best_ms(lambda: run(das), repeats)
        ms_bp = _best_ms(lambda: run(bp), repeats)
        ms_das_bf = _best_ms(lambda: das(ap), repeats)
        ms_bp_bf = _best_ms(lambda: bp(ap), repeats)
        # CPU time of this process (one thread): what the wall clock would read on an idle core
        cpu_das = _best_ms(lambda: run(das), repeats, time.process_time)
        cpu_bp = _best_ms(lambda: run(bp), repeats, time.process_time)
        t = time.perf_counter()
        das_loop(ap)
        ms_das_loop = (time.perf_counter() - t) * 1e3
        # the per-element backprojection loop is linear in the element count: time a tenth of them
        n_sub = ap.n_elements // 10
        sub = SyntheticAperture(
            radar, ap.x_NS[:n_sub], ap.q_N3[:n_sub], ap.tx_N3[:n_sub], ap.rx_N3[:n_sub], ap.origin_R, ap.t0_s,
            ap.v_FR_m_s, 1, n_sub // ap.n_virtual, ap.n_virtual,
        )
        pts = grid.points_XY3()
        t = time.perf_counter()
        backprojection_loop(sub, pts)
        ms_bp_loop = (time.perf_counter() - t) * 1e3 * ap.n_elements / n_sub
    return {
        "image_ms_das": ms_das,
        "image_ms_backprojection": ms_bp,
        "image_cpu_ms_das": cpu_das,
        "image_cpu_ms_backprojection": cpu_bp,
        "beamform_ms_das": ms_das_bf,
        "beamform_ms_backprojection": ms_bp_bf,
        "loop_ms_das": ms_das_loop,
        "loop_ms_backprojection_extrapolated": ms_bp_loop,
        "speedup_vs_loop": ms_das_loop / ms_das_bf,
        "speedup_vs_loop_backprojection": ms_bp_loop / ms_bp_bf,
        "threads": 1,
        "timing": f"best of {repeats}; *_ms wall clock, *_cpu_ms process CPU time (load-independent)",
    }


def bench_sensitivity(
    radar: RadarConfig,
    rng: np.random.Generator,
    *,
    biases: tuple[float, ...] = (0.0, 0.025, 0.05, 0.075, 0.10),
    jitters_m_s: tuple[float, ...] = (0.0, 0.01, 0.02, 0.03),
    n_seeds: int = 4,
    range_m: float = 8.0,
    angle_deg: float = 20.0,
) -> dict:
    """Odometry errors against image quality (backprojection), target at 8 m, 20 deg, 0.3 m/s.

    Bias: the estimate is ``(1 + b) v`` in every frame (scale error). Jitter: independent Gaussian
    errors of the given standard deviation on each component of each frame's estimate, mean over
    ``n_seeds`` draws.
    """
    v = (0.0, 0.3, 0.0)
    tgt = target_at(radar, range_m, angle_deg, v)
    win = emulate_window(radar, tgt, rng, v_R_m_s=v)
    vt = win.v_true_FR_m_s

    def one(v_est: np.ndarray) -> dict:
        ap = build_aperture(radar, win.frames, win.t0_s, v_est)
        truth = ap.target_in_image_frame(tgt)
        m = measure_backprojection(ap, truth, 4.0, 0.01)
        ang = np.rad2deg(np.arctan2(m.peak_XY_m[1], m.peak_XY_m[0]) - np.arctan2(truth[1], truth[0]))
        return {"hpbw_deg": m.hpbw_deg, "peak_error_m": _err_m(m, truth), "peak_error_deg": float(ang), "pslr_db": m.pslr_db}

    bias_rows = [{"bias": b, **one(vt * (1.0 + b))} for b in biases]
    jitter_rows = []
    for s in jitters_m_s:
        runs = [one(vt + rng.normal(0.0, s, size=vt.shape)) for _ in range(n_seeds if s > 0 else 1)]
        row = {"jitter_m_s": s}
        for key in runs[0]:
            vals = np.array([r[key] for r in runs], dtype=float)
            row[key] = float(np.nanmean(np.abs(vals) if key == "peak_error_deg" else vals))
        jitter_rows.append(row)
    return {
        "target_range_m": range_m,
        "target_angle_deg": angle_deg,
        "speed_m_s": 0.3,
        "beamformer": "backprojection",
        "bias": bias_rows,
        "jitter": jitter_rows,
        "jitter_seeds": n_seeds,
    }


def bench_near_field(radar: RadarConfig, rng: np.random.Generator, ranges_m=(1.5, 8.0), angle_deg: float = 10.0) -> dict:
    """Cross-range width and peak error of both beamformers on point targets at 1.5 m and 8 m."""
    v = (0.0, 0.3, 0.0)
    out = {"angle_deg": angle_deg, "speed_m_s": 0.3}
    for r in ranges_m:
        tgt = target_at(radar, r, angle_deg, v)
        win = emulate_window(radar, tgt, rng, v_R_m_s=v)
        ap = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)
        truth = ap.target_in_image_frame(tgt)
        das = measure_das(ap, truth, 6.0, 0.01)
        bpm = measure_backprojection(ap, truth, 6.0, 0.01)
        out[f"{r:g}m"] = {
            "das_cross_range_width_m": das.cross_range_width_m,
            "backprojection_cross_range_width_m": bpm.cross_range_width_m,
            "das_peak_error_m": _err_m(das, truth),
            "backprojection_peak_error_m": _err_m(bpm, truth),
            "das_hpbw_deg": das.hpbw_deg,
            "backprojection_hpbw_deg": bpm.hpbw_deg,
        }
    return out


def bench_imaging(seed: int = 0, *, sensitivity: bool = True, timing_repeats: int = 15, adaptive: bool = True) -> dict:
    """The imaging benchmark as one JSON-able dict (see the module docstring and docs/sar.md)."""
    radar = iwr1843()
    ss = np.random.SeedSequence(seed).spawn(6)
    rngs = [np.random.default_rng(s) for s in ss]
    out: dict = {"radar": radar.name, "seed": seed}
    out.update(bench_beamwidth(radar, rngs[0]))
    out.update(bench_timing(radar, rngs[1], repeats=timing_repeats))
    out["near_field"] = bench_near_field(radar, rngs[2])
    if sensitivity:
        out["sensitivity"] = bench_sensitivity(radar, rngs[3])
    out["sidelobes"] = bench_sidelobes(radar, rngs[4])
    out["psl_db_untapered"] = out["sidelobes"]["synthetic"]["none"]["psl_db"]
    out["psl_db_taylor"] = out["sidelobes"]["synthetic"]["taylor"]["psl_db"]
    if adaptive:
        out["adaptive"] = bench_adaptive(radar, seed, repeats=max(1, min(timing_repeats, 5)))
    out["targets_met"] = {
        "hpbw_deg_synthetic<=1.5": out["hpbw_deg_synthetic"] <= 1.5,
        "hpbw_ratio>=9": out["hpbw_ratio"] >= 9.0,
        "image_ms_das<=20": out["image_ms_das"] <= 20.0,
        "image_ms_backprojection<=20": out["image_ms_backprojection"] <= 20.0,
        "speedup_vs_loop>=50": out["speedup_vs_loop"] >= 50.0,
        "psl_db_taylor<-25": out["psl_db_taylor"] < -25.0,
    }
    if adaptive:
        ad = out["adaptive"]
        out["targets_met"]["mvdr resolves the 0.5 deg pair where DAS does not"] = (
            ad["pair_0p5deg_resolved_of_8"]["mvdr"] > ad["pair_0p5deg_resolved_of_8"]["das"])
        out["targets_met"]["mvdr finds the 20 dB weaker neighbour where DAS does not"] = (
            ad["weak_20db_found_of_4"]["mvdr"] > ad["weak_20db_found_of_4"]["das"])
    return out


# ----------------------------------------------------------------------------------------------
# sidelobes, tapers and the adaptive beamformers (issue #23)


def local_peaks(mag: np.ndarray) -> np.ndarray:
    """Indices of the local maxima of a cut (strictly above the left neighbour, >= the right)."""
    m = np.abs(np.asarray(mag, dtype=float))
    return np.flatnonzero((m[1:-1] > m[:-2]) & (m[1:-1] >= m[2:])) + 1


def pair_resolved(angles_deg: np.ndarray, mag: np.ndarray, truth_deg: tuple[float, float], tol_deg: float,
                  min_dip_db: float = 3.0, max_drop_db: float = 10.0) -> bool:
    """Two targets are resolved when the cut has a local peak within ``tol_deg`` of each true
    angle, both within ``max_drop_db`` of the cut's maximum, with a dip of at least ``min_dip_db``
    below the weaker of the two between them (a Rayleigh-like criterion on the image itself)."""
    db = 20 * np.log10(np.maximum(np.abs(mag), 1e-30) / np.abs(mag).max())
    loc = local_peaks(mag)
    hit = []
    for t in sorted(truth_deg):
        c = loc[np.abs(angles_deg[loc] - t) <= tol_deg]
        if c.size == 0:
            return False
        hit.append(int(c[np.argmax(db[c])]))
    if hit[0] == hit[1]:
        return False
    lo = min(db[hit[0]], db[hit[1]])
    return bool(lo >= -max_drop_db and lo - db[hit[0] : hit[1] + 1].min() >= min_dip_db)


def weak_target_found(angles_deg: np.ndarray, mag: np.ndarray, strong_deg: float, weak_deg: float,
                      weak_db: float, tol_deg: float, level_tol_db: float = 3.0) -> bool:
    """The weak neighbour is found when the strongest local peak away from the strong target's main
    lobe (beyond ``|weak - strong| / 2``) lies within ``tol_deg`` of the weak target's angle and
    within ``level_tol_db`` of its true level relative to the strong one."""
    m = np.abs(mag)
    db = 20 * np.log10(np.maximum(m, 1e-30) / m.max())
    loc = local_peaks(m)
    loc = loc[np.abs(angles_deg[loc] - strong_deg) > 0.5 * abs(weak_deg - strong_deg)]
    if loc.size == 0:
        return False
    j = int(loc[np.argmax(db[loc])])
    return bool(abs(angles_deg[j] - weak_deg) <= tol_deg and abs(db[j] - weak_db) <= level_tol_db)


def bench_sidelobes(radar: RadarConfig, rng: np.random.Generator, range_m: float = 10.0) -> dict:
    """Peak sidelobe level and -3 dB width of the synthetic beam (far-field DAS, boresight target,
    cut +- 8 deg at 0.01 deg: the 5-frame lobes near 1.1 deg and the frame-gap lobes at 3.7 deg
    included) for each aperture weighting; the physical array's with and without a channel taper."""
    from uavsar.sar.tapers import NO_WEIGHTING, ApertureWeighting, Taper, element_weights_N, taper_efficiency

    tgt = target_at(radar, range_m, 0.0)
    win = emulate_window(radar, tgt, rng)
    ap = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)
    grid = AngleGrid.around(0.037, 8.0, 0.01)
    rows = {}
    cases = {
        "none": NO_WEIGHTING,
        "hamming_as_sampled": ApertureWeighting(Taper.HAMMING, equalise_density=False),
        "taylor_as_sampled": ApertureWeighting(Taper.TAYLOR, equalise_density=False),
        "hamming": ApertureWeighting(Taper.HAMMING),
        "taylor": ApertureWeighting(Taper.TAYLOR),
        "taylor_and_hamming_channels": ApertureWeighting(Taper.TAYLOR, Taper.HAMMING),
    }
    for name, wt in cases.items():
        m = np.abs(DelayAndSum(angles=grid, n_fft=8 * radar.chirp.n_samples, weighting=wt)(ap).img_RA)
        cut = m[int(np.argmax(m.max(axis=1)))]
        eff = 1.0 if wt.is_identity else taper_efficiency(element_weights_N(ap, wt))
        rows[name] = {"psl_db": pslr_db(cut), "hpbw_deg": hpbw_deg(cut, grid.angles_deg), "snr_loss_db": float(-10 * np.log10(eff))}
    for row in rows.values():
        row["hpbw_ratio_vs_none"] = row["hpbw_deg"] / rows["none"]["hpbw_deg"]
    g = AngleGrid.around(0.0, 60.0, 0.05)
    phys = {}
    for t in (Taper.RECT, Taper.HAMMING, Taper.TAYLOR):
        img = np.abs(physical_array_image(radar, win.frames[2], g, channel_taper=t).img_RA)
        cut = img[int(np.argmax(img.max(axis=1)))]
        phys[t.value] = {"psl_db": pslr_db(cut), "hpbw_deg": hpbw_deg(cut, g.angles_deg)}
    return {"synthetic": rows, "physical": phys, "target_range_m": range_m, "cut_half_width_deg": 8.0}


def bench_adaptive(radar: RadarConfig, seed: int = 0, repeats: int = 5) -> dict:
    """MVDR and robust Capon against DAS (backprojection, focused) on point targets at 8 m:

    - a pair 0.5 deg apart (10 and 10.5 deg) at 8 relative phases: resolved counts;
    - a target 20 dB weaker 1.1 deg beside a strong one, 4 relative phases: found counts;
    - cost: the 90 x 481 range-angle image (-60..60 deg at 0.25 deg), one thread, best of
      ``repeats``, MVDR against far-field DAS and backprojection on the same grid, measured side by side.
    """
    from radar_emulator.adc import Impairments as _Imp
    from uavsar.sar.beamformers import Capon, RobustCapon
    from uavsar.sar.geometry import wavenumber_two_way_rad_m

    kappa = wavenumber_two_way_rad_m(radar)
    bp = Backprojection(range_upsample=8)
    rng = np.random.default_rng(seed)

    def ap_of(tg, amp=None):
        win = emulate_window(radar, np.array(tg), rng, amp=amp, impairments=_Imp())
        return build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)

    def cut(ap, r, grid):
        a = grid.angles_rad
        return np.abs(bp.at_points(ap, np.stack([r * np.cos(a), r * np.sin(a), 0 * a], -1)))

    bfs = {"mvdr": Capon(), "mvdr_robust": RobustCapon()}
    pair = {"das": 0, "mvdr": 0, "mvdr_robust": 0}
    g = AngleGrid.around(10.25 + 0.0037, 2.0, 0.02)
    for ph in np.arange(8) * np.pi / 4:
        ap = ap_of([target_at(radar, 8.0, 10.0), target_at(radar, 8.0 + ph / kappa, 10.5)])
        pair["das"] += pair_resolved(g.angles_deg, cut(ap, 8.0, g), (10.0, 10.5), 0.1)
        for k, bf in bfs.items():
            pair[k] += pair_resolved(g.angles_deg, np.abs(bf.image(ap, np.array([8.0]), g.angles_rad))[0], (10.0, 10.5), 0.1)
    weak = {"das": 0, "mvdr": 0, "mvdr_robust": 0}
    g = AngleGrid.around(10.5 + 0.0037, 3.0, 0.02)
    for ph in np.arange(4) * np.pi / 2:
        ap = ap_of([target_at(radar, 8.0, 10.0), target_at(radar, 8.0 + ph / kappa, 11.1)], np.array([1.0, 0.1]))
        weak["das"] += weak_target_found(g.angles_deg, cut(ap, 8.0, g), 10.0, 11.1, -20.0, 0.15)
        for k, bf in bfs.items():
            weak[k] += weak_target_found(g.angles_deg, np.abs(bf.image(ap, np.array([8.0]), g.angles_rad))[0], 10.0, 11.1, -20.0, 0.15)
    ap = ap_of([target_at(radar, 4.0, -20.0), target_at(radar, 8.0, 10.0)])
    grid = AngleGrid(-60.0, 0.25, 481)
    with threadpool_limits(1):
        ms = {
            "das_far_field": _best_ms(lambda: DelayAndSum(angles=grid)(ap), repeats),
            "mvdr": _best_ms(lambda: Capon(angles=grid)(ap), repeats),
            "mvdr_robust": _best_ms(lambda: RobustCapon(angles=grid)(ap), repeats),
        }
        r = radar.range_axis_m()
        pts = np.stack([r[:, None] * np.cos(grid.angles_rad), r[:, None] * np.sin(grid.angles_rad), np.zeros((r.size, grid.n))], -1)
        ms["backprojection_same_grid"] = _best_ms(lambda: Backprojection().at_points(ap, pts), repeats)
    return {
        "pair_0p5deg_resolved_of_8": pair,
        "weak_20db_found_of_4": weak,
        "image_shape": [int(radar.chirp.n_samples), grid.n],
        "beamform_ms": ms,
        "mvdr_cost_vs_das": ms["mvdr"] / ms["das_far_field"],
        "mvdr_cost_vs_backprojection": ms["mvdr"] / ms["backprojection_same_grid"],
        "mvdr_robust_cost_vs_das": ms["mvdr_robust"] / ms["das_far_field"],
    }
