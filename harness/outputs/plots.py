"""Plots people would rather look at than numbers: scene top views, range-Doppler maps, timelines.

matplotlib with the Agg backend (no screen needed); every function writes one PNG and returns
its path.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from harness.outputs.files import atomic_savefig


def save_figure(fig, path: Path | str, dpi: float | None = None) -> Path:
    """Lay out, write the PNG atomically (``dpi`` None: the figure's own) and close ``fig``
    (figures left open pile up over a long run); returns the path."""
    try:
        fig.tight_layout()
        atomic_savefig(fig, path, dpi=dpi)
    finally:
        plt.close(fig)
    return Path(path)


def draw_scene_top(ax, scene, t_s: float = 0.0) -> None:
    """Walls, boxes, cylinders, reflectors and movers of ``scene`` seen from above (world x, y)."""
    for wall in scene.walls:
        ax.plot([wall.p0_xy[0], wall.p1_xy[0]], [wall.p0_xy[1], wall.p1_xy[1]], color="0.25", lw=3, solid_capstyle="butt")
    for box in scene.boxes:
        lx, ly, _ = box.size_xyz
        c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
        corners = np.array([[-lx, -ly], [lx, -ly], [lx, ly], [-lx, ly]]) / 2
        xy = corners @ np.array([[c, s], [-s, c]]) + np.asarray(box.center_xyz[:2])
        ax.add_patch(Polygon(xy, closed=True, facecolor="tan", edgecolor="saddlebrown", alpha=0.7))
    for cyl in scene.cylinders:
        ax.add_patch(Circle(cyl.center_xy, cyl.radius_m, facecolor="lightsteelblue", edgecolor="steelblue"))
    for ref in scene.reflectors:
        ax.plot(ref.pos_xyz[0], ref.pos_xyz[1], marker="^", color="crimson", ms=8, ls="none")
    for mover in scene.movers:
        p = np.asarray(mover.position_at(np.array([t_s]))).reshape(-1)
        ax.add_patch(Circle(p[:2], mover.radius_m, facecolor="orange", edgecolor="darkorange", alpha=0.8))
    ax.set_aspect("equal")
    ax.set_xlabel("world x [m]")
    ax.set_ylabel("world y [m]")
    ax.grid(True, alpha=0.3)


def range_doppler_png(path: Path, power_RD: np.ndarray, range_m: np.ndarray, velocity_m_s: np.ndarray, title: str) -> Path:
    """Range-Doppler power in dB (range on y, radial velocity on x)."""
    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=110)
    db = 10 * np.log10(np.maximum(power_RD, 1e-12))
    extent = [velocity_m_s[0], velocity_m_s[-1], range_m[0], range_m[-1]]
    im = ax.imshow(db, origin="lower", aspect="auto", extent=extent, cmap="viridis", vmin=np.percentile(db, 30))
    ax.set_xlabel("radial velocity [m/s] (+ receding)")
    ax.set_ylabel("range [m]")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, label="power [dB]")
    save_figure(fig, path)
    return path


def detections_over_scene_png(
    path: Path,
    scene,
    points_W: np.ndarray,
    snr_db: np.ndarray,
    radar_xy: np.ndarray,
    heading_rad: float,
    lidar_W: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """Radar detections (coloured by SNR) and the lidar scan over the scene's top view."""
    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    draw_scene_top(ax, scene)
    if lidar_W is not None and len(lidar_W):
        ax.scatter(lidar_W[:, 0], lidar_W[:, 1], s=1, c="0.6", label="lidar (truth)")
    if len(points_W):
        sc = ax.scatter(points_W[:, 0], points_W[:, 1], s=14, c=snr_db, cmap="plasma", label="radar detections")
        fig.colorbar(sc, ax=ax, label="SNR [dB]")
    ax.plot(radar_xy[0], radar_xy[1], marker="o", color="k", ms=6)
    ax.arrow(radar_xy[0], radar_xy[1], 0.6 * np.cos(heading_rad), 0.6 * np.sin(heading_rad), width=0.03, color="k")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or f"{scene.name}: detections over the scene")
    save_figure(fig, path)
    return path
