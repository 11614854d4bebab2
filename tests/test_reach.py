"""Reach, masses, inertias and home posture of the aerial dual-arm models (paper Table 1)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yourdfpy

from graspkit.cli import main as cli_main
from graspkit.reach import arm_samples, max_reach, plot_reach, sample_workspace
from graspkit.robot import load_robot

ROOT = Path(__file__).resolve().parent.parent
PARAMS = json.loads((ROOT / "urdf" / "aerial_dual_arm.json").read_text())
# (robot, full-extension tool-tip distance of REFERENCE.md, paper Table 1 range, arm mass, home)
CASES = [
    ("aerial_dual_arm_4dof", 0.523, 0.500, 0.632, [0.0, -np.pi / 5, np.pi / 1.5, 0.0]),
    ("aerial_dual_arm_6dof", 0.593, 0.580, 0.663, [0.0, -np.pi / 6, np.pi / 1.5, -np.pi / 2, 0.0, 0.0]),
]
IDS = [c[0] for c in CASES]


@pytest.fixture(scope="module", params=CASES, ids=IDS)
def case(request: pytest.FixtureRequest) -> tuple:
    name, *rest = request.param
    return (load_robot(name), *rest)


def test_max_tcp_reach_is_within_5_percent_of_full_extension_and_table_1(case: tuple) -> None:
    robot, extension, table, *_ = case
    for arm in robot.arm_names:
        reach = max_reach(robot, arm, arm_samples(robot, arm, 300, rng=1))
        assert reach == pytest.approx(extension, rel=0.05)
        assert reach == pytest.approx(table, rel=0.05)
        assert reach >= extension - 1e-3  # the refinement finds (at least) full extension


def test_4dof_max_reach_equals_the_sum_of_the_link_lengths_of_the_parameter_file() -> None:
    robot = load_robot("aerial_dual_arm_4dof")
    v = PARAMS["variants"]["4dof"]
    analytic = sum(j["origin_z"] for j in v["joints"]) + v["gripper_mount"]["xyz"][2] + v["tool_length"]
    assert max_reach(robot, "left", rng=0) == pytest.approx(analytic, abs=1e-6)


def test_every_sampled_tcp_lies_within_max_reach_of_its_base(case: tuple) -> None:
    robot = case[0]
    ws = sample_workspace(robot, "right", 400, rng=2, check_collisions=False)
    assert ws.samples == 400 and ws.free.all()
    assert ws.distances.max() <= ws.max_reach + 1e-12
    assert not ws.points.flags.writeable


def test_collision_free_samples_never_put_the_tcp_in_the_safe_volume(case: tuple) -> None:
    robot = case[0]
    sv = PARAMS["safe_volume"]
    ws = sample_workspace(robot, "left", 400, rng=3)
    assert 0.2 < ws.free.mean() < 1.0  # some samples hit the airframe, most do not
    p = ws.points[ws.free]
    inside = (p[:, 2] > sv["z_min"]) & (p[:, 2] < sv["z_max"]) & (np.hypot(p[:, 0], p[:, 1]) < sv["radius"])
    assert not inside.any()


def test_arm_and_total_masses_match_table_1(case: tuple) -> None:
    robot, _, _, arm_mass, _ = case
    for arm in robot.arm_names:
        assert robot.arm_mass(arm) == pytest.approx(arm_mass, abs=1e-9)
    assert robot.total_mass == pytest.approx(3.75, abs=1e-9)
    ref = yourdfpy.URDF.load(str(robot.urdf_path), load_meshes=False)  # second parser
    total = sum(link.inertial.mass for link in ref.link_map.values() if link.inertial is not None)
    assert total == pytest.approx(3.75, abs=1e-9)


def test_link_inertias_are_positive_definite_and_satisfy_the_triangle_inequality(case: tuple) -> None:
    ref = yourdfpy.URDF.load(str(case[0].urdf_path), load_meshes=False)
    for link in ref.link_map.values():
        if link.inertial is None:
            continue
        eig = np.linalg.eigvalsh(link.inertial.inertia)
        assert eig.min() > 0, link.name
        assert eig[0] + eig[1] >= eig[2] * (1 - 1e-9), link.name


def test_finger_inertia_equals_the_analytic_box_inertia() -> None:
    robot = load_robot("aerial_dual_arm_4dof")
    g = json.loads((ROOT / "urdf" / "grippers" / "strong.json").read_text())
    m = PARAMS["variants"]["4dof"]["finger_mass"]
    a, b, c = g["finger_width"], g["finger_thickness"], g["finger_depth"]
    expected = m / 12 * np.array([b**2 + c**2, a**2 + c**2, a**2 + b**2])
    ref = yourdfpy.URDF.load(str(robot.urdf_path), load_meshes=False)
    np.testing.assert_allclose(np.diag(ref.link_map["left_finger_a"].inertial.inertia), expected, rtol=1e-6)


def test_home_is_the_controllers_home_with_fingers_open_and_collision_free(case: tuple) -> None:
    robot, *_, home = case
    for arm in robot.arm_names:
        np.testing.assert_allclose(robot.home[robot.arm_q_indices(arm)], home, atol=1e-9)
        np.testing.assert_allclose(robot.home[robot.finger_q_indices(arm)], robot.upper[robot.finger_q_indices(arm)])
    assert robot.within_limits(robot.home)
    assert not robot.in_self_collision(robot.home)


def test_an_arm_folded_up_into_the_rotors_is_in_collision() -> None:
    robot = load_robot("aerial_dual_arm_4dof")
    q = robot.with_arm(robot.home, "left", [0.0, np.pi / 2, np.radians(150), 0.0])
    assert robot.tcp_pose("left", q)[2, 3] > -0.03  # the tool is up in the safe volume
    assert robot.in_self_collision(q)


def test_reach_picture_is_written(tmp_path: Path) -> None:
    robot = load_robot("aerial_dual_arm_4dof")
    ws = [sample_workspace(robot, arm, 200, rng=0) for arm in robot.arm_names]
    out = plot_reach(robot, ws, tmp_path / "reach.png")
    assert out.stat().st_size > 10_000


def test_reach_cli_prints_the_max_reach_per_arm_as_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.png"
    code = cli_main(["reach", "--robot", "aerial_dual_arm_4dof", "--samples", "150", "--seed", "1",
                     "--out", str(out), "--json"])
    assert code == 0 and out.is_file()
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"arms", "seconds"}
    assert set(data["arms"]) == {"left", "right"}
    for arm in data["arms"].values():
        assert arm["samples"] == 150
        assert arm["max_reach"] == pytest.approx(0.523, rel=0.05)


def test_reach_cli_rejects_a_zero_sample_count(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["reach", "--samples", "0"]) == 2
    assert "--samples" in capsys.readouterr().err
