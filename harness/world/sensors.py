"""IMU, barometer and magnetometer models sampled from the vehicle's ground truth.

Each model is a class with frozen parameters and an injected ``numpy.random.Generator``; its
``sample(state)`` returns a frozen sample stamped with the state's ``t_s``.

Noise models (continuous-time densities, discretised at the sample interval ``dt``):

.. math::

    y_k = x_k + b_k + \\frac{N}{\\sqrt{\\Delta t_s}}\\, n_k, \\qquad
    b_{k+1} = b_k + K \\sqrt{t_{k+1} - t_k}\\; m_k, \\qquad n_k, m_k \\sim \\mathcal N(0, I),

with white-noise density ``N`` (the Allan deviation at 1 s; ``sigma_d = N sqrt(f_s)`` at the
sensor's output rate ``f_s = 1 / dt_s``) and bias random walk ``K`` (the bias variance grows as
``K^2 t``). This is the Kalibr / rotors_simulator IMU model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.world.vehicle import VehicleState

__all__ = [
    "SensorError",
    "ImuParams",
    "ImuSample",
    "ImuModel",
    "BaroParams",
    "BaroSample",
    "BaroModel",
    "MagParams",
    "MagSample",
    "MagModel",
    "isa_pressure_Pa",
    "isa_temperature_K",
    "isa_altitude_m",
]

# ISA troposphere (ICAO Doc 7488 / US Standard Atmosphere 1976)
_P0_PA = 101325.0
_T0_K = 288.15
_LAPSE_K_M = 0.0065
_G0 = 9.80665
_R_AIR = 287.05287  # J / (kg K)
_EXP = _G0 / (_R_AIR * _LAPSE_K_M)  # 5.25588
_H_TROPOPAUSE_M = 11000.0


class SensorError(ValueError):
    """Bad sensor parameters or use."""


def _finite_nonneg(obj, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise SensorError(f"{type(obj).__name__}.{name} must be a finite number >= 0, got {v!r}")


def _vec3(obj, name: str) -> None:
    a = np.asarray(getattr(obj, name), dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise SensorError(f"{type(obj).__name__}.{name} must be 3 finite numbers, got {getattr(obj, name)!r}")
    object.__setattr__(obj, name, tuple(float(x) for x in a))


def _advance(t_prev: float | None, t_s: float, who: str) -> float:
    if not math.isfinite(t_s):
        raise SensorError(f"{who}: sample time must be finite, got {t_s!r}")
    if t_prev is None:
        return 0.0
    dt = t_s - t_prev
    if dt < 0:
        raise SensorError(f"{who}: time went backwards ({t_prev} s -> {t_s} s)")
    return dt


# ----------------------------------------------------------------------------- atmosphere
def isa_temperature_K(alt_m: np.ndarray | float) -> np.ndarray:
    """ISA temperature in the troposphere ``T = T0 - L h`` (T0 = 288.15 K, L = 6.5 K/km) [K]."""
    h = np.asarray(alt_m, dtype=float)
    if np.any(h > _H_TROPOPAUSE_M) or np.any(h < -5000.0):
        raise SensorError(f"ISA model covers -5000..11000 m, got {h}")
    return _T0_K - _LAPSE_K_M * h


def isa_pressure_Pa(alt_m: np.ndarray | float) -> np.ndarray:
    """ISA static pressure in the troposphere [Pa].

    .. math:: p = p_0 \\left(1 - \\frac{L h}{T_0}\\right)^{g_0 / (R L)}, \\quad
              p_0 = 101325\\,\\mathrm{Pa},\\ g_0/(R L) = 5.25588

    Parameters
    ----------
    alt_m : array_like
        Geopotential altitude above mean sea level [m], in -5000..11000.
    """
    return _P0_PA * (isa_temperature_K(alt_m) / _T0_K) ** _EXP


def isa_altitude_m(pressure_Pa: np.ndarray | float) -> np.ndarray:
    """Pressure altitude, the inverse of :func:`isa_pressure_Pa`:
    ``h = T0 / L (1 - (p / p0)^{1 / 5.25588})`` [m]."""
    p = np.asarray(pressure_Pa, dtype=float)
    if np.any(p <= 0):
        raise SensorError(f"pressure must be > 0 Pa, got {p}")
    return _T0_K / _LAPSE_K_M * (1.0 - (p / _P0_PA) ** (1.0 / _EXP))


# ----------------------------------------------------------------------------- IMU
@dataclass(frozen=True)
class ImuParams:
    """IMU noise (defaults: rotors_simulator / PX4 Gazebo-classic IMU, an MPU-class MEMS part).

    Attributes
    ----------
    rate_hz : float
        Output rate ``f_s``; the white noise is discretised as ``N sqrt(f_s)``.
    accel_noise_density_m_s2_rt_hz : float
        Accelerometer white noise ``N_a`` [m/s^2/sqrt(Hz)].
    accel_bias_rw_m_s3_rt_hz : float
        Accelerometer bias random walk ``K_a`` [m/s^3/sqrt(Hz)].
    accel_bias_init_m_s2 : float
        Standard deviation of the turn-on bias per axis [m/s^2].
    gyro_noise_density_rad_s_rt_hz : float
        Gyro white noise ``N_g`` [rad/s/sqrt(Hz)].
    gyro_bias_rw_rad_s2_rt_hz : float
        Gyro bias random walk ``K_g`` [rad/s^2/sqrt(Hz)].
    gyro_bias_init_rad_s : float
        Standard deviation of the turn-on bias per axis [rad/s].
    """

    rate_hz: float = 250.0
    accel_noise_density_m_s2_rt_hz: float = 0.004
    accel_bias_rw_m_s3_rt_hz: float = 0.006
    accel_bias_init_m_s2: float = 0.02
    gyro_noise_density_rad_s_rt_hz: float = 3.394e-4
    gyro_bias_rw_rad_s2_rt_hz: float = 3.8785e-5
    gyro_bias_init_rad_s: float = 0.001

    def __post_init__(self) -> None:
        _finite_nonneg(self, "rate_hz", "accel_noise_density_m_s2_rt_hz", "accel_bias_rw_m_s3_rt_hz",
                       "accel_bias_init_m_s2", "gyro_noise_density_rad_s_rt_hz", "gyro_bias_rw_rad_s2_rt_hz",
                       "gyro_bias_init_rad_s")
        if self.rate_hz <= 0:
            raise SensorError(f"ImuParams.rate_hz must be > 0, got {self.rate_hz}")

    @property
    def accel_noise_std_m_s2(self) -> float:
        """Discrete accelerometer noise ``N_a sqrt(f_s)`` [m/s^2]."""
        return self.accel_noise_density_m_s2_rt_hz * math.sqrt(self.rate_hz)

    @property
    def gyro_noise_std_rad_s(self) -> float:
        """Discrete gyro noise ``N_g sqrt(f_s)`` [rad/s]."""
        return self.gyro_noise_density_rad_s_rt_hz * math.sqrt(self.rate_hz)


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading, body FRD; the true biases are kept for logs and tests."""

    t_s: float
    accel_B_m_s2: np.ndarray
    gyro_B_rad_s: np.ndarray
    accel_bias_B_m_s2: np.ndarray
    gyro_bias_B_rad_s: np.ndarray


class ImuModel:
    """Accelerometer and gyro at the CG: ``accel = f_B + b_a + n_a``, ``gyro = omega_B + b_g + n_g``.

    Parameters
    ----------
    params : ImuParams
    rng : numpy.random.Generator
    """

    def __init__(self, params: ImuParams, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise SensorError(f"ImuModel needs rng: np.random.Generator, got {type(rng).__name__}")
        self.params = params
        self._rng = rng
        self._bias_a = params.accel_bias_init_m_s2 * rng.standard_normal(3)
        self._bias_g = params.gyro_bias_init_rad_s * rng.standard_normal(3)
        self._t_prev: float | None = None

    def sample(self, state: VehicleState) -> ImuSample:
        """Read the IMU at ``state.t_s`` (times must not decrease)."""
        p = self.params
        dt = _advance(self._t_prev, state.t_s, "ImuModel")
        self._t_prev = state.t_s
        z = self._rng.standard_normal((4, 3))
        sq = math.sqrt(dt)
        self._bias_a = self._bias_a + p.accel_bias_rw_m_s3_rt_hz * sq * z[0]
        self._bias_g = self._bias_g + p.gyro_bias_rw_rad_s2_rt_hz * sq * z[1]
        accel = state.specific_force_B + self._bias_a + p.accel_noise_std_m_s2 * z[2]
        gyro = state.omega_B + self._bias_g + p.gyro_noise_std_rad_s * z[3]
        return ImuSample(state.t_s, accel, gyro, self._bias_a.copy(), self._bias_g.copy())


# ----------------------------------------------------------------------------- barometer
@dataclass(frozen=True)
class BaroParams:
    """Barometer (MS5611-class) noise and drift.

    Attributes
    ----------
    noise_std_Pa : float
        White noise per sample [Pa] (1.2 Pa ~ 0.1 m).
    drift_rw_Pa_rt_s : float
        Random walk of the pressure offset [Pa/sqrt(s)] (0.05 -> about 0.4 Pa after 60 s).
    offset_init_Pa : float
        Standard deviation of the turn-on offset [Pa].
    temperature_offset_K : float
        Board temperature above the ISA air temperature [K].
    temperature_noise_K : float
        White noise of the temperature reading [K].
    """

    noise_std_Pa: float = 1.2
    drift_rw_Pa_rt_s: float = 0.05
    offset_init_Pa: float = 0.0
    temperature_offset_K: float = 5.0
    temperature_noise_K: float = 0.05

    def __post_init__(self) -> None:
        _finite_nonneg(self, "noise_std_Pa", "drift_rw_Pa_rt_s", "offset_init_Pa", "temperature_noise_K")
        if not math.isfinite(self.temperature_offset_K):
            raise SensorError(f"BaroParams.temperature_offset_K must be finite, got {self.temperature_offset_K}")


@dataclass(frozen=True)
class BaroSample:
    """One barometer reading (HIL_SENSOR abs_pressure is this in hPa)."""

    t_s: float
    pressure_Pa: float
    temperature_degC: float
    offset_Pa: float
    """The true drift offset included in ``pressure_Pa``, for logs and tests."""

    @property
    def pressure_altitude_m(self) -> float:
        """ISA pressure altitude of the reading [m]."""
        return float(isa_altitude_m(self.pressure_Pa))


class BaroModel:
    """Static pressure from the ISA at the vehicle's altitude, plus drift and noise.

    ``p = p_ISA(alt_m) + offset + n``; ``state.alt_m`` is taken as the altitude above mean sea
    level (the geoid-ellipsoid difference is ignored).
    """

    def __init__(self, params: BaroParams, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise SensorError(f"BaroModel needs rng: np.random.Generator, got {type(rng).__name__}")
        self.params = params
        self._rng = rng
        self._offset = params.offset_init_Pa * float(rng.standard_normal())
        self._t_prev: float | None = None

    def sample(self, state: VehicleState) -> BaroSample:
        """Read the barometer at ``state.t_s``."""
        if not math.isfinite(state.alt_m):
            raise SensorError("BaroModel needs a VehicleState with a finite alt_m")
        p = self.params
        dt = _advance(self._t_prev, state.t_s, "BaroModel")
        self._t_prev = state.t_s
        z = self._rng.standard_normal(3)
        self._offset += p.drift_rw_Pa_rt_s * math.sqrt(dt) * z[0]
        pressure = float(isa_pressure_Pa(state.alt_m)) + self._offset + p.noise_std_Pa * z[1]
        temp_c = float(isa_temperature_K(state.alt_m)) - 273.15 + p.temperature_offset_K + p.temperature_noise_K * z[2]
        return BaroSample(state.t_s, pressure, temp_c, self._offset)


# ----------------------------------------------------------------------------- magnetometer
@dataclass(frozen=True)
class MagParams:
    """Magnetometer: Earth field in NED, hard-iron bias and white noise.

    Attributes
    ----------
    field_N_gauss : (3,) tuple
        Earth field in NED [gauss] (mid-latitude Europe: 0.21 N, 0.0 E, 0.42 D).
    bias_B_gauss : (3,) tuple
        Hard-iron bias in body FRD [gauss].
    noise_std_gauss : float
        White noise per axis and sample [gauss].
    """

    field_N_gauss: tuple[float, float, float] = (0.21, 0.0, 0.42)
    bias_B_gauss: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise_std_gauss: float = 0.005

    def __post_init__(self) -> None:
        _vec3(self, "field_N_gauss")
        _vec3(self, "bias_B_gauss")
        _finite_nonneg(self, "noise_std_gauss")


@dataclass(frozen=True)
class MagSample:
    """One magnetometer reading, body FRD [gauss] (HIL_SENSOR xmag, ymag, zmag)."""

    t_s: float
    mag_B_gauss: np.ndarray


class MagModel:
    """``m_B = R_NB^T m_N + b_B + n``."""

    def __init__(self, params: MagParams, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise SensorError(f"MagModel needs rng: np.random.Generator, got {type(rng).__name__}")
        self.params = params
        self._rng = rng
        self._field_N = np.array(params.field_N_gauss)
        self._bias_B = np.array(params.bias_B_gauss)

    def sample(self, state: VehicleState) -> MagSample:
        """Read the magnetometer at ``state.t_s``."""
        m_B = state.R_NB.T @ self._field_N + self._bias_B + self.params.noise_std_gauss * self._rng.standard_normal(3)
        return MagSample(state.t_s, m_B)
