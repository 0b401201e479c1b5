"""Wind for the vehicle simulation: a steady wind plus first-order Gauss-Markov gusts.

The gust on each NED axis is a first-order Gauss-Markov process (the first-order shaping filter
of the Dryden spectrum, with correlation time ``tau = L / V``), discretised exactly:

.. math::

    g_{k+1} = a\\, g_k + \\sigma \\sqrt{1 - a^2}\\; n_k, \\qquad a = e^{-\\Delta t / \\tau},
    \\quad n_k \\sim \\mathcal N(0, 1),

so the stationary standard deviation is ``sigma`` for any step and the autocorrelation is
``exp(-|lag| / tau)``. The wind velocity is the velocity of the air mass (the direction the wind
blows *to*), NED [m/s].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["WindError", "WindParams", "WindModel"]


class WindError(ValueError):
    """Bad wind configuration or use."""


@dataclass(frozen=True)
class WindParams:
    """Steady wind and gust statistics.

    Attributes
    ----------
    steady_N_m_s : (3,) tuple
        Steady air-mass velocity, NED [m/s] (``(0, 5, 0)`` blows towards the east).
    gust_sigma_N_m_s : (3,) tuple
        Stationary standard deviation of the gust on each NED axis [m/s]; zero disables gusts.
    gust_tau_s : float
        Gust correlation time [s] (Dryden ``L / V``: e.g. 30 m / 5 m/s = 6 s at low altitude).
    """

    steady_N_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_N_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_tau_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("steady_N_m_s", "gust_sigma_N_m_s"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise WindError(f"WindParams.{name} must be 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if any(s < 0 for s in self.gust_sigma_N_m_s):
            raise WindError(f"WindParams.gust_sigma_N_m_s must be >= 0, got {self.gust_sigma_N_m_s}")
        if not (np.isfinite(self.gust_tau_s) and self.gust_tau_s > 0):
            raise WindError(f"WindParams.gust_tau_s must be > 0, got {self.gust_tau_s}")

    @property
    def has_gusts(self) -> bool:
        """True when any gust standard deviation is positive."""
        return any(s > 0 for s in self.gust_sigma_N_m_s)


class WindModel:
    """Steady wind plus Gauss-Markov gusts, stepped with the vehicle.

    Parameters
    ----------
    params : WindParams
    rng : numpy.random.Generator or None
        Required when ``params`` has gusts.
    """

    def __init__(self, params: WindParams, rng: np.random.Generator | None = None) -> None:
        if params.has_gusts and rng is None:
            raise WindError("WindModel with gusts needs rng: np.random.Generator")
        self.params = params
        self._rng = rng
        self._steady_N = np.array(params.steady_N_m_s)
        self._sigma_N = np.array(params.gust_sigma_N_m_s)
        self.reset()

    def reset(self) -> None:
        """Draw the gust from its stationary distribution N(0, sigma^2)."""
        if self.params.has_gusts:
            self._gust_N = self._sigma_N * self._rng.standard_normal(3)
        else:
            self._gust_N = np.zeros(3)

    @property
    def wind_N_m_s(self) -> np.ndarray:
        """Current air-mass velocity, NED [m/s], shape (3,)."""
        return self._steady_N + self._gust_N

    def step(self, dt_s: float) -> np.ndarray:
        """Advance the gust by ``dt_s`` seconds and return the wind, NED [m/s], shape (3,)."""
        if not dt_s > 0:
            raise WindError(f"dt_s must be > 0, got {dt_s}")
        if self.params.has_gusts:
            a = np.exp(-dt_s / self.params.gust_tau_s)
            self._gust_N = a * self._gust_N + self._sigma_N * np.sqrt(1.0 - a * a) * self._rng.standard_normal(3)
        return self.wind_N_m_s
