"""``uavsar px4 ...``: PX4 SITL helpers."""

from __future__ import annotations

from typing import Optional

import typer

from harness.cli import limits as L
from harness.cli.common import EXIT_OK, EXIT_USAGE, emit_json

app = typer.Typer(no_args_is_help=True, help='PX4 SITL helpers.')


@app.command("doctor")
def px4_doctor_cmd(
    px4: Optional[str] = typer.Option(None, "--px4", help="PX4 SITL: an installed px4 or a build/px4_sitl_default dir."),
    instance: int = typer.Option(0, min=0, max=L.INSTANCE_MAX, help="PX4 instance id (ports 4560+i, 14540+i, ...)."),
) -> None:
    """Say which PX4 was found, its version, and whether the ports it needs are free (exit 2: none usable)."""
    from harness.autopilots.px4.discover import px4_doctor

    report = px4_doctor(px4, instance=instance)
    emit_json(report)
    raise typer.Exit(EXIT_OK if report.get("ok", report.get("found")) else EXIT_USAGE)
