"""``uavsar bench ...``: each benchmark prints one JSON object."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli import limits as L
from harness.cli.common import BENCH_JSON, emit_bench

app = typer.Typer(no_args_is_help=True, help='Benchmarks: each prints one JSON object (ratios measured side by side).')

SEED = typer.Option(0, min=0, max=L.SEED_MAX, help="Random seed.")


@app.command("imaging")
def bench_imaging_cmd(
    seed: int = SEED,
    sensitivity: bool = typer.Option(True, help="Run the velocity bias/jitter sensitivity sweep."),
    repeats: int = typer.Option(15, min=1, max=L.REPEATS_MAX, help="Timing repeats."),
    json_out: bool = BENCH_JSON,
) -> None:
    """HPBW physical vs synthetic, image times, speedup over the loop oracle, sensitivity, near field."""
    from harness.bench.imaging import bench_imaging

    emit_bench(bench_imaging(seed, sensitivity=sensitivity, timing_repeats=repeats), json_out)


@app.command("odometry")
def bench_odometry_cmd(
    trajectories: Optional[int] = typer.Option(None, min=1, max=L.TRAJECTORIES_MAX,
                                               help="Number of trajectories (default: the full fixed set)."),
    seed: int = SEED,
    json_out: bool = BENCH_JSON,
) -> None:
    """Altitude and ego-velocity accuracy over emulated trajectories, and the real-data consistency figures."""
    from harness.bench.odometry import bench_odometry

    emit_bench(bench_odometry(n_trajectories=trajectories, seed=seed, progress=True), json_out)


@app.command("pointcloud")
def bench_pointcloud_cmd(
    dataset: Path = typer.Option(Path("runs/pc_dataset"), help="Dataset directory (test split is used)."),
    checkpoint: Optional[Path] = typer.Option(None, help="Checkpoint (default: the shipped one)."),
    json_out: bool = BENCH_JSON,
) -> None:
    """MHD and Chamfer of the U-Net and a thresholding baseline on the test scenes; inference time."""
    from harness.bench.pointcloud import bench_pointcloud

    emit_bench(bench_pointcloud(dataset, checkpoint), json_out)


@app.command("perf")
def bench_perf_cmd(
    sim_s: float = typer.Option(30.0, min=L.SIM_S_MIN, max=L.SIM_S_MAX, help="Vehicle seconds of lateral passes to fly."),
    seed: int = SEED,
    json_out: bool = BENCH_JSON,
) -> None:
    """Real-time factor of the embedded closed loop with both radars, estimators, synthetic array and U-Net."""
    from harness.bench.perf import bench_perf

    emit_bench(bench_perf(sim_s=sim_s, seed=seed), json_out)


@app.command("autofocus")
def bench_autofocus_cmd(
    seed: int = SEED,
    n_scans: int = typer.Option(8, min=1, max=L.SCANS_MAX, help="Velocity-error draws per noise level and scene."),
    json_out: bool = BENCH_JSON,
) -> None:
    """Peak shift and beamwidth with autopilot-like velocity errors, raw against autofocus; time per window."""
    from harness.bench.autofocus import bench_autofocus

    emit_bench(bench_autofocus(seed=seed, n_scans=n_scans), json_out)


@app.command("emulator")
def bench_emulator(
    json_out: bool = BENCH_JSON,
    repeats: int = typer.Option(20, min=1, max=L.REPEATS_MAX, help="Frames timed per radar."),
    scatterers: int = typer.Option(2000, min=1, max=L.SCATTERERS_MAX, help="Scatterers in the front radar's frame."),
) -> None:
    """Time one IWR1843 and one IWR6843-ODS frame; report the ratio to the frame period."""
    from harness.bench.emulator import bench_emulator as run

    emit_bench(run(repeats=repeats, n_scatterers=scatterers), json_out)
