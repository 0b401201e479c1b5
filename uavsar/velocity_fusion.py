"""One body velocity from several radars' ego-velocities (forward and down radar).

Each radar's ego-velocity (`uavsar.ego_velocity.VelocityEstimate`, in its own frame) observes
the body velocity through its mount: ``v_R = R_BR^T (v_B + omega_B x p_BR)``. The forward
radar's azimuth-only array sees body x well and body y only through the azimuth spread of its
detections (poorly at hover in front of a wall); the down radar's 2-D array on the floor sees
both horizontal axes through the off-nadir angles of its floor returns. Their estimates are
combined in the body frame at the body origin by their information (inverse covariance), and
expressed again in the frame of the radar the flow is reported for, so that everything
downstream (flow integrator, bridge, logs) takes one `VelocityEstimate` as before.

Consistency: the weighted squared disagreement ``d2 = sum_i (v_i - v)^T C_i^-1 (v_i - v)`` is
chi-square with ``3 (n - 1)`` degrees of freedom when the covariances are right. Above its
``1 - consistency_p`` quantile the fused covariance is scaled by ``d2 / dof`` (the Birge ratio):
two radars that disagree cannot both be right, and the autopilot is told so through a larger
noise (lower flow quality) rather than receiving a confident number.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy.stats import chi2

from uavsar.ego_velocity import VelocityEstimate, estimate_quality


@dataclass(frozen=True)
class MountedEstimate:
    """A radar's ego-velocity with the mount it was measured through (body FRD)."""

    estimate: VelocityEstimate
    R_BR: np.ndarray
    """(3, 3) radar-to-body rotation."""
    p_BR_B_m: np.ndarray
    """(3,) radar position relative to the body origin, body axes [m]."""
    name: str = ""


@functools.lru_cache(maxsize=64)
def _chi2_critical(p: float, dof: int) -> float:
    return float(chi2.ppf(1.0 - p, dof))


def _usable(m: MountedEstimate) -> bool:
    e = m.estimate
    return bool(e.valid and np.all(np.isfinite(e.v_R_m_s)) and np.all(np.isfinite(e.covariance)))


def fuse_velocities(
    parts: Sequence[MountedEstimate],
    omega_B_rad_s: np.ndarray,
    *,
    out_R_BR: np.ndarray,
    out_p_BR_B_m: np.ndarray,
    consistency_p: float = 1e-3,
) -> VelocityEstimate:
    """Fuse the valid estimates of ``parts`` into the velocity of the radar mounted at
    ``(out_R_BR, out_p_BR_B_m)``, in its frame.

    ``parts[0]`` is the reporting radar's own estimate: with no valid part it is returned as it
    is (its reason kept); with one valid part, that part alone is expressed in the output frame.
    ``omega_B_rad_s`` is the body rate over the frame (the gyro), for the lever arms.
    ``extra`` of the result holds ``sources`` (names of the parts used), ``consistency_d2``,
    ``consistency_dof`` and ``inflation`` (1 when consistent).
    """
    if not parts:
        raise ValueError("fuse_velocities needs at least one estimate")
    omega = np.asarray(omega_B_rad_s, float).reshape(3)
    if not np.all(np.isfinite(omega)):
        raise ValueError(f"body rate must be finite, got {omega}")
    R_out = np.asarray(out_R_BR, float)
    p_out = np.asarray(out_p_BR_B_m, float)
    used = [(m.name or f"radar{i}", m) for i, m in enumerate(parts) if _usable(m)]
    if not used:
        return parts[0].estimate
    v_list, cov_list, info_list = [], [], []
    for _, m in used:
        R = np.asarray(m.R_BR, float)
        v_B = R @ np.asarray(m.estimate.v_R_m_s, float) - np.cross(omega, np.asarray(m.p_BR_B_m, float))
        C_B = R @ np.asarray(m.estimate.covariance, float) @ R.T
        C_B = 0.5 * (C_B + C_B.T)
        v_list.append(v_B)
        cov_list.append(C_B)
        info_list.append(np.linalg.pinv(C_B, hermitian=True))
    info = np.sum(info_list, axis=0)
    cov_B = np.linalg.pinv(info, hermitian=True)
    v_B = cov_B @ np.sum([I @ v for I, v in zip(info_list, v_list)], axis=0)
    dof = 3 * (len(used) - 1)
    d2 = float(sum((v - v_B) @ I @ (v - v_B) for I, v in zip(info_list, v_list)))
    inflation = 1.0
    if dof > 0 and d2 > _chi2_critical(consistency_p, dof):
        inflation = d2 / dof
        cov_B = cov_B * inflation
    v_out = R_out.T @ (v_B + np.cross(omega, p_out))
    cov_out = R_out.T @ cov_B @ R_out
    ratio = float(np.mean([m.estimate.inlier_ratio for _, m in used]))
    names = [n for n, _ in used]
    return replace(
        used[0][1].estimate,  # parts[0]'s own where it is usable
        v_R_m_s=v_out,
        covariance=cov_out,
        inliers=parts[0].estimate.inliers,
        quality=estimate_quality(ratio, cov_out),
        valid=True,
        reason="",
        n_inliers=int(sum(m.estimate.n_inliers for _, m in used)),
        inlier_ratio=ratio,
        solver="+".join(f"{n}:{m.estimate.solver}" for n, m in used),
        zero_velocity=all(m.estimate.zero_velocity for _, m in used),
        extra={"sources": names, "consistency_d2": d2, "consistency_dof": dof, "inflation": inflation,
               "v_B_parts": [v.tolist() for v in v_list],
               "sd_B_parts": [np.sqrt(np.clip(np.diag(C), 0, None)).tolist() for C in cov_list]},
    )


def fuse_front_down(front: VelocityEstimate, down: VelocityEstimate, front_mount, down_mount,
                    omega_B_rad_s: np.ndarray) -> VelocityEstimate:
    """The front radar's estimate fused with the down radar's, expressed at the front radar (what
    the flow integrator takes); the down estimate alone where the front has none.

    ``front_mount`` / ``down_mount``: anything with ``R_BR`` (3, 3) and ``p_BR_B`` (3,) [m], such
    as ``harness.world.frames.Mount``.
    """
    return fuse_velocities(
        [MountedEstimate(front, front_mount.R_BR, front_mount.p_BR_B, "front"),
         MountedEstimate(down, down_mount.R_BR, down_mount.p_BR_B, "down")],
        omega_B_rad_s, out_R_BR=front_mount.R_BR, out_p_BR_B_m=front_mount.p_BR_B)
