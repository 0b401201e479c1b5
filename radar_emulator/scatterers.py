"""Scene surfaces as point scatterers, and the ones a radar sees from a given pose.

Every surface is cut into cells of about ``spacing_m`` x ``spacing_m``; each cell becomes one
point scatterer at a jittered position inside it, carrying the cell's area, the surface normal,
the material and a random phase. Static surfaces (walls, boxes, cylinders) and moving objects
(sampled relative to their centre) are sampled once, at construction, so a scatterer keeps its
position and phase from frame to frame -- the synthetic aperture integrates 0.5 s coherently.
The floor is infinite and is sampled lazily on a fixed world grid around the radar; each
floor cell's jitter and phase are a hash of (cell index, seed), so a cell yields the same
scatterer every time it is in view.

Backscatter model (``docs/scenes.md``): a scatterer of area ``A`` seen at incidence ``theta``

.. math::

    \\sigma = A \\left[ \\gamma \\cos\\theta
        + |\\Gamma|^2 \\frac{e^{-\\tan^2\\theta / 2 s^2}}{2 s^2 \\cos^4\\theta} \\right]

(constant-gamma diffuse term plus the geometric-optics / Kirchhoff specular lobe of a surface with
rms slope ``s``), and a trihedral corner reflector ``4 pi a^4 / (3 lambda^2)`` times its
aspect pattern. Scatterers are ranked by the received power ``sigma / R^4`` of the radar
equation; the ``max_count`` strongest that are in the field of view, within range, facing the
radar and not occluded are returned.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from radar_emulator.geometry import check_pose, occluded
from radar_emulator.materials import Material
from radar_emulator.scene import CornerReflector, ObjectKind, Scene, SceneError

__all__ = [
    "MAX_SURFACE_SCATTERERS",
    "Scatterers",
    "SceneScatterers",
    "backscatter_rcs_m2",
    "floor_cell_hash",
    "surface_sample_count",
]

_OCCLUSION_EPS_M = 2e-3
"""A candidate is visible when the first hit along its ray is at least its distance minus this [m]."""

_TILE_M = 0.5
"""Surfaces (and the floor grid) are grouped into tiles of about this size, culled as a whole first [m]."""

_MAX_FLOOR_CELLS = 4_000_000
"""Refuse floor footprints with more cells than this (max range far too large for the spacing)."""

MAX_SURFACE_SCATTERERS = 4_000_000
"""Most surface scatterers a scene may be sampled into (walls, boxes, cylinders and movers at
``spacing_m``), counted before any is drawn. Each takes about 100 bytes and sorting them into
tiles twice that, so this is under 1 GiB; the shipped scenes take 88,303 (lab) and 197,949
(arena) at the default 5 cm. Issue #20's 60 km wall would have been 1.4e8."""


# ---------------------------------------------------------------------------------------------
# result type
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Scatterers:
    """K point scatterers at one instant, world frame.

    Parameters
    ----------
    pos_W : (K, 3) float64 positions [m].
    vel_W : (K, 3) float64 velocities [m/s] (zero for static surfaces).
    amp : (K,) float64 amplitude ``sqrt(RCS)`` [m].
    phase_rad : (K,) float64 scattering phase, stable per scatterer across frames [rad].
    object_id : (K,) int64 id of the object each belongs to (:meth:`Scene.object_label`).
    """

    pos_W: np.ndarray
    vel_W: np.ndarray
    amp: np.ndarray
    phase_rad: np.ndarray
    object_id: np.ndarray

    def __post_init__(self) -> None:
        pos = np.asarray(self.pos_W, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"Scatterers.pos_W must have shape (K, 3), got {pos.shape}")
        k = pos.shape[0]
        vel = np.asarray(self.vel_W, dtype=np.float64)
        amp = np.asarray(self.amp, dtype=np.float64)
        phase = np.asarray(self.phase_rad, dtype=np.float64)
        oid = np.asarray(self.object_id)
        for name, arr, shape in (
            ("vel_W", vel, (k, 3)),
            ("amp", amp, (k,)),
            ("phase_rad", phase, (k,)),
            ("object_id", oid, (k,)),
        ):
            if arr.shape != shape:
                raise ValueError(f"Scatterers.{name} must have shape {shape} (K = {k} from pos_W), got {arr.shape}")
        if oid.size and not np.issubdtype(oid.dtype, np.integer):
            raise ValueError(f"Scatterers.object_id must be integers, got dtype {oid.dtype}")
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(phase))):
            raise ValueError("Scatterers contain NaN or inf positions, velocities or phases")
        if not np.all(np.isfinite(amp)) or np.any(amp < 0):
            raise ValueError("Scatterers.amp must be finite and >= 0")
        object.__setattr__(self, "pos_W", pos)
        object.__setattr__(self, "vel_W", vel)
        object.__setattr__(self, "amp", amp)
        object.__setattr__(self, "phase_rad", phase)
        object.__setattr__(self, "object_id", oid.astype(np.int64))

    def __len__(self) -> int:
        return self.pos_W.shape[0]

    @property
    def rcs_m2(self) -> np.ndarray:
        """(K,) radar cross-section ``amp**2`` [m^2]."""
        return self.amp**2

    @classmethod
    def empty(cls) -> Scatterers:
        """No scatterers."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64))

    def take(self, index: np.ndarray) -> Scatterers:
        """The subset ``index`` (integer indices or a boolean mask)."""
        return Scatterers(
            self.pos_W[index], self.vel_W[index], self.amp[index], self.phase_rad[index], self.object_id[index]
        )

    @staticmethod
    def concat(*parts: Scatterers) -> Scatterers:
        """All scatterers of ``parts`` in order."""
        if not parts:
            return Scatterers.empty()
        return Scatterers(
            np.concatenate([p.pos_W for p in parts]),
            np.concatenate([p.vel_W for p in parts]),
            np.concatenate([p.amp for p in parts]),
            np.concatenate([p.phase_rad for p in parts]),
            np.concatenate([p.object_id for p in parts]),
        )


# ---------------------------------------------------------------------------------------------
# physics
# ---------------------------------------------------------------------------------------------


def backscatter_rcs_m2(
    area_m2: np.ndarray, cos_inc: np.ndarray, diffuse: np.ndarray, specular: np.ndarray, rms_slope: np.ndarray
) -> np.ndarray:
    """Monostatic RCS of surface patches [m^2]; all arguments broadcast together.

    .. math::

        \\sigma = A \\left[ \\gamma \\cos\\theta
            + |\\Gamma|^2 \\frac{\\exp(-\\tan^2\\theta / 2 s^2)}{2 s^2 \\cos^4\\theta} \\right]

    The first term is the constant-gamma model of diffuse clutter (``sigma0 = gamma sin psi``
    with grazing angle ``psi = 90 deg - theta``); the second the geometric-optics (stationary-phase
    Kirchhoff) backscatter of a surface with Gaussian facet slopes of rms ``s``: only facets
    tilted by ``theta`` reflect back to the radar, and their density falls as a Gaussian in
    ``tan theta`` (Ulaby, Moore & Fung, vol. II, eq. 12.61). At normal incidence the specular
    term is ``|Gamma|^2 / (2 s^2)``, e.g. 11 for floor tiles (``|Gamma|^2 = 0.25``, ``s = tan 6 deg``),
    so a floor seen straight down gives a strong nadir return that fades within ~``s`` rad.

    Parameters
    ----------
    area_m2 : patch area [m^2].
    cos_inc : cosine of the incidence angle between the patch normal and the direction to the radar.
    diffuse, specular, rms_slope : material ``gamma``, ``|Gamma|^2`` and ``s``.
    """
    c = np.clip(cos_inc, 1e-6, 1.0)
    c2 = c * c
    tan2 = (1.0 - c2) / c2
    s2 = rms_slope * rms_slope
    spec = specular * np.exp(-tan2 / (2.0 * s2)) / (2.0 * s2 * c2 * c2)
    return area_m2 * (diffuse * c + spec)


_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser (Steele, Lea & Flood 2014) on uint64 arrays; wraps modulo 2^64."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def floor_cell_hash(i: np.ndarray, j: np.ndarray, seed: int, n_out: int = 3) -> np.ndarray:
    """Counter-based uniform draws in [0, 1) for floor cells ``(i, j)``: shape ``(n_out, *i.shape)``.

    The key packs the two 32-bit cell indices into one 64-bit counter, XORs the seed and chains
    SplitMix64; the same ``(i, j, seed)`` always gives the same numbers.
    """
    ii = (np.asarray(i, dtype=np.int64) & 0xFFFFFFFF).astype(np.uint64)
    jj = (np.asarray(j, dtype=np.int64) & 0xFFFFFFFF).astype(np.uint64)
    x = ((ii << np.uint64(32)) | jj) ^ np.uint64(seed & 0xFFFFFFFFFFFFFFFF)
    out = np.empty((n_out,) + ii.shape)
    for k in range(n_out):  # a handful of chained draws, not a loop over cells
        x = _splitmix64(x)
        out[k] = (x >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
    return out


# ---------------------------------------------------------------------------------------------
# sampling of surfaces
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Samples:
    """Surface samples: positions, normals, areas, material parameters, phases, ids (all length S)."""

    pos: np.ndarray
    nrm: np.ndarray
    area: np.ndarray
    diffuse: np.ndarray
    specular: np.ndarray
    slope: np.ndarray
    phase: np.ndarray
    oid: np.ndarray
    tile: np.ndarray
    """Key of the ~``_TILE_M`` square tile of its face that each sample lies in (for culling)."""

    @staticmethod
    def concat(parts: list[_Samples]) -> _Samples:
        if not parts:
            z = np.zeros(0)
            i0 = np.zeros(0, dtype=np.int64)
            return _Samples(np.zeros((0, 3)), np.zeros((0, 3)), z, z, z, z, z, i0, i0)
        return _Samples(*(np.concatenate([getattr(p, f) for p in parts]) for f in _Samples.__dataclass_fields__))

    def take(self, idx: np.ndarray) -> _Samples:
        return _Samples(*(getattr(self, f)[idx] for f in _Samples.__dataclass_fields__))


def _make(pos, nrm, area, material: Material, oid: int, tile, rng: np.random.Generator) -> _Samples:
    n = pos.shape[0]
    return _Samples(
        pos=pos,
        nrm=np.broadcast_to(nrm, (n, 3)).copy(),
        area=np.broadcast_to(area, (n,)).astype(float).copy(),
        diffuse=np.full(n, material.diffuse),
        specular=np.full(n, material.specular),
        slope=np.full(n, material.rms_slope),
        phase=rng.uniform(0.0, 2.0 * np.pi, n),
        oid=np.full(n, oid, dtype=np.int64),
        tile=np.broadcast_to(np.asarray(tile, dtype=np.int64), (n,)).copy(),
    )


def _grid_jitter(len_a: float, len_b: float, spacing: float, rng: np.random.Generator):
    """Stratified jittered points on an ``len_a x len_b`` rectangle: (u (P,), v (P,), cell area, tile key (P,))."""
    na = max(1, math.ceil(len_a / spacing - 1e-9))
    nb = max(1, math.ceil(len_b / spacing - 1e-9))
    ia, ib = np.meshgrid(np.arange(na), np.arange(nb), indexing="ij")
    u = (ia.ravel() + rng.uniform(size=na * nb)) * (len_a / na)
    v = (ib.ravel() + rng.uniform(size=na * nb)) * (len_b / nb)
    tile = (ia.ravel() * (len_a / na) // _TILE_M).astype(np.int64) * 65536 + (
        ib.ravel() * (len_b / nb) // _TILE_M
    ).astype(np.int64)
    return u, v, (len_a / na) * (len_b / nb), tile


def _sample_box(center, R_WO, half, material, oid, spacing, floor_z, rng) -> list[_Samples]:
    """Six faces of an oriented box; a bottom face lying on the floor is skipped (never seen)."""
    out = []
    for axis in range(3):
        ta, tb = [k for k in range(3) if k != axis]
        for sign in (-1.0, 1.0):
            face_z = center[2] + sign * half[2] if axis == 2 else None
            if axis == 2 and sign < 0 and face_z <= floor_z + 1e-6:
                continue
            u, v, cell, tile = _grid_jitter(2 * half[ta], 2 * half[tb], spacing, rng)
            local = np.zeros((u.size, 3))
            local[:, axis] = sign * half[axis]
            local[:, ta] = u - half[ta]
            local[:, tb] = v - half[tb]
            n_local = np.zeros(3)
            n_local[axis] = sign
            out.append(_make(center + local @ R_WO.T, R_WO @ n_local, cell, material, oid, tile, rng))
    return out


def _sample_cylinder(center_xy, z0, height, radius, material, oid, spacing, floor_z, rng) -> list[_Samples]:
    """Side, top and (when off the floor) bottom of a vertical cylinder, in world coordinates."""
    circ = 2 * math.pi * radius
    u, v, cell, tile = _grid_jitter(circ, height, spacing, rng)
    ang = u / radius
    radial = np.column_stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)])
    pos = np.column_stack([center_xy[0] + radius * radial[:, 0], center_xy[1] + radius * radial[:, 1], z0 + v])
    out = [_make(pos, radial, cell, material, oid, tile, rng)]
    caps = [(z0 + height, 1.0)] + ([(z0, -1.0)] if z0 > floor_z + 1e-6 else [])
    for z, sign in caps:
        u, v, cell, tile = _grid_jitter(2 * radius, 2 * radius, spacing, rng)
        x, y = u - radius, v - radius
        keep = x * x + y * y <= radius * radius
        if not np.any(keep):  # a very thin cylinder: one point at the axis carrying the whole disc
            x, y, keep, cell, tile = np.zeros(1), np.zeros(1), np.ones(1, bool), math.pi * radius**2, tile[:1]
        pos = np.column_stack([center_xy[0] + x[keep], center_xy[1] + y[keep], np.full(int(keep.sum()), z)])
        out.append(_make(pos, np.array([0.0, 0.0, sign]), cell, material, oid, tile[keep], rng))
    return out


def _grid_cells(len_a: float, len_b: float, spacing: float) -> int:
    """Cells :func:`_grid_jitter` makes on an ``len_a x len_b`` rectangle (same rounding)."""
    return max(1, math.ceil(len_a / spacing - 1e-9)) * max(1, math.ceil(len_b / spacing - 1e-9))


def surface_sample_count(scene: Scene, spacing_m: float) -> int:
    """Upper bound of the surface scatterers :class:`SceneScatterers` draws for ``scene`` at
    ``spacing_m`` (exact for boxes and cylinder sides; a cap counts its whole square grid), from
    the sizes alone, before any is drawn."""
    n = 0
    for half in scene.oriented_boxes.half_M3:
        a, b, c = (2.0 * float(h) for h in half)
        n += 2 * (_grid_cells(b, c, spacing_m) + _grid_cells(a, c, spacing_m) + _grid_cells(a, b, spacing_m))
    bodies = [(c.radius_m, c.height_m, 2) for c in scene.cylinders] + [(m.radius_m, m.height_m, 1) for m in scene.movers]
    for r, h, caps in bodies:
        n += _grid_cells(2 * math.pi * r, h, spacing_m) + caps * _grid_cells(2 * r, 2 * r, spacing_m)
    return n


# ---------------------------------------------------------------------------------------------
# tiles: groups of samples culled as a whole
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Tiles:
    """T tiles over samples sorted by tile: ``start``/``count`` into the samples, bounding sphere
    ``center`` (T, 3) / ``radius`` (T,), and ``normal`` (T, 3) for planar tiles (NaN otherwise)."""

    start: np.ndarray
    count: np.ndarray
    center: np.ndarray
    radius: np.ndarray
    normal: np.ndarray


def _build_tiles(samples: _Samples) -> tuple[_Samples, _Tiles]:
    """Sort samples by tile and summarise each tile."""
    if len(samples.area) == 0:
        z = np.zeros(0, dtype=np.int64)
        return samples, _Tiles(z, z, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))
    keys, inverse = np.unique(samples.tile, return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    samples = samples.take(order)
    inv = inverse[order]
    count = np.bincount(inv, minlength=len(keys))
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    center = np.add.reduceat(samples.pos, start, axis=0) / count[:, None]
    dist = np.linalg.norm(samples.pos - center[inv], axis=1)
    radius = np.maximum.reduceat(dist, start) + 1e-9
    nmean = np.add.reduceat(samples.nrm, start, axis=0) / count[:, None]
    spread = np.maximum.reduceat(np.linalg.norm(samples.nrm - nmean[inv], axis=1), start)
    normal = np.where((spread < 1e-9)[:, None], nmean, np.nan)
    return samples, _Tiles(start, count, center, radius, normal)


def _expand(start: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Concatenated ``arange(start[i], start[i] + count[i])`` without a Python loop."""
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.cumsum(count) - count
    return np.arange(total) - np.repeat(offsets - start, count)


def _spheres_in_view(
    center: np.ndarray,
    radius: np.ndarray,
    normal: np.ndarray,
    p: np.ndarray,
    R_WR: np.ndarray,
    max_range_m: float,
    az_h: float,
    el_h: float,
) -> np.ndarray:
    """Conservative test of bounding spheres against range, FOV and (planar tiles) facing: (T,) bool.

    A sphere of radius rho at distance D subtends ``delta = asin(rho / D)``; it may hold points in
    view when its centre's elevation is within ``el_h + delta`` and its azimuth within
    ``az_h + delta / cos(|el| + delta)``. A planar tile faces the radar iff ``n . (p - c) > 0``
    (constant over the plane).
    """
    dc = center - p
    dist = np.linalg.norm(dc, axis=1)
    ok = dist - radius <= max_range_m
    near = dist <= radius
    dist_safe = np.maximum(dist, 1e-12)
    delta = np.arcsin(np.clip(radius / dist_safe, 0.0, 1.0))
    u = (dc @ R_WR) / dist_safe[:, None]
    el = np.arcsin(np.clip(u[:, 2], -1.0, 1.0))
    az = np.arctan2(u[:, 1], u[:, 0])
    ok_el = np.abs(el) <= el_h + delta
    tilt = np.abs(el) + delta
    pole = tilt >= 0.5 * np.pi - 1e-6
    daz = delta / np.cos(np.minimum(tilt, 0.5 * np.pi - 1e-6))
    ok_az = pole | (np.abs(az) <= az_h + daz)
    planar = np.isfinite(normal[:, 0])
    facing = ~planar | (-np.einsum("ij,ij->i", np.nan_to_num(normal), dc) > 0.0)
    return ok & facing & (near | (ok_el & ok_az))


# ---------------------------------------------------------------------------------------------
# the sampler
# ---------------------------------------------------------------------------------------------


class SceneScatterers:
    """All scatterers of a scene, sampled once, and the visible subset for a radar pose.

    Parameters
    ----------
    scene : the scene.
    rng : draws the jitter and phase of every static and moving-object scatterer (once) and the
        seed of the floor hash.
    spacing_m : surface sampling pitch [m] (cells of ``spacing_m^2``).
    floor_spacing_m : pitch of the floor grid [m]; defaults to ``spacing_m``.

    Notes
    -----
    Static samples are grouped in tiles of about 0.5 m x 0.5 m per face; :meth:`visible` culls
    whole tiles by their bounding sphere before testing samples, and the floor is generated only
    in the fixed 0.5 m floor tiles that pass the same test.
    """

    def __init__(
        self,
        scene: Scene,
        rng: np.random.Generator,
        spacing_m: float = 0.05,
        *,
        floor_spacing_m: float | None = None,
    ) -> None:
        if not isinstance(scene, Scene):
            raise TypeError(f"scene must be a Scene, got {type(scene).__name__}")
        if not (math.isfinite(spacing_m) and spacing_m > 0):
            raise ValueError(f"spacing_m must be finite and > 0, got {spacing_m!r}")
        floor_spacing_m = spacing_m if floor_spacing_m is None else floor_spacing_m
        if not (math.isfinite(floor_spacing_m) and floor_spacing_m > 0):
            raise ValueError(f"floor_spacing_m must be finite and > 0, got {floor_spacing_m!r}")
        self.scene = scene
        self.spacing_m = float(spacing_m)
        self.floor_spacing_m = float(floor_spacing_m)
        fz = scene.floor.z_m

        n_samples = surface_sample_count(scene, self.spacing_m)
        if n_samples > MAX_SURFACE_SCATTERERS:
            raise SceneError(
                f"{scene.source or scene.name}: {n_samples} surface scatterers at a {self.spacing_m:g} m pitch, over "
                f"the limit of {MAX_SURFACE_SCATTERERS} (MAX_SURFACE_SCATTERERS): smaller surfaces or a coarser spacing_m"
            )

        parts: list[_Samples] = []
        boxes = scene.oriented_boxes
        for m in range(len(boxes)):  # loop over primitives (once), vectorised over their cells
            parts += _sample_box(
                boxes.center_M3[m], boxes.R_WO_M33[m], boxes.half_M3[m], boxes.material_M[m],
                int(boxes.object_id_M[m]), self.spacing_m, fz, rng,
            )
        off = scene.id_offsets
        for k, c in enumerate(scene.cylinders):
            parts += _sample_cylinder(
                c.center_xy, c.z0_m, c.height_m, c.radius_m, c.material, off[ObjectKind.CYLINDER] + k,
                self.spacing_m, fz, rng,
            )
        # tile keys unique over faces: face index in the high bits
        parts = [dataclasses.replace(q, tile=q.tile + (i << 32)) for i, q in enumerate(parts)]
        self._static, self._tiles = _build_tiles(_Samples.concat(parts))

        mparts: list[_Samples] = []
        owner: list[np.ndarray] = []
        for k, mv in enumerate(scene.movers):  # relative to the base centre, so stable per object
            q = _Samples.concat(
                _sample_cylinder((0.0, 0.0), 0.0, mv.height_m, mv.radius_m, mv.material,
                                 off[ObjectKind.MOVER] + k, self.spacing_m, -np.inf, rng)[:2]
            )
            mparts.append(q)
            owner.append(np.full(len(q.area), k))
        self._movers = _Samples.concat(mparts)
        self._mover_owner = np.concatenate(owner) if owner else np.zeros(0, dtype=int)

        refl = scene.reflectors
        self._refl_pos = np.array([r.pos_xyz for r in refl], dtype=float).reshape(len(refl), 3)
        self._refl_axis = np.array([r.axis_W for r in refl], dtype=float).reshape(len(refl), 3)
        self._refl_phase = rng.uniform(0.0, 2.0 * np.pi, len(refl))
        self._refl_id = (off[ObjectKind.REFLECTOR] + np.arange(len(refl))).astype(np.int64)

        self.floor_seed = int(rng.integers(0, 2**63 - 1))
        self._floor_tile_cells = max(1, round(_TILE_M / self.floor_spacing_m))
        # Indoors the floor is only generated inside the walls' bounding box (plus a margin).
        if len(scene.walls):
            corners = np.array([w.p0_xy for w in scene.walls] + [w.p1_xy for w in scene.walls])
            pad = max(w.thickness_m for w in scene.walls) + self.floor_spacing_m
            self._floor_bounds = (corners.min(axis=0) - pad, corners.max(axis=0) + pad)
        else:
            self._floor_bounds = None

    @property
    def n_static(self) -> int:
        """Number of pre-sampled static surface scatterers."""
        return len(self._static.area)

    # -- floor -----------------------------------------------------------------------------

    def floor_scatterers(self, ii: np.ndarray, jj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scatterers of floor cells ``(ii, jj)`` (index ``floor(xy / floor_spacing_m)``).

        Returns ``(pos_W (P, 3), phase_rad (P,))``: position jittered uniformly in the cell and
        phase uniform in [0, 2 pi), both functions of (cell index, :attr:`floor_seed`) only.
        """
        g = self.floor_spacing_m
        ii, jj = np.asarray(ii, dtype=np.int64), np.asarray(jj, dtype=np.int64)
        u = floor_cell_hash(ii, jj, self.floor_seed, 3)
        pos = np.stack([(ii + u[0]) * g, (jj + u[1]) * g, np.full(ii.shape, self.scene.floor.z_m)], axis=-1)
        return pos, 2.0 * np.pi * u[2]

    def _floor_candidates(self, p: np.ndarray, R_WR: np.ndarray, max_range_m: float, az_h: float, el_h: float):
        """Floor scatterers in the floor tiles that may be in view: (pos (P, 3), phase (P,))."""
        h = p[2] - self.scene.floor.z_m
        if h <= 0 or h >= max_range_m:
            return np.zeros((0, 3)), np.zeros(0)
        rh = math.sqrt(max_range_m**2 - h * h)
        g = self.floor_spacing_m
        nt = self._floor_tile_cells
        tg = nt * g
        lo, hi = p[:2] - rh, p[:2] + rh
        if self._floor_bounds is not None:
            lo, hi = np.maximum(lo, self._floor_bounds[0]), np.minimum(hi, self._floor_bounds[1])
        if np.any(hi < lo):
            return np.zeros((0, 3)), np.zeros(0)
        I0, J0 = np.floor(lo / tg).astype(np.int64)
        I1, J1 = np.floor(hi / tg).astype(np.int64)
        nI, nJ = I1 - I0 + 1, J1 - J0 + 1
        if nI * nJ * nt * nt > _MAX_FLOOR_CELLS:
            raise ValueError(
                f"floor footprint of {nI * nt} x {nJ * nt} cells at {g} m exceeds {_MAX_FLOOR_CELLS} cells: "
                "reduce max_range_m or raise floor_spacing_m"
            )
        I = np.repeat(np.arange(I0, I1 + 1), nJ)
        J = np.tile(np.arange(J0, J1 + 1), nI)
        centers = np.column_stack([(I + 0.5) * tg, (J + 0.5) * tg, np.full(I.shape, self.scene.floor.z_m)])
        normal = np.broadcast_to(np.array([0.0, 0.0, 1.0]), centers.shape)
        keep = _spheres_in_view(
            centers, np.full(len(I), tg * math.sqrt(0.5)), normal, p, R_WR, max_range_m, az_h, el_h
        )
        I, J = I[keep], J[keep]
        a = np.arange(nt)
        ii = (I[:, None, None] * nt + a[None, :, None] + 0 * a[None, None, :]).ravel()
        jj = (J[:, None, None] * nt + 0 * a[None, :, None] + a[None, None, :]).ravel()
        return self.floor_scatterers(ii, jj)

    # -- visibility ------------------------------------------------------------------------

    def visible(
        self,
        radar_pos_W: np.ndarray,
        R_WR: np.ndarray,
        t_s: float,
        *,
        wavelength_m: float,
        max_range_m: float,
        az_half_fov_rad: float,
        el_half_fov_rad: float,
        max_count: int = 2000,
    ) -> Scatterers:
        """The ``max_count`` strongest scatterers a radar at this pose receives at ``t_s``.

        Parameters
        ----------
        radar_pos_W : (3,) radar phase centre in world [m]; rejected below the floor, inside or
            within 1 cm of a solid (:func:`~radar_emulator.geometry.check_pose`).
        R_WR : (3, 3) rotation radar -> world (radar x boresight, y left, z up).
        t_s : scene time [s] (moving objects, occlusion by them).
        wavelength_m : carrier wavelength [m] (corner-reflector RCS).
        max_range_m : farthest scatterer kept [m].
        az_half_fov_rad, el_half_fov_rad : half field of view [rad]; a direction ``u_R`` is in view
            when ``|atan2(u_y, u_x)| <= az_half`` and ``|asin(u_z)| <= el_half``.
        max_count : at most this many scatterers are returned.

        Returns
        -------
        Scatterers
            Ordered by decreasing received power ``sigma / R^4``; static and floor scatterers have
            zero velocity, moving-object scatterers their object's velocity at ``t_s``.

        Notes
        -----
        A candidate is kept when in the FOV and range, facing the radar (``n . u_to_radar > 0``)
        and not occluded: no surface cuts the segment from the radar to it before its distance
        minus 2 mm. Occlusion is tested in order of decreasing power, in chunks, until
        ``max_count`` visible ones are found, so the cost scales with ``max_count``, not with the
        number of candidates.
        """
        p = np.asarray(radar_pos_W, dtype=float)
        R = np.asarray(R_WR, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"radar_pos_W must be a finite (3,) vector, got shape {p.shape}")
        if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError(f"R_WR must be a (3, 3) rotation matrix, got {R!r}")
        for name, val in (("wavelength_m", wavelength_m), ("max_range_m", max_range_m)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be finite and > 0, got {val!r}")
        if not (0 < az_half_fov_rad <= math.pi and 0 < el_half_fov_rad <= math.pi / 2):
            raise ValueError(
                f"half FOVs must be in (0, pi] (az) and (0, pi/2] (el), got {az_half_fov_rad}, {el_half_fov_rad}"
            )
        if max_count < 1:
            raise ValueError(f"max_count must be >= 1, got {max_count}")
        check_pose(self.scene, p, what="radar", t_s=t_s)
        cos_az, sin_el = math.cos(az_half_fov_rad), math.sin(el_half_fov_rad)

        def in_view(pos: np.ndarray, nrm: np.ndarray | None):
            """Indices, range and cos(incidence) of the candidates in range, FOV and facing the radar."""
            v = pos - p
            r = np.sqrt(np.einsum("ij,ij->i", v, v))
            u_R = (v @ R) / np.maximum(r, 1e-12)[:, None]
            ok = (r <= max_range_m) & (r > 1e-6) & (np.abs(u_R[:, 2]) <= sin_el)
            # |az| <= az_half  <=>  u_x >= cos(az_half) |u_xy|
            ok &= u_R[:, 0] >= cos_az * np.hypot(u_R[:, 0], u_R[:, 1]) - 1e-12
            cos_inc = None
            if nrm is not None:
                cos_inc = -np.einsum("ij,ij->i", nrm, v) / np.maximum(r, 1e-12)
                ok &= cos_inc > 0
                cos_inc = cos_inc[ok]
            idx = np.nonzero(ok)[0]
            return idx, r[idx], cos_inc

        cols: dict[str, list[np.ndarray]] = {k: [] for k in ("pos", "vel", "rcs", "r", "phase", "id")}

        def add(pos, vel, rcs, r, phase, oid) -> None:
            for key, val in zip(cols, (pos, vel, rcs, r, phase, oid)):
                cols[key].append(val)

        # static surfaces: whole tiles first, then their samples
        tl = self._tiles
        t_keep = _spheres_in_view(tl.center, tl.radius, tl.normal, p, R, max_range_m, az_half_fov_rad, el_half_fov_rad)
        cand = _expand(tl.start[t_keep], tl.count[t_keep])
        st = self._static
        i_s, r_s, c_s = in_view(st.pos[cand], st.nrm[cand])
        i_s = cand[i_s]
        add(st.pos[i_s], np.zeros((len(i_s), 3)),
            backscatter_rcs_m2(st.area[i_s], c_s, st.diffuse[i_s], st.specular[i_s], st.slope[i_s]),
            r_s, st.phase[i_s], st.oid[i_s])

        # floor
        fpos, fph = self._floor_candidates(p, R, max_range_m, az_half_fov_rad, el_half_fov_rad)
        i_f, r_f, c_f = in_view(fpos, np.broadcast_to(np.array([0.0, 0.0, 1.0]), fpos.shape))
        fm = self.scene.floor.material
        add(fpos[i_f], np.zeros((len(i_f), 3)),
            backscatter_rcs_m2(self.floor_spacing_m**2, c_f, fm.diffuse, fm.specular, fm.rms_slope),
            r_f, fph[i_f], np.zeros(len(i_f), dtype=np.int64))

        # moving objects at t_s
        mv = self._movers
        if len(mv.area):
            base = np.array([m.position_at(t_s) for m in self.scene.movers]).reshape(-1, 3)
            vel = np.array([m.velocity_at(t_s) for m in self.scene.movers]).reshape(-1, 3)
            mpos = mv.pos + base[self._mover_owner]
            i_m, r_m, c_m = in_view(mpos, mv.nrm)
            add(mpos[i_m], vel[self._mover_owner[i_m]],
                backscatter_rcs_m2(mv.area[i_m], c_m, mv.diffuse[i_m], mv.specular[i_m], mv.slope[i_m]),
                r_m, mv.phase[i_m], mv.oid[i_m])

        # corner reflectors: peak RCS at this wavelength times the aspect pattern
        if len(self._refl_pos):
            i_r, r_r, _ = in_view(self._refl_pos, None)
            to_radar = (p - self._refl_pos[i_r]) / r_r[:, None]
            cos_off = np.einsum("ij,ij->i", self._refl_axis[i_r], to_radar)
            peak = np.array([self.scene.reflectors[k].rcs_m2(wavelength_m) for k in i_r])
            rcs_r = peak * CornerReflector.pattern_of(cos_off)
            k = rcs_r > 0
            add(self._refl_pos[i_r][k], np.zeros((int(k.sum()), 3)), rcs_r[k], r_r[k],
                self._refl_phase[i_r][k], self._refl_id[i_r][k])

        pos = np.concatenate(cols["pos"])
        rcs = np.concatenate(cols["rcs"])
        rng_m = np.concatenate(cols["r"])
        n = len(rcs)
        if n == 0:
            return Scatterers.empty()
        power = rcs / rng_m**4

        # occlusion in order of decreasing power, chunk by chunk
        n_head = min(n, 3 * max_count)
        head = np.argpartition(-power, n_head - 1)[:n_head] if n_head < n else np.arange(n)
        order = head[np.argsort(-power[head], kind="stable")]
        kept: list[np.ndarray] = []
        n_kept, start, chunk = 0, 0, min(n, max(256, int(1.25 * max_count)))
        while n_kept < max_count and start < n:
            if start >= len(order):  # the head is exhausted: order the rest
                rest = np.setdiff1d(np.arange(n), order, assume_unique=True)
                order = np.concatenate([order, rest[np.argsort(-power[rest], kind="stable")]])
            idx = order[start : start + chunk]
            vis = ~occluded(self.scene, p, pos[idx], t_s=t_s, eps_m=_OCCLUSION_EPS_M)
            kept.append(idx[vis])
            n_kept += int(vis.sum())
            start += len(idx)
            chunk = max(256, 2 * (max_count - n_kept))
        sel = np.concatenate(kept)[:max_count]

        return Scatterers(
            pos_W=pos[sel],
            vel_W=np.concatenate(cols["vel"])[sel],
            amp=np.sqrt(rcs[sel]),
            phase_rad=np.concatenate(cols["phase"])[sel],
            object_id=np.concatenate(cols["id"])[sel],
        )
