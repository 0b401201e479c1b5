"""`uavsar bench perf`: the closed loop's stage accounting (no timing is asserted: the machine is shared)."""

from __future__ import annotations

import math

import pytest

from harness.bench.perf import bench_perf


@pytest.mark.slow
def test_bench_perf_accounts_for_every_stage_of_a_short_flight():
    r = bench_perf(sim_s=7.0, seed=0)
    assert r["frames"] == 70 and r["sim_s"] >= 7.0 and r["threads"] == 1
    ms = r["ms_per_frame"]
    assert set(ms) == {"physics_and_sensors", "emulate_front", "emulate_down", "altimeter", "pointcloud",
                       "ego_velocity", "down_velocity", "autopilot", "synthetic_array", "unet"}
    assert all(v >= 0 for v in ms.values()) and ms["emulate_front"] > 0 and ms["autopilot"] > 0
    assert r["windows"] > 0 and 0 <= r["accepted_windows"] <= r["windows"]
    # the stages are the loop: their sum is the wall time per frame, to the loop's own bookkeeping
    assert math.isclose(r["ms_per_frame_total"], r["wall_s"] * 1e3 / r["frames"], rel_tol=0.05)  # 0.3 % unaccounted, measured
    chain = sum(ms[k] for k in ("emulate_front", "pointcloud", "ego_velocity", "synthetic_array", "unet"))
    assert math.isclose(r["front_chain_ms_per_frame"], chain) and chain < r["ms_per_frame_total"]
    assert math.isclose(r["realtime_factor_bound_front_chain"], 100.0 / chain)
    assert r["realtime_factor_embedded"] < r["realtime_factor_bound_front_chain"]
    assert r["emulator_preset"]["down_loops"] == 8
