"""Training loop of the U-Net: 0.9 BCE + 0.1 Dice, Adam, flips and small rotations, reproducible on the CPU.

Loss on logits :math:`z` and masks :math:`m` (soft Dice with :math:`s = \\sigma(z)`, smoothing 1):

.. math:: \\mathcal L = 0.9\\, \\mathrm{BCE}(z, m) + 0.1 \\Big(1 - \\frac{2 \\sum s m + 1}{\\sum s + \\sum m + 1}\\Big)

Augmentation (per sample, same transform for input and mask): a mirror about boresight
(y -> -y, probability 1/2; a mirrored room is a room, a range flip would not be physical) and a
rotation about the radar (the grid point x = y = 0) by U(-max_rotation_deg, +max_rotation_deg),
bilinear for the input, nearest for the mask (``grid_sample``, zeros outside).

Reproducibility: ``torch.manual_seed(seed)``, a dedicated ``torch.Generator`` for shuffling and
augmentation, ``torch.use_deterministic_algorithms(True)``, a fixed thread count. Every epoch
writes a resume state (model, optimiser, generator, history) next to the checkpoint
(``<out>.state.pt``: tensors and plain values only, read back with ``weights_only=True``, so a
crafted state file is refused and its code never runs); with ``resume=True`` training continues
from it and ends with the same
weights as an uninterrupted run. The slim checkpoint (weights of the best validation epoch) is
written to ``out`` at the end.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from uavsar.pointcloud.grid import MODEL_GRID, PointCloudError
from uavsar.pointcloud.infer import load_safely, save_atomic, save_checkpoint
from uavsar.pointcloud.model import UNet3, UNetConfig, n_parameters


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of one run."""

    epochs: int = 40
    batch_size: int = 16
    lr: float = 5e-3
    seed: int = 0
    base_channels: int = 8
    num_threads: int = 2
    max_rotation_deg: float = 5.0
    flip: bool = True
    bce_weight: float = 0.9
    dice_weight: float = 0.1
    threshold: float = 0.5

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0 or self.num_threads < 1:
            raise PointCloudError(f"bad training config {self}")
        if not 0 <= self.max_rotation_deg <= 45 or not 0 < self.threshold < 1:
            raise PointCloudError(f"bad training config {self}")


def bce_dice_loss(logits: torch.Tensor, target: torch.Tensor, bce_weight: float = 0.9, dice_weight: float = 0.1) -> torch.Tensor:
    """``bce_weight`` BCE + ``dice_weight`` (1 - soft Dice), Dice over the whole batch."""
    bce = F.binary_cross_entropy_with_logits(logits, target)
    s = torch.sigmoid(logits)
    dice = (2 * (s * target).sum() + 1.0) / (s.sum() + target.sum() + 1.0)
    return bce_weight * bce + dice_weight * (1 - dice)


def augment(x: torch.Tensor, m: torch.Tensor, gen: torch.Generator, max_rotation_deg: float, flip: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Random mirror about boresight and rotation about the radar, batched, (B, 1, X, Y) each."""
    B = x.shape[0]
    if flip:
        f = torch.rand(B, generator=gen) < 0.5
        x = torch.where(f[:, None, None, None], x.flip(-1), x)
        m = torch.where(f[:, None, None, None], m.flip(-1), m)
    if max_rotation_deg > 0:
        a = (torch.rand(B, generator=gen) * 2 - 1) * math.radians(max_rotation_deg)
        g = MODEL_GRID
        # normalised coords (u along columns/y, v along rows/x) of the radar at x = y = 0
        v0 = 2 * (0.0 - g.x_lo_m) / (g.x_hi_m - g.x_lo_m) - 1
        sx = (g.x_hi_m - g.x_lo_m) / 2  # metres per normalised unit along x (rows)
        sy = (g.y_hi_m - g.y_lo_m) / 2
        c, s = torch.cos(a), torch.sin(a)
        # output point (X, Y) = ((v - v0) sx, u sy) samples the input at R(-a) (X, Y): content turns by +a
        theta = torch.zeros(B, 2, 3)
        theta[:, 0, 0] = c
        theta[:, 0, 1] = -s * sx / sy
        theta[:, 0, 2] = s * sx / sy * v0
        theta[:, 1, 0] = s * sy / sx
        theta[:, 1, 1] = c
        theta[:, 1, 2] = v0 - c * v0
        grid = F.affine_grid(theta, list(x.shape), align_corners=False)
        x = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        m = F.grid_sample(m, grid, mode="nearest", padding_mode="zeros", align_corners=False)
    return x, m


def _as_tensors(x_NXY: np.ndarray, m_NXY: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    x = np.asarray(x_NXY, dtype=np.float32)
    m = np.asarray(m_NXY, dtype=np.float32)
    if x.ndim != 3 or x.shape[1:] != MODEL_GRID.shape or m.shape != x.shape:
        raise PointCloudError(f"training data must be inputs and masks (N, 64, 128), got {x.shape} and {m.shape}")
    if len(x) == 0:
        raise PointCloudError("no training samples")
    if not np.all(np.isfinite(x)):
        raise PointCloudError("training inputs hold NaN or inf")
    return torch.from_numpy(x)[:, None], torch.from_numpy(m)[:, None]


@torch.no_grad()
def evaluate_loss(model: UNet3, x: torch.Tensor, m: torch.Tensor, cfg: TrainConfig, batch: int = 64) -> float:
    model.eval()
    tot = 0.0
    for i in range(0, len(x), batch):
        tot += float(bce_dice_loss(model(x[i:i + batch]), m[i:i + batch], cfg.bce_weight, cfg.dice_weight)) * len(x[i:i + batch])
    return tot / len(x)


def train_model(
    x_train: np.ndarray,
    m_train: np.ndarray,
    x_val: np.ndarray | None,
    m_val: np.ndarray | None,
    out_checkpoint: Path | str,
    config: TrainConfig = TrainConfig(),
    *,
    resume: bool = False,
    progress: bool = True,
    extra_meta: dict | None = None,
    stop_after_epochs: int | None = None,
) -> dict:
    """Train on inputs/masks (N, 64, 128); write the slim checkpoint to ``out_checkpoint``.

    ``stop_after_epochs`` stops early as if interrupted (the resume state is kept; used by tests).

    Returns a summary: epochs, history (train/val loss per epoch), best_epoch, wall time,
    parameter count, checkpoint size in bytes.
    """
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(config.num_threads)
    torch.manual_seed(config.seed)
    out = Path(out_checkpoint)
    state_path = out.with_name(out.name + ".state.pt")
    xt, mt = _as_tensors(x_train, m_train)
    has_val = x_val is not None and len(x_val) > 0
    xv, mv = _as_tensors(x_val, m_val) if has_val else (xt, mt)
    model = UNet3(UNetConfig(base_channels=config.base_channels))
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs)
    gen = torch.Generator().manual_seed(config.seed)
    history: list[dict] = []
    best = (math.inf, -1, None)
    start_epoch = 0
    if resume and state_path.exists():
        st = load_safely(state_path, "resume state")  # weights_only: a crafted state file's code never runs
        if not isinstance(st, dict) or not {"config", "model", "optimizer", "scheduler", "generator", "history",
                                            "epoch", "best_loss", "best_epoch", "best_state"} <= set(st):
            raise PointCloudError(f"resume state {state_path} is not a training state of this program")
        if st.get("config") != asdict(config):
            raise PointCloudError(f"resume state {state_path} was made with another config: {st.get('config')}")
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        sched.load_state_dict(st["scheduler"])
        gen.set_state(st["generator"])
        history, start_epoch = st["history"], st["epoch"]
        best = (st["best_loss"], st["best_epoch"], st["best_state"])
    t_start = time.monotonic()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    cols = (TextColumn("[bold]train[/] {task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*cols, disable=not progress) as bar:
        task = bar.add_task("", total=config.epochs, completed=start_epoch)
        for epoch in range(start_epoch, config.epochs):
            if stop_after_epochs is not None and epoch >= stop_after_epochs:
                break  # simulated interruption (tests): the resume state of the last epoch is on disk
            model.train()
            perm = torch.randperm(len(xt), generator=gen)
            tot = 0.0
            for i in range(0, len(xt), config.batch_size):
                idx = perm[i:i + config.batch_size]
                xb, mb = augment(xt[idx], mt[idx], gen, config.max_rotation_deg, config.flip)
                loss = bce_dice_loss(model(xb), mb, config.bce_weight, config.dice_weight)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                tot += float(loss.detach()) * len(idx)
            sched.step()
            val = evaluate_loss(model, xv, mv, config)
            history.append({"epoch": epoch + 1, "train_loss": tot / len(xt), "val_loss": val})
            if val < best[0]:
                best = (val, epoch + 1, {k: v.clone() for k, v in model.state_dict().items()})
            # tensors and plain types only (read back with weights_only=True), written atomically
            save_atomic({"config": asdict(config), "model": model.state_dict(), "optimizer": opt.state_dict(),
                         "scheduler": sched.state_dict(), "generator": gen.get_state(), "history": history,
                         "epoch": epoch + 1, "best_loss": best[0], "best_epoch": best[1], "best_state": best[2]}, state_path)
            bar.update(task, advance=1, description=f"loss {tot / len(xt):.4f} val {val:.4f}")
    model.load_state_dict(best[2])
    wall_s = time.monotonic() - t_start
    meta = {"threshold": config.threshold, "train_config": asdict(config), "train_scans": int(len(xt)),
            "best_epoch": best[1], "best_val_loss": best[0], "train_wall_s_this_session": wall_s, **(extra_meta or {})}
    save_checkpoint(out, model, meta)
    return {"epochs": config.epochs, "history": history, "best_epoch": best[1], "best_val_loss": best[0],
            "wall_s": wall_s, "parameters": n_parameters(model), "checkpoint_bytes": out.stat().st_size,
            "train_scans": int(len(xt)), "checkpoint": str(out)}
