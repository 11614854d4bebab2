"""Multi-fold opposite contact pairs by ray casting (paper §4.1, Eq. 4).

Rays are traced once per grid line parallel to each axis of the object's bounding box (plus
optional extra directions). A ray through a closed surface crosses it an even number of times,
2n; sorted along the ray the crossings alternate entry, exit, entry, ... Every entry k with every
exit m >= k bounds a segment a two-finger gripper can close on, so a ray with n folds yields

    n (n + 1) / 2  opposite pairs                                        (paper Eq. 4)

The pipeline is split the way it is solved: :func:`ray_grid` lays out the rays,
:func:`grid_hits` finds every crossing of the grid by scan conversion of the triangles
(watertight: a ray through an edge or vertex crosses once), :func:`pair_folds` merges duplicate
hits, resolves grazes and pairs the folds; compiled kernels in ``graspkit._raster``.
:func:`cast_rays` (Embree, multi-hit) serves rays that are not a grid.

A ray that grazes an edge or a vertex may report a crossing without its partner, or two entries in
a row. Such a ray is not dropped: of two consecutive crossings of the same sign the more grazing
one (smaller ``|cos|`` between ray and normal) is discarded, an exit before any entry and an entry
after the last exit too, so every other crossing of the ray still yields its pairs. :func:`generate_contacts` chains the three.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple
from weakref import WeakKeyDictionary

import numpy as np

from graspkit._raster import grid_crossings, merge_crossings, pair_crossings
from graspkit.errors import ConfigError
from graspkit.mesh import ObjectMesh
from graspkit.typed import ArrayLike, BoolArray, FloatArray, IntArray, readonly

#: Duplicate hits closer than this fraction of the object's size along one ray are one crossing.
MERGE_TOL = 1e-7
#: Rays start this fraction of the object's size outside it.
_MARGIN = 0.01
#: A ray restarts this far beyond its last hit, in units of the object's size (float32 resolves
#: ~1e-7 of it): crossings closer together than ~0.25 µm on a 25 cm object are one crossing.
_STEP = 1e-6
_SCENES: WeakKeyDictionary[ObjectMesh, tuple[Any, FloatArray, float]] = WeakKeyDictionary()
_PLANES: WeakKeyDictionary[ObjectMesh, tuple[FloatArray, FloatArray]] = WeakKeyDictionary()



@dataclass(frozen=True)
class ContactStats:
    """Counts of one contact generation.

    Attributes:
        rays: rays cast.
        rays_hit: rays that cross the surface at least once (after merging duplicate hits).
        odd_rays_dropped: rays that crossed the surface but kept no crossing once their grazes
            were resolved.
        pairs_total: opposite pairs of all kept rays, sum of n (n + 1) / 2.
        pairs_kept: pairs left after the width filter.
        grazing_rays: rays whose crossings did not alternate entry/exit (a graze) and were
            resolved by dropping the grazing crossings.
        crossings_dropped: crossings dropped while resolving them.
    """

    rays: int
    rays_hit: int
    odd_rays_dropped: int
    pairs_total: int
    pairs_kept: int
    grazing_rays: int = 0
    crossings_dropped: int = 0


@dataclass(frozen=True, eq=False)
class ContactPairs:
    """Opposite contact pairs, structure of arrays, in the object frame.

    Attributes:
        points: (n, 2, 3) contacts [m]; ``[:, 0]`` the entry (fold k), ``[:, 1]`` the exit (fold m)
            along the ray.
        normals: (n, 2, 3) outward unit surface normals at the contacts.
        width: (n,) distance between the two contacts [m].
        ray_index: (n,) index of the ray (into the rays of :func:`ray_grid`) each pair comes from.
        folds: (n, 2) entry fold k and exit fold m of each pair, ``k <= m``.
        directions: (d, 3) the ray directions used (the three axes first).
        resolution: grid spacing [m].
        stats: counts of the generation.
    """

    points: FloatArray = field(repr=False)
    normals: FloatArray = field(repr=False)
    width: FloatArray = field(repr=False)
    ray_index: IntArray = field(repr=False)
    folds: IntArray = field(repr=False)
    directions: FloatArray = field(repr=False)
    resolution: float
    stats: ContactStats

    def __post_init__(self) -> None:
        n = len(self.width)
        shapes = {"points": (n, 2, 3), "normals": (n, 2, 3), "width": (n,), "ray_index": (n,),
                  "folds": (n, 2)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ConfigError(f"ContactPairs.{name}", f"expected shape {shape}, got "
                                  f"{np.shape(getattr(self, name))}")
        if np.ndim(self.directions) != 2 or np.shape(self.directions)[1] != 3:
            raise ConfigError("ContactPairs.directions", f"expected (d, 3), got {np.shape(self.directions)}")

    def __len__(self) -> int:
        return int(len(self.width))

    def subset(self, index: ArrayLike) -> ContactPairs:
        """The pairs selected by a boolean mask or an index array (stats unchanged)."""
        i = np.asarray(index)
        return ContactPairs(
            points=readonly(self.points[i], copy=False), normals=readonly(self.normals[i], copy=False),
            width=readonly(self.width[i], copy=False), ray_index=readonly(self.ray_index[i], copy=False),
            folds=readonly(self.folds[i], copy=False), directions=self.directions,
            resolution=self.resolution, stats=self.stats,
        )


class RayHits(NamedTuple):
    """Raw hits of :func:`cast_rays`, sorted by ray then distance along it.

    Attributes:
        locations: (h, 3) hit points [m].
        ray_index: (h,) ray of each hit.
        face_index: (h,) triangle of each hit.
        distance: (h,) distance from the ray origin [m].
        normals: (h, 3) outward unit normals of the hit faces, or ``None`` (looked up when needed).
        cos: (h,) cosine between ray and normal (< 0 entering), or ``None`` (computed when needed).
    """

    locations: FloatArray
    ray_index: IntArray
    face_index: IntArray
    distance: FloatArray
    normals: FloatArray | None = None
    cos: FloatArray | None = None


# --- rays -----------------------------------------------------------------------------------------


def ray_directions(directions: ArrayLike | None = None, n_directions: int = 0) -> FloatArray:
    """The three axes, then extra unit directions, without parallel or antiparallel repeats.

    Args:
        directions: (k, 3) extra directions (normalised here), or ``None``.
        n_directions: extra directions spread over a hemisphere (Fibonacci lattice); a line is
            traced once, so ``d`` and ``-d`` are the same direction.

    Returns:
        (d, 3) unit directions, the axes x, y, z first.
    """
    if n_directions < 0:
        raise ConfigError("n_directions", f"must be >= 0, got {n_directions}")
    out = [np.eye(3)]
    if directions is not None:
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        norm = np.linalg.norm(d, axis=1)
        if not np.all(np.isfinite(d)) or np.any(norm < 1e-12):
            raise ConfigError("directions", "must be finite, non-zero 3-vectors")
        out.append(d / norm[:, None])
    if n_directions:
        i = np.arange(n_directions) + 0.5
        z = i / n_directions
        phi = i * np.pi * (3.0 - np.sqrt(5.0))
        r = np.sqrt(1.0 - z * z)
        out.append(np.column_stack((r * np.cos(phi), r * np.sin(phi), z)))
    d = np.vstack(out)
    cos = np.abs(d @ d.T)
    dup = np.triu(cos > 1.0 - 1e-9, k=1).any(axis=0)  # repeats of an earlier direction
    return np.ascontiguousarray(d[~dup])


def _basis(d: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors completing ``d`` to a right-handed orthonormal frame."""
    # transforms.orthonormal_basis's rule, kept apart on purpose: the norm of one vector goes
    # through BLAS's dot, the batched one through numpy's sum, and they round differently in the
    # last bit for about one direction in six; these bits place the ray grid of every database
    # built with extra directions (the axis directions of the bundled ones are exact either way)
    e = np.zeros(3)
    e[np.argmin(np.abs(d))] = 1.0
    u = np.cross(d, e)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


#: Most rays one grid may have (~1 GB of origins and directions): about 0.03 mm on the crawler.
MAX_RAYS = 5e7


def ray_grid(mesh: ObjectMesh, resolution: float,
             directions: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """Parallel rays covering the object, one per grid line, for each direction.

    For each direction, the object's vertices are projected on the two axes ``u, v`` across it;
    along each axis ``n = ceil(extent / resolution)`` lines sit at
    ``centre + (i - (n - 1) / 2) * resolution``, centred on the projected box (for the three axis
    directions this is the object's bounding box). Rays start just outside the object.

    Args:
        mesh: the object.
        resolution: grid spacing [m].
        directions: (d, 3) unit directions; ``None`` for the three axes.

    Returns:
        ``origins`` (R, 3) and ``dirs`` (R, 3), the rays of each direction in turn.
    """
    dirs_in = _check_grid(mesh, resolution, directions)
    origins, dirs = [], []
    for d, u, w, axis_u, axis_w, start in _grid_layout(mesh, resolution, dirs_in):
        gu, gw = np.meshgrid(axis_u, axis_w, indexing="ij")
        o = gu.reshape(-1, 1) * u + gw.reshape(-1, 1) * w + start * d
        origins.append(o)
        dirs.append(np.broadcast_to(d, o.shape))
    return np.vstack(origins), np.ascontiguousarray(np.vstack(dirs))


def _check_grid(mesh: ObjectMesh, resolution: float, directions: ArrayLike | None) -> FloatArray:
    """The directions as (d, 3), after refusing a resolution that is not a spacing or would make
    more than :data:`MAX_RAYS` rays."""
    if not (np.isfinite(resolution) and resolution > 0):
        raise ConfigError("resolution", f"must be a positive grid spacing in metres, got {resolution}")
    dirs_in = np.eye(3) if directions is None else np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    # refuse before allocating: a grid finer than the mesh can use would exhaust memory
    widest = float(np.linalg.norm(mesh.extents))
    estimate = len(dirs_in) * (widest / resolution + 1.0) ** 2
    if estimate > MAX_RAYS:
        raise ConfigError(
            "resolution",
            f"{resolution:g} m over a {widest:.3g} m object needs ~{estimate:.3g} rays "
            f"(limit {MAX_RAYS:.0e}); use a coarser grid",
        )
    return dirs_in


def _grid_layout(mesh: ObjectMesh, resolution: float, dirs_in: FloatArray
                 ) -> list[tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, float]]:
    """Per direction ``d``: the axes ``u, w`` across it, the grid lines along each, and where the
    rays start along ``d``; ray ``i * len(axis_w) + j`` of the direction is at
    ``axis_u[i] u + axis_w[j] w``."""
    v = np.asarray(mesh.vertices)
    margin = _MARGIN * float(np.max(mesh.extents)) + resolution
    out = []
    for d in dirs_in:
        u, w = _basis(d)
        pu, pw, pd = v @ u, v @ w, v @ d
        axes = []
        for p in (pu, pw):
            lo, hi = float(p.min()), float(p.max())
            # the tolerance keeps float32 (STL) extents that are exact multiples from gaining a line
            n = max(1, int(np.ceil((hi - lo) / resolution - 1e-6)))
            axes.append((lo + hi) / 2.0 + (np.arange(n, dtype=np.float64) - (n - 1) / 2.0) * resolution)
        out.append((np.asarray(d, dtype=np.float64), u, w, axes[0], axes[1], float(pd.min()) - margin))
    return out


def grid_hits(mesh: ObjectMesh, resolution: float, directions: ArrayLike | None = None) -> RayHits:
    """Every crossing of the rays of :func:`ray_grid` with the mesh, sorted along each ray.

    The same hits :func:`cast_rays` finds for those rays, by scan conversion of the triangles onto
    each direction's grid (``graspkit._raster``): watertight, so a ray through an edge or a vertex
    crosses once, and no ray is restarted beyond each hit. Distances are exact (float64) on the hit
    triangle's plane.
    """
    dirs_in = _check_grid(mesh, resolution, directions)
    n, offset = _planes(mesh)
    ray, face, t, loc, dn = grid_crossings(mesh.vertices, mesh.faces, n, offset,
                                           _grid_layout(mesh, resolution, dirs_in))
    return RayHits(loc, ray, face, t, n[face], dn)


def _embree(mesh: ObjectMesh) -> tuple[Any, FloatArray, float] | None:
    """Embree scene of the mesh in scaled coordinates (cached per mesh), or ``None`` without embreex.

    Coordinates are shifted to the box corner and scaled to a unit box so that float32, Embree's
    precision, resolves about 1e-7 of the object's size anywhere on it.
    """
    cached = _SCENES.get(mesh)
    if cached is not None:
        return cached
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError:  # pragma: no cover - embreex is a dependency; trimesh's engine still works
        return None
    lo = np.asarray(mesh.bounds[0], dtype=np.float64)
    scale = 1.0 / float(np.max(mesh.extents))
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene=scene, vertices=((mesh.vertices - lo) * scale).astype(np.float32),
                 indices=np.asarray(mesh.faces, dtype=np.int32))
    _SCENES[mesh] = (scene, lo, scale)
    return _SCENES[mesh]


def cast_rays(mesh: ObjectMesh, origins: FloatArray, dirs: FloatArray, *,
              max_hits: int = 256) -> RayHits:
    """Every intersection of the rays with the mesh (Embree multi-hit), sorted along each ray.

    Each pass asks Embree for the first hit of every live ray, then restarts those rays a hair
    (1e-6 of the object's size) beyond their hit. Ray starts are recomputed in float64 from the
    original origins, so no float32 error accumulates along a ray; hit distances are then made
    exact (float64) on the hit triangle's plane. This talks to embreex directly rather than through
    ``trimesh.ray`` whose multi-hit loop re-solves plane intersections on every pass (1.3-2.5x
    slower here, ``benchmarks/bench_contacts.py``); without embreex it falls back to trimesh's
    intersector.

    Duplicates (a ray through an edge shared by two triangles) may remain and are merged by
    :func:`pair_folds`.
    """
    origins = np.asarray(origins, dtype=np.float64)
    dirs = np.asarray(dirs, dtype=np.float64)
    if origins.shape != dirs.shape or origins.ndim != 2 or origins.shape[1] != 3:
        raise ConfigError("origins", f"origins {origins.shape} and dirs {dirs.shape} must both be (R, 3)")
    norm = np.linalg.norm(dirs, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ConfigError("dirs", "ray directions must be non-zero")
    dirs = dirs / norm
    emb = _embree(mesh)
    if emb is None:  # pragma: no cover
        loc, ray, face = mesh.trimesh.ray.intersects_location(origins, dirs, multiple_hits=True)
        ray, face = np.asarray(ray, np.int64), np.asarray(face, np.int64)
        dist = np.einsum("ij,ij->i", np.asarray(loc) - origins[ray], dirs[ray])
        order = np.lexsort((dist, ray))
        return RayHits(np.asarray(loc)[order], ray[order], face[order], dist[order])
    scene, lo, scale = emb
    o = (origins - lo) * scale
    d32 = dirs.astype(np.float32)
    # the live rays' arrays are compacted each pass (contiguous, cheaper than gathers by index)
    live, o_l, d_l, d32_l = np.arange(len(o)), o, dirs, d32
    t_l = np.zeros(len(o))
    passes = []
    for _ in range(max_hits):
        q = scene.run((o_l + t_l[:, None] * d_l).astype(np.float32), d32_l, output=1)
        prim = q["primID"]
        hit = prim >= 0
        if not hit.any():
            break
        live, o_l, d_l, d32_l = live[hit], o_l[hit], d_l[hit], d32_l[hit]
        t_hit = t_l[hit] + q["tfar"][hit]
        passes.append((live, prim[hit], t_hit))
        t_l = t_hit + _STEP
    # pass p holds hit p of each ray it lists: scatter to ray-major order instead of sorting
    counts = np.zeros(len(o), dtype=np.int64)
    for live_p, _, _ in passes:
        counts[live_p] += 1
    start = np.cumsum(counts) - counts
    h = int(counts.sum())
    ray, face, t = np.empty(h, np.int64), np.empty(h, np.int64), np.empty(h)
    for p, (live_p, face_p, t_p) in enumerate(passes):
        pos = start[live_p] + p
        ray[pos], face[pos], t[pos] = live_p, face_p, t_p
    t /= scale
    # exact distance on the triangle's plane (float64), unless the ray grazes the plane
    n, offset = _planes(mesh)
    n = n[face]
    o_r, d_r = origins[ray], dirs[ray]
    dn = np.einsum("ij,ij->i", d_r, n)
    safe = np.abs(dn) > 1e-6
    t_plane = (offset[face] - np.einsum("ij,ij->i", o_r, n)) / np.where(safe, dn, 1.0)
    t = np.where(safe, t_plane, t)
    return RayHits(o_r + t[:, None] * d_r, ray, face, t, n, dn)


def _planes(mesh: ObjectMesh) -> tuple[FloatArray, FloatArray]:
    """Outward unit face normals (F, 3) and plane offsets ``n · p`` (F,) of the mesh (cached)."""
    cached = _PLANES.get(mesh)
    if cached is None:
        n = np.asarray(mesh.trimesh.face_normals, dtype=np.float64)
        p0 = np.asarray(mesh.vertices)[np.asarray(mesh.faces)[:, 0]]
        cached = _PLANES[mesh] = (n, np.einsum("ij,ij->i", n, p0))
    return cached


def segments_cross(mesh: ObjectMesh, starts: FloatArray, dirs: FloatArray,
                   lengths: FloatArray) -> BoolArray:
    """Whether each segment ``starts + t * dirs``, ``0 < t <= lengths`` touches the surface.

    One first-hit Embree query per segment, its far distance clipped to the segment; segments
    that miss the object's bounding box are not cast.

    Args:
        mesh: the object.
        starts: (n, 3) segment starts [m].
        dirs: (n, 3) unit directions.
        lengths: (n,) segment lengths [m].
    """
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 3)
    dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    lengths = np.asarray(lengths, dtype=np.float64).reshape(-1)
    lo, hi = np.asarray(mesh.bounds[0]), np.asarray(mesh.bounds[1])
    # cull segments whose own box misses the object's box (column-wise: small-axis reductions
    # are slow in numpy)
    end = starts + lengths[:, None] * dirs
    near_mask = np.ones(len(starts), dtype=bool)
    for a in range(3):
        s, e = starts[:, a], end[:, a]
        near_mask &= (np.minimum(s, e) <= hi[a]) & (np.maximum(s, e) >= lo[a])
    near = np.flatnonzero(near_mask)
    out = np.zeros(len(starts), dtype=bool)
    emb = _embree(mesh)
    if len(near) == 0:
        return out
    if emb is None:  # pragma: no cover
        hits = cast_rays(mesh, starts[near], dirs[near])
        first = np.zeros(len(near), dtype=bool)
        ok = hits.distance <= lengths[near][hits.ray_index]
        first[hits.ray_index[ok & (hits.distance > 0)]] = True
        out[near] = first
        return out
    scene, lo_s, scale = emb
    q = scene.run(((starts[near] - lo_s) * scale).astype(np.float32), dirs[near].astype(np.float32),
                  dists=(lengths[near] * scale).astype(np.float32))
    out[near] = np.asarray(q) >= 0
    return out


def first_hits(mesh: ObjectMesh, starts: FloatArray, dirs: FloatArray,
               lengths: FloatArray) -> tuple[BoolArray, FloatArray, IntArray]:
    """The first surface crossing of each segment ``starts + t * dirs``, ``0 < t <= lengths``.

    One first-hit Embree query per segment (vectorised), its distance made exact (float64) on
    the hit triangle's plane.

    Args:
        mesh: the object.
        starts: (n, 3) segment starts [m].
        dirs: (n, 3) unit directions.
        lengths: (n,) segment lengths [m].

    Returns:
        ``hit`` (n,) bool, ``t`` (n,) distance to the hit [m] (``inf`` where none) and ``face``
        (n,) the triangle hit (-1 where none).
    """
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 3)
    dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    lengths = np.asarray(lengths, dtype=np.float64).reshape(-1)
    n = len(starts)
    t = np.full(n, np.inf)
    face = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return np.zeros(0, dtype=bool), t, face
    emb = _embree(mesh)
    if emb is None:  # pragma: no cover
        hits = cast_rays(mesh, starts, dirs)
        ok = (hits.distance > 0) & (hits.distance <= lengths[hits.ray_index])
        ray, first = np.unique(hits.ray_index[ok], return_index=True)
        t[ray], face[ray] = hits.distance[ok][first], hits.face_index[ok][first]
        return face >= 0, t, face
    scene, lo, scale = emb
    q = scene.run(((starts - lo) * scale).astype(np.float32), dirs.astype(np.float32),
                  dists=(lengths * scale).astype(np.float32), output=1)
    prim = np.asarray(q["primID"], dtype=np.int64)
    hit = prim >= 0
    face[hit] = prim[hit]
    nrm, offset = _planes(mesh)
    nf = nrm[prim[hit]]
    dn = np.einsum("ij,ij->i", dirs[hit], nf)
    rough = np.asarray(q["tfar"], dtype=np.float64)[hit] / scale
    exact = (offset[prim[hit]] - np.einsum("ij,ij->i", starts[hit], nf)) / np.where(np.abs(dn) > 1e-6, dn, 1.0)
    t[hit] = np.where(np.abs(dn) > 1e-6, exact, rough)
    return hit, t, face


def face_normals(mesh: ObjectMesh, face: IntArray) -> FloatArray:
    """Outward unit normals (n, 3) of the given triangles."""
    return np.asarray(_planes(mesh)[0][np.asarray(face, dtype=np.int64)])


#: Direction of the inside test's rays: oblique, so that they rarely run along edges or faces.
_INSIDE_DIR = np.array([0.4395064455, 0.617598629942, 0.652231566745])


def contains_points(mesh: ObjectMesh, points: FloatArray) -> BoolArray:
    """Whether each point (n, 3) is inside the closed mesh (signed crossings of one ray each).

    A ray comes from outside the object's box to the point; the point is inside when the entries
    before it outnumber the exits. Points on the surface are undefined.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lo, hi = np.asarray(mesh.bounds[0]), np.asarray(mesh.bounds[1])
    inside_box = np.flatnonzero(np.all((pts >= lo) & (pts <= hi), axis=1))
    out = np.zeros(len(pts), dtype=bool)
    if len(inside_box) == 0:
        return out
    d = _INSIDE_DIR / np.linalg.norm(_INSIDE_DIR)
    back = float(np.linalg.norm(hi - lo)) * 1.01 + 1e-6  # from outside the box for any point in it
    origins = pts[inside_box] - back * d
    dirs = np.broadcast_to(d, origins.shape)
    hits = cast_rays(mesh, origins, dirs)
    ray, t, _, _, sign, _ = _merge(mesh, hits, dirs, MERGE_TOL * float(np.max(mesh.extents)))
    before = t < back
    out[inside_box] = np.bincount(ray[before], weights=sign[before], minlength=len(origins)) > 0.5
    return out


def _merge(mesh: ObjectMesh, hits: RayHits, dirs: FloatArray, tol: float
           ) -> tuple[IntArray, FloatArray, FloatArray, FloatArray, IntArray, FloatArray]:
    """Merge hits closer than ``tol`` along a ray into one signed crossing.

    Returns per crossing: ray, distance, location, outward normal, sign (+1 entry, -1 exit) and
    ``|cos|`` of the ray with that normal (``graspkit._raster.merge_crossings``). A cluster whose
    entries and exits cancel (a ray touching an edge or vertex from outside) is dropped: it does
    not cross the surface.
    """
    r, t = hits.ray_index, hits.distance
    n_f = hits.normals if hits.normals is not None else _planes(mesh)[0][hits.face_index]
    cos = hits.cos if hits.cos is not None else np.einsum("ij,ij->i", dirs[r], n_f)
    f64 = np.float64
    return merge_crossings(np.ascontiguousarray(r, dtype=np.int64), np.ascontiguousarray(t, dtype=f64),
                           np.ascontiguousarray(hits.locations, dtype=f64), np.ascontiguousarray(n_f, dtype=f64),
                           np.ascontiguousarray(cos, dtype=f64), float(tol))


#: Crossings whose |cos| differ by less than this graze alike; the union rule then decides.
_GRAZE_TIE = 1e-3


def _resolve_grazes(ray: IntArray, sign: IntArray, cos_abs: FloatArray,
                    n_rays: int) -> tuple[BoolArray, int]:
    """Which crossings to keep so that every ray alternates entry, exit, ... and ends outside.

    Each pass fixes the first inconsistency of every ray at once (vectorised over rays): an exit
    at the start is dropped; of two consecutive crossings of the same sign the more grazing one
    is dropped (on a tie the inner one: the first of two entries and the last of two exits bound
    the solid); a trailing entry is dropped. Returns the keep mask and the number of rays touched.
    """
    keep = np.ones(len(ray), dtype=bool)
    # only the rays that do not alternate already enter the loop (a handful on a clean mesh)
    counts = np.bincount(ray, minlength=n_rays)
    start = np.cumsum(counts) - counts
    j = np.arange(len(ray)) - start[ray]
    bad_ray = np.zeros(n_rays, dtype=bool)
    bad_ray[ray[sign != 1 - 2 * (j & 1)]] = True
    bad_ray |= counts % 2 == 1
    if not bad_ray.any():
        return keep, 0
    sub = np.flatnonzero(bad_ray[ray])
    _, ray_sub = np.unique(ray[sub], return_inverse=True)
    keep_sub, touched_n = _resolve_grazes_loop(ray_sub.astype(np.int64), sign[sub], cos_abs[sub],
                                               int(ray_sub.max()) + 1)
    keep[sub] = keep_sub
    return keep, touched_n


def _resolve_grazes_loop(ray: IntArray, sign: IntArray, cos_abs: FloatArray,
                         n_rays: int) -> tuple[BoolArray, int]:
    keep = np.ones(len(ray), dtype=bool)
    touched = np.zeros(n_rays, dtype=bool)
    while True:
        idx = np.flatnonzero(keep)
        r, sg = ray[idx], sign[idx]
        counts = np.bincount(r, minlength=n_rays)
        start = np.cumsum(counts) - counts
        j = np.arange(len(idx)) - start[r]
        bad = np.flatnonzero(sg != 1 - 2 * (j & 1))
        if len(bad):
            _, first = np.unique(r[bad], return_index=True)
            k = bad[first]  # first inconsistent crossing of each ray (same sign as the one before)
            prev = np.maximum(k - 1, 0)
            ck, cp = cos_abs[idx[k]], cos_abs[idx[prev]]
            tie = np.abs(ck - cp) <= _GRAZE_TIE
            drop_prev = np.where(tie, sg[k] < 0, cp < ck) & (j[k] > 0)
            drop = np.where(drop_prev, prev, k)
        else:
            odd = np.flatnonzero(counts % 2 == 1)
            if len(odd) == 0:
                return keep, int(np.count_nonzero(touched))
            drop = start[odd] + counts[odd] - 1  # the trailing entry of each odd ray
        keep[idx[drop]] = False
        touched[r[drop]] = True


def pair_folds(mesh: ObjectMesh, hits: RayHits, dirs: FloatArray, *, resolution: float,
               directions: FloatArray | None = None, min_width: float = 0.0,
               max_width: float = np.inf, merge_tol: float | None = None) -> ContactPairs:
    """Pair the folds along each ray: entry k with every exit m >= k (vectorised over rays).

    Args:
        mesh: the object the hits are on (for the face normals).
        hits: output of :func:`cast_rays` for the rays ``dirs``.
        dirs: (R, 3) ray directions.
        resolution: the grid spacing used [m] (recorded in the result).
        directions: (d, 3) distinct directions used (recorded in the result).
        min_width: shortest pair kept [m].
        max_width: longest pair kept [m].
        merge_tol: hits closer than this along one ray are one crossing [m]; by default
            ``MERGE_TOL`` times the object's size.

    Returns:
        The pairs, ordered by ray, then entry fold, then exit fold.
    """
    dirs = np.asarray(dirs, dtype=np.float64)
    n_rays = len(dirs)
    tol = MERGE_TOL * float(np.max(mesh.extents)) if merge_tol is None else float(merge_tol)
    ray, t, loc, nrm, sign, cos_abs = _merge(mesh, hits, dirs, tol)
    rays_hit = int(np.count_nonzero(np.bincount(ray, minlength=n_rays)))
    keep, grazing = _resolve_grazes(ray, sign, cos_abs, n_rays)
    points, normals, width, ray_index, folds, total, crossed = pair_crossings(
        np.ascontiguousarray(ray), np.ascontiguousarray(t, dtype=np.float64),
        np.ascontiguousarray(loc, dtype=np.float64), np.ascontiguousarray(nrm, dtype=np.float64),
        np.ascontiguousarray(keep), n_rays, float(min_width), float(max_width))
    dropped = rays_hit - int(crossed)
    stats = ContactStats(rays=n_rays, rays_hit=rays_hit, odd_rays_dropped=dropped,
                         pairs_total=int(total), pairs_kept=int(len(width)), grazing_rays=grazing,
                         crossings_dropped=int(len(keep) - np.count_nonzero(keep)))
    used = np.eye(3) if directions is None else np.asarray(directions, dtype=np.float64)
    return ContactPairs(
        points=readonly(points, copy=False),
        normals=readonly(normals, copy=False),
        width=readonly(width, copy=False),
        ray_index=readonly(ray_index, copy=False),
        folds=readonly(folds, copy=False),
        directions=readonly(used.copy(), copy=False),
        resolution=float(resolution),
        stats=stats,
    )


def generate_contacts(mesh: ObjectMesh, resolution: float = 0.015, *,
                      directions: ArrayLike | None = None, n_directions: int = 0,
                      min_width: float = 0.0, max_width: float = np.inf) -> ContactPairs:
    """Opposite contact pairs of ``mesh`` from a ray grid of spacing ``resolution`` [m].

    Args:
        mesh: a closed object mesh.
        resolution: grid spacing [m] (the paper uses 15 mm).
        directions: (k, 3) extra ray directions beside the three bounding-box axes.
        n_directions: extra directions spread over the sphere.
        min_width: shortest pair kept [m].
        max_width: longest pair kept [m] (e.g. the gripper's maximum aperture).

    Returns:
        The pairs, in the object frame, with their counts in ``stats``.
    """
    if min_width < 0 or not max_width >= min_width:
        raise ConfigError("max_width", f"need 0 <= min_width <= max_width, got {min_width}, {max_width}")
    used = ray_directions(directions, n_directions)
    hits = grid_hits(mesh, resolution, used)
    per_direction = [len(x[3]) * len(x[4]) for x in _grid_layout(mesh, resolution, used)]
    dirs = np.repeat(used, per_direction, axis=0)  # the rays' directions, as ray_grid's
    return pair_folds(mesh, hits, dirs, resolution=resolution, directions=used,
                      min_width=min_width, max_width=max_width)


__all__ = ["ContactPairs", "ContactStats", "RayHits", "cast_rays", "contains_points", "face_normals",
           "first_hits", "generate_contacts", "grid_hits", "pair_folds", "ray_directions", "ray_grid",
           "segments_cross"]
