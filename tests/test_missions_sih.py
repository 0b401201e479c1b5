"""Every mission of ``missions/`` flown standalone (``python -m missions.NAME --url ...``) against a
PX4 SITL that simulates itself: PX4's own SIH physics and sensors (model ``sihsim_quadx``, with
GNSS), a vehicle this project did not build, three runs in a row each.

Readiness is what PX4 reports: its health flags (local position) and an estimate at rest within
what its own ODOMETRY covariance says (`missions.common.wait_healthy` outside the harness's clock),
never bounds made for the harness's radar estimate alone. The streams a mission reads are asked for
(`missions.common.request_streams`). The checks are those that need no truth
(`missions.common.STANDALONE_CHECKS`: tilt, tracking of the mission's setpoints by PX4's estimate,
landed and disarmed), written by the mission's own ``--report``.

PX4 runs with its SIH defaults and only the RC-less, GCS-less failsafe settings
(``harness/autopilots/px4/params/px4_v1_15_sih.params``). Instance 8 (API link UDP 14548).

Measured (PX4 v1.15.3, this 2-core machine, SIH at real time): hover, box and altitude_steps 3 of 3;
lateral_pass 2 of 3 (horizontal tracking RMS of PX4's own estimate against the setpoints 0.43,
0.42, 0.535 m against the mission's 0.5); yaw_rotation failed its first run (vertical tracking
0.2006 m against 0.2). The bounds are the missions' own, made for the harness's vehicle; not
widened here.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
INSTANCE = 8
RUNS_IN_A_ROW = 3
MISSIONS = ("altitude_steps", "box", "hover", "lateral_pass", "yaw_rotation")
MISSION_TIMEOUT_S = 600.0
"""Wall seconds for one standalone mission (SIH runs at real time: 40-90 s each, plus PX4's arming checks)."""


@pytest.mark.px4
@pytest.mark.flight
@pytest.mark.slow
@pytest.mark.parametrize("mission", MISSIONS)
def test_mission_flies_standalone_against_px4_sih_three_times(px4_path, tmp_path, mission):
    from harness.autopilots.px4.discover import PARAMS_DIR, check_ports
    from harness.autopilots.px4.runner import Px4RunConfig, Px4Runner

    taken = [f"{n} {p['port']}" for n, p in check_ports(INSTANCE).items() if not p["free"]]
    if taken:
        pytest.skip(f"PX4 instance {INSTANCE} ports taken ({', '.join(taken)})")
    runner = Px4Runner(px4_path, tmp_path / "px4", Px4RunConfig(
        instance=INSTANCE, model="sihsim_quadx", params_file=PARAMS_DIR / "px4_v1_15_sih.params",
        ready_mark="Startup script returned successfully"))
    try:
        runner.start()
        runner.started_ok()
        for k in range(RUNS_IN_A_ROW):
            report = tmp_path / f"{mission}_{k}.json"
            r = subprocess.run([sys.executable, "-m", f"missions.{mission}", "--url", f"udpin://0.0.0.0:{14540 + INSTANCE}",
                                "--report", str(report)], cwd=REPO, capture_output=True, text=True,
                               timeout=MISSION_TIMEOUT_S, check=False)
            assert report.is_file(), f"run {k}: no report; exit {r.returncode}: {r.stderr[-3000:]}"
            rep = json.loads(report.read_text())
            failed = [c for c in rep["checks"] if not c["passed"]]
            assert r.returncode == 0 and rep["passed"], (f"{mission} run {k} on PX4 SIH: error {rep['error']!r}, "
                                                         f"failed {failed}; PX4 log {runner.log_path}")
            assert {c["name"] for c in rep["checks"]} >= {"max tilt", "landed and disarmed"}
            runner.poll()  # PX4 still up for the next run
    finally:
        runner.stop()
