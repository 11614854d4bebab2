"""``GraspDatabase``: the contacts, candidates and quality of one object, saved once, loaded fast.

The paper stores the untransformed contact points in a binary file so that a later mission with
the same object never repeats the ray tracing (§4.1). A database holds everything in the object
frame: the contact pairs, the gripper poses built on them (``T_object_tcp``) and the quality of
each pose. :meth:`GraspDatabase.transformed` moves them into any frame in one vectorised step.

Internally a database is its metadata plus a dict of read-only columns (the file's sections, see
:mod:`graspkit.database.format`); the ``pairs``, ``candidates`` and ``quality`` objects are made
from the columns the first time they are asked for, so loading a memory-mapped file costs only
its checksums.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from graspkit.database import format as fmt
from graspkit.database.build import DEFAULT_RESOLUTION, PipelineResult, build_params, run_pipeline
from graspkit.database.columns import (
    candidates_from_columns,
    columns_from_results,
    pairs_from_columns,
    quality_from_columns,
)
from graspkit.errors import ConfigError, CorruptDatabase, MeshMismatch, UnknownNameError
from graspkit.transforms import check_transform
from graspkit.typed import BoolArray, FloatArray, IntArray, Transform, readonly

if TYPE_CHECKING:
    from graspkit.candidates import GraspCandidates
    from graspkit.contacts import ContactPairs
    from graspkit.gripper import Gripper
    from graspkit.mesh import ObjectMesh
    from graspkit.quality import GraspQuality, QualityConfig

#: Quality columns :meth:`GraspDatabase.top` can rank by (all "higher is better").
METRICS = ("ferrari_canny", "task", "volume")
#: Metadata keys that change from one build of the same content to the next.
VOLATILE_META_KEYS = frozenset({"created", "build_seconds"})


@dataclass(frozen=True, kw_only=True)
class TransformedGrasps:
    """Grasp candidates expressed in another frame (result of :meth:`GraspDatabase.transformed`).

    Attributes:
        T_frame_tcp: (N, 4, 4) TCP poses in the new frame.
        points: (N, 2, 3) contact points in the new frame [m].
        normals: (N, 2, 3) outward contact normals in the new frame (unit).
        width: (N,) grasp widths [m] (frame independent).
        index: (N,) row of each grasp in the database it came from.
    """

    T_frame_tcp: Transform
    points: FloatArray
    normals: FloatArray
    width: FloatArray
    index: IntArray



class GraspDatabase:
    """The grasp database of one object: contact pairs, candidates and their quality.

    Make one with :meth:`build` (runs the pipeline), :meth:`load` (memory-maps a ``.gkdb`` file)
    or :func:`graspkit.database.cached` (loads when a matching database exists, builds otherwise).

    Attributes:
        meta: metadata dict (see ``docs/db_format.md``): versions, mesh sha256 and file, units,
            resolution, ray directions, gripper, quality model (μ, cone edges, soft-finger μ_s,
            torque scale ρ), object centre of mass, ρ and mass, counts, stage statistics.
        columns: name -> read-only array, the file's sections (``"candidates/T_object_tcp"``, ...).
        path: the file this database was loaded from, or ``None``.
    """

    def __init__(self, meta: Mapping[str, Any], columns: Mapping[str, np.ndarray], *, path: str | Path | None = None) -> None:
        """A database from its metadata and columns (prefer :meth:`build`, :meth:`load`).

        Args:
            meta: metadata; needs ``mesh_sha256`` and ``counts`` matching the columns.
            columns: every column of :data:`graspkit.database.format.SCHEMA`; read-only arrays
                of the schema dtype are kept as they are (no copy), others are copied.
            path: the file the columns are views of, if any.

        Raises:
            ConfigError: a column is missing or has the wrong shape or dtype.
            CorruptDatabase: counts or indices disagree with the columns.
        """
        self.path = None if path is None else Path(path)
        self._mesh: ObjectMesh | None = None
        where = str(path) if path is not None else "<memory>"
        self.meta: dict[str, Any] = copy.deepcopy(dict(meta))
        # schema dtypes in memory too, so a built and a loaded database are byte-identical
        self.columns: dict[str, np.ndarray] = {
            name: a if not a.flags.writeable else readonly(a.copy(), copy=False)
            for name, a in fmt.prepare_columns(columns).items()
        }
        _check_consistency(self.meta, self.columns, where)

    # --- construction -----------------------------------------------------------------------

    @classmethod
    def from_results(
        cls,
        mesh: ObjectMesh,
        pairs: ContactPairs,
        candidates: GraspCandidates,
        quality: GraspQuality,
        meta: Mapping[str, Any],
    ) -> GraspDatabase:
        """A database from pipeline results (object frame) and metadata; counts are filled in."""
        columns = columns_from_results(mesh, pairs, candidates, quality)
        meta = dict(meta)
        meta["counts"] = _counts(columns)
        db = cls(meta, columns)
        db.__dict__.update(pairs=pairs, candidates=candidates, quality=quality)  # reuse, no rebuild
        db._mesh = mesh
        return db

    @classmethod
    def build(
        cls,
        mesh: ObjectMesh,
        gripper: Gripper,
        resolution: float = DEFAULT_RESOLUTION,
        *,
        mu: float = 0.5,
        edges: int = 8,
        soft_mu: float | None = None,
        n_roll: int = 8,
        directions: FloatArray | int | None = None,
        progress: bool = False,
    ) -> GraspDatabase:
        """Run contacts → candidates → quality on ``mesh`` for ``gripper`` (see ``build.py``).

        Args:
            mesh: the object.
            gripper: the gripper whose candidates are generated and scored.
            resolution: ray grid spacing [m].
            mu: Coulomb friction coefficient of the finger pads.
            edges: friction-cone edges of the linearised cone.
            soft_mu: torsional friction [m] of the soft-finger model; default ``(2/3) a mu`` with
                ``a = build.DEFAULT_PAD_RADIUS``; ``0`` scores hard point contacts (never force
                closure with two fingers).
            n_roll: gripper poses per contact pair, turned about the closing line.
            directions: extra ray directions, ``(d, 3)`` unit vectors or a count spread over the
                sphere; ``None`` for the three box axes only.
            progress: report each stage on stderr (a bar on a terminal, a few plain lines in a
                log; :mod:`graspkit.progress`).
        """
        params = build_params(
            gripper, resolution, mu=mu, edges=edges, soft_mu=soft_mu, n_roll=n_roll, directions=directions
        )
        return build_database(mesh, gripper, params, progress=progress)

    @classmethod
    def load(cls, path: str | Path, *, mesh: ObjectMesh | None = None, verify: bool = True) -> GraspDatabase:
        """Memory-map a database file; its arrays are read-only views of the file.

        Args:
            path: the ``.gkdb`` file.
            mesh: if given, the database must have been built for this geometry.
            verify: check the section checksums (header, metadata and table always are).

        Raises:
            DatabaseError: the specific subclass for bad magic, truncation, checksum mismatch,
                unsupported version, inconsistent structure or (``mesh`` given) another mesh.
        """
        meta, columns = fmt.read_file(path, verify=verify)
        db = cls(meta, columns, path=path)
        if mesh is not None:
            db.check_mesh(mesh)
            db._mesh = mesh
        return db

    @classmethod
    def from_bytes(cls, data: fmt.Buffer, *, where: str = "<bytes>") -> GraspDatabase:
        """A database from the bytes of a file (views of ``data``, no copy)."""
        meta, columns = fmt.decode(data, where)
        return cls(meta, columns, path=None if where == "<bytes>" else where)

    def save(self, path: str | Path) -> Path:
        """Write the database atomically (temp file, fsync, rename, fsync dir); returns the path."""
        fmt.write_file(path, self.meta, self.columns)
        return Path(path)

    def to_bytes(self) -> bytes:
        """The file's bytes."""
        return fmt.to_bytes(self.meta, self.columns)

    # --- identity ---------------------------------------------------------------------------

    @property
    def mesh_sha256(self) -> str:
        """sha256 of the geometry this database was built for."""
        return str(self.meta["mesh_sha256"])

    def check_mesh(self, mesh: ObjectMesh) -> None:
        """Raise :class:`MeshMismatch` unless ``mesh`` has the geometry this database was built for."""
        if mesh.sha256 != self.mesh_sha256:
            where = str(self.path) if self.path else "<memory>"
            raise MeshMismatch(
                where, f"built for mesh sha256 {self.mesh_sha256} ({self.meta.get('mesh_file')}), "
                f"given mesh {mesh.name!r} has sha256 {mesh.sha256}",
            )  # fmt: skip

    def mesh(self) -> ObjectMesh:
        """The object mesh: the one given to ``build``/``load``, else the bundled object of the same
        name if its geometry matches, else the geometry stored in the file (``path`` ``None``)."""
        if self._mesh is not None:
            return self._mesh
        from graspkit.errors import AssetNotFound, MeshError
        from graspkit.mesh import load_mesh, mesh_from_trimesh

        name = str(self.meta.get("mesh_name") or "mesh")
        try:
            bundled = load_mesh(name)
            if bundled.sha256 == self.mesh_sha256:
                self._mesh = bundled
                return bundled
        except (AssetNotFound, MeshError):
            pass
        import trimesh

        from graspkit.mesh import geometry_sha256, repaired_mesh
        from graspkit.repair import Repair

        vertices, faces = np.array(self.columns["mesh/vertices"]), np.array(self.columns["mesh/faces"])
        repairs = tuple(Repair(**r) for r in self.meta.get("repairs") or ())
        if repairs:
            # the stored triangles are the repaired solid: check them against its own hash, then
            # give the mesh the identity of the input it was repaired from
            where = str(self.path) if self.path else "<memory>"
            solid = geometry_sha256(vertices, faces)
            if solid != self.meta.get("solid_sha256"):
                raise MeshMismatch(where, f"stored solid has sha256 {solid}, metadata says "
                                   f"{self.meta.get('solid_sha256')}")
            mesh = repaired_mesh(vertices, faces, name, self.mesh_sha256, repairs)
        else:
            mesh = mesh_from_trimesh(trimesh.Trimesh(vertices, faces, process=False), name, repair="off")
        self.check_mesh(mesh)
        self._mesh = mesh
        return mesh

    @property
    def quality_config(self) -> QualityConfig:
        """The contact model the quality columns were computed with."""
        from graspkit.quality import QualityConfig

        model: Any = self.meta.get("quality_model")
        try:
            return QualityConfig(mu=float(model["mu"]), edges=int(model["edges"]), soft_mu=float(model["soft_mu"]))
        except (KeyError, TypeError, ValueError) as exc:
            where = str(self.path) if self.path else "<memory>"
            raise CorruptDatabase(where, f"metadata 'quality_model' {model!r} lacks mu/edges/soft_mu") from exc

    def content_hash(self) -> str:
        """sha256 over the metadata (minus creation time and timings) and every column's bytes.

        Two builds with the same inputs give the same hash (the build is deterministic).
        """
        import hashlib
        import json

        h = hashlib.sha256()
        stable = {k: v for k, v in self.meta.items() if k not in VOLATILE_META_KEYS}
        h.update(json.dumps(stable, sort_keys=True, separators=(",", ":")).encode())
        for name in fmt.SCHEMA:
            a = np.ascontiguousarray(self.columns[name])
            h.update(name.encode())
            h.update(a.data.cast("B") if a.nbytes else b"")
        return h.hexdigest()

    def __len__(self) -> int:
        return len(self.columns["candidates/width"])

    def __repr__(self) -> str:
        return (
            f"GraspDatabase({self.meta.get('mesh_name', '?')!r}, pairs={self.n_pairs}, "
            f"candidates={len(self)}, force_closure={int(np.count_nonzero(self.force_closure))})"
        )

    # --- columns as numpy -------------------------------------------------------------------

    @property
    def n_pairs(self) -> int:
        """Number of contact pairs."""
        return len(self.columns["pairs/width"])

    @property
    def T_object_tcp(self) -> Transform:
        """(N, 4, 4) candidate TCP poses in the object frame."""
        return self.columns["candidates/T_object_tcp"]

    @property
    def force_closure(self) -> BoolArray:
        """(N,) whether each candidate is in force closure."""
        return self.columns["quality/force_closure"]

    def metric(self, name: str) -> FloatArray:
        """(N,) quality column ``ferrari_canny``, ``task`` or ``volume``."""
        if name not in METRICS:
            raise UnknownNameError("metric", name, METRICS)
        return self.columns[f"quality/{name}"]

    # --- domain objects (made on first use) -------------------------------------------------

    @cached_property
    def pairs(self) -> ContactPairs:
        """The contact pairs (object frame, outward normals)."""
        return pairs_from_columns(self.meta, self.columns)

    @cached_property
    def candidates(self) -> GraspCandidates:
        """The gripper candidates (object frame)."""
        return candidates_from_columns(self.meta, self.columns)

    @cached_property
    def quality(self) -> GraspQuality:
        """The quality of each candidate with this database's quality model."""
        return quality_from_columns(self.meta, self.columns)

    # --- queries ----------------------------------------------------------------------------

    def ranking(self, metric: str = "ferrari_canny") -> IntArray:
        """Candidate rows best first: force closure first, then ``metric`` descending (NaN last),
        then row order (a stable, deterministic tie-break; the order of ``quality.rank_grasps``)."""
        values = self.metric(metric)
        # two stable passes: by metric (numpy sorts NaN last), then by the force-closure class
        by_value = np.argsort(-values, kind="stable")
        return by_value[np.argsort(~self.force_closure[by_value], kind="stable")]

    def top_index(self, k: int, metric: str = "ferrari_canny") -> IntArray:
        """The rows of the ``k`` best candidates, best first (``ranking(metric)[:k]``, faster).

        For ``k`` much smaller than the database only the force-closure candidates above the
        k-th value are sorted (a partition, then a sort of about ``k`` rows).
        """
        if k < 0:
            raise ConfigError("k", f"must be >= 0, got {k}")
        values = self.metric(metric)
        rows = np.flatnonzero(self.force_closure & ~np.isnan(values))
        if k == 0 or 8 * k > len(self) or len(rows) < k:
            return self.ranking(metric)[:k]
        negated = -values[rows]
        kth = np.partition(negated, k - 1)[k - 1]
        chosen = rows[negated <= kth]  # every tie of the k-th value, so the row tie-break holds
        return chosen[np.lexsort((chosen, -values[chosen]))][:k]

    def top(self, k: int, metric: str = "ferrari_canny") -> GraspDatabase:
        """The ``k`` best candidates (see :meth:`ranking`), best first, as a smaller database."""
        return self.subset(self.top_index(k, metric))

    def filter(
        self,
        *,
        force_closure: bool | None = None,
        min_ferrari_canny: float | None = None,
        min_task: float | None = None,
        min_volume: float | None = None,
        width: tuple[float, float] | None = None,
        mask: BoolArray | None = None,
    ) -> GraspDatabase:
        """The candidates that pass every given condition, in their original order.

        Args:
            force_closure: keep only those with (``True``) or without (``False``) force closure.
            min_ferrari_canny: keep ε >= this.
            min_task: keep task metric >= this.
            min_volume: keep wrench-space volume >= this.
            width: ``(lo, hi)`` grasp width range [m], inclusive.
            mask: (N,) bool, an extra condition of the caller's.
        """
        keep = np.ones(len(self), dtype=bool)
        if force_closure is not None:
            keep &= self.force_closure == bool(force_closure)
        for name, bound in (("ferrari_canny", min_ferrari_canny), ("task", min_task), ("volume", min_volume)):
            if bound is not None:
                keep &= self.metric(name) >= bound
        if width is not None:
            lo, hi = width
            w = self.columns["candidates/width"]
            keep &= (w >= lo) & (w <= hi)
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != (len(self),) or mask.dtype != bool:
                raise ConfigError("mask", f"expected ({len(self)},) bool, got {mask.shape} {mask.dtype}")
            keep &= mask
        return self.subset(np.flatnonzero(keep))

    def subset(self, index: IntArray) -> GraspDatabase:
        """A database with the candidate rows ``index`` (in that order); the pairs are kept whole."""
        index = np.asarray(index, dtype=np.int64)
        if index.ndim != 1 or (len(index) and (index.min() < -len(self) or index.max() >= len(self))):
            raise ConfigError("index", f"expected 1-D rows in [0, {len(self)}), got shape {index.shape}")
        columns = {
            name: readonly(a[index], copy=False) if fmt.row_group(name) == "candidates" else a
            for name, a in self.columns.items()
        }  # fresh read-only arrays: the constructor keeps them without another copy
        meta = copy.deepcopy(self.meta)
        meta["counts"] = _counts(columns)
        db = GraspDatabase(meta, columns, path=None)
        db._mesh = self._mesh
        return db

    def transformed(self, T_frame_object: Transform) -> TransformedGrasps:
        """Every candidate's TCP pose, contacts and normals in another frame, in one vectorised step.

        Args:
            T_frame_object: (4, 4) rigid pose of the object in the target frame (e.g. ``T_body_object``).
        """
        T = check_transform(T_frame_object, "T_frame_object")  # finite, orthonormal, no mirror
        R, p = T[:3, :3], T[:3, 3]
        # einsum, not a (2N, 3) @ (3, 3) BLAS call: on a busy machine OpenBLAS's threads made
        # that 3-20x slower; numpy's batched matmul loop is the fastest for the 4x4 poses
        poses = np.matmul(T, self.columns["candidates/T_object_tcp"])
        points = np.einsum("nij,kj->nik", self.columns["candidates/points"], R)
        points += p
        normals = np.einsum("nij,kj->nik", self.columns["candidates/normals"], R)
        return TransformedGrasps(
            T_frame_tcp=readonly(poses, copy=False), points=readonly(points, copy=False), normals=readonly(normals, copy=False),
            width=self.columns["candidates/width"], index=readonly(np.arange(len(self)), copy=False),
        )  # fmt: skip


def build_database(mesh: ObjectMesh, gripper: Gripper, params: Mapping[str, Any], *, progress: bool = False) -> GraspDatabase:
    """The database of one pipeline run on ``mesh`` with the checked ``params`` of
    :func:`~graspkit.database.build.build_params` (:meth:`GraspDatabase.build` checks them first)."""
    result: PipelineResult = run_pipeline(mesh, gripper, params, progress=progress)
    return GraspDatabase.from_results(mesh, result.pairs, result.candidates, result.quality, result.meta)


def _counts(columns: Mapping[str, np.ndarray]) -> dict[str, int]:
    return {
        "pairs": len(columns["pairs/width"]),
        "candidates": len(columns["candidates/width"]),
        "force_closure": int(np.count_nonzero(columns["quality/force_closure"])),
    }


def _check_consistency(meta: dict[str, Any], columns: Mapping[str, np.ndarray], where: str) -> None:
    """Checks the byte layout cannot make: metadata counts, index ranges, required keys."""
    if not isinstance(meta.get("mesh_sha256"), str):
        raise CorruptDatabase(where, "metadata has no 'mesh_sha256' string")
    counts = _counts(columns)
    if meta.get("counts") != counts:
        raise CorruptDatabase(where, f"metadata counts {meta.get('counts')}, sections hold {counts}")
    faces = columns["mesh/faces"]
    if len(faces) and (int(faces.min()) < 0 or int(faces.max()) >= len(columns["mesh/vertices"])):
        raise CorruptDatabase(where, f"mesh faces index vertices up to {int(faces.max())}, "
                              f"only {len(columns['mesh/vertices'])} stored")  # fmt: skip
    index = columns["candidates/pair_index"]
    if len(index) and (int(index.min()) < 0 or int(index.max()) >= counts["pairs"]):
        raise CorruptDatabase(
            where, f"candidate pair_index in [{int(index.min())}, {int(index.max())}], "
            f"only {counts['pairs']} pairs",
        )  # fmt: skip
