"""What a flight leaves for its report: :class:`FlightRecord` (truth at the physics rate, decimated;
the autopilot's odometry as the backend reports it; every radar frame; the mission's phases and
setpoints), poses from it at any time, and the estimate's offset from the truth's frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class FlightRecord:
    """Time series of one flight.

    truth_*: simulation truth (NED, body FRD); est_*: the autopilot's odometry (NED);
    ``frames``: the simulation's ``RadarFrameResult`` list; ``phases`` and ``setpoints`` from the
    mission context.
    """

    truth_t_s: list[float] = field(default_factory=list)
    truth_p_N: list[np.ndarray] = field(default_factory=list)
    truth_v_N: list[np.ndarray] = field(default_factory=list)
    truth_q_NB: list[np.ndarray] = field(default_factory=list)
    truth_on_ground: list[bool] = field(default_factory=list)
    est_t_s: list[float] = field(default_factory=list)
    est_p_N: list[np.ndarray] = field(default_factory=list)
    est_v_N: list[np.ndarray] = field(default_factory=list)
    est_q_NB: list[np.ndarray] = field(default_factory=list)
    armed: list[bool] = field(default_factory=list)
    frames: list = field(default_factory=list)
    phases: list = field(default_factory=list)
    setpoints: list = field(default_factory=list)

    def add_truth(self, t_s: float, p_N, v_N, q_NB, on_ground: bool) -> None:
        self.truth_t_s.append(float(t_s))
        self.truth_p_N.append(np.asarray(p_N, float).copy())
        self.truth_v_N.append(np.asarray(v_N, float).copy())
        self.truth_q_NB.append(np.asarray(q_NB, float).copy())
        self.truth_on_ground.append(bool(on_ground))

    def add_estimate(self, t_s: float, p_N, v_N, q_NB, armed: bool) -> None:
        self.est_t_s.append(float(t_s))
        self.est_p_N.append(np.asarray(p_N, float).copy())
        self.est_v_N.append(np.asarray(v_N, float).copy())
        self.est_q_NB.append(np.asarray(q_NB, float).copy())
        self.armed.append(bool(armed))

    def arrays(self) -> dict[str, np.ndarray]:
        a = lambda x, shape: np.asarray(x, float).reshape(shape)  # noqa: E731
        return {
            "truth_t": np.asarray(self.truth_t_s, float),
            "truth_p": a(self.truth_p_N, (-1, 3)),
            "truth_v": a(self.truth_v_N, (-1, 3)),
            "truth_q": a(self.truth_q_NB, (-1, 4)),
            "truth_ground": np.asarray(self.truth_on_ground, bool),
            "est_t": np.asarray(self.est_t_s, float),
            "est_p": a(self.est_p_N, (-1, 3)),
            "est_v": a(self.est_v_N, (-1, 3)),
            "est_q": a(self.est_q_NB, (-1, 4)),
            "armed": np.asarray(self.armed, bool),
        }


def est_to_truth_offset(rec: FlightRecord) -> np.ndarray:
    """Offset ``est - truth`` of the autopilot's local frame, from the time before take-off.

    The autopilot's origin is where its estimator started (ekf2 with range height: z = 0 at the
    ground under the sensor); truth is the simulation's NED. Both are compared after removing the
    median difference while the vehicle stood on the ground before take-off.
    """
    A = rec.arrays()
    if not A["est_t"].size or not A["truth_t"].size:
        return np.zeros(3)
    t_to = [ph.t_start_s for ph in rec.phases if ph.name == "takeoff"]
    t_cut = t_to[0] if t_to else A["est_t"][0] + 1.0
    m = A["est_t"] <= t_cut
    if not m.any():
        m = np.zeros(A["est_t"].shape, bool)
        m[0] = True
    tp = np.stack([np.interp(A["est_t"][m], A["truth_t"], A["truth_p"][:, k]) for k in range(3)], axis=1)
    return np.median(A["est_p"][m] - tp, axis=0)


def _at(t: np.ndarray, x_T3: np.ndarray, q_T4: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 3-vector series interpolated linearly at ``t_s`` and the quaternion sample at or after it."""
    x = np.stack([np.interp(t_s, t, x_T3[:, k]) for k in range(3)], axis=-1)
    return x, q_T4[np.clip(np.searchsorted(t, t_s), 0, t.size - 1)]


def estimate_at(rec: FlightRecord, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The autopilot's velocity (NED) and attitude quaternion (x, y, z, w) at times ``t_s``."""
    A = rec.arrays()
    return _at(A["est_t"], A["est_v"], A["est_q"], t_s)


def truth_pose_at(rec: FlightRecord, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The true position (NED) and attitude quaternion (x, y, z, w) at times ``t_s``."""
    A = rec.arrays()
    return _at(A["truth_t"], A["truth_p"], A["truth_q"], t_s)


def estimate_pose_at(rec: FlightRecord, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The autopilot's position (NED, its own local frame) and attitude quaternion (x, y, z, w) at ``t_s``."""
    A = rec.arrays()
    return _at(A["est_t"], A["est_p"], A["est_q"], t_s)
