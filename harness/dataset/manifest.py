"""A dataset on disk: ``manifest.json`` and its NPZ shards, read back by split.

Storage: one NPZ shard per scene (``scene_00012.npz``: ``input_NXY`` float32 (N, 64, 128),
``mask_NXY`` uint8, ``lidar_P2`` float32 concatenated slices, ``lidar_offsets_N1`` int64) and
``manifest.json`` with every sample's scene seed, kind, split, scan index, window start time and
radar pose, so `regenerate_sample` rebuilds any sample bit for bit. Splits are by scene.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from harness.dataset.masks import DatasetError
from uavsar.pointcloud.grid import MODEL_GRID

MANIFEST = "manifest.json"


def load_manifest(dataset_dir: Path | str) -> dict:
    path = Path(dataset_dir) / MANIFEST
    if not path.exists():
        raise DatasetError(f"no {MANIFEST} in {dataset_dir}; build one with `uavsar dataset build --out {dataset_dir}`")
    return json.loads(path.read_text())


def load_split(dataset_dir: Path | str, split: str) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[dict]]:
    """All samples of one split: inputs (N, 64, 128) float32, masks (N, 64, 128) uint8, lidar slices, manifest rows."""
    d = Path(dataset_dir)
    man = load_manifest(d)
    rows = [s for s in man["samples"] if s["split"] == split]
    xs, ms, lids = [], [], []
    cache: dict[str, dict] = {}
    for s in rows:
        if s["shard"] not in cache:
            with np.load(d / s["shard"]) as z:
                cache[s["shard"]] = {k: z[k] for k in z.files}
        z = cache[s["shard"]]
        k = s["index"]
        xs.append(z["input_NXY"][k])
        ms.append(z["mask_NXY"][k])
        o = z["lidar_offsets_N1"]
        lids.append(z["lidar_P2"][o[k]:o[k + 1]])
    if not rows:
        return np.zeros((0, *MODEL_GRID.shape), np.float32), np.zeros((0, *MODEL_GRID.shape), np.uint8), [], []
    return np.stack(xs), np.stack(ms), lids, rows
