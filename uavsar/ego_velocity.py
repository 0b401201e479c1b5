"""Radar ego-velocity from one point cloud's Doppler (front radar, IWR1843), with a solver registry.

Model (the paper's eq. 1-2)
---------------------------
For a static world and a radar moving with velocity :math:`\\mathbf v` (radar frame: x boresight,
y left, z up), a detection at :math:`\\mathbf p_i` with unit direction
:math:`\\mathbf u_i = \\mathbf p_i / \\lVert \\mathbf p_i \\rVert` has radial velocity :math:`d_i`
(positive receding) with

.. math:: -d_i = \\mathbf u_i \\cdot \\mathbf v ,
   \\qquad \\mathbf y = H \\mathbf v, \\quad H = [\\mathbf u_1 \\dots \\mathbf u_N]^T,
   \\quad y_i = -d_i .

The paper solves it by least squares inside scikit-learn's ``RANSACRegressor`` (10-sample
minimum, 0.15 m/s residual threshold); the authors' reference code fits the planar model
(:math:`v_z = 0`, :math:`H` with the x and y columns only). Moving things (a walking person),
multipath ghosts and spurious detections violate the static-world model and are outliers.

Solvers (`EgoSolver`, registry `SOLVERS`, protocol `EgoVelocitySolver`)
------------------------------------------------------------------------
- ``ransac_lsq_3d`` / ``ransac_lsq_2d``: the paper's (sklearn RANSAC + least squares), gated on
  inlier count, :math:`R^2 \\ge 0.6` on the inliers, and the condition number of :math:`H`.
- ``mlesac_wls_3d`` / ``mlesac_wls_2d``: minimal-sample hypotheses (3 points; 2 for planar) drawn
  with a seeded ``numpy.random.Generator``, all scored at once by the MLESAC likelihood of a
  Gaussian-inlier / uniform-outlier mixture, the best refined by local optimisation (least
  squares on its inliers, re-thresholded) and Cauchy-weighted iteratively reweighted least
  squares; gated on inlier count, inlier ratio and conditioning (not on :math:`R^2`, which is
  small at low speed even when the fit is right). `BEST_SOLVER` is the 3-D one.
- ``mlesac_wls_ground``: for an azimuth-only radar (every detection at z = 0): each detection is
  level with the radar or on the floor ``radar_height_m`` below it; the same MLESAC over both
  rows, then alternation. Its v_z is kept only where a nested F-test rejects v_z = 0
  (``ground_vz_test_p``); otherwise the v_z = 0 floor-aware fit (solver ``...:level``).

Every solver returns a `VelocityEstimate`; nothing raises on bad data: an empty cloud, fewer than
``min_points`` distinct finite points, NaN or inf rows, a wrong shape each give
``valid=False`` with a reason. Hover is handled first by a zero-velocity detector (Doppler
resolution about 0.03 m/s makes the fit degenerate there); it returns the least-squares fit of
the near-zero points, not an exact zero.

Covariance: :math:`\\hat\\sigma^2 (H_{in}^T W C H_{in})^{-1}` with :math:`\\hat\\sigma^2` the
weighted residual variance of the inliers, floored at one Doppler bin :math:`\\Delta_d^2`, and
:math:`C` the object weights (each 0.5 m cell of inliers counts as one measurement;
``object_covariance``; without it :math:`C = I` and the floor is :math:`\\Delta_d^2 / 12`).
Planar fits put ``planar_vz_var_m2_s2`` (a stated prior, not a measurement) on :math:`v_z = 0`.
MLESAC scores its hypotheses by object too (``object_votes``).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np
from scipy.stats import f as f_dist

from uavsar.measurements import RadarVelocityMeasurement


class EgoSolver(str, Enum):
    """Registered ego-velocity solvers."""

    RANSAC_LSQ_3D = "ransac_lsq_3d"
    RANSAC_LSQ_2D = "ransac_lsq_2d"
    MLESAC_WLS_3D = "mlesac_wls_3d"
    MLESAC_WLS_2D = "mlesac_wls_2d"
    MLESAC_WLS_GROUND = "mlesac_wls_ground"
    """3-D fit for an azimuth-only radar, given its height above a flat floor (the down radar's
    altitude): each detection is either level with the radar or on the floor (see `ground_rows`)."""


BEST_SOLVER = EgoSolver.MLESAC_WLS_3D
"""The better solver, used by default."""
PAPER_SOLVER = EgoSolver.RANSAC_LSQ_2D
"""The paper's solver as its reference code runs it (planar)."""


class EgoReason(str, Enum):
    """Why a velocity estimate is invalid (empty when valid)."""

    OK = ""
    WRONG_SHAPE = "wrong_shape"
    TOO_FEW_POINTS = "too_few_points"
    NO_CONSENSUS = "no_consensus"
    TOO_FEW_INLIERS = "too_few_inliers"
    LOW_INLIER_RATIO = "low_inlier_ratio"
    LOW_R2 = "low_r2"
    ILL_CONDITIONED = "ill_conditioned"
    NOT_FINITE = "not_finite"
    IMPLAUSIBLE_SPEED = "implausible_speed"
    TOO_UNCERTAIN = "too_uncertain"
    AMBIGUOUS = "ambiguous"


@dataclass(frozen=True)
class EgoVelocityParams:
    """Solver settings. Defaults of the paper where it gives them (10 samples, 0.15 m/s, R^2 0.6).

    ``doppler_resolution_m_s``: the radar's radial-velocity bin (``RadarConfig.velocity_resolution_m_s``,
    0.024 m/s for the IWR1843 preset). ``zero_velocity_fraction`` of the points within
    ``zero_velocity_k`` resolutions of zero Doppler declares hover.
    """

    min_points: int = 10
    min_inliers: int = 10
    min_inlier_ratio: float = 0.3
    residual_threshold_m_s: float = 0.15
    min_r2: float = 0.6
    max_condition: float = 100.0
    doppler_resolution_m_s: float = 0.03
    zero_velocity_fraction: float = 0.7
    zero_velocity_k: float = 1.0
    object_cell_m: float = 0.5
    """Grid cell [m] that groups detections into objects for the hover test and the MLESAC vote
    (a person is about 0.5 m across; at 3 m the IWR1843's azimuth resolution is ~0.4 m)."""
    object_votes: bool = True
    """MLESAC hypotheses are scored by objects (each detection weighs ``1 / n``, ``n`` the detections
    in its ``object_cell_m`` cell), not by detections: a person walking through the view is one
    compact cluster of 15-60 detections that, counted by detection, outvotes a static scene whose
    returns the model fits less tightly (climbs and descents: the floor's Doppler spread)."""
    object_covariance: bool = True
    """The covariance counts each object (``object_cell_m`` cell of inliers) as one measurement,
    not each of its detections (see the covariance in `estimate_ego_velocity`)."""
    min_range_m: float = 0.05
    ransac_max_trials: int = 100
    n_hypotheses: int = 256
    mlesac_sigma_m_s: float = 0.03
    mlesac_threshold_m_s: float = 0.09
    mlesac_outlier_span_m_s: float = 10.0
    n_refine: int = 3
    planar_vz_var_m2_s2: float = 0.25
    ambiguity_separation_m_s: float = 0.1
    ambiguity_support_ratio: float = 0.8
    """A rival hypothesis whose predicted Doppler differs from the best's by more than
    ``ambiguity_separation_m_s`` (rms over the detections) with at least this
    fraction of its support makes the frame ambiguous: given ``prior_v_R_m_s`` (the previous
    frame's estimate) the well-supported motion closest to the prior wins."""
    ambiguity_split_ratio: float = 0.5
    """Without a prior, a rival whose own part of the scene (object weight of the detections it
    explains and the best does not) is at least this fraction of the best's own part splits the
    scene (see `_split_rival`)..."""
    ambiguity_min_own: float = 1.0
    """...and at least this many objects (a detection or two of difference is no split)."""
    reject_ambiguous: bool = True
    """An ambiguous frame without a prior is no estimate (``reason=ambiguous``): one frame cannot
    tell the vehicle's motion from a walker's that explains nearly as much of the scene, and the
    better-supported of the two was the walker's in about one benchmark trajectory in 20 (1.2 m/s
    wrong, sent on as valid). MLESAC tests it on its hypotheses; the paper's RANSAC gets the same
    test as a gate on its consensus (with a prior, the consensus stands if it is the nearer of the
    two). False: the better-supported motion stands."""
    ground_vz_test_p: float = 0.001
    """`EgoSolver.MLESAC_WLS_GROUND` keeps its fitted v_z only if an F-test against the fit with
    v_z = 0 rejects v_z = 0 at this significance; otherwise it returns the v_z = 0 floor-aware fit."""
    max_speed_m_s: float = 3.0
    """A fit faster than this is no estimate (a multirotor of this class, indoors; and well past the
    radar's unambiguous radial velocity, so such a fit is an artefact of aliasing or geometry)."""
    max_sigma_m_s: float = 0.2
    """A fit whose 1-sigma uncertainty along its worst fitted direction exceeds this is no estimate
    (the detections' directions do not constrain that component: e.g. all points in one bearing)."""

    def __post_init__(self) -> None:
        if self.min_points < 3 or self.min_inliers < 3:
            raise ValueError(f"min_points and min_inliers must be >= 3, got {self.min_points}, {self.min_inliers}")
        for name in ("residual_threshold_m_s", "doppler_resolution_m_s", "mlesac_sigma_m_s",
                     "mlesac_threshold_m_s", "max_condition", "mlesac_outlier_span_m_s", "planar_vz_var_m2_s2",
                     "max_speed_m_s", "max_sigma_m_s", "ambiguity_separation_m_s", "ambiguity_support_ratio",
                     "ambiguity_split_ratio", "ambiguity_min_own",
                     "ground_vz_test_p", "object_cell_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not self.ground_vz_test_p < 1:
            raise ValueError(f"ground_vz_test_p must be in (0, 1), got {self.ground_vz_test_p!r}")
        if not 0 < self.zero_velocity_fraction <= 1 or not 0 <= self.min_inlier_ratio <= 1:
            raise ValueError("zero_velocity_fraction must be in (0, 1] and min_inlier_ratio in [0, 1]")
        if self.n_hypotheses < 1 or self.ransac_max_trials < 1:
            raise ValueError("n_hypotheses and ransac_max_trials must be >= 1")


@dataclass(frozen=True)
class VelocityEstimate:
    """Radar velocity in the radar frame with its uncertainty.

    ``v_R_m_s`` (3,) [m/s] and ``covariance`` (3, 3) [m^2/s^2] are NaN when invalid;
    ``inliers`` (N,) bool over the *input* rows; ``quality`` 0..1.
    """

    v_R_m_s: np.ndarray
    covariance: np.ndarray
    inliers: np.ndarray
    quality: float
    valid: bool
    reason: str
    n_inliers: int
    inlier_ratio: float
    solver: str = ""
    zero_velocity: bool = False
    r2: float = float("nan")
    condition: float = float("nan")
    extra: dict = field(default_factory=dict)


class EgoVelocitySolver(Protocol):
    """A solver: ``(H (n, k), y (n,), params, rng) -> (v (k,), inliers (n,) bool, weights (n,))``.

    ``k`` is 3 (3-D) or 2 (planar); raise `NoConsensus` when no model is found.
    """

    def __call__(
        self, H: np.ndarray, y: np.ndarray, params: EgoVelocityParams, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class NoConsensus(RuntimeError):
    """A robust solver found no model (turned into ``valid=False, reason=no_consensus``)."""


class AmbiguousConsensus(NoConsensus):
    """Two clearly different motions explain the cloud about equally and no prior chooses
    (``valid=False, reason=ambiguous``)."""


def invalid_estimate(n_rows: int, reason: EgoReason, solver: str, detail: str = "", **kw) -> VelocityEstimate:
    """A flagged "no estimate": NaN velocity and covariance, no inliers, ``valid=False`` and the reason."""
    text = reason.value if not detail else f"{reason.value}: {detail}"
    return VelocityEstimate(
        v_R_m_s=np.full(3, np.nan), covariance=np.full((3, 3), np.nan), inliers=np.zeros(n_rows, bool),
        quality=0.0, valid=False, reason=text, n_inliers=int(kw.pop("n_inliers", 0)),
        inlier_ratio=float(kw.pop("inlier_ratio", 0.0)), solver=solver, **kw,
    )


@dataclass(frozen=True)
class PreparedCloud:
    """Usable detections: unit directions ``u_N3``, ``y_N = -d``, and their input row indices."""

    u_N3: np.ndarray
    y_N: np.ndarray
    rows_N: np.ndarray
    n_input: int
    p_N3: np.ndarray
    """Positions [m] (radar frame)."""
    w_N: np.ndarray
    """Object weights of the detections (`_object_weights` over ``object_cell_m`` cells), for the
    hover test and the MLESAC vote."""


def prepare_points(points: np.ndarray, params: EgoVelocityParams) -> PreparedCloud | tuple[EgoReason, str, int]:
    """Drop non-finite rows, points nearer than ``min_range_m`` and exact duplicates.

    Returns a `PreparedCloud`, or ``(reason, detail, n_rows)`` when the input cannot be used.
    """
    try:
        pts = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        return EgoReason.WRONG_SHAPE, "points are not numeric", 0
    if pts.ndim != 2 or pts.shape[1] not in (4, 5):
        return EgoReason.WRONG_SHAPE, f"points must be (N, 4 or 5) [x, y, z, v, (snr)], got shape {pts.shape}", (
            pts.shape[0] if pts.ndim >= 1 else 0)
    n = pts.shape[0]
    with np.errstate(over="ignore", invalid="ignore"):
        ok = np.all(np.isfinite(pts[:, :4]), axis=1)
        r = np.linalg.norm(np.where(ok[:, None], pts[:, :3], 0.0), axis=1)
        ok &= np.isfinite(r) & (r >= params.min_range_m)
    rows = np.flatnonzero(ok)
    if rows.size:
        _, first = np.unique(pts[rows, :4], axis=0, return_index=True)
        rows = np.sort(rows[first])
    if rows.size < params.min_points:
        return EgoReason.TOO_FEW_POINTS, (
            f"{rows.size} distinct finite points beyond {params.min_range_m} m (of {n}); need {params.min_points}"), n
    u = pts[rows, :3] / r[rows, None]
    p = pts[rows, :3]
    return PreparedCloud(u, -pts[rows, 3], rows, n, p, _object_weights(p, params.object_cell_m))


def _lstsq(H: np.ndarray, y: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """(Weighted) least squares by the normal equations ``(H^T W H) v = H^T W y`` (k <= 3, well
    conditioned after the minimal-sample stage; `np.linalg.lstsq` as the fallback)."""
    Hw = H if w is None else H * w[:, None]
    try:
        return np.linalg.solve(Hw.T @ H, Hw.T @ y)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(H, y, rcond=None)[0]


def ransac_lsq(H: np.ndarray, y: np.ndarray, params: EgoVelocityParams, rng: np.random.Generator):
    """The paper's solver: ``sklearn.linear_model.RANSACRegressor`` around least squares (no intercept)."""
    from sklearn.linear_model import LinearRegression, RANSACRegressor

    model = RANSACRegressor(
        estimator=LinearRegression(fit_intercept=False),
        min_samples=min(params.min_points, H.shape[0]),
        residual_threshold=params.residual_threshold_m_s,
        max_trials=params.ransac_max_trials,
        random_state=int(rng.integers(0, 2**31 - 1)),
    )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.fit(H, y)
    except ValueError as e:  # sklearn: "RANSAC could not find a valid consensus set"
        raise NoConsensus(str(e)) from None
    inl = np.asarray(model.inlier_mask_, bool)
    return np.asarray(model.estimator_.coef_, float).ravel(), inl, np.ones(H.shape[0])


def _cauchy_weights(r: np.ndarray, inl: np.ndarray, params: EgoVelocityParams) -> np.ndarray:
    """IRLS weights ``1 / (1 + (r / sigma)^2)`` on the inliers, 0 elsewhere."""
    return np.where(inl, 1.0 / (1.0 + (r / params.mlesac_sigma_m_s) ** 2), 0.0)


def _mlesac_nll(r_MN: np.ndarray, params: EgoVelocityParams, gamma: float = 0.5,
                w_N: np.ndarray | None = None) -> np.ndarray:
    """MLESAC cost per hypothesis: ``-sum_i w_i log(gamma N(r_i; 0, s^2) + (1 - gamma) / span)``
    (``w_i`` = 1 without object weights)."""
    s = params.mlesac_sigma_m_s
    g = gamma / (np.sqrt(2 * np.pi) * s) * np.exp(-0.5 * (r_MN / s) ** 2)
    ll = np.log(g + (1 - gamma) / params.mlesac_outlier_span_m_s)
    return -(ll.sum(axis=-1) if w_N is None else ll @ w_N)


def _minimal_hypotheses(H: np.ndarray, y: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """``m`` motions ``v = H_m^{-1} y_m`` from minimal sets of ``k`` rows (batched solve; singular or
    repeated-index sets, ``|det H_m| <= 1e-6``, dropped): (M', k)."""
    n, k = H.shape
    idx_Mk = rng.integers(0, n, size=(m, k))
    A_Mkk, b_Mk = H[idx_Mk], y[idx_Mk]
    good = np.abs(np.linalg.det(A_Mkk)) > 1e-6
    if not np.any(good):
        raise NoConsensus("every minimal sample is degenerate (directions nearly coplanar)")
    return np.linalg.solve(A_Mkk[good], b_Mk[good][..., None])[..., 0]


def mlesac_wls(H: np.ndarray, y: np.ndarray, params: EgoVelocityParams, rng: np.random.Generator,
               prior: np.ndarray | None = None, w_obj: np.ndarray | None = None):
    """Minimal-sample MLESAC with vectorised scoring, local optimisation and Cauchy IRLS.

    ``M = n_hypotheses`` minimal sets of ``k`` points (``k`` = columns of ``H``) are drawn at
    once; each gives ``v_m = H_m^{-1} y_m`` (batched solve; singular or repeated-index sets,
    ``|det H_m| <= 1e-6``, are dropped);
    residuals ``(M, N)`` are scored by `_mlesac_nll`. The best model's inliers
    (``|r| < mlesac_threshold_m_s``) are refitted by least squares ``n_refine`` times, then by
    IRLS with weights ``1 / (1 + (r / sigma)^2)``.

    ``w_obj`` (N,) weighs each row's vote in the hypothesis score and support (see
    `_object_weights`: a compact cluster of detections, one moving object, counts about as one
    object, not as its many detections); the refinement fits are unweighted by it.
    """
    n, k = H.shape
    v_Mk = _minimal_hypotheses(H, y, params.n_hypotheses, rng)
    r_MN = v_Mk @ H.T - y[None, :]
    best = int(np.argmin(_mlesac_nll(r_MN, params, w_N=w_obj)))
    v = v_Mk[best]
    thr = params.mlesac_threshold_m_s
    # Ambiguity: a clearly different motion that explains nearly as many detections (e.g. a person
    # walking beside a wall seen head-on: the wall fits both, the walker tips the balance).
    w_N = np.ones(n) if w_obj is None else w_obj
    support = (np.abs(r_MN) < thr) @ w_N
    rivals = _rivals(H, v, v_Mk, support, support[best], params)
    if np.any(rivals) and prior is not None and np.all(np.isfinite(prior)):
        # with a prior (the previous frame's estimate), take the well-supported motion closest to it
        cand = np.flatnonzero(support >= params.ambiguity_support_ratio * support[best])
        best = int(cand[np.argmin(np.linalg.norm(v_Mk[cand] - np.asarray(prior, float)[: v_Mk.shape[1]], axis=1))])
        v = v_Mk[best]
    elif np.any(rivals) and params.reject_ambiguous:
        split = _split_rival(H, y, v, v_Mk[rivals], params, w_N)
        if split is not None:
            raise AmbiguousConsensus(split[1] + ", no prior")
    inl = np.abs(r_MN[best]) < thr
    for _ in range(params.n_refine):
        if inl.sum() < k:
            raise NoConsensus(f"best hypothesis has {int(inl.sum())} inliers")
        v = _lstsq(H[inl], y[inl])
        inl = np.abs(H @ v - y) < thr
    w = np.zeros(n)
    for _ in range(3):
        if inl.sum() < k:
            raise NoConsensus(f"refined model has {int(inl.sum())} inliers")
        r = H @ v - y
        w = _cauchy_weights(r, inl, params)
        v = _lstsq(H[inl], y[inl], w[inl])
        inl = np.abs(H @ v - y) < thr
    r = H @ v - y
    w = _cauchy_weights(r, inl, params)
    return v, inl, w


def _rivals(H: np.ndarray, v: np.ndarray, v_Mk: np.ndarray, support_M: np.ndarray, support_v: float,
            params: EgoVelocityParams) -> np.ndarray:
    """Which hypotheses ``v_Mk`` rival ``v``: supported at least ``ambiguity_support_ratio`` as well
    (``support_M`` against ``support_v``) and distinct, i.e. they disagree on the detections' Doppler
    by more than ``ambiguity_separation_m_s`` rms over all of them, not merely along a direction the
    geometry barely observes (that is the covariance's business)."""
    gap = np.sqrt(np.mean(((v_Mk - v) @ H.T) ** 2, axis=1))
    return (gap > params.ambiguity_separation_m_s) & (support_M >= params.ambiguity_support_ratio * support_v)


def _split_rival(H: np.ndarray, y: np.ndarray, v: np.ndarray, rivals_Rk: np.ndarray, params: EgoVelocityParams,
                 w_N: np.ndarray) -> tuple[np.ndarray, str] | None:
    """The rival motion that splits the scene with the best motion ``v``, and a description; or None.

    Most rivals share the best's inliers and differ by a detection or two. A split is a rival whose
    own part of the scene (the object weight of detections it explains and ``v`` does not) weighs
    at least ``ambiguity_split_ratio`` of the best's own part and at least ``ambiguity_min_own``
    objects: a walker's cloud against the static scene, one frame cannot tell which is the world.
    The rival with the largest own part and ``v`` are each refitted on their inliers first (raw
    minimal-sample hypotheses are noisy), and must still disagree by ``ambiguity_separation_m_s``.
    "Explains": residual under ``mlesac_threshold_m_s``.
    """
    thr = params.mlesac_threshold_m_s
    in_RN = np.abs(rivals_Rk @ H.T - y[None, :]) < thr
    in_b = np.abs(H @ v - y) < thr
    j = int(np.argmax((in_RN & ~in_b) @ w_N))

    def refit(u: np.ndarray) -> np.ndarray:
        for _ in range(2):
            inl = np.abs(H @ u - y) < thr
            if inl.sum() <= H.shape[1]:
                break
            u = _lstsq(H[inl], y[inl])
        return u

    vb, vr = refit(v), refit(rivals_Rk[j])
    if not np.sqrt(np.mean(((vr - vb) @ H.T) ** 2)) > params.ambiguity_separation_m_s:
        return None
    in_b, in_r = np.abs(H @ vb - y) < thr, np.abs(H @ vr - y) < thr
    own_b, own_r = float(w_N @ (in_b & ~in_r)), float(w_N @ (in_r & ~in_b))
    if own_r >= params.ambiguity_split_ratio * own_b and own_r >= params.ambiguity_min_own:
        return vr, (f"motions {np.round(vb, 2).tolist()} and {np.round(vr, 2).tolist()} m/s each explain a part of "
                    f"the scene the other does not ({own_b:.1f} and {own_r:.1f} objects)")
    return None


def _split_gate(H: np.ndarray, y: np.ndarray, v: np.ndarray, params: EgoVelocityParams, rng: np.random.Generator,
                w_N: np.ndarray, prior: np.ndarray | None) -> str | None:
    """For a consensus found elsewhere (the paper's RANSAC): draw ``n_hypotheses`` minimal-sample
    rivals (at least ``ambiguity_support_ratio`` of ``v``'s support, Doppler rms more than
    ``ambiguity_separation_m_s`` away) and test them with `_split_rival`. Returns why the frame is
    ambiguous, or None: no split, or a prior (``prior``) that is closer to ``v`` than to the rival."""
    thr = params.mlesac_threshold_m_s
    try:
        v_Mk = _minimal_hypotheses(H, y, params.n_hypotheses, rng)
    except NoConsensus:
        return None
    support = (np.abs(v_Mk @ H.T - y[None, :]) < thr) @ w_N
    rivals = _rivals(H, v, v_Mk, support, float((np.abs(H @ v - y) < thr) @ w_N), params)
    if not np.any(rivals):
        return None
    split = _split_rival(H, y, v, v_Mk[rivals], params, w_N)
    if split is None:
        return None
    if prior is not None and np.all(np.isfinite(prior)):
        p = np.asarray(prior, float)[: H.shape[1]]
        if np.linalg.norm(v - p) <= np.linalg.norm(split[0] - p):
            return None
        return split[1] + ", the prior is nearer the other"
    return split[1] + ", no prior"


@dataclass(frozen=True)
class SolverSpec:
    """A registry entry: the robust core, whether planar (``v_z = 0``), whether ``R^2`` is gated,
    whether it uses the floor hypothesis (needs ``radar_height_m``)."""

    core: EgoVelocitySolver
    planar: bool
    gate_r2: bool
    ground: bool = False


def ground_rows(u_N3: np.ndarray, range_N: np.ndarray, radar_height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Direction hypotheses for an azimuth-only radar over a flat floor.

    Such a radar measures only ``u_y`` (the sine of the cone angle) and places every detection at
    ``z = 0``. A detection at range ``r`` is either level with the radar (``u = (sqrt(1 - u_y^2),
    u_y, 0)``) or on the floor ``h`` below it, where its elevation is known,
    ``u_z = -h / r``, ``u_x = sqrt(1 - u_y^2 - u_z^2)`` (when real). Floor returns dominate a forward
    radar's clutter, and they are what makes ``v_z`` observable, and what biases a level-only fit
    in climbs and descents. Returns the stacked rows ``H`` (n_rows, 3) and the detection index of
    each row (a floor row only where the floor hypothesis is geometrically possible).
    """
    n = u_N3.shape[0]
    s = u_N3[:, 1]
    level = np.c_[np.sqrt(np.clip(1.0 - s**2, 0.0, 1.0)), s, np.zeros(n)]
    uz = -radar_height_m / range_N
    ux2 = 1.0 - s**2 - uz**2
    ok = ux2 > 0.0
    floor = np.c_[np.sqrt(np.where(ok, ux2, 0.0)), s, uz][ok]
    return np.vstack([level, floor]), np.concatenate([np.arange(n), np.flatnonzero(ok)])


SOLVERS: dict[EgoSolver, SolverSpec] = {
    EgoSolver.RANSAC_LSQ_3D: SolverSpec(ransac_lsq, planar=False, gate_r2=True),
    EgoSolver.RANSAC_LSQ_2D: SolverSpec(ransac_lsq, planar=True, gate_r2=True),
    EgoSolver.MLESAC_WLS_3D: SolverSpec(mlesac_wls, planar=False, gate_r2=False),
    EgoSolver.MLESAC_WLS_2D: SolverSpec(mlesac_wls, planar=True, gate_r2=False),
    EgoSolver.MLESAC_WLS_GROUND: SolverSpec(mlesac_wls, planar=False, gate_r2=False, ground=True),
}


def _embed_cov(cov_kk: np.ndarray, planar: bool, vz_var: float) -> np.ndarray:
    if not planar:
        return cov_kk
    cov = np.zeros((3, 3))
    cov[:2, :2] = cov_kk
    cov[2, 2] = vz_var
    return cov


def estimate_quality(inlier_ratio: float, cov_33: np.ndarray) -> float:
    """0..1: inlier ratio times ``exp(-sigma_xy / 0.05 m/s)``, ``sigma_xy`` the planar 1-sigma."""
    s = float(np.sqrt(max(0.0, cov_33[0, 0] + cov_33[1, 1])))
    return float(np.clip(inlier_ratio * np.exp(-s / 0.05), 0.0, 1.0))


def _object_weights(p_N3: np.ndarray, cell_m: float) -> np.ndarray:
    """``1 / n`` for each detection, ``n`` the detections in its ``cell_m`` grid cell (x, y, z)."""
    # one int64 key per cell (21 bits an axis: +/-1e6 cells, +/-500 km at 0.5 m), so the grouping is
    # a 1-D unique (np.unique over rows is several times slower)
    cells = np.clip(np.floor(p_N3 / cell_m), -(2**20), 2**20 - 1).astype(np.int64) + 2**20
    key = (cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    return 1.0 / counts[inverse.reshape(-1)]


def _zero_velocity(cloud: PreparedCloud, planar: bool, params: EgoVelocityParams, solver: str,
                   rival_support: float | None = None) -> VelocityEstimate | None:
    """Hover: most ``|d|`` within ``k`` Doppler bins -> the least-squares fit of those points
    (sub-bin, near 0); covariance by object as the consensus's (``object_covariance``; without it
    ``(res/2)^2 (H^T H)^-1``).

    ``rival_support`` (a consensus's support: the object weights of its inliers whose residual is
    within ``zero_velocity_k`` resolutions) replaces "most" by "as many objects as that
    consensus": zero velocity is declared when the near-zero points' object weights add up to at
    least ``ambiguity_support_ratio`` of it (see `estimate_ego_velocity`).

    Directions the near-zero points do not observe (eigenvalues of ``H^T H`` below
    ``1 / max_condition^2`` of the largest: the front radar's missing elevation, or the lateral
    axis of detections all near the boresight) are not claimed to be at rest: they get 0 with
    the wide prior variance ``planar_vz_var_m2_s2``, so a fusion or the autopilot takes them from
    elsewhere. A fit that is not small (above ``2 k`` resolutions) is not a hover: ``None``, and
    the consensus fit decides.
    """
    res = params.doppler_resolution_m_s
    near = np.abs(cloud.y_N) <= params.zero_velocity_k * res
    frac = float(near.mean())
    w = cloud.w_N
    frac_obj = float(np.sum(w[near]) / np.sum(w))
    if near.sum() < params.min_inliers:
        return None
    if rival_support is not None:
        if np.sum(w[near]) < params.ambiguity_support_ratio * rival_support:
            return None
        frac = frac_obj
    else:
        # counted by object too, not by detection only: a person walking through the view is one
        # compact cluster of 15-60 detections, the static scene is spread over many cells;
        # without this a walker outnumbered the near-zero points, the consensus fit took over
        # and, with the lateral axis poorly observed near the boresight, fitted 0.3 m/s of
        # sideways velocity to the walker plus the static points at hover (PX4 hold, docs/px4.md)
        if frac < params.zero_velocity_fraction:
            frac = max(frac, frac_obj)
        if frac < params.zero_velocity_fraction:
            return None
    H = cloud.u_N3[near][:, :2] if planar else cloud.u_N3[near]
    lam, Q = np.linalg.eigh(H.T @ H)
    if not (np.all(np.isfinite(lam)) and lam[-1] > 0):
        return None
    seen = lam > lam[-1] / params.max_condition**2
    lam_seen = np.where(seen, lam, 1.0)
    # below a Doppler bin the velocity is not zero, only small: the least-squares fit of the
    # near-zero points keeps the sub-bin information (rounded Dopplers of points at different
    # angles dither it) instead of a dead band the position loop would drift inside
    v_k = Q @ np.where(seen, (Q.T @ (H.T @ cloud.y_N[near])) / lam_seen, 0.0)
    if not (np.all(np.isfinite(v_k)) and np.linalg.norm(v_k) <= 2.0 * params.zero_velocity_k * res):
        return None
    if params.object_covariance:
        # as the consensus's covariance: each object one measurement, good to about a Doppler bin
        # (its detections share the peak cell's error). Counting every near-zero detection as an
        # independent (res/2)-error measurement made the forward sigma 2.6 x too small: normalised
        # forward error^2 median 3.0 over hold-like frames, 57 % within 2 sigma (PX4 holds: ~3)
        r = H @ v_k - cloud.y_N[near]
        sigma2 = max(float(np.sum(r**2) / max(r.size - int(seen.sum()), 1.0)), res**2)
        w = _object_weights(cloud.p_N3[near], params.object_cell_m)
        lam_w, Q_w = np.linalg.eigh((H * w[:, None]).T @ H)
        seen_w = lam_w > lam_w[-1] / params.max_condition**2
        cov_kk = (Q_w * np.where(seen_w, sigma2 / np.where(seen_w, lam_w, 1.0), params.planar_vz_var_m2_s2)) @ Q_w.T
    else:
        cov_kk = (Q * np.where(seen, (res / 2) ** 2 / lam_seen, params.planar_vz_var_m2_s2)) @ Q.T
    cond = float(np.sqrt(lam[-1] / lam[seen].min()))
    v = np.zeros(3)
    v[: H.shape[1]] = v_k
    cov = _embed_cov(cov_kk, planar, params.planar_vz_var_m2_s2)
    inliers = np.zeros(cloud.n_input, bool)
    inliers[cloud.rows_N[near]] = True
    return VelocityEstimate(
        v_R_m_s=v, covariance=cov, inliers=inliers, quality=estimate_quality(frac, cov), valid=True, reason="",
        n_inliers=int(near.sum()), inlier_ratio=frac, solver=solver, zero_velocity=True,
        condition=cond,
    )


@functools.lru_cache(maxsize=512)
def _f_critical(p: float, dof: int) -> float:
    """Upper ``p`` critical value of F(1, dof) (cached: the inlier count repeats frame to frame)."""
    return float(f_dist.ppf(1.0 - p, 1, dof))


def _ground_fit(H_all: np.ndarray, owner: np.ndarray, y: np.ndarray, params: EgoVelocityParams,
                rng: np.random.Generator, prior: np.ndarray | None, start: np.ndarray | None = None,
                w_obj: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Floor-aware fit on `ground_rows` (``H_all`` may drop the v_z column).

    MLESAC over all rows (or start from ``start``), then alternate: each detection takes the row
    that fits it better, a Cauchy WLS on one row per detection (both rows of a floor point would
    double-count it). Returns ``(H, v, inliers, w, cost)``, ``cost`` the truncated (MSAC) sum of
    squared residuals over the detections.
    """
    if start is not None:
        v_k = np.asarray(start, float)
    else:
        v_k = mlesac_wls(H_all, y[owner], params, rng, prior=prior, w_obj=None if w_obj is None else w_obj[owner])[0]
    # `ground_rows`' layout: the n level rows first (row i is detection i's), then the floor rows
    n = y.shape[0]
    if not np.array_equal(owner[:n], np.arange(n)):
        raise ValueError("_ground_fit needs ground_rows' layout: one level row per detection first")
    H_lvl = H_all[:n]
    H_flr = H_lvl.copy()
    H_flr[owner[n:]] = H_all[n:]
    has_floor = np.zeros(n, bool)
    has_floor[owner[n:]] = True
    for _ in range(params.n_refine + 3):
        # each detection takes the row that fits it better (the level one on a tie)
        floor_better = has_floor & (np.abs(H_flr @ v_k - y) < np.abs(H_lvl @ v_k - y))
        H = np.where(floor_better[:, None], H_flr, H_lvl)
        r = H @ v_k - y
        inl = np.abs(r) < params.mlesac_threshold_m_s
        if inl.sum() < 3:
            raise NoConsensus(f"ground fit has {int(inl.sum())} inliers")
        w = _cauchy_weights(r, inl, params)
        v_k = _lstsq(H[inl], y[inl], w[inl])
    r = H @ v_k - y
    inl = np.abs(r) < params.mlesac_threshold_m_s
    w = _cauchy_weights(r, inl, params)
    return H, v_k, inl, w, float(np.sum(np.minimum(r**2, params.mlesac_threshold_m_s**2)))


def estimate_ego_velocity(
    points: np.ndarray,
    solver: EgoSolver | str = BEST_SOLVER,
    params: EgoVelocityParams | None = None,
    rng: np.random.Generator | None = None,
    *,
    radar_height_m: float | None = None,
    prior_v_R_m_s: np.ndarray | None = None,
) -> VelocityEstimate:
    """Radar velocity (radar frame) from one point cloud; never raises on bad data.

    Parameters
    ----------
    points : (N, 4 or 5) ``[x, y, z, radial_velocity_m_s, (snr_db)]`` in the radar frame [m, m/s].
    solver : an `EgoSolver` (or its value string).
    params : `EgoVelocityParams`; defaults to the paper's thresholds.
    rng : generator for the random sampling; a fixed seed (0) when omitted, so runs repeat.
    radar_height_m : the radar's height above the floor (for `EgoSolver.MLESAC_WLS_GROUND`; without
        it that solver falls back to the planar fit and says so in ``solver``).
    prior_v_R_m_s : the previous frame's estimate (radar frame); MLESAC solvers use it only to
        choose between ambiguous consensus sets (see `EgoVelocityParams.ambiguity_support_ratio`).

    Returns
    -------
    VelocityEstimate
        ``valid`` only if the gates pass; then ``v_R_m_s`` and ``covariance`` are finite.
    """
    params = params or EgoVelocityParams()
    rng = rng if rng is not None else np.random.default_rng(0)
    try:
        key = EgoSolver(getattr(solver, "value", solver))
    except ValueError:
        raise ValueError(f"unknown ego-velocity solver {solver!r}; known: {', '.join(s.value for s in EgoSolver)}") from None
    spec = SOLVERS[key]
    name = key.value
    if spec.ground and not (radar_height_m is not None and np.isfinite(radar_height_m) and radar_height_m > 0):
        key, spec, name = EgoSolver.MLESAC_WLS_2D, SOLVERS[EgoSolver.MLESAC_WLS_2D], f"{key.value}:planar_fallback"
    cloud = prepare_points(points, params)
    if not isinstance(cloud, PreparedCloud):
        reason, detail, n_rows = cloud
        return invalid_estimate(n_rows, reason, name, detail)
    zv = _zero_velocity(cloud, spec.planar, params, name)
    if zv is not None:
        return zv
    planar = spec.planar
    H = cloud.u_N3[:, :2] if planar else cloud.u_N3
    y = cloud.y_N
    n = H.shape[0]
    w_obj = cloud.w_N if params.object_votes else None
    prior = None if prior_v_R_m_s is None else np.asarray(prior_v_R_m_s, float)
    try:
        with np.errstate(all="ignore"):
            if spec.ground:
                rng_N = np.linalg.norm(cloud.p_N3, axis=1)
                H_all, owner = ground_rows(cloud.u_N3, rng_N, float(radar_height_m))
                # the 3-unknown floor model has a free level/floor choice per detection and fits
                # noise with it (v_z of several cm/s in level flight, leaking into v_x, v_y); it is
                # kept only when an F-test says its v_z explains the Doppler significantly better
                # than the same floor-aware model with v_z = 0 (a climb or descent: floor returns
                # the level model cannot fit)
                H, v_k, inl, w, cost3 = _ground_fit(H_all, owner, y, params, rng, prior, w_obj=w_obj)
                try:  # nested: the same consensus, refitted with v_z = 0
                    fit2 = _ground_fit(H_all[:, :2], owner, y, params, rng, None, start=v_k[:2])
                except (NoConsensus, np.linalg.LinAlgError):
                    fit2 = None
                if fit2 is not None:
                    dof = max(int(inl.sum()) - 3, 1)
                    f_stat = (fit2[4] - cost3) / max(cost3 / dof, 1e-12)
                    if not f_stat > _f_critical(params.ground_vz_test_p, dof):
                        H, v_k, inl, w, _ = fit2
                        planar = True
                        name = f"{key.value}:level"
            elif spec.core is mlesac_wls:
                v_k, inl, w = spec.core(H, y, params, rng, prior=None if prior is None else prior[: H.shape[1]], w_obj=w_obj)
            else:
                v_k, inl, w = spec.core(H, y, params, rng)
    except AmbiguousConsensus as e:
        return invalid_estimate(cloud.n_input, EgoReason.AMBIGUOUS, name, str(e))
    except (NoConsensus, np.linalg.LinAlgError) as e:
        zv = _zero_velocity(cloud, planar, params, name, rival_support=0.0) if spec.gate_r2 else None
        return zv if zv is not None else invalid_estimate(cloud.n_input, EgoReason.NO_CONSENSUS, name, str(e))
    if spec.gate_r2:
        # the paper's RANSAC counts detections: at hover its consensus is either v ~ 0, which the
        # R^2 gate then rejects (zero Doppler leaves nothing to explain), or a walker's compact
        # cluster plus the static points near the boresight (where lateral motion hardly shows),
        # which R^2 accepts. Zero velocity is its rival hypothesis: hover when the near-zero
        # points carry as many objects as the consensus, both scored alike (objects within
        # zero_velocity_k Doppler bins; the consensus's own 0.15 m/s threshold is six bins, at
        # which zero velocity would also explain most of a slow lateral pass). The MLESAC
        # solvers weigh objects in their own consensus
        with np.errstate(all="ignore"):
            tight = inl & (np.abs(H @ v_k - y) <= params.zero_velocity_k * params.doppler_resolution_m_s)
        zv = _zero_velocity(cloud, planar, params, name, rival_support=float(np.sum(cloud.w_N[tight])))
        if zv is not None:
            return zv
        if params.reject_ambiguous:  # the split test MLESAC does inside, on the paper's consensus
            with np.errstate(all="ignore"):
                why = _split_gate(H, y, v_k, params, rng, cloud.w_N, prior)
            if why is not None:
                return invalid_estimate(cloud.n_input, EgoReason.AMBIGUOUS, name, why)
    n_in = int(inl.sum())
    ratio = n_in / n
    inliers = np.zeros(cloud.n_input, bool)
    inliers[cloud.rows_N[inl]] = True
    common = dict(n_inliers=n_in, inlier_ratio=ratio)
    if n_in < params.min_inliers:
        return invalid_estimate(cloud.n_input, EgoReason.TOO_FEW_INLIERS, name, f"{n_in} < {params.min_inliers}", **common)
    if ratio < params.min_inlier_ratio:
        return invalid_estimate(cloud.n_input, EgoReason.LOW_INLIER_RATIO, name, f"{ratio:.2f} < {params.min_inlier_ratio}", **common)
    H_in, y_in, w_in = H[inl], y[inl], w[inl]
    with np.errstate(all="ignore"):
        cond = float(np.linalg.cond(H_in))
        r_in = H_in @ v_k - y_in
        ss_res = float(np.sum(r_in**2))
        ss_tot = float(np.sum((y_in - y_in.mean()) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan")
    common.update(r2=r2, condition=cond)
    if not np.isfinite(cond) or cond > params.max_condition:
        return invalid_estimate(cloud.n_input, EgoReason.ILL_CONDITIONED, name, f"cond(H) = {cond:.3g} > {params.max_condition}", **common)
    if spec.gate_r2 and not (r2 >= params.min_r2):
        return invalid_estimate(cloud.n_input, EgoReason.LOW_R2, name, f"R^2 = {r2:.3f} < {params.min_r2}", **common)
    k = H.shape[1]
    sw = w_in / max(w_in.max(), 1e-12)
    # by object: the detections of one object are not independent measurements: a strong return's
    # Doppler main lobe (+/-2 bins under the Hann window) and its angle spread give several
    # detections whose errors are one error; each 0.5 m cell of inliers carries the information of
    # one detection, whose Doppler is good to about a bin (not the 1/sqrt(12) bin of a peak cell)
    floor2 = params.doppler_resolution_m_s**2 / (1 if params.object_covariance else 12)
    sigma2 = max(float(np.sum(sw * r_in**2) / max(np.sum(sw) - k, 1.0)), floor2)
    if params.object_covariance:
        sw = sw * _object_weights(cloud.p_N3[inl], params.object_cell_m)
    with np.errstate(all="ignore"):
        cov_kk = sigma2 * np.linalg.inv((H_in * sw[:, None]).T @ H_in)
    v = np.zeros(3)
    v[:k] = v_k
    cov = _embed_cov(cov_kk, planar, params.planar_vz_var_m2_s2)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(cov))):
        return invalid_estimate(cloud.n_input, EgoReason.NOT_FINITE, name, "non-finite solution", **common)
    speed = float(np.linalg.norm(v))
    if speed > params.max_speed_m_s:
        return invalid_estimate(cloud.n_input, EgoReason.IMPLAUSIBLE_SPEED, name, f"|v| = {speed:.2f} m/s > {params.max_speed_m_s}", **common)
    sigma_worst = float(np.sqrt(max(np.linalg.eigvalsh(cov_kk).max(), 0.0)))
    if sigma_worst > params.max_sigma_m_s:
        return invalid_estimate(cloud.n_input, EgoReason.TOO_UNCERTAIN, name, f"worst-direction sigma {sigma_worst:.3f} m/s > {params.max_sigma_m_s}", **common)
    return VelocityEstimate(
        v_R_m_s=v, covariance=cov, inliers=inliers, quality=estimate_quality(ratio, cov), valid=True, reason="",
        solver=name, **common,
    )


def radar_velocity_measurement(t_s: float, est: VelocityEstimate) -> RadarVelocityMeasurement:
    """``est`` as the EKF's radar-velocity measurement at ``t_s`` (its validity time): the velocity
    and the solver's covariance as they are; an invalid estimate stays invalid (never a number)."""
    return RadarVelocityMeasurement(t_s=float(t_s), v_R_m_s=np.asarray(est.v_R_m_s, float),
                                    covariance_m2_s2=np.asarray(est.covariance, float), valid=bool(est.valid),
                                    reason=est.reason, quality=float(est.quality))
