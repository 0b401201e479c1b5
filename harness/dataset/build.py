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
import math
from dataclasses import asdict, dataclass
from enum import Enum
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from harness.snapshot.emulate import R_WB_level, mounted_pose
from harness.world.frames import MOUNT_FORWARD
from radar_emulator.adc import Impairments
from radar_emulator.emulator import RadarEmulator
from radar_emulator.lidar import LidarConfig, scan
from radar_emulator.materials import BUILTIN_MATERIALS as MAT
from radar_emulator.scatterers import SceneScatterers
from radar_emulator.scene import Box, Cylinder, Floor, Scene, Wall
from uavsar.pointcloud.grid import MODEL_GRID, ModelGrid
from uavsar.radar_config import RadarConfig, iwr1843
from uavsar.sar.beamformers import Backprojection
from uavsar.sar.geometry import build_aperture
from uavsar.sar.imaging import model_input

N_FRAMES = 5
SLICE_Z_M = (-0.25, 0.5)
"""Ground-truth slice relative to the radar [m] (the paper)."""
FOV_HALF_DEG = 75.0
"""Radar azimuth field of view used for the truth (the emulator's ``az_half_fov_deg``)."""
MANIFEST = "manifest.json"
TRUTH_LIDAR = LidarConfig(az_fov_deg=180.0, el_min_deg=-20.0, el_max_deg=20.0, az_res_deg=0.5, el_res_deg=0.5)
"""Forward half of a Mid-360-like scan, finer than the real one (0.5 deg) so the thin 0.75 m slice
holds several rings even at 10 m; -20..20 deg covers the slice from 0.7 m outwards."""


class DatasetError(ValueError):
    """A dataset that cannot be built or read (bad arguments, missing manifest, inconsistent shard)."""


class SceneKind(str, Enum):
    LAB = "lab"
    ARENA = "arena"


@dataclass(frozen=True)
class MaskRule:
    """Mask = radar input ``>= threshold`` and within ``radius_m`` of a lidar point.

    With ``surface_m`` the mask is the lidar's own surfaces instead: every cell within
    ``surface_m`` of a lidar point that the radar lights (a point within ``radius_m`` of a cell
    ``>= threshold``, `visible_lidar`), whatever that cell's own input.
    """

    threshold: float
    radius_m: float
    surface_m: float | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.threshold <= 1 or not self.radius_m > 0 or not (self.surface_m is None or self.surface_m > 0):
            raise DatasetError(f"bad mask rule {self}")


class MaskPreset(Enum):
    """The paper (>= 0.05 within 1 m), the authors' reference code (>= 0.25 within 0.65 m), and
    ``LIDAR_SURFACE`` (not the paper's): the cells within 0.15 m of a lidar point the paper's rule
    calls lit. 0.15 m is half a cell's diagonal (0.136 m) plus a little of the lidar's 2 cm noise,
    so a point marks its own cell and a neighbour it lies on the edge of. A network trained on it
    draws the surfaces themselves rather than the lit blobs around them (docs/pointcloud.md)."""

    PAPER = MaskRule(0.05, 1.0)
    REFERENCE_CODE = MaskRule(0.25, 0.65)
    LIDAR_SURFACE = MaskRule(0.05, 1.0, 0.15)


def mask_preset(preset: MaskPreset | str) -> MaskPreset:
    """A `MaskPreset` from itself or its name (``paper``, ``reference_code``, ``lidar_surface``)."""
    if isinstance(preset, MaskPreset):
        return preset
    try:
        return MaskPreset[str(preset).upper()]
    except KeyError:
        raise DatasetError(f"unknown mask preset {preset!r}; known: {', '.join(p.name.lower() for p in MaskPreset)}") from None


# ------------------------------------------------------------------------------------------------
# randomised scenes


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _table(rng, cx, cy, yaw) -> list[Box]:
    L, W, H = _u(rng, 0.8, 1.8), _u(rng, 0.6, 0.9), _u(rng, 0.70, 0.78)
    c, s = math.cos(yaw), math.sin(yaw)
    parts = [Box((cx, cy, H - 0.03), (L, W, 0.03), yaw, MAT[str(rng.choice(["wood", "plastic", "metal"]))])]
    for sx in (-1, 1):
        for sy in (-1, 1):
            dx, dy = sx * (L / 2 - 0.05), sy * (W / 2 - 0.05)
            parts.append(Box((cx + c * dx - s * dy, cy + s * dx + c * dy, 0.0), (0.05, 0.05, H - 0.03), yaw, MAT["metal"]))
    return parts


def _chair(rng, cx, cy, yaw) -> list[Box]:
    c, s = math.cos(yaw), math.sin(yaw)
    parts = [Box((cx, cy, 0.45), (0.45, 0.45, 0.04), yaw, MAT["fabric"]),
             Box((cx - 0.21 * c, cy - 0.21 * s, 0.49), (0.04, 0.45, 0.45), yaw, MAT["plastic"])]
    for sx in (-1, 1):
        for sy in (-1, 1):
            dx, dy = sx * 0.19, sy * 0.19
            parts.append(Box((cx + c * dx - s * dy, cy + s * dx + c * dy, 0.0), (0.03, 0.03, 0.45), yaw, MAT["metal"]))
    return parts


def random_scene(scene_seed: int, kind: SceneKind) -> tuple[Scene, dict]:
    """A randomised indoor scene and its lateral pass, both from ``scene_seed``.

    Returns the scene and the pass: ``{"x_m", "y0_m", "yaw_rad", "height_m", "v_y_m_s"}`` (radar
    track ``x = x_m``, starting at ``y = y0_m``, moving along world +-y at ``v_y_m_s``; the scene's
    objects are all at least 1 m ahead of the track so no pose is inside a solid).
    """
    rng = np.random.default_rng([scene_seed, 0 if kind is SceneKind.LAB else 1])
    if kind is SceneKind.LAB:
        Lx, Ly = _u(rng, 6.0, 11.0), _u(rng, 5.0, 10.0)
    else:
        Lx, Ly = _u(rng, 9.0, 12.5), _u(rng, 8.0, 12.0)
    wall_mat = [MAT[str(rng.choice(["concrete", "drywall"]))] for _ in range(4)]
    if kind is SceneKind.ARENA:
        wall_mat = [MAT[str(rng.choice(["concrete", "netting", "drywall"]))] for _ in range(4)]
    x0, y0, x1, y1 = 0.0, -Ly / 2, Lx, Ly / 2
    walls = (
        Wall((x0, y0), (x1, y0), 3.0, material=wall_mat[0], thickness_m=0.15),
        Wall((x1, y0), (x1, y1), 3.0, material=wall_mat[1], thickness_m=0.15),
        Wall((x1, y1), (x0, y1), 3.0, material=wall_mat[2], thickness_m=0.15),
        Wall((x0, y1), (x0, y0), 3.0, material=wall_mat[3], thickness_m=0.15),
    )
    track_x = _u(rng, 0.8, 1.6)
    clear_x = track_x + 1.0  # nothing nearer the track than this
    boxes: list[Box] = []
    cyls: list[Cylinder] = []
    if kind is SceneKind.LAB:
        for _ in range(int(rng.integers(1, 4))):
            boxes += _table(rng, _u(rng, clear_x + 0.6, Lx - 1.0), _u(rng, y0 + 1.0, y1 - 1.0), _u(rng, -0.3, 0.3))
        for _ in range(int(rng.integers(1, 5))):
            boxes += _chair(rng, _u(rng, clear_x + 0.3, Lx - 0.6), _u(rng, y0 + 0.6, y1 - 0.6), _u(rng, -math.pi, math.pi))
        for _ in range(int(rng.integers(1, 4))):  # shelving / cabinets against the far or side walls
            h, d, w = _u(rng, 1.0, 2.2), _u(rng, 0.35, 0.6), _u(rng, 0.8, 2.0)
            side = int(rng.integers(0, 3))
            mat = MAT[str(rng.choice(["metal", "wood"]))]
            if side == 0:
                boxes.append(Box((Lx - 0.1 - d / 2, _u(rng, y0 + w / 2 + 0.1, y1 - w / 2 - 0.1), 0.0), (d, w, h), 0.0, mat))
            else:
                ys = (y0 + 0.1 + d / 2) if side == 1 else (y1 - 0.1 - d / 2)
                boxes.append(Box((_u(rng, clear_x + w / 2, Lx - w / 2 - 0.1), ys, 0.0), (w, d, h), 0.0, mat))
        for _ in range(int(rng.integers(0, 3))):
            cyls.append(Cylinder((_u(rng, clear_x + 0.3, Lx - 0.5), _u(rng, y0 + 0.5, y1 - 0.5)), _u(rng, 0.1, 0.3), 3.0,
                                 material=MAT["concrete"]))
    else:
        for _ in range(int(rng.integers(4, 12))):
            if rng.uniform() < 0.6:
                sz = (_u(rng, 0.3, 1.2), _u(rng, 0.3, 1.2), _u(rng, 0.4, 2.5))
                boxes.append(Box((_u(rng, clear_x + 0.7, Lx - 0.8), _u(rng, y0 + 0.8, y1 - 0.8), 0.0), sz,
                                 _u(rng, -math.pi, math.pi), MAT[str(rng.choice(["wood", "metal", "plastic", "foam_mat"]))]))
            else:
                cyls.append(Cylinder((_u(rng, clear_x + 0.4, Lx - 0.5), _u(rng, y0 + 0.5, y1 - 0.5)), _u(rng, 0.04, 0.35),
                                     _u(rng, 1.0, 3.0), material=MAT[str(rng.choice(["metal", "plastic", "wood"]))]))
    floor = Floor(MAT[str(rng.choice(["concrete", "floor_tiles", "carpet"]))], 0.0)
    scene = Scene(f"random_{kind.value}_{scene_seed}", floor, walls, tuple(boxes), tuple(cyls),
                  description=f"randomised {kind.value} scene, seed {scene_seed}")
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    pass_ = {
        "x_m": track_x,
        "y0_m": -sign * _u(rng, 0.0, max(0.1, Ly / 2 - 2.5)),
        "yaw_rad": _u(rng, -0.2, 0.2),
        "height_m": _u(rng, 0.9, 1.7),
        "v_y_m_s": sign * _u(rng, 0.4, 0.6),
    }
    return scene, pass_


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


def lidar_slice(points_L3: np.ndarray, grid: ModelGrid = MODEL_GRID, max_range_m: float = 12.29) -> np.ndarray:
    """The truth slice: ``-0.25 < z < 0.5`` m, |azimuth| <= 75 deg, range <= max, on the grid -> (P, 2) [m]."""
    p = np.asarray(points_L3, dtype=float).reshape(-1, 3)
    r = np.hypot(p[:, 0], p[:, 1])
    az = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    keep = (p[:, 2] > SLICE_Z_M[0]) & (p[:, 2] < SLICE_Z_M[1]) & (np.abs(az) <= FOV_HALF_DEG) & (r <= max_range_m)
    q = p[keep, :2]
    return q[grid.contains(q)].astype(np.float32)


def lidar_truth(scene: Scene, p_WL_W: np.ndarray, R_WR: np.ndarray, t_s: float, rng: np.random.Generator) -> np.ndarray:
    """The truth cloud of one synthetic-array scan: a `TRUTH_LIDAR` scan from ``p_WL_W`` (the
    image frame's origin) in radar axes ``R_WR`` at scene time ``t_s``, cut to `lidar_slice`, (P, 2) [m]."""
    return lidar_slice(scan(scene, p_WL_W, R_WR, t_s, rng, TRUTH_LIDAR))


def make_mask(input_XY: np.ndarray, lidar_P2: np.ndarray, rule: MaskRule, grid: ModelGrid = MODEL_GRID) -> np.ndarray:
    """uint8 mask: cells with ``input >= rule.threshold`` whose centre is within ``rule.radius_m`` of a
    lidar point; with ``rule.surface_m``, the cells within that of a lit lidar point (`MaskRule`)."""
    mask = np.zeros(grid.shape, dtype=np.uint8)
    if rule.surface_m is not None:
        lidar_P2, radius, lit = visible_lidar(input_XY, lidar_P2, rule, grid), rule.surface_m, True
    else:
        radius, lit = rule.radius_m, np.asarray(input_XY) >= rule.threshold
    if len(lidar_P2) == 0:
        return mask
    d, _ = cKDTree(np.asarray(lidar_P2, float)).query(grid.centres_XY2().reshape(-1, 2), k=1, distance_upper_bound=radius)
    mask[np.isfinite(d).reshape(grid.shape) & lit] = 1
    return mask


def visible_lidar(input_XY: np.ndarray, lidar_P2: np.ndarray, rule: MaskRule, grid: ModelGrid = MODEL_GRID) -> np.ndarray:
    """The truth cloud of the metrics: lidar slice points within ``rule.radius_m`` of a cell whose
    radar input is ``>= rule.threshold`` (the mask rule read the other way round), (P, 2) [m].

    It drops what the radar cannot see at all (walls at grazing incidence, shadowed objects), which
    no radar-only method can recover, and keeps the lidar's continuous positions (not cell centres)."""
    lid = np.asarray(lidar_P2, float).reshape(-1, 2)
    bright = grid.centres_XY2()[np.asarray(input_XY) >= rule.threshold]
    if len(lid) == 0 or len(bright) == 0:
        return np.zeros((0, 2), np.float32)
    d, _ = cKDTree(bright).query(lid, k=1, distance_upper_bound=rule.radius_m)
    return lid[np.isfinite(d)].astype(np.float32)


def _scene_parts(scene_seed: int, kind: SceneKind):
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
) -> dict:
    """Build the dataset into ``out``; returns the manifest (also written to ``out/manifest.json``).

    Parameters
    ----------
    out : directory (created); existing shards of the same manifest are kept (resume).
    n_scenes : randomised scenes, alternately ``LAB`` and ``ARENA``.
    scans_per_scene : consecutive 5-frame windows along each scene's pass.
    seed : master seed; scene ``i`` has seed `scene_seed_of` (seed, i).
    preset : mask rule (`MaskPreset` or its name, ``"paper"`` / ``"reference_code"`` / ``"lidar_surface"``).
    val_fraction, test_fraction : scene fractions of the validation and test splits.
    progress : show a rich progress bar.
    """
    preset = mask_preset(preset)
    if n_scenes < 3 or scans_per_scene < 1:
        raise DatasetError(f"need n_scenes >= 3 and scans_per_scene >= 1, got {n_scenes}, {scans_per_scene}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    split = _splits(n_scenes, seed, val_fraction, test_fraction)
    rule = preset.value
    manifest: dict = {
        "version": 1, "seed": seed, "n_scenes": n_scenes, "scans_per_scene": scans_per_scene,
        "preset": preset.name.lower(), "mask_rule": asdict(rule), "grid": asdict(MODEL_GRID),
        "slice_z_m": list(SLICE_Z_M), "fov_half_deg": FOV_HALF_DEG, "scenes": [], "samples": [],
    }
    radar, bp = iwr1843(), Backprojection()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    cols = (TextColumn("[bold]dataset[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*cols, disable=not progress) as bar:
        task = bar.add_task("scans", total=n_scenes * scans_per_scene)
        for i in range(n_scenes):
            kind = SceneKind.LAB if i % 2 == 0 else SceneKind.ARENA
            s_seed = scene_seed_of(seed, i)
            shard = f"scene_{i:05d}.npz"
            manifest["scenes"].append({"index": i, "scene_seed": s_seed, "kind": kind.value, "split": split[i], "shard": shard})
            scene, pass_, scat = _scene_parts(s_seed, kind)
            poses = []
            if not (out / shard).exists():
                scans = [emulate_scan(scene, pass_, scat, s_seed, k, rule, radar, bp) for k in _advance(bar, task, scans_per_scene)]
                lid = [s.lidar_P2 for s in scans]
                np.savez_compressed(
                    out / shard,
                    input_NXY=np.stack([s.input_XY for s in scans]),
                    mask_NXY=np.stack([s.mask_XY for s in scans]),
                    lidar_P2=np.concatenate(lid).astype(np.float32),
                    lidar_offsets_N1=np.cumsum([0] + [len(q) for q in lid]).astype(np.int64),
                    p_WR_N3=np.stack([s.p_WR_W for s in scans]),
                )
            else:
                bar.advance(task, scans_per_scene)
            with np.load(out / shard) as z:
                poses = z["p_WR_N3"]
            for k in range(scans_per_scene):
                manifest["samples"].append({
                    "shard": shard, "index": k, "scene_index": i, "scene_seed": s_seed, "kind": kind.value,
                    "split": split[i], "scan_index": k, "t0_s": k * N_FRAMES * radar.frame.frame_period_s,
                    "p_WR_W": [float(v) for v in poses[k]], "yaw_rad": pass_["yaw_rad"],
                    "v_W_m_s": [0.0, pass_["v_y_m_s"], 0.0],
                })
            (out / MANIFEST).write_text(json.dumps(manifest, indent=1))
    return manifest


def _advance(bar, task, n: int):
    for k in range(n):
        yield k
        bar.advance(task)


def relabel_dataset(src: Path | str, out: Path | str, preset: MaskPreset | str, *, progress: bool = True) -> dict:
    """A copy of dataset ``src`` in ``out`` with every mask remade by ``preset``'s rule from the
    stored radar inputs and lidar slices (nothing is emulated again: seconds, not the build's
    minutes). Inputs, lidar, poses, scenes and splits are the source's; the manifest names the new
    preset and its source. Returns the new manifest."""
    preset = mask_preset(preset)
    src, out = Path(src), Path(out)
    if src.resolve() == out.resolve():
        raise DatasetError(f"relabel writes a new dataset: --out must differ from the source {src}")
    man = load_manifest(src)
    out.mkdir(parents=True, exist_ok=True)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    with Progress(TextColumn("[bold]relabel[/]"), BarColumn(), MofNCompleteColumn(), disable=not progress) as bar:
        for sc in bar.track(man["scenes"], description="scenes"):
            try:
                with np.load(src / sc["shard"]) as z:
                    arrays = {k: z[k] for k in z.files}
                x, o = arrays["input_NXY"], arrays["lidar_offsets_N1"]
            except (OSError, ValueError, KeyError) as exc:
                raise DatasetError(f"unreadable shard {src / sc['shard']}: {exc}") from exc
            arrays["mask_NXY"] = np.stack([make_mask(x[k], arrays["lidar_P2"][o[k]:o[k + 1]], preset.value) for k in range(len(x))])
            tmp = out / (sc["shard"] + ".part.npz")
            np.savez_compressed(tmp, **arrays)
            tmp.replace(out / sc["shard"])  # a killed relabel leaves whole shards only
    man = {**man, "preset": preset.name.lower(), "mask_rule": asdict(preset.value), "relabelled_from": str(src)}
    (out / MANIFEST).write_text(json.dumps(man, indent=1))
    return man


def regenerate_sample(sample: dict, preset: MaskPreset = MaskPreset.PAPER) -> Scan:
    """Rebuild one manifest sample from its scene seed, kind and scan index."""
    scene, pass_, scat = _scene_parts(int(sample["scene_seed"]), SceneKind(sample["kind"]))
    return emulate_scan(scene, pass_, scat, int(sample["scene_seed"]), int(sample["scan_index"]), preset.value)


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
