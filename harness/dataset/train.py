"""``uavsar train``: train the point-cloud U-Net on a dataset built by ``uavsar dataset build``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from harness.dataset.manifest import load_manifest, load_split
from harness.dataset.masks import DatasetError
from harness.outputs.files import OutputError, atomic_write_text
from uavsar.pointcloud.train import TrainConfig, train_model


def select_train_scans(rows: list[dict], max_train_scans: int | None, seed: int) -> np.ndarray:
    """Indices of the training scans used: all, or ``max_train_scans`` drawn without replacement
    (``default_rng([seed, 213])``, sorted), so the subset is fixed by the seed."""
    n = len(rows)
    if max_train_scans is None or max_train_scans >= n:
        return np.arange(n)
    if max_train_scans < 1:
        raise DatasetError(f"max_train_scans must be >= 1, got {max_train_scans}")
    return np.sort(np.random.default_rng([seed, 213]).choice(n, size=max_train_scans, replace=False))


def train(
    dataset_dir: Path | str,
    out_checkpoint: Path | str,
    epochs: int = 40,
    seed: int = 0,
    max_train_scans: int | None = None,
    *,
    batch_size: int = 16,
    lr: float = 5e-3,
    base_channels: int = 8,
    num_threads: int = 2,
    resume: bool = False,
    progress: bool = True,
    force: bool = False,
) -> dict:
    """Train on the ``train`` split (validation on ``val``) and write the checkpoint.

    An existing ``out_checkpoint`` is refused (`OutputError`) unless ``force`` or ``resume``.

    Returns the training summary (also written as ``<out_checkpoint>.json``): epochs, loss history,
    best epoch, wall time [s], parameters, checkpoint size [bytes], train_scans.
    """
    out = Path(out_checkpoint)
    if out.is_dir():
        raise OutputError(f"--out {out} is a directory; the checkpoint is a file (e.g. {out / 'unet.pt'})")
    if out.exists() and not (force or resume):
        raise OutputError(f"{out} exists; pass --force to replace it, --resume to continue its training, "
                          "or choose another --out")
    man = load_manifest(dataset_dir)
    x_tr, m_tr, _, rows = load_split(dataset_dir, "train")
    if len(rows) == 0:
        raise DatasetError(f"dataset {dataset_dir} has no training scans")
    idx = select_train_scans(rows, max_train_scans, seed)
    x_va, m_va, _, _ = load_split(dataset_dir, "val")
    cfg = TrainConfig(epochs=epochs, batch_size=batch_size, lr=lr, seed=seed, base_channels=base_channels, num_threads=num_threads)
    meta = {"dataset": str(dataset_dir), "dataset_seed": man["seed"], "mask_preset": man["preset"],
            "train_scenes": sorted({rows[i]["scene_index"] for i in idx})}
    summary = train_model(x_tr[idx], m_tr[idx], x_va, m_va, out_checkpoint, cfg, resume=resume, progress=progress, extra_meta=meta)
    atomic_write_text(Path(str(out_checkpoint) + ".json"), json.dumps({k: v for k, v in summary.items()}, indent=1))
    return summary
