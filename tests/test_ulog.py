"""harness.logs.ulog: PX4 ULogs read with pyulog, on real logs others recorded and crafted damage.

Logs (``tests/data/ulog/README.md``): ``sample_appended_multiple.ulg`` from pyulog's own tests
(a PX4 v1.6-era Pixhawk 4 Pro log with appended data), and ``sitl_hover_v1_15_3.ulg``, a PX4 v1.15.3
SITL hover flown by ``uavsar fly``, cut to its first 12 s and to the topics the reader uses (plus
PX4's ground truth and land detector). pyulog's larger test logs are read too when
``UAVSAR_PYULOG_LOGS`` names a folder that holds them (pyulog's ``test/`` folder).

The truth the tests use: the land detector says when the vehicle stood still (specific force =
gravity); PX4's ground-truth topics (``*_groundtruth``, from the simulator) say its attitude;
pyulog's raw rows give the counts; PX4's own conversion (``vehicle_imu`` -> ``sensor_combined``)
gives the fallback's values; crafted files give exact attitudes and velocities.
"""

from __future__ import annotations

import lzma
import os
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pyulog import ULog

from harness.logs.reader import LogWarning
from harness.logs.schema import LogError
from harness.logs.ulog import MAX_FORMAT_FIELDS, UlogData, UlogError, aid_source_summary, read_ulog
from uavsar.consistency import nis_band, nis_mean_band

DATA = Path(__file__).resolve().parent / "data" / "ulog"
G_M_S2 = 9.80665
COMMITTED = ("sitl_hover_v1_15_3.ulg", "sample_appended_multiple.ulg")
PYULOG_LOGS = ("sample.ulg", "sample_log_small.ulg", "sample_logging_tagged_and_default_params.ulg",
               "sample_px4_events.ulg")
"""pyulog's other test logs (0.9-4 MB each, BSD-3), read when ``UAVSAR_PYULOG_LOGS`` holds them."""


@pytest.fixture(scope="module")
def unpacked(tmp_path_factory) -> Path:
    """The committed logs, unpacked (they are stored xz-compressed)."""
    out = tmp_path_factory.mktemp("ulog")
    for name in COMMITTED:
        (out / name).write_bytes(lzma.decompress((DATA / f"{name}.xz").read_bytes()))
    return out


@pytest.fixture(params=COMMITTED + PYULOG_LOGS)
def log_path(request, unpacked) -> Path:
    name = request.param
    if name in COMMITTED:
        return unpacked / name
    folder = os.environ.get("UAVSAR_PYULOG_LOGS")
    if not folder or not (Path(folder) / name).is_file():
        pytest.skip(f"{name} not found: set UAVSAR_PYULOG_LOGS to a folder holding pyulog's test logs "
                    "(git clone https://github.com/PX4/pyulog; its test/ folder)")
    return Path(folder) / name


@pytest.fixture(scope="module")
def sitl(unpacked) -> Path:
    return unpacked / "sitl_hover_v1_15_3.ulg"


def _read(path: Path, **kw) -> tuple[UlogData, list[str]]:
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        d = read_ulog(path, **kw)
    return d, [str(x.message) for x in w if issubclass(x.category, LogWarning)]


def _raw(path: Path, topic: str) -> dict[str, np.ndarray] | None:
    u = ULog(str(path), [topic])
    return u.get_dataset(topic).data if any(d.name == topic for d in u.data_list) else None


def _R_from_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) from w, x, y, z quaternions, written out (the test's oracle)."""
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], axis=1)


# --------------------------------------------------------------------------------------------
# A minimal ULog writer for crafted files (PX4 dev guide, "ULog File Format")
# --------------------------------------------------------------------------------------------
_PACK = {"uint64_t": "Q", "int64_t": "q", "uint32_t": "I", "int32_t": "i", "uint16_t": "H", "int16_t": "h",
         "uint8_t": "B", "int8_t": "b", "float": "f", "double": "d", "bool": "?"}


def _msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _ulog_bytes(topics: dict[str, tuple[list[tuple[str, str]], list[dict]]], *, formats: tuple[str, ...] = (),
                t0_us: int = 1_000_000) -> bytes:
    """A ULog with ``topics`` = name -> (fields [(type, name)], rows [{field: value}]); arrays as
    ``float[3]`` with row values given as sequences. ``formats``: extra raw format strings."""
    out = bytearray(b"ULog\x01\x12\x35\x01" + struct.pack("<Q", t0_us))
    out += _msg("I", bytes([len("char[3] sys_name")]) + b"char[3] sys_name" + b"PX4")
    for f in formats:
        out += _msg("F", f.encode())
    for name, (fields, _) in topics.items():
        out += _msg("F", f"{name}:{''.join(f'{t} {n};' for t, n in fields)}".encode())
    data = []
    for msg_id, (name, (fields, rows)) in enumerate(topics.items()):
        out += _msg("A", struct.pack("<BH", 0, msg_id) + name.encode())
        for row in rows:
            b = bytearray(struct.pack("<H", msg_id))
            for t, n in fields:
                base, _, count = t.partition("[")
                vals = list(row[n]) if count else [row[n]]
                b += struct.pack("<" + _PACK[base] * len(vals), *vals)
            data.append((row["timestamp"], bytes(b)))
    for _, b in sorted(data, key=lambda x: x[0]):
        out += _msg("D", b)
    return bytes(out)


ODOMETRY_FIELDS = [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float[3]", "position"),
                   ("float[4]", "q"), ("float[3]", "velocity"), ("float[3]", "angular_velocity"),
                   ("uint8_t", "pose_frame"), ("uint8_t", "velocity_frame"), ("uint8_t", "reset_counter"),
                   ("int8_t", "quality")]
"""msg/VehicleOdometry.msg of PX4 v1.14-v1.15 (the variances left out: the reader does not use them)."""


def _yaw_pitch_wxyz(yaw: float, pitch: float) -> np.ndarray:
    """q_NB (w, x, y, z) of R_NB = Rz(yaw) Ry(pitch), from the half-angle products."""
    cy, sy, cp, sp = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    return np.array([cy * cp, -sy * sp, cy * sp, sy * cp])


# --------------------------------------------------------------------------------------------
# Real logs
# --------------------------------------------------------------------------------------------
def test_accel_reads_gravity_while_landed(log_path):
    """Standing still, a calibrated accelerometer reads |f| = g: the mean norm over the landed
    part (the land detector's, at most the first 2 s) within 0.45 m/s^2 of 9.80665. 0.45 is
    EKF2_ABL_LIM (0.4 m/s^2, the largest accelerometer bias ekf2 accepts, PX4 v1.15
    ekf2/module.yaml) plus 0.05 for g's change from the equator (9.780) to the poles (9.832). A
    field mix-up or a unit slip (gyro, g, delta velocity without its dt) is off by far more."""
    d, _ = _read(log_path)
    land = _raw(log_path, "vehicle_land_detected")
    if land is None:
        pytest.skip(f"{log_path.name} has no vehicle_land_detected: the test cannot tell when the vehicle stood still")
    t_land = (land["timestamp"].astype(np.int64) - d.t0_us) * 1e-6
    airborne = t_land[land["landed"] == 0]
    t_end = min(airborne[0] if len(airborne) else np.inf, d.imu.t_accel_s[0] + 2.0)
    still = d.imu.t_accel_s < t_end
    assert still.sum() >= 10, f"only {still.sum()} IMU samples before take-off"
    norm = np.linalg.norm(d.imu.accel_B_m_s2[still], axis=1).mean()
    assert abs(norm - G_M_S2) < 0.45, f"{log_path.name}: mean |f| at rest {norm:.3f} m/s^2"


def test_series_are_in_time_order_finite_and_unit(log_path):
    d, _ = _read(log_path)
    assert d.imu is not None and d.ekf2 is not None  # every one of these logs has them
    for s in (d.imu, d.baro, d.mag, d.ekf2):
        if s is None:
            continue
        assert np.all(np.diff(s.t_s) > 0), f"{s.topic}: times not strictly increasing"
        for name in ("gyro_B_rad_s", "accel_B_m_s2", "t_accel_s", "pressure_pa", "temperature_c", "mag_B_gauss",
                     "p_N", "v_N", "q_NB_xyzw", "v_B"):
            a = getattr(s, name, None)
            if a is not None:
                assert a.dtype == np.float64 and len(a) == len(s.t_s), f"{s.topic}.{name}"
                assert np.isfinite(a).all(), f"{s.topic}.{name} holds NaN or inf"
    if d.ekf2.q_NB_xyzw is not None:
        assert np.allclose(np.linalg.norm(d.ekf2.q_NB_xyzw, axis=1), 1.0, atol=1e-12)
    for a in d.aid_sources.values():
        assert np.all(np.diff(a.t_s) >= 0), f"{a.topic}: times out of order"


def test_parameters_messages_dropouts_and_version_are_the_logs(log_path):
    d, _ = _read(log_path)
    u = ULog(str(log_path))
    assert d.params == u.initial_parameters and len(d.params) > 100  # PX4 logs hold ~500-1000
    tagged = sum(len(v) for v in u.logged_messages_tagged.values())
    assert d.n_messages == len(u.logged_messages) + tagged
    assert len(d.messages) == min(d.n_messages, 200)
    if u.logged_messages:
        first = min(u.logged_messages, key=lambda m: m.timestamp)
        assert first.message in {m.text for m in d.messages}
    assert d.dropouts_ms == sum(x.duration for x in u.dropouts) and d.n_dropouts == len(u.dropouts)
    assert d.version["ver_sw"] == u.msg_info_dict["ver_sw"] and d.version["sys_name"] == "PX4"


def test_sitl_log_is_px4_v1_15_3(sitl):
    """The log was flown on PX4 v1.15.3 (commit 80171359, docs/px4.md), with the harness's parameters."""
    d, _ = _read(sitl)
    assert d.version["px4_version"] == "v1.15.3" and str(d.version["ver_sw"]).startswith("80171359")
    assert d.params["EKF2_OF_CTRL"] == 1 and d.params["EKF2_GPS_CTRL"] == 0  # flow on, GPS off (params file)
    assert d.topics["sensor_baro"] == 2  # instance 0 is read, the count says there are two
    assert d.imu.topic == "sensor_combined" and d.baro.topic == "vehicle_air_data"
    assert d.mag.topic == "vehicle_magnetometer" and d.ekf2.topic == "vehicle_local_position+vehicle_attitude"


def test_aid_source_counts_and_nis_are_the_raw_rows(sitl):
    d, _ = _read(sitl)
    # msg/EstimatorAidSource{1d,2d,3d}.msg (v1.15) list the topics of each dimension
    dof = {"baro_hgt": 1, "rng_hgt": 1, "fake_hgt": 1, "optical_flow": 2, "terrain_optical_flow": 2, "fake_pos": 2,
           "aux_global_position": 2, "mag": 3, "gravity": 3}
    assert {a.name for a in d.aid_sources.values()} == set(dof)
    u = ULog(str(sitl), list(d.aid_sources))
    for name, src in d.aid_sources.items():
        raw = u.get_dataset(name).data
        s = aid_source_summary(src)
        assert s["dof"] == dof[src.name]
        assert s["samples"] == len(raw["timestamp"])
        assert s["fused"] == int(raw["fused"].sum()) and s["rejected"] == int(raw["innovation_rejected"].sum())
        # the NIS, one row at a time (the obvious version)
        keys = ["innovation"] if s["dof"] == 1 else [f"innovation[{i}]" for i in range(s["dof"])]
        per_row = []
        for i in np.flatnonzero(raw["fused"]):
            nu = np.array([float(raw[k][i]) for k in keys])
            var = np.array([float(raw[k.replace("innovation", "innovation_variance")][i]) for k in keys])
            if np.isfinite(nu).all() and np.isfinite(var).all() and (var > 0).all():
                per_row.append(nu**2 / var)
        assert s["nis_n"] == len(per_row) and s["nis_excluded"] == s["fused"] - len(per_row)
        if per_row:
            nis = np.array(per_row)
            np.testing.assert_allclose(s["nis_mean_axes"], nis.mean(axis=0), rtol=1e-12)
            np.testing.assert_allclose(s["nis_sum_mean"], nis.sum(axis=1).mean(), rtol=1e-12)
            assert s["nis_sum_mean_band_95"] == list(nis_mean_band(len(per_row), s["dof"]))
    flow = aid_source_summary(d.aid_sources["estimator_aid_src_optical_flow"])
    assert flow["fused"] > 100  # the hover fused flow throughout (10 Hz)


def test_ekf2_attitude_agrees_with_ground_truth(sitl):
    """ekf2's attitude against the simulator's (PX4's ``vehicle_attitude_groundtruth``, read raw
    and turned into matrices by the test's own formula), at the nearest truth sample (200 Hz).

    Tilt (the body-down axis in NED): within 2 deg; measured 0.73 deg at most. A quaternion read
    in the wrong order puts a near-level body's down axis about 90 deg off (89 deg here).
    Heading, once ekf2 fuses the magnetometer (its first fused ``estimator_aid_src_mag`` sample,
    plus 0.5 s to converge): within 5 deg; measured -2.3 deg, the harness's field against the
    declination ekf2 assumes without GPS (``EKF2_MAG_DECL`` 0). A rotation in the wrong direction
    (``R_BN`` for ``R_NB``) reverses the heading (about 175 deg off here); the tilt alone would not
    show it at a hover's small angles."""
    d, _ = _read(sitl)
    gt = _raw(sitl, "vehicle_attitude_groundtruth")
    t_gt = (gt["timestamp_sample"].astype(np.int64) - d.t0_us) * 1e-6
    R_gt = _R_from_wxyz(np.stack([gt[f"q[{i}]"] for i in range(4)], 1).astype(float))
    e = d.ekf2
    q = e.q_NB_xyzw
    R = _R_from_wxyz(np.column_stack([q[:, 3], q[:, :3]]))
    j = np.clip(np.searchsorted(t_gt, e.t_s), 1, len(t_gt) - 1)
    j -= (e.t_s - t_gt[j - 1]) < (t_gt[j] - e.t_s)  # nearest truth sample
    R_gt = R_gt[j]
    cos = np.einsum("ni,ni->n", R[:, :, 2], R_gt[:, :, 2])
    tilt_err_deg = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert tilt_err_deg.max() < 2.0, f"max tilt error {tilt_err_deg.max():.2f} deg"
    mag = d.aid_sources["estimator_aid_src_mag"]
    aligned = e.t_s > mag.t_s[mag.fused][0] + 0.5
    assert aligned.sum() > 100
    yaw_err = np.degrees(np.arctan2(R[:, 1, 0], R[:, 0, 0]) - np.arctan2(R_gt[:, 1, 0], R_gt[:, 0, 0]))
    yaw_err = (yaw_err[aligned] + 180.0) % 360.0 - 180.0
    assert np.abs(yaw_err).max() < 5.0, f"max heading error {np.abs(yaw_err).max():.1f} deg"
    # and the body velocity the reader derived is R_NB^T v_N with that attitude
    np.testing.assert_allclose(e.v_B, np.einsum("nji,nj->ni", R, e.v_N), atol=1e-9)


def test_vehicle_imu_fallback_is_px4s_own_conversion(sitl, tmp_path):
    """Without sensor_combined the IMU comes from vehicle_imu (delta / dt at timestamp_sample),
    which is how PX4's sensors module makes sensor_combined: where both have a sample at the same
    time they agree to float32 precision (relative 1e-6)."""
    d_full, _ = _read(sitl)
    u = ULog(str(sitl))
    u.data_list[:] = [x for x in u.data_list if x.name != "sensor_combined"]
    p = tmp_path / "no_sensor_combined.ulg"
    u.write_ulog(str(p))
    d, _ = _read(p)
    assert d.imu.topic == "vehicle_imu" and len(d.imu.t_s) >= 20
    idx = np.searchsorted(d_full.imu.t_s, d.imu.t_s)
    same = d_full.imu.t_s[np.minimum(idx, len(d_full.imu.t_s) - 1)] == d.imu.t_s
    assert same.sum() == len(d.imu.t_s)  # every vehicle_imu sample has its sensor_combined twin
    np.testing.assert_allclose(d.imu.gyro_B_rad_s, d_full.imu.gyro_B_rad_s[idx], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(d.imu.accel_B_m_s2, d_full.imu.accel_B_m_s2[idx], rtol=1e-6, atol=1e-5)


def test_truncated_log_reads_what_is_there_and_warns(sitl, tmp_path):
    """PX4 killed mid-flight: the file cut at 60 % reads up to the cut and warns with counts."""
    raw = sitl.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(raw[: int(0.6 * len(raw))])
    full, _ = _read(sitl)
    d, w = _read(cut)
    assert d.truncated
    line = next(x for x in w if "truncated log" in x)
    assert line.startswith("cut.ulg: ") and "\n" not in line and "bytes unread" in line and "samples of" in line
    assert 0.3 * len(full.imu.t_s) < len(d.imu.t_s) < len(full.imu.t_s)
    np.testing.assert_array_equal(d.imu.t_s, full.imu.t_s[: len(d.imu.t_s)])  # what is read is what was there
    assert not full.truncated


# --------------------------------------------------------------------------------------------
# Crafted files: exact frames, damaged rows
# --------------------------------------------------------------------------------------------
def test_odometry_velocity_frames_and_quaternion_order(tmp_path):
    """vehicle_odometry with q_NB for yaw 90 deg, pitch 10 deg (w, x, y, z as PX4 logs it): body
    forward is then east and tilted down by 10 deg, so v_B = (1, 0, 0) is v_N = (0, cos 10, -sin 10);
    one row gives the velocity in body FRD, one in NED."""
    yaw, pitch = np.pi / 2, np.radians(10.0)
    q = _yaw_pitch_wxyz(yaw, pitch)
    v_N_true = np.array([0.0, np.cos(pitch), -np.sin(pitch)])
    rows = [{"timestamp": 1_100_000 + 10_000 * i, "timestamp_sample": 1_100_000 + 10_000 * i,
             "position": (1.0, 2.0, -3.0), "q": q, "velocity": v, "angular_velocity": (0.0, 0.0, 0.0),
             "pose_frame": 1, "velocity_frame": frame, "reset_counter": 0, "quality": 0}
            for i, (v, frame) in enumerate([((1.0, 0.0, 0.0), 3), (tuple(v_N_true), 1)])]
    p = tmp_path / "odom.ulg"
    p.write_bytes(_ulog_bytes({"vehicle_odometry": (ODOMETRY_FIELDS, rows)}))
    d, w = _read(p)
    e = d.ekf2
    assert e.topic == "vehicle_odometry" and not w
    np.testing.assert_allclose(e.t_s, [0.1, 0.11])
    # float32 in the file: 1e-6
    np.testing.assert_allclose(e.q_NB_xyzw, np.tile([q[1], q[2], q[3], q[0]], (2, 1)), atol=1e-6)
    np.testing.assert_allclose(e.v_N, np.tile(v_N_true, (2, 1)), atol=1e-6)
    np.testing.assert_allclose(e.v_B, np.tile([1.0, 0.0, 0.0], (2, 1)), atol=1e-6)
    np.testing.assert_allclose(e.p_N, np.tile([1.0, 2.0, -3.0], (2, 1)), atol=1e-6)


def test_local_position_takes_the_attitude_slerped_onto_its_stamps(tmp_path):
    """vehicle_local_position between two vehicle_attitude samples (yaw 0 and 90 deg): at the middle
    the attitude is yaw 45 deg, so v_N = (1, 1, 0)/sqrt 2 is v_B = (1, 0, 0); the row before the
    first attitude sample is dropped and counted."""
    att_fields = [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float[4]", "q")]
    lp_fields = [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample")] + [
        ("float", k) for k in ("x", "y", "z", "vx", "vy", "vz", "heading")]
    att = [{"timestamp": t, "timestamp_sample": t, "q": _yaw_pitch_wxyz(yaw, 0.0)}
           for t, yaw in ((1_200_000, 0.0), (1_400_000, np.pi / 2))]
    s = np.sqrt(0.5)
    lp = [{"timestamp": t, "timestamp_sample": t, "x": 0.0, "y": 0.0, "z": -1.0, "vx": s, "vy": s, "vz": 0.0,
           "heading": np.pi / 4} for t in (1_100_000, 1_300_000)]
    p = tmp_path / "lpos.ulg"
    p.write_bytes(_ulog_bytes({"vehicle_attitude": (att_fields, att), "vehicle_local_position": (lp_fields, lp)}))
    d, _ = _read(p)
    e = d.ekf2
    assert e.topic == "vehicle_local_position+vehicle_attitude" and e.n_outside_attitude == 1
    np.testing.assert_allclose(e.t_s, [0.3])
    np.testing.assert_allclose(e.v_B, [[1.0, 0.0, 0.0]], atol=1e-6)
    np.testing.assert_allclose(e.heading_rad, [np.pi / 4], atol=1e-6)


def test_bad_rows_are_dropped_sorted_and_counted(tmp_path):
    """vehicle_air_data with a NaN pressure, a repeated sample time and one sample out of order."""
    fields = [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float", "baro_alt_meter"),
              ("float", "baro_temp_celcius"), ("float", "baro_pressure_pa")]
    samples = [1_100_000, 1_200_000, 1_200_000, 1_400_000, 1_300_000, 1_500_000]  # repeat, then out of order
    rows = [{"timestamp": 1_100_000 + 100_000 * i, "timestamp_sample": ts, "baro_alt_meter": 100.0 + i,
                 "baro_temp_celcius": 20.0, "baro_pressure_pa": float("nan") if i == 5 else 101_000.0 - i}
            for i, ts in enumerate(samples)]
    p = tmp_path / "baro.ulg"
    p.write_bytes(_ulog_bytes({"vehicle_air_data": (fields, rows)}))
    d, w = _read(p)
    assert any("vehicle_air_data: 1 of 6 rows with NaN or inf" in x for x in w)
    assert any("vehicle_air_data: 1 rows out of time order (sorted)" in x for x in w)
    assert any("vehicle_air_data: 1 rows with a repeated time stamp dropped" in x for x in w)
    np.testing.assert_allclose(d.baro.t_s, [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(d.baro.alt_m, [100.0, 101.0, 104.0, 103.0])  # sorted by sample time, first kept
    assert d.imu is None and d.mag is None and d.ekf2 is None and d.aid_sources == {}


# --------------------------------------------------------------------------------------------
# Refused inputs: one line naming the file
# --------------------------------------------------------------------------------------------
def _refused(path: Path, match: str, **kw) -> str:
    with pytest.raises(UlogError) as ei:
        read_ulog(path, **kw)
    msg = str(ei.value)
    assert path.name in msg and "\n" not in msg and match in msg, msg
    assert isinstance(ei.value, LogError)  # the CLI's exit 2
    return msg


def test_empty_random_directory_missing_and_too_big_are_refused(tmp_path, sitl, monkeypatch):
    (tmp_path / "empty.ulg").write_bytes(b"")
    _refused(tmp_path / "empty.ulg", "empty file")
    (tmp_path / "noise.ulg").write_bytes(np.random.default_rng(7).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    _refused(tmp_path / "noise.ulg", "not a readable ULog")
    (tmp_path / "dir.ulg").mkdir()
    _refused(tmp_path / "dir.ulg", "is a directory")
    _refused(tmp_path / "missing.ulg", "no such file")
    _refused(sitl, "over the limit of 1000 (MAX_ULOG_BYTES)", max_bytes=1000)
    import harness.logs.ulog as ulog_mod

    monkeypatch.setattr(ulog_mod, "MAX_ULOG_BYTES", 2000)
    _refused(sitl, "over the limit of 2000")


def test_definitions_without_data_are_refused(tmp_path, sitl):
    head = ULog(str(sitl), parse_header_only=True)
    cut = tmp_path / "defs_only.ulg"
    cut.write_bytes(sitl.read_bytes()[:4096])  # inside the definitions (formats, parameters)
    assert head.message_formats  # the full log has its formats there
    _refused(cut, "no logged topics")


def test_format_bombs_are_refused_before_pyulog_expands_them(tmp_path):
    """Two small formats nesting arrays of 65,535 would flatten to 4e9 fields; a format that
    contains itself recurses without end."""
    p = tmp_path / "bomb.ulg"
    p.write_bytes(_ulog_bytes({}, formats=("inner:float[65535] x;", "outer:uint64_t timestamp;inner[65535] y;")))
    _refused(p, f"flattens to over {MAX_FORMAT_FIELDS} fields")
    p2 = tmp_path / "loop.ulg"
    p2.write_bytes(_ulog_bytes({}, formats=("a:uint64_t timestamp;b x;", "b:a y;")))
    _refused(p2, "contains itself")
    p3 = tmp_path / "deep.ulg"  # a chain of distinct formats deeper than Python's recursion limit
    p3.write_bytes(_ulog_bytes({}, formats=tuple(f"f{i}:f{i + 1} x;" for i in range(3000)) + ("f3000:float x;",)))
    _refused(p3, "nest over")
    # one subscription of 60,000 fields repeated 20 times: each expansion passes, together 1.2e6
    p4 = tmp_path / "subscriptions.ulg"
    fmt = "wide:uint64_t timestamp;float[59999] x;"
    p4.write_bytes(_ulog_bytes({}, formats=(fmt,)) + b"".join(
        _msg("A", struct.pack("<BH", i, i) + b"wide") for i in range(20)))
    _refused(p4, "MAX_SUBSCRIBED_FIELDS")


def test_a_definitions_record_past_the_end_ends_in_a_refusal(tmp_path):
    """A corrupt record header (type 0) claiming more bytes than are left: pyulog 1.3.0 steps back
    by its claimed length plus 2 to resume one byte on, which lands five 20-byte records back, so
    it parses the same records again for ever (before the file's start it fails with EINVAL
    instead). The read budget ends the loop."""
    info = b"".join(_msg("I", bytes([12]) + b"int32_t k" + str(i).encode().ljust(3, b"_") + struct.pack("<i", i))
                    for i in range(20))
    assert len(info) == 20 * 20
    p = tmp_path / "loop_back.ulg"
    p.write_bytes(_ulog_bytes({}) + info + struct.pack("<HB", 5 * 20 + 1, 0))
    _refused(p, "READ_BUDGET_FACTOR")
    p.write_bytes(b"ULog\x01\x12\x35\x01" + struct.pack("<Q", 0) + struct.pack("<HB", 500, 0))
    _refused(p, "OSError")


PROPS = settings(max_examples=int(os.environ.get("UAVSAR_PROPERTY_EXAMPLES", "60")), deadline=3000, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@PROPS
@given(tail=st.binary(max_size=3000))
def test_any_bytes_after_the_magic_return_or_refuse(tmp_path, tail):
    p = tmp_path / "fuzz.ulg"
    p.write_bytes(b"ULog\x01\x12\x35\x01" + tail)
    try:
        d, _ = _read(p)
    except UlogError as e:
        assert "fuzz.ulg" in str(e) and "\n" not in str(e)
    else:
        assert isinstance(d, UlogData)


@PROPS
@given(data=st.data())
def test_damaged_real_log_returns_or_refuses(tmp_path, sitl, data):
    raw = bytearray(sitl.read_bytes()[: data.draw(st.sampled_from([20_000, 120_000]))])
    for _ in range(data.draw(st.integers(1, 12))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    p = tmp_path / "damaged.ulg"
    p.write_bytes(bytes(raw))
    try:
        d, w = _read(p)
    except UlogError as e:
        assert "damaged.ulg" in str(e) and "\n" not in str(e)
    else:
        assert all(x.startswith("damaged.ulg: ") and "\n" not in x for x in w)
        for s in (d.imu, d.baro, d.mag, d.ekf2):
            if s is not None:
                assert np.all(np.diff(s.t_s) > 0)


# --------------------------------------------------------------------------------------------
# uavsar.consistency: the bands
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n, dof", [(1, 1), (20, 2), (200, 3)])
def test_nis_bands_hold_95_percent_of_consistent_draws(n, dof):
    """Means of n chi-square(dof) draws (a consistent filter's NIS) fall inside nis_mean_band
    95 % of the time: 4000 trials, so within 3 binomial sigmas (0.0103) of 0.95."""
    rng = np.random.default_rng(19)
    means = rng.chisquare(dof, size=(4000, n)).mean(axis=1)
    lo, hi = nis_mean_band(n, dof)
    inside = np.mean((means >= lo) & (means <= hi))
    assert abs(inside - 0.95) < 3 * np.sqrt(0.95 * 0.05 / 4000), inside
    assert nis_band(dof) == nis_mean_band(1, dof)
    assert lo < dof < hi


def test_raw_topics_are_pyulogs_rows_and_only_those_asked(sitl, tmp_path):
    """`read_ulog_topics` (the field replay's ekf2 topics) gives pyulog's own arrays for the topics asked,
    nothing else, and refuses what `read_ulog` refuses."""
    from harness.logs.ulog import read_ulog_topics

    asked = ("estimator_aid_src_rng_hgt", "vehicle_attitude", "no_such_topic")
    got = read_ulog_topics(sitl, asked)
    assert set(got) == {"estimator_aid_src_rng_hgt", "vehicle_attitude"}
    u = ULog(str(sitl), list(asked[:2]))
    for name in got:
        raw = u.get_dataset(name).data
        assert set(got[name]) == set(raw)
        np.testing.assert_array_equal(got[name]["timestamp"], raw["timestamp"])
    empty = tmp_path / "empty.ulg"
    empty.write_bytes(b"")
    with pytest.raises(UlogError, match="empty.ulg"):
        read_ulog_topics(empty, asked)


def test_ekf2_flow_nis_from_innovations_when_its_aid_source_was_not_logged(tmp_path):
    """PX4 v1.15 SITL leaves the optical-flow aid source out of the ULog when flow starts after the
    logger; the flight report then takes the flow's NIS from ekf2's innovation topics, each flow sample
    once (the topic repeats it at every filter update) and only while flow fusion is on."""
    from harness.autopilots.px4.consistency import ekf2_fusion_summary

    f2 = [("uint64_t", "timestamp"), ("float[2]", "flow")]
    innov = [0.1, -0.2, 0.3, 0.05, -0.1]  # x innovations of five flow samples; y = -x / 2
    rows_i, rows_v, flags = [], [], []
    for k, x in enumerate(innov):
        for rep in range(3):  # each sample held over three filter updates
            t = 1_000_000 + (3 * k + rep) * 10_000
            rows_i.append({"timestamp": t, "flow": (x, -x / 2)})
            rows_v.append({"timestamp": t, "flow": (0.01, 0.04)})
    flags = [{"timestamp": 1_000_000, "cs_opt_flow": 0}, {"timestamp": 1_025_000, "cs_opt_flow": 1}]
    p = tmp_path / "flow.ulg"
    p.write_bytes(_ulog_bytes({"estimator_innovations": (f2, rows_i), "estimator_innovation_variances": (f2, rows_v),
                               "estimator_status_flags": ([("uint64_t", "timestamp"), ("bool", "cs_opt_flow")], flags),
                               "sensor_combined": ([("uint64_t", "timestamp")], [{"timestamp": 1_000_000}])}))
    s = ekf2_fusion_summary(p)["optical_flow"]
    used = np.array(innov[1:])  # the first sample was before flow fusion began (flags on at 25 ms)
    assert s["samples"] == 4 and s["dof"] == 2
    np.testing.assert_allclose(s["nis_mean_axes"], [np.mean(used**2 / 0.01), np.mean((used / 2) ** 2 / 0.04)], rtol=1e-5)
