"""A mission's checks against its report: ``lookup`` of a dotted figure and ``evaluate_checks``.
"""

from __future__ import annotations

import numpy as np


def lookup(report: dict, dotted: str):
    cur = report
    for key in dotted.split("."):
        if not isinstance(cur, dict) or key not in cur:
            return None
        cur = cur[key]
    return cur


def evaluate_checks(report: dict, checks) -> list[dict]:
    out = []
    for c in checks:
        v = lookup(report, c.figure)
        v = float(v) if isinstance(v, (int, float, np.floating, np.integer, bool)) else None
        row = {"name": c.name, "figure": c.figure, "value": v, "op": c.op, "limit": c.limit, "passed": c.passed(v)}
        if v is None and c.when_present:
            row.update(passed=True, skipped=f"{c.figure} absent")
        out.append(row)
    return out
