"""Object meshes: load, repair and describe the solids that grasps are planned on.

Fold pairing (:mod:`graspkit.contacts`) needs one closed, outward-wound surface. Meshes as users
have them (several overlapping shells, open seams, inverted or self-intersecting shells, duplicate
faces) are turned into that solid by :func:`graspkit.repair.repair_solid` (``repair="auto"``, the
default), which reports what it changed; ``repair="off"`` refuses any mesh that needs a repair,
with a :class:`~graspkit.errors.MeshError` that says what is wrong. The result,
:class:`ObjectMesh`, is immutable; its :attr:`~ObjectMesh.sha256` identifies the object (the input
geometry and, when it needed repairs, the repair mode) and is what grasp databases are keyed on.

This module and the contact/candidate modules are the only ones that talk to trimesh.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np
import trimesh
from numpy.typing import ArrayLike

from graspkit.assets import list_objects, object_mesh
from graspkit.errors import ConfigError, MeshError, MeshScaleError
from graspkit.repair import REPAIR_MODES, Repair, repair_revision, repair_solid
from graspkit.typed import FloatArray, IntArray, readonly

#: Largest plausible object extent [m]; anything bigger was most likely given in millimetres.
MAX_EXTENT = 2.0
#: Smallest plausible object extent [m]; anything smaller was most likely scaled twice.
MIN_EXTENT = 1e-3
#: Vertices are rounded to this grid [m] before hashing, so float32 (STL) and float64 copies of
#: the same geometry hash alike.
HASH_DECIMALS = 6



@dataclass(frozen=True, eq=False)
class ObjectMesh:
    """The closed, outward-wound surface of a graspable solid, in the object's own frame.

    Attributes:
        name: short name (bundled object name or file stem).
        path: file it was loaded from, or ``None``.
        vertices: (V, 3) float vertex positions [m], read-only.
        faces: (F, 3) int vertex indices, counter-clockwise seen from outside, read-only.
        center_of_mass: (3,) centre of mass of the solid (uniform density) [m].
        rho: characteristic length, the largest distance from the centre of mass to the surface [m]
            (the torque scale of the quality metrics).
        volume: enclosed volume [m³].
        bounds: (2, 3) axis-aligned bounding box, min and max corner [m].
        extents: (3,) bounding box size [m].
        sha256: identity of the object: the hex digest of the canonical input geometry (see
            :func:`geometry_sha256`), mixed with the repair mode when the input needed repairs
            (so it does not depend on how a geometry engine triangulates the repaired solid).
        repairs: what :func:`graspkit.repair.repair_solid` changed to make the solid (empty for a
            clean mesh).
        nominal_mass: the object's real mass [kg] when known (a bundled object's ``object.json``:
            a hollow print weighs far less than the solid at any plausible density), else ``None``.
    """

    name: str
    path: Path | None
    vertices: FloatArray = field(repr=False)
    faces: IntArray = field(repr=False)
    center_of_mass: FloatArray = field(repr=False)
    rho: float
    volume: float
    bounds: FloatArray = field(repr=False)
    extents: FloatArray
    sha256: str
    nominal_mass: float | None = None
    repairs: tuple[Repair, ...] = ()

    def __post_init__(self) -> None:
        v, f = np.shape(self.vertices), np.shape(self.faces)
        if len(v) != 2 or v[1] != 3 or len(f) != 2 or f[1] != 3:
            raise ConfigError("ObjectMesh", f"vertices must be (V, 3) and faces (F, 3), got {v} and {f}")
        if len(self.faces) and (np.min(self.faces) < 0 or np.max(self.faces) >= v[0]):
            raise ConfigError("ObjectMesh.faces", f"indices must lie in [0, {v[0]})")

    @cached_property
    def trimesh(self) -> trimesh.Trimesh:
        """The geometry as a ``trimesh.Trimesh`` (cached; its ``.ray`` is the Embree intersector)."""
        return trimesh.Trimesh(vertices=np.array(self.vertices), faces=np.array(self.faces),
                               process=False, validate=False)

    def mass(self, density: float | None = None) -> float:
        """Mass [kg]: the nominal mass when known and no ``density`` is given, else the solid's
        mass at uniform ``density`` [kg/m³] (default 1000)."""
        if density is None:
            if self.nominal_mass is not None:
                return float(self.nominal_mass)
            density = 1000.0
        if not density > 0:
            raise ConfigError("density", f"must be positive, got {density}")
        return float(self.volume * density)

    @property
    def n_faces(self) -> int:
        """Number of triangles."""
        return int(len(self.faces))


def geometry_sha256(vertices: FloatArray, faces: IntArray) -> str:
    """SHA-256 of a canonical form of the geometry.

    Vertices are rounded to :data:`HASH_DECIMALS` decimals and merged, sorted lexicographically; each
    face is rotated to start at its smallest index (keeping its winding) and the faces are sorted.
    The same surface therefore hashes alike whatever the file format, vertex order or face order.
    """
    v = np.round(np.asarray(vertices, dtype=np.float64), HASH_DECIMALS) + 0.0  # +0.0 folds -0.0
    uniq, inverse = np.unique(v, axis=0, return_inverse=True)  # sorted lexicographically
    f = inverse.reshape(-1)[np.asarray(faces, dtype=np.int64)]
    shift = np.argmin(f, axis=1)
    rows = np.arange(len(f))[:, None]
    f = f[rows, (shift[:, None] + np.arange(3)) % 3]
    f = f[np.lexsort(f.T[::-1])]
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(uniq, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(f, dtype="<i8").tobytes())
    return h.hexdigest()


RepairMode = str | bool


def _repair_mode(repair: RepairMode) -> str:
    if isinstance(repair, bool):  # the older boolean form
        return "auto" if repair else "off"
    if repair not in REPAIR_MODES:
        raise ConfigError("repair", f"expected one of {REPAIR_MODES}, got {repair!r}")
    return repair


def mesh_from_trimesh(mesh: trimesh.Trimesh, name: str = "mesh", *, path: Path | None = None,
                      repair: RepairMode = "auto") -> ObjectMesh:
    """Make the solid a ``trimesh.Trimesh`` describes and wrap it into an :class:`ObjectMesh`.

    Args:
        mesh: the triangle mesh [m]; not modified.
        name: short name of the object.
        path: file it came from (for error messages and provenance).
        repair: ``"auto"`` (unite shells, close holes, fix winding and orientation, drop degenerate
            and duplicate faces, remove self-intersections; reported in ``repairs``) or ``"off"``
            (refuse a mesh that needs any of that); ``True``/``False`` mean ``"auto"``/``"off"``.

    Raises:
        MeshError: no faces, non-finite vertices, a defect ``repair="off"`` refuses, or a mesh
            beyond repair (the message names the shell and what is wrong).
        MeshScaleError: the size suggests the wrong unit (names the ``scale`` to use).
    """
    mode = _repair_mode(repair)
    where = str(path) if path is not None else name
    solid, repairs = repair_solid(mesh, mode, where=where)
    _check_units(solid.extents, where)
    identity = geometry_sha256(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces))
    if repairs:
        revision = repair_revision(repairs)
        identity = hashlib.sha256(f"{identity}|repair={mode}|revision={revision}".encode()).hexdigest()
    return _wrap(solid, name, path, identity, repairs)


class _HasAperture(Protocol):
    max_aperture: float


class ScaleSuggestion(NamedTuple):
    """What :func:`suggest_scale` makes of an object's size.

    Attributes:
        scale: factor to apply to the coordinates as loaded (1.0: the size is plausible, or no
            unit makes it so).
        unit: what the factor means: the file's likely unit (``"centimetres"``) when the object
            is too large, ``"10 times larger"`` when it is too small (a unit applied twice or the
            wrong scale given).
        plausible: whether the object is plausible (for the gripper, when one is given) after
            ``scale``.
        alternatives: other ``(unit, scale)`` readings that are plausible too, most likely first.
        reason: why the size as loaded is implausible ("" when it is plausible).
    """

    scale: float
    unit: str
    plausible: bool
    alternatives: tuple[tuple[str, float], ...]
    reason: str


#: Readings of a size that is too large, most common first: CAD files are mostly millimetres.
_SHRINK = (("millimetres", 1e-3), ("centimetres", 1e-2), ("inches", 0.0254))
#: Readings of a size that is too small (a unit applied twice or the wrong one).
_GROW = (("10 times larger", 10.0), ("1000 times larger", 1e3), ("100 times larger", 1e2),
         ("25.4 times larger", 25.4))  # fmt: skip
#: Largest extent [m] below which no object is plausible for grasping, with or without a gripper.
MIN_GRASPABLE = 0.02


def _implausible(extents: FloatArray, gripper: _HasAperture | None) -> str:
    """Why an object of these extents [m] is implausible (empty: it is plausible)."""
    size, side = float(np.max(extents)), float(np.min(extents))
    if size > MAX_EXTENT:
        return f"{size:.4g} m across, larger than any object graspkit plans for ({MAX_EXTENT} m)"
    if size < MIN_GRASPABLE:
        return f"{size:.4g} m across, smaller than any graspable object ({MIN_GRASPABLE} m)"
    if gripper is not None and side > gripper.max_aperture:
        return (f"{side:.4g} m on its smallest side, wider than the gripper's {gripper.max_aperture:.4g} m "
                "aperture: no grasp fits")
    return ""


def suggest_scale(extents: ArrayLike, gripper: _HasAperture | None = None) -> ScaleSuggestion:
    """The scale that makes an object of ``extents`` [m, as loaded] plausible, and its unit.

    Plausible: at most :data:`MAX_EXTENT` and at least :data:`MIN_GRASPABLE` across and, with a
    ``gripper`` (anything with ``max_aperture`` [m], e.g. :class:`graspkit.gripper.Gripper`), a
    smallest side that fits between its fingers. A size that is not is read in the usual wrong
    units in turn (millimetres, centimetres, inches for a large one; a unit applied twice for a
    small one), and the first plausible reading is the suggestion: a 112-unit mug is 0.112 m in
    centimetres, not an 11 mm mug in millimetres.
    """
    ext = np.asarray(extents, dtype=float).reshape(3)
    reason = _implausible(ext, gripper)
    if not reason:
        return ScaleSuggestion(1.0, "metres", True, (), "")
    size = float(np.max(ext))
    if MIN_GRASPABLE <= size <= MAX_EXTENT:
        # a size objects really have, only too wide for these fingers: not a unit problem
        return ScaleSuggestion(1.0, "metres", False, (), reason)
    readings = _SHRINK if size > MAX_EXTENT else _GROW
    fits = [(unit, f) for unit, f in readings if not _implausible(ext * f, gripper)]
    if not fits:
        return ScaleSuggestion(1.0, "metres", False, (), reason)
    (unit, factor), *rest = fits
    return ScaleSuggestion(factor, unit, True, tuple(rest), reason)


def _check_units(extents: FloatArray, where: str) -> None:
    size = float(np.max(extents))
    if MIN_EXTENT <= size <= MAX_EXTENT:
        return
    hint = suggest_scale(extents)
    if hint.plausible and hint.scale != 1.0:
        others = "".join(f"; or {u}: scale={f:g}" for u, f in hint.alternatives[:2])
        looks = hint.unit if hint.scale < 1.0 else f"it should be {hint.unit}"
        advice = f"that looks like {looks}: pass scale={hint.scale:g} (--scale {hint.scale:g}){others}"
    else:
        advice = "check the file's unit and pass scale=... (--scale)"
    raise MeshScaleError(where, size, hint.scale, f"the object is {size:.4g} m across; {advice}")


def repaired_mesh(vertices: FloatArray, faces: IntArray, name: str, sha256: str,
                  repairs: tuple[Repair, ...]) -> ObjectMesh:
    """An :class:`ObjectMesh` of a solid that was already repaired (a database's stored copy),
    with the identity of the input it was repaired from; no repair runs again."""
    return _wrap(trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces, np.int64), process=False),
                 name, None, sha256, repairs)


def _wrap(m: trimesh.Trimesh, name: str, path: Path | None, sha256: str,
          repairs: tuple[Repair, ...] = ()) -> ObjectMesh:
    vertices = np.asarray(m.vertices, dtype=np.float64)
    faces = np.asarray(m.faces, dtype=np.int64)
    com = np.asarray(m.center_mass, dtype=np.float64)
    # distance to a point is convex, so its maximum over each triangle is at a vertex
    rho = float(np.max(np.linalg.norm(vertices - com, axis=1)))
    return ObjectMesh(
        name=name, path=path, vertices=readonly(vertices), faces=readonly(faces),
        center_of_mass=readonly(com), rho=rho, volume=float(m.volume),
        bounds=readonly(m.bounds), extents=readonly(m.extents),
        sha256=sha256, repairs=repairs,
    )


def load_mesh(path_or_name: str | Path, scale: float = 1.0, *, repair: RepairMode = "auto") -> ObjectMesh:
    """Load a bundled object (``"tracked_crawler"``) or a mesh file (STL, OBJ, PLY, ...) in metres.

    Args:
        path_or_name: short name of a bundled object (see :func:`graspkit.assets.list_objects`)
            or the path of a mesh file.
        scale: factor applied to the file's coordinates (``0.001`` for a file in millimetres).
        repair: ``"auto"`` makes the solid the mesh describes and reports what it changed;
            ``"off"`` refuses a mesh that needs a repair (see :func:`mesh_from_trimesh`).

    Returns:
        The validated, immutable mesh. Loads are cached, so loading twice costs nothing.

    Raises:
        AssetNotFound: neither a bundled name nor an existing file (lists the bundled names).
        MeshError: the file cannot be read or its geometry is unusable (see
            :func:`mesh_from_trimesh`).
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ConfigError("scale", f"must be a positive finite factor, got {scale}")
    path = object_mesh(path_or_name)
    name = str(path_or_name) if str(path_or_name) in list_objects() else path.stem
    stat = path.stat()
    return _load_cached(path, stat.st_mtime_ns, stat.st_size, float(scale), _repair_mode(repair), name)


@lru_cache(maxsize=32)
def _load_cached(path: Path, _mtime: int, _size: int, scale: float, repair: str,
                 name: str) -> ObjectMesh:
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types; wrap them with the file's name
        raise MeshError(path, f"cannot read the mesh file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(path, f"the file holds no triangle mesh (got {type(loaded).__name__})")
    if scale != 1.0:
        loaded.apply_scale(scale)
    mesh = mesh_from_trimesh(loaded, name, path=path, repair=repair)
    # a bundled object's real mass; a scaled copy is another object, so it keeps none
    info = path.parent / "object.json"
    if scale == 1.0 and info.is_file() and path.stem == path.parent.name:
        mesh = replace(mesh, nominal_mass=_nominal_mass(info))
    return mesh


def _nominal_mass(info: Path) -> float:
    try:
        mass = float(json.loads(info.read_text())["mass"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise MeshError(info, f"expected a JSON object with a numeric 'mass' [kg] ({exc})") from None
    if not (np.isfinite(mass) and mass > 0):
        raise MeshError(info, f"'mass' must be a positive number of kilograms, got {mass}")
    return mass


def even_surface_samples(mesh: trimesh.Trimesh, count: int, seed: int = 0) -> tuple[FloatArray, IntArray]:
    """Up to ``count`` points spread evenly over a mesh's surface, and their face indices.

    trimesh's ``sample_surface_even`` rejects points closer than a radius it derives from the
    area, so it returns fewer than asked (about 80 % on the crawlers) and logs a warning on every
    call, which lands in every user's terminal during a tracked episode. The shortfall is part of
    the method (the models and the visibility scores were measured with it), so it is kept and
    the warning is not printed.
    """
    import logging

    if count < 1:
        raise ConfigError("count", f"must be >= 1, got {count}")
    log = logging.getLogger("trimesh")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        points, faces = trimesh.sample.sample_surface_even(mesh, int(count), seed=seed)
    finally:
        log.setLevel(level)
    return np.asarray(points, dtype=float), np.asarray(faces, dtype=np.int64)


__all__ = ["HASH_DECIMALS", "MAX_EXTENT", "MIN_GRASPABLE", "ObjectMesh", "ScaleSuggestion", "even_surface_samples",
           "geometry_sha256", "load_mesh", "mesh_from_trimesh", "repaired_mesh", "suggest_scale"]
