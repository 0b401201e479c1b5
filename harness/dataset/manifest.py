"""A dataset on disk: ``manifest.json`` and its NPZ shards, read back by split.

Storage: one NPZ shard per scene (``scene_00012.npz``: ``input_NXY`` float32 (N, 64, 128),
``mask_NXY`` uint8, ``lidar_P2`` float32 concatenated slices, ``lidar_offsets_N1`` int64) and
``manifest.json`` with every sample's scene seed, kind, split, scan index, window start time and
radar pose, so `regenerate_sample` rebuilds any sample bit for bit. Splits are by scene.

A manifest is a stranger's file once it is on disk: a shard name that is absolute or holds ``..``
is refused (`shard_path`), and a shard that does not load is a `DatasetError` naming it.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from harness.dataset.masks import DatasetError
from harness.outputs.files import OutputError, contained
from uavsar.pointcloud.grid import MODEL_GRID

MANIFEST = "manifest.json"


def load_manifest(dataset_dir: Path | str) -> dict:
    """The manifest of ``dataset_dir``; `DatasetError` when it is missing, not JSON, or lacks its
    scenes and samples, or names a shard outside the folder."""
    path = Path(dataset_dir) / MANIFEST
    if not Path(dataset_dir).is_dir():
        raise DatasetError(f"no dataset at {dataset_dir} (not a directory); build one with "
                           f"`uavsar dataset build --out {dataset_dir}`")
    if not path.exists():
        raise DatasetError(f"no {MANIFEST} in {dataset_dir}; build one with `uavsar dataset build --out {dataset_dir}`")
    try:
        man = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise DatasetError(f"{path}: not a readable JSON manifest: {exc}") from None
    if not isinstance(man, dict) or not isinstance(man.get("samples"), list) or not isinstance(man.get("scenes", []), list):
        raise DatasetError(f"{path}: not a dataset manifest (needs 'scenes' and 'samples' lists)")
    for where, entries in (("scenes", man.get("scenes", [])), ("samples", man["samples"])):
        for i, e in enumerate(entries):
            if not isinstance(e, dict) or not isinstance(e.get("shard"), str):
                raise DatasetError(f"{path}: {where}[{i}]: needs a 'shard' name")
            shard_path(dataset_dir, e["shard"], f"{path}: {where}[{i}].shard")
    return man


def shard_path(dataset_dir: Path | str, shard: str, where: str = "shard") -> Path:
    """``dataset_dir / shard`` for a plain shard name inside the folder; `DatasetError` otherwise."""
    try:
        return contained(dataset_dir, shard, where)
    except OutputError as exc:
        raise DatasetError(str(exc)) from None


def load_shard(path: Path) -> dict[str, np.ndarray]:
    """Every array of one NPZ shard; `DatasetError` naming the file when it does not load."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise DatasetError(f"unreadable shard {path}: {type(exc).__name__}: {exc}") from None


def shard_is_whole(path: Path, n_scans: int) -> bool:
    """A shard is done when it loads and holds ``n_scans`` of every array (a zero-byte or
    truncated leftover is not)."""
    try:
        z = load_shard(path)
    except DatasetError:
        return False
    need = ("input_NXY", "mask_NXY", "lidar_P2", "lidar_offsets_N1", "p_WR_N3")
    return all(k in z for k in need) and len(z["input_NXY"]) == n_scans and len(z["p_WR_N3"]) == n_scans


def load_split(dataset_dir: Path | str, split: str) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[dict]]:
    """All samples of one split: inputs (N, 64, 128) float32, masks (N, 64, 128) uint8, lidar slices, manifest rows."""
    d = Path(dataset_dir)
    man = load_manifest(d)
    rows = [s for s in man["samples"] if s["split"] == split]
    xs, ms, lids = [], [], []
    cache: dict[str, dict] = {}
    for s in rows:
        if s["shard"] not in cache:
            cache[s["shard"]] = load_shard(shard_path(d, s["shard"]))
        z = cache[s["shard"]]
        k = s["index"]
        try:
            xs.append(z["input_NXY"][k])
            ms.append(z["mask_NXY"][k])
            o = z["lidar_offsets_N1"]
            lids.append(z["lidar_P2"][o[k]:o[k + 1]])
        except (KeyError, IndexError, TypeError) as exc:
            raise DatasetError(f"shard {d / s['shard']} lacks sample {k!r}: {type(exc).__name__}: {exc}") from None
    if not rows:
        return np.zeros((0, *MODEL_GRID.shape), np.float32), np.zeros((0, *MODEL_GRID.shape), np.uint8), [], []
    return np.stack(xs), np.stack(ms), lids, rows
