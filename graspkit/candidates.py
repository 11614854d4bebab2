"""Gripper grasp candidates from opposite contact pairs (paper §4.1).

A contact pair becomes candidate gripper poses when

1. its width fits the aperture with clearance: ``min_aperture <= width`` and
   ``width + 2 * clearance <= max_aperture``;
2. both contacts lie inside the friction cone of the closing line: the angle between the line and
   each contact's inward normal is at most ``atan(mu)``;
3. for each of ``n_roll`` rotations of the approach axis about the closing line, the fingers
   (opened to ``width + 2 * clearance``) and the palm do not intersect the object.

The TCP sits at the pair's midpoint with y along ``points[:, 1] - points[:, 0]`` (finger a on -y
touches ``points[:, 0]``) and z the approach axis; candidates stay in the object frame.

Collision test. Each gripper box is probed by line segments lying on its faces (a square lattice
of spacing ``probe_spacing`` on every face, along the three box axes) plus its three centre
lines; each segment is one first-hit Embree query clipped to the segment
(:func:`graspkit.contacts.segments_cross`). A box collides when a segment touches the surface;
a box none of whose segments does is either clear or buried in the object, and one inside test of
its centre (:func:`graspkit.contacts.contains_points`) tells which. Lines are exact along their
length, unlike point samples (a 4 mm mug wall slips between sample points spaced 5 mm apart, not
between lines crossing it), and they reuse the vectorised Embree caster: one query per segment,
no Python loop per pose. A feature that pokes into a box between probe lines by less than about
half the spacing can be missed; ``probe_spacing`` trades that against time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from graspkit.contacts import ContactPairs, contains_points, segments_cross
from graspkit.errors import ConfigError
from graspkit.gripper import Gripper
from graspkit.mesh import ObjectMesh
from graspkit.typed import ArrayLike, BoolArray, FloatArray, IntArray

#: Probe rays cast per batch (bounds the memory of the collision test).
_CHUNK = 400_000


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class CandidateStats:
    """Counts of one candidate generation.

    Attributes:
        pairs_in: contact pairs given.
        pairs_fit: pairs whose width fits the aperture with clearance.
        pairs_in_cone: of those, pairs with both contacts inside the friction cone.
        poses: gripper poses tried (``pairs_in_cone * n_roll``).
        collision_free: poses whose fingers and palm are clear of the object (the candidates).
    """

    pairs_in: int
    pairs_fit: int
    pairs_in_cone: int
    poses: int
    collision_free: int


@dataclass(frozen=True, eq=False)
class GraspCandidates:
    """Collision-free gripper poses on contact pairs, structure of arrays, in the object frame.

    Attributes:
        T_object_tcp: (N, 4, 4) TCP poses: origin at the pair midpoint, y along
            ``points[:, 1] - points[:, 0]``, z the approach axis (palm towards the object).
        width: (N,) distance between the contacts [m].
        pair_index: (N,) index of the contact pair in the :class:`ContactPairs` given.
        roll: (N,) rotation of the approach axis about y from the reference approach [rad].
        points: (N, 2, 3) the contacts of finger a (-y) and finger b (+y) [m].
        normals: (N, 2, 3) their outward unit normals.
        stats: counts of the generation.
    """

    T_object_tcp: FloatArray = field(repr=False)
    width: FloatArray = field(repr=False)
    pair_index: IntArray = field(repr=False)
    roll: FloatArray = field(repr=False)
    points: FloatArray = field(repr=False)
    normals: FloatArray = field(repr=False)
    stats: CandidateStats

    def __post_init__(self) -> None:
        n = len(self.width)
        shapes = {"T_object_tcp": (n, 4, 4), "width": (n,), "pair_index": (n,), "roll": (n,),
                  "points": (n, 2, 3), "normals": (n, 2, 3)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ConfigError(f"GraspCandidates.{name}", f"expected shape {shape}, got "
                                  f"{np.shape(getattr(self, name))}")

    def __len__(self) -> int:
        return int(len(self.width))

    def subset(self, index: ArrayLike) -> GraspCandidates:
        """The candidates selected by a boolean mask or an index array (stats unchanged)."""
        i = np.asarray(index)
        return GraspCandidates(
            T_object_tcp=_readonly(self.T_object_tcp[i]), width=_readonly(self.width[i]),
            pair_index=_readonly(self.pair_index[i]), roll=_readonly(self.roll[i]),
            points=_readonly(self.points[i]), normals=_readonly(self.normals[i]), stats=self.stats,
        )


# --- poses ----------------------------------------------------------------------------------------


def reference_approach(y: FloatArray) -> FloatArray:
    """Approach axis at roll 0 for closing axes ``y`` (n, 3): the coordinate axis least aligned
    with y, made orthogonal to it. Deterministic, so a roll angle names one pose."""
    e = np.zeros_like(y)
    e[np.arange(len(y)), np.argmin(np.abs(y), axis=1)] = 1.0
    z = e - np.einsum("ij,ij->i", e, y)[:, None] * y
    return z / np.linalg.norm(z, axis=1, keepdims=True)


def tcp_poses(points: FloatArray, roll: FloatArray) -> FloatArray:
    """TCP poses (n, 4, 4) for contact pairs (n, 2, 3) and roll angles (n,) [rad].

    y is the unit closing line from ``points[:, 0]`` to ``points[:, 1]``; z is
    :func:`reference_approach` rotated by ``roll`` about y; x = y × z.
    """
    p0, p1 = points[:, 0], points[:, 1]
    y = p1 - p0
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z0 = reference_approach(y)
    x0 = np.cross(y, z0)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    T = np.zeros((len(points), 4, 4))
    T[:, :3, 0] = c * x0 - s * z0
    T[:, :3, 1] = y
    T[:, :3, 2] = s * x0 + c * z0
    T[:, :3, 3] = (p0 + p1) / 2.0
    T[:, 3, 3] = 1.0
    return T


# --- collision probes -----------------------------------------------------------------------------


def probe_lines(extents: FloatArray, spacing: float) -> tuple[FloatArray, IntArray]:
    """Segments probing a box centred at the origin: starts (L, 3) and axis (L,) of each.

    Segment l runs from ``starts[l]`` along box axis ``axis[l]`` over the box's full extent on that
    axis. For each axis the segments sit on the perimeter of the box's cross-section (so every face
    carries a square lattice of spacing at most ``spacing``), plus the centre line.
    """
    starts, axes = [], []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        gb = np.linspace(-extents[b] / 2, extents[b] / 2, max(2, int(np.ceil(extents[b] / spacing)) + 1))
        gc = np.linspace(-extents[c] / 2, extents[c] / 2, max(2, int(np.ceil(extents[c] / spacing)) + 1))
        pts = [np.column_stack((gb, np.full_like(gb, gc[0]))),
               np.column_stack((gb, np.full_like(gb, gc[-1]))),
               np.column_stack((np.full(len(gc) - 2, gb[0]), gc[1:-1])),
               np.column_stack((np.full(len(gc) - 2, gb[-1]), gc[1:-1])),
               np.zeros((1, 2))]
        bc = np.vstack(pts)
        s = np.zeros((len(bc), 3))
        s[:, a] = -extents[a] / 2
        s[:, b], s[:, c] = bc[:, 0], bc[:, 1]
        starts.append(s)
        axes.append(np.full(len(bc), a, dtype=np.int64))
    return np.vstack(starts), np.concatenate(axes)


def collision_free(mesh: ObjectMesh, T_object_tcp: FloatArray, aperture: FloatArray,
                   gripper: Gripper, *, probe_spacing: float = 0.005) -> BoolArray:
    """Whether the gripper at each pose (n, 4, 4) and aperture (n,) is clear of the object.

    A box collides when one of its probe segments touches the surface; a box none of whose
    segments does is either clear or buried in the object, which one inside test of its centre
    tells apart. Most rejected poses collide grossly, so every box is first probed along its 12
    edges and 3 centre lines only, and the full lattice is cast for the poses still clear:
    fingers before the palm, each stage on the survivors of the one before.
    """
    T_object_tcp = np.asarray(T_object_tcp, dtype=np.float64)
    ext, centres = gripper.box_geometry(aperture)
    free = np.ones(len(T_object_tcp), dtype=bool)
    coarse = float(np.max(ext[0])) * 2.0  # a spacing wider than the box: edges and centre lines
    for spacing in (coarse, probe_spacing):
        for k in (0, 1, 2):
            idx = np.flatnonzero(free)
            if len(idx) == 0:
                return free
            q, axis = probe_lines(ext[0, k], spacing)
            per_chunk = max(1, _CHUNK // len(q))
            for c0 in range(0, len(idx), per_chunk):
                sel = idx[c0:c0 + per_chunk]
                free[sel] = ~_box_hits(mesh, T_object_tcp[sel], centres[sel, k], ext[0, k], q,
                                       axis, inside_test=spacing == coarse)
    return free


def _box_hits(mesh: ObjectMesh, T: FloatArray, centre_tcp: FloatArray, extents: FloatArray,
              q: FloatArray, axis: IntArray, *, inside_test: bool) -> BoolArray:
    """Whether a gripper box (centre (s, 3) in the TCP frames T (s, 4, 4)) meets the object."""
    R, p = T[:, :3, :3], T[:, :3, 3]
    centre = np.einsum("sij,sj->si", R, centre_tcp) + p                 # (s, 3) object frame
    start = np.matmul(q, R.transpose(0, 2, 1)) + centre[:, None, :]     # (s, L, 3)
    direction = np.moveaxis(R[:, :, axis], 1, 2)                        # (s, L, 3)
    length = np.broadcast_to(extents[axis], (len(T), len(q)))
    crossed = segments_cross(mesh, start.reshape(-1, 3), direction.reshape(-1, 3),
                             length.reshape(-1)).reshape(len(T), len(q))
    hit: BoolArray = np.asarray(crossed.any(axis=1))
    if inside_test:
        hit[~hit] = contains_points(mesh, centre[~hit])
    return hit


# --- candidates -----------------------------------------------------------------------------------


def generate_candidates(mesh: ObjectMesh, pairs: ContactPairs, gripper: Gripper, *,
                        mu: float = 0.5, n_roll: int = 8, clearance: float = 0.005,
                        probe_spacing: float = 0.005) -> GraspCandidates:
    """Collision-free gripper poses on the contact pairs that fit the gripper and the friction cone.

    Args:
        mesh: the object the pairs were generated on.
        pairs: opposite contact pairs (:func:`graspkit.contacts.generate_contacts`).
        gripper: the gripper (:func:`graspkit.gripper.load_gripper`).
        mu: friction coefficient; the cone half-angle is ``atan(mu)``.
        n_roll: poses per pair, rolls ``2 pi j / n_roll`` of the approach axis about the closing line.
        clearance: gap between each finger and its contact before closing [m].
        probe_spacing: spacing of the collision probe lines on the gripper boxes [m].

    Returns:
        The candidates, ordered by pair then roll.
    """
    if not (np.isfinite(mu) and mu >= 0):
        raise ConfigError("mu", f"must be a friction coefficient >= 0, got {mu}")
    if not (isinstance(n_roll, (int, np.integer)) and n_roll >= 1):
        raise ConfigError("n_roll", f"must be an integer >= 1, got {n_roll!r}")
    if not (np.isfinite(clearance) and clearance >= 0):
        raise ConfigError("clearance", f"must be >= 0 [m], got {clearance}")
    if not (np.isfinite(probe_spacing) and probe_spacing > 0):
        raise ConfigError("probe_spacing", f"must be > 0 [m], got {probe_spacing}")
    width = np.asarray(pairs.width)
    fit = (width >= gripper.min_aperture) & (width + 2 * clearance <= gripper.max_aperture)
    fit &= width > 0
    p, nrm = np.asarray(pairs.points), np.asarray(pairs.normals)
    line = (p[:, 1] - p[:, 0]) / np.where(width > 0, width, 1.0)[:, None]
    cos_cone = 1.0 / np.sqrt(1.0 + mu * mu)
    # finger a pushes along +line against the inward normal -n0; finger b along -line against -n1
    in_cone = (np.einsum("ij,ij->i", -nrm[:, 0], line) >= cos_cone - 1e-12) & (
        np.einsum("ij,ij->i", nrm[:, 1], line) >= cos_cone - 1e-12)
    ok = np.flatnonzero(fit & in_cone)
    pair_index = np.repeat(ok, n_roll)
    roll = np.tile(2 * np.pi * np.arange(n_roll) / n_roll, len(ok))
    T = tcp_poses(p[pair_index], roll)
    aperture = width[pair_index] + 2 * clearance
    free = collision_free(mesh, T, aperture, gripper, probe_spacing=probe_spacing)
    stats = CandidateStats(pairs_in=len(pairs), pairs_fit=int(fit.sum()), pairs_in_cone=len(ok),
                           poses=len(pair_index), collision_free=int(free.sum()))
    sel = pair_index[free]
    return GraspCandidates(
        T_object_tcp=_readonly(T[free]), width=_readonly(width[sel].copy()),
        pair_index=_readonly(sel.astype(np.int64)), roll=_readonly(roll[free]),
        points=_readonly(p[sel].copy()), normals=_readonly(nrm[sel].copy()), stats=stats,
    )


__all__ = ["CandidateStats", "GraspCandidates", "collision_free", "generate_candidates",
           "probe_lines", "reference_approach", "tcp_poses"]
