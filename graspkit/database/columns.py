"""The pipeline's result objects to a database's columns and back (the sections of ``format``).

A database is its metadata plus one read-only column per section of
:data:`~graspkit.database.format.SCHEMA`; :class:`~graspkit.database.GraspDatabase` makes its
``pairs``, ``candidates`` and ``quality`` from the columns the first time they are asked for.
This module sits below both the pipeline (``build``) and the class (``grasp_database``), so that
neither imports the other's module.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from graspkit.database import format as fmt

if TYPE_CHECKING:
    from graspkit.candidates import GraspCandidates
    from graspkit.contacts import ContactPairs
    from graspkit.quality import GraspQuality

#: The per-grasp fields of ``GraspQuality`` a database stores (``quality/<field>`` sections).
QUALITY_FIELDS = ("force_closure", "ferrari_canny", "volume", "task")


def columns_from_results(mesh: Any, pairs: Any, candidates: Any, quality: Any) -> dict[str, np.ndarray]:
    """Columns of :data:`~graspkit.database.format.SCHEMA` from the pipeline's result objects."""
    source = {"mesh": mesh, "pairs": pairs, "candidates": candidates, "quality": quality}
    columns = {}
    for name in fmt.SCHEMA:
        group, field = name.split("/")
        columns[name] = np.asarray(getattr(source[group], field))
    return columns


def pairs_from_columns(meta: Mapping[str, Any], columns: Mapping[str, np.ndarray]) -> ContactPairs:
    """The ``ContactPairs`` of a database (arrays are the database's read-only views)."""
    from graspkit.contacts import ContactPairs, ContactStats

    directions = np.array(meta.get("directions", np.zeros((0, 3))), dtype=float).reshape(-1, 3)
    directions.flags.writeable = False
    stats = meta.get("contact_stats") or {}
    return ContactPairs(
        points=columns["pairs/points"], normals=columns["pairs/normals"], width=columns["pairs/width"],
        ray_index=columns["pairs/ray_index"], folds=columns["pairs/folds"], directions=directions,
        resolution=float(meta.get("resolution", np.nan)),
        stats=ContactStats(**{f.name: stats.get(f.name, -1) for f in dataclasses.fields(ContactStats)}),
    )  # fmt: skip


def candidates_from_columns(meta: Mapping[str, Any], columns: Mapping[str, np.ndarray]) -> GraspCandidates:
    """The ``GraspCandidates`` of a database (object frame)."""
    from graspkit.candidates import CandidateStats, GraspCandidates

    stats = meta.get("candidate_stats") or {}
    return GraspCandidates(
        T_object_tcp=columns["candidates/T_object_tcp"], width=columns["candidates/width"],
        pair_index=columns["candidates/pair_index"], roll=columns["candidates/roll"],
        points=columns["candidates/points"], normals=columns["candidates/normals"],
        stats=CandidateStats(**{f.name: stats.get(f.name, -1) for f in dataclasses.fields(CandidateStats)}),
    )  # fmt: skip


def quality_from_columns(meta: Mapping[str, Any], columns: Mapping[str, np.ndarray]) -> GraspQuality:
    """The ``GraspQuality`` of a database."""
    from graspkit.quality import GraspQuality

    return GraspQuality(**{f: columns[f"quality/{f}"] for f in QUALITY_FIELDS})
