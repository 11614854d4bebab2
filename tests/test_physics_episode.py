"""The closed loop in physics: seeded determinism, the judge, the record and the CLI keys.

Episodes here are short (one to four simulated seconds): the full-length figures are measured by
``benchmarks/bench_physics.py``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from graspkit.demo import ScenarioConfig, build_episode, load_database, make_scenes, physics_world
from graspkit.errors import ConfigError
from graspkit.physics import NoisyEstimates, PhysicsEpisodeConfig, run_physics_episode
from graspkit.planner import PlannerConfig, plan_grasps
from graspkit.robot import load_robot
from graspkit.scenario import PoseNoise
from graspkit.servo import GraspTarget
from graspkit.simulator import SimConfig
from graspkit.transforms import make_transform


@pytest.fixture(scope="module")
def setup():
    robot = load_robot("aerial_dual_arm_4dof")
    db = load_database("tracked_crawler")
    scenes = make_scenes(robot, db)
    scenario = ScenarioConfig()
    plan = plan_grasps(robot, db, scenario.T_body_object, robot.home, PlannerConfig(), scene=scenes[0])
    return robot, db, scenes, scenario, plan


def _run(setup, seed: int, config: PhysicsEpisodeConfig, target: GraspTarget | None = None, monitor: bool = True):
    robot, db, scenes, scenario, plan = setup
    world = physics_world(robot, db, scenario, config.physics)
    episode = build_episode(robot, plan, scenario, seed, config.sim.duration)
    episode = replace(episode, estimates=NoisyEstimates(PoseNoise(position_std=0.005), seed=seed),
                      monitor=episode.monitor if monitor else None)  # fmt: skip
    target = target or GraspTarget.from_plan(plan)
    return run_physics_episode(robot, db, episode, target, world, config, scene=scenes[0], grasp_scene=scenes[1])


def test_the_same_seed_gives_the_same_trace(setup) -> None:
    config = PhysicsEpisodeConfig(sim=replace(PhysicsEpisodeConfig().sim, duration=1.0), record=True)
    a, b = _run(setup, 5, config), _run(setup, 5, config)
    assert a.trace is not None and b.trace is not None
    for key in ("q", "q_cmd", "T_world_body", "T_world_object", "finger_force"):
        np.testing.assert_array_equal(a.trace[key], b.trace[key])
    c = _run(setup, 6, config)
    assert not np.array_equal(a.trace["q_cmd"], c.trace["q_cmd"])  # another seed, other estimates


def test_the_airframe_clearance_is_the_minimum_over_the_servo_ticks(setup) -> None:
    """The episode narrows the clearance query to its running minimum: the result must be the
    brute-force minimum over every recorded servo tick of the full-range query."""
    robot, _, scenes, _, _ = setup
    config = PhysicsEpisodeConfig(sim=replace(PhysicsEpisodeConfig().sim, duration=1.0), record=True)
    result = _run(setup, 5, config)
    trace = result.trace
    assert trace is not None and set(trace["phase"]) <= {"approach", "close_in", "close"}
    limit = config.sim.clearance_range
    clear = [min(scenes[0].distances(q, np.linalg.inv(T_wb) @ T_wo, pairs=("airframe",), max_distance=limit).minimum,
                 limit) for q, T_wb, T_wo in zip(trace["q"], trace["T_world_body"], trace["T_world_object"])]  # fmt: skip
    assert result.min_clearance == pytest.approx(min(clear), abs=1e-12)
    assert result.intrusions == sum(c < 0 for c in clear)
    assert min(clear) < limit  # the arms came within the range: the narrowing was exercised


def test_a_grasp_above_the_planned_contacts_is_judged_dropped(setup) -> None:
    """The planned grasp raised 5 cm (its z is up; the 4-DoF arms reach no higher): the pads
    close on air, the UAV climbs, the object stays down."""
    from graspkit.candidates import finger_contacts
    from graspkit.gripper import Gripper

    robot, db, scenes, scenario, plan = setup
    target = GraspTarget.from_plan(plan)
    up = make_transform(translation=[0.0, 0.0, 0.05])
    # the judge is under test, not the servo: any closing axis will do up there
    target = replace(target, T_object_tcp=np.stack([up @ T for T in target.T_object_tcp]), contacts=None,
                     axis_tolerance=np.full(len(target.arms), np.pi))
    gripper = Gripper(**{k: v for k, v in db.meta["gripper"].items() if k in Gripper.__dataclass_fields__})
    fingers = finger_contacts(db.mesh(), target.T_object_tcp, target.aperture, gripper)
    assert not fingers.found.any()  # the premise: closing there, no finger meets the object
    config = PhysicsEpisodeConfig(lift_time=0.5, hold_seconds=0.3, record=True)
    result = _run(setup, 1, config, target=target, monitor=False)
    assert np.isfinite(result.time_to_grasp)  # the grippers closed ...
    assert not result.lifted and not result.held and not result.success
    assert result.reason == "dropped"
    # ... and the object did not rise with the UAV (the trace, independent of the judge)
    z = result.trace["T_world_object"][:, 2, 3]
    climb = result.trace["T_world_body"][-1, 2, 3] - result.trace["T_world_body"][0, 2, 3]
    assert climb > 0.04 and z[-1] - z[0] < 0.5 * climb
    assert result.trace["phase"][-1] == "hold"
    d = result.to_dict()
    for key in ("held", "lifted", "slip_max", "slip_max_deg", "max_contact_force", "realtime_factor"):
        assert key in d


def test_episode_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="start"):
        PhysicsEpisodeConfig(start="orbit")
    with pytest.raises(ConfigError, match="lift_fraction"):
        PhysicsEpisodeConfig(lift_fraction=1.5)
    with pytest.raises(ConfigError, match="rate"):
        NoisyEstimates(PoseNoise(), rate=0.0)


def test_noisy_estimates_arrive_late_with_the_noise_of_the_model() -> None:
    T = make_transform(translation=[0.1, 0.0, -0.5])
    source = NoisyEstimates(PoseNoise(position_std=0.01), rate=30.0, latency=0.05, seed=2)
    got = []
    for k in range(300):
        t = k / 30.0
        got += [(t, stamp, E) for stamp, E in source.poll(t, 1 / 30.0, T, np.eye(4))]
    assert all(t - stamp >= 0.05 - 1e-9 for t, stamp, _ in got)
    err = np.array([E[:3, 3] - T[:3, 3] for _, _, E in got])
    assert len(got) == 298  # frames 0..297 have arrived by t = 299/30
    np.testing.assert_allclose(err.std(axis=0), 0.01, rtol=0.15)
    assert SimConfig().duration > 0


def test_simulate_physics_command_prints_the_physics_keys_and_a_replayable_record(capsys, tmp_path) -> None:
    import json

    from graspkit.cli import main
    from graspkit.viz.replay import load_recording

    rec = tmp_path / "physics.npz"
    code = main(["simulate", "--physics", "--episodes", "1", "--duration", "1", "--json", "--grip-force", "5",
                 "--mu", "0.4", "--record", str(rec), "--plot", str(tmp_path / "joints.png")])  # fmt: skip
    assert code == 0
    d = json.loads(capsys.readouterr().out)
    e = d["episodes"][0]
    for key in ("success", "held", "lifted", "slip_max", "slip_max_deg", "max_contact_force", "realtime_factor",
                "time_to_grasp", "switches", "limit_violations", "min_clearance", "intrusions"):  # fmt: skip
        assert key in e
    assert {"success_rate", "held_rate", "lifted_rate", "realtime_factor"} <= set(d)
    recording = load_recording(rec)
    assert len(recording.times) == 31 and recording.phases[0] == "approach"
    assert (tmp_path / "joints.png").stat().st_size > 1000


def test_the_waypoint_flight_keeps_its_speed_and_acceleration_limits_and_arrives() -> None:
    from graspkit.physics import FlightConfig
    from graspkit.physics.sources import WaypointFlight

    config = FlightConfig()
    start = np.array([-0.8, 0.0, 0.6])
    flight = WaypointFlight(config, start)
    dt = 1 / 30.0
    v_prev = np.zeros(3)
    for _ in range(300):
        flight.step(np.zeros(3), dt)
        assert np.linalg.norm(flight.v) <= config.max_speed + 1e-9
        assert np.linalg.norm(flight.v - v_prev) / dt <= config.max_acceleration + 1e-9
        v_prev = flight.v.copy()
    assert np.linalg.norm(flight.p) < 1e-3 and np.linalg.norm(flight.v) < 1e-3
    # a 1 m flight at 0.5 m/s cannot take less than 2 s
    flight = WaypointFlight(config, start)
    ticks = 0
    while np.linalg.norm(flight.p) > config.near_radius:
        flight.step(np.zeros(3), dt)
        ticks += 1
    assert ticks * dt > np.linalg.norm(start) / config.max_speed
