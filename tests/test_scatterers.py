"""Scene scatterers: sampling, stability across frames, visibility, backscatter model, speed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from radar_emulator.geometry import ray_cast
from radar_emulator.materials import BUILTIN_MATERIALS
from radar_emulator.scatterers import Scatterers, SceneScatterers, backscatter_rcs_m2, floor_cell_hash
from radar_emulator.scene import Box, CornerReflector, Floor, MovingObject, ObjectKind, Scene, SceneError, Wall, load_scene

LAMBDA_77_M = 299_792_458.0 / 77e9

# Radar-to-world rotations (columns: radar x boresight, y left, z up, in world).
R_FORWARD = np.eye(3)
R_DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])

FWD = dict(wavelength_m=LAMBDA_77_M, max_range_m=10.0, az_half_fov_rad=math.radians(50), el_half_fov_rad=math.radians(20))
DOWN = dict(wavelength_m=LAMBDA_77_M, max_range_m=10.0, az_half_fov_rad=math.radians(60), el_half_fov_rad=math.radians(60))


@pytest.fixture(scope="module")
def lab_scatterers() -> SceneScatterers:
    return SceneScatterers(load_scene("lab"), np.random.default_rng(7))


def _match(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of rows of ``a`` and ``b`` that are the same point (to 1e-12 m)."""
    ka = {tuple(np.round(p, 9)): i for i, p in enumerate(a)}
    pairs = [(ka[tuple(np.round(p, 9))], j) for j, p in enumerate(b) if tuple(np.round(p, 9)) in ka]
    ia, ib = (np.array(x, dtype=int) for x in zip(*pairs)) if pairs else (np.zeros(0, int), np.zeros(0, int))
    return ia, ib


def test_scatterers_container_validates_and_concats() -> None:
    a = Scatterers(np.zeros((2, 3)), np.zeros((2, 3)), np.ones(2), np.zeros(2), np.array([1, 2]))
    b = Scatterers.empty()
    c = Scatterers.concat(a, b, a)
    assert len(c) == 4 and c.pos_W.dtype == np.float64 and list(c.object_id) == [1, 2, 1, 2]
    assert len(a.take(np.array([True, False]))) == 1
    with pytest.raises(ValueError, match=r"amp must have shape \(2,\)"):
        Scatterers(np.zeros((2, 3)), np.zeros((2, 3)), np.ones(3), np.zeros(2), np.array([1, 2]))
    with pytest.raises(ValueError, match=r"pos_W must have shape \(K, 3\)"):
        Scatterers(np.zeros((2, 2)), np.zeros((2, 3)), np.ones(2), np.zeros(2), np.array([1, 2]))
    with pytest.raises(ValueError, match="amp must be finite and >= 0"):
        Scatterers(np.zeros((1, 3)), np.zeros((1, 3)), -np.ones(1), np.zeros(1), np.array([1]))


def test_backscatter_model_values() -> None:
    tiles = BUILTIN_MATERIALS["floor_tiles"]
    s = tiles.rms_slope
    # normal incidence: A (gamma + |Gamma|^2 / (2 s^2)) -- 11.3 m^2/m^2 for tiles
    nadir = backscatter_rcs_m2(1.0, 1.0, tiles.diffuse, tiles.specular, s)
    assert nadir == pytest.approx(tiles.nadir_sigma0) and nadir > 10
    # at tan(theta) = s the specular lobe is down by exp(-1/2) / cos^4(theta)
    th = math.atan(s)
    spec = backscatter_rcs_m2(1.0, math.cos(th), 0.0, tiles.specular, s)
    assert spec == pytest.approx(tiles.specular / (2 * s * s) * math.exp(-0.5) / math.cos(th) ** 4)
    # far off specular only the diffuse constant-gamma term remains
    assert backscatter_rcs_m2(2.0, 0.5, tiles.diffuse, tiles.specular, s) == pytest.approx(2.0 * tiles.diffuse * 0.5, rel=1e-6)


def test_floor_hash_is_deterministic_uniform_and_seeded() -> None:
    i, j = np.meshgrid(np.arange(-100, 100), np.arange(-100, 100), indexing="ij")
    u = floor_cell_hash(i, j, seed=42)
    assert u.shape == (3, 200, 200) and np.all((u >= 0) & (u < 1))
    np.testing.assert_array_equal(u, floor_cell_hash(i, j, seed=42))
    # 40 000 uniforms: mean 0.5 +- 4 sigma, sigma = sqrt(1/12 / 40000) = 0.0014
    assert np.all(np.abs(u.reshape(3, -1).mean(axis=1) - 0.5) < 0.006)
    assert np.abs(np.corrcoef(u[0].ravel(), u[1].ravel())[0, 1]) < 0.02
    assert not np.allclose(u, floor_cell_hash(i, j, seed=43))


def test_empty_scene_gives_floor_only_with_strong_nadir_specular() -> None:
    scene = Scene("empty", floor=Floor(BUILTIN_MATERIALS["floor_tiles"]))
    ss = SceneScatterers(scene, np.random.default_rng(1))
    assert ss.n_static == 0
    h = 1.5
    sc = ss.visible(np.array([0.3, -0.2, h]), R_DOWN, 0.0, **DOWN)
    assert len(sc) == 2000 and np.all(sc.object_id == 0)
    np.testing.assert_allclose(sc.pos_W[:, 2], 0.0)
    np.testing.assert_allclose(sc.vel_W, 0.0)
    # the strongest return is at nadir: within the specular lobe, |tan theta| <~ 2 s
    s = BUILTIN_MATERIALS["floor_tiles"].rms_slope
    off = np.linalg.norm(sc.pos_W[:10, :2] - [0.3, -0.2], axis=1)
    assert np.all(off < 2 * s * h)
    # the strongest cell carries A (gamma cos t + |Gamma|^2 exp(-tan^2 t / 2 s^2) / (2 s^2 cos^4 t)),
    # t its incidence angle (A = 0.0025 m^2; -> A sigma0_nadir at t = 0)
    m = BUILTIN_MATERIALS["floor_tiles"]
    t = np.arctan2(np.linalg.norm(sc.pos_W[0, :2] - [0.3, -0.2]), h)
    want = 0.0025 * (m.diffuse * np.cos(t) + m.specular * np.exp(-np.tan(t) ** 2 / (2 * s**2)) / (2 * s**2 * np.cos(t) ** 4))
    assert sc.rcs_m2[0] == pytest.approx(want, rel=0.02)
    assert want == pytest.approx(0.0025 * m.nadir_sigma0, rel=0.25)
    # ordered by received power sigma / R^4
    r = np.linalg.norm(sc.pos_W - [0.3, -0.2, h], axis=1)
    assert np.all(np.diff(sc.rcs_m2 / r**4) <= 1e-18)
    # all inside the FOV cone (60 deg half angle about nadir here) and range
    assert np.all(h / r >= math.cos(math.radians(60)) - 1e-9) and np.all(r <= 10.0)


def test_floor_scatterers_are_stable_across_frames() -> None:
    scene = Scene("empty")
    ss = SceneScatterers(scene, np.random.default_rng(2))
    a = ss.visible(np.array([0.0, 0.0, 1.5]), R_DOWN, 0.0, **DOWN, max_count=5000)
    b = ss.visible(np.array([0.21, 0.13, 1.55]), R_DOWN, 0.1, **DOWN, max_count=5000)
    ia, ib = _match(a.pos_W, b.pos_W)
    assert len(ia) > 1000  # the footprints overlap heavily
    np.testing.assert_array_equal(a.phase_rad[ia], b.phase_rad[ib])
    # the same query twice is bit-identical
    a2 = ss.visible(np.array([0.0, 0.0, 1.5]), R_DOWN, 0.0, **DOWN, max_count=5000)
    np.testing.assert_array_equal(a.pos_W, a2.pos_W)
    np.testing.assert_array_equal(a.phase_rad, a2.phase_rad)
    # one scatterer per floor cell
    cells = np.floor(a.pos_W[:, :2] / ss.floor_spacing_m).astype(int)
    assert len(np.unique(cells, axis=0)) == len(a)


def test_static_scatterers_stable_and_visible_ones_unoccluded(lab_scatterers: SceneScatterers) -> None:
    ss = lab_scatterers
    scene = ss.scene
    p1, p2 = np.array([1.5, -0.5, 1.5]), np.array([1.5, -0.45, 1.5])  # 5 cm along a lateral pass
    a = ss.visible(p1, R_FORWARD, 0.0, **FWD)
    b = ss.visible(p2, R_FORWARD, 0.05, **FWD)
    ia, ib = _match(a.pos_W, b.pos_W)
    assert len(ia) > 0.8 * len(a)
    np.testing.assert_array_equal(a.phase_rad[ia], b.phase_rad[ib])
    np.testing.assert_array_equal(a.object_id[ia], b.object_id[ib])
    # visibility oracle: the ray from the radar to each kept scatterer first hits at its distance
    for p, sc in ((p1, a), (p2, b)):
        v = sc.pos_W - p
        r = np.linalg.norm(v, axis=1)
        h = ray_cast(scene, p, v, t_s=0.0 if sc is a else 0.05)
        refl = scene.object_kind(sc.object_id) == list(ObjectKind).index(ObjectKind.REFLECTOR)
        assert np.all(h.distance_m[~refl] >= r[~refl] - 2e-3)
        assert np.all(h.distance_m[~refl] <= r[~refl] + 1e-6)  # and it is on that surface
        u_R = v @ R_FORWARD / r[:, None]
        assert np.all(np.abs(np.arcsin(u_R[:, 2])) <= FWD["el_half_fov_rad"] + 1e-9)
        assert np.all(np.abs(np.arctan2(u_R[:, 1], u_R[:, 0])) <= FWD["az_half_fov_rad"] + 1e-9)
    kinds = {scene.object_label(int(i)).split("[")[0] for i in a.object_id}
    assert {"walls", "reflectors", "movers"} <= kinds


def test_scatterer_behind_a_box_is_not_visible() -> None:
    radar = np.array([0.0, 0.0, 1.0])
    reflector = CornerReflector((4.0, 0.0, 1.0), edge_m=0.1, yaw_rad=math.pi)
    wall = Wall((6.0, -3.0), (6.0, 3.0), 3.0)
    open_scene = Scene("open", walls=(wall,), reflectors=(reflector,))
    blocked = Scene("blocked", walls=(wall,), boxes=(Box((2.0, 0.0, 0.0), (0.5, 0.6, 2.0)),), reflectors=(reflector,))
    rid = open_scene.object_id(ObjectKind.REFLECTOR)
    sc = SceneScatterers(open_scene, np.random.default_rng(0)).visible(radar, R_FORWARD, 0.0, **FWD)
    # on its axis the trihedral is the strongest return, at 4 pi a^4 / (3 lambda^2)
    assert sc.object_id[0] == rid and sc.rcs_m2[0] == pytest.approx(reflector.rcs_m2(LAMBDA_77_M))
    sb = SceneScatterers(blocked, np.random.default_rng(0)).visible(radar, R_FORWARD, 0.0, **FWD)
    bid = blocked.object_id(ObjectKind.BOX)
    assert not np.any(sb.object_id == blocked.object_id(ObjectKind.REFLECTOR))
    # the wall patch in the box's shadow is missing too: shadow half-width at x = 5.925 is
    # 0.3 * 5.925 / 1.75 = 1.0 m minus the margin for the box's depth
    wall_pts = sb.pos_W[sb.object_id == blocked.object_id(ObjectKind.WALL)]
    shadow = (np.abs(wall_pts[:, 1]) < 0.9) & (wall_pts[:, 2] < 1.8)
    assert not np.any(shadow) and np.any(sb.object_id == bid)
    wall_open = sc.pos_W[sc.object_id == open_scene.object_id(ObjectKind.WALL)]
    assert np.any((np.abs(wall_open[:, 1]) < 0.9) & (wall_open[:, 2] < 1.8))


def test_movers_carry_their_velocity() -> None:
    person = MovingObject(((3.0, -2.0), (3.0, 2.0)), 1.2, radius_m=0.2, height_m=1.8)
    scene = Scene("walk", movers=(person,))
    ss = SceneScatterers(scene, np.random.default_rng(4))
    for t in (0.5, 1.0):
        sc = ss.visible(np.array([0.0, 0.0, 1.2]), R_FORWARD, t, **FWD)
        m = sc.object_id == scene.object_id(ObjectKind.MOVER)
        assert m.sum() > 50
        np.testing.assert_allclose(sc.vel_W[m], np.broadcast_to([0, 1.2, 0], (m.sum(), 3)), atol=1e-12)
        c = person.position_at(t)
        np.testing.assert_allclose(np.hypot(*(sc.pos_W[m, :2] - c[:2]).T), 0.2, atol=1e-9)
        assert np.all((sc.pos_W[m, 2] >= 0) & (sc.pos_W[m, 2] <= 1.8 + 1e-9))
    # moving-object scatterers are fixed on the body: same phases at both times
    a = ss.visible(np.array([0.0, 0.0, 1.2]), R_FORWARD, 0.5, **FWD)
    b = ss.visible(np.array([0.0, 0.0, 1.2]), R_FORWARD, 0.6, **FWD)
    ma, mb = a.object_id == 1, b.object_id == 1
    ia, ib = _match(a.pos_W[ma] - person.position_at(0.5), b.pos_W[mb] - person.position_at(0.6))
    assert len(ia) > 20
    np.testing.assert_array_equal(a.phase_rad[ma][ia], b.phase_rad[mb][ib])


def test_max_count_keeps_the_strongest(lab_scatterers: SceneScatterers) -> None:
    p = np.array([0.0, 0.0, 1.5])
    big = lab_scatterers.visible(p, R_FORWARD, 0.0, **FWD, max_count=3000)
    small = lab_scatterers.visible(p, R_FORWARD, 0.0, **FWD, max_count=500)
    assert len(small) == 500
    np.testing.assert_array_equal(small.pos_W, big.pos_W[:500])


def test_bad_poses_and_arguments_raise(lab_scatterers: SceneScatterers) -> None:
    with pytest.raises(SceneError, match="inside walls\\[1\\]"):
        lab_scatterers.visible(np.array([6.0, 0.0, 1.5]), R_FORWARD, 0.0, **FWD)
    with pytest.raises(ValueError, match="rotation"):
        lab_scatterers.visible(np.array([0.0, 0.0, 1.5]), 2 * R_FORWARD, 0.0, **FWD)
    with pytest.raises(ValueError, match="max_range_m"):
        lab_scatterers.visible(np.array([0.0, 0.0, 1.5]), R_FORWARD, 0.0, **{**FWD, "max_range_m": -1.0})
