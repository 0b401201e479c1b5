"""PX4 SITL as a child process: one runner object per process, like PX4's own test runner.

``Px4Runner.start()`` makes a fresh working directory inside the run directory, writes the
parameter file as a ``px4-rc.params`` (rcS sources it from ``PATH`` before ekf2 starts; the
directory goes first on the child's ``PATH``), and starts

``px4 -d -i <instance> -w <run_dir>/rootfs <etc_dir> -s etc/init.d-posix/rcS``

with ``PX4_SIM_MODEL=none_iris`` (external simulator: simulator_mavlink connects to TCP
4560 + instance) and ``PX4_SIM_SPEED_FACTOR``. Its console goes to ``<run_dir>/px4.log``,
its ULogs to ``<run_dir>/rootfs/log``. ``stop()`` is terminate, wait, kill.
"""

from __future__ import annotations

import atexit
import logging
import os
import re
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from harness.autopilots.px4.discover import Px4Install, params_file_for

log = logging.getLogger(__name__)

EXTERNAL_SIM_MODEL = "none_iris"
"""Airframe 10016_none_iris: the quadrotor with simulator_mavlink (plain ``none`` starts SIH)."""


class Px4RunnerError(RuntimeError):
    """PX4 failed to start, died, or was misconfigured; the message names the log to read."""


class ParamFileError(ValueError):
    """A malformed line in a PX4 parameter file."""


PARAMS_APPLIED_MARK = "INFO  [harness] parameter set applied"
"""Echoed by the generated px4-rc.params: proof in the console log that rcS sourced it."""

_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


def read_params(path: Path) -> dict[str, float | int]:
    """Parse ``NAME VALUE  # comment`` lines (blank lines and ``#`` comments ignored).

    Values with a decimal point or exponent are floats, the rest ints. PX4 names are at most
    16 characters of ``A-Z0-9_``.
    """
    out: dict[str, float | int] = {}
    for n, raw in enumerate(Path(path).read_text().splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2 or not _NAME.match(parts[0]):
            raise ParamFileError(f"{path}:{n}: expected 'NAME VALUE', got {raw!r}")
        try:
            val: float | int = float(parts[1]) if re.search(r"[.eE]", parts[1]) else int(parts[1])
        except ValueError:
            raise ParamFileError(f"{path}:{n}: value {parts[1]!r} is not a number") from None
        if parts[0] in out:
            raise ParamFileError(f"{path}:{n}: {parts[0]} set twice")
        out[parts[0]] = val
    return out


def rc_params_script(params: dict[str, float | int]) -> str:
    """The ``px4-rc.params`` body: one ``param set`` per parameter (rcS runs it with /bin/sh)."""
    lines = ["#!/bin/sh", "# written by harness.autopilots.px4.runner: GPS-denied flow+range parameters"]
    lines += [f"param set {k} {v}" for k, v in params.items()]
    lines.append(f"echo \"{PARAMS_APPLIED_MARK} ({len(params)})\"")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Px4RunConfig:
    """How to start one PX4.

    Attributes
    ----------
    instance : int
        PX4 instance (ports 4560+i, 14540+i, ...), 0..9.
    speed_factor : float
        ``PX4_SIM_SPEED_FACTOR`` (rcS scales the link-loss timeouts with it; in lockstep the
        simulator sets the pace, this only keeps those timeouts sensible).
    model : str
        ``PX4_SIM_MODEL``.
    params_file : Path | None
        Parameter file; None picks the one for the PX4 version found.
    extra_params : tuple of (name, value)
        Set after the file's (overrides).
    start_timeout_s : float
        Wall time to wait for PX4 to reach its simulator-connect step.
    """

    instance: int = 0
    speed_factor: float = 1.0
    model: str = EXTERNAL_SIM_MODEL
    params_file: Path | None = None
    extra_params: tuple[tuple[str, float | int], ...] = ()
    start_timeout_s: float = 30.0
    ready_mark: str | None = None
    """The console line that says PX4 is up; None: its simulator-connect step (an external simulator
    model). PX4's own SIH model (``sihsim_quadx``) simulates itself: ``Startup script returned successfully``."""

    def __post_init__(self) -> None:
        if not (isinstance(self.instance, int) and 0 <= self.instance <= 9):
            raise ValueError(f"Px4RunConfig.instance must be 0..9, got {self.instance!r}")
        if not (self.speed_factor > 0):
            raise ValueError(f"Px4RunConfig.speed_factor must be > 0, got {self.speed_factor!r}")
        for k, _ in self.extra_params:
            if not _NAME.match(k):
                raise ValueError(f"Px4RunConfig.extra_params: {k!r} is not a PX4 parameter name")


class Px4Runner:
    """One PX4 SITL process: ``start()``, ``started_ok()``, ``poll()``, ``stop()``.

    Parameters
    ----------
    install : Px4Install
        From :func:`harness.autopilots.px4.discover.find_px4`.
    run_dir : Path
        Where the working directory, the console log and the ULogs go (created).
    config : Px4RunConfig
    """

    def __init__(self, install: Px4Install, run_dir: Path, config: Px4RunConfig = Px4RunConfig()) -> None:
        self.install = install
        self.run_dir = Path(run_dir)
        self.config = config
        self.proc: subprocess.Popen | None = None
        self._log_fh = None
        self.params: dict[str, float | int] = {}

    @property
    def log_path(self) -> Path:
        return self.run_dir / "px4.log"

    @property
    def rootfs(self) -> Path:
        return self.run_dir / "rootfs"

    def ulogs(self) -> list[Path]:
        """ULog files PX4 wrote in this run."""
        return sorted((self.rootfs / "log").rglob("*.ulg")) if (self.rootfs / "log").is_dir() else []

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def log_tail(self, n: int = 25) -> str:
        return "\n".join(self.log_text().splitlines()[-n:])

    def start(self) -> None:
        """Write the parameters and start PX4 (it then waits to connect to the simulator)."""
        if self.proc is not None:
            raise Px4RunnerError("Px4Runner.start() called twice: one runner per process")
        cfg = self.config
        pfile = cfg.params_file or params_file_for(self.install.version)
        self.params = read_params(pfile)
        self.params.update(dict(cfg.extra_params))
        self.rootfs.mkdir(parents=True, exist_ok=True)
        rc_dir = self.run_dir / "rc"
        rc_dir.mkdir(exist_ok=True)
        (rc_dir / "px4-rc.params").write_text(rc_params_script(self.params))
        env = dict(os.environ)
        env.update(
            PX4_SIM_MODEL=cfg.model,
            PX4_SIM_SPEED_FACTOR=f"{cfg.speed_factor:g}",
            PATH=f"{rc_dir}{os.pathsep}{env.get('PATH', '')}",
        )
        for k in ("PX4_SYS_AUTOSTART", "PX4_SIMULATOR", "PX4_SIM_HOSTNAME", "PX4_SIM_HOST_ADDR", "PX4_GZ_STANDALONE"):
            env.pop(k, None)
        cmd = [str(self.install.binary), "-d", "-i", str(cfg.instance), "-w", str(self.rootfs),
               "-s", "etc/init.d-posix/rcS", str(self.install.etc_dir)]
        log.info("starting PX4 %s (instance %d, speed factor %g) in %s", self.install.version, cfg.instance,
                 cfg.speed_factor, self.run_dir)
        self._log_fh = open(self.log_path, "wb")
        self.proc = subprocess.Popen(cmd, cwd=self.rootfs, env=env, stdin=subprocess.DEVNULL, stdout=self._log_fh,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        atexit.register(self.stop)  # PX4 runs in its own session: never leave it behind on interpreter exit

    def poll(self) -> None:
        """Raise :class:`Px4RunnerError` (with the log's tail) if PX4 has exited."""
        if self.proc is None:
            raise Px4RunnerError("PX4 not started")
        rc = self.proc.poll()
        if rc is not None:
            if "PX4 server already running" in self.log_text():
                raise Px4RunnerError(f"another PX4 of instance {self.config.instance} is already running on this "
                                     f"machine: stop it or choose another instance; log {self.log_path}")
            raise Px4RunnerError(f"PX4 exited with code {rc}; its log is {self.log_path}:\n{self.log_tail()}")

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def started_ok(self, timeout_s: float | None = None) -> None:
        """Wait (wall time) until PX4's log shows it waiting for the simulator, or fail clearly.

        Also fails if a parameter of the file is unknown to this PX4 (``param set`` reports
        ``Parameter ... not found``): the harness never silently flies without one. (rcS's own
        ``set-default`` of parameters the build lacks, e.g. IMU_GYRO_FFT_EN, are not ours.)
        """
        deadline = time.monotonic() + (self.config.start_timeout_s if timeout_s is None else timeout_s)
        while True:
            self.poll()
            text = self.log_text()
            missing = set(re.findall(r"[Pp]arameter (\w+) not found", text)) & set(self.params)
            if missing:
                raise Px4RunnerError(f"PX4 does not know parameters {sorted(set(missing))}: wrong parameter set "
                                     f"for {self.install.version}? Log: {self.log_path}")
            up = (self.config.ready_mark in text) if self.config.ready_mark else \
                ("Waiting for simulator" in text or "Simulator connected" in text)
            if up:
                if PARAMS_APPLIED_MARK not in text:
                    raise Px4RunnerError(f"PX4 started without the harness parameter set (rcS did not source "
                                         f"{self.run_dir / 'rc' / 'px4-rc.params'}); log {self.log_path}")
                return
            if "ERROR [init] Unknown model" in text:
                raise Px4RunnerError(f"PX4 has no airframe {self.config.model!r}: {self.log_path}")
            if time.monotonic() > deadline:
                raise Px4RunnerError(f"PX4 did not reach the simulator-connect step in time; log {self.log_path}:\n"
                                     f"{self.log_tail()}")
            time.sleep(0.05)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """Terminate, wait ``timeout_s``, then kill. Returns the exit code (None if never started)."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                log.warning("PX4 did not exit on SIGTERM within %.1f s: killing it", timeout_s)
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=timeout_s)
        if self._log_fh is not None:
            self._log_fh.close()
            self._log_fh = None
        return p.returncode

    def __enter__(self) -> "Px4Runner":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
