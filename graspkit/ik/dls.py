"""Damped least squares IK step (paper Eq. 7–9) with a manipulability-based damping schedule.

Δθ = (JᵀWJ + λ²I)⁻¹ JᵀW e, solved in whichever of the two equivalent forms has the smaller
matrix (``J_wᵀ(J_w J_wᵀ + λ²I)⁻¹e_w`` when the task has fewer rows than the arm has joints) with
LAPACK's Cholesky solver ``dposv`` (5× faster than ``np.linalg.solve`` on 6×6 from Python).
The damping grows as the normalised weighted manipulability w = Π σᵢ / σ̄ᵏ falls below w₀ and
fades as the error vanishes: λ² = λ_min² + λ_max² (1 − w/w₀)² · min(1, ‖e_w‖/e_ref). A joint that would cross a limit moves to it and the other joints re-solve for the rest of the
error, instead of the step being clipped blindly; the step is finally scaled to ``max_step``
(infinity norm).
"""

from __future__ import annotations

import weakref
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.linalg import lapack

from graspkit.ik import _kernels
from graspkit.ik.config import DEFAULT_CONFIG, IKConfig, IKResult
from graspkit.ik.task import IKTask, coerce_task, task_residual
from graspkit.typed import FloatArray


def damped_solve(Jw: FloatArray, ew: FloatArray, config: IKConfig = DEFAULT_CONFIG) -> FloatArray:
    """The damped least-squares step ``(J_wᵀJ_w + λ²I)⁻¹ J_wᵀ e_w`` with the damping schedule.

    Args:
        Jw: (m, n) weighted task Jacobian (rows already multiplied by √W).
        ew: (m,) weighted task error.
        config: damping settings.

    Returns:
        (n,) joint step.
    """
    m, n = Jw.shape
    rows = m <= n
    G = Jw @ Jw.T if rows else Jw.T @ Jw
    rhs = ew if rows else Jw.T @ ew
    k = G.shape[0]
    mean_eig = float(G.trace()) / k
    lam2 = config.damping_min**2
    A = G.copy()
    A.flat[:: k + 1] += lam2  # in place: cheaper than adding an identity
    c, x, info = lapack.dposv(A, rhs, lower=1)
    # √det(G) / (trace(G)/k)^(k/2) = Π σᵢ / σ̄ᵏ ∈ [0, 1], read off the Cholesky factor: 1 when
    # isotropic, 0 at a singularity, free of the arm's length scale
    w = float(c.diagonal().prod()) / mean_eig ** (k / 2) if info == 0 and mean_eig > 0 else 0.0
    w0 = config.manipulability_threshold
    if w < w0:
        fade = 1.0
        if config.damping_error_scale > 0:
            fade = min(1.0, float(ew @ ew) / config.damping_error_scale**2)
        lam2 = lam2 + config.damping_max**2 * (1.0 - w / w0) ** 2 * fade
        A = G.copy()
        A.flat[:: k + 1] += max(lam2, 1e-12)
        c, x, info = lapack.dposv(A, rhs, lower=1)
    return Jw.T @ x if rows else x


def manipulability(Jw: FloatArray) -> float:
    """Normalised weighted manipulability Π σᵢ / σ̄ᵏ of ``Jw`` (σ̄² the mean eigenvalue of the Gram)."""
    m, n = Jw.shape
    G = Jw @ Jw.T if m <= n else Jw.T @ Jw
    k = G.shape[0]
    mean_eig = float(np.trace(G)) / k
    if mean_eig <= 0:
        return 0.0
    return float(np.sqrt(max(np.linalg.det(G), 0.0)) / mean_eig ** (k / 2))


def limited_step(
    q_arm: FloatArray,
    dq: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    Jw: FloatArray,
    ew: FloatArray,
    config: IKConfig,
) -> FloatArray:
    """New arm joints from the step ``dq``, clamped to the limits the way that keeps the task.

    A joint that would cross a limit moves *to* it; its motion is taken out of the error and
    the remaining joints re-solve for the rest (clamping loop after Baerlocher & Boulic), so
    the others compensate instead of the whole step being clipped blindly. Then the step is
    scaled to ``max_step`` (infinity norm) and ``gain``.
    """
    new = q_arm + dq
    out = (new < lower) | (new > upper)
    if out.any():
        dq_out = np.minimum(np.maximum(new, lower), upper)[out] - q_arm[out]
        J2 = Jw.copy()
        J2[:, out] = 0.0
        dq = damped_solve(J2, ew - Jw[:, out] @ dq_out, config)
        dq[out] = dq_out
    peak = max(dq.max(), -dq.min())
    if peak > config.max_step:
        dq = dq * (config.max_step / peak)
    new = q_arm + config.gain * dq
    return np.minimum(np.maximum(new, lower), upper)


def dls_step(
    robot: Any,
    arm: str,
    q: Any,
    target: IKTask | Any,
    config: IKConfig = DEFAULT_CONFIG,
) -> IKResult:
    """One damped least-squares step toward ``target`` (paper Eq. 9); pure.

    Args:
        robot: a :class:`~graspkit.robot.Robot`.
        arm: arm name.
        q: (nq,) current configuration.
        target: an :class:`IKTask` or a (4, 4) ``T_body_target`` (then ``pose`` for arms with
            >= 6 joints, ``position_axis`` on the closing axis otherwise).
        config: tolerances, damping and step limits.

    Returns:
        :class:`IKResult` with the next configuration (``reason="step"``), or ``q`` itself with
        ``converged=True`` when ``q`` already meets the tolerances. The errors are those at the
        input ``q``.
    """
    spec = robot.arm(arm)
    task = coerce_task(target, spec.dof)
    q = robot.check_q(q)
    T, J = robot.tcp_pose_and_jacobian(arm, q)
    idx = robot.arm_q_indices(arm)
    lower, upper = _arm_limits(robot, arm)
    q_arm = q[idx]
    out = np.empty(len(idx))
    pe, re, done = _kernels.step_one(
        T[:3, :3], T[:3, 3], J, task.T_body_target, task._B, task._sw, MODE_CODES[task.mode],
        task.axis_index, task._npos, task._slack_row, _packed(config, task.approach_slack),
        q_arm, lower, upper, out,
    )
    if done:
        return IKResult(q.copy(), True, 0, pe, re, "converged")
    q_next = q.copy()
    q_next[idx] = out
    return IKResult(q_next, False, 1, pe, re, "step")


MODE_CODES = {"pose": 0, "position_axis": 1, "position": 2}


@lru_cache(maxsize=64)
def _packed(config: IKConfig, slack: float) -> np.ndarray:
    return _kernels.pack_config(config, slack)


_LIMITS: weakref.WeakKeyDictionary[Any, dict[str, tuple[np.ndarray, np.ndarray]]] = weakref.WeakKeyDictionary()


def _arm_limits(robot: Any, arm: str) -> tuple[np.ndarray, np.ndarray]:
    per_robot = _LIMITS.setdefault(robot, {})
    if arm not in per_robot:
        idx = robot.arm_q_indices(arm)
        per_robot[arm] = (np.ascontiguousarray(robot.lower[idx]), np.ascontiguousarray(robot.upper[idx]))
    return per_robot[arm]


def dls_step_numpy(
    robot: Any, arm: str, q: Any, target: IKTask | Any, config: IKConfig = DEFAULT_CONFIG
) -> IKResult:
    """:func:`dls_step` written with numpy and LAPACK (the reference of the compiled kernel)."""
    spec = robot.arm(arm)
    task = coerce_task(target, spec.dof)
    q = robot.check_q(q)
    T, J = robot.tcp_pose_and_jacobian(arm, q)
    e, Jt, pe, re = task_residual(task, T, J)
    if pe <= config.tol_position and re <= config.tol_orientation:
        return IKResult(q.copy(), True, 0, pe, re, "converged")
    sw = task.sqrt_weights
    Jw = Jt * sw[:, None]
    ew = e * sw
    idx = robot.arm_q_indices(arm)
    dq = damped_solve(Jw, ew, config)
    q_next = q.copy()
    q_next[idx] = limited_step(q[idx], dq, robot.lower[idx], robot.upper[idx], Jw, ew, config)
    return IKResult(q_next, False, 1, pe, re, "step")


__all__ = ["damped_solve", "dls_step", "dls_step_numpy", "limited_step", "manipulability"]
