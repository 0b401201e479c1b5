"""A mission flown on the embedded backend, replayed from its own flight.mcap with --ekf embedded,
gives the flight's odometry errors (issue 8's acceptance test).

The replay is not a bit-exact re-run, so the figures agree within a tolerance, not exactly:

- open loop: the flight's EKF steered the vehicle (its errors fed the controller); the replay's
  fresh EKF only watches the logged IMU, so its errors do not feed back;
- the estimators re-run on the logged detections and the logged first 8 chirp loops of the down
  radar's ADC (the altimeter only uses those, so the ranges are the flight's), but MLESAC draws
  from the replay's own generator, not the flight's stream: on ambiguous frames another
  consensus set can win;
- the EKF is fresh (started on its feet at the rest height), its landed state is inferred from the
  down radar (no valid range = on the feet) instead of the commander's, and it is sampled at the
  radar frames (10 Hz), the flight's at 50 Hz;
- the in-flight window is inferred from the truth (``harness.replay.figures.in_flight_window_s``), the
  flight's from its mission phases.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytestmark = [pytest.mark.flight, pytest.mark.slow]

VELOCITY_TOL_M_S = 0.05
"""|replay - flight| velocity MAE. The radar's per-frame velocity noise is ~0.02 m/s; the replay's
EKF, open loop on the re-run estimates, errs more than the flight's: measured (8 s hover, lab)
0.045 vs 0.025 m/s and, since the nested ground F-test and the sub-bin hover fit changed the
flight, 0.052-0.066 vs 0.022-0.028 m/s (differences 0.020-0.039). The replay's radar estimates
carry 2 s stretches of 0.02 m/s bias on the lateral axis that the flight's own draws did not (another
MLESAC consensus on near-zero Doppler); why its EKF then doubles the flight's error is open.
A broken replay (wrong frame, sign or lever arm) errs by 0.1 m/s and more."""
ALTITUDE_TOL_M = 0.01
"""|replay - flight| altitude MAE: the ranges are the flight's own (same ADC, same tracker), so only
the EKF's fusion differs; one range bin of the altimeter is ~0.04 m, its MAE ~0.009 m;
measured 0.005 vs 0.003 m."""


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> Path:
    from harness.flight.fly import FlyConfig, fly
    from harness.world.sim import AidingMode

    out = tmp_path_factory.mktemp("hover_emulated")
    report = fly(FlyConfig(mission="hover", mission_params={"hold_s": 8.0}, instance=6, progress=False,
                           aiding=AidingMode.EMULATED, out=out))
    assert report["status"] == "completed", report["status"]
    return out


def test_replay_of_own_log_matches_flight(flown: Path) -> None:
    from harness.replay.run import replay

    flight = json.loads((flown / "report.json").read_text())["odometry"]
    result = replay(flown / "flight.mcap", ekf="embedded")
    odo = result["odometry"]
    assert odo["n"] >= 50, odo  # at least 5 s of the hold scored
    assert result["valid_fraction"] > 0.8  # the logged point clouds give the flight's velocities
    assert abs(odo["velocity_mae_m_s"] - flight["velocity_mae_m_s"]) <= VELOCITY_TOL_M_S, (odo, flight)
    assert abs(odo["altitude_mae_m"] - flight["altitude_mae_m"]) <= ALTITUDE_TOL_M, (odo, flight)
    # the altimeter re-run on the logged 8-loop ADC reproduces the flight's range validity
    assert result["altitude"]["valid_fraction"] == pytest.approx(flight["range_valid_fraction"], abs=0.02)
