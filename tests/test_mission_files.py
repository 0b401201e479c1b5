"""A user's own mission file (issue #22): ``uavsar fly PATH.py`` flies any file that defines
``async def run(drone, ctx)``; a file that is not a mission is refused before take-off (exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import missions
from missions.common import DEFAULT_CHECKS

REPO = Path(__file__).resolve().parents[1]

USER_MISSION = '''
"""A user's mission, outside the repository: take off to 1.2 m, hold 2 s, land."""
from missions.common import Check, STABILITY_CHECKS, offboard_flight

DEFAULTS = {"altitude_m": 1.2, "hold_s": 2.0}
CHECKS = (Check("autopilot altitude MAE", "odometry.altitude_mae_m", "<=", 0.05), *STABILITY_CHECKS)


async def run(drone, ctx):
    p = {**DEFAULTS, **ctx.params}
    async with offboard_flight(drone, ctx, p["altitude_m"]) as flight:
        ph = ctx.begin("hold")
        await flight.hold(p["hold_s"])
        ctx.end(ph)
'''


def _write(tmp_path: Path, text: str, name: str = "my_mission.py") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_a_mission_file_loads_with_its_own_checks_and_defaults(tmp_path):
    mod = missions.load(str(_write(tmp_path, USER_MISSION)))
    assert mod.DEFAULTS == {"altitude_m": 1.2, "hold_s": 2.0}
    assert [c.name for c in mod.CHECKS][0] == "autopilot altitude MAE"
    bare = missions.load(_write(tmp_path, "async def run(drone, ctx):\n    pass\n", "bare.py"))
    assert bare.DEFAULTS == {} and bare.CHECKS == DEFAULT_CHECKS


@pytest.mark.parametrize("text, why", [
    ("x = 1\n", "no `async def run"),
    ("def run(drone, ctx):\n    pass\n", "no `async def run"),
    ("async def run(drone):\n    pass\n", "cannot be called as run"),
    ("async def run(drone, ctx):\n    pass\nDEFAULTS = [1]\n", "DEFAULTS must be a dict"),
    ("async def run(drone, ctx):\n    pass\nCHECKS = ('fast',)\n", "CHECKS must be a tuple"),
    ("async def run(drone, ctx)\n    pass\n", "importing it failed: SyntaxError"),
    ("raise RuntimeError('boom')\n", "importing it failed: RuntimeError: boom"),
])
def test_a_file_that_is_not_a_mission_is_refused_with_the_reason(tmp_path, text, why):
    with pytest.raises(missions.MissionFileError, match=why):
        missions.load(str(_write(tmp_path, text, "not_a_mission.py")))


def test_missing_and_non_python_files_are_refused(tmp_path):
    with pytest.raises(missions.MissionFileError, match="no such mission file"):
        missions.load(str(tmp_path / "nope.py"))
    (tmp_path / "m.txt").write_text("async def run(drone, ctx): pass\n")
    with pytest.raises(missions.MissionFileError, match=r"\.py"):
        missions.load(str(tmp_path / "m.txt"))
    with pytest.raises(ValueError, match="unknown mission 'hoover'"):
        missions.load("hoover")


def test_fly_refuses_a_file_that_is_not_a_mission_before_take_off(tmp_path):
    bad = _write(tmp_path, "x = 1\n", "bad.py")
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "harness.cli", "fly", str(bad), "--out", str(out)], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "not a mission" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


@pytest.mark.flight
def test_fly_flies_a_mission_file_from_a_folder_outside_the_repository(tmp_path):
    path = _write(tmp_path, USER_MISSION)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "harness.cli", "fly", str(path), "--out", str(out), "--pointcloud",
                        "none", "--param", "hold_s=1.5"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    report = json.loads((out / "report.json").read_text())
    assert r.returncode == 0, (r.stderr[-2000:], [c for c in report["checks"] if not c["passed"]])
    assert report["mission"] == str(path) and report["mission_params"]["hold_s"] == 1.5
    assert [c["name"] for c in report["checks"]][0] == "autopilot altitude MAE"
    assert report["odometry"]["altitude_mae_m"] <= 0.05


def test_a_sweep_takes_a_mission_file_or_plan_relative_to_the_sweep_file(tmp_path):
    from harness.sweeps.spec import SweepFileError, load_sweep

    _write(tmp_path, USER_MISSION)
    (tmp_path / "s.yaml").write_text("name: mine\nmission: my_mission.py\naiding: truth\nseeds: [0, 1]\n"
                                     "vary: {mission.hold_s: [1.0, 2.0]}\n")
    spec = load_sweep(tmp_path / "s.yaml")
    assert spec.mission == str((tmp_path / "my_mission.py").resolve()) and len(spec.runs()) == 4
    plan = REPO / "missions" / "plans" / "lab_lateral.plan"
    (tmp_path / "p.yaml").write_text(f"name: plan\nmission: {plan}\naiding: truth\nseeds: [0]\n")
    assert load_sweep(tmp_path / "p.yaml").mission == str(plan)
    (tmp_path / "bad.yaml").write_text("name: bad\nmission: nope.py\nseeds: [0]\n")
    with pytest.raises(SweepFileError, match="mission: .*no such mission file"):
        load_sweep(tmp_path / "bad.yaml")
