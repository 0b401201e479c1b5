"""The same seed flies the same flight on a loaded host (issue #20): a CPU load of twice the cores
beside the runs, made by the test itself (`harness.bench.load.cpu_load`).

Two flights of one seed give identical reports but the wall-clock keys, and the tiny sweep's
tables on the local pool and on Ray are identical, while the host is oversubscribed 2x (plus the
flights themselves). Nothing asserts a time.
"""

from __future__ import annotations

import json

import pytest

from harness.bench.load import cpu_load
from harness.flight.fly import Backend, FlyConfig, fly
from harness.flight.report import WALL_CLOCK_KEYS, report_differences

pytestmark = [pytest.mark.flight, pytest.mark.slow]


def _hover(out, seed: int = 3) -> dict:
    cfg = FlyConfig(mission="hover", backend=Backend.EMBEDDED, seed=seed, mission_params={"hold_s": 3.0}, out=out,
                    images=0, pointcloud_checkpoint="none")
    fly(cfg)
    return json.loads((out / "report.json").read_text())


def test_a_seed_flies_the_same_flight_under_twice_the_cores_of_load(tmp_path):
    with cpu_load() as procs:
        assert procs and all(p.poll() is None for p in procs)
        a = _hover(tmp_path / "a")
        b = _hover(tmp_path / "b")
        assert all(p.poll() is None for p in procs), "the load ended before the flights did"
    assert a["status"] == "completed" and a["sim_time_s"] > 10.0
    diff = report_differences(a, b, ignore=WALL_CLOCK_KEYS | {"flight_log"})
    assert not diff, "\n".join(diff[:20])
    # the check is not vacuous: another seed is another flight
    c = _hover(tmp_path / "c", seed=4)
    assert report_differences(a, c, ignore=WALL_CLOCK_KEYS | {"flight_log"})


def test_the_tiny_sweep_gives_the_same_table_on_the_pool_and_on_ray_under_load(tmp_path):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install ray)")
    from test_sweep import TINY, write

    from harness.sweeps.execute import run_sweep
    from harness.sweeps.table import compare_rows

    path = write(tmp_path, TINY)
    with cpu_load():
        local = run_sweep(path, workers=2, out=tmp_path / "local", progress=False)
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            on_ray = run_sweep(path, workers=2, ray_address="local", out=tmp_path / "ray", progress=False)
        finally:
            ray.shutdown()
    assert len(local["rows"]) == len(on_ray["rows"]) == 2
    assert all(r["outcome"] == "ok" for r in local["rows"] + on_ray["rows"])
    by_id = {r["run_id"]: r for r in local["rows"]}
    for r in on_ray["rows"]:
        assert not compare_rows(by_id[r["run_id"]], r), f"{r['run_id']}: {compare_rows(by_id[r['run_id']], r)}"
