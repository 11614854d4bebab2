"""Batched IK: the vectorised serial chain against Pinocchio, and convergence on FK targets."""

from __future__ import annotations

import numpy as np
import pytest

from graspkit.errors import ConfigError
from graspkit.ik import IKTask, SeedTable, SerialChain, seed_table, solve_ik_batch
from graspkit.robot import load_robot
from graspkit.transforms import log_so3

ROBOTS = ("ur5", "panda", "aerial_dual_arm_6dof", "aerial_dual_arm_4dof")


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request):
    return load_robot(request.param)


def _fk_targets(robot, arm, n, seed):
    Q = robot.random_configurations(n, seed)
    return Q, robot.tcp_poses(arm, Q)


def test_serial_chain_matches_pinocchio_poses_and_jacobians(robot) -> None:
    for arm in robot.arm_names:
        chain = SerialChain(robot, arm)
        Q = robot.random_configurations(40, 3)
        T, J = chain.forward(Q)
        for i in range(len(Q)):
            T_ref, J_ref = robot.tcp_pose_and_jacobian(arm, Q[i])
            np.testing.assert_allclose(T[i], T_ref, atol=1e-12)
            np.testing.assert_allclose(J[i], J_ref, atol=1e-12)


def test_serial_chain_jacobian_matches_finite_differences() -> None:
    robot = load_robot("aerial_dual_arm_6dof")
    chain = SerialChain(robot, "right")
    q = robot.random_configuration(7)
    T, J = chain.forward(q[None])
    idx = robot.arm_q_indices("right")
    h = 1e-6
    for k, qi in enumerate(idx):
        dq = np.zeros(robot.nq)
        dq[qi] = h
        Tp, _ = chain.forward((q + dq)[None], jacobian=False)
        Tm, _ = chain.forward((q - dq)[None], jacobian=False)
        v = (Tp[0, :3, 3] - Tm[0, :3, 3]) / (2 * h)
        w = log_so3(Tp[0, :3, :3] @ Tm[0, :3, :3].T) / (2 * h)
        np.testing.assert_allclose(J[0, :3, k], v, atol=1e-6)
        np.testing.assert_allclose(J[0, 3:, k], w, atol=1e-6)


@pytest.mark.parametrize("name", ["ur5", "panda", "aerial_dual_arm_6dof"])
def test_batch_dls_converges_on_at_least_995_permille_of_fk_targets(name) -> None:
    robot = load_robot(name)
    arm = robot.arm_names[0]
    Q, T = _fk_targets(robot, arm, 1000, seed=11)
    res = solve_ik_batch(robot, arm, T, robot.home, tol=(1e-3, 1e-2))
    assert res.success_rate >= 0.995
    ok = res.converged
    # independent check of the reported convergence with Pinocchio FK
    T_got = robot.tcp_poses(arm, res.q[ok])
    pos = np.linalg.norm(T_got[:, :3, 3] - T[ok, :3, 3], axis=1)
    ang = np.linalg.norm(log_so3(T[ok, :3, :3] @ np.swapaxes(T_got[:, :3, :3], 1, 2)), axis=1)
    assert pos.max() <= 1e-3 + 1e-12
    assert ang.max() <= 1e-2 + 1e-12
    assert robot.within_limits(res.q)


def test_4dof_arm_converges_on_its_position_plus_closing_axis_task() -> None:
    robot = load_robot("aerial_dual_arm_4dof")
    for arm in robot.arm_names:
        Q, T = _fk_targets(robot, arm, 500, seed=12)
        task = IKTask(T_body_target=np.eye(4), mode="position_axis", axis="closing")
        res = solve_ik_batch(robot, arm, T, robot.home, task=task)
        assert res.success_rate >= 0.995
        T_got = robot.tcp_poses(arm, res.q[res.converged])
        Tt = T[res.converged]
        cos = np.einsum("ni,ni->n", T_got[:, :3, 1], Tt[:, :3, 1])
        assert np.arccos(np.clip(cos, -1, 1)).max() <= 1e-2 + 1e-9
        assert np.linalg.norm(T_got[:, :3, 3] - Tt[:, :3, 3], axis=1).max() <= 1e-3 + 1e-12


def test_batch_result_is_read_only_structure_of_arrays() -> None:
    robot = load_robot("ur5")
    _, T = _fk_targets(robot, "arm", 20, seed=1)
    res = solve_ik_batch(robot, "arm", T, robot.home)
    assert res.q.shape == (20, robot.nq) and res.converged.shape == (20,)
    assert len(res) == 20
    with pytest.raises(ValueError):
        res.q[0, 0] = 1.0


def test_per_target_warm_starts_at_the_solution_converge_without_iterating() -> None:
    robot = load_robot("panda")
    Q, T = _fk_targets(robot, "arm", 30, seed=2)
    res = solve_ik_batch(robot, "arm", T, Q)
    assert res.converged.all()
    assert (res.iterations == 0).all()
    np.testing.assert_allclose(res.q, Q)


def test_unreachable_targets_report_failure_and_stay_within_limits() -> None:
    robot = load_robot("ur5")
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, 0, 3] = 3.0  # 3 m away: beyond the UR5's reach
    res = solve_ik_batch(robot, "arm", T, robot.home, restarts=2, max_iters=30)
    assert not res.converged.any()
    assert (res.position_error > 1.0).all()
    assert robot.within_limits(res.q)


def test_seed_table_nearest_agrees_with_brute_force_pose_distance() -> None:
    robot = load_robot("ur5")
    table = SeedTable(robot, "arm", size=500, rng=4)
    _, T = _fk_targets(robot, "arm", 10, seed=5)
    got = table.nearest(T, k=3)
    P = table.poses
    rho = table.length_scale
    for i in range(len(T)):
        d = np.sum((P[:, :3, 3] - T[i, :3, 3]) ** 2, axis=1)
        d += rho**2 * (3 - np.einsum("sij,ij->s", P[:, :3, :3], T[i, :3, :3]))
        np.testing.assert_array_equal(got[i], np.argsort(d)[:3])


def test_seed_table_is_cached_per_robot_and_arm() -> None:
    robot = load_robot("aerial_dual_arm_4dof")
    assert seed_table(robot, "left") is seed_table(robot, "left")
    assert seed_table(robot, "left") is not seed_table(robot, "right")


def test_batch_rejects_bad_shapes() -> None:
    robot = load_robot("ur5")
    with pytest.raises(ConfigError):
        solve_ik_batch(robot, "arm", np.eye(4), robot.home)
    with pytest.raises(ConfigError):
        solve_ik_batch(robot, "arm", np.eye(4)[None], np.zeros(3))
