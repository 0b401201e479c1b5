"""``uavsar dataset build|relabel``: U-Net data from the emulator."""

from __future__ import annotations

from pathlib import Path

import typer

from harness.cli import limits as L
from harness.cli.common import FORCE

app = typer.Typer(no_args_is_help=True, help='U-Net training data from the emulator.')


@app.command("build")
def dataset_build(
    out: Path = typer.Option(Path("runs/pc_dataset"), help="Dataset directory (NPZ shards + manifest.json)."),
    scenes: int = typer.Option(64, min=L.SCENES_MIN, max=L.SCENES_MAX, help="Randomised indoor scenes (splits are by scene)."),
    scans_per_scene: int = typer.Option(8, min=1, max=L.SCANS_PER_SCENE_MAX, help="Synthetic-array scans per scene."),
    seed: int = typer.Option(0, min=0, max=L.SEED_MAX, help="Random seed."),
    preset: str = typer.Option("paper", help="Mask preset: paper (>= 0.05 within 1 m), reference_code (>= 0.25 within 0.65 m) or lidar_surface."),
    force: bool = typer.Option(False, "--force", help="Replace another dataset (seed, preset, scene count) in --out; "
                                                      "without it a build resumes only its own dataset."),
) -> None:
    """Emulate synthetic-array scans along lateral passes with lidar-derived masks (progress bar)."""
    from harness.dataset.build import build_dataset

    manifest = build_dataset(out, n_scenes=scenes, scans_per_scene=scans_per_scene, seed=seed, preset=preset, force=force)
    typer.echo(f"dataset: {out} ({len(manifest.get('samples', manifest.get('rows', [])))} scans)")


@app.command("relabel")
def dataset_relabel(
    source: Path = typer.Argument(..., help="Dataset directory from `uavsar dataset build`."),
    out: Path = typer.Option(..., help="New dataset directory (the source is left as it is)."),
    preset: str = typer.Option("lidar_surface", help="Mask preset of the new masks: paper, reference_code or lidar_surface."),
    force: bool = FORCE,
) -> None:
    """Remake a dataset's masks with another preset from its stored inputs and lidar (no emulation)."""
    from harness.dataset.build import relabel_dataset

    manifest = relabel_dataset(source, out, preset, force=force)
    typer.echo(f"dataset: {out} ({len(manifest['samples'])} scans, preset {manifest['preset']})")
