"""A replay's figures against the log's truth: truth on the estimate's stamps, error statistics, the
in-flight window, odometry figures.
"""

from __future__ import annotations

import math

import numpy as np


def interp_truth(truth: dict, t: np.ndarray) -> dict:
    from scipy.spatial.transform import Rotation, Slerp

    tt = truth["t_s"]
    tc = np.clip(t, tt[0], tt[-1])
    p = np.column_stack([np.interp(tc, tt, truth["p_N"][:, k]) for k in range(3)])
    v = np.column_stack([np.interp(tc, tt, truth["v_N"][:, k]) for k in range(3)])
    R = Slerp(tt, Rotation.from_quat(truth["q_NB"]))(tc) if tt.size > 1 else Rotation.from_quat(np.repeat(truth["q_NB"], tc.size, 0))
    v_B = R.inv().apply(v)
    inside = (t >= tt[0]) & (t <= tt[-1])
    return {"p_N": p, "v_N": v, "v_B": v_B, "R_NB": R.as_matrix(), "inside": inside}


def err_stats(err: np.ndarray) -> dict:
    """Mean, standard deviation, RMSE, median absolute and max absolute of an error series."""
    e = np.asarray(err, float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"n": 0}
    return {"n": int(e.size), "mean": float(e.mean()), "std": float(e.std()), "rmse": float(np.sqrt(np.mean(e**2))),
            "median_abs": float(np.median(np.abs(e))), "max_abs": float(np.max(np.abs(e)))}


IN_FLIGHT_SETTLE_S = 3.0
"""Seconds after the climb reaches the top the flight report's in-flight window starts: the
take-off phase of ``missions.common`` holds 2 s after the climb line and 1 s once at altitude."""


def in_flight_window_s(truth: dict, margin_m: float = 0.05) -> tuple[float, float]:
    """The in-flight window of ``uavsar fly``'s report (end of take-off .. start of landing),
    inferred from the truth when the log carries no mission phases.

    ``h_top`` is the 90th percentile of the truth height ``-p_N[2]``; the window runs from the
    first time the height is within ``margin_m`` of it plus :data:`IN_FLIGHT_SETTLE_S`, to the
    last time it is. NaNs when the truth never leaves the ground by more than 0.2 m.
    """
    t, h = truth["t_s"], -truth["p_N"][:, 2]
    if t.size < 2 or np.nanmax(h) - h[0] < 0.2:
        return float("nan"), float("nan")
    top = np.flatnonzero(h >= np.percentile(h, 90) - margin_m)
    return float(t[top[0]] + IN_FLIGHT_SETTLE_S), float(t[top[-1]])


def odometry_figures(t_s: np.ndarray, p_N: np.ndarray, v_N: np.ndarray, truth: dict,
                     window_s: tuple[float, float] | None = None) -> dict:
    """The flight report's odometry figures (``harness.flight.report.odometry``) for an estimate.

    ``velocity_mae_m_s_axes`` = mean ``|v_est - v_true|`` per NED axis over the window,
    ``velocity_mae_m_s`` their maximum; ``altitude_mae_m`` = mean ``|z_est - o_z - z_true|`` with
    ``o`` the median estimate-truth offset before take-off (the estimator's own origin; truth
    height within 0.1 m of its start, its last second), as the flight report removes it.
    """
    t_s, p_N, v_N = (np.asarray(x, float) for x in (t_s, p_N, v_N))
    w = window_s if window_s is not None else in_flight_window_s(truth)
    out: dict = {"window_s": [float(w[0]), float(w[1])], "velocity_mae_m_s": float("nan"), "altitude_mae_m": float("nan")}
    if t_s.size == 0 or truth["t_s"].size < 2 or not all(map(math.isfinite, w)):
        return out
    tt = truth["t_s"]
    vt = np.column_stack([np.interp(t_s, tt, truth["v_N"][:, k]) for k in range(3)])
    pt = np.column_stack([np.interp(t_s, tt, truth["p_N"][:, k]) for k in range(3)])
    h = -truth["p_N"][:, 2]
    t_lift = tt[np.argmax(h > h[0] + 0.1)] if np.any(h > h[0] + 0.1) else tt[-1]
    # the last second on the ground: a fresh EKF starts at z = 0 and takes ~2 s to settle on its
    # landed height, a transient the flight's EKF had long finished before take-off
    before = (t_s <= t_lift) & (t_s >= max(tt[0], t_lift - 1.0))
    off = np.median(p_N[before] - pt[before], axis=0) if before.any() else np.zeros(3)
    air = (t_s >= w[0]) & (t_s <= w[1])
    if not air.any():
        return out
    ev = np.abs(v_N[air] - vt[air])
    out.update({"velocity_mae_m_s_axes": ev.mean(axis=0).tolist(), "velocity_mae_m_s": float(ev.mean(axis=0).max()),
                "velocity_max_err_m_s": float(ev.max()),
                "altitude_mae_m": float(np.mean(np.abs(p_N[air, 2] - off[2] - pt[air, 2]))), "n": int(air.sum())})
    return out
