"""``uavsar fly``: parse, fly, print the checks, exit 0 / 1 / 2."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli.common import EXIT_CHECK_FAILED, EXIT_OK, emit_json, fail, parse_params


def fly(
    mission: str = typer.Argument("lateral_pass", help="Mission: lateral_pass, hover, altitude_steps, yaw_rotation, box."),
    backend: Optional[str] = typer.Option(None, help="embedded or px4 (default: px4 when one is found, else embedded)."),
    px4: Optional[str] = typer.Option(None, "--px4", help="PX4 SITL: an installed px4 or a build/px4_sitl_default dir."),
    scene: str = typer.Option("lab", help="Scene name or YAML file."),
    seed: int = typer.Option(0, help="Random seed."),
    speed: Optional[float] = typer.Option(None, help="Commanded lateral speed [m/s] (mission parameter speed_m_s)."),
    param: list[str] = typer.Option([], "--param", help="Mission parameter KEY=VALUE (repeatable)."),
    aiding: str = typer.Option("emulated", help="emulated (radar emulator + estimators) or truth (noisy truth)."),
    out: Path = typer.Option(Path("runs/fly"), help="Output directory."),
    max_rtf: float = typer.Option(4.0, help="Cap on the real-time factor (free-running only)."),
    lockstep: bool = typer.Option(True, help="Embedded: the simulation moves only while the mission waits "
                                             "(a seed flies the same flight every time); --no-lockstep: free-running."),
    instance: int = typer.Option(0, help="Instance id: MAVLink port 14540+i (and PX4's 4560+i, ...)."),
    pointcloud: Optional[str] = typer.Option(None, help="U-Net checkpoint for the accepted windows' point clouds "
                                                        "(default: the shipped one; 'none': skip them)."),
    json_out: bool = typer.Option(False, "--json", help="Print report.json to stdout."),
) -> None:
    """Fly a mission and write DIR/report.json, the flight log and PNGs. Exit 0: all checks pass; 1: a check failed."""
    from harness.flight.fly import Backend, FlightSetupError, FlyConfig, default_backend
    from harness.flight.fly import fly as run_fly
    from harness.world.sim import AidingMode

    params = parse_params(param)
    if speed is not None:
        params["speed_m_s"] = speed
    try:
        backend = default_backend(px4) if backend is None else backend
    except FlightSetupError as exc:
        fail(str(exc))
    try:
        be = Backend(backend)
        aid = AidingMode(aiding)
    except ValueError as exc:
        fail(str(exc))
    cfg = FlyConfig(mission=mission, backend=be, px4_path=px4, scene=scene, seed=seed, mission_params=params,
                    out=out, aiding=aid, max_rtf=max_rtf, progress=True, instance=instance, lockstep=lockstep,
                    pointcloud_checkpoint=pointcloud)
    try:
        report = run_fly(cfg)
    except FlightSetupError as exc:
        fail(str(exc))
    if json_out:
        emit_json(report)
    else:
        for c in report["checks"]:
            mark = "SKIP" if c.get("skipped") else "PASS" if c["passed"] else "FAIL"
            typer.echo(f"[{mark}] {c['name']}: {c['value']} {c['op']} {c['limit']}" + (f" ({c['skipped']})" if c.get("skipped") else ""))
        typer.echo(f"report: {out / 'report.json'}  ({report['status']})")
    raise typer.Exit(EXIT_OK if report["passed"] else EXIT_CHECK_FAILED)
