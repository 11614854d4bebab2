"""The servo and the planner against an object and a support that move relative to the body (the
hover oscillation): dampers with the obstacle's velocity, soft dampers, the planner's support
clearance, and the hold probability under execution error."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from graspkit.assets import bundled_database
from graspkit.candidates import finger_contacts, hold_probability
from graspkit.database import GraspDatabase
from graspkit.demo import make_scenes
from graspkit.errors import ConfigError
from graspkit.ik import IKConfig, IKTask
from graspkit.ik.qp import build_qp, qp_step
from graspkit.planner import PlannerConfig, _gripper_of, execution_perturbations, plan_grasps
from graspkit.robot import load_robot
from graspkit.transforms import advance, invert, log_so3, make_transform, pose_from_xyz_rpy


@cache
def _robot(name: str = "aerial_dual_arm_6dof"):
    return load_robot(name)


@cache
def _db(name: str = "box") -> GraspDatabase:
    return GraspDatabase.load(bundled_database(name))


def scene_for(robot, db, support: str, d_safe: float = 0.005):
    """The servo's approach scene with ``support`` under the upright object."""
    return make_scenes(robot, db, d_safe, support=support)[0]


_POSE = (0.375, 0.025, -0.325, 0.0, 0.0, 6.0214)  # the crawler's hover pose for the 4-DoF robot


def _close_to_ground(robot, db, scene, T):
    """A configuration whose left gripper hangs lowest, 5-15 mm above the ground, the rest of the
    arm at least 5 cm above it (room to lift the hand), and the object pose that puts the ground
    there (the object moved 0.6 m aside, out of the arms' way; its ground plane stays under them)."""
    rng = np.random.default_rng(5)
    hand = {"left_gripper", "left_finger_a", "left_finger_b"}
    for q in robot.random_configurations(400, rng):
        T_aside = T.copy()
        T_aside[1, 3] += 0.6
        if scene.in_collision(q, T_aside):
            continue
        d = scene.distances(q, T_aside, pairs=("support",), arms=("left",), max_distance=1.0)
        if not len(d.distance):
            continue
        low = min(float(x) for x, link in zip(d.distance, d.link_a) if link in hand)
        rest = min((float(x) for x, link in zip(d.distance, d.link_a) if link not in hand), default=1.0)
        if rest - low < 0.05:
            continue
        T_aside[2, 3] += low - 0.01  # the ground 10 mm under the hand
        return q, T_aside
    pytest.fail("no configuration hangs the left hand lowest")


def test_advance_moves_a_pose_by_a_twist_and_is_the_identity_without_one() -> None:
    T = pose_from_xyz_rpy((0.1, -0.2, 0.3, 0.2, -0.1, 0.4))
    twist = np.array([0.1, 0.0, -0.2, 0.0, 0.0, 1.0])
    out = advance(T, twist, 0.5)
    np.testing.assert_allclose(out[:3, 3], T[:3, 3] + 0.5 * twist[:3], atol=1e-12)
    np.testing.assert_allclose(log_so3(out[:3, :3] @ T[:3, :3].T), [0.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(advance(T, twist, 0.5, accel=np.r_[0.0, 0.0, 0.4, 0, 0, 0])[2, 3],
                               T[2, 3] - 0.1 + 0.5 * 0.4 * 0.25, atol=1e-12)
    assert advance(T, None, 1.0) is T


def test_the_damper_rows_carry_the_distance_change_the_moving_support_makes() -> None:
    """h(twist) − h(still) of each support pair is dt·ṅ: the pair distance's change when the ground
    moves by the twist for one step, by finite differences of the scene's own distances."""
    robot, db = _robot("aerial_dual_arm_4dof"), _db("crawler")
    scene = scene_for(robot, db, "ground")
    q, T = _close_to_ground(robot, db, scene, pose_from_xyz_rpy(_POSE))
    twist = np.array([0.02, -0.01, 0.12, 0.0, 0.3, 0.0])  # rising, with a pitch rate
    cfg, dt = IKConfig(d_influence=0.05), 1.0 / 30.0
    task = IKTask(T_body_target=robot.tcp_pose("left", q), mode="position")
    still = build_qp(robot, ("left",), q, [task], cfg, scene=scene, T_body_object=T, dt=dt)
    moving = build_qp(robot, ("left",), q, [task], cfg, scene=scene, T_body_object=T, dt=dt, obstacle_twist=twist)
    dist = moving["distances"]
    support = np.asarray(dist.group) == "support"
    assert support.any()
    h = 1e-4
    before = scene.distances(q, T, pairs=dist.pair).distance
    after = scene.distances(q, advance(T, twist, h), pairs=dist.pair).distance
    expected = dt * (after - before) / h
    # first order in the motion (the witness points are held fixed): within 2 %
    np.testing.assert_allclose((moving["h"] - still["h"])[support], expected[support], rtol=0.02)
    # the arm's own pairs (airframe, other arm) do not move with the object
    np.testing.assert_allclose((moving["h"] - still["h"])[~support & (np.asarray(dist.group) != "object")], 0.0)


def test_a_rising_ground_pushes_the_hand_up_instead_of_into_it() -> None:
    """The ground rises at 0.12 m/s (a 2 cm / 1 Hz hover) under a hand 10 mm above it, its task
    to stay where it is: with the ground's velocity in the dampers the arm retreats and the
    clearance stays above d_safe; without it the dampers see a still ground and the hand is
    run into."""
    robot, db = _robot(), _db("crawler")
    scene = scene_for(robot, db, "ground", d_safe=0.005)
    q0, T0 = _close_to_ground(robot, db, scene, pose_from_xyz_rpy(_POSE))
    twist = np.array([0.0, 0.0, 0.12, 0.0, 0.0, 0.0])
    dt = 1.0 / 30.0
    cfg = IKConfig(dt=dt, d_influence=0.05)
    hold = IKTask(T_body_target=robot.tcp_pose("left", q0), mode="position")

    def run(with_velocity: bool) -> float:
        q, T, worst = q0.copy(), T0.copy(), np.inf
        for _ in range(4):  # 16 mm of rise (a longer run meets the arm's joint limits)
            r = qp_step(robot, "left", q, hold, cfg, scene=scene, T_body_object=T, dt=dt,
                        obstacle_twist=twist if with_velocity else None)
            if r.reason == "infeasible":
                r = qp_step(robot, "left", q, hold, cfg, scene=scene, T_body_object=T, dt=dt,
                            obstacle_twist=twist if with_velocity else None, soft_dampers=True)
            q, T = np.asarray(r.q), advance(T, twist, dt)
            d = scene.distances(q, T, pairs=("support",), arms=("left",), max_distance=0.05)
            worst = min(worst, d.distance.min() if len(d.distance) else np.inf)
        return float(worst)

    assert run(True) > 0.005 - 1e-3
    assert run(False) < run(True) - 0.002


def test_soft_dampers_retreat_when_the_hard_ones_cannot_be_met() -> None:
    """The ground rising faster than the arm may move makes the hard dampers infeasible; the soft
    step moves the hand away (its clearance after the step beats holding still)."""
    robot, db = _robot(), _db("crawler")
    scene = scene_for(robot, db, "ground", d_safe=0.005)
    q0, T0 = _close_to_ground(robot, db, scene, pose_from_xyz_rpy(_POSE))
    twist = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])  # 10 cm per tick: no arm keeps up
    dt = 1.0 / 30.0
    cfg = IKConfig(dt=dt, d_influence=0.05, velocity_scale=0.2)
    task = IKTask(T_body_target=robot.tcp_pose("left", q0), mode="position")
    hard = qp_step(robot, "left", q0, task, cfg, scene=scene, T_body_object=T0, dt=dt, obstacle_twist=twist)
    assert hard.reason == "infeasible"
    soft = qp_step(robot, "left", q0, task, cfg, scene=scene, T_body_object=T0, dt=dt, obstacle_twist=twist,
                   soft_dampers=True)
    assert soft.reason == "relaxed"
    assert robot.within_limits(soft.q)
    T1 = advance(T0, twist, dt)
    clear = scene.distances(soft.q, T1, pairs=("support",), arms=("left",)).distance.min()
    held = scene.distances(q0, T1, pairs=("support",), arms=("left",)).distance.min()
    assert clear > held + 1e-3
    with pytest.raises(ConfigError, match="obstacle_twist"):
        qp_step(robot, "left", q0, task, cfg, scene=scene, T_body_object=T0, obstacle_twist=[0.0, 1.0])


def test_collision_batch_with_a_margin_counts_pairs_closer_than_it() -> None:
    """``in_collision_batch(margin=m)`` is "some pair of the groups is closer than m", checked
    against the scene's own signed distances one configuration at a time."""
    robot, db = _robot(), _db()
    scene = scene_for(robot, db, "ground")
    T = pose_from_xyz_rpy((0.15, 0.0, -0.30, 0.0, 0.0, 0.0))
    rng = np.random.default_rng(3)
    Q = robot.random_configurations(60, rng)
    for margin in (0.0, 0.01, 0.03):
        got = scene.in_collision_batch(Q, T, groups=("support",), margin=margin)
        want = []
        for q in Q:
            d = scene.distances(q, T, pairs=("support",), max_distance=margin + 0.05)
            want.append(bool(len(d.distance)) and float(d.distance.min()) < margin)
        np.testing.assert_array_equal(got, want)
    assert scene.in_collision_batch(Q, T, groups=("support",), margin=0.03).sum() > \
        scene.in_collision_batch(Q, T, groups=("support",)).sum()
    with pytest.raises(ConfigError, match="margin"):
        scene.in_collision_batch(Q, T, margin=-0.01)


def test_planned_grasps_keep_the_support_clearance_at_the_grasp_and_the_approach() -> None:
    """Every arm grasp of a plan keeps ``support_clearance`` from the ground, open gripper at its
    aperture, at the grasp and at the approaching pose; a plan without the clearance has grasps
    that do not, and more of them."""
    robot, db = _robot("aerial_dual_arm_4dof"), _db("crawler")
    T = pose_from_xyz_rpy(_POSE)
    scene = scene_for(robot, db, "ground")

    def clearances(plan):
        out = []
        for arm, fs in plan.feasible.items():
            for k in range(len(fs)):
                for joints in (fs.q_grasp[k], fs.q_approach[k]):
                    q = robot.set_aperture(robot.home.copy(), arm, float(fs.aperture[k]))
                    q[robot.arm_q_indices(arm)] = joints
                    d = scene.distances(q, T, pairs=("support",), arms=(arm,), max_distance=0.1)
                    out.append(d.distance.min() if len(d.distance) else 0.1)
        return np.array(out)

    kept = plan_grasps(robot, db, T, robot.home, scene=scene)
    loose = plan_grasps(robot, db, T, robot.home, PlannerConfig(support_clearance=0.0), scene=scene)
    assert kept.grasps and clearances(kept).min() >= 0.006 - 1e-9
    assert clearances(loose).min() < 0.006
    assert sum(len(f) for f in loose.feasible.values()) > sum(len(f) for f in kept.feasible.values())
    assert kept.rejections["collision_support"] > loose.rejections["collision_support"]


def test_execution_perturbations_have_the_asked_spread_and_no_roll() -> None:
    E = execution_perturbations(0.002, 0.05, 4000)
    assert E.shape == (4000, 4, 4) and not E.flags.writeable
    np.testing.assert_allclose(E[:, :3, 3].std(axis=0), 0.002, rtol=0.05)
    w = log_so3(E[:, :3, :3])
    np.testing.assert_allclose(w[:, :2].std(axis=0), 0.05, rtol=0.05)
    np.testing.assert_allclose(w[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", E[:, :3, :3], E[:, :3, :3]), np.broadcast_to(np.eye(3), (4000, 3, 3)),
                               atol=1e-12)  # fmt: skip
    np.testing.assert_array_equal(execution_perturbations(0.002, 0.05, 4000), E)  # seeded


def test_hold_probability_is_the_hold_fraction_of_the_perturbed_executions() -> None:
    """Against a loop over the perturbations (one ``finger_contacts`` call per execution): the
    same fraction; the unperturbed grasps hold; a grasp whose fingertips reach only 1.5 mm over
    the box's top edge holds less often than one deep on its faces, and more often under a
    smaller error."""
    db = _db("box")
    mesh, gripper = db.mesh(), _gripper_of(db)
    mu = float(db.quality_config.mu)
    half = np.asarray(mesh.trimesh.extents) / 2
    centre = np.asarray(mesh.trimesh.bounds).mean(axis=0)
    # close along y across the box from above (+z approach down): TCP z axis points down
    R = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    top = half[2]
    z_tip = gripper.tcp_offset - 0.01 * gripper.finger_depth  # the pad's tip along the approach (down)
    middle = make_transform(R, centre + [0.0, 0.0, top - 0.01 + z_tip])  # tips 1 cm below the top
    edge = make_transform(R, centre + [0.0, 0.0, top - 0.0015 + z_tip])  # tips 1.5 mm below it
    T = np.stack([middle, edge])
    aperture = np.full(2, 2 * half[1] + 0.02)
    if aperture[0] > gripper.max_aperture:
        pytest.skip("box wider than the gripper")
    E = execution_perturbations(0.003, 0.03, 48)
    p = hold_probability(mesh, T, aperture, gripper, mu, E)
    loop = [np.mean([finger_contacts(mesh, (T[i] @ e)[None], aperture[i:i + 1], gripper).holds((T[i] @ e)[None, :3, 1], mu)[0]
                     for e in E]) for i in range(2)]  # fmt: skip
    np.testing.assert_allclose(p, loop)
    assert finger_contacts(mesh, T, aperture, gripper).holds(T[:, :3, 1], mu).all()
    assert p[0] > p[1]
    assert hold_probability(mesh, T[1:], aperture[1:], gripper, mu, execution_perturbations(0.001, 0.01, 48))[0] > p[1]


def test_the_plan_weighs_quality_by_the_hold_probability() -> None:
    """The cost is −hold_probability·(ε and task terms) + closeness: recomputed from the plan's
    own numbers; the arms' robustness multiplies to the grasp's; with no uncertainty every grasp
    holds with probability 1."""
    robot, db = _robot("aerial_dual_arm_4dof"), _db("crawler")
    T = pose_from_xyz_rpy(_POSE)
    scene = scene_for(robot, db, "ground")
    cfg = PlannerConfig()
    plan = plan_grasps(robot, db, T, robot.home, cfg, scene=scene)
    eps_ref, task_ref = plan.scales
    for g in plan.grasps:
        p = np.prod([a.robustness for a in g.arms.values()])
        assert g.hold_probability == pytest.approx(p)
        want = -p * (cfg.weight_epsilon * g.ferrari_canny / eps_ref + cfg.weight_task * g.task / task_ref) \
            + cfg.weight_closeness * g.closeness
        assert g.cost == pytest.approx(want, abs=1e-9)
    assert min(g.hold_probability for g in plan.grasps) < 0.9  # the crawler's grasps differ
    # robustness is the planner's own hold fraction of the grasp's TCP at the same perturbations
    arm, a = next(iter(plan.best.arms.items()))
    E = execution_perturbations(*cfg.pose_uncertainty, cfg.robust_samples)
    from graspkit.planner import _arm_gripper

    mine = hold_probability(db.mesh(), (invert(T) @ a.T_body_tcp)[None], np.array([a.aperture]),
                            _arm_gripper(robot, arm, db), float(db.quality_config.mu), E)[0]
    assert a.robustness == pytest.approx(mine)
    plain = plan_grasps(robot, db, T, robot.home, PlannerConfig(pose_uncertainty=(0.0, 0.0)), scene=scene)
    assert all(g.hold_probability == 1.0 for g in plain.grasps)
    with pytest.raises(ConfigError, match="pose_uncertainty"):
        PlannerConfig(pose_uncertainty=(0.001, -1.0))


def test_planning_for_perception_widens_the_spread_by_the_sensors_depth_bias_at_the_range() -> None:
    """``planner_config(perception=True)``: the position spread is hypot(the servo's, the D435's
    0.5 % depth-scale error times the camera-to-object distance); an ideal sensor or noisy truth
    keep the defaults."""
    from dataclasses import replace

    from graspkit.demo import ScenarioConfig, planner_config
    from graspkit.perception.sensor import SensorConfig

    robot = _robot("aerial_dual_arm_4dof")
    scenario = ScenarioConfig(object_pose=_POSE)
    default = PlannerConfig()
    distance = np.linalg.norm(scenario.T_body_object[:3, 3] - robot.frame_pose(robot.camera_frame, robot.home)[:3, 3])
    got = planner_config(robot, scenario, perception=True).pose_uncertainty
    bias = SensorConfig.d435().depth_scale_error * distance
    assert bias > 0.001
    assert got[0] == pytest.approx(np.hypot(default.pose_uncertainty[0], bias))
    assert got[1] == default.pose_uncertainty[1]
    assert planner_config(robot, scenario).pose_uncertainty == default.pose_uncertainty
    assert planner_config(robot, replace(scenario, sensor="ideal"), perception=True).pose_uncertainty == \
        default.pose_uncertainty
