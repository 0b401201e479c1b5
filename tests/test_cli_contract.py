"""The command line's contract (docs/reliability.md): exit 0 done, 1 a check failed, 2 bad input or
usage (one line ``error: ...`` on stderr, no traceback), 3 an internal error; nothing written
outside the folder named; no loader runs a pickle's code; every write whole or not at all.

Every subcommand is run on bad inputs through ``harness.cli.main.run`` (the function the
``uavsar`` script calls), a few through a real ``python -m harness.cli`` child as well. No test
flies: ``fly`` is refused before take-off.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from harness.cli.main import run
from harness.outputs.files import OutputError, atomic_path, atomic_savefig, atomic_savez, atomic_write_text, contained

REPO = Path(__file__).resolve().parents[1]


def cli(capsys, *argv: str) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = run([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_refused(result, *needles: str, code: int = 2) -> None:
    rc, out, err = result
    assert rc == code, (rc, out, err)
    assert "Traceback" not in err and "Traceback" not in out, err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for n in needles:
        assert n in lines[0], (n, lines[0])


class Evil:
    """A pickle that would run code if unpickled in full: it touches ``marker``."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def pickle_globals(path: Path) -> set[tuple[str, str]]:
    """The (module, name) pairs a torch file's pickle would import, read with pickletools (nothing
    is unpickled, so nothing runs)."""
    import pickletools
    import zipfile

    out: set[tuple[str, str]] = set()
    with zipfile.ZipFile(path) as z:
        for name in z.namelist():
            if not name.endswith(".pkl"):
                continue
            strings: list[str] = []
            for op, arg, _ in pickletools.genops(z.read(name)):
                if op.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE"):
                    strings.append(arg)
                elif op.name == "STACK_GLOBAL" and len(strings) >= 2:
                    out.add((strings[-2], strings[-1]))
                elif op.name == "GLOBAL":
                    out.add(tuple(arg.split(" ", 1)))
    return out


def crafted_pickle(path: Path, marker: Path, payload: dict | None = None) -> Path:
    torch.save({**(payload or {}), "evil": Evil(marker)}, path)
    return path


SHARD_KEYS = ("input_NXY", "mask_NXY", "lidar_P2", "lidar_offsets_N1", "p_WR_N3")


def fake_dataset(d: Path, n_scenes: int = 3, n_scans: int = 2, seed: int = 0, preset: str = "paper") -> Path:
    """A tiny dataset on disk without emulation: random inputs, one train / val / test scene each."""
    rng = np.random.default_rng(0)
    d.mkdir(parents=True, exist_ok=True)
    splits = ["train", "val", "test"] + ["train"] * (n_scenes - 3)
    man = {"version": 1, "seed": seed, "n_scenes": n_scenes, "scans_per_scene": n_scans, "preset": preset,
           "scenes": [], "samples": []}
    for i in range(n_scenes):
        shard = f"scene_{i:05d}.npz"
        lid = rng.uniform(0, 3, (10 * n_scans, 2)).astype(np.float32)
        np.savez_compressed(d / shard, input_NXY=rng.uniform(0, 1, (n_scans, 64, 128)).astype(np.float32),
                            mask_NXY=(rng.uniform(0, 1, (n_scans, 64, 128)) > 0.9).astype(np.uint8), lidar_P2=lid,
                            lidar_offsets_N1=np.arange(0, 10 * n_scans + 1, 10, dtype=np.int64),
                            p_WR_N3=np.zeros((n_scans, 3)))
        man["scenes"].append({"index": i, "scene_seed": i, "kind": "lab", "split": splits[i], "shard": shard})
        for k in range(n_scans):
            man["samples"].append({"shard": shard, "index": k, "scene_index": i, "scene_seed": i, "kind": "lab",
                                   "split": splits[i], "scan_index": k})
    (d / "manifest.json").write_text(json.dumps(man))
    return d


def own_log(path: Path) -> Path:
    from harness.logs.writer import FlightLogWriter

    with FlightLogWriter(path) as w:
        for k in range(10):
            w.write_imu(k / 250, [0.0, 0.0, -9.81], [0.0, 0.0, 0.0])
    return path


SWEEP = """
name: {name}
mission: hover
aiding: truth
seeds: [0]
deadline_s: 60
"""


# ------------------------------------------------------------------------------------------------
# every subcommand on bad input: exit 2, one line, no traceback


def test_usage_errors_are_one_line_exit_2(capsys):
    assert_refused(cli(capsys, "nosuch"), "No such command")
    assert_refused(cli(capsys, "bench", "emulator", "--bogus"), "No such option")
    assert_refused(cli(capsys, "sweep"), "Missing argument")
    rc, out, _ = cli(capsys, "version")
    assert rc == 0 and out.strip()


@pytest.mark.parametrize("argv, needle", [
    (["bench", "emulator", "--scatterers", "1000000000"], "--scatterers"),
    (["bench", "emulator", "--scatterers", "0"], "--scatterers"),
    (["bench", "emulator", "--repeats", "-3"], "--repeats"),
    (["bench", "imaging", "--repeats", "0"], "--repeats"),
    (["bench", "odometry", "--trajectories", "0"], "--trajectories"),
    (["bench", "perf", "--sim-s", "0"], "--sim-s"),
    (["bench", "perf", "--sim-s", "-5"], "--sim-s"),
    (["bench", "autofocus", "--n-scans", "0"], "--n-scans"),
    (["bench", "autofocus", "--seed", "-1"], "--seed"),
    (["fly", "--instance", "99"], "--instance"),
    (["fly", "--instance", "-1"], "--instance"),
    (["fly", "--speed", "0"], "--speed"),
    (["fly", "--max-rtf", "0"], "--max-rtf"),
    (["fly", "--seed", "-1"], "--seed"),
    (["px4", "doctor", "--instance", "1000"], "--instance"),
    (["image", "--speed", "100"], "--speed"),
    (["image", "--jitter", "-1"], "--jitter"),
    (["emulate", "--altitude-m", "0"], "--altitude-m"),
    (["dataset", "build", "--scenes", "2"], "--scenes"),
    (["dataset", "build", "--scans-per-scene", "0"], "--scans-per-scene"),
    (["train", "--epochs", "0"], "--epochs"),
    (["train", "--threads", "0"], "--threads"),
    (["train", "--max-train-scans", "0"], "--max-train-scans"),
    (["sweep", "x.yaml", "--workers", "0"], "--workers"),
])
def test_out_of_range_options_are_refused(capsys, argv, needle):
    assert_refused(cli(capsys, *argv), needle)


def test_fly_refuses_bad_input_before_take_off(capsys, tmp_path):
    out = tmp_path / "fly"
    assert_refused(cli(capsys, "fly", "--param", "foo=1", "--out", out), "'foo'", "lateral_pass")
    assert_refused(cli(capsys, "fly", "hover", "--speed", "0.5", "--out", out), "speed_m_s", "hover")
    assert_refused(cli(capsys, "fly", "--param", "novalue", "--out", out), "KEY=VALUE")
    assert_refused(cli(capsys, "fly", "--backend", "embedded", "--px4", "/opt/px4", "--out", out), "--px4")
    assert_refused(cli(capsys, "fly", "--backend", "nosuch", "--out", out), "--backend")
    assert_refused(cli(capsys, "fly", "--aiding", "nosuch", "--backend", "embedded", "--out", out), "--aiding")
    assert_refused(cli(capsys, "fly", "--radar-aiding", "sideways", "--backend", "embedded", "--out", out), "--radar-aiding")
    assert_refused(cli(capsys, "fly", "--backend", "px4", "--instance", "23", "--out", out), "0..9")  # was exit 3
    assert_refused(cli(capsys, "fly", "nosuch", "--backend", "embedded", "--out", out), "unknown mission")
    assert_refused(cli(capsys, "fly", "--scene", "nosuch", "--backend", "embedded", "--out", out), "nosuch")
    assert not out.exists()  # nothing made for a refused flight
    f = tmp_path / "a_file"
    f.write_text("x")
    assert_refused(cli(capsys, "fly", "--backend", "embedded", "--out", f), "is a file")
    assert f.read_text() == "x"
    (out / "report.json").parent.mkdir(parents=True)
    (out / "report.json").write_text("{}")
    assert_refused(cli(capsys, "fly", "--backend", "embedded", "--out", out), "--force")
    assert (out / "report.json").read_text() == "{}"


def test_fly_port_busy_is_refused(capsys, tmp_path):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 14540 + 37))
        assert_refused(cli(capsys, "fly", "--backend", "embedded", "--instance", "37", "--pointcloud", "none",
                           "--out", tmp_path / "f"), "busy", "14577")


def test_emulate_and_image_bad_input(capsys, tmp_path):
    assert_refused(cli(capsys, "emulate", "--scene", "nosuch", "--out", tmp_path / "e"), "nosuch")
    assert_refused(cli(capsys, "image", "--scene", "nosuch", "--out", tmp_path / "i.png"), "nosuch")
    # an existing directory as --out: refused, nothing written beside it
    d = tmp_path / "dir"
    d.mkdir()
    assert_refused(cli(capsys, "image", "--out", d), "is a directory")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir"]
    png = tmp_path / "old.png"
    png.write_bytes(b"old")
    assert_refused(cli(capsys, "image", "--out", png), "--force")
    assert png.read_bytes() == b"old"
    # emulate into a folder of earlier results
    e = tmp_path / "emu"
    e.mkdir()
    (e / "summary.json").write_text("{}")
    assert_refused(cli(capsys, "emulate", "--out", e), "--force")
    f = tmp_path / "file"
    f.write_text("x")
    assert_refused(cli(capsys, "emulate", "--out", f), "is a file")


def test_replay_bad_input(capsys, tmp_path):
    out = tmp_path / "rep"
    assert_refused(cli(capsys, "replay", tmp_path / "none.mcap", "--out", out), "none.mcap")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert_refused(cli(capsys, "replay", empty, "--out", out))
    trunc = tmp_path / "trunc.mcap"
    own_log(trunc)
    trunc.write_bytes(trunc.read_bytes()[:40])
    assert_refused(cli(capsys, "replay", trunc, "--out", out))
    emptybag = tmp_path / "empty.bag"
    emptybag.write_bytes(b"")
    assert_refused(cli(capsys, "replay", emptybag, "--out", out))
    log = own_log(tmp_path / "own.mcap")
    bad_yaml = tmp_path / "map.yaml"
    bad_yaml.write_text("topics: [unclosed\n")
    assert_refused(cli(capsys, "replay", log, "--config", bad_yaml, "--out", out), "--config", "does not apply")
    assert_refused(cli(capsys, "replay", log, "--config", tmp_path / "nomap.yaml", "--out", out), "no such file")
    assert_refused(cli(capsys, "replay", log, "--ekf", "nosuch", "--out", out), "--ekf")
    assert_refused(cli(capsys, "replay", log, "--px4", "/opt/px4", "--out", out), "--px4")
    # a PX4 ULog goes with our flight log's radar, through ekf2 only
    ulg = tmp_path / "flight.ulg"
    ulg.write_bytes(b"ULog")
    assert_refused(cli(capsys, "replay", ulg, "--out", out), "--radar")
    assert_refused(cli(capsys, "replay", log, "--radar", log, "--ekf", "px4", "--out", out), "only with a .ulg")
    assert_refused(cli(capsys, "replay", ulg, "--radar", log, "--out", out), "--ekf px4")
    out.mkdir()
    (out / "report.html").write_text("old")
    assert_refused(cli(capsys, "replay", log, "--out", out), "--force")
    assert (out / "report.html").read_text() == "old"


def test_estimate_bad_input(capsys, tmp_path):
    assert_refused(cli(capsys, "estimate", "altitude", tmp_path / "none.bin"))
    assert_refused(cli(capsys, "estimate", "velocity", tmp_path / "none.csv"))
    for name in ("zero.npz", "zero.bin", "zero.csv", "zero.bag"):
        (tmp_path / name).write_bytes(b"")
    assert_refused(cli(capsys, "estimate", "velocity", tmp_path / "zero.npz"))
    assert_refused(cli(capsys, "estimate", "altitude", tmp_path / "zero.npz"))
    assert_refused(cli(capsys, "estimate", "altitude", tmp_path / "zero.bin"))
    assert_refused(cli(capsys, "estimate", "velocity", tmp_path / "zero.bag"))
    (tmp_path / "bad.csv").write_text("frame,t_s,x\n1,2\n")
    assert_refused(cli(capsys, "estimate", "velocity", tmp_path / "bad.csv"))
    assert_refused(cli(capsys, "estimate", "velocity", tmp_path / "zero.csv", "--solver", "nosuch"))
    assert_refused(cli(capsys, "estimate", "altitude", tmp_path / "zero.bin", "--radar", "nosuch"))


def test_dataset_bad_input(capsys, tmp_path):
    assert_refused(cli(capsys, "dataset", "relabel", tmp_path / "none", "--out", tmp_path / "r"), "none")
    src = fake_dataset(tmp_path / "src")
    assert_refused(cli(capsys, "dataset", "relabel", src, "--out", tmp_path / "r", "--preset", "nosuch"), "nosuch")
    (src / "scene_00001.npz").write_bytes(b"")  # a zero-byte shard
    assert_refused(cli(capsys, "dataset", "relabel", src, "--out", tmp_path / "r2"), "scene_00001.npz")
    (src / "manifest.json").write_text("{not json")
    assert_refused(cli(capsys, "dataset", "relabel", src, "--out", tmp_path / "r3"), "manifest.json")
    f = tmp_path / "file"
    f.write_text("x")
    assert_refused(cli(capsys, "dataset", "build", "--out", f), "is a file")
    assert_refused(cli(capsys, "dataset", "build", "--out", tmp_path / "b", "--preset", "nosuch"), "nosuch")


def test_train_and_bench_pointcloud_bad_input(capsys, tmp_path):
    assert_refused(cli(capsys, "train", "--dataset", tmp_path / "none", "--out", tmp_path / "m.pt"), "none")
    assert_refused(cli(capsys, "bench", "pointcloud", "--dataset", tmp_path / "none"), "none")
    ds = fake_dataset(tmp_path / "ds")
    old = tmp_path / "m.pt"
    old.write_bytes(b"old model")
    assert_refused(cli(capsys, "train", "--dataset", ds, "--out", old, "--epochs", "1"), "--force")
    assert old.read_bytes() == b"old model"
    assert_refused(cli(capsys, "train", "--dataset", ds, "--out", tmp_path, "--epochs", "1"), "directory")
    assert_refused(cli(capsys, "bench", "pointcloud", "--dataset", ds, "--checkpoint", tmp_path / "none.pt"), "none.pt")


def test_sweep_bad_input(capsys, tmp_path):
    assert_refused(cli(capsys, "sweep", tmp_path / "none.yaml"), "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("mission: [unclosed\n")
    assert_refused(cli(capsys, "sweep", bad), "bad.yaml")
    bad.write_text("mission: hover\nvary: {mission.nosuch: [1]}\n")
    assert_refused(cli(capsys, "sweep", bad), "nosuch")


def test_px4_doctor_bad_path(capsys, tmp_path):
    rc, out, err = cli(capsys, "px4", "doctor", "--px4", tmp_path / "nopx4")
    assert rc == 2 and "Traceback" not in err
    assert json.loads(out)  # the doctor's report is still printed


def test_internal_error_is_exit_3_with_traceback_only_under_v(capsys, monkeypatch):
    import harness.bench.emulator as emu

    def boom(**kw):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(emu, "bench_emulator", boom)
    rc, _, err = cli(capsys, "bench", "emulator")
    assert rc == 3 and "ZeroDivisionError: a bug" in err and "Traceback" not in err and "-v" in err
    rc, _, err = cli(capsys, "-v", "bench", "emulator")
    assert rc == 3 and "Traceback" in err


@pytest.mark.parametrize("argv", [
    ["bench", "emulator", "--scatterers", "1000000000"],
    ["image", "--scene", "nosuch", "--out", "{tmp}/x.png"],
    ["estimate", "velocity", "{tmp}/zero.npz"],
])
def test_the_real_command_line(tmp_path, argv):
    (tmp_path / "zero.npz").write_bytes(b"")
    argv = [a.format(tmp=tmp_path) for a in argv]
    r = subprocess.run([sys.executable, "-m", "harness.cli", *argv], cwd=REPO, capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "Aborted" not in r.stderr
    assert r.stderr.strip().startswith("error: ") and len(r.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------------------------------------------
# crafted pickles: refused, their code never runs


def test_crafted_checkpoint_is_refused_and_never_runs(tmp_path, capsys):
    from uavsar.pointcloud.grid import PointCloudError
    from uavsar.pointcloud.infer import PointCloudModel, load_checkpoint

    marker = tmp_path / "ran"
    ck = crafted_pickle(tmp_path / "evil.pt", marker, {"format": "uavsar-unet3/1"})
    with pytest.raises(PointCloudError, match="refused"):
        load_checkpoint(ck)
    with pytest.raises(PointCloudError, match="refused"):
        PointCloudModel(ck)
    # at the command line: fly with the checkpoint named is refused before take-off (exit 2)
    assert_refused(cli(capsys, "fly", "--backend", "embedded", "--pointcloud", ck, "--out", tmp_path / "f"),
                   "refused", "posix.system")
    ds = fake_dataset(tmp_path / "ds")
    assert_refused(cli(capsys, "bench", "pointcloud", "--dataset", ds, "--checkpoint", ck), "refused")
    assert not marker.exists()
    # the test's premise, read without unpickling: the file's pickle calls os.system
    assert ("posix", "system") in pickle_globals(ck) or ("os", "system") in pickle_globals(ck)


def test_crafted_resume_state_is_refused_and_never_runs(tmp_path, capsys):
    from uavsar.pointcloud.grid import PointCloudError
    from uavsar.pointcloud.train import TrainConfig, train_model

    marker = tmp_path / "ran"
    out = tmp_path / "m.pt"
    crafted_pickle(tmp_path / "m.pt.state.pt", marker, {"config": {}})
    x = np.zeros((2, 64, 128), np.float32)
    with pytest.raises(PointCloudError, match="resume state .* refused"):
        train_model(x, x, None, None, out, TrainConfig(epochs=1), resume=True, progress=False)
    ds = fake_dataset(tmp_path / "ds")
    assert_refused(cli(capsys, "train", "--dataset", ds, "--out", out, "--epochs", "1", "--resume"), "refused")
    assert not marker.exists() and not out.exists()


def test_resume_state_is_plain_and_resumes(tmp_path):
    from uavsar.pointcloud.train import TrainConfig, train_model

    rng = np.random.default_rng(1)
    x = rng.uniform(0, 1, (4, 64, 128)).astype(np.float32)
    m = (x > 0.9).astype(np.float32)
    cfg = TrainConfig(epochs=2, batch_size=4, num_threads=1, base_channels=4)
    out = tmp_path / "m.pt"
    train_model(x, m, None, None, out, cfg, progress=False, stop_after_epochs=1)
    state = out.with_name(out.name + ".state.pt")
    torch.load(state, weights_only=True)  # plain tensors and values
    assert not list(tmp_path.glob(".*tmp"))  # no temporary left behind
    res = train_model(x, m, None, None, out, cfg, resume=True, progress=False)
    assert res["epochs"] == 2 and out.exists()


# ------------------------------------------------------------------------------------------------
# containment: names from files never leave their folder


def test_contained_refuses_escapes(tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    assert contained(root, "a.npz") == root / "a.npz"
    for bad in ("../x.npz", "/abs/x.npz", "a/../../x", ""):
        with pytest.raises(OutputError):
            contained(root, bad)
    (root / "link").symlink_to(tmp_path)
    with pytest.raises(OutputError, match="outside"):
        contained(root, "link/x.npz")


def test_manifest_shard_outside_the_dataset_is_refused(tmp_path, capsys):
    src = fake_dataset(tmp_path / "src")
    victim = tmp_path / "x.npz"
    victim.write_bytes(b"precious")
    man = json.loads((src / "manifest.json").read_text())
    man["scenes"][0]["shard"] = "../x.npz"
    for s in man["samples"]:
        if s["scene_index"] == 0:
            s["shard"] = "../x.npz"
    (src / "manifest.json").write_text(json.dumps(man))
    out = tmp_path / "out"
    assert_refused(cli(capsys, "dataset", "relabel", src, "--out", out), "../x.npz")
    assert_refused(cli(capsys, "train", "--dataset", src, "--out", tmp_path / "m.pt"), "../x.npz")
    man["scenes"][0]["shard"] = str(victim)
    (src / "manifest.json").write_text(json.dumps(man))
    assert_refused(cli(capsys, "dataset", "relabel", src, "--out", out))
    assert victim.read_bytes() == b"precious"
    assert not (tmp_path / "x.npz.part.npz").exists()


@pytest.mark.parametrize("name", ["/abs/evil", "../up", "a/b", ".."])
def test_sweep_name_never_leaves_runs_sweeps(tmp_path, capsys, name):
    f = tmp_path / "s.yaml"
    f.write_text(SWEEP.format(name=json.dumps(name)))
    assert_refused(cli(capsys, "sweep", f), "name")
    assert not Path("/abs").exists()


def test_relabel_writes_only_into_out(tmp_path, capsys):
    src = fake_dataset(tmp_path / "src")
    before = {p.name: p.read_bytes() for p in src.iterdir()}
    rc, _, err = cli(capsys, "dataset", "relabel", src, "--out", tmp_path / "out")
    assert rc == 0, err
    assert {p.name: p.read_bytes() for p in src.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "src"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(before)
    # again into the same place: refused without --force, done with it
    assert_refused(cli(capsys, "dataset", "relabel", src, "--out", tmp_path / "out"), "--force")
    assert cli(capsys, "dataset", "relabel", src, "--out", tmp_path / "out", "--force")[0] == 0


# ------------------------------------------------------------------------------------------------
# --force and data loss


def test_dataset_build_refuses_another_dataset(tmp_path):
    from harness.dataset.build import may_resume
    from harness.dataset.masks import DatasetError

    d = fake_dataset(tmp_path / "ds", seed=0)
    same = {"seed": 0, "n_scenes": 3, "scans_per_scene": 2, "preset": "paper"}
    assert may_resume(d, same, force=False)
    for k, v in (("seed", 1), ("preset", "lidar_surface"), ("n_scenes", 4), ("scans_per_scene", 3)):
        with pytest.raises(DatasetError, match=k):
            may_resume(d, {**same, k: v}, force=False)
        assert not may_resume(d, {**same, k: v}, force=True)  # --force: every shard made anew
    (d / "manifest.json").unlink()
    with pytest.raises(DatasetError, match="without a manifest"):
        may_resume(d, same, force=False)


def test_dataset_build_cli_refuses_another_dataset(tmp_path, capsys):
    d = fake_dataset(tmp_path / "ds", seed=0)
    before = (d / "manifest.json").read_text()
    assert_refused(cli(capsys, "dataset", "build", "--out", d, "--seed", "5", "--scenes", "3",
                       "--scans-per-scene", "2"), "seed", "--force")
    assert (d / "manifest.json").read_text() == before


def test_a_shard_that_does_not_load_is_not_done(tmp_path):
    from harness.dataset.manifest import shard_is_whole

    d = fake_dataset(tmp_path / "ds")
    assert shard_is_whole(d / "scene_00000.npz", 2)
    assert not shard_is_whole(d / "scene_00000.npz", 3)
    (d / "scene_00000.npz").write_bytes(b"")
    assert not shard_is_whole(d / "scene_00000.npz", 2)
    (d / "scene_00001.npz").write_bytes((d / "scene_00002.npz").read_bytes()[:100])
    assert not shard_is_whole(d / "scene_00001.npz", 2)


def test_sweep_into_another_sweeps_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.yaml").write_text(SWEEP.format(name="other"))
    (out / "results.csv").write_text("old table")
    f = tmp_path / "mine.yaml"
    f.write_text(SWEEP.format(name="mine"))
    assert_refused(cli(capsys, "sweep", f, "--out", out), "another sweep", "--force")
    assert (out / "results.csv").read_text() == "old table"
    assert (out / "sweep.yaml").read_text() == SWEEP.format(name="other")


def test_sweep_with_a_failed_run_exits_1(tmp_path, capsys):
    """The same sweep resumes in its folder (no run to fly: its one run is recorded as crashed),
    and a sweep with a failed run exits 1."""
    from harness.sweeps.spec import load_sweep

    f = tmp_path / "mine.yaml"
    f.write_text(SWEEP.format(name="mine"))
    out = tmp_path / "out"
    (r,) = load_sweep(f).runs()
    rd = out / "runs" / r.run_id
    rd.mkdir(parents=True)
    (out / "sweep.yaml").write_text(f.read_text())
    rec = {"run_id": r.run_id, "params": dict(r.params), "outcome": "crashed", "returncode": 1, "run_wall_s": 1.0,
           "error": "exit status 1", "report": None}
    (rd / "report.json").write_text(json.dumps(rec))
    rc, _, err = cli(capsys, "sweep", f, "--out", out)
    assert rc == 1, err
    assert "Traceback" not in err and "1 of 1 runs failed" in err
    assert (out / "results.csv").exists()


# ------------------------------------------------------------------------------------------------
# atomic writes: an interrupted write leaves the old file


class Interrupted(Exception):
    pass


def test_atomic_writes_leave_the_old_file_when_interrupted(tmp_path):
    p = tmp_path / "report.json"
    p.write_text("old")
    with pytest.raises(Interrupted), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise Interrupted
    assert p.read_text() == "old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["report.json"]  # no temporary left
    atomic_write_text(p, "new")
    assert p.read_text() == "new"


def test_atomic_npz_png_and_torch(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uavsar.pointcloud.infer import save_atomic

    z = tmp_path / "s.npz"
    atomic_savez(z, a=np.arange(3))
    with np.load(z) as f:
        assert list(f["a"]) == [0, 1, 2]
    with pytest.raises(Interrupted), atomic_path(z, suffix=".npz") as tmp:
        np.savez(tmp, a=np.zeros(1))
        raise Interrupted
    with np.load(z) as f:
        assert list(f["a"]) == [0, 1, 2]

    png = tmp_path / "f.png"
    png.write_bytes(b"old png")
    fig = plt.figure()

    def broken_savefig(*a, **k):
        Path(a[0]).write_bytes(b"half")
        raise Interrupted

    monkeypatch.setattr(fig, "savefig", broken_savefig)
    with pytest.raises(Interrupted):
        atomic_savefig(fig, png)
    assert png.read_bytes() == b"old png"
    monkeypatch.undo()
    atomic_savefig(fig, png)
    plt.close(fig)
    assert png.read_bytes()[:4] == b"\x89PNG"

    ck = tmp_path / "c.pt"
    save_atomic({"w": torch.ones(2)}, ck)

    class Unpicklable:
        def __reduce__(self):
            raise Interrupted

    with pytest.raises(Interrupted):
        save_atomic({"w": Unpicklable()}, ck)
    assert torch.equal(torch.load(ck, weights_only=True)["w"], torch.ones(2))
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c.pt", "f.png", "s.npz"]


def test_save_figure_is_atomic(tmp_path, monkeypatch):
    from harness.outputs import plots

    png = tmp_path / "x.png"
    png.write_bytes(b"old")
    fig, _ = plots.plt.subplots()

    def boom(*a, **k):
        raise Interrupted

    monkeypatch.setattr(fig, "savefig", boom)
    with pytest.raises(Interrupted):
        plots.save_figure(fig, png)
    assert png.read_bytes() == b"old"
    assert not plots.plt.fignum_exists(fig.number)  # closed even when the write failed


def test_yaml_fixture_is_valid():
    assert yaml.safe_load(SWEEP.format(name="x"))["mission"] == "hover"
