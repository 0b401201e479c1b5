"""The CPU load of the determinism checks ends with its caller, however the caller ends."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness.bench.load import cpu_load

REPO = Path(__file__).resolve().parents[1]


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        pytest.skip("no /proc/PID/task/PID/children here (Linux only)")
    return [int(x) for x in text.split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_gone(pids: list[int], within_s: float = 30.0) -> list[int]:
    end = time.monotonic() + within_s  # a liveness bound, not a timing claim: the loop checks its parent each pass
    while time.monotonic() < end and any(_alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def test_cpu_load_runs_its_processes_and_ends_them():
    with cpu_load(2, max_s=60.0) as procs:
        assert len(procs) == 2 and all(p.poll() is None for p in procs)
    assert all(p.poll() is not None for p in procs)
    with pytest.raises(ValueError), cpu_load(-1):
        pass


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_a_killed_load_command_leaves_nothing_spinning(sig):
    proc = subprocess.Popen([sys.executable, "-m", "harness.bench.load", "--workers", "2", "--max-s", "120", "--",
                             "sleep", "60"], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    spinners: list[int] = []
    try:
        end = time.monotonic() + 30.0
        while time.monotonic() < end and len(spinners) < 2:
            spinners = [p for p in _children(proc.pid) if "parent = " in _cmdline(p)]
            time.sleep(0.1)
        assert len(spinners) == 2, _children(proc.pid)
        os.kill(proc.pid, sig)
        proc.wait(timeout=30)
        assert not _wait_gone(spinners), "load processes outlived the killed command"
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in spinners:
            with contextlib.suppress(OSError):
                os.kill(p, signal.SIGKILL)
