"""The synthetic "object moving along a pipe" sequence (after the paper's Fig. 13).

Scene: a ground plane, a horizontal pipe of radius 0.25 m (axis along world y, 0.3 m above the
ground) and the object riding on top of the pipe, travelling along +y in its own frame (the
crawler's direction of travel), lifted so that its lowest points touch the pipe. The camera hovers 0.64 m from the pipe top, looking at it 45°
down from the side (+x), as a UAV's camera would before a grasp; it is static, so the background
is rendered once.

Motion (designed for 25 s; shorter sequences are its beginning): the object drives back and forth
along the pipe, slides ±8.6° around the pipe's circumference and yaws ±4.6°. Between 10 s and
19 s it drives out of the field of view (y ≈ 0.62 m, fully outside from about 12.5 s to 16.5 s)
and comes back, which exercises the lost / re-acquired logic of the tracker.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from numpy.typing import ArrayLike

from graspkit.errors import ConfigError
from graspkit.perception.camera import CameraIntrinsics
from graspkit.perception.render import Renderer
from graspkit.perception.sensor import SensorConfig
from graspkit.transforms import invert, make_transform, rpy_to_matrix
from graspkit.typed import FloatArray, Transform

#: radius of the pipe of the sequence [m]
PIPE_RADIUS = 0.25
#: height of the pipe's axis above the ground [m]
PIPE_AXIS_HEIGHT = 0.3
#: length of the pipe [m]
PIPE_LENGTH = 3.0
#: colours (RGB in [0, 1]) of the sequence's surfaces
OBJECT_COLOUR = (0.95, 0.6, 0.1)
PIPE_COLOUR = (0.55, 0.56, 0.6)  #: the pipe's colour (RGB in [0, 1])
GROUND_COLOUR = (0.33, 0.4, 0.28)  #: the ground's colour (RGB in [0, 1])
#: keyframes (time [s], position along the pipe [m]) of the object, eased with cosines
_KEYS = np.array([(0.0, -0.12), (6.0, 0.12), (10.0, -0.05), (13.0, 0.62), (16.0, 0.62), (19.0, 0.05), (25.0, -0.10)])


@dataclass(frozen=True, kw_only=True)
class Sequence:
    """Ground truth of a synthetic sequence.

    Attributes:
        stamps: (n,) frame times [s].
        T_world_object: (n, 4, 4) object poses in the world.
        T_camera_world: (4, 4) static camera pose (world → camera optical frame).
        T_camera_object: (n, 4, 4) object poses in the camera frame (what a tracker estimates).
    """

    stamps: FloatArray
    T_world_object: FloatArray
    T_camera_world: Transform
    T_camera_object: FloatArray

    def __post_init__(self) -> None:
        for name in ("stamps", "T_world_object", "T_camera_world", "T_camera_object"):
            getattr(self, name).setflags(write=False)

    def __len__(self) -> int:
        return len(self.stamps)


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> Transform:
    """``T_world_camera`` of an optical-frame camera (z forward, x right, y down) at ``eye`` facing ``target``."""
    z = np.asarray(target, dtype=float) - np.asarray(eye, dtype=float)
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        raise ConfigError("look_at.up", "the viewing direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    return make_transform(np.column_stack([x, np.cross(z, x), z]), eye)


#: placements of the pipe sequence's static camera (:func:`pipe_camera`)
VIEWS = ("side", "above")


def pipe_camera(view: str = "side") -> Transform:
    """``T_camera_world`` of the sequence's static camera.

    ``side``: 0.64 m from the pipe top, 45° down from the side (+x), the view of Fig. 13.
    ``above``: 0.55 m straight above the pipe top, image x across the pipe: the view of a UAV's
    camera looking at the object before a grasp, its arms in front of it (what ``--arms`` uses).
    """
    top = PIPE_AXIS_HEIGHT + PIPE_RADIUS
    if view == "side":
        return invert(look_at(np.array([0.45, 0.0, top + 0.5]), np.array([0.0, 0.0, top + 0.05])))
    if view == "above":
        return invert(look_at(np.array([0.0, 0.0, top + 0.55]), np.array([0.0, 0.0, top]), up=(0.0, 1.0, 0.0)))
    raise ConfigError("trajectory.view", f"unknown view {view!r}; valid: {', '.join(VIEWS)}")


def resting_height(vertices: ArrayLike | None = None) -> float:
    """Height [m] of the object's origin above the pipe axis when its lowest points touch the pipe.

    The object's x axis runs across the pipe, its y axis along it; a vertex ``(x, z)`` with
    ``|x| < R`` must stay outside the pipe, ``x² + (z + h)² >= R²``. Without vertices: the flat
    bottom of the bundled tracked crawler (z = 0) with its tracks 0.1 m off the centre line.
    """
    if vertices is None:
        return PIPE_RADIUS - (PIPE_RADIUS - np.sqrt(PIPE_RADIUS**2 - 0.1**2))
    v = np.asarray(vertices, dtype=float)
    over = np.abs(v[:, 0]) < PIPE_RADIUS
    if not np.any(over):
        raise ConfigError("trajectory.vertices", "the object does not lie over the pipe (all |x| >= R)")
    return float(np.max(np.sqrt(PIPE_RADIUS**2 - v[over, 0] ** 2) - v[over, 2]))


def pipe_trajectory(seconds: float = 25.0, rate: float = 30.0, start: float = 0.0, *,
                    vertices: ArrayLike | None = None, view: str = "side") -> Sequence:  # fmt: skip
    """Object poses along the pipe at ``rate`` [Hz] from ``start`` for ``seconds`` [s].

    ``vertices`` (V, 3) of the object (its frame) set how high it rides (:func:`resting_height`);
    ``view`` picks the camera (:func:`pipe_camera`).
    """
    if seconds <= 0 or rate <= 0:
        raise ConfigError("trajectory.seconds", f"seconds and rate must be > 0, got {seconds}, {rate}")
    t = start + np.arange(int(round(seconds * rate))) / rate
    y = _eased(t)
    roll_around_pipe = 0.15 * np.sin(2 * np.pi * t / 7.0)  # [rad] about the pipe axis
    yaw = 0.08 * np.sin(2 * np.pi * t / 5.0)
    height = resting_height(vertices)
    T_axis = make_transform(None, [0.0, 0.0, PIPE_AXIS_HEIGHT])
    around = make_transform(rpy_to_matrix(np.stack([np.zeros_like(t), roll_around_pipe, np.zeros_like(t)], -1)))
    along = make_transform(
        rpy_to_matrix(np.stack([np.zeros_like(t), np.zeros_like(t), yaw], -1)),
        np.stack([np.zeros_like(t), y, np.full_like(t, height)], -1),
    )
    T_wo = T_axis @ around @ along
    T_cw = pipe_camera(view)
    return Sequence(stamps=t, T_world_object=T_wo, T_camera_world=T_cw, T_camera_object=T_cw @ T_wo)


def pipe_renderer(
    mesh: trimesh.Trimesh,
    camera: CameraIntrinsics,
    *,
    colour: tuple[float, float, float] = OBJECT_COLOUR,
    sensor: SensorConfig | None = None,
    robot: object = None,
    seed: int = 0,
) -> Renderer:
    """Renderer of the pipe scene with ``mesh`` as its one moving object (and the robot, if given)."""
    ground = trimesh.creation.box((6.0, 6.0, 0.02))
    pipe = trimesh.creation.cylinder(radius=PIPE_RADIUS, height=PIPE_LENGTH, sections=96)
    background = [
        (ground, GROUND_COLOUR, make_transform(None, [0.0, 0.0, -0.01])),
        (pipe, PIPE_COLOUR, make_transform(rpy_to_matrix([np.pi / 2, 0.0, 0.0]), [0.0, 0.0, PIPE_AXIS_HEIGHT])),
    ]
    return Renderer(camera, [(mesh, colour)], background, sensor=sensor, robot=robot, seed=seed)


def arm_sweep(robot: Any, stamps: ArrayLike, period: float = 6.0) -> FloatArray:
    """Joints ``(n, nq)`` of both arms sweeping through the camera's view at times ``stamps`` [s].

    Each gripper travels back and forth across the image, from its own side (the left arm on the
    image's right, the body's left) toward the centre and a little past it, at 0.30–0.42 m from
    the camera and up and down the image by ±3 cm, the two arms a quarter period apart: the
    targets are points in the robot's own camera frame, reached by position IK warm-started along
    the sweep, so it holds for any camera mount in front of the arms (the bundled aerial robots:
    in front of the pipe sequence's object, which sits 0.55–0.64 m from the camera). A target an
    arm cannot reach leaves it where the previous one took it.
    """
    from graspkit.ik import IKTask, solve_ik
    from graspkit.transforms import transform_points

    t = np.asarray(stamps, dtype=float)
    Q = np.tile(np.asarray(robot.home, dtype=float), (len(t), 1))
    T_body_camera = robot.frame_pose(robot.camera_frame, robot.home) if robot.camera_frame else np.eye(4)
    q = np.asarray(robot.home, dtype=float).copy()
    for i, ti in enumerate(t):
        for k, arm in enumerate(robot.arm_names):
            side = -1.0 if k % 2 == 0 else 1.0  # image x is the body's right: the left arm enters from x < 0
            phase = 2 * np.pi * ti / period + k * np.pi / 2
            p_camera = [side * (0.05 + 0.08 * np.cos(phase)), 0.03 * np.sin(2 * phase), 0.30 + 0.04 * np.sin(phase)]
            goal = make_transform(None, transform_points(T_body_camera, [p_camera])[0])
            result = solve_ik(robot, arm, goal, q, task=IKTask(T_body_target=goal, mode="position"), restarts=0,
                              max_iters=60)  # fmt: skip
            if result.converged:
                q = robot.with_arm(q, arm, np.asarray(result.q)[robot.arm_q_indices(arm)])
        Q[i] = q
    return np.clip(Q, robot.lower, robot.upper)


def _eased(t: FloatArray) -> FloatArray:
    """Position along the pipe: cosine easing between keyframes, held after the last one."""
    k = np.clip(np.searchsorted(_KEYS[:, 0], t, side="right") - 1, 0, len(_KEYS) - 2)
    t0, t1 = _KEYS[k, 0], _KEYS[k + 1, 0]
    y0, y1 = _KEYS[k, 1], _KEYS[k + 1, 1]
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return y0 + (y1 - y0) * (1 - np.cos(np.pi * s)) / 2
