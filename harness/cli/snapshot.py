"""``uavsar emulate`` and ``uavsar image``: one frame, or the paper's Fig. 10, without a flight."""

from __future__ import annotations

from pathlib import Path

import typer

from harness.cli.common import emit_json, fail


def emulate(
    scene: str = typer.Option("lab", help="Scene name (lab, arena) or a scene YAML file."),
    out: Path = typer.Option(Path("runs/emulate"), help="Output directory."),
    seed: int = typer.Option(0, help="Random seed."),
    altitude_m: float = typer.Option(1.5, help="Vehicle altitude above the floor [m]."),
    speed_m_s: float = typer.Option(0.5, help="Lateral speed (to the left) [m/s]."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Emulate one frame of each radar and a lidar scan at the scene's start pose; write frames and PNGs."""
    from harness.snapshot.emulate import run_emulate
    from radar_emulator.adc import EmulatorError
    from radar_emulator.scene import SceneError

    try:
        summary = run_emulate(scene=scene, out=out, seed=seed, altitude_m=altitude_m, speed_m_s=speed_m_s)
    except (SceneError, EmulatorError, FileNotFoundError) as exc:
        fail(str(exc))
    if json_out:
        emit_json(summary)
    else:
        for k, v in summary.items():
            typer.echo(f"{k}: {v}")


def image(
    scene: str = typer.Option("lab", help="Scene (lab, arena) flown along its lateral pass, or 'points'."),
    out: Path = typer.Option(Path("runs/image/fig10.png"), help="PNG to write."),
    seed: int = typer.Option(0, help="Random seed."),
    speed: float = typer.Option(0.3, help="Lateral speed [m/s]."),
    jitter: float = typer.Option(0.0, help="Odometry velocity noise per frame [m/s]."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """The paper's Fig. 10: physical-array and synthetic-array images of an emulated pass, side by side."""
    from harness.snapshot.image import run_image

    out.parent.mkdir(parents=True, exist_ok=True)
    summary = run_image(scene=scene, out=out, seed=seed, speed_m_s=speed, velocity_jitter_m_s=jitter)
    if json_out:
        emit_json(summary)
    else:
        typer.echo(f"wrote {out}")
