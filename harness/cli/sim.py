"""``uavsar sim``: parse, stand the vehicle up for any client until Ctrl-C, print the checks, exit 0 / 1."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli import limits as L
from harness.cli.common import EXIT_CHECK_FAILED, EXIT_OK, fail, print_flight


def sim(
    backend: str = typer.Option("embedded", help="embedded, or px4 (PX4 SITL on the simulated vehicle; clients "
                                                "connect to PX4's own ports)."),
    px4: Optional[str] = typer.Option(None, "--px4", help="PX4 SITL for --backend px4 (else $PX4_SITL, then px4 on PATH)."),
    scene: str = typer.Option("lab", help="Scene name or YAML file."),
    seed: int = typer.Option(0, min=0, max=L.SEED_MAX, help="Random seed."),
    speed_factor: float = typer.Option(1.0, "--speed-factor", min=L.SPEED_FACTOR_MIN, max=L.SPEED_FACTOR_MAX,
                                       help="Free-running pace: vehicle seconds per wall second (at most)."),
    out: Path = typer.Option(Path("runs/sim"), help="Output directory (an earlier flight's results there need --force)."),
    until_landed: bool = typer.Option(False, "--until-landed", help="Stop at the first landing and disarm after a take-off."),
    instance: int = typer.Option(0, min=0, max=L.INSTANCE_MAX, help="Instance id: UDP 14540+i (API), 14550+i "
                                                                     "(ground station), TCP 8765+i (live view)."),
    live: Optional[bool] = typer.Option(None, "--live/--no-live", help="Serve the live view (Foxglove WebSocket, "
                                        "TCP 8765+i; default on with the embedded backend, not served on PX4 yet)."),
    pointcloud: Optional[str] = typer.Option(None, help="U-Net checkpoint for the accepted windows' point clouds "
                                                        "(default: the shipped one; 'none': skip them)."),
    force: bool = typer.Option(False, "--force", help="Replace an earlier flight's results in --out."),
    json_out: bool = typer.Option(False, "--json", help="Print report.json to stdout."),
) -> None:
    """Stand the simulated vehicle up for any MAVLink client (MAVSDK, pymavlink, QGroundControl) until
    Ctrl-C; then write DIR/report.json, the flight log and PNGs. Exit 0: all checks pass; 1: a check failed."""
    from harness.flight.serve import ServeConfig, serve

    if backend not in ("embedded", "px4"):
        fail(f"--backend {backend!r}: use embedded or px4")
    if px4 is not None and backend != "px4":
        fail(f"--px4 does not apply to --backend {backend} (only to --backend px4)")
    cfg = ServeConfig(scene=scene, seed=seed, speed_factor=speed_factor, out=out, until_landed=until_landed,
                      instance=instance, live=(backend == "embedded") if live is None else live,
                      pointcloud_checkpoint=pointcloud, force=force)

    def echo(line: str) -> None:
        typer.echo(line, err=True)

    if backend == "px4":
        from harness.flight.serve_px4 import serve_px4

        report = serve_px4(cfg, px4, echo=echo)
    else:
        report = serve(cfg, echo=echo)
    print_flight(report, out, json_out, note=f"; stopped by {report['sim']['stopped_by']}")
    raise typer.Exit(EXIT_OK if report["passed"] else EXIT_CHECK_FAILED)
