"""Rigid-transform helpers against scipy's Rotation and Pinocchio's SE(3) (independent references),
and the compiled twins of ``graspkit._transforms_kernels`` against their numpy originals."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from graspkit import _transforms_kernels as twins
from graspkit.errors import ConfigError
from graspkit.transforms import (
    advance,
    axis_angle_to_matrix,
    invert,
    log_so3,
    make_transform,
    matrix_to_quaternion,
    matrix_to_rpy,
    orthonormal_basis,
    pose_from_xyz_rpy,
    quaternion_to_matrix,
    rpy_to_matrix,
    transform_points,
    twist_between,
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


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_compiled_log3_agrees_with_log_so3_from_zero_to_pi() -> None:
    """Uniform angles, tiny ones (the series branch) and gaps to π from 1e-12 to 3e-2 (both
    sides of the symmetric-part branch's bound); at exactly π both give ±k π."""
    rng = np.random.default_rng(11)
    axes = _unit(rng, 2000)
    gaps = 10 ** rng.uniform(-12, -1.5, 500)
    angles = np.concatenate([rng.uniform(0.0, np.pi, 500), 10 ** rng.uniform(-12, -5, 500), np.pi - gaps,
                             np.full(500, np.pi)])  # fmt: skip
    R = axis_angle_to_matrix(axes, angles)
    expected = log_so3(R)
    out = np.empty(3)
    for i in range(len(R)):
        twins.log3(R[i], out)
        if angles[i] == np.pi:
            assert min(np.abs(out - expected[i]).max(), np.abs(out + expected[i]).max()) <= 1e-13
            np.testing.assert_allclose(np.abs(out), np.abs(axes[i]) * np.pi, atol=1e-7)
        else:
            np.testing.assert_allclose(out, expected[i], rtol=0, atol=1e-13)


def test_orthonormal_basis_completes_a_right_handed_frame_with_the_smallest_axis_rule() -> None:
    a = _unit(np.random.default_rng(12), 1000)
    u, v = orthonormal_basis(a)
    frame = np.stack([u, v, a], axis=-1)  # columns u, v, a
    np.testing.assert_allclose(np.swapaxes(frame, 1, 2) @ frame, np.broadcast_to(np.eye(3), frame.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(frame), 1.0, atol=1e-14)
    # u ⟂ the axis of smallest |a_k|: u = a × e_k has no k component
    k = np.argmin(np.abs(a), axis=1)
    assert np.all(u[np.arange(len(a)), k] == 0.0)
    # ties go to the first axis: a = -x ties y and z, y wins: u = (-x) × y = -z, v = (-x) × (-z) = -y
    u1, v1 = orthonormal_basis([-1.0, 0.0, 0.0])
    np.testing.assert_array_equal(u1, [0.0, 0.0, -1.0])
    np.testing.assert_array_equal(v1, [0.0, -1.0, 0.0])
    ub, vb = orthonormal_basis(a.reshape(10, 100, 3))  # any leading shape
    np.testing.assert_array_equal(ub.reshape(-1, 3), u)


def test_compiled_orthonormal_basis_agrees_with_the_numpy_one() -> None:
    """Same axis choice (ties included), the same vectors to the last bit or one rounding off."""
    rng = np.random.default_rng(13)
    ties = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0], [1.0, 1.0, 0], [0, 1.0, -1.0], [1.0, 1.0, 1.0]])
    a = np.vstack([_unit(rng, 2000), ties / np.linalg.norm(ties, axis=1, keepdims=True)])
    u, v = orthonormal_basis(a)
    got = np.array([twins.orthonormal_basis3(*x) for x in a])
    np.testing.assert_array_equal(got[:, :3] == 0.0, u == 0.0)
    np.testing.assert_allclose(got[:, :3], u, rtol=0, atol=3e-16)
    np.testing.assert_allclose(got[:, 3:], v, rtol=0, atol=3e-16)


def test_the_ray_grid_basis_of_contacts_is_the_helper_to_the_last_rounding() -> None:
    """``contacts._basis`` keeps its own normalisation (its comment says why): the same vectors
    to one rounding, and exactly the same for the axis directions the bundled databases use."""
    from graspkit.contacts import _basis

    for d in np.vstack([np.eye(3), _unit(np.random.default_rng(14), 300)]):
        u, v = _basis(d)
        ref_u, ref_v = orthonormal_basis(d)
        np.testing.assert_allclose(u, ref_u, rtol=0, atol=3e-16)
        np.testing.assert_allclose(v, ref_v, rtol=0, atol=3e-16)
    for d in np.eye(3):
        for got, ref in zip(_basis(d), orthonormal_basis(d)):
            np.testing.assert_array_equal(got, ref)


def test_twist_between_is_the_twist_advance_moves_by() -> None:
    rng = np.random.default_rng(15)
    R = Rotation.random(40, random_state=15).as_matrix()
    for k in range(40):
        T0 = make_transform(R[k], rng.normal(size=3))
        w = _unit(rng, 1)[0] * rng.uniform(0.0, 3.0)  # a turn below π
        T1 = make_transform(axis_angle_to_matrix(w / np.linalg.norm(w), np.linalg.norm(w)) @ R[k], rng.normal(size=3))
        dt = rng.uniform(0.01, 0.5)
        twist = twist_between(T0, T1, dt)
        np.testing.assert_allclose(twist[3:] * dt, w, atol=1e-9)
        np.testing.assert_allclose(twist[:3] * dt, T1[:3, 3] - T0[:3, 3], atol=1e-12)
        np.testing.assert_allclose(advance(T0, twist, dt), T1, atol=1e-9)
