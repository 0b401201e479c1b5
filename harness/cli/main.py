"""The ``uavsar`` command.

Exit status everywhere (README "Exit codes", ``docs/reliability.md``):

* 0: done, and every check passed;
* 1: a mission or benchmark check failed (a sweep: any run failed its checks or crashed);
* 2: bad input or usage: one line ``error: <what and where>`` on stderr, no traceback;
* 3: an internal error: one line, and the traceback only with ``-v``.

`run` is the one place that maps exceptions to these codes; the command modules parse, call one
function elsewhere and map its result to 0 or 1. Heavy modules are imported inside the commands
so that ``uavsar --help`` stays instant.
"""

from __future__ import annotations

import logging
import sys
import traceback

import typer

from harness.cli import bench, dataset, estimate, fly, px4, replay, sim, snapshot, sweep, train
from harness.cli.common import EXIT_INTERNAL, EXIT_USAGE, UsageError

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="uavsar: radar-only UAV navigation and synthetic-array sensing, in closed loop with an autopilot.",
)
app.add_typer(bench.app, name="bench")
app.add_typer(estimate.app, name="estimate")
app.add_typer(px4.app, name="px4")
app.add_typer(dataset.app, name="dataset")
for command in (snapshot.emulate, fly.fly, sim.sim, replay.replay, snapshot.image, sweep.sweep, train.train):
    app.command()(command)

_verbose = False

USER_ERRORS: tuple[str, ...] = (
    # "module:Class": bad input or usage (exit 2). A class whose module was never imported cannot
    # have been raised, so the modules are looked up in sys.modules, not imported.
    "harness.cli.common:UsageError",
    "harness.outputs.files:OutputError",
    "radar_emulator.scene:SceneError",
    "radar_emulator.adc:EmulatorError",
    "radar_emulator.dca1000:Dca1000Error",
    "radar_emulator.materials:MaterialError",
    "radar_emulator.realdata:RealDataError",
    "uavsar.ticfg:TiCfgError",
    "uavsar.radar_config:RadarConfigError",
    "uavsar.pointcloud.grid:PointCloudError",
    "harness.dataset.masks:DatasetError",
    "harness.logs.captures:CaptureError",
    "harness.logs.schema:LogError",  # ReplayError, MissingTopicError, Px4ReplayUnavailable
    "harness.sweeps.spec:SweepFileError",
    "harness.sweeps.spec:SweepError",
    "harness.flight.fly:FlightSetupError",
    "harness.autopilots.embedded.mavlink_face:MavlinkFaceError",
    "harness.snapshot.image:ImageCommandError",
    "harness.autopilots.px4.discover:Px4NotFound",
    "harness.autopilots.px4.discover:Px4VersionError",
    "harness.autopilots.px4.bridge:PortInUseError",
    "harness.autopilots.px4.runner:ParamFileError",
)
"""The project's exceptions that mean bad input or usage: exit 2 with their message."""

OS_USER_ERRORS = (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError, PermissionError)
"""A path the user named that is missing, taken, or of the wrong kind: exit 2."""


def _user_error_types() -> tuple[type, ...]:
    out = []
    for entry in USER_ERRORS:
        mod, _, name = entry.partition(":")
        cls = getattr(sys.modules.get(mod), name, None)
        if isinstance(cls, type):
            out.append(cls)
    return (*out, *OS_USER_ERRORS)


def one_line(exc: BaseException | str) -> str:
    """The exception's message (or the text) on one line (lines joined with '; ')."""
    text = "; ".join(s.strip() for s in str(exc).splitlines() if s.strip())
    if isinstance(exc, OSError) and exc.filename is not None and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return text or type(exc).__name__


@app.callback()
def _main(verbose: bool = typer.Option(False, "--verbose", "-v", help="Debug logging; tracebacks of internal errors.")) -> None:
    global _verbose
    _verbose = verbose
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


@app.command()
def version() -> None:
    """Print the package version."""
    from importlib.metadata import version as v

    typer.echo(v("uavsar"))


def run(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); return its exit status."""
    global _verbose
    _verbose = False
    try:
        rv = app(args=argv, prog_name="uavsar", standalone_mode=False)
        return rv if isinstance(rv, int) else 0
    except typer.Exit as exc:  # a command's exit status, --help
        return exc.exit_code
    except typer.TyperException as exc:  # usage errors (bad option, value out of range): exit 2
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError" or ctx is None:
            exc.show()  # the help text, or click's own lines
        else:
            typer.echo(f"error: {ctx.command_path}: {one_line(exc.format_message())} "
                       f"(see '{ctx.command_path} --help')", err=True)
        return exc.exit_code
    except typer.Abort as exc:
        cause = exc.__cause__
        if isinstance(cause, EOFError):  # click turns EOFError (a truncated file) into Abort
            typer.echo(f"error: unexpected end of input: {one_line(cause)}", err=True)
            return EXIT_USAGE
        typer.echo("error: aborted", err=True)
        return EXIT_USAGE
    except KeyboardInterrupt:
        typer.echo("error: interrupted", err=True)
        return 130
    except Exception as exc:  # noqa: BLE001 - the one place exceptions become exit codes
        if isinstance(exc, _user_error_types()):
            typer.echo(f"error: {one_line(exc)}", err=True)
            if _verbose:
                traceback.print_exc()
            return EXIT_USAGE
        typer.echo(f"internal error: {type(exc).__name__}: {one_line(exc)}"
                   + ("" if _verbose else " (run with -v for the traceback)"), err=True)
        if _verbose:
            traceback.print_exc()
        return EXIT_INTERNAL


def main() -> None:
    sys.exit(run())


__all__ = ["EXIT_USAGE", "UsageError", "app", "main", "run"]


if __name__ == "__main__":
    main()
