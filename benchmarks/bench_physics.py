"""Physics episode speed (simulated seconds per wall second), its breakdown, and the creep table.

    .venv/bin/python benchmarks/bench_physics.py                  # 10 episodes + creep table
    .venv/bin/python benchmarks/bench_physics.py --episodes 50    # the target's 50 seeded episodes
    .venv/bin/python benchmarks/bench_physics.py --episodes 50 --seed 50 --no-creep   # the next 50
    .venv/bin/python benchmarks/bench_physics.py --object tracked_crawler --pose simulator
    .venv/bin/python benchmarks/bench_physics.py --creep-only

One episode is the full loop of ``graspkit simulate --physics`` (4-DoF robot, the paper's crawler
on the ground at the hover search's pose, 2 cm / 1 Hz hover oscillation, 5 mm estimate noise:
servo, fallback, mission, pose filter, MuJoCo). ``--object tracked_crawler --pose simulator`` is
the invented crawler at the simulator's fixed pose, the earlier figures. Its real-time factor is printed with two references measured in the same run on
the same world: MuJoCo stepping alone (the ceiling) and the kinematic simulator's episode (the same
loop without physics). The machine is shared: read the ratios, and the load printed with them.

The creep table holds a box between two pads pressing with 8 N (friction 4x and 1.25x its weight)
for 3 s and reports how far it slid, for each friction cone / impratio / no-slip setting, at the
configured 4 ms step and at the 8.3 ms step the episodes hold with: the evidence for
``PhysicsConfig``'s defaults. The episode figures end with where the wall time goes (MuJoCo, the
fallback checks, the servo, the pose filter, the rest of the loop) per simulated second.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from graspkit.demo import (
    ScenarioConfig,
    load_database,
    make_scenes,
    physics_world,
    resolve_scenario,
    simulate,
    simulate_physics,
)
from graspkit.physics import PhysicsConfig, PhysicsWorld
from graspkit.planner import plan_grasps
from graspkit.robot import load_robot

TICK = 1.0 / 30.0  # the servo tick [s]


@contextlib.contextmanager
def _timed(parts: dict[str, float]) -> Iterator[None]:
    """Accumulate the wall time of the episode's big calls into ``parts`` (wrapped while inside)."""
    import graspkit.physics.episode as episode_module
    from graspkit.fallback import FallbackMonitor
    from graspkit.simulator import PoseFilter

    targets: list[tuple[Any, str, str]] = [
        (PhysicsWorld, "step_along", "MuJoCo stepping"), (PhysicsWorld, "step", "MuJoCo stepping"),
        (FallbackMonitor, "check", "fallback checks (planner update)"), (episode_module, "servo_step", "servo_step"),
        (PoseFilter, "update", "pose filter"), (PoseFilter, "at", "pose filter"),
    ]  # fmt: skip
    targets = [(owner, name, key) for owner, name, key in targets if hasattr(owner, name)]
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in targets]

    def wrap(f: Any, key: str) -> Any:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return f(*args, **kwargs)
            finally:
                parts[key] += time.perf_counter() - t0

        return timed

    for (owner, name, key), (_, _, f) in zip(targets, saved):
        setattr(owner, name, wrap(f, key))
    try:
        yield
    finally:
        for owner, name, f in saved:
            setattr(owner, name, f)


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def episodes(n: int, object_name: str, pose: str = "hover", seed: int = 0) -> None:
    robot = load_robot("aerial_dual_arm_4dof")
    db = load_database(object_name)
    scenario = ScenarioConfig() if pose == "simulator" else ScenarioConfig(object_pose=None)
    t0 = time.perf_counter()
    scenario, search = resolve_scenario(robot, db, scenario)
    if search is not None:
        print(f"{object_name}: hover pose {scenario.object_pose} ({time.perf_counter() - t0:.1f} s search)")
    scenes = make_scenes(robot, db, support=scenario.support, T_body_object=scenario.T_body_object)
    plan = plan_grasps(robot, db, scenario.T_body_object, robot.home, scene=scenes[0])
    # warm-up (numba kernels, first QP)
    simulate_physics(robot, db, scenario, episodes=1, plan=plan, scenes=scenes)
    start, cpu0 = time.perf_counter(), time.process_time()
    result, _ = simulate_physics(robot, db, scenario, episodes=n, seed=seed, plan=plan, scenes=scenes)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
    sim_time = sum(e.duration for e in result.episodes)
    # the same episodes again with their big calls timed (the wrappers cost a few us per call)
    parts: dict[str, float] = defaultdict(float)
    with _timed(parts):
        start = time.perf_counter()
        simulate_physics(robot, db, scenario, episodes=n, seed=seed, plan=plan, scenes=scenes)
        parts["the rest of the loop"] = time.perf_counter() - start - sum(parts.values())
    # references in the same run: MuJoCo stepping alone, and the kinematic episode
    world = physics_world(robot, db, scenario, PhysicsConfig())
    world.set_timestep(1.0 / 30.0 / 9)
    steps = 3000
    t0 = time.perf_counter()
    world.step(steps)
    step_rt = steps * world.model.opt.timestep / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    kin, _ = simulate(robot, db, scenario, episodes=min(n, 10), seed=seed, plan=plan, scenes=scenes)
    kin_wall = time.perf_counter() - t0
    kin_sim = sum(e.time_to_grasp if np.isfinite(e.time_to_grasp) else 6.0 for e in kin.episodes)
    d = result.to_dict()
    print(f"{object_name}, {n} physics episodes, seeds {seed}-{seed + n - 1} ({_load()}):")
    print(f"  success {d['success_rate']:.0%}, held {d['held_rate']:.0%}, lifted {d['lifted_rate']:.0%}, "
          f"limit violations {d['limit_violations']}, intrusions {d['intrusions']}; reasons "
          f"{ {r: sum(e.reason == r for e in result.episodes) for r in sorted({e.reason for e in result.episodes})} }")
    rts = np.array([e.realtime_factor for e in result.episodes])
    print(f"  episode: {sim_time:.1f} simulated s in {wall:.2f} s wall = {sim_time / wall:.1f}x real time "
          f"(per episode median {np.median(rts):.1f}x, min {rts.min():.1f}x); {cpu:.2f} s CPU = "
          f"{sim_time / cpu:.1f}x (a shared machine preempts the wall clock, less the CPU clock)")
    print(f"  reference, MuJoCo stepping alone (same world, {world.model.opt.timestep * 1e3:.2f} ms steps, object on "
          f"the ground): {step_rt:.1f}x real time -> the episode runs at {sim_time / wall / step_rt:.2f} of it")
    print(f"  reference, kinematic simulator (same loop, no physics): {kin_sim / kin_wall:.1f}x real time")
    print(f"  where an episode's wall time goes, per simulated second (20x real time is {1e3 / 20:.0f} ms):")
    for key, seconds in sorted(parts.items(), key=lambda kv: -kv[1]):
        print(f"    {key:34s} {1e3 * seconds / sim_time:6.1f} ms  {100 * seconds / sum(parts.values()):5.1f} %")


def creep_table() -> None:
    from test_physics import G, _drop, _pinch, _settle

    print(f"creep of a box between two 8 N pads over 3 s ({_load()}):")
    print(f"  {'cone':>9} {'impratio':>8} {'noslip':>6} | {'4x weight [mm]':>14} {'1.25x weight [mm]':>17} | {'µs/step':>7} | "
          f"{'at the 8.3 ms hold step: 4x':>27} {'1.25x':>7}")  # fmt: skip
    for cone, impratio, noslip in (("pyramidal", 1, 0), ("elliptic", 1, 0), ("elliptic", 10, 0), ("elliptic", 100, 0),
                                   ("elliptic", 10, 1), ("elliptic", 10, 3), ("elliptic", 10, 10)):  # fmt: skip
        cells, hold = [], []
        cost = 0.0
        for ratio in (4.0, 1.25):
            config = PhysicsConfig(cone=cone, impratio=impratio, noslip_iterations=noslip)
            world = _pinch(Path(tempfile.mkdtemp()), mass=2 * 0.5 * 8.0 / (ratio * G), grip=8.0, config=config)
            _settle(world)
            t0 = time.perf_counter()
            cells.append(1000 * _drop(world, 3.0))
            cost = (time.perf_counter() - t0) / (3.0 / world.model.opt.timestep)
            world = _pinch(Path(tempfile.mkdtemp()), mass=2 * 0.5 * 8.0 / (ratio * G), grip=8.0, config=config)
            _settle(world)
            world.set_timestep(TICK / 4)
            hold.append(1000 * _drop(world, 3.0))
        print(f"  {cone:>9} {impratio:>8} {noslip:>6} | {cells[0]:>14.3f} {cells[1]:>17.3f} | {1e6 * cost:>7.1f} | "
              f"{hold[0]:>27.3f} {hold[1]:>7.3f}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0, help="the first episode's seed")
    parser.add_argument("--object", default="crawler")
    parser.add_argument("--pose", choices=("hover", "simulator"), default="hover",
                        help="object pose: the hover search's best, or the simulator's fixed crawler pose")  # fmt: skip
    parser.add_argument("--creep-only", action="store_true")
    parser.add_argument("--no-creep", action="store_true", help="the episode figures only")
    args = parser.parse_args()
    if not args.creep_only:
        episodes(args.episodes, args.object, args.pose, args.seed)
    if not args.no_creep:
        creep_table()


if __name__ == "__main__":
    main()
