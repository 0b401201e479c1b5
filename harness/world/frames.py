"""The one module that converts frames: ENU/FLU <-> NED/FRD, quaternion orders, radar mounts.

Frames (see ``docs/conventions.md``):

=====  ==============================================================
``W``  scene world, ENU: x east, y north, z up
``N``  local NED: x north, y east, z down (same origin as ``W``)
``B``  body FRD: x forward, y right, z down
``F``  body FLU: x forward, y left, z up (same origin as ``B``)
``R``  radar: x along the boresight, y to the left, z up
=====  ==============================================================

``R_AB`` rotates vectors from frame ``B`` into frame ``A`` (``x_A = R_AB @ x_B``); ``p_AB_C`` is
the origin of ``B`` relative to ``A`` in ``C`` coordinates. Every array function accepts
leading batch axes (``(..., 3)`` vectors, ``(..., 3, 3)`` rotations, ``(..., 4)`` quaternions).

Quaternion orders: scipy ``Rotation`` is **x, y, z, w** (scalar last, used inside the code);
MAVLink is **w, x, y, z** (scalar first). Convert only with :func:`quat_xyzw_to_wxyz` and
:func:`quat_wxyz_to_xyzw`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "FrameError",
    "R_NW",
    "R_WN",
    "R_BF",
    "R_FB",
    "R_BR_forward",
    "R_BR_down",
    "Mount",
    "MOUNT_FORWARD",
    "MOUNT_DOWN",
    "enu_to_ned",
    "ned_to_enu",
    "flu_to_frd",
    "frd_to_flu",
    "R_WB_from_R_NB",
    "R_NB_from_R_WB",
    "R_WF_from_R_NB",
    "quat_xyzw_to_wxyz",
    "quat_wxyz_to_xyzw",
    "q_WF_from_q_NB",
    "q_NB_from_q_WF",
    "yaw_N_from_yaw_W",
    "radar_pose_W",
]


class FrameError(ValueError):
    """An array with the wrong shape or a matrix that is not a rotation."""


R_NW: np.ndarray = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""ENU -> NED: north = y_W, east = x_W, down = -z_W. Symmetric and its own inverse."""
R_WN: np.ndarray = R_NW.T.copy()
"""NED -> ENU (equal to ``R_NW``)."""
R_BF: np.ndarray = np.diag([1.0, -1.0, -1.0])
"""FLU -> FRD: forward stays, left -> -right, up -> -down. Its own inverse."""
R_FB: np.ndarray = R_BF.copy()
"""FRD -> FLU (equal to ``R_BF``)."""

R_BR_forward: np.ndarray = np.diag([1.0, -1.0, -1.0])
"""Forward radar (IWR1843) -> body FRD: radar x = body forward, radar y = left (-y_B), radar z = up
(-z_B). Columns are the radar axes in body coordinates."""

R_BR_down: np.ndarray = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
"""Down radar (IWR6843-ODS) -> body FRD: radar x (boresight) = body +z (down), radar y = body -y
(left, as for the forward radar), radar z = x_R x y_R = body +x (forward). Columns are the radar
axes in body coordinates; with the vehicle level, the radar's "up" (z_R) in its range-angle
images points along the direction of flight."""

for _R in (R_NW, R_WN, R_BF, R_FB, R_BR_forward, R_BR_down):
    _R.setflags(write=False)
del _R


def _check_vec(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim < 1 or x.shape[-1] != 3:
        raise FrameError(f"{name} must have shape (..., 3), got {x.shape}")
    return x


def _check_rot(R: np.ndarray, name: str) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise FrameError(f"{name} must have shape (..., 3, 3), got {R.shape}")
    return R


def _check_quat(q: np.ndarray, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim < 1 or q.shape[-1] != 4:
        raise FrameError(f"{name} must have shape (..., 4), got {q.shape}")
    return q


def enu_to_ned(x_W: np.ndarray) -> np.ndarray:
    """Position or vector from world ENU to NED (same origin): ``x_N = R_NW @ x_W``.

    Parameters
    ----------
    x_W : (..., 3) array, ENU coordinates [any unit].

    Returns
    -------
    (..., 3) array, NED coordinates ``(y_W, x_W, -z_W)``.
    """
    x_W = _check_vec(x_W, "x_W")
    return np.stack([x_W[..., 1], x_W[..., 0], -x_W[..., 2]], axis=-1)


def ned_to_enu(x_N: np.ndarray) -> np.ndarray:
    """Position or vector from NED to world ENU: ``x_W = R_WN @ x_N = (e, n, -d)``."""
    x_N = _check_vec(x_N, "x_N")
    return np.stack([x_N[..., 1], x_N[..., 0], -x_N[..., 2]], axis=-1)


def flu_to_frd(x_F: np.ndarray) -> np.ndarray:
    """Body vector from FLU to FRD: ``x_B = R_BF @ x_F = (x, -y, -z)``."""
    x_F = _check_vec(x_F, "x_F")
    return x_F * np.array([1.0, -1.0, -1.0])


def frd_to_flu(x_B: np.ndarray) -> np.ndarray:
    """Body vector from FRD to FLU: ``x_F = R_FB @ x_B = (x, -y, -z)``."""
    x_B = _check_vec(x_B, "x_B")
    return x_B * np.array([1.0, -1.0, -1.0])


def R_WB_from_R_NB(R_NB: np.ndarray) -> np.ndarray:
    """Attitude body FRD -> world ENU from body FRD -> NED: ``R_WB = R_WN @ R_NB``."""
    R_NB = _check_rot(R_NB, "R_NB")
    return R_WN @ R_NB


def R_NB_from_R_WB(R_WB: np.ndarray) -> np.ndarray:
    """Attitude body FRD -> NED from body FRD -> world ENU: ``R_NB = R_NW @ R_WB``."""
    R_WB = _check_rot(R_WB, "R_WB")
    return R_NW @ R_WB


def R_WF_from_R_NB(R_NB: np.ndarray) -> np.ndarray:
    """Attitude body FLU -> world ENU (the ROS convention): ``R_WF = R_WN @ R_NB @ R_BF``."""
    R_NB = _check_rot(R_NB, "R_NB")
    return R_WN @ R_NB @ R_BF


def quat_mul_xyzw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of quaternions (4,) in scipy's x, y, z, w order (the rotation ``b``
    first), on Python floats (a per-IMU-sample cost in the EKF)."""
    ax, ay, az, aw = np.asarray(a, float).tolist()
    bx, by, bz, bw = np.asarray(b, float).tolist()
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


Q_WN_XYZW: np.ndarray = np.array([np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])
"""``R_WN`` (NED -> ENU: 180 deg about the bisector of x and y) as a quaternion, x, y, z, w."""


def q_WB_from_q_NB(q_NB_xyzw: np.ndarray) -> np.ndarray:
    """`R_WB_from_R_NB` on quaternions (x, y, z, w): ``q_WB = q_WN q_NB``, normalised; one product,
    for the per-physics-step pose history (scipy's matrix round trip cost ~150 us a step)."""
    q = quat_mul_xyzw(Q_WN_XYZW, _check_quat(q_NB_xyzw, "q_NB_xyzw"))
    return q / np.linalg.norm(q)


def quat_xyzw_to_wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    """Reorder a quaternion from scipy's x, y, z, w (scalar last) to MAVLink's w, x, y, z."""
    q = _check_quat(q_xyzw, "q_xyzw")
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def quat_wxyz_to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """Reorder a quaternion from MAVLink's w, x, y, z (scalar first) to scipy's x, y, z, w."""
    q = _check_quat(q_wxyz, "q_wxyz")
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def q_WF_from_q_NB(q_NB_xyzw: np.ndarray) -> np.ndarray:
    """ROS-style attitude (FLU in ENU) from the PX4-style one (FRD in NED), both scipy x, y, z, w.

    ``R_WF = R_WN R_NB R_BF``; the result has a non-negative scalar part.
    """
    q = _check_quat(q_NB_xyzw, "q_NB_xyzw")
    R_WF = R_WN @ Rotation.from_quat(q.reshape(-1, 4)).as_matrix() @ R_BF
    out = Rotation.from_matrix(R_WF).as_quat(canonical=True)
    return out.reshape(q.shape)


def q_NB_from_q_WF(q_WF_xyzw: np.ndarray) -> np.ndarray:
    """PX4-style attitude (FRD in NED) from the ROS-style one (FLU in ENU), scipy x, y, z, w.

    ``R_NB = R_NW R_WF R_FB``; the result has a non-negative scalar part.
    """
    q = _check_quat(q_WF_xyzw, "q_WF_xyzw")
    R_NB = R_NW @ Rotation.from_quat(q.reshape(-1, 4)).as_matrix() @ R_FB
    out = Rotation.from_matrix(R_NB).as_quat(canonical=True)
    return out.reshape(q.shape)


def yaw_N_from_yaw_W(yaw_W_rad: np.ndarray | float) -> np.ndarray:
    """Heading from north, clockwise (NED yaw) from ENU yaw (from east, counter-clockwise).

    .. math:: \\psi_N = \\pi/2 - \\psi_W \\pmod{2\\pi}, \\text{wrapped to } (-\\pi, \\pi].

    The same formula converts back (it is an involution).
    """
    psi = np.pi / 2 - np.asarray(yaw_W_rad, dtype=float)
    return np.pi - np.mod(np.pi - psi, 2 * np.pi)


@dataclass(frozen=True)
class Mount:
    """A sensor rigidly mounted on the body.

    Attributes
    ----------
    p_BR_B : (3,) array
        Sensor origin relative to the body origin, body FRD [m].
    R_BR : (3, 3) array
        Sensor axes -> body FRD (columns are the sensor axes in body coordinates).
    """

    p_BR_B: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R_BR: np.ndarray = field(default_factory=lambda: R_BR_forward.copy())

    def __post_init__(self) -> None:
        p = np.array(self.p_BR_B, dtype=float)
        R = np.array(self.R_BR, dtype=float)
        if p.shape != (3,):
            raise FrameError(f"Mount.p_BR_B must have shape (3,), got {p.shape}")
        if R.shape != (3, 3):
            raise FrameError(f"Mount.R_BR must have shape (3, 3), got {R.shape}")
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or not np.isclose(np.linalg.det(R), 1.0, atol=1e-9):
            raise FrameError(f"Mount.R_BR is not a proper rotation (R^T R != I or det != 1): {R.tolist()}")
        p.setflags(write=False)
        R.setflags(write=False)
        object.__setattr__(self, "p_BR_B", p)
        object.__setattr__(self, "R_BR", R)


MOUNT_FORWARD = Mount(p_BR_B=np.array([0.12, 0.0, 0.0]), R_BR=R_BR_forward)
"""Default forward radar mount: 12 cm ahead of the body origin, boresight along body +x."""
MOUNT_DOWN = Mount(p_BR_B=np.array([0.0, 0.0, 0.06]), R_BR=R_BR_down)
"""Default down radar mount: 6 cm below the body origin, boresight along body +z (down)."""


def radar_pose_W(p_WB_W: np.ndarray, R_WB: np.ndarray, mount: Mount) -> tuple[np.ndarray, np.ndarray]:
    """World pose of a mounted radar, vectorised over times.

    .. math:: p_{WR}^W = p_{WB}^W + R_{WB}\\, p_{BR}^B, \\qquad R_{WR} = R_{WB} R_{BR}

    Parameters
    ----------
    p_WB_W : (..., 3) array
        Body origin in world ENU [m].
    R_WB : (..., 3, 3) array
        Body FRD -> world ENU (see :func:`R_WB_from_R_NB`); leading axes must match ``p_WB_W``.
    mount : Mount
        The radar's mount on the body.

    Returns
    -------
    p_WR_W : (..., 3) array
        Radar origin in world [m].
    R_WR : (..., 3, 3) array
        Radar axes -> world.
    """
    p_WB_W = _check_vec(p_WB_W, "p_WB_W")
    R_WB = _check_rot(R_WB, "R_WB")
    if p_WB_W.shape[:-1] != R_WB.shape[:-2]:
        raise FrameError(f"batch shapes differ: p_WB_W {p_WB_W.shape} vs R_WB {R_WB.shape}")
    p_WR_W = p_WB_W + np.einsum("...ij,j->...i", R_WB, mount.p_BR_B)
    R_WR = R_WB @ mount.R_BR
    return p_WR_W, R_WR


def mounted_height_m(down_range_m: float, R_NB: np.ndarray, down_mount: Mount, other_mount: Mount) -> float:
    """Height above a flat floor of a sensor on ``other_mount``, from the down radar's range.

    .. math:: h = d \\cos\\theta_{tilt} + (R_{NB} (p_{down} - p_{other}))_z

    with ``cos(theta_tilt)`` the down radar boresight's vertical component (NED z of ``R_NB R_BR``'s
    first column) and the lever arm between the two mounts (NED z down: a sensor above the down
    radar is higher by that much).
    """
    R_NB = np.asarray(R_NB, float).reshape(3, 3)
    cos_tilt = float((R_NB @ down_mount.R_BR)[2, 0])
    lever_z = float((R_NB @ (down_mount.p_BR_B - other_mount.p_BR_B))[2])
    return float(down_range_m) * cos_tilt + lever_z


def R_WB_level(yaw_W_rad: float) -> np.ndarray:
    """Body FRD -> world ENU for a level vehicle heading ``yaw_W_rad`` (from world +x towards +y)."""
    c, s = np.cos(yaw_W_rad), np.sin(yaw_W_rad)
    fwd, right, down = np.array([c, s, 0.0]), np.array([s, -c, 0.0]), np.array([0.0, 0.0, -1.0])
    return np.stack([fwd, right, down], axis=1)
