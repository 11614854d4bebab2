"""Pure-numpy builders of the shapes the viewer draws: boxes, cones, line segments, colours.

Nothing here imports meshcat, so the shapes can be tested against analytic references. Every
builder is vectorised over its batch (one array operation per shape kind, no Python loop per
grasp or contact) and returns plain ``(vertices (V, 3), faces (F, 3))`` triangle soups that the
scene turns into one meshcat mesh per group.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from graspkit.errors import ConfigError
from graspkit.gripper import Gripper
from graspkit.transforms import orthonormal_basis
from graspkit.typed import FloatArray, IntArray, Transform

#: Colour of values that have no quality (NaN: not scored, no force closure) [RGB 0..1].
NO_QUALITY_RGB = (0.55, 0.55, 0.55)
# red (worst) -> yellow -> green (best): readable on white and on meshcat's blue gradient
_RAMP = np.array([[0.85, 0.10, 0.10], [0.95, 0.80, 0.10], [0.10, 0.70, 0.20]])

# unit cube corners (x, y, z in {-1/2, +1/2}) and its 12 outward-wound triangles
_CUBE_VERTICES = np.array(
    [[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], dtype=float
)
_CUBE_FACES = np.array(
    [
        [0, 1, 3], [0, 3, 2],  # -x
        [4, 6, 7], [4, 7, 5],  # +x
        [0, 4, 5], [0, 5, 1],  # -y
        [2, 3, 7], [2, 7, 6],  # +y
        [0, 2, 6], [0, 6, 4],  # -z
        [1, 5, 7], [1, 7, 3],  # +z
    ],
    dtype=np.int64,
)  # fmt: skip


def quality_colors(values: ArrayLike, lo: float | None = None, hi: float | None = None) -> FloatArray:
    """RGB colours of quality values on a red → yellow → green ramp.

    Args:
        values: (n,) qualities (higher is better); NaN and ±inf mean "no quality".
        lo, hi: values mapped to pure red and pure green; default the finite min and max.

    Returns:
        (n, 3) float RGB in [0, 1]; non-finite values get :data:`NO_QUALITY_RGB`.
    """
    v = np.asarray(values, dtype=float).reshape(-1)
    finite = np.isfinite(v)
    out = np.empty((len(v), 3))
    out[:] = NO_QUALITY_RGB
    if not finite.any():
        return out
    lo = float(np.min(v[finite])) if lo is None else float(lo)
    hi = float(np.max(v[finite])) if hi is None else float(hi)
    span = hi - lo
    # one finite value (or all equal): the best colour, since nothing is worse
    s = np.ones(int(finite.sum())) if span <= 0 else np.clip((v[finite] - lo) / span, 0.0, 1.0)
    x = s * (len(_RAMP) - 1)
    i = np.minimum(x.astype(np.int64), len(_RAMP) - 2)
    t = (x - i)[:, None]
    out[finite] = (1.0 - t) * _RAMP[i] + t * _RAMP[i + 1]
    return out


def rgb_to_hex(rgb: ArrayLike) -> int:
    """A ``0xRRGGBB`` integer (meshcat's material colour) from RGB in [0, 1]."""
    r, g, b = np.clip(np.round(np.asarray(rgb, dtype=float)[:3] * 255), 0, 255).astype(int)
    return int(r) << 16 | int(g) << 8 | int(b)


def box_mesh(extents: ArrayLike, centres: ArrayLike) -> tuple[FloatArray, IntArray]:
    """Axis-aligned boxes merged into one triangle mesh.

    Args:
        extents: (m, 3) full box sizes [m].
        centres: (m, 3) box centres [m].

    Returns:
        ``vertices (8m, 3)`` and outward-wound ``faces (12m, 3)``.
    """
    ext = np.asarray(extents, dtype=float).reshape(-1, 3)
    ctr = np.asarray(centres, dtype=float).reshape(-1, 3)
    if ext.shape != ctr.shape:
        raise ConfigError("centres", f"expected {ext.shape} like the extents, got {ctr.shape}")
    vertices = _CUBE_VERTICES[None] * ext[:, None] + ctr[:, None]
    faces = _CUBE_FACES[None] + 8 * np.arange(len(ext))[:, None, None]
    return vertices.reshape(-1, 3), faces.reshape(-1, 3)


_OCTA_VERTICES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)
_OCTA_FACES = np.array(
    [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]], dtype=np.int64
)


def octahedra(centres: ArrayLike, radius: float) -> tuple[FloatArray, IntArray]:
    """Small octahedra (contact markers that keep their size in metres) merged into one mesh.

    Args:
        centres: (m, 3) marker centres [m].
        radius: centre-to-vertex distance [m].

    Returns:
        ``vertices (6m, 3)``, six per marker in order, and outward-wound ``faces (8m, 3)``.
    """
    c = np.asarray(centres, dtype=float).reshape(-1, 3)
    if not radius > 0:
        raise ConfigError("radius", f"must be positive, got {radius}")
    vertices = c[:, None] + radius * _OCTA_VERTICES[None]
    faces = _OCTA_FACES[None] + 6 * np.arange(len(c))[:, None, None]
    return vertices.reshape(-1, 3), faces.reshape(-1, 3)


def gripper_mesh(gripper: Gripper, aperture: float) -> tuple[FloatArray, IntArray]:
    """The fingers and palm of ``gripper`` open at ``aperture`` [m], in its TCP frame.

    Returns:
        ``vertices (24, 3)`` and ``faces (36, 3)``: finger a, finger b, palm.
    """
    extents, centres = gripper.box_geometry(np.array([aperture]))
    return box_mesh(extents[0], centres[0])


def cone_mesh(
    apex: ArrayLike, axis: ArrayLike, half_angle: float, height: float, segments: int = 12
) -> tuple[FloatArray, IntArray]:
    """Open cones (side surface only) merged into one triangle mesh.

    Args:
        apex: (m, 3) cone apices [m].
        axis: (m, 3) directions from the apex into the cone (normalised here).
        half_angle: cone half-angle [rad], in [0, π/2); a friction cone has ``arctan(μ)``.
        height: distance from the apex to the rim along the axis [m].
        segments: rim vertices per cone.

    Returns:
        ``vertices (m (segments + 1), 3)``, apex first then the rim, and
        ``faces (m segments, 3)``.
    """
    p = np.asarray(apex, dtype=float).reshape(-1, 3)
    a = np.asarray(axis, dtype=float).reshape(-1, 3)
    if p.shape != a.shape:
        raise ConfigError("axis", f"expected {p.shape} like the apices, got {a.shape}")
    if not 0.0 <= half_angle < np.pi / 2:
        raise ConfigError("half_angle", f"must be in [0, pi/2) rad, got {half_angle}")
    if segments < 3:
        raise ConfigError("segments", f"a cone needs >= 3 rim segments, got {segments}")
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ConfigError("axis", "cone axes must be non-zero")
    a = a / norm
    u, v = orthonormal_basis(a)
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    radius = height * np.tan(half_angle)
    rim = (
        p[:, None]
        + height * a[:, None]
        + radius * (np.cos(phi)[None, :, None] * u[:, None] + np.sin(phi)[None, :, None] * v[:, None])
    )
    vertices = np.concatenate([p[:, None], rim], axis=1)  # (m, segments + 1, 3)
    k = np.arange(segments)
    one = np.stack([np.zeros(segments, dtype=np.int64), 1 + k, 1 + (k + 1) % segments], axis=1)
    faces = one[None] + (segments + 1) * np.arange(len(p))[:, None, None]
    return vertices.reshape(-1, 3), faces.reshape(-1, 3)


def line_segments(starts: ArrayLike, ends: ArrayLike) -> FloatArray:
    """``(2m, 3)`` vertex list ``s0, e0, s1, e1, ...`` of a meshcat ``LineSegments`` object."""
    s = np.asarray(starts, dtype=float).reshape(-1, 3)
    e = np.asarray(ends, dtype=float).reshape(-1, 3)
    if s.shape != e.shape:
        raise ConfigError("ends", f"expected {s.shape} like the starts, got {e.shape}")
    return np.stack([s, e], axis=1).reshape(-1, 3)


def backed_off(T_frame_tcp: ArrayLike, distance: float) -> Transform:
    """TCP poses moved back by ``distance`` [m] along their approach axis (TCP −z).

    The planner's *approaching pose* (paper §4.2) is the grasp pose backed off this way.
    ``T_frame_tcp``: (N, 4, 4) or (4, 4); returns the same shape.
    """
    T = np.array(T_frame_tcp, dtype=float)
    T[..., :3, 3] -= distance * T[..., :3, 2]
    return T


def best_per_pair(pair_index: ArrayLike, values: ArrayLike, n_pairs: int) -> FloatArray:
    """Best (largest finite) candidate value of each contact pair; NaN where a pair has none.

    Args:
        pair_index: (N,) pair row of each candidate.
        values: (N,) candidate quality (NaN: not in force closure).
        n_pairs: number of pairs.

    Returns:
        (n_pairs,) float.
    """
    idx = np.asarray(pair_index, dtype=np.int64).reshape(-1)
    val = np.asarray(values, dtype=float).reshape(-1)
    if idx.shape != val.shape:
        raise ConfigError("values", f"expected {idx.shape} like pair_index, got {val.shape}")
    if len(idx) and (idx.min() < 0 or idx.max() >= n_pairs):
        raise ConfigError("pair_index", f"rows must be in [0, {n_pairs}), got [{idx.min()}, {idx.max()}]")
    best = np.full(n_pairs, -np.inf)
    ok = np.isfinite(val)
    np.maximum.at(best, idx[ok], val[ok])
    best[~np.isfinite(best)] = np.nan
    return best


__all__ = [
    "NO_QUALITY_RGB",
    "backed_off",
    "best_per_pair",
    "box_mesh",
    "cone_mesh",
    "gripper_mesh",
    "line_segments",
    "octahedra",
    "orthonormal_basis",
    "quality_colors",
    "rgb_to_hex",
]
