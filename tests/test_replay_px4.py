"""``replay(LOG, ekf="px4")``: a recorded flight streamed through PX4 SITL's ekf2 in lockstep.

The fast tests check the log-to-HIL conversion (synthesised magnetometer, landed flow, flow/range
pairing) on a synthetic log with known truth; the ``px4`` test flies a short hover (embedded
autopilot, truth aiding), replays its log through PX4 1.15's ekf2 and compares with the truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.logs.schema import Topic
from harness.logs.writer import FlightLogWriter
from harness.replay.px4 import Px4ReplayConfig, load_streams
from harness.world.sensors import MagParams
from uavsar.measurements import FlowMeasurement, RangeMeasurement

G = 9.80665
REST_HEIGHT_M = 0.12


def _landed_log(path, *, yaw_rad=math.pi / 2, dur_s=1.0, wz_rad_s=0.01):
    """On its feet for ``dur_s`` at yaw ``yaw_rad``: IMU at 250 Hz, invalid flow (floor inside the
    radar's minimum range) and invalid range at 10 Hz, truth at 10 Hz."""
    q = [0.0, 0.0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2)]
    with FlightLogWriter(path) as w:
        for k in range(1, int(dur_s * 250) + 1):
            t = k / 250
            w.write_imu(t, [0.0, 0.0, -G], [0.0, 0.0, wz_rad_s])
            if k % 25 == 0:
                w.write_odometry(Topic.TRUTH_ODOMETRY, t, [0.0, 0.0, -REST_HEIGHT_M], [0.0, 0.0, 0.0], q)
                w.write_range(t, RangeMeasurement(t, float("nan"), 0.05, 4.0, 0, False, "below minimum range"))
                w.write_flow(t, FlowMeasurement(t, 0.1, float("nan"), float("nan"), 0.0, 0.0, wz_rad_s * 0.1, 0,
                                                float("nan"), False, "no distance"))


def test_landed_log_becomes_landed_flow_and_body_mag(tmp_path):
    path = tmp_path / "landed.mcap"
    _landed_log(path)
    s, truth = load_streams(path, landed_range_m=0.06)
    assert s.t_s.size == 250 and truth["t_s"].size == 10
    # mag: at yaw 90 deg the Earth's north component lies along body -y (m_B = R_NB^T m_N), exact
    # (noise-free synthesis, slerp between identical attitudes)
    m_N = np.asarray(MagParams().field_N_gauss)
    np.testing.assert_allclose(s.mag_T3[100], [0.0, -m_N[0], m_N[2]], atol=1e-9)
    assert s.landed_T.all()
    assert len(s.radar_at) == 10
    for fl, rng in s.radar_at.values():
        # landed flow: valid at the landed sensor height, zero velocity -> the flow angles are the
        # gyro integrals alone (PX4 v1.15: pure rotation gives integrated_xy = gyro_xy = 0 here)
        assert fl.valid and fl.distance_m == pytest.approx(0.06) and "landed" in fl.reason
        assert abs(fl.integrated_x_rad) < 1e-12 and abs(fl.integrated_y_rad) < 1e-12
        assert not rng.valid and rng.min_distance_m == pytest.approx(0.05)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="instance"):
        Px4ReplayConfig(instance=12)
    with pytest.raises(ValueError, match="preroll_s"):
        Px4ReplayConfig(preroll_s=0.0)


def test_log_without_flow_is_refused(tmp_path):
    from harness.logs.reader import MissingTopicError

    path = tmp_path / "noflow.mcap"
    with FlightLogWriter(path) as w:
        w.write_imu(0.004, [0, 0, -G], [0, 0, 0])
        w.write_odometry(Topic.TRUTH_ODOMETRY, 0.004, [0, 0, -0.12], [0, 0, 0], [0, 0, 0, 1])
    with pytest.raises(MissingTopicError, match="/aiding/flow"):
        load_streams(path, landed_range_m=0.06)


@pytest.mark.px4
@pytest.mark.slow
def test_px4_replay_of_a_hover_tracks_the_truth(tmp_path, px4_path):
    """Hover (6 s hold at 1.5 m, truth aiding) flown by the embedded autopilot, replayed through
    ekf2. Measured (PX4 1.15.3): velocity MAE 0.018 m/s over the in-flight window and 0.023 m/s
    over the whole airborne span (climb and descent at up to 0.7 m/s), altitude MAE 0.01-0.02 m.

    Tolerances: 0.06 m/s velocity -- ekf2's flow noise floor ``EKF2_OF_N_MIN`` 0.05 rad/s is
    0.075 m/s per frame at 1.5 m, averaged over ~10 frames -> ~0.025 m/s, x2.5 margin for PX4's
    scheduling; an estimator stuck at zero scores 0.20 m/s over the airborne span and a replay
    mis-timed by 0.2 s in the 0.7 m/s climb ~0.1 m/s, so both fail. 0.05 m altitude: the range
    noise ``EKF2_RNG_NOISE`` 0.03 m, truth aiding 0.01 m."""
    from harness.flight.fly import FlyConfig, fly
    from harness.replay.figures import odometry_figures
    from harness.replay.run import replay
    from harness.world.sim import AidingMode

    out = tmp_path / "flight"
    fly(FlyConfig(mission="hover", mission_params={"hold_s": 6.0}, aiding=AidingMode.TRUTH, out=str(out),
                  instance=6, progress=False))
    log_path = out / "flight.mcap"
    res = replay(log_path, ekf="px4", px4_path=px4_path,
                 px4_config=Px4ReplayConfig(instance=6, run_dir=tmp_path / "px4"))
    assert res["ekf_backend"] == "px4" and res["px4"]["completed"]
    assert res["px4"]["bridge"]["flow_sent"] > 100 and res["px4"]["odometry_stats"]["kept"] > 100
    odo = res["odometry"]
    assert odo["velocity_mae_m_s"] < 0.06, odo
    assert odo["altitude_mae_m"] < 0.05, odo
    # the whole airborne span, climb and descent included
    _, truth = load_streams(log_path, landed_range_m=0.06)
    h = -truth["p_N"][:, 2]
    air = np.flatnonzero(h > h[0] + 0.05)
    span = (float(truth["t_s"][air[0]]), float(truth["t_s"][air[-1]]))
    e = res["ekf"]
    fig = odometry_figures(np.array(e["t_s"]), np.array(e["p_N_m"]), np.array(e["v_N_m_s"]), truth, span)
    assert fig["velocity_mae_m_s"] < 0.06, fig


@pytest.mark.px4
@pytest.mark.flight
@pytest.mark.slow
def test_px4_flights_ulog_with_its_log_replays_through_ekf2(tmp_path, px4_path):
    """A PX4 flight leaves a ULog and the same flight log as the embedded backend; ``uavsar replay
    FLIGHT.ulg --radar flight.mcap --ekf px4`` streams the ULog's own IMU, barometer and magnetometer
    with the log's radar through a fresh ekf2 (the flight's EKF2_* parameters), and scores it
    against the flight's ekf2 from the ULog.

    Measured (lateral_pass, flow, PX4 1.15.3): 0.029 / 0.025 / 0.003 m/s RMS per NED axis, above
    issue 19's 0.02 on x and y: the replay's ekf2 runs disarmed, so the land detector keeps it "on
    the ground" (heading instead of 3-axis mag fusion, on-ground flow gating), which the flight's
    was not. The bound here, 0.05 m/s, is a regression guard: twice what a replay with its sensor
    streams mis-timed by one IMU step, or a synthesised magnetometer (0.030 / 0.005 / 0.009),
    gives, and far under a filter that diverged (metres per second)."""
    from harness.flight.fly import Backend, FlyConfig, fly
    from harness.replay.run import replay
    from harness.world.sim import AidingMode

    out = tmp_path / "flight"
    rep = fly(FlyConfig(mission="hover", mission_params={"hold_s": 6.0}, backend=Backend.PX4,
                        px4_path=str(px4_path.binary), aiding=AidingMode.TRUTH, out=str(out), instance=6,
                        progress=False, images=0))
    assert rep["px4"]["ulogs"] and (out / "flight.mcap").is_file()
    res = replay(rep["px4"]["ulogs"][-1], ekf="px4", px4_path=px4_path, radar_log=out / "flight.mcap",
                 px4_config=Px4ReplayConfig(instance=6, run_dir=tmp_path / "px4"))
    assert res["source"] == "ulog" and res["inputs"]["imu"] == res["inputs"]["baro"] == res["inputs"]["mag"] == "ULog"
    against = res["against_flight_ekf2"]
    assert against["n"] > 100
    assert max(against["velocity_rms_m_s_axes"]) < 0.05, against["velocity_rms_m_s_axes"]
    assert res["odometry"]["velocity_mae_m_s"] < 0.06, res["odometry"]  # and against the truth, as the log replay
