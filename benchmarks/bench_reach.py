"""Cost of workspace sampling on the aerial dual-arm models: FK, self-collision, max reach.

Prints per-sample times and their ratio to one bare pinocchio forward-kinematics call measured in
the same run (the machine is shared, absolute figures vary with load).

    .venv/bin/python benchmarks/bench_reach.py [--samples 5000]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import pinocchio as pin

from graspkit.reach import arm_samples, max_reach, sample_workspace
from graspkit.robot import load_robot


def per_call(fn: Callable[[], object], n: int) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) / n


def bench(name: str, n: int) -> None:
    """Print the per-sample costs for one robot."""
    t0 = time.perf_counter()
    robot = load_robot(name)
    load = time.perf_counter() - t0
    Q = arm_samples(robot, "left", n, rng=0)
    model, data = robot.model, robot.data

    def bare_fk() -> None:
        for q in Q:
            pin.forwardKinematics(model, data, q)

    ref = per_call(bare_fk, n)
    fk = per_call(lambda: robot.frame_poses("left_tcp", Q), n)
    col = per_call(lambda: [robot.in_self_collision(q) for q in Q], n)
    ws = per_call(lambda: sample_workspace(robot, "left", n, rng=1), n)
    t0 = time.perf_counter()
    reach = max_reach(robot, "left", Q)
    refine = time.perf_counter() - t0
    pairs = len(robot.collision_model.collisionPairs)
    print(f"{name}: load {load:.2f} s, {pairs} collision pairs, {n} samples")
    print(f"  bare pinocchio FK        {ref * 1e6:7.2f} us/sample (reference, 1.0x)")
    print(f"  robot.frame_poses (TCP)  {fk * 1e6:7.2f} us/sample ({fk / ref:5.1f}x)")
    print(f"  robot.in_self_collision  {col * 1e6:7.2f} us/sample ({col / ref:5.1f}x)")
    print(f"  sample_workspace         {ws * 1e6:7.2f} us/sample ({ws / ref:5.1f}x)")
    print(f"  max_reach on the samples {refine:.3f} s -> {reach:.4f} m")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=5000)
    args = parser.parse_args()
    for name in ("aerial_dual_arm_4dof", "aerial_dual_arm_6dof"):
        bench(name, args.samples)


if __name__ == "__main__":
    main()
