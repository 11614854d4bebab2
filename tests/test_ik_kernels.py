"""The compiled DLS kernels against the numpy reference path and Pinocchio."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from graspkit.ik import (
    IKConfig,
    IKTask,
    SerialChain,
    _kernels,
    default_task,
    dls_step,
    solve_ik_batch,
)
from graspkit.ik.dls import dls_step_numpy
from graspkit.robot import load_robot

ROBOTS = ("ur5", "panda", "aerial_dual_arm_6dof", "aerial_dual_arm_4dof")


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request):
    return load_robot(request.param)


def test_kernel_fk_matches_pinocchio(robot) -> None:
    arm = robot.arm_names[-1]
    chain = SerialChain(robot, arm)
    R, p, J = np.empty((3, 3)), np.empty(3), np.empty((6, chain.dof))
    for q in robot.random_configurations(20, 1):
        _kernels.fk(q, *chain.arrays, chain.dof, R, p, J)
        T_ref, J_ref = robot.tcp_pose_and_jacobian(arm, q)
        np.testing.assert_allclose(R, T_ref[:3, :3], atol=1e-12)
        np.testing.assert_allclose(p, T_ref[:3, 3], atol=1e-12)
        np.testing.assert_allclose(J, J_ref, atol=1e-12)


def test_kernel_log3_matches_pinocchio_including_near_pi() -> None:
    rng = np.random.default_rng(2)
    out = np.empty(3)
    for angle in (0.0, 1e-8, 0.3, 2.0, np.pi - 1e-6, np.pi):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = pin.exp3(axis * angle)
        _kernels.log3(R, out)
        np.testing.assert_allclose(out, pin.log3(R), atol=1e-9)
        np.testing.assert_allclose(pin.exp3(out), R, atol=1e-9)


def test_kernel_step_equals_the_numpy_step(robot) -> None:
    arm = robot.arm_names[0]
    rng = np.random.default_rng(3)
    dof = robot.arms[arm].dof
    for k in range(40):
        q = robot.random_configuration(rng)
        T = robot.tcp_pose(arm, robot.random_configuration(rng))
        task = default_task(T, dof, approach_slack=0.01 if k % 2 else 0.0)
        a, b = dls_step(robot, arm, q, task), dls_step_numpy(robot, arm, q, task)
        np.testing.assert_allclose(a.q, b.q, atol=1e-9)
        assert a.position_error == pytest.approx(b.position_error, abs=1e-12)
        assert a.orientation_error == pytest.approx(b.orientation_error, abs=1e-9)  # log3 near π


@pytest.mark.parametrize("mode", ["pose", "position_axis", "position"])
def test_numba_and_numpy_batch_solves_agree(mode) -> None:
    robot = load_robot("panda")
    Q = robot.random_configurations(200, 4)
    T = robot.tcp_poses("arm", Q)
    task = IKTask(T_body_target=np.eye(4), mode=mode)
    a = solve_ik_batch(robot, "arm", T, robot.home, task=task, backend="numba")
    b = solve_ik_batch(robot, "arm", T, robot.home, task=task, backend="numpy")
    assert a.success_rate >= 0.995 and b.success_rate >= 0.995
    both = a.converged & b.converged & (a.restarts == 0) & (b.restarts == 0)
    # same algorithm, same starts: the same configurations up to round-off amplified by the loop
    assert np.mean(np.abs(a.q[both] - b.q[both]).max(axis=1) < 1e-6) > 0.95
    assert np.mean(a.iterations[both] == b.iterations[both]) > 0.95


def test_kernel_respects_a_tighter_tolerance() -> None:
    robot = load_robot("ur5")
    T = robot.tcp_poses("arm", robot.random_configurations(50, 5))
    res = solve_ik_batch(robot, "arm", T, robot.home, tol=(1e-6, 1e-5), config=IKConfig())
    assert res.success_rate >= 0.99
    assert res.position_error[res.converged].max() <= 1e-6
