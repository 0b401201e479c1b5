"""A CPU load beside a run: ``2 x cores`` busy processes, for the determinism checks.

``with cpu_load(): ...`` starts ``n`` processes that spin on the CPU (default twice the cores this
process may use) and ends them on the way out, whatever happened inside; each also ends itself
after ``max_s`` of wall time, or once its parent is gone, so a killed caller leaves nothing spinning. From the shell::

    python -m harness.bench.load [--workers N] [--max-s S] -- uavsar fly hover --out runs/loaded

runs the command under that load and exits with its exit status (docs/reliability.md).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterator

MAX_LOAD_S = 3600.0
"""A load process ends itself after this much wall time at the latest [s], and sooner once its
parent is gone."""

_SPIN = ("import os, time\nparent = {parent}\nend = time.monotonic() + {max_s}\n"
         "while time.monotonic() < end and os.getppid() == parent:\n    pass\n")
"""A busy loop that ends at ``max_s`` or as soon as its parent is gone (a caller killed by SIGKILL,
whose ``finally`` never ran, is re-parented away from it). The parent's pid is given, not read at
start: a parent killed before the loop starts must end it too."""


def default_workers() -> int:
    """Twice the cores this process may run on (``os.sched_getaffinity``)."""
    return 2 * len(os.sched_getaffinity(0))


@contextlib.contextmanager
def cpu_load(n: int | None = None, max_s: float = MAX_LOAD_S) -> Iterator[list[subprocess.Popen]]:
    """Run ``n`` busy processes (default :func:`default_workers`) for the duration of the block."""
    n = default_workers() if n is None else int(n)
    if not 0 <= n <= 256:
        raise ValueError(f"load workers must be in 0..256, got {n}")
    if not 0 < max_s <= MAX_LOAD_S:
        raise ValueError(f"max_s must be in (0, {MAX_LOAD_S:.0f}] s, got {max_s!r}")
    procs = [subprocess.Popen([sys.executable, "-c", _SPIN.format(max_s=float(max_s), parent=os.getpid())], stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.bench.load", description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=None, help="busy processes (default: 2 x cores)")
    ap.add_argument("--max-s", type=float, default=MAX_LOAD_S, help="wall seconds each runs at most")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND ARGS...")
    a = ap.parse_args(argv)
    cmd = a.command[1:] if a.command[:1] == ["--"] else a.command
    if not cmd:
        ap.error("no command given (put it after --)")
    # SIGTERM (``kill``, a CI timeout) unwinds like Ctrl-C, so the load ends with the command
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        with cpu_load(a.workers, a.max_s):
            return subprocess.call(cmd)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
