"""A sweep's results: one row per run (``results.csv``, ``results.json``) and its summary.

Determinism: embedded flights run in lockstep (the vehicle clock moves only while the MAVSDK
mission waits, ``harness.flight.lockstep.Lockstep``), so a run flies the same flight on any executor and
every figure repeats exactly but ``wall_time_s``, ``realtime_factor`` and ``run_wall_s``
(``WALL_CLOCK_FIGURES``); :func:`compare_rows`. PX4 flights run on the wall clock and do not.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path
from typing import Any, Iterable

from harness.outputs.files import atomic_path, atomic_write_text
from harness.outputs.jsonio import jsonable
from harness.sweeps.plots import plot_results
from harness.sweeps.spec import Outcome, RunSpec, SweepSpec, fmt_value

log = logging.getLogger(__name__)


WALL_CLOCK_FIGURES: tuple[str, ...] = ("wall_time_s", "realtime_factor", "run_wall_s")
"""Figures that measure the wall clock, not the flight: never compared between sweeps."""

def compare_rows(a: dict, b: dict) -> list[str]:
    """Differences between two result rows of the same run id, e.g. the local and the Ray table.

    Embedded flights run in lockstep (``harness.flight.lockstep.Lockstep``): a seed flies the same flight
    every time, so every column must be equal (NaN equals NaN) but the wall-clock figures
    (``WALL_CLOCK_FIGURES``). PX4 flights are not repeatable this way (PX4 and its MAVSDK mission
    run on the wall clock); compare those by their spread, not with this.
    """
    bad = []
    for k in sorted(set(a) | set(b)):
        if k in WALL_CLOCK_FIGURES:
            continue
        va, vb = a.get(k), b.get(k)
        if isinstance(va, float) and isinstance(vb, float) and math.isnan(va) and math.isnan(vb):
            continue
        if va != vb:
            bad.append(f"{k}: {va!r} != {vb!r}")
    return bad


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------


def run_is_done(run_dir: Path) -> bool:
    """A run is done when ``run_dir/report.json`` parses and carries its outcome."""
    try:
        rec = json.loads((run_dir / "report.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(rec, dict) and "outcome" in rec and "run_id" in rec


def figures_of(report: dict | None) -> dict[str, float]:
    """The report's scalar figures as ``{dotted.name: value}`` (numbers and booleans)."""
    out: dict[str, float] = {}
    if not report:
        return out
    for k in ("sim_time_s", "wall_time_s", "realtime_factor"):
        if isinstance(report.get(k), (int, float)):
            out[k] = report[k]

    def walk(prefix: str, d: dict) -> None:
        for k, v in d.items():
            if isinstance(v, bool):
                out[f"{prefix}{k}"] = int(v)
            elif isinstance(v, (int, float)):
                out[f"{prefix}{k}"] = v
            elif isinstance(v, dict) and k != "timeline":
                walk(f"{prefix}{k}.", v)

    for section in ("stability", "odometry", "sar", "imaging"):
        if isinstance(report.get(section), dict):
            walk(f"{section}.", report[section])
    return out


def row_of(record: dict) -> dict:
    """One table row: id, outcome, status, verdict, parameters, figures, check verdicts."""
    rep = record.get("report") or {}
    row: dict[str, Any] = {"run_id": record["run_id"], "outcome": record["outcome"],
                           "status": rep.get("status", record.get("error", "")),
                           "passed": bool(rep.get("passed", False)) and record["outcome"] == Outcome.OK.value,
                           "run_wall_s": record.get("run_wall_s")}
    for k, v in sorted(record["params"].items()):
        row[f"param.{k}"] = v
    row.update(figures_of(rep))
    for c in rep.get("checks", []):
        row[f"check.{c['name']}"] = bool(c["passed"])
    return row


def _summary(spec: SweepSpec, rows: list[dict]) -> dict:
    by_outcome = {o.value: sum(r["outcome"] == o.value for r in rows) for o in Outcome}
    failed_checks: dict[str, int] = {}
    for r in rows:
        for k, v in r.items():
            if k.startswith("check.") and v is False:
                failed_checks[k[6:]] = failed_checks.get(k[6:], 0) + 1
    per_axis: dict[str, dict[str, dict[str, int]]] = {}
    for key in spec.varied_keys:
        d: dict[str, dict[str, int]] = {}
        for r in rows:
            v = fmt_value(r.get(f"param.{key}"))
            e = d.setdefault(v, {"runs": 0, "failed": 0})
            e["runs"] += 1
            e["failed"] += int(not r["passed"])
        per_axis[key] = d
    return {"sweep": spec.name, "runs": len(rows), "passed": sum(r["passed"] for r in rows),
            "failed": sum(not r["passed"] for r in rows), "outcomes": by_outcome,
            "failed_checks": dict(sorted(failed_checks.items(), key=lambda kv: -kv[1])), "failed_by_axis": per_axis}


def write_results(spec: SweepSpec, out: Path, runs: Iterable[RunSpec]) -> dict:
    """Collect every done run's record into ``results.csv``, ``results.json``, plots and a summary."""
    records = []
    for run in runs:
        p = out / "runs" / run.run_id / "report.json"
        if run_is_done(p.parent):
            records.append(json.loads(p.read_text()))
    rows = [row_of(r) for r in records]
    head = ["run_id", "outcome", "status", "passed", "run_wall_s"]
    params = sorted({k for r in rows for k in r if k.startswith("param.")})
    checks = sorted({k for r in rows for k in r if k.startswith("check.")})
    figs = sorted({k for r in rows for k in r} - set(head) - set(params) - set(checks))
    columns = head + params + figs + checks
    with atomic_path(out / "results.csv", suffix=".csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})
    summary = _summary(spec, rows)
    plots = plot_results(spec, rows, out / "plots")
    summary["plots"] = [str(p.relative_to(out)) for p in plots]
    atomic_write_text(out / "results.json", json.dumps(jsonable({"sweep": spec.name, "columns": columns, "rows": rows,
                                                                     "summary": summary}), indent=2))
    atomic_write_text(out / "summary.json", json.dumps(jsonable(summary), indent=2))
    return {"rows": rows, "columns": columns, "summary": summary, "plots": plots}
