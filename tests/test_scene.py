"""Scene model, YAML loader and geometry (ray casting, solids, pose checks)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from radar_emulator.geometry import check_pose, inside_solid, nearest_solid, occluded, ray_cast
from radar_emulator.materials import BUILTIN_MATERIALS, Material, MaterialError, get_material
from radar_emulator.scene import (
    Box,
    CornerReflector,
    Cylinder,
    Floor,
    MovingObject,
    ObjectKind,
    PathMode,
    Scene,
    SceneError,
    Wall,
    available_scenes,
    load_scene,
)

TIGHT = 1e-9  # analytic intersections are exact up to float rounding


@pytest.fixture
def make_scene():
    """Factory: ``make_scene(walls=..., boxes=...)`` with a concrete floor at z = 0."""

    def make(**kw) -> Scene:
        kw.setdefault("name", "test")
        return Scene(**kw)

    return make


# ---------------------------------------------------------------------------------------------
# loader
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["lab", "arena"])
def test_shipped_scenes_load_and_leave_room_for_the_vehicle(name: str) -> None:
    scene = load_scene(name)
    assert scene.name == name and scene.source and scene.source.endswith(f"{name}.yaml")
    assert len(scene.walls) >= 4 and len(scene.boxes) >= 3 and len(scene.cylinders) >= 2
    assert len(scene.reflectors) >= 1
    assert scene.start is not None and scene.lateral_pass is not None
    # take-off column above the start and the whole pass line are clear (>= 1 cm from solids)
    x0, y0 = scene.start.position_xy
    check_pose(scene, np.column_stack([np.full(20, x0), np.full(20, y0), np.linspace(0.05, 2.5, 20)]))
    lp = scene.lateral_pass
    line = np.linspace(lp.start_xy, lp.end_xy, 30)
    for t in (0.0, 1.3, 2.9):
        check_pose(scene, np.column_stack([line, np.full(30, lp.height_m)]), t_s=t)
    # a wall or clutter 2-5 m ahead (+x) of the middle of the pass line
    mid = np.array([*(0.5 * (np.array(lp.start_xy) + lp.end_xy)), lp.height_m])
    hit = ray_cast(scene, mid, [[math.cos(lp.yaw_rad), math.sin(lp.yaw_rad), 0.0]])
    assert 2.0 <= hit.distance_m[0] <= 5.0
    # corner reflectors are in free space
    check_pose(scene, np.array([r.pos_xyz for r in scene.reflectors]), what="reflector", margin_m=0.0)
    assert set(available_scenes()) >= {"lab", "arena"}


def _write(tmp_path: Path, text: str, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


WALLS4 = """
walls:
  - {p0_xy: [0, 0], p1_xy: [4, 0], height_m: 3}
  - {p0_xy: [4, 0], p1_xy: [4, 4], height_m: 3}
  - {p0_xy: [4, 4], p1_xy: [0, 4], height_m: 3}
  - {p0_xy: [1, 1], p1_xy: [1, 1], height_m: 3}
"""


@pytest.mark.parametrize(
    "text, fragments",
    [
        (WALLS4, ["myroom.yaml", "walls[3]", "zero-length wall"]),
        (
            "boxes:\n  - {center_xyz: [1, 1, 0], size_xyz: [1, 1, 1]}\n"
            "  - {center_xyz: [2, 1, 0], size_xyz: [1, 1, 1], colour: red}\n",
            ["myroom.yaml", "boxes[1]", "unknown key 'colour'"],
        ),
        ("walls:\n  - {p0_xy: [0, 0], p1_xy: [4, 0], height_m: tall}\n", ["myroom.yaml", "walls[0].height_m", "number"]),
        ("walls:\n  - {p0_xy: [0, 0], p1_xy: 4, height_m: 3}\n", ["walls[0].p1_xy", "list of 2"]),
        ("boxes:\n  - {center_xyz: [1, 1, 0], size_xyz: [1, -1, 1]}\n", ["boxes[0]", "size_xyz[1]", "> 0"]),
        ("cylinders:\n  - {center_xy: [1, .nan], radius_m: 0.1, height_m: 1}\n", ["cylinders[0]", "finite"]),
        ("cylinders:\n  - {center_xy: [1, 1], radius_m: 0.1}\n", ["cylinders[0]", "missing required key 'height_m'"]),
        ("boxes:\n  - {center_xyz: [1, 1, 0], size_xyz: [1, 1, 1], material: cheese}\n", ["boxes[0].material", "cheese", "concrete"]),
        ("ceiling: {z_m: 3}\n", ["myroom.yaml", "unknown top-level key 'ceiling'"]),
        ("movers:\n  - {waypoints_xy: [[0, 0], [1, 0]], speed_m_s: 1, mode: bounce}\n", ["movers[0].mode", "ping_pong"]),
        ("walls: [\n", ["myroom.yaml", "not valid YAML"]),
        ("boxes:\n  - {center_xyz: [1, 1, 0], size_xyz: [1, 1, 1], yaw_rad: 0, yaw_deg: 3}\n", ["boxes[0]", "not both"]),
        ("materials:\n  goo: {diffuse: 0.1, specular: 2.0, roughness_deg: 5}\n", ["materials.goo", "specular"]),
        ("walls:\n  - {p0_xy: [0, 0], p1_xy: [true, 0], height_m: 3}\n", ["walls[0].p1_xy[0]", "number"]),
    ],
)
def test_loader_errors_name_file_and_entry(tmp_path: Path, text: str, fragments: list[str]) -> None:
    path = _write(tmp_path, text, "myroom.yaml")
    with pytest.raises(SceneError) as err:
        load_scene(path)
    for frag in fragments:
        assert frag in str(err.value), (frag, str(err.value))


def test_loader_unknown_scene_name_lists_packaged() -> None:
    with pytest.raises(SceneError, match="packaged: .*lab"):
        load_scene("no_such_scene")


def test_loader_builds_all_primitives_and_custom_materials(tmp_path: Path) -> None:
    text = """
name: mini
materials:
  foil: {diffuse: 0.0, specular: 1.0, roughness_deg: 1.0}
floor: {material: carpet, z_m: 0.1}
walls: [{p0_xy: [0, -1], p1_xy: [0, 1], height_m: 2, material: foil}]
boxes: [{center_xyz: [2, 0, 0.1], size_xyz: [1, 2, 0.5], yaw_deg: 90}]
cylinders: [{center_xy: [3, 3], radius_m: 0.2, height_m: 1}]
reflectors: [{pos_xyz: [1, 1, 1], edge_m: 0.05, elevation_deg: 30}]
movers: [{waypoints_xy: [[0, 3], [2, 3], [2, 5]], speed_m_s: 0.5, mode: loop}]
start: {position_xy: [1, 0], yaw_deg: 90}
"""
    scene = load_scene(_write(tmp_path, text, "mini.yaml"))
    assert scene.floor.material.name == "carpet" and scene.floor.z_m == 0.1
    assert scene.walls[0].material == Material("foil", 0.0, 1.0, 1.0)
    assert scene.boxes[0].yaw_rad == pytest.approx(math.pi / 2)
    assert scene.reflectors[0].elevation_rad == pytest.approx(math.pi / 6)
    assert scene.movers[0].mode is PathMode.LOOP and scene.movers[0].material.name == "human"
    assert scene.start.yaw_rad == pytest.approx(math.pi / 2)
    assert scene.n_objects == 6
    labels = [scene.object_label(i) for i in range(scene.n_objects)]
    assert labels == ["floor", "walls[0]", "boxes[0]", "cylinders[0]", "reflectors[0]", "movers[0]"]
    assert scene.object_id(ObjectKind.MOVER, 0) == 5
    assert list(scene.object_kind(np.array([-1, 0, 2, 5]))) == [-1, 0, 2, 5]


def test_primitives_validate_in_code() -> None:
    with pytest.raises(SceneError, match="zero-length"):
        Wall((1, 1), (1, 1), 3.0)
    with pytest.raises(SceneError, match="radius_m"):
        Cylinder((0, 0), -0.1, 1.0)
    with pytest.raises(SceneError, match="finite"):
        Box((0, 0, float("nan")), (1, 1, 1))
    with pytest.raises(SceneError, match="walls\\[0\\] must be a Wall"):
        Scene("x", walls=(Box((0, 0, 0), (1, 1, 1)),))
    with pytest.raises(MaterialError, match="specular"):
        Material("bad", 0.1, 1.5, 5.0)
    with pytest.raises(MaterialError, match="unknown material"):
        get_material("unobtainium")
    for name in ("concrete", "drywall", "wood", "metal", "glass", "plastic", "fabric", "human", "floor_tiles", "carpet"):
        assert BUILTIN_MATERIALS[name].name == name


def test_corner_reflector_rcs_formula() -> None:
    cr = CornerReflector((0, 0, 1), edge_m=0.1)
    lam = 299_792_458.0 / 77e9
    # 4 pi a^4 / (3 lambda^2): 27.6 m^2 (14.4 dBsm) for a 10 cm trihedral at 77 GHz
    assert cr.rcs_m2(lam) == pytest.approx(4 * math.pi * 0.1**4 / (3 * lam**2), rel=1e-12)
    assert cr.rcs_m2(lam) == pytest.approx(27.6, abs=0.1)
    assert cr.rcs_m2(2 * lam) == pytest.approx(cr.rcs_m2(lam) / 4)
    assert cr.pattern(np.cos(np.radians([0.0, 20.0, 95.0]))) == pytest.approx([1.0, 0.5, 0.0])


def test_mover_paths_are_vectorised_and_consistent() -> None:
    wp = ((0.0, 0.0), (3.0, 0.0), (3.0, 4.0))
    pp = MovingObject(wp, 1.0, mode=PathMode.PING_PONG)
    t = np.array([0.0, 1.0, 5.0, 7.0, 9.0, 14.0, 15.0])
    pos = pp.position_at(t)
    assert pos.shape == (7, 3)
    np.testing.assert_allclose(pos[:, :2], [[0, 0], [1, 0], [3, 2], [3, 4], [3, 2], [0, 0], [1, 0]], atol=TIGHT)
    # velocity is the derivative of position (central differences away from corners)
    tt = np.array([[0.5, 4.5, 8.5, 13.2]])
    fd = (pp.position_at(tt + 1e-6) - pp.position_at(tt - 1e-6)) / 2e-6
    np.testing.assert_allclose(pp.velocity_at(tt), fd, atol=1e-6)
    assert pp.velocity_at(tt).shape == (1, 4, 3)
    loop = MovingObject(wp, 2.0, mode=PathMode.LOOP)  # perimeter 3 + 4 + 5 = 12 m
    np.testing.assert_allclose(
        loop.position_at([0.0, 6.0, 9.0, 10.5]), [[0, 0, 0], [0, 0, 0], [3, 3, 0], [1.8, 2.4, 0]], atol=TIGHT
    )
    once = MovingObject(wp, 1.0, mode=PathMode.ONCE, t0_s=2.0)
    np.testing.assert_allclose(once.position_at([0.0, 30.0])[:, :2], [[0, 0], [3, 4]], atol=TIGHT)
    np.testing.assert_allclose(once.velocity_at([1.0, 30.0]), 0.0)
    np.testing.assert_allclose(np.linalg.norm(once.velocity_at(3.0)), 1.0)


# ---------------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------------


def test_ray_cast_each_primitive_at_analytic_distance(make_scene) -> None:
    yaw = math.radians(30)
    scene = make_scene(
        walls=(Wall((5, -2), (5, 2), 3.0, thickness_m=0.2),),
        boxes=(Box((0, 4, 0), (1.0, 2.0, 1.0), yaw_rad=yaw),),
        cylinders=(Cylinder((-3, 0), 0.5, 2.0),),
        movers=(MovingObject(((0, -5), (0, -1)), 1.0, radius_m=0.25),),
    )
    o = np.array([0.0, 0.0, 1.5])
    face_dir = np.array([-math.sin(yaw), math.cos(yaw), 0.0])  # box's local +y axis
    box_c = np.array([0.0, 4.0, 0.5])
    origin_box = box_c - 3.0 * face_dir
    dirs = {
        "wall": ([1, 0, 0], o, 4.9, [-1, 0, 0], 1),
        "floor": ([0, 0, -1], o, 1.5, [0, 0, 1], 0),
        "floor_oblique": ([1, 0, -1], o, 1.5 * math.sqrt(2), [0, 0, 1], 0),
        "cylinder_side": ([-1, 0, 0], o, 2.5, [1, 0, 0], 3),
        "cylinder_top": ([0, 0, -1], np.array([-3.2, 0.1, 4.0]), 2.0, [0, 0, 1], 3),
        "box_face": (face_dir, origin_box, 2.0, -face_dir, 2),
        "box_top": ([0, 0, -1], box_c + [0, 0, 3], 2.5, [0, 0, 1], 2),
        "sky": ([0, 0, 1], o, np.inf, [0, 0, 0], -1),
    }
    origins = np.array([v[1] for v in dirs.values()], dtype=float)
    d = np.array([v[0] for v in dirs.values()], dtype=float)
    hits = ray_cast(scene, origins, d)
    for k, (name, (_, _, dist, normal, oid)) in enumerate(dirs.items()):
        assert hits.distance_m[k] == pytest.approx(dist, abs=TIGHT), name
        np.testing.assert_allclose(hits.normal_W[k], normal, atol=TIGHT, err_msg=name)
        assert hits.object_id[k] == oid, name
    # the mover is a cylinder at its position at t_s: at t = 2 s its centre is at (0, -3)
    for t, expect in ((0.0, 5.0 - 0.25), (2.0, 3.0 - 0.25)):
        h = ray_cast(scene, o, [[0, -1, 0]], t_s=t)
        assert h.distance_m[0] == pytest.approx(expect, abs=TIGHT) and h.object_id[0] == 4
    # max range turns far hits into misses
    h = ray_cast(scene, o, [[1, 0, 0]], max_range_m=4.0)
    assert h.object_id[0] == -1 and np.isinf(h.distance_m[0])


def test_ray_cast_random_rays_land_on_surfaces_and_cross_nothing_before(make_scene) -> None:
    """Oracle: the hit point has signed distance 0 to the solids (or lies on the floor), and
    points along the ray before it are outside every solid and above the floor."""
    scene = load_scene("lab")
    rng = np.random.default_rng(3)
    n = 400
    o = np.column_stack([rng.uniform(-1, 1.5, n), rng.uniform(-2, 2, n), rng.uniform(0.3, 2.5, n)])
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    h = ray_cast(scene, o, d, t_s=0.7)
    ok = h.hit
    assert ok.mean() > 0.6  # no ceiling: upward rays escape
    p = o[ok] + d[ok] * h.distance_m[ok, None]
    sdf, _ = nearest_solid(scene, p, t_s=0.7)
    on_floor = h.object_id[ok] == 0
    assert np.all(np.abs(p[on_floor, 2]) < 1e-9)
    assert np.all(np.abs(sdf[~on_floor]) < 1e-9)
    for frac in (0.3, 0.7, 0.98):
        q = o[ok] + d[ok] * (frac * h.distance_m[ok, None])
        assert not np.any(inside_solid(scene, q, t_s=0.7)) and np.all(q[:, 2] > 0)
    # normals are unit and face the ray
    assert np.allclose(np.linalg.norm(h.normal_W[ok], axis=1), 1.0)
    assert np.all(np.einsum("ij,ij->i", h.normal_W[ok], d[ok]) < 0)
    # any-hit test agrees with the nearest hit
    targets = o[0] + d * 3.0
    blocked = occluded(scene, o[0], targets, t_s=0.7, eps_m=1e-6)
    h0 = ray_cast(scene, o[0], d, t_s=0.7)
    np.testing.assert_array_equal(blocked, h0.distance_m < 3.0 - 1e-6)


def test_empty_scene_ray_cast_and_solids(make_scene) -> None:
    scene = make_scene()
    h = ray_cast(scene, [0, 0, 2.0], [[0, 0, -1], [1, 0, 0]])
    assert list(h.object_id) == [0, -1] and h.distance_m[0] == pytest.approx(2.0)
    assert not inside_solid(scene, [[0, 0, 1]])[0]
    check_pose(scene, [0, 0, 1.0])


def test_check_pose_rejects_inside_near_wall_and_below_floor(make_scene) -> None:
    scene = make_scene(walls=(Wall((5, -2), (5, 2), 3.0, thickness_m=0.2),), floor=Floor(z_m=0.0))
    with pytest.raises(SceneError, match=r"radar at \(5\.000.*inside walls\[0\]"):
        check_pose(scene, [5.0, 0.0, 1.5])
    with pytest.raises(SceneError, match=r"0\.5 cm from walls\[0\]"):
        check_pose(scene, [4.895, 0.0, 1.5])
    with pytest.raises(SceneError, match="floor"):
        check_pose(scene, [0.0, 0.0, -0.2], what="lidar")
    check_pose(scene, [4.88, 0.0, 1.5])  # 2 cm away is fine
    with pytest.raises(SceneError, match="IWR1843 radar at"):
        check_pose(scene, np.array([5.0, 0.0, 1.0]), what="IWR1843 radar")
    assert list(inside_solid(scene, [[5.05, 0, 1], [5.15, 0, 1], [5.0, 0, 3.1]])) == [True, False, False]
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        ray_cast(scene, [0, 0, 1], np.zeros((4, 2)))
