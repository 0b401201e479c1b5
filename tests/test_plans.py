"""QGroundControl plans as missions (issue #22): read and refused before take-off, flown through
MAVSDK's own importer and the MAVLink mission protocol in AUTO.MISSION."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import missions
from missions.plan import PlanError, pass_legs, read_plan
from missions.plans.generate import text_of

REPO = Path(__file__).resolve().parents[1]
PLAN = REPO / "missions" / "plans" / "lab_lateral.plan"


def test_the_shipped_plan_is_what_its_generator_writes():
    assert PLAN.read_text() == text_of("lab_lateral.plan")


def test_the_lab_plan_has_five_lateral_legs_across_the_heading():
    items = read_plan(PLAN)
    assert [it.command for it in items] == [22, 16, 178, 16, 16, 16, 16, 16, 21]
    # the climb-out leg to the line runs along the heading (no pass); the four passes and the
    # half leg back to the middle run across it
    assert pass_legs(items) == {3, 4, 5, 6, 7}
    mod = missions.load(str(PLAN))
    assert mod.DEFAULTS == {} and "synthetic-array acceptance over the straight legs" in [c.name for c in mod.CHECKS]


def _plan(tmp_path: Path, edit) -> Path:
    doc = json.loads(PLAN.read_text())
    edit(doc)
    p = tmp_path / "edited.plan"
    p.write_text(json.dumps(doc))
    return p


def _survey(doc):
    doc["mission"]["items"].insert(1, {"type": "ComplexItem", "complexItemType": "survey"})


def _servo(doc):
    doc["mission"]["items"][1]["command"] = 183


def _local_frame(doc):
    doc["mission"]["items"][1]["frame"] = 1


def _no_takeoff(doc):
    doc["mission"]["items"].pop(0)


def _nan_position(doc):
    doc["mission"]["items"][3]["params"][4] = None


@pytest.mark.parametrize("edit, why", [
    (_survey, "'survey' items"), (_servo, "command 183 cannot be flown"), (_local_frame, "frame 1"),
    (_no_takeoff, "no take-off item"), (_nan_position, "must be finite"),
])
def test_a_plan_the_autopilots_cannot_fly_is_refused_with_the_item(tmp_path, edit, why):
    with pytest.raises(PlanError, match=why):
        read_plan(_plan(tmp_path, edit))


@pytest.mark.parametrize("text, why", [("{", "not a QGroundControl plan"), ('{"fileType": "Mission"}', "fileType"),
                                       ('{"fileType": "Plan", "mission": {"items": []}}', "no mission items")])
def test_a_file_that_is_not_a_plan_is_refused(tmp_path, text, why):
    p = tmp_path / "x.plan"
    p.write_text(text)
    with pytest.raises(PlanError, match=why):
        missions.load(str(p))


def test_fly_refuses_a_bad_plan_before_take_off_and_writes_nothing(tmp_path):
    bad = _plan(tmp_path, _servo)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "harness.cli", "fly", str(bad), "--out", str(out)], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "command 183 cannot be flown" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


@pytest.mark.flight
def test_the_lab_plan_flies_on_the_embedded_autopilot_with_its_acceptance_over_the_legs(tmp_path):
    from harness.flight.fly import Backend, FlyConfig, fly

    report = fly(FlyConfig(mission=str(PLAN), backend=Backend.EMBEDDED, out=tmp_path / "out", images=0,
                           pointcloud_checkpoint="none"))
    failed = [c for c in report["checks"] if not c["passed"]]
    assert report["passed"], failed
    assert report["sar"]["windows"] > 100 and report["sar"]["acceptance_rate"] >= 0.5
    assert any("mode HOLD -> MISSION" in e[1] for e in report["events"])
