"""Shared timing helpers of the benchmarks behind ``uavsar bench ...``.

Every benchmark runs on one core (BLAS and OpenMP pools limited to one thread,
:func:`harness.world.threads.one_core`) and reports medians over repeats, with ratios measured side
by side in the same run, since the machine is shared and noisy.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def time_ms(fn: Callable[[], object], repeats: int, warmup: int = 2) -> dict:
    """Median, p10 and p90 wall time of ``fn()`` over ``repeats`` calls [ms], and the median
    process CPU time (``cpu_median``: what the call cost this process, not the time others took
    the core; on a shared host the wall time of the same call varies by 1.5 x between runs)."""
    for _ in range(warmup):
        fn()
    ts = np.empty(repeats)
    cs = np.empty(repeats)
    for i in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        ts[i] = (time.perf_counter() - t0) * 1e3
        cs[i] = (time.process_time() - c0) * 1e3
    return {"median": float(np.median(ts)), "p10": float(np.percentile(ts, 10)), "p90": float(np.percentile(ts, 90)),
            "cpu_median": float(np.median(cs))}


def alternating_ms(fn_a: Callable[[], object], fn_b: Callable[[], object], repeats: int, warmup: int = 2) -> dict:
    """Wall times of ``fn_a`` and ``fn_b`` called in turn, ``repeats`` pairs [ms]: their medians and
    the median of the per-pair ratio ``a / b`` (each pair shares the host's moment, so the ratio is
    steadier than a ratio of medians taken at different times)."""
    for _ in range(warmup):
        fn_a()
        fn_b()
    ta = np.empty(repeats)
    tb = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn_a()
        t1 = time.perf_counter()
        fn_b()
        t2 = time.perf_counter()
        ta[i], tb[i] = (t1 - t0) * 1e3, (t2 - t1) * 1e3
    return {"a_median": float(np.median(ta)), "b_median": float(np.median(tb)), "ratio_median": float(np.median(ta / tb))}
