"""The toolkit's main job end to end: database → plan → seeded simulated grasps → summary and plot.

This layer assembles what the simulator's loop takes as inputs — the world models of
``graspkit.scenario``, the mission machines, the fallback monitor — so :func:`build_episode`,
:func:`simulate` (a seeded batch, what ``graspkit simulate`` runs) and :func:`run_demo` (what
``graspkit demo`` runs) live here, above ``graspkit.simulator`` in the layer table.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from graspkit.collision import CollisionScene
from graspkit.database import GraspDatabase
from graspkit.errors import ConfigError
from graspkit.fallback import FallbackConfig, FallbackMonitor
from graspkit.mission import Mission, MissionConfig
from graspkit.planner import GraspPlan, PlannerConfig, plan_grasps
from graspkit.robot import Robot
from graspkit.scenario import (
    ArmLag,
    EstimateStream,
    ObjectMotion,
    PoseNoise,
    UavMotion,
    relative_pose,
)
from graspkit.servo import GraspTarget
from graspkit.simulator import (
    Episode,
    EpisodeResult,
    SimConfig,
    SimulationResult,
    TraceEstimates,
    run_episode,
)
from graspkit.transforms import invert, pose_from_xyz_rpy
from graspkit.typed import Transform

#: crawler mock-up pose in the body frame at hover [m, rad] (x, y, z, roll, pitch, yaw): turned a
#: quarter turn so its tracks run along body x, box centre 0.05 m behind and 0.50 m below the body
#: origin. The 4-DoF arm keeps a track's closing axis only with its forearm near vertical, so the
#: feasible grasps of the crawler are this deep (docs/servo.md, "Choosing the object pose").
DEFAULT_OBJECT_POSE = (0.034, 0.0, -0.543, 0.0, 0.0, np.pi / 2)


@dataclass(frozen=True, kw_only=True)
class ScenarioConfig:
    """The simulated world of one batch (paper §6.2); every random draw is seeded per episode.

    Attributes:
        object_pose: object pose relative to the hovering body (x, y, z [m], roll, pitch, yaw [rad]),
            or ``None``: the best pose of :func:`graspkit.planner.search_hover` (see
            :func:`resolve_scenario`).
        support: what the object rests on (``ground``, ``pipe:R``, ``none``, a file): part of
            the collision scenes of planning, servoing and the clearance metrics.
        oscillation: UAV position oscillation amplitude per axis [m].
        frequency: oscillation frequency [Hz].
        attitude: UAV roll/pitch/yaw oscillation amplitude [rad].
        object_speed: object speed along ``object_direction`` [m/s] (the crawler on its pipe).
        object_direction: world direction of the object's travel.
        noise: standard deviation of the estimate's position per axis [m].
        rotation_noise: standard deviation of the estimate's rotation per axis [rad].
        camera_rate: estimate rate [Hz].
        latency: estimate latency [s].
        dropout: fraction of lost estimates.
        lag: arm joint time constant τ [s].
        closing_time: gripper closing time [s].
        watchdog: estimate age that sends the arms home [s].
        fallback: fallback monitor settings.
        sensor: camera model of the perception runs, ``d435`` or ``ideal``.
        model_mismatch: how the printed part differs from the tracker's model (``--model-mismatch``
            text of ``graspkit.perception.mismatch``), or None.
        visibility_gate: the UAV sends ``near`` only once the camera sees the object with a
            margin for the oscillation, not hidden by the arms at the approaching poses
            (``graspkit.perception.visibility``); None: on with perception, off with noisy truth.
    """

    object_pose: tuple[float, float, float, float, float, float] | None = DEFAULT_OBJECT_POSE
    support: str = "ground"
    oscillation: float = 0.02
    frequency: float = 1.0
    attitude: float = 0.01
    object_speed: float = 0.0
    object_direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    noise: float = 0.005
    rotation_noise: float = 0.0
    camera_rate: float = 30.0
    latency: float = 0.03
    dropout: float = 0.0
    lag: float = 0.05
    closing_time: float = 0.3
    watchdog: float = 0.2
    fallback: FallbackConfig = field(default_factory=FallbackConfig)
    sensor: str = "d435"
    model_mismatch: str | None = None
    visibility_gate: bool | None = None

    def __post_init__(self) -> None:
        if self.object_pose is not None and (len(self.object_pose) != 6 or not np.all(np.isfinite(self.object_pose))):
            raise ConfigError("ScenarioConfig.object_pose", f"expected 6 finite numbers, got {self.object_pose}")
        for name in ("oscillation", "frequency", "attitude", "noise", "rotation_noise", "latency", "lag", "closing_time"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"ScenarioConfig.{name}", f"must be >= 0, got {value}")

    @property
    def T_body_object(self) -> Transform:
        """Nominal object pose in the body frame at hover."""
        if self.object_pose is None:
            raise ConfigError("ScenarioConfig.object_pose", "not chosen yet: resolve_scenario() searches the "
                              "hover pose, or give one")
        return pose_from_xyz_rpy(self.object_pose)


def resolve_scenario(robot: Robot, db: GraspDatabase, scenario: ScenarioConfig, *,
                     visibility: bool = False) -> tuple[ScenarioConfig, Any]:  # fmt: skip
    """The scenario with its object pose chosen: as given, or the best of
    :func:`graspkit.planner.search_hover` on the scenario's support. Returns ``(scenario,
    search)``; ``search`` is ``None`` when the pose was given.

    With ``visibility`` (perception with the visibility gate) the search scores each pose with
    :class:`graspkit.perception.visibility.HoverVisibility` (the whole object in the camera's
    view for every displacement within the scenario's oscillation and attitude amplitudes), and
    the chosen pose is the best planned one whose top grasp's approaching poses leave the arms
    hiding at most ``1 − min_unoccluded`` of the object; the gate checks the same before
    ``near``. ``search.best`` stays the search's own best; the chosen one is in the scenario.

    Raises:
        ConfigError: the search finds no pose with a dual plan (the reasons of the best tried pose
            are in the message), or with ``visibility`` none that the camera sees.
    """
    if scenario.object_pose is not None:
        return scenario, None
    from graspkit.planner import search_hover

    score = None
    if visibility:
        from graspkit.perception.visibility import HoverVisibility

        score = HoverVisibility.for_robot(robot, db.mesh(), scenario.oscillation, scenario.attitude)
    search = search_hover(robot, db, scenario.support, pose_score=score)
    best = search.best
    if best is None:
        tried = search.poses[0].plan if search.poses else None
        why = "" if tried is None else f"; best tried pose: {tried.why_empty}"
        seen = " the camera sees (--no-visibility-gate to plan without the camera)" if visibility else ""
        raise ConfigError("object pose", f"the hover search found no pose with a dual plan{seen} on "
                          f"{scenario.support!r}{why}")  # fmt: skip
    if score is not None:
        clear = [p for p in search.poses if p.dual_grasps > 0 and p.plan is not None
                 and score.unoccluded(robot, p.T_body_object, p.plan.grasps[0]).ok]  # fmt: skip
        # a pose whose first grasp the arms hide would never get `near`: take the next one
        best = clear[0] if clear else best
    x, y, z, yaw = best.xyz_yaw
    return replace(scenario, object_pose=(x, y, z, 0.0, 0.0, yaw)), search


def make_scenes(robot: Robot, db: GraspDatabase, d_safe: float = 0.005, *, support: Any = None,
                T_body_object: Transform | None = None,
                grasp_d_safe: float = 0.0, grasp_support_d_safe: float = 0.002,
                ) -> tuple[CollisionScene, CollisionScene]:
    """Collision scenes of the robot, the database's object and its support: ``(scene, grasp_scene)``.

    ``grasp_scene`` leaves the fingers out of the arm–object pairs (they touch when grasping;
    never the support). ``d_safe`` [m] is the clearance the servo's dampers keep; the planner's
    approaching poses put open fingers 1–2 cm from the object, so the default is below that.
    ``grasp_d_safe`` [m] is the clearance of ``grasp_scene`` (close-in and closing): the planner
    accepts a grasp whose palm is 0–2 mm from the object (the crawler's best 4-DoF grasps), so
    a 5 mm damper there held the TCP up to 15 mm short of the grasp along its approach axis while
    the object swayed toward the palm; 0 still forbids any penetration. ``grasp_support_d_safe``
    [m] is its clearance from the support (default ``d_safe``): the fingers reach the object, not
    the ground (the planner keeps ``PlannerConfig.support_clearance``, 6 mm, there; with 0 the
    lagging arms dipped 1–2 mm into the ground while closing in under a 2 cm / 1 Hz hover).
    ``support`` (a spec or :class:`~graspkit.support.Support`) is placed under the object for
    gravity along the body's -z at ``T_body_object`` (default: the object upright).
    """
    from graspkit.support import make_support

    mesh = db.mesh()
    g_object = None if T_body_object is None else invert(T_body_object)[:3, :3] @ np.array([0.0, 0.0, -1.0])
    placed = make_support(support, mesh, g_object)
    return (
        CollisionScene(robot, mesh, d_safe=d_safe, support=placed if placed else None),
        CollisionScene(robot, mesh, d_safe=grasp_d_safe, allow_finger_contact=True,
                       support=placed if placed else None,
                       support_d_safe=grasp_support_d_safe, exact_hand=True),
    )


def build_episode(
    robot: Robot,
    plan: GraspPlan,
    scenario: ScenarioConfig,
    seed: int,
    duration: float,
    *,
    perception: Any = None,
    near: Any = None,
) -> Episode:
    """The world, mission and monitor of one seeded episode (hover at the world origin).

    ``perception``: an estimate source (``graspkit.perception.source.PerceptionSource``) instead
    of the noisy truth; ``near``: the UAV's check before ``near`` (``Episode.near``).
    """
    rng = np.random.default_rng(seed)
    uav = UavMotion(
        amplitude=scenario.oscillation, frequency=scenario.frequency,
        attitude_amplitude=scenario.attitude, seed=int(rng.integers(2**62)),
    )  # fmt: skip
    obj = ObjectMotion(
        T_world_start=scenario.T_body_object, direction=scenario.object_direction, speed=scenario.object_speed
    )
    estimates: Any
    if perception is not None:
        estimates = perception
    else:
        stream = EstimateStream(
            noise=PoseNoise(position_std=scenario.noise, rotation_std=scenario.rotation_noise),
            rate=scenario.camera_rate, latency=scenario.latency, dropout=scenario.dropout,
            seed=int(rng.integers(2**62)),
        )  # fmt: skip
        estimates = TraceEstimates(stream.generate(lambda t: relative_pose(uav, obj, t), duration))
    return Episode(
        uav=uav,
        obj=obj,
        estimates=estimates,
        lag=ArmLag(time_constant=scenario.lag, closing_time=scenario.closing_time),
        mission=Mission(MissionConfig(watchdog_timeout=scenario.watchdog)),
        monitor=FallbackMonitor(plan, scenario.fallback),
        seed=seed,
        near=near,
    )


def simulate(
    robot: Robot,
    db: GraspDatabase,
    scenario: ScenarioConfig | None = None,
    *,
    episodes: int = 10,
    seed: int = 0,
    config: SimConfig | None = None,
    plan: GraspPlan | None = None,
    scenes: tuple[CollisionScene, CollisionScene] | None = None,
    perception: bool = False,
) -> tuple[SimulationResult, GraspPlan]:
    """Run ``episodes`` seeded episodes of one scenario (episode ``i`` uses seed ``seed + i``).

    The grasps are planned once for the nominal object pose (unless ``plan`` is given); every
    episode starts a fresh mission and fallback monitor on that plan.

    Returns:
        ``(result, plan)``.

    Raises:
        ConfigError: ``episodes`` < 1, or the plan has no grasp (its reason in the message).
    """
    if episodes < 1:
        raise ConfigError("episodes", f"must be >= 1, got {episodes}")
    scenario = scenario or ScenarioConfig()
    config = config or SimConfig()
    gate_on = perception if scenario.visibility_gate is None else scenario.visibility_gate
    scenario, _ = resolve_scenario(robot, db, scenario, visibility=gate_on)
    scene, grasp_scene = scenes or make_scenes(robot, db, support=scenario.support, T_body_object=scenario.T_body_object)
    if plan is None:
        plan = plan_grasps(robot, db, scenario.T_body_object, robot.home, planner_config(robot, scenario, perception=perception),
                           scene=scene)  # fmt: skip
    target = GraspTarget.from_plan(plan)  # raises with why_empty when the plan is empty
    results: list[EpisodeResult] = []
    near = _visibility_gate(robot, db, scenario) if gate_on else None
    for i in range(episodes):
        # the tracker starts from the pose the grasps were planned for (the UAV flew there for it)
        source = _perception(robot, db, scenario, seed + i) if perception else None
        episode = build_episode(robot, plan, scenario, seed + i, config.duration, perception=source, near=near)
        results.append(run_episode(robot, db, episode, target, config, scene=scene, grasp_scene=grasp_scene))
    return SimulationResult(tuple(results)), plan


def physics_world(robot: Robot, db: GraspDatabase, scenario: ScenarioConfig, config: Any = None,
                  support: Any = "ground") -> Any:  # fmt: skip
    """The MuJoCo world of a scenario: hover at the world origin, the object at its pose on ``support``."""
    from graspkit.physics import ObjectBody, PhysicsWorld
    from graspkit.support import make_support

    T_world_object = scenario.T_body_object
    gravity_object = T_world_object[:3, :3].T @ np.array([0.0, 0.0, -1.0])
    quality = db.quality_config
    return PhysicsWorld(
        robot, ObjectBody.from_database(db), T_world_object,
        support=make_support(support, db.mesh(), gravity_object), config=config,
        quality_mu=(quality.mu, quality.soft_mu),
    )  # fmt: skip


def simulate_physics(
    robot: Robot,
    db: GraspDatabase,
    scenario: ScenarioConfig | None = None,
    *,
    episodes: int = 10,
    seed: int = 0,
    config: Any = None,
    plan: GraspPlan | None = None,
    scenes: tuple[CollisionScene, CollisionScene] | None = None,
    support: Any = None,
    estimates: Any = None,
    perception: bool = False,
) -> tuple[Any, GraspPlan]:
    """Run ``episodes`` seeded physics episodes (``graspkit.physics``) of one scenario.

    The same plan, missions and monitors as :func:`simulate`; the estimates are the physics'
    truth plus the scenario's noise, or rendered frames tracked live (``perception``), or
    ``estimates(seed) -> source`` (any source with the simulator's ``poll``).
    Returns ``(PhysicsSimulationResult, plan)``.
    """
    from graspkit.physics import (
        NoisyEstimates,
        PhysicsEpisodeConfig,
        PhysicsSimulationResult,
        run_physics_episode,
    )

    if episodes < 1:
        raise ConfigError("episodes", f"must be >= 1, got {episodes}")
    scenario = scenario or ScenarioConfig()
    if support is not None:
        scenario = replace(scenario, support=support)
    config = config or PhysicsEpisodeConfig()
    gate_on = perception if scenario.visibility_gate is None else scenario.visibility_gate
    scenario, _ = resolve_scenario(robot, db, scenario, visibility=gate_on)
    support = scenario.support
    scene, grasp_scene = scenes or make_scenes(robot, db, support=support, T_body_object=scenario.T_body_object)
    if plan is None:
        plan = plan_grasps(robot, db, scenario.T_body_object, robot.home, planner_config(robot, scenario, perception=perception),
                           scene=scene)  # fmt: skip
    target = GraspTarget.from_plan(plan)
    world = physics_world(robot, db, scenario, config.physics, support)
    results = []
    near = _visibility_gate(robot, db, scenario) if gate_on else None
    for i in range(episodes):
        episode = build_episode(robot, plan, scenario, seed + i, config.sim.duration, near=near)
        rng = np.random.default_rng([seed + i, 1])
        if perception and estimates is None:
            # rendered frames of the object, its support and the arms at the physics' joints
            source: Any = _perception(robot, db, scenario, seed + i)
        else:
            source = estimates(seed + i) if estimates is not None else NoisyEstimates(
                PoseNoise(position_std=scenario.noise, rotation_std=scenario.rotation_noise),
                rate=scenario.camera_rate, latency=scenario.latency, dropout=scenario.dropout,
                seed=int(rng.integers(2**62)),
            )  # fmt: skip
        world.reset()
        results.append(run_physics_episode(robot, db, replace(episode, estimates=source), target, world, config,
                                           scene=scene, grasp_scene=grasp_scene))  # fmt: skip
    return PhysicsSimulationResult(tuple(results)), plan


def planner_config(robot: Robot, scenario: ScenarioConfig, *, perception: bool = False) -> PlannerConfig:
    """The planner settings of a scenario: the defaults, and with ``perception`` the execution
    spread widened by the sensor's systematic depth error at the planned range.

    A depth camera's calibration reads every depth a fixed fraction too far or too near (the D435
    model: 0.5 %, 2.1 mm at the crawler's 0.42 m): the tracker cannot see it, so every estimate sits
    that far along the view, and a grasp must hold with its TCP moved by it. The spread is
    ``hypot(pose_uncertainty position, depth_scale_error × range)`` (the bias's sign and direction
    are not known to the planner). On the paper's crawler, rendered frames through the D435 model:
    50 % of 20 episodes grasped with the default spread, 100 % with the widened one
    (``docs/perception.md``).
    """
    config = PlannerConfig()
    if not perception:
        return config
    from graspkit.perception.sensor import SensorConfig

    sensor = SensorConfig.named(scenario.sensor) if isinstance(scenario.sensor, str) else scenario.sensor
    if robot.camera_frame is None or not sensor.depth_scale_error:
        return config
    T_body_camera = robot.frame_pose(robot.camera_frame, robot.home)
    distance = float(np.linalg.norm(scenario.T_body_object[:3, 3] - T_body_camera[:3, 3]))
    sigma_p, sigma_r = config.pose_uncertainty
    return replace(config, pose_uncertainty=(float(np.hypot(sigma_p, abs(sensor.depth_scale_error) * distance)), sigma_r))


def _perception(robot: Robot, db: GraspDatabase, scenario: ScenarioConfig, seed: int) -> Any:
    from graspkit.perception.source import perception_source

    return perception_source(robot, db.mesh(), scenario.T_body_object, support=scenario.support,
                             sensor=scenario.sensor, mismatch=scenario.model_mismatch,
                             rate=scenario.camera_rate, seed=seed)  # fmt: skip


def _visibility_gate(robot: Robot, db: GraspDatabase, scenario: ScenarioConfig) -> Any:
    from graspkit.perception.visibility import VisibilityGate, VisibilityModel

    model = VisibilityModel.for_robot(robot, db.mesh())
    return VisibilityGate(robot, model, oscillation=scenario.oscillation, attitude=scenario.attitude)


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` produced."""

    result: SimulationResult
    plan: GraspPlan
    db: GraspDatabase
    plot: Path | None
    record: Path | None
    seconds: dict[str, float]
    scenario: ScenarioConfig | None = None
    search: Any = None
    physics: Any = None
    physics_record: Path | None = None


def load_database(name_or_path: str, gripper: str = "strong", *, scale: float = 1.0,
                  repair: str = "auto") -> GraspDatabase:
    """A ``.gkdb`` file, or the database of a bundled object (or mesh file) for ``gripper``.

    For an object the bundled database is used when it was built from the current mesh with the
    default parameters; otherwise one is built once and cached (``graspkit.database.cached``).
    ``scale`` and ``repair`` are those of :func:`graspkit.mesh.load_mesh` (a mesh file in
    millimetres: ``scale=0.001``); a database refuses them.
    """
    path = Path(name_or_path)
    if path.suffix == ".gkdb":
        if scale != 1.0 or repair != "auto":
            raise ConfigError("scale" if scale != 1.0 else "repair",
                              f"applies to a mesh; {name_or_path} is a database")
        return GraspDatabase.load(path)
    from graspkit.assets import object_mesh
    from graspkit.database import cached
    from graspkit.gripper import load_gripper
    from graspkit.mesh import load_mesh

    return cached(load_mesh(object_mesh(name_or_path), scale=scale, repair=repair), load_gripper(gripper))


def run_demo(
    out_dir: str | Path = "graspkit-demo",
    *,
    robot_name: str = "aerial_dual_arm_4dof",
    object_name: str = "crawler",
    episodes: int = 5,
    seed: int = 0,
    scenario: ScenarioConfig | None = None,
    physics: bool = True,
) -> DemoResult:
    """Load (or build and cache) the database, plan, run seeded episodes, write plot and record;
    with ``physics`` also execute the best grasp once in MuJoCo (``physics.npz``).

    The default scenario is :class:`ScenarioConfig` with no object pose: the best pose of
    :func:`graspkit.planner.search_hover` on its support (the object on the ground below the UAV);
    the pose used is ``DemoResult.scenario.object_pose``.
    """
    from graspkit.robot import load_robot
    from graspkit.simulator import plot_joints, save_record

    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    robot = load_robot(robot_name)
    db = load_database(object_name, robot.arm(robot.arm_names[0]).gripper or "strong")
    seconds["load"] = time.perf_counter() - t0
    scenario = scenario or ScenarioConfig(object_pose=None)
    t0 = time.perf_counter()
    scenario, search = resolve_scenario(robot, db, scenario)
    seconds["hover"] = time.perf_counter() - t0
    scenes = make_scenes(robot, db, support=scenario.support, T_body_object=scenario.T_body_object)
    t0 = time.perf_counter()
    plan = plan_grasps(robot, db, scenario.T_body_object, robot.home, PlannerConfig(), scene=scenes[0])
    seconds["plan"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    result, plan = simulate(robot, db, scenario, episodes=episodes, seed=seed, config=SimConfig(record=True),
                            plan=plan, scenes=scenes)  # fmt: skip
    seconds["simulate"] = time.perf_counter() - t0
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    shown = next((e for e in result.episodes if e.switches), result.episodes[0])
    plot = plot_joints(out / "joints.png", robot, shown, title=f"{object_name}: joints of episode seed {shown.seed}")
    record = save_record(out / "episodes.npz", robot, result.episodes, object_name=object_name)
    physics_result, physics_record = None, None
    if physics:
        from graspkit.physics import PhysicsEpisodeConfig

        t0 = time.perf_counter()
        physics_result, _ = simulate_physics(robot, db, scenario, episodes=1, seed=seed, plan=plan, scenes=scenes,
                                             config=PhysicsEpisodeConfig(record=True))  # fmt: skip
        seconds["physics"] = time.perf_counter() - t0
        physics_record = save_record(out / "physics.npz", robot, physics_result.episodes, object_name=object_name)
    return DemoResult(result=result, plan=plan, db=db, plot=plot, record=record, seconds=seconds,
                      scenario=scenario, search=search, physics=physics_result,
                      physics_record=physics_record)  # fmt: skip


__all__ = [
    "resolve_scenario",
    "DEFAULT_OBJECT_POSE",
    "DemoResult",
    "ScenarioConfig",
    "build_episode",
    "load_database",
    "make_scenes",
    "physics_world",
    "planner_config",
    "run_demo",
    "simulate",
    "simulate_physics",
]
