"""Imaging: Cartesian resampling, noise floor, clipping, normalisation and the model's input."""

from __future__ import annotations

import numpy as np
import pytest

from harness.bench.imaging import emulate_window, target_at
from radar_emulator.adc import Impairments
from uavsar.radar_config import iwr1843
from uavsar.sar.beamformers import AngleGrid, Backprojection, CartesianGrid, CartesianImage, DelayAndSum, PolarImage
from uavsar.sar.geometry import build_aperture
from uavsar.sar.imaging import (
    MODEL_SHAPE,
    ImagingError,
    ImagingLevels,
    LevelsPreset,
    field_of_view_XY,
    model_input,
    normalise_db,
    normalised_image,
    polar_to_cartesian,
    resize_for_model,
    to_db,
)


@pytest.fixture(scope="module")
def radar():
    return iwr1843()


def test_grid_is_the_papers():
    g = CartesianGrid()
    assert g.shape == (123, 246)
    assert g.x_m[[0, -1]] == pytest.approx([0.0, 12.2])
    assert g.y_m[[0, -1]] == pytest.approx([-12.25, 12.25])
    assert np.diff(g.y_m) == pytest.approx(np.full(245, 0.1))


def test_normalise_floor_clip_and_scale():
    """Floor = 30th percentile; floor+20 dB -> 0, floor+50 -> 1, linear between, NaN -> 0."""
    rng = np.random.default_rng(0)
    db = rng.uniform(-10, 0, size=(50, 60)).astype(np.float32)
    floor = np.percentile(db, 30)
    db[0, 0], db[0, 1], db[0, 2], db[0, 3] = floor + 20, floor + 35, floor + 50, floor + 80
    db[1, 1] = np.nan
    out = normalise_db(db)
    assert out.dtype == np.float32 and out.min() >= 0 and out.max() <= 1
    assert out[0, :4] == pytest.approx([0.0, 0.5, 1.0, 1.0], abs=1e-3)  # 4 new pixels move P30 by < 0.01 dB
    assert out[1, 1] == 0.0
    assert np.count_nonzero(out) == 3
    ref = normalise_db(db, LevelsPreset.REFERENCE_CODE)
    assert ref[0, 0] == pytest.approx(10 / 40, abs=1e-3)
    assert normalise_db(db, ImagingLevels(50.0, 0.0, 10.0)).mean() > out.mean()


def test_levels_and_bad_images_give_clear_errors():
    with pytest.raises(ImagingError, match="high_db"):
        ImagingLevels(30, 50, 20)
    with pytest.raises(ImagingError, match="percentile"):
        ImagingLevels(130, 20, 50)
    with pytest.raises(ImagingError, match="field of view"):
        normalise_db(np.full((4, 4), np.nan))
    with pytest.raises(ImagingError, match="finite 2-D"):
        resize_for_model(np.zeros((3, 4, 5)))


def test_resize_for_model_shape_and_values():
    a = np.zeros((123, 246), np.float32)
    a[60:63, 120:126] = 1.0
    out = resize_for_model(a)
    assert out.shape == MODEL_SHAPE == (64, 128)
    assert out.min() >= 0 and out.max() <= 1
    i, j = np.unravel_index(np.argmax(out), out.shape)
    # pixel-area aligned: centre (r + 0.5) * 64 / 123 - 0.5 = 31.5 for the block at rows 60..62
    assert abs(i - 61.5 * 64 / 123 + 0.5) <= 1 and abs(j - 123 * 128 / 246 + 0.5) <= 1
    assert resize_for_model(np.full((123, 246), 0.3, np.float32)) == pytest.approx(np.full(MODEL_SHAPE, 0.3))


def test_polar_to_cartesian_puts_a_cell_where_it_belongs(radar):
    """A single bright range-angle cell at (6.01 m, 30 deg) lands on the pixel nearest
    (6.01 cos 30, 6.01 sin 30) within the cell's footprint (one range bin, 2 deg * 6 m = 0.21 m)."""
    r = radar.range_axis_m()
    grid = AngleGrid.paper()
    img = np.full((90, 90), 1e-3, np.float32)
    ir, ia = 44, 60  # 6.01 m, +30 deg
    img[ir, ia] = 1.0
    cart = polar_to_cartesian(PolarImage(img, r, grid.angles_rad), CartesianGrid())
    g = CartesianGrid()
    i, j = np.unravel_index(np.nanargmax(cart), cart.shape)
    want = r[ir] * np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)])
    assert np.hypot(g.x_m[i] - want[0], g.y_m[j] - want[1]) < 0.15
    fov = field_of_view_XY(g, radar)
    assert np.isnan(cart[~fov]).all() and not fov[-1, 0]  # the corner beyond 12.29 m is outside


def test_to_db_handles_zero_and_nan():
    d = to_db(np.array([0.0, 1.0, 10.0, np.nan]))
    assert d[1] == 0.0 and d[2] == pytest.approx(20.0) and np.isnan(d[3]) and np.isfinite(d[0])


@pytest.mark.parametrize("beamformer", [DelayAndSum(angles=AngleGrid(-90.0, 0.25, 721)), Backprojection()])
def test_model_input_of_an_emulated_pass(radar, beamformer):
    """Truth in the loop with thermal noise: three corner-reflector-like points come out at full
    scale (>= 0.9) within 0.2 m of their position, and the image is mostly background."""
    pts = [(3.0, 20.0), (6.0, -25.0), (9.0, 5.0)]
    tg = np.stack([target_at(radar, r, a) for r, a in pts])
    win = emulate_window(radar, tg, np.random.default_rng(5), amp=np.full(3, 3.0), impairments=Impairments())
    ap = build_aperture(radar, win.frames, win.t0_s, win.v_true_FR_m_s)
    img = beamformer(ap)
    norm = normalised_image(img, radar)
    g = CartesianGrid()
    assert norm.shape == (123, 246) and norm.min() >= 0 and norm.max() <= 1
    assert np.mean(norm > 0.05) < 0.1
    for p in tg:
        t = ap.target_in_image_frame(p)
        ix = np.abs(g.x_m - t[0]) <= 0.2
        iy = np.abs(g.y_m - t[1]) <= 0.2
        assert norm[np.ix_(ix, iy)].max() >= 0.9
    x = model_input(img, radar)
    assert x.shape == (64, 128) and x.dtype == np.float32 and 0 <= x.min() and x.max() <= 1


def test_cartesian_image_on_another_grid_is_refused(radar):
    img = CartesianImage(np.ones((10, 20)), CartesianGrid(nx=10, ny=20))
    with pytest.raises(ImagingError, match="asked for"):
        normalised_image(img, radar)


def test_run_image_writes_fig10(tmp_path):
    """`uavsar image` on point targets: a PNG, the gate's verdict, and a refusal that is reported."""
    from harness.snapshot.image import ImageCommandError, run_image

    # 0.2 m/s: below the paper's band, so the gate refuses it, and the images are still written
    res = run_image("points", tmp_path / "fig.png", seed=1, speed_m_s=0.2)
    assert (tmp_path / "fig.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not res["gate_accepted"] and res["gate_reasons"] == ["vy_too_slow"]
    assert res["image_shape"] == [123, 246]
    # aperture: 0.2 m/s over the 0.4796 s from first to last chirp + the 6.75 mm array span
    assert res["aperture_length_m"] == pytest.approx(0.2 * 0.4796 + 0.00675, abs=1e-3)
    with pytest.raises(ImageCommandError, match="speed_m_s"):
        run_image("points", tmp_path / "x.png", speed_m_s=0.0)
