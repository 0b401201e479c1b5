"""``uavsar dataset build|relabel``: U-Net data from the emulator."""

from __future__ import annotations

from pathlib import Path

import typer

from harness.cli.common import fail

app = typer.Typer(no_args_is_help=True, help='U-Net training data from the emulator.')


@app.command("build")
def dataset_build(
    out: Path = typer.Option(Path("runs/pc_dataset"), help="Dataset directory (NPZ shards + manifest.json)."),
    scenes: int = typer.Option(64, help="Randomised indoor scenes (splits are by scene)."),
    scans_per_scene: int = typer.Option(8, help="Synthetic-array scans per scene."),
    seed: int = typer.Option(0, help="Random seed."),
    preset: str = typer.Option("paper", help="Mask preset: paper (>= 0.05 within 1 m), reference_code (>= 0.25 within 0.65 m) or lidar_surface."),
) -> None:
    """Emulate synthetic-array scans along lateral passes with lidar-derived masks (progress bar)."""
    from harness.dataset.build import build_dataset
    from harness.dataset.masks import DatasetError

    try:
        manifest = build_dataset(out, n_scenes=scenes, scans_per_scene=scans_per_scene, seed=seed, preset=preset)
    except DatasetError as exc:
        fail(str(exc))
    typer.echo(f"dataset: {out} ({len(manifest.get('samples', manifest.get('rows', [])))} scans)")


@app.command("relabel")
def dataset_relabel(
    source: Path = typer.Argument(..., help="Dataset directory from `uavsar dataset build`."),
    out: Path = typer.Option(..., help="New dataset directory (the source is left as it is)."),
    preset: str = typer.Option("lidar_surface", help="Mask preset of the new masks: paper, reference_code or lidar_surface."),
) -> None:
    """Remake a dataset's masks with another preset from its stored inputs and lidar (no emulation)."""
    from harness.dataset.build import relabel_dataset
    from harness.dataset.masks import DatasetError

    try:
        manifest = relabel_dataset(source, out, preset)
    except DatasetError as exc:
        fail(str(exc))
    typer.echo(f"dataset: {out} ({len(manifest['samples'])} scans, preset {manifest['preset']})")
