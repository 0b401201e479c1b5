"""Cascaded multicopter control: position -> velocity -> attitude -> rate -> mixer (PX4 quad X).

The structure is PX4's ``mc_pos_control`` / ``mc_att_control`` / ``mc_rate_control`` /
control allocation, written in physical units:

.. math::

    v_{sp} = K_p (p_{sp} - p) + v_{ff}, \\qquad
    a_{sp} = K_{pv} (v_{sp} - v) + K_{iv} \\textstyle\\int (v_{sp} - v) - K_{dv} \\dot v

    F_N = m (a_{sp} - g_N) \\;(\\text{tilt-limited}), \\qquad
    z_{B,sp} = -F_N / |F_N|, \\qquad T = -F_N \\cdot z_B

    \\omega_{sp} = 2 K_{att}\\, \\mathrm{sign}(q_{e,w})\\, q_{e,xyz}, \\quad q_e = q^{-1} \\otimes q_{sp}

    \\tau = J (K_{p\\omega} (\\omega_{sp} - \\omega) + K_{i\\omega} \\textstyle\\int\\!\\cdot\\, - K_{d\\omega} \\dot\\omega)
            + \\omega \\times J \\omega .

The mixer inverts the allocation of :class:`harness.world.vehicle.Vehicle` exactly: rotor ``i`` at
``(x_i, y_i)`` with spin ``s_i`` gives ``F = sum T_i``, ``tau_x = -sum y_i T_i``,
``tau_y = sum x_i T_i``, ``tau_z = sum s_i (k_Q / k_T) T_i``; the motor command is
``u_i = sqrt(T_i / (k_T omega_max^2))`` (thrust grows with the square of rotor speed, which grows
linearly with the command). The hover command ``sqrt(m g / T_max)`` (``VehicleParams.hover_throttle``)
follows from this; the velocity integrators start at zero, i.e. at hover thrust. On saturation
the yaw torque is given up first (as PX4's allocator), then the commands are clipped.

:class:`TrajectorySmoother` turns step setpoints into jerk-limited references (the issue's
finding: smooth reversals make the synthetic array's acceptance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from harness.autopilots.embedded.ekf import GRAVITY_M_S2, quat_multiply, quat_to_R
from harness.world.vehicle import VehicleParams

__all__ = ["ControlError", "ControlParams", "Setpoint", "Controller", "TrajectorySmoother", "attitude_from_thrust"]


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az = a.tolist()
    bx, by, bz = b.tolist()
    return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])


class ControlError(ValueError):
    """Bad controller parameters or inputs."""


@dataclass(frozen=True)
class ControlParams:
    """Gains and limits (PX4 names in brackets; acceleration-based gains as in PX4 >= 1.12).

    Attributes
    ----------
    pos_p_xy, pos_p_z : float
        Position gains [1/s] (MPC_XY_P, MPC_Z_P).
    vel_p_xy, vel_i_xy, vel_d_xy : float
        Horizontal velocity PID [1/s, 1/s^2, -] (MPC_XY_VEL_P_ACC, _I_ACC, _D_ACC).
    vel_p_z, vel_i_z, vel_d_z : float
        Vertical velocity PID (MPC_Z_VEL_P_ACC, _I_ACC, _D_ACC).
    max_vel_xy_m_s, max_climb_m_s, max_descent_m_s : float
        Velocity limits (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN).
    max_tilt_rad : float
        Tilt limit of the thrust vector (MPC_TILTMAX_AIR).
    att_p_rp, att_p_yaw : float
        Attitude gains [1/s] (MC_ROLL_P, MC_YAW_P).
    max_rate_rp_rad_s, max_rate_yaw_rad_s : float
        Rate limits (MC_ROLLRATE_MAX, MC_YAWRATE_MAX).
    rate_p_rp, rate_i_rp, rate_d_rp : float
        Roll/pitch rate PID on angular acceleration [1/s, 1/s^2, -].
    rate_p_yaw, rate_i_yaw : float
        Yaw rate PI.
    idle_throttle : float
        Motor command while armed on the ground (PWM spin-up, MPC_THR_MIN-like).
    min_thrust_fraction : float
        Lowest collective thrust in the air, a fraction of the maximum (MPC_THR_MIN).
    """

    pos_p_xy: float = 0.95
    pos_p_z: float = 1.0
    vel_p_xy: float = 1.8
    vel_i_xy: float = 0.4
    vel_d_xy: float = 0.2
    vel_p_z: float = 4.0
    vel_i_z: float = 2.0
    vel_d_z: float = 0.0
    max_vel_xy_m_s: float = 2.0
    max_climb_m_s: float = 1.0
    max_descent_m_s: float = 0.7
    max_tilt_rad: float = 0.45
    att_p_rp: float = 6.5
    att_p_yaw: float = 2.8
    max_rate_rp_rad_s: float = 3.8
    max_rate_yaw_rad_s: float = 1.5
    rate_p_rp: float = 18.0
    rate_i_rp: float = 8.0
    rate_d_rp: float = 0.4
    rate_p_yaw: float = 6.0
    rate_i_yaw: float = 2.0
    idle_throttle: float = 0.1
    min_thrust_fraction: float = 0.08

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ControlError(f"ControlParams.{f.name} must be a finite number >= 0, got {v!r}")
        if not 0 < self.max_tilt_rad < math.pi / 2:
            raise ControlError(f"ControlParams.max_tilt_rad must be in (0, pi/2), got {self.max_tilt_rad}")
        if not self.idle_throttle < 1 or not self.min_thrust_fraction < 1:
            raise ControlError("ControlParams.idle_throttle and min_thrust_fraction must be < 1")


@dataclass(frozen=True)
class Setpoint:
    """What the commander asks of the position controller (NaN = not controlled).

    ``p_N`` position [m]; ``v_N`` velocity (feed-forward when ``p_N`` is set) [m/s]; ``a_N``
    acceleration feed-forward [m/s^2]; ``yaw_rad`` heading or NaN (then ``yaw_rate_rad_s``,
    default 0, holds the current heading).
    """

    p_N: np.ndarray
    v_N: np.ndarray
    a_N: np.ndarray
    yaw_rad: float = float("nan")
    yaw_rate_rad_s: float = 0.0

    @staticmethod
    def make(p_N=None, v_N=None, a_N=None, yaw_rad: float = float("nan"), yaw_rate_rad_s: float = 0.0) -> "Setpoint":
        def arr(x):
            return np.full(3, np.nan) if x is None else np.asarray(x, float).reshape(3).copy()
        return Setpoint(arr(p_N), arr(v_N), arr(a_N), float(yaw_rad), float(yaw_rate_rad_s))


def attitude_from_thrust(F_N: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Rotation ``R_NB`` whose body ``-z`` is along ``F_N`` and whose heading is ``yaw_rad`` (PX4
    ``bodyzToAttitude``): ``z = -F/|F|``, ``x = y_C x z / |.|``, ``y = z x x`` with
    ``y_C = (-sin psi, cos psi, 0)``."""
    z = -F_N / max(np.linalg.norm(F_N), 1e-9)
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    x = _cross3(y_c, z)
    x /= max(np.linalg.norm(x), 1e-9)
    y = _cross3(z, x)
    return np.column_stack([x, y, z])


def _quat_from_R(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to quaternion **x, y, z, w** (Shepperd's method)."""
    t = np.trace(R)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    return q / np.linalg.norm(q)


class TrajectorySmoother:
    """Jerk-limited reference ``(p_ref, v_ref, a_ref)`` towards a position or a velocity target.

    Three cascaded proportional stages, each saturated (a third-order critically damped filter
    with limits): ``v_t = sat(w_p (p_t - p_ref), v_max)`` (or the velocity target),
    ``a_t = sat(w_v (v_t - v_ref), a_max)``, ``j = sat(w_a (a_t - a_ref), j_max)``, integrated
    exactly in that order. With ``w_p : w_v : w_a = 1 : 3 : 10`` [1/s] the position step response
    overshoots by < 0.1 mm and a 1.4 m climb settles to 2 cm in 3.5 s at ``a_max = 1 m/s^2``.

    Parameters
    ----------
    a_max_m_s2, j_max_m_s3 : float
        Acceleration and jerk limits (MPC_ACC_HOR, MPC_JERK_AUTO).
    v_max_m_s : float
        Speed limit (towards a position target, and of velocity targets).
    w_p, w_v, w_a : float
        Stage bandwidths [1/s].
    """

    def __init__(self, a_max_m_s2: float = 1.0, j_max_m_s3: float = 3.0, v_max_m_s: float = 1.0,
                 w_p: float = 1.0, w_v: float = 3.0, w_a: float = 10.0) -> None:
        if not (a_max_m_s2 > 0 and j_max_m_s3 > 0 and v_max_m_s > 0 and w_p > 0 and w_v > 0 and w_a > 0):
            raise ControlError("TrajectorySmoother limits and bandwidths must be > 0")
        self.a_max = float(a_max_m_s2)
        self.j_max = float(j_max_m_s3)
        self.v_max = float(v_max_m_s)
        self.w = (float(w_p), float(w_v), float(w_a))
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.a = np.zeros(3)

    def reset(self, p_N: np.ndarray, v_N: np.ndarray | None = None) -> None:
        """Start the reference at ``p_N`` (and ``v_N``) with zero acceleration."""
        self.p = np.asarray(p_N, float).reshape(3).copy()
        self.v = np.zeros(3) if v_N is None else np.asarray(v_N, float).reshape(3).copy()
        self.a = np.zeros(3)

    @staticmethod
    def _sat(x: np.ndarray, m: float) -> np.ndarray:
        n = math.sqrt(float(x @ x))
        return x * (m / n) if n > m else x

    def step(self, dt_s: float, *, p_target: np.ndarray | None = None, v_target: np.ndarray | None = None,
             v_max_m_s: float | None = None, v_ff: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance by ``dt_s`` towards ``p_target`` (or with ``v_target``, or to rest); returns (p, v, a).

        ``v_ff``: velocity feed-forward of a moving position target (a trajectory's own velocity),
        added to the position stage so a target moving at constant speed is followed without the
        ``v / w_p`` lag of a pure position loop.
        """
        vmax = self.v_max if v_max_m_s is None else float(v_max_m_s)
        w_p, w_v, w_a = self.w
        if p_target is not None:
            ff = np.zeros(3) if v_ff is None else np.asarray(v_ff, float).reshape(3)
            v_t = self._sat(ff + w_p * (np.asarray(p_target, float) - self.p), vmax)
        elif v_target is not None:
            v_t = self._sat(np.asarray(v_target, float).reshape(3), vmax)
        else:
            v_t = np.zeros(3)
        a_t = self._sat(w_v * (v_t - self.v), self.a_max)
        self.a = self.a + self._sat(w_a * (a_t - self.a) * dt_s, self.j_max * dt_s)
        self.v = self.v + self.a * dt_s
        self.p = self.p + self.v * dt_s
        return self.p.copy(), self.v.copy(), self.a.copy()


class Controller:
    """The control cascade and the mixer; call :meth:`update` at the IMU rate.

    Parameters
    ----------
    params : ControlParams
    vehicle_params : VehicleParams
        Mass, inertia, rotor geometry and coefficients (the mixer and the hover thrust).
    """

    def __init__(self, params: ControlParams, vehicle_params: VehicleParams) -> None:
        self.params = params
        self.vp = vehicle_params
        vp = vehicle_params
        r = vp.rotor_positions_B_m
        self._A = np.vstack([np.ones(4), -r[:, 1], r[:, 0], vp.rotor_spin * vp.kQ_N_m_per_rad2_s2 / vp.kT_N_per_rad2_s2])
        self._A_inv = np.linalg.inv(self._A)
        self._T_rotor_max = vp.kT_N_per_rad2_s2 * vp.rotor_speed_max_rad_s**2
        self._J = np.diag(vp.inertia_kg_m2)
        self.reset()

    @property
    def hover_throttle(self) -> float:
        """Hover command ``sqrt(m g / T_max)`` of the vehicle."""
        return self.vp.hover_throttle

    def reset(self) -> None:
        """Zero the integrators and filters (on arming and on take-off)."""
        self._i_vel = np.zeros(3)
        self._i_rate = np.zeros(3)
        self._omega_prev: np.ndarray | None = None
        self._v_prev: np.ndarray | None = None
        self._dv_f = np.zeros(3)
        self._domega_f = np.zeros(3)
        self.last_thrust_N = 0.0
        self.last_R_sp = np.eye(3)
        self.last_rate_sp = np.zeros(3)

    def idle(self) -> np.ndarray:
        """Motor commands while armed on the ground."""
        self.reset()
        return np.full(4, self.params.idle_throttle)

    def update(self, dt_s: float, sp: Setpoint, p_N: np.ndarray, v_N: np.ndarray, q_NB: np.ndarray,
               omega_B: np.ndarray, integrate: bool = True) -> np.ndarray:
        """One control step; returns the (4,) motor commands in 0..1, PX4 quad-X order.

        Parameters
        ----------
        dt_s : float
            Step [s].
        sp : Setpoint
        p_N, v_N : (3,) arrays
            Estimated position [m] and velocity [m/s], NED.
        q_NB : (4,) array
            Estimated attitude, **x, y, z, w**.
        omega_B : (3,) array
            Bias-corrected body rates, FRD [rad/s].
        integrate : bool
            False freezes the integrators (on the ground during take-off).
        """
        c = self.params
        dt = max(float(dt_s), 1e-4)
        R = quat_to_R(q_NB)
        yaw = math.atan2(R[1, 0], R[0, 0])
        # ---- position -> velocity
        v_sp = np.where(np.isfinite(sp.v_N), sp.v_N, 0.0)
        has_p = np.isfinite(sp.p_N)
        kp = np.array([c.pos_p_xy, c.pos_p_xy, c.pos_p_z])
        v_sp = np.where(has_p, kp * (np.where(has_p, sp.p_N, 0.0) - p_N) + v_sp, v_sp)
        vxy = float(np.hypot(v_sp[0], v_sp[1]))
        if vxy > c.max_vel_xy_m_s:
            v_sp[:2] *= c.max_vel_xy_m_s / vxy
        v_sp[2] = min(max(v_sp[2], -c.max_climb_m_s), c.max_descent_m_s)
        # ---- velocity -> acceleration
        e_v = v_sp - v_N
        if self._v_prev is None:
            self._v_prev = v_N.copy()
        dv = (v_N - self._v_prev) / dt
        self._v_prev = v_N.copy()
        alpha = dt / (dt + 0.02)
        self._dv_f += alpha * (dv - self._dv_f)
        kpv = np.array([c.vel_p_xy, c.vel_p_xy, c.vel_p_z])
        kiv = np.array([c.vel_i_xy, c.vel_i_xy, c.vel_i_z])
        kdv = np.array([c.vel_d_xy, c.vel_d_xy, c.vel_d_z])
        a_ff = np.where(np.isfinite(sp.a_N), sp.a_N, 0.0)
        a_sp = kpv * e_v + self._i_vel - kdv * self._dv_f + a_ff
        # ---- acceleration -> thrust vector (tilt limit, minimum thrust)
        m = self.vp.mass_kg
        F_N = m * (a_sp - np.array([0.0, 0.0, GRAVITY_M_S2]))
        F_max = 4.0 * self._T_rotor_max
        F_N[2] = min(F_N[2], -c.min_thrust_fraction * F_max)
        F_N[2] = max(F_N[2], -0.95 * F_max)
        fxy = float(np.hypot(F_N[0], F_N[1]))
        fxy_max = -F_N[2] * math.tan(c.max_tilt_rad)
        saturated_xy = fxy > fxy_max
        if saturated_xy:
            F_N[:2] *= fxy_max / fxy
        if integrate:
            # anti-windup: no horizontal integration while tilt-saturated
            gain = kiv * dt
            if saturated_xy:
                gain[:2] = 0.0
            self._i_vel += gain * e_v
            self._i_vel[:2] = np.clip(self._i_vel[:2], -2.0, 2.0)
            self._i_vel[2] = float(np.clip(self._i_vel[2], -4.0, 4.0))
        # ---- attitude setpoint
        yaw_sp = sp.yaw_rad if math.isfinite(sp.yaw_rad) else yaw
        R_sp = attitude_from_thrust(F_N, yaw_sp)
        self.last_R_sp = R_sp
        thrust = float(-F_N @ R[:, 2])
        thrust = min(max(thrust, c.min_thrust_fraction * F_max), 0.95 * F_max)
        self.last_thrust_N = thrust
        # ---- attitude -> rates (quaternion error, PX4 mc_att_control)
        q_sp = _quat_from_R(R_sp)
        q_inv = np.array([-q_NB[0], -q_NB[1], -q_NB[2], q_NB[3]])
        q_e = quat_multiply(q_inv, q_sp)
        rate_sp = 2.0 * math.copysign(1.0, q_e[3]) * q_e[:3] * np.array([c.att_p_rp, c.att_p_rp, c.att_p_yaw])
        if not math.isfinite(sp.yaw_rad):
            rate_sp[2] = sp.yaw_rate_rad_s
        rate_sp[:2] = np.clip(rate_sp[:2], -c.max_rate_rp_rad_s, c.max_rate_rp_rad_s)
        rate_sp[2] = float(np.clip(rate_sp[2], -c.max_rate_yaw_rad_s, c.max_rate_yaw_rad_s))
        self.last_rate_sp = rate_sp
        return self._rates_to_motors(dt, rate_sp, np.asarray(omega_B, float), thrust, integrate)

    def _rates_to_motors(self, dt: float, rate_sp: np.ndarray, omega: np.ndarray, thrust_N: float,
                         integrate: bool) -> np.ndarray:
        c = self.params
        if self._omega_prev is None:
            self._omega_prev = omega.copy()
        dw = (omega - self._omega_prev) / dt
        self._omega_prev = omega.copy()
        self._domega_f += dt / (dt + 0.01) * (dw - self._domega_f)
        e = rate_sp - omega
        kp = np.array([c.rate_p_rp, c.rate_p_rp, c.rate_p_yaw])
        ki = np.array([c.rate_i_rp, c.rate_i_rp, c.rate_i_yaw])
        kd = np.array([c.rate_d_rp, c.rate_d_rp, 0.0])
        alpha_sp = kp * e + self._i_rate - kd * self._domega_f
        if integrate:
            self._i_rate = np.clip(self._i_rate + ki * e * dt, -5.0, 5.0)
        tau = self._J @ alpha_sp + _cross3(omega, self._J @ omega)
        return self.mix(thrust_N, tau)

    def mix(self, thrust_N: float, torque_B_N_m: np.ndarray) -> np.ndarray:
        """Collective thrust [N] and body torques [N m] to motor commands (4,) in 0..1.

        ``T = A^-1 (F, tau)``; if a rotor leaves ``[0, T_max]`` the yaw torque is scaled down by
        the largest factor that keeps every rotor inside, then the thrusts are clipped;
        ``u = sqrt(T / T_max)``.
        """
        tau = np.asarray(torque_B_N_m, float)
        T_max = self._T_rotor_max
        T0 = self._A_inv @ np.array([thrust_N, tau[0], tau[1], 0.0])
        Ty = self._A_inv[:, 3] * tau[2]
        T = T0 + Ty
        if np.any(T < 0.0) or np.any(T > T_max):
            # largest lambda in [0, 1] with 0 <= T0 + lambda Ty <= T_max
            with np.errstate(divide="ignore", invalid="ignore"):
                hi = np.where(Ty > 0, (T_max - T0) / Ty, np.where(Ty < 0, (0.0 - T0) / Ty, np.inf))
            lam = float(np.clip(np.min(hi), 0.0, 1.0))
            T = T0 + lam * Ty
        T = np.clip(T, 0.0, T_max)
        return np.sqrt(T / T_max)
