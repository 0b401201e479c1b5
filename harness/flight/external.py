"""Fly against a PX4 that runs elsewhere (the docker/ compose file's px4io/px4-sitl service).

``python -m harness.flight.external --mission proof --aiding truth`` listens for PX4's simulator
link on ``$UAVSAR_SIM_HOST`` (default 0.0.0.0):4560, flies the mission and writes
``runs/<run>/metrics.json``. PX4's own parameters apply (the GPS-denied set is applied by
:class:`harness.autopilots.px4.runner.Px4Runner` only when the harness starts PX4 itself).
"""

from __future__ import annotations

import argparse
import json
import logging
import os

from harness.autopilots.px4.session import FlightError, default_run_dir
from harness.flight.px4 import Px4FlightConfig, proof_metrics, proof_mission, px4_sim_config, run_px4_flight
from harness.outputs.files import atomic_write_text
from harness.world.sim import AidingMode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--mission", default="proof", help="'proof' or a name from missions.MISSIONS")
    ap.add_argument("--aiding", default="truth", choices=[a.value for a in AidingMode])
    ap.add_argument("--instance", type=int, default=0)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if a.mission == "proof":
        mission = proof_mission
    else:
        from missions import load

        mission = load(a.mission).run
    run_dir = default_run_dir()
    cfg = Px4FlightConfig(sim=px4_sim_config(AidingMode(a.aiding)), instance=a.instance, run_dir=run_dir,
                          external_px4=True, sim_host=os.environ.get("UAVSAR_SIM_HOST", "0.0.0.0"))
    try:
        result = run_px4_flight(mission, cfg)
    except FlightError as e:
        logging.getLogger(__name__).error("%s", e)
        return 1
    atomic_write_text(run_dir / "metrics.json", json.dumps(proof_metrics(result), indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
