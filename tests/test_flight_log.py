"""Flight log: MCAP round trip of every message type, killed writers, damaged and odd logs, db3."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from harness.logs.reader import FlightLogReader, LogWarning, MissingTopicError
from harness.logs.schema import (
    AdcRecord,
    ImuRecord,
    LogError,
    MsgType,
    Topic,
    UnknownRecord,
    msgdef,
    typestore,
)
from harness.logs.writer import FlightLogWriter
from uavsar.measurements import FlowMeasurement, RangeMeasurement

REPO = Path(__file__).resolve().parents[1]


def _flow(t: float) -> FlowMeasurement:
    return FlowMeasurement(t, 0.1, 0.01, -0.02, 0.001, 0.002, 0.003, 200, 1.5, True, "", (0.3, -0.1, 0.0))


def _write_all(path: Path, rng: np.random.Generator, n: int = 20) -> dict:
    truth: dict = {"points": [], "adc": [], "p": [], "img": [], "map": []}
    with FlightLogWriter(path, flush_period_s=0.3) as w:
        for k in range(n):
            t = 0.1 * k
            w.write_imu(t, [0.1, 0.2, -9.8], [0.01, -0.02, 0.03], q=[0, 0, np.sin(0.1 * k), np.cos(0.1 * k)])
            pts = rng.normal(size=(11, 5)).astype(np.float32)
            truth["points"].append(pts)
            w.write_points(Topic.RADAR_FRONT_POINTS, t, pts)
            w.write_points(Topic.RADAR_DOWN_POINTS, t, pts[:3])
            adc = (rng.integers(-2000, 2000, (4, 3, 8)) + 1j * rng.integers(-2000, 2000, (4, 3, 8))).astype(np.complex64)
            truth["adc"].append(adc)
            from uavsar.radar_config import preset

            w.write_adc(Topic.RADAR_DOWN_ADC, t, "IWR6843-ODS", adc, preset("iwr6843-ods"))
            w.write_flow(t, _flow(t))
            w.write_range(t, RangeMeasurement(t, 2.0 + 0.01 * k, 0.2, 9.0, 80, True))
            p = np.array([k, -k, -2.0])
            truth["p"].append(p)
            yaw = 0.2 * k
            w.write_odometry(Topic.TRUTH_ODOMETRY, t, p, [1.0, 0.5, -0.1], [0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])
            w.write_odometry(Topic.AUTOPILOT_ODOMETRY, t, p + 0.1, [1.0, 0.5, 0.0], [0, 0, 0, 1])
            img = rng.random((6, 5)).astype(np.float32)
            truth["img"].append(img)
            w.write_image(t, img)
            w.write_sar_points(t, pts[:4])
            w.write_sar_window(t, accepted=k % 3 == 0, reason="" if k % 3 == 0 else "vx_too_large",
                               t_start_s=t - 1, t_end_s=t, n_frames=10)
            occ = rng.integers(-1, 101, (4, 7)).astype(np.int8)  # rows y, columns x: not square, so a transpose shows
            truth["map"].append(occ)
            for topic in (Topic.MAP_UNET, Topic.MAP_CFAR, Topic.MAP_LIDAR):
                w.write_occupancy_grid(topic, t, occ, 0.2, (-3.0 + k, 1.5))
            tt = np.linspace(0.0, t, 3)
            for topic in (Topic.TRUTH_PATH, Topic.AUTOPILOT_PATH):
                w.write_path(topic, t, tt, np.stack([p, p + 1, p + 2]), np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
            w.write_checks(t, {"t_s": t, "checks": [{"name": "max tilt", "passed": k % 2 == 0}]})
    return truth


def test_round_trip_every_topic_lossless(tmp_path, rng):
    path = tmp_path / "run.mcap"
    truth = _write_all(path, rng)
    r = FlightLogReader(path)
    assert not r.issues.truncated and r.issues.messages() == []
    d = r.read()
    assert set(d) == {t.value for t in Topic if t is not Topic.RADAR_FRONT_ADC}
    assert all(len(v) == 20 for v in d.values())
    for k, rec in enumerate(d[Topic.RADAR_FRONT_POINTS.value]):
        np.testing.assert_array_equal(rec.points_N5, truth["points"][k].astype(np.float64))  # float32 exact
    for k, rec in enumerate(d[Topic.MAP_CFAR.value]):
        np.testing.assert_array_equal(rec.occupancy_YX, truth["map"][k])  # int8 exact, -1 kept
        assert rec.resolution_m == pytest.approx(0.2) and rec.origin_xy_m.tolist() == [-3.0 + k, 1.5]
        assert rec.frame_id == "world_enu"
    for k, rec in enumerate(d[Topic.RADAR_DOWN_ADC.value]):
        assert isinstance(rec, AdcRecord) and rec.radar_name == "IWR6843-ODS"
        np.testing.assert_array_equal(rec.adc_CVS, truth["adc"][k])  # int16 words exact
        assert rec.chirp["slope_hz_per_s"] == pytest.approx(80e12) and rec.chirp["n_tx"] == 3
    for k, rec in enumerate(d[Topic.TRUTH_ODOMETRY.value]):
        np.testing.assert_allclose(rec.p_N, truth["p"][k])
        # twist stored in the body frame and rotated back: v_N recovered to float64 rounding
        np.testing.assert_allclose(rec.v_N, [1.0, 0.5, -0.1], atol=1e-12)
        assert rec.t_s == pytest.approx(0.1 * k, abs=1e-9)
    for k, rec in enumerate(d[Topic.SAR_IMAGE.value]):
        np.testing.assert_array_equal(rec.image, truth["img"][k])
    f = d[Topic.FLOW.value][3].flow
    assert f == _flow(0.3).__class__(**{**_flow(0.3).__dict__, "t_s": f.t_s})
    rg = d[Topic.RANGE.value][5].range
    assert rg.valid and rg.distance_m == pytest.approx(2.05, abs=1e-6) and rg.quality == 100
    w = d[Topic.SAR_WINDOW.value]
    assert [x.accepted for x in w[:4]] == [True, False, False, True] and w[1].reason == "vx_too_large"
    imu = d[Topic.IMU.value][0]
    assert isinstance(imu, ImuRecord) and imu.q_NB_xyzw is not None
    np.testing.assert_allclose(imu.accel_B_m_s2, [0.1, 0.2, -9.8])
    path = d[Topic.AUTOPILOT_PATH.value][-1]
    np.testing.assert_allclose(path.t_T, np.linspace(0.0, 1.9, 3))
    np.testing.assert_array_equal(path.p_T3[0], [19, -19, -2.0])
    assert [c.doc["checks"][0]["passed"] for c in d[Topic.CHECKS.value][:3]] == [True, False, True]


def test_standard_tools_open_it(tmp_path, rng):
    """The mcap library's indexed reader and rosbags' AnyReader (what ROS 2 tools use) read it."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    path = tmp_path / "run.mcap"
    _write_all(path, rng, n=5)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 5 * 17  # 17 topics per step
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    with AnyReader([path], default_typestore=typestore()) as ar:
        msgs = list(ar.messages())
        conn, _, raw = next(m for m in msgs if m[0].topic == Topic.RADAR_DOWN_ADC.value)
        cube = ar.deserialize(raw, conn.msgtype)
    assert len(msgs) == 85 and cube.n_samples == 8


def test_no_imu_orientation_and_bad_inputs(tmp_path):
    path = tmp_path / "a.mcap"
    with FlightLogWriter(path) as w:
        w.write_imu(0.0, [0, 0, -9.8], [0, 0, 0])
        with pytest.raises(LogError, match="shape"):
            w.write_points(Topic.RADAR_FRONT_POINTS, 0.1, np.zeros((3, 4)))
        with pytest.raises(LogError, match="finite"):
            w.write_imu(float("nan"), [0, 0, 0], [0, 0, 0])
        with pytest.raises(LogError, match="int16"):
            w.write_adc(Topic.RADAR_DOWN_ADC, 0.1, "x", np.full((1, 1, 2), 40000.0))
        with pytest.raises(LogError, match="carries"):
            w.write_points(Topic.IMU, 0.1, np.zeros((3, 5)))
        with pytest.raises(LogError, match="-1"):
            w.write_occupancy_grid(Topic.MAP_UNET, 0.1, np.full((2, 2), 101), 0.2, (0.0, 0.0))
        with pytest.raises(LogError, match="origin"):
            w.write_occupancy_grid(Topic.MAP_UNET, 0.1, np.zeros((2, 2), np.int8), 0.0, (0.0, 0.0))
    rec = next(FlightLogReader(path).records())
    assert rec.q_NB_xyzw is None


CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    from harness.logs.writer import FlightLogWriter
    w = FlightLogWriter(sys.argv[1], flush_period_s=0.1)
    for k in range(1000):
        w.write_imu(k / 200.0, [0.0, 0.0, -9.8], [0.0, 0.0, 0.001 * k])
        w.write_points("/radar/front/points", k / 200.0, np.full((4, 5), k, np.float32)) if k % 20 == 0 else None
    print(w.n_messages_flushed, w.n_messages, flush=True)
    time.sleep(60)
""")


def test_sigkill_mid_run_leaves_readable_prefix(tmp_path):
    """A writer killed with SIGKILL loses only the chunk in progress (<= 0.1 s of sim time here)."""
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line, "writer child died before writing"
        n_flushed, n_written = map(int, line.split())
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert 0 < n_flushed <= n_written == 1050
    with pytest.warns(LogWarning, match="truncated"):
        r = FlightLogReader(path)
    assert r.issues.truncated
    recs = list(r.records())
    assert len(recs) == n_flushed  # every complete chunk, nothing invented
    imu = [x for x in recs if isinstance(x, ImuRecord)]
    # in order and intact: gyro z = 0.001 k at t = k / 200
    np.testing.assert_allclose([x.gyro_B_rad_s[2] for x in imu], 0.001 * np.arange(len(imu)))
    assert n_written - n_flushed <= 22  # one chunk: 0.1 s of 200 Hz IMU + a scan


def test_truncated_file_warns_with_counts(tmp_path, rng):
    path = tmp_path / "cut.mcap"
    _write_all(path, rng, n=20)
    data = path.read_bytes()
    cut = tmp_path / "cut2.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.warns(LogWarning, match=r"truncated log: read \d+ messages"):
        r = FlightLogReader(cut)
    assert r.issues.truncated and 0 < r.issues.n_messages < 240 and r.issues.bytes_unread > 0
    full = list(FlightLogReader(path).records())
    part = list(r.records())
    assert [type(x) for x in part] == [type(x) for x in full[: len(part)]]
    with pytest.raises(LogError, match="truncated"):
        FlightLogReader(cut, strict=True)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a log at all")
    with pytest.raises(LogError, match="not an MCAP file"):
        FlightLogReader(junk)
    with pytest.raises(LogError, match="no such log"):
        FlightLogReader(tmp_path / "missing.mcap")


def test_unknown_types_and_missing_topics(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "odd.mcap"
    store = typestore()
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        s_imu = w.register_schema(MsgType.IMU.value, "ros2msg", msgdef(MsgType.IMU).encode())
        s_bad = w.register_schema("acme_msgs/msg/Blob", "ros2idl", b"module acme { ??? };")
        s_new = w.register_schema("acme_msgs/msg/Temp", "ros2msg", b"float64 kelvin\n")
        w.register_channel("/imu_unused", "cdr", s_imu)
        c_bad = w.register_channel("/acme/blob", "cdr", s_bad)
        c_new = w.register_channel("/acme/temp", "cdr", s_new)
        for k in range(3):
            w.add_message(c_bad, log_time=k, data=b"\x00\x01\x00\x00\x01\x02", publish_time=k)
            w.add_message(c_new, log_time=k, data=b"\x00\x01\x00\x00" + np.float64(300.0 + k).tobytes(), publish_time=k)
        w.finish()
    with pytest.warns(LogWarning, match="unknown message type acme_msgs/msg/Blob: 3 messages"):
        r = FlightLogReader(path)
    recs = list(r.records())
    assert sum(isinstance(x, UnknownRecord) for x in recs) == 6  # raw: no record class for either
    assert r.topics["/acme/temp"] == "acme_msgs/msg/Temp"
    assert store.deserialize_cdr(recs[1].data, "acme_msgs/msg/Temp").kelvin == 300.0  # registered from its schema
    with pytest.raises(MissingTopicError, match=r"missing topics \['/imu'\]"):
        r.require([Topic.IMU])
    with pytest.warns(LogWarning, match="missing optional topics: /truth/odometry"):
        r.require([], optional=[Topic.TRUTH_ODOMETRY])
    assert r.issues.missing_topics == ["/truth/odometry"]


def test_out_of_order_and_duplicated_stamps(tmp_path):
    path = tmp_path / "order.mcap"
    with FlightLogWriter(path) as w:
        for t, gz in [(0.2, 2), (0.1, 1), (0.1, 9), (0.3, 3), (0.3, 8), (0.4, 4)]:
            w.write_imu(t, [0, 0, -9.8], [0, 0, gz])
    r = FlightLogReader(path)
    with pytest.warns(LogWarning) as rec:
        d = r.read()
    text = " ".join(str(x.message) for x in rec)
    assert "out-of-order timestamps on /imu: 1 messages" in text and "duplicated timestamps on /imu: 2" in text
    imu = d["/imu"]
    assert [x.t_s for x in imu] == pytest.approx([0.1, 0.2, 0.3, 0.4])
    assert [x.gyro_B_rad_s[2] for x in imu] == [1, 2, 3, 4]  # first of each duplicate kept
    with pytest.raises(LogError, match="out-of-order"):
        FlightLogReader(path, strict=True).read()


def test_ros2_db3_bag(tmp_path):
    """A ROS 2 sqlite3 bag with our types reads like our MCAP."""
    from rosbags.rosbag2 import Writer

    store = typestore()
    bag = tmp_path / "bag"
    mcap = tmp_path / "src.mcap"
    with FlightLogWriter(mcap) as w:
        for k in range(5):
            w.write_imu(0.01 * k, [0, 0, -9.8], [0, 0, k])
            w.write_points(Topic.RADAR_FRONT_POINTS, 0.01 * k, np.full((2, 5), k, np.float32))
    src = FlightLogReader(mcap)
    with Writer(bag, version=9) as wr:
        conns = {t: wr.add_connection(t, mt, typestore=store) for t, mt in src.topics.items()}
        for raw in src._raw:
            wr.write(conns[raw.topic], raw.t_ns, raw.data)
    for p in (bag, next(bag.glob("*.db3"))):
        d = FlightLogReader(p).read()
        assert [x.gyro_B_rad_s[2] for x in d["/imu"]] == [0, 1, 2, 3, 4]
        np.testing.assert_array_equal(d[Topic.RADAR_FRONT_POINTS.value][4].points_N5, np.full((2, 5), 4.0))
