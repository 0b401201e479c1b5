"""``uavsar emulate`` and ``uavsar image``: one frame, or the paper's Fig. 10, without a flight."""

from __future__ import annotations

from pathlib import Path

import typer

from harness.cli import limits as L
from harness.cli.common import FORCE, emit_json

SEED = typer.Option(0, min=0, max=L.SEED_MAX, help="Random seed.")


def emulate(
    scene: str = typer.Option("lab", help="Scene name (lab, arena) or a scene YAML file."),
    out: Path = typer.Option(Path("runs/emulate"), help="Output directory (earlier outputs there need --force)."),
    seed: int = SEED,
    altitude_m: float = typer.Option(1.5, min=L.ALTITUDE_MIN_M, max=L.ALTITUDE_MAX_M, help="Vehicle altitude above the floor [m]."),
    speed_m_s: float = typer.Option(0.5, min=-L.SPEED_MAX_M_S, max=L.SPEED_MAX_M_S, help="Lateral speed (to the left) [m/s]."),
    force: bool = FORCE,
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Emulate one frame of each radar and a lidar scan at the scene's start pose; write frames and PNGs."""
    from harness.snapshot.emulate import run_emulate

    summary = run_emulate(scene=scene, out=out, seed=seed, altitude_m=altitude_m, speed_m_s=speed_m_s, force=force)
    if json_out:
        emit_json(summary)
    else:
        for k, v in summary.items():
            typer.echo(f"{k}: {v}")


def image(
    scene: str = typer.Option("lab", help="Scene (lab, arena) flown along its lateral pass, or 'points'."),
    out: Path = typer.Option(Path("runs/image/fig10.png"), help="PNG to write (a file name; an existing one needs --force)."),
    seed: int = SEED,
    speed: float = typer.Option(0.3, min=L.SPEED_MIN_M_S, max=L.SPEED_MAX_M_S, help="Lateral speed [m/s]."),
    jitter: float = typer.Option(0.0, min=0.0, max=L.JITTER_MAX_M_S, help="Odometry velocity noise per frame [m/s]."),
    force: bool = typer.Option(False, "--force", help="Replace an existing PNG at --out."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """The paper's Fig. 10: physical-array and synthetic-array images of an emulated pass, side by side."""
    from harness.snapshot.image import run_image

    summary = run_image(scene=scene, out=out, seed=seed, speed_m_s=speed, velocity_jitter_m_s=jitter, force=force)
    if json_out:
        emit_json(summary)
    else:
        typer.echo(f"wrote {summary['out']}")
