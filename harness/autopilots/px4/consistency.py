"""ekf2's consistency on a PX4 flight, read from PX4's own ULog: what the embedded autopilot's
`harness.autopilots.embedded.consistency.fusion_summary` gives for its EKF.

Per aiding source: samples, fused, rejected, the NIS per axis and summed against its chi-square
band (`harness.logs.ulog.aid_source_summary` on ekf2's ``estimator_aid_src_*`` topics). ekf2 logs
the prior innovation variance and no cross terms, so a summed NIS is only approximately
chi-square (docs/px4.md, "Logged").

PX4 v1.15 SITL logs an aid source only if ekf2 published it before the logger started
(``add_optional_topic_multi``): the optical-flow source, which starts with the first flow, is then
absent. The flow's NIS is then taken from ``estimator_innovations`` / ``estimator_innovation_variances``
(``flow[0..1]``, logged at every filter update, so a flow sample repeats until the next: each is
counted once) while ``estimator_status_flags.cs_opt_flow`` says flow is fused; its counts of fused
and rejected are not in those topics and are left out.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.logs.ulog import UlogError, aid_source_summary, read_ulog, read_ulog_topics
from uavsar.consistency import nis_mean_band

__all__ = ["ekf2_fusion_summary"]

SOURCES = ("ev_vel", "optical_flow", "rng_hgt", "baro_hgt")
"""The aid sources a radar-aided flight has (the radar's velocity, as EV or as flow; the heights)."""


def ekf2_fusion_summary(ulog_path: str | Path) -> dict:
    """``{source: summary}`` of ekf2's aid sources in ``ulog_path`` (module docstring); a source the
    log does not have is absent. Raises `harness.logs.ulog.UlogError` for an unreadable ULog."""
    u = read_ulog(ulog_path)
    out = {src.name: aid_source_summary(src) for src in u.aid_sources.values() if src.name in SOURCES}
    if "optical_flow" not in out:
        flow = _flow_from_innovations(ulog_path, u.t0_us)
        if flow is not None:
            out["optical_flow"] = flow
    return out


def _flow_from_innovations(ulog_path: str | Path, t0_us: int) -> dict | None:
    try:
        d = read_ulog_topics(ulog_path, ("estimator_innovations", "estimator_innovation_variances",
                                         "estimator_status_flags"))
    except UlogError:
        return None
    inn, var, flags = (d.get(k) for k in ("estimator_innovations", "estimator_innovation_variances",
                                          "estimator_status_flags"))
    if inn is None or var is None or flags is None or "flow[0]" not in inn or "cs_opt_flow" not in flags:
        return None
    n = min(inn["timestamp"].size, var["timestamp"].size)
    t = np.asarray(inn["timestamp"][:n], float)
    nu = np.column_stack([np.asarray(inn[f"flow[{i}]"][:n], float) for i in range(2)])
    s = np.column_stack([np.asarray(var[f"flow[{i}]"][:n], float) for i in range(2)])
    k = np.clip(np.searchsorted(np.asarray(flags["timestamp"], float), t, side="right") - 1, 0, None)
    active = np.asarray(flags["cs_opt_flow"], bool)[k]
    new = np.r_[True, np.any(nu[1:] != nu[:-1], axis=1)]  # each flow sample once
    ok = active & new & np.all(np.isfinite(nu), axis=1) & np.all(np.isfinite(s) & (s > 0), axis=1)
    m = int(ok.sum())
    if m == 0:
        return None
    nis = nu[ok] ** 2 / s[ok]
    return {"topic": "estimator_innovations+estimator_innovation_variances", "dof": 2, "samples": m,
            "t_first_s": float((t[ok][0] - t0_us) * 1e-6), "nis_n": m,
            "nis_mean_axes": nis.mean(axis=0).tolist(), "nis_sum_mean": float(nis.sum(axis=1).mean()),
            "nis_sum_mean_band_95": list(nis_mean_band(m, 2)), "nis_axis_mean_band_95": list(nis_mean_band(m, 1))}

