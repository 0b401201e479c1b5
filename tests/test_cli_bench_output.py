"""Benchmark output: one JSON object by default, readable key = value lines with --no-json."""

from __future__ import annotations

import json

from harness.cli.common import emit_bench


def test_bench_output_json_and_flattened_lines(capsys):
    result = {"front_frame_ms": 23.5, "nan_figure": float("nan"), "by_kind": {"hover": {"mae": 0.002}}, "shape": [100, 8, 90]}
    emit_bench(result, True)
    out = json.loads(capsys.readouterr().out)
    assert out["front_frame_ms"] == 23.5 and out["nan_figure"] is None and out["by_kind"]["hover"]["mae"] == 0.002
    emit_bench(result, False)
    lines = capsys.readouterr().out.splitlines()
    assert lines == ["front_frame_ms = 23.5", "nan_figure = null", "by_kind.hover.mae = 0.002", "shape = [100, 8, 90]"]


def test_bench_emulator_prints_the_issue_s_figures():
    """`uavsar bench emulator --json` (2 repeats here): one JSON object with the frame times, the
    frame period, the ratio of the two, the scatterer count and the host's own sgemm time; and the
    front radar's sample and range-domain paths side by side."""
    from typer.testing import CliRunner

    from harness.cli.main import app

    res = CliRunner().invoke(app, ["bench", "emulator", "--json", "--repeats", "2", "--scatterers", "500"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    for key in ("front_frame_ms", "down_frame_ms", "frame_period_ms", "front_frame_to_period_ratio", "host_sgemm_ms"):
        assert out[key] > 0, key
    assert out["scatterers"] == 500 and out["front_adc_shape"] == [100, 8, 90] and out["frame_period_ms"] == 100.0
    assert abs(out["front_frame_to_period_ratio"] - out["front_frame_ms"] / out["frame_period_ms"]) < 1e-9
    # the range-domain path beside the sample path, each pair timed in turn, and their ratio
    rd = out["range_domain"]
    for tag in ("bench", "flight", "flight_hover", "flight_chain"):
        assert rd[f"{tag}_samples_ms"] > 0 and rd[f"{tag}_range_ms"] > 0 and rd[f"{tag}_speedup"] > 0, tag
    assert rd["flight_scatterers"] == 800
