"""``uavsar estimate altitude|velocity FILE``: one JSON line per frame."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from harness.cli.common import reading_user_file
from harness.outputs.jsonio import jsonable as _jsonable

app = typer.Typer(no_args_is_help=True, help='Run the radar estimators on frames you bring.')


@app.command("altitude")
def estimate_altitude_cmd(
    file: Path = typer.Argument(..., help="Raw ADC in the DCA1000 byte layout."),
    radar: str = typer.Option("iwr6843-ods", help="Radar preset for the chirp profile."),
    cfg: Optional[Path] = typer.Option(None, help="TI mmWave SDK .cfg with the chirp profile (overrides the preset's)."),
) -> None:
    """One JSON line per frame: the altitude (range FFT + ZoomFFT), its quality and its valid flag."""
    from harness.replay.estimate import estimate_altitude_file

    with reading_user_file(file):
        for row in estimate_altitude_file(file, radar=radar, cfg=cfg):
            typer.echo(json.dumps(_jsonable(row)))


@app.command("velocity")
def estimate_velocity_cmd(
    file: Path = typer.Argument(..., help="Point clouds: CSV (frame,t_s,x,y,z,v[,snr]), NPZ, or a ROS bag."),
    radar: str = typer.Option("iwr1843", help="Radar preset (Doppler resolution)."),
    topic: Optional[str] = typer.Option(None, help="Bag topic of the PointCloud2 scans."),
    solver: str = typer.Option("mlesac_wls_2d", help="Ego-velocity solver (see uavsar.ego_velocity.EgoSolver)."),
) -> None:
    """One JSON line per frame: the ego-velocity, its uncertainty, quality and valid flag."""
    from harness.replay.estimate import estimate_velocity_file

    with reading_user_file(file):
        for row in estimate_velocity_file(file, radar=radar, topic=topic, solver=solver):
            typer.echo(json.dumps(_jsonable(row)))
