"""Benchmark of the autofocus stage: odometry errors as an autopilot's, point targets and a room.

``bench_autofocus() -> dict`` (for ``uavsar bench autofocus --json``). One emulated window per scene
(IWR1843, 5 frames, 0.3 m/s to the left; receiver noise on), then ``n_scans`` draws of the
odometry's error per noise level: a bias of up to 2 % of the speed on each axis (uniform) plus
white noise of the given standard deviation per frame and axis. Peak positions and -3 dB widths
are measured by backprojection on a fine polar patch (`harness.bench.imaging.measure_backprojection`,
0.01 deg) around the reference scatterer; peak shifts are against the image formed with the
**true** velocity, so only the odometry's error counts. See ``docs/sar.md``.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from harness.bench.imaging import EmulatedWindow, emulate_window, measure_backprojection, pair_resolved, target_at
from harness.bench.timing import time_ms
from harness.world.threads import one_core
from radar_emulator.adc import ConstantVelocityPose, Impairments
from uavsar.radar_config import RadarConfig, iwr1843
from uavsar.sar.autofocus import AutofocusConfig, AutofocusKind, OdometryUncertainty, autofocus
from uavsar.sar.beamformers import Backprojection
from uavsar.sar.geometry import SyntheticAperture, build_aperture

log = logging.getLogger(__name__)

SPEED_M_S = 0.3
BIAS_MAX_FRACTION = 0.02


def points_window(radar: RadarConfig, rng: np.random.Generator) -> tuple[EmulatedWindow, np.ndarray]:
    """Four point targets (8 m / 20 deg is the reference: off boresight, so a scale error moves it)."""
    tg = np.array([target_at(radar, r, a) for r, a in [(8.0, 20.0), (5.0, -10.0), (3.0, 35.0), (6.5, 0.0)]])
    return emulate_window(radar, tg, rng, impairments=Impairments()), tg[0]


def room_window(radar: RadarConfig, rng: np.random.Generator, scene_name: str = "lab") -> tuple[EmulatedWindow, np.ndarray]:
    """The scene's lateral pass (middle 0.5 s), rendered by `RadarEmulator` frame by frame (visible
    set, occlusion, the walking person); the reference is the scene's first corner reflector."""
    from radar_emulator.emulator import RadarEmulator
    from radar_emulator.scatterers import SceneScatterers
    from radar_emulator.scene import load_scene

    sc = load_scene(scene_name)
    lp = sc.lateral_pass
    a, b = np.array([*lp.start_xy, lp.height_m]), np.array([*lp.end_xy, lp.height_m])
    c, s = np.cos(lp.yaw_rad), np.sin(lp.yaw_rad)
    R_WR = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    v_W = SPEED_M_S * (b - a) / np.linalg.norm(b - a)
    n_frames = 5
    t0 = radar.frame.frame_period_s * np.arange(n_frames)
    p0 = 0.5 * (a + b) - v_W * (n_frames * radar.frame.frame_period_s) / 2
    pose = ConstantVelocityPose(tuple(p0), tuple(v_W), R_WR=R_WR)
    emu = RadarEmulator(radar, SceneScatterers(sc, rng), rng, Impairments())
    frames = [emu.frame(pose, float(t)).adc_CVS for t in t0]
    ref_R = R_WR.T @ (np.asarray(sc.reflectors[0].pos_xyz) - p0)
    return EmulatedWindow(radar, frames, t0, np.tile(R_WR.T @ v_W, (n_frames, 1))), ref_R


PAIRS: tuple[tuple[float, float, float], ...] = ((3.0, -20.0, 2.0), (3.0, 15.0, 4.0))
"""(range [m], centre angle [deg], separation [deg]) of the target pairs of `pairs_window` (issue #23)."""
SINGLE_RA: tuple[float, float] = (6.5, 0.0)
"""The lone boresight target of `pairs_window`."""


def pairs_window(radar: RadarConfig, rng: np.random.Generator) -> tuple[EmulatedWindow, np.ndarray]:
    """Two pairs of equal point targets at 3 m, 2 and 4 deg apart (3 and 6 synthetic beams), and a
    lone target at 6.5 m on boresight; receiver noise on. Returns the window and the targets (5, 3)."""
    tg = [target_at(radar, r, a + sgn * s / 2) for r, a, s in PAIRS for sgn in (-1, 1)]
    tg = np.array([*tg, target_at(radar, *SINGLE_RA)])
    return emulate_window(radar, tg, rng, impairments=Impairments()), tg


def pair_cut(ap: SyntheticAperture, range_m: float, lo_deg: float, hi_deg: float, step_deg: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Backprojected magnitude on a polar patch (ranges +- 0.1 m in 1 cm, max over range) from
    ``lo_deg`` to ``hi_deg`` around the image-frame origin: the angle cut a resolution test reads."""
    ang = np.arange(lo_deg, hi_deg + 1e-9, step_deg)
    a = np.deg2rad(ang)
    rr = range_m + np.arange(-0.1, 0.1001, 0.01)
    pts = np.stack([rr[:, None] * np.cos(a), rr[:, None] * np.sin(a), np.zeros((rr.size, a.size))], axis=-1)
    return ang, np.abs(Backprojection(range_upsample=8).at_points(ap, pts)).max(axis=0)


def pairs_resolved(ap: SyntheticAperture) -> list[bool]:
    """For each of `PAIRS`: resolved (`harness.bench.imaging.pair_resolved`, a peak within a quarter
    of the separation of each member, 3 dB dip, both within 10 dB of the cut's maximum)."""
    out = []
    for r, a, s in PAIRS:
        ang, mag = pair_cut(ap, r, a - s / 2 - 1.5, a + s / 2 + 1.5)
        out.append(pair_resolved(ang, mag, (a - s / 2, a + s / 2), 0.25 * s))
    return out


def bench_pairs(win: EmulatedWindow, targets: np.ndarray, rng: np.random.Generator, noise_m_s: float, n_scans: int,
                kind: AutofocusKind) -> dict:
    """Pairs resolved with the true velocity, the raw odometry and after autofocus, over ``n_scans``
    odometry-error draws; and the lone boresight target's azimuth error against the truth."""
    radar = win.radar
    ap_t = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)
    single = targets[-1]

    def az_err(ap):
        m = measure_backprojection(ap, ap.target_in_image_frame(single), 3.0, 0.01)
        return _angle_deg(m.peak_XY_m) - _angle_deg(ap.target_in_image_frame(single))

    n_true = n_raw = n_af = 0
    err_raw, err_af, per_scan = [], [], []
    res_true = pairs_resolved(ap_t)
    for _ in range(n_scans):
        err = odometry_error(win.v_true_FR_m_s, noise_m_s, rng)
        ap_r = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s + err)
        cfg = AutofocusConfig(odometry=OdometryUncertainty((max(noise_m_s, 0.002),) * 3, (BIAS_MAX_FRACTION * SPEED_M_S,) * 3))
        res = autofocus(ap_r, kind, cfg)
        r_raw, r_af = pairs_resolved(ap_r), pairs_resolved(res.aperture)
        n_true += sum(res_true)
        n_raw += sum(r_raw)
        n_af += sum(r_af)
        err_raw.append(az_err(ap_r))
        err_af.append(az_err(res.aperture))
        per_scan.append({"raw": r_raw, "autofocus": r_af, "refused": res.refused})
    return {
        "pairs": [{"range_m": r, "centre_deg": a, "separation_deg": s} for r, a, s in PAIRS],
        "noise_m_s": noise_m_s,
        "n_pairs": n_scans * len(PAIRS),
        "resolved_true_velocity": n_true,
        "resolved_raw": n_raw,
        "resolved_autofocus": n_af,
        "single_azimuth_error_deg_raw": _stats(err_raw),
        "single_azimuth_error_deg_autofocus": _stats(err_af),
        "single_azimuth_error_deg_true_velocity": abs(az_err(ap_t)),
        "per_scan": per_scan,
    }


def odometry_error(v_true_FR: np.ndarray, noise_m_s: float, rng: np.random.Generator) -> np.ndarray:
    """An autopilot's velocity error (F, 3): bias U(-2 %, 2 %) of the speed per axis + white noise."""
    speed = float(np.linalg.norm(v_true_FR.mean(axis=0)))
    bias = rng.uniform(-BIAS_MAX_FRACTION, BIAS_MAX_FRACTION, 3) * speed
    return bias[None, :] + rng.normal(0.0, noise_m_s, v_true_FR.shape)


def _angle_deg(xy) -> float:
    return float(np.rad2deg(np.arctan2(xy[1], xy[0])))


def _stats(x) -> dict:
    a = np.abs(np.asarray(x, dtype=float))
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"median": float("nan"), "p90": float("nan")}
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90))}


def bench_scene(
    win: EmulatedWindow,
    ref_R: np.ndarray,
    rng: np.random.Generator,
    noise_levels_m_s: tuple[float, ...],
    n_scans: int,
    kind: AutofocusKind,
    half_width_deg: float = 4.0,
    step_deg: float = 0.01,
) -> dict:
    """Raw and autofocused peak shift / HPBW of the reference scatterer over error draws."""
    radar = win.radar
    ap_t = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)
    m_t = measure_backprojection(ap_t, ap_t.target_in_image_frame(ref_R), half_width_deg, step_deg)
    ang_t = _angle_deg(m_t.peak_XY_m)
    out: dict = {"hpbw_deg_true_velocity": m_t.hpbw_deg, "reference_range_m": float(np.hypot(*m_t.peak_XY_m)),
                 "reference_angle_deg": ang_t, "levels": {}}

    def measure(ap: SyntheticAperture):
        m = measure_backprojection(ap, ap.target_in_image_frame(ref_R), half_width_deg, step_deg)
        return _angle_deg(m.peak_XY_m) - ang_t, m.hpbw_deg

    for noise in noise_levels_m_s:
        rows = []
        for _ in range(n_scans):
            err = odometry_error(win.v_true_FR_m_s, noise, rng)
            ap_r = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s + err)
            sig = max(noise, 0.002)
            cfg = AutofocusConfig(odometry=OdometryUncertainty((sig,) * 3, (BIAS_MAX_FRACTION * SPEED_M_S,) * 3))
            res = autofocus(ap_r, kind, cfg)
            sh_r, hp_r = measure(ap_r)
            sh_a, hp_a = measure(res.aperture)
            dv_true = -err.mean(axis=0)  # the correction the window mean needed
            rows.append({"shift_raw": sh_r, "shift_af": sh_a, "hp_raw": hp_r, "hp_af": hp_a, "gain": res.sharpness_gain,
                         "refused": res.refused, "reason": None if res.reason is None else res.reason.value,
                         "dvx_err": float(res.dv_window_R_m_s[0] - dv_true[0])})
        col = lambda k: [r[k] for r in rows]
        reasons: dict = {}
        for r in rows:
            if r["reason"]:
                reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
        out["levels"][f"{noise:g}"] = {
            "noise_m_s": noise,
            "peak_shift_deg_raw": _stats(col("shift_raw")),
            "peak_shift_deg_autofocus": _stats(col("shift_af")),
            "hpbw_deg_raw": float(np.nanmedian(col("hp_raw"))),
            "hpbw_deg_autofocus": float(np.nanmedian(col("hp_af"))),
            "hpbw_nan_raw": int(np.sum(~np.isfinite(col("hp_raw")))),
            "hpbw_nan_autofocus": int(np.sum(~np.isfinite(col("hp_af")))),
            "sharpness_gain": float(np.median(col("gain"))),
            "refused": float(np.mean(col("refused"))),
            "refused_reasons": reasons,
            "window_vx_error_after_m_s": _stats(col("dvx_err")),
        }
    return out


def bench_autofocus(
    seed: int = 0,
    *,
    n_scans: int = 8,
    noise_levels_m_s: tuple[float, ...] = (0.0, 0.005, 0.01, 0.02),
    scenes: tuple[str, ...] = ("points", "lab"),
    kind: AutofocusKind | str = AutofocusKind.SHARPNESS_DOPPLER,
    timing_repeats: int = 15,
) -> dict:
    """The autofocus benchmark as one JSON-able dict (module docstring; ``docs/sar.md``)."""
    kind = AutofocusKind(getattr(kind, "value", kind))
    radar = iwr1843()
    ss = np.random.SeedSequence(seed).spawn(2 * len(scenes) + 3)
    rngs = [np.random.default_rng(s) for s in ss]
    out: dict = {"radar": radar.name, "seed": seed, "kind": kind.value, "n_scans": n_scans,
                 "bias_max_fraction": BIAS_MAX_FRACTION, "speed_m_s": SPEED_M_S, "scenes": {}}
    windows = {}
    for i, name in enumerate(scenes):
        win, ref = points_window(radar, rngs[2 * i]) if name == "points" else room_window(radar, rngs[2 * i], name)
        windows[name] = (win, ref)
        out["scenes"][name] = bench_scene(win, ref, rngs[2 * i + 1], noise_levels_m_s, n_scans, kind)
    pw, ptg = pairs_window(radar, rngs[-3])
    out["pairs"] = bench_pairs(pw, ptg, rngs[-2], 0.005, n_scans, kind)
    # timing: one window with 5 mm/s noise, one core, wall clock and process CPU time
    win, _ = windows[scenes[0]]
    ap = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s + odometry_error(win.v_true_FR_m_s, 0.005, rngs[-1]))
    cfg = AutofocusConfig(odometry=OdometryUncertainty((0.005,) * 3, (0.006,) * 3))
    with one_core():
        t = time_ms(lambda: autofocus(ap, kind, cfg), timing_repeats)
        c0 = time.process_time()
        for _ in range(timing_repeats):
            autofocus(ap, kind, cfg)
        cpu = (time.process_time() - c0) / timing_repeats * 1e3
    out["autofocus_ms"] = t["median"]
    out["autofocus_ms_p90"] = t["p90"]
    out["autofocus_cpu_ms"] = cpu
    key = "0.005"
    targets = {}
    for name, res in out["scenes"].items():
        lv = res["levels"].get(key)
        if lv is None:
            continue
        targets[f"{name}: peak_shift_deg_autofocus median<=0.3"] = lv["peak_shift_deg_autofocus"]["median"] <= 0.3
        targets[f"{name}: hpbw_deg_autofocus within 20% of true"] = (
            abs(lv["hpbw_deg_autofocus"] / res["hpbw_deg_true_velocity"] - 1.0) <= 0.2)
    pr = out["pairs"]
    targets["pairs: resolved_autofocus >= resolved_true_velocity"] = pr["resolved_autofocus"] >= pr["resolved_true_velocity"]
    targets["pairs: single_azimuth_error_deg_autofocus median<=0.2"] = pr["single_azimuth_error_deg_autofocus"]["median"] <= 0.2
    targets["autofocus_ms<=50"] = out["autofocus_ms"] <= 50.0
    targets["autofocus_cpu_ms<=50"] = cpu <= 50.0
    out["targets_met"] = targets
    return out


if __name__ == "__main__":  # pragma: no cover
    import json
    import sys

    print(json.dumps(bench_autofocus(n_scans=int(sys.argv[1]) if len(sys.argv) > 1 else 8), indent=1))
