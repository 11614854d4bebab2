"""Plan one-arm grasps of the bundled 5 cm box for the Panda of example-robot-data.

Shows that the pipeline is not tied to the aerial robot: any URDF arm loads by name or path, its
arm is inferred (joints, TCP, fingers), and the planner, IK and collision checks run unchanged.
"""

from __future__ import annotations

import numpy as np

from graspkit.assets import bundled_database
from graspkit.database import GraspDatabase
from graspkit.planner import plan_grasps
from graspkit.robot import load_robot
from graspkit.transforms import pose_from_xyz_rpy


def main() -> None:
    robot = load_robot("panda")
    db = GraspDatabase.load(bundled_database("box"))
    T_body_object = pose_from_xyz_rpy([0.45, 0.0, 0.35, 0.0, 0.0, 0.3])
    plan = plan_grasps(robot, db, T_body_object, robot.home)
    print(f"{robot!r}: {len(plan)} grasps in {plan.seconds:.2f} s; rejections {plan.rejections}")
    if plan.best is not None:
        g = plan.best.arms["arm"]
        T = robot.tcp_pose("arm", robot.with_arm(robot.home, "arm", g.q_grasp))
        print(f"best: candidate {g.candidate}, epsilon {plan.best.ferrari_canny:.4f}")
        print(f"  joints {np.round(g.q_grasp, 3)}")
        print(f"  TCP at {np.round(T[:3, 3], 4)} m (planned {np.round(g.T_body_tcp[:3, 3], 4)})")


if __name__ == "__main__":
    main()
