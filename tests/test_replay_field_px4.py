"""``replay(FIELD_LOG, ekf="px4")``: a field log's IMU, barometer and radar scans through PX4 SITL's
ekf2 (:mod:`harness.replay.px4_field`).

Without PX4: the step clock chosen from the IMU's stamps, the schedule of IMU, barometer and EV
sends built from a synthetic ROS 2 field bag whose sensor clock, record times, trigger and
barometer are known, the parameter set with and without barometer and range, the ULog's event
rows, and field logs that cannot be replayed (exit 2, one line, before PX4 is looked for). With
PX4 (``px4``, ``slow``): the real demo bag end to end against issue 19's acceptance figures.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from harness.cli.main import run as cli_run
from harness.replay.inputs import ReplayConfig, ReplayError, load_inputs
from harness.replay.px4_field import (
    EV_MATCH_S,
    IMU_GAP_MAX_S,
    build_field_schedule,
    ekf2_ev_fusion,
    field_px4_params,
    imu_interval_problem,
    imu_step_clock,
    on_imu_clock,
    reset_times,
)

G = 9.80665
SENSOR_T0_S = 1000.0
"""The rig's sensor clock at its first IMU sample (header stamps)."""
RECORD_MINUS_SENSOR_S = 5000.0
"""The bag's record clock runs this far ahead of the sensor clock (plus each message's latency)."""
IMU_DT_S = 0.005
TRIGGER_LAT_S = 0.001
"""Record latency of the trigger messages (the IMU's smallest is 0.0005 s, below)."""
SCAN_AFTER_TRIGGER_S = 0.025
"""A scan arrives (record time) this long after its trigger's record time."""
FRAME_MS = 20.0


def _write_field_bag(path, *, n_imu=600, imu=True, radar_type="sensor_msgs/msg/PointCloud2", baro=True,
                     baro_pa=1.0e5, bursty_header=False, wobble_first_s=False, invalid_scan=3):
    """A ROS 2 field bag: IMU 200 Hz (header stamps on the sensor clock, record times in bursts of
    four), trigger 10 Hz, radar scans 25 ms after their trigger, barometer 50 Hz 1 ms after an IMU
    sample. Returns the field map's path."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    V3 = T["geometry_msgs/msg/Vector3"]

    def header(t):
        sec = math.floor(t)
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9)),
                                        frame_id="base_link")

    def imu_msg(t, wz):
        return T["sensor_msgs/msg/Imu"](header=header(t), orientation=T["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1),
                                        orientation_covariance=np.zeros(9), angular_velocity=V3(x=0.0, y=0.0, z=wz),
                                        angular_velocity_covariance=np.zeros(9), linear_acceleration=V3(x=0.0, y=0.0, z=G),
                                        linear_acceleration_covariance=np.zeros(9))

    PF = T["sensor_msgs/msg/PointField"]
    fields = [PF(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(["x", "y", "z", "intensity", "velocity"])]
    rows = np.tile(np.array([[3.0, 0.5, 0.1, 10.0, 0.0]], "<f4"), (20, 1))
    cloud = T["sensor_msgs/msg/PointCloud2"](header=header(0), height=1, width=20, fields=fields, is_bigendian=False,
                                             point_step=20, row_step=400, data=rows.view(np.uint8).reshape(-1), is_dense=True)
    msgs = []  # (record ns, connection key, message, type)
    for k in range(n_imu):
        t = SENSOR_T0_S + k * IMU_DT_S
        if bursty_header and k % 4:
            t = SENSOR_T0_S + (k - k % 4) * IMU_DT_S + 1e-5 * (k % 4)
        group_end = SENSOR_T0_S + (k - k % 4 + 3) * IMU_DT_S
        rec = group_end + RECORD_MINUS_SENSOR_S + 0.0005 + 1e-6 * (k % 4)  # a driver's bursts of four
        wz = 0.5 * math.sin(40 * k * IMU_DT_S) if wobble_first_s and k * IMU_DT_S < 1.0 else 0.0
        if imu:
            msgs.append((rec, "imu", imu_msg(t, wz), "sensor_msgs/msg/Imu"))
    n_trig = int(n_imu * IMU_DT_S / 0.1) - 1
    for j in range(n_trig):
        t = SENSOR_T0_S + 0.05 + 0.1 * j
        rec = t + RECORD_MINUS_SENSOR_S + TRIGGER_LAT_S
        msgs.append((rec, "trigger", header(t), "std_msgs/msg/Header"))
        if radar_type == "sensor_msgs/msg/Imu":
            msgs.append((rec + SCAN_AFTER_TRIGGER_S, "radar", imu_msg(t, 0.0), radar_type))
        elif radar_type is not None:
            msgs.append((rec + SCAN_AFTER_TRIGGER_S, "radar", cloud, radar_type))
    if baro:
        for k in range(0, n_imu, 4):
            t = SENSOR_T0_S + k * IMU_DT_S + 0.001
            msgs.append((t + RECORD_MINUS_SENSOR_S + 0.002, "baro",
                         T["sensor_msgs/msg/FluidPressure"](header=header(t), fluid_pressure=baro_pa, variance=0.0),
                         "sensor_msgs/msg/FluidPressure"))
    topics = {"imu": "/rig/imu", "trigger": "/rig/trigger", "radar": "/rig/radar", "baro": "/rig/baro"}
    with Writer(path, version=9) as wr:
        conns = {}
        for _, key, _, typ in msgs:
            if key not in conns:
                conns[key] = wr.add_connection(topics[key], typ, typestore=store)
        for rec, key, msg, typ in sorted(msgs, key=lambda m: m[0]):
            wr.write(conns[key], round(rec * 1e9), store.serialize_cdr(msg, typ))
    fmap = path.parent / f"{path.name}.yaml"
    fmap.write_text("topic_imu: /rig/imu\ntopic_radar_scan: /rig/radar\ntopic_radar_trigger: /rig/trigger\n"
                    "l_b_r_x: 0.1\nl_b_r_y: 0.0\nl_b_r_z: 0.0\nq_b_r_x: 0\nq_b_r_y: 0\nq_b_r_z: 0\nq_b_r_w: 1\n"
                    f"radar_frame_ms: {FRAME_MS}\nradar_rate: 10\nextrinsics_axes: cloud\n")
    return fmap


def _fake_scan_estimates(n: int, invalid: int = 3) -> dict:
    """Stand-in for the embedded replay's per-scan velocity timeline (the schedule's input): a
    constant velocity with a known covariance, scan ``invalid`` without an estimate."""
    v = np.tile([0.4, -0.3, 0.1], (n, 1))
    cov = np.tile(np.diag([1e-4, 2e-4, 4e-4]), (n, 1, 1))
    valid = np.ones(n, bool)
    valid[invalid] = False
    v[invalid] = np.nan
    cov[invalid] = np.nan
    return {"valid": valid.tolist(), "v_R_radar_m_s": v.tolist(), "cov_R_radar_m2_s2": cov.tolist(),
            "quality": np.full(n, 0.8).tolist()}


# ----------------------------------------------------------------------------- clocks
def test_imu_interval_problem_names_each_fault():
    t = np.arange(400) * IMU_DT_S
    assert imu_interval_problem(t) is None
    assert "rate" in imu_interval_problem(np.arange(400) * 0.02)  # 50 Hz, below ekf2's 100 Hz
    bursty = t.copy()
    bursty[1::4] = bursty[0::4][: bursty[1::4].size] + 3e-6
    assert "bursty" in imu_interval_problem(bursty)
    gap = t.copy()
    gap[200:] += IMU_GAP_MAX_S  # one step of 25 ms
    assert "gap" in imu_interval_problem(gap)
    ok_gap = t.copy()
    ok_gap[200:] += IMU_DT_S  # one dropped sample: a 10 ms step, within IMU_GAP_MAX_S
    assert imu_interval_problem(ok_gap) is None
    back = t.copy()
    back[10] = back[9]
    assert "not increasing" in imu_interval_problem(back)


def test_step_clock_takes_steady_header_stamps_over_bursty_record_times():
    k = np.arange(400)
    stamp = SENSOR_T0_S + k * IMU_DT_S
    rec = SENSOR_T0_S + (k - k % 4 + 3) * IMU_DT_S + 0.0005 + 1e-6 * (k % 4) - 1.0  # bursts of four, log time
    c = imu_step_clock(rec, stamp)
    assert c.source == "header" and "bursty" in c.other
    np.testing.assert_allclose(np.diff(c.t_s), IMU_DT_S, atol=1e-9)
    # mapped by the smallest record-minus-stamp offset: every step at or before its record time,
    # the earliest exactly at it
    assert np.all(c.t_s <= rec + 1e-12) and np.min(rec - c.t_s) == pytest.approx(0.0, abs=1e-12)
    # stamps not set: the record times are the clock when steady ...
    c2 = imu_step_clock(stamp - SENSOR_T0_S, np.zeros(400))
    assert c2.source == "record" and c2.offset_s == 0.0
    # ... and refused with both reasons when not
    with pytest.raises(ReplayError, match="header stamps: not set.*record time: bursty"):
        imu_step_clock(rec, np.zeros(400), "rig.bag")


def test_other_streams_join_the_imu_clock_only_when_they_share_it():
    k = np.arange(400)
    c = imu_step_clock(k * IMU_DT_S + 0.002, SENSOR_T0_S + k * IMU_DT_S)
    trig_stamp = SENSOR_T0_S + np.array([0.05, 0.15, 0.25])
    t, how = on_imu_clock(c, trig_stamp - SENSOR_T0_S + 0.003, trig_stamp, "trigger")
    np.testing.assert_allclose(t, trig_stamp - SENSOR_T0_S + 0.002, atol=1e-9)
    assert "header stamps on the IMU's clock" in how
    # stamps on another clock (10 s off): the log's own times
    t2, how2 = on_imu_clock(c, trig_stamp - SENSOR_T0_S, trig_stamp + 10.0, "trigger")
    np.testing.assert_allclose(t2, trig_stamp - SENSOR_T0_S)
    assert "log time" in how2


# ----------------------------------------------------------------------------- the schedule
@pytest.fixture
def field_bag(tmp_path):
    bag = tmp_path / "rig"
    return bag, _write_field_bag(bag)


def test_schedule_steps_baro_and_ev_sends(field_bag):
    bag, fmap = field_bag
    inp = load_inputs(bag, ReplayConfig(field_map=fmap, scan_trigger_lag=0))
    run = inp.field_run
    assert run.log.baro is not None and "only sensor_msgs/msg/FluidPressure" in run.log.baro_note
    n = inp.scan_t_s.size
    noise, rel = 0.03, 0.035
    s = build_field_schedule(inp, _fake_scan_estimates(n), noise, rel, align_s=1.0)
    # IMU: every logged sample, on its header stamps (record times are bursts), 5 ms apart
    assert s.clock.source == "header" and s.t_s.size == run.imu_t_s.size
    np.testing.assert_allclose(np.diff(s.t_s), IMU_DT_S, atol=1e-6)
    # mapped by the least record latency, the last sample of a burst of four (0.5 ms + 3 us): the
    # first sample, recorded with its burst 3 steps late, lands 3 steps before its record time
    assert s.t_s[0] == pytest.approx(run.imu_t_s[0] - 3 * IMU_DT_S + 3e-6, abs=1e-7)
    assert np.all(s.t_s <= run.imu_t_s[s.clock.order] + 1e-9)  # no step after its own record time
    # barometer: 1 ms after every fourth IMU sample -> the next step, 4 ms old
    assert s.baro_k.size == 150 and s.has_baro
    np.testing.assert_array_equal(s.baro_k, np.arange(0, 600, 4) + 1)
    assert s.baro_age_s == pytest.approx(IMU_DT_S - 0.001, abs=1e-6)
    # radar: valid at its trigger + half the exposure, on the IMU's clock
    trig_log = SENSOR_T0_S + 0.05 + 0.1 * np.arange(n) - (SENSOR_T0_S - s.t_s[0])
    np.testing.assert_allclose(s.scan_valid_t_s, trig_log + FRAME_MS * 1e-3 / 2, atol=1e-6)
    # held to the largest age at arrival: the scan comes 25 ms after its trigger's record time,
    # which is 1 ms late, and the IMU map removes 0.5 ms (+ the burst's 3 steps)
    arrival = inp.scan_t_s
    assert s.ev_hold_s == pytest.approx(np.max(arrival - s.scan_valid_t_s), abs=1e-9)
    assert s.ev_hold_s > SCAN_AFTER_TRIGGER_S - FRAME_MS * 1e-3 / 2
    sent = {e.scan for e in s.ev}
    assert 3 not in sent and len(sent) == n - 1 and s.not_sent["scan_invalid"] == 1
    for e in s.ev:
        due = e.t_valid_s + s.ev_hold_s
        assert s.t_s[e.k] >= due - 1e-9 and s.t_s[e.k - 1] < due  # the first step at or after it
        assert s.t_s[e.k] >= arrival[e.scan] - 1e-9  # never before the scan existed
        assert e.age_s == pytest.approx(s.t_s[e.k] - e.t_valid_s)
        v = np.array([0.4, -0.3, 0.1])
        np.testing.assert_allclose(e.covariance, np.diag([1e-4, 2e-4, 4e-4]) + np.eye(3) * (noise**2 + (rel * np.linalg.norm(v))**2))
    assert [e.k for e in s.ev] == sorted(e.k for e in s.ev)
    # ages at send: the hold plus less than one IMU step
    ages = np.array([e.age_s for e in s.ev])
    assert np.all(ages >= s.ev_hold_s - 1e-9) and np.all(ages < s.ev_hold_s + IMU_DT_S)
    # the pre-roll plays the first still second: 201 samples (t <= t0 + 1 s)
    np.testing.assert_array_equal(s.preroll_k, np.arange(201))


def test_schedule_refuses_a_moving_start_and_a_baro_in_hpa(tmp_path):
    bag = tmp_path / "wobble"
    fmap = _write_field_bag(bag, wobble_first_s=True)
    inp = load_inputs(bag, ReplayConfig(field_map=fmap, scan_trigger_lag=0))
    with pytest.raises(ReplayError, match="not still"):
        build_field_schedule(inp, _fake_scan_estimates(inp.scan_t_s.size), 0.03, 0.0)
    bag = tmp_path / "hpa"
    fmap = _write_field_bag(bag, baro_pa=1000.0)
    inp = load_inputs(bag, ReplayConfig(field_map=fmap, scan_trigger_lag=0))
    with pytest.raises(ReplayError, match="outside 30000-110000 Pa"):
        build_field_schedule(inp, _fake_scan_estimates(inp.scan_t_s.size), 0.03, 0.0)


def test_no_baro_topic_means_no_baro(tmp_path):
    bag = tmp_path / "nobaro"
    fmap = _write_field_bag(bag, baro=False)
    inp = load_inputs(bag, ReplayConfig(field_map=fmap, scan_trigger_lag=0))
    s = build_field_schedule(inp, _fake_scan_estimates(inp.scan_t_s.size), 0.03, 0.0)
    assert not s.has_baro and "no sensor_msgs/msg/FluidPressure topic" in " ".join(s.notes)


# ----------------------------------------------------------------------------- parameters
def _params(**kw) -> dict:
    return {p.name: p.value for p in field_px4_params(**kw)}


def test_parameters_with_and_without_baro_and_range():
    p_BR = [0.03, -0.03, 0.06]
    base = {"p_BR_B_m": p_BR, "ev_age_s": 0.1226}
    with_baro = _params(has_baro=True, has_range=False, baro_age_s=0.004, **base)
    no_baro = _params(has_baro=False, has_range=False, **base)
    ranged = _params(has_baro=True, has_range=True, **base)
    for p in (with_baro, no_baro, ranged):
        # no magnetometer, no GNSS, the radar as EV velocity only, never as flow too
        assert p["EKF2_MAG_TYPE"] == 5 and p["SYS_HAS_MAG"] == 0 and p["EKF2_GPS_CTRL"] == 0 and p["SYS_HAS_GPS"] == 0
        assert p["EKF2_EV_CTRL"] == 4 and p["EKF2_OF_CTRL"] == 0 and p["EKF2_EV_NOISE_MD"] == 0
        assert [p["EKF2_EV_POS_X"], p["EKF2_EV_POS_Y"], p["EKF2_EV_POS_Z"]] == p_BR
        # the scans' age at receipt less ekf2's own half filter period (5 ms)
        assert p["EKF2_EV_DELAY"] == pytest.approx(117.6)
    assert with_baro["EKF2_BARO_CTRL"] == 1 and with_baro["SYS_HAS_BARO"] == 1 and with_baro["EKF2_HGT_REF"] == 0
    assert with_baro["EKF2_BARO_DELAY"] == pytest.approx(4.0) and with_baro["EKF2_RNG_CTRL"] == 0
    assert no_baro["EKF2_BARO_CTRL"] == 0 and no_baro["SYS_HAS_BARO"] == 0 and no_baro["EKF2_HGT_REF"] == 3
    assert "EKF2_BARO_DELAY" not in no_baro and no_baro["EKF2_RNG_CTRL"] == 0
    assert ranged["EKF2_RNG_CTRL"] == 2 and ranged["EKF2_HGT_REF"] == 2 and ranged["EKF2_BARO_CTRL"] == 1
    assert "EKF2_GYR_NOISE" not in with_baro  # no densities given: ekf2's defaults stay
    # densities to ekf2's per-filter-step figures: N / sqrt(10 ms)
    noisy = _params(has_baro=False, has_range=False, gyro_noise_rad_s_rt_hz=1e-3, accel_noise_m_s2_rt_hz=1e-2, **base)
    assert noisy["EKF2_GYR_NOISE"] == pytest.approx(0.01) and noisy["EKF2_ACC_NOISE"] == pytest.approx(0.1)
    for p in field_px4_params(has_baro=False, has_range=False, **base):
        assert p.why, p.name  # every parameter says why


# ----------------------------------------------------------------------------- the ULog's rows
def test_reset_times_count_new_events_only():
    # ekf2 publishes its last event flags again every second: only a new count is a new event
    fake_flags = {"timestamp": np.array([1.0e6, 2.0e6, 3.0e6, 3.5e6, 4.5e6]),
                  "information_event_changes": np.array([1, 1, 1, 2, 3]),
                  "reset_vel_to_vision": np.array([True, True, True, True, False])}
    np.testing.assert_allclose(reset_times({"estimator_event_flags": fake_flags}), [1.0, 3.5])
    assert reset_times({}).size == 0


def test_ev_rows_are_matched_to_scans_and_labelled(field_bag):
    bag, fmap = field_bag
    inp = load_inputs(bag, ReplayConfig(field_map=fmap, scan_trigger_lag=0))
    s = build_field_schedule(inp, _fake_scan_estimates(inp.scan_t_s.size), 0.03, 0.0)
    off = 10.0
    tv = np.array([e.t_valid_s for e in s.ev])
    n = tv.size
    # a stand-in for ekf2's estimator_aid_src_ev_vel: a row per scan sent, 2 ms off its validity
    # time (within EV_MATCH_S), one row far from any scan; the second row is where EV fusion
    # started (a velocity reset published in the same cycle), one scan rejected
    t_rows = np.r_[tv + 0.002, tv[-1] + 0.05]
    pub = t_rows + 0.2
    fused = np.ones(n + 1, bool)
    fused[[0, 1, 5]] = False
    rej = np.zeros(n + 1, bool)
    rej[5] = True
    fake_src = {"timestamp": (pub + off) * 1e6, "timestamp_sample": (t_rows + off) * 1e6, "fused": fused,
                "innovation_rejected": rej}
    for name, val in (("innovation", 0.01), ("innovation_variance", 1e-4)):
        for i in range(3):
            fake_src[f"{name}[{i}]"] = np.full(n + 1, val)
    fake_flags = {"timestamp": np.array([(pub[1] + off) * 1e6]), "information_event_changes": np.array([1]),
                  "reset_vel_to_vision": np.array([True])}
    fake_att = {"timestamp": np.array([0.0, 1e9]), **{f"q[{i}]": np.array([1.0, 1.0]) * (i == 0) for i in range(4)}}
    rows = ekf2_ev_fusion({"estimator_aid_src_ev_vel": fake_src, "estimator_event_flags": fake_flags,
                           "vehicle_attitude": fake_att}, off, s, np.zeros((0, 11)), float(s.t_s[-1]) + 1.0)
    st = rows["status"]
    assert st[0] == "not_fused" and st[1] == "initialised" and st[5] == "rejected_gate" and st[2] == "fused"
    assert rows["scan"][:n] == [e.scan for e in s.ev] and rows["scan"][n] == -1
    assert 0.05 > EV_MATCH_S
    # NIS: the sum of the three axes' innovation^2 / S (each 1), only where tested
    assert rows["nis"][2] == pytest.approx(3.0) and math.isnan(rows["nis"][0])
    # identity attitude: body innovations equal the NED ones
    np.testing.assert_allclose(rows["innovation_B"][2], [0.01] * 3)


# ----------------------------------------------------------------------------- the command
@pytest.mark.parametrize("case, kw, says", [
    ("no_imu", {"imu": False}, "/rig/imu"),
    ("no_radar", {"radar_type": None}, "/rig/radar"),
    ("radar_wrong_type", {"radar_type": "sensor_msgs/msg/Imu"}, "expected sensor_msgs/msg/PointCloud2"),
    ("bursty_imu", {"bursty_header": True}, "cannot drive PX4's lockstep"),
])
def test_field_log_that_cannot_go_to_px4_is_exit_2_one_line(tmp_path, capsys, case, kw, says):
    """Refused before PX4 is looked for (``--px4`` names nothing here)."""
    bag = tmp_path / case
    fmap = _write_field_bag(bag, **kw)
    rc = cli_run(["replay", str(bag), "--config", str(fmap), "--ekf", "px4", "--px4", str(tmp_path / "no-px4"),
                  "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and says in err and "Traceback" not in err, err
    assert not (tmp_path / "out" / "report.json").exists()


def test_field_log_without_px4_is_exit_2_one_line(tmp_path, capsys, field_bag):
    bag, fmap = field_bag
    rc = cli_run(["replay", str(bag), "--config", str(fmap), "--ekf", "px4", "--px4", str(tmp_path / "no-px4"),
                  "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "no usable PX4" in err, err


# ----------------------------------------------------------------------------- PX4, the real bag
@pytest.mark.px4
@pytest.mark.slow  # ~25 s: the embedded replay (three lag passes), PX4 boot, 12 s pre-roll, 40 s of log
def test_demo_bag_through_ekf2_is_consistent(realdata, px4_path, tmp_path, monkeypatch):
    """Issue 19's acceptance on the real demo bag, no ground truth: consistency. Measured (PX4
    1.15.3): 407 of 409 valid scans fused (99.5 %: the first starts EV fusion, one falls behind
    ekf2's delayed horizon at the end), 0 resets, NIS mean 1.89 (3 dof); ekf2's prediction of
    the radar's velocity 0.061 / 0.052 / 0.084 m/s RMS (body x / y / z), its ODOMETRY 0.074 / 0.066 /
    0.090; embedded EKF against ekf2 0.015 / 0.019 / 0.020 (same scans, each one's prior)."""
    monkeypatch.chdir(tmp_path)  # PX4's run folder (runs/px4-replay-*) goes here
    bag = realdata / "ti_mmwave_rospkg_demo" / "demo_ti_mmwave_rospkg_format.bag"
    out = tmp_path / "out"
    rc = cli_run(["replay", str(bag), "--ekf", "px4", "--px4", str(px4_path.binary), "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "report.json").read_text())
    assert res["ekf_backend"] == "px4" and res["px4"]["completed"] and res["aiding"] == "velocity"
    f = res["fusion"]["radar_velocity"]
    assert f["fused_fraction_of_valid_scans"] >= 0.95, f  # the figure
    assert f["counts"]["resets"] == 0 and f.get("vision_data_stopped", 0) == 0, f
    assert res["consistency"]["nan_free"]
    # a consistent 3-dof update has NIS mean 3; the band is [0.5, 2] x dof
    assert 1.5 <= f["nis_mean"] <= 6.0, f
    # 0.10 m/s RMS per body axis (the issue's): the radar's own scan noise is ~0.03-0.05 m/s, a
    # scan timed one period wrong gave 0.08-0.14 m/s in the embedded replay, a lever arm left out
    # ~0.07 m/s at the rig's 1 rad/s
    con = res["consistency"]
    for key in ("prior_rms_m_s", "odometry_rms_m_s"):
        assert all(v <= 0.10 for v in con[key].values()), (key, con[key])
    cmp = res["comparison"]
    for key in ("prior_rms_m_s", "snapshot_rms_m_s"):
        assert all(v <= 0.10 for v in cmp[key].values()), (key, cmp[key])
    # the embedded EKF ran beside it on the same scans and passes its own acceptance
    assert res["embedded"]["fusion"]["radar_velocity"]["fused_fraction_of_valid_scans"] >= 0.95
    # nothing ekf2 saw was invented without saying so: no truth, no magnetometer, the pre-roll named
    bridge = res["px4"]["bridge"]
    assert bridge["state_sent"] == 0 and bridge["ev_sent"] == sum(res["velocity"]["valid"])
    assert {s["signal"] for s in res["synthesised"]} == {"pre-roll IMU and barometer", "baro temperature"}
    applied = res["parameters"]["px4"]["applied"]
    assert applied["EKF2_MAG_TYPE"] == 5 and applied["EKF2_HGT_REF"] == 0 and applied["EKF2_EV_CTRL"] == 4
    assert res["px4"]["clock"]["source"] == "header" and res["px4"]["land_detector"]["landed_throughout"]
    for name in ("path_top", "velocity", "innovations", "nis", "biases", "innovations_embedded", "nis_embedded"):
        assert (out / f"{name}.png").is_file(), name
    html = (out / "report.html").read_text()
    assert "What was synthesised" in html and "Embedded EKF against ekf2" in html
