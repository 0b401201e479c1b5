"""Radar velocity and altitude as PX4 optical-flow and range-finder measurements.

PX4's ekf2 fuses a downward optical-flow sensor (OPTICAL_FLOW_RAD / HIL_OPTICAL_FLOW) and a
range finder (DISTANCE_SENSOR). We feed it radar odometry in those semantics:

Optical flow (PX4 v1.15 sign convention, pinned by tests)
---------------------------------------------------------
For a downward sensor at distance :math:`d` from the surface along its axis (``h / cos(tilt)``),
body rates :math:`p, q` (FRD, rad/s) and body velocity :math:`v_x` (forward), :math:`v_y` (right),
over an interval :math:`T`:

.. math::
   \\text{integrated\\_x} = \\int_T (p - v_y / d)\\,dt, \\qquad
   \\text{integrated\\_y} = \\int_T (q + v_x / d)\\,dt,

and ``integrated_{x,y,z}gyro`` are :math:`\\int p, \\int q, \\int r`. Pure rotation therefore
gives ``integrated_x == integrated_xgyro`` (the flow sensor sees the rotation, ekf2 removes it
with the gyro integrals). With the translational signs flipped PX4 runs away.

The velocity is that of the body origin; set ``EKF2_OF_POS_*`` to zero. An invalid velocity or
range gives ``valid=False``, ``quality=0`` and NaN flow angles: never a made-up number.

Radar to body
-------------
The forward radar frame ``R`` (x boresight = body forward, y left, z up) maps to body FRD by
``R_BR = diag(1, -1, -1)``; `radar_to_body_velocity` also removes the lever-arm term
``omega x p_BR`` when the mount offset is given.
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from uavsar.altimeter import AltitudeEstimate
from uavsar.ego_velocity import VelocityEstimate
from uavsar.measurements import FlowMeasurement, RangeMeasurement

R_BR_FORWARD: np.ndarray = np.diag([1.0, -1.0, -1.0])
"""Forward radar (x boresight forward, y left, z up) to body FRD: ``v_B = R_BR v_R``."""
R_BR_FORWARD.setflags(write=False)

DISTANCE_SENSOR_ORIENTATION_DOWN: int = 25
"""MAV_SENSOR_ROTATION_PITCH_270: a range finder looking down."""


class FlowReason(str, Enum):
    """Reasons for an invalid flow output (the prefix of ``FlowMeasurement.reason``)."""

    VELOCITY_INVALID = "velocity_invalid"
    RANGE_INVALID = "range_invalid"
    NO_INTERVAL = "no_integration_interval"


def radar_to_body_velocity(
    v_R_m_s: np.ndarray,
    *,
    R_BR: np.ndarray = R_BR_FORWARD,
    covariance_R: np.ndarray | None = None,
    omega_B_rad_s: np.ndarray | None = None,
    p_BR_B_m: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Radar velocity (radar frame) to the body origin's velocity in body FRD.

    .. math:: \\mathbf v_B = R_{BR} \\mathbf v_R - \\boldsymbol\\omega_B \\times \\mathbf p_{BR,B},
       \\qquad \\Sigma_B = R_{BR} \\Sigma_R R_{BR}^T .

    ``R_BR`` defaults to the forward mount ``diag(1, -1, -1)``; ``p_BR_B_m`` is the radar's
    position in body FRD [m]. Returns ``(v_B_m_s (3,), covariance_B (3, 3) or None)``.
    """
    R = np.asarray(R_BR, float)
    v_B = R @ np.asarray(v_R_m_s, float)
    if omega_B_rad_s is not None and p_BR_B_m is not None:
        v_B = v_B - np.cross(np.asarray(omega_B_rad_s, float), np.asarray(p_BR_B_m, float))
    cov_B = None if covariance_R is None else R @ np.asarray(covariance_R, float) @ R.T
    return v_B, cov_B


def distance_along_axis_m(height_m: float, tilt_rad: float) -> float:
    """Distance along a down sensor's axis to a flat floor, ``d = h / cos(tilt)`` [m]."""
    return float(height_m / np.cos(tilt_rad))


def flow_angles_rad(
    v_B_m_s: np.ndarray, distance_m: float, gyro_integral_B_rad: np.ndarray, integration_time_s: float
) -> tuple[float, float]:
    """``(integrated_x, integrated_y)`` = ``(int p - v_y T / d, int q + v_x T / d)`` (PX4 v1.15)."""
    vx, vy = float(v_B_m_s[0]), float(v_B_m_s[1])
    T = integration_time_s
    return (
        float(gyro_integral_B_rad[0] - vy * T / distance_m),
        float(gyro_integral_B_rad[1] + vx * T / distance_m),
    )


def _distance_of(rng_in: AltitudeEstimate | RangeMeasurement | float) -> tuple[float, float, str]:
    """(distance_m, quality 0..1, reason) of whatever range input is given."""
    if isinstance(rng_in, AltitudeEstimate):
        return (rng_in.range_m, rng_in.quality, rng_in.reason) if rng_in.valid else (np.nan, 0.0, rng_in.reason)
    if isinstance(rng_in, RangeMeasurement):
        return (rng_in.distance_m, rng_in.quality / 100.0, rng_in.reason) if rng_in.valid else (np.nan, 0.0, rng_in.reason)
    d = float(rng_in)
    return (d, 1.0, "") if np.isfinite(d) and d > 0 else (np.nan, 0.0, f"distance {d!r}")


class FlowIntegrator:
    """Accumulates gyro samples (e.g. 250 Hz) between radar frames and emits `FlowMeasurement`.

    Gyro rates are integrated with a zero-order hold: each sample holds until the next one; the
    interval starts at the previous emit (or the first sample). Samples stamped after the emit
    time stay for the next interval.
    """

    def __init__(self, *, R_BR: np.ndarray = R_BR_FORWARD, p_BR_B_m: np.ndarray | None = None,
                 min_distance_m: float = 0.1, max_distance_m: float = 20.0) -> None:
        self.R_BR = np.asarray(R_BR, float)
        self.p_BR_B_m = None if p_BR_B_m is None else np.asarray(p_BR_B_m, float)
        self.min_distance_m = min_distance_m
        self.max_distance_m = max_distance_m
        self._t_start: float | None = None
        self._t_buf: list[np.ndarray] = []
        self._w_buf: list[np.ndarray] = []
        self._w_hold = np.zeros(3)

    def add_gyro(self, t_s: float | np.ndarray, rate_B_rad_s: np.ndarray) -> None:
        """Add one sample (``t_s`` scalar, rate (3,)) or a batch (``t_s`` (T,), rates (T, 3)), FRD [rad/s]."""
        t = np.atleast_1d(np.asarray(t_s, float))
        w = np.asarray(rate_B_rad_s, float).reshape(-1, 3)
        if t.shape[0] != w.shape[0]:
            raise ValueError(f"{t.shape[0]} gyro times for {w.shape[0]} rate samples")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(w))):
            raise ValueError("gyro samples must be finite")
        if self._t_start is None:
            self._t_start = float(t[0])
            self._w_hold = w[0].copy()
        self._t_buf.append(t)
        self._w_buf.append(w)

    def mean_rate(self, t_a_s: float, t_b_s: float) -> np.ndarray:
        """Mean body rate over ``[t_a_s, t_b_s]`` from the buffered samples (zero-order hold),
        without closing the interval [rad/s]; for an empty window, the rate holding at ``t_a_s``."""
        t, w = self._buffered()
        # the rate holding at t_a: the last sample at or before it (or the held one)
        i0 = int(np.searchsorted(t, t_a_s, side="right")) - 1
        w_a = w[i0] if i0 >= 0 else self._w_hold
        if not t_b_s > t_a_s:
            return w_a.copy()
        inside = (t > t_a_s) & (t < t_b_s)
        knots = np.concatenate(([t_a_s], t[inside], [t_b_s]))
        rates = np.vstack([w_a[None, :], w[inside]])
        return (np.diff(knots)[:, None] * rates).sum(axis=0) / (t_b_s - t_a_s)

    def _buffered(self) -> tuple[np.ndarray, np.ndarray]:
        """The buffered gyro samples, time-sorted: ``t`` (T,), rates (T, 3)."""
        t = np.concatenate(self._t_buf) if self._t_buf else np.zeros(0)
        w = np.concatenate(self._w_buf) if self._w_buf else np.zeros((0, 3))
        order = np.argsort(t, kind="stable")
        return t[order], w[order]

    def _integrate(self, t_end_s: float) -> tuple[np.ndarray, float]:
        t, w = self._buffered()
        now = t <= t_end_s
        t_in, w_in = t[now], w[now]
        t0 = self._t_start if self._t_start is not None else t_end_s
        knots = np.concatenate(([t0], np.clip(t_in, t0, None), [t_end_s]))
        rates = np.vstack([self._w_hold[None, :], w_in])
        integral = (np.diff(knots)[:, None] * rates).sum(axis=0)
        if w_in.shape[0]:
            self._w_hold = w_in[-1].copy()
        self._t_buf, self._w_buf = ([t[~now]], [w[~now]]) if np.any(~now) else ([], [])
        self._t_start = t_end_s
        return integral, max(0.0, t_end_s - t0)

    def emit(
        self,
        t_s: float,
        velocity: VelocityEstimate,
        distance: AltitudeEstimate | RangeMeasurement | float,
    ) -> FlowMeasurement:
        """Close the interval at ``t_s`` [s] and return the flow for it.

        ``velocity`` is the radar ego-velocity (radar frame); ``distance`` the down radar's range
        along its axis. Invalid inputs give ``valid=False``, quality 0, NaN flow angles (the gyro
        integrals are still reported).
        """
        gyro, T = self._integrate(t_s)
        d, q_r, r_reason = _distance_of(distance)
        nan = float("nan")

        def bad(reason: str) -> FlowMeasurement:
            return FlowMeasurement(
                t_s=t_s, integration_time_s=T, integrated_x_rad=nan, integrated_y_rad=nan,
                integrated_xgyro_rad=float(gyro[0]), integrated_ygyro_rad=float(gyro[1]),
                integrated_zgyro_rad=float(gyro[2]), quality=0, distance_m=d if np.isfinite(d) else nan,
                valid=False, reason=reason,
            )

        if T <= 0:
            return bad(FlowReason.NO_INTERVAL.value)
        if not (velocity.valid and np.all(np.isfinite(velocity.v_R_m_s))):
            return bad(f"{FlowReason.VELOCITY_INVALID.value}: {velocity.reason}")
        if not (np.isfinite(d) and self.min_distance_m <= d <= self.max_distance_m):
            return bad(f"{FlowReason.RANGE_INVALID.value}: {r_reason or f'{d:.3f} m outside limits'}")
        v_B, _ = radar_to_body_velocity(velocity.v_R_m_s, R_BR=self.R_BR,
                                        omega_B_rad_s=gyro / T, p_BR_B_m=self.p_BR_B_m)
        ix, iy = flow_angles_rad(v_B, d, gyro, T)
        quality = int(np.clip(round(255 * np.sqrt(max(velocity.quality, 0.0) * max(q_r, 0.0))), 1, 255))
        return FlowMeasurement(
            t_s=t_s, integration_time_s=T, integrated_x_rad=ix, integrated_y_rad=iy,
            integrated_xgyro_rad=float(gyro[0]), integrated_ygyro_rad=float(gyro[1]),
            integrated_zgyro_rad=float(gyro[2]), quality=quality, distance_m=d, valid=True,
            v_B_m_s=(float(v_B[0]), float(v_B[1]), float(v_B[2])),
        )


def range_measurement(
    alt: AltitudeEstimate,
    *,
    min_distance_m: float | None = None,
    max_distance_m: float | None = None,
) -> RangeMeasurement:
    """DISTANCE_SENSOR semantics (orientation 25, down) from an altimeter output.

    ``distance_m`` is the range along the sensor axis (slant under tilt); ``quality`` is
    0..100 (0 = invalid, MAVLink ``signal_quality``; a valid output is at least 1);
    ``covariance_m2 = sigma_m^2``. Limits default to the altimeter's.
    """
    lo = alt.min_range_m if min_distance_m is None else min_distance_m
    hi = alt.max_range_m if max_distance_m is None else max_distance_m
    ok = alt.valid and np.isfinite(alt.range_m) and lo <= alt.range_m <= hi
    if not ok:
        reason = alt.reason if not alt.valid else f"range {alt.range_m:.3f} m outside [{lo}, {hi}] m"
        return RangeMeasurement(alt.t_s, float("nan"), lo, hi, 0, False, reason)
    q = int(np.clip(round(100 * alt.quality), 1, 100))
    return RangeMeasurement(alt.t_s, float(alt.range_m), lo, hi, q, True, "", float(alt.sigma_m**2))
