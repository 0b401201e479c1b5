"""``uavsar train``: parse, train, print the summary."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli import limits as L
from harness.cli.common import emit_json

DEFAULT_OUT = Path("runs/train/unet.pt")
"""Under runs/, never the shipped model (``uavsar/models/unet.pt``): ship a new one by copying it."""


def train(
    dataset: Path = typer.Option(Path("runs/pc_dataset"), help="Dataset directory from `uavsar dataset build`."),
    out: Path = typer.Option(DEFAULT_OUT, help="Checkpoint to write (an existing one needs --force or --resume)."),
    epochs: int = typer.Option(20, min=1, max=L.EPOCHS_MAX, help="Epochs."),
    seed: int = typer.Option(0, min=0, max=L.SEED_MAX, help="Random seed (CPU runs are reproducible)."),
    max_train_scans: Optional[int] = typer.Option(None, min=1, max=L.TRAIN_SCANS_MAX,
                                                  help="Use at most this many training scans (the paper: 213)."),
    threads: int = typer.Option(2, min=1, max=L.THREADS_MAX, help="Torch CPU threads."),
    resume: bool = typer.Option(False, help="Resume from <out>.state.pt."),
    force: bool = typer.Option(False, "--force", help="Replace an existing checkpoint at --out."),
) -> None:
    """Train the 3-stage U-Net (0.9 BCE + 0.1 Dice, Adam, flips and small rotations), with checkpoints."""
    from harness.dataset.train import train as run_train

    summary = run_train(dataset, out, epochs=epochs, seed=seed, max_train_scans=max_train_scans, num_threads=threads,
                        resume=resume, force=force)
    emit_json({k: v for k, v in summary.items() if k != "history"})
