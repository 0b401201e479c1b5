"""The ``uavsar`` command.

Exit status everywhere: 0 success (every check passed), 1 a check failed, 2 a setup or usage error.
Heavy modules are imported inside the commands so that ``uavsar --help`` stays instant.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Optional

import typer

from harness.outputs.jsonio import jsonable as _jsonable

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="uavsar: radar-only UAV navigation and synthetic-array sensing, in closed loop with an autopilot.",
)
bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks: each prints one JSON object (ratios measured side by side).")
estimate_app = typer.Typer(no_args_is_help=True, help="Run the radar estimators on frames you bring.")
px4_app = typer.Typer(no_args_is_help=True, help="PX4 SITL helpers.")
dataset_app = typer.Typer(no_args_is_help=True, help="U-Net training data from the emulator.")
app.add_typer(bench_app, name="bench")
app.add_typer(estimate_app, name="estimate")
app.add_typer(px4_app, name="px4")
app.add_typer(dataset_app, name="dataset")

EXIT_OK, EXIT_CHECK_FAILED, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
    """A setup or usage problem: printed without a traceback, exit status 2."""


def _fail(msg: str) -> None:
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(EXIT_USAGE)


def emit_json(obj: dict) -> None:
    """Print one JSON object on stdout (NaN written as null)."""
    typer.echo(json.dumps(_jsonable(obj), indent=2, allow_nan=False))


BENCH_JSON = typer.Option(True, "--json/--no-json", help="One JSON object (default), or --no-json: one 'key = value' line per figure.")


def emit_bench(obj: dict, json_out: bool) -> None:
    """A benchmark's result: one JSON object, or flattened ``a.b = value`` lines for reading."""
    if json_out:
        emit_json(obj)
        return

    def lines(prefix: str, x):
        if isinstance(x, dict):
            for k, v in x.items():
                yield from lines(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            yield f"{prefix} = {json.dumps(x, allow_nan=False)}"

    for line in lines("", _jsonable(obj)):
        typer.echo(line)


@app.callback()
def _main(verbose: bool = typer.Option(False, "--verbose", "-v", help="Debug logging.")) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


@app.command()
def version() -> None:
    """Print the package version."""
    from importlib.metadata import version as v

    typer.echo(v("uavsar"))


@app.command()
def emulate(
    scene: str = typer.Option("lab", help="Scene name (lab, arena) or a scene YAML file."),
    out: Path = typer.Option(Path("runs/emulate"), help="Output directory."),
    seed: int = typer.Option(0, help="Random seed."),
    altitude_m: float = typer.Option(1.5, help="Vehicle altitude above the floor [m]."),
    speed_m_s: float = typer.Option(0.5, help="Lateral speed (to the left) [m/s]."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Emulate one frame of each radar and a lidar scan at the scene's start pose; write frames and PNGs."""
    from harness.snapshot.emulate import run_emulate
    from radar_emulator.adc import EmulatorError
    from radar_emulator.scene import SceneError

    try:
        summary = run_emulate(scene=scene, out=out, seed=seed, altitude_m=altitude_m, speed_m_s=speed_m_s)
    except (SceneError, EmulatorError, FileNotFoundError) as exc:
        _fail(str(exc))
    if json_out:
        emit_json(summary)
    else:
        for k, v in summary.items():
            typer.echo(f"{k}: {v}")


def _parse_params(items: list[str]) -> dict:
    out = {}
    for it in items:
        if "=" not in it:
            _fail(f"--param expects KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


@app.command()
def fly(
    mission: str = typer.Argument("lateral_pass", help="Mission: lateral_pass, hover, altitude_steps, yaw_rotation, box."),
    backend: Optional[str] = typer.Option(None, help="embedded or px4 (default: px4 when one is found, else embedded)."),
    px4: Optional[str] = typer.Option(None, "--px4", help="PX4 SITL: an installed px4 or a build/px4_sitl_default dir."),
    scene: str = typer.Option("lab", help="Scene name or YAML file."),
    seed: int = typer.Option(0, help="Random seed."),
    speed: Optional[float] = typer.Option(None, help="Commanded lateral speed [m/s] (mission parameter speed_m_s)."),
    param: list[str] = typer.Option([], "--param", help="Mission parameter KEY=VALUE (repeatable)."),
    aiding: str = typer.Option("emulated", help="emulated (radar emulator + estimators) or truth (noisy truth)."),
    out: Path = typer.Option(Path("runs/fly"), help="Output directory."),
    max_rtf: float = typer.Option(4.0, help="Cap on the real-time factor (free-running only)."),
    lockstep: bool = typer.Option(True, help="Embedded: the simulation moves only while the mission waits "
                                             "(a seed flies the same flight every time); --no-lockstep: free-running."),
    instance: int = typer.Option(0, help="Instance id: MAVLink port 14540+i (and PX4's 4560+i, ...)."),
    pointcloud: Optional[str] = typer.Option(None, help="U-Net checkpoint for the accepted windows' point clouds "
                                                        "(default: the shipped one; 'none': skip them)."),
    json_out: bool = typer.Option(False, "--json", help="Print report.json to stdout."),
) -> None:
    """Fly a mission and write DIR/report.json, the flight log and PNGs. Exit 0: all checks pass; 1: a check failed."""
    from harness.flight.fly import Backend, FlightSetupError, FlyConfig
    from harness.flight.fly import fly as run_fly
    from harness.world.sim import AidingMode

    params = _parse_params(param)
    if speed is not None:
        params["speed_m_s"] = speed
    if backend is None:
        from harness.autopilots.px4.discover import Px4NotFound, find_px4

        try:
            find_px4(px4)
            backend = "px4"
        except (Px4NotFound, FileNotFoundError):
            if px4:
                _fail(f"--px4 {px4}: no PX4 SITL found there")
            backend = "embedded"
    try:
        be = Backend(backend)
        aid = AidingMode(aiding)
    except ValueError as exc:
        _fail(str(exc))
    cfg = FlyConfig(mission=mission, backend=be, px4_path=px4, scene=scene, seed=seed, mission_params=params,
                    out=out, aiding=aid, max_rtf=max_rtf, progress=True, instance=instance, lockstep=lockstep,
                    pointcloud_checkpoint=pointcloud)
    try:
        report = run_fly(cfg)
    except FlightSetupError as exc:
        _fail(str(exc))
    if json_out:
        emit_json(report)
    else:
        for c in report["checks"]:
            mark = "SKIP" if c.get("skipped") else "PASS" if c["passed"] else "FAIL"
            typer.echo(f"[{mark}] {c['name']}: {c['value']} {c['op']} {c['limit']}" + (f" ({c['skipped']})" if c.get("skipped") else ""))
        typer.echo(f"report: {out / 'report.json'}  ({report['status']})")
    raise typer.Exit(EXIT_OK if report["passed"] else EXIT_CHECK_FAILED)


@app.command()
def replay(
    log: Path = typer.Argument(..., help="Our .mcap / ROS 2 bag, or a field log (ROS 1 .bag, ROS 2 bag)."),
    ekf: str = typer.Option("embedded", help="embedded or px4."),
    px4: Optional[str] = typer.Option(None, "--px4", help="PX4 SITL for --ekf px4."),
    config: Optional[Path] = typer.Option(None, help="YAML map: topic names and radar extrinsics."),
    out: Path = typer.Option(Path("runs/replay"), help="Output directory (report.html, report.json, PNGs)."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Replay a log through the estimators and an EKF; write the paper's figures as a report."""
    from harness.logs.reader import LogError
    from harness.replay.run import replay as run_replay

    try:
        result = run_replay(log, ekf=ekf, px4_path=px4, config=config, out=out)
    except (LogError, FileNotFoundError, ValueError, NotImplementedError) as exc:
        _fail(str(exc))
    if json_out:
        emit_json(result)
    else:
        typer.echo(f"report: {out / 'report.html'}")


@px4_app.command("doctor")
def px4_doctor_cmd(
    px4: Optional[str] = typer.Option(None, "--px4", help="PX4 SITL: an installed px4 or a build/px4_sitl_default dir."),
    instance: int = typer.Option(0, help="PX4 instance id (ports 4560+i, 14540+i, ...)."),
) -> None:
    """Say which PX4 was found, its version, and whether the ports it needs are free."""
    from harness.autopilots.px4.discover import px4_doctor

    report = px4_doctor(px4, instance=instance)
    emit_json(report)
    raise typer.Exit(EXIT_OK if report.get("ok", report.get("found")) else EXIT_USAGE)


@app.command()
def image(
    scene: str = typer.Option("lab", help="Scene (lab, arena) flown along its lateral pass, or 'points'."),
    out: Path = typer.Option(Path("runs/image/fig10.png"), help="PNG to write."),
    seed: int = typer.Option(0, help="Random seed."),
    speed: float = typer.Option(0.3, help="Lateral speed [m/s]."),
    jitter: float = typer.Option(0.0, help="Odometry velocity noise per frame [m/s]."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """The paper's Fig. 10: physical-array and synthetic-array images of an emulated pass, side by side."""
    from harness.snapshot.image import run_image

    out.parent.mkdir(parents=True, exist_ok=True)
    summary = run_image(scene=scene, out=out, seed=seed, speed_m_s=speed, velocity_jitter_m_s=jitter)
    if json_out:
        emit_json(summary)
    else:
        typer.echo(f"wrote {out}")


@bench_app.command("imaging")
def bench_imaging_cmd(
    seed: int = typer.Option(0, help="Random seed."),
    sensitivity: bool = typer.Option(True, help="Run the velocity bias/jitter sensitivity sweep."),
    repeats: int = typer.Option(15, help="Timing repeats."),
    json_out: bool = BENCH_JSON,
) -> None:
    """HPBW physical vs synthetic, image times, speedup over the loop oracle, sensitivity, near field."""
    from harness.bench.imaging import bench_imaging

    emit_bench(bench_imaging(seed, sensitivity=sensitivity, timing_repeats=repeats), json_out)


@estimate_app.command("altitude")
def estimate_altitude_cmd(
    file: Path = typer.Argument(..., help="Raw ADC in the DCA1000 byte layout."),
    radar: str = typer.Option("iwr6843-ods", help="Radar preset for the chirp profile."),
    cfg: Optional[Path] = typer.Option(None, help="TI mmWave SDK .cfg with the chirp profile (overrides the preset's)."),
) -> None:
    """One JSON line per frame: the altitude (range FFT + ZoomFFT), its quality and its valid flag."""
    from harness.replay.estimate import EstimateInputError, estimate_altitude_file

    try:
        for row in estimate_altitude_file(file, radar=radar, cfg=cfg):
            typer.echo(json.dumps(_jsonable(row)))
    except (EstimateInputError, FileNotFoundError) as exc:
        _fail(str(exc))


@estimate_app.command("velocity")
def estimate_velocity_cmd(
    file: Path = typer.Argument(..., help="Point clouds: CSV (frame,t_s,x,y,z,v[,snr]), NPZ, or a ROS bag."),
    radar: str = typer.Option("iwr1843", help="Radar preset (Doppler resolution)."),
    topic: Optional[str] = typer.Option(None, help="Bag topic of the PointCloud2 scans."),
    solver: str = typer.Option("mlesac_wls_2d", help="Ego-velocity solver (see uavsar.ego_velocity.EgoSolver)."),
) -> None:
    """One JSON line per frame: the ego-velocity, its uncertainty, quality and valid flag."""
    from harness.replay.estimate import EstimateInputError, estimate_velocity_file

    try:
        for row in estimate_velocity_file(file, radar=radar, topic=topic, solver=solver):
            typer.echo(json.dumps(_jsonable(row)))
    except (EstimateInputError, FileNotFoundError, ValueError) as exc:
        _fail(str(exc))


@bench_app.command("odometry")
def bench_odometry_cmd(
    trajectories: Optional[int] = typer.Option(None, help="Number of trajectories (default: the full fixed set)."),
    seed: int = typer.Option(0, help="Random seed."),
    json_out: bool = BENCH_JSON,
) -> None:
    """Altitude and ego-velocity accuracy over emulated trajectories, and the real-data consistency figures."""
    from harness.bench.odometry import bench_odometry

    emit_bench(bench_odometry(n_trajectories=trajectories, seed=seed, progress=True), json_out)


@app.command()
def sweep(
    sweep_file: Path = typer.Argument(..., help="Sweep YAML: mission, backend, axes to vary."),
    workers: int = typer.Option(2, help="Local worker processes (one flight each)."),
    ray: Optional[str] = typer.Option(None, "--ray", help="Run on Ray: 'auto', 'local' or a cluster address."),
    out: Optional[Path] = typer.Option(None, help="Output directory (default runs/sweeps/<name>)."),
    retry_failed: bool = typer.Option(False, help="Fly again the runs recorded as crashed or timed out."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Many flights over seeds, scenes and parameters; restartable; table (CSV, JSON), plots, summary."""
    from harness.sweeps.execute import run_sweep
    from harness.sweeps.spec import SweepError, SweepFileError

    try:
        result = run_sweep(sweep_file, workers=workers, ray_address=ray, out=out, progress=True, retry_failed=retry_failed)
    except (SweepFileError, SweepError, FileNotFoundError) as exc:
        _fail(str(exc))
    if json_out:
        emit_json(result)
    else:
        typer.echo(f"table: {result['results_csv']}  summary: {result['summary']}")


@dataset_app.command("build")
def dataset_build(
    out: Path = typer.Option(Path("runs/pc_dataset"), help="Dataset directory (NPZ shards + manifest.json)."),
    scenes: int = typer.Option(64, help="Randomised indoor scenes (splits are by scene)."),
    scans_per_scene: int = typer.Option(8, help="Synthetic-array scans per scene."),
    seed: int = typer.Option(0, help="Random seed."),
    preset: str = typer.Option("paper", help="Mask preset: paper (>= 0.05 within 1 m), reference_code (>= 0.25 within 0.65 m) or lidar_surface."),
) -> None:
    """Emulate synthetic-array scans along lateral passes with lidar-derived masks (progress bar)."""
    from harness.dataset.build import DatasetError, build_dataset

    try:
        manifest = build_dataset(out, n_scenes=scenes, scans_per_scene=scans_per_scene, seed=seed, preset=preset)
    except DatasetError as exc:
        _fail(str(exc))
    typer.echo(f"dataset: {out} ({len(manifest.get('samples', manifest.get('rows', [])))} scans)")


@dataset_app.command("relabel")
def dataset_relabel(
    source: Path = typer.Argument(..., help="Dataset directory from `uavsar dataset build`."),
    out: Path = typer.Option(..., help="New dataset directory (the source is left as it is)."),
    preset: str = typer.Option("lidar_surface", help="Mask preset of the new masks: paper, reference_code or lidar_surface."),
) -> None:
    """Remake a dataset's masks with another preset from its stored inputs and lidar (no emulation)."""
    from harness.dataset.build import DatasetError, relabel_dataset

    try:
        manifest = relabel_dataset(source, out, preset)
    except DatasetError as exc:
        _fail(str(exc))
    typer.echo(f"dataset: {out} ({len(manifest['samples'])} scans, preset {manifest['preset']})")


@app.command()
def train(
    dataset: Path = typer.Option(Path("runs/pc_dataset"), help="Dataset directory from `uavsar dataset build`."),
    out: Path = typer.Option(Path("uavsar/models/unet.pt"), help="Checkpoint to write."),
    epochs: int = typer.Option(20, help="Epochs."),
    seed: int = typer.Option(0, help="Random seed (CPU runs are reproducible)."),
    max_train_scans: Optional[int] = typer.Option(None, help="Use at most this many training scans (the paper: 213)."),
    threads: int = typer.Option(2, help="Torch CPU threads."),
    resume: bool = typer.Option(False, help="Resume from <out>.state.pt."),
) -> None:
    """Train the 3-stage U-Net (0.9 BCE + 0.1 Dice, Adam, flips and small rotations), with checkpoints."""
    from harness.dataset.train import train as run_train

    summary = run_train(dataset, out, epochs=epochs, seed=seed, max_train_scans=max_train_scans, num_threads=threads, resume=resume)
    emit_json({k: v for k, v in summary.items() if k != "history"} if isinstance(summary, dict) else {"out": str(out)})


@bench_app.command("pointcloud")
def bench_pointcloud_cmd(
    dataset: Path = typer.Option(Path("runs/pc_dataset"), help="Dataset directory (test split is used)."),
    checkpoint: Optional[Path] = typer.Option(None, help="Checkpoint (default: the shipped one)."),
    json_out: bool = BENCH_JSON,
) -> None:
    """MHD and Chamfer of the U-Net and a thresholding baseline on the test scenes; inference time."""
    from harness.bench.pointcloud import bench_pointcloud

    emit_bench(bench_pointcloud(dataset, checkpoint), json_out)


@bench_app.command("perf")
def bench_perf_cmd(
    sim_s: float = typer.Option(30.0, help="Vehicle seconds of lateral passes to fly."),
    seed: int = typer.Option(0, help="Random seed."),
    json_out: bool = BENCH_JSON,
) -> None:
    """Real-time factor of the embedded closed loop with both radars, estimators, synthetic array and U-Net."""
    from harness.bench.perf import bench_perf

    emit_bench(bench_perf(sim_s=sim_s, seed=seed), json_out)


@bench_app.command("autofocus")
def bench_autofocus_cmd(
    seed: int = typer.Option(0, help="Random seed."),
    n_scans: int = typer.Option(8, help="Velocity-error draws per noise level and scene."),
    json_out: bool = BENCH_JSON,
) -> None:
    """Peak shift and beamwidth with autopilot-like velocity errors, raw against autofocus; time per window."""
    from harness.bench.autofocus import bench_autofocus

    emit_bench(bench_autofocus(seed=seed, n_scans=n_scans), json_out)


@bench_app.command("emulator")
def bench_emulator(
    json_out: bool = BENCH_JSON,
    repeats: int = typer.Option(20, help="Frames timed per radar."),
    scatterers: int = typer.Option(2000, help="Scatterers in the front radar's frame."),
) -> None:
    """Time one IWR1843 and one IWR6843-ODS frame; report the ratio to the frame period."""
    from harness.bench.timing import bench_emulator as run

    emit_bench(run(repeats=repeats, n_scatterers=scatterers), json_out)


def main() -> None:
    try:
        app()
    except UsageError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(EXIT_USAGE)


if __name__ == "__main__":
    main()
