"""``harness.replay.estimate``: the estimators on user files (DCA1000 ADC, CSV/NPZ/bag clouds).

Truth in the loop: ADC frames are synthesised for a point reflector at a known range and
written in the DCA1000 layout; point clouds are drawn from eq. (1) for a known velocity.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.logs.captures import CaptureError, read_point_clouds
from harness.replay.estimate import estimate_altitude_file, estimate_velocity_file
from radar_emulator.adc import ConstantVelocityPose, Impairments, PointScatterers, synthesize_adc
from radar_emulator.dca1000 import write_dca1000
from uavsar.radar_config import iwr6843_ods

BAG = "ti_mmwave_rospkg_demo/demo_ti_mmwave_rospkg_format.bag"


def _adc_frames(ranges_m, rng):
    """One ODS frame per range: a reflector straight down the boresight (radar x) at that range."""
    radar = iwr6843_ods()
    out = []
    for r in ranges_m:
        pose = ConstantVelocityPose((0.0, 0.0, 0.0))  # radar frame = world frame
        scat = PointScatterers(np.array([[r, 0.0, 0.0]]), np.array([0.3]))
        out.append(synthesize_adc(radar, pose, 0.0, scat, rng, Impairments()).adc_CVS)
    return np.stack(out)


def test_altitude_from_dca1000_capture(tmp_path, rng):
    ranges = [1.20, 1.23, 1.26, 1.29]  # 3 cm per frame: inside the tracker's gate
    path = tmp_path / "adc.bin"
    write_dca1000(path, _adc_frames(ranges, rng))
    rows = list(estimate_altitude_file(path, radar="iwr6843-ods"))
    assert [r["frame"] for r in rows] == [0, 1, 2, 3]
    assert np.allclose([r["t_s"] for r in rows], 0.1 * np.arange(4))  # preset frame period 100 ms
    for r, truth in zip(rows, ranges):
        assert r["valid"] and r["reason"] == ""
        # a single tone at SNR > 25 dB: ZoomFFT + parabola within 3 mm (altimeter tests: 2 mm);
        # the coarse bin within half a bin (3.1 cm)
        assert abs(r["range_m"] - truth) < 3e-3
        assert abs(r["range_fft_m"] - truth) <= iwr6843_ods().chirp.range_bin_m / 2 + 1e-9
        assert 0 < r["quality"] <= 1
    json.dumps(rows)  # JSON-ready


def test_altitude_bad_frames_flagged_not_raised(tmp_path, rng):
    frames = _adc_frames([1.5, 1.5], rng)
    frames[1] = 0  # all-zero frame
    path = tmp_path / "adc.npz"
    np.savez(path, adc_CVS=frames)
    rows = list(estimate_altitude_file(path))
    assert rows[0]["valid"] and not rows[1]["valid"]
    assert rows[1]["reason"].startswith("all_zero") and rows[1]["range_m"] is None


def test_altitude_wrong_size_file_and_cfg_errors(tmp_path):
    path = tmp_path / "short.bin"
    path.write_bytes(b"\x00" * 1000)
    with pytest.raises(CaptureError, match="whole number of frames"):
        list(estimate_altitude_file(path))
    with pytest.raises(CaptureError, match="no such capture"):
        list(estimate_altitude_file(tmp_path / "missing.bin"))
    with pytest.raises(CaptureError):
        list(estimate_altitude_file(path, cfg=tmp_path / "missing.cfg"))
    with pytest.raises(CaptureError):
        list(estimate_altitude_file(path, radar="no-such-radar"))


def _cloud(v_R, n, rng, outlier_frac=0.1):
    """Static points in the front radar's FOV with Doppler from eq. (1), plus uniform outliers."""
    az = rng.uniform(-1.0, 1.0, n)
    el = rng.uniform(-0.3, 0.3, n)
    r = rng.uniform(1.0, 8.0, n)
    u = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    d = -(u @ v_R) + rng.normal(0, 0.01, n)
    k = int(outlier_frac * n)
    d[:k] = rng.uniform(-1.2, 1.2, k)
    return np.column_stack([r[:, None] * u, d, rng.uniform(10, 30, n)])


def test_velocity_from_csv_and_npz_agree_with_truth(tmp_path, rng):
    truths = [np.array([0.5, 0.2, 0.0]), np.array([-0.3, 0.4, 0.1])]
    clouds = [_cloud(v, 120, rng) for v in truths]
    csv_path = tmp_path / "pc.csv"
    lines = ["frame,t_s,x,y,z,v,snr"]
    for k, c in enumerate(clouds):
        lines += [f"{k},{0.1 * k},{p[0]},{p[1]},{p[2]},{p[3]},{p[4]}" for p in c]
    csv_path.write_text("\n".join(lines) + "\n")
    npz_path = tmp_path / "pc.npz"
    np.savez(npz_path, frame_0=clouds[0], frame_1=clouds[1][:, :4])
    for path in (csv_path, npz_path):
        rows = list(estimate_velocity_file(path, radar="iwr1843", solver="mlesac_wls_3d"))
        assert len(rows) == 2
        for r, v in zip(rows, truths):
            assert r["valid"], r["reason"]
            est = np.array([r["vx_m_s"], r["vy_m_s"], r["vz_m_s"]])
            # 108 inliers with 1 cm/s Doppler noise: LSQ error ~ 0.01 / sqrt(108) x cond(H) ~ 1e-2
            assert np.linalg.norm(est - v) < 0.03, (path.suffix, est, v)
            assert r["inlier_ratio"] > 0.8
        assert rows[1]["t_s"] == pytest.approx(0.1)
        json.dumps(rows)


def test_velocity_bad_frames_flagged(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, f0=np.zeros((0, 4)), f1=np.full((20, 4), np.nan), f2=np.ones((30, 3)), f3=np.ones((25, 5)))
    rows = list(estimate_velocity_file(path))
    assert [r["valid"] for r in rows] == [False] * 4
    assert rows[0]["reason"].startswith("too_few_points")
    assert rows[2]["reason"].startswith("wrong_shape")
    assert rows[3]["reason"].startswith("too_few_points")  # 25 duplicates of one point
    assert all(r["vx_m_s"] is None for r in rows)


def test_csv_missing_columns_and_unknown_solver(tmp_path):
    p = tmp_path / "pc.csv"
    p.write_text("frame,x,y,z,v\n0,1,2,3,4\n")
    with pytest.raises(CaptureError, match="t_s"):
        read_point_clouds(p)
    p.write_text("frame,t_s,x,y,z,v\n0,0,1,0,0,0.1\n")
    with pytest.raises(CaptureError, match="unknown solver"):
        list(estimate_velocity_file(p, solver="nope"))


def test_velocity_from_real_bag(realdata):
    """All 412 scans of the real bag: one valid, finite row per scan (no truth; see the benchmark)."""
    rows = list(estimate_velocity_file(realdata / BAG, radar="iwr6843-ods"))
    assert len(rows) == 412
    valid = [r for r in rows if r["valid"]]
    assert len(valid) / len(rows) > 0.95
    assert all(np.isfinite([r["vx_m_s"], r["vy_m_s"], r["vz_m_s"]]).all() for r in valid)
    assert all(b["t_s"] > a["t_s"] for a, b in zip(rows, rows[1:]))
    with pytest.raises(CaptureError, match="no topic"):
        list(estimate_velocity_file(realdata / BAG, topic="/nope"))


def test_csv_rows_carry_the_files_frame_numbers_and_flag_nan(tmp_path, rng):
    """Frames 7, 12, 40 come out as 7, 12, 40 (not 0, 1, 2); quoted cells are one field; a frame
    with a NaN detection is a flagged no-estimate, never estimated from the rest unannounced."""
    v = np.array([0.5, 0.2, 0.0])
    lines = ["frame,t_s,x,y,z,v,snr"]
    for k in (7, 12, 40):
        c = _cloud(v, 60, rng)
        if k == 12:
            c[3, 2] = np.nan
        lines += [f'"{k}",{0.1 * k},{p[0]},{p[1]},{p[2]},"{p[3]}",{p[4]}' for p in c]
    path = tmp_path / "pc.csv"
    path.write_text("\n".join(lines) + "\n")
    rows = list(estimate_velocity_file(path, solver="mlesac_wls_3d"))
    assert [r["frame"] for r in rows] == [7, 12, 40]
    assert rows[0]["valid"] and rows[2]["valid"]
    assert not rows[1]["valid"] and rows[1]["reason"] == "not_finite: 1 of 60 detections have NaN or inf (first: detection 3)"
    assert rows[1]["n_points"] == 60 and rows[1]["vx_m_s"] is None


def test_csv_bad_rows_refused_never_joined(tmp_path):
    """An empty frame cell used to join the row to another frame; now the file is refused at that line."""
    path = tmp_path / "pc.csv"
    path.write_text("frame,t_s,x,y,z,v\n0,0,1,0,0,0.1\n,0,2,0,0,0.2\n1,0.1,1,0,0,0.1\n")
    with pytest.raises(CaptureError, match="pc.csv: line 3: frame cell empty"):
        list(estimate_velocity_file(path))
    path.write_text("frame,t_s,x,y,z,v\n1,0,1,0,0,0.1\n0,0.1,1,0,0,0.1\n")
    with pytest.raises(CaptureError, match="line 3: frame 0 after frame 1"):
        list(estimate_velocity_file(path))


def test_npz_frame_numbers_from_keys(tmp_path):
    np.savez(tmp_path / "a.npz", scan_3=np.zeros((0, 4)), scan_10=np.zeros((0, 4)))
    assert [r["frame"] for r in estimate_velocity_file(tmp_path / "a.npz")] == [3, 10]
    np.savez(tmp_path / "b.npz", left=np.zeros((0, 4)), right=np.zeros((0, 4)))
    assert [r["frame"] for r in estimate_velocity_file(tmp_path / "b.npz")] == [0, 1]


def test_altitude_streams_a_large_capture(tmp_path):
    """The first row of a 3 GB capture comes out before the rest of the file is read."""
    radar = iwr6843_ods()
    per_frame = 4 * int(np.prod(radar.adc_shape))
    path = tmp_path / "big.bin"
    with open(path, "wb") as f:
        f.truncate((3_000_000_000 // per_frame) * per_frame)
    rows = estimate_altitude_file(path)
    first = next(rows)
    assert first["frame"] == 0 and not first["valid"] and first["reason"].startswith("all_zero")
    rows.close()
