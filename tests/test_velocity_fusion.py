"""Fusion of the forward and down radars' ego-velocities in the body frame (truth in the loop).

The estimates are drawn around a known body velocity and rate, through each radar's mount (the
lever arm ``omega x p_BR`` included), with the covariance each states; the fusion must give back
the truth expressed at the forward radar, with a covariance that matches its error.
"""

from __future__ import annotations

import numpy as np
import pytest

from harness.world.frames import MOUNT_DOWN, MOUNT_FORWARD
from uavsar.ego_velocity import VelocityEstimate
from uavsar.velocity_fusion import fuse_front_down, fuse_velocities

# forward radar: body x good, body y poor (detections near its boresight), body z unobserved;
# down radar: both horizontal axes and the vertical observed, body x the weaker
SD_FRONT_B = np.array([0.01, 0.15, 0.5])
SD_DOWN_B = np.array([0.05, 0.01, 0.01])


def _estimate(v_B, omega, mount, sd_B, rng, bias_B=(0.0, 0.0, 0.0)) -> VelocityEstimate:
    """A radar's estimate of its own velocity, in its frame, drawn with the stated covariance."""
    v_radar_B = v_B + np.cross(omega, mount.p_BR_B) + rng.normal(0.0, sd_B) + np.asarray(bias_B)
    cov_R = mount.R_BR.T @ np.diag(sd_B**2) @ mount.R_BR
    return VelocityEstimate(mount.R_BR.T @ v_radar_B, cov_R, np.ones(5, bool), 0.9, True, "", 5, 0.9, "test")


def _fuse(front, down, omega):
    return fuse_front_down(front, down, MOUNT_FORWARD, MOUNT_DOWN, omega)


def test_fused_velocity_is_the_truth_at_the_forward_radar_with_an_honest_covariance():
    rng = np.random.default_rng(3)
    z, inflated = [], 0
    for _ in range(400):
        v_B = rng.normal(0.0, 0.3, 3)
        omega = rng.normal(0.0, 0.5, 3)
        est = _fuse(_estimate(v_B, omega, MOUNT_FORWARD, SD_FRONT_B, rng),
                    _estimate(v_B, omega, MOUNT_DOWN, SD_DOWN_B, rng), omega)
        truth_R = MOUNT_FORWARD.R_BR.T @ (v_B + np.cross(omega, MOUNT_FORWARD.p_BR_B))
        err = est.v_R_m_s - truth_R
        z.append(err / np.sqrt(np.diag(est.covariance)))
        inflated += est.extra["inflation"] > 1.0
        assert est.valid and est.extra["sources"] == ["front", "down"]
    z = np.array(z)
    # each axis takes the better radar's information: normalised errors of unit spread (the
    # rms of 400 standard normals lies within 0.9..1.1 with > 99 % probability)
    assert np.all(np.abs(np.sqrt(np.mean(z**2, axis=0)) - 1.0) < 0.1), np.sqrt(np.mean(z**2, axis=0))
    assert inflated <= 4  # consistent inputs: the chi-square test at p = 0.001 rarely fires
    # the fused lateral sigma is the down radar's, not the forward radar's 0.15 m/s
    assert np.sqrt(est.covariance[1, 1]) < 1.1 * SD_DOWN_B[1]


def test_disagreeing_radars_inflate_the_covariance():
    rng = np.random.default_rng(4)
    v_B, omega = np.array([0.3, -0.1, 0.0]), np.zeros(3)
    front = _estimate(v_B, omega, MOUNT_FORWARD, SD_FRONT_B, rng)
    good = _fuse(front, _estimate(v_B, omega, MOUNT_DOWN, SD_DOWN_B, rng), omega)
    bad = _fuse(front, _estimate(v_B, omega, MOUNT_DOWN, SD_DOWN_B, rng, bias_B=(0.5, 0.0, 0.0)), omega)
    assert good.extra["inflation"] == 1.0
    assert bad.extra["inflation"] > 10.0
    assert bad.covariance[0, 0] > 10.0 * good.covariance[0, 0]
    assert bad.quality < good.quality


def test_one_valid_radar_passes_through_the_mounts_and_none_stays_invalid():
    rng = np.random.default_rng(5)
    v_B, omega = np.array([0.1, 0.4, -0.2]), np.array([0.0, 0.0, 1.0])
    down = _estimate(v_B, omega, MOUNT_DOWN, SD_DOWN_B * 1e-3, rng)
    invalid = VelocityEstimate(np.full(3, np.nan), np.full((3, 3), np.nan), np.zeros(0, bool), 0.0, False,
                               "too few points", 0, 0.0, "test")
    est = _fuse(invalid, down, omega)
    truth_R = MOUNT_FORWARD.R_BR.T @ (v_B + np.cross(omega, MOUNT_FORWARD.p_BR_B))
    assert est.valid and est.extra["sources"] == ["down"]
    np.testing.assert_allclose(est.v_R_m_s, truth_R, atol=1e-3)  # the 0.12 m/s lever arm of the yaw rate included
    none = _fuse(invalid, invalid, omega)
    assert not none.valid and none.reason == "too few points"


def test_bad_rate_is_a_clear_error():
    rng = np.random.default_rng(6)
    e = _estimate(np.zeros(3), np.zeros(3), MOUNT_FORWARD, SD_FRONT_B, rng)
    with pytest.raises(ValueError, match="body rate"):
        _fuse(e, e, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="at least one"):
        fuse_velocities([], np.zeros(3), out_R_BR=np.eye(3), out_p_BR_B_m=np.zeros(3))
