"""The versioned binary grasp database (layer 5): build once per object, load memory-mapped.

- :class:`GraspDatabase`: contact pairs, gripper candidates and their quality in the object frame,
  with ``build``, ``save``, ``load``, ``top``, ``filter`` and ``transformed``.
- :func:`cached`: the database of a mesh from the bundled ``grasp_db/``, the cache directory, or
  a fresh build (then stored), keyed by the mesh's geometry sha256 and the build parameters.
- :mod:`graspkit.database.format`: the byte layout (``docs/db_format.md``).
"""

from __future__ import annotations

from graspkit.database.cache import cached, default_cache_dir
from graspkit.database.format import FORMAT_VERSION, read_metadata
from graspkit.database.grasp_database import METRICS, GraspDatabase, TransformedGrasps

__all__ = [
    "FORMAT_VERSION",
    "METRICS",
    "GraspDatabase",
    "TransformedGrasps",
    "cached",
    "default_cache_dir",
    "read_metadata",
]
