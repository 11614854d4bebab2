"""Rigid transforms as 4×4 numpy arrays, batched where it matters.

Conventions (see ``docs/conventions.md``): a transform ``T_a_b`` maps coordinates in frame ``b``
to frame ``a`` (``p_a = T_a_b @ p_b``). Roll-pitch-yaw angles are extrinsic x-y-z (URDF ``rpy``:
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``). Quaternions are ordered ``(x, y, z, w)`` everywhere, as
in scipy and pinocchio's ``coeffs()``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from graspkit.errors import ConfigError
from graspkit.typed import FloatArray, Transform


def make_transform(rotation: ArrayLike | None = None, translation: ArrayLike | None = None) -> Transform:
    """Build ``(..., 4, 4)`` transforms from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    p = np.zeros(3) if translation is None else np.asarray(translation, dtype=float)
    batch = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros((*batch, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def check_transform(T: ArrayLike, field: str = "T", tol: float = 1e-6) -> Transform:
    """``T`` as a float ``(4, 4)`` rigid transform, or a :class:`ConfigError` naming ``field``.

    Rejects NaN/inf, a rotation block that is not orthonormal within ``tol`` or is a mirror
    (det < 0), and a last row other than ``[0, 0, 0, 1]``.
    """
    A = np.asarray(T, dtype=float)
    if A.shape != (4, 4):
        raise ConfigError(field, f"expected a 4×4 transform, got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise ConfigError(field, "transform has NaN or infinite entries")
    R = A[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > tol or np.linalg.det(R) < 0:
        raise ConfigError(field, "rotation block is not a proper rotation (orthonormal, det +1)")
    if np.abs(A[3] - (0.0, 0.0, 0.0, 1.0)).max() > tol:
        raise ConfigError(field, f"last row must be [0, 0, 0, 1], got {A[3].tolist()}")
    return A


def invert(T: ArrayLike) -> Transform:
    """Inverse of ``(..., 4, 4)`` rigid transforms without a general matrix inverse."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def rpy_to_matrix(rpy: ArrayLike) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` from URDF roll-pitch-yaw angles ``(..., 3)`` [rad]."""
    a = np.asarray(rpy, dtype=float)
    r, p, y = a[..., 0], a[..., 1], a[..., 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty((*a.shape[:-1], 3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def matrix_to_rpy(R: ArrayLike) -> FloatArray:
    """URDF roll-pitch-yaw ``(..., 3)`` [rad] of rotation matrices ``(..., 3, 3)``."""
    R = np.asarray(R, dtype=float)
    pitch = np.arctan2(-R[..., 2, 0], np.hypot(R[..., 0, 0], R[..., 1, 0]))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def pose_from_xyz_rpy(xyz_rpy: ArrayLike) -> Transform:
    """Transform from ``[x, y, z, roll, pitch, yaw]`` (metres, radians), as the CLI takes poses."""
    v = np.asarray(xyz_rpy, dtype=float)
    if v.shape[-1] != 6:
        raise ConfigError("pose", f"expected 6 numbers X Y Z ROLL PITCH YAW, got shape {v.shape}")
    return make_transform(rpy_to_matrix(v[..., 3:]), v[..., :3])


def axis_angle_to_matrix(axis: ArrayLike, angle: ArrayLike) -> FloatArray:
    """Rodrigues' formula, batched: unit ``axis (..., 3)``, ``angle (...)`` [rad] → ``(..., 3, 3)``."""
    k = np.asarray(axis, dtype=float)
    th = np.asarray(angle, dtype=float)[..., None, None]
    K = skew(k)
    eye = np.eye(3)
    return eye + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)


def advance(T: FloatArray, twist: ArrayLike | None, horizon: float, accel: ArrayLike | None = None) -> Transform:
    """``T`` moved ``horizon`` seconds by the twist ``[v, ω]`` (the frame's origin velocity and
    angular velocity, both in the parent's axes): constant velocity, or constant acceleration
    ``[a, α]`` when given. ``None`` or a zero horizon returns ``T`` itself."""
    if twist is None or horizon == 0.0:
        return T
    # the displacement of a constant acceleration: v·h + ½·a·h² (the rotation vector likewise)
    move = np.asarray(twist, dtype=float) * horizon
    if accel is not None:
        move = move + 0.5 * np.asarray(accel, dtype=float) * horizon**2
    v, w = move[:3], move[3:]
    out = np.array(T, dtype=float, copy=True)
    angle = float(np.linalg.norm(w))
    if angle > 1e-12:
        out[:3, :3] = axis_angle_to_matrix(w / angle, angle) @ out[:3, :3]
    out[:3, 3] = out[:3, 3] + v
    return out


def skew(v: ArrayLike) -> FloatArray:
    """Cross-product matrices ``(..., 3, 3)`` of vectors ``(..., 3)``."""
    v = np.asarray(v, dtype=float)
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def twist_between(T0: ArrayLike, T1: ArrayLike, dt: float) -> FloatArray:
    """The constant twist ``[v, ω]`` that :func:`advance` moves ``T0`` by to reach ``T1`` in
    ``dt`` [s]: the origin's velocity and the angular velocity, both in the parent's axes."""
    A, B = np.asarray(T0, dtype=float), np.asarray(T1, dtype=float)
    w = log_so3(B[:3, :3] @ A[:3, :3].T) / dt
    return np.concatenate([(B[:3, 3] - A[:3, 3]) / dt, w])


def orthonormal_basis(axis: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors ``u, v`` (each ``(..., 3)``) completing unit ``axis (..., 3)`` to the
    right-handed orthonormal frame ``(u, v, axis)``.

    ``u = normalize(axis × e_k)`` with ``e_k`` the coordinate axis of smallest ``|axis_k|`` (the
    first on ties: never degenerate, and a fixed choice, which the friction cones of
    ``graspkit.quality`` rely on), ``v = axis × u``. Compiled twin:
    ``graspkit._transforms_kernels.orthonormal_basis3``.
    """
    a = np.asarray(axis, dtype=float)
    e = np.zeros(a.shape)
    np.put_along_axis(e, np.argmin(np.abs(a), axis=-1)[..., None], 1.0, axis=-1)
    u = np.cross(a, e)
    # |a × e_k| >= sqrt(2/3) for a unit a, so the division is always safe
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return u, np.cross(a, u)


def log_so3(R: ArrayLike) -> FloatArray:
    """Rotation vectors ``(..., 3)`` (axis × angle [rad]) of rotation matrices ``(..., 3, 3)``.

    Numerically safe near 0 and π (the case a naive ``arccos`` formula gets wrong). Compiled
    twin for one matrix: ``graspkit._transforms_kernels.log3``.
    """
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    sin = np.sin(angle)
    small = angle < 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(small, 0.5 + angle**2 / 12.0, angle / (2.0 * np.where(small, 1.0, sin)))
    out = w * factor[..., None]
    near_pi = angle > np.pi - 1e-3
    if np.any(near_pi):
        # axis from the symmetric part, exact for any θ: (R + Rᵀ)/2 = cos θ I + (1 − cos θ) k kᵀ
        Rp = R[near_pi]
        c = cos[near_pi][:, None, None]
        B = ((Rp + np.swapaxes(Rp, -1, -2)) * 0.5 - c * np.eye(3)) / (1.0 - c)
        diag = np.clip(np.diagonal(B, axis1=-2, axis2=-1), 0.0, None)
        i = np.argmax(diag, axis=-1)
        col = np.take_along_axis(B, i[:, None, None].repeat(3, axis=1), axis=2)[..., 0]
        k = col / np.linalg.norm(col, axis=-1, keepdims=True)
        # sign from the antisymmetric part, which still carries sin(θ) k
        sign = np.where(np.einsum("ni,ni->n", k, w[near_pi]) < 0, -1.0, 1.0)
        out[near_pi] = k * (sign * angle[near_pi])[:, None]
    return out


def quaternion_to_matrix(quat_xyzw: ArrayLike) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(..., 4)`` ordered ``(x, y, z, w)``."""
    q = np.asarray(quat_xyzw, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quaternion(R: ArrayLike) -> FloatArray:
    """Quaternions ``(..., 4)`` ordered ``(x, y, z, w)`` with ``w >= 0`` of rotations ``(..., 3, 3)``."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=float)
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()  # scipy: (x, y, z, w)
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(*R.shape[:-2], 4)


def transform_points(T_a_b: ArrayLike, points_b: ArrayLike) -> FloatArray:
    """Map points ``(..., 3)`` from frame b to frame a with ``T_a_b (4, 4)``."""
    T = np.asarray(T_a_b, dtype=float)
    p = np.asarray(points_b, dtype=float)
    return p @ T[:3, :3].T + T[:3, 3]


def rotate_vectors(T_a_b: ArrayLike, vectors_b: ArrayLike) -> FloatArray:
    """Rotate direction vectors ``(..., 3)`` from frame b to frame a (no translation)."""
    T = np.asarray(T_a_b, dtype=float)
    return np.asarray(vectors_b, dtype=float) @ T[:3, :3].T
