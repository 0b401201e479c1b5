"""``uavsar bench odometry``: altitude and ego-velocity accuracy on emulated flights, and the
consistency figures on the real ti_mmwave_rospkg recording.

Emulated part
-------------
A fixed list of trajectories (`default_trajectories`): hover, lateral passes at 0.3-0.7 m/s,
angled translations, climbs, descents and yaw rotations, in both shipped scenes. The body moves
on an analytic path (constant world velocity, constant yaw rate, level attitude); each radar's
pose at every chirp comes from ``harness.world.frames.radar_pose_W`` with the default mounts. Per
frame both radars are rendered (thermal noise and int16 quantisation on), the front radar's
on-chip point cloud gets 10 % spurious detections (uniform in the field of view, range and
Doppler), and a person walks through each scene (the lab's own walker; the arena gets one in
code, `arena_with_walker`). Within a trajectory each solver gets its previous valid estimate as
``prior_v_R_m_s``, as in flight (`harness.world.sim`); a trajectory's first frame has none.

Truth
-----
- Altitude: the down radar's perpendicular distance to the floor plane,
  ``h = z_R - z_floor`` at the time of the altimeter's chirps. For the level attitudes flown
  here this equals the distance along the boresight (``h / cos(tilt)``, tilt 0) and the range
  of the nearest floor point.
- Velocity: the front radar's velocity relative to the static world in its own frame,
  ``v_R = R_WR^T d p_WR / dt`` at the frame's mid time (lever arm and yaw rate included).

Errors: altitude ``|r - h|``; velocity the planar error norm ``|(v_x, v_y)_est - (v_x, v_y)_R|``
(the planar solvers assume ``v_z = 0``; the 3-D ones are scored on the same two components).
Means are over frames where the estimator's output is valid; ``valid_fraction`` says how many.

Emulator and point-cloud settings (why they are not the defaults)
----------------------------------------------------------------
- ``PointCloudParams(peak_grouping=False)``: with 3 x 3 peak grouping the emulated scenes give
  10-30 detections per frame (one per object), too few for a 10-sample RANSAC; TI's demo
  without grouping, and real clouds, give 50-200.

Real-data part (`realdata_consistency`)
---------------------------------------
No ground truth: per solver, valid fraction and median inlier ratio over all 412 scans, and the
agreement of the radar's velocity *changes* over 1 s windows with the integrated IMU
acceleration. The bag's IMU messages carry no orientation (all-zero quaternions), so the IMU's
attitude is propagated here from its own gyro (strapdown, bias from the still first 2 s),
started level from the accelerometer's gravity direction at rest; gravity (the at-rest specific
force, which absorbs the accelerometer's bias along it) is removed in that frame. The radar
velocity goes into the IMU (body) frame with the calibration YAML's ``R_BR`` and the lever arm
``v_B = R_BR v_R - omega_B x p_BR_B``, then into the world with the propagated attitude.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Callable

import numpy as np

from harness.outputs.jsonio import jsonable
from harness.world.frames import MOUNT_DOWN, MOUNT_FORWARD, Mount, quat_mul_xyzw, radar_pose_W
from uavsar.altimeter import AltimeterParams, AltitudeTracker
from uavsar.ego_velocity import BEST_SOLVER, EgoSolver, EgoVelocityParams, estimate_ego_velocity
from uavsar.radar_config import RadarConfig, iwr1843, iwr6843_ods

__all__ = [
    "TrajectoryKind",
    "Trajectory",
    "default_trajectories",
    "arena_with_walker",
    "best_solver_for",
    "add_spurious_detections",
    "bench_odometry",
    "realdata_consistency",
    "strapdown_attitude",
    "R_TI_ROS",
    "main",
]

R_TI_ROS = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""ti_mmwave_rospkg point-cloud axes (x boresight, y left, z up) -> TI's native radar axes
(x right, y boresight, z up): ``x_TI = -y_ROS``, ``y_TI = x_ROS``. The rig's calibration YAML
(``q_b_r``) is given for the native axes: with it, radar velocities rotated into the IMU frame
agree with the integrated IMU (correlation ~0.9); taken as the ROS axes, they do not (~0)."""
R_TI_ROS.setflags(write=False)

PAPER_SOLVER_PLANAR = EgoSolver.RANSAC_LSQ_2D
"""The paper's solver as its reference code runs it (planar)."""


class TrajectoryKind(str, Enum):
    HOVER = "hover"
    LATERAL = "lateral"
    ANGLED = "angled"
    CLIMB = "climb"
    DESCENT = "descent"
    YAW = "yaw"


@dataclass(frozen=True)
class Trajectory:
    """A level flight with constant world velocity and yaw rate.

    ``p0_xy`` [m] and ``height_m`` (body origin above the floor) at ``t = t_start_s``;
    ``v_W_m_s`` world (ENU) velocity; ``yaw0_rad`` heading from world +x, ``yaw_rate_rad_s``.
    ``t_start_s`` sets where the scene's walker is; ``n_frames`` frames at the radar frame rate.
    """

    name: str
    kind: TrajectoryKind
    scene: str
    p0_xy: tuple[float, float]
    height_m: float
    v_W_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw0_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    t_start_s: float = 0.0
    n_frames: int = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", TrajectoryKind(self.kind))
        if self.n_frames < 1:
            raise ValueError(f"{self.name}: n_frames must be >= 1, got {self.n_frames}")
        if not (np.isfinite(self.height_m) and self.height_m > 0):
            raise ValueError(f"{self.name}: height_m must be finite and > 0, got {self.height_m}")
        if not np.all(np.isfinite(self.v_W_m_s)) or not np.isfinite(self.yaw_rate_rad_s):
            raise ValueError(f"{self.name}: velocity and yaw rate must be finite")

    def body_pose(self, t_s: np.ndarray, floor_z_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Body origin ``p_WB_W`` (N, 3) and attitude ``R_WB`` (N, 3, 3) (FRD -> ENU) at times ``t_s``.

        ``p(t) = p_0 + v (t - t_start)``, ``psi(t) = psi_0 + r (t - t_start)``, level:
        ``R_WB = [fwd, right, down]`` with ``fwd = (cos psi, sin psi, 0)``.
        """
        t = np.asarray(t_s, float).reshape(-1) - self.t_start_s
        p0 = np.array([self.p0_xy[0], self.p0_xy[1], floor_z_m + self.height_m])
        p = p0[None, :] + t[:, None] * np.asarray(self.v_W_m_s, float)[None, :]
        psi = self.yaw0_rad + self.yaw_rate_rad_s * t
        c, s = np.cos(psi), np.sin(psi)
        R = np.zeros((t.size, 3, 3))
        R[:, 0, 0], R[:, 1, 0] = c, s  # forward
        R[:, 0, 1], R[:, 1, 1] = s, -c  # right
        R[:, 2, 2] = -1.0  # down
        return p, R

    def radar_pose_fn(self, mount: Mount, floor_z_m: float = 0.0) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """A ``pose_fn`` for the emulator: radar ``p_WR_W`` (N, 3), ``R_WR`` (N, 3, 3) at times (N,)."""

        def pose_fn(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return radar_pose_W(*self.body_pose(t_s, floor_z_m), mount)

        return pose_fn


def default_trajectories(n_frames: int = 3) -> list[Trajectory]:
    """The fixed benchmark set: 11 per scene, 22 in all (see the module docstring).

    Lab: start (0, 0) heading +x; lateral line x = 1.5 (nothing under the path; tables and the
    walker 2-3.2 m ahead). Arena: start (0, 0); lateral line x = 2 (crates 2 m ahead).
    Left of a vehicle heading ``psi`` is ``(-sin psi, cos psi)``.
    """
    out: list[Trajectory] = []
    for scene, lat_x in (("lab", 1.5), ("arena", 2.0)):
        k0 = len(out)

        def add(name, kind, p0, h, v=(0.0, 0.0, 0.0), yaw0=0.0, rate=0.0):
            out.append(Trajectory(f"{scene}-{name}", kind, scene, p0, h, v, yaw0, rate, 1.3 * (len(out) - k0), n_frames))

        add("hover-1.2m", TrajectoryKind.HOVER, (0.0, 0.0), 1.2)
        add("hover-1.8m", TrajectoryKind.HOVER, (0.2, -0.3), 1.8, yaw0=0.3)
        for v in (0.3, 0.5, 0.7):
            add(f"lateral-{v:.1f}", TrajectoryKind.LATERAL, (lat_x, -0.6), 1.5, (0.0, v, 0.0))
        add("angled-45-left", TrajectoryKind.ANGLED, (0.0, -0.5), 1.4, (0.5 * np.cos(np.pi / 4), 0.5 * np.sin(np.pi / 4), 0.0))
        add("angled-30-right", TrajectoryKind.ANGLED, (0.0, 0.5), 1.6, (0.4 * np.cos(-np.pi / 6), 0.4 * np.sin(-np.pi / 6), 0.0), yaw0=0.2)
        add("climb-0.3", TrajectoryKind.CLIMB, (0.0, 0.0), 1.0, (0.0, 0.0, 0.3))
        add("descent-0.3", TrajectoryKind.DESCENT, (0.3, 0.2), 2.0, (0.1, 0.0, -0.3))
        add("yaw-0.5", TrajectoryKind.YAW, (0.0, 0.0), 1.5, yaw0=-0.2, rate=0.5)
        add("yaw-0.3-lateral", TrajectoryKind.YAW, (lat_x, 0.5), 1.5, (0.0, -0.4, 0.0), rate=-0.3)
    return out


def arena_with_walker(scene):
    """The arena with a person walking across the front radar's view (x = 3, y -3..3, 1.2 m/s)."""
    import dataclasses

    from radar_emulator.scene import MovingObject

    walker = MovingObject(waypoints_xy=((3.0, -3.0), (3.0, 3.0)), speed_m_s=1.2, name="walker")
    return dataclasses.replace(scene, movers=tuple(scene.movers) + (walker,))


def best_solver_for(radar: RadarConfig) -> EgoSolver:
    """`BEST_SOLVER` (3-D MLESAC) if the radar measures elevation, else the floor-aware solver.

    An azimuth-only array (the IWR1843 preset: TX1 + TX3, all virtual elements at z = 0) puts
    every detection at ``z = 0``, so the 3-D model's ``v_z`` column is zero and every minimal
    sample is degenerate; `EgoSolver.MLESAC_WLS_GROUND` restores ``v_z`` from the floor returns,
    given the radar's height from the down radar's altitude.
    """
    from radar_emulator.onchip import virtual_grid

    if virtual_grid(radar.array, radar.wavelength_m).has_elevation:
        return BEST_SOLVER
    return EgoSolver.MLESAC_WLS_GROUND


def add_spurious_detections(
    det_N5: np.ndarray, radar: RadarConfig, fraction: float, rng: np.random.Generator, *, max_range_m: float = 10.0
) -> np.ndarray:
    """Append false detections so that they make ``fraction`` of the cloud.

    ``n = round(N f / (1 - f))`` points, range uniform in ``[0.3, max_range_m]``, azimuth uniform
    in +/-60 deg (elevation 0 for an azimuth-only radar, else uniform in +/-20 deg), radial
    velocity uniform over the unambiguous interval ``+/- v_max``, SNR uniform 5-15 dB.
    """
    from radar_emulator.onchip import virtual_grid

    if not 0 <= fraction < 1:
        raise ValueError(f"fraction must be in [0, 1), got {fraction}")
    n = int(round(det_N5.shape[0] * fraction / (1.0 - fraction)))
    if n == 0:
        return det_N5
    r = rng.uniform(0.3, max_range_m, n)
    az = rng.uniform(-np.pi / 3, np.pi / 3, n)
    el = rng.uniform(-np.pi / 9, np.pi / 9, n) if virtual_grid(radar.array, radar.wavelength_m).has_elevation else np.zeros(n)
    xyz = r[:, None] * np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    v = rng.uniform(-radar.max_velocity_m_s, radar.max_velocity_m_s, n)
    snr = rng.uniform(5.0, 15.0, n)
    return np.vstack([det_N5, np.column_stack([xyz, v, snr])])


def _radar_velocity_R(pose_fn, t_s: float, dt_s: float = 1e-4) -> np.ndarray:
    """``v_R = R_WR^T (p(t + dt) - p(t - dt)) / (2 dt)`` (exact for the affine paths here)."""
    p, R = pose_fn(np.array([t_s - dt_s, t_s, t_s + dt_s]))
    return R[1].T @ ((p[2] - p[0]) / (2 * dt_s))


@dataclass
class _FrameResult:
    traj: str
    kind: str
    scene: str
    alt_truth_m: float
    alt_zoom_m: float
    alt_fft_m: float
    alt_valid: bool
    v_truth_R: np.ndarray
    v_est: dict = field(default_factory=dict)  # solver -> (v (3,), valid)


FUSED_KEY = "fused_front_down"
"""The best front solver fused with the down radar's `mlesac_wls_3d` (`uavsar.velocity_fusion`)."""


def _emulate_trajectory(traj: Trajectory, scenes: dict, radars, solvers, ss: np.random.SeedSequence, keep: dict | None,
                        fuse_with: EgoSolver | None = None):
    from radar_emulator.adc import Impairments
    from radar_emulator.emulator import RadarEmulator
    from radar_emulator.onchip import PointCloudParams, point_cloud

    front, down = radars
    scene, scat = scenes[traj.scene]
    rng_f, rng_d, rng_sp, rng_solve = (np.random.default_rng(s) for s in ss.spawn(4))
    emu_f = RadarEmulator(front, scat, rng_f, Impairments())
    emu_d = RadarEmulator(down, scat, rng_d, Impairments())
    pose_f = traj.radar_pose_fn(MOUNT_FORWARD, scene.floor.z_m)
    pose_d = traj.radar_pose_fn(MOUNT_DOWN, scene.floor.z_m)
    tracker = AltitudeTracker(down, AltimeterParams())
    pc_params = PointCloudParams(peak_grouping=False)
    ego_params = EgoVelocityParams(doppler_resolution_m_s=front.velocity_resolution_m_s)
    down_params = EgoVelocityParams(doppler_resolution_m_s=down.velocity_resolution_m_s)
    n_alt = AltimeterParams().n_chirps
    out = []
    prior: dict = {}
    for k in range(traj.n_frames):
        t0 = traj.t_start_s + k * front.frame.frame_period_s
        fd = emu_d.frame(pose_d, t0)
        t_alt = t0 + 0.5 * n_alt * down.tdm_chirp_period_s  # the altimeter's chirps
        p_d, _ = pose_d(np.array([t_alt]))
        alt = tracker.update(fd.adc_CVS, t0)
        ff = emu_f.frame(pose_f, t0)
        det = point_cloud(ff.adc_CVS, front, pc_params).detections_N5
        det = add_spurious_detections(det, front, 0.10, rng_sp)
        v_true = _radar_velocity_R(pose_f, t0 + 0.5 * front.chirp_loop_time_s)
        res = _FrameResult(traj.name, traj.kind.value, traj.scene, float(p_d[0, 2] - scene.floor.z_m),
                           alt.range_m, alt.range_fft_m, bool(alt.valid), v_true)
        h_front = _front_height(alt)
        ests = {}
        for s in solvers:
            # as in flight (harness.world.sim): the previous frame's valid estimate is the prior that
            # settles an ambiguous consensus; the first frame of a trajectory has none
            ests[s] = estimate_ego_velocity(det, s, ego_params, rng_solve, radar_height_m=h_front, prior_v_R_m_s=prior.get(s))
            res.v_est[s.value] = (ests[s].v_R_m_s, bool(ests[s].valid))
            if ests[s].valid:
                prior[s] = ests[s].v_R_m_s
        if fuse_with is not None and fd.adc_CVS is not None:
            # the down radar's own ego-velocity (its floor returns), fused with the front's
            from uavsar.velocity_fusion import fuse_front_down

            e_down = estimate_ego_velocity(point_cloud(fd.adc_CVS, down, pc_params).detections_N5,
                                           EgoSolver.MLESAC_WLS_3D, down_params, rng_solve)
            omega_B = np.array([0.0, 0.0, -traj.yaw_rate_rad_s])  # level, yaw about world up = -body z (FRD)
            fused = fuse_front_down(ests[fuse_with], e_down, MOUNT_FORWARD, MOUNT_DOWN, omega_B)
            res.v_est[FUSED_KEY] = (fused.v_R_m_s, bool(fused.valid))
        out.append(res)
        if keep is not None:  # a frame pair for the timing: the first lateral pass, else the first frame
            if "lateral" not in keep and traj.kind is TrajectoryKind.LATERAL:
                keep["lateral"] = dict(adc_down=fd.adc_CVS, det=det, t0=t0)
            keep.setdefault("any", dict(adc_down=fd.adc_CVS, det=det, t0=t0))
    return out


def _front_height(alt) -> float | None:
    """The front radar's height above the floor from the altimeter's estimate (level flight assumed
    for the tilt: the estimator side has no attitude here), None when the altimeter has none."""
    from harness.world.frames import mounted_height_m

    if not alt.valid or not np.isfinite(alt.range_m):
        return None
    return mounted_height_m(alt.range_m, np.diag([1.0, 1.0, 1.0]), MOUNT_DOWN, MOUNT_FORWARD)


def _summary(rows: list[_FrameResult], solvers, paper: EgoSolver, best: EgoSolver) -> dict:
    def nanmean(x):
        x = np.asarray(x, float)
        return float(np.mean(x)) if x.size else float("nan")

    alt = [r for r in rows if r.alt_valid]
    e_zoom = np.array([abs(r.alt_zoom_m - r.alt_truth_m) for r in alt])
    s_zoom = np.array([r.alt_zoom_m - r.alt_truth_m for r in alt])
    e_fft = np.array([abs(r.alt_fft_m - r.alt_truth_m) for r in alt])
    out = {
        "n_frames": len(rows),
        "altitude_mae_m_fft": nanmean(e_fft),
        "altitude_mae_m_zoom": nanmean(e_zoom),
        "altitude_std_m_zoom": float(np.std(s_zoom)) if s_zoom.size else float("nan"),
        "altitude_bias_m_zoom": nanmean(s_zoom),
        "altitude_valid_fraction": len(alt) / max(len(rows), 1),
    }
    names = [s.value for s in solvers] + ([FUSED_KEY] if rows and all(FUSED_KEY in r.v_est for r in rows) else [])
    for name in names:
        ok = [r for r in rows if r.v_est[name][1]]
        err = [float(np.linalg.norm(r.v_est[name][0][:2] - r.v_truth_R[:2])) for r in ok]
        out[f"velocity_mae_m_s_{name}"] = nanmean(err)
        out[f"velocity_valid_fraction_{name}"] = len(ok) / max(len(rows), 1)
    out["velocity_mae_m_s_ransac"] = out[f"velocity_mae_m_s_{paper.value}"]
    out["velocity_mae_m_s_best"] = out[f"velocity_mae_m_s_{best.value}"]
    both = [r for r in rows if r.alt_valid and r.v_est[best.value][1]]
    out["valid_fraction"] = len(both) / max(len(rows), 1)
    return out


def _frame_ms(radar_down, radar_front, keep: dict, solver: EgoSolver, repeats: int) -> float:
    """Median time of altitude (tracker update on a fresh tracker) + velocity for one frame pair [ms]."""
    from harness.bench.timing import time_ms
    from harness.world.threads import one_core

    params = EgoVelocityParams(doppler_resolution_m_s=radar_front.velocity_resolution_m_s)
    rng = np.random.default_rng(0)

    def step():
        alt = AltitudeTracker(radar_down).update(keep["adc_down"], keep["t0"])
        estimate_ego_velocity(keep["det"], solver, params, rng, radar_height_m=_front_height(alt))

    with one_core():
        return time_ms(step, repeats)["median"]


def bench_odometry(
    n_trajectories: int | None = None,
    seed: int = 0,
    *,
    n_frames: int = 3,
    realdata_dir: str | Path | None = None,
    progress: bool = True,
    timing_repeats: int = 30,
    trajectories: list[Trajectory] | None = None,
    fuse_down: bool = True,
) -> dict:
    """Run the odometry benchmark; returns the JSON-ready result (targets and whether they are met).

    Parameters
    ----------
    n_trajectories : use the first ``n`` of `default_trajectories` in an interleaved order
        (lab and arena alternate, kinds spread); None = all 22.
    seed : one seed for the scenes' scatterers, noise, spurious detections and solvers.
    n_frames : frames per trajectory (10 Hz).
    realdata_dir : ``.../realdata`` holding ``ti_mmwave_rospkg_demo``; None = ``../shared/realdata``
        beside the checkout; if missing, the ``realdata`` block says so.
    progress : show a rich progress bar on stderr.
    timing_repeats : repeats of the frame timing.
    trajectories : run these instead of the default set (``n_trajectories`` still truncates).
    fuse_down : also score the best solver fused with the down radar's ego-velocity
        (``velocity_mae_m_s_fused_front_down``; not a candidate for ``best_solver``, which stays a
        front-radar solver timed by ``frame_ms``).
    """
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from radar_emulator.scatterers import SceneScatterers
    from radar_emulator.scene import load_scene

    t_wall = time.perf_counter()
    trajs = default_trajectories(n_frames)
    half = len(trajs) // 2
    order = [t for pair in zip(trajs[:half], trajs[half:]) for t in pair]  # lab, arena alternate
    if trajectories is not None:
        order = list(trajectories)
    if n_trajectories is not None:
        if n_trajectories < 1:
            raise ValueError(f"n_trajectories must be >= 1, got {n_trajectories}")
        order = order[:n_trajectories]
    front, down = iwr1843(), iwr6843_ods()
    best = best_solver_for(front)
    # RANSAC_LSQ_3D is left out of the emulated part: degenerate on the azimuth-only IWR1843 (as is
    # MLESAC_WLS_3D, kept to show it is flagged) and 100 sklearn trials a frame when it fails.
    solvers = [PAPER_SOLVER_PLANAR, EgoSolver.MLESAC_WLS_2D, EgoSolver.MLESAC_WLS_3D, EgoSolver.MLESAC_WLS_GROUND]
    ss_scene, ss_runs = np.random.SeedSequence(seed).spawn(2)
    scenes = {}
    for name, s in zip(("lab", "arena"), ss_scene.spawn(2)):
        if any(t.scene == name for t in order):
            sc = load_scene(name)
            sc = arena_with_walker(sc) if name == "arena" else sc
            scenes[name] = (sc, SceneScatterers(sc, np.random.default_rng(s)))
    rows: list[_FrameResult] = []
    keep: dict = {}
    run_ss = ss_runs.spawn(len(order))
    from harness.world.threads import one_core

    with one_core(), Progress(TextColumn("odometry {task.description}"), BarColumn(), MofNCompleteColumn(),
                              TimeElapsedColumn(), console=Console(stderr=True), disable=not progress,
                              transient=True) as bar:  # one core: BLAS threads oversubscribe a shared machine
        task = bar.add_task("trajectories", total=len(order))
        for traj, s in zip(order, run_ss):
            bar.update(task, description=traj.name)
            rows += _emulate_trajectory(traj, scenes, (front, down), solvers, s, keep, fuse_with=best if fuse_down else None)
            bar.advance(task)
    t_emul = time.perf_counter() - t_wall

    result = {"trajectories": len(order), "frames_per_trajectory": n_frames, "seed": seed, "best_solver": best.value,
              "paper_solver": PAPER_SOLVER_PLANAR.value}
    result.update(_summary(rows, solvers, PAPER_SOLVER_PLANAR, best))
    pair = keep.get("lateral", keep.get("any"))
    result["frame_ms"] = _frame_ms(down, front, pair, best, timing_repeats)
    result["frame_ms_paper_solver"] = _frame_ms(down, front, pair, PAPER_SOLVER_PLANAR, max(5, timing_repeats // 3))
    result["by_kind"] = {k.value: _summary([r for r in rows if r.kind == k.value], solvers, PAPER_SOLVER_PLANAR, best)
                         for k in TrajectoryKind if any(r.kind == k.value for r in rows)}
    result["by_scene"] = {sc: _summary([r for r in rows if r.scene == sc], solvers, PAPER_SOLVER_PLANAR, best)
                          for sc in scenes}
    result["by_trajectory"] = {t.name: _summary([r for r in rows if r.traj == t.name], solvers, PAPER_SOLVER_PLANAR, best)
                               for t in order}
    targets = {
        "altitude_mae_m_zoom": 0.0146, "zoom_over_fft_min": 1.5, "velocity_mae_m_s_ransac": 0.063,
        "velocity_mae_m_s_best": 0.04, "frame_ms": 5.0,
    }
    ratio = result["altitude_mae_m_fft"] / result["altitude_mae_m_zoom"] if result["altitude_mae_m_zoom"] > 0 else float("nan")
    result["altitude_fft_over_zoom"] = ratio
    result["targets"] = targets
    result["meets"] = {
        "altitude_mae_m_zoom": bool(result["altitude_mae_m_zoom"] <= targets["altitude_mae_m_zoom"]),
        "zoom_over_fft": bool(ratio >= targets["zoom_over_fft_min"]),
        "velocity_mae_m_s_ransac": bool(result["velocity_mae_m_s_ransac"] <= targets["velocity_mae_m_s_ransac"]),
        "velocity_mae_m_s_best": bool(result["velocity_mae_m_s_best"] <= targets["velocity_mae_m_s_best"]),
        "frame_ms": bool(result["frame_ms"] <= targets["frame_ms"]),
    }
    result["emulation_s"] = t_emul
    rd = Path(realdata_dir) if realdata_dir is not None else Path(__file__).resolve().parents[3] / "shared" / "realdata"
    bag_dir = rd / "ti_mmwave_rospkg_demo"
    if bag_dir.is_dir():
        with one_core():
            result["realdata"] = realdata_consistency(bag_dir)
    else:
        result["realdata"] = {"error": f"no recording at {bag_dir}"}
    result["wall_s"] = time.perf_counter() - t_wall
    return jsonable(result)


# --------------------------------------------------------------------------------------------
# real data
# --------------------------------------------------------------------------------------------
def strapdown_attitude(t_s: np.ndarray, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray, rest_s: float = 2.0):
    """IMU attitude ``R_WI`` (K, 3, 3) from gyro integration, and the at-rest gravity ``g_W`` (3,).

    Start: the world z axis along the mean specific force of the first ``rest_s`` (the rig is
    still), yaw 0; gyro bias = mean rate over the same interval. Then
    ``q_{k+1} = q_k exp((omega_k - b) dt_k / 2)`` (zero-order hold, a time loop: sequential by
    nature). ``g_W = (0, 0, |f_rest|)`` so that ``a_W = R_WI f - g_W``.
    """
    from scipy.spatial.transform import Rotation

    t = np.asarray(t_s, float)
    rest = t <= t[0] + rest_s
    if rest.sum() < 10:
        raise ValueError(f"need >= 10 IMU samples in the first {rest_s} s to initialise, got {int(rest.sum())}")
    f_rest = accel_m_s2[rest].mean(axis=0)
    bias = gyro_rad_s[rest].mean(axis=0)
    R0, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [f_rest / np.linalg.norm(f_rest)])
    dq = Rotation.from_rotvec((gyro_rad_s[:-1] - bias) * np.diff(t)[:, None]).as_quat()  # (K-1, 4) xyzw
    q = np.empty((t.size, 4))
    q[0] = R0.as_quat()
    for k in range(t.size - 1):
        q[k + 1] = quat_mul_xyzw(q[k], dq[k])
        q[k + 1] /= np.linalg.norm(q[k + 1])
    return Rotation.from_quat(q).as_matrix(), np.array([0.0, 0.0, np.linalg.norm(f_rest)])


def realdata_consistency(
    bag_dir: str | Path,
    solvers: tuple[EgoSolver, ...] = tuple(EgoSolver),
    window_s: float = 1.0,
    seed: int = 0,
) -> dict:
    """Consistency of the ego-velocity solvers on the ti_mmwave_rospkg recording (no truth).

    For each solver: ``valid_fraction``, ``median_inlier_ratio`` (valid scans),
    ``zero_velocity_fraction``, and over every pair of valid scans ``window_s`` apart
    (+/- 0.1 s): ``dv_radar = v_W(t_j) - v_W(t_i)`` against ``dv_imu = int a_W dt``;
    ``dv_rms_diff_m_s`` (over windows and the 3 axes), ``dv_correlation`` (Pearson, stacked axes),
    ``dv_imu_rms_m_s`` (scale), and the same correlation with the radar shifted by the lag
    in +/-0.3 s that maximises it (``best_lag_s``, a clock-offset diagnostic).
    """
    from radar_emulator.realdata import read_calibration, read_ti_mmwave_bag

    bag_dir = Path(bag_dir)
    log = read_ti_mmwave_bag(bag_dir / "demo_ti_mmwave_rospkg_format.bag")
    cal = read_calibration(bag_dir / "calib_ti_mmwave_rospkg.yaml")
    imu = log.imu
    R_WI, g_W = strapdown_attitude(imu.t_s, imu.gyro_rad_s, imu.accel_m_s2)
    a_W = np.einsum("kij,kj->ki", R_WI, imu.accel_m_s2) - g_W
    # cumulative trapezoid of a_W: velocity change since the first IMU sample
    dv_cum = np.vstack([np.zeros(3), np.cumsum(0.5 * (a_W[1:] + a_W[:-1]) * np.diff(imu.t_s)[:, None], axis=0)])
    t_scan = np.array([s.t_s for s in log.scans])
    out: dict = {"scans": log.n_scans, "window_s": window_s, "imu_orientation_in_bag": bool(
        np.any(np.linalg.norm(imu.orientation_xyzw, axis=1) > 0)), "attitude": "strapdown from gyro, level start"}
    rng = np.random.default_rng(seed)
    params = EgoVelocityParams()

    def interp_rows(t, T, Y):
        return np.stack([np.interp(t, T, Y[:, k]) for k in range(Y.shape[1])], axis=-1)

    idx_R = np.clip(np.searchsorted(imu.t_s, t_scan), 0, imu.t_s.size - 1)
    omega_B = interp_rows(t_scan, imu.t_s, imu.gyro_rad_s)
    per = {}
    for s in solvers:
        est = [estimate_ego_velocity(sc.points_N5, s, params, rng) for sc in log.scans]
        valid = np.array([e.valid for e in est])
        v_R = np.array([e.v_R_m_s for e in est])

        def world_velocity(R_BR):
            v_B = v_R @ R_BR.T - np.cross(omega_B, cal.p_BR_B)
            return np.einsum("nij,nj->ni", R_WI[idx_R], v_B)

        v_W = world_velocity(cal.R_BR @ R_TI_ROS)
        d: dict = {
            "valid_fraction": float(valid.mean()),
            "median_inlier_ratio": float(np.median([e.inlier_ratio for e in est if e.valid])) if valid.any() else float("nan"),
            "zero_velocity_fraction": float(np.mean([e.zero_velocity for e in est if e.valid])) if valid.any() else float("nan"),
        }

        def agreement(lag_s: float):
            ii, jj = [], []
            vi = np.flatnonzero(valid)
            for i in vi:  # pairs of scans one window apart (412 scans)
                j = vi[np.argmin(np.abs(t_scan[vi] - t_scan[i] - window_s))]
                if abs(t_scan[j] - t_scan[i] - window_s) <= 0.1:
                    ii.append(i)
                    jj.append(j)
            ii, jj = np.array(ii, int), np.array(jj, int)
            if ii.size < 3:
                return None
            dv_r = v_W[jj] - v_W[ii]
            dv_i = interp_rows(t_scan[jj] + lag_s, imu.t_s, dv_cum) - interp_rows(t_scan[ii] + lag_s, imu.t_s, dv_cum)
            x, y = dv_r.ravel(), dv_i.ravel()
            return ii.size, float(np.sqrt(np.mean((x - y) ** 2))), float(np.corrcoef(x, y)[0, 1]), float(np.sqrt(np.mean(y**2)))

        a0 = agreement(0.0)
        v_W_lit, v_W = v_W, world_velocity(cal.R_BR)
        a_lit = agreement(0.0)
        v_W = v_W_lit
        if a_lit is not None:
            d.update(dv_correlation_calibration_as_ros_axes=a_lit[2], dv_rms_diff_m_s_calibration_as_ros_axes=a_lit[1])
        if a0 is not None:
            d.update(windows=a0[0], dv_rms_diff_m_s=a0[1], dv_correlation=a0[2], dv_imu_rms_m_s=a0[3])
            lags = np.arange(-0.3, 0.301, 0.01)
            scored = [(agreement(float(L)), float(L)) for L in lags]
            (n_b, rms_b, corr_b, _), lag_b = max(((a, L) for a, L in scored if a is not None), key=lambda z: z[0][2])
            d.update(best_lag_s=lag_b, dv_correlation_best_lag=corr_b, dv_rms_diff_m_s_best_lag=rms_b)
        per[s.value] = d
    out["solvers"] = per
    best = per.get(BEST_SOLVER.value, {})
    out.update({
        "valid_fraction_best": best.get("valid_fraction"),
        "median_inlier_ratio_best": best.get("median_inlier_ratio"),
        "dv_rms_diff_m_s_best": best.get("dv_rms_diff_m_s"),
        "dv_correlation_best": best.get("dv_correlation"),
        "best_lag_s_best": best.get("best_lag_s"),
        "dv_correlation_best_lag_best": best.get("dv_correlation_best_lag"),
        "dv_rms_diff_m_s_best_lag_best": best.get("dv_rms_diff_m_s_best_lag"),
    })
    return out


def main(n_trajectories: int | None = None, seed: int = 0, as_json: bool = True) -> dict:
    """Entry point for ``uavsar bench odometry --json``: run and print one JSON object."""
    res = bench_odometry(n_trajectories=n_trajectories, seed=seed)
    print(json.dumps(res, indent=None if as_json else 2))
    return res
