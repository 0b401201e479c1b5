"""The proof against a real PX4 SITL: GPS-denied flight on radar flow and range alone.

Flies the issue's mission with the real MAVSDK client (take off to 1.5 m in OFFBOARD, hold
20 s, a lateral pass left and one right at 0.5 m/s over 2 m, land) through the HIL bridge in
lockstep, and checks ekf2's velocity against the simulation's truth.

Limits, per NED axis over the passes: mean |v_est - v_true| <= 0.05 m/s (the issue's target;
PX4's own optical-flow flight test asks mean < 0.3 and max < 1.0 m/s) and max <= 0.3 m/s.
Hold: the true horizontal excursion <= 0.3 m over the 20 s (position control on flow-derived
position; a radar flow error of 0.02 m/s integrates to ~0.1 m in 20 s if uncorrected) and
ekf2's own position error drifts <= 0.3 m. No ground contact between the end of the climb and
the start of the landing.

Skips, saying how to point at a PX4, when none is found (``--px4 PATH``, ``PX4_SITL``, or
``px4`` on PATH). Run: ``pytest tests/test_px4_flight.py --px4 /path/to/PX4-Autopilot``.
"""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from harness.flight.px4 import Px4FlightConfig, proof_metrics, proof_mission, px4_sim_config, run_px4_flight
from harness.autopilots.px4.discover import check_ports
from harness.world.sim import AidingMode

pytestmark = [pytest.mark.px4]

MEAN_V_ERR_M_S = 0.05
MAX_V_ERR_M_S = 0.3
HOLD_EXCURSION_M = 0.3
HOLD_DRIFT_M = 0.3


def _free_instance() -> int:
    for i in range(1, 10):  # 0 is the default of hand-started PX4s; stay out of their way
        if all(p["free"] for p in check_ports(i).values()):
            return i
    pytest.skip("no PX4 instance 1..9 has its ports (4560+i, 14540+i, 14580+i, 18570+i) free")


def _fly(px4_path, tmp_path, aiding: AidingMode) -> dict:
    logging.getLogger("harness").setLevel(logging.INFO)
    cfg = Px4FlightConfig(sim=px4_sim_config(aiding), instance=_free_instance(), run_dir=tmp_path / "run")
    result = run_px4_flight(proof_mission, cfg, px4=px4_path)
    m = proof_metrics(result)
    (tmp_path / "metrics.json").write_text(json.dumps(m, indent=1, default=str))
    logging.getLogger(__name__).info("PX4 flight (%s): %s", aiding.value, json.dumps(m, default=str))
    assert result.ulogs, f"PX4 wrote no ULog in {result.run_dir}"
    return m


def _check(m: dict) -> None:
    assert m["passes"]["n"] > 100, "too few odometry samples over the passes"
    mean = np.array(m["passes"]["mean_abs_m_s"])
    assert np.all(mean <= MEAN_V_ERR_M_S), f"mean |v_err| over the passes {mean} m/s > {MEAN_V_ERR_M_S}"
    assert np.all(np.array(m["passes"]["max_abs_m_s"]) <= MAX_V_ERR_M_S)
    assert m["hold_drift"]["true_excursion_m"] <= HOLD_EXCURSION_M
    assert m["hold_drift"]["estimate_drift_m"] <= HOLD_DRIFT_M
    assert m["ground_contacts_in_flight"] == 0


@pytest.mark.flight
@pytest.mark.slow
def test_px4_flight_truth_aiding(px4_path, tmp_path):
    _check(_fly(px4_path, tmp_path, AidingMode.TRUTH))


@pytest.mark.flight
@pytest.mark.slow
def test_px4_flight_emulated_radar(px4_path, tmp_path):
    _check(_fly(px4_path, tmp_path, AidingMode.EMULATED))


def test_px4_dying_mid_lockstep_is_a_clear_error(px4_path, tmp_path):
    """Kill the real PX4 while it runs in lockstep: the bridge raises the runner's error, its log kept."""
    import os
    import signal

    from harness.autopilots.px4.bridge import HilBridge, LinkClosedError
    from harness.autopilots.px4.runner import Px4RunConfig, Px4Runner, Px4RunnerError
    from harness.world.sim import Simulation

    inst = _free_instance()
    runner = Px4Runner(px4_path, tmp_path, Px4RunConfig(instance=inst))
    bridge = HilBridge(inst, stall_timeout_s=5.0, alive_check=runner.poll)
    bridge.listen()
    sim = Simulation(px4_sim_config(AidingMode.TRUTH))
    try:
        runner.start()
        runner.started_ok()
        bridge.accept(30.0)
        motors = np.zeros(4)
        for _ in range(500):  # 2 s of vehicle time in lockstep
            bridge.send_step(sim.step(motors))
            bridge.receive_actuators()
        assert bridge.lockstep and bridge.stats.actuators_received > 400
        assert "parameter set applied" in runner.log_text()
        os.killpg(runner.proc.pid, signal.SIGKILL)
        with pytest.raises((Px4RunnerError, LinkClosedError)) as ei:
            for _ in range(5000):
                bridge.send_step(sim.step(motors))
                bridge.receive_actuators()
        assert "PX4 exited" in str(ei.value) or "closed" in str(ei.value)
        assert runner.log_path.stat().st_size > 0
    finally:
        runner.stop()
        bridge.close()
