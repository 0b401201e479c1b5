"""The replay report: ``DIR/report.html`` (one self-contained file, PNGs embedded as base64),
``DIR/report.json`` and the PNGs, each figure present when the data has it:

- altitude estimate against truth over time, Table II statistics (FFT only and ZoomFFT);
- velocity (radar, EKF) against truth over time (the paper's Fig. 8) and the velocity error
  histogram (Fig. 9); without truth, the velocity timeline and the inlier ratios;
- the point-cloud error distribution (Fig. 11) and the Table III statistics;
- the acceptance timeline of the synthetic array;
- the log's issues (truncation, unknown types, time disorder) with counts;
- the EKF (radar-inertial researchers' checks): top view of the estimated path, the three body
  velocities against the radar, the innovations of the radar update with their 3-sigma bounds,
  its NIS against the chi-square band, the bias states with their 1-sigma, the fusion counts per
  aiding source (fused / gated / invalid / resets), the consistency figures and the parameters used;
- a field log through ekf2 (``ekf_backend`` px4 with an ``embedded`` section): ekf2's figures
  above, the embedded EKF's beside them (its innovations, NIS and biases; both on the velocity and
  path figures), the two compared, what was synthesised, ekf2's parameters with why, the clocks
  and EV timing.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

import numpy as np

from harness.outputs.files import atomic_write_text
from harness.outputs.jsonio import jsonable as _jsonable

__all__ = ["write_report", "REPORT_FIGURES"]

REPORT_FIGURES = ("path_top", "velocity", "innovations", "nis", "biases", "innovations_embedded", "nis_embedded",
                  "biases_embedded", "velocity_error_hist", "inlier_ratio", "altitude", "point_cloud_error",
                  "sar_acceptance")
"""Figure names (PNG stems) a report can hold."""


def _fig():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    from harness.outputs.plots import save_figure

    return save_figure(fig, path, dpi=90)


def _arr(x) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in x], dtype=float) if not isinstance(x, np.ndarray) else x


def _arr2(x) -> np.ndarray:
    a = np.array(x, dtype=float)
    return a.reshape(-1, 3) if a.size else np.zeros((0, 3))


def _figures(result: dict, out: Path) -> dict[str, Path]:
    plt = _fig()
    figs: dict[str, Path] = {}
    vel = result.get("velocity")
    if vel and vel["t_s"]:
        t = _arr(vel["t_s"])
        vb = _arr2(vel["v_B_radar_m_s"])
        ve = _arr2(vel.get("v_B_ekf_m_s", []))
        vt = _arr2(vel["v_B_truth_m_s"]) if "v_B_truth_m_s" in vel else None
        tv = _arr(vel["t_valid_s"]) if "t_valid_s" in vel else t
        vm = _arr2(vel.get("v_B_embedded_m_s", []))
        name = _ekf_name(result)
        fig, axs = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
        for i, ax in enumerate(axs):
            ax.plot(tv, vb[:, i], ".", ms=3, label="radar (at its validity time)")
            if vm.shape[0] == t.size:
                ax.plot(t, vm[:, i], "-", lw=1, color="tab:green", label="embedded EKF")
            if ve.shape[0] == t.size:
                ax.plot(t, ve[:, i], "-", lw=1, color="tab:orange", label=name)
            if vt is not None:
                ax.plot(t, vt[:, i], "k-", lw=1, label="truth")
            ax.set_ylabel(f"v_{'xyz'[i]} body FRD [m/s]")
        axs[0].legend(loc="upper right", fontsize=8)
        axs[0].set_title("Velocity over time (Fig. 8)")
        axs[-1].set_xlabel("t [s]")
        figs["velocity"] = _save(fig, out / "velocity.png")
        fig, ax = plt.subplots(figsize=(8, 2.5))
        ax.plot(t, _arr(vel["inlier_ratio"]), ".", ms=3)
        ax.set_ylim(0, 1.05)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("inlier ratio")
        ax.set_title("Ego-velocity inlier ratio per scan")
        figs["inlier_ratio"] = _save(fig, out / "inlier_ratio.png")
        if vt is not None:
            err = vb - vt
            fig, ax = plt.subplots(figsize=(6, 3.5))
            for i in range(3):
                e = err[:, i][np.isfinite(err[:, i])]
                if e.size:
                    ax.hist(e, bins=40, alpha=0.5, label=f"v_{'xyz'[i]}")
            ax.set_xlabel("radar velocity error [m/s]")
            ax.set_ylabel("scans")
            ax.legend(fontsize=8)
            ax.set_title("Velocity error (Fig. 9)")
            figs["velocity_error_hist"] = _save(fig, out / "velocity_error_hist.png")
    figs.update(_ekf_figures(plt, result, out, name=_ekf_name(result)))
    if isinstance(result.get("embedded"), dict):
        emb = _ekf_figures(plt, result["embedded"], out, suffix="_embedded", name="embedded EKF", path=False)
        figs.update(emb)
    alt = result.get("altitude")
    if alt and alt["t_s"]:
        fig, ax = plt.subplots(figsize=(8, 3))
        t = _arr(alt["t_s"])
        ax.plot(t, _arr(alt["fft_m"]), ".", ms=3, label="FFT only")
        ax.plot(t, _arr(alt["zoom_m"]), ".", ms=3, label="ZoomFFT")
        if "truth_m" in alt:
            ax.plot(t, _arr(alt["truth_m"]), "k-", lw=1, label="truth")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("range to floor [m]")
        ax.legend(fontsize=8)
        ax.set_title("Altitude over time (Table II)")
        figs["altitude"] = _save(fig, out / "altitude.png")
    pc = result.get("point_cloud")
    if pc and pc["error_m"]:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.hist(_arr(pc["error_m"]), bins=50)
        ax.set_xlabel("distance to nearest ground-truth point [m]")
        ax.set_ylabel("points")
        ax.set_title("Point-cloud error (Fig. 11)")
        figs["point_cloud_error"] = _save(fig, out / "point_cloud_error.png")
    sar = result.get("sar")
    if sar and sar["t_s"]:
        fig, ax = plt.subplots(figsize=(8, 2))
        acc = np.array(sar["accepted"], bool)
        t = _arr(sar["t_s"])
        ax.scatter(t[acc], np.ones(acc.sum()), c="tab:green", s=12, label="accepted")
        ax.scatter(t[~acc], np.zeros((~acc).sum()), c="tab:red", s=12, label="rejected")
        ax.set_yticks([0, 1], ["rejected", "accepted"])
        ax.set_xlabel("t [s]")
        ax.set_title("Synthetic-array window acceptance")
        figs["sar_acceptance"] = _save(fig, out / "sar_acceptance.png")
    return figs


def _ekf_name(result: dict) -> str:
    return "ekf2" if result.get("ekf_backend") == "px4" else "EKF"


def _ekf_figures(plt, result: dict, out: Path, suffix: str = "", name: str = "EKF", path: bool = True) -> dict[str, Path]:
    """Path (top view), innovations with 3-sigma, NIS against chi-square, bias states (PNG stems
    with ``suffix``; ``name`` labels the EKF)."""
    figs: dict[str, Path] = {}
    ekf = result.get("ekf") or {}
    p = _arr2(ekf.get("p_N_m", []))
    if p.shape[0] and path:
        fig, ax = plt.subplots(figsize=(5.5, 5.5))
        ax.plot(p[:, 1], p[:, 0], "-", lw=1, label=name)
        pe = _arr2(((result.get("embedded") or {}).get("ekf") or {}).get("p_N_m", []))
        if pe.shape[0]:
            ax.plot(pe[:, 1], pe[:, 0], "-", lw=1, color="tab:green", label="embedded EKF")
        if "p_N_truth_m" in ekf:
            pt = _arr2(ekf["p_N_truth_m"])
            ax.plot(pt[:, 1], pt[:, 0], "k-", lw=1, label="truth")
        ax.plot(p[0, 1], p[0, 0], "go", ms=5, label="start")
        ax.plot(p[-1, 1], p[-1, 0], "rs", ms=5, label="end")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8)
        ax.set_title("Estimated path, top view (NED; yaw from the start)" if not pe.shape[0] else
                     "Estimated paths, top view\n(each EKF's own NED; no heading source: yaw from its start)", fontsize=10)
        figs["path_top"] = _save(fig, out / "path_top.png")
    tl = (result.get("fusion_timeline") or {})
    src = "radar_velocity" if "radar_velocity" in tl else ("flow" if "flow" in tl else None)
    if src is not None:
        f = tl[src]
        dof = (result.get("fusion", {}).get(src) or {}).get("dof", 3 if src == "radar_velocity" else 2)
        t = _arr(f["t_s"])
        st = np.array(f["status"])
        y = np.array([v if len(v) == dof else [np.nan] * dof for v in f["innovation"]], float).reshape(-1, dof)
        s = np.array([v if len(v) == dof else [np.nan] * dof for v in f["innovation_var"]], float).reshape(-1, dof)
        fused = st == "fused"
        gated = st == "rejected_gate"
        ned = str(f.get("frame", "")).startswith("NED")
        axes = ("NED" if ned else "xyz") if src == "radar_velocity" else "xy"
        fig, axs = plt.subplots(dof, 1, figsize=(8, 1.9 * dof + 0.6), sharex=True)
        for i, ax in enumerate(np.atleast_1d(axs)):
            sig3 = 3 * np.sqrt(s[:, i])
            ax.fill_between(t, -sig3, sig3, color="tab:blue", alpha=0.2, lw=0, label="±3σ (√S)")
            ax.plot(t[fused], y[fused, i], ".", ms=3, color="tab:blue", label="fused")
            if gated.any():
                ax.plot(t[gated], y[gated, i], "x", ms=4, color="tab:red", label="gated")
            ax.set_ylabel(f"{axes[i]} [m/s]")
        np.atleast_1d(axs)[0].legend(loc="upper right", fontsize=7, ncol=3)
        frame = f"NED, {name}: state - observation" if ned else "radar frame"
        np.atleast_1d(axs)[0].set_title(f"{name}: {src} innovations ({frame})" if src == "radar_velocity"
                                        else f"{name}: flow innovations (body velocity)")
        np.atleast_1d(axs)[-1].set_xlabel("t [s]")
        figs[f"innovations{suffix}"] = _save(fig, out / f"innovations{suffix}.png")
        nis = _arr(f["nis"])
        fs = result.get("fusion", {}).get(src, {})
        fig, ax = plt.subplots(figsize=(8, 2.8))
        ok = np.isfinite(nis)
        ax.semilogy(t[ok & fused], np.maximum(nis[ok & fused], 1e-4), ".", ms=3, label="fused")
        if gated.any():
            ax.semilogy(t[ok & gated], nis[ok & gated], "x", ms=4, color="tab:red", label="gated")
        band = fs.get("nis_band_95")
        if band:
            ax.axhspan(band[0], band[1], color="tab:green", alpha=0.15, label=f"χ²({dof}) 95 %")
        ax.axhline(dof, color="k", lw=0.8, ls="--", label=f"E = {dof}")
        if math.isfinite(fs.get("nis_mean", float("nan"))):
            ax.axhline(fs["nis_mean"], color="tab:orange", lw=1, label=f"mean {fs['nis_mean']:.2f}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("NIS")
        ax.legend(fontsize=7, ncol=5, loc="lower right")
        ax.set_title(f"{name}: {src} NIS against its chi-square band" + (" (sum of the NED axes' NIS)" if ned else ""))
        figs[f"nis{suffix}"] = _save(fig, out / f"nis{suffix}.png")
    if "gyro_bias_B_rad_s" in ekf and (ekf.get("bias_t_s") or ekf.get("t_s")):
        t = _arr(ekf["bias_t_s"] if "bias_t_s" in ekf else ekf["t_s"])
        fig, axs = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
        for ax, key, unit in ((axs[0], "gyro_bias", "rad/s"), (axs[1], "accel_bias", "m/s²")):
            b = _arr2(ekf[f"{key}_B_{'rad_s' if key == 'gyro_bias' else 'm_s2'}"])
            sd = _arr2(ekf[f"{key}_std_{'rad_s' if key == 'gyro_bias' else 'm_s2'}"])
            for i in range(3):
                ax.plot(t, b[:, i], lw=1, label="xyz"[i])
                ax.fill_between(t, b[:, i] - sd[:, i], b[:, i] + sd[:, i], alpha=0.15, lw=0)
            ax.set_ylabel(f"{key.replace('_', ' ')} [{unit}]")
        axs[0].legend(fontsize=8, ncol=3)
        axs[0].set_title(f"{name}: bias states (body FRD) with ±1σ")
        axs[-1].set_xlabel("t [s]")
        figs[f"biases{suffix}"] = _save(fig, out / f"biases{suffix}.png")
    return figs


_LABELS = {"prior_rms_m_s": "the EKF's prediction of the radar's velocity (its prior at the scan's time) less the radar's",
           "odometry_rms_m_s": "ekf2's published ODOMETRY at the scan's time (real time, lever arm added) less the radar's",
           "snapshot_rms_m_s": "the EKF's body velocity at the scan's arrival less the radar's"}


_CMP_LABELS = {"prior_rms_m_s": "their predictions of the same scan (each EKF's prior at the scan's time)",
               "snapshot_rms_m_s": "their body velocities at the scan's arrival"}


def _consistency(con: dict, name: str) -> str:
    if not con.get("moving_window_s"):
        return ""
    w = con["moving_window_s"]
    items = "".join(f"<li>{html.escape(_LABELS.get(k, k))}: " + ", ".join(f"{ax} {v:.3f}" for ax, v in con[k].items())
                    + "</li>" for k in ("prior_rms_m_s", "odometry_rms_m_s", "snapshot_rms_m_s") if con.get(k))
    return (f"<h3>{html.escape(name)}: consistency over the moving part ({w[0]:.1f} - {w[1]:.1f} s)</h3><p>RMS, body "
            f"axes [m/s]:</p><ul>{items or '<li>n/a</li>'}</ul><p>NaN-free: {con.get('nan_free')}.</p>")


def _counts_table(fusion: dict, title: str = "Fusion per aiding source") -> str:
    head = ("<tr><th>source</th><th>fused</th><th>gated</th><th>invalid</th><th>resets</th><th>other</th>"
            "<th>fused / valid</th><th>fused / valid scans</th><th>NIS mean (dof)</th><th>95 % band of the mean</th></tr>")
    rows = ""
    for name, f in fusion.items():
        c = f["counts"]
        other = ", ".join(f"{k} {v}" for k, v in c.items() if k not in ("fused", "gated", "invalid", "resets"))
        band = f.get("nis_mean_band_95") or []
        scans = f"{f['fused_fraction_of_valid_scans']:.3f}" if "fused_fraction_of_valid_scans" in f else ""
        rows += (f"<tr><th>{html.escape(name)}</th><td>{c['fused']}</td><td>{c['gated']}</td><td>{c['invalid']}</td>"
                 f"<td>{c['resets']}</td><td>{html.escape(other)}</td><td>{f['fused_fraction_of_valid']:.3f}</td>"
                 f"<td>{scans}</td><td>{f['nis_mean']:.3g} ({f['dof']})</td>"
                 f"<td>{' - '.join(f'{b:.3g}' for b in band)}</td></tr>")
    return f"<h3>{html.escape(title)}</h3><table>{head}{rows}</table>"


def _table(title: str, rows: dict[str, dict]) -> str:
    cols = ["n", "mean", "std", "rmse", "median_abs", "max_abs"]
    head = "".join(f"<th>{c}</th>" for c in cols)
    body = ""
    for name, st in rows.items():
        cells = "".join(
            f"<td>{st.get(c):.4g}</td>" if isinstance(st.get(c), float) else f"<td>{st.get(c, '')}</td>" for c in cols)
        body += f"<tr><th>{html.escape(name)}</th>{cells}</tr>"
    return f"<h3>{html.escape(title)}</h3><table><tr><th></th>{head}</tr>{body}</table>"


def _html(result: dict, figs: dict[str, Path]) -> str:
    parts = [f"<h1>Replay report</h1><p>log <code>{html.escape(str(result.get('log', '')))}</code>, EKF "
             f"<b>{html.escape(str(result.get('ekf_backend', '')))}</b>, source {html.escape(str(result.get('source', '')))}, "
             f"{result.get('n_scans', 0)} radar scans, {result.get('n_imu', 0)} IMU samples, "
             f"{result.get('duration_s', float('nan')):.1f} s.</p>"]
    issues = (result.get("issues") or {}).get("messages", [])
    if issues:
        parts.append("<h2>Log issues</h2><ul>" + "".join(f"<li class='issue'>{html.escape(m)}</li>" for m in issues) + "</ul>")
    ir = result.get("inlier_ratio_stats", {})
    if ir:
        parts.append(f"<p>Valid velocity estimates: {100 * result.get('valid_fraction', float('nan')):.1f} %; inlier ratio "
                     f"mean {ir.get('mean', float('nan')):.3f}, median {ir.get('median', float('nan')):.3f}, "
                     f"10th percentile {ir.get('p10', float('nan')):.3f}. EKF flow fusion: "
                     f"{html.escape(json.dumps(result.get('ekf', {}).get('flow_status', {})))}.</p>")
    name = _ekf_name(result)
    if result.get("fusion"):
        parts.append(f"<p>Aiding: <b>{html.escape(str(result.get('aiding', '')))}</b>.</p>"
                     + _counts_table(result["fusion"], "Fusion per aiding source" + (f" ({name})" if name != "EKF" else "")))
    parts.append(_consistency(result.get("consistency") or {}, name))
    emb = result.get("embedded")
    if isinstance(emb, dict):
        parts.append("<h2>Embedded EKF on the same scans</h2>")
        if emb.get("fusion"):
            parts.append(_counts_table(emb["fusion"], "Fusion per aiding source (embedded EKF)"))
        parts.append(_consistency(emb.get("consistency") or {}, "embedded EKF"))
    cmp = result.get("comparison") or {}
    if any(k.endswith("_rms_m_s") for k in cmp):
        rows = "".join(f"<tr><th style='text-align:left'>{html.escape(_CMP_LABELS.get(k, k))}</th>"
                       + "".join(f"<td>{v:.3f}</td>" for v in cmp[k].values())
                       + f"<td>{cmp.get(k.removesuffix('_rms_m_s') + '_n', '')}</td></tr>"
                       for k in cmp if k.endswith("_rms_m_s"))
        parts.append("<h3>Embedded EKF against ekf2 (body axes, moving part)</h3><table><tr><th>RMS of the difference "
                     f"[m/s]</th><th>x</th><th>y</th><th>z</th><th>n</th></tr>{rows}</table>")
    if "synthesised" in result:
        syn = result["synthesised"] or []
        items = "".join(f"<li><b>{html.escape(str(x.get('signal', '')))}</b>: {html.escape(str(x.get('source', '')))} "
                        f"({html.escape(str(x.get('why', '')))})</li>" for x in syn)
        parts.append("<h3>What was synthesised</h3>" + (f"<ul>{items}</ul>" if syn else "<p>nothing</p>"))
    px4 = result.get("px4") or {}
    pset = ((result.get("parameters") or {}).get("px4") or {}).get("set") or []
    if pset:
        rows = "".join(f"<tr><th>{html.escape(str(p['name']))}</th><td>{p['value']}</td>"
                       f"<td style='text-align:left'>{html.escape(str(p['why']))}</td></tr>" for p in pset)
        parts.append(f"<h3>PX4 {html.escape(str(px4.get('version', '')))}: parameters set for this log</h3>"
                     f"<table><tr><th>parameter</th><th>value</th><th>why</th></tr>{rows}</table>")
    if px4.get("streams"):
        ev = px4.get("ev_timing") or {}
        age = ev.get("age_at_send_ms") or {}
        parts.append("<h3>Clocks and timing</h3><ul>" + "".join(f"<li>{html.escape(str(x))}</li>" for x in px4["streams"])
                     + (f"<li>radar scans held to {ev.get('hold_ms', float('nan')):.1f} ms after their validity time, "
                        f"{ev.get('n_sent', 0)} sent, age at receipt {age.get('min', float('nan')):.2f}-"
                        f"{age.get('max', float('nan')):.2f} ms</li>" if ev else "")
                     + f"<li>pre-roll {px4.get('preroll_s', float('nan')):.2f} s of PX4 time; not sent: "
                       f"{html.escape(json.dumps(px4.get('not_sent', {})))}; land detector: "
                       f"{html.escape(json.dumps(px4.get('land_detector', {})))}</li></ul>")
    if "velocity_error_stats" in result:
        parts.append(_table("Radar velocity error vs truth [m/s] (body FRD)", result["velocity_error_stats"]))
    if "odometry_errors" in result:
        oe = result["odometry_errors"]
        parts.append(_table("EKF velocity error vs truth [m/s] (NED)", oe["velocity_N"]))
        parts.append(_table("EKF position error vs truth [m] (NED)", oe["position_N"]))
    if "altitude" in result and "table_ii" in result["altitude"]:
        t2 = result["altitude"]["table_ii"]
        parts.append(_table("Table II: altitude error [m]", {"FFT only": t2["fft"], "ZoomFFT": t2["zoom"]}))
    if "point_cloud" in result:
        parts.append(_table("Table III: point-cloud error [m]", {"synthetic array": result["point_cloud"]["table_iii"]}))
    if "sar" in result:
        parts.append(f"<p>Synthetic-array windows accepted: {100 * result['sar']['accepted_fraction']:.1f} % "
                     f"of {len(result['sar']['t_s'])}.</p>")
    for name in REPORT_FIGURES:
        if name in figs:
            b64 = base64.b64encode(figs[name].read_bytes()).decode()
            parts.append(f"<figure id='fig-{name}'><img alt='{name}' src='data:image/png;base64,{b64}'/>"
                         f"<figcaption>{name}</figcaption></figure>")
    if result.get("parameters"):
        parts.append("<h2>Parameters used</h2><details><summary>aiding, solver, EKF, IMU noise of the still "
                     "second</summary><pre>" + html.escape(json.dumps(_jsonable(result["parameters"]), indent=1))
                     + "</pre></details>")
    style = ("body{font-family:sans-serif;max-width:960px;margin:auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #999;padding:2px 6px;text-align:right}img{max-width:100%}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>uavsar replay report</title>"
            f"<style>{style}</style></head><body>{''.join(parts)}</body></html>")


REPORT_FILES = ("report.html", "report.json")
"""A replay report's files; an ``out`` holding one of them needs ``force``."""


def write_report(result: dict, out: str | Path) -> dict[str, Path]:
    """Write ``report.html``, ``report.json`` and the PNGs of a replay result into ``out``.

    Returns the paths: ``html``, ``json`` and one entry per figure written (:data:`REPORT_FIGURES`).
    NaN becomes null in the JSON.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figs = _figures(result, out)
    atomic_write_text(out / "report.html", _html(result, figs))
    doc = _jsonable({k: v for k, v in result.items() if k != "report"})
    doc["figures"] = sorted(figs)
    atomic_write_text(out / "report.json", json.dumps(doc, indent=1, allow_nan=False))
    return {"html": out / "report.html", "json": out / "report.json", **figs}
