"""Build a grasp database: contacts → candidates → quality, and the metadata that describes it.

:func:`build_params` checks a build's inputs and gives their plain-JSON form (its hash,
:func:`build_key`, keys the cache); :func:`run_pipeline` runs the stages on those parameters and
returns the result objects with the metadata, which :meth:`GraspDatabase.build
<graspkit.database.GraspDatabase.build>` wraps as a database. The module knows nothing of the
database class, so the class can build without an import cycle.

The quality model of a single parallel gripper is the soft-finger one by default: two hard point
contacts can never resist a torque about the line joining them, so they are never in force
closure. The torsional friction ``soft_mu`` is a length (the largest moment about the normal per
newton of normal force, ``docs/conventions.md``); by default it is that of a circular contact
patch of radius :data:`DEFAULT_PAD_RADIUS` under uniform pressure, ``(2/3) a μ``.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from graspkit import __version__
from graspkit.database.columns import QUALITY_FIELDS
from graspkit.database.format import FORMAT_VERSION
from graspkit.errors import ConfigError
from graspkit.progress import Progress
from graspkit.typed import FloatArray

if TYPE_CHECKING:
    from graspkit.candidates import GraspCandidates
    from graspkit.contacts import ContactPairs
    from graspkit.gripper import Gripper
    from graspkit.mesh import ObjectMesh
    from graspkit.quality import GraspQuality

#: Ray-grid spacing of a database by default [m]: 5 mm puts 3-4 rays across the real crawler's
#: 20 mm handle bars (the paper's 15 mm, kept as :func:`graspkit.contacts.generate_contacts`'
#: default for its timing comparisons, leaves the crawler 29 candidates against 316).
DEFAULT_RESOLUTION = 0.005
#: Radius [m] of the finger-pad contact patch the default torsional friction assumes.
DEFAULT_PAD_RADIUS = 0.005
#: Density [kg/m³] of the object mass stored in the metadata when the mesh has no nominal mass
#: (the aerial task metric needs one).
DEFAULT_DENSITY = 1000.0
#: Bumped whenever the pipeline's output for the same parameters changes (invalidates caches).
BUILD_REVISION = 6
#: Candidates scored per call, so the quality stage can show progress.
QUALITY_CHUNK = 4096


def _mass(mesh: ObjectMesh) -> float:
    """The object's nominal mass (bundled ``object.json``), else the solid at DEFAULT_DENSITY."""
    return float(mesh.mass(None if mesh.nominal_mass is not None else DEFAULT_DENSITY))


def default_soft_mu(mu: float, pad_radius: float = DEFAULT_PAD_RADIUS) -> float:
    """Torsional friction [m] of a circular patch of radius ``pad_radius`` under uniform pressure."""
    return 2.0 / 3.0 * pad_radius * mu


def build_params(
    gripper: Gripper,
    resolution: float,
    *,
    mu: float,
    edges: int,
    soft_mu: float | None,
    n_roll: int,
    directions: FloatArray | int | None,
) -> dict[str, Any]:
    """Every input that changes a build's output, as plain JSON (the cache key is its hash)."""
    if not (isinstance(resolution, (int, float)) and resolution > 0):
        raise ConfigError("resolution", f"must be a positive length [m], got {resolution!r}")
    if isinstance(n_roll, bool) or not isinstance(n_roll, (int, np.integer)) or n_roll < 1:
        raise ConfigError("n_roll", f"must be an integer >= 1, got {n_roll!r}")
    if directions is None or isinstance(directions, (int, np.integer)):
        dirs: Any = int(directions or 0)
    else:
        d = np.asarray(directions, dtype=float)
        if d.ndim != 2 or d.shape[1] != 3:
            raise ConfigError("directions", f"expected (d, 3) unit vectors or a count, got shape {d.shape}")
        dirs = d.tolist()
    geometry = {k: v for k, v in gripper.to_dict().items() if k != "description"}
    return {
        "format_version": FORMAT_VERSION,
        "build_revision": BUILD_REVISION,
        "gripper": geometry,
        "resolution": float(resolution),
        "mu": float(mu),
        "edges": int(edges),
        "soft_mu": float(default_soft_mu(mu) if soft_mu is None else soft_mu),
        "n_roll": int(n_roll),
        "directions": dirs,
    }


def build_key(params: Mapping[str, Any]) -> str:
    """sha256 hex digest of the canonical JSON of :func:`build_params`."""
    return hashlib.sha256(json.dumps(params, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _stats(obj: Any) -> dict[str, Any]:
    stats = getattr(obj, "stats", None)
    if stats is None:
        return {}
    if dataclasses.is_dataclass(stats) and not isinstance(stats, type):
        raw = dataclasses.asdict(stats)
    else:
        raw = dict(stats._asdict())
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in raw.items()}


class PipelineResult(NamedTuple):
    """What one run of the pipeline makes: the stages' results (object frame) and the metadata."""

    pairs: ContactPairs
    candidates: GraspCandidates
    quality: GraspQuality
    meta: dict[str, Any]


def run_pipeline(mesh: ObjectMesh, gripper: Gripper, params: Mapping[str, Any], *, progress: bool = False) -> PipelineResult:
    """Run contacts → candidates → quality on ``mesh`` with the checked ``params`` of
    :func:`build_params` (see :meth:`GraspDatabase.build <graspkit.database.GraspDatabase.build>`
    for what each one means); ``progress`` reports each stage on stderr."""
    from graspkit.candidates import generate_candidates
    from graspkit.contacts import generate_contacts
    from graspkit.quality import QualityConfig

    config = QualityConfig(mu=params["mu"], edges=params["edges"], soft_mu=params["soft_mu"])
    extra = params["directions"]
    seconds: dict[str, float] = {}
    start = time.perf_counter()
    with Progress(3, f"{mesh.name}: contacts", "stage", enabled=progress) as bar:
        pairs = generate_contacts(
            mesh, params["resolution"], directions=None if isinstance(extra, int) else np.array(extra),
            n_directions=extra if isinstance(extra, int) else 0, max_width=gripper.max_aperture,
        )  # fmt: skip
        seconds["contacts"] = time.perf_counter() - start
        bar.set_description(f"{mesh.name}: candidates")
        bar.update()
        candidates = generate_candidates(mesh, pairs, gripper, mu=params["mu"], n_roll=params["n_roll"])
        seconds["candidates"] = time.perf_counter() - start - seconds["contacts"]
        bar.set_description(f"{mesh.name}: quality")
        bar.update()
        quality = _score(candidates, mesh, config, progress)
        seconds["quality"] = time.perf_counter() - start - seconds["contacts"] - seconds["candidates"]
        bar.update()
    seconds["total"] = time.perf_counter() - start
    meta = _metadata(mesh, gripper, dict(params), config, pairs, candidates)
    meta["build_seconds"] = {k: round(v, 6) for k, v in seconds.items()}
    return PipelineResult(pairs, candidates, quality, meta)


def _score(candidates: GraspCandidates, mesh: ObjectMesh, config: Any, progress: bool) -> GraspQuality:
    """Quality of every candidate, in chunks so a progress bar can follow (results are per grasp)."""
    from graspkit.quality import GraspQuality, evaluate_grasps

    n = len(candidates.width)
    parts = []
    with Progress(n, f"{mesh.name}: quality", "grasp", enabled=progress) as bar:
        for lo in range(0, max(n, 1), QUALITY_CHUNK):
            sl = slice(lo, min(n, lo + QUALITY_CHUNK))
            parts.append(
                evaluate_grasps(
                    candidates.points[sl], -candidates.normals[sl], mesh.center_of_mass, mesh.rho, config,
                    mass=_mass(mesh),
                )  # fmt: skip
            )
            bar.update(sl.stop - sl.start)
    return GraspQuality(**{f: np.concatenate([getattr(q, f) for q in parts]) for f in QUALITY_FIELDS})


def _metadata(
    mesh: ObjectMesh, gripper: Gripper, params: dict[str, Any], config: Any, pairs: ContactPairs, candidates: GraspCandidates
) -> dict[str, Any]:
    """The metadata block of a fresh build (see ``docs/db_format.md`` for every key)."""
    from graspkit.mesh import geometry_sha256

    model = config.to_dict()
    model.update(
        torque_scale="rho", torque_origin="center_of_mass",
        pad_radius=DEFAULT_PAD_RADIUS if model["soft_mu"] == default_soft_mu(model["mu"]) else None,
        task_set="aerial_task_wrenches(mass, center_of_mass, rho)",
    )  # fmt: skip
    return {
        "format_version": FORMAT_VERSION,
        "graspkit_version": __version__,
        "created": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "units": {"length": "m", "angle": "rad", "mass": "kg", "force": "N"},
        "mesh_sha256": mesh.sha256,
        "solid_sha256": geometry_sha256(mesh.vertices, mesh.faces),
        "repairs": [r.to_dict() for r in mesh.repairs],
        "mesh_name": mesh.name,
        "mesh_file": None if mesh.path is None else mesh.path.name,
        "center_of_mass": [float(x) for x in mesh.center_of_mass],
        "rho": float(mesh.rho),
        "mass": _mass(mesh),
        "density": None if mesh.nominal_mass is not None else DEFAULT_DENSITY,
        "mass_source": "object.json" if mesh.nominal_mass is not None else f"solid at {DEFAULT_DENSITY:g} kg/m³",
        "resolution": params["resolution"],
        "directions": np.asarray(pairs.directions, dtype=float).tolist(),
        "gripper": gripper.to_dict(),
        "mu": params["mu"],
        "edges": params["edges"],
        "soft_mu": params["soft_mu"],
        "n_roll": params["n_roll"],
        "quality_model": model,
        "contact_stats": _stats(pairs),
        "candidate_stats": _stats(candidates),
        "build_params": params,
        "build_key": build_key(params),
    }
