"""The scene model of the radar emulator: floor, walls, boxes, cylinders, corner reflectors, people.

World frame ``W``: x, y horizontal, z up, metres. Every primitive is a frozen dataclass
validated on construction; a :class:`Scene` is built either in code (tests) or from a YAML file
with :func:`load_scene` (format: ``docs/scenes.md``). The shipped scenes ``lab`` and ``arena``
live in ``radar_emulator/scenes/``.

Object ids
----------
Each primitive has an integer id used by the ray caster and the scatterers: the floor is 0,
then walls, boxes, cylinders, reflectors and movers in file order (see
:meth:`Scene.object_id` and :meth:`Scene.object_label`). ``-1`` means "nothing".
"""

from __future__ import annotations

import importlib.resources
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from radar_emulator.materials import BUILTIN_MATERIALS, Material, MaterialError, get_material

__all__ = [
    "MAX_COORD_M",
    "MAX_OBJECTS",
    "MAX_OBJECT_SIZE_M",
    "MAX_SCENE_FILE_BYTES",
    "MAX_SPEED_M_S",
    "MAX_WAYPOINTS",
    "Box",
    "CornerReflector",
    "Cylinder",
    "Floor",
    "MovingObject",
    "ObjectKind",
    "OrientedBoxes",
    "PassLine",
    "PathMode",
    "Scene",
    "SceneError",
    "Start",
    "VerticalCylinders",
    "Wall",
    "available_scenes",
    "load_scene",
    "parse_scene",
]


class SceneError(ValueError):
    """A scene that is malformed (file, entry and reason in the message) or a pose inside a solid."""


MAX_COORD_M = 1000.0
"""Largest coordinate of any point of a scene [m] (``|x|, |y|, |z|``). The radars see 10-50 m; a
scene reaching past a kilometre is a unit slip (millimetres for metres) or a typo, and its
surfaces alone would ask for more scatterers than any frame can use."""

MAX_OBJECT_SIZE_M = 200.0
"""Largest size of one primitive [m]: a wall's length, height or thickness, a box's side, a
cylinder's radius or height, a mover's body, a reflector's edge. A 200 m wall 3 m high is
480,000 scatterers at the emulator's 5 cm pitch; the 60 km wall of issue #20 asked for 1.4e8
(tens of GiB) before anything checked it."""

MAX_OBJECTS = 10_000
"""Most primitives in one scene (walls, boxes, cylinders, reflectors and movers together): every
ray of the occlusion test and the lidar is tested against every box and cylinder, so the cost of a
frame grows with the count (the shipped scenes have 40 and 30)."""

MAX_WAYPOINTS = 10_000
"""Most waypoints of one moving object (a path is walked by a search over its vertices)."""

MAX_SPEED_M_S = 50.0
"""Fastest moving object [m/s]: people walk at 1-2 m/s; past 50 m/s an object crosses a
radar's whole range in a second, which the emulator's per-frame range-migration model is not for."""

MAX_SCENE_FILE_BYTES = 4 * 2**20
"""Largest scene YAML read [bytes] (4 MiB); the shipped scenes are under 8 KiB, and a scene at
`MAX_OBJECTS` of one-line entries is about 1 MiB."""


class PathMode(str, Enum):
    """How a :class:`MovingObject` walks its waypoints."""

    LOOP = "loop"
    """Closed polygon: after the last waypoint, walk back to the first and start again."""
    PING_PONG = "ping_pong"
    """Walk to the last waypoint, then back along the same path, and so on."""
    ONCE = "once"
    """Walk to the last waypoint and stop there."""


class ObjectKind(str, Enum):
    """Kinds of primitives, in the order their ids are assigned."""

    FLOOR = "floor"
    WALL = "walls"
    BOX = "boxes"
    CYLINDER = "cylinders"
    REFLECTOR = "reflectors"
    MOVER = "movers"


# ---------------------------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------------------------


def _num(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SceneError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    try:
        value = float(value)
    except OverflowError:
        raise SceneError(f"{name} must be finite, got an integer of {len(str(abs(int(value))))} digits") from None
    if not math.isfinite(value):
        raise SceneError(f"{name} must be finite, got {value!r}")
    return value


def _coord(name: str, value: float) -> float:
    if abs(value) > MAX_COORD_M:
        raise SceneError(f"{name} = {value!r} m is farther than {MAX_COORD_M:g} m from the origin (MAX_COORD_M)")
    return value


def _size(name: str, value: float) -> float:
    if value > MAX_OBJECT_SIZE_M:
        raise SceneError(f"{name} = {value!r} m exceeds {MAX_OBJECT_SIZE_M:g} m (MAX_OBJECT_SIZE_M)")
    return value


def _coords(name: str, values: tuple[float, ...]) -> tuple[float, ...]:
    for i, v in enumerate(values):
        _coord(f"{name}[{i}]", v)
    return values


def _pos(name: str, value: Any, *, allow_zero: bool = False) -> float:
    value = _num(name, value)
    if value < 0 or (value == 0 and not allow_zero):
        raise SceneError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return value


def _vec(name: str, value: Any, n: int) -> tuple[float, ...]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != n:
        raise SceneError(f"{name} must be a list of {n} numbers, got {value!r}")
    return tuple(_num(f"{name}[{i}]", v) for i, v in enumerate(value))


def _material(name: str, value: Any) -> Material:
    if not isinstance(value, Material):
        raise SceneError(f"{name} must be a Material, got {type(value).__name__} {value!r}")
    return value


def _set(obj: object, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def _yaw_matrix(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# primitives
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Floor:
    """The infinite horizontal floor plane ``z = z_m``, normal +z."""

    material: Material = BUILTIN_MATERIALS["concrete"]
    z_m: float = 0.0

    def __post_init__(self) -> None:
        _material("floor.material", self.material)
        _set(self, "z_m", _coord("floor.z_m", _num("floor.z_m", self.z_m)))


@dataclass(frozen=True)
class Wall:
    """A vertical wall: a slab along the segment ``p0_xy -> p1_xy`` (its centre line).

    The wall occupies ``z0_m <= z <= z0_m + height_m`` and extends ``thickness_m / 2`` either
    side of the centre line; its two large faces both scatter. It is an oriented box of size
    (length, thickness, height) and yaw ``atan2(dy, dx)``.
    """

    p0_xy: tuple[float, float]
    p1_xy: tuple[float, float]
    height_m: float
    z0_m: float = 0.0
    material: Material = BUILTIN_MATERIALS["drywall"]
    thickness_m: float = 0.1

    def __post_init__(self) -> None:
        _set(self, "p0_xy", _coords("p0_xy", _vec("p0_xy", self.p0_xy, 2)))
        _set(self, "p1_xy", _coords("p1_xy", _vec("p1_xy", self.p1_xy, 2)))
        _set(self, "height_m", _size("height_m", _pos("height_m", self.height_m)))
        _set(self, "z0_m", _coord("z0_m", _num("z0_m", self.z0_m)))
        _set(self, "thickness_m", _size("thickness_m", _pos("thickness_m", self.thickness_m)))
        _material("material", self.material)
        if self.length_m < 1e-6:
            raise SceneError(f"zero-length wall: p0_xy == p1_xy == {self.p0_xy}")
        _size("length (|p1_xy - p0_xy|)", self.length_m)
        _coord("top (z0_m + height_m)", self.z0_m + self.height_m)

    @property
    def length_m(self) -> float:
        """``|p1 - p0|`` [m]."""
        return math.hypot(self.p1_xy[0] - self.p0_xy[0], self.p1_xy[1] - self.p0_xy[1])

    @property
    def yaw_rad(self) -> float:
        """Direction of the centre line, ``atan2(y1 - y0, x1 - x0)`` [rad]."""
        return math.atan2(self.p1_xy[1] - self.p0_xy[1], self.p1_xy[0] - self.p0_xy[0])

    @property
    def centroid_xyz(self) -> tuple[float, float, float]:
        """Geometric centre of the slab [m]."""
        return (
            0.5 * (self.p0_xy[0] + self.p1_xy[0]),
            0.5 * (self.p0_xy[1] + self.p1_xy[1]),
            self.z0_m + 0.5 * self.height_m,
        )

    @property
    def size_xyz(self) -> tuple[float, float, float]:
        """(length, thickness, height) in the wall's own axes [m]."""
        return (self.length_m, self.thickness_m, self.height_m)


@dataclass(frozen=True)
class Box:
    """An oriented box standing on its base.

    ``center_xyz`` is the centre of the **base** (the bottom face), so a box on the floor has
    ``center_xyz[2] == 0``; ``size_xyz`` is (length along its x, width along its y, height);
    ``yaw_rad`` rotates it about the vertical through ``center_xyz``.
    """

    center_xyz: tuple[float, float, float]
    size_xyz: tuple[float, float, float]
    yaw_rad: float = 0.0
    material: Material = BUILTIN_MATERIALS["wood"]

    def __post_init__(self) -> None:
        _set(self, "center_xyz", _coords("center_xyz", _vec("center_xyz", self.center_xyz, 3)))
        size = _vec("size_xyz", self.size_xyz, 3)
        for i, s in enumerate(size):
            if s <= 0:
                raise SceneError(f"size_xyz[{i}] must be > 0, got {s!r}")
            _size(f"size_xyz[{i}]", s)
        _set(self, "size_xyz", size)
        _set(self, "yaw_rad", _num("yaw_rad", self.yaw_rad))
        _material("material", self.material)

    @property
    def centroid_xyz(self) -> tuple[float, float, float]:
        """Geometric centre, ``center_xyz + (0, 0, height / 2)`` [m]."""
        x, y, z = self.center_xyz
        return (x, y, z + 0.5 * self.size_xyz[2])


@dataclass(frozen=True)
class Cylinder:
    """A vertical solid cylinder with axis through ``center_xy``, from ``z0_m`` to ``z0_m + height_m``.

    Its side and top scatter (the bottom faces the floor).
    """

    center_xy: tuple[float, float]
    radius_m: float
    height_m: float
    z0_m: float = 0.0
    material: Material = BUILTIN_MATERIALS["metal"]

    def __post_init__(self) -> None:
        _set(self, "center_xy", _coords("center_xy", _vec("center_xy", self.center_xy, 2)))
        _set(self, "radius_m", _size("radius_m", _pos("radius_m", self.radius_m)))
        _set(self, "height_m", _size("height_m", _pos("height_m", self.height_m)))
        _set(self, "z0_m", _coord("z0_m", _num("z0_m", self.z0_m)))
        _material("material", self.material)


@dataclass(frozen=True)
class CornerReflector:
    """A triangular trihedral corner reflector, treated as one point scatterer at ``pos_xyz``.

    Peak RCS (on its symmetry axis) of a triangular trihedral with inner edge ``a``:

    .. math:: \\sigma_{max} = \\frac{4 \\pi a^4}{3 \\lambda^2}

    (Knott, Shaeffer & Tuley, *Radar Cross Section*, table 6.2), so it depends on the carrier and
    is computed at the radar's wavelength by :meth:`rcs_m2`. Off axis the return falls as
    :meth:`pattern`, a ``cos^n`` lobe with a 40 deg half-power full width (the trihedral's
    measured 3 dB beamwidth is ~40 deg). The axis points along azimuth ``yaw_rad`` (from +x
    towards +y) and elevation ``elevation_rad`` (up positive). It does not occlude rays.
    """

    pos_xyz: tuple[float, float, float]
    edge_m: float
    yaw_rad: float = 0.0
    elevation_rad: float = 0.0

    HALF_POWER_HALF_ANGLE_RAD = math.radians(20.0)

    def __post_init__(self) -> None:
        _set(self, "pos_xyz", _coords("pos_xyz", _vec("pos_xyz", self.pos_xyz, 3)))
        _set(self, "edge_m", _size("edge_m", _pos("edge_m", self.edge_m)))
        _set(self, "yaw_rad", _num("yaw_rad", self.yaw_rad))
        _set(self, "elevation_rad", _num("elevation_rad", self.elevation_rad))

    @property
    def axis_W(self) -> np.ndarray:
        """Unit symmetry axis in world coordinates, (3,)."""
        ce = math.cos(self.elevation_rad)
        return np.array(
            [ce * math.cos(self.yaw_rad), ce * math.sin(self.yaw_rad), math.sin(self.elevation_rad)]
        )

    def rcs_m2(self, wavelength_m: float) -> float:
        """Peak RCS ``4 pi a^4 / (3 lambda^2)`` [m^2] at wavelength ``wavelength_m`` [m]."""
        lam = _pos("wavelength_m", wavelength_m)
        return 4.0 * math.pi * self.edge_m**4 / (3.0 * lam**2)

    def pattern(self, cos_off_axis: np.ndarray) -> np.ndarray:
        """Power pattern ``max(cos psi, 0)^n`` with ``cos(20 deg)^n = 1/2`` (n ~ 11.1), same shape."""
        return CornerReflector.pattern_of(cos_off_axis)

    @staticmethod
    def pattern_of(cos_off_axis: np.ndarray) -> np.ndarray:
        """:meth:`pattern` without an instance (all trihedrals share it)."""
        n = math.log(0.5) / math.log(math.cos(CornerReflector.HALF_POWER_HALF_ANGLE_RAD))
        return np.clip(cos_off_axis, 0.0, 1.0) ** n


@dataclass(frozen=True)
class MovingObject:
    """A walking person (or any moving vertical cylinder) following waypoints at constant speed.

    Parameters
    ----------
    waypoints_xy : (M, 2) path corners [m], M >= 2 (M >= 1 with a zero speed: standing still).
    speed_m_s : walking speed along the path [m/s], >= 0.
    mode : :class:`PathMode` at the end of the path.
    radius_m, height_m, z0_m : the body as a vertical cylinder whose base centre is the path point.
    material : defaults to ``human``.
    t0_s : time at which the walk starts from ``waypoints_xy[0]`` [s]; before it the object stands there.
    name : label used in messages.
    """

    waypoints_xy: tuple[tuple[float, float], ...]
    speed_m_s: float
    mode: PathMode = PathMode.PING_PONG
    radius_m: float = 0.2
    height_m: float = 1.75
    z0_m: float = 0.0
    material: Material = BUILTIN_MATERIALS["human"]
    t0_s: float = 0.0
    name: str = "person"

    def __post_init__(self) -> None:
        wps = self.waypoints_xy
        if isinstance(wps, np.ndarray):
            wps = wps.tolist()
        if isinstance(wps, (str, bytes)) or not hasattr(wps, "__len__") or len(wps) < 1:
            raise SceneError(f"waypoints_xy must be a list of [x, y] points, got {self.waypoints_xy!r}")
        if len(wps) > MAX_WAYPOINTS:
            raise SceneError(f"waypoints_xy has {len(wps)} points, more than {MAX_WAYPOINTS} (MAX_WAYPOINTS)")
        _set(self, "waypoints_xy",
             tuple(_coords(f"waypoints_xy[{i}]", _vec(f"waypoints_xy[{i}]", p, 2)) for i, p in enumerate(wps)))
        _set(self, "speed_m_s", _pos("speed_m_s", self.speed_m_s, allow_zero=True))
        if self.speed_m_s > MAX_SPEED_M_S:
            raise SceneError(f"speed_m_s = {self.speed_m_s!r} exceeds {MAX_SPEED_M_S:g} m/s (MAX_SPEED_M_S)")
        try:
            _set(self, "mode", PathMode(self.mode))
        except ValueError:
            raise SceneError(
                f"mode must be one of {', '.join(m.value for m in PathMode)}, got {self.mode!r}"
            ) from None
        _set(self, "radius_m", _size("radius_m", _pos("radius_m", self.radius_m)))
        _set(self, "height_m", _size("height_m", _pos("height_m", self.height_m)))
        _set(self, "z0_m", _coord("z0_m", _num("z0_m", self.z0_m)))
        _set(self, "t0_s", _num("t0_s", self.t0_s))
        _material("material", self.material)
        if self.speed_m_s > 0 and self.path_length_m < 1e-6:
            raise SceneError("a moving object needs a path of non-zero length (at least 2 distinct waypoints)")

    # -- path geometry --
    @cached_property
    def _vertices_xy(self) -> np.ndarray:
        wps = np.asarray(self.waypoints_xy, dtype=float)
        if self.mode is PathMode.LOOP and len(wps) > 1:
            wps = np.vstack([wps, wps[:1]])
        return wps

    @cached_property
    def _cum_length_m(self) -> np.ndarray:
        seg = np.linalg.norm(np.diff(self._vertices_xy, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def path_length_m(self) -> float:
        """Length of one pass of the path (closed for LOOP) [m]."""
        return float(self._cum_length_m[-1])

    def _arc(self, t_s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Arc length ``s(t)`` along the vertices and its sign of motion (+1 forward, -1 back, 0 stop)."""
        t = np.asarray(t_s, dtype=float)
        length = self.path_length_m
        walked = self.speed_m_s * np.maximum(t - self.t0_s, 0.0)
        moving = (t >= self.t0_s) & (self.speed_m_s > 0)
        if length <= 0 or self.speed_m_s == 0:
            return np.zeros_like(walked), np.zeros_like(walked)
        if self.mode is PathMode.LOOP:
            return np.mod(walked, length), np.where(moving, 1.0, 0.0)
        if self.mode is PathMode.PING_PONG:
            phase = np.mod(walked, 2.0 * length)
            forward = phase < length
            s = np.where(forward, phase, 2.0 * length - phase)
            return s, np.where(moving, np.where(forward, 1.0, -1.0), 0.0)
        s = np.minimum(walked, length)
        return s, np.where(moving & (walked < length), 1.0, 0.0)

    def _segment(self, s: np.ndarray) -> np.ndarray:
        n_seg = len(self._vertices_xy) - 1
        return np.clip(np.searchsorted(self._cum_length_m, s, side="right") - 1, 0, max(n_seg - 1, 0))

    def position_at(self, t_s: np.ndarray | float) -> np.ndarray:
        """Base-centre position at times ``t_s`` (any shape ``T``) -> ``(*T, 3)`` [m]; z is ``z0_m``."""
        s, _ = self._arc(t_s)
        verts = self._vertices_xy
        if len(verts) == 1:
            xy = np.broadcast_to(verts[0], s.shape + (2,)).copy()
        else:
            k = self._segment(s)
            seg_len = np.diff(self._cum_length_m)[k]
            frac = np.where(seg_len > 0, (s - self._cum_length_m[k]) / np.where(seg_len > 0, seg_len, 1.0), 0.0)
            xy = verts[k] + frac[..., None] * (verts[k + 1] - verts[k])
        return np.concatenate([xy, np.full(s.shape + (1,), self.z0_m)], axis=-1)

    def velocity_at(self, t_s: np.ndarray | float) -> np.ndarray:
        """Velocity at times ``t_s`` (any shape ``T``) -> ``(*T, 3)`` [m/s], horizontal, magnitude ``speed_m_s``."""
        s, sign = self._arc(t_s)
        verts = self._vertices_xy
        out = np.zeros(s.shape + (3,))
        if len(verts) == 1:
            return out
        k = self._segment(s)
        d = verts[k + 1] - verts[k]
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        unit = np.where(n > 0, d / np.where(n > 0, n, 1.0), 0.0)
        out[..., :2] = unit * (self.speed_m_s * sign)[..., None]
        return out


@dataclass(frozen=True)
class Start:
    """Where the vehicle takes off: ground position ``position_xy`` [m], heading ``yaw_rad`` (from +x)."""

    position_xy: tuple[float, float] = (0.0, 0.0)
    yaw_rad: float = 0.0
    height_m: float = 1.5
    """Suggested hover height above the floor for the first hold [m]."""

    def __post_init__(self) -> None:
        _set(self, "position_xy", _coords("position_xy", _vec("position_xy", self.position_xy, 2)))
        _set(self, "yaw_rad", _num("yaw_rad", self.yaw_rad))
        _set(self, "height_m", _coord("height_m", _pos("height_m", self.height_m)))


@dataclass(frozen=True)
class PassLine:
    """A suggested lateral synthetic-aperture pass: fly ``start_xy -> end_xy`` at ``height_m`` with heading ``yaw_rad``."""

    start_xy: tuple[float, float]
    end_xy: tuple[float, float]
    height_m: float = 1.5
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        _set(self, "start_xy", _coords("start_xy", _vec("start_xy", self.start_xy, 2)))
        _set(self, "end_xy", _coords("end_xy", _vec("end_xy", self.end_xy, 2)))
        _set(self, "height_m", _coord("height_m", _pos("height_m", self.height_m)))
        _set(self, "yaw_rad", _num("yaw_rad", self.yaw_rad))
        if math.dist(self.start_xy, self.end_xy) < 1e-6:
            raise SceneError("lateral pass has zero length")


# ---------------------------------------------------------------------------------------------
# packed arrays for vectorised geometry
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OrientedBoxes:
    """All walls and boxes of a scene as oriented boxes, packed for batched ray casting.

    ``center_M3`` geometric centres [m], ``R_WO_M33`` box-to-world rotations (yaw only),
    ``half_M3`` half extents [m], ``object_id_M`` ids, ``material_M`` the materials.
    """

    center_M3: np.ndarray
    R_WO_M33: np.ndarray
    half_M3: np.ndarray
    object_id_M: np.ndarray
    material_M: tuple[Material, ...]

    def __len__(self) -> int:
        return len(self.object_id_M)


@dataclass(frozen=True)
class VerticalCylinders:
    """Vertical cylinders packed: ``center_K2`` axis xy, ``z0_K``, ``z1_K`` (bottom, top), ``radius_K``, ids."""

    center_K2: np.ndarray
    z0_K: np.ndarray
    z1_K: np.ndarray
    radius_K: np.ndarray
    object_id_K: np.ndarray
    material_K: tuple[Material, ...]

    def __len__(self) -> int:
        return len(self.object_id_K)


# ---------------------------------------------------------------------------------------------
# scene
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Scene:
    """A complete static-plus-moving scene in the world frame ``W`` (z up).

    ``start`` and ``lateral_pass`` are suggestions for missions (takeoff pose, synthetic
    aperture line); ``source`` the file it was loaded from, if any.
    """

    name: str
    floor: Floor = field(default_factory=Floor)
    walls: tuple[Wall, ...] = ()
    boxes: tuple[Box, ...] = ()
    cylinders: tuple[Cylinder, ...] = ()
    reflectors: tuple[CornerReflector, ...] = ()
    movers: tuple[MovingObject, ...] = ()
    start: Start | None = None
    lateral_pass: PassLine | None = None
    source: str | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise SceneError(f"scene name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.floor, Floor):
            raise SceneError(f"floor must be a Floor, got {type(self.floor).__name__}")
        for attr, cls in (
            ("walls", Wall),
            ("boxes", Box),
            ("cylinders", Cylinder),
            ("reflectors", CornerReflector),
            ("movers", MovingObject),
        ):
            items = tuple(getattr(self, attr))
            for i, item in enumerate(items):
                if not isinstance(item, cls):
                    raise SceneError(f"{attr}[{i}] must be a {cls.__name__}, got {type(item).__name__}")
            _set(self, attr, items)
        n = sum(len(getattr(self, a)) for a in ("walls", "boxes", "cylinders", "reflectors", "movers"))
        if n > MAX_OBJECTS:
            raise SceneError(f"scene {self.name!r} has {n} objects, more than {MAX_OBJECTS} (MAX_OBJECTS)")

    # -- ids --
    @property
    def _counts(self) -> dict[ObjectKind, int]:
        return {
            ObjectKind.FLOOR: 1,
            ObjectKind.WALL: len(self.walls),
            ObjectKind.BOX: len(self.boxes),
            ObjectKind.CYLINDER: len(self.cylinders),
            ObjectKind.REFLECTOR: len(self.reflectors),
            ObjectKind.MOVER: len(self.movers),
        }

    @property
    def id_offsets(self) -> dict[ObjectKind, int]:
        """First object id of each kind (floor 0, then walls, boxes, cylinders, reflectors, movers)."""
        out, k = {}, 0
        for kind, n in self._counts.items():
            out[kind] = k
            k += n
        return out

    @property
    def n_objects(self) -> int:
        """Number of object ids (floor included)."""
        return sum(self._counts.values())

    def object_id(self, kind: ObjectKind | str, index: int = 0) -> int:
        """Id of ``kind[index]`` (e.g. ``object_id(ObjectKind.BOX, 2)``)."""
        kind = ObjectKind(kind)
        n = self._counts[kind]
        if not 0 <= index < n:
            raise IndexError(f"{kind.value}[{index}] does not exist (scene {self.name!r} has {n})")
        return self.id_offsets[kind] + index

    def object_label(self, object_id: int) -> str:
        """``"walls[3]"``-style label of an id; ``"nothing"`` for -1."""
        if object_id == -1:
            return "nothing"
        for kind, off in reversed(list(self.id_offsets.items())):
            if off <= object_id < off + self._counts[kind]:
                return "floor" if kind is ObjectKind.FLOOR else f"{kind.value}[{object_id - off}]"
        raise IndexError(f"object id {object_id} out of range 0..{self.n_objects - 1}")

    def object_kind(self, object_id_N: np.ndarray) -> np.ndarray:
        """Index into ``list(ObjectKind)`` of each id (-1 for -1), same shape."""
        ids = np.asarray(object_id_N)
        starts = np.array(list(self.id_offsets.values()))
        kind = np.searchsorted(starts, ids, side="right") - 1
        return np.where(ids < 0, -1, kind)

    # -- packed geometry (cached; the scene is immutable) --
    @cached_property
    def oriented_boxes(self) -> OrientedBoxes:
        """Walls then boxes as one :class:`OrientedBoxes`."""
        centers, rots, halves, mats = [], [], [], []
        for w in self.walls:
            centers.append(w.centroid_xyz)
            rots.append(_yaw_matrix(w.yaw_rad))
            halves.append(tuple(0.5 * s for s in w.size_xyz))
            mats.append(w.material)
        for b in self.boxes:
            centers.append(b.centroid_xyz)
            rots.append(_yaw_matrix(b.yaw_rad))
            halves.append(tuple(0.5 * s for s in b.size_xyz))
            mats.append(b.material)
        m = len(centers)
        off = self.id_offsets
        ids = np.concatenate(
            [off[ObjectKind.WALL] + np.arange(len(self.walls)), off[ObjectKind.BOX] + np.arange(len(self.boxes))]
        ).astype(np.int64)
        return OrientedBoxes(
            center_M3=np.array(centers, dtype=float).reshape(m, 3),
            R_WO_M33=np.array(rots, dtype=float).reshape(m, 3, 3),
            half_M3=np.array(halves, dtype=float).reshape(m, 3),
            object_id_M=ids,
            material_M=tuple(mats),
        )

    @cached_property
    def static_cylinders(self) -> VerticalCylinders:
        """The static cylinders packed as :class:`VerticalCylinders`."""
        cyl = self.cylinders
        k = len(cyl)
        return VerticalCylinders(
            center_K2=np.array([c.center_xy for c in cyl], dtype=float).reshape(k, 2),
            z0_K=np.array([c.z0_m for c in cyl], dtype=float),
            z1_K=np.array([c.z0_m + c.height_m for c in cyl], dtype=float),
            radius_K=np.array([c.radius_m for c in cyl], dtype=float),
            object_id_K=(self.id_offsets[ObjectKind.CYLINDER] + np.arange(k)).astype(np.int64),
            material_K=tuple(c.material for c in cyl),
        )

    def mover_cylinders(self, t_s: float) -> VerticalCylinders:
        """The moving objects at time ``t_s`` as :class:`VerticalCylinders`."""
        mv = self.movers
        k = len(mv)
        pos = np.array([m.position_at(t_s) for m in mv], dtype=float).reshape(k, 3)
        return VerticalCylinders(
            center_K2=pos[:, :2],
            z0_K=pos[:, 2],
            z1_K=pos[:, 2] + np.array([m.height_m for m in mv], dtype=float),
            radius_K=np.array([m.radius_m for m in mv], dtype=float),
            object_id_K=(self.id_offsets[ObjectKind.MOVER] + np.arange(k)).astype(np.int64),
            material_K=tuple(m.material for m in mv),
        )

    def cylinders_at(self, t_s: float) -> VerticalCylinders:
        """Static cylinders and movers at ``t_s`` together."""
        a, b = self.static_cylinders, self.mover_cylinders(t_s)
        return VerticalCylinders(
            center_K2=np.concatenate([a.center_K2, b.center_K2]),
            z0_K=np.concatenate([a.z0_K, b.z0_K]),
            z1_K=np.concatenate([a.z1_K, b.z1_K]),
            radius_K=np.concatenate([a.radius_K, b.radius_K]),
            object_id_K=np.concatenate([a.object_id_K, b.object_id_K]),
            material_K=a.material_K + b.material_K,
        )


# ---------------------------------------------------------------------------------------------
# YAML loader
# ---------------------------------------------------------------------------------------------

_SCENE_PACKAGE = "radar_emulator"
_SCENE_DIR = "scenes"

# Field kinds of the YAML schema.
_F, _V2, _V3, _STR, _MAT, _PATH, _MODE = "number", "vec2", "vec3", "string", "material", "path", "mode"

_SCHEMAS: dict[str, dict[str, tuple[str, bool]]] = {
    # entry -> key -> (kind, required)
    "floor": {"material": (_MAT, False), "z_m": (_F, False)},
    "walls": {
        "p0_xy": (_V2, True),
        "p1_xy": (_V2, True),
        "height_m": (_F, True),
        "z0_m": (_F, False),
        "material": (_MAT, False),
        "thickness_m": (_F, False),
    },
    "boxes": {
        "center_xyz": (_V3, True),
        "size_xyz": (_V3, True),
        "yaw_rad": (_F, False),
        "yaw_deg": (_F, False),
        "material": (_MAT, False),
    },
    "cylinders": {
        "center_xy": (_V2, True),
        "radius_m": (_F, True),
        "height_m": (_F, True),
        "z0_m": (_F, False),
        "material": (_MAT, False),
    },
    "reflectors": {
        "pos_xyz": (_V3, True),
        "edge_m": (_F, True),
        "yaw_rad": (_F, False),
        "yaw_deg": (_F, False),
        "elevation_rad": (_F, False),
        "elevation_deg": (_F, False),
    },
    "movers": {
        "name": (_STR, False),
        "waypoints_xy": (_PATH, True),
        "speed_m_s": (_F, True),
        "mode": (_MODE, False),
        "radius_m": (_F, False),
        "height_m": (_F, False),
        "z0_m": (_F, False),
        "material": (_MAT, False),
        "t0_s": (_F, False),
    },
    "start": {"position_xy": (_V2, True), "yaw_rad": (_F, False), "yaw_deg": (_F, False), "height_m": (_F, False)},
    "lateral_pass": {
        "start_xy": (_V2, True),
        "end_xy": (_V2, True),
        "height_m": (_F, False),
        "yaw_rad": (_F, False),
        "yaw_deg": (_F, False),
        "note": (_STR, False),
    },
    "materials.*": {"diffuse": (_F, True), "specular": (_F, True), "roughness_deg": (_F, True)},
}
_TOP_KEYS = (
    "name",
    "description",
    "materials",
    "floor",
    "walls",
    "boxes",
    "cylinders",
    "reflectors",
    "movers",
    "start",
    "lateral_pass",
)


def available_scenes() -> tuple[str, ...]:
    """Names of the packaged scenes (``lab``, ``arena``, ...)."""
    root = importlib.resources.files(_SCENE_PACKAGE) / _SCENE_DIR
    return tuple(sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml")))


def load_scene(path_or_name: str | Path) -> Scene:
    """Load a scene from a YAML file, or a packaged scene by name (``"lab"``, ``"arena"``).

    Parameters
    ----------
    path_or_name : a path to a ``.yaml`` file, or the name of a packaged scene.

    Raises
    ------
    SceneError
        File missing or not YAML, or an entry that is malformed; the message starts with the file
        name and the entry, e.g. ``"lab.yaml: walls[3]: zero-length wall: ..."``.
    """
    import yaml

    path = Path(path_or_name)
    try:
        is_file = path.is_file()
    except OSError as exc:  # a name too long for the file system, say
        raise SceneError(f"{str(path_or_name)[:80]}: cannot be a scene file ({exc.strerror or exc})") from None
    if is_file:
        text, label, source = _read_scene_text(path), path.name, str(path)
    else:
        name = str(path_or_name)
        res = importlib.resources.files(_SCENE_PACKAGE) / _SCENE_DIR / f"{name}.yaml"
        if "/" in name or "\\" in name or name.endswith((".yaml", ".yml")) or not res.is_file():
            raise SceneError(
                f"{path_or_name}: no such scene file and no packaged scene of that name "
                f"(packaged: {', '.join(available_scenes())})"
            )
        text, label, source = res.read_text(encoding="utf-8"), f"{name}.yaml", f"{_SCENE_PACKAGE}/{_SCENE_DIR}/{name}.yaml"
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SceneError(f"{label}: not valid YAML: {exc}") from None
    except RecursionError:
        raise SceneError(f"{label}: not valid YAML: nested too deeply") from None
    return parse_scene(data, label=label, source=source)


def _read_scene_text(path: Path) -> str:
    """The file's text, refusing one over `MAX_SCENE_FILE_BYTES` or not UTF-8."""
    try:
        size = path.stat().st_size
        if size > MAX_SCENE_FILE_BYTES:
            raise SceneError(f"{path.name}: {size} bytes, over the limit of {MAX_SCENE_FILE_BYTES} (MAX_SCENE_FILE_BYTES)")
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SceneError(f"{path.name}: byte {exc.start}: not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise SceneError(f"{path.name}: cannot read: {exc.strerror or exc}") from None


def _convert(label: str, entry: str, key: str, kind: str, value: Any, materials: Mapping[str, Material]) -> Any:
    where = f"{label}: {entry}.{key}"
    if kind == _F:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(f"{where}: expected a number, got {type(value).__name__} {_short(value)}")
        try:
            finite = math.isfinite(value)
        except OverflowError:  # an integer beyond float
            finite = False
        if not finite:
            raise SceneError(f"{where}: expected a finite number, got {_short(value)}")
        return float(value)
    if kind in (_V2, _V3):
        n = 2 if kind == _V2 else 3
        if not isinstance(value, list) or len(value) != n:
            raise SceneError(f"{where}: expected a list of {n} numbers, got {type(value).__name__} {_short(value)}")
        return tuple(_convert(label, entry, f"{key}[{i}]", _F, v, materials) for i, v in enumerate(value))
    if kind == _PATH:
        if not isinstance(value, list) or not value:
            raise SceneError(f"{where}: expected a list of [x, y] points, got {type(value).__name__} {_short(value)}")
        if len(value) > MAX_WAYPOINTS:
            raise SceneError(f"{where}: {len(value)} points, more than {MAX_WAYPOINTS} (MAX_WAYPOINTS)")
        return tuple(_convert(label, entry, f"{key}[{i}]", _V2, v, materials) for i, v in enumerate(value))
    if kind == _STR:
        if not isinstance(value, str):
            raise SceneError(f"{where}: expected a string, got {type(value).__name__} {_short(value)}")
        return value
    if kind == _MODE:
        try:
            return PathMode(value)
        except ValueError:
            raise SceneError(
                f"{where}: expected one of {', '.join(m.value for m in PathMode)}, got {_short(value)}"
            ) from None
    if kind == _MAT:
        if not isinstance(value, str):
            raise SceneError(f"{where}: expected a material name, got {type(value).__name__} {_short(value)}")
        try:
            return get_material(value, materials)
        except MaterialError as exc:
            raise SceneError(f"{where}: {exc}") from None
    raise AssertionError(kind)  # pragma: no cover - schema kinds are closed


def _short(value: Any, n: int = 80) -> str:
    """``repr(value)`` cut to ``n`` characters (a message quotes a value, not a whole file)."""
    try:
        text = repr(value)
    except ValueError:  # an int too long for repr
        text = f"<{type(value).__name__}>"
    return text if len(text) <= n else text[: n - 3] + "..."


def _entry_kwargs(
    label: str, entry: str, schema_name: str, raw: Any, materials: Mapping[str, Material]
) -> dict[str, Any]:
    schema = _SCHEMAS[schema_name]
    if not isinstance(raw, dict):
        raise SceneError(f"{label}: {entry}: expected a mapping of keys, got {type(raw).__name__} {_short(raw)}")
    for key in raw:
        if key not in schema:
            raise SceneError(
                f"{label}: {entry}: unknown key {_short(key)} in {entry} (allowed: {', '.join(schema)})"
            )
    for key, (_, required) in schema.items():
        if required and key not in raw:
            raise SceneError(f"{label}: {entry}: missing required key {key!r}")
    out = {key: _convert(label, entry, key, schema[key][0], value, materials) for key, value in raw.items()}
    for stem in ("yaw", "elevation"):
        if f"{stem}_deg" in out:
            if f"{stem}_rad" in out:
                raise SceneError(f"{label}: {entry}: give {stem}_rad or {stem}_deg, not both")
            out[f"{stem}_rad"] = math.radians(out.pop(f"{stem}_deg"))
    out.pop("note", None)
    return out


def _build(label: str, entry: str, cls: type, kwargs: dict[str, Any]) -> Any:
    try:
        return cls(**kwargs)
    except (SceneError, MaterialError) as exc:
        raise SceneError(f"{label}: {entry}: {exc}") from None


def _scene(label: str, **kwargs: Any) -> Scene:
    try:
        return Scene(**kwargs)
    except SceneError as exc:
        raise SceneError(f"{label}: {exc}") from None


def parse_scene(data: Any, *, label: str = "<scene>", source: str | None = None) -> Scene:
    """Build a :class:`Scene` from the parsed YAML mapping ``data`` (format: ``docs/scenes.md``).

    ``label`` (usually the file name) starts every error message.
    """
    if not isinstance(data, dict):
        raise SceneError(f"{label}: the top level must be a mapping, got {type(data).__name__}")
    for key in data:
        if key not in _TOP_KEYS:
            raise SceneError(f"{label}: unknown top-level key {_short(key)} (allowed: {', '.join(_TOP_KEYS)})")
    name = data.get("name", Path(label).stem)
    if not isinstance(name, str) or not name:
        raise SceneError(f"{label}: name: expected a non-empty string, got {_short(name)}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SceneError(f"{label}: description: expected a string, got {type(description).__name__}")

    materials: dict[str, Material] = {}
    raw_mats = data.get("materials") or {}
    if not isinstance(raw_mats, dict):
        raise SceneError(f"{label}: materials: expected a mapping name -> parameters")
    if len(raw_mats) > MAX_OBJECTS:
        raise SceneError(f"{label}: materials: {len(raw_mats)} entries, more than {MAX_OBJECTS} (MAX_OBJECTS)")
    for mname, raw in raw_mats.items():
        entry = f"materials.{str(mname)[:60]}"
        kw = _entry_kwargs(label, entry, "materials.*", raw, materials)
        materials[str(mname)] = _build(label, entry, Material, {"name": str(mname), **kw})

    floor = Floor()
    if data.get("floor") is not None:
        floor = _build(label, "floor", Floor, _entry_kwargs(label, "floor", "floor", data["floor"], materials))

    lists: dict[str, list[Any]] = {}
    classes = {"walls": Wall, "boxes": Box, "cylinders": Cylinder, "reflectors": CornerReflector, "movers": MovingObject}
    for key, cls in classes.items():
        raw_list = data.get(key) or []
        if not isinstance(raw_list, list):
            raise SceneError(f"{label}: {key}: expected a list of entries, got {type(raw_list).__name__}")
        if len(raw_list) > MAX_OBJECTS:
            raise SceneError(f"{label}: {key}: {len(raw_list)} entries, more than {MAX_OBJECTS} (MAX_OBJECTS)")
        items = []
        for i, raw in enumerate(raw_list):
            entry = f"{key}[{i}]"
            items.append(_build(label, entry, cls, _entry_kwargs(label, entry, key, raw, materials)))
        lists[key] = items

    start = None
    if data.get("start") is not None:
        start = _build(label, "start", Start, _entry_kwargs(label, "start", "start", data["start"], materials))
    lateral = None
    if data.get("lateral_pass") is not None:
        lateral = _build(
            label, "lateral_pass", PassLine, _entry_kwargs(label, "lateral_pass", "lateral_pass", data["lateral_pass"], materials)
        )
    return _scene(
        label,
        name=name,
        floor=floor,
        walls=tuple(lists["walls"]),
        boxes=tuple(lists["boxes"]),
        cylinders=tuple(lists["cylinders"]),
        reflectors=tuple(lists["reflectors"]),
        movers=tuple(lists["movers"]),
        start=start,
        lateral_pass=lateral,
        source=source,
        description=description,
    )

