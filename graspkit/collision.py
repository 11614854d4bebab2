"""Collision scene: the robot's collision pieces, the airframe safe volume and the object.

This is the only module that calls coal (directly, or through Pinocchio's geometry functions).
A :class:`CollisionScene` copies the robot's collision model, replaces mesh pieces by their convex
hulls (convex–convex queries are 3–10× faster than mesh ones and give *signed* distances), adds
the object as convex pieces (its CoACD decomposition, see :func:`object_decomposition`, or its
convex hull) and sorts every active pair into a group:

- ``arms``: arm–arm pairs (the two arms, and non-adjacent links of one arm);
- ``airframe``: an arm link against the airframe, the safe volume or a fixed base;
- ``object``: an arm link against an object piece (the finger pieces are left out while
  ``allow_finger_contact`` is set: they are meant to touch it when grasping);
- ``support``: an arm link (fingers included, always) or an airframe part against what the object
  rests on (:mod:`graspkit.support`: the ground, a pipe, shapes from a file), which moves with the
  object.

Pairs of adjacent links, SRDF exclusions and pairs already touching at the home configuration
are filtered (the robot module does it, and the scene repeats the home test after convexifying).
The broad phase is one compiled pass per configuration (its own tree FK of the joint placements,
the geometries' oriented boxes, then a bounding-sphere and a separating-axis box test per pair):
only pairs whose bounding volumes come closer than the query distance reach coal, and Pinocchio's
geometry placements are updated only when some do. :meth:`CollisionScene.in_collision_batch`
runs that pass for all configurations in one call.

Frames: everything is in the robot's ``body`` frame; the object is placed by ``T_body_object``.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pinocchio as pin
from numba import njit

from graspkit.errors import CollisionModelError, ConfigError
from graspkit.progress import announce_compiles
from graspkit.typed import BoolArray, FloatArray, IntArray

announce_compiles()  # one line on stderr when these kernels are first compiled

#: the groups a scene's collision pairs belong to, the ``groups`` a query may select
GROUPS = ("arms", "airframe", "object", "support")
#: Half-size of the slab that stands for a ground half-space [m], and its depth (a finite solid
#: keeps the oriented-box broad phase exact; the arms never reach that far).
_GROUND_HALF, _GROUND_DEPTH = 3.0, 1.0
#: Sides of the prism that stands for a support cylinder (0.1 mm sagitta on a 0.1 m pipe).
_CYLINDER_SIDES = 96
_EYE4 = np.eye(4)[None]
_EYE4.setflags(write=False)
_NO_H = np.zeros((1, 1, 4, 4))  # placeholder joint placements when the kernel's tree FK runs
_GJK_TOLERANCE = 1e-9
# coal warm-starts each pair's GJK from that pair's previous query (pinocchio writes the last
# result's guess back into the request, and the support-function hint lives on in the pair's
# solver), so an answer depended on the queries asked before it: the same seeded run gave other
# witness points, dampers and grasps after another history. Every query starts from these.
_GJK_GUESS = np.array([1.0, 0.0, 0.0])
_GJK_GUESS.setflags(write=False)
_SUPPORT_HINT = np.zeros(2, dtype=np.int32)
_SUPPORT_HINT.setflags(write=False)
#: version of the cached decomposition files (bump when their layout changes)
DECOMPOSITION_FORMAT = 1


@njit(cache=True, inline="always")
def _boxes_apart(ca, Ra, ha, cb, Rb, hb, margin, R, AR, t):  # pragma: no cover
    """Separating-axis test of two oriented boxes (Gottschalk): True if some axis of the 15
    separates them by more than ``margin`` [m], so the boxes are provably farther apart than
    that. Each axis is tested at its true (unit) length: the gap of the projections along a
    unit axis is a lower bound on the distance. ``R``, ``AR`` (3, 3) and ``t`` (3,) are scratch
    buffers (no allocation per pair)."""
    for i in range(3):
        for j in range(3):
            R[i, j] = Ra[0, i] * Rb[0, j] + Ra[1, i] * Rb[1, j] + Ra[2, i] * Rb[2, j]
            AR[i, j] = abs(R[i, j]) + 1e-9
    for i in range(3):
        t[i] = (Ra[0, i] * (cb[0] - ca[0]) + Ra[1, i] * (cb[1] - ca[1]) + Ra[2, i] * (cb[2] - ca[2]))
    for i in range(3):  # axes of a
        if abs(t[i]) > ha[i] + hb[0] * AR[i, 0] + hb[1] * AR[i, 1] + hb[2] * AR[i, 2] + margin:
            return True
    for j in range(3):  # axes of b
        rb = hb[j]
        ra = ha[0] * AR[0, j] + ha[1] * AR[1, j] + ha[2] * AR[2, j]
        if abs(t[0] * R[0, j] + t[1] * R[1, j] + t[2] * R[2, j]) > ra + rb + margin:
            return True
    for i in range(3):  # cross products a_i × b_j, of length sin∠(a_i, b_j) = √(1 − R_ij²)
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            ra = ha[i1] * AR[i2, j] + ha[i2] * AR[i1, j]
            rb = hb[j1] * AR[i, j2] + hb[j2] * AR[i, j1]
            length = math.sqrt(max(1.0 - R[i, j] * R[i, j], 0.0))
            if abs(t[i2] * R[i1, j] - t[i1] * R[i2, j]) > ra + rb + margin * length:
                return True
    return False


@njit(cache=True, inline="always")
def _near_pairs(pairs, pa, pb, centres, rotations, radius, half, ext, margin, out):  # pragma: no cover
    """Writes to ``out`` which of ``pairs`` may come within ``margin`` (see ``_broad``).

    Three tests, cheapest first, each a lower bound on the distance: the world axis-aligned
    boxes (``ext`` (G, 3) half extents), the bounding spheres, then the oriented boxes.
    """
    R = np.empty((3, 3))
    AR = np.empty((3, 3))
    t = np.empty(3)
    for n in range(len(pairs)):
        k = pairs[n]
        a, b = pa[k], pb[k]
        d0 = centres[a, 0] - centres[b, 0]
        d1 = centres[a, 1] - centres[b, 1]
        d2 = centres[a, 2] - centres[b, 2]
        if (abs(d0) > ext[a, 0] + ext[b, 0] + margin + 1e-9
                or abs(d1) > ext[a, 1] + ext[b, 1] + margin + 1e-9
                or abs(d2) > ext[a, 2] + ext[b, 2] + margin + 1e-9):
            out[n] = False
            continue
        if math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - radius[a] - radius[b] > margin:
            out[n] = False
            continue
        out[n] = not _boxes_apart(centres[a], rotations[a], half[a], centres[b], rotations[b], half[b], margin,
                                  R, AR, t)


@njit(cache=True, inline="always")
def _tree_fk(q, parent, qi, rev, A, B, C, p0, axis, H):  # pragma: no cover
    """World placements ``H (J, 4, 4)`` of every joint of a tree of one-coordinate joints.

    Joint j moves by ``A + sin θ B + (1 − cos θ) C`` (revolute, the Rodrigues form of its
    placement times the rotation about its axis) or by ``θ·(A axis)`` (prismatic) from its
    placement ``(A, p0)`` in its parent's frame, as Pinocchio's ``oMi = oMi[parent] · liMi``.
    """
    for r in range(4):
        for c in range(4):
            H[0, r, c] = 1.0 if r == c else 0.0
    for j in range(1, parent.shape[0]):
        pr = parent[j]
        th = q[qi[j]]
        if rev[j]:
            s = math.sin(th)
            c1 = 1.0 - math.cos(th)
            l0 = p0[j, 0]
            l1 = p0[j, 1]
            l2 = p0[j, 2]
            for r in range(3):
                for c in range(3):
                    H[j, r, c] = (H[pr, r, 0] * (A[j, 0, c] + s * B[j, 0, c] + c1 * C[j, 0, c])
                                  + H[pr, r, 1] * (A[j, 1, c] + s * B[j, 1, c] + c1 * C[j, 1, c])
                                  + H[pr, r, 2] * (A[j, 2, c] + s * B[j, 2, c] + c1 * C[j, 2, c]))
        else:
            l0 = p0[j, 0] + th * (A[j, 0, 0] * axis[j, 0] + A[j, 0, 1] * axis[j, 1] + A[j, 0, 2] * axis[j, 2])
            l1 = p0[j, 1] + th * (A[j, 1, 0] * axis[j, 0] + A[j, 1, 1] * axis[j, 1] + A[j, 1, 2] * axis[j, 2])
            l2 = p0[j, 2] + th * (A[j, 2, 0] * axis[j, 0] + A[j, 2, 1] * axis[j, 1] + A[j, 2, 2] * axis[j, 2])
            for r in range(3):
                for c in range(3):
                    H[j, r, c] = H[pr, r, 0] * A[j, 0, c] + H[pr, r, 1] * A[j, 1, c] + H[pr, r, 2] * A[j, 2, c]
        for r in range(3):
            H[j, r, 3] = H[pr, r, 0] * l0 + H[pr, r, 1] * l1 + H[pr, r, 2] * l2 + H[pr, r, 3]
            H[j, 3, r] = 0.0
        H[j, 3, 3] = 1.0


@njit(cache=True, inline="always")
def _world_boxes(H, T, gjoint, is_object, centre, box_R, half, centres, rotations, ext):  # pragma: no cover
    """Box centres ``(G, 3)``, rotations ``(G, 3, 3)`` and axis-aligned half extents ``(G, 3)``
    in the body frame: each geometry's local box carried by its joint's placement (object
    pieces by ``T``)."""
    for g in range(gjoint.shape[0]):
        M = T if is_object[g] else H[gjoint[g]]
        for r in range(3):
            centres[g, r] = M[r, 0] * centre[g, 0] + M[r, 1] * centre[g, 1] + M[r, 2] * centre[g, 2] + M[r, 3]
            e = 0.0
            for c in range(3):
                v = M[r, 0] * box_R[g, 0, c] + M[r, 1] * box_R[g, 1, c] + M[r, 2] * box_R[g, 2, c]
                rotations[g, r, c] = v
                e += abs(v) * half[g, c]
            ext[g, r] = e


@njit(cache=True)
def _broad_batch(Q, T, tree_ok, H_given, parent, qi, rev, A, B, C, p0, axis, gjoint, is_object, centre, box_R,
                 pairs, pa, pb, radius, half, margin, near):  # pragma: no cover
    """Broad phase of configurations ``Q (N, nq)`` (object poses ``T (N or 1, 4, 4)``): writes
    ``near (N, P)``, the pairs of ``pairs`` whose bounding volumes come within ``margin``.
    ``tree_ok`` False: the joint placements come from ``H_given (N, J, 4, 4)`` instead."""
    G = gjoint.shape[0]
    H = np.empty((parent.shape[0], 4, 4))
    centres = np.empty((G, 3))
    rotations = np.empty((G, 3, 3))
    ext = np.empty((G, 3))
    for i in range(Q.shape[0]):
        Ti = T[i if T.shape[0] > 1 else 0]
        if tree_ok:
            _tree_fk(Q[i], parent, qi, rev, A, B, C, p0, axis, H)
            _world_boxes(H, Ti, gjoint, is_object, centre, box_R, half, centres, rotations, ext)
        else:
            _world_boxes(H_given[i], Ti, gjoint, is_object, centre, box_R, half, centres, rotations, ext)
        _near_pairs(pairs, pa, pb, centres, rotations, radius, half, ext, margin, near[i])


# --- results ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CollisionReport:
    """Which groups collide at one configuration (the planner needs the reason).

    Attributes:
        collision: any active pair collides.
        arm_arm: an arm–arm pair collides (the two arms, or one arm with itself).
        arm_airframe: an arm hits the airframe, the safe volume or the fixed base.
        arm_object: an arm hits the object (finger pieces excluded while grasping).
        arms: per arm name, whether that arm is in any colliding pair.
        pairs: the colliding pairs as ``(link_a, link_b, group)``.
        support: an arm or the airframe touches what the object rests on.
    """

    collision: bool
    arm_arm: bool
    arm_airframe: bool
    arm_object: bool
    arms: dict[str, bool]
    pairs: tuple[tuple[str, str, str], ...]
    support: bool = False


@dataclass(frozen=True)
class Distances:
    """Signed distances of active pairs, structure-of-arrays over P pairs (body frame).

    Side ``a`` is always an arm link (the moving side); side ``b`` is the other arm's link, the
    airframe or an object piece.

    Attributes:
        distance: (P,) signed distance [m] (negative: penetration depth).
        p_a: (P, 3) witness point on a [m].
        p_b: (P, 3) witness point on b [m].
        normal: (P, 3) unit normal from a to b (the direction in which b is away from a).
        link_a, link_b: link names.
        geom_a, geom_b: (P,) geometry indices in ``CollisionScene.geometry_model``.
        joint_a, joint_b: (P,) Pinocchio joints moving each side (0: fixed to ``body``).
        group: (P,) group of each pair (``arms``, ``airframe``, ``object``).
        pair: (P,) pair indices in ``CollisionScene.geometry_model``.
    """

    distance: FloatArray
    p_a: FloatArray
    p_b: FloatArray
    normal: FloatArray
    link_a: tuple[str, ...]
    link_b: tuple[str, ...]
    geom_a: IntArray
    geom_b: IntArray
    joint_a: IntArray
    joint_b: IntArray
    group: tuple[str, ...]
    pair: IntArray

    def __post_init__(self) -> None:
        for name in ("distance", "p_a", "p_b", "normal", "geom_a", "geom_b", "joint_a", "joint_b", "pair"):
            getattr(self, name).setflags(write=False)

    def __len__(self) -> int:
        return int(len(self.distance))

    @property
    def minimum(self) -> float:
        """Smallest distance [m] (``inf`` without pairs)."""
        return float(self.distance.min()) if len(self.distance) else float("inf")


# --- object decomposition ------------------------------------------------------------------------


def _mesh_arrays(mesh: Any) -> tuple[FloatArray, IntArray, str]:
    """Vertices, faces and a geometry hash of an ObjectMesh, a trimesh or a ``(V, F)`` pair."""
    if isinstance(mesh, tuple):
        V, F = (np.asarray(mesh[0], dtype=float), np.asarray(mesh[1], dtype=np.int64))
        sha = None
    else:
        V = np.asarray(mesh.vertices, dtype=float)
        F = np.asarray(mesh.faces, dtype=np.int64)
        sha = getattr(mesh, "sha256", None)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or not len(F):
        raise ConfigError("mesh", f"expected (V, 3) vertices and (F, 3) faces, got {V.shape} and {F.shape}")
    if sha is None:
        h = hashlib.sha256()
        h.update(np.round(V, 6).astype("<f8").tobytes())
        h.update(F.astype("<i8").tobytes())
        sha = h.hexdigest()
    return V, F, str(sha)


def decomposition_key(sha256: str, params: dict[str, Any]) -> str:
    """Cache key of a decomposition: the mesh hash and the CoACD parameters."""
    blob = json.dumps({"sha256": sha256, "params": params, "format": DECOMPOSITION_FORMAT}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def object_decomposition(
    mesh: Any,
    *,
    threshold: float = 0.05,
    max_convex_hull: int = -1,
    seed: int = 0,
    cache_dir: str | Path | None = None,
    compute: bool = True,
) -> list[FloatArray]:
    """Convex pieces of an object mesh by CoACD, cached by mesh sha256 and CoACD parameters.

    Args:
        mesh: an :class:`~graspkit.mesh.ObjectMesh`, a trimesh or ``(vertices, faces)``.
        threshold: CoACD concavity threshold (smaller: more, tighter pieces).
        max_convex_hull: cap on the number of pieces (-1: none).
        seed: CoACD random seed (the result is deterministic for a seed).
        cache_dir: folder of cached decompositions (``meshes/objects/<name>/collision/``);
            read first, written after a fresh decomposition.
        compute: run CoACD on a cache miss (else raise :class:`CollisionModelError`).

    Returns:
        list of (V_k, 3) vertex arrays, one per convex piece, in the object frame [m].
    """
    if not (0 < threshold <= 1):
        raise ConfigError("threshold", f"must be in (0, 1], got {threshold}")
    V, F, sha = _mesh_arrays(mesh)
    params = {"threshold": float(threshold), "max_convex_hull": int(max_convex_hull), "seed": int(seed)}
    key = decomposition_key(sha, params)
    path = Path(cache_dir) / f"coacd_{key}.npz" if cache_dir is not None else None
    if path is not None and path.is_file():
        return load_decomposition(path, sha)
    if not compute:
        raise CollisionModelError(f"no cached decomposition {path} for mesh {sha[:12]} with {params}")
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(V, F), threshold=threshold, max_convex_hull=max_convex_hull, seed=seed)
    pieces = [np.asarray(p[0], dtype=float) for p in parts]
    if path is not None:
        save_decomposition(path, pieces, sha, params)
    return pieces


def save_decomposition(path: str | Path, pieces: Sequence[FloatArray], sha256: str, params: dict[str, Any]) -> None:
    """Write pieces to ``path`` (npz: concatenated vertices, offsets, metadata); atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    offsets = np.cumsum([0, *[len(p) for p in pieces]]).astype("<i8")
    meta = json.dumps({"format": DECOMPOSITION_FORMAT, "sha256": sha256, "params": params,
                       "pieces": len(pieces), "units": "m", "frame": "object"})
    tmp = path.with_suffix(".tmp.npz")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, vertices=np.concatenate(pieces).astype("<f8"), offsets=offsets,
                            meta=np.frombuffer(meta.encode(), dtype=np.uint8))
        fh.flush()
        import os

        os.fsync(fh.fileno())
    tmp.replace(path)


def load_decomposition(path: str | Path, sha256: str | None = None) -> list[FloatArray]:
    """Read pieces written by :func:`save_decomposition`; checks the mesh hash when given."""
    path = Path(path)
    try:
        with np.load(path) as data:
            meta = json.loads(bytes(data["meta"]).decode())
            V = np.asarray(data["vertices"], dtype=float)
            offsets = np.asarray(data["offsets"], dtype=np.int64)
    except (OSError, KeyError, ValueError) as exc:
        raise CollisionModelError(f"{path}: unreadable decomposition ({exc})") from None
    if meta.get("format") != DECOMPOSITION_FORMAT:
        raise CollisionModelError(f"{path}: format {meta.get('format')}, expected {DECOMPOSITION_FORMAT}")
    if sha256 is not None and meta.get("sha256") != sha256:
        raise CollisionModelError(f"{path}: built for mesh {meta.get('sha256')}, not {sha256}")
    if offsets[-1] != len(V) or len(offsets) != meta.get("pieces", -1) + 1:
        raise CollisionModelError(f"{path}: {len(offsets) - 1} offsets for {len(V)} vertices disagree with the header")
    return [V[a:b] for a, b in zip(offsets[:-1], offsets[1:])]


def bundled_decomposition(mesh: Any) -> list[FloatArray] | None:
    """The committed decomposition of a bundled object (default CoACD parameters), if present."""
    name = getattr(mesh, "name", None)
    if name is None:
        return None
    from graspkit.assets import asset_root

    folder = asset_root() / "meshes" / "objects" / str(name) / "collision"
    if not folder.is_dir():
        return None
    try:
        return object_decomposition(mesh, cache_dir=folder, compute=False)
    except CollisionModelError:
        return None


def _bvh(vertices: FloatArray, faces: IntArray) -> Any:
    """A coal triangle-mesh geometry (exact surface, OBB-RSS bounding volume tree)."""
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(faces), len(vertices))
    bvh.addVertices(np.ascontiguousarray(vertices, dtype=np.float64))
    bvh.addTriangles(np.ascontiguousarray(faces, dtype=np.int64))
    bvh.endModel()
    return bvh


def _support_geometry(support: Any) -> list[Any]:
    """coal shapes of a :class:`~graspkit.support.Support`, with their poses baked into the
    object frame (every support piece is placed by the object pose alone)."""
    out: list[Any] = []
    for shape in getattr(support, "shapes", ()):
        T = np.asarray(shape.T_object_shape, dtype=float)
        if shape.kind == "mesh":
            V = np.asarray(shape.vertices, float) @ T[:3, :3].T + T[:3, 3]
            out.append(_bvh(V, np.asarray(shape.faces, dtype=np.int64)))
            continue
        if shape.kind == "halfspace":
            h, d = _GROUND_HALF, _GROUND_DEPTH
            local = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-d, 0.0)])
        elif shape.kind == "box":
            e = np.asarray(shape.size) / 2.0
            local = np.array([[x, y, z] for x in (-e[0], e[0]) for y in (-e[1], e[1]) for z in (-e[2], e[2])])
        else:  # cylinder along the shape's z; the prism's faces are tangent from outside
            radius, length = shape.size
            a = 2 * np.pi * np.arange(_CYLINDER_SIDES) / _CYLINDER_SIDES
            r = radius / np.cos(np.pi / _CYLINDER_SIDES)
            ring = np.column_stack((r * np.cos(a), r * np.sin(a)))
            local = np.vstack([np.column_stack((ring, np.full(len(a), z))) for z in (-length / 2, length / 2)])
        out.append(_convex(local @ T[:3, :3].T + T[:3, 3]))
    return out


def _convex(points: FloatArray) -> coal.Convex:
    pts = np.ascontiguousarray(points, dtype=float)
    if len(pts) < 4:
        raise CollisionModelError(f"a convex piece needs >= 4 points, got {len(pts)}")
    try:
        return coal.Convex.convexHull([p for p in pts], False, "Qt")
    except RuntimeError as exc:
        if "neighbors" not in str(exc):
            raise CollisionModelError(f"convex hull of a piece with {len(pts)} points failed: {exc}") from None
    # coal stores at most 255 neighbours per hull vertex: a finely tessellated disc (a cylinder
    # cap, a sprocket) exceeds that. Thin the hull vertices by farthest-point sampling until it
    # fits; the lost volume is bounded by the sagitta of the dropped arcs (sub-millimetre here).
    from scipy.spatial import ConvexHull

    hull = pts[ConvexHull(pts).vertices]
    for keep in (192, 128, 96, 64, 48, 32):
        if keep >= len(hull):
            continue
        chosen = [int(np.argmax(np.linalg.norm(hull - hull.mean(axis=0), axis=1)))]
        dist = np.linalg.norm(hull - hull[chosen[0]], axis=1)
        for _ in range(keep - 1):
            chosen.append(int(np.argmax(dist)))
            dist = np.minimum(dist, np.linalg.norm(hull - hull[chosen[-1]], axis=1))
        try:
            return coal.Convex.convexHull([p for p in hull[chosen]], False, "Qt")
        except RuntimeError:
            continue
    raise CollisionModelError(f"convex hull of a piece with {len(pts)} points failed in coal")


@njit(cache=True)
def _distance_rows(q, parent, qi, rev, A, B, C, p0, axis, col, joint_a, joint_b, p_a, p_b, nrm, rows):  # pragma: no cover
    """``rows (P, n) = ∂d/∂v``: nᵀ(J_b(p_b) − J_a(p_a)) with J(p) the Jacobian of the point p
    fixed to its joint's body; joint j's column ``col[j]`` (−1: not a variable) gets, for every
    ancestor of the body, n·(z × (p − o)) (revolute, axis z through o) or n·z (prismatic)."""
    H = np.empty((parent.shape[0], 4, 4))
    _tree_fk(q, parent, qi, rev, A, B, C, p0, axis, H)
    for k in range(rows.shape[0]):
        for c in range(rows.shape[1]):
            rows[k, c] = 0.0
        n0, n1, n2 = nrm[k, 0], nrm[k, 1], nrm[k, 2]
        for side in range(2):
            j = joint_a[k] if side == 0 else joint_b[k]
            sign = -1.0 if side == 0 else 1.0
            pt = p_a[k] if side == 0 else p_b[k]
            while j > 0:
                c = col[j]
                if c >= 0:
                    z0 = H[j, 0, 0] * axis[j, 0] + H[j, 0, 1] * axis[j, 1] + H[j, 0, 2] * axis[j, 2]
                    z1 = H[j, 1, 0] * axis[j, 0] + H[j, 1, 1] * axis[j, 1] + H[j, 1, 2] * axis[j, 2]
                    z2 = H[j, 2, 0] * axis[j, 0] + H[j, 2, 1] * axis[j, 1] + H[j, 2, 2] * axis[j, 2]
                    if rev[j]:
                        r0 = pt[0] - H[j, 0, 3]
                        r1 = pt[1] - H[j, 1, 3]
                        r2 = pt[2] - H[j, 2, 3]
                        val = n0 * (z1 * r2 - z2 * r1) + n1 * (z2 * r0 - z0 * r2) + n2 * (z0 * r1 - z1 * r0)
                    else:
                        val = n0 * z0 + n1 * z1 + n2 * z2
                    rows[k, c] += sign * val
                j = parent[j]


def _tree_arrays(model: pin.Model) -> tuple[bool, tuple[np.ndarray, ...]]:
    """The joint tree as flat arrays for :func:`_tree_fk`, and whether the kernel supports it
    (every joint one revolute or prismatic coordinate; else the broad phase asks Pinocchio)."""
    nj = model.njoints
    parent = np.zeros(nj, dtype=np.int64)
    qi = np.zeros(nj, dtype=np.int64)
    rev = np.zeros(nj, dtype=np.bool_)
    A = np.zeros((nj, 3, 3))
    B = np.zeros((nj, 3, 3))
    C = np.zeros((nj, 3, 3))
    p0 = np.zeros((nj, 3))
    axis = np.zeros((nj, 3))
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    ok = True
    for j in range(1, nj):
        jm = model.joints[j]
        if jm.nq != 1 or jm.nv != 1:
            ok = False
            continue
        S = np.asarray(data.joints[j].S).reshape(6, -1)[:, 0]  # [linear; angular], joint frame
        ang, lin = S[3:], S[:3]
        rev[j] = np.linalg.norm(ang) > 1e-9
        u = ang if rev[j] else lin
        axis[j] = u / np.linalg.norm(u)
        K = np.array([[0.0, -axis[j, 2], axis[j, 1]], [axis[j, 2], 0.0, -axis[j, 0]], [-axis[j, 1], axis[j, 0], 0.0]])
        M = model.jointPlacements[j]
        R0 = np.array(M.rotation)
        parent[j], qi[j] = model.parents[j], jm.idx_q
        A[j], B[j], C[j], p0[j] = R0, R0 @ K, R0 @ K @ K, np.array(M.translation)
    return ok, (parent, qi, rev, A, B, C, p0, axis)


# --- scene -------------------------------------------------------------------------------------


class CollisionScene:
    """Robot + safe volume + object collision model with grouped pairs.

    Args:
        robot: a :class:`~graspkit.robot.Robot`.
        object_mesh: the object (:class:`~graspkit.mesh.ObjectMesh`), optional; its committed
            CoACD decomposition is used when one exists, else its convex hull.
        object_pieces: explicit convex pieces ``[(V_k, 3), ...]`` (object frame) instead.
        d_safe: clearance the QP dampers keep [m].
        support_d_safe: the dampers' clearance from the support [m] (default ``d_safe``): a scene
            that lets the fingers reach the object (``d_safe`` 0 while grasping) can still keep
            the hand off what the object rests on.
        allow_finger_contact: leave the finger pieces out of the arm–object pairs (grasping).
        exact_hand: the palm and fingers meet the object's exact surface in every query instead
            of its convex pieces, which bulge a few millimetres beyond it (grasping: the planner
            accepts a palm 0–2 mm from the surface, inside those pieces).
        convexify: replace mesh pieces of the robot by their convex hulls.
        support: what the object rests on (:class:`~graspkit.support.Support`, object frame).
    """

    def __init__(
        self,
        robot: Any,
        object_mesh: Any = None,
        *,
        object_pieces: Sequence[FloatArray] | None = None,
        d_safe: float = 0.01,
        allow_finger_contact: bool = False,
        convexify: bool = True,
        support: Any = None,
        support_d_safe: float | None = None,
        exact_hand: bool = False,
    ) -> None:
        for name, value in (("d_safe", d_safe), ("support_d_safe", d_safe if support_d_safe is None else support_d_safe)):
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(name, f"must be >= 0 [m], got {value}")
        self.robot = robot
        self.d_safe = float(d_safe)
        self.support_d_safe = float(d_safe if support_d_safe is None else support_d_safe)
        self._allow_fingers = bool(allow_finger_contact)
        self._exact_hand = bool(exact_hand)
        self.model = robot.model
        self.data = robot.model.createData()  # own data: never clobbers the robot's
        self._tree_ok, self._tree = _tree_arrays(self.model)
        self._columns: dict[tuple[int, ...], IntArray] = {}
        self._base = robot.collision_model.copy()
        if convexify:
            self._convexify(self._base)
        self._classify_robot()
        self._robot_pairs = self._robot_pair_list()
        self.excluded_at_home = 0
        self._n_object = 0
        self.support = None
        self._support_shapes: list[Any] = []
        self._object_mesh: tuple[FloatArray, IntArray] | None = None
        self._build([])
        self.excluded_at_home = self._drop_home_contacts()
        if support is not None:
            self.support = support
            self._support_shapes = _support_geometry(support)
        if object_pieces is not None or object_mesh is not None:
            self.set_object(object_mesh if object_pieces is None else object_pieces)
        elif self._support_shapes:
            self._build([])

    # --- construction ------------------------------------------------------------------------

    @staticmethod
    def _convexify(gm: pin.GeometryModel) -> None:
        for g in gm.geometryObjects:
            geom = g.geometry
            if isinstance(geom, coal.BVHModelBase):
                try:
                    geom.buildConvexHull(True, "Qt")
                    g.geometry = geom.convex
                except (RuntimeError, ValueError) as exc:
                    raise CollisionModelError(f"convex hull of collision piece {g.name!r} failed: {exc}") from None

    def _classify_robot(self) -> None:
        robot, model = self.robot, self.model
        owner: dict[int, str] = {}
        finger_joints: set[int] = set()
        for name, spec in robot.arms.items():
            for j in spec.joints:
                owner[robot.joint_id(j)] = name
            for j in spec.finger_joints:
                owner[robot.joint_id(j)] = name
                finger_joints.add(robot.joint_id(j))
        # descendants of arm joints belong to the arm too
        for j in range(1, model.njoints):
            p = j
            while p > 0 and p not in owner:
                p = model.parents[p]
            if p > 0:
                owner.setdefault(j, owner[p])
                if p in finger_joints:
                    finger_joints.add(j)
        self._joint_owner = owner
        gm = self._base
        self._geom_arm: list[str | None] = []
        self._geom_finger: list[bool] = []
        self._geom_link: list[str] = []
        # the hand: the fingers and the link that carries them (the palm), per arm
        hand_joints = {model.parents[j] for j in finger_joints} | finger_joints
        self._geom_hand: list[bool] = []
        for g in gm.geometryObjects:
            self._geom_arm.append(owner.get(g.parentJoint))
            self._geom_finger.append(g.parentJoint in finger_joints or "finger" in g.name)
            self._geom_hand.append(self._geom_finger[-1] or g.parentJoint in hand_joints)
            self._geom_link.append(str(model.frames[g.parentFrame].name))
        self.n_robot_geometries = len(gm.geometryObjects)

    def _robot_pair_list(self) -> list[tuple[int, int, str]]:
        out = []
        for pair in self._base.collisionPairs:
            a, b = pair.first, pair.second
            arm_a, arm_b = self._geom_arm[a], self._geom_arm[b]
            if arm_a is None and arm_b is None:
                continue
            if arm_a is None:  # side a is always the arm
                a, b = b, a
            group = "arms" if arm_a is not None and arm_b is not None else "airframe"
            out.append((a, b, group))
        return out

    def _drop_home_contacts(self) -> int:
        # the convex hull of a link is fatter than its mesh: a pair touching at home was never
        # meant to be checked (the robot module applies the same rule to the meshes)
        hits = self._colliding_pairs(self.robot.home, None, np.arange(len(self._pairs)), stop=False)
        if not hits:
            return 0
        hit = set(hits)
        self._robot_pairs = [p for k, p in enumerate(self._robot_pairs) if k not in hit]
        self._build(self._object_pieces if self._n_object else [])
        return len(hit)

    def set_object(self, mesh_or_pieces: Any) -> None:
        """Set the object: an ObjectMesh (committed CoACD pieces, else its convex hull) or pieces.

        ``None`` removes the object.
        """
        self._object_mesh = None
        if mesh_or_pieces is None:
            pieces: list[FloatArray] = []
        elif isinstance(mesh_or_pieces, (list, tuple)) and (
            not mesh_or_pieces or np.asarray(mesh_or_pieces[0]).ndim == 2
        ):
            pieces = [np.asarray(p, dtype=float) for p in mesh_or_pieces]
        else:
            found = bundled_decomposition(mesh_or_pieces)
            pieces = found if found is not None else [np.asarray(mesh_or_pieces.vertices, dtype=float)]
            # the exact surface too, for the hand at a grasp (the convex pieces bulge beyond it)
            self._object_mesh = (np.asarray(mesh_or_pieces.vertices, float), np.asarray(mesh_or_pieces.faces, np.int64))
        self._build(pieces)

    def set_support(self, support: Any) -> None:
        """Set what the object rests on (a :class:`~graspkit.support.Support` in the object frame,
        or ``None`` for nothing); it moves with the object pose of each query."""
        self.support = support if support else None
        self._support_shapes = _support_geometry(support) if support else []
        self._build(self._object_pieces)

    @property
    def allow_finger_contact(self) -> bool:
        """Whether the finger pieces are excluded from the arm–object pairs."""
        return self._allow_fingers

    @allow_finger_contact.setter
    def allow_finger_contact(self, value: bool) -> None:
        if bool(value) != self._allow_fingers:
            self._allow_fingers = bool(value)
            self._build(self._object_pieces)

    def _build(self, pieces: Sequence[FloatArray]) -> None:
        gm = self._base.copy()
        gm.removeAllCollisionPairs()
        self._object_pieces = list(pieces)
        self._object_ids: list[int] = []
        for k, V in enumerate(pieces):
            shape = _convex(V)
            obj = pin.GeometryObject(f"object_{k}", 0, 0, pin.SE3.Identity(), shape)
            self._object_ids.append(int(gm.addGeometryObject(obj)))
        self._n_object = len(pieces)
        self._exact_ids: list[int] = []
        if self._object_mesh is not None and pieces:
            obj = pin.GeometryObject("object_surface", 0, 0, pin.SE3.Identity(), _bvh(*self._object_mesh))
            self._exact_ids.append(int(gm.addGeometryObject(obj)))
        self._support_ids: list[int] = []
        for k, shape in enumerate(self._support_shapes):
            obj = pin.GeometryObject(f"support_{k}", 0, 0, pin.SE3.Identity(), shape)
            self._support_ids.append(int(gm.addGeometryObject(obj)))
        # object and support pieces are given in the object frame: both move with the object pose
        self._object_index = np.asarray(self._object_ids + self._exact_ids + self._support_ids, dtype=np.int64)
        pairs = list(self._robot_pairs)
        for a in range(self.n_robot_geometries):
            if self._geom_arm[a] is None or (self._allow_fingers and self._geom_finger[a]):
                continue
            pairs.extend((a, b, "object") for b in self._object_ids)
            if self._geom_hand[a]:
                pairs.extend((a, b, "object") for b in self._exact_ids)
        for a in range(self.n_robot_geometries):
            # fingers must never enter the support, grasping or not; the virtual safe volume
            # may reach below the rotors without touching anything
            if self._geom_arm[a] is None and "safe_volume" in self._geom_link[a]:
                continue
            pairs.extend((a, b, "support") for b in self._support_ids)
        self._pairs = pairs
        for a, b, _ in pairs:
            gm.addCollisionPair(pin.CollisionPair(min(a, b), max(a, b)))
        self.geometry_model = gm
        self.geometry_data = pin.GeometryData(gm)
        # the object pieces hang on the universe joint: their placement in the model is the
        # object pose, so updateGeometryPlacements places them with the robot (set per new pose)
        self._object_geoms = [gm.geometryObjects[i] for i in self._object_ids + self._exact_ids + self._support_ids]
        self._placed_T: FloatArray | None = None
        self._distance_requests = list(self.geometry_data.distanceRequests)
        self._collision_requests = list(self.geometry_data.collisionRequests)
        for request in self._distance_requests:
            # GJK's default 1e-6 relative tolerance leaves ~5 µm errors on 3 cm gaps; tightening
            # it costs a couple of iterations on these small hulls
            request.gjk_tolerance = _GJK_TOLERANCE
        for request in (*self._distance_requests, *self._collision_requests):
            # the guess comes from the request, which _collide and _distance reset before each query
            request.gjk_initial_guess = coal.GJKInitialGuess.CachedGuess
        # pinocchio stores each pair as (min, max); remember which side is the arm
        self._swap = np.array([a > b for a, b, _ in pairs], dtype=bool)
        self._swap_list = self._swap.tolist()
        self._pair_a = np.array([a for a, _, _ in pairs], dtype=np.int64)
        self._pair_b = np.array([b for _, b, _ in pairs], dtype=np.int64)
        self._pair_group = np.array([GROUPS.index(g) for _, _, g in pairs], dtype=np.int64)
        # pairs with the exact surface stand in for the hand's piece pairs when asked (skip_hand)
        self._pair_exact = np.isin(np.array([b for _, b, _ in pairs], dtype=np.int64), self._exact_ids)
        self._pair_link_a = np.array([self.link_name(a) for a, _, _ in pairs], dtype=object)
        self._pair_link_b = np.array([self.link_name(b) for _, b, _ in pairs], dtype=object)
        self._pair_group_name = np.array([g for _, _, g in pairs], dtype=object)
        self._pair_arm_a = [self._geom_arm[a] for a, _, _ in pairs]
        self._pair_arm_b = [self._geom_arm[b] if b < self.n_robot_geometries else None for _, b, _ in pairs]
        self._spheres()

    def _collide(self, k: int) -> bool:
        """coal's collision test of pair ``k`` at the current placements, from a fixed GJK start."""
        request = self._collision_requests[k]
        request.cached_gjk_guess = _GJK_GUESS
        request.cached_support_func_guess = _SUPPORT_HINT
        return bool(pin.computeCollision(self.geometry_model, self.geometry_data, k))

    def _distance(self, k: int) -> Any:
        """coal's distance result of pair ``k`` at the current placements, from a fixed GJK start."""
        request = self._distance_requests[k]
        request.cached_gjk_guess = _GJK_GUESS
        request.cached_support_func_guess = _SUPPORT_HINT
        return pin.computeDistance(self.geometry_model, self.geometry_data, k)

    def _spheres(self) -> None:
        """Bounding sphere and box of each geometry in its joint frame (broad phase)."""
        gm = self.geometry_model
        n = len(gm.geometryObjects)
        centre = np.zeros((n, 3))
        half = np.zeros((n, 3))
        box_R = np.zeros((n, 3, 3))
        radius = np.zeros(n)
        joint = np.zeros(n, dtype=np.int64)
        for i, g in enumerate(gm.geometryObjects):
            geom = g.geometry
            geom.computeLocalAABB()
            lo, hi = np.asarray(geom.aabb_local.min_), np.asarray(geom.aabb_local.max_)
            M = g.placement
            centre[i] = M.rotation @ ((lo + hi) / 2) + M.translation
            half[i] = (hi - lo) / 2
            box_R[i] = M.rotation
            radius[i] = np.linalg.norm(hi - lo) / 2
            joint[i] = g.parentJoint
        self._centre, self._half, self._box_R = centre, half, box_R
        self._radius, self._geom_joint = radius, joint
        self._joints_used = np.unique(joint)
        self._static = np.flatnonzero(joint == 0)
        self._is_static = joint == 0
        self._is_object = np.zeros(n, dtype=np.bool_)
        self._is_object[self._object_index] = True
        self._select_cache: dict[tuple[Any, ...], np.ndarray] = {}
        arm_names = self.robot.arm_names
        self._pair_arm_mask = {
            a: np.array([pa == a or pb == a for pa, pb in zip(self._pair_arm_a, self._pair_arm_b)], dtype=bool)
            for a in arm_names
        }

    # --- queries -----------------------------------------------------------------------------

    @property
    def n_pairs(self) -> int:
        """Number of active pairs (all groups)."""
        return len(self._pairs)

    def pair_groups(self) -> dict[str, int]:
        """Number of active pairs per group."""
        return {g: int(np.sum(self._pair_group == i)) for i, g in enumerate(GROUPS)}

    def _object_poses(self, T_body_object: Any, n: int = 1) -> FloatArray:
        """The object pose as ``(1, 4, 4)``, or ``(n, 4, 4)`` per configuration (identity without one)."""
        if T_body_object is None or not (self._object_ids or self._support_ids):
            return _EYE4
        T = np.asarray(T_body_object, dtype=float)
        if T.shape == (4, 4):
            return T[None]
        if T.shape != (n, 4, 4):
            raise ConfigError("T_body_object", f"expected (4, 4) or ({n}, 4, 4), got {T.shape}")
        return T

    def _sync(self, q: FloatArray, T: FloatArray) -> None:
        """Pinocchio's geometry placements at ``q`` with the object at ``T (4, 4)`` (narrow phase)."""
        pin.forwardKinematics(self.model, self.data, q)
        if self._object_geoms and (self._placed_T is None or not np.array_equal(T, self._placed_T)):
            M = pin.SE3(T[:3, :3], T[:3, 3])
            for g in self._object_geoms:
                g.placement = M
            self._placed_T = np.array(T)
        pin.updateGeometryPlacements(self.model, self.data, self.geometry_model, self.geometry_data)

    def _broad(self, Q: FloatArray, T: FloatArray, pairs: np.ndarray, margin: float) -> BoolArray:
        """``(N, P)`` mask of ``pairs`` whose bounding volumes come within ``margin`` at each
        configuration of ``Q (N, nq)`` (object at ``T (1 or N, 4, 4)``).

        One compiled pass per configuration: joint placements by the kernel's own tree FK (the
        placements from Pinocchio cost ~1 µs per joint to read from Python), the geometries'
        boxes, then spheres and a separating-axis test of oriented boxes per pair (~1600 pairs
        on the aerial robot in a few µs; spheres alone let a safe-volume cylinder, a 1.3 m disc,
        pass every arm piece, and are loose on long links).
        """
        near = np.empty((len(Q), len(pairs)), dtype=np.bool_)
        if not len(pairs) or not len(Q):
            return near
        H = _NO_H
        if not self._tree_ok:
            H = np.empty((len(Q), self.model.njoints, 4, 4))
            for i, q in enumerate(Q):
                pin.forwardKinematics(self.model, self.data, q)
                H[i] = [M.homogeneous for M in self.data.oMi]
        # writable C arrays only: numba compiles one signature per read-only flag and layout, and
        # each costs seconds on a cold start
        Q, T, pairs = (np.require(a, a.dtype, ("C", "W")) for a in (Q, T, pairs))
        _broad_batch(Q, T, self._tree_ok, H, *self._tree, self._geom_joint, self._is_object, self._centre,  # type: ignore[call-arg]
                     self._box_R, pairs, self._pair_a, self._pair_b, self._radius, self._half, float(margin), near)
        return near

    def _place(self, q: Any, T_body_object: Any) -> None:
        """Pinocchio's geometry placements at ``q`` (``geometry_data.oMg``), object included."""
        self._sync(self.robot.check_q(q), self._object_poses(T_body_object)[0])

    def _select(self, groups: Sequence[str], arms: Sequence[str] | None, skip_hand: bool = False) -> np.ndarray:
        key = (tuple(groups), None if arms is None else tuple(arms), skip_hand)
        cached = self._select_cache.get(key)
        if cached is not None:
            return cached
        for g in groups:
            if g not in GROUPS:
                raise ConfigError("groups", f"unknown group {g!r}; valid groups: {', '.join(GROUPS)}")
        mask = np.isin(self._pair_group, [GROUPS.index(g) for g in groups])
        if arms is not None:
            any_arm = np.zeros(len(mask), dtype=bool)
            for a in arms:
                self.robot.arm(a)
                any_arm |= self._pair_arm_mask[a]
            mask &= any_arm
        if skip_hand or self._exact_hand:  # the hand meets the exact surface, not the pieces that bulge beyond it
            hand = np.array([self._geom_hand[a] if a < self.n_robot_geometries else False for a in self._pair_a])
            mask &= ~(hand & (self._pair_group == GROUPS.index("object")) & ~self._pair_exact)
        else:
            mask &= ~self._pair_exact
        out = np.flatnonzero(mask)
        out.setflags(write=False)
        self._select_cache[key] = out
        return out

    def _near(self, q: FloatArray, T: FloatArray, pairs: np.ndarray, margin: float) -> np.ndarray:
        """The pairs of ``pairs`` that pass the broad phase at ``q``; Pinocchio's placements are
        updated only when some do (the narrow phase needs them)."""
        near = pairs[self._broad(q[None], T, pairs, margin)[0]]
        if len(near):
            self._sync(q, T[0])
        return near

    def _colliding_pairs(self, q: Any, T_body_object: Any, pairs: np.ndarray, stop: bool) -> list[int]:
        q = self.robot.check_q(q)
        return self._narrow(q, self._object_poses(T_body_object), pairs, stop)

    def _narrow(self, q: FloatArray, T: FloatArray, pairs: np.ndarray, stop: bool) -> list[int]:
        out = []
        for k in self._near(q, T, pairs, 0.0).tolist():
            if self._collide(k):
                out.append(k)
                if stop:
                    break
        return out

    def in_collision(
        self, q: Any, T_body_object: Any = None, *, groups: Sequence[str] = GROUPS,
        arms: Sequence[str] | None = None,
    ) -> bool:
        """Whether any active pair of ``groups`` (and of ``arms``, if given) collides at ``q``."""
        pairs = self._select(groups, arms)
        return bool(self._colliding_pairs(q, T_body_object, pairs, stop=True))

    def pair_d_safe(self, pairs: Any) -> FloatArray:
        """(P,) the dampers' clearance of each pair [m]: ``support_d_safe`` for pairs with the
        support, ``d_safe`` for the others."""
        group = self._pair_group[np.asarray(pairs, dtype=np.int64)]
        return np.where(group == GROUPS.index("support"), self.support_d_safe, self.d_safe)

    def in_collision_batch(
        self, Q: Any, T_body_object: Any = None, *, groups: Sequence[str] = GROUPS,
        arms: Sequence[str] | None = None, skip_hand: bool = False, margin: float = 0.0,
    ) -> BoolArray:
        """:meth:`in_collision` for ``Q (N, nq)``; ``T_body_object`` (4, 4) or (N, 4, 4).

        The broad phase runs for all configurations in one compiled call; coal sees only the
        configurations (and pairs) that survive it. ``skip_hand`` checks the palm and fingers
        against the object's exact surface instead of its convex pieces, which bulge a few
        millimetres beyond it, where open fingers at a grasp are meant to be. ``margin`` [m] > 0
        also counts pairs closer than it (a signed distance below ``margin``) as hits.
        """
        if not (np.isfinite(margin) and margin >= 0):
            raise ConfigError("margin", f"must be >= 0 [m], got {margin}")
        Q = np.ascontiguousarray(np.asarray(Q, dtype=float).reshape(-1, self.robot.nq))
        T = self._object_poses(T_body_object, len(Q))
        pairs = self._select(groups, arms, skip_hand)
        near = self._broad(Q, T, pairs, float(margin))
        out = np.zeros(len(Q), dtype=bool)
        for i in np.flatnonzero(near.any(axis=1)).tolist():
            self._sync(Q[i], T[i if len(T) > 1 else 0])
            for k in pairs[near[i]].tolist():
                if self._collide(k) if margin == 0.0 else self._distance(k).min_distance < margin:
                    out[i] = True
                    break
        return out

    def check(self, q: Any, T_body_object: Any = None) -> CollisionReport:
        """Every colliding pair at ``q``, sorted by group and arm."""
        hits = self._colliding_pairs(q, T_body_object, np.arange(len(self._pairs)), stop=False)
        groups = {GROUPS[int(self._pair_group[k])] for k in hits}
        arms = {name: False for name in self.robot.arm_names}
        pairs = []
        for k in hits:
            for side in (self._pair_arm_a[k], self._pair_arm_b[k]):
                if side is not None:
                    arms[side] = True
            pairs.append((self.link_name(int(self._pair_a[k])), self.link_name(int(self._pair_b[k])),
                          GROUPS[int(self._pair_group[k])]))
        return CollisionReport(
            collision=bool(hits), arm_arm="arms" in groups, arm_airframe="airframe" in groups,
            arm_object="object" in groups, arms=arms, pairs=tuple(pairs), support="support" in groups,
        )

    def airframe_points(self) -> FloatArray:
        """Corners (k, 3) of the oriented bounding boxes of the parts fixed to the body (the
        airframe, its rotors, a fixed arm's base) in the body frame, the virtual safe volume
        left out: where the robot's frame ends, for keeping it off what the object rests on."""
        corners = []
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
        for i in range(self.n_robot_geometries):
            if self._geom_arm[i] is not None or self._geom_joint[i] != 0 or "safe_volume" in self._geom_link[i]:
                continue
            corners.append(self._centre[i] + (signs * self._half[i]) @ self._box_R[i].T)
        return np.vstack(corners) if corners else np.zeros((0, 3))

    def link_name(self, geom: int) -> str:
        """Link carrying geometry ``geom`` (``object`` for object pieces, ``support`` for the
        support's)."""
        if geom < self.n_robot_geometries:
            return self._geom_link[geom]
        return "support" if geom in getattr(self, "_support_ids", ()) else "object"

    def closer_than(
        self, q: Any, threshold: float, T_body_object: Any = None, *, arms: Sequence[str] | None = None,
        groups: Sequence[str] = GROUPS,
    ) -> tuple[IntArray, FloatArray]:
        """Pairs whose signed distance at ``q`` is below ``threshold`` [m], and those distances.

        The lean form of :meth:`distances` for a clearance check (the QP's post-step test):
        broad phase at ``threshold``, then only the distance value per candidate.
        """
        sel = self._select(groups, arms)
        q = self.robot.check_q(q)
        near = self._near(q, self._object_poses(T_body_object), sel, float(threshold))
        d = np.array([self._distance(k).min_distance for k in near.tolist()], dtype=float)
        keep = d < threshold
        return near[keep], d[keep]

    def distances(
        self,
        q: Any,
        T_body_object: Any = None,
        *,
        pairs: Sequence[str] | Sequence[int] = GROUPS,
        arms: Sequence[str] | None = None,
        max_distance: float | None = None,
    ) -> Distances:
        """Signed distances, witness points and normals of active pairs at ``q``.

        Args:
            q: (nq,) configuration.
            T_body_object: object pose.
            pairs: group names, or explicit pair indices.
            arms: keep only pairs involving these arms.
            max_distance: drop pairs farther than this [m]; the sphere broad phase then skips
                pairs that cannot come closer (the QP asks for ``d_influence``).

        Returns:
            :class:`Distances` (side a on the arm).
        """
        if len(pairs) and isinstance(next(iter(pairs)), str):
            sel = self._select(pairs, arms)  # type: ignore[arg-type]
        else:
            sel = np.asarray(pairs, dtype=np.int64)
            if arms is not None:
                sel = np.intersect1d(sel, self._select(GROUPS, arms))
        q = self.robot.check_q(q)
        T = self._object_poses(T_body_object)
        if max_distance is not None:
            sel = self._near(q, T, sel, float(max_distance))
        else:
            self._sync(q, T[0])
        gd = self.geometry_data
        limit = np.inf if max_distance is None else float(max_distance)
        # one pass over the pairs: the distance, and the witness points only for pairs within
        # max_distance (the broad phase lets through about twice the pairs kept)
        kept: list[int] = []
        d_kept: list[float] = []
        pts_a: list[FloatArray] = []
        pts_b: list[FloatArray] = []
        swaps = self._swap_list
        for k in sel.tolist():
            res = self._distance(k)
            dk = res.min_distance
            if dk <= limit:
                kept.append(k)
                d_kept.append(dk)
                # pinocchio orders a pair (min index, max index): swap back so that a is the arm
                if swaps[k]:
                    pts_a.append(res.getNearestPoint2())
                    pts_b.append(res.getNearestPoint1())
                else:
                    pts_a.append(res.getNearestPoint1())
                    pts_b.append(res.getNearestPoint2())
        sel = np.array(kept, dtype=np.int64)
        d = np.array(d_kept, dtype=float)
        n = len(sel)
        both = np.array(pts_a + pts_b, dtype=float).reshape(2, n, 3)
        pa, pb = both[0], both[1]
        gap = pb - pa
        length = np.sqrt(np.einsum("ij,ij->i", gap, gap))
        # the witness points give the normal exactly when apart; coal's normal when touching
        nrm = gap / np.maximum(length, 1e-300)[:, None]
        touching = np.flatnonzero((length <= 1e-9) | (d <= 0))
        for i in touching.tolist():
            cn = np.array(gd.distanceResults[int(sel[i])].normal, dtype=float)
            if self._swap[sel[i]]:
                cn = -cn
            nrm[i] = cn / max(float(np.linalg.norm(cn)), 1e-12)
        ga, gb = self._pair_a[sel], self._pair_b[sel]
        return Distances(
            distance=d, p_a=pa, p_b=pb, normal=nrm,
            link_a=tuple(self._pair_link_a[sel].tolist()),
            link_b=tuple(self._pair_link_b[sel].tolist()),
            geom_a=ga, geom_b=gb,
            joint_a=self._geom_joint[ga], joint_b=self._geom_joint[gb],
            group=tuple(self._pair_group_name[sel].tolist()),
            pair=np.array(sel, dtype=np.int64),
        )

    def distance_jacobian(self, q: Any, distances: Distances, v_indices: Any) -> FloatArray:
        """Rate of each pair's distance per joint velocity: ``(P, len(v_indices))`` rows with
        ``ḋ = row · v[v_indices]``, i.e. nᵀ(J_b(p_b) − J_a(p_a)) for the witness points fixed
        to their links (the QP's velocity dampers).

        Args:
            q: (nq,) configuration the distances were computed at.
            distances: :meth:`distances` at ``q``.
            v_indices: velocity indices of the joints that move (other joints count as fixed).
        """
        q = self.robot.check_q(q)
        v = np.asarray(v_indices, dtype=np.int64)
        key = tuple(v.tolist())
        col = self._columns.get(key)
        if col is None:
            col = np.full(self.model.njoints, -1, dtype=np.int64)
            where = {int(x): c for c, x in enumerate(key)}
            for j in range(1, self.model.njoints):
                col[j] = where.get(int(self.model.joints[j].idx_v), -1)
            self._columns[key] = col
        rows = np.empty((len(distances), len(v)))
        if not len(distances):
            return rows
        if self._tree_ok:
            _distance_rows(q, *self._tree, col, distances.joint_a, distances.joint_b, distances.p_a, distances.p_b,
                           distances.normal, rows)  # type: ignore[call-arg]
            return rows
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        rows[:] = 0.0
        for k in range(len(distances)):
            for joint, point, sign in ((distances.joint_a[k], distances.p_a[k], -1.0),
                                       (distances.joint_b[k], distances.p_b[k], 1.0)):
                if joint > 0:
                    J = np.asarray(pin.getJointJacobian(model, data, int(joint), pin.LOCAL_WORLD_ALIGNED))[:, v]
                    r = point - data.oMi[int(joint)].translation
                    n = distances.normal[k]
                    rows[k] += sign * (n @ J[:3] + np.cross(r, n) @ J[3:])
        return rows

    def __repr__(self) -> str:
        counts = ", ".join(f"{g}: {n}" for g, n in self.pair_groups().items())
        support = "" if self.support is None else f", support={self.support.spec!r}"
        return f"CollisionScene({self.robot.name!r}, object pieces={self._n_object}{support}, pairs=[{counts}])"


__all__ = [
    "GROUPS",
    "CollisionReport",
    "CollisionScene",
    "Distances",
    "bundled_decomposition",
    "decomposition_key",
    "load_decomposition",
    "object_decomposition",
    "save_decomposition",
]
