"""MAVLink integer units, converted in one place.

SI inside the harness; MAVLink's scaled integers (1e-7 deg, mm, cm, cm/s, mG, cm^2, hPa) only
here. Every helper rounds to the nearest integer and saturates to the field's range, so a
diverged simulation can never wrap around an int16 (HIL_STATE_QUATERNION's ``vx`` at 330 m/s
would otherwise become -32 768 cm/s with the opposite sign).
"""

from __future__ import annotations

import math

INT16_MIN, INT16_MAX = -32768, 32767
UINT16_MAX = 65535
UINT8_MAX = 255
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1

G0_M_S2 = 9.80665
"""Standard gravity; MAVLink's milli-g unit is ``G0 / 1000``."""


class MavlinkUnitError(ValueError):
    """A value that cannot be expressed in a MAVLink field (NaN where a number is required)."""


def _finite(x: float, name: str) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise MavlinkUnitError(f"{name} must be finite for MAVLink, got {x!r}")
    return x


def clamp_int(x: float, lo: int, hi: int, name: str = "value") -> int:
    """Round ``x`` to the nearest integer and saturate to ``[lo, hi]``."""
    return int(min(max(round(_finite(x, name)), lo), hi))


def deg_to_e7(angle_deg: float) -> int:
    """Latitude / longitude [deg] to MAVLink's int32 ``degE7``."""
    return clamp_int(angle_deg * 1e7, INT32_MIN, INT32_MAX, "angle_deg")


def m_to_mm_i32(length_m: float) -> int:
    """Altitude [m] to int32 millimetres (HIL_STATE_QUATERNION ``alt``)."""
    return clamp_int(length_m * 1e3, INT32_MIN, INT32_MAX, "length_m")


def m_to_cm_u16(length_m: float) -> int:
    """Distance [m] to uint16 centimetres (DISTANCE_SENSOR ``*_distance``)."""
    return clamp_int(length_m * 1e2, 0, UINT16_MAX, "length_m")


def m_s_to_cm_s_i16(speed_m_s: float) -> int:
    """Velocity component [m/s] to int16 cm/s (HIL_STATE_QUATERNION ``vx, vy, vz``)."""
    return clamp_int(speed_m_s * 1e2, INT16_MIN, INT16_MAX, "speed_m_s")


def m_s_to_cm_s_u16(speed_m_s: float) -> int:
    """Speed [m/s] to uint16 cm/s (HIL_STATE_QUATERNION ``ind_airspeed``, ``true_airspeed``)."""
    return clamp_int(speed_m_s * 1e2, 0, UINT16_MAX, "speed_m_s")


def m_s2_to_mg_i16(accel_m_s2: float) -> int:
    """Acceleration [m/s^2] to int16 milli-g (HIL_STATE_QUATERNION ``xacc, yacc, zacc``)."""
    return clamp_int(accel_m_s2 / G0_M_S2 * 1e3, INT16_MIN, INT16_MAX, "accel_m_s2")


def m2_to_cm2_u8(variance_m2: float) -> int:
    """Variance [m^2] to DISTANCE_SENSOR ``covariance`` [cm^2], uint8 (255 = unknown)."""
    if not math.isfinite(float(variance_m2)):
        return UINT8_MAX
    return clamp_int(variance_m2 * 1e4, 0, UINT8_MAX - 1, "variance_m2")


def pa_to_hpa(pressure_Pa: float) -> float:
    """Pressure [Pa] to HIL_SENSOR's ``abs_pressure`` [hPa] (a float field)."""
    return _finite(pressure_Pa, "pressure_Pa") / 100.0


def s_to_us(t_s: float) -> int:
    """Time [s] to MAVLink ``time_usec`` [us] (uint64, never negative)."""
    return max(0, int(round(_finite(t_s, "t_s") * 1e6)))


def s_to_ms_u32(t_s: float) -> int:
    """Time [s] to ``time_boot_ms`` [ms] (uint32)."""
    return clamp_int(t_s * 1e3, 0, 2**32 - 1, "t_s")
