"""`python -m harness.flight.compare`: repeated runs' reports judged equal but the wall clock."""

from __future__ import annotations

import json

from harness.flight.compare import main


def _write(root, rel, doc):
    p = root / rel / "report.json"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(doc))


def test_identical_runs_but_the_wall_clock_and_their_roots(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    for root, wall in ((a, 10.0), (b, 99.0)):
        _write(root, "test_x0", {"sim_time_s": 20.5, "wall_time_s": wall, "realtime_factor": 20.5 / wall,
                                 "flight_log": str(root / "test_x0" / "flight.mcap"), "odometry": {"mae": 0.011}})
    assert main([str(a), str(b)]) == 0
    assert "identical" in capsys.readouterr().out


def test_a_different_figure_or_a_missing_report_is_a_failed_check(tmp_path, capsys):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    _write(a, "t", {"odometry": {"mae": 0.011}})
    _write(b, "t", {"odometry": {"mae": 0.012}})
    _write(c, "u", {"odometry": {"mae": 0.011}})
    assert main([str(a), str(b)]) == 1
    assert "odometry.mae: 0.011 != 0.012" in capsys.readouterr().out
    assert main([str(a), str(c)]) == 1
    assert main([str(a), str(c), "--exclude", "t/*", "--exclude", "u/*"]) == 2  # nothing left to compare
    _write(b, "free/x", {"odometry": {"mae": 0.5}})
    assert main([str(a), str(b), "--exclude", "t/*", "--exclude", "free/*"]) == 2
    assert main([str(a), str(tmp_path / "missing")]) == 2
    assert main([str(a)]) == 2
