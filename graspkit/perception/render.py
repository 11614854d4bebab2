"""Synthetic RGB-D frames of a scene by Embree ray casting (first hit per pixel).

A scene is a static *background* (meshes placed in the world: ground, a pipe, ...) and moving
*objects* (meshes posed directly in the camera frame, which is what a tracker estimates). Each
mesh keeps one Embree BVH built once; a moving mesh is rendered by moving the rays into its frame
instead of rebuilding the BVH. Only the pixels inside a mesh's projected bounding box are cast,
and the background is re-rendered only when the camera moves, so a small object in a static view
costs a few milliseconds per frame.

Shading is a headlight (light at the camera): ``albedo · (ambient + (1 − ambient)·|cos|)``, so a
surface keeps its chromaticity and the colour rule of the ICP (Eq. 3) sees nearly its albedo.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray
from trimesh.ray.ray_pyembree import RayMeshIntersector

from graspkit.errors import ConfigError
from graspkit.perception.camera import CameraIntrinsics, DepthNoise
from graspkit.transforms import invert
from graspkit.typed import FloatArray, IntArray, Transform


@dataclass(frozen=True, kw_only=True)
class Frame:
    """One rendered RGB-D frame.

    Attributes:
        rgb: (height, width, 3) uint8 colour image.
        depth: (height, width) float32 depth [m] (z in the optical frame), 0 = no depth.
        labels: (height, width) int16: index of the object seen at each pixel, −1 background,
            −2 nothing. Ground truth for tests, not for the tracker.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    labels: NDArray[np.int16]

    def __post_init__(self) -> None:
        for name in ("rgb", "depth", "labels"):
            getattr(self, name).setflags(write=False)


class _Caster:
    """One mesh with its Embree BVH, its albedo per face and its bounding-box corners."""

    def __init__(self, mesh: trimesh.Trimesh, colour: ArrayLike) -> None:
        if len(mesh.faces) == 0:
            raise ConfigError("render.mesh", "mesh has no faces")
        c = np.asarray(colour, dtype=float)
        if c.shape == (3,):
            c = np.broadcast_to(c, (len(mesh.faces), 3))
        if c.shape != (len(mesh.faces), 3) or np.any(c < 0) or np.any(c > 1):
            raise ConfigError("render.colour", f"need (3,) or ({len(mesh.faces)}, 3) values in [0, 1], got {c.shape}")
        self.face_colours = np.ascontiguousarray(c)
        self.face_normals = np.asarray(mesh.face_normals, dtype=float)
        self.face_points = np.asarray(mesh.vertices, dtype=float)[np.asarray(mesh.faces)[:, 0]]
        self.corners = np.asarray(trimesh.bounds.corners(mesh.bounds), dtype=float)
        self.intersector = RayMeshIntersector(mesh)

    def pixel_window(self, T_camera_mesh: Transform, camera: CameraIntrinsics) -> tuple[int, int, int, int] | None:
        """Pixel rectangle (r0, r1, c0, c1) that holds the mesh's projection, None if outside."""
        p = self.corners @ T_camera_mesh[:3, :3].T + T_camera_mesh[:3, 3]
        if np.all(p[:, 2] <= 0):
            return None
        if np.any(p[:, 2] <= 1e-6):  # straddles the image plane: cast the whole image
            return 0, camera.height, 0, camera.width
        uv = camera.project(p)
        c0, r0 = np.floor(uv.min(axis=0)).astype(int) - 1
        c1, r1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        r0, r1 = max(r0, 0), min(r1, camera.height)
        c0, c1 = max(c0, 0), min(c1, camera.width)
        if r0 >= r1 or c0 >= c1:
            return None
        return r0, r1, c0, c1

    def cast(self, T_camera_mesh: Transform, dirs: FloatArray) -> tuple[IntArray, FloatArray, IntArray]:
        """First hits of unit camera-frame rays: ray indices, depth z [m], face indices."""
        T_mesh_camera = invert(T_camera_mesh)
        R, t = T_mesh_camera[:3, :3], T_mesh_camera[:3, 3]
        d_mesh = dirs @ R.T
        tri = np.asarray(self.intersector.intersects_first(np.broadcast_to(t, dirs.shape), d_mesh))
        ray = np.flatnonzero(tri >= 0)
        tri = tri[ray].astype(np.int64)
        # distance along the ray to the hit face's plane (cheaper than trimesh's hit locations)
        n = self.face_normals[tri]
        dist = np.einsum("ij,ij->i", n, self.face_points[tri] - t) / np.einsum("ij,ij->i", n, d_mesh[ray])
        return ray, dist * dirs[ray, 2], tri


class Renderer:
    """Ray-casting RGB-D renderer of a static background plus moving objects.

    Args:
        camera: intrinsics of the rendered images.
        objects: ``(mesh, colour)`` of each moving object; colour (3,) or per face (n_faces, 3)
            in [0, 1]. Objects are posed per frame in the camera frame.
        background: ``(mesh, colour, T_world_mesh)`` of each static background mesh.
        noise: depth/colour noise model; ``None`` renders perfect images.
        ambient: ambient share of the headlight shading, in [0, 1].
        sky: colour of pixels that hit nothing, in [0, 1].
        seed: seed of the noise generator.
    """

    def __init__(
        self,
        camera: CameraIntrinsics,
        objects: Sequence[tuple[trimesh.Trimesh, ArrayLike]],
        background: Sequence[tuple[trimesh.Trimesh, ArrayLike, Transform]] = (),
        *,
        noise: DepthNoise | None = None,
        ambient: float = 0.8,
        sky: ArrayLike = (0.55, 0.7, 0.9),
        seed: int | None = 0,
    ) -> None:
        if not 0 <= ambient <= 1:
            raise ConfigError("render.ambient", f"must be in [0, 1], got {ambient}")
        self.camera = camera
        self.noise = noise
        self.ambient = float(ambient)
        self.sky = np.asarray(sky, dtype=float)
        self.rng = np.random.default_rng(seed)
        self._objects = [_Caster(m, c) for m, c in objects]
        self._background = [(_Caster(m, c), np.asarray(T, dtype=float)) for m, c, T in background]
        self._cached_camera: Transform | None = None
        self._cached_layer: tuple[FloatArray, FloatArray, FloatArray] | None = None

    def render(self, T_camera_objects: Sequence[Transform], T_camera_world: Transform | None = None) -> Frame:
        """Render one frame with object ``i`` at ``T_camera_objects[i]``.

        Args:
            T_camera_objects: one (4, 4) pose per object given to the constructor.
            T_camera_world: camera pose (needed when there is a background).
        """
        if len(T_camera_objects) != len(self._objects):
            raise ConfigError("render.poses", f"expected {len(self._objects)} object poses, got {len(T_camera_objects)}")
        depth, colour, cosine, labels = self._background_layer(T_camera_world)
        cam = self.camera
        for k, (caster, T) in enumerate(zip(self._objects, T_camera_objects)):
            T = np.asarray(T, dtype=float)
            window = caster.pixel_window(T, cam)
            if window is None:
                continue
            r0, r1, c0, c1 = window
            rows, cols = np.mgrid[r0:r1, c0:c1]
            pix = (rows * cam.width + cols).ravel()
            ray, z, tri = caster.cast(T, cam.unit_rays[pix])
            pix = pix[ray]
            closer = (z < depth[pix]) & (z > 0)
            pix, z, tri, ray = pix[closer], z[closer], tri[closer], ray[closer]
            n = caster.face_normals[tri] @ T[:3, :3].T
            depth[pix] = z
            cosine[pix] = np.abs(np.einsum("ij,ij->i", n, cam.unit_rays[pix]))
            colour[pix] = caster.face_colours[tri]
            labels[pix] = k
        return self._finish(depth, colour, cosine, labels)

    # --- internals -------------------------------------------------------------------------------

    def _background_layer(self, T_camera_world: Transform | None) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.int16]]:
        n = self.camera.width * self.camera.height
        if not self._background:
            return np.full(n, np.inf), np.tile(self.sky, (n, 1)), np.ones(n), np.full(n, -2, np.int16)
        if T_camera_world is None:
            raise ConfigError("render.T_camera_world", "the scene has a background: give the camera pose")
        T_cw = np.asarray(T_camera_world, dtype=float)
        if self._cached_camera is None or not np.array_equal(self._cached_camera, T_cw):
            depth, colour, cosine = np.full(n, np.inf), np.tile(self.sky, (n, 1)), np.ones(n)
            rays = self.camera.unit_rays
            for caster, T_world_mesh in self._background:
                T = T_cw @ T_world_mesh
                ray, z, tri = caster.cast(T, rays)
                closer = (z < depth[ray]) & (z > 0)
                ray, z, tri = ray[closer], z[closer], tri[closer]
                depth[ray] = z
                cosine[ray] = np.abs(np.einsum("ij,ij->i", caster.face_normals[tri] @ T[:3, :3].T, rays[ray]))
                colour[ray] = caster.face_colours[tri]
            self._cached_camera = T_cw.copy()
            self._cached_layer = (depth, colour, cosine)
        else:
            depth, colour, cosine = self._cached_layer  # type: ignore[misc]
        depth, colour, cosine = depth.copy(), colour.copy(), cosine.copy()
        labels = np.where(np.isfinite(depth), -1, -2).astype(np.int16)
        return depth, colour, cosine, labels

    def _finish(self, depth: FloatArray, colour: FloatArray, cosine: FloatArray, labels: NDArray[np.int16]) -> Frame:
        cam = self.camera
        hit = np.isfinite(depth)
        shade = np.where(hit, self.ambient + (1.0 - self.ambient) * cosine, 1.0)
        rgb = colour * shade[:, None]
        z = np.where(hit & (depth >= cam.min_depth) & (depth <= cam.max_depth), depth, 0.0)
        if self.noise is not None:
            z = self.noise.apply(z, cosine, self.rng, (cam.height, cam.width))
            z = np.where((z >= cam.min_depth) & (z <= cam.max_depth), z, 0.0)
            if self.noise.colour_sigma > 0:
                rgb = rgb + self.rng.standard_normal(rgb.shape, dtype=np.float32) * self.noise.colour_sigma
        shape = (cam.height, cam.width)
        return Frame(
            rgb=np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8).reshape(*shape, 3),
            depth=z.astype(np.float32).reshape(shape),
            labels=labels.reshape(shape),
        )
