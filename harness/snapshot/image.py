"""``uavsar image``: the paper's Fig. 10 for an emulated lateral pass.

Physical-array image (one frame, 8 virtual channels) beside the synthetic-array images of the
5-frame window (far-field delay-and-sum, the paper's eq. 3, and near-field backprojection), all
normalised the same way (noise floor, 20..50 dB, [0, 1]) on the 0.1 m Cartesian grid.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from harness.outputs.files import atomic_savefig, check_out_file
from radar_emulator.adc import ConstantVelocityPose, Impairments, PointScatterers, synthesize_adc
from uavsar.radar_config import iwr1843
from uavsar.sar.beamformers import AngleGrid, Backprojection, CartesianGrid, DelayAndSum, physical_array_image
from uavsar.sar.gate import GatePreset, accept_window
from uavsar.sar.geometry import build_aperture
from uavsar.sar.imaging import LevelsPreset, normalised_image

log = logging.getLogger(__name__)

POINT_SCENE = "points"
"""Scene name for a handful of point targets instead of a room."""


class ImageCommandError(ValueError):
    """Bad arguments to ``run_image``."""


def _yaw(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _scene_setup(scene: str, speed_m_s: float, window_s: float, rng: np.random.Generator, radar):
    """Radar start pose, world velocity and scatterers for a packaged scene's lateral pass."""
    from radar_emulator.scatterers import SceneScatterers
    from radar_emulator.scene import load_scene

    sc = load_scene(scene)
    lp = sc.lateral_pass
    if lp is None:
        raise ImageCommandError(f"scene {scene!r} has no lateral_pass to fly")
    a = np.array([*lp.start_xy, lp.height_m])
    b = np.array([*lp.end_xy, lp.height_m])
    d = (b - a) / np.linalg.norm(b - a)
    R_WR = _yaw(lp.yaw_rad)
    v_W = speed_m_s * d
    mid = 0.5 * (a + b)
    p0 = mid - v_W * window_s / 2
    scat = SceneScatterers(sc, rng)
    arr = radar.array
    vis = scat.visible(
        mid, R_WR, window_s / 2,
        wavelength_m=radar.wavelength_m, max_range_m=radar.chirp.max_range_m,
        az_half_fov_rad=np.deg2rad(arr.az_beamwidth_deg), el_half_fov_rad=np.deg2rad(arr.el_beamwidth_deg),
        max_count=2000,
    )
    return p0, R_WR, v_W, vis


def _points_setup(speed_m_s: float, window_s: float):
    tg = np.array([[2.0, 0.8, 0.0], [4.0, -1.5, 0.0], [4.3, -1.2, 0.0], [6.5, 2.5, 0.0], [9.0, 0.0, 0.0], [10.0, -4.0, 0.0]])
    p0 = np.array([0.0, -speed_m_s * window_s / 2, 0.0])
    return p0, np.eye(3), np.array([0.0, speed_m_s, 0.0]), PointScatterers(tg, np.full(tg.shape[0], 2.0))


def run_image(
    scene: str = "lab",
    out: str | Path = "fig10.png",
    seed: int = 0,
    speed_m_s: float = 0.3,
    *,
    velocity_jitter_m_s: float = 0.0,
    gate: GatePreset = GatePreset.PAPER,
    levels: LevelsPreset = LevelsPreset.PAPER,
    n_frames: int = 5,
    force: bool = False,
) -> dict:
    """Emulate a lateral pass and write the physical vs synthetic-array images side by side (PNG).

    ``out`` must be a file name: a directory is refused, and an existing file unless ``force``
    (`harness.outputs.files.OutputError`); the PNG is written atomically.

    Parameters
    ----------
    scene : a packaged scene name (``lab``, ``arena``; flown along its ``lateral_pass``) or
        ``"points"`` (six point targets).
    out : PNG path.
    seed : one seed for the scene sampling, the receiver noise and the odometry errors.
    speed_m_s : lateral speed (the paper's gate wants 0.30..0.70 m/s).
    velocity_jitter_m_s : standard deviation of the odometry error added to each frame's velocity.
    gate, levels : the gate and imaging presets.

    Returns
    -------
    dict
        ``out``, ``scene``, ``seed``, ``speed_m_s``, ``gate_accepted``, ``gate_reasons``,
        ``n_scatterers``, ``aperture_length_m``, ``image_shape``.
    """
    if not (np.isfinite(speed_m_s) and speed_m_s > 0):
        raise ImageCommandError(f"speed_m_s must be > 0, got {speed_m_s}")
    check_out_file(out, force, what="image")
    radar = iwr1843()
    rng_scene, rng_noise, rng_odo = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    window_s = n_frames * radar.frame.frame_period_s
    if scene == POINT_SCENE:
        p0, R_WR, v_W, scat = _points_setup(speed_m_s, window_s)
    else:
        p0, R_WR, v_W, scat = _scene_setup(scene, speed_m_s, window_s, rng_scene, radar)
    pose = ConstantVelocityPose(tuple(p0), tuple(v_W), R_WR=R_WR)
    t0 = radar.frame.frame_period_s * np.arange(n_frames)
    frames = [synthesize_adc(radar, pose, float(t), scat, rng_noise, Impairments()).adc_CVS for t in t0]
    v_R = np.tile(R_WR.T @ v_W, (n_frames, 1)) + rng_odo.normal(0.0, velocity_jitter_m_s, (n_frames, 3))
    _, decision = accept_window(radar, frames, t0, v_R, gate, n_frames=n_frames)
    ap = build_aperture(radar, frames, t0, v_R, n_frames=n_frames)  # imaged even when the gate refuses

    grid = CartesianGrid()
    panels = [
        ("physical array (8 elements, 1 frame)", physical_array_image(radar, frames[n_frames // 2], AngleGrid(-90.0, 0.5, 361))),
        (f"synthetic, far-field DAS ({n_frames} frames)", DelayAndSum(angles=AngleGrid(-90.0, 0.25, 721))(ap)),
        (f"synthetic, backprojection ({n_frames} frames)", Backprojection(grid=grid)(ap)),
    ]
    fig = Figure(figsize=(16, 4.4), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    y, x = grid.y_m, grid.x_m
    for k, (title, img) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        norm = normalised_image(img, radar, grid, levels)
        im = ax.imshow(norm, origin="lower", extent=(y[0], y[-1], x[0], x[-1]), cmap="viridis", vmin=0, vmax=1, aspect="equal")
        ax.invert_xaxis()  # radar y points left
        ax.set_xlabel("y (left) [m]")
        ax.set_ylabel("x (boresight) [m]")
        ax.set_title(title, fontsize=10)
    fig.colorbar(im, ax=fig.axes, shrink=0.8, label="normalised (20..50 dB above floor)")
    status = "accepted" if decision.accepted else "REFUSED: " + ", ".join(r.value for r in decision.reasons)
    fig.suptitle(f"scene {scene}, {speed_m_s:.2f} m/s, seed {seed}; gate {gate.name}: {status}", fontsize=11)
    out = Path(out)
    atomic_savefig(fig, out)
    log.info("wrote %s", out)
    return {
        "out": str(out),
        "scene": scene,
        "seed": seed,
        "speed_m_s": speed_m_s,
        "gate": gate.name,
        "gate_accepted": decision.accepted,
        "gate_reasons": [r.value for r in decision.reasons],
        "gate_detail": decision.detail,
        "n_scatterers": int(len(scat.amp)),
        "aperture_length_m": ap.aperture_length_m,
        "image_shape": list(grid.shape),
    }
