"""The robot in its own frames: visual meshes posed from the joints, the robot mask, occlusion.

References: yourdfpy's forward kinematics and the URDF's visual origins (a second parser), the
renderer's ground-truth labels, and a scripted occluder with known timing.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
import yourdfpy

from graspkit.mesh import load_mesh
from graspkit.perception import tracker as tracker_module
from graspkit.perception.camera import CameraIntrinsics
from graspkit.perception.crop import crop_cloud, robot_pixels
from graspkit.perception.detect import Box, ColourSegmentationDetector
from graspkit.perception.icp import ObjectModel
from graspkit.perception.render import ROBOT, Renderer
from graspkit.perception.robot_view import RobotView
from graspkit.perception.sensor import SensorConfig
from graspkit.perception.tracker import Tracker
from graspkit.perception.trajectory import OBJECT_COLOUR, arm_sweep, pipe_renderer, pipe_trajectory
from graspkit.robot import load_robot
from graspkit.transforms import invert, make_transform

CAMERA = CameraIntrinsics.d435(0.5)


@pytest.fixture(scope="module")
def robot():
    return load_robot("aerial_dual_arm_4dof")


@pytest.fixture(scope="module")
def view(robot):
    return RobotView(robot)


@pytest.fixture(scope="module")
def sweep(robot, view):
    """The bundled tracked crawler on the pipe seen from above, the arms sweeping (3 s at 30 Hz)."""
    mesh = load_mesh("tracked_crawler").trimesh
    seq = pipe_trajectory(3.0, 30.0, vertices=mesh.vertices, view="above")
    Q = arm_sweep(robot, seq.stamps)
    renderer = pipe_renderer(mesh, CAMERA, sensor=SensorConfig.d435(), robot=view, seed=5)
    frames = [renderer.render([T], seq.T_camera_world, q=q, stamp=t) for T, q, t in zip(seq.T_camera_object, Q, seq.stamps)]
    return mesh, seq, Q, frames


def test_part_poses_match_yourdfpy_link_transforms_and_the_urdf_visual_origins(robot, view) -> None:
    ref = yourdfpy.URDF.load(str(robot.urdf_path), load_meshes=False)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = robot.random_configuration(rng)
        ref.update_cfg({j: q[robot.model.joints[robot.joint_id(j)].idx_q] for j in ref.actuated_joint_names})
        T_body_camera = ref.get_transform(frame_to=robot.camera_frame, frame_from="body")
        for part, T in zip(view.parts, view.poses(q)):
            link = ref.link_map[part.frame]
            origin = link.visuals[0].origin if link.visuals[0].origin is not None else np.eye(4)
            expected = invert(T_body_camera) @ ref.get_transform(frame_to=part.frame, frame_from="body") @ origin
            np.testing.assert_allclose(T, expected, atol=1e-9, err_msg=part.name)


def test_the_camera_housing_is_left_out_and_the_arms_and_grippers_are_in(robot, view) -> None:
    frames = {p.frame for p in view.parts}
    assert "camera_link" not in frames
    for arm in robot.arm_names:
        assert f"{arm}_link_2" in frames and f"{arm}_gripper" in frames


def test_the_rendered_robot_occludes_the_object_where_its_silhouette_is_nearer(sweep, view) -> None:
    _, seq, Q, frames = sweep
    k = int(np.argmax([(f.labels == ROBOT).sum() for f in frames]))
    robot_depth = view.depth(Q[k], CAMERA)
    frame = frames[k]
    robot_seen = frame.labels == ROBOT
    assert robot_seen.mean() > 0.1
    np.testing.assert_array_equal(robot_seen, np.isfinite(robot_depth) & (robot_depth <= frame.true_depth * (1 + 1e-6)))
    np.testing.assert_allclose(frame.true_depth[robot_seen], robot_depth[robot_seen], rtol=1e-6)


def test_robot_pixels_never_reach_the_icp(sweep, view, monkeypatch) -> None:
    mesh, seq, Q, frames = sweep
    seen_by_icp: list[tuple[int, np.ndarray]] = []
    real_icp = tracker_module.icp

    def spy(model, scene, T_init, config=None):
        seen_by_icp.append((current[0], scene.points.copy()))
        return real_icp(model, scene, T_init, config)

    monkeypatch.setattr(tracker_module, "icp", spy)
    current = [0]
    tracker = Tracker(ObjectModel.from_mesh(mesh, OBJECT_COLOUR), CAMERA, ColourSegmentationDetector(colour=OBJECT_COLOUR),
                      initial_pose=seq.T_camera_object[0])  # fmt: skip
    rng = np.random.default_rng(0)
    for k, (frame, q) in enumerate(zip(frames, Q)):
        current[0] = k
        tracker.update(frame.rgb, frame.depth, float(seq.stamps[k]), robot_depth=view.depth(view.measured(q, rng), CAMERA))
    assert len(seen_by_icp) >= len(frames)
    occluded_frames = 0
    for k, points in seen_by_icp:
        labels = frames[k].labels
        robot_near = _dilate(labels == ROBOT, 2)  # the robot's pixels and the mixed pixels at its edges
        uv = np.round(CAMERA.project(points)).astype(int)
        assert not robot_near[uv[:, 1], uv[:, 0]].any(), f"frame {k}: a robot pixel reached the ICP"
        occluded_frames += bool((labels == ROBOT).any())
    assert occluded_frames > 10


def test_without_the_mask_the_crop_would_hold_robot_pixels(sweep, view) -> None:
    _, _, Q, frames = sweep
    k = int(np.argmax([(f.labels == ROBOT).sum() for f in frames]))
    frame = frames[k]
    box = Box(0, 0, CAMERA.width, CAMERA.height, 1.0)
    raw = crop_cloud(frame.rgb, frame.depth, box, CAMERA, max_points=3000)
    masked = crop_cloud(frame.rgb, frame.depth, box, CAMERA, max_points=3000, robot_depth=view.depth(Q[k], CAMERA))

    def robot_share(cloud) -> float:
        uv = np.round(CAMERA.project(cloud.points)).astype(int)
        return float((frame.labels[uv[:, 1], uv[:, 0]] == ROBOT).mean())

    assert robot_share(raw) > 0.05 and robot_share(masked) == 0.0


def test_a_surface_clearly_in_front_of_the_robot_is_kept_by_the_mask() -> None:
    depth = np.full((40, 40), 0.8, np.float32)
    robot_depth = np.full((40, 40), np.inf)
    robot_depth[10:30, 10:30] = 0.5  # the arm is at 0.5 m there ...
    depth[10:30, 10:30] = 0.5
    depth[18:22, 18:22] = 0.3  # ... and something at 0.3 m is in front of it
    mask = robot_pixels(depth, robot_depth, Box(0, 0, 40, 40, 1.0), margin_px=2, margin=0.02)
    assert mask[12, 12] and mask[9, 15] and mask[8, 15]  # the arm and its dilated border
    assert not mask[7, 15] and not mask[20, 20]  # beyond the border, and the surface in front


def test_the_tracker_keeps_the_object_through_partial_occlusion(sweep, view) -> None:
    from graspkit.perception.raster import ZBuffer

    mesh, seq, Q, frames = sweep
    tracker = Tracker(ObjectModel.from_mesh(mesh, OBJECT_COLOUR), CAMERA, ColourSegmentationDetector(colour=OBJECT_COLOUR),
                      initial_pose=seq.T_camera_object[0])  # fmt: skip
    found, errors, hidden = [], [], []
    for k, (frame, q) in enumerate(zip(frames, Q)):
        est = tracker.update(frame.rgb, frame.depth, float(seq.stamps[k]), robot_depth=view.depth(q, CAMERA))
        found.append(est.found)
        errors.append(np.linalg.norm(est.T_camera_object[:3, 3] - seq.T_camera_object[k][:3, 3]) if est.found else np.nan)
        alone = ZBuffer(CAMERA.width, CAMERA.height, CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy)
        alone.draw(mesh.vertices, mesh.faces, seq.T_camera_object[k])
        hidden.append(1.0 - (frame.labels == 0).sum() / np.isfinite(alone.depth).sum())
    hidden, errors = np.array(hidden), np.array(errors)
    assert hidden.max() > 0.4  # the arms did hide a good part of the object
    assert np.mean(found) > 0.95
    partly = hidden < 0.3
    assert np.all(np.array(found)[partly]) and np.nanmax(errors[partly]) < 0.005
    assert np.sqrt(np.nanmean(errors**2)) < 0.006


def test_a_scripted_occlusion_makes_the_tracker_report_lost_then_found_again() -> None:
    from graspkit.mission import VisionMachine

    mesh = load_mesh("tracked_crawler").trimesh
    seq = pipe_trajectory(2.0, 15.0, vertices=mesh.vertices, view="above")
    board = trimesh.creation.box((0.5, 0.5, 0.01))  # a grey board passing 0.2 m in front of the camera
    renderer = Renderer(CAMERA, [(mesh, OBJECT_COLOUR), (board, (0.5, 0.5, 0.5))], sensor=SensorConfig.d435(), seed=2)
    hidden = range(8, 20)  # frames during which the board covers the whole view
    tracker = Tracker(ObjectModel.from_mesh(mesh, OBJECT_COLOUR), CAMERA, ColourSegmentationDetector(colour=OBJECT_COLOUR),
                      initial_pose=seq.T_camera_object[0])  # fmt: skip
    vision = VisionMachine()
    vision.handle("start", 0.0)
    found = []
    for k, (t, T) in enumerate(zip(seq.stamps, seq.T_camera_object)):
        board_pose = make_transform(None, [0.0, 0.0, 0.2 if k in hidden else -1.0])  # behind the camera: unseen
        frame = renderer.render([T, board_pose], stamp=float(t))
        est = tracker.update(frame.rgb, frame.depth, float(t))
        if est.found != (vision.state.value == "found"):
            vision.handle("found" if est.found else "lost", float(t))
        found.append(est.found)
    lost_after = tracker.config.lost_after
    assert all(found[: hidden.start])
    assert not any(found[hidden.start + lost_after : hidden.stop])
    assert all(found[hidden.stop + 2 :])  # re-acquired as soon as the board is gone
    states = [tr.to_state.value for tr in vision.history]
    assert states == ["searching", "found", "lost", "found"]


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    out = mask.copy()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            out |= np.roll(np.roll(mask, dy, axis=0), dx, axis=1)
    return out


def _hidden_shares(mesh, seq, frames) -> np.ndarray:
    """Per frame, the share of the object's own pixels (rendered alone) that the robot hides."""
    from graspkit.perception.raster import ZBuffer

    out = []
    for frame, T in zip(frames, seq.T_camera_object):
        alone = ZBuffer(CAMERA.width, CAMERA.height, CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy)
        alone.draw(mesh.vertices, mesh.faces, T)
        out.append(1.0 - (frame.labels == 0).sum() / np.isfinite(alone.depth).sum())
    return np.array(out)


def test_view_consistency_accepts_the_true_pose_behind_the_arms_and_refuses_a_turned_one(sweep) -> None:
    from graspkit.perception.tracker import view_consistency, view_score
    from graspkit.transforms import rpy_to_matrix

    mesh, seq, _, frames = sweep
    k = int(np.argmax(_hidden_shares(mesh, seq, frames)))  # the frame where the arms hide the most of it
    model = ObjectModel.from_mesh(mesh, OBJECT_COLOUR)
    T = seq.T_camera_object[k]
    c = mesh.bounds.mean(axis=0)
    turned = T @ make_transform(None, c) @ make_transform(rpy_to_matrix([0.0, 0.0, np.radians(40)])) @ make_transform(None, -c)
    share, support = view_consistency(model, T, frames[k].depth, CAMERA)
    assert share > 0.9 and support > 50
    assert view_consistency(model, turned, frames[k].depth, CAMERA)[0] < 0.75
    # the view score counts the hidden points against the pose: behind the arms it cannot tell
    assert view_score(model, T, frames[k].depth, CAMERA) < 0.3
