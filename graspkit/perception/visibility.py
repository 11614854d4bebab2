"""Camera visibility of an object from a hover pose: in the field of view, not hidden by the arms.

The tracker needs the whole object in the image while the UAV oscillates, and the arms at their
approaching poses must not hide too much of it (paper Fig. 6b: the UAV's tracking module sends
``near`` only when the object is in a position to be grasped). :class:`VisibilityModel` scores a
pose ``T_camera_object``:

- **in view**: the share of the object's surface points that stay inside the image for every
  displacement of the camera within the oscillation box ``±a`` per axis and every tilt up to the
  attitude amplitude ``θ``: a point at ``(x, y, z)`` is kept when
  ``atan((|x| + a) / (z − a)) + θ`` is within the image's half-angle on its side (and the same
  for ``y``), and ``z ± a`` within the depth range;
- **unoccluded**: the share of the object's pixels (the object rasterised alone) that no arm
  covers, for the worst of the given joint configurations (the approaching poses of the grasp);
- ``score = in_view × unoccluded`` and ``ok`` when both pass their thresholds.

The object is drawn at a quarter of the camera's resolution by default (occlusion shares change
little with resolution, and a score then costs about a millisecond per configuration), so a hover
search can call it for every candidate pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh

from graspkit.errors import ConfigError
from graspkit.mesh import even_surface_samples
from graspkit.perception.camera import CameraIntrinsics
from graspkit.perception.raster import ZBuffer
from graspkit.transforms import invert
from graspkit.typed import FloatArray, Transform


@dataclass(frozen=True, kw_only=True)
class Visibility:
    """Visibility of an object from one pose.

    Attributes:
        in_view: share of the object's surface points inside the image in the worst case of the
            oscillation, in [0, 1].
        unoccluded: share of the object's pixels no arm hides, worst configuration, in [0, 1].
        score: ``in_view × unoccluded``.
        ok: both shares reach their thresholds.
        worst: index of the configuration that hides the most (None without configurations).
    """

    in_view: float
    unoccluded: float
    score: float
    ok: bool
    worst: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly fields."""
        return {"in_view": round(self.in_view, 4), "unoccluded": round(self.unoccluded, 4),
                "score": round(self.score, 4), "ok": self.ok, "worst": self.worst}  # fmt: skip


class VisibilityModel:
    """Scores how well a camera sees an object (and how much the arms hide it).

    Args:
        camera: intrinsics of the camera.
        mesh: the object's mesh (a ``trimesh.Trimesh`` or anything with ``.trimesh``), object frame.
        robot_view: a :class:`~graspkit.perception.robot_view.RobotView` to test occlusion by
            the arms, or None.
        resolution: scale of the occlusion raster relative to ``camera``.
        n_points: surface samples for the field-of-view test.
        min_in_view: threshold of ``in_view`` for ``ok``.
        min_unoccluded: threshold of ``unoccluded`` for ``ok``.
    """

    def __init__(
        self,
        camera: CameraIntrinsics,
        mesh: Any,
        robot_view: Any = None,
        *,
        resolution: float = 0.25,
        n_points: int = 2000,
        min_in_view: float = 0.99,
        min_unoccluded: float = 0.7,
    ) -> None:
        if not (0 <= min_in_view <= 1 and 0 <= min_unoccluded <= 1):
            raise ConfigError("visibility.thresholds", f"need values in [0, 1], got {min_in_view}, {min_unoccluded}")
        tm: trimesh.Trimesh = getattr(mesh, "trimesh", mesh)
        self.camera = camera
        self.raster_camera = camera.scaled(resolution)
        self.robot_view = robot_view
        self.min_in_view, self.min_unoccluded = float(min_in_view), float(min_unoccluded)
        self.vertices = np.asarray(tm.vertices, dtype=float)
        self.faces = np.asarray(tm.faces, dtype=np.int64)
        points, _ = even_surface_samples(tm, n_points, seed=0)
        self.points: FloatArray = np.vstack([np.asarray(points, dtype=float), self.vertices[:: max(1, len(self.vertices) // 500)]])

    @classmethod
    def for_robot(cls, robot: Any, mesh: Any, camera: CameraIntrinsics | None = None, **kwargs: Any) -> VisibilityModel:
        """The model of a robot's own camera (D435 by default) with its arms as occluders."""
        from graspkit.perception.robot_view import RobotView

        return cls(CameraIntrinsics.d435() if camera is None else camera, mesh, RobotView(robot), **kwargs)

    def score(
        self,
        T_camera_object: Transform,
        *,
        oscillation: float = 0.0,
        attitude: float = 0.0,
        configurations: Sequence[FloatArray] = (),
    ) -> Visibility:
        """Visibility of the object at ``T_camera_object``.

        Args:
            T_camera_object: (4, 4) object pose in the camera's optical frame.
            oscillation: amplitude of the camera's displacement per axis [m].
            attitude: amplitude of the camera's tilt [rad].
            configurations: robot joint vectors ``q`` (e.g. the grasp's approaching poses) whose
                arms must not hide the object; needs ``robot_view``.
        """
        if oscillation < 0 or attitude < 0:
            raise ConfigError("visibility.oscillation", f"amplitudes must be >= 0, got {oscillation}, {attitude}")
        if configurations and self.robot_view is None:
            raise ConfigError("visibility.configurations", "occlusion by the arms needs a robot_view")
        T = np.asarray(T_camera_object, dtype=float)
        in_view = self._in_view(T, float(oscillation), float(attitude))
        unoccluded, worst = 1.0, None
        if configurations:
            shares = self._unoccluded(T, configurations)
            worst = int(np.argmin(shares))
            unoccluded = float(shares[worst])
        ok = in_view >= self.min_in_view and unoccluded >= self.min_unoccluded
        return Visibility(in_view=in_view, unoccluded=unoccluded, score=in_view * unoccluded, ok=ok, worst=worst)

    def score_in_body(self, T_body_object: Transform, q: FloatArray, **kwargs: Any) -> Visibility:
        """As :meth:`score` with the object in the robot's body frame, the camera posed at joints ``q``."""
        if self.robot_view is None:
            raise ConfigError("visibility.robot_view", "score_in_body needs a robot_view")
        return self.score(self.robot_view.T_camera_body(q) @ np.asarray(T_body_object, dtype=float), **kwargs)

    # --- internals -------------------------------------------------------------------------------

    def _in_view(self, T: Transform, a: float, theta: float) -> float:
        cam = self.camera
        p = self.points @ T[:3, :3].T + T[:3, 3]
        z = p[:, 2] - a
        ok = (z > 1e-6) & (p[:, 2] - a >= cam.min_depth) & (p[:, 2] + a <= cam.max_depth)
        zs = np.where(ok, z, 1.0)
        # half-angles of the image on each side (pixel centres 0..w-1, borders half a pixel out)
        left, right = np.arctan((cam.cx + 0.5) / cam.fx), np.arctan((cam.width - 0.5 - cam.cx) / cam.fx)
        top, bottom = np.arctan((cam.cy + 0.5) / cam.fy), np.arctan((cam.height - 0.5 - cam.cy) / cam.fy)
        ax = np.arctan((np.abs(p[:, 0]) + a) / zs) + theta
        ay = np.arctan((np.abs(p[:, 1]) + a) / zs) + theta
        ok &= ax <= np.where(p[:, 0] >= 0, right, left)
        ok &= ay <= np.where(p[:, 1] >= 0, bottom, top)
        return float(np.mean(ok))

    def _unoccluded(self, T: Transform, configurations: Sequence[FloatArray]) -> FloatArray:
        cam = self.raster_camera
        zb = ZBuffer(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
        zb.draw(self.vertices, self.faces, T)
        obj = np.isfinite(zb.depth)
        n = int(obj.sum())
        if n == 0:
            return np.zeros(len(configurations))
        z_obj = zb.depth[obj]
        out = np.empty(len(configurations))
        for i, q in enumerate(configurations):
            robot = self.robot_view.depth(np.asarray(q, dtype=float), cam).ravel()[obj]  # type: ignore[union-attr]
            out[i] = 1.0 - np.count_nonzero(robot < z_obj) / n
        return out


class HoverVisibility:
    """The hover search's camera-visibility score: ``pose_score`` of
    :func:`graspkit.planner.search_hover` (issue 19, paper Fig. 6b).

    Called as ``score(robot, T_body_object)``, it returns the share of the object in view at that
    hover pose for every camera displacement within the oscillation box and tilt up to the
    attitude amplitude (:meth:`VisibilityModel.score`, the camera at ``robot.home``), and 0 when
    that share is below the model's ``min_in_view``: the tracking state never sends ``near``
    there, so the pose is excluded. Occlusion by the arms needs the approaching poses, which only a
    plan has; :meth:`unoccluded` scores a planned grasp's.

    Args:
        model: the :class:`VisibilityModel` of the robot's camera and the object (with a
            ``robot_view`` for :meth:`unoccluded`).
        oscillation: position amplitude of the hover per axis [m].
        attitude: attitude amplitude of the hover [rad].
    """

    def __init__(self, model: VisibilityModel, oscillation: float = 0.0, attitude: float = 0.0) -> None:
        if not (np.isfinite(oscillation) and np.isfinite(attitude) and oscillation >= 0 and attitude >= 0):
            raise ConfigError("visibility.oscillation", f"amplitudes must be finite and >= 0, got {oscillation}, {attitude}")
        self.model = model
        self.oscillation = float(oscillation)
        self.attitude = float(attitude)

    @classmethod
    def for_robot(cls, robot: Any, mesh: Any, oscillation: float = 0.0, attitude: float = 0.0,
                  **kwargs: Any) -> HoverVisibility:  # fmt: skip
        """The score for a robot's own camera and arms (``kwargs`` go to :class:`VisibilityModel`)."""
        return cls(VisibilityModel.for_robot(robot, mesh, **kwargs), oscillation, attitude)

    def _T_camera_body(self, robot: Any) -> Transform:
        if robot.camera_frame is None:
            raise ConfigError("robot.camera_frame", f"robot {robot.name!r} names no camera frame")
        return invert(robot.frame_pose(robot.camera_frame, robot.home))

    def visibility(self, robot: Any, T_body_object: Transform, configurations: Sequence[FloatArray] = ()) -> Visibility:
        """The full :class:`Visibility` of the object at ``T_body_object`` (camera at ``robot.home``)."""
        T = self._T_camera_body(robot) @ np.asarray(T_body_object, dtype=float)
        return self.model.score(T, oscillation=self.oscillation, attitude=self.attitude, configurations=configurations)

    def __call__(self, robot: Any, T_body_object: Transform) -> float:
        """The factor of a hover pose: the in-view share, 0 below ``min_in_view``."""
        in_view = self.visibility(robot, T_body_object).in_view
        return in_view if in_view >= self.model.min_in_view else 0.0

    def unoccluded(self, robot: Any, T_body_object: Transform, grasp: Any) -> Visibility:
        """Visibility with the arms at a planned grasp's approaching poses.

        Args:
            robot: the robot.
            T_body_object: the hover pose.
            grasp: a planned grasp (``graspkit.planner.PlannedGrasp``: ``arms`` maps each arm to
                its ``q_approach``); the other joints stay at ``robot.home``.
        """
        q = np.asarray(robot.home, dtype=float)
        for arm, arm_grasp in grasp.arms.items():
            q = robot.with_arm(q, arm, arm_grasp.q_approach)
        return self.visibility(robot, T_body_object, [q])


class VisibilityGate:
    """The UAV tracking module's check before ``near``: the tracked object is visible enough.

    Used by the simulators (``Episode.near``): at each tick before ``near`` it scores the
    estimated object pose, with the oscillation amplitudes of the hover, against the arms at the
    current grasp's approaching poses (``target.q_approach``, one row per arm of ``target.arms``;
    without them only the field of view is checked).

    Args:
        robot: the robot (its camera frame, ``with_arm`` to build the approaching configurations).
        model: the :class:`VisibilityModel` of the robot's camera and the object.
        oscillation: position amplitude of the hover per axis [m].
        attitude: attitude amplitude of the hover [rad].
    """

    def __init__(self, robot: Any, model: VisibilityModel, oscillation: float = 0.0, attitude: float = 0.0) -> None:
        self.robot = robot
        self.model = model
        self.oscillation = float(oscillation)
        self.attitude = float(attitude)
        self.last: Visibility | None = None

    def in_position(self, t: float, T_body_object: Transform, q: FloatArray, target: Any = None) -> bool:
        """Whether the object at ``T_body_object`` (an estimate) is in view and not hidden at ``t`` [s]."""
        configurations = []
        q_approach = getattr(target, "q_approach", None)
        if target is not None and q_approach is not None:
            qa = np.asarray(q, dtype=float)
            for arm, row in zip(target.arms, q_approach):
                qa = self.robot.with_arm(qa, arm, row)
            configurations.append(qa)
        self.last = self.model.score_in_body(T_body_object, q, oscillation=self.oscillation, attitude=self.attitude,
                                             configurations=configurations)  # fmt: skip
        return self.last.ok
