"""Compare the flight reports of repeated runs: ``python -m harness.flight.compare DIR_A DIR_B ...``.

Every ``report.json`` under ``DIR_A`` is matched, by its path relative to ``DIR_A``, with the one
at the same place under each other directory (a pytest ``--basetemp`` of each run, or sweep
folders), and compared with `harness.flight.report.report_differences`: equal to the bit but the
wall-clock keys, and with each run's own root directory written as ``ROOT`` in any string (a
report names its log's path). Exit 0: every report has its twin and all are identical; 1: a
report differs or is missing from a run; 2: a directory that is not there or holds no report.
This is how docs/reliability.md's repeated loaded runs are judged.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import sys
from pathlib import Path

from harness.flight.report import WALL_CLOCK_KEYS, report_differences

IGNORED_KEYS = WALL_CLOCK_KEYS | {"live"}
"""Keys compared in no run: the wall clock, and the live view's message counts (wall-paced)."""


def _reports(root: Path, exclude: tuple[str, ...] = ()) -> dict[str, Path]:
    out = {}
    for p in sorted(root.rglob("report.json")):
        rel = p.relative_to(root)
        if not any(rel.match(g) or fnmatch.fnmatch(str(rel), g) for g in exclude):
            out[str(rel)] = p
    return out


def _load(path: Path, root: Path) -> dict:
    return json.loads(path.read_text().replace(str(root), "ROOT"))


def compare_runs(roots: list[Path], exclude: tuple[str, ...] = ()) -> tuple[list[str], int]:
    """Lines describing every difference (empty: identical) and the number of reports compared;
    ``exclude``: glob patterns of relative paths left out (free-running flights, which a loaded
    host may change by design). Raises ValueError for a run that is not a directory holding
    reports."""
    found = []
    for root in roots:
        reports = _reports(root, exclude) if root.is_dir() else {}
        if not reports:
            raise ValueError(f"{root}: not a directory holding report.json files")
        found.append(reports)
    base = found[0]
    lines: list[str] = []
    for other, theirs in zip(roots[1:], found[1:]):
        for rel in sorted(set(base) ^ set(theirs)):
            lines.append(f"{rel}: only under {roots[0] if rel in base else other}")
        for rel in sorted(set(base) & set(theirs)):
            diff = report_differences(_load(base[rel], roots[0]), _load(theirs[rel], other), ignore=IGNORED_KEYS)
            lines += [f"{rel} ({other}): {d}" for d in diff]
    return lines, len(base)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.flight.compare", description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", nargs="+", type=Path, help="two or more run directories")
    ap.add_argument("--exclude", action="append", default=[], metavar="GLOB",
                    help="relative paths to leave out (repeatable), e.g. 'test_free_running*/*'")
    a = ap.parse_args(argv)
    if len(a.dirs) < 2:
        print("error: give two or more run directories", file=sys.stderr)
        return 2
    try:
        lines, n = compare_runs([d.resolve() for d in a.dirs], tuple(a.exclude))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for line in lines:
        print(line)
    print(f"{n} reports under {a.dirs[0]}, compared with {len(a.dirs) - 1} other run(s): "
          f"{'identical but the wall clock' if not lines else f'{len(lines)} differences'}")
    return 0 if not lines else 1


if __name__ == "__main__":
    sys.exit(main())
