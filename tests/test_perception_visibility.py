"""Visibility score and the `near` gate of the UAV's tracking module.

References: brute force over the corners of the oscillation box (the worst case of a point's
image position is at a corner), the analytic field-of-view edge, Embree ray casting for the
share of the object the arms hide, and the mission's own transition table.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspkit.errors import ConfigError
from graspkit.mission import Mission, UavState
from graspkit.perception.camera import CameraIntrinsics
from graspkit.perception.robot_view import RobotView
from graspkit.perception.visibility import VisibilityGate, VisibilityModel
from graspkit.robot import load_robot
from graspkit.transforms import make_transform

CAMERA = CameraIntrinsics.d435()
CUBE = trimesh.creation.box((0.04, 0.04, 0.04))


def _inside(points: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    uv = camera.project(points)
    return (points[:, 2] > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= camera.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= camera.height - 0.5)


def test_in_view_equals_brute_force_over_the_corners_of_the_oscillation_box() -> None:
    model = VisibilityModel(CAMERA, trimesh.creation.box((0.3, 0.25, 0.08)), n_points=1500)
    rng = np.random.default_rng(4)
    a = 0.02
    corners = np.array([[sx, sy, sz] for sx in (-a, a) for sy in (-a, a) for sz in (-a, a)])
    for _ in range(10):
        T = make_transform(None, [rng.uniform(-0.15, 0.15), rng.uniform(-0.12, 0.12), rng.uniform(0.35, 0.7)])
        p = model.points @ T[:3, :3].T + T[:3, 3]
        # moving the camera by d moves the points by −d in its frame
        brute = np.all([_inside(p - d, CAMERA) for d in corners], axis=0).mean()
        assert model.score(T, oscillation=a).in_view == pytest.approx(brute, abs=1e-12)


def test_a_small_cube_leaves_the_view_where_the_tilt_and_oscillation_margins_say() -> None:
    model = VisibilityModel(CAMERA, CUBE, n_points=400)
    z, a, theta = 0.5, 0.02, np.radians(2.0)
    right = np.arctan((CAMERA.width - 0.5 - CAMERA.cx) / CAMERA.fx)
    # the cube's far corner is at x + 0.02; it stays in view while atan((x + 0.02 + a) / (z − 0.02 − a)) + θ <= right
    x_edge = np.tan(right - theta) * (z - 0.02 - a) - 0.02 - a
    inside = model.score(make_transform(None, [x_edge - 1e-4, 0.0, z]), oscillation=a, attitude=theta)
    outside = model.score(make_transform(None, [x_edge + 2e-3, 0.0, z]), oscillation=a, attitude=theta)
    assert inside.in_view == 1.0 and inside.ok
    assert outside.in_view < 1.0 and not outside.ok
    assert model.score(make_transform(None, [x_edge + 2e-3, 0.0, z])).in_view == 1.0  # no margin: still inside


@pytest.fixture(scope="module")
def robot():
    return load_robot("aerial_dual_arm_4dof")


def _grippers_in_view(robot) -> np.ndarray:
    """Joints that put each TCP 0.3 m out along the camera's view, 6 cm left and right of its axis
    (position IK from home), whatever the camera's pitch."""
    from graspkit.ik import IKTask, solve_ik
    from graspkit.transforms import transform_points

    T_body_camera = robot.frame_pose(robot.camera_frame, robot.home)
    q = robot.home.copy()
    for arm, side in zip(robot.arm_names, (-0.06, 0.06)):  # image x is the body's right
        goal = make_transform(None, transform_points(T_body_camera, [[side, 0.0, 0.3]])[0])
        result = solve_ik(robot, arm, goal, q, task=IKTask(T_body_target=goal, mode="position"))
        assert result.converged, arm
        q = robot.with_arm(q, arm, np.asarray(result.q)[robot.arm_q_indices(arm)])
    return q


def test_the_share_the_arms_hide_matches_embree_ray_casting(robot) -> None:
    view = RobotView(robot)
    plate = trimesh.creation.box((0.3, 0.3, 0.01))
    T_camera_object = make_transform(None, [0.0, 0.05, 0.55])
    q = _grippers_in_view(robot)
    model = VisibilityModel(CAMERA, plate, view, resolution=0.5)
    got = model.score(T_camera_object, configurations=[q, robot.home])
    # reference: first hits along each pixel ray of the half-resolution camera
    cam = CAMERA.scaled(0.5)
    parts = [trimesh.Trimesh(p.vertices, p.faces, process=False).apply_transform(T) for p, T in zip(view.parts, view.poses(q))]
    arms = trimesh.util.concatenate(parts)
    obj = plate.copy().apply_transform(T_camera_object)
    rays = cam.unit_rays
    hit_obj = np.full(len(rays), np.inf)
    loc, idx, _ = obj.ray.intersects_location(np.zeros_like(rays), rays, multiple_hits=False)
    hit_obj[idx] = loc[:, 2]
    hit_arm = np.full(len(rays), np.inf)
    loc, idx, _ = arms.ray.intersects_location(np.zeros_like(rays), rays, multiple_hits=False)
    hit_arm[idx] = loc[:, 2]
    seen = np.isfinite(hit_obj)
    expected = 1.0 - np.count_nonzero(hit_arm[seen] < hit_obj[seen]) / seen.sum()
    assert expected < 0.9  # the arms do hide part of the plate
    assert got.unoccluded == pytest.approx(expected, abs=0.01)
    assert got.worst == 0  # the home pose hides less
    assert model.score(T_camera_object, configurations=[robot.home]).unoccluded > got.unoccluded


def test_bad_arguments_are_refused_by_name() -> None:
    model = VisibilityModel(CAMERA, CUBE, n_points=100)
    with pytest.raises(ConfigError, match="robot_view"):
        model.score(np.eye(4), configurations=[np.zeros(3)])
    with pytest.raises(ConfigError, match="oscillation"):
        model.score(np.eye(4), oscillation=-1.0)


def _tracking_mission() -> Mission:
    m = Mission()
    for signal in ("start", "take_off_done", "reached", "found", "grasps_ready"):
        m.emit(signal, 0.0)
    assert m.uav.state is UavState.TRACKING and m.planner.state.value == "servoing"
    return m


def test_the_tracking_module_sends_near_only_when_the_object_is_in_position() -> None:
    m = _tracking_mission()
    assert m.track(0.1, False) == [] and m.planner.state.value == "servoing"
    sent = m.track(0.2, True)
    assert any(tr.signal.value == "near" and tr.machine == "planner" for tr in sent)
    assert m.planner.state.value == "approaching" and m.arms.state.value == "moving"
    assert m.track(0.3, True) == []  # once per track


def test_the_gate_needs_the_object_in_view_of_the_robots_camera(robot) -> None:
    mesh = trimesh.creation.box((0.12, 0.12, 0.05))
    model = VisibilityModel.for_robot(robot, mesh)
    gate = VisibilityGate(robot, model, oscillation=0.02, attitude=0.01)
    T_body_camera = robot.frame_pose(robot.camera_frame, robot.home)
    below = T_body_camera @ make_transform(None, [0.0, 0.0, 0.5])  # on the optical axis, 0.5 m ahead
    aside = T_body_camera @ make_transform(None, [0.3, 0.0, 0.5])  # 31° off the axis: out of view
    assert gate.in_position(0.0, below, robot.home) and gate.last.in_view == 1.0
    assert not gate.in_position(0.0, aside, robot.home)


# --- the hover search's camera-visibility score (pose_score of search_hover) ----------------------


def _seen_share(robot, mesh_points: np.ndarray, T_body_object: np.ndarray, a: float, theta: float) -> float:
    """Brute force: the share of points inside the image for every corner of the oscillation box
    and each tilt of ±θ about the camera's x and y axes (projected with the intrinsics)."""
    from graspkit.transforms import invert, rpy_to_matrix

    T = invert(robot.frame_pose(robot.camera_frame, robot.home)) @ T_body_object
    p = mesh_points @ T[:3, :3].T + T[:3, 3]
    corners = [np.array([sx, sy, sz]) for sx in (-a, a) for sy in (-a, a) for sz in (-a, a)]
    tilts = [rpy_to_matrix(r) for r in ([0, 0, 0], [theta, 0, 0], [-theta, 0, 0], [0, theta, 0], [0, -theta, 0])]
    inside = np.ones(len(p), bool)
    for d in corners:
        for R in tilts:  # the camera turned by R sees the points turned by R^T
            inside &= _inside((p - d) @ R, CAMERA)
    return float(inside.mean())


@pytest.fixture(scope="module")
def tracked():
    from graspkit.demo import load_database

    return load_database("tracked_crawler", "strong")


def test_the_hover_score_is_the_share_in_view_and_zero_where_the_camera_loses_the_object(robot, tracked) -> None:
    from graspkit.perception.visibility import HoverVisibility
    from graspkit.transforms import pose_from_xyz_rpy

    score = HoverVisibility.for_robot(robot, tracked.mesh(), oscillation=0.02, attitude=0.01)
    points = score.model.points
    T_body_camera = robot.frame_pose(robot.camera_frame, robot.home)
    centre = np.asarray(tracked.mesh().trimesh.bounds).mean(axis=0)

    def at(angle: float, distance: float = 0.6) -> np.ndarray:
        """The upright object centred on a ray turned ``angle`` from the optical axis toward the
        image's bottom (the camera's y), ``distance`` from the camera: whatever its pitch."""
        ray = T_body_camera[:3, :3] @ np.array([0.0, np.sin(angle), np.cos(angle)])
        return pose_from_xyz_rpy([*(T_body_camera[:3, 3] + distance * ray - centre), 0.0, 0.0, 0.0])

    ahead, aside = at(0.0), at(np.radians(50.0))
    assert score(robot, ahead) == pytest.approx(1.0) and _seen_share(robot, points, ahead, 0.02, 0.01) == 1.0
    assert score(robot, aside) == 0.0 and _seen_share(robot, points, aside, 0.02, 0.01) < 0.6
    # between the two, the factor is 0 exactly where brute force finds more than 1 % outside
    factors = []
    for angle in np.radians(np.linspace(0.0, 30.0, 9)):
        T = at(angle)
        factor, brute = score(robot, T), _seen_share(robot, points, T, 0.02, 0.0)
        factors.append(factor)
        if brute < 0.99:                      # the model's tilt margin is conservative: it may refuse more
            assert factor == 0.0
        if factor > 0:
            assert brute >= 0.99
    assert factors[0] > 0 and factors[-1] == 0.0   # the sweep crosses the edge of the view


def test_the_hover_search_with_the_visibility_score_returns_poses_the_camera_sees(robot, tracked) -> None:
    from graspkit.perception.visibility import HoverVisibility
    from graspkit.planner import search_hover

    score = HoverVisibility.for_robot(robot, tracked.mesh(), oscillation=0.02, attitude=0.01)
    plain = search_hover(robot, tracked, "ground")
    seen = search_hover(robot, tracked, "ground", pose_score=score)
    assert plain.best is not None and seen.best is not None
    # the reach-only best pose leaves the crawler partly out of the image; the scored one does not
    assert _seen_share(robot, score.model.points, plain.best.T_body_object, 0.02, 0.01) < 0.99
    for pose in seen.poses:
        assert pose.dual_grasps > 0 and pose.pose_score > 0
        assert _seen_share(robot, score.model.points, pose.T_body_object, 0.02, 0.01) >= 0.99
    # the approach poses of the chosen plan's first grasp, scored by hand
    grasp = seen.best.plan.grasps[0]
    q = robot.home.copy()
    for arm, g in grasp.arms.items():
        q = robot.with_arm(q, arm, g.q_approach)
    by_hand = score.model.score_in_body(seen.best.T_body_object, robot.home, oscillation=0.02, attitude=0.01,
                                        configurations=[q])  # fmt: skip
    assert score.unoccluded(robot, seen.best.T_body_object, grasp).unoccluded == pytest.approx(by_hand.unoccluded, abs=1e-12)
    assert 0.0 < by_hand.unoccluded <= 1.0


def test_simulate_with_the_camera_picks_a_visible_hover_pose_or_says_none_is(robot, tracked) -> None:
    from graspkit.demo import ScenarioConfig, load_database, resolve_scenario
    from graspkit.perception.visibility import HoverVisibility

    scenario, search = resolve_scenario(robot, tracked, ScenarioConfig(object_pose=None), visibility=True)
    assert search is not None
    score = HoverVisibility.for_robot(robot, tracked.mesh(), oscillation=scenario.oscillation, attitude=scenario.attitude)
    chosen = scenario.T_body_object
    assert score(robot, chosen) > 0
    plan = next(p.plan for p in search.poses if np.allclose(p.T_body_object, chosen))
    assert score.unoccluded(robot, chosen, plan.grasps[0]).ok
    # the paper's crawler (0.27 m across) too, with the camera pitched forward (straight down it
    # was never wholly in view where the 4-DoF arms have dual grasps)
    crawler = load_database("crawler", "strong")
    scenario, search = resolve_scenario(robot, crawler, ScenarioConfig(object_pose=None), visibility=True)
    score = HoverVisibility.for_robot(robot, crawler.mesh(), oscillation=scenario.oscillation, attitude=scenario.attitude)
    assert search is not None and score(robot, scenario.T_body_object) > 0
    # a sway no view margin absorbs leaves no pose: a clear error
    with pytest.raises(ConfigError, match="camera sees"):
        resolve_scenario(robot, crawler, ScenarioConfig(object_pose=None, oscillation=0.3), visibility=True)


def test_hover_cli_with_the_camera_prints_the_view_of_each_pose(capsys) -> None:
    import json

    from graspkit.cli import main

    assert main(["hover", "tracked_crawler", "--camera", "--top", "1", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["poses"][0]
    assert row["dual_grasps"] > 0 and row["camera"]["in_view"] >= 0.99 and 0.7 <= row["camera"]["unoccluded"] <= 1.0
    assert main(["hover", "crawler", "--camera", "--oscillation", "0.3", "--top", "1"]) == 1
    assert "whole object in the camera's view" in capsys.readouterr().out
