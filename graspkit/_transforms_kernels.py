"""Compiled twins of :mod:`graspkit.transforms` helpers, for the numba kernels of higher layers.

A numba kernel cannot call a Python function, and the numpy originals pay ~1 µs of interpreter
overhead per array call, which is most of a 3×3 operation: so the kernels that need one of these
helpers in their inner loop (the DLS iteration of ``graspkit.ik._kernels``, the wrench fill of
``graspkit.quality.wrenches``) inline the scalar twin kept here, beside its original. Each twin
computes the same formulas; ``tests/test_transforms.py`` checks every twin against its original.
Compiled on first use and cached on disk (``cache=True``); ``inline="always"`` so a caller's loop
pays no call (numba passes each array argument as a reference-counted struct).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from graspkit.progress import announce_compiles

announce_compiles()  # one line on stderr when these kernels are first compiled


@njit(cache=True, inline="always")
def log3(R, out):  # type: ignore[no-untyped-def]  # pragma: no cover
    """Rotation vector of a rotation matrix into ``out (3,)``, safe near 0 and π: the compiled
    twin of :func:`graspkit.transforms.log_so3` for one matrix (the numba kernels cannot call it)."""
    cos = (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) * 0.5
    cos = min(1.0, max(-1.0, cos))
    angle = math.acos(cos)
    w0 = R[2, 1] - R[1, 2]
    w1 = R[0, 2] - R[2, 0]
    w2 = R[1, 0] - R[0, 1]
    if angle < 1e-6:
        f = 0.5 + angle * angle / 12.0
        out[0], out[1], out[2] = w0 * f, w1 * f, w2 * f
    elif angle > math.pi - 1e-3:
        # axis from the symmetric part, exact for any angle: (R + Rᵀ)/2 − cos I = (1 − cos) k kᵀ;
        # sign from the antisymmetric part, which still carries sin θ k. The original's bound:
        # at π − 1e-4 (this kernel's bound before it moved here) the sin θ of the formula below
        # turned the arccos's rounding into 1.4e-7 rad of error between π − 1e-3 and π − 1e-4
        one_m = 1.0 - cos
        best = 0
        for i in range(1, 3):
            if R[i, i] > R[best, best]:
                best = i
        k = np.empty(3)
        for r in range(3):
            k[r] = ((R[r, best] + R[best, r]) * 0.5 - (cos if r == best else 0.0)) / one_m
        n = math.sqrt(k[0] * k[0] + k[1] * k[1] + k[2] * k[2])
        k0, k1, k2 = k[0] / n, k[1] / n, k[2] / n
        if k0 * w0 + k1 * w1 + k2 * w2 < 0:
            k0, k1, k2 = -k0, -k1, -k2
        out[0], out[1], out[2] = k0 * angle, k1 * angle, k2 * angle
    else:
        f = angle / (2.0 * math.sin(angle))
        out[0], out[1], out[2] = w0 * f, w1 * f, w2 * f


@njit(cache=True, inline="always")
def orthonormal_basis3(ax, ay, az):  # type: ignore[no-untyped-def]  # pragma: no cover
    """``(ux, uy, uz, vx, vy, vz)`` completing the unit vector ``a`` to the right-handed frame
    ``(u, v, a)``: the compiled twin of :func:`graspkit.transforms.orthonormal_basis` (same
    axis rule; the normalisation multiplies by ``1/|u|``, which may differ from the original's
    division in the last bit)."""
    bx, by, bz = abs(ax), abs(ay), abs(az)
    # u = a × e_k, e_k the axis of smallest |a_k|, the first on ties
    if bx <= by and bx <= bz:
        ux, uy, uz = 0.0, az, -ay
    elif by <= bz:
        ux, uy, uz = -az, 0.0, ax
    else:
        ux, uy, uz = ay, -ax, 0.0
    inv = 1.0 / np.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux * inv, uy * inv, uz * inv
    return ux, uy, uz, ay * uz - az * uy, az * ux - ax * uz, ax * uy - ay * ux
