"""``uavsar sim``: parse, stand the vehicle up for any client until Ctrl-C, print the checks, exit 0 / 1."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli import limits as L
from harness.cli.common import EXIT_CHECK_FAILED, EXIT_OK, fail, print_flight


def sim(
    backend: str = typer.Option("embedded", help="embedded (PX4 SITL: not yet)."),
    scene: str = typer.Option("lab", help="Scene name or YAML file."),
    seed: int = typer.Option(0, min=0, max=L.SEED_MAX, help="Random seed."),
    speed_factor: float = typer.Option(1.0, "--speed-factor", min=L.SPEED_FACTOR_MIN, max=L.SPEED_FACTOR_MAX,
                                       help="Free-running pace: vehicle seconds per wall second (at most)."),
    out: Path = typer.Option(Path("runs/sim"), help="Output directory (an earlier flight's results there need --force)."),
    until_landed: bool = typer.Option(False, "--until-landed", help="Stop at the first landing and disarm after a take-off."),
    instance: int = typer.Option(0, min=0, max=L.INSTANCE_MAX, help="Instance id: UDP 14540+i (API), 14550+i "
                                                                     "(ground station), TCP 8765+i (live view)."),
    live: bool = typer.Option(True, help="Serve the live view (Foxglove WebSocket, TCP 8765+i)."),
    pointcloud: Optional[str] = typer.Option(None, help="U-Net checkpoint for the accepted windows' point clouds "
                                                        "(default: the shipped one; 'none': skip them)."),
    force: bool = typer.Option(False, "--force", help="Replace an earlier flight's results in --out."),
    json_out: bool = typer.Option(False, "--json", help="Print report.json to stdout."),
) -> None:
    """Stand the simulated vehicle up for any MAVLink client (MAVSDK, pymavlink, QGroundControl) until
    Ctrl-C; then write DIR/report.json, the flight log and PNGs. Exit 0: all checks pass; 1: a check failed."""
    from harness.flight.serve import ServeConfig, serve

    if backend != "embedded":
        fail(f"--backend {backend!r}: uavsar sim runs the embedded backend only (PX4 SITL: not yet)")
    cfg = ServeConfig(scene=scene, seed=seed, speed_factor=speed_factor, out=out, until_landed=until_landed,
                      instance=instance, live=live, pointcloud_checkpoint=pointcloud, force=force)
    report = serve(cfg, echo=lambda line: typer.echo(line, err=True))
    print_flight(report, out, json_out, note=f"; stopped by {report['sim']['stopped_by']}")
    raise typer.Exit(EXIT_OK if report["passed"] else EXIT_CHECK_FAILED)
