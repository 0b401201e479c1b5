"""Chi-square bands for an estimator's normalised innovation squared (NIS).

For a consistent filter the NIS of one update with ``d`` innovation components,
``nis = nu^T S^-1 nu``, is chi-square with ``d`` degrees of freedom (Bar-Shalom, Li and
Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, sec. 5.4). The mean
of ``n`` independent ones satisfies ``n * mean ~ chi2(n d)``, so its central band shrinks as
``1 / sqrt(n)``: a mean outside it says the filter's innovation covariance is too small (above)
or too large (below).

Used by the embedded autopilot's fusion summary (`harness.autopilots.embedded.consistency`) and by
the ULog reader's summary of ekf2's logged aid sources (`harness.logs.ulog.aid_source_summary`),
so both report the same band.
"""

from __future__ import annotations

from scipy.stats import chi2

__all__ = ["nis_band", "nis_mean_band"]


def _tails(probability: float) -> tuple[float, float]:
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {probability!r}")
    # rounded so that 0.95 gives exactly 0.025 and 0.975 (1 - 0.95 is 0.05000000000000004)
    lo = round((1.0 - probability) / 2.0, 12)
    return lo, 1.0 - lo


def nis_band(dof: int, probability: float = 0.95) -> tuple[float, float]:
    """Central ``probability`` interval of one NIS sample with ``dof`` components.

    .. math:: [F^{-1}_{\\chi^2_d}((1 - p) / 2),\\; F^{-1}_{\\chi^2_d}((1 + p) / 2)]

    Parameters
    ----------
    dof : degrees of freedom (the innovation's length), >= 1.
    probability : the interval's probability (0.95: 2.5 % in each tail).
    """
    if dof < 1:
        raise ValueError(f"dof must be >= 1, got {dof!r}")
    lo, hi = _tails(probability)
    return float(chi2.ppf(lo, dof)), float(chi2.ppf(hi, dof))


def nis_mean_band(n: int, dof: int, probability: float = 0.95) -> tuple[float, float]:
    """Central ``probability`` interval of the mean of ``n`` independent NIS samples of ``dof``
    components each.

    .. math:: n \\bar{\\epsilon} \\sim \\chi^2_{n d} \\;\\Rightarrow\\;
              [F^{-1}_{\\chi^2_{nd}}((1 - p) / 2) / n,\\; F^{-1}_{\\chi^2_{nd}}((1 + p) / 2) / n]

    Parameters
    ----------
    n : number of samples averaged, >= 1.
    dof : degrees of freedom of each sample, >= 1.
    probability : the interval's probability (0.95: 2.5 % in each tail).
    """
    if n < 1 or dof < 1:
        raise ValueError(f"n and dof must be >= 1, got n={n!r}, dof={dof!r}")
    lo, hi = _tails(probability)
    return float(chi2.ppf(lo, n * dof) / n), float(chi2.ppf(hi, n * dof) / n)
