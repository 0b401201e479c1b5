"""Frames: round trips, known rotations, mounts (exact maths, so tolerances are 1e-12)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from harness.world import frames as fr


def test_enu_ned_known_vectors_and_round_trip(rng):
    # east 1 m, north 2 m, up 3 m  ->  north 2, east 1, down -3
    np.testing.assert_array_equal(fr.enu_to_ned(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    x_W = rng.normal(size=(7, 5, 3))
    np.testing.assert_allclose(fr.ned_to_enu(fr.enu_to_ned(x_W)), x_W, atol=1e-15)
    np.testing.assert_allclose(fr.enu_to_ned(x_W), x_W @ fr.R_NW.T, atol=1e-15)
    # ENU and NED are both right-handed: R_NW is a proper rotation
    assert np.isclose(np.linalg.det(fr.R_NW), 1.0)


def test_flu_frd_round_trip(rng):
    x_F = rng.normal(size=(10, 3))
    np.testing.assert_allclose(fr.frd_to_flu(fr.flu_to_frd(x_F)), x_F, atol=1e-15)
    np.testing.assert_array_equal(fr.flu_to_frd(np.array([1.0, 1.0, 1.0])), [1.0, -1.0, -1.0])


def test_attitude_conversions_known_rotations():
    # level, nose north: body FRD -> NED is identity; in ENU the nose points along +y (north)
    R_WB = fr.R_WB_from_R_NB(np.eye(3))
    np.testing.assert_allclose(R_WB @ [1, 0, 0], [0, 1, 0], atol=1e-15)  # forward = north
    np.testing.assert_allclose(R_WB @ [0, 1, 0], [1, 0, 0], atol=1e-15)  # right = east
    np.testing.assert_allclose(R_WB @ [0, 0, 1], [0, 0, -1], atol=1e-15)  # down = -up
    # yaw 90 deg in NED (nose east): forward -> east = +x_W
    R_NB = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    np.testing.assert_allclose(fr.R_WB_from_R_NB(R_NB) @ [1, 0, 0], [1, 0, 0], atol=1e-15)
    # the FLU attitude of a level, east-facing vehicle is the identity in ENU
    np.testing.assert_allclose(fr.R_WF_from_R_NB(R_NB), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(fr.R_NB_from_R_WB(fr.R_WB_from_R_NB(R_NB)), R_NB, atol=1e-15)
    np.testing.assert_allclose(fr.yaw_N_from_yaw_W(0.0), np.pi / 2)
    np.testing.assert_allclose(fr.yaw_N_from_yaw_W(np.pi / 2), 0.0, atol=1e-15)


def test_quaternion_orders_and_ros_px4_round_trip(rng):
    q_xyzw = Rotation.random(20, random_state=1).as_quat()
    q_wxyz = fr.quat_xyzw_to_wxyz(q_xyzw)
    np.testing.assert_array_equal(q_wxyz[:, 0], q_xyzw[:, 3])
    np.testing.assert_array_equal(fr.quat_wxyz_to_xyzw(q_wxyz), q_xyzw)
    q_WF = fr.q_WF_from_q_NB(q_xyzw)
    back = fr.q_NB_from_q_WF(q_WF)
    # same rotation up to sign
    dots = np.abs(np.sum(back * q_xyzw, axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    # nose-east level vehicle: PX4 q_NB = yaw 90, ROS q_WF = identity
    q_NB = Rotation.from_euler("z", 90, degrees=True).as_quat()
    np.testing.assert_allclose(fr.q_WF_from_q_NB(q_NB), [0, 0, 0, 1], atol=1e-12)


def test_mounts_are_rotations_with_the_documented_axes():
    for R in (fr.R_BR_forward, fr.R_BR_down):
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
        assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_array_equal(fr.R_BR_forward @ [1, 0, 0], [1, 0, 0])  # boresight forward
    np.testing.assert_array_equal(fr.R_BR_forward @ [0, 1, 0], [0, -1, 0])  # radar y = left
    np.testing.assert_array_equal(fr.R_BR_down @ [1, 0, 0], [0, 0, 1])  # boresight down
    np.testing.assert_array_equal(fr.R_BR_down @ [0, 1, 0], [0, -1, 0])  # radar y = left
    np.testing.assert_array_equal(fr.R_BR_down @ [0, 0, 1], [1, 0, 0])  # radar z = forward


def test_radar_pose_vectorised_matches_loop(rng):
    T = 6
    R_NB = Rotation.random(T, random_state=2).as_matrix()
    R_WB = fr.R_WB_from_R_NB(R_NB)
    p_WB_W = rng.normal(size=(T, 3))
    p_WR_W, R_WR = fr.radar_pose_W(p_WB_W, R_WB, fr.MOUNT_DOWN)
    for k in range(T):  # slow, obvious oracle
        np.testing.assert_allclose(p_WR_W[k], p_WB_W[k] + R_WB[k] @ fr.MOUNT_DOWN.p_BR_B, atol=1e-14)
        np.testing.assert_allclose(R_WR[k], R_WB[k] @ fr.R_BR_down, atol=1e-14)
    # level vehicle, nose north: the down radar looks at -z_W (the ground)
    _, R_WR0 = fr.radar_pose_W(np.zeros(3), fr.R_WB_from_R_NB(np.eye(3)), fr.MOUNT_DOWN)
    np.testing.assert_allclose(R_WR0 @ [1, 0, 0], [0, 0, -1], atol=1e-15)


def test_bad_input_is_a_clear_error():
    with pytest.raises(fr.FrameError, match=r"\(\.\.\., 3\)"):
        fr.enu_to_ned(np.zeros(4))
    with pytest.raises(fr.FrameError, match="proper rotation"):
        fr.Mount(p_BR_B=np.zeros(3), R_BR=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(fr.FrameError, match="batch shapes"):
        fr.radar_pose_W(np.zeros((2, 3)), np.tile(np.eye(3), (3, 1, 1)), fr.MOUNT_FORWARD)


def test_q_WB_from_q_NB_is_R_WB_from_R_NB_on_quaternions():
    """The one-product quaternion path the pose history uses equals the matrix path, for random
    attitudes (as rotations: q and -q are one)."""
    for q in Rotation.random(200, random_state=3).as_quat():
        want = fr.R_WB_from_R_NB(Rotation.from_quat(q).as_matrix())
        got = fr.q_WB_from_q_NB(q)
        assert abs(np.linalg.norm(got) - 1.0) < 1e-12
        assert np.allclose(Rotation.from_quat(got).as_matrix(), want, atol=1e-12)
