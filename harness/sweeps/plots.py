"""A sweep's plots: one PNG per (figure, varied axis)."""

from __future__ import annotations

import math
from pathlib import Path

from harness.sweeps.spec import RUN_ID_SAFE, SEED_KEY, Band, SweepSpec


def _bands_for(spec: SweepSpec, key: str) -> list[Band]:
    bands = [b for b in spec.bands if b.axis == key]
    if not bands and key == "mission.speed_m_s":
        from uavsar.sar.gate import GatePreset

        gate = GatePreset.PAPER.value
        bands = [Band(key, gate.vy_min_m_s, gate.vy_max_m_s, "synthetic-array gate |v_y| window")]
    return bands


def plot_results(spec: SweepSpec, rows: list[dict], plot_dir: Path) -> list[Path]:
    """One PNG per (figure, varied axis): every run as a dot (failed runs as red crosses), the
    mean over the other axes as a line, and the sweep's bands shaded."""
    from harness.outputs.plots import plt, save_figure

    plot_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    keys = spec.varied_keys or ((SEED_KEY,) if rows else ())
    for key in keys:
        xs_raw = [r.get(f"param.{key}") for r in rows]
        numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs_raw)
        cats = sorted({str(x) for x in xs_raw}) if not numeric else []
        for fig_name in spec.figures:
            pts = [(x if numeric else cats.index(str(x)), r.get(fig_name), r["passed"]) for x, r in zip(xs_raw, rows)
                   if isinstance(r.get(fig_name), (int, float)) and math.isfinite(r[fig_name])]
            fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
            for b in _bands_for(spec, key):
                ax.axvspan(b.low, b.high, color="tab:green", alpha=0.15, label=b.label or f"{b.low:g}-{b.high:g}")
            if pts:
                ok = [(x, y) for x, y, p in pts if p]
                bad = [(x, y) for x, y, p in pts if not p]
                if ok:
                    ax.plot(*zip(*ok), "o", color="tab:blue", alpha=0.7, label="run (passed)")
                if bad:
                    ax.plot(*zip(*bad), "x", color="tab:red", label="run (failed)")
                groups: dict[float, list[float]] = {}
                for x, y, _ in pts:
                    groups.setdefault(x, []).append(y)
                gx = sorted(groups)
                ax.plot(gx, [sum(groups[x]) / len(groups[x]) for x in gx], "-", color="black", lw=1.2, label="mean")
            else:
                ax.text(0.5, 0.5, "no finite values", transform=ax.transAxes, ha="center")
            if cats:
                ax.set_xticks(range(len(cats)), cats, rotation=20)
            ax.set_xlabel(key)
            ax.set_ylabel(fig_name)
            ax.set_title(f"{spec.name}: {fig_name} vs {key}", fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="best")
            paths.append(save_figure(fig, plot_dir / f"{RUN_ID_SAFE.sub('-', fig_name)}__vs__{RUN_ID_SAFE.sub('-', key)}.png"))
    return paths
