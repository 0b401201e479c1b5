"""Randomised indoor scenes for the U-Net's data, each built in code from one integer seed
(never the shipped ``lab``/``arena`` scenes):

- ``LAB``: a closed room 6-11 m x 5-10 m with tables (top and four legs), chairs (seat, back,
  legs), shelving and cabinets along the walls, a pillar or two;
- ``ARENA``: a larger hall with boxes and poles of random size at random places.
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np

from radar_emulator.materials import BUILTIN_MATERIALS as MAT
from radar_emulator.scene import Box, Cylinder, Floor, Scene, Wall


class SceneKind(str, Enum):
    LAB = "lab"
    ARENA = "arena"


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
