"""Point-cloud quality of a flight: the U-Net on its accepted synthetic-array windows against the lidar.

`FlightPointClouds` is handed to `harness.flight.report.sar_windows` as ``on_accepted``. Of the
accepted windows it takes those that start at least ``spacing_s`` after the last one it took
(0.5 s, one window: the paper's scans do not overlap), images each as the dataset's scans are
(near-field backprojection, `uavsar.sar.imaging.model_input`) and runs the U-Net on it. Then
`FlightPointClouds.evaluate` compares up to ``max_windows`` of them, evenly spread, with the
emulated lidar's truth slice (`harness.dataset.masks.lidar_truth`) taken from the **true** pose of
each window's image origin, from the flight's own truth. The image was placed with the
autopilot's velocity, so odometry errors show in these figures as they would in the field.

Distances are the benchmark's (`uavsar.pointcloud.metrics`, Euclidean, metres), against the whole
slice and against its part within 1 m of a lit cell (`harness.dataset.masks.visible_lidar`, the
paper's mask rule).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from harness.dataset.masks import MaskPreset, lidar_truth, visible_lidar
from harness.flight.record import FlightRecord, truth_pose_at
from harness.world.frames import Mount, R_WB_from_R_NB, ned_to_enu, radar_pose_W
from uavsar.pointcloud.metrics import chamfer_distance_m, modified_hausdorff_m


def evenly_spread(n_items: int, n: int) -> list[int]:
    """Indices of at most ``n`` of ``n_items`` items, evenly spread, first and last included."""
    if n_items <= n:
        return list(range(n_items))
    return np.unique(np.round(np.linspace(0, n_items - 1, n)).astype(int)).tolist()


@dataclass(frozen=True)
class WindowCloud:
    """One evaluated window: its start, the model input, the U-Net's points and the truth (radar frame, m)."""

    t0_s: float
    input_XY: np.ndarray
    points_P2: np.ndarray
    lidar_Q2: np.ndarray
    visible_Q2: np.ndarray


class FlightPointClouds:
    """Collects the U-Net's point clouds of a flight's accepted windows (see the module docstring).

    Parameters
    ----------
    radar : the front radar's preset (the apertures').
    model : a `uavsar.pointcloud.infer.PointCloudModel`.
    spacing_s : shortest time between the starts of two windows taken [s].
    max_windows : most windows compared with the lidar (the lidar scan is the costly part, ~0.15 s).
    """

    def __init__(self, radar, model, spacing_s: float = 0.5, max_windows: int = 24) -> None:
        from uavsar.sar.beamformers import Backprojection

        if not spacing_s > 0 or max_windows < 1:
            raise ValueError(f"need spacing_s > 0 and max_windows >= 1, got {spacing_s}, {max_windows}")
        self.radar, self.model = radar, model
        self.spacing_s, self.max_windows = float(spacing_s), int(max_windows)
        self._bp = Backprojection()
        self._taken: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []  # t0, input, points, origin_R
        self.cfar_points: list[np.ndarray] = []
        """The CFAR baseline's points of each window taken (`uavsar.pointcloud.detector.cfar_points`)."""

    def __call__(self, t0_s: float, aperture) -> None:
        from uavsar.sar.imaging import model_input

        if self._taken and t0_s - self._taken[-1][0] < self.spacing_s - 1e-9:
            return
        from uavsar.pointcloud.detector import cfar_points

        x = model_input(self._bp(aperture), self.radar)
        self._taken.append((float(t0_s), x, self.model.points(x), np.asarray(aperture.origin_R, float).copy()))
        self.cfar_points.append(cfar_points(x))

    @property
    def taken(self) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
        """Every window taken: ``(t0_s, model input, U-Net points (P, 2), image origin in the radar frame (3,))``."""
        return list(self._taken)

    def evaluate(self, rec: FlightRecord, scene, start_W: np.ndarray, mount: Mount, seed: int) -> tuple[dict, list[WindowCloud]]:
        """Figures over the windows taken (``windows`` 0 and no distances when none) and the windows."""
        taken = [self._taken[i] for i in evenly_spread(len(self._taken), self.max_windows)]
        out: dict = {"windows_taken": len(self._taken), "windows": len(taken), "spacing_s": self.spacing_s,
                     "mask_preset": self.model.meta.get("mask_preset"), "empty_clouds": 0, "no_truth": []}
        if not taken or not rec.truth_t_s:
            return out, []
        p_N, q_NB = truth_pose_at(rec, np.array([w[0] for w in taken]))
        p_WR, R_WR = radar_pose_W(ned_to_enu(p_N) + np.asarray(start_W, float), R_WB_from_R_NB(Rotation.from_quat(q_NB).as_matrix()), mount)
        rule = MaskPreset.PAPER.value
        clouds, d = [], {k: [] for k in ("mhd", "cd", "mhd_vis", "cd_vis")}
        for k, (t, x, pts, origin_R) in enumerate(taken):
            rng = np.random.default_rng([int(seed), 3000 + k])
            try:
                lid = lidar_truth(scene, p_WR[k] + R_WR[k] @ origin_R, R_WR[k], t + 0.25, rng)
            except ValueError as exc:  # a truth pose the lidar refuses (inside a solid, below the floor)
                out["no_truth"].append(f"t={t:.2f} s: {exc}")
                continue
            vis = visible_lidar(x, lid, rule)
            clouds.append(WindowCloud(t, x, pts, lid, vis))
            if len(pts) == 0:
                out["empty_clouds"] += 1
                continue
            d["mhd"].append(modified_hausdorff_m(pts, lid))
            d["cd"].append(chamfer_distance_m(pts, lid))
            d["mhd_vis"].append(modified_hausdorff_m(pts, vis))
            d["cd_vis"].append(chamfer_distance_m(pts, vis))
        for key, name in (("mhd", "mhd"), ("cd", "chamfer")):
            for suffix, vals in (("", d[key]), ("_vs_visible_lidar", d[key + "_vis"])):
                v = np.asarray(vals, float)
                v = v[np.isfinite(v)]
                out[f"{name}_mean_m{suffix}"] = float(v.mean()) if v.size else None
                out[f"{name}_median_m{suffix}"] = float(np.median(v)) if v.size else None
        out["points_mean"] = float(np.mean([len(c.points_P2) for c in clouds])) if clouds else None
        return out, clouds
