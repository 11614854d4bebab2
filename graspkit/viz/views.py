"""Ready-made views: a grasp database on its object, a grasp plan on the robot, reachability.

These compose :class:`~graspkit.viz.scene.Scene` calls from graspkit's own results, using only
their public attributes; ``graspkit view`` and ``scripts/make_doc_images.py`` are thin callers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from graspkit.errors import ConfigError
from graspkit.gripper import Gripper
from graspkit.transforms import invert
from graspkit.typed import FloatArray, Transform
from graspkit.viz import geometry as geo
from graspkit.viz.scene import ARM_RGB, Scene

if TYPE_CHECKING:
    from graspkit.database import GraspDatabase
    from graspkit.planner import GraspPlan
    from graspkit.robot import Robot
    from graspkit.viz.replay import SimRecording

#: meshcat's default camera: vertical field of view [rad].
FOV_Y = np.radians(75.0)


def database_gripper(db: GraspDatabase) -> Gripper:
    """The gripper a database was built for (stored in its metadata)."""
    data = db.meta.get("gripper")
    if not isinstance(data, dict):
        raise ConfigError("gripper", "the database metadata holds no gripper description")
    return Gripper(**data)


def pair_quality(db: GraspDatabase, metric: str = "ferrari_canny") -> FloatArray:
    """(n_pairs,) best ``metric`` among each pair's force-closure candidates (NaN: none)."""
    value = np.where(db.force_closure, db.metric(metric), np.nan)
    return geo.best_per_pair(db.columns["candidates/pair_index"], value, db.n_pairs)


def draw_database(
    scene: Scene,
    db: GraspDatabase,
    T_world_object: ArrayLike | None = None,
    *,
    top: int = 20,
    metric: str = "ferrari_canny",
    contacts: bool = True,
    normals: bool = False,
    cones: bool = False,
    rays: bool = False,
    approach_distance: float | None = None,
    opacity: float = 1.0,
) -> dict[str, Any]:
    """Draw a database's object, contacts (coloured by their best quality) and top-k grippers.

    Args:
        scene: where to draw.
        db: the grasp database (object frame).
        T_world_object: object pose.
        top: grippers drawn at the ``top`` best candidates (ranked by ``metric``, force closure
            first); 0 for none. Node names are the ranks ``000``, ``001``, ...
        metric: ranking and colouring metric (``ferrari_canny``, ``task``, ``volume``).
        contacts: draw every contact pair. normals: with its outward normals.
        cones: friction cones (μ of the database) at the contacts of the top-k candidates.
        rays: the ray grid the contacts were generated from.
        approach_distance: draw the top-k approaching poses backed off by this much [m].
        opacity: object opacity (below 1 shows the contacts behind the surface).

    Returns:
        ``{"mesh", "gripper", "ranked" (top-k candidate rows), "pairs", "rays"}`` counts and rows.
    """
    if top < 0:
        raise ConfigError("top", f"must be >= 0, got {top}")
    mesh = db.mesh()
    gripper = database_gripper(db)
    scene.add_object(mesh, T_world_object, opacity=opacity)
    size = float(np.max(mesh.extents))
    out: dict[str, Any] = {"mesh": mesh, "gripper": gripper, "pairs": 0, "rays": 0}
    if contacts and db.n_pairs:
        pairs = db.pairs
        scene.add_contacts(
            pairs.points, pairs.normals if normals else None, pair_quality(db, metric),
            point_size=float(np.clip(0.045 * size, 0.001, 0.006)), normal_length=0.12 * size,
        )  # fmt: skip
        out["pairs"] = db.n_pairs
    ranked = db.ranking(metric)[:top]
    out["ranked"] = ranked
    if len(ranked):
        T = db.T_object_tcp[ranked]
        width = db.columns["candidates/width"][ranked]
        quality = np.where(db.force_closure[ranked], db.metric(metric)[ranked], np.nan)
        scene.add_grippers(gripper, T, width, quality)
        if cones:
            points = db.columns["candidates/points"][ranked].reshape(-1, 3)
            outward = db.columns["candidates/normals"][ranked].reshape(-1, 3)
            scene.add_friction_cones(points, outward, float(db.meta["mu"]), height=0.15 * size)
        if approach_distance is not None:
            scene.add_approach_poses(gripper, T, approach_distance, width)
    if rays:
        out["rays"] = draw_ray_grid(scene, db)
    return out


def draw_ray_grid(scene: Scene, db: GraspDatabase) -> int:
    """Draw the ray grid of the database's contact generation (its resolution and directions)."""
    from graspkit.contacts import ray_grid

    mesh = db.mesh()
    origins, dirs = ray_grid(mesh, float(db.meta["resolution"]), db.meta.get("directions"))
    # each ray runs from its origin to just beyond the far side of the object along its direction
    far = np.max(np.asarray(mesh.vertices) @ dirs.T, axis=0)
    length = far - np.einsum("ij,ij->i", origins, dirs) + 0.01 * float(np.max(mesh.extents))
    scene.add_rays(origins, dirs, length)
    return len(origins)


def plan_configuration(plan: GraspPlan, rank: int = 0, *, approach: bool = False) -> FloatArray:
    """The robot's ``q`` at a planned grasp: each arm at its IK solution, fingers at the width."""
    g = _planned(plan, rank)
    robot = plan.robot
    q = np.array(plan.q_current, dtype=float)
    for arm, grasp in g.arms.items():
        q = robot.with_arm(q, arm, grasp.q_approach if approach else grasp.q_grasp)
        q = robot.set_aperture(q, arm, float(grasp.width))
    return q


def draw_plan(
    scene: Scene,
    plan: GraspPlan,
    rank: int = 0,
    T_world_body: ArrayLike | None = None,
    *,
    robot_name: str = "robot",
    approach: bool = True,
) -> Transform:
    """Show a planned grasp: the robot at its IK solution, the object at the plan's pose, the
    planned grippers (``object/dual/<arm>``) and their approaching poses.

    The robot must already be drawn (:meth:`Scene.add_robot`) and the object too
    (:meth:`Scene.add_object` or :func:`draw_database`).

    Returns:
        ``T_world_object`` of the plan.
    """
    g = _planned(plan, rank)
    T_world_body = np.eye(4) if T_world_body is None else np.asarray(T_world_body, dtype=float)
    T_world_object = T_world_body @ plan.T_body_object
    scene.set_robot(plan_configuration(plan, rank), T_world_body, name=robot_name)
    scene.set_object_pose(T_world_object)
    gripper = database_gripper(plan.db)
    T_object_body = invert(plan.T_body_object)
    for i, (arm, grasp) in enumerate(g.arms.items()):
        rgb = ARM_RGB[i % len(ARM_RGB)]
        # translucent: the robot's own fingers are drawn at (nearly) the same place
        scene.add_grippers(gripper, T_object_body @ grasp.T_body_tcp, [grasp.width], group="dual",
                           names=[arm], color=rgb, opacity=0.6)
        if approach:
            scene.add_grippers(gripper, T_object_body @ grasp.T_body_approach, None, group="dual",
                               names=[f"{arm}_approach"], color=rgb, opacity=0.3)
    return T_world_object


def _planned(plan: GraspPlan, rank: int) -> Any:
    if not 0 <= rank < len(plan.grasps):
        reason = f" (empty plan: mostly {plan.why_empty})" if not plan.grasps else ""
        raise ConfigError("rank", f"the plan has {len(plan.grasps)} grasps, asked for rank {rank}{reason}")
    return plan.grasps[rank]


def draw_reach(scene: Scene, robot: Robot, samples: int = 3000, *, seed: int = 0,
               robot_name: str = "robot") -> dict[str, int]:
    """Sample each arm's workspace (:func:`graspkit.reach.sample_workspace`) and draw the
    collision-free TCP positions as one point cloud per arm.

    Returns:
        Points drawn per arm.
    """
    from graspkit.reach import sample_workspace

    drawn = {}
    for k, arm in enumerate(robot.arm_names):
        ws = sample_workspace(robot, arm, samples, rng=seed + k)
        drawn[arm] = scene.add_reach(arm, ws.points, ws.free, name=robot_name)
    return drawn


def replay_scene(robot: Robot, db: GraspDatabase, recording: SimRecording, *, top: int = 0,
                 estimate: bool = True, background: tuple[float, float, float] | None = (1.0, 1.0, 1.0)) -> Scene:
    """A new offline scene replaying ``recording``: the robot, the database's object (with its
    ``top`` best grippers) moving as recorded, and the estimated pose's ghost.

    Write it with ``scene.save_html(path)``; the camera frames the robot and the object's path.
    """
    from graspkit.viz.replay import animate

    scene = Scene()
    if background is not None:
        scene.set_background(background)
    scene.add_robot(robot)
    info = draw_database(scene, db, recording.T_world_object[0], top=top, contacts=False)
    animate(scene, recording, estimate_mesh=info["mesh"] if estimate else None)
    corners = np.asarray(info["mesh"].bounds)
    step = max(1, len(recording.times) // 20)  # the object's box at ~20 ticks of its path
    path = np.concatenate([corners @ T[:3, :3].T + T[:3, 3] for T in recording.T_world_object[::step]])
    body = scene.robot_bounds() @ recording.T_world_body[0, :3, :3].T + recording.T_world_body[0, :3, 3]
    frame_points(scene, np.vstack([path, body]))
    return scene


def frame_points(scene: Scene, points: ArrayLike, *, direction: ArrayLike = (1.0, 0.8, 0.6),
                 aspect: float = 4 / 3, margin: float = 1.2) -> tuple[FloatArray, FloatArray]:
    """Aim the camera so that every point is in view, looking along ``-direction``.

    The points' bounding sphere must fit in the narrower field of view of meshcat's camera.

    Returns:
        ``(eye, target)`` world positions [m].
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if not len(p):
        raise ConfigError("points", "need at least one point to frame")
    lo, hi = p.min(0), p.max(0)
    target = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.02)
    half = min(FOV_Y / 2, np.arctan(np.tan(FOV_Y / 2) * aspect))
    d = np.asarray(direction, dtype=float)
    eye = target + d / np.linalg.norm(d) * margin * radius / np.sin(half)
    scene.set_camera(eye, target)
    return eye, target


__all__ = [
    "database_gripper",
    "draw_database",
    "draw_plan",
    "draw_ray_grid",
    "draw_reach",
    "frame_points",
    "pair_quality",
    "plan_configuration",
    "replay_scene",
]
