"""Forward kinematics of every bundled URDF: pinocchio and yourdfpy (two independent parsers) agree."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from graspkit.robot import load_robot

ROOT = Path(__file__).resolve().parent.parent
URDFS = sorted((ROOT / "urdf").rglob("*.urdf"))


def _pin_q(model: pin.Model, names: list[str], cfg: np.ndarray) -> np.ndarray:
    q = pin.neutral(model)
    for name, value in zip(names, cfg):
        q[model.joints[model.getJointId(name)].idx_q] = value
    return q


@pytest.mark.parametrize("urdf", URDFS, ids=lambda p: p.stem)
def test_every_link_frame_matches_yourdfpy_at_100_random_configurations(urdf: Path) -> None:
    ref = yourdfpy.URDF.load(str(urdf), load_meshes=False)
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    names = list(ref.actuated_joint_names)
    lower = np.array([ref.joint_map[n].limit.lower for n in names])
    upper = np.array([ref.joint_map[n].limit.upper for n in names])
    links = [name for name in ref.link_map if name != ref.base_link]
    frame_ids = [model.getFrameId(name, pin.BODY) for name in links]
    assert all(fid < model.nframes for fid in frame_ids)
    rng = np.random.default_rng(7)
    worst = 0.0
    for cfg in rng.uniform(lower, upper, size=(100, len(names))):
        ref.update_cfg(cfg)
        pin.framesForwardKinematics(model, data, _pin_q(model, names, cfg))
        for name, fid in zip(links, frame_ids):
            T_ref = ref.get_transform(frame_to=name, frame_from=ref.base_link)
            T_pin = data.oMf[fid].homogeneous
            worst = max(worst, float(np.abs(T_ref[:3, 3] - T_pin[:3, 3]).max()))
            np.testing.assert_allclose(T_pin[:3, :3], T_ref[:3, :3], atol=1e-9, err_msg=name)
    assert worst < 1e-9


@pytest.mark.parametrize("name", ["aerial_dual_arm_4dof", "aerial_dual_arm_6dof"])
def test_robot_tcp_pose_matches_yourdfpy(name: str) -> None:
    robot = load_robot(name)
    ref = yourdfpy.URDF.load(str(robot.urdf_path), load_meshes=False)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = robot.random_configuration(rng)
        ref.update_cfg({j: q[robot.model.joints[robot.joint_id(j)].idx_q] for j in ref.actuated_joint_names})
        for arm in robot.arm_names:
            T_ref = ref.get_transform(frame_to=robot.arm(arm).tcp_frame, frame_from="body")
            np.testing.assert_allclose(robot.tcp_pose(arm, q), T_ref, atol=1e-9)


def test_arms_hang_down_with_the_tcp_at_the_tool_tip_at_zero_configuration() -> None:
    """q = 0: the arm points straight down from its mount, the TCP 0.523 m below (REFERENCE.md)."""
    robot = load_robot("aerial_dual_arm_4dof")
    q = np.zeros(robot.nq)
    for arm, sign in (("left", 1.0), ("right", -1.0)):
        T = robot.tcp_pose(arm, q)
        base = robot.frame_pose(robot.arm(arm).base_frame, q)[:3, 3]
        np.testing.assert_allclose(base, [0.0, sign * 0.1525, -0.04], atol=1e-12)
        np.testing.assert_allclose(T[:3, 3], base + [0.0, 0.0, -0.523], atol=1e-12)
        np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)  # approach: downward
        np.testing.assert_allclose(T[:3, 1], [0.0, 1.0, 0.0], atol=1e-12)  # closing: body y


def test_positive_shoulder_pitch_swings_the_arm_forward() -> None:
    robot = load_robot("aerial_dual_arm_4dof")
    q = np.zeros(robot.nq)
    q[robot.arm_q_indices("left")[1]] = 0.3
    assert robot.tcp_pose("left", q)[0, 3] > 0.1


def test_fingers_open_symmetrically_about_the_tcp_along_the_closing_axis() -> None:
    robot = load_robot("aerial_dual_arm_4dof")
    q = robot.set_aperture(robot.home, "left", 0.08)
    T_tcp = robot.tcp_pose("left", q)
    a = np.linalg.solve(T_tcp, robot.frame_pose("left_finger_a", q))[:3, 3]
    b = np.linalg.solve(T_tcp, robot.frame_pose("left_finger_b", q))[:3, 3]
    np.testing.assert_allclose(a, [0.0, -0.04, 0.0], atol=1e-12)
    np.testing.assert_allclose(b, [0.0, 0.04, 0.0], atol=1e-12)


def test_camera_optical_frame_looks_forward_and_down_by_its_pitch_with_x_right() -> None:
    import json

    params = json.loads((Path(__file__).resolve().parents[1] / "urdf" / "aerial_dual_arm.json").read_text())
    pitch = np.radians(params["camera"]["pitch_down_deg"])
    for name in ("aerial_dual_arm_4dof", "aerial_dual_arm_6dof"):
        robot = load_robot(name)
        T = robot.frame_pose("camera_color_optical_frame", robot.home)
        z, x = T[:3, 2], T[:3, 0]
        np.testing.assert_allclose(z, [np.cos(pitch), 0.0, -np.sin(pitch)], atol=1e-12)  # forward, pitched down
        np.testing.assert_allclose(x, [0.0, -1.0, 0.0], atol=1e-12)  # image x = body right
        np.testing.assert_allclose(T[:3, 3], params["camera"]["xyz"], atol=1e-12)
