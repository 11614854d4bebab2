"""The steps of a simulator tick, each against its contract (analytic motion, brute force, the
mission machine itself); ``test_simulator_contract.py`` checks the whole loop's metrics."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from types import SimpleNamespace

import numpy as np
import pytest

import graspkit.simulator as simulator
from graspkit.mission import Mission, MissionConfig
from graspkit.robot import load_robot
from graspkit.scenario import ArmLag
from graspkit.servo import Phase
from graspkit.simulator import (
    EstimateFeed,
    FallbackChecks,
    MissionSignals,
    SimConfig,
    TickEstimate,
    TickMetrics,
    judge_grasp,
    servo_tick,
    world_step,
)
from graspkit.transforms import axis_angle_to_matrix, invert, make_transform, rpy_to_matrix

DT = 1.0 / 30.0
T_WORLD_OBJECT = make_transform(rpy_to_matrix([0.1, -0.2, 0.3]), [0.4, -0.1, -0.5])


@cache
def _robot():
    return load_robot("aerial_dual_arm_4dof")


class Uav:
    """The body's world pose: ``p0 + v t + ½ a t²``, turning at ``yaw_rate`` about world z."""

    def __init__(self, v=(0.0, 0.0, 0.0), a=(0.0, 0.0, 0.0), yaw_rate: float = 0.0) -> None:
        self.v, self.a, self.yaw_rate = np.asarray(v, float), np.asarray(a, float), yaw_rate

    def T_world_body(self, t: float) -> np.ndarray:
        R = axis_angle_to_matrix([0.0, 0.0, 1.0], self.yaw_rate * t)
        return make_transform(R, np.array([0.1, 0.2, 1.0]) + self.v * t + 0.5 * self.a * t * t)


def _feed_run(uav: Uav, config: SimConfig, ticks: int, latency_ticks: int = 2) -> list[tuple[float, TickEstimate]]:
    """Exact estimates of a still object captured every tick, arriving ``latency_ticks`` later."""
    feed = EstimateFeed(config, uav)
    out = []
    for k in range(ticks):
        t = k * DT
        c = k - latency_ticks
        batch = [] if c < 0 else [(c * DT, invert(uav.T_world_body(c * DT)) @ T_WORLD_OBJECT)]
        out.append((t, feed.step(batch, t, DT, uav.T_world_body(t))))
    assert feed.count == ticks - latency_ticks
    return out


# --- the estimate step ------------------------------------------------------------------------------


def test_without_a_filter_the_servo_gets_the_latest_raw_estimate_and_no_velocity() -> None:
    uav = Uav(v=(0.1, 0.0, 0.0))
    feed = EstimateFeed(SimConfig(filter=None), uav)
    first = feed.step([], 0.0, DT, uav.T_world_body(0.0))
    assert first.T_body_object is None and first.twist is None and first.arrived == 0
    A, B = make_transform(translation=[0.0, 0.0, -0.5]), make_transform(translation=[0.01, 0.0, -0.5])
    got = feed.step([(0.0, A), (DT, B)], DT, DT, uav.T_world_body(DT))
    assert got.T_body_object is B and got.arrived == 2 and got.twist is None and got.acceleration is None
    later = feed.step([], 2 * DT, DT, uav.T_world_body(2 * DT))  # nothing new: still the latest
    assert later.T_body_object is B and later.arrived == 0
    assert feed.count == 2


def test_with_odometry_the_estimate_is_the_true_pose_now_and_the_twist_the_true_relative_velocity() -> None:
    """A body accelerating at a past a still object: exact estimates 2 ticks late give the pose
    at the tick (the latency removed by the odometry), the relative velocity ``−(v + a t)`` at
    the tick (the finite twist moved half a tick forward by the acceleration ``−a``)."""
    v, a = np.array([0.05, -0.02, 0.01]), np.array([0.3, 0.1, -0.2])
    uav = Uav(v=v, a=a)
    steps = _feed_run(uav, SimConfig(), 12)
    assert all(e.T_body_object is None for _, e in steps[:2])
    for k, (t, e) in enumerate(steps[2:], start=2):
        T_true = invert(uav.T_world_body(t)) @ T_WORLD_OBJECT
        np.testing.assert_allclose(e.T_body_object, T_true, atol=1e-12)
        np.testing.assert_allclose(e.twist[3:], 0.0, atol=1e-12)
        if k == 2:  # no earlier twist: no acceleration yet, the plain difference
            assert e.acceleration is None
            np.testing.assert_allclose(e.twist[:3], -(v + a * (t - DT / 2)), atol=1e-9)
        else:
            np.testing.assert_allclose(e.acceleration[:3], -a, atol=1e-8)
            np.testing.assert_allclose(e.twist[:3], -(v + a * t), atol=1e-9)


def test_without_the_acceleration_feed_the_twist_is_the_plain_difference_half_a_tick_late() -> None:
    v, a = np.array([0.05, 0.0, 0.0]), np.array([0.3, 0.0, 0.0])
    uav = Uav(v=v, a=a)
    for t, e in _feed_run(uav, SimConfig(acceleration_feed=False), 8)[2:]:
        assert e.acceleration is None
        np.testing.assert_allclose(e.twist[:3], -(v + a * (t - DT / 2)), atol=1e-9)


def test_a_turning_body_sees_the_object_turn_the_other_way() -> None:
    uav = Uav(yaw_rate=0.4)
    for t, e in _feed_run(uav, SimConfig(acceleration_feed=False), 8)[2:]:
        np.testing.assert_allclose(e.T_body_object, invert(uav.T_world_body(t)) @ T_WORLD_OBJECT, atol=1e-12)
        np.testing.assert_allclose(e.twist[3:], [0.0, 0.0, -0.4], atol=1e-9)


def test_without_odometry_the_filter_runs_on_the_body_frame_estimates() -> None:
    """A moving body, odometry off: the filter sees the body-frame estimates as they come; with
    an object still in the body frame that is the pose itself, at rest."""
    uav = Uav(v=(0.2, 0.0, 0.0))
    T_bo = make_transform(rpy_to_matrix([0.0, 0.1, 0.2]), [0.05, 0.0, -0.5])
    feed = EstimateFeed(SimConfig(odometry=False), uav)
    for k in range(6):
        got = feed.step([(k * DT, T_bo)], k * DT, DT, uav.T_world_body(k * DT))
        np.testing.assert_allclose(got.T_body_object, T_bo, atol=1e-12)
        np.testing.assert_allclose(got.twist, 0.0, atol=1e-12)
        assert got.acceleration is None


# --- the mission step ------------------------------------------------------------------------------


class Spy:
    """A real mission whose signals are also recorded."""

    def __init__(self) -> None:
        self.mission = Mission(MissionConfig())
        self.sent: list[tuple[str, float]] = []
        self.tracked: list[tuple[float, bool]] = []
        for signal in ("start", "take_off_done", "reached"):
            self.mission.emit(signal, 0.0)

    def emit(self, signal, t):
        self.sent.append((signal, t))
        return self.mission.emit(signal, t)

    def track(self, t, ok):
        self.tracked.append((t, ok))
        return self.mission.track(t, ok)

    def __getattr__(self, name):
        return getattr(self.mission, name)


@dataclass
class Gate:
    """In position from ``t_ok`` on; records what it was asked."""

    t_ok: float
    asked: list

    def in_position(self, t, T_body_object, q, target):
        self.asked.append((t, T_body_object, q, target))
        return t >= self.t_ok


def _estimate(arrived: int) -> TickEstimate:
    return TickEstimate(make_transform(translation=[0.0, 0.0, -0.5]) if arrived else None, arrived=arrived)


def test_found_and_grasps_ready_once_with_the_first_estimate_and_near_at_once_without_a_gate() -> None:
    spy = Spy()
    signals = MissionSignals(spy)
    q = np.zeros(3)
    for k, arrived in enumerate([0, 0, 1, 1, 0, 1]):
        stop, home = signals.step(k * DT, _estimate(arrived), q, "grasp")
        assert not stop and not home
    assert spy.sent == [("found", 2 * DT), ("grasps_ready", 2 * DT)]
    assert spy.tracked == [(2 * DT, True)] and signals.t_near == 2 * DT  # near, through the tracking module
    assert [(tr.signal.value, tr.t) for tr in spy.mission.history if tr.signal.value == "near"][:1] == [("near", 2 * DT)]
    assert spy.mission.states["planner"] in ("approaching", "grasping", "servoing")


def test_near_waits_for_the_tracking_module_s_check_and_is_asked_with_the_estimate_joints_and_grasp() -> None:
    spy = Spy()
    gate = Gate(t_ok=5 * DT - 1e-9, asked=[])
    signals = MissionSignals(spy, near=gate)
    q = np.array([0.1, 0.2])
    for k in range(8):
        signals.step(k * DT, _estimate(1), q, "the grasp")
    assert [ok for _, ok in spy.tracked] == [False] * 5 + [True]  # not asked again once sent
    assert signals.t_near == 5 * DT
    t, T, q_seen, grasp = gate.asked[0]
    assert t == 0.0 and T[2, 3] == -0.5 and q_seen is q and grasp == "the grasp"


def test_the_scripted_e_stop_is_sent_once_and_stops_the_arms_from_then_on() -> None:
    spy = Spy()
    signals = MissionSignals(spy, stop_at=3 * DT - 1e-9)
    stops = [signals.step(k * DT, _estimate(1), np.zeros(2), "g")[0] for k in range(6)]
    assert stops == [False, False, False, True, True, True]
    assert [s for s, _ in spy.sent].count("e_stop") == 1


def test_the_watchdog_s_home_comes_from_the_mission() -> None:
    spy = Spy()
    signals = MissionSignals(spy)
    signals.step(0.0, _estimate(1), np.zeros(2), "g")
    late = MissionConfig().watchdog_timeout + 0.1
    _, home = signals.step(late, _estimate(0), np.zeros(2), "g")
    assert home == spy.mission.arms_should_home(late) and home


# --- the fallback step -----------------------------------------------------------------------------


class Monitor:
    """Records publishes and checks; the check at ``switch_at`` [s] switches."""

    def __init__(self, switch_at: float = np.inf) -> None:
        self.current = "monitor's grasp"
        self.published: list = []
        self.checked: list[float] = []
        self.switch_at = switch_at

    def publish(self, t, T, q, gravity_body=None):
        self.published.append((t, T, q, gravity_body))

    def check(self, t):
        self.checked.append(t)
        return SimpleNamespace(event="switch" if abs(t - self.switch_at) < 1e-9 else None)


def test_the_monitor_gets_every_estimate_with_gravity_in_the_rolled_body_frame() -> None:
    monitor, spy = Monitor(), Spy()
    checks = FallbackChecks(monitor, spy, 0.1)
    roll = 0.3
    T_wb = make_transform(rpy_to_matrix([roll, 0.0, 0.0]))
    T = make_transform(translation=[0.0, 0.0, -0.5])
    checks.step(0.0, None, np.zeros(2), T_wb, Phase.APPROACH)  # no estimate yet: nothing
    assert monitor.published == [] and monitor.checked == []
    checks.step(DT, T, np.zeros(2), T_wb, Phase.APPROACH)
    (_, T_seen, _, g), = monitor.published
    assert T_seen is T
    np.testing.assert_allclose(g, [0.0, -9.81 * np.sin(roll), -9.81 * np.cos(roll)], atol=1e-12)
    assert checks.current("default") == "monitor's grasp"
    assert FallbackChecks(None, spy, 0.1).current("default") == "default"


def test_checks_run_every_period_while_approaching_and_a_switch_says_unreachable() -> None:
    monitor, spy = Monitor(switch_at=6 * DT), Spy()
    checks = FallbackChecks(monitor, spy, 0.1)
    T = make_transform(translation=[0.0, 0.0, -0.5])
    phases = [Phase.APPROACH] * 4 + [Phase.CLOSE_IN] * 8 + [Phase.CLOSE] * 4 + [Phase.CLOSE_IN] * 2
    for k, phase in enumerate(phases):
        checks.step(k * DT, T, np.zeros(2), np.eye(4), phase)
    # every 3 ticks (9/30 s falls 6e-17 short of the due 0.2 + 0.1: the check is still on its
    # tick), none while the grippers close, the next one as soon as the arms approach again
    np.testing.assert_allclose(monitor.checked, [0.0, 3 * DT, 6 * DT, 9 * DT, 16 * DT], atol=1e-12)
    assert len(monitor.published) == len(phases)
    assert [(s, t) for s, t in spy.sent if s == "unreachable"] == [("unreachable", 6 * DT)]


# --- the servo step --------------------------------------------------------------------------------


class State:
    """A servo state that only has a phase (the fake servo_step moves it)."""

    def __init__(self, phase: Phase) -> None:
        self.phase = phase
        self.sensed_with = None

    def sensed(self, q, closure=None, t=None):
        self.sensed_with = (q, closure, t)
        return self


def _fake_servo(monkeypatch, next_phase: Phase) -> list:
    calls = []

    def fake(robot, state, target, estimate, config, **kw):
        calls.append(dict(target=target, estimate=estimate, **kw))
        return SimpleNamespace(phase=next_phase), State(next_phase)

    monkeypatch.setattr(simulator, "servo_step", fake)
    return calls


class Planner:
    def __init__(self, planner: str) -> None:
        self.states = {"planner": planner, "arms": "servoing"}
        self.sent: list[str] = []

    def emit(self, signal, t):
        self.sent.append(signal)


@pytest.mark.parametrize("planner, phase, active", [
    ("approaching", Phase.APPROACH, True), ("grasping", Phase.CLOSE_IN, True),
    ("searching", Phase.APPROACH, False), ("searching", Phase.CLOSE, True), ("idle", Phase.HOLD, True),
])  # fmt: skip
def test_the_servo_drives_the_arms_only_while_the_planner_servos_or_the_grippers_close(
    monkeypatch, planner, phase, active
) -> None:
    calls = _fake_servo(monkeypatch, phase)
    est = TickEstimate(np.eye(4), np.ones(6), 2 * np.ones(6), arrived=1)
    q, closure = np.zeros(3), np.array([0.5])
    state = State(phase)
    servo_tick(None, state, "grasp", est, None, t=1.0, q=q, closure=closure, mission=Planner(planner),
               scenes=("scene", "grasp scene"), home=True, stop=False)  # fmt: skip
    (call,) = calls
    assert state.sensed_with == (q, closure, 1.0)
    if active:
        assert call["target"] == "grasp" and call["estimate"] is est.T_body_object
        assert call["estimate_velocity"] is est.twist and call["estimate_acceleration"] is est.acceleration
    else:
        assert call["target"] is None and call["estimate"] is None
        assert call["estimate_velocity"] is None and call["estimate_acceleration"] is None
    # the scene with finger contact allowed while closing in and closing
    assert call["scene"] == ("grasp scene" if phase in (Phase.CLOSE_IN, Phase.CLOSE) else "scene")
    assert call["home"] is True and call["stop"] is False


def test_entering_close_in_says_in_approach_and_closing_freezes_the_monitor(monkeypatch) -> None:
    mission = Planner("approaching")
    monitor = SimpleNamespace(frozen=0)
    monitor.freeze = lambda: setattr(monitor, "frozen", monitor.frozen + 1)
    est = TickEstimate(np.eye(4), arrived=1)
    for before, after, sent, frozen in ((Phase.APPROACH, Phase.CLOSE_IN, ["in_approach"], 0),
                                        (Phase.CLOSE_IN, Phase.CLOSE_IN, [], 0),
                                        (Phase.CLOSE_IN, Phase.CLOSE, [], 1)):  # fmt: skip
        _fake_servo(monkeypatch, after)
        mission.sent, monitor.frozen = [], 0
        servo_tick(None, State(before), "g", est, None, t=0.0, q=np.zeros(1), closure=np.zeros(1),
                   mission=mission, monitor=monitor)  # fmt: skip
        assert mission.sent == sent and monitor.frozen == frozen


# --- the world step --------------------------------------------------------------------------------


def _command(robot, q_cmd, aperture, close, phase):
    return SimpleNamespace(q_cmd=q_cmd, aperture=np.asarray(aperture, float), gripper_close=np.asarray(close),
                           phase=phase)  # fmt: skip


def _aperture(robot, q, arm):
    return float(np.sum(q[robot.finger_q_indices(arm)]))


def test_the_arms_follow_the_first_order_lag_and_open_grippers_take_the_commanded_aperture() -> None:
    robot = _robot()
    lag = ArmLag(time_constant=0.05, closing_time=0.3)
    arms = robot.arm_names
    q = robot.home.copy()
    q_cmd = robot.set_aperture(robot.set_aperture(q + 0.2, arms[0], 0.06), arms[1], 0.05)
    q_cmd = np.clip(q_cmd, robot.lower, robot.upper)
    cmd = _command(robot, q_cmd, [0.06, 0.05], [False, False], Phase.APPROACH)
    q_next, closure, opened = world_step(robot, lag, q, cmd, arms, np.zeros(2), np.zeros(2), DT)
    np.testing.assert_allclose(q_next, q_cmd + (q - q_cmd) * np.exp(-DT / 0.05), atol=1e-15)
    np.testing.assert_array_equal(closure, [0.0, 0.0])
    np.testing.assert_array_equal(opened, [0.06, 0.05])


def test_a_closing_gripper_sits_between_the_aperture_it_opened_to_and_the_closed_one() -> None:
    """Left closing from a 60 mm opening toward 20 mm, closure 0.4 → 0.4 + dt / 0.3; the right
    one told to stay open sits at the 70 mm it opened to (closure 0), not where the lag would
    take its fingers. While closing, the openings are not overwritten by the command."""
    robot = _robot()
    lag = ArmLag(time_constant=0.05, closing_time=0.3)
    left, right = robot.arm_names
    q = robot.set_aperture(robot.home, left, 0.05)
    q_cmd = robot.set_aperture(robot.set_aperture(robot.home, left, 0.02), right, 0.04)
    cmd = _command(robot, q_cmd, [0.02, 0.04], [True, False], Phase.CLOSE)
    q_next, closure, opened = world_step(robot, lag, q, cmd, (left, right), np.array([0.4, 0.0]),
                                         np.array([0.06, 0.07]), DT)  # fmt: skip
    c = 0.4 + DT / 0.3
    np.testing.assert_allclose(closure, [c, 0.0], atol=1e-15)
    np.testing.assert_array_equal(opened, [0.06, 0.07])
    assert _aperture(robot, q_next, left) == pytest.approx((1 - c) * 0.06 + c * 0.02, abs=1e-12)
    assert _aperture(robot, q_next, right) == pytest.approx(0.07, abs=1e-12)
    lagged = q_cmd + (q - q_cmd) * np.exp(-DT / 0.05)
    for arm in (left, right):
        idx = robot.arm_q_indices(arm)
        np.testing.assert_allclose(q_next[idx], lagged[idx], atol=1e-15)
    # nothing closing: every finger follows the lag
    cmd = _command(robot, q_cmd, [0.02, 0.04], [False, False], Phase.CLOSE)
    q_next, _, _ = world_step(robot, lag, q, cmd, (left, right), np.zeros(2), np.array([0.06, 0.07]), DT)
    np.testing.assert_allclose(q_next, lagged, atol=1e-15)


# --- the tick metrics ------------------------------------------------------------------------------


class Scene:
    """Distances the metric reads, scripted per call: ``[(distance, group), ...]``."""

    def __init__(self, ticks) -> None:
        self.ticks, self.calls = list(ticks), []

    def distances(self, q, T_body_object, pairs, max_distance):
        self.calls.append((q, T_body_object, pairs, max_distance))
        rows = self.ticks.pop(0)
        d = np.array([r[0] for r in rows])
        return SimpleNamespace(distance=d, group=[r[1] for r in rows],
                               minimum=float(np.min(d)) if len(d) else np.inf)  # fmt: skip


def test_tick_metrics_against_their_definitions() -> None:
    robot = _robot()
    arm_q = np.concatenate([robot.arm_q_indices(a) for a in robot.arm_names])
    vmax = robot.velocity_limit[np.concatenate([robot.arm_v_indices(a) for a in robot.arm_names])]
    tau = 0.05
    metrics = TickMetrics(robot, tau, 0.1)
    rng = np.random.default_rng(3)
    home = robot.home
    outside = home.copy()
    outside[arm_q[1]] = robot.upper[arm_q[1]] + 0.01
    # tick: (q_cmd offset as a share of vmax·τ, q_next, scene rows)
    ticks = [
        (0.5, home, [(0.08, "airframe"), (0.2, "support")]),  # nominal
        (1.5, home, [(0.03, "airframe")]),  # too fast
        (0.5, outside, [(-0.01, "airframe"), (0.05, "support")]),  # out of limits, inside the safe volume
        (1.5, outside, [(0.04, "airframe"), (-0.002, "support")]),  # both: one violation; in the support
    ]
    scene = Scene([rows for _, _, rows in ticks])
    want_speed = []
    for share, q_next, _ in ticks:
        step = share * vmax * tau * rng.choice([-1.0, 1.0], size=len(arm_q))
        q_cmd = home.copy()
        q_cmd[arm_q] += step
        metrics.add(home, q_cmd, q_next, DT, np.eye(4), scene)
        want_speed.append(np.abs(step) / tau)
    speeds = np.array(want_speed)
    assert metrics.max_speed == pytest.approx(speeds.max(), rel=1e-12)
    assert metrics.max_ratio == pytest.approx((speeds / vmax).max(), rel=1e-12)
    assert metrics.violations == 3
    assert metrics.intrusions == 1 and metrics.support_hits == 1
    assert metrics.min_clearance == -0.01
    assert all(c[2] == ("airframe", "support") and c[3] == 0.1 for c in scene.calls)
    assert scene.calls[2][0] is outside  # the clearance at the tick's end


def test_without_a_lag_the_speed_is_the_motion_over_the_tick_and_far_clearances_are_capped() -> None:
    robot = _robot()
    arm_q = robot.arm_q_indices(robot.arm_names[0])
    metrics = TickMetrics(robot, 0.0, 0.1)
    q_next = robot.home.copy()
    q_next[arm_q] += 0.01
    metrics.add(robot.home, robot.home + 1.0, q_next, DT, np.eye(4), Scene([[(np.inf, "airframe")]]))
    assert metrics.max_speed == pytest.approx(0.01 / DT, rel=1e-12)
    assert metrics.min_clearance == 0.1
    bare = TickMetrics(robot, 0.05, 0.1)
    bare.add(robot.home, robot.home, robot.home, DT, np.eye(4), None)
    assert bare.min_clearance == np.inf and bare.violations == 0 and bare.max_speed == 0.0


# --- the success judgement -------------------------------------------------------------------------


def test_the_judgement_holds_the_planned_grasp_and_misses_an_object_slid_along_the_pads() -> None:
    from graspkit.demo import ScenarioConfig, load_database, make_scenes
    from graspkit.planner import plan_grasps
    from graspkit.servo import GraspTarget

    robot = _robot()
    db = load_database("tracked_crawler")
    T0 = ScenarioConfig().T_body_object
    plan = plan_grasps(robot, db, T0, robot.home, scene=make_scenes(robot, db)[0])
    target = GraspTarget.from_plan(plan)
    q = robot.home.copy()
    for arm in target.arms:
        q = robot.with_arm(q, arm, plan.best.arms[arm].q_grasp)
    opened = np.asarray(target.aperture)  # the servo's opening for this grasp
    held = judge_grasp(robot, db, target, q, T0, opened, 1.5, tolerance=0.01)
    assert held.success and held.reason == "grasped" and held.time_to_grasp == 1.5
    assert held.contact_error < 1e-6
    x = plan.best.arms[target.arms[0]].T_body_tcp[:3, 0]  # along the first arm's pads
    slid = T0.copy()
    slid[:3, 3] += 0.02 * x
    missed = judge_grasp(robot, db, target, q, slid, opened, 2.0, tolerance=0.01)
    assert not missed.success and missed.reason == "missed" and missed.time_to_grasp == 2.0
    assert missed.contact_error == pytest.approx(0.02, abs=1e-6)
