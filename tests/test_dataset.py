"""Dataset builder: randomised scenes, lidar truth slice, masks, shards + manifest, regeneration."""

import json
import shutil

import numpy as np
import pytest

from harness.dataset.build import build_dataset, emulate_scan, regenerate_sample, relabel_dataset
from harness.dataset.manifest import load_split
from harness.dataset.masks import DatasetError, MaskPreset, lidar_slice, make_mask, visible_lidar
from harness.dataset.scenes import SceneKind, random_scene
from radar_emulator.geometry import check_pose
from radar_emulator.materials import BUILTIN_MATERIALS as MAT
from radar_emulator.scatterers import SceneScatterers
from radar_emulator.scene import Scene, Wall
from uavsar.pointcloud.grid import MODEL_GRID


@pytest.mark.parametrize("kind", list(SceneKind))
def test_random_scenes_are_reproducible_and_the_pass_is_clear(kind):
    a, pa = random_scene(11, kind)
    b, pb = random_scene(11, kind)
    c, _ = random_scene(12, kind)
    assert a == b and pa == pb and a != c
    assert 0.4 <= abs(pa["v_y_m_s"]) <= 0.6
    ys = pa["y0_m"] + pa["v_y_m_s"] * np.linspace(0, 4.0, 9)
    check_pose(a, np.c_[np.full(9, pa["x_m"]), ys, np.full(9, pa["height_m"])])  # raises if inside a solid


def test_lidar_slice_keeps_the_slab_in_the_field_of_view():
    pts = np.array([
        [3.0, 0.0, 0.0],     # kept
        [3.0, 0.0, 0.6],     # above the slice (z < 0.5)
        [3.0, 0.0, -0.3],    # below (z > -0.25)
        [1.0, 5.0, 0.0],     # azimuth 79 deg > 75
        [12.5, 0.0, 0.0],    # beyond 12.29 m
        [-1.0, 0.0, 0.0],    # behind
        [8.0, 6.0, 0.2],     # kept (range 10 m, az 36.9 deg)
    ])
    np.testing.assert_allclose(lidar_slice(pts), [[3.0, 0.0], [8.0, 6.0]])


def test_mask_matches_the_obvious_rule():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, MODEL_GRID.shape).astype(np.float32)
    lid = rng.uniform([0, -6], [10, 6], (40, 2))
    rule = MaskPreset.PAPER.value
    m = make_mask(x, lid, rule)
    c = MODEL_GRID.centres_XY2().reshape(-1, 2)
    d = np.sqrt(((c[:, None, :] - lid[None]) ** 2).sum(-1)).min(axis=1).reshape(MODEL_GRID.shape)
    np.testing.assert_array_equal(m, ((x >= 0.05) & (d <= 1.0)).astype(np.uint8))
    ref = make_mask(x, lid, MaskPreset.REFERENCE_CODE.value)
    assert ref.sum() < m.sum()  # stricter threshold and radius
    assert not make_mask(x, np.zeros((0, 2)), rule).any()


def test_lidar_surface_mask_marks_the_cells_of_lit_lidar_points_only():
    """`MaskPreset.LIDAR_SURFACE`: the cells within 0.15 m of a lidar point that lies within 1 m of
    a cell the radar lights >= 0.05, whatever those cells' own input; a lidar point far from
    anything lit marks nothing."""
    x = np.zeros(MODEL_GRID.shape, np.float32)
    lit = (20, 64)  # one lit cell, 3.8 m ahead
    x[lit] = 0.6
    c = MODEL_GRID.centres_XY2()
    near = c[lit] + [0.4, 0.05]   # 0.4 m from the lit cell: visible
    far = c[lit] + [3.0, 2.0]     # 3.6 m from it: not
    rule = MaskPreset.LIDAR_SURFACE.value
    np.testing.assert_allclose(visible_lidar(x, np.array([near, far]), rule), [near], rtol=1e-6)
    m = make_mask(x, np.array([near, far]), rule)
    d = np.linalg.norm(c - near, axis=-1)
    np.testing.assert_array_equal(m, (d <= 0.15).astype(np.uint8))
    assert m.sum() >= 1 and m[lit] == 0  # the lit cell itself is 0.4 m off the surface
    assert not make_mask(np.zeros_like(x), np.array([near]), rule).any()  # nothing lit, nothing seen


def test_a_wall_ahead_is_found_by_lidar_radar_and_mask():
    # one concrete wall facing the radar, its face at x = 4.0 m (centre line 4.075, 15 cm thick);
    # the radar flies along y at x = 0 (world = radar frame for yaw 0 up to the 12 cm mount offset)
    wall = Wall((4.075, -4.0), (4.075, 4.0), 3.0, material=MAT["concrete"], thickness_m=0.15)
    scene = Scene("one_wall", walls=(wall,))
    pass_ = {"x_m": 0.0, "y0_m": -0.1, "yaw_rad": 0.0, "height_m": 1.2, "v_y_m_s": 0.5}
    scat = SceneScatterers(scene, np.random.default_rng(3))
    s = emulate_scan(scene, pass_, scat, 5, 0, MaskPreset.PAPER.value)
    face_x_R = 4.0 - 0.12  # radar 12 cm ahead of the body origin
    # lidar: range noise 2 cm -> all points within 4 sigma of the face
    assert len(s.lidar_P2) > 50
    assert np.all(np.abs(s.lidar_P2[:, 0] - face_x_R) < 0.08 + 0.01)
    # radar: the strongest return at boresight lies within one model cell (0.19 m) plus the range
    # resolution (c / 2B = 6 cm for 2.2 GHz) of the face
    col = np.argmin(np.abs(MODEL_GRID.y_m))
    i = int(np.argmax(s.input_XY[:, col]))
    assert abs(MODEL_GRID.x_m[i] - face_x_R) <= MODEL_GRID.dx_m + 0.06
    # mask: non-empty, and every marked cell is within 1 m of the face
    pts = MODEL_GRID.centres_XY2()[s.mask_XY.astype(bool)]
    assert len(pts) > 5 and np.all(np.abs(pts[:, 0] - face_x_R) <= 1.0 + MODEL_GRID.dx_m / 2)


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    return out, build_dataset(out, n_scenes=3, scans_per_scene=1, seed=4, progress=False)


def test_build_writes_shards_and_manifest_and_samples_regenerate(tiny_dataset):
    tmp_path, man = tiny_dataset
    on_disk = json.loads((tmp_path / "manifest.json").read_text())
    assert on_disk == json.loads(json.dumps(man))
    splits = {s["split"] for s in man["scenes"]}
    assert splits == {"train", "val", "test"}  # one scene each: split by scene
    for split in ("train", "val", "test"):
        x, m, lid, rows = load_split(tmp_path, split)
        assert x.shape == (1, 64, 128) and m.dtype == np.uint8 and len(rows) == 1
        assert 0.0 <= x.min() and x.max() <= 1.0
    x, m, lid, rows = load_split(tmp_path, "test")
    again = regenerate_sample(rows[0])
    np.testing.assert_array_equal(again.input_XY, x[0])
    np.testing.assert_array_equal(again.mask_XY, m[0])
    np.testing.assert_array_equal(again.lidar_P2, lid[0])


def test_bench_reports_every_key_on_a_tiny_dataset(tiny_dataset, tmp_path):
    import torch

    from harness.bench.pointcloud import bench_pointcloud
    from uavsar.pointcloud.infer import save_checkpoint
    from uavsar.pointcloud.model import UNet3, UNetConfig

    torch.manual_seed(0)
    ck = tmp_path / "u.pt"
    save_checkpoint(ck, UNet3(UNetConfig(base_channels=4)), {"threshold": 0.5, "train_scans": 0})
    r = bench_pointcloud(tiny_dataset[0], ck, timing_repeats=3)
    keys = [f"{p}{m}_{s}_m{t}" for p in ("", "baseline_") for m in ("mhd", "chamfer") for s in ("mean", "median", "p90")
            for t in ("", "_vs_visible_lidar", "_vs_labels")]
    assert set(keys + ["scans", "train_scans", "inference_ms"]) <= set(r)
    assert r["scans"] == 1 and r["inference_ms"] > 0
    # the primary truth is the test scan's lidar slice itself, not its mask
    _, m_te, lid_te, _ = load_split(tiny_dataset[0], "test")
    assert r["truth_points_mean"] == len(lid_te[0]) and r["label_points_mean"] == int(m_te[0].sum())
    # the baseline at its validation threshold: finite distances to the lidar
    assert r["baseline_empty_scans"] == 0 and r["baseline_chamfer_mean_m"] > 0
    # what a mapper needs, for the model, the threshold and the CFAR detector side by side
    for p in ("", "baseline_", "cfar_"):
        assert {f"{p}phantom_fraction", f"{p}phantom_fraction_1m", f"{p}coverage", f"{p}points_per_scan"} <= set(r)
        assert f"{p}chamfer_mean_m" in r
    from uavsar.pointcloud.detector import CFAR_PFAS

    assert r["cfar_pfa"] in CFAR_PFAS and isinstance(r["meets_mapper_targets"], bool)


def test_phantom_fraction_and_coverage_count_what_they_say():
    from harness.bench.pointcloud import phantom_coverage

    truth = np.stack([np.full(100, 5.0), np.linspace(-2, 2, 100)], axis=1)  # a wall, 4 cm spacing
    # 3 points on the wall, 1 at 0.7 m from it, 1 at 2 m: 2 of 5 phantoms (> 0.5 m), 1 of 5 beyond 1 m;
    # the three on the wall cover the wall points within 0.3 m of them
    pred = np.array([[5.0, -1.0], [5.05, 0.0], [5.0, 1.0], [5.7, 0.0], [7.0, 0.0]])
    r = phantom_coverage([pred, np.zeros((0, 2))], [truth, truth])
    assert r["phantom_fraction"] == pytest.approx(2 / 5) and r["phantom_fraction_1m"] == pytest.approx(1 / 5)
    covered = sum(np.min(np.hypot(*(truth[:, None, :] - pred[None, :3]).transpose(2, 0, 1)), axis=1) <= 0.3)
    assert r["coverage"] == pytest.approx(covered / 200) and r["points_per_scan"] == 2.5  # the empty scan covers nothing


def test_relabel_remakes_every_mask_from_the_stored_inputs_and_lidar(tiny_dataset, tmp_path):
    src, _ = tiny_dataset
    man = relabel_dataset(src, tmp_path / "surf", "lidar_surface", progress=False)
    assert man["preset"] == "lidar_surface" and man["relabelled_from"] == str(src)
    for split in ("train", "val", "test"):
        x0, m0, lid0, rows0 = load_split(src, split)
        x1, m1, lid1, rows1 = load_split(tmp_path / "surf", split)
        np.testing.assert_array_equal(x0, x1)
        assert rows0 == rows1 and all(np.array_equal(a, b) for a, b in zip(lid0, lid1))
        for x, q, m in zip(x1, lid1, m1):
            np.testing.assert_array_equal(m, make_mask(x, q, MaskPreset.LIDAR_SURFACE.value))
    again = regenerate_sample(rows1[0], MaskPreset.LIDAR_SURFACE)
    np.testing.assert_array_equal(again.mask_XY, m1[0])
    with pytest.raises(DatasetError, match="must differ"):
        relabel_dataset(src, src, "paper", progress=False)
    with pytest.raises(DatasetError, match="unknown mask preset"):
        relabel_dataset(src, tmp_path / "x", "nonsense", progress=False)
    bad = tmp_path / "bad"
    shutil.copytree(src, bad)
    (bad / rows1[0]["shard"]).write_bytes(b"not a shard")
    with pytest.raises(DatasetError, match="unreadable shard"):
        relabel_dataset(bad, tmp_path / "y", "paper", progress=False)
