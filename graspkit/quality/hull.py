"""Exact hull queries for batches of grasps (Qhull version; the compiled path replaces it)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from graspkit.quality import qhull
from graspkit.typed import FloatArray


class HullResult(NamedTuple):
    """Per-grasp results of :func:`solve`; entries not asked for are NaN."""

    eps: FloatArray
    volume: FloatArray
    task: FloatArray


def _task_one(W: FloatArray, task: FloatArray, origin: FloatArray | None) -> float:
    pts = np.vstack([W, np.zeros((1, 6))])
    facets = qhull.hull_facets(pts)
    if facets is None:
        return 0.0
    normals, offsets, _ = facets
    if origin is not None and (normals @ origin > offsets).any():
        return 0.0
    k = qhull.gauge_scale(normals, offsets, task, origin)
    return 0.0 if k < qhull.FC_TOLERANCE else k


def solve(
    W: FloatArray,
    *,
    eps: bool = False,
    volume: bool = False,
    task: FloatArray | None = None,
    task_origin: FloatArray | None = None,
    groups: int = 1,
) -> HullResult:
    """ε, volume and task scale of each grasp of ``W (N, M, 6)``."""
    N = len(W)
    out_eps = np.full(N, np.nan)
    out_vol = np.full(N, np.nan)
    out_task = np.full(N, np.nan)
    for i in range(N):
        if eps:
            out_eps[i] = (
                qhull.qhull_ferrari_canny(W[i])
                if groups == 1
                else qhull.qhull_ferrari_canny_linf(W[i], groups)
            )
        if volume:
            out_vol[i] = qhull.qhull_volume(W[i])
        if task is not None:
            out_task[i] = _task_one(W[i], task, task_origin)
    return HullResult(out_eps, out_vol, out_task)
