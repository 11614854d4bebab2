"""Even surface samples: the points lie on the surface, spread, and no warning reaches the log."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh

from graspkit.errors import ConfigError
from graspkit.mesh import even_surface_samples


def test_even_samples_lie_on_the_surface_are_spread_and_stay_quiet(caplog: pytest.LogCaptureFixture) -> None:
    box = trimesh.creation.box(extents=(0.2, 0.1, 0.05))
    with caplog.at_level(logging.WARNING, logger="trimesh"):
        points, faces = even_surface_samples(box, 2000, seed=3)
    assert not [r for r in caplog.records if "samples" in r.getMessage()]
    assert 0.5 * 2000 < len(points) <= 2000 and len(faces) == len(points)
    # on the surface: distance to the box boundary ~0, and on the face they name
    closest, distance, _ = trimesh.proximity.closest_point(box, points)
    np.testing.assert_allclose(distance, 0.0, atol=1e-9)
    normals = box.face_normals[faces]
    half = np.array([0.1, 0.05, 0.025])
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", points, normals)), np.abs(normals) @ half, atol=1e-9)
    # spread: the nearest-neighbour gaps are more uniform than uniform random sampling's
    from scipy.spatial import cKDTree

    def gaps(p: np.ndarray) -> np.ndarray:
        return cKDTree(p).query(p, k=2)[0][:, 1]

    rand, _ = trimesh.sample.sample_surface(box, len(points), seed=3)
    assert gaps(points).min() > 2 * gaps(np.asarray(rand)).min()
    np.testing.assert_array_equal(even_surface_samples(box, 2000, seed=3)[0], points)  # seeded
    with pytest.raises(ConfigError, match="count"):
        even_surface_samples(box, 0)
