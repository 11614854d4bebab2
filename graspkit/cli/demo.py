"""``graspkit demo``: the toolkit's main job end to end (database → plan → simulated grasps → plot)."""

from __future__ import annotations

import argparse
import json
from typing import Any


def add_parser(subparsers: Any) -> None:
    """Register the ``demo`` sub-command."""
    p = subparsers.add_parser(
        "demo",
        help="plan and simulate grasping the crawler mock-up with the 4-DoF dual-arm UAV",
        description="Load (or build and cache) the crawler mock-up's grasp database, plan dual grasps "
        "for the 4-DoF aerial robot, run seeded episodes with 2 cm hover oscillation and noisy "
        "estimates, print the summary and write the joint plot (Fig. 15) and the record file.",
    )
    p.add_argument("--out", default="graspkit-demo", help="output folder (default ./graspkit-demo/)")
    p.add_argument("--episodes", type=int, default=5, help="number of episodes (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    p.add_argument("--robot", default="aerial_dual_arm_4dof", help="robot name")
    p.add_argument("--object", default="crawler", help="bundled object")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the demo and print its summary."""
    from graspkit.demo import run_demo

    out = run_demo(args.out, robot_name=args.robot, object_name=args.object, episodes=args.episodes, seed=args.seed)
    result, plan = out.result, out.plan
    if args.json:
        d = result.to_dict()
        d.update(plot=str(out.plot), record=str(out.record), seconds=out.seconds, grasps=len(plan.grasps))
        print(json.dumps(d))
        return 0
    best = plan.best
    print(f"planned {len(plan.grasps)} dual grasps of the {args.object} for {args.robot} in {out.seconds['plan']:.2f} s"
          + ("" if best is None else f"; best {best.key}, ε = {best.ferrari_canny:.4f}"))  # fmt: skip
    for e in result.episodes:
        t = f"{e.time_to_grasp:.2f} s" if e.success else "-"
        print(f"  seed {e.seed}: {e.reason:<8} time to grasp {t:>7}, {e.switches} switch(es), "
              f"min clearance {e.min_clearance:.3f} m, max joint speed {e.max_joint_speed:.2f} rad/s")  # fmt: skip
    print(f"success {result.success_rate:.0%}, switches {result.switches}, limit violations "
          f"{result.limit_violations}, safe-volume intrusions {result.intrusions}")  # fmt: skip
    print(f"wrote {out.plot} and {out.record}  ({sum(out.seconds.values()):.1f} s)")
    return 0
