"""Servo step: phases, limits, rate independence, e-stop, homing, following the estimate."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graspkit.errors import ConfigError
from graspkit.robot import load_robot
from graspkit.scenario import ArmLag
from graspkit.servo import GraspTarget, Phase, ServoConfig, ServoState, servo_step
from graspkit.transforms import invert, make_transform


@pytest.fixture(scope="module")
def robot():
    return load_robot("aerial_dual_arm_4dof")


# joints of a reachable dual grasp (IK-free: the TCP poses at these joints are the targets)
Q_LEFT = [0.2, -0.2, 1.2, 0.3]
Q_RIGHT = [-0.2, -0.2, 1.2, -0.3]
T_BODY_OBJECT = make_transform(translation=[0.35, 0.0, -0.35])


def _grasp_q(robot):
    q = robot.home.copy()
    q[robot.arm_q_indices("left")] = Q_LEFT
    q[robot.arm_q_indices("right")] = Q_RIGHT
    return q


def _target(robot, key=((1, False), (2, False)), q=None, T_body_object=T_BODY_OBJECT):
    q = _grasp_q(robot) if q is None else q
    T = np.stack([invert(T_body_object) @ robot.tcp_pose(a, q) for a in robot.arm_names])
    return GraspTarget(key=key, arms=robot.arm_names, T_object_tcp=T, width=np.array([0.05, 0.05]))


def _run(robot, target, config, ticks, *, estimate=T_BODY_OBJECT, lag=None, state=None, **kw):
    """Closed loop with a first-order arm lag; returns (states, commands, q trace)."""
    lag = lag or ArmLag(time_constant=0.05, closing_time=0.3)
    state = state or ServoState.initial(robot)
    q = np.array(state.q)
    c = np.zeros(len(robot.arm_names))
    states, cmds, qs = [], [], [q.copy()]
    for k in range(ticks):
        est = estimate(k) if callable(estimate) else estimate
        state = state.sensed(q, closure=c)
        cmd, state = servo_step(robot, state, target, est, config, **kw)
        q = lag.step(q, cmd.q_cmd, config.dt)
        c = lag.gripper_step(c, cmd.gripper_close, config.dt)
        states.append(state)
        cmds.append(cmd)
        qs.append(q.copy())
    return states, cmds, np.array(qs)


@pytest.mark.parametrize("backend", ["qp", "dls"])
def test_servo_goes_through_approach_close_in_close_and_hold_to_the_grasp(robot, backend):
    config = ServoConfig(backend=backend)
    states, cmds, qs = _run(robot, _target(robot), config, 120)
    phases = [s.phase for s in states]
    seen = list(dict.fromkeys(phases))
    assert seen == [Phase.APPROACH, Phase.CLOSE_IN, Phase.CLOSE, Phase.HOLD]
    q_final = qs[-1]
    for arm in robot.arm_names:
        want = robot.tcp_pose(arm, _grasp_q(robot))[:3, 3]
        got = robot.tcp_pose(arm, q_final)[:3, 3]
        assert np.linalg.norm(got - want) < config.grasp_tolerance
    # the gripper is told to close only once the TCPs are within the grasp tolerance
    first_close = next(c for c in cmds if c.gripper_close.any())
    assert np.all(first_close.position_error <= config.grasp_tolerance)
    # holding: the closed aperture is the grasp width minus the squeeze
    assert np.allclose(cmds[-1].aperture, 0.05 - config.squeeze)


def test_servo_reaches_the_approaching_pose_before_closing_in(robot):
    config = ServoConfig()
    target = _target(robot)
    states, cmds, qs = _run(robot, target, config, 120)
    k = next(i for i, s in enumerate(states) if s.phase is Phase.CLOSE_IN)
    T_app = target.T_body_tcp(T_BODY_OBJECT, approach=True)
    for j, arm in enumerate(robot.arm_names):
        # the state at tick k was decided on the joints measured at the start of tick k
        d = np.linalg.norm(robot.tcp_pose(arm, qs[k])[:3, 3] - T_app[j, :3, 3])
        assert d <= config.approach_tolerance


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    rate=st.sampled_from([30.0, 100.0, 1000.0]),
    backend=st.sampled_from(["qp", "dls"]),
    offset=st.tuples(*[st.floats(-0.6, 0.6)] * 3),
    seed=st.integers(0, 2**16),
)
def test_servo_never_leaves_joint_limits_nor_the_velocity_budget(robot, rate, backend, offset, seed):
    # targets anywhere around the arms, many unreachable: the command must stay legal anyway
    config = ServoConfig(dt=1.0 / rate, backend=backend)
    rng = np.random.default_rng(seed)
    q0 = robot.random_configuration(rng)
    T_bo = make_transform(translation=np.array([0.3, 0.0, -0.3]) + np.array(offset))
    state = ServoState.initial(robot, q0)
    ticks = 40
    _, cmds, qs = _run(robot, _target(robot), config, ticks, estimate=T_bo, state=state)
    arm_v = np.concatenate([robot.arm_v_indices(a) for a in robot.arm_names])
    arm_q = np.concatenate([robot.arm_q_indices(a) for a in robot.arm_names])
    budget = config.velocity_scale * robot.velocity_limit[arm_v]
    for cmd in cmds:
        assert robot.within_limits(cmd.q_cmd)
        assert np.all(np.abs(cmd.dq[arm_q]) <= budget * (1 + 1e-9) + 1e-9)
    assert robot.within_limits(qs)


def test_servo_takes_the_same_time_to_grasp_at_30_hz_and_at_300_hz(robot):
    times = {}
    for rate in (30.0, 300.0):
        config = ServoConfig(dt=1.0 / rate)
        states, _, _ = _run(robot, _target(robot), config, int(4 * rate))
        hold = next(s.t for s in states if s.phase is Phase.HOLD)
        times[rate] = hold
    assert times[30.0] == pytest.approx(times[300.0], rel=0.25)


def test_e_stop_freezes_the_command_at_the_measured_joints_on_the_same_tick(robot):
    config = ServoConfig()
    states, cmds, qs = _run(robot, _target(robot), config, 8)  # moving toward the grasp
    assert np.abs(cmds[-1].dq).max() > 0.1
    state = states[-1].sensed(qs[-1])
    cmd, state = servo_step(robot, state, _target(robot), T_BODY_OBJECT, config, stop=True)
    assert state.phase is Phase.STOP
    np.testing.assert_array_equal(cmd.q_cmd, qs[-1])
    assert not cmd.gripper_close.any()
    # a lagging arm commanded to where it is does not move: stopped within that one tick
    q_next = ArmLag().step(qs[-1], cmd.q_cmd, config.dt)
    np.testing.assert_allclose(q_next, qs[-1], atol=1e-15)
    # it stays stopped while the stop holds, whatever the target does
    cmd2, state = servo_step(robot, state.sensed(q_next), _target(robot), T_BODY_OBJECT, config, stop=True)
    np.testing.assert_array_equal(cmd2.q_cmd, q_next)
    assert np.all(cmd2.dq == 0)


def test_home_request_drives_the_arms_home_and_releasing_it_resumes_the_approach(robot):
    config = ServoConfig()
    states, _, qs = _run(robot, _target(robot), config, 15)
    states2, cmds2, qs2 = _run(robot, _target(robot), config, 60, state=states[-1].sensed(qs[-1]), home=True)
    assert all(s.phase is Phase.HOME for s in states2)
    np.testing.assert_allclose(qs2[-1], robot.home, atol=1e-3)
    states3, _, _ = _run(robot, _target(robot), config, 3, state=states2[-1].sensed(qs2[-1]))
    assert states3[0].phase is Phase.APPROACH


def test_target_follows_the_latest_estimate_when_the_object_moves(robot):
    config = ServoConfig()
    moved = T_BODY_OBJECT @ make_transform(translation=[0.02, 0.0, 0.02])
    # the estimate jumps after the approach started: the servo ends at the moved object's grasp
    states, cmds, qs = _run(robot, _target(robot), config, 150, estimate=lambda k: T_BODY_OBJECT if k < 10 else moved)
    assert states[-1].phase is Phase.HOLD
    want = _target(robot).T_body_tcp(moved)
    for j, arm in enumerate(robot.arm_names):
        assert np.linalg.norm(robot.tcp_pose(arm, qs[-1])[:3, 3] - want[j, :3, 3]) < config.grasp_tolerance


def test_without_an_estimate_the_servo_holds_its_command(robot):
    config = ServoConfig()
    state = ServoState.initial(robot)
    cmd, state2 = servo_step(robot, state, _target(robot), None, config)
    np.testing.assert_array_equal(cmd.q_cmd, robot.home)
    assert state2.phase is Phase.APPROACH and np.isnan(cmd.position_error).all()


def test_a_new_grasp_restarts_the_approach_but_not_once_the_gripper_closes(robot):
    config = ServoConfig()
    q_other = _grasp_q(robot) + np.r_[0.2, 0.1, -0.1, 0, 0, 0, -0.2, 0.1, -0.1, 0, 0, 0]
    first, second = _target(robot), _target(robot, key=((7, True), (8, False)), q=q_other)
    states, _, qs = _run(robot, first, config, 120)
    k = next(i for i, x in enumerate(states) if x.phase is Phase.CLOSE_IN)
    cmd, s = servo_step(robot, states[k].sensed(qs[k + 1]), second, T_BODY_OBJECT, config)
    assert s.phase is Phase.APPROACH and s.key == second.key and cmd.key == second.key
    closing = next(i for i, x in enumerate(states) if x.phase is Phase.CLOSE)
    cmd, s = servo_step(robot, states[closing].sensed(qs[closing + 1]), second, T_BODY_OBJECT, config)
    assert s.key == first.key and s.phase in (Phase.CLOSE, Phase.HOLD)


def test_servo_config_rejects_bad_settings():
    with pytest.raises(ConfigError, match="backend"):
        ServoConfig(backend="newton")
    with pytest.raises(ConfigError, match="dt"):
        ServoConfig(dt=0.5)
    with pytest.raises(ConfigError, match="velocity_scale"):
        ServoConfig(velocity_scale=1.5)
    with pytest.raises(ConfigError, match="GraspTarget"):
        GraspTarget(key=(), arms=("left",), T_object_tcp=np.eye(4)[None].repeat(2, 0), width=[0.1])


@pytest.mark.parametrize("phase", [Phase.APPROACH, Phase.CLOSE_IN, Phase.CLOSE, Phase.HOLD, Phase.HOME])
def test_e_stop_in_any_phase_freezes_the_arms_on_that_tick(robot, phase):
    config = ServoConfig()
    home = phase is Phase.HOME
    states, _, qs = _run(robot, _target(robot), config, 120 if not home else 20, home=home)
    k = next(i for i, s in enumerate(states) if s.phase is phase)
    state = states[k].sensed(qs[k + 1])
    cmd, state = servo_step(robot, state, _target(robot), T_BODY_OBJECT, config, stop=True)
    assert state.phase is Phase.STOP
    np.testing.assert_array_equal(cmd.q_cmd, qs[k + 1])
    np.testing.assert_allclose(ArmLag().step(qs[k + 1], cmd.q_cmd, config.dt), qs[k + 1], atol=1e-15)
