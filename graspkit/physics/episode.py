"""The closed grasp loop in physics: approach → close in → close → lift → hold, judged on the held object.

:func:`run_physics_episode` runs the kinematic simulator's loop (``graspkit.simulator``) with the
world replaced by a :class:`~graspkit.physics.world.PhysicsWorld`: at the servo rate it reads the
joints and the object pose from MuJoCo, feeds the estimate source, the pose filter, the mission
machines, the fallback monitor and :func:`~graspkit.servo.servo_step`, and sends the command to
the joint servos and grippers; between ticks MuJoCo steps at its own timestep while the UAV's
mocap target follows the trajectory. Once the grippers have closed (their force reached the
bound, or the fingers met on air) the object is lifted ``lift_height`` — by the UAV climbing (an
aerial robot) or by the arms (a fixed base) — and held for ``hold_seconds`` while the UAV keeps
oscillating.

Success (:class:`PhysicsEpisodeResult`): the object is off the support by at least
``lift_fraction`` of the lift, it stays within ``slip_tolerance`` [m] and ``slip_tolerance_deg``
of its pose relative to every gripper during the hold, every finger pad still touches it, no arm
entered the airframe or the safe volume (measured with the collision scene, as the kinematic
simulator does) and no joint left its limits.

``start="waypoint"`` (paper Fig. 6): the UAV starts ``FlightConfig.offset`` away from the hover
pose and flies toward the hover pose chosen relative to the *estimated* object with a speed- and
acceleration-limited position controller (:class:`FlightConfig`); the UAV sends ``near`` once it is
within ``near_radius`` and slow, then the grasp follows; the climb of the lift is the start of the
homing.

Estimates: any source with the simulator's ``poll(t, dt, T_body_object, T_body_camera)`` (the
episode's ``estimates``): :class:`NoisyEstimates` (the physics' truth plus the scenario's noise
model, the default) or a perception source that renders frames from the true pose.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graspkit.errors import ConfigError
from graspkit.physics.config import PhysicsConfig
from graspkit.physics.sources import FlightConfig, WaypointFlight
from graspkit.physics.world import PhysicsWorld
from graspkit.robot import Robot
from graspkit.servo import GraspTarget, Phase, ServoConfig, ServoState, servo_step
from graspkit.simulator import Episode, PoseFilter, SimConfig, grasp_success
from graspkit.transforms import invert, log_so3, twist_between
from graspkit.typed import FloatArray, Transform

_PLANNER_SERVOING = ("approaching", "grasping")
_GRAVITY_WORLD = np.array([0.0, 0.0, -9.81])  # [m/s²]
#: where an episode starts: hovering over the object, or flying in from a waypoint
START_MODES = ("hover", "waypoint")
#: aperture beyond the grasp width the fingers open to while approaching [m]: the database's
#: candidates were checked clear of the object with each finger 5 mm off its contact
#: (``graspkit.candidates`` clearance); the servo's default 2 cm puts an open finger into the
#: neighbouring part of a slot-like grasp (the crawler's tracks), which physics does not forgive
OPEN_MARGIN = 0.01


@dataclass(frozen=True, kw_only=True)
class PhysicsEpisodeConfig:
    """Settings of :func:`run_physics_episode` (units in brackets).

    Attributes:
        sim: the loop's settings shared with the kinematic simulator (servo, filter, odometry,
            checks, clearance; ``duration`` is the longest time to close the grippers [s]). The
            servo opens the fingers :data:`OPEN_MARGIN` beyond the grasp width.
        physics: contact and solver settings.
        lift_height: [m]. lift_time: duration of the lift [s] (a cosine profile).
        settle_time: wait after the grippers closed, before lifting [s] (the squeeze settles).
        hold_seconds: the hold under oscillation [s].
        lift_fraction: the object must rise at least this fraction of ``lift_height``.
        slip_tolerance: largest move of the object relative to a gripper during the hold [m].
        slip_tolerance_deg: largest turn of it [deg].
        limit_tolerance: a joint this far past its limit counts as a violation [rad or m]
            (MuJoCo's limits are soft constraints).
        close_timeout: the grippers count as closed this long after the command [s] even when the
            force never reached 80 % of the bound (a finger blocked on a corner).
        start: ``hover`` (the UAV hovers at the planned pose) or ``waypoint``.
        flight: the position controller of a ``waypoint`` start.
        record: keep per-tick traces (for ``save_record`` and ``graspkit view --sim``).
    """

    sim: SimConfig = field(default_factory=lambda: SimConfig(duration=6.0, servo=ServoConfig(lead_time=0.08, open_margin=OPEN_MARGIN)))
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    lift_height: float = 0.05
    lift_time: float = 1.0
    settle_time: float = 0.2
    hold_seconds: float = 3.0
    lift_fraction: float = 0.8
    slip_tolerance: float = 0.01
    slip_tolerance_deg: float = 10.0
    limit_tolerance: float = 0.005
    close_timeout: float = 1.0
    start: str = "hover"
    flight: FlightConfig = field(default_factory=FlightConfig)
    record: bool = False

    def __post_init__(self) -> None:
        for name in ("lift_time", "hold_seconds", "slip_tolerance", "slip_tolerance_deg", "limit_tolerance",
                     "close_timeout"):  # fmt: skip
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"PhysicsEpisodeConfig.{name}", f"must be > 0, got {value}")
        for name in ("lift_height", "settle_time"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"PhysicsEpisodeConfig.{name}", f"must be >= 0, got {value}")
        if not 0.0 < self.lift_fraction <= 1.0:
            raise ConfigError("PhysicsEpisodeConfig.lift_fraction", f"must be in (0, 1], got {self.lift_fraction}")
        if self.start not in START_MODES:
            raise ConfigError("PhysicsEpisodeConfig.start", f"expected one of {START_MODES}, got {self.start!r}")


@dataclass(frozen=True, kw_only=True, eq=False)
class PhysicsEpisodeResult:
    """Outcome and metrics of one physics episode.

    Attributes:
        seed: the episode's seed.
        success: held, no airframe contact, no joint-limit violation.
        held: lifted, within the slip tolerances and touched by every finger at the end.
        lifted: the object rose at least ``lift_fraction`` of the lift off its support.
        slip_max: largest move of the object relative to a gripper during the hold [m] (NaN
            without a hold).
        slip_max_deg: largest turn of it [deg] (NaN without a hold).
        max_contact_force: largest contact force of any contact over the episode [N].
        realtime_factor: simulated seconds per wall-clock second.
        time_to_grasp: time the grippers finished closing [s] (NaN when they did not).
        contact_error: the kinematic simulator's contact error at closing [m] (NaN without).
        switches, min_clearance, max_joint_speed, max_speed_ratio, limit_violations, intrusions,
            estimates, events, final_key: as in ``graspkit.simulator.EpisodeResult``.
        reason: ``held``, ``slipped``, ``dropped`` (not lifted), ``timeout`` (never closed),
            ``intrusion`` or ``limits``.
        duration: simulated time [s].
        trace: per-tick arrays when recorded, else None.
    """

    seed: int
    success: bool
    held: bool
    lifted: bool
    slip_max: float
    slip_max_deg: float
    max_contact_force: float
    realtime_factor: float
    time_to_grasp: float
    contact_error: float
    switches: int
    min_clearance: float
    max_joint_speed: float
    max_speed_ratio: float
    limit_violations: int
    intrusions: int
    reason: str
    duration: float
    estimates: int = 0
    events: tuple[Any, ...] = ()
    final_key: tuple[Any, ...] | None = None
    trace: dict[str, Any] | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly metrics: the kinematic simulator's keys plus the physics' own."""

        def num(x: float, nd: int) -> float | None:
            return None if not np.isfinite(x) else round(float(x), nd)

        return {
            "seed": int(self.seed), "success": bool(self.success),
            "time_to_grasp": num(self.time_to_grasp, 4), "switches": int(self.switches),
            "min_clearance": round(float(self.min_clearance), 5), "max_joint_speed": round(float(self.max_joint_speed), 4),
            "max_speed_ratio": round(float(self.max_speed_ratio), 4), "limit_violations": int(self.limit_violations),
            "intrusions": int(self.intrusions), "contact_error": num(self.contact_error, 5), "reason": self.reason,
            "estimates": int(self.estimates), "events": [e.to_dict() for e in self.events],
            "held": bool(self.held), "lifted": bool(self.lifted), "slip_max": num(self.slip_max, 6),
            "slip_max_deg": num(self.slip_max_deg, 4), "max_contact_force": round(float(self.max_contact_force), 3),
            "realtime_factor": round(float(self.realtime_factor), 2), "duration": round(float(self.duration), 4),
        }  # fmt: skip


@dataclass(frozen=True, eq=False)
class PhysicsSimulationResult:
    """Physics episodes of one batch and their totals."""

    episodes: tuple[PhysicsEpisodeResult, ...]

    def _rate(self, name: str) -> float:
        return float(np.mean([getattr(e, name) for e in self.episodes])) if self.episodes else 0.0

    @property
    def success_rate(self) -> float:
        """Fraction of successful episodes."""
        return self._rate("success")

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` object of ``graspkit simulate --physics``."""
        eps = self.episodes
        return {
            "episodes": [e.to_dict() for e in eps],
            "success_rate": self.success_rate,
            "held_rate": self._rate("held"),
            "lifted_rate": self._rate("lifted"),
            "switches": int(sum(e.switches for e in eps)),
            "limit_violations": int(sum(e.limit_violations for e in eps)),
            "min_clearance": round(float(min((e.min_clearance for e in eps), default=np.inf)), 5),
            "intrusions": int(sum(e.intrusions for e in eps)),
            "realtime_factor": round(float(np.median([e.realtime_factor for e in eps])), 2) if eps else None,
        }


def _at(odometry: list[tuple[float, Transform]], stamp: float) -> Transform:
    """The recorded body pose of the tick nearest ``stamp`` (estimates are captured on ticks)."""
    times = np.array([t for t, _ in odometry])
    return odometry[int(np.argmin(np.abs(times - stamp)))][1]


def _lift_profile(s: FloatArray) -> FloatArray:
    """0 → 1 over s ∈ [0, 1] with zero speed at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * s)


def run_physics_episode(
    robot: Robot,
    db: Any,
    episode: Episode,
    target: GraspTarget,
    world: PhysicsWorld,
    config: PhysicsEpisodeConfig,
    *,
    scene: Any = None,
    grasp_scene: Any = None,
    T_body_object_nominal: Transform | None = None,
) -> PhysicsEpisodeResult:
    """Run one episode in ``world`` (built for this episode: object at rest on its support).

    Args:
        robot: the robot.
        db: the object's grasp database (contact points for the contact error).
        episode: the estimate source, mission, monitor and seed (``episode.uav``'s
            ``T_world_body(t)`` is the prescribed hover trajectory; ``obj`` and ``lag`` are unused:
            the physics moves them).
        target: the grasp to start with (the monitor's current one takes over when given).
        world: the physics world, reset to its initial state.
        config: loop, lift, hold and success settings.
        scene: collision scene for the servo's dampers and the clearance metric.
        grasp_scene: the same scene with finger contact allowed (closing in).
        T_body_object_nominal: the planned object pose in the body frame; a waypoint start flies
            to the hover pose that puts the estimated object there (default: the pose at t = 0).

    Returns:
        :class:`PhysicsEpisodeResult`.
    """
    wall0 = time.perf_counter()
    sc = config.sim.servo
    dt = sc.dt
    # the largest physics step not above the configured one that divides the servo tick
    n_sub = max(1, int(np.ceil(dt / world.config.timestep - 1e-9)))
    world.set_timestep(dt / n_sub)
    h = dt / n_sub
    mission, monitor = episode.mission, episode.monitor
    arms = target.arms
    arm_q = np.concatenate([robot.arm_q_indices(a) for a in robot.arm_names])
    arm_v = np.concatenate([robot.arm_v_indices(a) for a in robot.arm_names])
    vmax = robot.velocity_limit[arm_v]
    n_fingers = {a: len(robot.arm(a).finger_joints) for a in robot.arm_names}
    T_body_camera = robot.frame_pose(robot.camera_frame, robot.home) if robot.camera_frame else np.eye(4)
    up_world = -_GRAVITY_WORLD / np.linalg.norm(_GRAVITY_WORLD)
    T_bo_nominal = np.asarray(
        invert(world.T_world_body0) @ world.T_world_object0 if T_body_object_nominal is None else T_body_object_nominal
    )

    waypoint = config.start == "waypoint" and world.floating
    hover_p0 = np.asarray(episode.uav.T_world_body(0.0))[:3, 3]
    flight = WaypointFlight(config.flight, hover_p0 + np.asarray(config.flight.offset)) if waypoint else None

    def offset_at() -> FloatArray:
        return flight.p - hover_p0 if flight is not None else np.zeros(3)

    climb = {"t0": np.inf, "height": 0.0}

    def body_targets(ts: Any, off0: FloatArray, off1: FloatArray) -> Transform:
        T = np.asarray(episode.uav.T_world_body(ts)).copy()
        s = (ts - ts[0] + h) / (len(ts) * h)
        T[:, :3, 3] += off0 + (off1 - off0) * s[:, None]
        rise = climb["height"] * _lift_profile((ts - climb["t0"]) / config.lift_time)
        T[:, :3, 3] += rise[:, None] * up_world
        return T

    if world.floating:
        # the UAV starts on its trajectory (a jump to it would jolt the arms)
        start = np.asarray(episode.uav.T_world_body(0.0)).copy()
        start[:3, 3] += offset_at()
        world.reset(world.q(), T_world_body=start)

    q = world.q()
    state = ServoState.initial(robot, q)
    for signal in ("start", "take_off_done", "reached"):
        mission.emit(signal, 0.0)
    found = near = False
    n_estimates = 0
    latest: Transform | None = None
    pose_filter = PoseFilter(config.sim.filter) if config.sim.filter is not None else None
    T_wb_prev = world.T_world_body()
    next_check = 0.0
    min_clear = np.inf
    max_speed = max_ratio = max_force = 0.0
    violations = intrusions = 0
    t_grasp = contact_err = np.nan
    open_aperture = np.array([float(np.sum(q[robot.finger_q_indices(a)])) for a in arms])
    close_since: float | None = None
    stage = "servo"  # servo → settle → lift → hold → done
    stage_t = 0.0
    q_hold: FloatArray | None = None
    q_lift: FloatArray | None = None
    tcp_frames: list[str] = []
    T_object0_tcp: FloatArray | None = None  # (arms, 4, 4): the TCPs in the object frame when the hold began
    slip = slip_deg = np.nan
    rec: dict[str, list[Any]] = {k: [] for k in ("time", "q", "q_cmd", "T_world_body", "T_world_object",
                                                 "T_body_object_estimate", "phase", "grasp_key", "closure",
                                                 "slip", "finger_force", "other_force", "actuator_force",
                                                 "position_error")}  # fmt: skip
    closure = np.zeros(len(arms))
    odometry: list[tuple[float, Transform]] = []  # (tick time, T_world_body): the body's recent poses
    cmd_q = q.copy()
    phase_name = "approach"
    pos_err = np.full(len(arms), np.nan)
    estimate: Transform | None = None
    hold_end = np.inf
    k = 0
    while True:
        t = k * dt
        q = world.q()
        T_wb = world.T_world_body()
        T_wo = world.T_world_object()
        T_bo = invert(T_wb) @ T_wo
        contacts = world.contacts()
        max_force = max(max_force, contacts.max_force)

        # --- estimates, mission, monitor (as the kinematic simulator) ---------------------------
        # once the grippers have closed nothing reads the estimate any more: the source rests
        batch = episode.estimates.poll(t, dt, T_bo, T_body_camera, q=q, T_world_body=T_wb) if stage == "servo" else []
        arrived = bool(batch)
        n_estimates += len(batch)
        odometry.append((t, T_wb))
        if len(odometry) > 64:
            del odometry[:-64]
        for stamp, T_est in batch:
            latest = T_est
            if pose_filter is not None:
                # the flight controller's own state estimate of the body at the capture time
                frame = _at(odometry, stamp) if config.sim.odometry else np.eye(4)
                pose_filter.update(frame @ T_est, stamp)
        twist = None
        if latest is None or stage != "servo":
            estimate = None if stage == "servo" else estimate  # the servo no longer reads it
        elif pose_filter is None:
            estimate = latest
        elif config.sim.odometry:
            T_wo_hat, _ = pose_filter.at(t)
            estimate = invert(T_wb) @ T_wo_hat
            twist = twist_between(invert(T_wb_prev) @ T_wo_hat, estimate, dt)
        else:
            estimate, twist = pose_filter.at(t)
        T_wb_prev = T_wb
        if arrived and not found:
            found = True
            mission.emit("found", t)
            mission.emit("grasps_ready", t)
            if flight is None:
                mission.emit("near", t)
                near = True
        if flight is not None and stage == "servo":
            goal = flight.p.copy()
            if estimate is not None:
                # the hover pose that puts the estimated object where the grasps were planned (the
                # oscillation cancels: the estimate is relative to the oscillating body)
                goal = (T_wb @ estimate @ invert(T_bo_nominal))[:3, 3]
            off_before = offset_at().copy()
            flight.step(goal, dt)
            if not near and found and np.linalg.norm(goal - flight.p) < config.flight.near_radius \
                    and np.linalg.norm(flight.v) < config.flight.near_speed:  # fmt: skip
                near = True
                mission.emit("near", t)
        else:
            off_before = offset_at().copy()
        mission.step(t, estimate=arrived)
        home = bool(mission.arms_should_home(t))

        if stage == "servo":
            if monitor is not None and estimate is not None:
                monitor.publish(t, estimate, q, gravity_body=T_wb[:3, :3].T @ _GRAVITY_WORLD)
                if t + 1e-12 >= next_check and state.phase in (Phase.APPROACH, Phase.CLOSE_IN) and near:
                    next_check = t + config.sim.check_period
                    result = monitor.check(t)
                    if result is not None and result.event is not None:
                        mission.emit("unreachable", t)
            grasp = monitor.current if monitor is not None else target
            active = near and (str(mission.states["planner"]) in _PLANNER_SERVOING or state.phase in (Phase.CLOSE, Phase.HOLD))
            use_scene = grasp_scene if state.phase in (Phase.CLOSE_IN, Phase.CLOSE) and grasp_scene is not None else scene
            before = state.phase
            state = state.sensed(q, closure=closure, t=t)
            cmd, state = servo_step(
                robot, state, grasp if active else None, estimate if active else None, sc,
                scene=use_scene, home=home, estimate_velocity=twist if active else None,
            )  # fmt: skip
            if before is Phase.APPROACH and cmd.phase is Phase.CLOSE_IN:
                mission.emit("in_approach", t)
            if cmd.phase is Phase.CLOSE and monitor is not None:
                monitor.freeze()
            if cmd.phase not in (Phase.CLOSE, Phase.HOLD):
                open_aperture = cmd.aperture.copy()
            cmd_q = cmd.q_cmd.copy()
            pos_err = np.resize(np.asarray(cmd.position_error, dtype=float), len(robot.arm_names))
            cmd_arms = arms if state.target is None else state.target.arms
            closing = np.asarray(cmd.gripper_close, dtype=bool)
            for j, arm in enumerate(cmd_arms):
                world.set_gripper(arm, None if closing[j] else float(cmd.aperture[j]))
            if closing.any():
                close_since = t if close_since is None else close_since
                closure = np.array([_closed(world, robot, a, contacts, n_fingers[a], t - close_since, config)
                                    for a in cmd_arms], dtype=float)  # fmt: skip
            else:
                close_since, closure = None, np.zeros(len(cmd_arms))
            phase_name = cmd.phase.value
            if cmd.phase is Phase.HOLD and state.target is not None:
                t_grasp = t
                _, contact_err = grasp_success(robot, db, state.target, q, T_bo, open_aperture,
                                               config.sim.contact_tolerance)  # fmt: skip
                mission.emit("grasped", t)
                stage, stage_t, q_hold = "settle", t, cmd_q.copy()
                arms = state.target.arms
            elif t >= config.sim.duration:
                stage = "done"
        elif stage == "settle" and t - stage_t >= config.settle_time - 1e-9:
            stage, stage_t = "lift", t
            if world.floating:
                climb.update(t0=t, height=config.lift_height)
            elif q_hold is not None:
                q_lift = _arm_lift(robot, arms, q_hold, T_wb, up_world * config.lift_height)
        elif stage == "lift" and t - stage_t >= config.lift_time - 1e-9:
            stage, stage_t = "hold", t
            hold_end = t + config.hold_seconds
            tcp_frames = [robot.arm(a).tcp_frame for a in arms]
            T_object0_tcp = invert(T_wo) @ world.frame_poses(tcp_frames)
            slip = slip_deg = 0.0
        if stage in ("settle", "lift", "hold"):
            phase_name = stage
            if stage == "lift" and q_lift is not None and q_hold is not None:
                s = float(_lift_profile(np.array((t - stage_t + dt) / config.lift_time)))
                cmd_q = q_hold + s * (q_lift - q_hold)
            world.set_arm_command(cmd_q)
        if stage == "hold" and T_object0_tcp is not None:
            # the object's move relative to each gripper since the hold began
            T_rel = T_object0_tcp @ invert(world.frame_poses(tcp_frames)) @ T_wo
            slip = max(slip, float(np.linalg.norm(T_rel[:, :3, 3], axis=-1).max()))
            slip_deg = max(slip_deg, float(np.degrees(np.linalg.norm(log_so3(T_rel[:, :3, :3]), axis=-1)).max()))
            if t >= hold_end - 1e-9:
                stage = "done"

        # --- metrics of this tick -------------------------------------------------------------------
        speed = np.abs(world.dq()[arm_q])
        max_speed = max(max_speed, float(speed.max()))
        max_ratio = max(max_ratio, float(np.max(speed / vmax)))
        tol = config.limit_tolerance
        if np.any(q < robot.lower - tol) or np.any(q > robot.upper + tol):
            violations += 1
        # the clearance every tick while the arms servo, every 0.1 s while they hold still
        if scene is not None and (stage == "servo" or k % max(1, round(0.1 / dt)) == 0 or stage == "done"):
            # only a pair nearer than the running minimum can lower it, and an intrusion is nearer
            # than 0: the broad phase drops the rest (exact, a third cheaper at the crawler's 5-7 cm)
            reach = min(config.sim.clearance_range, max(min_clear, 0.0))
            d = scene.distances(q, T_bo, pairs=("airframe",), max_distance=reach)
            clear = min(d.minimum, config.sim.clearance_range)
            min_clear = min(min_clear, clear)
            intrusions += int(clear < 0)
        if config.record:
            rec["time"].append(t)
            rec["q"].append(q.copy())
            rec["q_cmd"].append(cmd_q.copy())
            rec["T_world_body"].append(T_wb)
            rec["T_world_object"].append(T_wo)
            rec["T_body_object_estimate"].append(np.full((4, 4), np.nan) if estimate is None else estimate)
            rec["phase"].append(phase_name)
            rec["grasp_key"].append(_key_text(state.key))
            rec["closure"].append(np.resize(closure, len(robot.arm_names)).astype(float))
            rec["slip"].append(slip)
            rec["finger_force"].append([contacts.finger.get((a, i), 0.0) for a in robot.arm_names for i in range(2)])
            rec["other_force"].append([contacts.robot_object, contacts.robot_support, contacts.support])
            rec["actuator_force"].append(np.array(world.data.actuator_force))
            rec["position_error"].append(pos_err.copy())
        if stage == "done":
            break

        # --- the world between this tick and the next ---------------------------------------------
        if stage in ("lift", "hold"):
            # the grip is built: coarser physics steps while every loop stays saturated or stable
            n_hold = world.hold_substeps(dt)
            if n_hold != n_sub:
                n_sub, h = n_hold, dt / n_hold
                world.set_timestep(h)
        if stage in ("servo", "settle", "lift"):
            world.set_arm_command(cmd_q)
        if world.floating:
            ts = t + h * np.arange(1, n_sub + 1)
            # the weld lags its target by weld_lead: aim where the trajectory will be then
            world.step_along(body_targets(ts + world.weld_lead, off_before, offset_at()))
        else:
            world.step(n_sub)
        k += 1

    held, lifted, reason = _judge(world, robot, arms, contacts, config, stage_reached=np.isfinite(t_grasp),
                                  slip=slip, slip_deg=slip_deg, hold_started=T_object0_tcp is not None,
                                  up_world=up_world)  # fmt: skip
    if held and intrusions:
        reason = "intrusion"
    elif held and violations:
        reason = "limits"
    success = held and not intrusions and not violations
    events = tuple(monitor.events) if monitor is not None else ()
    trace: dict[str, Any] | None = None
    if config.record:
        trace = {key: np.asarray(v) for key, v in rec.items()}
        trace["events"] = events
    sim_time = world.time
    wall = time.perf_counter() - wall0
    return PhysicsEpisodeResult(
        seed=episode.seed, success=success, held=held, lifted=lifted, slip_max=slip, slip_max_deg=slip_deg,
        max_contact_force=max_force, realtime_factor=sim_time / wall if wall > 0 else np.inf,
        time_to_grasp=t_grasp, contact_error=contact_err, switches=len(events),
        min_clearance=float(min_clear) if np.isfinite(min_clear) else config.sim.clearance_range,
        max_joint_speed=max_speed, max_speed_ratio=max_ratio, limit_violations=violations, intrusions=intrusions,
        reason=reason, duration=sim_time, estimates=n_estimates, events=events, final_key=state.key, trace=trace,
    )  # fmt: skip


def _closed(world: PhysicsWorld, robot: Robot, arm: str, contacts: Any, n_fingers: int, since: float,
            config: PhysicsEpisodeConfig) -> float:  # fmt: skip
    """Measured closure of a gripper: 1 once every pad presses with 80 % of the bound, the fingers
    met (closed on air) or ``close_timeout`` passed; else the fraction of the timeout."""
    if n_fingers == 0:
        return 1.0
    bound = world.grip_force(arm)
    pressing = all(contacts.finger.get((arm, i), 0.0) >= 0.8 * bound for i in range(n_fingers))
    fingers = robot.finger_q_indices(arm)
    shut = bool(np.all(world.q()[fingers] <= robot.lower[fingers] + 1e-3))
    if pressing or shut or since >= config.close_timeout:
        return 1.0
    return min(since / config.close_timeout, 0.99)


def _arm_lift(robot: Robot, arms: tuple[str, ...], q_hold: FloatArray, T_world_body: Transform,
              rise_world: FloatArray) -> FloatArray:  # fmt: skip
    """Joints that raise every TCP by ``rise_world`` [m] (a fixed-base arm lifts with its joints)."""
    from graspkit.ik import solve_ik

    q = np.array(q_hold, dtype=float)
    rise_body = T_world_body[:3, :3].T @ rise_world
    for arm in arms:
        T = robot.tcp_pose(arm, q).copy()
        T[:3, 3] += rise_body
        result = solve_ik(robot, arm, T, q, method="dls", restarts=0)
        if result.converged:
            q = robot.with_arm(q, arm, np.asarray(result.q)[robot.arm_q_indices(arm)])
    return q


def _judge(world: PhysicsWorld, robot: Robot, arms: tuple[str, ...], contacts: Any, config: PhysicsEpisodeConfig,
           *, stage_reached: bool, slip: float, slip_deg: float, hold_started: bool,
           up_world: FloatArray) -> tuple[bool, bool, str]:  # fmt: skip
    """``(held, lifted, reason)`` at the end of the episode."""
    if not stage_reached:
        return False, False, "timeout"
    rise = float((world.T_world_object()[:3, 3] - world.T_world_object0[:3, 3]) @ up_world)
    lifted = hold_started and rise >= config.lift_fraction * config.lift_height and contacts.support < 1e-6
    if not lifted:
        return False, False, "dropped"
    touching = all(contacts.touching(a, len(robot.arm(a).finger_joints)) for a in arms)
    within = slip <= config.slip_tolerance and slip_deg <= config.slip_tolerance_deg
    if not (touching and within):
        return False, True, "slipped"
    return True, True, "held"


def _key_text(key: tuple[Any, ...] | None) -> str:
    import json

    return "" if key is None else json.dumps([[int(c), bool(f)] for c, f in key])


__all__ = [
    "OPEN_MARGIN",
    "START_MODES",
    "PhysicsEpisodeConfig",
    "PhysicsEpisodeResult",
    "PhysicsSimulationResult",
    "run_physics_episode",
]
