"""``uavsar dataset build``: synthetic-array scans in randomised indoor scenes, with lidar truth.

Each scene is built in code from one integer seed (never the shipped ``lab``/``arena`` scenes):

- ``LAB``: a closed room 6-11 m x 5-10 m with tables (top and four legs), chairs (seat, back,
  legs), shelving and cabinets along the walls, a pillar or two;
- ``ARENA``: a larger hall with boxes and poles of random size at random places.

The forward IWR1843 (``MOUNT_FORWARD``) flies a lateral pass (radar +y or -y at 0.4-0.6 m/s),
level, at 0.9-1.7 m; every scan is one 5-frame window (0.5 s) imaged by near-field
backprojection (issue 4) onto the 0.1 m Cartesian grid, normalised and resized to 64 x 128
(`uavsar.sar.imaging.model_input`, the paper's levels).

Ground truth: one lidar scan from the middle of the aperture (the image-frame origin, radar axes),
keeping the slice ``-0.25 m < z < 0.5 m`` inside the radar's field of view (|azimuth| <= 75 deg,
range <= 12.29 m) and on the model grid. The mask marks the model-grid cells whose radar input is
``>= threshold`` and that lie within ``radius_m`` of a lidar point (`MaskPreset`).

Storage: one NPZ shard per scene (``scene_00012.npz``: ``input_NXY`` float32 (N, 64, 128),
``mask_NXY`` uint8, ``lidar_P2`` float32 concatenated slices, ``lidar_offsets_N1`` int64) and
``manifest.json`` with every sample's scene seed, kind, split, scan index, window start time and
radar pose, so `regenerate_sample` rebuilds any sample bit for bit. Splits are by scene.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from harness.dataset.manifest import MANIFEST, load_manifest, load_shard, shard_is_whole, shard_path
from harness.dataset.masks import (
    FOV_HALF_DEG,
    SLICE_Z_M,
    DatasetError,
    MaskPreset,
    MaskRule,
    lidar_truth,
    make_mask,
    mask_preset,
)
from harness.dataset.scenes import SceneKind, random_scene
from harness.outputs.files import atomic_savez, atomic_write_text, prepare_out_dir
from harness.world.frames import MOUNT_FORWARD, R_WB_level
from harness.world.pose_history import mounted_pose
from radar_emulator.adc import Impairments
from radar_emulator.emulator import RadarEmulator
from radar_emulator.scatterers import SceneScatterers
from radar_emulator.scene import Scene
from uavsar.pointcloud.grid import MODEL_GRID
from uavsar.radar_config import RadarConfig, iwr1843
from uavsar.sar.beamformers import Backprojection
from uavsar.sar.geometry import build_aperture
from uavsar.sar.imaging import model_input

N_FRAMES = 5


# ------------------------------------------------------------------------------------------------
# one scan


@dataclass(frozen=True)
class Scan:
    """One sample: model input and mask on the model grid, lidar slice in the image frame (radar axes)."""

    input_XY: np.ndarray
    mask_XY: np.ndarray
    lidar_P2: np.ndarray
    p_WR_W: np.ndarray
    t0_s: float


def scene_parts(scene_seed: int, kind: SceneKind):
    scene, pass_ = random_scene(scene_seed, kind)
    scat = SceneScatterers(scene, np.random.default_rng([scene_seed, 7]))
    return scene, pass_, scat


def emulate_scan(scene: Scene, pass_: dict, scat: SceneScatterers, scene_seed: int, scan_index: int,
                 rule: MaskRule, radar: RadarConfig | None = None, backprojection: Backprojection | None = None) -> Scan:
    """Emulate window ``scan_index`` of the pass (frames at ``t0 = 0.5 k + 0.1 f`` s) and its truth.

    Noise of scan ``k`` comes from ``default_rng([scene_seed, 1000 + k])`` alone, so one sample can
    be regenerated without the others.
    """
    radar = radar or iwr1843()
    bp = backprojection or Backprojection()
    rng_radar = np.random.default_rng([scene_seed, 1000 + scan_index])
    rng_lidar = np.random.default_rng([scene_seed, 2000 + scan_index])
    R_WB = R_WB_level(pass_["yaw_rad"])
    v_W = np.array([0.0, pass_["v_y_m_s"], 0.0])
    p_WB0 = np.array([pass_["x_m"], pass_["y0_m"], pass_["height_m"]])
    pose = mounted_pose(p_WB0, v_W, R_WB, MOUNT_FORWARD)
    period = radar.frame.frame_period_s
    t_win = scan_index * N_FRAMES * period
    emu = RadarEmulator(radar, scat, rng_radar, Impairments())
    frames = [emu.frame(pose, t_win + f * period) for f in range(N_FRAMES)]
    R_WR = R_WB @ MOUNT_FORWARD.R_BR
    v_R = np.tile(R_WR.T @ v_W, (N_FRAMES, 1))
    ap = build_aperture(radar, frames, [fr.t0_s for fr in frames], v_R)
    x = model_input(bp(ap), radar)
    # lidar at the image-frame origin: radar pose at the first frame start + origin_R (radar axes)
    p0_W, _ = pose(np.array([t_win]))
    p_WL = p0_W[0] + R_WR @ ap.origin_R
    lid = lidar_truth(scene, p_WL, R_WR, t_win + 0.5 * N_FRAMES * period, rng_lidar)
    return Scan(x, make_mask(x, lid, rule), lid, p_WL, float(t_win))


def _splits(n_scenes: int, seed: int, val_fraction: float, test_fraction: float) -> list[str]:
    n_test = max(1, round(test_fraction * n_scenes))
    n_val = max(1, round(val_fraction * n_scenes)) if n_scenes >= 3 else 0
    if n_test + n_val >= n_scenes:
        raise DatasetError(f"{n_scenes} scenes cannot hold a training, validation and test split")
    order = np.random.default_rng([seed, 99]).permutation(n_scenes)
    split = ["train"] * n_scenes
    for i in order[:n_test]:
        split[int(i)] = "test"
    for i in order[n_test:n_test + n_val]:
        split[int(i)] = "val"
    return split


def scene_seed_of(seed: int, index: int) -> int:
    """Seed of scene ``index`` of a dataset with master ``seed``."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def build_dataset(
    out: Path | str,
    n_scenes: int = 80,
    scans_per_scene: int = 8,
    seed: int = 0,
    preset: MaskPreset | str = MaskPreset.PAPER,
    *,
    val_fraction: float = 0.1,
    test_fraction: float = 0.2,
    progress: bool = True,
    force: bool = False,
) -> dict:
    """Build the dataset into ``out``; returns the manifest (also written to ``out/manifest.json``).

    Parameters
    ----------
    out : directory (created); whole shards of the same dataset (seed, preset, scene count, scans
        per scene) are kept (resume); a shard that does not load is made again. A folder holding
        another dataset is refused (`DatasetError`) unless ``force``, which makes every shard anew.
    n_scenes : randomised scenes, alternately ``LAB`` and ``ARENA``.
    scans_per_scene : consecutive 5-frame windows along each scene's pass.
    seed : master seed; scene ``i`` has seed `scene_seed_of` (seed, i).
    preset : mask rule (`MaskPreset` or its name, ``"paper"`` / ``"reference_code"`` / ``"lidar_surface"``).
    val_fraction, test_fraction : scene fractions of the validation and test splits.
    progress : show a rich progress bar.
    force : build over another dataset in ``out``.
    """
    preset = mask_preset(preset)
    if n_scenes < 3 or scans_per_scene < 1:
        raise DatasetError(f"need n_scenes >= 3 and scans_per_scene >= 1, got {n_scenes}, {scans_per_scene}")
    out = prepare_out_dir(out, (), force)
    identity = {"seed": seed, "n_scenes": n_scenes, "scans_per_scene": scans_per_scene, "preset": preset.name.lower()}
    reuse = may_resume(out, identity, force)
    split = _splits(n_scenes, seed, val_fraction, test_fraction)
    rule = preset.value
    manifest: dict = {
        "version": 1, "seed": seed, "n_scenes": n_scenes, "scans_per_scene": scans_per_scene,
        "preset": preset.name.lower(), "mask_rule": asdict(rule), "grid": asdict(MODEL_GRID),
        "slice_z_m": list(SLICE_Z_M), "fov_half_deg": FOV_HALF_DEG, "scenes": [], "samples": [],
    }
    radar, bp = iwr1843(), Backprojection()
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    cols = (TextColumn("[bold]dataset[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*cols, disable=not progress) as bar:
        task = bar.add_task("scans", total=n_scenes * scans_per_scene)
        for i in range(n_scenes):
            kind = SceneKind.LAB if i % 2 == 0 else SceneKind.ARENA
            s_seed = scene_seed_of(seed, i)
            shard = f"scene_{i:05d}.npz"
            manifest["scenes"].append({"index": i, "scene_seed": s_seed, "kind": kind.value, "split": split[i], "shard": shard})
            scene, pass_, scat = scene_parts(s_seed, kind)
            poses = []
            if not (reuse and shard_is_whole(out / shard, scans_per_scene)):
                scans = [emulate_scan(scene, pass_, scat, s_seed, k, rule, radar, bp) for k in _advance(bar, task, scans_per_scene)]
                lid = [s.lidar_P2 for s in scans]
                atomic_savez(
                    out / shard,
                    input_NXY=np.stack([s.input_XY for s in scans]),
                    mask_NXY=np.stack([s.mask_XY for s in scans]),
                    lidar_P2=np.concatenate(lid).astype(np.float32),
                    lidar_offsets_N1=np.cumsum([0] + [len(q) for q in lid]).astype(np.int64),
                    p_WR_N3=np.stack([s.p_WR_W for s in scans]),
                )
            else:
                bar.advance(task, scans_per_scene)
            poses = load_shard(out / shard)["p_WR_N3"]
            for k in range(scans_per_scene):
                manifest["samples"].append({
                    "shard": shard, "index": k, "scene_index": i, "scene_seed": s_seed, "kind": kind.value,
                    "split": split[i], "scan_index": k, "t0_s": k * N_FRAMES * radar.frame.frame_period_s,
                    "p_WR_W": [float(v) for v in poses[k]], "yaw_rad": pass_["yaw_rad"],
                    "v_W_m_s": [0.0, pass_["v_y_m_s"], 0.0],
                })
            atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=1))
    return manifest


def may_resume(out: Path, identity: dict, force: bool) -> bool:
    """Whether the shards in ``out`` may be kept: its manifest is of the same dataset. Another
    dataset there (or shards without a manifest) is refused unless ``force`` (then: False)."""
    if (out / MANIFEST).exists():
        old = load_manifest(out)
        differ = {k: (old.get(k), v) for k, v in identity.items() if old.get(k) != v}
        if not differ:
            return True
        if not force:
            what = ", ".join(f"{k} {a!r} (asked: {b!r})" for k, (a, b) in differ.items())
            raise DatasetError(f"{out / MANIFEST} is another dataset: {what}; building into it would mix them. "
                               "Pass --force to replace it, or choose another --out")
        return False
    if any(out.glob("scene_*.npz")) and not force:
        raise DatasetError(f"{out} holds shards without a {MANIFEST} (of an unknown dataset); "
                           "pass --force to replace them, or choose another --out")
    return not force


def _advance(bar, task, n: int):
    for k in range(n):
        yield k
        bar.advance(task)


def relabel_dataset(src: Path | str, out: Path | str, preset: MaskPreset | str, *, progress: bool = True,
                    force: bool = False) -> dict:
    """A copy of dataset ``src`` in ``out`` with every mask remade by ``preset``'s rule from the
    stored radar inputs and lidar slices (nothing is emulated again: seconds, not the build's
    minutes). Inputs, lidar, poses, scenes and splits are the source's; the manifest names the new
    preset and its source. Every shard is read from and written to its own folder (a manifest's
    shard name never leads out of it); a dataset already in ``out`` is refused unless ``force``.
    Returns the new manifest."""
    preset = mask_preset(preset)
    src, out = Path(src), Path(out)
    if src.resolve() == out.resolve():
        raise DatasetError(f"relabel writes a new dataset: --out must differ from the source {src}")
    man = load_manifest(src)
    prepare_out_dir(out, (MANIFEST,), force, what="dataset")
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    with Progress(TextColumn("[bold]relabel[/]"), BarColumn(), MofNCompleteColumn(), disable=not progress) as bar:
        for sc in bar.track(man["scenes"], description="scenes"):
            arrays = load_shard(shard_path(src, sc["shard"]))
            try:
                x, o = arrays["input_NXY"], arrays["lidar_offsets_N1"]
            except KeyError as exc:
                raise DatasetError(f"unreadable shard {src / sc['shard']}: no array {exc}") from None
            arrays["mask_NXY"] = np.stack([make_mask(x[k], arrays["lidar_P2"][o[k]:o[k + 1]], preset.value) for k in range(len(x))])
            atomic_savez(shard_path(out, sc["shard"]), **arrays)  # a killed relabel leaves whole shards only
    man = {**man, "preset": preset.name.lower(), "mask_rule": asdict(preset.value), "relabelled_from": str(src)}
    atomic_write_text(out / MANIFEST, json.dumps(man, indent=1))
    return man


def regenerate_sample(sample: dict, preset: MaskPreset = MaskPreset.PAPER) -> Scan:
    """Rebuild one manifest sample from its scene seed, kind and scan index."""
    scene, pass_, scat = scene_parts(int(sample["scene_seed"]), SceneKind(sample["kind"]))
    return emulate_scan(scene, pass_, scat, int(sample["scene_seed"]), int(sample["scan_index"]), preset.value)
