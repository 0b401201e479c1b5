"""The 3-stage U-Net, the model grid, preprocessing and inference (mask -> point cloud, checkpoints)."""


import numpy as np
import pytest
import torch

from uavsar.pointcloud.grid import MODEL_GRID, PointCloudError
from uavsar.pointcloud.infer import (
    TRAIN_COMMAND,
    PointCloudModel,
    load_checkpoint,
    mask_to_points,
    save_checkpoint,
    threshold_points,
)
from uavsar.pointcloud.model import UNet3, UNetConfig, fuse_for_inference, n_parameters


@pytest.fixture
def tiny_checkpoint(tmp_path):
    torch.manual_seed(0)
    model = UNet3(UNetConfig(base_channels=4))
    path = tmp_path / "unet.pt"
    save_checkpoint(path, model, {"threshold": 0.5, "train_scans": 0})
    return path, model


def test_shape_size_and_skip_connections():
    m = UNet3()
    y = m(torch.rand(2, 1, 64, 128))
    assert y.shape == (2, 1, 64, 128)
    # c = 8 -> 121 k parameters, ~0.5 MB in float32: far below the 5 MB budget
    assert 100_000 < n_parameters(m) < 200_000


def test_fused_model_gives_the_same_logits():
    torch.manual_seed(1)
    m = UNet3(UNetConfig(base_channels=4))
    m.train()
    for _ in range(3):  # give BatchNorm non-trivial running statistics
        m(torch.rand(4, 1, 64, 128) * 3)
    m.eval()
    x = torch.rand(1, 1, 64, 128)
    with torch.no_grad():
        y0 = m(x)
        y1 = fuse_for_inference(m)(x)
    # float32 rounding of the folded weights only
    assert torch.allclose(y0, y1, atol=1e-4)


def test_grid_cells_are_square_and_centred_on_the_imaging_extent():
    g = MODEL_GRID
    assert g.dx_m == pytest.approx(12.3 / 64) and g.dy_m == pytest.approx(g.dx_m)
    assert g.x_m[0] == pytest.approx(-0.05 + g.dx_m / 2) and g.y_m.mean() == pytest.approx(0.0, abs=1e-12)


def test_mask_to_points_puts_a_cell_at_its_centre():
    m = np.zeros((64, 128), bool)
    m[26, 70] = True  # x = -0.05 + 26.5 * 0.1922 = 5.044 m, y = -12.3 + 70.5 * 0.1922 = 1.249 m
    p = mask_to_points(m)
    np.testing.assert_allclose(p, [[-0.05 + 26.5 * 12.3 / 64, -12.3 + 70.5 * 24.6 / 128]], atol=1e-5)


def test_imaging_resize_puts_a_point_target_in_its_model_cell():
    # the imaging module's resize and this grid agree: a bright pixel at x = 5.0 m, y = 1.25 m on
    # the 0.1 m grid peaks in the model cell whose centre is within one cell (0.19 m) of it
    from uavsar.sar.imaging import resize_for_model

    img = np.zeros((123, 246), np.float32)
    img[50, 135] = 1.0  # x = 50 * 0.1, y = (135 - 122.5) * 0.1
    r = resize_for_model(img)
    i, j = np.unravel_index(np.argmax(r), r.shape)
    assert abs(MODEL_GRID.x_m[i] - 5.0) <= MODEL_GRID.dx_m and abs(MODEL_GRID.y_m[j] - 1.25) <= MODEL_GRID.dy_m


def test_bad_input_errors_and_all_zero_gives_empty_cloud(tiny_checkpoint):
    pcm = PointCloudModel(tiny_checkpoint[0])
    assert pcm.points(np.zeros((64, 128), np.float32)).shape == (0, 2)
    assert threshold_points(np.zeros((64, 128)), 0.3).shape == (0, 2)
    with pytest.raises(PointCloudError, match=r"\(64, 128\)"):
        pcm.points(np.zeros((32, 128)))
    bad = np.zeros((64, 128))
    bad[3, 3] = np.nan
    with pytest.raises(PointCloudError, match="NaN"):
        pcm.points(bad)


def test_checkpoint_round_trip_and_clear_errors(tiny_checkpoint, tmp_path):
    path, model = tiny_checkpoint
    model.eval()
    x = np.random.default_rng(0).uniform(0, 1, (64, 128)).astype(np.float32)
    with torch.no_grad():
        ref = torch.sigmoid(model(torch.from_numpy(x)[None, None]))[0, 0].numpy()
    np.testing.assert_allclose(PointCloudModel(path).probabilities(x), ref, atol=1e-5)
    with pytest.raises(PointCloudError, match="uavsar train") as e:
        load_checkpoint(tmp_path / "missing.pt")
    assert TRAIN_COMMAND in str(e.value)
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(PointCloudError, match="corrupt.*uavsar train"):
        load_checkpoint(tmp_path / "bad.pt")


def test_shipped_checkpoint_loads_and_is_small():
    from uavsar.pointcloud.infer import DEFAULT_CHECKPOINT

    assert DEFAULT_CHECKPOINT.stat().st_size <= 5 * 1024 * 1024
    pcm = PointCloudModel()
    assert pcm.meta["train_scans"] >= 213


def test_lidar_surface_checkpoint_draws_the_surfaces_on_unseen_scenes():
    """The shipped `LIDAR_SURFACE_CHECKPOINT` against the lit lidar (truth of the emulated scan
    itself) on scenes no dataset build holds: nearer to it than the paper-mask model on every scan,
    and within the paper's MHD target of 0.19 m on average. Measured on 12 such scans: 0.094-0.155 m
    (paper-mask model 0.228-0.586 m)."""
    from harness.dataset.build import emulate_scan, scene_parts
    from harness.dataset.masks import MaskPreset, visible_lidar
    from harness.dataset.scenes import SceneKind
    from uavsar.pointcloud.infer import LIDAR_SURFACE_CHECKPOINT
    from uavsar.pointcloud.metrics import modified_hausdorff_m

    paper, surface = PointCloudModel(), PointCloudModel(LIDAR_SURFACE_CHECKPOINT)
    assert surface.meta["mask_preset"] == "lidar_surface" and LIDAR_SURFACE_CHECKPOINT.stat().st_size <= 5 * 1024 * 1024
    got = []
    for scene_seed, kind in ((90003, SceneKind.LAB), (90004, SceneKind.ARENA)):
        scene, pass_, scat = scene_parts(scene_seed, kind)
        for k in (1, 4):
            s = emulate_scan(scene, pass_, scat, scene_seed, k, MaskPreset.PAPER.value)
            truth = visible_lidar(s.input_XY, s.lidar_P2, MaskPreset.PAPER.value)
            got.append([modified_hausdorff_m(m.points(s.input_XY), truth) for m in (paper, surface)])
    got = np.array(got)
    assert np.all(got[:, 1] < got[:, 0]), got
    assert got[:, 1].mean() <= 0.19, got
