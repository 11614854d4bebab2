"""Seed one-line bugs into the upper layers and count how many the covering test files catch.

    .venv/bin/python scripts/seed_bugs.py                 # every bug (~30 min on 2 shared cores)
    .venv/bin/python scripts/seed_bugs.py --only P1 S4    # some of them
    .venv/bin/python scripts/seed_bugs.py --list          # the bugs, without running anything
    .venv/bin/python scripts/seed_bugs.py --json out.json # also write the results

Each bug is one line of one module changed the way a plausible slip would change it (a sign, a
dropped condition, a wrong operand, a constant off by a factor). The repository is copied once to a
scratch folder (``--workdir``, default a temporary one; ``.git`` and ``.venv`` left out, file times
kept so numba's caches stay valid); for each bug the line is changed there, the test files that
cover the module run (``pytest -x``: the first failure is enough) with the copy first on the
path, and the file is restored. A bug is *caught* when those tests fail. The covering files pass
on the unchanged copy first (a baseline), else nothing is counted. docs/testing.md has the table.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the test files that cover each module (what a change of that module must pass)
COVERING = {
    "graspkit/planner.py": ["tests/test_planner.py", "tests/test_planner_contract.py", "tests/test_plan_cli.py",
                            "tests/test_moving_support.py"],
    "graspkit/servo.py": ["tests/test_servo.py", "tests/test_servo_contract.py"],
    "graspkit/fallback.py": ["tests/test_fallback.py", "tests/test_fallback_contract.py"],
    "graspkit/simulator.py": ["tests/test_simulator.py", "tests/test_simulator_contract.py", "tests/test_simulator_steps.py"],
    "graspkit/quality/metrics.py": ["tests/test_quality.py"],
    "graspkit/contacts.py": ["tests/test_contacts.py"],
    "graspkit/database/cache.py": ["tests/test_database.py"],
    "graspkit/collision.py": ["tests/test_collision.py"],
    "graspkit/transforms.py": ["tests/test_transforms.py", "tests/test_moving_support.py", "tests/test_servo_contract.py"],
}


@dataclass(frozen=True)
class Bug:
    """Replace the ``nth`` occurrence of ``old`` in ``path`` by ``new`` (within one line)."""

    id: str
    path: str
    old: str
    new: str
    what: str
    nth: int = 1


P, S, F, M = "graspkit/planner.py", "graspkit/servo.py", "graspkit/fallback.py", "graspkit/simulator.py"
BUGS = [
    # planner
    Bug("P1", P, "+ config.weight_task * task / task_ref)", "- config.weight_task * task / task_ref)",
        "task-metric term of the cost with its sign flipped"),
    Bug("P2", P, "bad = np.flatnonzero(hit[:n] | hit[n:])", "bad = np.flatnonzero(hit[n:])",
        "approach-pose collisions ignored"),
    Bug("P3", P, "    if len(sets) == 2:\n        # pairs in rank order", "    if len(sets) == 3:\n        # pairs in rank order",
        "arm-arm collision check disabled"),
    Bug("P4", P, "g_object = invert(T_body_object)[:3, :3] @", "g_object = np.asarray(T_body_object)[:3, :3] @",
        "gravity rotated into the object frame the wrong way (task metric)", nth=2),
    Bug("P5", P, "axis=1) <= reach", "axis=1) <= 0.95 * reach", "reach prefilter 5 % short"),
    Bug("P6", P, "+ config.weight_closeness * travel", "- config.weight_closeness * travel",
        "closeness term of the cost with its sign flipped"),
    Bug("P7", P, "config.weight_epsilon * eps / eps_ref +", "config.weight_epsilon * eps / task_ref +",
        "ε normalised by the task scale"),
    Bug("P8", P, "distinct = separation >= config.min_contact_separation", "distinct = separation >= 0.0",
        "minimum contact separation of the two arms ignored"),
    Bug("P9", P, 'order = np.flatnonzero(fc)[np.argsort(cost[fc], kind="stable")]',
        'order = np.argsort(cost, kind="stable")', "pairs without force closure ranked"),
    Bug("P10", P, "np.where(flipped[:, None, None], T @ _FLIP, T)", "np.where(flipped[:, None, None], T, T)",
        "flipped candidates not turned"),
    Bug("P11", P, "translation=[0.0, 0.0, -config.approach_distance]", "translation=[0.0, 0.0, config.approach_distance]",
        "approaching pose backed off the wrong way (into the object)"),
    Bug("P12", P, "aperture = width + 2.0 * clearance", "aperture = width",
        "finger clearance left out of the checked aperture"),
    Bug("P13", P, "cost = cost - config.hysteresis * keys", "cost = cost + config.hysteresis * keys",
        "hysteresis penalises the previous best instead of favouring it"),
    Bug("P14", P, "ok[idx[~conv]] = False", "pass", "grasp IK failures kept", nth=1),
    Bug("P15", P, "axis=1))) * 1.01", "axis=1))) * 0.95", "sampled reach shrunk instead of padded"),
    Bug("P16", P, "if len(grasps) >= config.top:", "if len(grasps) > config.top:", "one ranked grasp beyond top"),
    # servo
    Bug("S1", S, "config, config.approach_speed, feed, scene, now,", "config, 10 * config.approach_speed, feed, scene, now,",
        "approach TCP speed bound x10"),
    Bug("S2", S, "config, config.close_in_speed, feed, scene, now,", "config, 10 * config.close_in_speed, feed, scene, now,",
        "close-in TCP speed bound x10"),
    Bug("S3", S, "else t - since >= config.gripper_time - 1e-9", "else t - since >= 0.0",
        "gripper closing time not waited for"),
    Bug("S4", S, "back = distance + min(config.standoff, lateral)", "back = distance", "standoff ignored"),
    Bug("S5", S, "q_ref = q_meas + np.clip(q_prev - q_meas, -config.max_lead, config.max_lead)", "q_ref = q_prev.copy()",
        "lead leash removed"),
    Bug("S6", S, "if np.all(pe <= config.grasp_tolerance) and np.all(re <= axis_tol):",
        "if np.all(pe <= config.grasp_tolerance):", "closing-axis tolerance ignored before closing"),
    Bug("S7", S, 'return q_ref, "collision"', 'return q, "undamped"',
        "QP infeasible: a step into collision accepted", nth=1),
    Bug("S8", S, "if scene is not None and scene.in_collision(q, T_body_object):", "if False:",
        "DLS: a step into collision accepted"),
    Bug("S9", S, '        return "pose"', '        return "position"', "6-DoF arms servo on position only"),
    Bug("S10", S, "max_step=config.velocity_scale * vmax * config.dt", "max_step=config.velocity_scale * vmax * 2 * config.dt",
        "DLS joint step budget x2"),
    Bug("S11", S, "if np.all(pe <= config.grasp_tolerance) and", "if np.all(pe <= config.approach_tolerance) and",
        "closes at the approach tolerance instead of the grasp tolerance"),
    Bug("S12", S, "np.asarray(target.width) - config.squeeze", "np.asarray(target.width) + config.squeeze",
        "closed aperture wider than the object (squeeze sign)"),
    Bug("S13", S, "if np.all(pe <= config.approach_tolerance) and", "if np.all(pe <= 3 * config.approach_tolerance) and",
        "closes in from 3x the approach tolerance"),
    Bug("S14", S, "and target.key != state.target.key and phase in _TRACKING:", "and False:",
        "a new grasp does not restart the approach"),
    # fallback
    Bug("F1", F, "and t - self._since >= self.config.min_dwell", "", "minimum dwell ignored"),
    Bug("F2", F, "best = others[0]", "best = others[-1]", "switches to the worst feasible grasp"),
    Bug("F3", F, "self._grasp = next(g for g in alone.grasps if g.key == key)", "pass",
        "current grasp not refreshed after a good check"),
    Bug("F4", F, "alone = mine.update(T_body_object, q, gravity_body=gravity_body)", "alone = mine.update(T_body_object, q)",
        "gravity not passed to the check of the current grasp"),
    Bug("F5", F, "updated = wide.update(T_body_object, q, gravity_body=gravity_body)", "updated = wide.update(T_body_object, q)",
        "gravity not passed to the search for the next grasp"),
    Bug("F6", F, "failures >= self.config.confirm and", "failures >= self.config.confirm - 1 and",
        "hysteresis one check short"),
    Bug("F7", F, "failures = 0 if ok else self._failures + 1", "failures = self._failures if ok else self._failures + 1",
        "a good check does not reset the failure count"),
    Bug("F8", F, "g = None if gravity_body is None else np.array(gravity_body, dtype=float)", "g = None",
        "published gravity dropped"),
    # simulator
    Bug("M1", M, "self.violations += 1", "pass", "limit violations never counted"),
    Bug("M2", M, 'self.intrusions += int(np.any(inside & (group == "airframe")))', "self.intrusions += 0",
        "safe-volume intrusions never counted"),
    Bug("M3", M, "self.min_clearance = min(self.min_clearance, clear)", "pass", "clearance ignored"),
    Bug("M4", M, "speed = gap / tau if tau > 0", "speed = gap / (2 * tau) if tau > 0", "speed metric halved"),
    Bug("M5", M, "ok &= err <= tolerance and inside and opposite", "ok &= err <= tolerance and inside",
        "opposite-sides rule of success dropped"),
    Bug("M6", M, "robot, db, state.target, q, T_bo, open_aperture", "robot, db, state.target, q, estimate.T_body_object, open_aperture",
        "success judged on the estimate instead of the true pose"),
    Bug("M7", M, "ok &= err <= tolerance and inside and opposite", "ok &= err <= tolerance and opposite",
        "inside-the-aperture rule of success dropped"),
    Bug("M8", M, "if ratio > 1.0 + 1e-6 or not robot.within_limits(q_next):", "if ratio > 1.0 + 1e-6:",
        "joint-limit violations not counted"),
    Bug("M9", M, "gravity_body=T_wb[:3, :3].T @ _GRAVITY_WORLD", "gravity_body=T_wb[:3, :3] @ _GRAVITY_WORLD",
        "the monitor gets gravity turned the wrong way"),
    # elsewhere
    Bug("E1", "graspkit/quality/metrics.py", "np.where(np.isnan(v), -np.inf, v)", "np.where(np.isnan(v), np.inf, v)",
        "rank_grasps puts NaN first"),
    Bug("E2", "graspkit/contacts.py", "MERGE_TOL = 1e-7", "MERGE_TOL = 1e-3", "contact merge tolerance x10,000"),
    Bug("E3", "graspkit/contacts.py", "agree = (s == sign[cid]).astype(np.float64)", "agree = np.ones(len(s))",
        "edge-crossing normals average all faces"),
    Bug("E4", "graspkit/database/cache.py", 'if meta.get("mesh_sha256") == mesh_sha256 and meta.get("build_key") == key:',
        'if meta.get("build_key") == key:', "bundled database lookup ignores the mesh hash"),
    Bug("E5", "graspkit/collision.py", "request.cached_gjk_guess = _GJK_GUESS", "pass",
        "GJK warm start from the previous query (distance queries)", nth=2),
    Bug("P17", P, "g_object = invert(T_body_object)[:3, :3] @", "g_object = np.asarray(T_body_object)[:3, :3] @",
        "support placed along gravity turned the wrong way", nth=1),
    # held out: written after the first pass, run without writing a test for any of them
    Bug("H1", P, 'rejections["out_of_reach"] += int(np.count_nonzero(~ok))', 'rejections["out_of_reach"] += 0',
        "out-of-reach rejections not counted"),
    Bug("H2", P, "np.unique(np.round(q_grasp[keep], 2), axis=0", "np.unique(np.round(q_grasp[keep], 0), axis=0",
        "distinct arm solutions merged at 1 rad"),
    Bug("H3", P, "max(float(eps[fc].max()) if np.any(fc) else 0.0, 1e-12)",
        "max(float(eps[fc].min()) if np.any(fc) else 0.0, 1e-12)", "ε scale of the cost from the worst pair"),
    Bug("H4", P, "return np.lexsort((np.arange(len(key)), -key))", "return np.lexsort((np.arange(len(key)), key))",
        "candidates checked least stable first"),
    Bug("H5", S, "open_ap = np.asarray(target.width) + config.open_margin",
        "open_ap = np.asarray(target.width) - config.open_margin", "fingers open narrower than the object"),
    Bug("H6", "graspkit/transforms.py", "out[:3, 3] = out[:3, 3] + v", "out[:3, 3] = out[:3, 3] - v",
        "feed-forward predicts the target backwards"),
    Bug("H7", S, "np.clip(robot.home[qi] - q_ref[qi], -budget, budget)",
        "np.clip(robot.home[qi] - q_ref[qi], -2 * budget, 2 * budget)", "homing at twice the joint budget"),
    Bug("H8", F, 'return f"unreachable: {\', \'.join(gone)}" if gone else "pair_infeasible"',
        'return "pair_infeasible"', "switch reason never names the arm"),
    Bug("H9", F, "if self._frozen:", "if False:", "a frozen monitor still checks", nth=1),
    Bug("H10", M, "time_to_grasp=t, contact_error=error", "time_to_grasp=t - 1.0 / 30.0, contact_error=error",
        "time to grasp one tick early"),
    Bug("H11", M, 'reason="grasped" if success else "missed"', 'reason="grasped"', "a missed grasp reported as grasped"),
    Bug("H12", M, "range(int(np.floor(config.duration / dt + 1e-9)) + 1)", "range(int(np.floor(config.duration / dt + 1e-9)) // 2)",
        "episodes end at half their duration"),
]  # fmt: skip


def mutate(text: str, bug: Bug) -> str:
    """``text`` with the bug's line changed; raises if the line is not there."""
    lines = text.splitlines(keepends=True)
    hits = [i for i, line in enumerate(lines) if bug.old in line]
    if len(hits) < bug.nth:
        raise SystemExit(f"{bug.id}: {bug.old!r} occurs {len(hits)} times in {bug.path}, need #{bug.nth}")
    i = hits[bug.nth - 1]
    lines[i] = lines[i].replace(bug.old, bug.new, 1)
    return "".join(lines)


def run_tests(copy: Path, files: list[str], timeout: float, deselect: tuple[str, ...] = ()) -> tuple[bool, str, float]:
    """(passed, first failing test or error, seconds) of the covering files in the copy."""
    files = [*files, *(f"--deselect={d}" for d in deselect)]
    env = {**os.environ, "PYTHONPATH": str(copy), "PYTHONDONTWRITEBYTECODE": "1"}
    start = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *files],
                              cwd=copy, env=env, capture_output=True, text=True, timeout=timeout)  # fmt: skip
    except subprocess.TimeoutExpired:
        return False, f"timeout after {timeout:.0f} s", time.perf_counter() - start
    seconds = time.perf_counter() - start
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", proc.stdout, flags=re.M)
    return proc.returncode == 0, (failed[0] if failed else proc.stdout.strip().splitlines()[-1:][0]), seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="bug ids to run (default all)")
    parser.add_argument("--list", action="store_true", help="print the bugs and exit")
    parser.add_argument("--workdir", type=Path, help="scratch copy of the repository (default a temporary folder)")
    parser.add_argument("--json", type=Path, help="write the results here")
    parser.add_argument("--timeout", type=float, default=900.0, help="per run [s]")
    parser.add_argument("--deselect", nargs="*", default=(), metavar="NODEID",
                        help="tests left out everywhere (one that fails without any bug, reported as such)")
    args = parser.parse_args()
    bugs = [b for b in BUGS if not args.only or b.id in args.only]
    if args.list:
        for b in bugs:
            print(f"{b.id:4} {b.path:30} {b.what}")
        return
    work = args.workdir or Path(tempfile.mkdtemp(prefix="graspkit-bugs-"))
    copy = work / "repo"
    if not copy.is_dir():
        shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns(".git", ".venv", "*.gkdb.tmp*", "graspkit-demo"))
    for b in bugs:  # every bug applies to today's source before anything runs
        mutate((ROOT / b.path).read_text(), b)
    where = subprocess.run([sys.executable, "-c", "import graspkit; print(graspkit.__file__)"], cwd=copy,
                           env={**os.environ, "PYTHONPATH": str(copy)}, capture_output=True, text=True).stdout.strip()
    if not Path(where).is_relative_to(copy):
        raise SystemExit(f"the copy's tests would import graspkit from {where}, not from {copy}")
    results = []
    baseline: dict[str, tuple[bool, str, float]] = {}
    for b in bugs:
        files = COVERING[b.path]
        key = " ".join(files)
        if key not in baseline:
            baseline[key] = run_tests(copy, files, args.timeout, tuple(args.deselect))
            ok, first, sec = baseline[key]
            print(f"baseline {key}: {'pass' if ok else 'FAIL ' + first} ({sec:.0f} s)", flush=True)
            if not ok:
                raise SystemExit("the covering tests fail without any bug: fix that first")
        target = copy / b.path
        pristine = ROOT / b.path
        target.write_text(mutate(pristine.read_text(), b))
        try:
            passed, first, sec = run_tests(copy, files, args.timeout, tuple(args.deselect))
        finally:
            shutil.copy2(pristine, target)  # the original text and time stamp (numba's cache key)
        results.append({"id": b.id, "file": b.path, "bug": b.what, "caught": not passed,
                        "by": "" if passed else first, "seconds": round(sec, 1)})  # fmt: skip
        print(f"{b.id:4} {'caught' if not passed else 'SURVIVED':8} {sec:6.0f} s  {b.what}  [{first}]", flush=True)
    caught = sum(r["caught"] for r in results)
    print(f"\ncaught {caught} of {len(results)} ({100 * caught / max(len(results), 1):.0f} %)")
    print("\n| bug | file | what | caught by |\n|---|---|---|---|")
    for r in results:
        print(f"| {r['id']} | `{Path(r['file']).name}` | {r['bug']} | {('`' + r['by'] + '`') if r['caught'] else '**survived**'} |")
    if args.json:
        args.json.write_text(json.dumps({"results": results, "caught": caught, "total": len(results)}, indent=1))


if __name__ == "__main__":
    main()
