"""The Panda of example-robot-data lifts the bundled 5 cm box from a table in MuJoCo.

Shows that the physics is not tied to the aerial robot: a fixed-base arm has no mocap base, its
world is built from the same Pinocchio model, and the lift is done by the arm (the TCP raised
5 cm by IK) instead of the UAV climbing. Part 1 executes the planned top grasps open loop (as
``graspkit validate`` does: approach joints → grasp joints → close → lift → five tugs with the
box's weight); part 2 runs the closed servo loop of ``graspkit simulate --physics``.
"""

from __future__ import annotations

import sys
from dataclasses import replace

from graspkit.demo import ScenarioConfig, load_database, physics_world, simulate_physics
from graspkit.physics import PhysicsEpisodeConfig
from graspkit.physics.validate import TugConfig, tug_trial
from graspkit.planner import plan_grasps
from graspkit.robot import load_robot
from graspkit.support import Support, SupportShape
from graspkit.transforms import make_transform


def main(episodes: int = 2) -> None:
    robot = load_robot("panda")
    db = load_database("box", "parallel")
    pose = (0.45, 0.0, 0.35, 0.0, 0.0, 0.3)  # box centre in the Panda's base frame [m, rad]
    # a 0.6 x 0.8 x 0.04 m table top under the box (shapes are in the object frame: its z is up)
    table = Support("table", (SupportShape("box", make_transform(translation=[0.0, 0.0, -0.045]),
                                           (0.6, 0.8, 0.04)),))  # fmt: skip
    scenario = ScenarioConfig(object_pose=pose, oscillation=0.0, attitude=0.0, noise=0.002)
    # the planner checks the arm and the open gripper against the table (a ground plane under the box
    # would cut through the Panda's base, which stands below it); keep the top grasps (approach axis
    # pointing down)
    plan = plan_grasps(robot, db, scenario.T_body_object, robot.home, support=table)
    plan = replace(plan, grasps=tuple(g for g in plan.grasps if g.arms["arm"].T_body_tcp[2, 2] < -0.7))
    print(f"{robot!r}: {len(plan.grasps)} planned top grasps of the box")

    world = physics_world(robot, db, scenario, support=table)
    print("open loop from the approach joints, lift 5 cm, five tugs of the box's weight:")
    for rank, grasp in enumerate(plan.grasps[:5]):
        trial = tug_trial(world, grasp, world.T_world_object0, TugConfig())
        rise = world.T_world_object()[2, 3] - world.T_world_object0[2, 3]
        print(f"  grasp {rank}: {'held' if trial.held else 'dropped'}, object {100 * rise:.1f} cm above the table, "
              f"moved {1000 * trial.move:.1f} mm / {trial.turn:.1f}° in the grippers during the tugs")

    result, _ = simulate_physics(robot, db, scenario, episodes=episodes, support=table, plan=plan,
                                 config=PhysicsEpisodeConfig())  # fmt: skip
    print("closed servo loop (graspkit simulate --physics):")
    for e in result.episodes:
        slip = "-" if e.slip_max != e.slip_max else f"{1000 * e.slip_max:.2f} mm"
        print(f"  seed {e.seed}: {e.reason:<8} lifted {'yes' if e.lifted else 'no':<3} slip {slip:>8}, "
              f"largest contact force {e.max_contact_force:5.1f} N, {e.realtime_factor:.1f}x real time")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
