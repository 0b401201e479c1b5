"""`missions.common.standalone_report`: the checks that need no truth, from a vehicle's own telemetry
(a standalone mission against PX4 SIH or a real vehicle). The telemetry here is written by the test,
so the figures are known exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from missions.common import STABILITY_CHECKS, MissionContext, Phase, TelemetryLog, estimator_sigmas, standalone_report


def _flight(offset_n: float = 0.0) -> tuple[TelemetryLog, MissionContext]:
    ctx = MissionContext()
    ctx.phases += [Phase("takeoff", 0.0, 2.0), Phase("hold", 2.0, 8.0), Phase("land", 8.0, 10.0)]
    ctx.setpoints += [(2.0, (0.0, 0.0, -1.5), (0, 0, 0)), (5.0, (1.0, 0.0, -1.5), (0, 0, 0))]
    log = TelemetryLog()
    for t in np.arange(0.0, 10.0, 0.1):
        n = (1.0 if t >= 5.0 else 0.0) + offset_n
        tilt = 20.0 if t < 1.0 else 3.0  # a tilt on the ground (before take-off's end) does not count
        log.rows.append((float(t), n, 0.0, -1.5, tilt))
    log.armed, log.landed = False, "ON_GROUND"
    return log, ctx


def test_tracking_tilt_and_landing_from_the_vehicles_own_estimate():
    log, ctx = _flight(offset_n=0.3)  # 0.3 m north of every setpoint, in the air
    rep = standalone_report(log, ctx, STABILITY_CHECKS)
    st = rep["stability"]
    assert st["horizontal_rms_m"] == pytest.approx(0.3) and st["vertical_rms_m"] == pytest.approx(0.0)
    assert st["max_tilt_deg"] == pytest.approx(3.0) and st["landed"] == 1
    assert {c["name"] for c in rep["checks"]} == {"max tilt", "horizontal tracking RMS", "vertical tracking RMS",
                                                  "landed and disarmed"}  # no check that needs truth
    assert rep["passed"]
    log, ctx = _flight(offset_n=0.6)
    rep = standalone_report(log, ctx, STABILITY_CHECKS)
    assert not rep["passed"] and [c["name"] for c in rep["checks"] if not c["passed"]] == ["horizontal tracking RMS"]
    log.armed = True  # still armed at the end: not landed and disarmed
    assert standalone_report(log, ctx, STABILITY_CHECKS)["stability"]["landed"] == 0


def test_a_flight_with_an_error_or_no_telemetry_does_not_pass():
    log, ctx = _flight()
    assert not standalone_report(log, ctx, STABILITY_CHECKS, error="arming refused")["passed"]
    empty = standalone_report(TelemetryLog(), ctx, STABILITY_CHECKS)
    assert not empty["passed"] and all(not c["passed"] for c in empty["checks"] if c["name"] != "landed and disarmed")


def test_estimator_sigmas_read_the_mavlink_upper_triangles():
    class Cov:  # FAKE MAVSDK Covariance (a unit test of the reading alone)
        def __init__(self, m):
            self.covariance_matrix = m

    class Od:  # FAKE MAVSDK Odometry
        velocity_covariance = Cov([0.04] + [0.0] * 5 + [0.09] + [0.0] * 4 + [0.01] + [0.0] * 9)
        pose_covariance = Cov([0.0] * 11 + [0.25] + [0.0] * 8 + [math.radians(2.0) ** 2])

    s = estimator_sigmas(Od())
    assert s["speed"] == pytest.approx(0.3) and s["down"] == pytest.approx(0.5) and s["yaw_deg"] == pytest.approx(2.0)
    Od.velocity_covariance = Cov([float("nan")] * 21)
    assert estimator_sigmas(Od())["speed"] == 0.0  # unknown: the fixed bound stands
