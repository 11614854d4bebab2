"""``graspkit.planner.search_hover`` and ``graspkit hover`` on the real crawler resting on the ground.

References: the full planner itself (every ranked pose is re-planned from scratch and must give
the same dual grasps; the screening's predicted feasible grasps are compared with the planner's),
the fixed default object pose of the demo and simulator (the search must beat it), the airframe's
own collision boxes against the ground plane, and the issue's ``--json`` keys.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from graspkit.assets import bundled_database
from graspkit.cli import main
from graspkit.database import GraspDatabase
from graspkit.demo import DEFAULT_OBJECT_POSE
from graspkit.errors import ConfigError
from graspkit.planner import (
    GraspPlan,
    HoverConfig,
    PlannerConfig,
    plan_grasps,
    scene_for,
    search_hover,
)
from graspkit.robot import load_robot
from graspkit.support import make_support
from graspkit.transforms import pose_from_xyz_rpy

ROBOTS = ("aerial_dual_arm_4dof", "aerial_dual_arm_6dof")
JSON_POSE_KEYS = {"object_pose", "dual_grasps", "best_cost", "ferrari_canny", "task"}


@cache
def _robot(name: str):
    return load_robot(name)


@cache
def _db() -> GraspDatabase:
    return GraspDatabase.load(bundled_database("crawler"))


@cache
def _search(name: str):
    return search_hover(_robot(name), _db(), "ground")


@cache
def _scene(name: str):
    db = _db()
    return scene_for(_robot(name), db, make_support("ground", db.mesh(), np.array([0.0, 0.0, -9.81])))


def _common_costs(plans: list[GraspPlan], config: PlannerConfig) -> list[float]:
    """Best cost of each plan with ε and the task metric normalised by their best over all the
    plans (each plan's own cost normalises by its own best, so costs of two plans do not compare)."""
    grasps = [g for p in plans for g in p.grasps]
    eps = max(g.ferrari_canny for g in grasps)
    task = max(g.task for g in grasps)
    return [min((-config.weight_epsilon * g.ferrari_canny / eps - config.weight_task * g.task / task
                 + config.weight_closeness * g.closeness for g in p.grasps), default=np.inf) for p in plans]


@pytest.mark.parametrize("name", ROBOTS)
def test_both_aerial_robots_find_poses_with_dual_plans_that_a_fresh_plan_confirms(name: str) -> None:
    search = _search(name)
    assert search.best is not None and search.best.dual_grasps > 0
    keys = [(-p.dual_grasps, p.best_cost) for p in search.poses]
    assert keys == sorted(keys)
    for pose in search.poses:
        x, y, z, yaw = pose.xyz_yaw
        assert np.allclose(pose.T_body_object, pose_from_xyz_rpy((x, y, z, 0.0, 0.0, yaw)), atol=1e-12)
        again = plan_grasps(_robot(name), _db(), pose.T_body_object, scene=_scene(name))
        assert len(again) == pose.dual_grasps
        if pose.dual_grasps:
            assert again.best is not None and again.best.ferrari_canny == pytest.approx(pose.plan.best.ferrari_canny)
    # the best cost is the best grasp's on the scales common to the planned poses
    planned = [p for p in search.poses if p.plan is not None and len(p.plan)]
    costs = _common_costs([p.plan for p in planned], PlannerConfig())
    assert [p.best_cost for p in planned] == pytest.approx(costs)


@pytest.mark.parametrize("name", ROBOTS)
def test_the_best_pose_beats_the_fixed_default_pose(name: str) -> None:
    best = _search(name).best
    assert best is not None
    default = plan_grasps(_robot(name), _db(), pose_from_xyz_rpy(DEFAULT_OBJECT_POSE), scene=_scene(name))
    if len(default) < best.dual_grasps:
        return  # more dual grasps (the 4-DoF robot has none at the default pose)
    assert len(default) == best.dual_grasps  # both full: then the cheaper best grasp wins
    found, fixed = _common_costs([best.plan, default], PlannerConfig())
    assert found < fixed


#: How far the screening's feasible count of an arm may be from the planner's at the default
#: search's planned poses, as (median, worst) relative error over them. Measured with
#: benchmarks/bench_hover.py: 4-DoF median 9.5 %, worst 25 %; 6-DoF median 13 %, worst 39 % (where
#: the 6-DoF IK does not converge on grasps the capability map holds). Over the planned poses of
#: more searches (``--variants``) a single arm-pose is off by up to 318 %, so a per-pose bound would
#: hold only for these poses; docs/planner.md has the figures. The 4-DoF bound is wider since the
#: planner keeps a 6 mm support clearance (measured: median 30 %, worst 78 %; the crawler's side
#: grasps of its handle bars end the palm 2-10 mm above the ground, where the screening's
#: approximations flip marginal ones).
COUNT_TOLERANCE = {"aerial_dual_arm_4dof": (0.35, 0.85), "aerial_dual_arm_6dof": (0.20, 0.50)}


@pytest.mark.parametrize("name", ROBOTS)
def test_the_screening_predicts_each_arms_feasible_grasps_at_the_planned_poses(name: str) -> None:
    errors = []
    for pose in _search(name).poses:
        for arm, feasible in pose.plan.feasible.items():
            predicted, planned = pose.predicted[arm], len(feasible)
            assert planned >= 5, (pose.xyz_yaw, arm, planned)
            errors.append(abs(predicted - planned) / planned)
    median, worst = COUNT_TOLERANCE[name]
    assert len(errors) == 6 and np.median(errors) <= median and max(errors) <= worst, np.round(errors, 3)


@pytest.mark.parametrize("name", ROBOTS)
def test_the_check_on_the_screened_grasps_is_a_plan_restricted_to_them(name: str) -> None:
    # the check that ranks the poses finds the planner's own dual grasps among the screened grasps:
    # never more than the full plan, and nearly all of them at these poses (measured: 39 of 41,
    # 41 of 41, 14 of 14 for the 6-DoF robot; 50 of 50 for the 4-DoF one)
    for pose in _search(name).poses:
        assert 0.9 * pose.dual_grasps - 1 <= pose.checked <= pose.dual_grasps, (pose.xyz_yaw, pose.checked)


@pytest.mark.parametrize("name", ROBOTS)
def test_planned_poses_keep_the_airframe_above_the_ground_and_the_object_below_the_airframe(name: str) -> None:
    config = HoverConfig()
    frame = _scene(name).airframe_points()
    vertices = np.asarray(_db().mesh().vertices)
    for pose in _search(name).poses:
        z = pose.xyz_yaw[2]
        ground = z + float(vertices[:, 2].min())       # yaw-only poses: the object's z is the body's
        assert float(frame[:, 2].min()) - ground >= config.min_airframe_clearance - 1e-9
        assert z + float(vertices[:, 2].max()) <= float(frame[:, 2].min()) - config.min_airframe_clearance + 1e-9


def test_a_pose_score_filters_and_reorders_the_poses() -> None:
    robot, db = _robot("aerial_dual_arm_6dof"), _db()
    calls: list[np.ndarray] = []

    def only_left(robot_: object, T_body_object: np.ndarray) -> float:
        calls.append(T_body_object)
        return 1.0 if T_body_object[1, 3] > 0.0 else 0.0   # the camera sees only the left half

    search = search_hover(robot, db, "ground", config=HoverConfig(refine=2), pose_score=only_left)
    assert calls and search.best is not None
    assert all(p.xyz_yaw[1] > 0.0 and p.pose_score == 1.0 for p in search.poses)
    with pytest.raises(ConfigError, match="pose_score"):
        search_hover(robot, db, "ground", config=HoverConfig(refine=1), pose_score=lambda r, T: -1.0)


def test_a_region_limits_the_searched_positions() -> None:
    region = ((0.0, 0.1), (-0.05, 0.05), (-0.6, -0.45))
    search = search_hover(_robot("aerial_dual_arm_6dof"), _db(), "ground", config=HoverConfig(region=region, refine=1))
    lo, hi = np.array([r[0] for r in region]), np.array([r[1] for r in region])
    assert len(search.grid_xyz) and np.all(search.grid_xyz >= lo - 1e-9) and np.all(search.grid_xyz <= hi + 1e-9)
    assert search.best is not None
    # fine poses lie within half a coarse step of the region
    for p in search.poses:
        assert np.all(np.array(p.xyz_yaw[:3]) >= lo - 0.025 - 1e-9) and np.all(np.array(p.xyz_yaw[:3]) <= hi + 0.025)


@pytest.mark.parametrize("field, value", [("coarse_step", 0.0), ("yaw_step", -1.0), ("refine", 0), ("seeds", 0),
                                          ("arm_separation", -0.1), ("region", ((0.0, -1.0), (0, 1), (0, 1)))])
def test_bad_settings_name_their_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field if field != "refine" and field != "seeds" else "HoverConfig"):
        HoverConfig(**{field: value})


def test_hover_json_prints_the_issues_keys(capsys: pytest.CaptureFixture) -> None:
    assert main(["hover", "crawler", "--robot", "aerial_dual_arm_6dof", "--top", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"poses", "seconds"} and out["seconds"] > 0
    assert len(out["poses"]) == 2
    for pose in out["poses"]:
        assert set(pose) == JSON_POSE_KEYS
        assert len(pose["object_pose"]) == 6 and pose["object_pose"][3:5] == [0.0, 0.0]
    assert out["poses"][0]["dual_grasps"] > 0


def test_hover_png_draws_the_screened_map(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "hover.png"
    assert main(["hover", "crawler", "--robot", "aerial_dual_arm_6dof", "--top", "1", "--png", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = capsys.readouterr().out
    assert "predicted" in text and "planned" in text
