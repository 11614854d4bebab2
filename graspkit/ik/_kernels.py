"""Numba kernels of the DLS iteration: one target's FK, task error, damped solve and limits.

The numpy path of :mod:`graspkit.ik.solve` pays ~1 µs of interpreter overhead per array call,
so a 6×6 step costs 20–40 µs from Python however small the maths is. These kernels run the same
algorithm (same formulas, same order of operations; ``tests/test_ik_kernels.py`` checks them
against the numpy path and Pinocchio) compiled, one target at a time, so a batch solve costs a few
microseconds per target and iteration. Compiled on first use and cached on disk (``cache=True``).

Array conventions: a chain is described by per-joint arrays (see :class:`SerialChain`), a task by
its target ``Tt (4, 4)``, its row map ``B (m, 6)`` (target-frame rows of [Δp; rotation vector]),
``sw (m,)`` square-root weights and integers (mode 0 pose / 1 position+axis / 2 position, axis,
number of position rows, approach-slack row or −1). Settings travel in one float array, see
:func:`pack_config`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from graspkit._transforms_kernels import log3
from graspkit.progress import announce_compiles

announce_compiles()  # one line on stderr when these kernels are first compiled

# indices into the packed settings array
TOL_P, TOL_R, DMIN, DMAX, W0, EREF, MAXSTEP, GAIN, STALL, SLACK = range(10)


def pack_config(config, slack: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Settings of :class:`~graspkit.ik.IKConfig` (and the task's approach slack) as floats."""
    return np.array([
        config.tol_position, config.tol_orientation, config.damping_min, config.damping_max,
        config.manipulability_threshold, config.damping_error_scale, config.max_step, config.gain,
        float(config.stall_steps), slack,
    ])


@njit(cache=True)
def _mat3(A, B):  # pragma: no cover
    # hand-written 3×3 product: numba's @ goes through BLAS, ~1 µs of call overhead each
    C = np.empty((3, 3))
    _mat3_into(A, B, C)
    return C


@njit(cache=True, inline="always")
def _mat3_into(A, B, C):  # pragma: no cover
    for r in range(3):
        for c in range(3):
            C[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]


@njit(cache=True)
def fk(q, jA, jB, jC, jp0, jaxis, jrev, jqi, jcol, R_tcp, p_tcp, dof, R_out, p_out, J_out):  # pragma: no cover
    """TCP rotation, position and LOCAL_WORLD_ALIGNED Jacobian (6, dof) of one configuration."""
    nj = jA.shape[0]
    _fk_ws(q, jA, jB, jC, jp0, jaxis, jrev, jqi, jcol, R_tcp, p_tcp, dof, R_out, p_out, J_out,
           np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.zeros((nj, 3)), np.zeros((nj, 3)))


# the scratch-taking helpers are inlined into the batch loop (numba IR inlining): a call passes
# each array as a struct with reference counting, which cost ~25 % of an iteration
@njit(cache=True, inline="always")
def _fk_ws(q, jA, jB, jC, jp0, jaxis, jrev, jqi, jcol, R_tcp, p_tcp, dof, R_out, p_out, J_out,
           R, Rn, local, p, zs, os):  # pragma: no cover
    """:func:`fk` with caller-owned scratch (``R, Rn, local (3, 3)``, ``p (3,)``, ``zs, os
    (nj, 3)``): the solve loops call it thousands of times, and each small allocation costs
    about as much as the arithmetic."""
    for r in range(3):
        for c in range(3):
            R[r, c] = 1.0 if r == c else 0.0
        p[r] = 0.0
    nj = jA.shape[0]
    for k in range(dof):
        for r in range(6):
            J_out[r, k] = 0.0
    for j in range(nj):
        # p += R p0
        for r in range(3):
            p[r] += R[r, 0] * jp0[j, 0] + R[r, 1] * jp0[j, 1] + R[r, 2] * jp0[j, 2]
        th = q[jqi[j]]
        if jrev[j]:
            s = math.sin(th)
            c1 = 1.0 - math.cos(th)
            for r in range(3):
                for c in range(3):
                    local[r, c] = jA[j, r, c] + s * jB[j, r, c] + c1 * jC[j, r, c]
        else:
            for r in range(3):
                for c in range(3):
                    local[r, c] = jA[j, r, c]
            # prismatic: p += R (R0 axis) θ
            for r in range(3):
                ax = jA[j, r, 0] * jaxis[j, 0] + jA[j, r, 1] * jaxis[j, 1] + jA[j, r, 2] * jaxis[j, 2]
                zs[j, r] = ax
            for r in range(3):
                p[r] += (R[r, 0] * zs[j, 0] + R[r, 1] * zs[j, 1] + R[r, 2] * zs[j, 2]) * th
        _mat3_into(R, local, Rn)
        for r in range(3):
            for c in range(3):
                R[r, c] = Rn[r, c]
        for r in range(3):
            zs[j, r] = R[r, 0] * jaxis[j, 0] + R[r, 1] * jaxis[j, 1] + R[r, 2] * jaxis[j, 2]
            os[j, r] = p[r]
    for r in range(3):
        p_out[r] = p[r] + R[r, 0] * p_tcp[0] + R[r, 1] * p_tcp[1] + R[r, 2] * p_tcp[2]
    _mat3_into(R, R_tcp, R_out)
    for j in range(nj):
        col = jcol[j]
        if col < 0:
            continue
        z0, z1, z2 = zs[j, 0], zs[j, 1], zs[j, 2]
        if jrev[j]:
            r0 = p_out[0] - os[j, 0]
            r1 = p_out[1] - os[j, 1]
            r2 = p_out[2] - os[j, 2]
            J_out[0, col] = z1 * r2 - z2 * r1
            J_out[1, col] = z2 * r0 - z0 * r2
            J_out[2, col] = z0 * r1 - z1 * r0
            J_out[3, col] = z0
            J_out[4, col] = z1
            J_out[5, col] = z2
        else:
            J_out[0, col] = z0
            J_out[1, col] = z1
            J_out[2, col] = z2


@njit(cache=True)
def residual(R, p, J, Tt, B, sw, mode, axis, npos, slack_row, slack, e, Jw):  # pragma: no cover
    """Task error e (m,), weighted Jacobian Jw (m, dof); returns (position_error, orientation_error)."""
    return _residual_ws(R, p, J, Tt, B, sw, mode, axis, npos, slack_row, slack, e, Jw, np.empty(6), np.empty(3),
                        np.empty((3, 3)))


@njit(cache=True, inline="always")
def _residual_ws(R, p, J, Tt, B, sw, mode, axis, npos, slack_row, slack, e, Jw, v, w, M):  # pragma: no cover
    """:func:`residual` with caller-owned scratch ``v (6,)``, ``w (3,)``, ``M (3, 3)``."""
    for r in range(3):
        v[r] = Tt[r, 3] - p[r]
    for r in range(3):
        w[r] = 0.0
    if mode == 0:
        # M = Rt Rᵀ
        for r in range(3):
            for c in range(3):
                M[r, c] = Tt[r, 0] * R[c, 0] + Tt[r, 1] * R[c, 1] + Tt[r, 2] * R[c, 2]
        log3(M, w)
    elif mode == 1:
        a0, a1, a2 = R[0, axis], R[1, axis], R[2, axis]
        b0, b1, b2 = Tt[0, axis], Tt[1, axis], Tt[2, axis]
        c0 = a1 * b2 - a2 * b1
        c1 = a2 * b0 - a0 * b2
        c2 = a0 * b1 - a1 * b0
        s = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        ang = math.atan2(s, a0 * b0 + a1 * b1 + a2 * b2)
        if s > 1e-12:
            w[0], w[1], w[2] = c0 / s * ang, c1 / s * ang, c2 / s * ang
        else:
            # antiparallel (or equal): any axis ⟂ a
            if abs(a0) < 0.9:
                f0, f1, f2 = 0.0, a2, -a1
            else:
                f0, f1, f2 = -a2, 0.0, a0
            n = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
            w[0], w[1], w[2] = f0 / n * ang, f1 / n * ang, f2 / n * ang
    for r in range(3):
        v[3 + r] = w[r]
    m = B.shape[0]
    dof = J.shape[1]
    pe2 = 0.0
    re2 = 0.0
    for i in range(m):
        acc = 0.0
        for k in range(6):
            acc += B[i, k] * v[k]
        if i == slack_row and slack > 0.0:
            acc = math.copysign(max(abs(acc) - slack, 0.0), acc)
        e[i] = acc
        if i < npos:
            pe2 += acc * acc
        else:
            re2 += acc * acc
        for c in range(dof):
            s = 0.0
            for k in range(6):
                s += B[i, k] * J[k, c]
            Jw[i, c] = s * sw[i]
    return math.sqrt(pe2), math.sqrt(re2)


@njit(cache=True)
def _cholesky_solve(A, b, x):  # pragma: no cover
    """Solve A x = b for SPD A in place of a copy; returns Π diag(L) (0 if not SPD)."""
    k = A.shape[0]
    return _cholesky_ws(A, b, x, np.zeros((k, k)), np.empty(k))


@njit(cache=True, inline="always")
def _cholesky_ws(A, b, x, L, y):  # pragma: no cover
    """:func:`_cholesky_solve` with caller-owned scratch ``L (k, k)`` (zeroed here), ``y (k,)``."""
    k = A.shape[0]
    for i in range(k):
        for j in range(k):
            L[i, j] = 0.0
    prod = 1.0
    for i in range(k):
        for j in range(i + 1):
            s = A[i, j]
            for t in range(j):
                s -= L[i, t] * L[j, t]
            if i == j:
                if s <= 0.0:
                    return 0.0
                L[i, i] = math.sqrt(s)
                prod *= L[i, i]
            else:
                L[i, j] = s / L[j, j]
    for i in range(k):
        s = b[i]
        for t in range(i):
            s -= L[i, t] * y[t]
        y[i] = s / L[i, i]
    for i in range(k - 1, -1, -1):
        s = y[i]
        for t in range(i + 1, k):
            s -= L[t, i] * x[t]
        x[i] = s / L[i, i]
    return prod


@njit(cache=True)
def damped_solve(Jw, ew, cfg, dq):  # pragma: no cover
    """The damped least-squares step with the manipulability/error damping schedule."""
    m, n = Jw.shape
    k = m if m <= n else n
    _damped_ws(Jw, ew, cfg, dq, np.empty((k, k)), np.empty(k), np.empty((k, k)), np.empty(k), np.empty((k, k)),
               np.empty(k))


# a call, not inlined: solve_batch uses it twice (the step and the re-solve at the limits) and
# every inlined copy costs seconds of compile time on a cold start; without the runtime (it
# allocates nothing) the call does no atomic reference counting of its array arguments
@njit(cache=True, _nrt=False)  # type: ignore[call-overload]
def _damped_ws(Jw, ew, cfg, dq, G, rhs, A, x, L, y):  # pragma: no cover
    """:func:`damped_solve` with caller-owned scratch (``G, A, L (k, k)``, ``rhs, x, y (k,)``
    with k = min(m, n))."""
    m, n = Jw.shape
    rows = m <= n
    k = m if rows else n
    if rows:
        for i in range(m):
            for j in range(m):
                s = 0.0
                for c in range(n):
                    s += Jw[i, c] * Jw[j, c]
                G[i, j] = s
            rhs[i] = ew[i]
    else:
        for i in range(n):
            for j in range(n):
                s = 0.0
                for r in range(m):
                    s += Jw[r, i] * Jw[r, j]
                G[i, j] = s
            s = 0.0
            for r in range(m):
                s += Jw[r, i] * ew[r]
            rhs[i] = s
    mean_eig = 0.0
    for i in range(k):
        mean_eig += G[i, i]
    mean_eig /= k
    lam2 = cfg[DMIN] * cfg[DMIN]
    for i in range(k):
        for j in range(k):
            A[i, j] = G[i, j]
        A[i, i] += lam2
        x[i] = 0.0
    prod = _cholesky_ws(A, rhs, x, L, y)
    w = prod / mean_eig ** (k / 2.0) if prod > 0.0 and mean_eig > 0.0 else 0.0
    w0 = cfg[W0]
    if w < w0:
        fade = 1.0
        if cfg[EREF] > 0.0:
            ee = 0.0
            for i in range(m):
                ee += ew[i] * ew[i]
            fade = min(1.0, ee / (cfg[EREF] * cfg[EREF]))
        lam2 = lam2 + cfg[DMAX] * cfg[DMAX] * (1.0 - w / w0) ** 2 * fade
        for i in range(k):
            for j in range(k):
                A[i, j] = G[i, j]
            A[i, i] += max(lam2, 1e-12)
        _cholesky_ws(A, rhs, x, L, y)
    if rows:
        for c in range(n):
            s = 0.0
            for i in range(m):
                s += Jw[i, c] * x[i]
            dq[c] = s
    else:
        for c in range(n):
            dq[c] = x[c]


@njit(cache=True)
def limited_step(q_arm, dq, lower, upper, Jw, ew, cfg, out):  # pragma: no cover
    """Clamping loop at the limits, step cap and gain: writes the new arm joints to ``out``."""
    m, n = Jw.shape
    k = m if m <= n else n
    _limited_ws(q_arm, dq, lower, upper, Jw, ew, cfg, out, np.empty(n, dtype=np.bool_), np.empty(n), np.empty(m),
                np.empty((m, n)), np.empty((k, k)), np.empty(k), np.empty((k, k)), np.empty(k), np.empty((k, k)),
                np.empty(k))


@njit(cache=True, inline="always")
def _limited_ws(q_arm, dq, lower, upper, Jw, ew, cfg, out, mask, dq_out, e2, J2, G, rhs, A, x, L, y):  # pragma: no cover
    """:func:`limited_step` with caller-owned scratch (``mask, dq_out (n,)``, ``e2 (m,)``,
    ``J2 (m, n)`` and the :func:`_damped_ws` scratch)."""
    n = q_arm.shape[0]
    m = ew.shape[0]
    hit = False
    for c in range(n):
        mask[c] = False
    for c in range(n):
        v = q_arm[c] + dq[c]
        if v < lower[c] or v > upper[c]:
            mask[c] = True
            hit = True
    if hit:
        for c in range(n):
            dq_out[c] = 0.0
            if mask[c]:
                v = min(max(q_arm[c] + dq[c], lower[c]), upper[c])
                dq_out[c] = v - q_arm[c]
        for r in range(m):
            e2[r] = ew[r]
            for c in range(n):
                J2[r, c] = Jw[r, c]
        for r in range(m):
            for c in range(n):
                if mask[c]:
                    e2[r] -= Jw[r, c] * dq_out[c]
                    J2[r, c] = 0.0
        _damped_ws(J2, e2, cfg, dq, G, rhs, A, x, L, y)
        for c in range(n):
            if mask[c]:
                dq[c] = dq_out[c]
    peak = 0.0
    for c in range(n):
        peak = max(peak, abs(dq[c]))
    scale = cfg[GAIN]
    if peak > cfg[MAXSTEP]:
        scale *= cfg[MAXSTEP] / peak
    for c in range(n):
        out[c] = min(max(q_arm[c] + scale * dq[c], lower[c]), upper[c])


@njit(cache=True)
def solve_batch(Q, starts, Tt, B, sw, mode, axis, npos, slack_row, cfg, max_iters,
                jA, jB, jC, jp0, jaxis, jrev, jqi, jcol, R_tcp, p_tcp, arm_qi, lower, upper,
                q_out, conv, iters, pe_out, re_out, used):  # pragma: no cover
    """DLS solve of N targets, each from its start configurations in turn (restarts).

    Q (N, nq) full configurations (non-arm joints), starts (N, S, dof), Tt (N, 4, 4),
    B (N, m, 6). Outputs: q_out (N, dof) best arm joints, conv, iters, pe_out, re_out, used.
    """
    N = Q.shape[0]
    S = starts.shape[1]
    dof = arm_qi.shape[0]
    m = B.shape[1]
    R = np.empty((3, 3))
    p = np.empty(3)
    J = np.empty((6, dof))
    e = np.empty(m)
    Jw = np.empty((m, dof))
    ew = np.empty(m)
    dq = np.empty(dof)
    nxt = np.empty(dof)
    q_arm = np.empty(dof)
    # scratch of the inner kernels, allocated once per batch (see _fk_ws)
    nj = jA.shape[0]
    f_R, f_Rn, f_local, f_p = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    f_zs, f_os = np.zeros((nj, 3)), np.zeros((nj, 3))
    r_v, r_w, r_M = np.empty(6), np.empty(3), np.empty((3, 3))
    k = m if m <= dof else dof
    d_G, d_rhs, d_A, d_x, d_L, d_y = (np.empty((k, k)), np.empty(k), np.empty((k, k)), np.empty(k),
                                      np.empty((k, k)), np.empty(k))
    l_mask, l_dq, l_e, l_J = np.empty(dof, dtype=np.bool_), np.empty(dof), np.empty(m), np.empty((m, dof))
    tp, tr = cfg[TOL_P], cfg[TOL_R]
    stall = int(cfg[STALL])
    for i in range(N):
        q = Q[i].copy()
        best_score = np.inf
        total = 0
        for s in range(S):
            for c in range(dof):
                q[arm_qi[c]] = starts[i, s, c]
            best_cost = np.inf
            since = 0
            done = False
            for it in range(max_iters + 1):
                _fk_ws(q, jA, jB, jC, jp0, jaxis, jrev, jqi, jcol, R_tcp, p_tcp, dof, R, p, J,
                       f_R, f_Rn, f_local, f_p, f_zs, f_os)
                pe, re = _residual_ws(R, p, J, Tt[i], B[i], sw, mode, axis, npos, slack_row, cfg[SLACK], e, Jw,
                                      r_v, r_w, r_M)
                cost = pe / tp + re / tr
                converged = pe <= tp and re <= tr
                # keep the best configuration; a converged one always wins (a lower score can
                # belong to an unconverged attempt, e.g. 1.1 mm and 0 rad)
                if cost < best_score or converged:
                    best_score = cost
                    for c in range(dof):
                        q_out[i, c] = q[arm_qi[c]]
                    pe_out[i], re_out[i] = pe, re
                if converged:
                    done = True
                    break
                if it == max_iters:
                    break
                if cost < best_cost * (1.0 - 1e-3):
                    best_cost = cost
                    since = 0
                else:
                    since += 1
                    if since >= stall:
                        break
                for r in range(m):
                    ew[r] = e[r] * sw[r]
                _damped_ws(Jw, ew, cfg, dq, d_G, d_rhs, d_A, d_x, d_L, d_y)
                for c in range(dof):
                    q_arm[c] = q[arm_qi[c]]
                _limited_ws(q_arm, dq, lower, upper, Jw, ew, cfg, nxt, l_mask, l_dq, l_e, l_J,
                            d_G, d_rhs, d_A, d_x, d_L, d_y)
                for c in range(dof):
                    q[arm_qi[c]] = nxt[c]
                total += 1
            used[i] = s
            if done:
                conv[i] = True
                break
        iters[i] = total


@njit(cache=True)
def step_one(R, p, J, Tt, B, sw, mode, axis, npos, slack_row, cfg, q_arm, lower, upper, out):  # pragma: no cover
    """One DLS step from a TCP pose and Jacobian (Pinocchio's): writes the next arm joints to
    ``out`` unless converged; returns (position_error, orientation_error, converged)."""
    m = B.shape[0]
    dof = J.shape[1]
    e = np.empty(m)
    Jw = np.empty((m, dof))
    pe, re = residual(R, p, J, Tt, B, sw, mode, axis, npos, slack_row, cfg[SLACK], e, Jw)
    if pe <= cfg[TOL_P] and re <= cfg[TOL_R]:
        return pe, re, True
    ew = np.empty(m)
    for r in range(m):
        ew[r] = e[r] * sw[r]
    dq = np.empty(dof)
    damped_solve(Jw, ew, cfg, dq)
    limited_step(q_arm, dq, lower, upper, Jw, ew, cfg, out)
    return pe, re, False
