"""From a flown mission's time series to ``report.json``: stability, odometry, synthetic array, checks.

The same computation serves both backends: the backend fills a :class:`harness.flight.record.FlightRecord` (truth from
the simulation at the physics rate, decimated; the autopilot's odometry as the backend reports it;
every radar frame; the mission's phases and setpoints), then this module and :mod:`harness.flight.checks` turns it into the
report's figures and the mission's checks.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
from scipy.spatial.transform import Rotation

from harness.flight.record import FlightRecord, est_to_truth_offset, estimate_at


def _phase_mask(t: np.ndarray, phases, names: tuple[str, ...]) -> np.ndarray:
    m = np.zeros(t.shape, bool)
    for ph in phases:
        if ph.name in names and math.isfinite(ph.t_end_s):
            m |= (t >= ph.t_start_s) & (t <= ph.t_end_s)
    return m


def _in_flight_interval(phases) -> tuple[float, float]:
    """From the end of take-off to the start of landing (vehicle time)."""
    t_to = [ph.t_end_s for ph in phases if ph.name == "takeoff" and math.isfinite(ph.t_end_s)]
    t_ld = [ph.t_start_s for ph in phases if ph.name == "land"]
    return (t_to[0] if t_to else float("nan"), t_ld[0] if t_ld else float("nan"))


def stability(rec: FlightRecord) -> dict:
    A = rec.arrays()
    t, p, q, ground = A["truth_t"], A["truth_p"], A["truth_q"], A["truth_ground"]
    t_air0, t_air1 = _in_flight_interval(rec.phases)
    air = (t >= t_air0) & (t <= t_air1) if math.isfinite(t_air0) and math.isfinite(t_air1) else ~ground
    out: dict = {"in_flight_s": float(np.sum(np.diff(t)[air[1:]])) if t.size > 1 else 0.0}
    if q.size and air.any():
        R = Rotation.from_quat(q[air]).as_matrix()
        tilt = np.degrees(np.arccos(np.clip(R[:, 2, 2], -1, 1)))
        out["max_tilt_deg"] = float(tilt.max())
    else:
        out["max_tilt_deg"] = float("nan")
    touches = ground & air
    out["ground_contacts_in_flight"] = int(np.count_nonzero(np.diff(touches.astype(int)) == 1) + (1 if touches.size and touches[0] else 0))
    # tracking error against the commanded setpoints (position), in flight
    if rec.setpoints and air.any():
        ts = np.array([s[0] for s in rec.setpoints])
        ps = np.array([s[1] for s in rec.setpoints], float)
        order = np.argsort(ts)
        ts, ps = ts[order], ps[order]
        sel = air & (t >= ts[0]) & (t <= ts[-1])
        if sel.any():
            sp = np.stack([np.interp(t[sel], ts, ps[:, k]) for k in range(3)], axis=1)
            est_offset = est_to_truth_offset(rec)
            err = p[sel] - (sp - est_offset)
            h = np.linalg.norm(err[:, :2], axis=1)
            out["horizontal_rms_m"] = float(np.sqrt(np.mean(h**2)))
            out["horizontal_max_m"] = float(h.max())
            out["vertical_rms_m"] = float(np.sqrt(np.mean(err[:, 2] ** 2)))
            out["vertical_max_m"] = float(np.abs(err[:, 2]).max())
    for k in ("horizontal_rms_m", "horizontal_max_m", "vertical_rms_m", "vertical_max_m"):
        out.setdefault(k, float("nan"))
    drifts = []
    for ph in rec.phases:
        if ph.name == "hold" and math.isfinite(ph.t_end_s):
            m = (t >= ph.t_start_s) & (t <= ph.t_end_s)
            if m.sum() > 1:
                drifts.append(float(np.max(np.linalg.norm(p[m, :2] - p[m][0, :2], axis=1))))
    out["hold_drift_m"] = max(drifts) if drifts else float("nan")
    out["landed"] = int(bool(ground.size and ground[-1] and (not rec.armed or not rec.armed[-1])))
    return out


def odometry(rec: FlightRecord) -> dict:
    """Autopilot velocity and altitude against truth (in flight), and the radar estimators against truth."""
    A = rec.arrays()
    out: dict = {}
    t_air0, t_air1 = _in_flight_interval(rec.phases)
    te = A["est_t"]
    if te.size and A["truth_t"].size:
        air = (te >= t_air0) & (te <= t_air1) if math.isfinite(t_air0) and math.isfinite(t_air1) else np.ones(te.shape, bool)
        vt = np.stack([np.interp(te, A["truth_t"], A["truth_v"][:, k]) for k in range(3)], axis=1)
        pt = np.stack([np.interp(te, A["truth_t"], A["truth_p"][:, k]) for k in range(3)], axis=1)
        ev = A["est_v"] - vt
        off = est_to_truth_offset(rec)
        ep = A["est_p"] - off - pt
        if air.any():
            mae_axis = np.mean(np.abs(ev[air]), axis=0)
            out["velocity_mae_m_s_axes"] = mae_axis.tolist()
            out["velocity_mae_m_s"] = float(mae_axis.max())
            out["velocity_max_err_m_s"] = float(np.max(np.abs(ev[air])))
            out["altitude_mae_m"] = float(np.mean(np.abs(ep[air, 2])))
            out["horizontal_position_drift_m"] = float(np.linalg.norm(ep[air][-1, :2]))
            passes = air & _phase_mask(te, rec.phases, ("pass",))
            if passes.any():
                out["velocity_mae_m_s_passes_axes"] = np.mean(np.abs(ev[passes]), axis=0).tolist()
    out.setdefault("velocity_mae_m_s", float("nan"))
    out.setdefault("altitude_mae_m", float("nan"))
    fr = [f for f in rec.frames if f is not None]
    if fr:
        rng_ok = [f for f in fr if f.range.valid]
        flow_ok = [f for f in fr if f.flow.valid]
        out["radar_frames"] = len(fr)
        out["range_valid_fraction"] = len(rng_ok) / len(fr)
        out["flow_valid_fraction"] = len(flow_ok) / len(fr)
        if rng_ok:
            err = np.array([f.range.distance_m - f.truth_range_m for f in rng_ok])
            out["radar_range_mae_m"] = float(np.mean(np.abs(err)))
            fft = [f.altitude.range_fft_m - f.truth_range_m for f in rng_ok if f.altitude is not None and np.isfinite(getattr(f.altitude, "range_fft_m", np.nan))]
            if fft:
                out["radar_range_mae_m_fft"] = float(np.mean(np.abs(fft)))
        vel_ok = [f for f in fr if f.velocity is not None and f.velocity.valid]
        if vel_ok:
            err = np.array([np.asarray(f.velocity.v_R_m_s)[:2] - f.truth_v_R_m_s[:2] for f in vel_ok])
            out["radar_velocity_mae_m_s"] = float(np.mean(np.abs(err)))
    return out


def sar_windows(rec: FlightRecord, front_mount, radar, gate=None, n_frames: int = 5, image_fn=None,
                on_accepted=None) -> dict:
    """Slide a window of ``n_frames`` consecutive radar frames over the passes; gate each.

    The element positions come from the autopilot's velocity (rotated into the front radar's
    frame with the autopilot's attitude). Returns counts over the passes and over their settled
    (constant-speed) parts, rejection reasons, and the accepted windows' images when
    ``image_fn(aperture) -> image`` is given. ``on_accepted(t0_s, aperture)`` is called for every
    accepted window with an aperture (the apertures themselves are not kept: megabytes each).
    """
    from uavsar.sar.gate import GatePreset, accept_window, gate_window

    gate = gate or GatePreset.PAPER
    frames = [f for f in rec.frames if f is not None]
    out = {"windows": 0, "accepted": 0, "acceptance_rate": float("nan"), "rejections": {},
           "settled_windows": 0, "settled_accepted": 0, "settled_acceptance_rate": float("nan"),
           "timeline": [], "images": []}
    if len(frames) < n_frames or not rec.est_t_s:
        return out
    t0s = np.array([f.t0_s for f in frames])
    tmid = np.array([f.t_mid_s for f in frames])
    v_N, q = estimate_at(rec, tmid)
    R_NB = Rotation.from_quat(q).as_matrix()
    v_R = np.einsum("ij,nkj,nk->ni", front_mount.R_BR.T, R_NB, v_N)  # R_BR^T R_NB^T v_N
    passes = [ph for ph in rec.phases if ph.name == "pass" and math.isfinite(ph.t_end_s)]
    reasons: Counter = Counter()
    for i in range(len(frames) - n_frames + 1):
        w0, w1 = t0s[i], t0s[i + n_frames - 1] + radar.frame.frame_period_s
        in_pass = any(ph.t_start_s <= w0 and w1 <= ph.t_end_s for ph in passes)
        if not in_pass:
            continue
        settled = any(
            "settled_s" in ph.info and ph.info["settled_s"][0] <= w0 and w1 <= ph.info["settled_s"][1] for ph in passes
        )
        window = frames[i : i + n_frames]
        if all(f.front_adc is None and f.note != "radar_outage" and f.velocity is not None and f.velocity.solver == "truth" for f in window):
            # truth aiding renders no radar cubes: judge the motion gate alone, no image
            ap, dec = None, gate_window(v_R[i : i + n_frames], gate)
        else:
            ap, dec = accept_window(radar, [f.front_adc for f in window], t0s[i : i + n_frames], v_R[i : i + n_frames], gate)
        out["windows"] += 1
        out["accepted"] += int(dec.accepted)
        if settled:
            out["settled_windows"] += 1
            out["settled_accepted"] += int(dec.accepted)
        for r in dec.reasons:
            reasons[getattr(r, "value", str(r))] += 1
        out["timeline"].append({"t0_s": float(w0), "accepted": bool(dec.accepted), "settled": settled,
                                "reasons": [getattr(r, "value", str(r)) for r in dec.reasons]})
        if dec.accepted and image_fn is not None and ap is not None:
            out["images"].append((float(w0), image_fn(ap)))
        if dec.accepted and on_accepted is not None and ap is not None:
            on_accepted(float(w0), ap)
    if out["windows"]:
        out["acceptance_rate"] = out["accepted"] / out["windows"]
    if out["settled_windows"]:
        out["settled_acceptance_rate"] = out["settled_accepted"] / out["settled_windows"]
    out["rejections"] = dict(reasons)
    return out


WALL_CLOCK_KEYS: frozenset[str] = frozenset({"wall_time_s", "realtime_factor"})
"""Report keys that measure the host, not the flight: never compared between runs."""


def report_differences(a, b, ignore: frozenset[str] = WALL_CLOCK_KEYS, path: str = "") -> list[str]:
    """Where two reports (or any JSON-like values) differ, as ``dotted.path: a != b`` lines.

    Keys in ``ignore`` are skipped at any depth; NaN equals NaN; everything else must be equal to
    the bit. A seed flown twice in lockstep gives no line (``docs/reliability.md``)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            if k in ignore:
                continue
            sub = f"{path}.{k}" if path else str(k)
            if k not in a or k not in b:
                out.append(f"{sub}: only in {'the first' if k in a else 'the second'}")
            else:
                out += report_differences(a[k], b[k], ignore, sub)
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} items != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in report_differences(x, y, ignore, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return []
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]
