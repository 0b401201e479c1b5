"""Ego-velocity solvers on synthetic clouds with known radar velocity, outliers, hover and bad input."""

from __future__ import annotations


import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from uavsar.ego_velocity import (
    BEST_SOLVER,
    PAPER_SOLVER,
    SOLVERS,
    EgoReason,
    EgoSolver,
    EgoVelocityParams,
    estimate_ego_velocity,
)
from uavsar.radar_config import iwr1843

RADAR = iwr1843()
RES_M_S = RADAR.velocity_resolution_m_s  # 0.024 m/s
V_MAX_M_S = RADAR.max_velocity_m_s  # 1.22 m/s
PARAMS = EgoVelocityParams(doppler_resolution_m_s=RES_M_S)


def _directions(rng, n, az_deg=50.0, el_deg=(-15.0, 15.0)):
    az = np.deg2rad(rng.uniform(-az_deg, az_deg, n))
    el = np.deg2rad(rng.uniform(*el_deg, n))
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def make_test_cloud(
    v_R_m_s,
    rng: np.random.Generator,
    *,
    n_static: int = 150,
    sigma_m_s: float = 0.01,
    spurious_fraction: float = 0.10,
    person: bool = True,
    n_ghosts: int = 10,
    el_deg=(-15.0, 15.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Test helper: a static scene seen by a radar moving at ``v_R_m_s``, plus outliers.

    Static points: random directions in the IWR1843 field of view (+/-50 deg az), range 1-10 m,
    Doppler from eq. (1) ``d = -u . v`` plus Gaussian noise, quantised to the Doppler bin.
    Outliers: a walking person (15 points around 4 m, 10 deg, moving 1.2 m/s to the left and
    0.6 m/s away from the radar), multipath ghosts (a static point's Doppler reported at its mirror
    image behind a wall at y = -3 m), and ``spurious_fraction`` uniform detections.
    Returns (N, 5) ``[x, y, z, d, snr_db]`` and the label of each row: 0 static, 1 person,
    2 ghost, 3 spurious.
    """
    v = np.asarray(v_R_m_s, float)

    def quantise(d):
        return np.round(d / RES_M_S) * RES_M_S

    u = _directions(rng, n_static, el_deg=el_deg)
    p = u * rng.uniform(1.0, 10.0, (n_static, 1))
    d = quantise(-(u @ v) + sigma_m_s * rng.standard_normal(n_static))
    parts = [np.column_stack([p, d])]
    truth = [np.zeros(n_static, int)]
    if person:
        c = 4.0 * np.array([np.cos(np.deg2rad(10)), np.sin(np.deg2rad(10)), 0.0])
        pp = c + rng.normal(0, [0.15, 0.15, 0.4], (15, 3))
        up = pp / np.linalg.norm(pp, axis=1, keepdims=True)
        v_person = np.array([0.6, 1.2, 0.0])
        parts.append(np.column_stack([pp, quantise(-(up @ (v - v_person)))]))
        truth.append(np.full(15, 1))
    if n_ghosts:
        src = p[:n_ghosts]
        ghost = src.copy()
        ghost[:, 1] = -6.0 - src[:, 1]  # mirror in the wall y = -3 m
        parts.append(np.column_stack([ghost, d[:n_ghosts]]))
        truth.append(np.full(n_ghosts, 2))
    n_sp = int(round(spurious_fraction * sum(len(t) for t in truth) / (1 - spurious_fraction)))
    if n_sp:
        ps = _directions(rng, n_sp) * rng.uniform(0.5, 12.0, (n_sp, 1))
        parts.append(np.column_stack([ps, rng.uniform(-V_MAX_M_S, V_MAX_M_S, n_sp)]))
        truth.append(np.full(n_sp, 3))
    pts = np.concatenate(parts)
    snr = rng.uniform(10, 30, (len(pts), 1))
    perm = rng.permutation(len(pts))
    return np.hstack([pts, snr])[perm], np.concatenate(truth)[perm]


VELOCITIES = [(0.5, 0.0, 0.0), (0.0, 0.5, 0.0), (0.35, -0.4, 0.0), (-0.3, 0.3, 0.0), (0.7, 0.2, 0.0)]


@pytest.mark.parametrize("solver", [EgoSolver.MLESAC_WLS_3D, EgoSolver.MLESAC_WLS_2D])
def test_best_solvers_recover_velocity_with_outliers(solver):
    """|v_hat - v| < 0.03 m/s (each component) with a walking person, ghosts and 10 % spurious points.

    150 inliers with ~0.012 m/s Doppler noise (0.01 Gaussian + 0.024/sqrt(12) quantisation):
    the least-squares sigma per component is ~0.012 / sqrt(150 * 0.1) ~ 0.003 m/s for the
    weakly observed y axis, so 0.03 m/s is 10 sigma: any bias from outliers would show.
    """
    rng = np.random.default_rng(11)
    errs = []
    for v in VELOCITIES:
        pts, truth = make_test_cloud(v, rng)
        est = estimate_ego_velocity(pts, solver, PARAMS, rng)
        assert est.valid, est.reason
        errs.append(np.abs(est.v_R_m_s - v)[:2])
        # static points kept, the person rejected, spurious points kept only by chance inside
        # the +/-0.09 m/s band (0.09 / 1.22 ~ 7 %); ghosts whose Doppler happens to fit are harmless
        assert est.inliers[truth == 0].mean() > 0.9 and est.inliers[truth == 1].mean() < 0.1
        assert est.inliers[truth == 3].mean() < 0.3
        assert np.all(np.isfinite(est.covariance)) and np.all(np.linalg.eigvalsh(est.covariance) > 0)
    assert np.max(errs) < 0.03, np.max(errs)


@pytest.mark.parametrize("solver", [EgoSolver.RANSAC_LSQ_2D, EgoSolver.RANSAC_LSQ_3D])
def test_paper_ransac_solver_recovers_velocity(solver):
    """The paper's RANSAC + LSQ: planar error < 0.063 m/s (the paper's MAE) with the same outliers.

    Its 0.15 m/s threshold lets some outliers into the final least squares, so it is allowed
    the paper's own figure, not the 0.03 of the better solver.
    """
    rng = np.random.default_rng(12)
    errs = []
    for v in VELOCITIES[1:]:  # lateral and angled, as the paper flew; pure forward: next test
        pts, _ = make_test_cloud(v, rng)
        est = estimate_ego_velocity(pts, solver, PARAMS, rng)
        assert est.valid, est.reason
        assert est.r2 >= 0.6 and est.condition <= PARAMS.max_condition
        errs.append(np.linalg.norm(est.v_R_m_s[:2] - np.asarray(v)[:2]))
    assert np.mean(errs) < 0.063, errs


def test_paper_r2_gate_rejects_slow_forward_flight_best_solver_does_not():
    """Slow forward flight: Doppler ``-u_x v_x`` varies little over the FOV, so the centred R^2 of
    the paper's gate is low (~0.1) although the fit is right; the better solver, gated on
    conditioning and inliers instead, still returns v within 0.03 m/s."""
    rng = np.random.default_rng(18)
    pts, _ = make_test_cloud((0.1, 0.0, 0.0), rng)
    paper = estimate_ego_velocity(pts, EgoSolver.RANSAC_LSQ_2D, PARAMS, rng)
    assert not paper.valid and paper.reason.startswith(EgoReason.LOW_R2.value)
    best = estimate_ego_velocity(pts, BEST_SOLVER, PARAMS, rng)
    assert best.valid and np.max(np.abs(best.v_R_m_s[:2] - (0.1, 0.0))) < 0.03


def test_2d_vs_3d_fit_when_climbing_over_the_ground():
    """Climbing at 0.4 m/s seeing mostly the ground (elevation -30..-5 deg): 3-D recovers v_z, 2-D is biased.

    The planar model forces v_z = 0, so ``u_z v_z`` (u_z < 0 for all points) leaks into v_x.
    """
    rng = np.random.default_rng(13)
    v = np.array([0.4, 0.2, 0.4])
    pts, _ = make_test_cloud(v, rng, el_deg=(-30.0, -5.0), n_ghosts=0)
    e3 = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_3D, PARAMS, rng)
    e2 = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_2D, PARAMS, rng)
    assert e3.valid and np.max(np.abs(e3.v_R_m_s - v)) < 0.05
    assert e2.v_R_m_s[2] == 0.0 if e2.valid else True
    err2 = np.linalg.norm(e2.v_R_m_s[:2] - v[:2]) if e2.valid else np.inf
    assert err2 > 3 * np.linalg.norm(e3.v_R_m_s[:2] - v[:2])
    # with v_z = 0 both agree
    pts, _ = make_test_cloud((0.4, 0.2, 0.0), rng)
    a = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_3D, PARAMS, rng)
    b = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_2D, PARAMS, rng)
    assert np.linalg.norm(a.v_R_m_s[:2] - b.v_R_m_s[:2]) < 0.02


@pytest.mark.parametrize("solver", list(EgoSolver))
def test_hover_gives_zero_velocity(solver):
    """At hover |d| of the static points is within a Doppler bin: v near 0 (far below a bin), valid, covariance from the resolution."""
    rng = np.random.default_rng(14)
    pts, _ = make_test_cloud((0.0, 0.0, 0.0), rng, sigma_m_s=0.005)
    est = estimate_ego_velocity(pts, solver, PARAMS, rng)
    assert est.valid and est.zero_velocity
    assert np.linalg.norm(est.v_R_m_s) < RES_M_S / 4
    sx = np.sqrt(est.covariance[0, 0])
    assert 0.0 < sx < RES_M_S  # of the order of a resolution over sqrt(N), finite
    # moving at 0.3 m/s is not mistaken for hover
    pts, _ = make_test_cloud((0.3, 0.0, 0.0), rng)
    assert not estimate_ego_velocity(pts, solver, PARAMS, rng).zero_velocity


@pytest.mark.parametrize("solver", list(EgoSolver))
@pytest.mark.parametrize("v_R", [(0.02, 0.0, 0.0), (-0.015, 0.012, 0.0), (0.0, -0.02, 0.0)])
def test_sub_bin_velocity_is_not_a_dead_band(solver, v_R):
    """Below one Doppler bin (0.024 m/s) the hover branch still follows the velocity, with its sign.

    A dead band there lets a GPS-denied position loop drift at a few cm/s unseen. The rounded
    Dopplers of points at many angles, with 0.01 m/s of noise, dither the bin: the mean over 20
    clouds is within 0.006 m/s (a quarter bin) of truth per axis.
    """
    rng = np.random.default_rng(16)
    v = np.asarray(v_R, float)
    est = [estimate_ego_velocity(make_test_cloud(v, rng, person=False, n_ghosts=0)[0], solver, PARAMS, rng) for _ in range(20)]
    assert all(e.valid for e in est)
    mean = np.mean([e.v_R_m_s[:2] for e in est], axis=0)
    assert np.max(np.abs(mean - v[:2])) < RES_M_S / 4, (mean, v)


@pytest.mark.parametrize("solver", [EgoSolver.MLESAC_WLS_3D, EgoSolver.MLESAC_WLS_GROUND])
def test_hover_branch_claims_no_rest_where_the_points_do_not_look(solver):
    """An azimuth-only radar (every detection at z = 0) at hover, with its detections within
    +/-10 deg of the boresight, drifting sideways below a Doppler bin: the hover branch must not
    report v_y = 0 with a small sigma (it once did, 0.021 m/s, while PX4 swayed at 0.15 m/s).
    The missing elevation is unobserved (the wide prior variance), and the lateral sigma covers
    the error: over 30 clouds the normalised lateral error stays below 3 sigma.
    """
    rng = np.random.default_rng(21)
    v = np.array([0.004, 0.018, 0.0])
    for _ in range(30):
        pts, _ = make_test_cloud(v, rng, person=False, n_ghosts=0, spurious_fraction=0.0, el_deg=(0.0, 0.0))
        az = np.deg2rad(rng.uniform(-10.0, 10.0, len(pts)))
        r = np.linalg.norm(pts[:, :3], axis=1)
        u = np.c_[np.cos(az), np.sin(az), np.zeros_like(az)]
        pts[:, :3] = u * r[:, None]
        pts[:, 3] = np.round((-(u @ v) + 0.01 * rng.standard_normal(len(u))) / RES_M_S) * RES_M_S
        est = estimate_ego_velocity(pts, solver, PARAMS, rng, radar_height_m=50.0)
        assert est.valid
        if est.zero_velocity:
            assert est.covariance[2, 2] == pytest.approx(PARAMS.planar_vz_var_m2_s2)
        sy = np.sqrt(est.covariance[1, 1])
        assert abs(est.v_R_m_s[1] - v[1]) < 3.0 * sy + 1e-9, (est.v_R_m_s, sy, est.solver)


@pytest.mark.parametrize("solver", [EgoSolver.MLESAC_WLS_2D, EgoSolver.MLESAC_WLS_GROUND])
def test_hover_with_a_large_walker_in_view_is_still_a_hover(solver):
    """At hover, 100 static detections spread over the scene and a person walking across the view
    as one compact cluster of 60 detections (1.2 m/s sideways, 3 m ahead): 62 % of the detections
    are near zero Doppler, under the 70 % of the hover test, but the walker is one object. The
    estimate must stay within a quarter bin of rest (it once fitted the walker, ~0.3 m/s)."""
    rng = np.random.default_rng(22)
    for _ in range(10):
        pts, _ = make_test_cloud((0.0, 0.0, 0.0), rng, n_static=100, person=False, n_ghosts=0, spurious_fraction=0.0)
        c = np.array([3.0, 0.4, 0.0])
        pp = c + rng.normal(0.0, [0.1, 0.1, 0.3], (60, 3))
        up = pp / np.linalg.norm(pp, axis=1, keepdims=True)
        d = np.round(-(up @ -np.array([0.0, 1.2, 0.0])) / RES_M_S) * RES_M_S  # its Doppler at a resting radar
        pts = np.vstack([pts, np.column_stack([pp, d, np.full(60, 20.0)])])
        est = estimate_ego_velocity(pts, solver, PARAMS, rng, radar_height_m=1.5)
        assert est.valid and np.linalg.norm(est.v_R_m_s[:2]) < RES_M_S / 4, (est.v_R_m_s, est.solver, est.zero_velocity)


@pytest.mark.parametrize("solver", [EgoSolver.RANSAC_LSQ_2D, EgoSolver.RANSAC_LSQ_3D])
def test_paper_ransac_hover_with_a_walker_is_a_hover(solver):
    """The paper's RANSAC at hover, seen as in the emulated lab: 35 static detections, a walker
    of 20 spread over about 1 m (several object cells) crossing at 0.9 m/s, 10 % spurious points:
    only ~60 % of the detections are near zero Doppler (under the 70 % hover test). Counting
    detections, RANSAC's consensus is v ~ 0 (R^2 ~ 0: rejected) or the walker plus the static
    points near the boresight (R^2 ~ 0.9: a wrong motion sent on as valid). Zero velocity as the
    rival of the consensus by objects gives a hover in every one of 20 clouds."""
    rng = np.random.default_rng(23)
    for _ in range(20):
        pts, _ = make_test_cloud((0.0, 0.0, 0.0), rng, n_static=35, person=False, n_ghosts=0, spurious_fraction=0.1)
        c = np.array([2.5, -0.3, 0.0])
        pp = c + rng.normal(0.0, [0.4, 0.3, 0.3], (20, 3))
        up = pp / np.linalg.norm(pp, axis=1, keepdims=True)
        d = np.round(-(up @ -np.array([0.3, 0.9, 0.0])) / RES_M_S) * RES_M_S
        pts = np.vstack([pts, np.column_stack([pp, d, np.full(20, 20.0)])])
        est = estimate_ego_velocity(pts, solver, PARAMS, rng)
        assert est.valid and est.zero_velocity, (est.reason, est.v_R_m_s, est.r2)
        # 35 points dither the bin less than 150 do: within a bin, and within 3 sigma of rest
        sigma = np.sqrt(np.diag(est.covariance)[:2])
        assert np.linalg.norm(est.v_R_m_s[:2]) < RES_M_S, (est.v_R_m_s, sigma)
        assert np.all(np.abs(est.v_R_m_s[:2]) < 3.0 * sigma), (est.v_R_m_s, sigma)
    # a slow lateral pass (0.3 m/s: the points within 30 deg of the boresight are within the
    # consensus's 0.15 m/s of zero Doppler) is not a hover
    for _ in range(20):
        pts, _ = make_test_cloud((0.0, 0.3, 0.0), rng, n_static=35, n_ghosts=0)
        est = estimate_ego_velocity(pts, solver, PARAMS, rng)
        assert not est.zero_velocity, est.v_R_m_s


def test_bad_input_flagged_with_reason():
    rng = np.random.default_rng(15)
    good, _ = make_test_cloud((0.5, 0.0, 0.0), rng)
    nan_rows = np.full((50, 5), np.nan)
    dup = np.repeat(good[:1], 60, axis=0)
    inf = good.copy()
    inf[:, 3] = np.inf
    cases = {
        "empty": (np.zeros((0, 5)), EgoReason.TOO_FEW_POINTS),
        "few": (good[:9], EgoReason.TOO_FEW_POINTS),
        "all_nan": (nan_rows, EgoReason.TOO_FEW_POINTS),
        "duplicated": (dup, EgoReason.TOO_FEW_POINTS),
        "inf": (inf, EgoReason.TOO_FEW_POINTS),
        "shape": (good[:, :3], EgoReason.WRONG_SHAPE),
        "1d": (good[0], EgoReason.WRONG_SHAPE),
        "strings": (np.array([["a"] * 5] * 20), EgoReason.WRONG_SHAPE),
    }
    for solver in EgoSolver:
        for name, (pts, reason) in cases.items():
            est = estimate_ego_velocity(pts, solver, PARAMS)
            assert not est.valid and est.reason.startswith(reason.value), (solver, name, est.reason)
            assert np.all(np.isnan(est.v_R_m_s)) and est.quality == 0.0
    # NaN rows mixed into a good cloud are dropped, not fatal; the inlier mask covers the input rows
    mixed = np.vstack([good, nan_rows])
    est = estimate_ego_velocity(mixed, BEST_SOLVER, PARAMS)
    assert est.valid and est.inliers.shape == (len(mixed),) and not est.inliers[len(good):].any()
    with pytest.raises(ValueError, match="unknown ego-velocity solver"):
        estimate_ego_velocity(good, "nope")


def test_same_seed_same_answer():
    rng = np.random.default_rng(16)
    pts, _ = make_test_cloud((0.2, 0.4, 0.0), rng)
    for solver in EgoSolver:
        a = estimate_ego_velocity(pts, solver, PARAMS, np.random.default_rng(1))
        b = estimate_ego_velocity(pts, solver, PARAMS, np.random.default_rng(1))
        np.testing.assert_array_equal(a.v_R_m_s, b.v_R_m_s)


finite_clouds = arrays(
    np.float64,
    st.tuples(st.integers(0, 40), st.sampled_from([4, 5])),
    elements=st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False),
)
any_clouds = arrays(
    np.float64,
    st.tuples(st.integers(0, 40), st.integers(1, 6)),
    elements=st.floats(allow_nan=True, allow_infinity=True),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pts=finite_clouds, solver=st.sampled_from(list(EgoSolver)))
def test_property_finite_input_never_raises_valid_is_finite(pts, solver):
    est = estimate_ego_velocity(pts, solver, PARAMS)
    if est.valid:
        assert np.all(np.isfinite(est.v_R_m_s)) and np.all(np.isfinite(est.covariance))
        assert est.n_inliers >= PARAMS.min_inliers and 0 <= est.quality <= 1
    assert est.inliers.shape == (pts.shape[0],)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pts=any_clouds, solver=st.sampled_from([EgoSolver.MLESAC_WLS_3D, EgoSolver.RANSAC_LSQ_2D]))
def test_property_any_input_never_raises(pts, solver):
    est = estimate_ego_velocity(pts, solver, PARAMS)
    assert not est.valid or np.all(np.isfinite(est.v_R_m_s))


def test_registry_complete():
    assert set(SOLVERS) == set(EgoSolver)
    assert BEST_SOLVER in SOLVERS


def _real_scans(realdata):
    from radar_emulator.realdata import read_ti_mmwave_bag

    log = read_ti_mmwave_bag(realdata / "ti_mmwave_rospkg_demo" / "demo_ti_mmwave_rospkg_format.bag")
    assert log.n_scans == 412
    return log.scans


def _check_all_scans(scans, solver):
    out = []
    for scan in scans:
        est = estimate_ego_velocity(scan.points_N5, solver, EgoVelocityParams())
        if est.valid:
            assert np.all(np.isfinite(est.v_R_m_s)) and np.all(np.isfinite(est.covariance))
        out.append(est)
    return out


def test_realdata_all_scans_best_solvers(realdata):
    """All 412 real IWR6843AOP scans: no exception, valid => finite, most valid, high inlier ratio.

    No ground truth here: the check is of robustness and consistency (the better solver agrees
    with the paper's 3-D RANSAC on the moving scans within 0.1 m/s median).
    """
    scans = _real_scans(realdata)
    best = _check_all_scans(scans, EgoSolver.MLESAC_WLS_3D)
    _check_all_scans(scans, EgoSolver.MLESAC_WLS_2D)
    valid = [e for e in best if e.valid]
    assert len(valid) / len(best) > 0.95
    assert np.median([e.inlier_ratio for e in valid]) > 0.8
    moving = [i for i, e in enumerate(best) if e.valid and not e.zero_velocity][::8]
    paper = [estimate_ego_velocity(scans[i].points_N5, EgoSolver.RANSAC_LSQ_3D) for i in moving]
    diffs = [np.linalg.norm(best[i].v_R_m_s - p.v_R_m_s) for i, p in zip(moving, paper) if p.valid]
    assert len(diffs) > 10 and np.median(diffs) < 0.1, np.median(diffs)


@pytest.mark.slow
def test_realdata_all_scans_paper_solvers(realdata):
    scans = _real_scans(realdata)
    for solver in (EgoSolver.RANSAC_LSQ_3D, EgoSolver.RANSAC_LSQ_2D):
        _check_all_scans(scans, solver)


@pytest.mark.parametrize("solver", [EgoSolver.MLESAC_WLS_2D, EgoSolver.RANSAC_LSQ_2D])
def test_points_in_one_bearing_give_no_estimate_not_a_wild_one(solver):
    """All detections along nearly one bearing leave the cross-bearing velocity unconstrained: the
    fit must come back invalid (too uncertain or implausible), never as a 10 m/s 'valid' value."""
    rng = np.random.default_rng(3)
    n = 40
    az = np.deg2rad(10.0) + rng.normal(0, np.deg2rad(0.3), n)
    r = rng.uniform(2, 6, n)
    pts = np.c_[r * np.cos(az), r * np.sin(az), np.zeros(n)]
    v = np.array([0.0, 0.5, 0.0])
    u = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    d = -(u @ v) + rng.normal(0, 0.03, n)
    est = estimate_ego_velocity(np.c_[pts, d], solver, EgoVelocityParams(doppler_resolution_m_s=0.024), rng)
    assert not est.valid
    assert est.reason.split(":")[0] in {"too_uncertain", "implausible_speed", "ill_conditioned", "low_r2", "no_consensus"}


def test_speed_gate_refuses_aliasing_artefacts():
    rng = np.random.default_rng(4)
    n = 60
    az = rng.uniform(-1.0, 1.0, n)
    pts = np.c_[np.cos(az), np.sin(az), np.zeros(n)] * 3
    u = pts / 3
    v = np.array([0.0, 5.0, 0.0])  # faster than any indoor multirotor here
    est = estimate_ego_velocity(np.c_[pts, -(u @ v)], EgoSolver.MLESAC_WLS_2D, EgoVelocityParams(), rng)
    assert not est.valid and est.reason.startswith("implausible_speed")


def _azimuth_only_cloud(v_R, h_m, rng, n_floor=60, n_level=30):
    """Test helper: what an azimuth-only radar reports of a floor h below it and level clutter.

    True directions have elevation; the radar measures u_y and the range and puts the point at
    z = 0. Radial velocity from eq. (1) plus 1 cm/s noise.
    """
    r = rng.uniform(2, 8, n_floor)
    az = rng.uniform(-1, 1, n_floor)
    rho = np.sqrt(r**2 - h_m**2)
    floor = np.c_[rho * np.cos(az), rho * np.sin(az), np.full(n_floor, -h_m)]
    rw, aw = rng.uniform(2, 8, n_level), rng.uniform(-1, 1, n_level)
    level = np.c_[rw * np.cos(aw), rw * np.sin(aw), rng.uniform(-0.3, 0.3, n_level)]
    p = np.vstack([floor, level])
    rr = np.linalg.norm(p, axis=1)
    u = p / rr[:, None]
    d = -(u @ v_R) + rng.normal(0, 0.01, rr.size)
    return np.c_[rr * np.sqrt(1 - u[:, 1] ** 2), rr * u[:, 1], np.zeros(rr.size), d]


@pytest.mark.parametrize("v", [(0.1, 0.0, -0.3), (0.1, 0.0, 0.3), (0.3, 0.3, 0.0), (0.0, 0.5, 0.0)])
def test_ground_solver_recovers_climbs_an_azimuth_only_radar_cannot_see(v):
    """Climbing or descending, the planar fit reads v_z into v_x through the floor returns; with the
    radar's height the floor-aware fit recovers all three components. Tolerance 0.02 m/s per axis
    (1 cm/s Doppler noise over ~90 points; v_z is weakly observed in level flight: 0.05 there)."""
    rng = np.random.default_rng(7)
    v = np.array(v)
    pts = _azimuth_only_cloud(v, 1.5, rng)
    params = EgoVelocityParams(doppler_resolution_m_s=0.024)
    est = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_GROUND, params, np.random.default_rng(1), radar_height_m=1.5)
    assert est.valid
    assert np.all(np.abs(est.v_R_m_s[:2] - v[:2]) < 0.02)
    assert abs(est.v_R_m_s[2] - v[2]) < (0.02 if v[2] != 0 else 0.05)
    planar = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_2D, params, np.random.default_rng(1))
    if v[2] != 0:
        assert abs(planar.v_R_m_s[0] - v[0]) > 3 * abs(est.v_R_m_s[0] - v[0])


def test_ground_solver_without_height_falls_back_to_planar_and_says_so():
    pts = _azimuth_only_cloud(np.array([0.0, 0.5, 0.0]), 1.5, np.random.default_rng(8))
    est = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_GROUND, EgoVelocityParams(), np.random.default_rng(1))
    assert est.valid and est.solver.endswith("planar_fallback") and est.v_R_m_s[2] == 0.0


def test_prior_resolves_a_walker_that_outvotes_a_head_on_wall():
    """Flying slowly towards a wall, a walker's cluster (14 detections) can outvote the static side
    points (10) for a wrong lateral motion that the head-on wall (30) fits as well; with the previous
    frame's estimate as prior the static motion wins."""
    rng = np.random.default_rng(5)
    v = np.array([0.25, 0.0, 0.0])
    wall = np.c_[rng.uniform(3.6, 4.2, 30), rng.uniform(-0.5, -0.1, 30), np.zeros(30)]
    side = np.c_[rng.uniform(1.8, 2.0, 10), rng.uniform(-1.6, -1.4, 10), np.zeros(10)]
    walker = np.c_[rng.uniform(2.6, 3.0, 14), rng.uniform(1.8, 2.1, 14), np.zeros(14)]
    u = lambda p: p / np.linalg.norm(p, axis=1, keepdims=True)  # noqa: E731
    d_static = -(u(np.vstack([wall, side])) @ v)
    d_walk = -(u(walker) @ (v - np.array([0.0, -1.0, 0.0])))  # the walker moves at 1 m/s to the right
    pts = np.r_[np.c_[np.vstack([wall, side]), d_static], np.c_[walker, d_walk]]
    pts[:, 3] += rng.normal(0, 0.01, len(pts))
    params = EgoVelocityParams(doppler_resolution_m_s=0.024)
    est = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_2D, params, np.random.default_rng(1), prior_v_R_m_s=v)
    assert est.valid and np.all(np.abs(est.v_R_m_s[:2] - v[:2]) < 0.05), est.v_R_m_s


@pytest.mark.parametrize("solver", [EgoSolver.MLESAC_WLS_2D, EgoSolver.MLESAC_WLS_GROUND])
def test_a_compact_walker_does_not_outvote_a_loosely_fitting_static_scene(solver):
    """40 static detections spread over the view whose Doppler the model fits loosely (0.04 m/s
    rms: what an azimuth-only radar's unknown elevations leave in a climb or descent), and a person
    as one compact cluster of 40 detections whose Doppler fits a wrong motion exactly (1.2 m/s
    sideways). Counted by detection the walker wins the MLESAC vote (the bench's descents erred by
    1.2 m/s that way); counted by object (``object_votes``) the static scene does. No prior."""
    rng = np.random.default_rng(7)
    v = np.array([0.1, 0.0, 0.0])
    v_wrong = np.array([0.1, -1.2, 0.0])
    u = lambda p: p / np.linalg.norm(p, axis=1, keepdims=True)  # noqa: E731
    wins = {True: 0, False: 0}
    for _ in range(10):
        az = np.deg2rad(rng.uniform(-50, 50, 40))
        static = rng.uniform(1.5, 8.0, (40, 1)) * np.c_[np.cos(az), np.sin(az), np.zeros(40)]
        walker = np.array([3.8, 1.4, 0.0]) + np.c_[rng.normal(0, 0.1, (40, 2)), np.zeros(40)]
        d = np.r_[-(u(static) @ v) + rng.normal(0, 0.04, 40), -(u(walker) @ v_wrong)]
        pts = np.c_[np.vstack([static, walker]), np.round(d / RES_M_S) * RES_M_S]
        for votes in (True, False):
            params = EgoVelocityParams(doppler_resolution_m_s=RES_M_S, object_votes=votes)
            est = estimate_ego_velocity(pts, solver, params, np.random.default_rng(1), radar_height_m=1.5)
            wins[votes] += bool(est.valid and np.linalg.norm(est.v_R_m_s[:2] - v[:2]) < 0.05)
    assert wins[True] >= 9, wins
    assert wins[False] <= 5, wins  # the case is a real one: by detection the walker wins most draws


def _split_scene(rng, v, v_movers, n_objects=6):
    """Static objects and as many moving ones (a group of people), each a 2 cm cluster of 4
    detections, spread over the view: the static ones fit ``v``, the movers fit ``v_movers``."""
    u = lambda p: p / np.linalg.norm(p, axis=1, keepdims=True)  # noqa: E731
    rows = []
    for vel, side in ((v, -1), (v_movers, 1)):
        for k in range(n_objects):  # 8 deg and 0.7 m apart: one object a 0.5 m cell
            az = np.deg2rad(side * (10 + 8 * k + rng.uniform(-2, 2)))
            c = (2.0 + 0.7 * k) * np.array([np.cos(az), np.sin(az), 0.0])
            p = c + np.c_[rng.uniform(-0.01, 0.01, (4, 2)), np.zeros(4)]
            rows.append(np.c_[p, -(u(p) @ vel) + rng.normal(0, 0.01, 4)])
    return np.vstack(rows)


def test_a_scene_split_between_two_motions_is_no_estimate_without_a_prior():
    """Half the objects fit the vehicle's motion, half a walking group's: one frame cannot tell
    which half is the world, so without a prior the frame is no estimate (``ambiguous``); the
    previous frame's estimate as prior picks the vehicle's motion; ``reject_ambiguous=False``
    returns one of the two motions as before."""
    v, v_movers = np.array([0.2, 0.3, 0.0]), np.array([0.2, -1.0, 0.0])
    for seed in range(5):
        pts = _split_scene(np.random.default_rng(seed), v, v_movers)
        est = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_2D, PARAMS, np.random.default_rng(seed))
        assert not est.valid and est.reason.startswith(EgoReason.AMBIGUOUS.value), (seed, est.reason, est.v_R_m_s)
        assert "no prior" in est.reason
        est = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_2D, PARAMS, np.random.default_rng(seed), prior_v_R_m_s=v)
        assert est.valid and np.linalg.norm(est.v_R_m_s[:2] - v[:2]) < 0.03, (seed, est.v_R_m_s)
        loose = EgoVelocityParams(doppler_resolution_m_s=RES_M_S, reject_ambiguous=False)
        est = estimate_ego_velocity(pts, EgoSolver.MLESAC_WLS_2D, loose, np.random.default_rng(seed))
        assert est.valid and min(np.linalg.norm(est.v_R_m_s[:2] - w[:2]) for w in (v, v_movers)) < 0.03


def test_the_paper_ransac_gets_the_split_test_as_a_gate():
    """The paper's solver (sklearn's RANSAC, untouched) on the split scene: without a prior no
    estimate (``ambiguous``); with the vehicle's motion as prior either that motion or no estimate
    (``ambiguous``, or its R^2 gate), never the movers'; with the gate off a wrong motion goes out as
    valid (its 0.15 m/s threshold takes a blend of the two, 0.5 m/s from both, in one draw)."""
    v, v_movers = np.array([0.2, 0.3, 0.0]), np.array([0.2, -1.0, 0.0])
    loose = EgoVelocityParams(doppler_resolution_m_s=RES_M_S, reject_ambiguous=False)
    wrong = 0
    for seed in range(5):
        pts = _split_scene(np.random.default_rng(seed), v, v_movers)
        est = estimate_ego_velocity(pts, PAPER_SOLVER, PARAMS, np.random.default_rng(seed))
        assert not est.valid and est.reason.startswith(EgoReason.AMBIGUOUS.value), (seed, est.reason, est.v_R_m_s)
        est = estimate_ego_velocity(pts, PAPER_SOLVER, PARAMS, np.random.default_rng(seed), prior_v_R_m_s=v)
        assert not est.valid or np.linalg.norm(est.v_R_m_s[:2] - v[:2]) < 0.03, (seed, est.v_R_m_s)
        est = estimate_ego_velocity(pts, PAPER_SOLVER, loose, np.random.default_rng(seed))
        wrong += bool(est.valid and np.linalg.norm(est.v_R_m_s[:2] - v[:2]) > 0.1)
    assert wrong >= 1, wrong


@pytest.mark.parametrize("solver", [EgoSolver.MLESAC_WLS_2D, EgoSolver.MLESAC_WLS_GROUND])
def test_a_walker_beside_a_static_scene_is_not_a_split(solver):
    """The ambiguity test does not throw away ordinary frames: over 30 clouds of `make_test_cloud`
    (a static scene, a walker, ghosts, 10 % spurious detections), no prior, every estimate valid and
    within 0.05 m/s."""
    rng = np.random.default_rng(11)
    for i in range(30):
        v = np.array(VELOCITIES[i % len(VELOCITIES)])
        pts, _ = make_test_cloud(v, rng, n_static=60)
        est = estimate_ego_velocity(pts, solver, PARAMS, np.random.default_rng(i), radar_height_m=1.5)
        assert est.valid and np.linalg.norm(est.v_R_m_s[:2] - v[:2]) < 0.05, (i, est.reason, est.v_R_m_s)


def _few_objects_ahead(rng, v):
    """A hold-like front cloud: 3-5 objects 2.5-4 m ahead within +/-17 deg, 3-5 detections each.
    Each object's Doppler has one error (~1 bin: its peak cell's quantisation and leakage), shared
    by its detections, which scatter a further -1..+1 bins (the Doppler main lobe's cells)."""
    pts = []
    for _ in range(int(rng.integers(3, 6))):
        az, r = rng.uniform(-0.3, 0.3), rng.uniform(2.5, 4.0)
        c = r * np.array([np.cos(az), np.sin(az), 0.0])
        d_obj = -(c / r) @ v + rng.normal(0.0, RES_M_S)
        for _ in range(int(rng.integers(3, 6))):
            d = np.round((d_obj + rng.integers(-1, 2) * RES_M_S) / RES_M_S) * RES_M_S
            pts.append([*(c + np.r_[rng.normal(0.0, 0.05, 2), 0.0]), d, 20.0])
    return np.array(pts)


def test_covariance_counts_objects_not_their_detections():
    """Truth in the loop over 300 hold-like frames (few objects near the boresight, several
    detections each sharing one Doppler error): with ``object_covariance`` the normalised errors
    have unit spread (median z^2 within [0.2, 1.2], the chi-square(1) median is 0.45; >= 85 % within
    2 sigma); counting every detection as independent (the old covariance) is over-confident
    (median z^2 above 1.5: in PX4 holds it said 0.02 m/s where the lateral error was 0.1 m/s)."""
    stats = {}
    for oc in (True, False):
        rng = np.random.default_rng(3)
        z = []
        for _ in range(300):
            v = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.3, 0.3), 0.0])
            params = EgoVelocityParams(doppler_resolution_m_s=RES_M_S, object_covariance=oc)
            est = estimate_ego_velocity(_few_objects_ahead(rng, v), EgoSolver.MLESAC_WLS_2D, params, np.random.default_rng(0))
            if est.valid and not est.zero_velocity:
                z.append((est.v_R_m_s[:2] - v[:2]) / np.sqrt(np.diag(est.covariance)[:2]))
        z = np.array(z)
        assert len(z) > 100, len(z)
        stats[oc] = (np.median(z**2, axis=0), np.mean(np.abs(z) < 2, axis=0))
    med, within = stats[True]
    assert np.all((med > 0.2) & (med < 1.2)) and np.all(within >= 0.85), stats
    assert np.all(stats[False][0] > 1.5), stats


def test_hover_covariance_counts_objects_not_their_detections():
    """Truth in the loop over 400 hold-like frames at hover (truth within +/-0.02 m/s, under a
    Doppler bin): the hover branch's forward sigma, with ``object_covariance``, covers its error
    (>= 90 % within 2 sigma, median z^2 below 1.2); counting every near-zero detection as an
    independent half-bin measurement (the old covariance) said 2.6 x too little (median forward
    z^2 ~ 3, 57 % within 2 sigma; PX4 holds showed the same ~3)."""
    stats = {}
    for oc in (True, False):
        rng = np.random.default_rng(5)
        z = []
        params = EgoVelocityParams(doppler_resolution_m_s=RES_M_S, object_covariance=oc)
        for _ in range(400):
            v = np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), 0.0])
            est = estimate_ego_velocity(_few_objects_ahead(rng, v), EgoSolver.MLESAC_WLS_2D, params, np.random.default_rng(0))
            if est.valid and est.zero_velocity:
                z.append((est.v_R_m_s[0] - v[0]) / np.sqrt(est.covariance[0, 0]))
        z = np.array(z)
        assert len(z) > 100, len(z)
        stats[oc] = (float(np.median(z**2)), float(np.mean(np.abs(z) < 2)))
    assert stats[True][0] < 1.2 and stats[True][1] >= 0.9, stats
    assert stats[False][0] > 1.5 and stats[False][1] < 0.8, stats
