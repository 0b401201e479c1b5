"""Flight-regression suite on the embedded backend: every mission flown end to end, in CI too.

Each flight runs the whole loop: JSBSim vehicle, emulated IWR6843-ODS and IWR1843, the altimeter
and ego-velocity estimators, the embedded EKF and controller, the real MAVSDK client flying the
mission script. A regression is a failed check of the mission's own list (``CHECKS`` in the
mission file), reported with its numbers.
"""

from __future__ import annotations

import json

import pytest

from harness.flight.fly import Backend, FlyConfig, fly
from harness.world.sim import Fault
from missions import MISSIONS

pytestmark = [pytest.mark.flight]

# a port block of its own, so a PX4 SITL on the default ports does not interfere
INSTANCE = 7


def _failed(report: dict) -> str:
    bad = [c for c in report["checks"] if not c["passed"]]
    return f"status={report['status']!r}; failed checks: " + json.dumps(bad, indent=1)


def _scene(mission: str) -> str:
    # box flies head-on towards the lab's far wall, where the lab's walker can outvote the static
    # scene in the ego-velocity fit (see docs/odometry.md); it flies the arena, the other missions
    # the lab with its walker
    return "arena" if mission == "box" else "lab"


def _params(mission: str) -> dict:
    # shorter holds than the defaults keep the suite inside its CI budget; the checks are unchanged
    return {"hover": {"hold_s": 15.0}, "altitude_steps": {"hold_s": 3.0}, "lateral_pass": {"passes": 4}}.get(mission, {})


@pytest.mark.parametrize("mission", MISSIONS)
def test_mission_flies_and_passes_its_checks(mission, tmp_path):
    cfg = FlyConfig(mission=mission, backend=Backend.EMBEDDED, out=tmp_path, seed=1, instance=INSTANCE,
                    scene=_scene(mission), mission_params=_params(mission), progress=False, max_rtf=8.0)
    report = fly(cfg)
    assert report["status"] == "completed", _failed(report)
    assert report["passed"], _failed(report)
    # the report has what a user looks at
    for name in ("report.json", "top_view.png", "velocity_altitude.png", "acceptance_timeline.png", "flight.mcap"):
        assert (tmp_path / name).exists(), name
    on_disk = json.loads((tmp_path / "report.json").read_text())
    for key in ("mission", "backend", "px4_version", "seed", "sim_time_s", "wall_time_s", "realtime_factor",
                "stability", "odometry", "sar", "imaging", "checks"):
        assert key in on_disk, key
    assert on_disk["backend"] == "embedded" and on_disk["px4_version"] is None
    if mission == "lateral_pass":
        # the U-Net on the accepted windows, against the lidar from the true poses
        pc = on_disk["imaging"]["pointcloud"]
        assert pc["windows"] >= 5 and pc["empty_clouds"] == 0 and (tmp_path / "point_clouds.png").exists(), pc
        # every accepted window's range-angle image (one mosaic), the first few also alone
        assert (tmp_path / "sar_windows_all.png").exists() and len(list(tmp_path.glob("sar_window_*.png"))) == cfg.images
        row = next(c for c in on_disk["checks"] if c["figure"] == "imaging.pointcloud.mhd_mean_m_vs_visible_lidar")
        assert row["passed"] and not row.get("skipped"), row


@pytest.mark.parametrize(
    "fault, expect",
    [
        (Fault("radar_outage", 14.0, 15.0), "stable"),
        (Fault("spurious", 12.0, 16.0, value=30), "stable"),
        (Fault("imu_bias_step", 12.0, value=0.3), "stable"),
    ],
    ids=["radar_outage_1s", "spurious_burst", "imu_bias_step"],
)
def test_faults_in_hover_stay_stable(fault, expect, tmp_path):
    """1 s without radar, a burst of 30 spurious detections a frame, a 0.3 m/s^2 accelerometer bias
    step: the hover mission's checks still pass and the report lists the fault."""
    cfg = FlyConfig(mission="hover", backend=Backend.EMBEDDED, out=tmp_path, seed=2, instance=INSTANCE,
                    mission_params={"hold_s": 12.0}, faults=(fault,), progress=False, max_rtf=8.0)
    report = fly(cfg)
    assert report["faults"] and report["faults"][0]["kind"] == fault.kind
    assert report["status"] == "completed", _failed(report)
    assert report["passed"], _failed(report)


def test_truth_aided_yaw_rotation_turns_about_the_cg(tmp_path):
    """With truth-aided flow (the radar's own velocity + 0.02 m/s noise) a yaw rotation in place
    must stay within 0.1 m: the flow integrator removes the front radar's lever arm (12 cm ahead),
    the EKF and controller hold the CG. Measured 0.04 m; a lever arm counted twice or not at all
    swings the CG on a 12 cm arc (0.22 m over the +/-90 deg turns)."""
    from harness.world.sim import AidingMode

    cfg = FlyConfig(mission="yaw_rotation", backend=Backend.EMBEDDED, out=tmp_path, seed=1, instance=INSTANCE,
                    aiding=AidingMode.TRUTH, progress=False, max_rtf=8.0, log=False, images=0)
    report = fly(cfg)
    assert report["status"] == "completed", _failed(report)
    assert report["stability"]["hold_drift_m"] <= 0.1, report["stability"]


def test_free_running_flight_still_flies(tmp_path):
    """``lockstep=False`` (``uavsar fly --no-lockstep``): the simulation runs free, paced at
    ``max_rtf``, and the mission streams its setpoints in wall time, as against PX4. A short
    truth-aided lateral pass completes and keeps its velocity and stability checks."""
    from harness.world.sim import AidingMode

    cfg = FlyConfig(mission="lateral_pass", backend=Backend.EMBEDDED, out=tmp_path, seed=1, instance=INSTANCE,
                    aiding=AidingMode.TRUTH, mission_params={"passes": 1, "leg_m": 0.8}, progress=False,
                    max_rtf=2.0, log=False, images=0, lockstep=False)
    report = fly(cfg)
    assert report["status"] == "completed", _failed(report)
    failed = {c["name"] for c in report["checks"] if not c["passed"]}
    # one 0.8 m pass is too short for the synthetic-array acceptance check; the rest must hold
    assert failed <= {"synthetic-array acceptance over the passes"}, _failed(report)
    assert report["odometry"]["velocity_mae_m_s"] < 0.05


def test_lateral_pass_on_radar_velocity_aiding(tmp_path):
    """``--radar-aiding velocity``: the front radar's 3-D velocity in its own frame goes to the EKF
    (with the mount's extrinsics) instead of flow; the down range still gives the height. The pass
    keeps the mission's checks and the velocity against truth; flow is not fused at all."""
    from uavsar.measurements import RadarAiding

    cfg = FlyConfig(mission="lateral_pass", backend=Backend.EMBEDDED, out=tmp_path, seed=1, instance=INSTANCE,
                    radar_aiding=RadarAiding.VELOCITY, mission_params={"passes": 2}, progress=False, max_rtf=8.0,
                    log=False, images=0, pointcloud_checkpoint="none")
    report = fly(cfg)
    assert report["status"] == "completed" and report["radar_aiding"] == "velocity", _failed(report)
    assert report["passed"], _failed(report)
    # the same bound as the mission's own velocity check, against truth from this flight
    assert report["odometry"]["velocity_mae_m_s"] < 0.05
    fusion = report["fusion"]
    assert "flow" not in fusion, fusion
    rv = fusion["radar_velocity"]
    print("radar_velocity fusion:", json.dumps(rv))
    assert rv["counts"]["resets"] == 0 and rv["dof"] == 3
    # 10 Hz over the flight; measured 0.92 of the valid scans fused (seed 1): the rest are gated
    # outliers (the lab's walker, multipath), each counted, none a reset
    assert rv["fused_fraction_of_valid"] >= 0.85 and rv["counts"]["fused"] > 100, rv
    # a consistent filter: the median NIS of the tested updates near chi2(3)'s median (2.37); a loose
    # band, the solver's covariance being a fit's, not the truth's
    assert 0.5 <= rv["nis_median"] <= 6.0, rv
