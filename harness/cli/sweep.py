"""``uavsar sweep``: parse, run the sweep, point at its table; exit 1 when any run failed."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli import limits as L
from harness.cli.common import EXIT_CHECK_FAILED, EXIT_OK, emit_json


def sweep(
    sweep_file: Path = typer.Argument(..., help="Sweep YAML: mission, backend, axes to vary."),
    workers: int = typer.Option(2, min=1, max=L.WORKERS_MAX, help="Local worker processes (one flight each)."),
    ray: Optional[str] = typer.Option(None, "--ray", help="Run on Ray: 'auto', 'local' or a cluster address."),
    out: Optional[Path] = typer.Option(None, help="Output directory (default runs/sweeps/<name>); the same sweep resumes there."),
    retry_failed: bool = typer.Option(False, help="Fly again the runs recorded as crashed or timed out."),
    force: bool = typer.Option(False, "--force", help="Run into an --out that holds another sweep's results."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Many flights over seeds, scenes and parameters; restartable; table (CSV, JSON), plots, summary.
    Exit 0: every run passed its checks; 1: a run failed a check, crashed or timed out."""
    from harness.sweeps.execute import run_sweep

    result = run_sweep(sweep_file, workers=workers, ray_address=ray, out=out, progress=True, retry_failed=retry_failed,
                       force=force)
    if json_out:
        emit_json(result)
    else:
        typer.echo(f"table: {result['results_csv']}  summary: {result['summary']}")
        if result["failed"]:
            typer.echo(f"{result['failed']} of {len(result['rows'])} runs failed", err=True)
    raise typer.Exit(EXIT_CHECK_FAILED if result["failed"] else EXIT_OK)
