"""Planner timings: feasibility per candidate, full plan, and the fallback's ``update`` of the top 50.

Run: ``python benchmarks/bench_planner.py [--object crawler] [--repeat 3]``. Prints, for the 4-DoF
and 6-DoF aerial robots, the feasibility time per candidate pose against the paper's 7.2 ms
(laptop, OpenRAVE), the full ``plan_grasps`` time and the ``GraspPlan.update(top=50)`` time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from graspkit.assets import bundled_database
from graspkit.database import GraspDatabase
from graspkit.planner import PlannerConfig, plan_grasps, scene_for
from graspkit.robot import load_robot
from graspkit.transforms import pose_from_xyz_rpy

PAPER_FEASIBILITY_S = 0.0072  # per grasp, laptop (Table 3)
POSES = {
    "aerial_dual_arm_4dof": (0.1, 0.0, -0.55, 0.0, 0.0, 0.0),
    "aerial_dual_arm_6dof": (0.1, 0.0, -0.55, 0.0, 0.0, 0.0),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--object", default="crawler")
    parser.add_argument("--db", default=None, help="database file (default: the bundled one)")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    db = GraspDatabase.load(args.db or bundled_database(args.object))
    print(f"{db!r}")
    print(f"{'robot':<22} {'poses':>6} {'feasible':>9} {'per pose':>10} {'vs paper':>9} {'plan':>8} {'grasps':>7} {'update50':>9}")
    for name, pose in POSES.items():
        robot = load_robot(name)
        scene = scene_for(robot, db)
        T = pose_from_xyz_rpy(pose)
        config = PlannerConfig()
        plan_grasps(robot, db, T, robot.home, config, scene=scene)  # warm-up: JIT, caches
        plans, seconds = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            plans.append(plan_grasps(robot, db, T, robot.home, config, scene=scene))
            seconds.append(time.perf_counter() - t0)
        plan = plans[-1]
        t_plan = float(np.median(seconds))
        per_pose = t_plan / max(plan.candidates_checked, 1)
        moved = pose_from_xyz_rpy(np.add(pose, (0.004, -0.003, 0.002, 0.0, 0.0, 0.02)))
        plan.update(moved, robot.home, top=50)
        upd = []
        for _ in range(max(args.repeat, 5)):
            t0 = time.perf_counter()
            plan.update(moved, robot.home, top=50)
            upd.append(time.perf_counter() - t0)
        feasible = sum(len(f) for f in plan.feasible.values())
        print(
            f"{name:<22} {plan.candidates_checked:>6} {feasible:>9} {per_pose * 1e6:>8.1f}µs "
            f"{PAPER_FEASIBILITY_S / per_pose:>8.0f}x {t_plan:>7.3f}s {len(plan):>7} {np.median(upd) * 1e3:>7.1f}ms"
        )
        print(f"  rejections: {plan.rejections}")


if __name__ == "__main__":
    main()
