"""How a sweep's runs are flown: one supervised child process per run, on a local pool or Ray.
* Local (default): a ``concurrent.futures.ProcessPoolExecutor`` with the ``spawn`` context and
  ``workers`` processes. Each pool worker *supervises* one run at a time: it starts the flight as
  a child process (``python -m harness.sweeps.execute _child RUN.json``) in a new session, with its logs in
  the run directory, waits under a per-run deadline (``time.monotonic``) and on expiry terminates,
  waits, then kills the child's process group. A flight that crashes or hangs is recorded as
  ``crashed`` / ``timed_out`` with its logs; the sweep goes on.
* Ray (``ray_address``): each run is a ``ray.remote(num_cpus=1)`` task running the same
  supervisor in a node-local temporary directory; its artefacts come back as a tar.gz and are
  unpacked into ``DIR/runs/<id>/`` by the driver.

Instances: a run takes the lowest free instance slot ``i`` on its host (an exclusive ``flock`` on
a per-user lock file, released by the kernel even on SIGKILL, and the ports 14540 + i (UDP) and
4560 + i (TCP) free to bind), so concurrent runs never share a port. ``i < 40`` keeps
``14540 + i`` clear of PX4's ``14580 + j`` ports.

Restart: a run is done when ``DIR/runs/<id>/report.json`` exists and parses (it is written
atomically: temporary file, fsync, ``os.replace``). A resumed sweep skips done runs; runs that
were in flight when the sweep was killed are flown again. Every start of a run appends one line
to ``DIR/runs/<id>/attempts.jsonl``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import io
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from pathlib import Path

from harness.autopilots.px4.discover import MAX_INSTANCE
from harness.flight.fly import Backend
from harness.outputs.files import OutputError, atomic_write_text, contained
from harness.outputs.jsonio import jsonable
from harness.sweeps.spec import Outcome, RunSpec, SweepError, SweepFileError, SweepSpec, fly_overrides, load_sweep
from harness.sweeps.table import run_is_done, write_results
from harness.world.sim import AidingMode
from uavsar.measurements import RadarAiding

log = logging.getLogger(__name__)


MAX_INSTANCES = MAX_INSTANCE + 1
"""Instance slots per host (the port plan's ``harness.autopilots.px4.discover.MAX_INSTANCE`` + 1)."""


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


@contextlib.contextmanager
def instance_slot(max_instances: int = MAX_INSTANCES):
    """Hold the lowest free instance slot on this host for the duration of the block.

    A slot is an exclusive ``flock`` on ``$TMPDIR/uavsar-instances-<uid>/<i>.lock`` with UDP
    14540 + i and TCP 4560 + i free; it yields ``(i, fd)``. The kernel drops the lock when the last
    holder of ``fd`` dies, even on SIGKILL: hand ``fd`` to the flight's process (``pass_fds``) and the
    slot stays taken until that process is gone too, not only its supervisor.
    """
    root = Path(tempfile.gettempdir()) / f"uavsar-instances-{os.getuid()}"
    root.mkdir(exist_ok=True)
    deadline = time.monotonic() + 600.0
    while True:
        for i in range(max_instances):
            f = open(root / f"{i}.lock", "w")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                continue
            if _port_free(14540 + i, socket.SOCK_DGRAM) and _port_free(4560 + i, socket.SOCK_STREAM):
                try:
                    yield i, f.fileno()
                finally:
                    fcntl.flock(f, fcntl.LOCK_UN)
                    f.close()
                return
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
        if time.monotonic() > deadline:
            raise SweepError(f"no free instance slot among {max_instances} on {socket.gethostname()}")
        time.sleep(0.5)


def _tail(path: Path, n: int = 30) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def _kill_group(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """Terminate the child's process group, wait ``grace_s``, then kill it."""
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def execute_run(payload: dict, work_dir: str, pack: bool = False) -> dict:
    """Fly one run in a child process under a deadline; return its record.

    Parameters
    ----------
    payload : dict
        ``{"run_id", "params", "fly": FlyConfig keywords (JSON-able), "deadline_s"}``.
    work_dir : str
        The run directory: ``run.json``, ``attempts.jsonl``, ``stdout.log``, ``stderr.log`` and the
        flight's own outputs in ``flight/``.
    pack : bool
        Return the run directory as a tar.gz in ``record["_artefacts"]`` (Ray: the driver unpacks it).

    Returns
    -------
    dict
        ``{"run_id", "params", "outcome", "returncode", "run_wall_s", "instance", "host",
        "logs", "error", "report"}``; ``report`` is the flight's report (None unless ``ok``).
    """
    wd = Path(work_dir)
    wd.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with instance_slot() as (instance, slot_fd):
        run_json = wd / "run.json"
        atomic_write_text(run_json, json.dumps({**payload, "instance": instance}, indent=2))
        with open(wd / "attempts.jsonl", "a") as f:
            f.write(json.dumps({"started_unix_s": time.time(), "host": socket.gethostname(), "pid": os.getpid(),
                                "instance": instance}) + "\n")
        with open(wd / "stdout.log", "wb") as out, open(wd / "stderr.log", "wb") as err:
            env = {**os.environ, "PYTHONUNBUFFERED": "1"}
            # the flight holds the slot's lock too (an orphan keeps its ports, so its slot stays taken), and is
            # told whom to watch: os.getppid() at its start would already be init if we died while it imported
            proc = subprocess.Popen([sys.executable, "-m", "harness.sweeps.execute", "_child", str(run_json),
                                     str(os.getpid())], stdout=out, stderr=err, stdin=subprocess.DEVNULL, cwd=str(wd),
                                    env=env, start_new_session=True, pass_fds=(slot_fd,))
            timed_out = False
            try:
                proc.wait(timeout=float(payload["deadline_s"]))
            except subprocess.TimeoutExpired:
                timed_out = True
                log.warning("run %s: past its %.0f s deadline; killing it", payload["run_id"], payload["deadline_s"])
            finally:
                _kill_group(proc)  # also reaps anything the flight left behind in its group
    rc = proc.returncode
    report = None
    error = ""
    if timed_out:
        outcome = Outcome.TIMED_OUT
        error = f"killed after the {payload['deadline_s']:.0f} s deadline"
    elif rc == 0:
        try:
            report = json.loads((wd / "flight" / "report.json").read_text())
            outcome = Outcome.OK
        except (OSError, ValueError) as exc:
            outcome, error = Outcome.CRASHED, f"exited 0 without a readable flight/report.json: {exc}"
    elif rc == 2:
        outcome, error = Outcome.SETUP_FAILED, _tail(wd / "stderr.log", 5)
    else:
        outcome = Outcome.CRASHED
        error = f"exit status {rc}" + (f" (signal {-rc})" if rc is not None and rc < 0 else "")
    record = {
        "run_id": payload["run_id"], "params": payload["params"], "outcome": outcome.value, "returncode": rc,
        "run_wall_s": time.monotonic() - t0, "instance": instance, "host": socket.gethostname(),
        "logs": {"stdout": "stdout.log", "stderr": "stderr.log"}, "error": error,
        "stderr_tail": _tail(wd / "stderr.log") if outcome is not Outcome.OK else "", "report": report,
    }
    if pack:
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tar:
            tar.add(wd, arcname=".")
        record["_artefacts"] = buf.getvalue()
    return record


def _watch_parent(parent_pid: int, period_s: float = 0.5, group: bool = False) -> None:
    """Exit (killing our process group if ``group``) as soon as ``parent_pid`` is gone.

    ``parent_pid`` must come from the parent itself: if it is already gone (we were orphaned before
    this runs), we exit at once.
    """

    def orphaned() -> bool:
        return os.getppid() != parent_pid

    def leave() -> None:
        if group:
            with contextlib.suppress(OSError):
                os.killpg(os.getpgrp(), signal.SIGKILL)
        os._exit(70)

    if orphaned():
        leave()

    def watch() -> None:
        while True:
            time.sleep(period_s)
            if orphaned():
                leave()

    threading.Thread(target=watch, name="uavsar-parent-watch", daemon=True).start()


def _child_main(run_json: str, parent_pid: int) -> int:
    """Entry point of the flight process: build the FlyConfig from ``run.json`` and fly."""
    from harness.flight.fly import FlightSetupError, FlyConfig, fly
    from radar_emulator.adc import Impairments

    _watch_parent(parent_pid, group=True)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    payload = json.loads(Path(run_json).read_text())
    kw = dict(payload["fly"])
    kw["backend"] = Backend(kw["backend"])
    kw["aiding"] = AidingMode(kw["aiding"])
    # a run.json written before the key existed (a sweep resumed after an upgrade) flew flow
    kw["radar_aiding"] = RadarAiding(kw.get("radar_aiding", RadarAiding.FLOW.value))
    for radar in ("front", "down"):
        if kw.get(f"{radar}_impairments") is not None:
            kw[f"{radar}_impairments"] = Impairments(**kw[f"{radar}_impairments"])
    for k in ("ekf_overrides", "px4_params"):
        if k in kw:
            kw[k] = tuple(tuple(x) for x in kw[k])
    # force: a run flown again (--retry-failed, or in flight when the sweep was killed) replaces its own flight/
    cfg = FlyConfig(**kw, out=Path(run_json).parent / "flight", instance=int(payload["instance"]), progress=False,
                    force=True)
    try:
        report = fly(cfg)
    except FlightSetupError as exc:
        log.error("setup failed: %s", exc)
        print(f"setup failed: {exc}", file=sys.stderr)
        return 2
    log.info("run %s: %s, passed=%s", payload["run_id"], report.get("status"), report.get("passed"))
    return 0


def payload_of(spec: SweepSpec, run: RunSpec) -> dict:
    kw = fly_overrides(spec, run)
    kw["backend"] = kw["backend"].value
    kw["aiding"] = kw["aiding"].value
    kw["radar_aiding"] = kw["radar_aiding"].value
    for radar in ("front", "down"):
        if f"{radar}_impairments" in kw:
            kw[f"{radar}_impairments"] = dataclasses.asdict(kw[f"{radar}_impairments"])
    return {"run_id": run.run_id, "params": dict(run.params), "fly": kw, "deadline_s": spec.deadline_s}


def _worker_init(parent_pid: int) -> None:
    _watch_parent(parent_pid)


def _ray_execute(payload: dict) -> dict:
    """The Ray task body: supervise the run in a node-local temporary directory, pack it."""
    with tempfile.TemporaryDirectory(prefix=f"uavsar-sweep-{payload['run_id'][:40]}-") as tmp:
        return execute_run(payload, tmp, pack=True)


# --------------------------------------------------------------------------------------------
# the sweep
# --------------------------------------------------------------------------------------------


def _progress(enabled: bool):
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("[red]failures {task.fields[failures]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                    disable=not enabled, console=Console(stderr=True))


def _store(out: Path, record: dict) -> bool:
    """Write a finished run's record (unpacking Ray artefacts first); return whether it failed."""
    run_dir = out / "runs" / record["run_id"]
    run_dir.mkdir(parents=True, exist_ok=True)
    blob = record.pop("_artefacts", None)
    if blob is not None:
        with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tar:
            tar.extractall(run_dir, filter="data")
    atomic_write_text(run_dir / "report.json", json.dumps(jsonable(record), indent=2))
    return not (record["outcome"] == Outcome.OK.value and (record.get("report") or {}).get("passed", False))


def _failed_record(payload: dict, exc: BaseException) -> dict:
    return {"run_id": payload["run_id"], "params": payload["params"], "outcome": Outcome.CRASHED.value,
            "returncode": None, "run_wall_s": None, "instance": None, "host": socket.gethostname(),
            "logs": {}, "error": f"supervisor failed: {type(exc).__name__}: {exc}", "stderr_tail": "", "report": None}


SWEEPS_ROOT = Path("runs") / "sweeps"
"""Where a sweep without ``out`` writes: ``runs/sweeps/<name>``."""


def run_sweep(path: str | Path, workers: int = 2, ray_address: str | None = None, out: str | Path | None = None,
              progress: bool = True, retry_failed: bool = False, force: bool = False) -> dict:
    """Run (or resume) the sweep in ``path``; write its table, plots and summary into ``out``.

    Parameters
    ----------
    path : path of the sweep YAML.
    workers : concurrent runs on the local pool (also Ray's CPU count when it starts a local Ray).
    ray_address : None for the local pool; ``"local"`` starts (or reuses) a local Ray with
        ``num_cpus=workers``; ``"auto"`` or ``"HOST:PORT"`` / ``"ray://..."`` joins a cluster.
    out : output directory (default ``runs/sweeps/<sweep name>``).
    progress : show a progress bar on stderr.
    retry_failed : fly again the runs recorded as crashed / timed out / setup failed.
    force : run into an ``out`` that holds another sweep's results (another name, mission or
        backend in its ``sweep.yaml``); without it that is a `SweepError`. The same sweep resumes.

    Returns
    -------
    dict
        ``{"out", "results_csv", "results_json", "plots", "summary", "rows", "skipped", "flown",
        "failed"}``; ``failed``: runs that failed a check, crashed, timed out or failed to set up.
    """
    spec = load_sweep(path)
    if workers < 1:
        raise SweepError(f"workers must be >= 1, got {workers}")
    try:
        out_dir = Path(out) if out is not None else contained(SWEEPS_ROOT, spec.name, f"{path}: name")
    except OutputError as exc:
        raise SweepError(str(exc)) from None
    if out_dir.exists() and not out_dir.is_dir():
        raise SweepError(f"--out {out_dir} is a file; a sweep writes a directory")
    _check_same_sweep(out_dir, spec, force)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "sweep.yaml", Path(path).read_text())
    runs = spec.runs()
    todo = []
    for r in runs:
        d = out_dir / "runs" / r.run_id
        if run_is_done(d):
            if not retry_failed or json.loads((d / "report.json").read_text())["outcome"] == Outcome.OK.value:
                continue
            (d / "report.json").unlink()
        todo.append(r)
    skipped = len(runs) - len(todo)
    failures = sum(1 for r in runs if r not in todo and _record_failed(out_dir / "runs" / r.run_id))
    log.info("sweep %s: %d runs, %d already done, %d to fly", spec.name, len(runs), skipped, len(todo))
    payloads = [payload_of(spec, r) for r in todo]
    with _progress(progress) as prog:
        task = prog.add_task(spec.name, total=len(runs), completed=skipped, failures=failures)

        def done(record: dict) -> None:
            nonlocal failures
            failures += _store(out_dir, record)
            prog.update(task, advance=1, failures=failures)

        if ray_address is None:
            _run_local(payloads, out_dir, workers, done)
        else:
            _run_ray(payloads, ray_address, workers, done)
    res = write_results(spec, out_dir, runs)
    return {"out": str(out_dir), "results_csv": str(out_dir / "results.csv"), "results_json": str(out_dir / "results.json"),
            "plots": [str(p) for p in res["plots"]], "summary": res["summary"], "rows": res["rows"],
            "skipped": skipped, "flown": len(todo), "failed": sum(1 for r in res["rows"] if not r.get("passed"))}


def _check_same_sweep(out_dir: Path, spec: SweepSpec, force: bool) -> None:
    """Refuse ``out_dir`` when it holds another sweep's results (unless ``force``): its
    ``sweep.yaml`` names another sweep, mission or backend, or it has results without one."""
    old_file = out_dir / "sweep.yaml"
    if force or not out_dir.is_dir():
        return
    hint = "pass --force to run into it anyway, or choose another --out"
    if not old_file.exists():
        if (out_dir / "results.csv").exists() or (out_dir / "runs").exists():
            raise SweepError(f"{out_dir} holds sweep results without a sweep.yaml; {hint}")
        return
    try:
        old = load_sweep(old_file)
    except SweepFileError as exc:
        raise SweepError(f"{out_dir} holds another sweep's results (its sweep.yaml does not load: {exc}); {hint}") from None
    # the copy is named sweep.yaml: its name is the one it states (a file without ``name:`` is named
    # after its own stem, which the copy has lost)
    import yaml

    keys = ("name", "mission", "backend") if "name" in (yaml.safe_load(old_file.read_text()) or {}) else ("mission", "backend")
    differ = [f"{k} {getattr(old, k)!r} (this sweep: {getattr(spec, k)!r})" for k in keys
              if getattr(old, k) != getattr(spec, k)]
    if differ:
        raise SweepError(f"{out_dir} holds another sweep's results: {', '.join(differ)}; {hint}")


def _record_failed(run_dir: Path) -> bool:
    rec = json.loads((run_dir / "report.json").read_text())
    return not (rec["outcome"] == Outcome.OK.value and (rec.get("report") or {}).get("passed", False))


def _run_local(payloads: list[dict], out: Path, workers: int, done) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    if not payloads:
        return
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(payloads)), mp_context=ctx, initializer=_worker_init,
                             initargs=(os.getpid(),)) as pool:
        futs = {pool.submit(execute_run, p, str(out / "runs" / p["run_id"])): p for p in payloads}
        for fut in as_completed(futs):
            try:
                rec = fut.result()
            except Exception as exc:  # the supervisor itself failed: record it, keep going
                log.error("run %s: %s", futs[fut]["run_id"], exc)
                rec = _failed_record(futs[fut], exc)
            done(rec)


def _run_ray(payloads: list[dict], address: str, workers: int, done) -> None:
    try:
        import ray
    except ImportError as exc:
        raise SweepError(f"--ray needs the 'ray' package (pip install ray): {exc}") from None
    if not ray.is_initialized():
        try:
            if address == "local":
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise SweepError(f"cannot reach the Ray cluster at {address!r}: {exc} "
                             "(use 'local' to start one on this machine)") from None
    if not payloads:
        return
    task = ray.remote(num_cpus=1, max_retries=0)(_ray_execute)
    pending = {task.remote(p): p for p in payloads}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            p = pending.pop(ref)
            try:
                rec = ray.get(ref)
            except Exception as exc:  # the task or its node failed
                log.error("run %s: %s", p["run_id"], exc)
                rec = _failed_record(p, exc)
            done(rec)


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "_child":
        sys.exit(_child_main(sys.argv[2], int(sys.argv[3])))
    print("usage: python -m harness.sweeps.execute _child RUN.json (internal); use `uavsar sweep SWEEP.yaml`", file=sys.stderr)
    sys.exit(64)
