"""Rigid-transform helpers against scipy's Rotation and Pinocchio's SE(3) (independent references)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from graspkit.errors import ConfigError
from graspkit.transforms import (
    axis_angle_to_matrix,
    invert,
    log_so3,
    make_transform,
    matrix_to_quaternion,
    matrix_to_rpy,
    pose_from_xyz_rpy,
    quaternion_to_matrix,
    rpy_to_matrix,
    transform_points,
)

angles = arrays(np.float64, 3, elements=st.floats(-3.0, 3.0))


@given(angles)
def test_rpy_matches_scipy_extrinsic_xyz(rpy: np.ndarray) -> None:
    np.testing.assert_allclose(rpy_to_matrix(rpy), Rotation.from_euler("xyz", rpy).as_matrix(), atol=1e-12)


@given(arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)))
def test_rpy_round_trip_reproduces_the_rotation(rpy: np.ndarray) -> None:
    R = rpy_to_matrix(rpy)
    np.testing.assert_allclose(rpy_to_matrix(matrix_to_rpy(R)), R, atol=1e-9)


@settings(max_examples=200)
@given(arrays(np.float64, 3, elements=st.floats(-1.0, 1.0)), st.floats(0.0, np.pi))
def test_log_so3_matches_pinocchio_including_near_pi(axis: np.ndarray, angle: float) -> None:
    n = np.linalg.norm(axis)
    if n < 1e-3:
        return
    R = axis_angle_to_matrix(axis / n, angle)
    w = log_so3(R)
    # rotation vectors at exactly π are defined up to sign; compare the rotations they produce
    np.testing.assert_allclose(pin.exp3(w), R, atol=1e-7)
    if angle < np.pi - 1e-3:
        np.testing.assert_allclose(w, pin.log3(R), atol=1e-7)


def test_log_so3_is_batched() -> None:
    R = Rotation.random(50, random_state=1).as_matrix()
    np.testing.assert_allclose(log_so3(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-9)


def test_quaternions_are_xyzw_and_round_trip() -> None:
    R = Rotation.random(20, random_state=2)
    q = matrix_to_quaternion(R.as_matrix())
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", q, R.as_quat())), 1.0, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(q), R.as_matrix(), atol=1e-12)


def test_invert_composes_to_identity() -> None:
    R = Rotation.random(10, random_state=3).as_matrix()
    T = make_transform(R, np.random.default_rng(3).normal(size=(10, 3)))
    np.testing.assert_allclose(T @ invert(T), np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(invert(T[0]), np.linalg.inv(T[0]), atol=1e-12)


def test_pose_from_xyz_rpy_places_points() -> None:
    T = pose_from_xyz_rpy([1.0, 2.0, 3.0, 0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(transform_points(T, [1.0, 0.0, 0.0]), [1.0, 3.0, 3.0], atol=1e-12)
    with pytest.raises(ConfigError, match="X Y Z ROLL PITCH YAW"):
        pose_from_xyz_rpy([1.0, 2.0])


def test_log_so3_recovers_the_rotation_vector_close_to_pi() -> None:
    """Angles π − 10⁻⁹ … π − 10⁻¹: the axis–angle formula loses precision there (sin θ → 0)."""
    rng = np.random.default_rng(5)
    for gap in np.logspace(-9, -1, 40):
        k = rng.normal(size=3)
        k /= np.linalg.norm(k)
        w = log_so3(axis_angle_to_matrix(k, np.pi - gap))
        np.testing.assert_allclose(w, k * (np.pi - gap), atol=1e-7)
