"""The embedded EKF on a real field recording with radar-velocity aiding (issue 19), and field
logs that cannot be replayed (exit 2, one line)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.cli.main import run as cli_run

G = 9.80665


def _demo(realdata):
    return realdata / "ti_mmwave_rospkg_demo" / "demo_ti_mmwave_rospkg_format.bag"


@pytest.mark.slow  # ~25 s: three calibration passes of the lag, the replay, the figures
def test_demo_bag_radar_velocity_ekf_is_consistent(realdata, tmp_path):
    """No ground truth in the bag: the acceptance is consistency (issue 19's figures)."""
    rc = cli_run(["replay", str(_demo(realdata)), "--ekf", "embedded", "--out", str(tmp_path)])
    assert rc == 0
    res = json.loads((tmp_path / "report.json").read_text())
    assert res["aiding"] == "velocity"  # no down range in this bag: the default
    f = res["fusion"]["radar_velocity"]
    # >= 95 % of the valid scans fused (the ten scans of the alignment second count as not fused)
    assert f["fused_fraction_of_valid_scans"] >= 0.95, f["counts"]
    assert f["counts"]["resets"] == 0
    assert res["consistency"]["nan_free"]
    # NIS mean of a consistent 3-dof update is 3; the band is [0.5, 2] x dof
    assert 1.5 <= f["nis_mean"] <= 6.0, f
    rms = res["consistency"]["prior_rms_m_s"]
    # a hand-held walk at ~1.2 m/s: the EKF's prediction of the radar's velocity within 0.10 m/s
    # RMS per axis (the radar's own scan noise is ~0.03-0.05 m/s; a wrong extrinsic frame gave
    # 2.4 m/s, the wrong scan-to-trigger lag 0.08-0.14 m/s)
    assert all(v <= 0.10 for v in rms.values()), rms
    # the path closes: the rig is carried round a loop back to its start (the EKF has no position
    # aid, so the closure error is the integrated velocity error over ~20 s of walking)
    p = np.array(res["ekf"]["p_N_m"])
    assert np.linalg.norm(p[-1, :2] - p[0, :2]) < 1.0
    # bias states settle: their 1-sigma at the end is below the initial one (0.005 rad/s, 0.05 m/s^2)
    assert np.array(res["ekf"]["gyro_bias_std_rad_s"])[-1].max() < 0.005
    assert np.array(res["ekf"]["accel_bias_std_m_s2"])[-1][:2].max() < 0.05
    for name in ("path_top", "velocity", "innovations", "nis", "biases"):
        assert (tmp_path / f"{name}.png").is_file(), name
    html = (tmp_path / "report.html").read_text()
    assert "Fusion per aiding source" in html and "Parameters used" in html
    assert res["parameters"]["trigger_lag"] == 1  # the TI demo firmware outputs a frame one frame late


def _write_bag(path, *, imu=True, radar_type="sensor_msgs/msg/PointCloud2"):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types

    def header(t):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(t % 1 * 1e9)),
                                        frame_id="base_link")

    V3 = T["geometry_msgs/msg/Vector3"]

    def imu_msg(t):
        return T["sensor_msgs/msg/Imu"](header=header(t), orientation=T["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1),
                                        orientation_covariance=np.zeros(9), angular_velocity=V3(x=0.0, y=0.0, z=0.0),
                                        angular_velocity_covariance=np.zeros(9), linear_acceleration=V3(x=0.0, y=0.0, z=G),
                                        linear_acceleration_covariance=np.zeros(9))

    with Writer(path, version=9) as wr:
        ci = wr.add_connection("/rig/imu", "sensor_msgs/msg/Imu", typestore=store) if imu else None
        cr = wr.add_connection("/rig/radar", radar_type, typestore=store) if radar_type else None
        for k in range(50):
            t = 100 + k / 100
            if ci is not None:
                wr.write(ci, int(t * 1e9), store.serialize_cdr(imu_msg(t), "sensor_msgs/msg/Imu"))
            if cr is not None and k % 10 == 0:
                if radar_type == "sensor_msgs/msg/Imu":
                    wr.write(cr, int(t * 1e9), store.serialize_cdr(imu_msg(t), radar_type))
                else:
                    PF = T["sensor_msgs/msg/PointField"]
                    fields = [PF(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(["x", "y", "z", "intensity", "velocity"])]
                    rows = np.tile(np.array([[3.0, 0.5, 0.1, 10.0, 0.0]], "<f4"), (20, 1))
                    msg = T["sensor_msgs/msg/PointCloud2"](header=header(0), height=1, width=20, fields=fields, is_bigendian=False,
                                                           point_step=20, row_step=400, data=rows.view(np.uint8).reshape(-1), is_dense=True)
                    wr.write(cr, int(t * 1e9), store.serialize_cdr(msg, radar_type))
    fmap = path.parent / f"{path.name}.yaml"
    fmap.write_text("topic_imu: /rig/imu\ntopic_radar_scan: /rig/radar\nl_b_r_x: 0.1\nl_b_r_y: 0.0\nl_b_r_z: 0.0\n"
                    "q_b_r_x: 0\nq_b_r_y: 0\nq_b_r_z: 0\nq_b_r_w: 1\n")
    return fmap


@pytest.mark.parametrize("case, kw, says", [
    ("no_imu", {"imu": False}, "/rig/imu"),
    ("no_radar", {"radar_type": None}, "/rig/radar"),
    ("radar_wrong_type", {"radar_type": "sensor_msgs/msg/Imu"}, "expected sensor_msgs/msg/PointCloud2"),
])
def test_field_log_that_cannot_be_replayed_is_exit_2_one_line(tmp_path, capsys, case, kw, says):
    bag = tmp_path / case
    fmap = _write_bag(bag, **kw)
    rc = cli_run(["replay", str(bag), "--config", str(fmap), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and says in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "out" / "report.json").exists()


def test_aiding_option_is_checked(tmp_path, capsys):
    bag = tmp_path / "ok"
    fmap = _write_bag(bag)
    rc = cli_run(["replay", str(bag), "--config", str(fmap), "--aiding", "sonar", "--out", str(tmp_path / "o")])
    assert rc == 2 and "--aiding" in capsys.readouterr().err
