"""The perception estimate source of the simulators: timing, drops, the body frame, bad calls.

References: the true poses passed in, the sensor's own delivery record, and the capture times.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graspkit.errors import ConfigError
from graspkit.mesh import load_mesh
from graspkit.perception.sensor import SensorConfig
from graspkit.perception.source import perception_source
from graspkit.robot import load_robot
from graspkit.transforms import make_transform, pose_from_xyz_rpy

#: a hover pose where the camera sees the whole tracked crawler (the camera-scored hover pose,
#: docs/perception.md)
T_BODY_OBJECT = pose_from_xyz_rpy((0.50, 0.0, -0.45, 0.0, 0.0, np.pi / 2))


@pytest.fixture(scope="module")
def robot():
    return load_robot("aerial_dual_arm_4dof")


def _run(robot, sensor: SensorConfig, seconds: float = 0.6, **kwargs):
    mesh = load_mesh("tracked_crawler")
    source = perception_source(robot, mesh, T_BODY_OBJECT, support="ground", sensor=sensor, seed=3, **kwargs)
    T_body_camera = robot.frame_pose(robot.camera_frame, robot.home)
    got = []
    dt = 1 / 90.0
    for k in range(int(seconds / dt)):
        t = k * dt
        T_world_body = make_transform(None, [0.01 * np.sin(2 * np.pi * t), 0.0, 0.0])  # the UAV sways
        T_body_object = np.linalg.inv(T_world_body) @ T_BODY_OBJECT  # the object is still in the world
        for stamp, T in source.poll(t, dt, T_body_object, T_body_camera, q=robot.home, T_world_body=T_world_body):
            truth = np.linalg.inv(make_transform(None, [0.01 * np.sin(2 * np.pi * stamp), 0.0, 0.0])) @ T_BODY_OBJECT
            got.append((t, stamp, np.linalg.norm(T[:3, 3] - truth[:3, 3])))
    return source, got


def test_estimates_arrive_after_the_sensor_latency_in_the_body_frame_within_5_mm(robot) -> None:
    sensor = dataclasses.replace(SensorConfig.d435(), frame_drop=0.0)
    source, got = _run(robot, sensor)
    assert source.frames == 18 and len(got) >= 14  # the last frames are still in flight at the end
    for t, stamp, err in got:
        assert t - stamp >= sensor.latency + 0.01 - 1e-9  # sensor latency + processing time
        assert err < 0.005
    stamps = [s for _, s, _ in got]
    assert stamps == sorted(stamps)
    summary = source.summary(0.2)
    assert summary["frames"] == 18 and summary["frames_after_near"] == 12
    assert summary["rmse_position_after_near"] < 0.005


def test_dropped_frames_are_never_delivered(robot) -> None:
    sensor = dataclasses.replace(SensorConfig.d435(), frame_drop=0.4)
    source, got = _run(robot, sensor)
    delivered = {round(t, 6) for t, d, _, _ in source.log if d}
    assert 0 < len(delivered) < source.frames
    assert {round(s, 6) for _, s, _ in got} <= delivered
    assert source.summary()["dropped"] == source.frames - len(delivered)


def test_a_call_without_the_joints_or_the_body_pose_is_refused_by_name(robot) -> None:
    source = perception_source(robot, load_mesh("tracked_crawler"), T_BODY_OBJECT, support="ground")
    T_bc = robot.frame_pose(robot.camera_frame, robot.home)
    with pytest.raises(ConfigError, match="q="):
        source.poll(0.0, 0.01, T_BODY_OBJECT, T_bc, T_world_body=np.eye(4))
    with pytest.raises(ConfigError, match="T_world_body"):
        source.poll(0.0, 0.01, T_BODY_OBJECT, T_bc, q=robot.home)


def test_the_kinematic_loop_runs_on_rendered_frames_from_frame_to_servo(robot) -> None:
    """simulate(perception=True): rendered frames → detector → crop → ICP → EKF → mission → servo."""
    from graspkit.demo import ScenarioConfig, load_database, simulate
    from graspkit.simulator import SimConfig

    db = load_database("tracked_crawler", "strong")
    scenario = ScenarioConfig(object_pose=(0.50, 0.0, -0.45, 0.0, 0.0, np.pi / 2))   # the camera-scored hover pose
    result, plan = simulate(robot, db, scenario, episodes=1, seed=0, perception=True,
                            config=SimConfig(duration=1.5, record=True))  # fmt: skip
    episode = result.episodes[0]
    p = episode.perception
    assert p is not None and p["frames"] >= 40          # 30 Hz over 1.5 s, from the source's own log
    assert np.isfinite(episode.t_near) and p["found_share_after_near"] >= 0.8
    assert p["rmse_position_after_near"] < 0.01 and p["rmse_orientation_deg_after_near"] < 3.0
    assert 0 < episode.estimates <= p["found"]        # the found frames delivered by the end
    # the servo moved the arms on those estimates, towards the first grasp's approaching poses
    q = np.asarray(episode.trace["q"])
    for arm, g in plan.grasps[0].arms.items():
        idx = robot.arm_q_indices(arm)
        gap = np.linalg.norm(q[:, idx] - g.q_approach, axis=1)
        assert gap.min() < 0.5 * gap[0]
