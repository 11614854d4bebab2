"""A cache of grasp databases keyed by mesh geometry and build parameters.

The key is the mesh's geometry sha256 (the same object under another file name hits the cache)
plus a hash of every parameter that changes the build's output (:func:`build_params`). The
bundled ``grasp_db/`` is consulted first, then the cache directory; a miss builds the database
and stores it atomically, so concurrent builders at worst both build and the last rename wins.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING

from graspkit.assets import asset_dir
from graspkit.database.build import DEFAULT_RESOLUTION, build_key, build_params
from graspkit.database.format import read_metadata
from graspkit.database.grasp_database import GraspDatabase, build_database
from graspkit.errors import AssetNotFound, DatabaseError
from graspkit.typed import FloatArray

if TYPE_CHECKING:
    from graspkit.gripper import Gripper
    from graspkit.mesh import ObjectMesh

_log = logging.getLogger(__name__)


def default_cache_dir() -> Path:
    """``$GRASPKIT_CACHE``, else ``$XDG_CACHE_HOME/graspkit``, else ``~/.cache/graspkit``."""
    if os.environ.get("GRASPKIT_CACHE"):
        return Path(os.environ["GRASPKIT_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "graspkit"


def cache_file(cache_dir: Path, mesh_sha256: str, key: str) -> Path:
    """File name of a cache entry: ``<mesh sha256 prefix>-<parameter key prefix>.gkdb``."""
    return cache_dir / f"{mesh_sha256[:16]}-{key[:16]}.gkdb"


def find_bundled(mesh_sha256: str, key: str) -> Path | None:
    """The bundled database built for this geometry with these parameters, if there is one."""
    try:
        folder = asset_dir("grasp_db")
    except AssetNotFound:
        return None
    for path in sorted(folder.glob("*.gkdb")):
        try:
            meta = read_metadata(path)
        except DatabaseError:
            continue  # a broken bundled file is reported by the asset test, not here
        if meta.get("mesh_sha256") == mesh_sha256 and meta.get("build_key") == key:
            return path
    return None


def cached(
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
    cache_dir: str | Path | None = None,
    bundled: bool = True,
) -> GraspDatabase:
    """The grasp database of ``mesh``: loaded when a matching one is stored, else built and stored.

    Looks in the bundled ``grasp_db/`` (unless ``bundled=False``), then in ``cache_dir``
    (default :func:`default_cache_dir`). A damaged cache entry is rebuilt and replaced. The
    parameters are those of :meth:`GraspDatabase.build`.
    """
    params = build_params(
        gripper, resolution, mu=mu, edges=edges, soft_mu=soft_mu, n_roll=n_roll, directions=directions
    )
    key = build_key(params)
    if bundled and (path := find_bundled(mesh.sha256, key)) is not None:
        return GraspDatabase.load(path, mesh=mesh)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = cache_file(folder, mesh.sha256, key)
    if path.is_file():
        try:
            db = GraspDatabase.load(path, mesh=mesh)
            if db.meta.get("build_key") == key:
                return db
            _log.warning("%s: build key %s, expected %s; rebuilding", path, db.meta.get("build_key"), key)
        except DatabaseError as exc:
            _log.warning("damaged cache entry, rebuilding: %s", exc)
    db = build_database(mesh, gripper, params, progress=progress)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        db.save(path)
        db.path = path
    except (OSError, DatabaseError) as exc:  # the cache is an optimisation: keep the result anyway
        _log.warning("cannot store %s in the grasp cache: %s", path, exc)
    return db
