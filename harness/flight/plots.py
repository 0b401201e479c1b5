"""The PNGs of a flight: top view, velocity and altitude against truth, acceptance timeline, images."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harness.flight.record import est_to_truth_offset
from harness.outputs.plots import draw_scene_top, save_figure  # noqa: E402
from harness.world.frames import ned_to_enu  # noqa: E402


def _shade_phases(ax, phases, names=("pass",), color="tab:green") -> None:
    for ph in phases:
        if ph.name in names and np.isfinite(ph.t_end_s):
            ax.axvspan(ph.t_start_s, ph.t_end_s, color=color, alpha=0.12, lw=0)


def top_view(path: Path, sim, rec) -> Path:
    A = rec.arrays()
    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    draw_scene_top(ax, sim.scene)
    pt = ned_to_enu(A["truth_p"]) + sim.start_W
    pe = ned_to_enu(A["est_p"] - est_to_truth_offset(rec)) + sim.start_W
    ax.plot(pt[:, 0], pt[:, 1], color="k", lw=1.5, label="truth")
    ax.plot(pe[:, 0], pe[:, 1], color="tab:red", lw=1.0, ls="--", label="autopilot estimate")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("top view: truth against the autopilot's estimate")
    save_figure(fig, path)
    return path


def velocity_altitude(path: Path, rec) -> Path:
    A = rec.arrays()
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), dpi=110, sharex=True)
    labels = ("north", "east", "down")
    for k in range(3):
        ax = axes[k]
        _shade_phases(ax, rec.phases)
        ax.plot(A["truth_t"], A["truth_v"][:, k], color="k", lw=1.2, label="truth")
        ax.plot(A["est_t"], A["est_v"][:, k], color="tab:red", lw=0.9, label="autopilot")
        fr = [f for f in rec.frames if f.velocity is not None and f.velocity.valid]
        ax.set_ylabel(f"v {labels[k]} [m/s]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    ax = axes[3]
    off = est_to_truth_offset(rec)
    ax.plot(A["truth_t"], -A["truth_p"][:, 2], color="k", lw=1.2, label="truth height (CG)")
    ax.plot(A["est_t"], -(A["est_p"][:, 2] - off[2]), color="tab:red", lw=0.9, label="autopilot")
    fr = [f for f in rec.frames if f.range.valid]
    if fr:
        ax.plot([f.t_mid_s for f in fr], [f.range.distance_m for f in fr], ".", ms=2, color="tab:blue", label="radar range (down)")
    ax.set_ylabel("height [m]")
    ax.set_xlabel("vehicle time [s]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle("velocity and altitude against truth (shaded: lateral passes)")
    save_figure(fig, path)
    return path


def acceptance_timeline(path: Path, report: dict, rec) -> Path:
    tl = report["sar"].get("timeline", [])
    fig, ax = plt.subplots(figsize=(9, 2.8), dpi=110)
    _shade_phases(ax, rec.phases)
    if tl:
        t = np.array([w["t0_s"] for w in tl])
        acc = np.array([w["accepted"] for w in tl])
        ax.scatter(t[acc], np.ones(acc.sum()), marker="|", s=200, color="tab:green", label="accepted")
        ax.scatter(t[~acc], np.zeros((~acc).sum()), marker="|", s=200, color="tab:red", label="rejected")
    ax.set_yticks([0, 1], ["rejected", "accepted"])
    ax.set_ylim(-0.5, 1.5)
    ax.set_xlabel("window start, vehicle time [s]")
    s = report["sar"]
    ax.set_title(f"synthetic-array windows: {s['accepted']}/{s['windows']} accepted over the passes")
    ax.grid(alpha=0.3)
    save_figure(fig, path)
    return path


def _db(img) -> np.ndarray:
    """A range-angle image's magnitude in dB (floored at -240 dB)."""
    return 20 * np.log10(np.maximum(np.abs(img.img_RA), 1e-12))


def window_images(out: Path, images) -> list[Path]:
    paths = []
    for t0, img in images:
        db = _db(img)
        fig, ax = plt.subplots(figsize=(5, 4), dpi=100)
        ext = [np.degrees(img.angle_rad[0]), np.degrees(img.angle_rad[-1]), img.range_m[0], img.range_m[-1]]
        ax.imshow(db, origin="lower", aspect="auto", extent=ext, vmin=np.percentile(db, 30), cmap="viridis")
        ax.set_xlabel("azimuth [deg] (+ left)")
        ax.set_ylabel("range [m]")
        ax.set_title(f"synthetic-array range-angle, window at t={t0:.1f} s")
        paths.append(save_figure(fig, out / f"sar_window_{t0:07.2f}.png"))
    return paths


def window_mosaic(path: Path, images, tile_px: tuple[int, int] = (48, 64)) -> Path:
    """Every accepted window's range-angle image in one PNG: a tile each (dB, its own 30th
    percentile to its peak), in time order, labelled with the window's start."""
    n = len(images)
    cols = int(np.ceil(np.sqrt(n * tile_px[0] / tile_px[1])))
    rows = int(np.ceil(n / cols))
    th, tw = tile_px
    mosaic = np.full((rows * (th + 2), cols * (tw + 2)), np.nan)
    for k, (_, img) in enumerate(images):
        db = _db(img)
        ri = np.linspace(0, db.shape[0] - 1, th).astype(int)
        ci = np.linspace(0, db.shape[1] - 1, tw).astype(int)
        tile = db[np.ix_(ri[::-1], ci)]  # range up, as in the single-window PNGs
        lo, hi = np.percentile(db, 30), db.max()
        r, c = divmod(k, cols)
        mosaic[r * (th + 2):r * (th + 2) + th, c * (tw + 2):c * (tw + 2) + tw] = np.clip((tile - lo) / max(hi - lo, 1e-9), 0, 1)
    fig, ax = plt.subplots(figsize=(min(2 + 1.1 * cols, 24), min(1.2 + 0.85 * rows, 30)), dpi=90)
    ax.imshow(mosaic, origin="upper", cmap="viridis", interpolation="nearest")
    for k, (t0, _) in enumerate(images):
        r, c = divmod(k, cols)
        ax.text(c * (tw + 2) + 1, r * (th + 2) + 1, f"{t0:.1f}", color="w", fontsize=5, va="top")
    ax.set_axis_off()
    ax.set_title(f"all {n} accepted windows (range up, azimuth across; label: start [s])", fontsize=9)
    save_figure(fig, path)
    return path


def point_clouds(path: Path, report: dict, clouds, n: int = 4) -> Path:
    """The U-Net's points of up to ``n`` windows (evenly spread) over the lidar truth, radar frame."""
    from harness.flight.pointcloud import evenly_spread

    pick = [clouds[i] for i in evenly_spread(len(clouds), n)]
    fig, axes = plt.subplots(1, len(pick), figsize=(4.2 * len(pick), 4.4), dpi=100, squeeze=False)
    for ax, c in zip(axes[0], pick):
        for pts, kw in ((c.lidar_Q2, dict(s=1, color="0.75", label="lidar slice")),
                        (c.visible_Q2, dict(s=1, color="k", label="lit by the radar")),
                        (c.points_P2, dict(s=8, color="tab:red", label="U-Net"))):
            if len(pts):
                ax.scatter(pts[:, 1], pts[:, 0], **kw)
        ax.set_xlim(8, -8)  # y left positive, drawn to the left as seen from the radar
        ax.set_ylim(0, 12.3)
        ax.set_aspect("equal")
        ax.set_xlabel("y [m] (+ left)")
        ax.set_title(f"window at t={c.t0_s:.1f} s", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("x [m] (boresight)")
    axes[0][0].legend(loc="upper left", fontsize=7, markerscale=4)
    pc = report["imaging"]["pointcloud"]
    fig.suptitle(f"point clouds of accepted windows: MHD {pc['mhd_mean_m']:.2f} m, CD {pc['chamfer_mean_m']:.2f} m against the "
                 f"lidar slice ({pc['mhd_mean_m_vs_visible_lidar']:.2f} / {pc['chamfer_mean_m_vs_visible_lidar']:.2f} m "
                 f"against its lit part), {pc['windows']} windows" if pc.get("mhd_mean_m") is not None else "point clouds", fontsize=9)
    save_figure(fig, path)
    return path


def pass_maps_png(path: Path, report: dict, maps, scene=None) -> Path:
    """The pass's occupancy grids (U-Net, CFAR; probability, occupied cells outlined) beside the lidar's
    map, the windows' image origins as the autopilot placed them, world frame."""
    g = maps.geometry
    ext = (g.x0_m, g.x0_m + g.n_x * g.resolution_m, g.y0_m, g.y0_m + g.n_y * g.resolution_m)
    fig_map = report["imaging"].get("map", {})
    panels = (("U-Net", maps.unet.probabilities(), maps.unet.occupied(), fig_map.get("unet", {})),
              ("CFAR baseline", maps.cfar.probabilities(), maps.cfar.occupied(), fig_map.get("cfar", {})),
              ("lidar (true poses)", maps.lidar_XY.astype(float), maps.lidar_XY, None))
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.4), dpi=100)
    for ax, (name, prob, occ, s) in zip(axes, panels):
        shown = np.where(maps.unet.touched_XY | maps.cfar.touched_XY | maps.lidar_XY, prob, np.nan)
        ax.imshow(shown.T, origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=1, interpolation="nearest")
        i, j = np.nonzero(occ)
        ax.scatter(g.x0_m + (i + 0.5) * g.resolution_m, g.y0_m + (j + 0.5) * g.resolution_m, s=3,
                   color="tab:red" if s is not None else "tab:blue", marker="s", lw=0)
        if scene is not None:
            for wall in scene.walls:
                ax.plot([wall.p0_xy[0], wall.p1_xy[0]], [wall.p0_xy[1], wall.p1_xy[1]], color="tab:green", lw=0.8, alpha=0.6)
        ax.plot(maps.sensors_W2[:, 0], maps.sensors_W2[:, 1], ".", color="tab:orange", ms=3)
        ax.set_aspect("equal")
        ax.set_xlabel("world x [m]")
        title = name if not s else (f"{name}: precision {s['precision']:.2f}, recall {s['recall']:.2f}\n"
                                    f"({s['occupied_cells']} occupied cells; every look: {s['precision_single_looks']:.2f} / "
                                    f"{s['recall_single_looks']:.2f})")
        ax.set_title(title, fontsize=9)
    axes[0].set_ylabel("world y [m]")
    fig.suptitle(f"map of the pass: {fig_map.get('windows', 0)} windows, {g.resolution_m:.1f} m cells, autopilot poses "
                 f"(orange); occupied cells red, lidar's blue; scene walls green", fontsize=9)
    save_figure(fig, path)
    return path


def all_plots(out: Path, report: dict, sim, rec, images, clouds=(), n_single: int = 8, maps=None) -> list[Path]:
    """Every PNG of a flight; ``images``: every accepted window's (the first ``n_single`` also drawn alone)."""
    out = Path(out)
    paths = [top_view(out / "top_view.png", sim, rec), velocity_altitude(out / "velocity_altitude.png", rec),
             acceptance_timeline(out / "acceptance_timeline.png", report, rec)]
    paths += window_images(out, images[:n_single])
    if images and n_single > 0:
        paths.append(window_mosaic(out / "sar_windows_all.png", images))
    if clouds:
        paths.append(point_clouds(out / "point_clouds.png", report, clouds))
    if maps is not None:
        paths.append(pass_maps_png(out / "pass_map.png", report, maps, sim.scene))
    return paths
