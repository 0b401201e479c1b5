"""Replay: the demo field bag end to end, a synthetic flight log with known truth, ROS 2 field bags,
damaged logs and the px4 backend's error."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from harness.logs.reader import LogWarning, MissingTopicError
from harness.logs.schema import Topic
from harness.logs.writer import FlightLogWriter
from harness.replay.inputs import Px4ReplayUnavailable, ReplayConfig, ReplayError
from harness.replay.run import replay
from harness.world.frames import MOUNT_FORWARD

G = 9.80665


def _demo(realdata):
    return realdata / "ti_mmwave_rospkg_demo" / "demo_ti_mmwave_rospkg_format.bag"


@pytest.mark.slow  # ~10 s: 8270 IMU steps of the Python EKF
def test_demo_bag_embedded_end_to_end(realdata, tmp_path):
    """The acceptance run: velocity timeline, inlier ratios, report; no ground truth in that bag."""
    # the flow form (the default here is radar velocity: tests/test_replay_field_ekf.py)
    res = replay(_demo(realdata), ekf="embedded", out=tmp_path, config=ReplayConfig(aiding="flow"))
    assert res["n_scans"] == 412 and res["n_imu"] == 8270 and res["source"] == "field_log"
    assert "velocity_error_stats" not in res and "altitude" not in res  # no truth, no ADC
    assert res["valid_fraction"] > 0.9  # every scan of this bag gives a valid estimate today
    assert res["inlier_ratio_stats"]["median"] > 0.8
    v = np.array(res["velocity"]["v_B_radar_m_s"])
    # consistency: a hand-held rig walks at < 2.5 m/s, and the scans at rest read exactly zero
    assert np.nanmax(np.linalg.norm(v, axis=1)) < 2.5
    assert sum(res["ekf"]["flow_status"].values()) == 412
    assert (tmp_path / "report.html").is_file() and (tmp_path / "velocity.png").is_file()
    assert (tmp_path / "inlier_ratio.png").is_file()


def _synthetic_flight(path, rng, *, v_N=(1.0, 0.5, 0.0), height_m=2.0, dur_s=6.0, sigma_d=0.01, ooo=False):
    """Level flight at constant velocity: IMU (specific force -g on body z), forward-radar clouds of
    static points whose Doppler obeys -d = u . v_R, truth odometry, SAR gate decisions."""
    v_N = np.asarray(v_N, float)
    v_R = MOUNT_FORWARD.R_BR.T @ v_N  # level, yaw 0: body = NED axes
    with FlightLogWriter(path) as w:
        n_imu = int(dur_s * 250)
        for k in range(n_imu):  # in time order, as a simulation writes it
            t = k / 250
            w.write_imu(t, [0.0, 0.0, -G] + rng.normal(0, 0.02, 3), rng.normal(0, 0.001, 3))
            if k % 25 == 0:
                w.write_odometry(Topic.TRUTH_ODOMETRY, t, v_N * t + [0, 0, -height_m], v_N, [0, 0, 0, 1])
            if k % 25 == 1:
                j = k // 25
                p = np.column_stack([rng.uniform(2, 10, 40), rng.uniform(-5, 5, 40), rng.uniform(-2, 2, 40)])
                u = p / np.linalg.norm(p, axis=1, keepdims=True)
                d = -(u @ v_R) + rng.normal(0, sigma_d, 40)
                w.write_points(Topic.RADAR_FRONT_POINTS, t, np.column_stack([p, d, np.full(40, 20.0)]))
                if j % 10 == 0:
                    w.write_sar_window(t, accepted=j % 20 == 0, reason="" if j % 20 == 0 else "vy_out_of_band")
        if ooo:
            w.write_imu(1.0, [0.0, 0.0, -G], [0.0, 0.0, 0.0])  # a late duplicate of an earlier stamp
    return v_N


def test_synthetic_flight_recovers_truth(tmp_path, rng):
    path = tmp_path / "flight.mcap"
    v_N = _synthetic_flight(path, rng, dur_s=4.0)
    res = replay(path, ekf="embedded", out=tmp_path / "rep")
    st = res["velocity_error_stats"]
    # 40 points, 0.01 m/s Doppler noise, directions spread over +/-27 deg: the LSQ error is
    # ~0.01/sqrt(40)*cond ~ 0.01 m/s; 0.05 m/s leaves margin for the robust solver's inlier choice.
    for ax in "xyz":
        assert st[ax]["rmse"] < 0.05, (ax, st[ax])
    # EKF horizontal velocity follows the flow (gate and reset dynamics): after 1 s within 0.15 m/s
    t = np.array(res["ekf"]["t_s"])
    v = np.array(res["ekf"]["v_N_m_s"])
    late = t > 1.0
    assert np.sqrt(np.mean((v[late, :2] - v_N[:2]) ** 2)) < 0.15
    assert res["sar"]["accepted_fraction"] == pytest.approx(0.5)
    assert (tmp_path / "rep" / "velocity_error_hist.png").is_file()
    assert (tmp_path / "rep" / "sar_acceptance.png").is_file()


def test_damaged_logs_warn_or_fail_clearly(tmp_path, rng):
    path = tmp_path / "ooo.mcap"
    _synthetic_flight(path, rng, dur_s=2.0, ooo=True)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        res = replay(path)
    assert any("out-of-order timestamps on /imu: 1" in str(r.message) for r in rec)
    assert res["issues"]["duplicated"] == {"/imu": 1} and res["issues"]["out_of_order"] == {"/imu": 1}
    # truncated: the replay goes on with the readable prefix and reports it
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    with pytest.warns(LogWarning, match="truncated"):
        res = replay(cut)
    assert res["issues"]["truncated"] and 0 < res["n_scans"] < 20
    # missing radar topic: a clear error naming what is there
    nor = tmp_path / "imu_only.mcap"
    with FlightLogWriter(nor) as w:
        w.write_imu(0.0, [0, 0, -G], [0, 0, 0])
    with pytest.raises(MissingTopicError, match="/radar/front/points"):
        replay(nor)
    with pytest.raises(ReplayError, match="unknown ekf"):
        replay(path, ekf="kalman9000")


def test_px4_backend_says_why(tmp_path, rng):
    path = tmp_path / "f.mcap"
    _synthetic_flight(path, rng, dur_s=1.0)
    with pytest.raises(Px4ReplayUnavailable, match="--ekf px4"):
        replay(path, ekf="px4", px4_path=tmp_path / "no_px4_here")


def test_ros2_field_bag_with_yaml_map(tmp_path, rng):
    """A ROS 2 bag in the ti_mmwave_rospkg layout (FLU IMU, x/y/z/intensity/velocity clouds) and a
    YAML map with other topic names: frames come out in body FRD, velocity is recovered."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    from harness.logs.fieldlog import read_field_log

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    bag = tmp_path / "field"
    v_F = np.array([0.8, -0.3, 0.0])  # rig velocity, body FLU; radar = body (identity extrinsics)

    def header(t):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(t % 1 * 1e9)), frame_id="base_link")

    with Writer(bag, version=9) as wr:
        ci = wr.add_connection("/rig/imu", "sensor_msgs/msg/Imu", typestore=store)
        cp = wr.add_connection("/rig/radar", "sensor_msgs/msg/PointCloud2", typestore=store)
        V3 = T["geometry_msgs/msg/Vector3"]
        for k in range(400):
            t = 100 + k / 200
            msg = T["sensor_msgs/msg/Imu"](header=header(t), orientation=T["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=0),
                                           orientation_covariance=np.zeros(9), angular_velocity=V3(x=0.01, y=0.02, z=0.03),
                                           angular_velocity_covariance=np.zeros(9), linear_acceleration=V3(x=0.0, y=0.0, z=G),
                                           linear_acceleration_covariance=np.zeros(9))
            wr.write(ci, int(t * 1e9), store.serialize_cdr(msg, "sensor_msgs/msg/Imu"))
        PF = T["sensor_msgs/msg/PointField"]
        fields = [PF(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(["x", "y", "z", "intensity", "velocity"])]
        for j in range(20):
            t = 100 + 0.1 * j + 0.003
            p = np.column_stack([rng.uniform(1, 6, 30), rng.uniform(-3, 3, 30), rng.uniform(-1, 1, 30)])
            u = p / np.linalg.norm(p, axis=1, keepdims=True)
            rows = np.column_stack([p, np.full(30, 10.0), -(u @ v_F)]).astype("<f4")
            rows = np.hstack([rows, np.zeros((30, 3), "<f4")])  # point_step 32 as the driver's
            msg = T["sensor_msgs/msg/PointCloud2"](header=header(0), height=1, width=30, fields=fields, is_bigendian=False,
                                                   point_step=32, row_step=32 * 30, data=rows.view(np.uint8).reshape(-1), is_dense=True)
            wr.write(cp, int(t * 1e9), store.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
    fmap = tmp_path / "map.yaml"
    fmap.write_text("topic_imu: /rig/imu\ntopic_radar_scan: /rig/radar\nl_b_r_x: 0.1\nl_b_r_y: 0.0\nl_b_r_z: 0.0\n"
                    "q_b_r_x: 0\nq_b_r_y: 0\nq_b_r_z: 0\nq_b_r_w: 1\nimu_axes: flu\n"
                    "extrinsics_axes: cloud\n")  # identity from the cloud's own axes, not rio's
    run = read_field_log(bag, fmap)
    np.testing.assert_allclose(run.accel_B_m_s2[0], [0, 0, -G], atol=1e-5)  # FLU +g up -> FRD -g
    np.testing.assert_allclose(run.gyro_B_rad_s[0], [0.01, -0.02, -0.03], atol=1e-7)
    np.testing.assert_allclose(run.R_BR, np.diag([1, -1, -1]))
    res = replay(bag, config=ReplayConfig(field_map=fmap))
    v = np.array(res["velocity"]["v_B_radar_m_s"])
    # noise-free Doppler (float32): the radar body velocity is v_F in FRD to < 1 cm/s
    np.testing.assert_allclose(np.nanmedian(v, axis=0), [0.8, 0.3, 0.0], atol=0.01)
    bad = tmp_path / "bad.yaml"
    bad.write_text(fmap.read_text().replace("/rig/radar", "/nope"))
    with pytest.raises(MissingTopicError, match="/nope"):
        replay(bag, config=bad)


def test_a_log_over_the_reader_s_limit_is_refused_before_it_is_read(tmp_path, monkeypatch):
    from harness.logs import reader
    from harness.logs.schema import LogError

    big = tmp_path / "big.mcap"
    with open(big, "wb") as f:  # sparse: 64 kB of zeros past the limit set below
        f.truncate(64 * 1024)
    monkeypatch.setattr(reader, "MAX_LOG_BYTES", 32 * 1024)
    with pytest.raises(LogError, match="over the limit of 32768 \\(MAX_LOG_BYTES\\)"):
        reader.FlightLogReader(big)
