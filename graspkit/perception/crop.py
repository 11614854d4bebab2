"""Crop an RGB-D frame by a detection box into a coloured point cloud with normals (paper Fig. 3).

The crop is also *cleaned*: pixels without depth are dropped and, when a predicted pose is known,
so are points farther than a radius from the predicted object centre (the paper's "crop and
clean of the input cloud", which with the warm start keeps the ICP in its basin). The cloud is
subsampled on a regular pixel grid, then at random, to at most ``max_points`` points so that the
ICP costs the same whatever the object's size in the image.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from graspkit.errors import ConfigError
from graspkit.perception.camera import CameraIntrinsics, DepthImage, PointCloud, depth_normals
from graspkit.perception.detect import Box
from graspkit.typed import FloatArray


def crop_cloud(
    rgb: NDArray[np.uint8],
    depth: DepthImage,
    box: Box,
    camera: CameraIntrinsics,
    *,
    max_points: int = 1500,
    normal_offset: int = 3,
    centre: FloatArray | None = None,
    radius: float = np.inf,
    rng: np.random.Generator | None = None,
) -> PointCloud:
    """Coloured point cloud (camera frame) of the pixels of ``box`` that have depth.

    Args:
        rgb: (h, w, 3) uint8 colour image registered with ``depth``.
        depth: (h, w) depth [m], 0 = none.
        box: pixel box to crop.
        camera: intrinsics of both images.
        max_points: upper bound on the number of points returned.
        normal_offset: pixel offset of the central differences that give the normals.
        centre, radius: keep only points within ``radius`` [m] of ``centre`` (camera frame).
        rng: generator of the random subsampling (default: seeded 0, reproducible).

    Returns:
        A :class:`PointCloud` with normals oriented towards the camera and colours in [0, 1].
    """
    if max_points < 1:
        raise ConfigError("crop.max_points", f"must be >= 1, got {max_points}")
    h, w = depth.shape
    if rgb.shape[:2] != (h, w) or (camera.height, camera.width) != (h, w):
        raise ConfigError("crop.images", f"rgb {rgb.shape[:2]}, depth {(h, w)} and camera {(camera.height, camera.width)} differ")
    rng = np.random.default_rng(0) if rng is None else rng
    # a grid about 4× denser than needed, so the random draw below still spreads evenly
    step = max(1, int(np.sqrt(box.area / (4.0 * max_points))))
    rows, cols = np.mgrid[box.y0 : box.y1 : step, box.x0 : box.x1 : step]
    rows, cols = rows.ravel(), cols.ravel()
    z = depth[rows, cols].astype(float)
    keep = z > 0
    if centre is not None and np.isfinite(radius):
        c = np.asarray(centre, dtype=float)
        x = (cols - camera.cx) / camera.fx * z
        y = (rows - camera.cy) / camera.fy * z
        keep &= (x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2 <= radius * radius
    rows, cols = rows[keep], cols[keep]
    if len(rows) > 2 * max_points:  # normals cost more than the draw: draw first, with spare
        pick = rng.choice(len(rows), 2 * max_points, replace=False)
        rows, cols = rows[pick], cols[pick]
    points, normals, valid = depth_normals(depth, camera, rows, cols, offset=normal_offset)
    idx = np.flatnonzero(valid)
    if len(idx) > max_points:
        idx = rng.choice(idx, max_points, replace=False)
    colours = rgb[rows[idx], cols[idx]].astype(float) / 255.0
    return PointCloud(points=points[idx], normals=normals[idx], colours=colours)
