"""``uavsar sweep``: parse, run the sweep, point at its table."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from harness.cli.common import emit_json, fail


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
        fail(str(exc))
    if json_out:
        emit_json(result)
    else:
        typer.echo(f"table: {result['results_csv']}  summary: {result['summary']}")
