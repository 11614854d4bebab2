"""Primitive contact wrenches: linearised friction cones and soft-finger torsion.

The symbols follow ``docs/conventions.md`` ("Grasp quality symbols"). A contact at ``p`` with
inward unit normal ``n`` and Coulomb friction ``mu`` contributes ``m = edges`` force primitives

    f_j = n + mu (cos θ_j t1 + sin θ_j t2),   θ_j = 2πj/m,

with the fixed tangent frame ``t1 = normalize(n × e_k)`` (``e_k`` the coordinate axis of smallest
``|n_k|``, the first on ties) and ``t2 = n × t1``. Every primitive has unit normal component, so
the convex hull of all primitives bounds the *sum* of normal forces by one (the L1 grasp wrench
space). A soft finger (``soft_mu > 0``) adds two primitives that carry a torsional moment
``±soft_mu`` about the normal *together with* their unit normal force, the linearisation of the
elliptic soft-finger limit surface ``|f_t|²/mu² + tau_n²/soft_mu² <= f_n²`` by its equator (the
cone edges) and its two poles. Each primitive wrench is ``w = [f ; (p − c) × f / rho]``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike

from graspkit._transforms_kernels import orthonormal_basis3
from graspkit.errors import ConfigError
from graspkit.progress import announce_compiles
from graspkit.transforms import orthonormal_basis
from graspkit.typed import FloatArray

announce_compiles()  # one line on stderr when these kernels are first compiled

#: largest accepted deviation of a normal's length from one
NORMAL_TOLERANCE = 1e-6


@dataclass(frozen=True, kw_only=True)
class QualityConfig:
    """Contact model of the grasp wrench space.

    Attributes:
        mu: Coulomb friction coefficient [-], ``>= 0``.
        edges: number ``m`` of friction-cone edges per contact, ``>= 3``.
        soft_mu: torsional friction of a soft finger as a length [m]: the largest moment about the
            normal per newton of normal force. For a circular pad of radius ``a`` pressed with
            uniform pressure it is ``(2/3) a mu``; with a Hertzian pressure ``(3π/16) a mu``.
            ``0`` means hard-finger point contacts.
    """

    mu: float = 0.5
    edges: int = 8
    soft_mu: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mu) and self.mu >= 0.0):
            raise ConfigError("mu", f"friction coefficient must be finite and >= 0, got {self.mu}")
        if isinstance(self.edges, bool) or not isinstance(self.edges, (int, np.integer)):
            raise ConfigError("edges", f"must be an integer, got {self.edges!r}")
        if self.edges < 3:
            raise ConfigError("edges", f"a friction cone needs at least 3 edges, got {self.edges}")
        if not (math.isfinite(self.soft_mu) and self.soft_mu >= 0.0):
            raise ConfigError("soft_mu", f"torsional friction [m] must be >= 0, got {self.soft_mu}")

    @property
    def primitives_per_contact(self) -> int:
        """Number of primitive wrenches of one contact: ``edges`` (+ 2 for a soft finger)."""
        return int(self.edges) + (2 if self.soft_mu > 0.0 else 0)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form, stored in database metadata."""
        out = asdict(self)
        out["edges"] = int(out["edges"])
        out["model"] = "soft_finger_elliptic_poles" if self.soft_mu > 0 else "hard_finger"
        return out


def tangent_frames(normals: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The fixed orthonormal tangents ``(t1, t2)`` of unit normals ``(..., 3)``.

    ``t1 = normalize(n × e_k)`` with ``e_k`` the axis of smallest ``|n_k|`` (first on ties) and
    ``t2 = n × t1``; fixing the frame makes ε independent of how an implementation happens to turn
    the cone polygon. This is :func:`graspkit.transforms.orthonormal_basis` (the compiled
    wrench fill uses its twin).
    """
    return orthonormal_basis(normals)


def cone_edges(normals: ArrayLike, mu: float, edges: int) -> FloatArray:
    """Friction-cone edge forces ``(..., edges, 3)`` with unit normal component."""
    n = np.asarray(normals, dtype=float)
    t1, t2 = tangent_frames(n)
    theta = 2.0 * np.pi * np.arange(edges) / edges
    c, s = np.cos(theta), np.sin(theta)
    return (
        n[..., None, :]
        + mu * c[:, None] * t1[..., None, :]
        + mu * s[:, None] * t2[..., None, :]
    )


@numba.njit(cache=True, nogil=True)
def _fill_wrenches(p, n, c, inv_rho, mu, cos_t, sin_t, soft_mu, W):  # type: ignore[no-untyped-def]
    """Compiled ``W[g, i, j] = [f_j ; (p_i − c_g) × f_j / rho_g]`` (numpy temporaries for a
    (10000, 4, 8, 6) batch cost ten times more); the tangents of :func:`tangent_frames` by its
    compiled twin."""
    N, k = p.shape[0], p.shape[1]
    m = cos_t.shape[0]
    for g in range(N):
        for i in range(k):
            nx, ny, nz = n[g, i, 0], n[g, i, 1], n[g, i, 2]
            t1x, t1y, t1z, t2x, t2y, t2z = orthonormal_basis3(nx, ny, nz)
            rx = p[g, i, 0] - c[g, 0]
            ry = p[g, i, 1] - c[g, 1]
            rz = p[g, i, 2] - c[g, 2]
            s = inv_rho[g]
            for j in range(W.shape[2]):
                if j < m:
                    a, b = mu * cos_t[j], mu * sin_t[j]
                    fx = nx + a * t1x + b * t2x
                    fy = ny + a * t1y + b * t2y
                    fz = nz + a * t1z + b * t2z
                    tor = 0.0
                else:
                    fx, fy, fz = nx, ny, nz
                    tor = soft_mu if j == m else -soft_mu  # ± torsion about the normal
                W[g, i, j, 0] = fx
                W[g, i, j, 1] = fy
                W[g, i, j, 2] = fz
                W[g, i, j, 3] = (ry * fz - rz * fy + tor * nx) * s
                W[g, i, j, 4] = (rz * fx - rx * fz + tor * ny) * s
                W[g, i, j, 5] = (rx * fy - ry * fx + tor * nz) * s


def _plain(a: np.ndarray) -> np.ndarray:
    """``a`` as a writable C-contiguous float64 array (copied only when it is not): numba
    compiles one signature per layout and read-only flag, and each costs seconds on a cold start."""
    return np.require(a, np.float64, ("C", "W"))


def _as_batch(points: ArrayLike, normals: ArrayLike) -> tuple[FloatArray, FloatArray]:
    p = np.asarray(points, dtype=float)
    n = np.asarray(normals, dtype=float)
    if p.ndim == 2 and n.ndim == 2:
        p, n = p[None], n[None]
    if p.ndim != 3 or p.shape[-1] != 3:
        raise ConfigError("points", f"expected shape (N, k, 3) or (k, 3), got {p.shape}")
    if n.shape != p.shape:
        raise ConfigError("normals", f"shape {n.shape} differs from points {p.shape}")
    if not (np.isfinite(p).all() and np.isfinite(n).all()):
        raise ConfigError("points", "contact points and normals must be finite")
    length = np.linalg.norm(n, axis=-1)
    bad = np.abs(length - 1.0) > NORMAL_TOLERANCE
    if bad.any():
        raise ConfigError(
            "normals",
            f"{int(bad.sum())} normals are not unit length (e.g. |n| = {length[bad][0]:.6g});"
            " pass inward unit normals (-outward)",
        )
    return p, n


def wrench_basis(
    points: ArrayLike,
    normals: ArrayLike,
    center: ArrayLike,
    rho: float | ArrayLike,
    config: QualityConfig | None = None,
) -> FloatArray:
    """Primitive wrenches of a batch of grasps.

    Args:
        points: ``(N, k, 3)`` contact points [m] (a single grasp ``(k, 3)`` is accepted).
        normals: ``(N, k, 3)`` **inward** unit normals.
        center: ``(3,)`` or ``(N, 3)`` torque reference, the object's centre of mass [m].
        rho: characteristic length [m] dividing torques, scalar or ``(N,)``.
        config: contact model; defaults to ``QualityConfig()``.

    Returns:
        ``(N, M, 6)`` wrenches ``[f ; (p − c) × f / rho]``, contact-major: the ``P =
        config.primitives_per_contact`` primitives of contact 0 first (its ``edges`` cone edges,
        then for soft fingers the ``+soft_mu`` and ``−soft_mu`` torsion primitives). ``M = k P``.
    """
    cfg = QualityConfig() if config is None else config
    p, n = _as_batch(points, normals)
    N, k, _ = p.shape
    c = np.asarray(center, dtype=float)
    if c.shape not in ((3,), (N, 3)):
        raise ConfigError("center", f"expected shape (3,) or ({N}, 3), got {c.shape}")
    r = np.asarray(rho, dtype=float)
    if r.shape not in ((), (N,)):
        raise ConfigError("rho", f"expected a scalar or shape ({N},), got {r.shape}")
    if not (np.isfinite(r).all() and (r > 0).all()):
        raise ConfigError("rho", "characteristic length must be finite and > 0 [m]")
    c = np.broadcast_to(c, (N, 3))
    inv_rho = np.broadcast_to(1.0 / r, (N,)).astype(float)
    P = cfg.primitives_per_contact
    W = np.empty((N, k, P, 6))
    theta = 2.0 * np.pi * np.arange(cfg.edges) / cfg.edges
    # writable C-contiguous copies: a read-only centre (a mesh's) would be a second signature
    _fill_wrenches(_plain(p), _plain(n), np.array(c, order="C"), np.array(inv_rho, order="C"), float(cfg.mu),
                   np.cos(theta), np.sin(theta), float(cfg.soft_mu), W)  # fmt: skip
    return W.reshape(N, k * P, 6)
