"""``uavsar fly``: parse, fly, print the checks, exit 0 / 1 (bad input: 2, via ``main.run``)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli import limits as L
from harness.cli.common import EXIT_CHECK_FAILED, EXIT_OK, fail, parse_params, print_flight


def fly(
    mission: str = typer.Argument("lateral_pass", help="Mission: lateral_pass, hover, altitude_steps, yaw_rotation, box, or a mission file PATH.py (async def run(drone, ctx))."),
    backend: Optional[str] = typer.Option(None, help="embedded or px4 (default: px4 when one is found, else embedded)."),
    px4: Optional[str] = typer.Option(None, "--px4", help="PX4 SITL: an installed px4 or a build/px4_sitl_default dir "
                                                         "(PX4 backend only)."),
    scene: str = typer.Option("lab", help="Scene name or YAML file."),
    seed: int = typer.Option(0, min=0, max=L.SEED_MAX, help="Random seed."),
    speed: Optional[float] = typer.Option(None, min=L.SPEED_MIN_M_S, max=L.SPEED_MAX_M_S,
                                          help="Commanded lateral speed [m/s] (mission parameter speed_m_s)."),
    param: list[str] = typer.Option([], "--param", help="Mission parameter KEY=VALUE (repeatable; a key of the mission's DEFAULTS)."),
    aiding: str = typer.Option("emulated", help="emulated (radar emulator + estimators) or truth (noisy truth)."),
    radar_aiding: str = typer.Option("flow", help="How the front radar's velocity reaches the EKF: flow (with the "
                                                  "down range, the paper's form) or velocity (3-D; on PX4 as ekf2 external-vision velocity)."),
    out: Path = typer.Option(Path("runs/fly"), help="Output directory (an earlier flight's results there need --force)."),
    max_rtf: float = typer.Option(4.0, min=L.MAX_RTF_MIN, max=L.MAX_RTF_MAX, help="Cap on the real-time factor (free-running only)."),
    lockstep: bool = typer.Option(True, help="Embedded: the simulation moves only while the mission waits "
                                             "(a seed flies the same flight every time); --no-lockstep: free-running."),
    instance: int = typer.Option(0, min=0, max=L.INSTANCE_MAX, help="Instance id: MAVLink port 14540+i (and PX4's 4560+i, ...)."),
    pointcloud: Optional[str] = typer.Option(None, help="U-Net checkpoint for the accepted windows' point clouds "
                                                        "(default: the shipped one; 'none': skip them)."),
    live: bool = typer.Option(False, "--live", help="Embedded: serve the flight live (Foxglove WebSocket, TCP 8765+i)."),
    force: bool = typer.Option(False, "--force", help="Replace an earlier flight's results in --out."),
    json_out: bool = typer.Option(False, "--json", help="Print report.json to stdout."),
) -> None:
    """Fly a mission and write DIR/report.json, the flight log and PNGs. Exit 0: all checks pass; 1: a check failed."""
    from harness.flight.fly import Backend, FlyConfig, default_backend
    from harness.flight.fly import fly as run_fly
    from harness.world.sim import AidingMode
    from uavsar.measurements import RadarAiding

    params = parse_params(param)
    if speed is not None:
        params["speed_m_s"] = speed
    backend = default_backend(px4) if backend is None else backend
    if backend not in {b.value for b in Backend}:
        fail(f"--backend {backend!r}: use {' or '.join(b.value for b in Backend)}")
    if aiding not in {a.value for a in AidingMode}:
        fail(f"--aiding {aiding!r}: use {' or '.join(a.value for a in AidingMode)}")
    if radar_aiding not in {a.value for a in RadarAiding}:
        fail(f"--radar-aiding {radar_aiding!r}: use {' or '.join(a.value for a in RadarAiding)}")
    if live and backend != Backend.EMBEDDED.value:
        fail("--live: the live view serves the embedded backend's flights (not yet PX4's)")
    if px4 is not None and backend != Backend.PX4.value:
        fail(f"--px4 does not apply to --backend {backend} (only to --backend px4)")
    cfg = FlyConfig(mission=mission, backend=Backend(backend), px4_path=px4, scene=scene, seed=seed, mission_params=params,
                    out=out, aiding=AidingMode(aiding), radar_aiding=RadarAiding(radar_aiding), max_rtf=max_rtf, progress=True, instance=instance,
                    lockstep=lockstep, pointcloud_checkpoint=pointcloud, force=force, live=live)
    report = run_fly(cfg)
    print_flight(report, out, json_out)
    raise typer.Exit(EXIT_OK if report["passed"] else EXIT_CHECK_FAILED)
