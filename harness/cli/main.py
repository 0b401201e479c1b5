"""The ``uavsar`` command.

Exit status everywhere: 0 success (every check passed), 1 a check failed, 2 a setup or usage error.
Heavy modules are imported inside the commands so that ``uavsar --help`` stays instant.
"""

from __future__ import annotations

import logging
import sys

import typer

from harness.cli import bench, dataset, estimate, fly, px4, replay, snapshot, sweep, train
from harness.cli.common import EXIT_USAGE, UsageError

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="uavsar: radar-only UAV navigation and synthetic-array sensing, in closed loop with an autopilot.",
)
app.add_typer(bench.app, name="bench")
app.add_typer(estimate.app, name="estimate")
app.add_typer(px4.app, name="px4")
app.add_typer(dataset.app, name="dataset")
for command in (snapshot.emulate, fly.fly, replay.replay, snapshot.image, sweep.sweep, train.train):
    app.command()(command)


@app.callback()
def _main(verbose: bool = typer.Option(False, "--verbose", "-v", help="Debug logging.")) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


@app.command()
def version() -> None:
    """Print the package version."""
    from importlib.metadata import version as v

    typer.echo(v("uavsar"))


def main() -> None:
    try:
        app()
    except UsageError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(EXIT_USAGE)


if __name__ == "__main__":
    main()
