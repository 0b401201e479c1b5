"""Error-state EKF in NED for the embedded autopilot: IMU prediction, radar flow, range, baro, mag.

Nominal state: position ``p_N`` [m], velocity ``v_N`` [m/s], attitude ``q_NB`` (body FRD -> NED,
scipy order **x, y, z, w**), gyro bias ``b_g`` [rad/s] and accelerometer bias ``b_a`` [m/s^2].
Error state (15): ``dx = (dp_N, dv_N, dtheta_B, db_g, db_a)`` with the attitude error a small
rotation in body axes, ``R_NB = R_hat Exp(dtheta)`` (Sola, *Quaternion kinematics for the
error-state Kalman filter*, 2017, sec. 7 "local" errors).

Prediction with the IMU (250 Hz), ``omega = omega_m - b_g``, ``f = f_m - b_a``:

.. math::

    q \\leftarrow q \\otimes \\mathrm{Exp}(\\omega\\,\\Delta t), \\quad
    v \\leftarrow v + (R f + g_N)\\Delta t, \\quad
    p \\leftarrow p + v\\,\\Delta t + \\tfrac12 (R f + g_N)\\Delta t^2

    \\dot{\\delta v} = -R[f]_\\times \\delta\\theta - R\\,\\delta b_a - R n_a, \\qquad
    \\dot{\\delta\\theta} = -[\\omega]_\\times\\delta\\theta - \\delta b_g - n_g,

discretised as ``Phi = I + F dt``, ``Q = diag(0, N_a^2, N_g^2, K_g^2, K_a^2) dt``.

Observations (ekf2 in spirit, ``EKF2_OF_*``, ``EKF2_RNG_*``, ``EKF2_BARO_*``):

* **flow** -> body-frame horizontal velocity. For the downward flow sensor at distance ``d``
  along its axis (PX4 v1.15 signs) ``integrated_x = int(p - v_y/d)``, ``integrated_y =
  int(q + v_x/d)``; removing the gyro integrals over the interval ``T`` gives
  ``v_x = d (integrated_y - integrated_ygyro) / T``, ``v_y = -d (integrated_x - integrated_xgyro) / T``,
  observed as ``h(x) = (R^T v_N)_{xy}`` with ``H_v = R^T_{xy}``, ``H_theta = [v_B]_x{xy}``.
  The distance is the measurement's ``distance_m``, or the state's ``-p_z / R_33`` when NaN.
  Noise: ``sigma_v = d sigma_flow(quality)`` (``sigma_flow`` from ``flow_noise_max`` at
  ``flow_quality_min`` to ``flow_noise_min`` at 255, as EKF2_OF_N_MIN/MAX), plus a relative
  distance error.
* **radar velocity** -> the velocity of the radar's mount in the radar frame (the ego-velocity
  solver's 3-D fit, no range and no level platform needed):

  .. math::

      h(x) = R_{BR}^T \\left(R_{NB}^T v_N + \\omega_B \\times l_{BR}\\right), \\quad
      \\omega_B = \\omega_m - b_g,

  ``H_v = R_BR^T R^T``, ``H_theta = R_BR^T [v_B]_x``, ``H_bg = R_BR^T [l_BR]_x`` (``R_BR`` radar ->
  body, ``l_BR`` the radar's origin in the body, ``radar_q_BR_xyzw`` / ``radar_pos_B_m``).
  Noise: the solver's covariance plus ``radar_velocity_noise_m_s^2 I`` (what the fit's residuals
  do not see: the scan's exposure, its time stamp). A scan the chi-square gate rejects (3 degrees of
  freedom) is counted, never a reset: the radar is the filter's only velocity aid, and resetting to
  a scan the filter disbelieves would hand it the outlier the gate is there to stop.
* **range** -> height above the (flat) ground ``h = d R_33`` (tilt-corrected), ``h(x) = -p_z``.
* **baro** -> ``alt_baro - offset = -p_z``; the offset is set at the first sample and then
  follows the range-aided height with a time constant ``baro_offset_tau_s`` (a terrain/baro
  offset without its own state).
* **mag** -> heading: ``psi_m = atan2((R m_B)_y, (R m_B)_x) - declination`` is the yaw error,
  ``H_theta = R_{3,:}`` (rotation about the NED down axis).

Every update is gated by its normalised innovation squared against the chi-square quantile of
its degrees of freedom (``*_gate_probability``) and uses the Joseph form.

Sensor delays: the nominal states of the last ``history_s`` seconds are kept in a ring buffer
(one per IMU step). A measurement stamped ``t_m`` is predicted from the buffered state nearest
``t_m`` (innovation and Jacobian at the measurement time), the correction is applied to the
current state *and to every buffered state* (so a later delayed measurement does not count the
same error twice), and the current covariance is used. This is the cheap "delayed-state
innovation" scheme: it neglects the correlation between the error at ``t_m`` and now (a few tens
of ms of IMU integration), which ekf2 avoids by running the whole filter on a delayed horizon.

Alignment: the mean specific force over the first ``align_samples`` IMU samples (or, with
``align_duration_s`` > 0, over that much IMU time, the rig held still) gives roll and pitch
(``roll = atan2(-f_y, -f_z)``, ``pitch = atan2(f_x, hypot(f_y, f_z))``, any tilt, not assumed
level); with ``align_gyro_bias`` the mean rate over the same samples is the initial gyro bias.

Resets (as ekf2): when flow fusion starts (first measurement, or after ``flow_timeout_s`` without
a fused flow, or after ``flow_reset_after_rejects_s`` of continuous gate rejections) the
horizontal velocity is reset to the measurement; likewise the height to the range measurement.
While ``landed`` is set, a zero-velocity and a resting-height pseudo-measurement are fused at
10 Hz (ekf2's on-ground "fake" fusion) and missing flow/range do not make the filter unhealthy.

Health: aligned, finite, horizontal velocity standard deviation below
``max_velocity_std_m_s``, and flow and range fused within their timeouts (or landed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import Enum

import numpy as np
from scipy.stats import chi2

from harness.world.frames import quat_mul_xyzw
from uavsar.measurements import FlowMeasurement, RadarVelocityMeasurement, RangeMeasurement

__all__ = [
    "EkfError",
    "EkfParams",
    "FusionStatus",
    "FusionResult",
    "EkfState",
    "Ekf",
    "quat_multiply",
    "quat_exp",
    "quat_to_R",
    "euler_from_R",
    "radar_velocity_noise_m2_s2",
    "GRAVITY_M_S2",
]

GRAVITY_M_S2 = 9.80665
"""Standard gravity [m/s^2] (the same ``g0`` as :mod:`harness.world.vehicle`)."""
_GRAVITY_N = np.array([0.0, 0.0, GRAVITY_M_S2])

N_ERR = 15
_P, _V, _TH, _BG, _BA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
_DIAG = np.diag_indices(N_ERR)
_PV_DIAG = (np.arange(0, 3), np.arange(3, 6))      # d p / d v: I dt
_THBG_DIAG = (np.arange(6, 9), np.arange(9, 12))   # d theta / d b_g: -I dt
_I3 = np.eye(3)


class EkfError(ValueError):
    """Bad EKF parameters or inputs."""


# ----------------------------------------------------------------------------- quaternion helpers
def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a (x) b`` of quaternions in scipy order **x, y, z, w**, shapes (..., 4)."""
    if np.ndim(a) == 1 and np.ndim(b) == 1:
        return quat_mul_xyzw(a, b)
    ax, ay, az, aw = np.moveaxis(np.asarray(a, float), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


def quat_exp(theta: np.ndarray) -> np.ndarray:
    """Rotation vector (..., 3) [rad] to a unit quaternion (..., 4), **x, y, z, w**:
    ``Exp(theta) = (sin(|theta|/2) theta/|theta|, cos(|theta|/2))``."""
    th = np.asarray(theta, float)
    if th.shape == (3,):  # the per-IMU-sample case, in scalars (a fifth of the array path's time)
        x, y, z = th.tolist()
        a1 = math.sqrt(x * x + y * y + z * z)
        k1 = math.sin(0.5 * a1) / a1 if a1 > 1e-8 else 0.5 - a1 * a1 / 48.0
        return np.array([k1 * x, k1 * y, k1 * z, math.cos(0.5 * a1)])
    a = np.linalg.norm(th, axis=-1, keepdims=True)
    half = 0.5 * a
    # sin(a/2)/a -> 1/2 - a^2/48 for small angles
    k = np.where(a > 1e-8, np.sin(half) / np.where(a > 1e-8, a, 1.0), 0.5 - a * a / 48.0)
    return np.concatenate([k * th, np.cos(half)], axis=-1)


def quat_to_R(q: np.ndarray) -> np.ndarray:
    """Unit quaternion **x, y, z, w** (4,) to the rotation matrix (3, 3)."""
    x, y, z, w = np.asarray(q, float).tolist()
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def euler_from_R(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (ZYX, NED/FRD) [rad] of ``R_NB`` (3, 3)."""
    return np.array([
        math.atan2(R[2, 1], R[2, 2]),
        -math.asin(max(-1.0, min(1.0, R[2, 0]))),
        math.atan2(R[1, 0], R[0, 0]),
    ])


def _quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ])


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = np.asarray(v, float).tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------- parameters
def radar_extrinsics(p_BR_B, R_BR) -> dict[str, tuple[float, ...]]:
    """``EkfParams`` fields of a radar mount: ``radar_pos_B_m`` (its origin in the body) and
    ``radar_q_BR_xyzw`` (radar axes -> body, unit quaternion x, y, z, w) from ``p_BR_B`` (3,) and
    ``R_BR`` (3, 3)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(R_BR, float)).as_quat()
    return {"radar_pos_B_m": tuple(float(x) for x in np.asarray(p_BR_B, float).reshape(3)),
            "radar_q_BR_xyzw": tuple(float(x) for x in q / np.linalg.norm(q))}


def radar_velocity_noise_m2_s2(cov_R_m2_s2: np.ndarray, v_R_m_s: np.ndarray, noise_m_s: float,
                               noise_rel: float) -> np.ndarray:
    """The radar-velocity update's noise (3, 3) [m^2/s^2], radar frame: the solver's covariance
    (symmetrised) plus ``(noise_m_s^2 + (noise_rel |v_R|)^2) I`` (``EkfParams.radar_velocity_noise_m_s``,
    ``radar_velocity_noise_rel``). The PX4 replay sends ekf2 the same noise, so both EKFs weigh a
    scan alike."""
    C = np.asarray(cov_R_m2_s2, float)
    z = np.asarray(v_R_m_s, float).reshape(-1)
    return 0.5 * (C + C.T) + np.eye(3) * (noise_m_s**2 + (noise_rel * float(z @ z) ** 0.5) ** 2)


@dataclass(frozen=True)
class EkfParams:
    """EKF tuning; names follow ekf2's parameters where one exists.

    Attributes
    ----------
    gyro_noise_rad_s_rt_hz, accel_noise_m_s2_rt_hz : float
        Process noise densities of the IMU (EKF2_GYR_NOISE, EKF2_ACC_NOISE as densities).
    gyro_bias_rw_rad_s2_rt_hz, accel_bias_rw_m_s3_rt_hz : float
        Bias random walks (EKF2_GYR_B_NOISE, EKF2_ACC_B_NOISE).
    flow_noise_min_rad_s, flow_noise_max_rad_s : float
        Flow-rate noise at quality 255 and at ``flow_quality_min`` (EKF2_OF_N_MIN, EKF2_OF_N_MAX).
    flow_quality_min : int
        Flow below this quality (0..255) is not fused (EKF2_OF_QMIN).
    flow_distance_rel_std : float
        Relative standard deviation of the flow's distance, added to the velocity noise.
    flow_time_offset_s : float
        Added to ``FlowMeasurement.t_s`` to get the time its velocity is valid at.
    range_noise_m, range_noise_rel : float
        Range noise ``sqrt(n^2 + (rel d)^2)`` when the measurement carries no covariance
        (EKF2_RNG_NOISE, EKF2_RNG_SFE).
    range_quality_min : int
        Range below this quality (0..100) is not fused (EKF2_RNG_QLTY_T-like).
    range_max_tilt_rad : float
        No range fusion above this tilt (the flat-ground model fails).
    baro_noise_m : float
        Barometric height noise (EKF2_BARO_NOISE).
    baro_offset_tau_s : float
        Time constant of the baro offset following the range-aided height.
    mag_heading_noise_rad, mag_declination_rad : float
        Heading noise (EKF2_HEAD_NOISE) and magnetic declination.
    *_gate_probability : float
        Chi-square gate: an innovation with NIS above the quantile of this probability is
        rejected (0.9973 ~ a 3-sigma gate for one degree of freedom).
    flow_timeout_s, range_timeout_s : float
        Without a fused flow / range for this long the filter is unhealthy and the next
        measurement resets velocity / height.
    flow_reset_after_rejects_s, range_reset_after_rejects_s : float
        Continuous gate rejections for this long reset to the measurement (EKF2 resets).
    max_velocity_std_m_s : float
        Unhealthy above this horizontal velocity standard deviation.
    history_s : float
        Length of the state history used for delayed measurements.
    align_samples : int
        IMU samples averaged for the initial tilt (the vehicle must be still).
    landed_height_m : float
        CG height at rest on the ground, the pseudo-measurement while landed.
    range_pos_B_m : tuple
        Range finder position relative to the CG, body FRD [m] (EKF2_RNG_POS_*).
    init_*_std : float
        Initial standard deviations.
    radar_pos_B_m, radar_q_BR_xyzw : tuple
        The velocity radar's origin in the body (FRD) [m] and its rotation radar -> body
        (x, y, z, w): the field map's ``l_b_r_*`` / ``q_b_r_*`` in body FRD.
    radar_velocity_noise_m_s, radar_velocity_noise_rel : float
        ``radar_velocity_noise_m_s^2 + (radar_velocity_noise_rel |z|)^2`` is added, per radar axis, to
        the solver's covariance: what a scan's own residuals cannot see (the velocity changing over
        the exposure, the time stamp's error; and, growing with the speed, the extrinsic rotation's
        error and the Doppler scale).
    radar_velocity_time_offset_s : float
        Added to ``RadarVelocityMeasurement.t_s`` to get the time its velocity is valid at.
    radar_velocity_timeout_s : float
        Without a fused radar velocity for this long the radar aiding is lost (health).
    align_duration_s : float
        > 0: align over this much IMU time (the first still second) instead of ``align_samples``.
    align_gyro_bias : bool
        Take the mean rate over the alignment samples as the initial gyro bias.
    """

    gyro_noise_rad_s_rt_hz: float = 1.5e-3
    accel_noise_m_s2_rt_hz: float = 2.5e-2
    gyro_bias_rw_rad_s2_rt_hz: float = 1.0e-4
    accel_bias_rw_m_s3_rt_hz: float = 3.0e-3
    flow_noise_min_rad_s: float = 0.02
    flow_noise_max_rad_s: float = 0.10
    flow_quality_min: int = 1
    flow_distance_rel_std: float = 0.03
    flow_time_offset_s: float = 0.0
    range_noise_m: float = 0.03
    range_noise_rel: float = 0.01
    range_quality_min: int = 1
    range_max_tilt_rad: float = 0.6
    range_pos_B_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Range finder position relative to the CG, body FRD (as ekf2's EKF2_RNG_POS_X/Y/Z)."""
    baro_noise_m: float = 0.5
    baro_offset_tau_s: float = 10.0
    mag_heading_noise_rad: float = 0.05
    mag_declination_rad: float = 0.0
    flow_gate_probability: float = 0.9999
    range_gate_probability: float = 0.9999
    baro_gate_probability: float = 0.9999
    mag_gate_probability: float = 0.9999
    flow_timeout_s: float = 1.5
    range_timeout_s: float = 1.5
    flow_reset_after_rejects_s: float = 2.0
    range_reset_after_rejects_s: float = 2.0
    max_velocity_std_m_s: float = 0.5
    history_s: float = 0.5
    align_samples: int = 25
    landed_height_m: float = 0.1175
    init_position_std_m: float = 0.01
    init_velocity_std_m_s: float = 0.05
    init_tilt_std_rad: float = 0.03
    init_yaw_std_rad: float = 0.2
    init_gyro_bias_std_rad_s: float = 0.005
    init_accel_bias_std_m_s2: float = 0.05
    radar_pos_B_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radar_q_BR_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    radar_velocity_noise_m_s: float = 0.02
    radar_velocity_noise_rel: float = 0.0
    radar_velocity_gate_probability: float = 0.9999
    radar_velocity_time_offset_s: float = 0.0
    radar_velocity_timeout_s: float = 1.5
    align_duration_s: float = 0.0
    align_gyro_bias: bool = False

    def __post_init__(self) -> None:
        for name, n in (("range_pos_B_m", 3), ("radar_pos_B_m", 3), ("radar_q_BR_xyzw", 4)):
            pos = getattr(self, name)
            if len(pos) != n or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in pos):
                raise EkfError(f"EkfParams.{name} must be {n} finite numbers, got {pos!r}")
        if abs(math.sqrt(sum(x * x for x in self.radar_q_BR_xyzw)) - 1.0) > 1e-6:
            raise EkfError(f"EkfParams.radar_q_BR_xyzw must be a unit quaternion, got {self.radar_q_BR_xyzw!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("range_pos_B_m", "radar_pos_B_m", "radar_q_BR_xyzw"):
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise EkfError(f"EkfParams.{f.name} must be a finite number, got {v!r}")
            if f.name.endswith("_probability"):
                if not 0.5 < v < 1.0:
                    raise EkfError(f"EkfParams.{f.name} must be in (0.5, 1), got {v}")
            elif f.name not in ("mag_declination_rad", "flow_time_offset_s", "radar_velocity_time_offset_s") and v < 0:
                raise EkfError(f"EkfParams.{f.name} must be >= 0, got {v}")
        if not 0 <= self.flow_quality_min <= 255:
            raise EkfError(f"EkfParams.flow_quality_min must be in 0..255, got {self.flow_quality_min}")
        if not 0 <= self.range_quality_min <= 100:
            raise EkfError(f"EkfParams.range_quality_min must be in 0..100, got {self.range_quality_min}")
        if self.flow_noise_max_rad_s < self.flow_noise_min_rad_s:
            raise EkfError("EkfParams.flow_noise_max_rad_s must be >= flow_noise_min_rad_s")
        if self.align_samples < 1 or self.history_s <= 0:
            raise EkfError("EkfParams.align_samples must be >= 1 and history_s > 0")


class FusionStatus(str, Enum):
    """Outcome of one measurement update."""

    FUSED = "fused"
    RESET = "reset"
    REJECTED_GATE = "rejected_gate"
    LOW_QUALITY = "low_quality"
    INVALID = "invalid"
    OUT_OF_RANGE = "out_of_range"
    TOO_OLD = "too_old"
    NOT_ALIGNED = "not_aligned"
    INITIALISED = "initialised"
    """The first radar velocity after alignment set the velocity state (not a reset: nothing was
    estimated yet)."""


@dataclass(frozen=True)
class FusionResult:
    """One update: status, innovation, its covariance and the test ratio ``NIS / gate``."""

    sensor: str
    t_s: float
    status: FusionStatus
    innovation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    innovation_var: np.ndarray = field(default_factory=lambda: np.zeros(0))
    test_ratio: float = float("nan")
    nis: float = float("nan")
    """Normalised innovation squared ``y^T S^-1 y`` (``test_ratio`` times the gate)."""

    @property
    def accepted(self) -> bool:
        return self.status in (FusionStatus.FUSED, FusionStatus.RESET)


@dataclass(frozen=True)
class EkfState:
    """Snapshot of the filter (arrays are copies).

    ``P`` is the 15 x 15 error covariance, order ``(dp_N, dv_N, dtheta_B, db_g, db_a)``.
    """

    t_s: float
    p_N: np.ndarray
    v_N: np.ndarray
    q_NB: np.ndarray
    gyro_bias_B_rad_s: np.ndarray
    accel_bias_B_m_s2: np.ndarray
    P: np.ndarray
    aligned: bool
    healthy: bool
    flow_ok: bool
    range_ok: bool
    landed: bool
    reason: str = ""

    @property
    def R_NB(self) -> np.ndarray:
        return quat_to_R(self.q_NB)

    @property
    def euler_rad(self) -> np.ndarray:
        """Roll, pitch, yaw [rad]."""
        return euler_from_R(self.R_NB)

    @property
    def height_m(self) -> float:
        return -float(self.p_N[2])


# ----------------------------------------------------------------------------- filter
class Ekf:
    """The error-state EKF (see the module docstring). Not thread-safe: the autopilot locks it.

    Parameters
    ----------
    params : EkfParams
    p0_N : (3,) array
        Initial position [m] (the origin of the NED frame is on the ground below the start).
    """

    def __init__(self, params: EkfParams = EkfParams(), p0_N: np.ndarray | None = None) -> None:
        self.params = params
        self._p0 = np.zeros(3) if p0_N is None else np.asarray(p0_N, float).reshape(3).copy()
        if p0_N is None:
            self._p0[2] = -params.landed_height_m
        self._gate = {s: float(chi2.ppf(getattr(params, f"{s}_gate_probability"), d))
                      for s, d in (("flow", 2), ("range", 1), ("baro", 1), ("mag", 1), ("radar_velocity", 3))}
        self._R_BR = quat_to_R(np.asarray(params.radar_q_BR_xyzw, float))
        self._l_BR = np.asarray(params.radar_pos_B_m, float)
        n_hist = int(math.ceil(params.history_s * 250.0)) + 8
        self._h_t = np.full(n_hist, -np.inf)
        self._h_p = np.zeros((n_hist, 3))
        self._h_v = np.zeros((n_hist, 3))
        self._h_q = np.tile([0.0, 0.0, 0.0, 1.0], (n_hist, 1))
        self._h_w = np.zeros((n_hist, 3))  # raw gyro at each buffered state (the radar's lever arm)
        self._w_m = np.zeros(3)
        self._h_i = 0
        self._Phi = np.eye(N_ERR)  # the prediction's transition matrix, reused (see predict)
        self._psd: tuple[EkfParams, np.ndarray] | None = None
        self.reset()

    def _noise_psd(self) -> np.ndarray:
        """Process noise densities on the error-state diagonal (15,): 0 for position, then
        accelerometer, gyro, gyro-bias and accelerometer-bias random walks, squared."""
        p = self.params
        if self._psd is None or self._psd[0] is not p:  # params are replaced, never mutated
            self._psd = (p, np.repeat([0.0, p.accel_noise_m_s2_rt_hz**2, p.gyro_noise_rad_s_rt_hz**2,
                                       p.gyro_bias_rw_rad_s2_rt_hz**2, p.accel_bias_rw_m_s3_rt_hz**2], 3))
        return self._psd[1]

    # ---------------------------------------------------------------- set-up
    def reset(self) -> None:
        """Forget everything: wait for ``align_samples`` still IMU samples to align again."""
        p = self.params
        self.t_s = float("nan")
        self.p_N = self._p0.copy()
        self.v_N = np.zeros(3)
        self.q_NB = np.array([0.0, 0.0, 0.0, 1.0])
        self.b_g = np.zeros(3)
        self.b_a = np.zeros(3)
        self.P = np.diag(np.concatenate([
            np.full(3, p.init_position_std_m**2), np.full(3, p.init_velocity_std_m_s**2),
            [p.init_tilt_std_rad**2, p.init_tilt_std_rad**2, p.init_yaw_std_rad**2],
            np.full(3, p.init_gyro_bias_std_rad_s**2), np.full(3, p.init_accel_bias_std_m_s2**2),
        ]))
        self.aligned = False
        self.landed = True
        self._align_acc: list[np.ndarray] = []
        self._align_gyro: list[np.ndarray] = []
        self._t_align0: float | None = None
        self._t_rv = -np.inf  # last fused radar velocity; -inf: the velocity is not initialised yet
        self._w_m = np.zeros(3)
        self._mag_B: np.ndarray | None = None
        self._baro_offset_m: float | None = None
        self._t_flow = -np.inf
        self._t_range = -np.inf
        self._t_flow_reject_start: float | None = None
        self._t_range_reject_start: float | None = None
        self._t_last_pseudo = -np.inf
        self._h_t[:] = -np.inf
        self.last: dict[str, FusionResult] = {}

    def set_landed(self, landed: bool) -> None:
        """Tell the filter the vehicle rests on the ground (the commander's land detector)."""
        self.landed = bool(landed)

    # ---------------------------------------------------------------- prediction
    def predict(self, t_s: float, gyro_B_rad_s: np.ndarray, accel_B_m_s2: np.ndarray) -> None:
        """One IMU step: propagate the nominal state and the covariance to ``t_s``.

        Parameters
        ----------
        t_s : float
            IMU sample time [s]; the step is ``t_s - t_prev`` (skipped if not positive).
        gyro_B_rad_s : (3,) array
            Body rates, FRD [rad/s].
        accel_B_m_s2 : (3,) array
            Specific force, FRD [m/s^2] (``(0, 0, -g)`` at rest).
        """
        w_m = np.asarray(gyro_B_rad_s, float).reshape(3)
        f_m = np.asarray(accel_B_m_s2, float).reshape(3)
        if not (np.all(np.isfinite(w_m)) and np.all(np.isfinite(f_m)) and math.isfinite(t_s)):
            raise EkfError(f"IMU sample at t={t_s} is not finite: gyro {w_m}, accel {f_m}")
        if not self.aligned:
            self._align(t_s, w_m, f_m)
            return
        dt = t_s - self.t_s
        if dt <= 0:
            return
        if dt > 0.05:
            dt = 0.05  # a gap in IMU data: integrate no more than 50 ms blindly
        w = w_m - self.b_g
        f = f_m - self.b_a
        R = quat_to_R(self.q_NB)
        a_N = R @ f + _GRAVITY_N
        self.p_N = self.p_N + self.v_N * dt + 0.5 * a_N * dt * dt
        self.v_N = self.v_N + a_N * dt
        q = quat_mul_xyzw(self.q_NB, quat_exp(w * dt))
        self.q_NB = q / math.sqrt(float(q @ q))
        # Phi = I + F dt: the constant blocks stay in one preallocated matrix, the rest is written over
        Phi = self._Phi
        Phi[_PV_DIAG] = dt
        Phi[_V, _TH] = -R @ _skew(f) * dt
        Phi[_V, _BA] = -R * dt
        Phi[_TH, _TH] = _I3 - _skew(w) * dt
        Phi[_THBG_DIAG] = -dt
        P = Phi @ self.P @ Phi.T
        P[_DIAG] += self._noise_psd() * dt
        self.P = 0.5 * (P + P.T)
        self.t_s = float(t_s)
        self._w_m = w_m
        self._push_history()
        if self.landed and self.t_s - self._t_last_pseudo >= 0.1:
            self._t_last_pseudo = self.t_s
            self._fuse_landed()

    def _align(self, t_s: float, w_m: np.ndarray, f_m: np.ndarray) -> None:
        p = self.params
        self._align_acc.append(f_m)
        self._align_gyro.append(w_m)
        self.t_s = float(t_s)
        self._w_m = w_m
        if self._t_align0 is None:
            self._t_align0 = float(t_s)
        if p.align_duration_s > 0:
            if t_s - self._t_align0 < p.align_duration_s:
                return
        elif len(self._align_acc) < p.align_samples:
            return
        f = np.mean(self._align_acc, axis=0)
        if p.align_gyro_bias:
            self.b_g = np.mean(self._align_gyro, axis=0)
        roll = math.atan2(-f[1], -f[2])
        pitch = math.atan2(f[0], math.hypot(f[1], f[2]))
        yaw = 0.0
        q = _quat_from_euler(roll, pitch, 0.0)
        if self._mag_B is not None:
            m_N = quat_to_R(q) @ self._mag_B
            yaw = self.params.mag_declination_rad - math.atan2(m_N[1], m_N[0])
        self.q_NB = _quat_from_euler(roll, pitch, yaw)
        self.aligned = True
        self._push_history()

    def _push_history(self) -> None:
        i = self._h_i
        self._h_t[i] = self.t_s
        self._h_p[i] = self.p_N
        self._h_v[i] = self.v_N
        self._h_q[i] = self.q_NB
        self._h_w[i] = self._w_m
        self._h_i = (i + 1) % self._h_t.shape[0]

    def _state_at(self, t_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Buffered nominal ``(p, v, q)`` nearest ``t_m``; None if older than the history."""
        k = self._history_index(t_m)
        if k is None:
            return None
        if k < 0:
            return self.p_N, self.v_N, self.q_NB
        return self._h_p[k], self._h_v[k], self._h_q[k]

    def _history_index(self, t_m: float) -> int | None:
        """Index of the buffered state nearest ``t_m``, -1 for the current state, None if too old."""
        if t_m >= self.t_s:
            return -1
        valid = np.isfinite(self._h_t)
        if not np.any(valid) or t_m < np.min(self._h_t[valid]) - 0.01:
            return None
        return int(np.argmin(np.where(valid, np.abs(self._h_t - t_m), np.inf)))

    # ---------------------------------------------------------------- update core
    def _update(self, y: np.ndarray, H: np.ndarray, Rm: np.ndarray, gate: float) -> tuple[bool, np.ndarray, float]:
        PHt = self.P @ H.T
        S = H @ PHt + Rm
        S_inv = np.linalg.inv(S)
        nis = float(y @ S_inv @ y)
        ratio = nis / gate
        if not math.isfinite(ratio) or ratio > 1.0:
            return False, np.diag(S).copy(), ratio
        K = PHt @ S_inv
        dx = K @ y
        IKH = np.eye(N_ERR) - K @ H
        P = IKH @ self.P @ IKH.T + K @ Rm @ K.T
        self.P = 0.5 * (P + P.T)
        self._inject(dx)
        return True, np.diag(S).copy(), ratio

    def _inject(self, dx: np.ndarray) -> None:
        dq = quat_exp(dx[_TH])
        self.p_N = self.p_N + dx[_P]
        self.v_N = self.v_N + dx[_V]
        q = quat_multiply(self.q_NB, dq)
        self.q_NB = q / np.linalg.norm(q)
        self.b_g = self.b_g + dx[_BG]
        self.b_a = self.b_a + dx[_BA]
        # the same correction on the buffered states (vectorised over the history)
        self._h_p += dx[_P]
        self._h_v += dx[_V]
        hq = quat_multiply(self._h_q, dq[None, :])
        self._h_q = hq / np.linalg.norm(hq, axis=1, keepdims=True)

    def _result(self, sensor: str, t: float, status: FusionStatus, y=None, s=None, ratio=float("nan")) -> FusionResult:
        gate = self._gate.get(sensor, float("nan"))
        r = FusionResult(sensor, float(t), status,
                         np.zeros(0) if y is None else np.asarray(y, float),
                         np.zeros(0) if s is None else np.asarray(s, float), float(ratio), float(ratio) * gate)
        self.last[sensor] = r
        return r

    def _fuse_landed(self) -> None:
        """Zero velocity and, without a recent range, the resting height (on-ground fusion)."""
        H = np.zeros((3, N_ERR))
        H[:, _V] = np.eye(3)
        self._update(-self.v_N, H, np.eye(3) * 0.05**2, 1e9)
        if self.t_s - self._t_range > self.params.range_timeout_s:
            H = np.zeros((1, N_ERR))
            H[0, 2] = 1.0
            self._update(np.array([-self.params.landed_height_m - self.p_N[2]]), H, np.eye(1) * 0.05**2, 1e9)

    # ---------------------------------------------------------------- measurements
    def fuse_flow(self, meas: FlowMeasurement) -> FusionResult:
        """Fuse a flow measurement as body-frame horizontal velocity at its time (see module doc)."""
        p = self.params
        t_m = float(meas.t_s) + p.flow_time_offset_s
        if not self.aligned:
            return self._result("flow", t_m, FusionStatus.NOT_ALIGNED)
        vals = (meas.integrated_x_rad, meas.integrated_y_rad, meas.integrated_xgyro_rad, meas.integrated_ygyro_rad)
        if not meas.valid or not all(math.isfinite(v) for v in vals) or not meas.integration_time_s > 0:
            return self._result("flow", t_m, FusionStatus.INVALID)
        if meas.quality < max(p.flow_quality_min, 1):
            return self._result("flow", t_m, FusionStatus.LOW_QUALITY)
        past = self._state_at(t_m)
        if past is None:
            return self._result("flow", t_m, FusionStatus.TOO_OLD)
        p_m, v_m, q_m = past
        R = quat_to_R(q_m)
        d = float(meas.distance_m)
        if not (math.isfinite(d) and d > 0.0):
            d = -p_m[2] / max(R[2, 2], 0.3)
            if d < 0.05:
                return self._result("flow", t_m, FusionStatus.OUT_OF_RANGE)
        T = float(meas.integration_time_s)
        z = np.array([d * (meas.integrated_y_rad - meas.integrated_ygyro_rad) / T,
                      -d * (meas.integrated_x_rad - meas.integrated_xgyro_rad) / T])
        qfrac = (meas.quality - p.flow_quality_min) / max(255 - p.flow_quality_min, 1)
        sig_rate = p.flow_noise_max_rad_s - (p.flow_noise_max_rad_s - p.flow_noise_min_rad_s) * min(max(qfrac, 0.0), 1.0)
        var = (d * sig_rate) ** 2 + (p.flow_distance_rel_std * z) ** 2
        v_B = R.T @ v_m
        y = z - v_B[:2]
        H = np.zeros((2, N_ERR))
        H[:, _V] = R.T[:2]
        H[:, _TH] = _skew(v_B)[:2]
        starting = (t_m - self._t_flow > p.flow_timeout_s)
        stuck = (self._t_flow_reject_start is not None and t_m - self._t_flow_reject_start > p.flow_reset_after_rejects_s)
        if starting or stuck:
            self._reset_horizontal_velocity(z, R, var)
            self._t_flow = t_m
            self._t_flow_reject_start = None
            return self._result("flow", t_m, FusionStatus.RESET, y, var)
        ok, s, ratio = self._update(y, H, np.diag(var), self._gate["flow"])
        if ok:
            self._t_flow = t_m
            self._t_flow_reject_start = None
            return self._result("flow", t_m, FusionStatus.FUSED, y, s, ratio)
        if self._t_flow_reject_start is None:
            self._t_flow_reject_start = t_m
        return self._result("flow", t_m, FusionStatus.REJECTED_GATE, y, s, ratio)

    def fuse_radar_velocity(self, meas: RadarVelocityMeasurement) -> FusionResult:
        """Fuse the radar's 3-D ego-velocity (radar frame) at its time (see the module doc).

        A gated scan is ``REJECTED_GATE`` and counted by the caller; nothing resets on it. The first
        valid scan after alignment initialises the velocity (``INITIALISED``).
        """
        p = self.params
        sensor = "radar_velocity"
        t_m = float(meas.t_s) + p.radar_velocity_time_offset_s
        if not self.aligned:
            return self._result(sensor, t_m, FusionStatus.NOT_ALIGNED)
        z = np.asarray(meas.v_R_m_s, float).reshape(-1)
        C = np.asarray(meas.covariance_m2_s2, float)
        if (not meas.valid or z.shape != (3,) or C.shape != (3, 3) or not np.all(np.isfinite(z))
                or not np.all(np.isfinite(C)) or not math.isfinite(t_m)):
            return self._result(sensor, t_m, FusionStatus.INVALID)
        k = self._history_index(t_m)
        if k is None:
            return self._result(sensor, t_m, FusionStatus.TOO_OLD)
        if k < 0:
            v_m, q_m, w_m = self.v_N, self.q_NB, self._w_m
        else:
            v_m, q_m, w_m = self._h_v[k], self._h_q[k], self._h_w[k]
        R = quat_to_R(q_m)
        R_RB = self._R_BR.T
        v_B = R.T @ v_m
        w = w_m - self.b_g
        y = z - R_RB @ (v_B + np.cross(w, self._l_BR))
        H = np.zeros((3, N_ERR))
        H[:, _V] = R_RB @ R.T
        H[:, _TH] = R_RB @ _skew(v_B)
        H[:, _BG] = R_RB @ _skew(self._l_BR)
        Rm = radar_velocity_noise_m2_s2(C, z, p.radar_velocity_noise_m_s, p.radar_velocity_noise_rel)
        if not math.isfinite(self._t_rv):
            # the first scan sets the velocity (the rig may be moving when the filter starts)
            R_NR = R @ self._R_BR
            dv = R_NR @ z - R @ np.cross(w, self._l_BR) - v_m
            self.v_N = self.v_N + dv
            self._h_v += dv
            self.P[_V, :] = 0.0
            self.P[:, _V] = 0.0
            self.P[_V, _V] = R_NR @ Rm @ R_NR.T
            self._t_rv = t_m
            return self._result(sensor, t_m, FusionStatus.INITIALISED, y, np.diag(Rm))
        ok, s, ratio = self._update(y, H, Rm, self._gate[sensor])
        if ok:
            self._t_rv = t_m
            return self._result(sensor, t_m, FusionStatus.FUSED, y, s, ratio)
        return self._result(sensor, t_m, FusionStatus.REJECTED_GATE, y, s, ratio)

    def _reset_horizontal_velocity(self, v_B_xy: np.ndarray, R: np.ndarray, var_xy: np.ndarray) -> None:
        """Set the horizontal velocity from a body-frame measurement (vertical kept)."""
        v_B = R.T @ self.v_N
        v_B[:2] = v_B_xy
        v_new = R @ v_B
        dv = np.zeros(3)
        dv[:2] = v_new[:2] - self.v_N[:2]
        self.v_N = self.v_N + dv
        self._h_v += dv
        self.P[_V, :] = 0.0
        self.P[:, _V] = 0.0
        self.P[3:6, 3:6] = np.diag([max(var_xy.max(), 0.01**2)] * 2 + [max(self.P[5, 5], 0.01)])

    def fuse_range(self, meas: RangeMeasurement) -> FusionResult:
        """Fuse a downward range as height above flat ground, ``h = d R_33``."""
        p = self.params
        t_m = float(meas.t_s)
        if not self.aligned:
            return self._result("range", t_m, FusionStatus.NOT_ALIGNED)
        d = float(meas.distance_m)
        if not meas.valid or not math.isfinite(d):
            return self._result("range", t_m, FusionStatus.INVALID)
        if meas.quality < max(p.range_quality_min, 1):
            return self._result("range", t_m, FusionStatus.LOW_QUALITY)
        if (math.isfinite(meas.min_distance_m) and d < meas.min_distance_m) or (
                math.isfinite(meas.max_distance_m) and meas.max_distance_m > 0 and d > meas.max_distance_m):
            return self._result("range", t_m, FusionStatus.OUT_OF_RANGE)
        past = self._state_at(t_m)
        if past is None:
            return self._result("range", t_m, FusionStatus.TOO_OLD)
        p_m, _, q_m = past
        R33 = quat_to_R(q_m)[2, 2]
        if R33 < math.cos(p.range_max_tilt_rad):
            return self._result("range", t_m, FusionStatus.OUT_OF_RANGE)
        # sensor height d R33 above flat ground; the CG sits (R_NB p_rng)_z above the sensor
        h = d * R33 + float(quat_to_R(q_m)[2] @ np.asarray(p.range_pos_B_m, float))
        var = float(meas.covariance_m2) if math.isfinite(meas.covariance_m2) and meas.covariance_m2 > 0 else (
            p.range_noise_m**2 + (p.range_noise_rel * d) ** 2)
        y = np.array([h + p_m[2]])
        H = np.zeros((1, N_ERR))
        H[0, 2] = -1.0
        starting = t_m - self._t_range > p.range_timeout_s
        stuck = (self._t_range_reject_start is not None and t_m - self._t_range_reject_start > p.range_reset_after_rejects_s)
        if starting or stuck:
            dz = -h - p_m[2]
            self.p_N[2] += dz
            self._h_p[:, 2] += dz
            self.P[2, :] = 0.0
            self.P[:, 2] = 0.0
            self.P[2, 2] = var
            self._t_range = t_m
            self._t_range_reject_start = None
            return self._result("range", t_m, FusionStatus.RESET, y, [var])
        ok, s, ratio = self._update(y, H, np.array([[var]]), self._gate["range"])
        if ok:
            self._t_range = t_m
            self._t_range_reject_start = None
            return self._result("range", t_m, FusionStatus.FUSED, y, s, ratio)
        if self._t_range_reject_start is None:
            self._t_range_reject_start = t_m
        return self._result("range", t_m, FusionStatus.REJECTED_GATE, y, s, ratio)

    def fuse_baro(self, t_s: float, pressure_altitude_m: float) -> FusionResult:
        """Fuse a barometric altitude [m] (any datum: the offset is estimated)."""
        p = self.params
        a = float(pressure_altitude_m)
        if not self.aligned:
            return self._result("baro", t_s, FusionStatus.NOT_ALIGNED)
        if not math.isfinite(a):
            return self._result("baro", t_s, FusionStatus.INVALID)
        h_est = -self.p_N[2]
        if self._baro_offset_m is None:
            self._baro_offset_m = a - h_est
            self._t_baro = float(t_s)
            return self._result("baro", t_s, FusionStatus.RESET)
        dt = max(0.0, float(t_s) - self._t_baro)
        self._t_baro = float(t_s)
        range_aided = self.t_s - self._t_range < p.range_timeout_s or self.landed
        if range_aided:
            k = min(1.0, dt / p.baro_offset_tau_s) if p.baro_offset_tau_s > 0 else 1.0
            self._baro_offset_m += k * (a - self._baro_offset_m - h_est)
        y = np.array([a - self._baro_offset_m - h_est])
        H = np.zeros((1, N_ERR))
        H[0, 2] = -1.0
        ok, s, ratio = self._update(y, H, np.array([[p.baro_noise_m**2]]), self._gate["baro"])
        return self._result("baro", t_s, FusionStatus.FUSED if ok else FusionStatus.REJECTED_GATE, y, s, ratio)

    def fuse_mag(self, t_s: float, mag_B_gauss: np.ndarray) -> FusionResult:
        """Fuse the magnetometer as a heading (yaw) observation; before alignment, keep it for yaw."""
        m = np.asarray(mag_B_gauss, float).reshape(3)
        if not np.all(np.isfinite(m)) or np.linalg.norm(m) < 1e-6:
            return self._result("mag", t_s, FusionStatus.INVALID)
        if not self.aligned:
            self._mag_B = m
            return self._result("mag", t_s, FusionStatus.NOT_ALIGNED)
        R = quat_to_R(self.q_NB)
        m_N = R @ m
        if math.hypot(m_N[0], m_N[1]) < 0.05 * np.linalg.norm(m):
            return self._result("mag", t_s, FusionStatus.INVALID)
        y = np.array([_wrap_pi(self.params.mag_declination_rad - math.atan2(m_N[1], m_N[0]))])
        H = np.zeros((1, N_ERR))
        H[0, _TH] = R[2, :]
        ok, s, ratio = self._update(y, H, np.array([[self.params.mag_heading_noise_rad**2]]), self._gate["mag"])
        return self._result("mag", t_s, FusionStatus.FUSED if ok else FusionStatus.REJECTED_GATE, y, s, ratio)

    # ---------------------------------------------------------------- output
    def health(self) -> tuple[bool, bool, bool, str]:
        """``(healthy, flow_ok, range_ok, reason)`` at the filter's time."""
        p = self.params
        if not self.aligned:
            return False, False, False, "not aligned"
        flow_ok = self.t_s - self._t_flow <= p.flow_timeout_s
        if math.isfinite(self._t_rv):  # radar-velocity aiding: it stands in for flow as the velocity aid
            flow_ok = flow_ok or self.t_s - self._t_rv <= p.radar_velocity_timeout_s
        range_ok = self.t_s - self._t_range <= p.range_timeout_s
        if not (np.all(np.isfinite(self.P)) and np.all(np.isfinite(self.v_N)) and np.all(np.isfinite(self.p_N))):
            return False, flow_ok, range_ok, "not finite"
        v_std = math.sqrt(max(self.P[3, 3], self.P[4, 4]))
        if v_std > p.max_velocity_std_m_s:
            return False, flow_ok, range_ok, f"velocity std {v_std:.2f} m/s"
        if self.landed:
            return True, flow_ok, range_ok, ""
        reasons = [n for n, ok in (("flow timeout", flow_ok), ("range timeout", range_ok)) if not ok]
        return not reasons, flow_ok, range_ok, ", ".join(reasons)

    def snapshot(self) -> EkfState:
        """A frozen copy of the current estimate."""
        healthy, flow_ok, range_ok, reason = self.health()
        return EkfState(
            t_s=self.t_s, p_N=self.p_N.copy(), v_N=self.v_N.copy(), q_NB=self.q_NB.copy(),
            gyro_bias_B_rad_s=self.b_g.copy(), accel_bias_B_m_s2=self.b_a.copy(), P=self.P.copy(),
            aligned=self.aligned, healthy=healthy, flow_ok=flow_ok, range_ok=range_ok,
            landed=self.landed, reason=reason,
        )
