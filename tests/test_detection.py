"""CFAR detection on the synthetic-array image and the point cloud it gives (#23)."""

from __future__ import annotations

import numpy as np
import pytest

from harness.bench.imaging import emulate_window, target_at
from radar_emulator.adc import Impairments
from uavsar.radar_config import iwr1843
from uavsar.sar.beamformers import AngleGrid, DelayAndSum
from uavsar.sar.detection import CfarConfig, CfarKind, DetectionError, cfar_2d, detect_points
from uavsar.sar.geometry import build_aperture
from uavsar.sar.tapers import ApertureWeighting, Taper

RADAR = iwr1843()


@pytest.mark.parametrize("kind", [CfarKind.CA, CfarKind.OS])
def test_false_alarm_rate_is_the_design_on_exponential_noise(kind):
    """Independent exponential cells (square-law noise): the realised false-alarm rate is the design
    1e-3 within 4 binomial sigma (250 000 interior cells: 250 expected, sigma 16)."""
    cfg = CfarConfig(kind=kind, pfa=1e-3, peaks_only=False)
    z = np.random.default_rng(0).exponential(2.5, size=(520, 520))
    det = cfar_2d(z, cfg).det[10:-10, 10:-10]
    n, p = det.size, cfg.pfa
    assert abs(det.sum() - n * p) < 4 * np.sqrt(n * p * (1 - p))


def test_os_threshold_solves_rohlings_equation():
    cfg = CfarConfig(kind=CfarKind.OS, pfa=1e-4)
    N, k, a = cfg.n_train, cfg.os_rank, cfg.alpha
    i = np.arange(k)
    assert np.prod((N - i) / (N - i + a)) == pytest.approx(1e-4, rel=1e-6)
    ca = CfarConfig(pfa=1e-4)
    assert (1 + ca.alpha / ca.n_train) ** (-ca.n_train) == pytest.approx(1e-4, rel=1e-9)


def test_cfar_finds_emulated_targets_and_places_them_in_the_radar_frame():
    """Four point targets (ranges 3-10 m, -35..30 deg, receiver noise): OS-CFAR on the tapered
    (Taylor, density-equalised: sidelobes < -30 dB) DAS image on a 0.25 deg grid detects each within
    one range bin (0.137 m) and 0.5 deg; in the radar frame the points lie within 0.15 m + r * 0.5 deg of
    the truth. Without blanking the targets' own angular sidelobes (-35 to -64 dB, 80 dB over the
    noise) are detected along their range rows (measured 156 detections), none elsewhere; with
    sidelobe blanking at 28 dB (under the taper's -32 dB PSL) at most a few remain."""
    pts = [(3.0, 20.0), (5.5, -35.0), (7.0, 5.0), (10.0, 30.0)]
    tg = np.stack([target_at(RADAR, r, a) for r, a in pts])
    win = emulate_window(RADAR, tg, np.random.default_rng(2), amp=np.array([1.0, 1.5, 2.0, 3.0]), impairments=Impairments())
    ap = build_aperture(RADAR, win.frames, win.t0_s, win.v_true_FR_m_s)
    img = DelayAndSum(angles=AngleGrid(-60.0, 0.25, 481), weighting=ApertureWeighting(Taper.TAYLOR))(ap)
    raw = detect_points(img, CfarConfig(kind=CfarKind.OS, pfa=1e-5, guard=(2, 4), train=(4, 10)), origin_R=ap.origin_R)
    r_raw = np.hypot(*(raw.xy_P2 - ap.origin_R[:2]).T)
    on_rows = np.min(np.abs(r_raw[:, None] - np.array([r for r, _ in pts])[None, :]), axis=1) < 0.3
    assert raw.xy_P2.shape[0] > 20 and on_rows.all()  # sidelobes along the target rows, nothing else
    cloud = detect_points(img, CfarConfig(kind=CfarKind.OS, pfa=1e-5, guard=(2, 4), train=(4, 10), row_dynamic_range_db=28.0),
                          origin_R=ap.origin_R)
    assert cloud.xy_P2.shape[1] == 2 and np.all(np.isfinite(cloud.snr_db_P))
    for (r, a), p in zip(pts, tg):
        d = np.hypot(*(cloud.xy_P2 - p[:2]).T)
        assert d.min() < 0.15 + r * np.deg2rad(0.5), (r, a, d.min())
    assert cloud.xy_P2.shape[0] <= len(pts) + 4


def test_bad_configuration_and_image_are_named():
    with pytest.raises(DetectionError, match="pfa"):
        CfarConfig(pfa=0.0)
    with pytest.raises(DetectionError, match="training"):
        CfarConfig(guard=(0, 0), train=(0, 0))
    with pytest.raises(DetectionError, match="2-D"):
        cfar_2d(np.zeros(10))
