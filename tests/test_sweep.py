"""Sweeps: the sweep file model, a tiny local sweep, the same sweep on Ray, kill and resume.

The flights here are real embedded-backend flights (truth-aided radar, one 0.8 m pass: about
20 s of wall time each on this machine), so every flying test is ``slow``; the parsing tests
are instant.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from harness.sweeps.execute import execute_run, run_sweep
from harness.sweeps.spec import EKF2_TO_EMBEDDED, Outcome, SweepFileError, load_sweep, parse_sweep
from harness.sweeps.table import compare_rows, run_is_done

REPO = Path(__file__).resolve().parents[1]

TINY = """
name: tiny
mission: lateral_pass
aiding: truth
seeds: [0]
fixed: {mission.passes: 1, mission.leg_m: 0.8, mission.end_hold_s: 0.3, mission.ramp_s: 0.5}
vary:
  mission.speed_m_s: [0.3, 0.5]
max_rtf: 8
deadline_s: 300
"""


def write(tmp_path: Path, text: str, name: str = "sweep.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


# ------------------------------------------------------------------ the sweep file


def test_example_sweep_parses_into_15_runs_with_stable_ids():
    spec = load_sweep(REPO / "harness" / "sweeps" / "examples" / "acceptance_vs_speed.yaml")
    runs = spec.runs()
    assert len(runs) == 5 * 3
    assert spec.varied_keys == ("mission.speed_m_s", "seed")
    speeds = sorted({r.param("mission.speed_m_s") for r in runs})
    assert speeds[0] == 0.2 and speeds[-1] == 0.8
    assert len({r.run_id for r in runs}) == len(runs)
    # ids depend on the parameters only: parsing again gives the same ids
    assert [r.run_id for r in load_sweep(spec.source).runs()] == [r.run_id for r in runs]
    assert any(b.axis == "mission.speed_m_s" and (b.low, b.high) == (0.30, 0.70) for b in spec.bands)


def test_run_id_changes_with_a_fixed_parameter(tmp_path):
    a = load_sweep(write(tmp_path, TINY, "a.yaml")).runs()
    b = load_sweep(write(tmp_path, TINY.replace("mission.leg_m: 0.8", "mission.leg_m: 0.9"), "b.yaml")).runs()
    assert {r.run_id for r in a}.isdisjoint({r.run_id for r in b})


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("mission: nope\n", "mission: unknown mission 'nope'"),
        ("seeds: [0]\n", "mission: missing"),
        ("mission: lateral_pass\nvary: {mission.speed: [0.3]}\n", "vary.mission.speed: 'speed' is not a parameter of lateral_pass"),
        ("mission: lateral_pass\nvary: {mission.speed_m_s: 0.3}\n", "vary.mission.speed_m_s: must be a list"),
        ("mission: lateral_pass\nvary: {speed: [0.3]}\n", "vary.speed: 'speed' is not a parameter"),
        ("mission: lateral_pass\nvary: {autopilot.EKF2_NOPE: [1.0]}\n", "'EKF2_NOPE' is not known to the embedded autopilot"),
        ("mission: lateral_pass\nvary: {autopilot.EKF2_OF_N_MIN: [-1.0]}\n", "run "),
        ("mission: lateral_pass\nvary: {impairments.front.drop_probability: [2.0]}\n", "drop_probability must be in [0, 1]"),
        ("mission: lateral_pass\nvary: {impairments.side.drop_probability: [0.1]}\n", "impairments.front.<field>"),
        ("mission: lateral_pass\nseeds: [-1]\n", "seeds: seed must be an integer >= 0"),
        ("mission: lateral_pass\nscene: moon\n", "scene: unknown scene 'moon'"),
        ("mission: lateral_pass\nbackend: gazebo\n", "backend: 'gazebo' is not one of embedded, px4"),
        ("mission: lateral_pass\nspeed: 1\n", "speed: unknown entry"),
        ("mission: lateral_pass\nvary: {seed: [0, 0]}\n", "vary.seed: repeats a value"),
        ("mission: lateral_pass\nvary: {mission.passes: [1]}\nruns: [{seed: 1}]\n", "runs: give either 'vary'"),
        ("mission: lateral_pass\nruns: [{seed: 1}, {seed: 1}]\n", "have the same parameters"),
        ("mission: lateral_pass\nbands: [{axis: seed, low: 1}]\n", "bands[0]: needs axis, low, high"),
        ("- just a list\n", "must be a mapping"),
        ("mission: [unclosed\n", "not valid YAML"),
    ],
)
def test_sweep_file_errors_name_the_file_and_the_entry(tmp_path, text, fragment):
    p = write(tmp_path, text, "bad.yaml")
    with pytest.raises(SweepFileError) as e:
        load_sweep(p)
    assert str(p) in str(e.value)
    assert fragment in str(e.value)


def test_missing_file_is_a_sweep_file_error(tmp_path):
    with pytest.raises(SweepFileError, match="cannot read"):
        load_sweep(tmp_path / "absent.yaml")


def test_explicit_run_list_times_seeds_and_ekf2_names_map_onto_the_embedded_ekf():
    from harness.sweeps.spec import fly_overrides

    spec = parse_sweep({"mission": "hover", "seeds": [3, 4],
                        "runs": [{"autopilot.EKF2_OF_N_MIN": 0.05}, {"autopilot.EKF2_OF_N_MIN": 0.08, "seed": 9}]})
    runs = spec.runs()
    assert [(r.param("autopilot.EKF2_OF_N_MIN"), r.param("seed")) for r in runs] == [(0.05, 3), (0.05, 4), (0.08, 9)]
    kw = fly_overrides(spec, runs[0])
    assert dict(kw["ekf_overrides"]) == {EKF2_TO_EMBEDDED["EKF2_OF_N_MIN"][0]: 0.05}
    # EKF2_OF_DELAY is a delay in ms: the embedded EKF's stamp offset is -delay in s
    spec = parse_sweep({"mission": "hover", "fixed": {"autopilot.EKF2_OF_DELAY": 20}})
    kw = fly_overrides(spec, spec.runs()[0])
    assert dict(kw["ekf_overrides"])["flow_time_offset_s"] == pytest.approx(-0.020)



def test_radar_aiding_reaches_the_flight_and_keeps_the_flow_runs_ids():
    from harness.sweeps.execute import payload_of
    from harness.sweeps.spec import fly_overrides
    from uavsar.measurements import RadarAiding

    flow = parse_sweep({"mission": "hover", "seeds": [3]})
    vel = parse_sweep({"mission": "hover", "seeds": [3], "radar_aiding": "velocity"})
    assert flow.radar_aiding is RadarAiding.FLOW and vel.radar_aiding is RadarAiding.VELOCITY
    assert fly_overrides(vel, vel.runs()[0])["radar_aiding"] is RadarAiding.VELOCITY
    assert payload_of(vel, vel.runs()[0])["fly"]["radar_aiding"] == "velocity"  # JSON-able for the child
    # another flight, another id; flow's id is what it was before the key existed
    assert vel.runs()[0].run_id != flow.runs()[0].run_id
    assert flow.runs()[0].run_id == parse_sweep({"mission": "hover", "seeds": [3], "radar_aiding": "flow"}).runs()[0].run_id
    with pytest.raises(SweepFileError, match="radar_aiding"):
        parse_sweep({"mission": "hover", "radar_aiding": "sideways"})
    on_px4 = parse_sweep({"mission": "hover", "backend": "px4", "radar_aiding": "velocity"})  # ekf2's EV velocity
    assert fly_overrides(on_px4, on_px4.runs()[0])["radar_aiding"] is RadarAiding.VELOCITY


# ------------------------------------------------------------------ flying


@pytest.fixture(scope="module")
def tiny_local(tmp_path_factory):
    """The tiny sweep (2 runs) on the local pool with 2 workers."""
    d = tmp_path_factory.mktemp("sweep_local")
    path = write(d, TINY)
    return path, run_sweep(path, workers=2, out=d / "out", progress=False)


def test_compare_rows_is_exact_but_for_the_wall_clock():
    row = {"run_id": "a", "outcome": "ok", "param.seed": 0, "sar.acceptance_rate": 0.5,
           "odometry.velocity_mae_m_s": 0.0123456789, "imaging.psf_3db_deg": float("nan"),
           "wall_time_s": 30.0, "realtime_factor": 0.7, "run_wall_s": 41.0}
    other = {**row, "wall_time_s": 55.0, "realtime_factor": 0.4, "run_wall_s": 70.0}
    assert compare_rows(row, other) == []
    moved = {**other, "odometry.velocity_mae_m_s": 0.0123456788}
    assert compare_rows(row, moved) == ["odometry.velocity_mae_m_s: 0.0123456789 != 0.0123456788"]
    assert compare_rows(row, {**other, "param.seed": 1}) == ["param.seed: 0 != 1"]
    assert compare_rows(row, {k: v for k, v in row.items() if k != "sar.acceptance_rate"}) == \
        ["sar.acceptance_rate: 0.5 != None"]


@pytest.mark.slow
@pytest.mark.flight
def test_tiny_sweep_writes_table_plot_and_summary(tiny_local):
    path, res = tiny_local
    out = Path(res["out"])
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 2 and {r["outcome"] for r in rows} == {Outcome.OK.value}
    assert {float(r["param.mission.speed_m_s"]) for r in rows} == {0.3, 0.5}
    for col in ("sar.acceptance_rate", "odometry.velocity_mae_m_s", "check.synthetic-array acceptance over the passes"):
        assert col in rows[0]
    # truth-aided 0.8 m passes fly well: velocity error of the truth-aided EKF is ~1 cm/s
    assert all(float(r["odometry.velocity_mae_m_s"]) < 0.05 for r in rows)
    js = json.loads((out / "results.json").read_text())
    assert js["summary"]["runs"] == 2 and js["summary"]["outcomes"]["ok"] == 2
    png = out / "plots" / "sar.acceptance_rate__vs__mission.speed_m_s.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    # each run had its own instance slot while they overlapped, its own dir, and one attempt
    reps = [json.loads((out / "runs" / r["run_id"] / "report.json").read_text()) for r in rows]
    assert all(len((out / "runs" / r["run_id"] / "attempts.jsonl").read_text().splitlines()) == 1 for r in rows)
    assert len({rep["instance"] for rep in reps}) == 2
    # run again: everything is done, nothing flies
    again = run_sweep(path, workers=2, out=out, progress=False)
    assert again["flown"] == 0 and again["skipped"] == 2


@pytest.mark.slow
@pytest.mark.flight
def test_tiny_sweep_on_ray_gives_the_same_table(tiny_local, tmp_path):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install ray)")
    path, local = tiny_local
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = run_sweep(path, workers=2, ray_address="local", out=tmp_path / "ray", progress=False)
    finally:
        ray.shutdown()
    assert [r["run_id"] for r in sorted(res["rows"], key=lambda r: r["run_id"])] == \
           [r["run_id"] for r in sorted(local["rows"], key=lambda r: r["run_id"])]
    # artefacts came back into DIR
    for r in res["rows"]:
        assert (tmp_path / "ray" / "runs" / r["run_id"] / "flight" / "report.json").is_file()
        assert (tmp_path / "ray" / "runs" / r["run_id"] / "stderr.log").is_file()
    # Same seeds, same figures: embedded flights run in lockstep, so every column is equal, to the
    # bit, but the wall-clock ones (run_wall_s, wall_time_s, realtime_factor)
    by_id = {r["run_id"]: r for r in local["rows"]}
    for r in res["rows"]:
        assert not compare_rows(by_id[r["run_id"]], r), f"{r['run_id']}: {compare_rows(by_id[r['run_id']], r)}"


@pytest.mark.slow
@pytest.mark.flight
def test_killed_sweep_resumes_without_losing_or_repeating_a_run(tmp_path):
    path = write(tmp_path, TINY.replace("[0.3, 0.5]", "[0.3, 0.4, 0.5]"))
    out = tmp_path / "out"
    code = f"from harness.sweeps.execute import run_sweep; run_sweep({str(path)!r}, workers=2, out={str(out)!r}, progress=False)"
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    runs = load_sweep(path).runs()
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and not any(run_is_done(out / "runs" / r.run_id) for r in runs):
            time.sleep(0.5)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep, its pool workers (the flights watch their parent)
        proc.wait()
    done_before = {r.run_id: (out / "runs" / r.run_id / "report.json").read_text() for r in runs
                   if run_is_done(out / "runs" / r.run_id)}
    assert 1 <= len(done_before) < len(runs), "the kill should land mid-sweep"
    time.sleep(1.5)  # orphaned flights notice their supervisor is gone within 0.5 s
    res = run_sweep(path, workers=2, out=out, progress=False)
    assert res["skipped"] == len(done_before) and res["flown"] == len(runs) - len(done_before)
    assert sorted(r["run_id"] for r in res["rows"]) == sorted(r.run_id for r in runs)  # none lost
    for rid, text in done_before.items():  # not done twice: untouched and started once
        assert (out / "runs" / rid / "report.json").read_text() == text
        assert len((out / "runs" / rid / "attempts.jsonl").read_text().splitlines()) == 1
    failed = [(r["run_id"], r["outcome"], r.get("error")) for r in res["rows"] if r["outcome"] != Outcome.OK.value]
    assert not failed, failed


@pytest.mark.slow
def test_a_hanging_run_is_killed_at_its_deadline_and_recorded(tmp_path):
    """A flight that takes longer than its 5 s deadline (a hover flight takes ~20 s) is killed."""
    spec = parse_sweep({"mission": "hover", "aiding": "truth", "deadline_s": 5})
    from harness.sweeps.execute import payload_of

    payload = payload_of(spec, spec.runs()[0])
    t0 = time.monotonic()
    rec = execute_run(payload, str(tmp_path / "run"))
    assert rec["outcome"] == Outcome.TIMED_OUT.value
    assert time.monotonic() - t0 < 5 + 15  # deadline + terminate grace + kill
    assert (tmp_path / "run" / "stderr.log").is_file() and rec["report"] is None


def test_a_flight_orphaned_before_it_starts_watching_exits_without_flying(tmp_path):
    """The flight process is told its supervisor's pid: one orphaned while it still imported (its parent is
    init by then, so os.getppid() would name the wrong process) must leave at once, not fly on holding the
    run's ports and files."""
    from harness.sweeps.execute import payload_of

    spec = parse_sweep({"mission": "hover", "aiding": "truth"})
    run_json = tmp_path / "run.json"
    run_json.write_text(json.dumps({**payload_of(spec, spec.runs()[0]), "instance": 0}))
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a supervisor that died before its flight looked
    child = subprocess.run([sys.executable, "-m", "harness.sweeps.execute", "_child", str(run_json), str(gone.pid)],
                           cwd=REPO, check=False, capture_output=True, text=True, timeout=120,
                           start_new_session=True)  # as its supervisor starts it: leaving, it kills its group
    # it left by killing its own process group (itself included: SIGKILL); 0 would be a flight flown by an orphan
    assert child.returncode == -signal.SIGKILL, child.stderr[-2000:]
    assert not (tmp_path / "flight").exists()


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def test_an_orphaned_flight_keeps_its_instance_slot(tmp_path, monkeypatch):
    """The supervisor hands the slot's lock to the flight: killing the supervisor alone (SIGKILL) leaves the
    slot taken while the flight lives, so the next run takes another slot instead of the orphan's ports."""
    import tempfile

    from harness.sweeps.execute import instance_slot

    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)  # re-read TMPDIR here as in the child
    supervisor = textwrap.dedent("""
        import subprocess, sys, time
        from harness.sweeps.execute import instance_slot
        with instance_slot(max_instances=2) as (i, fd):
            flight = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], pass_fds=(fd,),
                                      start_new_session=True)
            print(i, flight.pid, flush=True)
            time.sleep(60)
    """)
    sup = subprocess.Popen([sys.executable, "-c", supervisor], cwd=REPO, stdout=subprocess.PIPE, text=True,
                           env={**os.environ, "TMPDIR": str(tmp_path)})
    slot, flight_pid = (int(x) for x in sup.stdout.readline().split())
    try:
        sup.kill()
        sup.wait(timeout=30)
        with instance_slot(max_instances=2) as (i, _):
            assert (slot, i) == (0, 1)  # the orphan's slot 0 is still held
    finally:
        os.kill(flight_pid, signal.SIGKILL)
        sup.stdout.close()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and _alive(flight_pid):  # the kernel drops its lock as it exits
        time.sleep(0.05)
    with instance_slot(max_instances=2) as (i, _):  # the orphan gone, its slot is free again
        assert i == 0
