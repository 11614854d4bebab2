"""Kinematic closed-loop simulation of a grasp mission: one loop, metrics, record file, Fig. 15.

:func:`run_episode` owns the loop the servo does not (one tick per ``ServoConfig.dt``): the UAV
body and the object move, pose estimates arrive late and noisy, the mission machines are driven
with the paper's signals, the fallback monitor re-checks the grasp, :func:`~graspkit.servo.servo_step`
commands the arms, and the arms follow with a first-order lag while the grippers take their
closing time. Success is judged against the *true* object pose (:func:`grasp_success`).

Layering: the world models (``graspkit.scenario``), the mission machines (``graspkit.mission``) and
the fallback monitor (``graspkit.fallback``) sit in this module's own layer, so they are passed in
through an :class:`Episode` (duck-typed: the attributes used are listed there) and never
imported. ``graspkit.demo.build_episode`` assembles the standard one; ``graspkit.demo.simulate``
runs seeded batches.

Record file (``save_record``, ``graspkit simulate --record``): see ``docs/servo.md``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from graspkit.errors import ConfigError
from graspkit.perception.ekf import EkfConfig, ekf_init, ekf_predict, ekf_update
from graspkit.perception.source import PerceptionSource
from graspkit.robot import Robot
from graspkit.servo import GraspTarget, Phase, ServoConfig, ServoState, lag_lead_time, servo_step
from graspkit.transforms import invert, transform_points, twist_between
from graspkit.typed import FloatArray, Transform

#: mission machine states in which the servo drives the arms toward the grasp
_PLANNER_SERVOING = ("approaching", "grasping")
_GRAVITY_WORLD = np.array([0.0, 0.0, -9.81])  # [m/s²]


# --- estimate sources -------------------------------------------------------------------------------


class TraceEstimates:
    """Estimates from a precomputed trace (``graspkit.scenario.EstimateTrace``)."""

    def __init__(self, trace: Any) -> None:
        self.trace = trace

    def poll(self, t: float, dt: float, T_body_object: Transform, T_body_camera: Transform,
             **_: Any) -> list[tuple[float, Transform]]:  # fmt: skip
        """The ``(capture time [s], T_body_object)`` estimates arriving in ``(t − dt, t]``."""
        idx = self.trace.arrived_between(t - dt, t)
        return [(float(self.trace.capture_times[i]), np.asarray(self.trace.T_body_object[i])) for i in idx]


#: estimates rendered and tracked live: ``graspkit.perception.source.PerceptionSource``
PerceptionEstimates = PerceptionSource


class PoseFilter:
    """Constant-velocity EKF over the arriving estimates (``graspkit.perception.ekf``).

    It removes the estimates' latency (the pose is predicted to the current tick) and gives the
    servo the relative velocity for its feed-forward; it also averages the noise down.
    """

    def __init__(self, config: EkfConfig) -> None:
        self.config = config
        self.state: Any = None
        self.rejected = 0

    def update(self, T_body_object: Transform, stamp: float) -> None:
        """Fuse one estimate captured at ``stamp`` [s]."""
        if self.state is None:
            self.state = ekf_init(T_body_object, stamp, self.config)
            return
        predicted = ekf_predict(self.state, max(stamp, self.state.stamp), self.config)
        self.state, accepted, _ = ekf_update(predicted, T_body_object, self.config)
        self.rejected += int(not accepted)

    def at(self, t: float) -> tuple[Transform, FloatArray]:
        """Pose and twist ``[v, ω]`` predicted at ``t`` [s] (the state itself is unchanged)."""
        s = ekf_predict(self.state, max(t, self.state.stamp), self.config)
        return np.asarray(s.T_camera_object), np.asarray(s.velocity)


# --- configuration and results ----------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """Settings of :func:`run_episode`.

    Attributes:
        duration: longest episode [s]; no grasp by then is a failure.
        servo: servo settings (its ``dt`` is the loop period; the default leads the target by
            :func:`~graspkit.servo.lag_lead_time` of the default 0.05 s arm lag at 30 Hz, 0.068 s).
        filter: pose filter of the estimates (None: the servo gets the raw latest estimate
            and no velocity). The default white-acceleration density (0.01 m/s²/√Hz) suits a
            still or steadily moving object in the world frame: it averages ~20 estimates, and a
            5 mm-noise estimate stream filters to ~3 mm (0.05: ~4 mm, max 10 mm).
        odometry: the UAV knows its own pose (its flight controller's state estimate; the
            paper's indoor flights used motion capture): estimates are fused in the world frame,
            where the object is still or slow, and brought back to the body frame with the
            current body pose, which removes the latency of the body's own motion. The body
            velocity for the feed-forward is a finite difference of past odometry. False: the
            filter runs on the body-frame estimates.
        check_period: period of the synchronous fallback checks [s].
        contact_tolerance: ``None``: a grasp succeeds when the fingers' contacts hold (inside
            their friction cones) at the true object pose; a length [m] also requires the planned
            contacts within it of their planned places on the pads (see :func:`grasp_success`).
        clearance_range: safe-volume clearance is measured up to this distance [m] (farther
            reads as this value; the broad phase skips far pairs).
        record: keep per-tick traces in the result (for the record file and the plot).
        stop_at: time of a scripted emergency stop [s], or None.
        acceleration_feed: with ``odometry``, also give the servo the relative acceleration
            (a difference of the last two odometry twists) for its prediction over the lead.
    """

    duration: float = 6.0
    servo: ServoConfig = field(default_factory=lambda: ServoConfig(lead_time=lag_lead_time(0.05, 1.0 / 30.0)))
    filter: EkfConfig | None = field(default_factory=lambda: EkfConfig(acceleration_noise=0.01, position_noise=0.005))
    odometry: bool = True
    check_period: float = 0.1
    contact_tolerance: float | None = None
    clearance_range: float = 0.1
    record: bool = False
    stop_at: float | None = None
    acceleration_feed: bool = True

    def __post_init__(self) -> None:
        if self.contact_tolerance is not None and not (np.isfinite(self.contact_tolerance) and self.contact_tolerance > 0):
            raise ConfigError("SimConfig.contact_tolerance", f"must be None or > 0, got {self.contact_tolerance}")
        for name in ("duration", "check_period", "clearance_range"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"SimConfig.{name}", f"must be > 0, got {value}")


@dataclass(frozen=True, kw_only=True, eq=False)
class Episode:
    """One episode's world and mission, built by ``graspkit.demo.build_episode`` or by hand.

    Attributes:
        uav: has ``T_world_body(t) -> (4, 4)`` (``graspkit.scenario.UavMotion``).
        obj: has ``T_world_object(t) -> (4, 4)`` (``graspkit.scenario.ObjectMotion``).
        estimates: has ``poll(t, dt, T_body_object, T_body_camera, q=, T_world_body=) ->
            [(stamp, T_body_object)]``, the estimates arriving this tick (:class:`TraceEstimates`,
            ``graspkit.perception.source.PerceptionSource``); with ``summary(t_near)`` its dict
            lands in :attr:`EpisodeResult.perception`.
        lag: has ``step(q, q_cmd, dt)``, ``gripper_step(c, close, dt)`` and ``time_constant``
            (``graspkit.scenario.ArmLag``).
        mission: has ``emit(signal, t)``, ``step(t, estimate=)``, ``arms_should_home(t)`` and
            ``states`` (``graspkit.mission.Mission``).
        monitor: has ``current``, ``publish(t, T, q)``, ``check(t)``, ``freeze()`` and
            ``events`` (``graspkit.fallback.FallbackMonitor``), or None (no fallback).
        seed: the episode's seed (reported).
        near: has ``in_position(t, T_body_object, q, target) -> bool``, the UAV tracking
            module's check before it sends ``near`` (``graspkit.perception.visibility.VisibilityGate``),
            or None (``near`` with the first estimate).
    """

    uav: Any
    obj: Any
    estimates: Any
    lag: Any
    mission: Any
    monitor: Any = None
    seed: int = 0
    near: Any = None


@dataclass(frozen=True, kw_only=True, eq=False)
class EpisodeResult:
    """Outcome and metrics of one episode.

    Attributes:
        seed: the episode's seed.
        success: the gripper closed with the fingers at the planned contacts (true pose).
        time_to_grasp: time the grippers finished closing [s] (NaN when they did not).
        switches: grasp switches by the fallback monitor.
        min_clearance: smallest arm–airframe/safe-volume distance over the episode [m]
            (capped at ``SimConfig.clearance_range``; negative is an intrusion).
        max_joint_speed: largest actual arm joint speed [rad/s].
        max_speed_ratio: largest actual joint speed over its limit.
        limit_violations: ticks with a joint outside its limits or faster than its limit.
        intrusions: ticks with an arm inside the airframe or safe volume.
        support_intrusions: ticks with an arm, finger or palm inside what the object rests on.
        contact_error: largest distance of a real contact from its planned place [m] (NaN
            without a grasp).
        reason: ``grasped``, ``missed`` (closed off the contacts), ``timeout`` or ``stopped``.
        estimates: object-pose estimates that arrived during the episode.
        events: the monitor's switch events.
        final_key: the grasp executed at the end.
        trace: per-tick arrays when recorded (see :func:`save_record`), else None.
        t_near: time the UAV's tracking module sent ``near`` [s] (NaN when it never did).
        perception: the estimate source's summary (frames, found, after ``near``), or None.
    """

    seed: int
    success: bool
    time_to_grasp: float
    switches: int
    min_clearance: float
    max_joint_speed: float
    max_speed_ratio: float
    limit_violations: int
    intrusions: int
    contact_error: float
    reason: str
    estimates: int = 0
    events: tuple[Any, ...] = ()
    final_key: tuple[Any, ...] | None = None
    trace: dict[str, Any] | None = field(default=None, repr=False)
    support_intrusions: int = 0
    t_near: float = float("nan")
    perception: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly metrics (no trace)."""
        return {
            "seed": int(self.seed),
            "success": bool(self.success),
            "time_to_grasp": None if not np.isfinite(self.time_to_grasp) else round(float(self.time_to_grasp), 4),
            "switches": int(self.switches),
            "min_clearance": round(float(self.min_clearance), 5),
            "max_joint_speed": round(float(self.max_joint_speed), 4),
            "max_speed_ratio": round(float(self.max_speed_ratio), 4),
            "limit_violations": int(self.limit_violations),
            "intrusions": int(self.intrusions),
            "support_intrusions": int(self.support_intrusions),
            "contact_error": None if not np.isfinite(self.contact_error) else round(float(self.contact_error), 5),
            "reason": self.reason,
            "estimates": int(self.estimates),
            "events": [e.to_dict() for e in self.events],
            "t_near": None if not np.isfinite(self.t_near) else round(float(self.t_near), 4),
            **({"perception": self.perception} if self.perception is not None else {}),
        }


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Episodes of one batch and their totals."""

    episodes: tuple[EpisodeResult, ...]

    @property
    def success_rate(self) -> float:
        """Fraction of successful episodes."""
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    @property
    def switches(self) -> int:
        """Grasp switches over all episodes."""
        return int(sum(e.switches for e in self.episodes))

    @property
    def limit_violations(self) -> int:
        """Joint-limit and speed-limit violations (ticks) over all episodes."""
        return int(sum(e.limit_violations for e in self.episodes))

    @property
    def intrusions(self) -> int:
        """Safe-volume intrusions (ticks) over all episodes."""
        return int(sum(e.intrusions for e in self.episodes))

    @property
    def support_intrusions(self) -> int:
        """Ticks with an arm, finger or palm inside the support, over all episodes."""
        return int(sum(e.support_intrusions for e in self.episodes))

    @property
    def min_clearance(self) -> float:
        """Smallest safe-volume clearance over all episodes [m]."""
        return float(min((e.min_clearance for e in self.episodes), default=np.inf))

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` object of ``graspkit simulate``."""
        return {
            "episodes": [e.to_dict() for e in self.episodes],
            "success_rate": self.success_rate,
            "switches": self.switches,
            "limit_violations": self.limit_violations,
            "min_clearance": round(self.min_clearance, 5),
            "intrusions": self.intrusions,
            "support_intrusions": self.support_intrusions,
            **({"perception": self.perception} if self.perception is not None else {}),
        }

    @property
    def perception(self) -> dict[str, Any] | None:
        """Totals of the episodes' perception summaries (None without perception)."""
        seen = [e.perception for e in self.episodes if e.perception is not None]
        if not seen:
            return None
        after = sum(p["frames_after_near"] for p in seen)
        return {
            "frames": sum(p["frames"] for p in seen),
            "found": sum(p["found"] for p in seen),
            "dropped": sum(p["dropped"] for p in seen),
            "episodes_near": sum(p["t_near"] is not None for p in seen),
            "frames_after_near": after,
            "found_share_after_near": sum(p["found_after_near"] for p in seen) / after if after else None,
            "rmse_position_after_near": _pooled(seen, "rmse_position_after_near", "found_after_near"),
            "rmse_orientation_deg_after_near": _pooled(seen, "rmse_orientation_deg_after_near", "found_after_near"),
        }


def _pooled(summaries: Sequence[dict[str, Any]], rms_key: str, count_key: str) -> float | None:
    """RMS over all episodes' frames from per-episode RMS values and their frame counts."""
    pairs = [(p[rms_key], p[count_key]) for p in summaries if p.get(rms_key) is not None and p[count_key]]
    n = sum(c for _, c in pairs)
    return float(np.sqrt(sum(r * r * c for r, c in pairs) / n)) if n else None


# --- success ---------------------------------------------------------------------------------------


def planned_contacts_tcp(db: Any, target: GraspTarget, candidates: Sequence[tuple[int, bool]]) -> FloatArray:
    """Where each arm's two contacts should sit in its TCP frame: ``(n_arms, 2, 3)`` [m].

    The TCP is the midpoint of the contacts with y along ``p1 − p0`` (``docs/conventions.md``), so
    the planned places are ``(0, ∓w/2, 0)``; a flipped grasp swaps them.
    """
    out = np.empty((len(target.arms), 2, 3))
    for k, pts in enumerate(_target_contacts(db, target, candidates)):
        # the exact planned places: the contacts seen from the planned TCP
        out[k] = transform_points(invert(target.T_object_tcp[k]), pts)
    return out


def _target_contacts(db: Any, target: GraspTarget, candidates: Sequence[tuple[int, bool]]) -> FloatArray:
    """(n_arms, 2, 3) planned contacts in the object frame: the target's own (the contacts a
    reduced arm's fingers make), else the candidates' pairs."""
    if target.contacts is not None:
        return np.asarray(target.contacts)
    pts = np.asarray(db.candidates.points)
    return np.stack([pts[int(cand)] for cand, _ in candidates])


def grasp_success(
    robot: Robot,
    db: Any,
    target: GraspTarget,
    q: FloatArray,
    T_body_object: Transform,
    open_aperture: FloatArray,
    tolerance: float | None = None,
) -> tuple[bool, float]:
    """Whether a closed grasp holds the object, and the largest contact error [m].

    Judged at the true object pose (``T_body_object``) and the actual joints ``q``: each arm's
    fingers, closing from the aperture they opened to, must touch the object with both contacts
    inside their friction cones (:func:`graspkit.candidates.finger_contacts` on the mesh, the
    planner's own test of a grasp). The contact error is how far the planned contacts lie from
    their planned places on the finger pads (the offset in the pad plane, TCP x and z); with a
    ``tolerance`` [m] it must also stay within it, and the planned contacts must lie on opposite
    sides of the closing axis inside the aperture.
    """
    from graspkit.candidates import finger_contacts
    from graspkit.gripper import Gripper

    pts = _target_contacts(db, target, target.key)
    planned = planned_contacts_tcp(db, target, target.key)
    data = dict(db.meta.get("gripper") or {})
    gripper = Gripper(**{k: v for k, v in data.items() if k in Gripper.__dataclass_fields__})
    mu = float(db.quality_config.mu)
    mesh = db.mesh()
    worst = 0.0
    ok = True
    for k, arm in enumerate(target.arms):
        T_object_tcp = invert(np.asarray(T_body_object)) @ robot.tcp_pose(arm, q)
        fc = finger_contacts(mesh, T_object_tcp[None], np.array([open_aperture[k]]), gripper)
        ok &= bool(fc.holds(T_object_tcp[None, :3, 1], mu)[0])
        real = transform_points(invert(T_object_tcp), pts[k])
        err = float(np.max(np.linalg.norm((real - planned[k])[:, [0, 2]], axis=1)))
        worst = max(worst, err)
        if tolerance is not None:
            inside = bool(np.all(np.abs(real[:, 1]) <= open_aperture[k] / 2 + 1e-9))
            opposite = bool(real[0, 1] * real[1, 1] < 0)
            ok &= err <= tolerance and inside and opposite
    return ok, worst


# --- the loop ---------------------------------------------------------------------------------------


def _state(mission: Any, machine: str) -> str:
    return str(mission.states[machine])


def run_episode(
    robot: Robot,
    db: Any,
    episode: Episode,
    target: GraspTarget,
    config: SimConfig,
    *,
    scene: Any = None,
    grasp_scene: Any = None,
) -> EpisodeResult:
    """Simulate one episode from hover to grasp (or timeout).

    Args:
        robot: the robot.
        db: the object's grasp database (contact points for the success test).
        episode: world models, mission and monitor.
        target: the grasp to start with (the monitor's current one takes over when given).
        config: loop settings.
        scene: collision scene (object and airframe) for the servo's QP dampers and the
            clearance metric.
        grasp_scene: the same scene with finger contact allowed, used while closing in.

    Returns:
        :class:`EpisodeResult`.
    """
    sc = config.servo
    dt = sc.dt
    mission, monitor, lag = episode.mission, episode.monitor, episode.lag
    n_ticks = int(np.floor(config.duration / dt + 1e-9)) + 1
    arm_q = np.concatenate([robot.arm_q_indices(a) for a in robot.arm_names])
    arm_v = np.concatenate([robot.arm_v_indices(a) for a in robot.arm_names])
    vmax = robot.velocity_limit[arm_v]
    tau = float(getattr(lag, "time_constant", 0.0))
    T_body_camera = robot.frame_pose(robot.camera_frame, robot.home) if robot.camera_frame else np.eye(4)

    q = robot.home.copy()
    closure = np.zeros(len(target.arms))
    open_aperture = np.array([float(np.sum(q[robot.finger_q_indices(a)])) for a in target.arms])
    state = ServoState.initial(robot, q)
    for signal in ("start", "take_off_done", "reached"):
        mission.emit(signal, 0.0)
    found = False
    t_near = np.nan
    n_estimates = 0
    latest: Transform | None = None
    pose_filter = PoseFilter(config.filter) if config.filter is not None else None
    T_wb_prev = np.asarray(episode.uav.T_world_body(0.0))
    twist_prev: FloatArray | None = None
    next_check = 0.0
    held: Transform | None = None
    min_clear = np.inf
    max_speed = max_ratio = 0.0
    violations = intrusions = support_hits = 0
    success, reason, t_grasp, contact_err = False, "timeout", np.nan, np.nan
    rec: dict[str, list[Any]] = {k: [] for k in ("time", "q", "q_cmd", "q_next", "T_world_body", "T_world_object",
                                                 "T_body_object_estimate", "phase", "grasp_key", "closure")}  # fmt: skip

    for k in range(n_ticks):
        t = k * dt
        T_wb = np.asarray(episode.uav.T_world_body(t))
        T_wo = T_wb @ held if held is not None else np.asarray(episode.obj.T_world_object(t))
        T_bo = invert(T_wb) @ T_wo
        batch = episode.estimates.poll(t, dt, T_bo, T_body_camera, q=q, T_world_body=T_wb)
        arrived = bool(batch)
        n_estimates += len(batch)
        for stamp, T_est in batch:
            latest = T_est
            if pose_filter is not None:
                frame = np.asarray(episode.uav.T_world_body(stamp)) if config.odometry else np.eye(4)
                pose_filter.update(frame @ T_est, stamp)
        twist = accel = None
        if latest is None:
            estimate = None
        elif pose_filter is None:
            estimate = latest
        elif config.odometry:
            T_wo_hat, _ = pose_filter.at(t)
            estimate = invert(T_wb) @ T_wo_hat
            # relative velocity from the body's past odometry, the filtered object held fixed
            T_bo_before = invert(T_wb_prev) @ T_wo_hat
            twist = twist_between(T_bo_before, estimate, dt)
            # and its acceleration from the odometry's last two twists (an IMU would give it)
            if twist_prev is not None:
                accel = (twist - twist_prev) / dt
            twist_prev = twist
            if accel is not None and config.acceleration_feed:
                twist = twist + 0.5 * dt * accel  # the difference is the velocity half a tick ago
        else:
            estimate, twist = pose_filter.at(t)
        T_wb_prev = T_wb
        if arrived and not found:
            found = True
            mission.emit("found", t)
            mission.emit("grasps_ready", t)  # the plan was made for this object beforehand
        if found and not np.isfinite(t_near):
            # the UAV hovers within the arms' range; its tracking module sends `near` once the
            # object is also in position for the camera (paper Fig. 6b)
            current = monitor.current if monitor is not None else target
            ok = episode.near is None or (estimate is not None and episode.near.in_position(t, estimate, q, current))
            if mission.track(t, bool(ok)):
                t_near = t
        mission.step(t, estimate=arrived)
        if config.stop_at is not None and t >= config.stop_at and _state(mission, "arms") != "emergency_stop":
            mission.emit("e_stop", t)
        stop = _state(mission, "arms") == "emergency_stop"
        home = bool(mission.arms_should_home(t))

        if monitor is not None and estimate is not None:
            # the task metric re-ranks with the weight along the tilted body's gravity
            monitor.publish(t, estimate, q, gravity_body=T_wb[:3, :3].T @ _GRAVITY_WORLD)
            if t + 1e-12 >= next_check and state.phase in (Phase.APPROACH, Phase.CLOSE_IN):
                next_check = t + config.check_period
                result = monitor.check(t)
                if result is not None and result.event is not None:
                    mission.emit("unreachable", t)
        grasp = monitor.current if monitor is not None else target
        active = _state(mission, "planner") in _PLANNER_SERVOING or state.phase in (Phase.CLOSE, Phase.HOLD)
        use_scene = grasp_scene if state.phase in (Phase.CLOSE_IN, Phase.CLOSE) and grasp_scene is not None else scene
        before = state.phase
        state = state.sensed(q, closure=closure, t=t)
        cmd, state = servo_step(
            robot, state, grasp if active else None, estimate if active else None, sc,
            scene=use_scene, home=home, stop=stop, estimate_velocity=twist if active else None,
            estimate_acceleration=accel if active and config.acceleration_feed else None,
        )  # fmt: skip
        if before is Phase.APPROACH and cmd.phase is Phase.CLOSE_IN:
            mission.emit("in_approach", t)
        if cmd.phase is Phase.CLOSE and monitor is not None:
            monitor.freeze()
        if cmd.phase not in (Phase.CLOSE, Phase.HOLD):
            open_aperture = cmd.aperture.copy()

        # the world: arms lag their command, grippers close at their own pace
        q_next = np.asarray(lag.step(q, cmd.q_cmd, dt))
        closing = np.asarray(cmd.gripper_close, dtype=bool)
        closure = np.asarray(lag.gripper_step(closure, closing, dt), dtype=float)
        if closing.any():
            for j, arm in enumerate(target.arms if state.target is None else state.target.arms):
                a = (1.0 - closure[j]) * open_aperture[j] + closure[j] * cmd.aperture[j]
                q_next = robot.set_aperture(q_next, arm, float(a))

        # metrics of this tick: the lag's fastest instant is the tick's start, |q_cmd − q| / τ
        gap = np.abs(cmd.q_cmd[arm_q] - q[arm_q])
        speed = gap / tau if tau > 0 else np.abs(q_next[arm_q] - q[arm_q]) / dt
        max_speed = max(max_speed, float(speed.max()))
        ratio = float(np.max(speed / vmax))
        max_ratio = max(max_ratio, ratio)
        if ratio > 1.0 + 1e-6 or not robot.within_limits(q_next):
            violations += 1
        if scene is not None:
            d = scene.distances(q_next, T_bo, pairs=("airframe", "support"), max_distance=config.clearance_range)
            clear = min(d.minimum, config.clearance_range)
            min_clear = min(min_clear, clear)
            inside = d.distance < 0
            intrusions += int(np.any(inside & (np.asarray(d.group) == "airframe")))
            support_hits += int(np.any(inside & (np.asarray(d.group) == "support")))
        if config.record:
            rec["time"].append(t)
            rec["q"].append(q.copy())
            rec["q_cmd"].append(cmd.q_cmd.copy())
            rec["q_next"].append(q_next.copy())
            rec["T_world_body"].append(T_wb)
            rec["T_world_object"].append(T_wo)
            rec["T_body_object_estimate"].append(np.full((4, 4), np.nan) if estimate is None else estimate)
            rec["phase"].append(cmd.phase.value)
            rec["grasp_key"].append(_key_text(cmd.key))
            rec["closure"].append(closure.copy())
        q_closed = q
        q = q_next

        if stop and config.stop_at is not None:
            reason = "stopped"
        if cmd.phase is Phase.HOLD and state.target is not None:
            # the grippers finished closing at this tick's start: judge the grasp there, the
            # joints and the true object pose of the same instant (the joints at the tick's end
            # against the pose at its start were one tick apart: 4-7 mm at the 0.13-0.22 m/s
            # relative speed of a 2 cm / 1 Hz hover), then the object is held
            success, contact_err = grasp_success(
                robot, db, state.target, q_closed, T_bo, open_aperture, config.contact_tolerance
            )
            reason = "grasped" if success else "missed"
            t_grasp = t
            mission.emit("grasped", t)
            held = T_bo
            break

    events = tuple(monitor.events) if monitor is not None else ()
    summary = getattr(episode.estimates, "summary", None)
    perception = summary(float(t_near) if np.isfinite(t_near) else None) if callable(summary) else None
    trace: dict[str, Any] | None = None
    if config.record:
        trace = {k: np.asarray(v) for k, v in rec.items()}
        trace["events"] = events
    return EpisodeResult(
        seed=episode.seed, success=success, time_to_grasp=t_grasp, switches=len(events),
        min_clearance=float(min_clear) if np.isfinite(min_clear) else config.clearance_range,
        max_joint_speed=max_speed, max_speed_ratio=max_ratio, limit_violations=violations,
        intrusions=intrusions, support_intrusions=support_hits, contact_error=contact_err, reason=reason,
        estimates=n_estimates, events=events,
        final_key=state.key, trace=trace, t_near=float(t_near), perception=perception,
    )  # fmt: skip


def _key_text(key: tuple[Any, ...] | None) -> str:
    return "" if key is None else json.dumps([[int(c), bool(f)] for c, f in key])


# --- record and plot --------------------------------------------------------------------------------


def save_record(path: str | Path, robot: Robot, results: Sequence[EpisodeResult], *, object_name: str = "") -> Path:
    """Write the per-tick traces of recorded episodes to an ``.npz`` file (keys in docs/servo.md).

    Raises:
        ConfigError: no episode was recorded (run with ``SimConfig(record=True)``).
    """
    recorded = [r for r in results if r.trace is not None]
    if not recorded:
        raise ConfigError("record", "no episode carries a trace; simulate with SimConfig(record=True)")
    cat: dict[str, list[Any]] = {}
    ev: dict[str, list[Any]] = {"event_t": [], "event_episode": [], "event_from": [], "event_to": [], "event_reason": []}
    for i, r in enumerate(recorded):
        trace: dict[str, Any] = r.trace  # type: ignore[assignment]
        n = len(trace["time"])
        for key, value in trace.items():
            if key != "events":
                cat.setdefault(key, []).append(value)
        cat.setdefault("episode", []).append(np.full(n, i, dtype=np.int64))
        for e in trace["events"]:
            ev["event_t"].append(e.t)
            ev["event_episode"].append(i)
            ev["event_from"].append(_key_text(e.from_key))
            ev["event_to"].append(_key_text(e.to_key))
            ev["event_reason"].append(e.reason)
    arrays: dict[str, Any] = {k: np.concatenate(v) for k, v in cat.items()}
    arrays["event_t"] = np.asarray(ev["event_t"], dtype=float)
    arrays["event_episode"] = np.asarray(ev["event_episode"], dtype=np.int64)
    for key in ("event_from", "event_to", "event_reason"):
        arrays[key] = np.asarray(ev[key], dtype=str)
    arrays["phase"] = arrays["phase"].astype(str)
    arrays["grasp_key"] = arrays["grasp_key"].astype(str)
    arrays["seed"] = np.array([r.seed for r in recorded], dtype=np.int64)
    arrays["success"] = np.array([r.success for r in recorded], dtype=bool)
    arrays["joint_names"] = np.asarray(robot.joint_names, dtype=str)
    arrays["arm_names"] = np.asarray(robot.arm_names, dtype=str)
    arrays["arm_q_indices"] = np.stack([robot.arm_q_indices(a) for a in robot.arm_names])
    arrays["robot"] = np.asarray(robot.name)
    arrays["object"] = np.asarray(object_name)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


def plot_joints(path: str | Path, robot: Robot, result: EpisodeResult, *, title: str = "") -> Path:
    """Fig. 15: target (dashed) and actual (solid) joints of both arms, with the grasp switches.

    Raises:
        ConfigError: the episode was not recorded.
    """
    if result.trace is None:
        raise ConfigError("plot", "the episode carries no trace; simulate with SimConfig(record=True)")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = result.trace
    t = tr["time"]
    arms = robot.arm_names
    fig, axes = plt.subplots(len(arms), 1, figsize=(11, 2.8 * len(arms)), sharex=True, squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, arm in zip(axes[:, 0], arms):
        for j, qi in enumerate(robot.arm_q_indices(arm)):
            c = colours[j % len(colours)]
            name = robot.joint_names[qi]
            ax.plot(t, tr["q_cmd"][:, qi], "--", color=c, lw=1.2, label=f"{name} target")
            ax.plot(t, tr["q"][:, qi], "-", color=c, lw=1.6, label=f"{name} actual")
        for e in result.events:
            ax.axvline(e.t, color="k", ls=":", lw=1.2)
            ax.text(e.t, ax.get_ylim()[1], " switch", va="top", fontsize=8)
        if np.isfinite(result.time_to_grasp):
            ax.axvline(result.time_to_grasp, color="g", ls="-.", lw=1.0)
        ax.set_ylabel(f"{arm} joints [rad]")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title or f"joint targets (dashed) and actual joints (solid), seed {result.seed}")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = [
    "Episode",
    "EpisodeResult",
    "PerceptionEstimates",
    "PoseFilter",
    "SimConfig",
    "SimulationResult",
    "TraceEstimates",
    "grasp_success",
    "planned_contacts_tcp",
    "plot_joints",
    "run_episode",
    "save_record",
]
