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

from graspkit.contacts import (
    ContactPairs,
    contains_points,
    face_normals,
    first_hits,
    segments_cross,
)
from graspkit.errors import ConfigError
from graspkit.gripper import Gripper
from graspkit.mesh import ObjectMesh
from graspkit.typed import ArrayLike, BoolArray, FloatArray, IntArray, readonly

#: Probe rays cast per batch (bounds the memory of the collision test).
_CHUNK = 400_000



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
            T_object_tcp=readonly(self.T_object_tcp[i], copy=False), width=readonly(self.width[i], copy=False),
            pair_index=readonly(self.pair_index[i], copy=False), roll=readonly(self.roll[i], copy=False),
            points=readonly(self.points[i], copy=False), normals=readonly(self.normals[i], copy=False), stats=self.stats,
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
                   gripper: Gripper, *, probe_spacing: float = 0.005, margin: float = 0.0) -> BoolArray:
    """Whether the gripper at each pose (n, 4, 4) and aperture (n,) is clear of the object.

    ``margin`` [m] grows every box by that much on each side (the fingers' inner faces excepted,
    whose gap to the contacts is the gripper's clearance): a new plan asks for room the small
    motions of a re-check then may use.

    A box collides when one of its probe segments touches the surface; a box none of whose
    segments does is either clear or buried in the object, which one inside test of its centre
    tells apart. Most rejected poses collide grossly, so every box is first probed along its 12
    edges and 3 centre lines only, and the full lattice is cast for the poses still clear:
    fingers before the palm, each stage on the survivors of the one before.
    """
    T_object_tcp = np.asarray(T_object_tcp, dtype=np.float64).reshape(-1, 4, 4)
    free = np.ones(len(T_object_tcp), dtype=bool)
    if len(free) == 0:
        return free
    ext, centres = gripper.box_geometry(aperture)
    if margin > 0:
        ext = ext + 2.0 * margin
        # the fingers grow outward and along, not toward the contacts (that gap is the clearance)
        ext[:, :2, 1] -= margin
        centres = centres.copy()
        centres[:, 0, 1] -= margin / 2.0
        centres[:, 1, 1] += margin / 2.0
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


# --- where closing fingers touch ---------------------------------------------------------------------


@dataclass(frozen=True)
class FingerContacts:
    """Where each finger of a closing parallel gripper first touches the object (object frame).

    Attributes:
        points: (n, 2, 3) contact of finger a (-y) and finger b (+y) [m].
        normals: (n, 2, 3) outward unit surface normals there.
        found: (n, 2) whether each finger meets the object before the far finger's start.
        width: (n,) distance between the contacts along the closing axis [m] (NaN where a
            finger found nothing).
        embedded: (n,) a finger pad starts inside the object (its first crossing is an exit).
    """

    points: FloatArray
    normals: FloatArray
    found: BoolArray
    width: FloatArray
    embedded: BoolArray

    def holds(self, closing_axes: FloatArray, mu: float) -> BoolArray:
        """Whether both contacts are found and inside their friction cones about the closing
        axis ``closing_axes`` (n, 3) (the TCP y axes in the object frame), for friction ``mu``."""
        y = np.asarray(closing_axes, dtype=np.float64)
        cos_cone = 1.0 / np.sqrt(1.0 + mu * mu)
        # finger a pushes along +y against the inward normal -n_a; finger b along -y
        a = np.einsum("ij,ij->i", -self.normals[:, 0], y) >= cos_cone - 1e-12
        b = np.einsum("ij,ij->i", self.normals[:, 1], y) >= cos_cone - 1e-12
        return np.asarray(self.found.all(axis=1) & ~self.embedded & a & b)


#: Pad lattice of :func:`finger_contacts`: samples across the finger width and along its depth
#: (a second pass as fine again samples around the first touch).
PAD_SAMPLES = (3, 9)
#: Pad samples this much farther than the first touch belong to the same contact patch [m].
PATCH_DEPTH = 5e-4


def finger_contacts(mesh: ObjectMesh, T_object_tcp: FloatArray, aperture: FloatArray,
                    gripper: Gripper, *, pad: tuple[int, int] = PAD_SAMPLES,
                    refine: bool = True) -> FingerContacts:
    """Where the fingers touch the object when they close along the TCP y axis from ``aperture``.

    Each finger's pad (its inner face: ``finger_width`` along x, from the fingertip back over the
    whole ``finger_depth`` along z) sweeps inward from ``y = ∓aperture / 2``. The first point of
    the object it meets is the nearest hit of a lattice of rays (:data:`PAD_SAMPLES`) cast from the
    pad inward along the closing axis, at most the full aperture far. This is what a gripper does
    whose closing axis is not the line of a planned contact pair (a 4-DoF arm reaches a closing
    direction, not every one): the grasp holds when both contacts fall in their friction cones.

    Args:
        mesh: the object.
        T_object_tcp: (n, 4, 4) TCP poses in the object frame.
        aperture: (n,) opening the fingers close from [m].
        gripper: the gripper (pad size and TCP offset).
        pad: samples across the finger width and along its depth.
        refine: sample again around the first touch (a curved surface is touched between
            samples); off for a quick screening.
    """
    T = np.asarray(T_object_tcp, dtype=np.float64).reshape(-1, 4, 4)
    a = np.asarray(aperture, dtype=np.float64).reshape(-1)
    n = len(T)
    if n == 0:
        return FingerContacts(points=np.zeros((0, 2, 3)), normals=np.zeros((0, 2, 3)),
                              found=np.zeros((0, 2), dtype=bool), width=np.zeros(0), embedded=np.zeros(0, dtype=bool))
    nu, nz = pad
    u = np.linspace(-0.45, 0.45, nu) * gripper.finger_width if nu > 1 else np.zeros(1)
    z_tip, z_root = gripper.tcp_offset - 0.01 * gripper.finger_depth, gripper.tcp_offset - 0.99 * gripper.finger_depth
    z = np.linspace(z_tip, z_root, nz)
    spacing = abs(z[1] - z[0]) if nz > 1 else gripper.finger_depth
    coarse = np.broadcast_to(np.stack(np.meshgrid(u, z, indexing="ij"), axis=-1).reshape(1, -1, 2), (n, nu * nz, 2))
    points = np.full((n, 2, 3), np.nan)
    normals = np.full((n, 2, 3), np.nan)
    found = np.zeros((n, 2), dtype=bool)
    embedded = np.zeros(n, dtype=bool)
    travel = np.full((n, 2), np.nan)
    for side, sign in ((0, -1.0), (1, 1.0)):
        t, face, start = _pad_rays(mesh, T, a, sign, coarse)
        if refine:
            t, face, start = _refined(mesh, T, a, sign, coarse, t, face, start, u, nz, spacing, z_root, z_tip)
        best = np.argmin(t, axis=1)
        rows = np.flatnonzero(np.isfinite(t[np.arange(n), best]))

        t_min = t[rows, best[rows]]
        nrm = face_normals(mesh, face[rows, best[rows]])
        d = (-sign) * T[rows, :3, 1]
        entering = np.einsum("ij,ij->i", d, nrm) < 0
        embedded[rows[~entering]] = True
        # the contact is the centre of the patch the pad touches first (a flat face touches the
        # whole pad at once): the mean of the samples within PATCH_DEPTH of the first touch
        near = t[rows] <= (t_min + PATCH_DEPTH)[:, None]
        hit_pts = start[rows] + np.where(near, t[rows], 0.0)[:, :, None] * d[:, None, :]
        centre = np.einsum("rk,rkj->rj", near, hit_pts) / near.sum(axis=1)[:, None]
        # back onto the plane of the first touch, so the point lies on the surface it touched
        centre += (t_min - np.einsum("rj,rj->r", centre - start[rows, best[rows]], d))[:, None] * d
        points[rows, side] = centre
        normals[rows, side] = nrm
        found[rows, side] = True
        travel[rows, side] = t_min
    width = a - travel[:, 0] - travel[:, 1]
    return FingerContacts(points=points, normals=normals, found=found, width=width, embedded=embedded)


def _refined(mesh: ObjectMesh, T: FloatArray, a: FloatArray, sign: float, coarse: FloatArray, t: FloatArray,
             face: IntArray, start: FloatArray, u: FloatArray, nz: int, spacing: float, z_root: float,
             z_tip: float) -> tuple[FloatArray, IntArray, FloatArray]:
    """The coarse pad rays plus as many again around the first touch, along the pad's depth.

    A curved surface is touched first between coarse samples: a 20 mm tube seen 5 mm off its
    equator tilts the normal by 30°, beyond a friction cone.
    """
    n = len(T)
    best = np.argmin(t, axis=1)
    z_best = coarse[np.arange(n), best, 1]
    zf = np.clip(z_best[:, None] + np.linspace(-spacing, spacing, nz)[None, :], z_root, z_tip)
    fine = np.stack((np.broadcast_to(u[None, :, None], (n, len(u), nz)),
                     np.broadcast_to(zf[:, None, :], (n, len(u), nz))), axis=-1).reshape(n, -1, 2)
    t2, face2, start2 = _pad_rays(mesh, T, a, sign, fine)
    return np.hstack((t, t2)), np.hstack((face, face2)), np.hstack((start, start2))


def _pad_rays(mesh: ObjectMesh, T: FloatArray, aperture: FloatArray, sign: float,
              pad: FloatArray) -> tuple[FloatArray, IntArray, FloatArray]:
    """First hits of rays from a finger's pad plane ``y = sign * aperture / 2`` inward along
    ``-sign * y``, at pad points ``pad`` (n, k, 2) = (x, z) in each TCP frame ``T`` (n, 4, 4).

    Returns distances (n, k) (inf where none), faces (n, k) and the ray starts (n, k, 3).
    """
    n, k = pad.shape[:2]
    R, p = T[:, :3, :3], T[:, :3, 3]
    start = (p[:, None, :] + pad[..., 0, None] * R[:, None, :, 0] + pad[..., 1, None] * R[:, None, :, 2]
             + (sign * aperture / 2.0)[:, None, None] * R[:, None, :, 1])
    direction = np.broadcast_to((-sign) * R[:, None, :, 1], (n, k, 3))
    length = np.broadcast_to(aperture[:, None], (n, k))
    _, t, face = first_hits(mesh, start.reshape(-1, 3), direction.reshape(-1, 3), length.reshape(-1))
    return t.reshape(n, k), face.reshape(n, k), start


def cone_margin(normals: FloatArray, closing: FloatArray, mu: float) -> FloatArray:
    """Friction-cone half-angle ``atan(mu)`` minus the larger angle between a contact's inward
    normal and the direction its finger pushes (+y for finger a, -y for finger b) [rad];
    negative when a contact lies outside its cone. ``normals`` (n, 2, 3), ``closing`` (n, 3)."""
    ca = np.einsum("ij,ij->i", -normals[:, 0], closing)
    cb = np.einsum("ij,ij->i", normals[:, 1], closing)
    worst = np.arccos(np.clip(np.minimum(ca, cb), -1.0, 1.0))
    return np.asarray(np.arctan(mu) - worst)


@dataclass(frozen=True)
class ClosingChoice:
    """The closing direction :func:`best_closing_direction` chose for each grasp position.

    Attributes:
        choice: (n,) index of the chosen direction among the ``k`` tried (-1 where none holds).
        contacts: :class:`FingerContacts` at the chosen directions (rows with ``choice < 0``
            are undefined).
        margin: (n,) friction-cone margin of the chosen direction [rad] (-inf where none).
        aperture: (n,) opening the fingers approach with there [m].
    """

    choice: IntArray
    contacts: FingerContacts
    margin: FloatArray
    aperture: FloatArray


def best_closing_direction(mesh: ObjectMesh, T_object_tcp: FloatArray, width: FloatArray, gripper: Gripper,
                           mu: float, *, clearance: float | None = None, line: FloatArray | None = None,
                           screen: int = 3, valid: BoolArray | None = None, margin: float = 0.0) -> ClosingChoice:
    """Of ``k`` TCP frames per grasp (n, k, 4, 4), the one whose fingers hold deepest in their
    friction cones with the open gripper clear of the object.

    Every frame is first judged by a quick pad sampling (the centre line of each pad); the
    ``screen`` best per grasp are judged again exactly (the full pad, refined around the first
    touch) and tested for collision of the open gripper with the mesh (:func:`collision_free`).

    Args:
        mesh: the object.
        T_object_tcp: (n, k, 4, 4) candidate TCP frames (same position, other closing axes).
        width: (n,) contact width of each grasp's pair [m].
        gripper: the gripper.
        mu: friction coefficient.
        clearance: finger clearance [m] (default the gripper's).
        line: (n, 3) unit contact lines of the pairs: the opening grows with the chord along a
            tilted closing axis (``width / |cos|``, within the gripper); ``None`` opens to
            ``width + 2 clearance``.
        screen: frames per grasp judged exactly.
        valid: (n, k) frames worth judging at all (default all).
        margin: room [m] the open gripper must keep from the object beyond touching it
            (:func:`collision_free`).
    """
    T = np.asarray(T_object_tcp, dtype=np.float64)
    n, k = T.shape[:2]
    c = gripper.clearance if clearance is None else float(clearance)
    w = np.asarray(width, dtype=np.float64).reshape(n)
    if line is None:
        opening = np.broadcast_to((w + 2 * c)[:, None], (n, k))
    else:
        cos_tilt = np.abs(np.einsum("ij,ikj->ik", line, T[..., :3, 1]))
        opening = w[:, None] / np.maximum(cos_tilt, 1e-3) + 2 * c
    opening = np.minimum(opening, gripper.max_aperture).reshape(-1)
    flat = T.reshape(-1, 4, 4)
    quick = finger_contacts(mesh, flat, opening, gripper, pad=(1, PAD_SAMPLES[1]), refine=False)
    y = flat[:, :3, 1]
    ok = quick.holds(y, mu) | (quick.found.all(axis=1) & ~quick.embedded)  # near misses may hold exactly
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool).reshape(-1)
    m1 = np.where(ok, cone_margin(np.nan_to_num(quick.normals), y, mu), -np.inf).reshape(n, k)
    top = np.argsort(-m1, axis=1)[:, :screen]
    rows = (np.arange(n)[:, None] * k + top).reshape(-1)
    rows = rows[np.isfinite(m1.reshape(-1)[rows])]
    exact = finger_contacts(mesh, flat[rows], opening[rows], gripper)
    good = exact.holds(y[rows], mu) & (exact.width >= gripper.min_aperture)
    m = np.where(good, cone_margin(np.nan_to_num(exact.normals), y[rows], mu), -np.inf)
    test = np.flatnonzero(np.isfinite(m))
    m[test[~collision_free(mesh, flat[rows[test]], opening[rows[test]], gripper, margin=margin)]] = -np.inf
    # best of each grasp among its exactly judged frames
    grasp = rows // k
    order = np.lexsort((-m, grasp))
    first = np.ones(len(order), dtype=bool)
    first[1:] = grasp[order][1:] != grasp[order][:-1]
    pick = order[first]
    choice = np.full(n, -1, dtype=np.int64)
    best_margin = np.full(n, -np.inf)
    keep = pick[np.isfinite(m[pick])]
    choice[grasp[keep]] = rows[keep] % k
    best_margin[grasp[keep]] = m[keep]
    points = np.full((n, 2, 3), np.nan)
    normals = np.full((n, 2, 3), np.nan)
    found = np.zeros((n, 2), dtype=bool)
    widths = np.full(n, np.nan)
    embedded = np.zeros(n, dtype=bool)
    points[grasp[keep]], normals[grasp[keep]] = exact.points[keep], exact.normals[keep]
    found[grasp[keep]], widths[grasp[keep]] = exact.found[keep], exact.width[keep]
    aperture = np.full(n, np.nan)
    aperture[grasp[keep]] = opening[rows[keep]]
    return ClosingChoice(choice=choice, contacts=FingerContacts(points, normals, found, widths, embedded),
                         margin=best_margin, aperture=aperture)


# --- candidates -----------------------------------------------------------------------------------


def generate_candidates(mesh: ObjectMesh, pairs: ContactPairs, gripper: Gripper, *,
                        mu: float = 0.5, n_roll: int = 8, clearance: float | None = None,
                        probe_spacing: float = 0.005) -> GraspCandidates:
    """Collision-free gripper poses on the contact pairs that fit the gripper and the friction cone.

    Args:
        mesh: the object the pairs were generated on.
        pairs: opposite contact pairs (:func:`graspkit.contacts.generate_contacts`).
        gripper: the gripper (:func:`graspkit.gripper.load_gripper`).
        mu: friction coefficient; the cone half-angle is ``atan(mu)``.
        n_roll: poses per pair, rolls ``2 pi j / n_roll`` of the approach axis about the closing line.
        clearance: gap between each finger and its contact before closing [m] (default the
            gripper's ``clearance``).
        probe_spacing: spacing of the collision probe lines on the gripper boxes [m].

    Returns:
        The candidates, ordered by pair then roll.
    """
    if not (np.isfinite(mu) and mu >= 0):
        raise ConfigError("mu", f"must be a friction coefficient >= 0, got {mu}")
    if not (isinstance(n_roll, (int, np.integer)) and n_roll >= 1):
        raise ConfigError("n_roll", f"must be an integer >= 1, got {n_roll!r}")
    clearance = gripper.clearance if clearance is None else float(clearance)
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
        T_object_tcp=readonly(T[free], copy=False), width=readonly(width[sel].copy(), copy=False),
        pair_index=readonly(sel.astype(np.int64), copy=False), roll=readonly(roll[free], copy=False),
        points=readonly(p[sel].copy(), copy=False), normals=readonly(nrm[sel].copy(), copy=False), stats=stats,
    )


def hold_probability(mesh: ObjectMesh, T_object_tcp: FloatArray, aperture: FloatArray, gripper: Gripper,
                     mu: float, perturbations: FloatArray) -> FloatArray:
    """Fraction of perturbed executions at which each grasp still holds.

    Grasp ``i`` is executed at ``T_object_tcp[i] @ perturbations[k]`` for every ``k`` (TCP-frame
    errors of where the arm really closes, e.g. the estimate and tracking error of a servo) and
    holds there when :meth:`FingerContacts.holds` says so for fingers closing from
    ``aperture[i]``. Every grasp meets the same perturbations, so two grasps compare on equal
    draws.

    Args:
        mesh: the object.
        T_object_tcp: (n, 4, 4) planned TCP poses in the object frame.
        aperture: (n,) opening the fingers close from [m].
        gripper: the gripper.
        mu: friction coefficient.
        perturbations: (K, 4, 4) rigid TCP-frame errors.

    Returns:
        (n,) hold fraction in [0, 1].
    """
    T = np.asarray(T_object_tcp, dtype=np.float64).reshape(-1, 4, 4)
    E = np.asarray(perturbations, dtype=np.float64).reshape(-1, 4, 4)
    n, k = len(T), len(E)
    if n == 0 or k == 0:
        return np.ones(n)
    poses = np.matmul(T[:, None], E[None]).reshape(-1, 4, 4)
    opening = np.repeat(np.asarray(aperture, dtype=np.float64).reshape(-1), k)
    fc = finger_contacts(mesh, poses, opening, gripper)
    return np.asarray(fc.holds(poses[:, :3, 1], mu).reshape(n, k).mean(axis=1), dtype=float)


__all__ = ["PAD_SAMPLES", "CandidateStats", "ClosingChoice", "FingerContacts", "GraspCandidates",
           "best_closing_direction", "collision_free", "cone_margin", "finger_contacts", "generate_candidates",
           "hold_probability", "probe_lines", "reference_approach", "tcp_poses"]
