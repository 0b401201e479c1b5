"""Truth poses of the body over the last second, for per-chirp radar poses.

The physics steps at 250 Hz; a radar frame's 200-300 chirps fall between those steps. The history
interpolates positions linearly and attitudes by spherical linear interpolation (scipy ``Slerp``),
so each chirp gets the body pose at its own time, then the mount gives the radar's pose.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from harness.world.frames import Mount, ned_to_enu, q_WB_from_q_NB, radar_pose_W
from radar_emulator.adc import ConstantVelocityPose


class PoseHistoryError(ValueError):
    """A pose asked for outside the stored history, or a non-finite pose appended."""


class PoseHistory:
    """Ring buffer of ``(t_s, p_WB_W, q_WB_xyzw)`` (world ENU, body FRD -> world)."""

    def __init__(self, horizon_s: float = 1.0, rate_hz: float = 250.0) -> None:
        self._n = int(np.ceil(horizon_s * rate_hz)) + 4
        self._t: deque[float] = deque(maxlen=self._n)
        self._p: deque[np.ndarray] = deque(maxlen=self._n)
        self._q: deque[np.ndarray] = deque(maxlen=self._n)

    def __len__(self) -> int:
        return len(self._t)

    @property
    def t_first_s(self) -> float:
        return self._t[0] if self._t else float("nan")

    @property
    def t_last_s(self) -> float:
        return self._t[-1] if self._t else float("nan")

    def append_ned(self, t_s: float, p_N: np.ndarray, q_NB_xyzw: np.ndarray) -> None:
        """Append a truth state given in NED position and body FRD -> NED quaternion (x, y, z, w)."""
        self.append(t_s, ned_to_enu(np.asarray(p_N, float)), q_WB_from_q_NB(np.asarray(q_NB_xyzw, float)))

    def append(self, t_s: float, p_WB_W: np.ndarray, q_WB_xyzw: np.ndarray) -> None:
        p = np.asarray(p_WB_W, float).reshape(3)
        q = np.asarray(q_WB_xyzw, float).reshape(4)
        if not (np.isfinite(t_s) and np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise PoseHistoryError(f"non-finite pose at t={t_s}")
        if self._t and t_s <= self._t[-1]:
            raise PoseHistoryError(f"time went backwards or repeated: {t_s} after {self._t[-1]}")
        self._t.append(float(t_s))
        self._p.append(p)
        self._q.append(q)

    def body_pose(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body position (N, 3) and R_WB (N, 3, 3) at times ``t_s`` (N,) inside the history."""
        t = np.asarray(t_s, float).reshape(-1)
        if len(self._t) < 2:
            raise PoseHistoryError("need at least two poses in the history")
        T = np.fromiter(self._t, float, len(self._t))
        if t.min() < T[0] - 1e-9 or t.max() > T[-1] + 1e-9:
            raise PoseHistoryError(
                f"pose asked for t in [{t.min():.4f}, {t.max():.4f}] s, history covers [{T[0]:.4f}, {T[-1]:.4f}] s"
            )
        i0 = max(int(np.searchsorted(T, t.min(), side="right")) - 1, 0)
        i1 = min(int(np.searchsorted(T, t.max(), side="left")) + 1, T.size)
        i1 = max(i1, i0 + 2)
        Ts = T[i0:i1]
        P = np.array([self._p[i] for i in range(i0, i1)])
        Q = np.array([self._q[i] for i in range(i0, i1)])
        tc = np.clip(t, Ts[0], Ts[-1])
        p = np.stack([np.interp(tc, Ts, P[:, k]) for k in range(3)], axis=-1)
        R = Slerp(Ts, Rotation.from_quat(Q))(tc).as_matrix()
        return p, R

    def radar_pose_fn(self, mount: Mount):
        """A ``pose_fn`` for the emulator: times (N,) -> radar ``p_WR_W`` (N, 3), ``R_WR`` (N, 3, 3)."""

        def pose_fn(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            p, R = self.body_pose(t_s)
            return radar_pose_W(p, R, mount)

        return pose_fn


def mounted_pose(p_WB_W: np.ndarray, v_W: np.ndarray, R_WB: np.ndarray, mount: Mount, t_ref_s: float = 0.0):
    """A constant-velocity pose function of a radar on a level, translating vehicle."""
    return ConstantVelocityPose(
        tuple(p_WB_W + R_WB @ mount.p_BR_B), tuple(v_W), R_WR=R_WB @ mount.R_BR, t_ref_s=t_ref_s
    )
