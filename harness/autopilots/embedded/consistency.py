"""Consistency of an EKF's updates: status counts and NIS per aiding source, against chi-square.

Shared by flights (`harness.flight.fly`, the embedded autopilot's fusion record) and replays
(`harness.replay.run`), so both report the same figures under the same keys.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from uavsar.consistency import nis_band, nis_mean_band

DOF = {"flow": 2, "range": 1, "baro": 1, "mag": 1, "radar_velocity": 3}
"""Degrees of freedom of each source's update (the length of its innovation)."""


def fusion_summary(fusion: dict[str, dict[str, list]], valid_scans: np.ndarray | None = None) -> dict:
    """Per aiding source: counts (fused / gated / invalid / resets and the rest), the fraction of
    valid measurements fused, and the NIS of the tested ones (fused or gated) against its chi-square:
    the mean with its 95 % band for that many samples (``chi2(n dof) / n``) and the share of samples
    inside the single-sample 95 % band (both bands: `uavsar.consistency`)."""
    out: dict = {}
    for name, f in fusion.items():
        st = Counter(f["status"])
        dof = DOF.get(name, 1)
        nis = np.array(f["nis"], float)
        status = np.array(f["status"])
        tested = np.isin(status, ["fused", "rejected_gate"]) & np.isfinite(nis)
        n_valid = int(sum(v for k, v in st.items() if k not in ("invalid", "low_quality", "out_of_range")))
        fused = st.get("fused", 0) + st.get("reset", 0) + st.get("initialised", 0)
        band1 = list(nis_band(dof))
        n = int(tested.sum())
        rec = {
            "counts": {"fused": st.get("fused", 0), "gated": st.get("rejected_gate", 0), "invalid": st.get("invalid", 0),
                       "resets": st.get("reset", 0),
                       **{k: v for k, v in st.items() if k not in ("fused", "rejected_gate", "invalid", "reset")}},
            "n": int(len(status)), "n_valid": n_valid,
            "fused_fraction_of_valid": float(fused / n_valid) if n_valid else float("nan"),
            "dof": dof, "nis_n": n,
            "nis_mean": float(nis[tested].mean()) if n else float("nan"),
            "nis_median": float(np.median(nis[tested])) if n else float("nan"),
            "nis_mean_band_95": list(nis_mean_band(n, dof)) if n else [],
            "nis_band_95": band1,
            "nis_inside_band_fraction": float(np.mean((nis[tested] >= band1[0]) & (nis[tested] <= band1[1]))) if n else float("nan"),
        }
        if name == "radar_velocity" and valid_scans is not None:
            rec["n_valid_scans"] = int(np.sum(valid_scans))
            rec["fused_fraction_of_valid_scans"] = float(fused / max(int(np.sum(valid_scans)), 1))
        out[name] = rec
    return out
