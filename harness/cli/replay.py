"""``uavsar replay``: parse, replay, point at the report."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli.common import emit_json, fail


def replay(
    log: Path = typer.Argument(..., help="Our .mcap / ROS 2 bag, or a field log (ROS 1 .bag, ROS 2 bag)."),
    ekf: str = typer.Option("embedded", help="embedded or px4 (PX4 SITL's ekf2; on a field log the embedded EKF "
                                             "runs beside it on the same scans)."),
    aiding: Optional[str] = typer.Option(None, help="flow (radar velocity as optical flow with the down range) or "
                                                    "velocity (the radar's 3-D velocity; the default where the log "
                                                    "has no down-looking range)."),
    px4: Optional[str] = typer.Option(None, "--px4", help="PX4 SITL for --ekf px4."),
    radar: Optional[Path] = typer.Option(None, "--radar", help="With a PX4 ULog as LOG: our flight log whose radar "
                                                               "goes with the ULog's IMU, baro and mag (--ekf px4)."),
    config: Optional[Path] = typer.Option(None, help="YAML map of a field log: topic names and radar extrinsics "
                                                     "(refused for our own logs, which carry both)."),
    out: Path = typer.Option(Path("runs/replay"), help="Output directory (report.html, report.json, PNGs; an earlier "
                                                       "report there needs --force)."),
    force: bool = typer.Option(False, "--force", help="Replace an earlier report in --out."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Replay a log through the estimators and an EKF; write the paper's figures as a report."""
    from harness.replay.inputs import Aiding, EkfBackend, ReplayConfig
    from harness.replay.run import replay as run_replay

    if ekf not in {e.value for e in EkfBackend}:
        fail(f"--ekf {ekf!r}: use {' or '.join(e.value for e in EkfBackend)}")
    if px4 is not None and ekf != EkfBackend.PX4.value:
        fail(f"--px4 does not apply to --ekf {ekf} (only to --ekf px4)")
    if config is not None and not config.is_file():
        fail(f"--config {config}: no such file")
    if aiding is not None and aiding not in {a.value for a in Aiding}:
        fail(f"--aiding {aiding!r}: use {' or '.join(a.value for a in Aiding)}")
    cfg = ReplayConfig(field_map=config, aiding=aiding)
    result = run_replay(log, ekf=ekf, px4_path=px4, config=cfg, out=out, force=force, radar_log=radar)
    if json_out:
        emit_json(result)
    else:
        typer.echo(f"report: {out / 'report.html'}")
