"""Closed-loop simulator: seeded episodes grasp, the fallback switches, e-stop, watchdog, record, plot."""

from __future__ import annotations

import json
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from graspkit.demo import ScenarioConfig, build_episode, load_database, make_scenes, simulate
from graspkit.fallback import FallbackConfig, FallbackMonitor
from graspkit.mission import Mission, MissionConfig
from graspkit.planner import plan_grasps
from graspkit.robot import load_robot
from graspkit.scenario import (
    ArmLag,
    EstimateStream,
    ObjectMotion,
    PoseNoise,
    UavMotion,
    relative_pose,
)
from graspkit.servo import GraspTarget, Phase
from graspkit.simulator import (
    Episode,
    SimConfig,
    TraceEstimates,
    grasp_success,
    plot_joints,
    run_episode,
    save_record,
)
from graspkit.transforms import make_transform


@cache
def _setup():
    robot = load_robot("aerial_dual_arm_4dof")
    db = load_database("tracked_crawler")
    scenes = make_scenes(robot, db)
    scenario = ScenarioConfig()
    plan = plan_grasps(robot, db, scenario.T_body_object, robot.home, scene=scenes[0])
    return robot, db, scenes, plan


def _episode(robot, plan, *, obj, uav=None, blackouts=(), monitor=None, duration=4.0, noise=0.002):
    uav = uav or UavMotion(amplitude=0.0, attitude_amplitude=0.0)
    stream = EstimateStream(noise=PoseNoise(position_std=noise), blackouts=blackouts, seed=1)
    trace = stream.generate(lambda t: relative_pose(uav, obj, t), duration)
    return Episode(
        uav=uav, obj=obj, estimates=TraceEstimates(trace), lag=ArmLag(),
        mission=Mission(MissionConfig()), monitor=monitor, seed=1,
    )  # fmt: skip


class StepMotion:
    """The object slides ``shift`` [m] between ``t0`` and ``t1`` [s], then stays (a scripted push)."""

    def __init__(self, T_start, shift, t0, t1):
        self.T_start, self.shift, self.t0, self.t1 = np.asarray(T_start), np.asarray(shift), t0, t1

    def T_world_object(self, t):
        s = np.clip((np.asarray(t, dtype=float) - self.t0) / (self.t1 - self.t0), 0.0, 1.0)
        return make_transform(self.T_start[:3, :3], self.T_start[:3, 3] + s[..., None] * self.shift)


def _moved(T, d):
    out = np.array(T, dtype=float)
    out[:3, 3] += d
    return out


def test_oscillating_hover_episodes_grasp_the_crawler_within_the_limits():
    robot, db, scenes, plan = _setup()
    result, _ = simulate(robot, db, ScenarioConfig(oscillation=0.02, frequency=1.0, noise=0.005),
                         episodes=3, seed=0, plan=plan, scenes=scenes)  # fmt: skip
    assert result.success_rate == 1.0, [e.reason for e in result.episodes]
    assert result.limit_violations == 0 and result.intrusions == 0
    assert result.min_clearance > 0.0
    for e in result.episodes:
        assert 0.5 < e.time_to_grasp < 6.0
        assert e.max_speed_ratio <= 1.0 and e.contact_error <= 0.01
    d = result.to_dict()
    assert set(d) >= {"episodes", "success_rate", "switches", "limit_violations", "min_clearance"}
    assert len(d["episodes"]) == 3


def test_the_fallback_switches_when_the_first_grasp_becomes_unreachable_and_the_episode_succeeds():
    robot, db, scenes, plan = _setup()
    T0 = ScenarioConfig().T_body_object
    # pushed 3.5 cm along body x early in the approach: the best grasp leaves the right arm's
    # reach (tests/test_fallback.py checks the same shift against GraspPlan.update)
    obj = StepMotion(T0, [0.035, 0.0, 0.0], 0.2, 0.6)
    monitor = FallbackMonitor(plan, FallbackConfig(confirm=2, min_dwell=0.3))
    episode = _episode(robot, plan, obj=obj, monitor=monitor)
    result = run_episode(robot, db, episode, GraspTarget.from_plan(plan), SimConfig(duration=4.0),
                         scene=scenes[0], grasp_scene=scenes[1])  # fmt: skip
    assert result.switches >= 1
    first = result.events[0]
    assert first.from_key == plan.best.key and first.to_key != plan.best.key
    assert first.reason.startswith("unreachable")
    assert 0.2 < first.t < 2.0
    assert result.success, result.reason
    assert result.final_key == result.events[-1].to_key
    # the mission saw the switch: the planner went back to servoing and on to approaching
    signals = [(tr.machine, tr.signal.value) for tr in episode.mission.history if tr.accepted]
    assert ("planner", "unreachable") in signals
    assert result.limit_violations == 0 and result.intrusions == 0


@pytest.mark.parametrize("stop_at", [0.3, 0.8, 1.3])  # pre-catch move, approach, close-in
def test_e_stop_stops_the_arms_within_one_tick_and_sets_the_uav_to_hover(stop_at):
    robot, db, scenes, plan = _setup()
    obj = ObjectMotion.static(ScenarioConfig().T_body_object)
    episode = _episode(robot, plan, obj=obj, duration=2.0)
    config = SimConfig(duration=2.0, stop_at=stop_at, record=True)
    result = run_episode(robot, db, episode, GraspTarget.from_plan(plan), config, scene=scenes[0], grasp_scene=scenes[1])
    tr = result.trace
    k = int(np.flatnonzero(tr["phase"] == Phase.STOP.value)[0])
    assert tr["time"][k] == pytest.approx(stop_at, abs=config.servo.dt)
    # before the stop the arms were moving; from the stop tick on the command is the measured
    # joints, so the lagging arms do not move at all
    assert np.abs(tr["q"][k] - tr["q"][k - 3]).max() > 1e-3
    np.testing.assert_allclose(tr["q_cmd"][k], tr["q"][k], atol=1e-12)
    np.testing.assert_allclose(tr["q"][k:], np.broadcast_to(tr["q"][k], tr["q"][k:].shape), atol=1e-12)
    assert episode.mission.states["arms"] == "emergency_stop"
    assert episode.mission.states["uav"] == "hover"
    assert not result.success and result.reason == "stopped"


def test_the_watchdog_sends_the_arms_home_when_estimates_stop():
    robot, db, scenes, plan = _setup()
    obj = ObjectMotion.static(ScenarioConfig().T_body_object)
    episode = _episode(robot, plan, obj=obj, blackouts=((0.4, 9.0),), duration=2.0)
    result = run_episode(robot, db, episode, GraspTarget.from_plan(plan), SimConfig(duration=2.0, record=True),
                         scene=scenes[0], grasp_scene=scenes[1])  # fmt: skip
    phases = list(result.trace["phase"])
    assert Phase.HOME.value in phases
    t_home = result.trace["time"][phases.index(Phase.HOME.value)]
    # the last estimate arrives at 0.4 + latency; home 0.2 s (the watchdog) after it
    assert 0.6 <= t_home <= 0.7
    assert episode.mission.watchdog_trips
    np.testing.assert_allclose(result.trace["q"][-1], robot.home, atol=0.05)


def test_grasp_success_accepts_the_planned_grasp_and_rejects_a_lateral_miss():
    robot, db, _, plan = _setup()
    target = GraspTarget.from_plan(plan)
    q = robot.home.copy()
    for a in target.arms:
        q[robot.arm_q_indices(a)] = plan.best.arms[a].q_grasp
    wide = np.asarray(target.width) + 0.01
    ok, err = grasp_success(robot, db, target, q, plan.T_body_object, wide, 0.01)
    assert ok and err < 1e-9
    # 2 cm along the approach axis of the left grasp: off the finger pads
    z = plan.best.arms[target.arms[0]].T_body_tcp[:3, 2]
    ok, err = grasp_success(robot, db, target, q, _moved(plan.T_body_object, 0.02 * z), wide, 0.01)
    assert not ok and err == pytest.approx(0.02, abs=1e-6)
    # an aperture narrower than the contacts: the object is not inside
    ok, _ = grasp_success(robot, db, target, q, plan.T_body_object, np.asarray(target.width) * 0.5, 0.01)
    assert not ok


def test_record_file_and_plot_of_a_recorded_batch(tmp_path):
    robot, db, scenes, plan = _setup()
    result, _ = simulate(robot, db, ScenarioConfig(), episodes=2, seed=3, plan=plan, scenes=scenes,
                         config=SimConfig(record=True, duration=4.0))  # fmt: skip
    path = save_record(tmp_path / "out.npz", robot, result.episodes, object_name="tracked_crawler")
    data = np.load(path)
    keys = {"time", "episode", "q", "q_cmd", "q_next", "T_world_body", "T_world_object", "T_body_object_estimate",
            "phase", "grasp_key", "closure", "event_t", "event_episode", "event_from", "event_to",
            "event_reason", "seed", "success", "joint_names", "arm_names", "arm_q_indices", "robot", "object"}  # fmt: skip
    assert keys <= set(data.files)
    n = len(data["time"])
    assert data["q"].shape == data["q_cmd"].shape == (n, robot.nq)
    assert data["T_world_body"].shape == data["T_world_object"].shape == (n, 4, 4)
    assert set(data["episode"]) == {0, 1}
    assert list(data["seed"]) == [3, 4] and str(data["robot"]) == robot.name
    png = plot_joints(tmp_path / "joints.png", robot, result.episodes[0])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_simulations_are_repeatable_for_a_seed():
    robot, db, scenes, plan = _setup()
    a, _ = simulate(robot, db, episodes=1, seed=5, plan=plan, scenes=scenes)
    b, _ = simulate(robot, db, episodes=1, seed=5, plan=plan, scenes=scenes)
    assert a.to_dict() == b.to_dict()


def test_an_episode_built_for_a_scenario_uses_its_seeded_world():
    robot, _, _, plan = _setup()
    e1 = build_episode(robot, plan, ScenarioConfig(), 7, 1.0)
    e2 = build_episode(robot, plan, ScenarioConfig(), 7, 1.0)
    e3 = build_episode(robot, plan, ScenarioConfig(), 8, 1.0)
    np.testing.assert_array_equal(e1.uav.phases, e2.uav.phases)
    assert not np.allclose(e1.uav.phases, e3.uav.phases)
    assert replace(ScenarioConfig(), object_speed=0.02).object_speed == 0.02


def test_perception_estimates_render_track_and_arrive_after_the_latency():
    from graspkit.perception import SimulatedPerception
    from graspkit.simulator import PerceptionEstimates
    from graspkit.transforms import invert, pose_from_xyz_rpy

    robot, db, _, _ = _setup()
    T_bc = robot.frame_pose(robot.camera_frame, robot.home)
    ahead = T_bc[:3, 3] + 0.45 * T_bc[:3, 2]  # 0.45 m out along the optical axis
    T_bo = pose_from_xyz_rpy((*ahead, 0.0, 0.0, 1.57))
    source = PerceptionEstimates(SimulatedPerception(db.mesh(), seed=0, initial_pose=invert(T_bc) @ T_bo),
                                 rate=30.0, latency=0.05)  # fmt: skip
    got = []
    for k in range(5):
        t = k / 30.0
        got += [(t, stamp, T) for stamp, T in source.poll(t, 1 / 30.0, T_bo, T_bc)]
    assert source.frames == 5 and source.found == 5
    # 0.05 s late: frames 0-2 by t = 4/30
    np.testing.assert_allclose([stamp for _, stamp, _ in got], np.arange(3) / 30.0, atol=1e-9)
    for t, stamp, T in got:
        assert t - stamp >= 0.05 - 1e-9
        assert np.linalg.norm(T[:3, 3] - T_bo[:3, 3]) < 0.005


def test_simulate_command_prints_the_issue_json_keys(capsys, tmp_path):
    import json

    from graspkit.cli import main

    rec, png = tmp_path / "r.npz", tmp_path / "p.png"
    code = main(["simulate", "--episodes", "1", "--duration", "3", "--seed", "2", "--json",
                 "--record", str(rec), "--plot", str(png)])  # fmt: skip
    assert code == 0
    d = json.loads(capsys.readouterr().out)
    assert {"episodes", "success_rate", "switches", "limit_violations", "min_clearance"} <= set(d)
    assert len(d["episodes"]) == 1 and d["episodes"][0]["seed"] == 2
    assert rec.exists() and png.exists()


def test_demo_command_writes_the_plot_record_and_replay(capsys, tmp_path):
    from graspkit.cli import main

    assert main(["demo", "--out", str(tmp_path), "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "success" in out and "planned" in out
    assert "object pose (from graspkit hover on ground): --object-pose" in out  # the real crawler, pose searched
    for name in ("joints.png", "episodes.npz", "replay.html", "physics.npz"):
        assert (tmp_path / name).stat().st_size > 1000


def test_demo_json_names_the_pose_it_used_and_takes_one(capsys, tmp_path):
    from graspkit.cli import main

    pose = ["0.034", "0", "-0.543", "0", "0", "1.5708"]
    argv = ["demo", "--out", str(tmp_path), "--episodes", "1", "--no-physics", "--no-html", "--json"]
    assert main([*argv, "--object", "tracked_crawler", "--object-pose", *pose]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["object_pose_from"] == "argument" and d["support"] == "ground"
    np.testing.assert_allclose(d["object_pose"], [float(v) for v in pose])
    assert d["physics"] is None and d["html"] is None


def test_the_pre_catch_path_reaches_the_approach_joints_without_touching_anything():
    from graspkit.servo import ServoConfig, pre_catch_path

    robot, db, scenes, plan = _setup()
    scene = scenes[0]
    target = GraspTarget.from_plan(plan)
    T = plan.T_body_object
    path = pre_catch_path(robot, robot.home, target, scene, T, ServoConfig())
    assert path is not None
    for k, arm in enumerate(target.arms):
        np.testing.assert_allclose(path[-1][robot.arm_q_indices(arm)], target.q_approach[k])
    # checked 4x finer than the path was made with: collision free all along
    start = np.vstack([robot.home[None], path[:-1]])
    s = np.linspace(0.0, 1.0, 25)[:, None, None]
    dense = (start[None] + s * (path - start)[None]).reshape(-1, robot.nq)
    assert not scene.in_collision_batch(dense, T).any()
    assert robot.within_limits(dense)


def test_a_pre_catch_path_for_one_arm_keeps_the_other_where_it_is():
    from graspkit.servo import ServoConfig, pre_catch_path

    robot, db, scenes, plan = _setup()
    target = GraspTarget.from_plan(plan)
    q0 = robot.home.copy()
    left = robot.arm_q_indices("left")
    q0[left] = target.q_approach[0]  # the left arm is at its approaching pose already
    path = pre_catch_path(robot, q0, target, scenes[0], plan.T_body_object, ServoConfig(), arms=("right",))
    assert path is not None
    np.testing.assert_allclose(path[:, left], np.broadcast_to(q0[left], (len(path), len(left))), atol=0)
    np.testing.assert_allclose(path[-1][robot.arm_q_indices("right")], target.q_approach[1])


class _Blocked:
    """A scene whose pre-catch checks all collide (the swaying object in the way), else the real one."""

    def __init__(self, scene):
        self._scene = scene

    def in_collision_batch(self, Q, T_body_object=None):
        return np.ones(len(Q), dtype=bool)

    def __getattr__(self, name):
        return getattr(self._scene, name)


def test_while_no_pre_catch_path_is_clear_the_arms_wait_then_servo_in_cartesian_space():
    from graspkit.servo import ServoConfig, ServoState, servo_step

    robot, db, scenes, plan = _setup()
    target = GraspTarget.from_plan(plan)
    config = ServoConfig(pre_catch_wait=0.5)
    state = ServoState.initial(robot)
    q = robot.home.copy()
    lag = ArmLag()
    reasons = []
    for _ in range(30):
        state = state.sensed(q)
        cmd, state = servo_step(robot, state, target, plan.T_body_object, config, scene=_Blocked(scenes[0]))
        reasons.append(cmd.ik_reason)
        if cmd.ik_reason == "pre_catch_wait":
            np.testing.assert_allclose(cmd.q_cmd[robot.arm_q_indices("left")], q[robot.arm_q_indices("left")])
        q = lag.step(q, cmd.q_cmd, config.dt)
    waited = reasons.index(next(r for r in reasons if r != "pre_catch_wait"))
    assert waited == pytest.approx(0.5 / config.dt, abs=1)
    assert set(reasons[waited:]) <= {"step", "converged", "undamped", "relaxed"}
    assert np.abs(q - robot.home).max() > 0.05  # then the Cartesian servo moved the arms


def test_closing_in_the_palm_follows_an_object_that_sways_toward_it():
    """The best crawler grasp puts the left palm 0.9 mm from the object. Held at the grasp while
    the object sways 1 cm / 1 Hz along the approach axis, the grasp scene's dampers (no clearance,
    non-penetration within a tick) keep the TCP within 5 mm. The dampers move with the object
    (its velocity is in their rows), so even the approach's slow damping (ξ = 0.5 m/s, which
    without that term let the palm close in at 1 cm/s only, 6.8 mm behind) follows it; a 5 mm
    clearance stays short."""
    from dataclasses import replace

    from graspkit.servo import ServoConfig, ServoState, lag_lead_time, servo_step

    robot, db, scenes, plan = _setup()
    target = GraspTarget.from_plan(plan)
    T0 = plan.T_body_object
    z = target.T_body_tcp(T0)[0, :3, 2]
    dt = 1.0 / 30.0

    def worst(config, scene, amplitude, start="q_grasp"):
        q = robot.home.copy()
        for a in target.arms:
            q[robot.arm_q_indices(a)] = getattr(plan.best.arms[a], start)
        state = replace(ServoState.initial(robot, q), phase=Phase.CLOSE_IN)
        lag, errors = ArmLag(), []
        for i in range(60):
            t = i * dt
            T = _moved(T0, -z * amplitude * np.sin(2 * np.pi * t))  # toward the palm and back
            v = -z * amplitude * 2 * np.pi * np.cos(2 * np.pi * t)
            state = replace(state.sensed(q, t=t), phase=Phase.CLOSE_IN)  # no gripper: keep tracking
            cmd, state = servo_step(robot, state, target, T, config, scene=scene, estimate_velocity=np.r_[v, 0, 0, 0])
            q = lag.step(q, cmd.q_cmd, dt)
            goal = target.T_body_tcp(_moved(T0, -z * amplitude * np.sin(2 * np.pi * (t + dt))))
            errors.append(np.linalg.norm(robot.tcp_pose("left", q)[:3, 3] - goal[0, :3, 3]))
        return max(errors[30:])

    lead = lag_lead_time(0.05, dt)
    new = worst(ServoConfig(lead_time=lead), scenes[1], 0.01)
    damped = worst(ServoConfig(lead_time=lead, grasp_xi=0.5), scenes[1], 0.01)
    assert scenes[1].d_safe == 0.0
    assert new < 0.005 and damped < 0.005
    _, clear5 = make_scenes(robot, db, grasp_d_safe=0.005)
    # still, from the approaching pose: the 5 mm clearance holds the palm back
    assert worst(ServoConfig(lead_time=lead), clear5, 0.0, "q_approach") > 0.003
    assert worst(ServoConfig(lead_time=lead), scenes[1], 0.0, "q_approach") < 0.001
