"""What every command shares: the exit codes, usage errors, JSON output, ``KEY=VALUE`` options,
``--force``."""

from __future__ import annotations

import contextlib
import json
import zipfile
from pathlib import Path

import typer

from harness.outputs.jsonio import jsonable as _jsonable

EXIT_OK, EXIT_CHECK_FAILED, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 3


class UsageError(ValueError):
    """A setup or usage problem: printed on one line without a traceback, exit status 2."""


def fail(msg: str) -> None:
    """Refuse the command line: ``error: msg`` on stderr, exit status 2 (via ``main.run``)."""
    raise UsageError(msg)


@contextlib.contextmanager
def reading_user_file(path: Path):
    """Inside the block, a reader's damage report on the user's file ``path`` (ValueError,
    EOFError, OSError, a bad zip) is bad input: `UsageError` naming the file (exit 2). The
    project's own error classes pass through unchanged (``main.run`` maps them)."""
    try:
        yield
    except (EOFError, OSError, zipfile.BadZipFile, ValueError) as exc:
        if type(exc).__module__.split(".")[0] in ("harness", "uavsar", "radar_emulator"):
            raise
        if (isinstance(exc, OSError) and not isinstance(exc, (FileNotFoundError, IsADirectoryError, PermissionError))
                and exc.errno is not None):  # disk full, I/O error: not the file's fault
            raise
        text = "; ".join(s.strip() for s in str(exc).splitlines() if s.strip()) or type(exc).__name__
        raise UsageError(f"{path}: cannot read it: {type(exc).__name__}: {text}") from exc


FORCE = typer.Option(False, "--force", help="Replace the earlier results in --out.")


def emit_json(obj: dict) -> None:
    """Print one JSON object on stdout (NaN written as null)."""
    typer.echo(json.dumps(_jsonable(obj), indent=2, allow_nan=False))


BENCH_JSON = typer.Option(True, "--json/--no-json", help="One JSON object (default), or --no-json: one 'key = value' line per figure.")


def emit_bench(obj: dict, json_out: bool) -> None:
    """A benchmark's result: one JSON object, or flattened ``a.b = value`` lines for reading."""
    if json_out:
        emit_json(obj)
        return

    def lines(prefix: str, x):
        if isinstance(x, dict):
            for k, v in x.items():
                yield from lines(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            yield f"{prefix} = {json.dumps(x, allow_nan=False)}"

    for line in lines("", _jsonable(obj)):
        typer.echo(line)


def parse_params(items: list[str]) -> dict:
    """``KEY=VALUE`` strings to a dict, each value parsed as JSON when it is JSON, else kept as text."""
    out = {}
    for it in items:
        if "=" not in it or not it.split("=", 1)[0]:
            fail(f"--param expects KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def print_flight(report: dict, out: Path, json_out: bool, note: str = "") -> None:
    """A flight's verdict on stdout: report.json (``json_out``), or one line per check and where the
    report is (``note`` after its status)."""
    if json_out:
        emit_json(report)
        return
    for c in report["checks"]:
        mark = "SKIP" if c.get("skipped") else "PASS" if c["passed"] else "FAIL"
        typer.echo(f"[{mark}] {c['name']}: {c['value']} {c['op']} {c['limit']}" + (f" ({c['skipped']})" if c.get("skipped") else ""))
    typer.echo(f"report: {out / 'report.json'}  ({report['status']}{note})")
