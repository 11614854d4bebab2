"""Constrained IK step: a small QP over the joint step of one or both arms.

::

    min_Δθ  ‖J Δθ − e‖²_W + λ‖Δθ‖²
    s.t.    q_min − q <= Δθ <= q_max − q                      (joint position limits)
            |Δθ| <= s · v_max · dt                           (joint velocity limits)
            nᵀ(J_b(p_b) − J_a(p_a)) Δθ + nᵀv_b dt >= −ξ dt (d − d_safe)/(d_influence − d_safe)
                                                              (velocity dampers, d < d_influence)

``d``, the witness points ``p_a`` (on the moving arm link), ``p_b`` and the unit normal ``n``
(from a to b) come from :meth:`~graspkit.collision.CollisionScene.distances`; ``J(p)`` is the Jacobian of the point
``p`` fixed to its link. With ξ·dt <= d_influence − d_safe each step keeps
``d_next >= d_safe + (1 − ξ dt/(d_influence − d_safe))(d − d_safe) >= d_safe`` to first order.
``v_b`` is the velocity of the witness point ``p_b`` when side b is the object or what it rests
on and they move relative to the body (``obstacle_twist``, e.g. the hover oscillation: 0.13 m/s
at 2 cm / 1 Hz, 4 mm per 30 Hz tick); arm and airframe pairs have ``v_b = 0``. Without it a
damper that holds a finger 5 mm above the ground lets the rising ground run into it.
Solved through qpsolvers (dense; the default solver is chosen in ``docs/ik.md``); the solution is
clipped to the box so numerical tolerances of the solver never leave the limits.
"""

from __future__ import annotations

import ctypes
import weakref
from collections.abc import Sequence
from typing import Any

import numpy as np

from graspkit.errors import ConfigError
from graspkit.ik.config import DEFAULT_CONFIG, IKConfig, IKResult
from graspkit.ik.task import IKTask, coerce_task, task_residual
from graspkit.transforms import advance
from graspkit.typed import FloatArray

#: extra solves per step for pairs that a step would bring below d_safe from beyond d_influence
_GUARD_ROUNDS = 3
#: the dampers aim this far above d_safe [m]
_LIN_MARGIN = 5e-4
#: halvings of the step tried when the linearised dampers still let a pair below d_safe
_BACKTRACK = 8
#: a pair counts as too close below d_safe − this [m] (the converged damper sits at d_safe)
_SLACK = 1e-6
#: weight of a soft damper's violation [1/m²] against the task's weighted squared error: a metre
#: of violation costs what 1000 m of task error would, so the step retreats first
_SLACK_WEIGHT = 1e6


def build_qp(
    robot: Any,
    arms: Sequence[str],
    q: FloatArray,
    tasks: Sequence[IKTask],
    config: IKConfig,
    *,
    scene: Any = None,
    T_body_object: Any = None,
    dt: float | None = None,
    obstacle_twist: Any = None,
) -> dict[str, Any]:
    """The QP of one step (for inspection and tests): ``P, c, G, h, lb, ub`` and bookkeeping.

    ``obstacle_twist``: (6,) ``[v, ω]`` of the object (and its support) relative to the body
    [m/s, rad/s] (body axes, about the object origin), or None: a still object.

    Returns:
        dict with ``P (n, n)``, ``c (n,)``, ``G (k, n)`` or ``None``, ``h (k,)`` or ``None``,
        ``lb``, ``ub`` (n,), ``q_indices (n,)`` (where Δθ goes in ``q``), ``position_error``,
        ``orientation_error`` (worst arm), ``converged`` and ``distances`` (the constrained pairs).
    """
    dt = config.dt if dt is None else float(dt)
    q_idx, v_idx, lower, upper, vlim = _arm_arrays(robot, tuple(arms))
    n = len(q_idx)
    pe_max = re_max = 0.0
    converged = True
    if len(arms) == 1:  # the common case, without the block bookkeeping
        T, J = robot.tcp_pose_and_jacobian(arms[0], q)
        e, Jt, pe_max, re_max = task_residual(tasks[0], T, J)
        converged = pe_max <= config.tol_position and re_max <= config.tol_orientation
        sw = tasks[0].sqrt_weights
        Jw = Jt * sw[:, None]
        ew = e * sw
    else:
        Js, es = [], []
        col = 0
        for arm, task in zip(arms, tasks):
            T, J = robot.tcp_pose_and_jacobian(arm, q)
            e, Jt, pe, re = task_residual(task, T, J)
            converged &= pe <= config.tol_position and re <= config.tol_orientation
            pe_max, re_max = max(pe_max, pe), max(re_max, re)
            block = np.zeros((len(e), n))
            block[:, col : col + J.shape[1]] = Jt * task.sqrt_weights[:, None]
            col += J.shape[1]
            Js.append(block)
            es.append(e * task.sqrt_weights)
        Jw = np.vstack(Js)
        ew = np.concatenate(es)
    P = Jw.T @ Jw
    P.flat[:: n + 1] += config.qp_damping
    c = -(Jw.T @ ew)
    q_arm = q[q_idx]
    vmax = (config.velocity_scale * dt) * vlim
    lb = np.maximum(lower - q_arm, -vmax)
    ub = np.minimum(upper - q_arm, vmax)
    G = h = dist = None
    if scene is not None:
        dist = scene.distances(q, T_body_object, arms=tuple(arms), max_distance=config.d_influence)
        if len(dist.distance):
            G, h = _damper_rows(scene, q, v_idx, dist, config, dt, twist=_twist(obstacle_twist),
                                T_body_object=T_body_object)
    return dict(P=P, c=c, G=G, h=h, lb=lb, ub=ub, q_indices=q_idx, v_indices=v_idx, position_error=pe_max,
                orientation_error=re_max, converged=converged, distances=dist)


_ARRAYS: weakref.WeakKeyDictionary[Any, dict[tuple[str, ...], tuple[np.ndarray, ...]]] = (
    weakref.WeakKeyDictionary()
)


def _arm_arrays(robot: Any, arms: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    """(q indices, v indices, lower, upper, velocity limits) of the arms, cached per robot."""
    per_robot = _ARRAYS.setdefault(robot, {})
    if arms not in per_robot:
        q_idx = np.concatenate([robot.arm_q_indices(a) for a in arms])
        v_idx = np.concatenate([robot.arm_v_indices(a) for a in arms])
        per_robot[arms] = (q_idx, v_idx, robot.lower[q_idx], robot.upper[q_idx], robot.velocity_limit[v_idx])
    return per_robot[arms]


def _twist(obstacle_twist: Any) -> FloatArray | None:
    if obstacle_twist is None:
        return None
    w = np.asarray(obstacle_twist, dtype=float).reshape(-1)
    if w.shape != (6,) or not np.all(np.isfinite(w)):
        raise ConfigError("obstacle_twist", f"expected 6 finite numbers [v, ω], got shape {w.shape}")
    return None if not w.any() else w


def _approach_rates(dist: Any, T_body_object: Any, twist: FloatArray | None) -> FloatArray:
    """``nᵀ v_b`` per pair [m/s]: how fast side b moves away from side a along the normal; the
    object's and the support's witness points move with the twist, arm and airframe points do not."""
    rate = np.zeros(len(dist.distance))
    if twist is None or not len(rate):
        return rate
    moving = np.isin(np.asarray(dist.group), ("object", "support"))
    if moving.any():
        origin = np.asarray(T_body_object, dtype=float)[:3, 3]
        r = dist.p_b[moving] - origin
        v_b = twist[:3] + np.cross(twist[3:], r)
        rate[moving] = np.einsum("ij,ij->i", dist.normal[moving], v_b)
    return rate


def _damper_rows(
    scene: Any, q: FloatArray, v_idx: np.ndarray, dist: Any, config: IKConfig, dt: float, guard: bool = False,
    twist: FloatArray | None = None, T_body_object: Any = None,
) -> tuple[FloatArray, FloatArray]:
    """Rows ``G Δθ <= h`` of the velocity dampers (``guard``: the no-crossing rows
    ``Δd >= −(d − d_safe)`` of pairs found beyond ``d_influence``); with the object's ``twist``
    the object and support side moves by ``nᵀ v_b dt`` during the step."""
    d_safe = _pair_d_safe(scene, dist.pair)
    span = config.d_influence - d_safe
    if np.any(span <= 0):
        raise ConfigError("d_influence", f"must exceed the scene's d_safe={float(np.max(d_safe))}, "
                          f"got {config.d_influence}")  # fmt: skip
    # ḋ = nᵀ(J_b(p_b) − J_a(p_a)) Δθ/dt for the witness points fixed to their links; the
    # damper asks ḋ·dt >= −gain (d − d_safe), i.e. −(∂d/∂θ) Δθ <= gain (d − d_safe)
    rows = -scene.distance_jacobian(q, dist, v_idx)
    # aim a little above d_safe: the rows are first-order, and a step that ends exactly on
    # d_safe overshoots it by the curvature term
    target = d_safe + _LIN_MARGIN
    drift = dt * _approach_rates(dist, T_body_object, twist)
    if guard:
        return rows, dist.distance - target + drift
    gain = np.minimum(config.xi * dt / span, 1.0)
    return rows, gain * (dist.distance - target) + drift


def _solve(P: FloatArray, c: FloatArray, G: FloatArray | None, h: FloatArray | None,
           lb: FloatArray, ub: FloatArray, solver: str) -> FloatArray | None:
    if solver == "daqp":
        return _solve_daqp(P, c, G, h, lb, ub)
    import qpsolvers

    if solver == "osqp":  # OSQP takes sparse matrices; converting here keeps qpsolvers quiet
        import scipy.sparse as sp

        P = sp.csc_matrix(P)
        G = None if G is None else sp.csc_matrix(G)
        return qpsolvers.solve_qp(P, c, G, h, lb=lb, ub=ub, solver=solver, raise_error=False)
    return qpsolvers.solve_qp(P, c, G, h, lb=lb, ub=ub, solver=solver)


def _solve_daqp(P: FloatArray, c: FloatArray, G: FloatArray | None, h: FloatArray | None,
                lb: FloatArray, ub: FloatArray) -> FloatArray | None:
    """The daqp call qpsolvers' ``daqp_solve_problem`` makes (box rows first, then ``G``; same
    default settings), without its Problem/Solution bookkeeping, which costs about as much as
    the 6–14 variable solve itself."""
    import daqp

    n = len(c)
    m = 0 if G is None else len(G)
    bupper = np.empty(n + m)
    blower = np.full(n + m, -1e30)
    bupper[:n] = ub
    blower[:n] = lb
    if m:
        bupper[n:] = h
    A = G if m else np.zeros((0, n))
    x, _, exitflag, _ = daqp.solve(P, c, A, bupper, blower, np.zeros(n + m, dtype=ctypes.c_int))
    return np.asarray(x) if exitflag > 0 else None


def _too_close(scene: Any, q: FloatArray, idx: np.ndarray, x: FloatArray, T_body_object: Any,
               arms: Sequence[str], d_now: dict[int, float]) -> list[int]:
    """Pairs the step ``x`` leaves below d_safe, except pairs already below it at ``q``
    (``d_now``) that the step does not bring closer: those may only move away."""
    q_next = q.copy()
    q_next[idx] += x
    widest = max(scene.d_safe, getattr(scene, "support_d_safe", scene.d_safe))
    pairs, d_next = scene.closer_than(q_next, widest - _SLACK, T_body_object, arms=arms)
    own = _pair_d_safe(scene, pairs)
    return [k for k, d, s in zip(pairs.tolist(), d_next.tolist(), own.tolist())
            if d < min(s, d_now.get(k, np.inf)) - _SLACK]


def _pair_d_safe(scene: Any, pairs: Any) -> FloatArray:
    """Each pair's damper clearance (a scene without per-group values: its ``d_safe``)."""
    per_pair = getattr(scene, "pair_d_safe", None)
    if per_pair is None:
        return np.full(len(pairs), float(scene.d_safe))
    return np.asarray(per_pair(pairs), dtype=float)


def qp_step(
    robot: Any,
    arm: str | Sequence[str],
    q: Any,
    target: IKTask | Any,
    config: IKConfig = DEFAULT_CONFIG,
    *,
    scene: Any = None,
    T_body_object: Any = None,
    dt: float | None = None,
    obstacle_twist: Any = None,
    soft_dampers: bool = False,
) -> IKResult:
    """One QP IK step for one arm, or for several arms in one QP (``arm=("left", "right")`` with
    one target per arm).

    Args:
        robot: a :class:`~graspkit.robot.Robot`.
        arm: arm name or a tuple of arm names.
        q: (nq,) current configuration.
        target: an :class:`IKTask` / (4, 4) target, or a sequence of them (one per arm).
        config: weights, damping, velocity and damper settings, solver name.
        scene: a :class:`~graspkit.collision.CollisionScene`: adds the velocity dampers of every
            pair of the arms closer than ``config.d_influence``.
        T_body_object: object pose for the scene.
        dt: step period [s] (default ``config.dt``).
        obstacle_twist: (6,) ``[v, ω]`` of the object and its support relative to the body
            [m/s, rad/s] (body axes, about the object origin; e.g. the servo's estimate
            velocity): the dampers then keep the clearance from where they will be after the
            step, and the post-step checks look there.
        soft_dampers: the dampers become soft constraints (a slack per row, weighted
            ``_SLACK_WEIGHT`` against the task): the step that violates them least, for when they
            cannot all be met (an obstacle moving in faster than the arm may retreat, where
            holding still is the worst answer). ``reason="relaxed"``.

    Returns:
        :class:`IKResult` (errors of the worst arm at the input ``q``); ``reason="infeasible"``
        with ``q`` unchanged when the QP has no solution.
    """
    arms = (arm,) if isinstance(arm, str) else tuple(arm)
    if isinstance(arm, str):
        targets = [target]
    else:
        targets = list(target)  # type: ignore[arg-type]
        if len(targets) != len(arms):
            raise ConfigError("target", f"expected one target per arm ({len(arms)}), got {len(targets)}")
    tasks = [coerce_task(t, robot.arm(a).dof) for a, t in zip(arms, targets)]
    q = robot.check_q(q)
    twist = _twist(obstacle_twist)
    qp = build_qp(robot, arms, q, tasks, config, scene=scene, T_body_object=T_body_object, dt=dt,
                  obstacle_twist=twist)
    G, h = qp["G"], qp["h"]
    # on target, unless a moving object or support asks the arm to give way (Δθ = 0 breaks a row)
    if qp["converged"] and (h is None or np.all(h >= 0.0)):
        return IKResult(q.copy(), True, 0, qp["position_error"], qp["orientation_error"], "converged")
    if soft_dampers and G is not None:
        x = _solve_soft(qp["P"], qp["c"], G, h, qp["lb"], qp["ub"], config.solver)
        if x is None:
            return IKResult(q.copy(), False, 1, qp["position_error"], qp["orientation_error"], "infeasible")
        return IKResult(_clipped(robot, arms, q, qp["q_indices"], x), False, 1, qp["position_error"],
                        qp["orientation_error"], "relaxed")  # fmt: skip
    row_of = set() if qp["distances"] is None else set(qp["distances"].pair.tolist())
    # distances at q of the constrained pairs: one already inside d_safe may only move away
    d_now = {} if qp["distances"] is None else dict(zip(qp["distances"].pair.tolist(),
                                                         qp["distances"].distance.tolist()))
    step_dt = config.dt if dt is None else float(dt)
    # where the object and its support are when the step ends
    T_after = None if T_body_object is None else advance(np.asarray(T_body_object, dtype=float), twist, step_dt)
    idx = qp["q_indices"]
    close: list[int] = []
    for _ in range(_GUARD_ROUNDS + 1):
        x = _solve(qp["P"], qp["c"], G, h, qp["lb"], qp["ub"], config.solver)
        if x is None or not np.all(np.isfinite(x)):
            return IKResult(q.copy(), False, 1, qp["position_error"], qp["orientation_error"], "infeasible")
        x = np.minimum(np.maximum(x, qp["lb"]), qp["ub"])
        if scene is None:
            break
        # the dampers are linear in Δθ: a pair from beyond d_influence can close the gap within
        # one step (fast joints, long links): constrain the pairs the step brings below d_safe
        close = _too_close(scene, q, idx, x, T_after, arms, d_now)
        new = [k for k in close if k not in row_of]
        if not new:
            break
        row_of.update(new)
        extra = scene.distances(q, T_body_object, pairs=new)
        d_now.update(zip(extra.pair.tolist(), extra.distance.tolist()))
        G2, h2 = _damper_rows(scene, q, qp["v_indices"], extra, config, step_dt, guard=True, twist=twist,
                              T_body_object=T_body_object)
        G = G2 if G is None else np.vstack([G, G2])
        h = h2 if h is None else np.concatenate([h, h2])
    x = np.asarray(x, dtype=float)
    if scene is not None and close:
        # what linearisation still misses (a rotating link's curvature) a backtracking line
        # search removes: d is continuous, so a short enough step keeps every pair at least
        # as clear as at q
        for _ in range(_BACKTRACK):
            x = 0.5 * x
            if not _too_close(scene, q, idx, x, T_after, arms, d_now):
                break
        else:
            return IKResult(q.copy(), False, 1, qp["position_error"], qp["orientation_error"], "infeasible")
    return IKResult(_clipped(robot, arms, q, idx, x), False, 1, qp["position_error"], qp["orientation_error"], "step")


def _clipped(robot: Any, arms: Sequence[str], q: FloatArray, idx: np.ndarray, x: FloatArray) -> FloatArray:
    q_next = q.copy()
    # q + (q_max − q) can round one ulp past q_max: clip the sum, not only the step
    _, _, lower, upper, _ = _arm_arrays(robot, tuple(arms))
    q_next[idx] = np.minimum(np.maximum(q[idx] + np.asarray(x, dtype=float), lower), upper)
    return q_next


def _solve_soft(P: FloatArray, c: FloatArray, G: FloatArray, h: FloatArray, lb: FloatArray, ub: FloatArray,
                solver: str) -> FloatArray | None:
    """The step with the dampers as soft rows: ``G Δθ − s <= h``, ``s >= 0``, ``_SLACK_WEIGHT ‖s‖²``."""
    n, m = len(c), len(h)
    P2 = np.zeros((n + m, n + m))
    P2[:n, :n] = P
    P2.flat[n * (n + m + 1) :: n + m + 1] = _SLACK_WEIGHT
    c2 = np.concatenate([c, np.zeros(m)])
    G2 = np.hstack([G, -np.eye(m)])
    lb2 = np.concatenate([lb, np.zeros(m)])
    ub2 = np.concatenate([ub, np.full(m, 1e30)])
    x = _solve(P2, c2, G2, h, lb2, ub2, solver)
    if x is None or not np.all(np.isfinite(x)):
        return None
    return np.minimum(np.maximum(x[:n], lb), ub)


__all__ = ["build_qp", "qp_step"]
