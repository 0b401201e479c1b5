"""``uavsar train``: parse, train, print the summary."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli.common import emit_json


def train(
    dataset: Path = typer.Option(Path("runs/pc_dataset"), help="Dataset directory from `uavsar dataset build`."),
    out: Path = typer.Option(Path("uavsar/models/unet.pt"), help="Checkpoint to write."),
    epochs: int = typer.Option(20, help="Epochs."),
    seed: int = typer.Option(0, help="Random seed (CPU runs are reproducible)."),
    max_train_scans: Optional[int] = typer.Option(None, help="Use at most this many training scans (the paper: 213)."),
    threads: int = typer.Option(2, help="Torch CPU threads."),
    resume: bool = typer.Option(False, help="Resume from <out>.state.pt."),
) -> None:
    """Train the 3-stage U-Net (0.9 BCE + 0.1 Dice, Adam, flips and small rotations), with checkpoints."""
    from harness.dataset.train import train as run_train

    summary = run_train(dataset, out, epochs=epochs, seed=seed, max_train_scans=max_train_scans, num_threads=threads, resume=resume)
    emit_json({k: v for k, v in summary.items() if k != "history"} if isinstance(summary, dict) else {"out": str(out)})
