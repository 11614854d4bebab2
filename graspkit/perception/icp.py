"""ICP of an object model against a cropped scene cloud, with the paper's rejection rules (Eqs. 1–3).

Correspondences go from each scene point to its nearest model point (scipy ``cKDTree`` over the
model, built once in the object frame; the scene is moved into the object frame by the current
estimate). A correspondence is kept only if it passes every enabled rule:

- Eq. 1, distance: ``‖x₁ − x₂‖ <= max_distance`` [m];
- Eq. 2, normals: ``cos ∠(n₁, n₂) >= min_normal_cosine`` (scene normals face the camera, model
  normals face outward, so a visible surface matches with cos ≈ 1 and a back face with cos ≈ −1);
- Eq. 3, colour: ``|R₁ − R₂| + |G₁ − G₂| + |B₁ − B₂| <= max_colour_l1`` (RGB in [0, 1]).

Two solvers share one signature and return type: ``point_to_plane`` (Gauss–Newton on the residual
along the model normal, with a Tukey or Huber robust kernel) and ``point_to_point`` (weighted
Kabsch/SVD). The estimate is the pose ``T_camera_object``; the ICP iterates on its inverse
``X = T_object_camera`` with left increments ``X ← exp(ξ) X``, ``ξ = (ω, v)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import trimesh
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from graspkit.errors import ConfigError
from graspkit.mesh import even_surface_samples
from graspkit.perception.camera import PointCloud
from graspkit.transforms import axis_angle_to_matrix, invert, log_so3, make_transform, skew
from graspkit.typed import BoolArray, FloatArray, Transform


@dataclass(frozen=True, kw_only=True)
class RejectionRules:
    """Thresholds of the correspondence rejection rules; ``None`` disables a rule.

    Attributes:
        max_distance: Eq. 1, largest point distance [m].
        min_normal_cosine: Eq. 2, smallest cosine of the angle between the normals.
        max_colour_l1: Eq. 3, largest L1 colour distance (RGB in [0, 1], so at most 3).
    """

    max_distance: float | None = 0.02
    min_normal_cosine: float | None = 0.6
    max_colour_l1: float | None = 0.45

    def __post_init__(self) -> None:
        if self.max_distance is not None and self.max_distance <= 0:
            raise ConfigError("rules.max_distance", f"must be > 0 or None, got {self.max_distance}")
        if self.min_normal_cosine is not None and not -1 <= self.min_normal_cosine <= 1:
            raise ConfigError("rules.min_normal_cosine", f"must be in [-1, 1] or None, got {self.min_normal_cosine}")
        if self.max_colour_l1 is not None and self.max_colour_l1 < 0:
            raise ConfigError("rules.max_colour_l1", f"must be >= 0 or None, got {self.max_colour_l1}")

    def keep(self, distance: FloatArray, normal_cosine: FloatArray, colour_l1: FloatArray) -> BoolArray:
        """Mask of the correspondences that pass every enabled rule (non-finite distances fail)."""
        ok = np.isfinite(distance)
        if self.max_distance is not None:
            ok &= distance <= self.max_distance
        if self.min_normal_cosine is not None:
            ok &= normal_cosine >= self.min_normal_cosine
        if self.max_colour_l1 is not None:
            ok &= colour_l1 <= self.max_colour_l1
        return ok


@dataclass(frozen=True, kw_only=True)
class IcpConfig:
    """Settings of :func:`icp`.

    Attributes:
        method: ``"point_to_plane"`` (robust Gauss–Newton) or ``"point_to_point"`` (Kabsch).
        rules: correspondence rejection thresholds (Eqs. 1–3).
        kernel: robust kernel of the residuals, ``"tukey"``, ``"huber"`` or ``"none"``.
        kernel_scale: kernel width [m] (Tukey: residuals beyond it get weight 0).
        max_iterations: iteration cap.
        tolerance: stop when an increment moves less than this [m] and [rad].
        min_correspondences: fewer kept correspondences than this is a failure.
    """

    method: Literal["point_to_plane", "point_to_point"] = "point_to_plane"
    rules: RejectionRules = field(default_factory=RejectionRules)
    kernel: Literal["tukey", "huber", "none"] = "tukey"
    kernel_scale: float = 0.01
    max_iterations: int = 20
    tolerance: float = 3e-4
    min_correspondences: int = 20

    def __post_init__(self) -> None:
        if self.method not in ("point_to_plane", "point_to_point"):
            raise ConfigError("icp.method", f"unknown {self.method!r}; valid: point_to_plane, point_to_point")
        if self.kernel not in ("tukey", "huber", "none"):
            raise ConfigError("icp.kernel", f"unknown {self.kernel!r}; valid: tukey, huber, none")
        if self.kernel_scale <= 0 or self.tolerance <= 0:
            raise ConfigError("icp.kernel_scale", "kernel_scale and tolerance must be > 0")
        if self.max_iterations < 1 or self.min_correspondences < 6:
            raise ConfigError("icp.max_iterations", "need max_iterations >= 1 and min_correspondences >= 6")


class ObjectModel:
    """The object's model cloud in its own frame, with the KD-tree the ICP queries.

    Args:
        cloud: model points, outward normals and albedo colours, in the object frame.
    """

    def __init__(self, cloud: PointCloud) -> None:
        if len(cloud) < 6:
            raise ConfigError("model.cloud", f"need at least 6 points, got {len(cloud)}")
        self.cloud = cloud
        self.tree = cKDTree(cloud.points)
        lo, hi = cloud.points.min(axis=0), cloud.points.max(axis=0)
        #: corners [m] of the model's axis-aligned bounding box (object frame)
        self.lower: FloatArray = lo
        self.upper: FloatArray = hi
        #: centre [m] and radius [m] of a sphere that holds the model (its box's circumsphere)
        self.centre: FloatArray = (lo + hi) / 2
        self.radius = float(np.linalg.norm(hi - lo) / 2)

    @classmethod
    def from_mesh(cls, mesh: trimesh.Trimesh, colour: ArrayLike, n_points: int = 4000, seed: int = 0) -> ObjectModel:
        """Sample ``n_points`` evenly on a mesh; colour (3,) or per face (n_faces, 3) in [0, 1]."""
        c = np.asarray(colour, dtype=float)
        if c.shape == (3,):
            c = np.broadcast_to(c, (len(mesh.faces), 3))
        if c.shape != (len(mesh.faces), 3):
            raise ConfigError("model.colour", f"need (3,) or ({len(mesh.faces)}, 3), got {c.shape}")
        points, faces = even_surface_samples(mesh, n_points, seed=seed)
        return cls(PointCloud(points=points, normals=mesh.face_normals[faces], colours=c[faces]))


@dataclass(frozen=True, kw_only=True)
class IcpResult:
    """Outcome of :func:`icp`.

    Attributes:
        T_camera_object: estimated pose (4, 4).
        fitness: share of scene points with a kept correspondence, in [0, 1].
        rmse: RMS residual of the kept correspondences [m].
        n_inliers: number of kept correspondences at the last iteration.
        iterations: iterations run.
        converged: the last increment was below the tolerance.
        covariance: (6, 6) covariance of the pose error ``[δp, δθ]`` in the camera frame (position
            [m], left rotation vector [rad]), from the Gauss–Newton Hessian; optimistic, as
            ICP covariances are (it ignores correlated depth noise).
    """

    T_camera_object: Transform
    fitness: float
    rmse: float
    n_inliers: int
    iterations: int
    converged: bool
    covariance: FloatArray

    def __post_init__(self) -> None:
        for name in ("T_camera_object", "covariance"):
            getattr(self, name).setflags(write=False)

    @property
    def ok(self) -> bool:
        """The ICP found enough correspondences to estimate a pose (it may still be wrong)."""
        return self.n_inliers > 0 and bool(np.all(np.isfinite(self.covariance)))


def match(model: ObjectModel, scene_object: PointCloud, rules: RejectionRules) -> tuple[np.ndarray, BoolArray, FloatArray]:
    """Nearest model point of each scene point (both in the object frame) and the rules' verdict.

    Returns:
        index (n,) of the model point (``len(model)`` when none within ``max_distance``),
        keep (n,) bool mask, distance (n,) [m].
    """
    bound = np.inf if rules.max_distance is None else rules.max_distance
    dist, idx = model.tree.query(scene_object.points, k=1, distance_upper_bound=bound)
    found = idx < len(model.cloud)
    j = np.where(found, idx, 0)
    cosine = np.einsum("ij,ij->i", scene_object.normals, model.cloud.normals[j])
    colour = np.abs(scene_object.colours - model.cloud.colours[j]).sum(axis=1)
    keep = found & rules.keep(dist, cosine, colour)
    return idx, keep, dist


def icp(model: ObjectModel, scene: PointCloud, T_init: Transform, config: IcpConfig | None = None) -> IcpResult:
    """Align the model to a scene cloud (camera frame) starting from ``T_init`` (T_camera_object).

    Raises nothing on failure: a result with ``n_inliers < min_correspondences`` has fitness 0 and
    an infinite covariance, and keeps the last estimate.
    """
    cfg = IcpConfig() if config is None else config
    X = invert(np.asarray(T_init, dtype=float))  # T_object_camera
    n = max(len(scene), 1)
    H = np.full((6, 6), np.nan)
    kept, rmse, converged, iterations = 0, np.inf, False, 0
    for iterations in range(1, cfg.max_iterations + 1):  # noqa: B007 (reported after the loop)
        moved = _moved(scene, X)
        idx, keep, _ = match(model, moved, cfg.rules)
        kept = int(keep.sum())
        if kept < cfg.min_correspondences:
            kept = 0
            break
        q = moved.points[keep]
        m = model.cloud.points[idx[keep]]
        if cfg.method == "point_to_plane":
            xi, H, rmse = _plane_step(q, m, model.cloud.normals[idx[keep]], cfg)
        else:
            xi, H, rmse = _point_step(q, m, cfg)
        X = make_transform(axis_angle_to_matrix(*_axis_angle(xi[:3])), xi[3:]) @ X
        if np.linalg.norm(xi[:3]) < cfg.tolerance and np.linalg.norm(xi[3:]) < cfg.tolerance:
            converged = True
            break
    T = invert(X)
    return IcpResult(
        T_camera_object=T, fitness=kept / n, rmse=float(rmse) if kept else np.inf, n_inliers=kept,
        iterations=iterations, converged=converged, covariance=_camera_covariance(H, rmse, kept, T),
    )  # fmt: skip


# --- internals -----------------------------------------------------------------------------------


def _moved(cloud: PointCloud, X: Transform) -> PointCloud:
    R, t = X[:3, :3], X[:3, 3]
    return PointCloud(points=cloud.points @ R.T + t, normals=cloud.normals @ R.T, colours=cloud.colours)


def _weights(r: FloatArray, cfg: IcpConfig) -> FloatArray:
    c = cfg.kernel_scale
    a = np.abs(r)
    if cfg.kernel == "tukey":
        return np.where(a < c, (1.0 - (a / c) ** 2) ** 2, 0.0)
    if cfg.kernel == "huber":
        return np.where(a <= c, 1.0, c / np.maximum(a, 1e-12))
    return np.ones_like(r)


def _plane_step(q: FloatArray, m: FloatArray, nm: FloatArray, cfg: IcpConfig) -> tuple[FloatArray, FloatArray, float]:
    """Gauss–Newton increment ξ = (ω, v) minimising Σ w (n·(q + ω×q + v − m))²."""
    r = np.einsum("ij,ij->i", q - m, nm)
    J = np.hstack([np.cross(q, nm), nm])
    w = _weights(r, cfg)
    Jw = J * w[:, None]
    H = Jw.T @ J
    g = Jw.T @ r
    # a little damping keeps the step finite along directions the visible surface cannot fix
    xi = -np.linalg.solve(H + 1e-9 * (np.trace(H) + 1.0) * np.eye(6), g)
    rmse = float(np.sqrt(np.sum(w * r * r) / max(np.sum(w), 1e-12)))
    return xi, H, rmse


def _point_step(q: FloatArray, m: FloatArray, cfg: IcpConfig) -> tuple[FloatArray, FloatArray, float]:
    """Weighted Kabsch increment taking points q onto m, returned as ξ = (ω, v)."""
    d = np.linalg.norm(q - m, axis=1)
    w = _weights(d, cfg)
    sw = max(float(w.sum()), 1e-12)
    cq, cm = (w @ q) / sw, (w @ m) / sw
    C = ((q - cq) * w[:, None]).T @ (m - cm)
    U, _, Vt = np.linalg.svd(C)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    t = cm - R @ cq
    omega = log_so3(R)
    # Σ wᵢ Jᵢᵀ Jᵢ with Jᵢ = [−[qᵢ]×, I] in closed form (for the covariance)
    s1 = w @ q
    H = np.zeros((6, 6))
    H[:3, :3] = float(w @ np.einsum("ij,ij->i", q, q)) * np.eye(3) - (q * w[:, None]).T @ q
    H[:3, 3:] = skew(s1)
    H[3:, :3] = -skew(s1)
    H[3:, 3:] = sw * np.eye(3)
    rmse = float(np.sqrt(np.sum(w * d * d) / sw))
    return np.concatenate([omega, t]), H, rmse


def _axis_angle(omega: FloatArray) -> tuple[FloatArray, float]:
    angle = float(np.linalg.norm(omega))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0]), 0.0
    return omega / angle, angle


def _camera_covariance(H: FloatArray, rmse: float, kept: int, T_camera_object: Transform) -> FloatArray:
    """Covariance of [δp, δθ] (camera frame) from the Hessian in ξ = (ω, v) on T_object_camera.

    ``X' = exp(ξ) X`` gives ``T' = T exp(−ξ)``, i.e. δθ = −R ω and δp = −R v (to first order).
    """
    if kept < 6 or not np.all(np.isfinite(H)):
        return np.full((6, 6), np.inf)
    sigma2 = max(rmse, 1e-4) ** 2
    # directions the visible surface does not constrain (a flat patch slides in its plane) get a
    # variance capped at 1 m² / 1 rad² instead of an overflowing inverse: a filter fusing the
    # measurement then keeps its own estimate along them and takes the constrained ones
    lam, V = np.linalg.eigh(0.5 * (H + H.T))
    C = (V / np.maximum(lam, sigma2)) @ V.T * sigma2
    R = T_camera_object[:3, :3]
    J = np.zeros((6, 6))
    J[:3, 3:] = -R
    J[3:, :3] = -R
    return J @ C @ J.T
