"""The aerial task wrench set and its physical reading.

An object held by a UAV must be given the wrench ``w = [m (a − g) ; I α / rho]`` by the grasp: it
carries its weight and follows the vehicle's linear acceleration ``a`` and angular acceleration
``α`` (at zero angular velocity, so no gyroscopic term). :func:`aerial_task_wrenches` bounds
``|a| <= max_acceleration`` and ``|α| <= max_angular_acceleration`` by 14 directions each (the six
axes and the eight cube diagonals, all of unit length, an inner approximation of the balls).

The task metric ``k`` (largest ``k`` with ``k · T ⊂ GWS``) is the task resisted per newton of
total normal force, so holding the whole task set needs ``1 / k`` newtons of summed normal force;
:func:`withstood_acceleration` answers the inverse question: at a given force budget, which
acceleration in every direction can the grasp resist?
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from graspkit.errors import ConfigError
from graspkit.typed import FloatArray

STANDARD_GRAVITY = 9.81


def task_directions() -> FloatArray:
    """The 14 unit directions ``(14, 3)``: ±x, ±y, ±z, then the eight ``(±1, ±1, ±1)/√3``."""
    axes = np.vstack([np.eye(3), -np.eye(3)])
    diag = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], float)
    return np.vstack([axes, diag / np.sqrt(3.0)])


def _inertia(inertia: ArrayLike | None, mass: float, rho: float) -> FloatArray:
    if inertia is None:
        # a solid sphere of radius rho: a neutral guess when the mesh inertia is not given
        return 0.4 * mass * rho * rho * np.eye(3)
    J = np.asarray(inertia, dtype=float)
    if J.shape == (3,):
        J = np.diag(J)
    if J.shape != (3, 3) or not np.isfinite(J).all():
        raise ConfigError("inertia", f"expected a (3, 3) or (3,) inertia [kg m²], got {J.shape}")
    return J


def aerial_task_wrenches(
    mass: float,
    center: ArrayLike,
    rho: float,
    *,
    gravity: ArrayLike = (0.0, 0.0, -STANDARD_GRAVITY),
    max_acceleration: float = 2.0,
    max_angular_acceleration: float = 3.0,
    inertia: ArrayLike | None = None,
) -> FloatArray:
    """Task wrench set ``(28, 6)`` an aerial grasp must apply to the object, in the object frame.

    The first 14 rows are ``[m (a_max d − g) ; 0]`` (weight plus a linear acceleration of
    ``max_acceleration`` [m/s²] along each direction ``d`` of :func:`task_directions`), the last
    14 ``[−m g ; I (α_max d) / rho]`` (weight plus an angular acceleration [rad/s²]). The set is the
    convex hull of these rows. Torques are about ``center`` — the object's centre of mass, the same
    ``c`` as in :func:`~graspkit.quality.wrench_basis` — where weight and inertial forces act, so
    ``center`` fixes the reference rather than adding a lever arm. ``gravity`` is in the object
    frame [m/s²]; ``inertia`` about the centre of mass [kg m²] defaults to a solid sphere of radius
    ``rho``.
    """
    if not (np.isfinite(mass) and mass > 0):
        raise ConfigError("mass", f"object mass must be > 0 [kg], got {mass}")
    if not (np.isfinite(rho) and rho > 0):
        raise ConfigError("rho", f"characteristic length must be > 0 [m], got {rho}")
    c = np.asarray(center, dtype=float)
    if c.shape != (3,) or not np.isfinite(c).all():
        raise ConfigError("center", f"expected a finite (3,) centre of mass, got {c.shape}")
    g = np.asarray(gravity, dtype=float)
    if g.shape != (3,) or not np.isfinite(g).all():
        raise ConfigError("gravity", f"expected a finite (3,) vector [m/s²], got {g.shape}")
    for name, value in (("max_acceleration", max_acceleration),
                        ("max_angular_acceleration", max_angular_acceleration)):  # fmt: skip
        if not (np.isfinite(value) and value >= 0):
            raise ConfigError(name, f"must be finite and >= 0, got {value}")
    J = _inertia(inertia, mass, rho)
    d = task_directions()
    T = np.zeros((2 * len(d), 6))
    T[: len(d), :3] = mass * (max_acceleration * d - g)
    T[len(d) :, :3] = -mass * g
    T[len(d) :, 3:] = (max_angular_acceleration * d) @ J.T / rho
    return T


def required_normal_force(task_metric: ArrayLike) -> FloatArray:
    """Summed normal force [N] needed to resist the whole task set: ``1 / k`` (inf when k = 0)."""
    k = np.asarray(task_metric, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(k > 0, 1.0 / np.where(k > 0, k, 1.0), np.inf)
