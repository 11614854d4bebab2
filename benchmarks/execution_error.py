"""Where the arms really close, against the planned grasp: the basis of ``PlannerConfig.pose_uncertainty``.

    .venv/bin/python benchmarks/execution_error.py                      # the paper's crawler, 40 episodes
    .venv/bin/python benchmarks/execution_error.py --episodes 20 --object box --robot aerial_dual_arm_6dof

Runs the episodes of ``graspkit simulate --object OBJECT --oscillation 0.02 --noise 0.005`` (hover
pose chosen automatically) and, at the instant the grippers finished closing (the joints and the
true object pose the grasp is judged on), takes each arm's TCP in the planned TCP frame (x along
the finger width, y the closing axis, z the approach). Prints the mean and standard deviation of
the position error per axis [mm] and of the rotation vector [deg], and the planner's defaults for
comparison. The spread, not the mean, is what the planner's hold probability samples.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from graspkit.demo import (
    ScenarioConfig,
    build_episode,
    load_database,
    make_scenes,
    resolve_scenario,
)
from graspkit.planner import PlannerConfig, plan_grasps
from graspkit.robot import load_robot
from graspkit.servo import GraspTarget
from graspkit.simulator import SimConfig, run_episode
from graspkit.transforms import invert, log_so3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--object", default="crawler")
    parser.add_argument("--robot", default="aerial_dual_arm_4dof")
    args = parser.parse_args()

    robot = load_robot(args.robot)
    db = load_database(args.object)
    scenario, _ = resolve_scenario(robot, db, ScenarioConfig(object_pose=None, oscillation=0.02, noise=0.005))
    scene, grasp_scene = make_scenes(robot, db, support=scenario.support, T_body_object=scenario.T_body_object)
    plan = plan_grasps(robot, db, scenario.T_body_object, robot.home, PlannerConfig(), scene=scene)
    target = GraspTarget.from_plan(plan)
    config = SimConfig(record=True)
    T_object_planned = {}
    for g in plan.grasps:
        for arm, a in g.arms.items():
            T_object_planned[(arm, a.candidate, a.flipped)] = invert(plan.T_body_object) @ a.T_body_tcp
    position, rotation, closed = [], [], 0
    for seed in range(args.episodes):
        episode = build_episode(robot, plan, scenario, seed, config.duration)
        result = run_episode(robot, db, episode, target, config, scene=scene, grasp_scene=grasp_scene)
        if result.reason not in ("grasped", "missed") or result.final_key is None:
            continue
        closed += 1
        trace = result.trace
        k = len(trace["time"]) - 1
        T_body_object = invert(trace["T_world_body"][k]) @ trace["T_world_object"][k]
        for arm, (candidate, flipped) in zip(target.arms, result.final_key):
            planned = T_object_planned.get((arm, candidate, flipped))
            if planned is None:
                continue
            actual = invert(T_body_object) @ robot.tcp_pose(arm, trace["q"][k])
            error = invert(planned) @ actual
            position.append(error[:3, 3])
            rotation.append(log_so3(error[:3, :3]))
    p = 1e3 * np.array(position)
    r = np.degrees(np.array(rotation))
    one, five, _ = os.getloadavg()
    print(f"{args.robot} x {args.object} at {scenario.object_pose}: {closed} of {args.episodes} episodes closed, "
          f"{len(p)} arm grasps (load {one:.1f} {five:.1f})")  # fmt: skip
    print(f"  position error [mm]  mean {np.round(p.mean(axis=0), 2)}  std {np.round(p.std(axis=0), 2)}  (TCP x, y, z)")
    print(f"  rotation error [deg] mean {np.round(r.mean(axis=0), 2)}  std {np.round(r.std(axis=0), 2)}  (about x, y, z)")
    sigma_p, sigma_r = PlannerConfig().pose_uncertainty
    print(f"  PlannerConfig.pose_uncertainty: {1e3 * sigma_p:.1f} mm per axis, {np.degrees(sigma_r):.1f} deg about x and y")


if __name__ == "__main__":
    main()
