"""Inference: model input (64, 128) -> mask -> 2-D point cloud in the radar frame.

The point cloud is the set of model-grid cell centres whose predicted probability is at least the
checkpoint's threshold (0.5 unless training chose otherwise), ``(N, 2)`` float32 ``[x, y]`` in the
radar frame (x forward along boresight, y left) [m], on the same grid as the input.

The pipeline uses ``uavsar/models/unet.pt`` by default (`DEFAULT_CHECKPOINT`). A missing or corrupt
checkpoint raises `PointCloudError` naming `TRAIN_COMMAND`, which makes one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from uavsar.pointcloud.grid import MODEL_GRID, ModelGrid, PointCloudError
from uavsar.pointcloud.model import UNet3, UNetConfig, fuse_for_inference

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "models" / "unet.pt"
DATASET_COMMAND = "uavsar dataset build --out runs/pc_dataset --scenes 64 --scans-per-scene 8 --seed 0"
TRAIN_COMMAND = (
    "uavsar train --dataset runs/pc_dataset --out uavsar/models/unet.pt --force --epochs 20 --seed 0 --max-train-scans 213"
)
"""The command that made the shipped checkpoint (after `DATASET_COMMAND`); see docs/pointcloud.md."""
LIDAR_SURFACE_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("unet_lidar_surface.pt")
"""A second shipped checkpoint, trained on `MaskPreset.LIDAR_SURFACE` masks (the lit lidar surfaces
rather than the paper's lit blobs): `PointCloudModel(LIDAR_SURFACE_CHECKPOINT)`. Made by
``uavsar dataset relabel runs/pc_dataset --out runs/pc_dataset_surface`` then
``uavsar train --dataset runs/pc_dataset_surface --out uavsar/models/unet_lidar_surface.pt --force --epochs 20 --seed 0 --max-train-scans 213``."""


def check_input(x_XY: np.ndarray, grid: ModelGrid = MODEL_GRID) -> np.ndarray:
    """Validate a model input: shape (64, 128) (or (1, 64, 128)), finite, float32 out."""
    x = np.asarray(x_XY)
    if x.ndim == 3 and x.shape[0] == 1:
        x = x[0]
    if x.shape != grid.shape:
        raise PointCloudError(f"model input must be {grid.shape} (x, y) or (1, {grid.n_x}, {grid.n_y}), got {np.shape(x_XY)}")
    if not np.issubdtype(x.dtype, np.number) or np.iscomplexobj(x):
        raise PointCloudError(f"model input must be real numbers in [0, 1], got dtype {x.dtype}")
    if not np.all(np.isfinite(x)):
        raise PointCloudError(f"model input holds {int(np.sum(~np.isfinite(x)))} NaN or inf values")
    return x.astype(np.float32, copy=False)


def mask_to_points(mask_XY: np.ndarray, grid: ModelGrid = MODEL_GRID) -> np.ndarray:
    """Cells set in a boolean/0-1 mask (64, 128) -> their centres (N, 2) ``[x, y]`` [m], radar frame."""
    m = np.asarray(mask_XY)
    if m.shape != grid.shape:
        raise PointCloudError(f"mask must be {grid.shape}, got {m.shape}")
    i, j = np.nonzero(m > 0.5 if m.dtype != bool else m)
    return np.stack([grid.x_m[i], grid.y_m[j]], axis=-1).astype(np.float32)


def threshold_points(x_XY: np.ndarray, threshold: float, grid: ModelGrid = MODEL_GRID) -> np.ndarray:
    """The baseline without a model: cells of the normalised radar input ``>= threshold`` -> points."""
    x = check_input(x_XY, grid)
    if not np.any(x):
        return np.zeros((0, 2), np.float32)
    return mask_to_points(x >= threshold, grid)


def save_checkpoint(path: Path | str, model: UNet3, meta: dict) -> None:
    """Slim checkpoint: config, weights (float32) and ``meta`` (threshold, training summary)."""
    save_atomic({"format": "uavsar-unet3/1", "config": model.config.to_dict(),
                 "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}, "meta": meta}, path)


def save_atomic(obj, path: Path | str) -> None:
    """``torch.save(obj)`` to a temporary name beside ``path``, fsync, rename: a killed run leaves
    the old file or the whole new one. ``obj`` holds tensors and plain types only, so that
    ``torch.load(..., weights_only=True)`` reads it back."""
    import os
    import tempfile

    path = Path(path)
    if path.is_dir():
        raise PointCloudError(f"{path} is a directory; a checkpoint is a file")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_safely(path: Path | str, what: str, hint: str = "") -> object:
    """``torch.load(path, weights_only=True)``: tensors and plain types only; a pickle that would
    build any other object (and so could run code) is refused with `PointCloudError`, as is a
    damaged file; ``hint`` ends the message (what to do instead)."""
    import re

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # UnpicklingError for a refused global, RuntimeError / EOFError for damage
        text = str(exc).strip()
        m = re.search(r"(?i)unsupported global:? (?:GLOBAL )?([\w.]+)", text)
        if m:
            why = f"it would call {m.group(1)}"
        else:
            why = text.splitlines()[0][:160] if text else ""
        raise PointCloudError(f"{what} {path} is corrupt or unsafe, refused: only tensors and plain values are "
                              f"loaded ({type(exc).__name__}: {why})" + (f"; {hint}" if hint else "")) from None


def load_checkpoint(path: Path | str | None = None, *, fuse: bool = True) -> tuple[UNet3, dict]:
    """Model in eval mode (BatchNorm folded into the convolutions unless ``fuse=False``) and its meta; clear `PointCloudError` naming `TRAIN_COMMAND` when unusable."""
    p = Path(path) if path is not None else DEFAULT_CHECKPOINT
    hint = f"make one with `{DATASET_COMMAND}` then `{TRAIN_COMMAND}`"
    if not p.exists():
        raise PointCloudError(f"no U-Net checkpoint at {p}; {hint}")
    if p.is_dir():
        raise PointCloudError(f"U-Net checkpoint {p} is a directory; {hint}")
    ck = load_safely(p, "U-Net checkpoint", hint)  # weights_only: a crafted pickle's code never runs
    try:
        if not isinstance(ck, dict) or ck.get("format") != "uavsar-unet3/1":
            raise ValueError("not a uavsar U-Net checkpoint")
        model = UNet3(UNetConfig(**ck["config"]))
        model.load_state_dict(ck["state_dict"])
    except Exception as exc:  # any unpickling / key / shape error is a corrupt checkpoint
        why = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else ""
        raise PointCloudError(f"U-Net checkpoint {p} is corrupt or incompatible ({type(exc).__name__}: {why}); {hint}") from exc
    model.eval()
    if fuse:
        fuse_for_inference(model)
    return model, dict(ck.get("meta", {}))


class PointCloudModel:
    """The trained U-Net with its threshold: ``predict_mask`` and ``points`` for one scan.

    Parameters
    ----------
    checkpoint : path, default `DEFAULT_CHECKPOINT`.
    grid : the model grid.
    """

    def __init__(self, checkpoint: Path | str | None = None, grid: ModelGrid = MODEL_GRID) -> None:
        self.model, self.meta = load_checkpoint(checkpoint)
        self.threshold = float(self.meta.get("threshold", 0.5))
        self.grid = grid

    def probabilities(self, x_XY: np.ndarray) -> np.ndarray:
        """Per-cell probability (64, 128) float32 for a model input in [0, 1]."""
        x = check_input(x_XY, self.grid)
        if not np.any(x):
            return np.zeros(self.grid.shape, np.float32)
        with torch.inference_mode():
            logit = self.model(torch.from_numpy(np.ascontiguousarray(x))[None, None])
        return torch.sigmoid(logit)[0, 0].numpy()

    def predict_mask(self, x_XY: np.ndarray) -> np.ndarray:
        """Boolean mask (64, 128); all False for an all-zero input (nothing above the noise floor)."""
        return self.probabilities(x_XY) >= self.threshold

    def points(self, x_XY: np.ndarray) -> np.ndarray:
        """The 2-D point cloud (N, 2) ``[x, y]`` in the radar frame [m]; (0, 2) for an all-zero input."""
        return mask_to_points(self.predict_mask(x_XY), self.grid)
