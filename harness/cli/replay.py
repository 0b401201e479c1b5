"""``uavsar replay``: parse, replay, point at the report."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli.common import emit_json, fail


def replay(
    log: Path = typer.Argument(..., help="Our .mcap / ROS 2 bag, or a field log (ROS 1 .bag, ROS 2 bag)."),
    ekf: str = typer.Option("embedded", help="embedded or px4."),
    px4: Optional[str] = typer.Option(None, "--px4", help="PX4 SITL for --ekf px4."),
    config: Optional[Path] = typer.Option(None, help="YAML map: topic names and radar extrinsics."),
    out: Path = typer.Option(Path("runs/replay"), help="Output directory (report.html, report.json, PNGs)."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Replay a log through the estimators and an EKF; write the paper's figures as a report."""
    from harness.logs.reader import LogError
    from harness.replay.run import replay as run_replay

    try:
        result = run_replay(log, ekf=ekf, px4_path=px4, config=config, out=out)
    except (LogError, FileNotFoundError, ValueError, NotImplementedError) as exc:
        fail(str(exc))
    if json_out:
        emit_json(result)
    else:
        typer.echo(f"report: {out / 'report.html'}")
