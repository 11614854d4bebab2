"""Kinematic closed-loop simulation of a grasp mission: one loop, metrics, record file, Fig. 15.

:func:`run_episode` owns the loop the servo does not (one tick per ``ServoConfig.dt``): the UAV
body and the object move, pose estimates arrive late and noisy, the mission machines are driven
with the paper's signals, the fallback monitor re-checks the grasp, :func:`~graspkit.servo.servo_step`
commands the arms, and the arms follow with a first-order lag while the grippers take their
closing time. Success is judged against the *true* object pose (:func:`grasp_success`).

Each step of a tick is its own piece, so the loop reads on one screen: :class:`EstimateFeed` (the
estimates through the pose filter and the odometry), :class:`MissionSignals`,
:class:`FallbackChecks`, :func:`servo_tick`, :func:`world_step` (the lag and the grippers
closing), :class:`TickMetrics`, :class:`EpisodeTrace` and :func:`judge_grasp`.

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


# --- the steps of a tick ----------------------------------------------------------------------------


def _state(mission: Any, machine: str) -> str:
    return str(mission.states[machine])


@dataclass(frozen=True, eq=False)
class TickEstimate:
    """What the estimate step gives the rest of a tick.

    Attributes:
        T_body_object: the servo's object pose, or None before the first estimate arrived.
        twist: relative velocity ``[v, ω]`` for the servo's feed-forward, or None.
        acceleration: relative acceleration for the servo's prediction over its lead, or None.
        arrived: estimates that arrived this tick.
    """

    T_body_object: Transform | None
    twist: FloatArray | None = None
    acceleration: FloatArray | None = None
    arrived: int = 0


class EstimateFeed:
    """The estimate step: the estimates arriving at a tick, through the pose filter, to the servo.

    Without a filter the servo gets the latest raw estimate and no velocity. With one and
    ``SimConfig.odometry`` the filter runs in the world frame (each estimate placed with the body
    pose at its capture time), its pose at the tick comes back to the body with the body's current
    pose, the relative velocity is the finite twist from the last tick's body pose (the filtered
    object held fixed) and its change over the last two ticks the acceleration; with
    ``acceleration_feed`` the twist is moved half a tick forward with it (a difference is the
    velocity half a tick ago) and the acceleration passed on. Without odometry the filter runs on
    the body-frame estimates and gives the velocity itself.
    """

    def __init__(self, config: SimConfig, uav: Any) -> None:
        self.filter = PoseFilter(config.filter) if config.filter is not None else None
        self.odometry = config.odometry
        self.acceleration_feed = config.acceleration_feed
        self.uav = uav
        self.latest: Transform | None = None
        self.count = 0
        self._T_wb_prev = np.asarray(uav.T_world_body(0.0))
        self._twist_prev: FloatArray | None = None

    def step(self, batch: Sequence[tuple[float, Transform]], t: float, dt: float, T_wb: Transform) -> TickEstimate:
        """Fuse the ``(capture time [s], T_body_object)`` estimates arriving at tick ``t`` [s] and
        give the servo's estimate at ``t`` (``T_wb``: the body's pose now; ``dt``: the tick)."""
        self.count += len(batch)
        for stamp, T_est in batch:
            self.latest = T_est
            if self.filter is not None:
                frame = np.asarray(self.uav.T_world_body(stamp)) if self.odometry else np.eye(4)
                self.filter.update(frame @ T_est, stamp)
        T_wb_prev, self._T_wb_prev = self._T_wb_prev, T_wb
        if self.latest is None or self.filter is None:
            return TickEstimate(self.latest, arrived=len(batch))
        if not self.odometry:
            estimate, twist = self.filter.at(t)
            return TickEstimate(estimate, twist, arrived=len(batch))
        T_wo_hat, _ = self.filter.at(t)
        estimate = invert(T_wb) @ T_wo_hat
        # relative velocity from the body's past odometry, the filtered object held fixed
        twist = twist_between(invert(T_wb_prev) @ T_wo_hat, estimate, dt)
        # and its acceleration from the odometry's last two twists (an IMU would give it)
        accel = None if self._twist_prev is None else (twist - self._twist_prev) / dt
        self._twist_prev = twist
        if accel is None or not self.acceleration_feed:
            return TickEstimate(estimate, twist, arrived=len(batch))
        return TickEstimate(estimate, twist + 0.5 * dt * accel, accel, arrived=len(batch))


class MissionSignals:
    """The mission step: the paper's signals from what a tick saw, then the machines' own step.

    ``found`` and ``grasps_ready`` with the first estimate (the grasps were planned for this
    object beforehand); then each tick, until it is sent, the UAV's tracking module checks that
    the object is in position (``Episode.near``, or at once without one) and sends ``near``; the
    machines step with whether an estimate arrived (their watchdog); ``e_stop`` at ``stop_at``.
    """

    def __init__(self, mission: Any, near: Any = None, stop_at: float | None = None) -> None:
        self.mission, self.near, self.stop_at = mission, near, stop_at
        self.found = False
        self.t_near = float("nan")

    def step(self, t: float, estimate: TickEstimate, q: FloatArray, grasp: GraspTarget) -> tuple[bool, bool]:
        """The signals of tick ``t`` [s] (``grasp``: the one the arms head for, at joints ``q``).

        Returns:
            ``(stop, home)``: the arms are emergency-stopped; the arms must go home.
        """
        mission = self.mission
        if estimate.arrived and not self.found:
            self.found = True
            mission.emit("found", t)
            mission.emit("grasps_ready", t)  # the plan was made for this object beforehand
        if self.found and not np.isfinite(self.t_near):
            # the UAV hovers within the arms' range; its tracking module sends `near` once the
            # object is also in position for the camera (paper Fig. 6b)
            T = estimate.T_body_object
            ok = self.near is None or (T is not None and self.near.in_position(t, T, q, grasp))
            if mission.track(t, bool(ok)):
                self.t_near = t
        mission.step(t, estimate=bool(estimate.arrived))
        if self.stop_at is not None and t >= self.stop_at and _state(mission, "arms") != "emergency_stop":
            mission.emit("e_stop", t)
        return _state(mission, "arms") == "emergency_stop", bool(mission.arms_should_home(t))


class FallbackChecks:
    """The fallback step: the monitor gets each tick's estimate, and re-checks the current grasp
    every ``check_period`` [s] while the arms approach it; a switch tells the mission
    ``unreachable``. Without a monitor (None) the grasp never changes."""

    def __init__(self, monitor: Any, mission: Any, check_period: float) -> None:
        self.monitor, self.mission, self.check_period = monitor, mission, check_period
        self.next_check = 0.0

    def current(self, default: GraspTarget) -> GraspTarget:
        """The grasp the servo must execute now (``default`` without a monitor)."""
        return self.monitor.current if self.monitor is not None else default

    def step(self, t: float, T_body_object: Transform | None, q: FloatArray, T_wb: Transform, phase: Phase) -> None:
        """Publish the estimate of tick ``t`` [s] (none yet: nothing) and check when one is due."""
        if self.monitor is None or T_body_object is None:
            return
        # the task metric re-ranks with the weight along the tilted body's gravity
        self.monitor.publish(t, T_body_object, q, gravity_body=T_wb[:3, :3].T @ _GRAVITY_WORLD)
        if t + 1e-12 >= self.next_check and phase in (Phase.APPROACH, Phase.CLOSE_IN):
            self.next_check = t + self.check_period
            result = self.monitor.check(t)
            if result is not None and result.event is not None:
                self.mission.emit("unreachable", t)


def servo_tick(
    robot: Robot,
    state: ServoState,
    grasp: GraspTarget,
    estimate: TickEstimate,
    config: ServoConfig,
    *,
    t: float,
    q: FloatArray,
    closure: FloatArray,
    mission: Any,
    monitor: Any = None,
    scenes: tuple[Any, Any] = (None, None),
    home: bool = False,
    stop: bool = False,
) -> tuple[Any, ServoState]:
    """The servo step: :func:`~graspkit.servo.servo_step` on the joints and gripper closures
    sensed at tick ``t``, and what the mission and the monitor learn from its phase.

    The servo drives the arms only while the planner machine is approaching or grasping, or once
    the grippers close (else it gets no target and holds or homes them); it checks the
    ``scenes[1]`` (finger contact allowed) while closing in and closing, ``scenes[0]`` otherwise.
    Entering ``close_in`` sends ``in_approach``; ``close`` freezes the monitor (no switch while
    the grippers close).

    Returns:
        ``(command, state)`` of :func:`~graspkit.servo.servo_step`.
    """
    active = _state(mission, "planner") in _PLANNER_SERVOING or state.phase in (Phase.CLOSE, Phase.HOLD)
    scene, grasp_scene = scenes
    use_scene = grasp_scene if state.phase in (Phase.CLOSE_IN, Phase.CLOSE) and grasp_scene is not None else scene
    before = state.phase
    state = state.sensed(q, closure=closure, t=t)
    cmd, state = servo_step(
        robot, state, grasp if active else None, estimate.T_body_object if active else None, config,
        scene=use_scene, home=home, stop=stop, estimate_velocity=estimate.twist if active else None,
        estimate_acceleration=estimate.acceleration if active else None,
    )  # fmt: skip
    if before is Phase.APPROACH and cmd.phase is Phase.CLOSE_IN:
        mission.emit("in_approach", t)
    if cmd.phase is Phase.CLOSE and monitor is not None:
        monitor.freeze()
    return cmd, state


def world_step(
    robot: Robot,
    lag: Any,
    q: FloatArray,
    cmd: Any,
    arms: Sequence[str],
    closure: FloatArray,
    open_aperture: FloatArray,
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The world between a tick and the next: the arms follow ``cmd.q_cmd`` through ``lag``, the
    grippers close at their own pace.

    Until the grippers are told to close (phase ``close``), each arm's fingers open to the
    commanded aperture. While any gripper closes, every arm's fingers sit at ``(1 − c)`` times the
    aperture they opened to plus ``c`` times the commanded one, ``c`` its closure (0 open, 1
    closed); otherwise they follow the lag like the arm joints.

    Returns:
        ``(q_next, closure, open_aperture)``: the joints at the next tick, each gripper's closure
        and the aperture [m] its fingers last opened to.
    """
    if cmd.phase not in (Phase.CLOSE, Phase.HOLD):
        open_aperture = cmd.aperture.copy()
    q_next = np.asarray(lag.step(q, cmd.q_cmd, dt))
    closing = np.asarray(cmd.gripper_close, dtype=bool)
    closure = np.asarray(lag.gripper_step(closure, closing, dt), dtype=float)
    if closing.any():
        for j, arm in enumerate(arms):
            a = (1.0 - closure[j]) * open_aperture[j] + closure[j] * cmd.aperture[j]
            q_next = robot.set_aperture(q_next, arm, float(a))
    return q_next, closure, open_aperture


class TickMetrics:
    """The tick metrics of ``docs/servo.md``, accumulated over an episode.

    A joint's speed is the lag's fastest instant, the tick's start: ``|q_cmd − q| / τ`` (the actual
    motion over the tick when τ = 0), against the velocity limits; a tick violates the limits when
    a joint is faster than its limit or out of its range at the tick's end. With a scene, the arms'
    clearance to the airframe and the support at the tick's end (capped at ``clearance_range``),
    and the ticks with an arm inside the airframe's safe volume or inside the support.
    """

    def __init__(self, robot: Robot, time_constant: float, clearance_range: float) -> None:
        self.robot, self.time_constant, self.clearance_range = robot, time_constant, clearance_range
        self.arm_q = np.concatenate([robot.arm_q_indices(a) for a in robot.arm_names])
        self.velocity_limit = robot.velocity_limit[np.concatenate([robot.arm_v_indices(a) for a in robot.arm_names])]
        self.max_speed = self.max_ratio = 0.0
        self.violations = self.intrusions = self.support_hits = 0
        self.min_clearance = np.inf

    def add(self, q: FloatArray, q_cmd: FloatArray, q_next: FloatArray, dt: float,
            T_body_object: Transform, scene: Any = None) -> None:  # fmt: skip
        """Count one tick from joints ``q`` commanded to ``q_cmd``, reaching ``q_next`` after ``dt``."""
        robot, arm_q, tau = self.robot, self.arm_q, self.time_constant
        gap = np.abs(q_cmd[arm_q] - q[arm_q])
        speed = gap / tau if tau > 0 else np.abs(q_next[arm_q] - q[arm_q]) / dt
        self.max_speed = max(self.max_speed, float(speed.max()))
        ratio = float(np.max(speed / self.velocity_limit))
        self.max_ratio = max(self.max_ratio, ratio)
        if ratio > 1.0 + 1e-6 or not robot.within_limits(q_next):
            self.violations += 1
        if scene is None:
            return
        d = scene.distances(q_next, T_body_object, pairs=("airframe", "support"), max_distance=self.clearance_range)
        clear = min(d.minimum, self.clearance_range)
        self.min_clearance = min(self.min_clearance, clear)
        inside = d.distance < 0
        group = np.asarray(d.group)
        self.intrusions += int(np.any(inside & (group == "airframe")))
        self.support_hits += int(np.any(inside & (group == "support")))


class EpisodeTrace:
    """The per-tick record of an episode (``SimConfig.record``; keys in ``docs/servo.md``)."""

    KEYS = ("time", "q", "q_cmd", "q_next", "T_world_body", "T_world_object", "T_body_object_estimate", "phase",
            "grasp_key", "closure")  # fmt: skip

    def __init__(self) -> None:
        self.rows: dict[str, list[Any]] = {k: [] for k in self.KEYS}

    def add(self, t: float, q: FloatArray, cmd: Any, q_next: FloatArray, T_wb: Transform, T_wo: Transform,
            estimate: Transform | None, closure: FloatArray) -> None:  # fmt: skip
        """One tick: its time [s], joints, command, next joints, true poses, estimate, closures."""
        rows = self.rows
        rows["time"].append(t)
        rows["q"].append(q.copy())
        rows["q_cmd"].append(cmd.q_cmd.copy())
        rows["q_next"].append(q_next.copy())
        rows["T_world_body"].append(T_wb)
        rows["T_world_object"].append(T_wo)
        rows["T_body_object_estimate"].append(np.full((4, 4), np.nan) if estimate is None else estimate)
        rows["phase"].append(cmd.phase.value)
        rows["grasp_key"].append(_key_text(cmd.key))
        rows["closure"].append(closure.copy())

    def arrays(self, events: tuple[Any, ...]) -> dict[str, Any]:
        """The trace of :attr:`EpisodeResult.trace`: one array a key, and the switch events."""
        out: dict[str, Any] = {k: np.asarray(v) for k, v in self.rows.items()}
        out["events"] = events
        return out


@dataclass(frozen=True)
class Outcome:
    """How an episode ended: ``success``, ``reason`` (``grasped``, ``missed``, ``timeout`` or
    ``stopped``), when the grippers finished closing [s] and the largest contact error [m]."""

    success: bool = False
    reason: str = "timeout"
    time_to_grasp: float = float("nan")
    contact_error: float = float("nan")


def judge_grasp(
    robot: Robot,
    db: Any,
    target: GraspTarget,
    q: FloatArray,
    T_body_object: Transform,
    open_aperture: FloatArray,
    t: float,
    tolerance: float | None = None,
) -> Outcome:
    """The success judgement of grippers that finished closing at tick ``t`` [s]: :func:`grasp_success`
    at the joints ``q`` and the true object pose ``T_body_object`` of that instant."""
    success, error = grasp_success(robot, db, target, q, T_body_object, open_aperture, tolerance)
    return Outcome(success=success, reason="grasped" if success else "missed", time_to_grasp=t, contact_error=error)


# --- the loop ---------------------------------------------------------------------------------------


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
    """Simulate one episode from hover to grasp (or timeout): each tick the true poses, the
    estimate step, the mission's signals, the fallback checks, the servo, the world to the next
    tick and the tick's metrics, until the grippers have closed and the grasp is judged.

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
    dt = config.servo.dt
    mission, monitor, lag = episode.mission, episode.monitor, episode.lag
    T_body_camera = robot.frame_pose(robot.camera_frame, robot.home) if robot.camera_frame else np.eye(4)
    q = robot.home.copy()
    closure = np.zeros(len(target.arms))
    open_aperture = np.array([float(np.sum(q[robot.finger_q_indices(a)])) for a in target.arms])
    state = ServoState.initial(robot, q)
    for signal in ("start", "take_off_done", "reached"):
        mission.emit(signal, 0.0)
    feed = EstimateFeed(config, episode.uav)
    signals = MissionSignals(mission, episode.near, config.stop_at)
    checks = FallbackChecks(monitor, mission, config.check_period)
    metrics = TickMetrics(robot, float(getattr(lag, "time_constant", 0.0)), config.clearance_range)
    trace = EpisodeTrace() if config.record else None
    outcome = Outcome()
    for k in range(int(np.floor(config.duration / dt + 1e-9)) + 1):
        t = k * dt
        T_wb = np.asarray(episode.uav.T_world_body(t))
        T_wo = np.asarray(episode.obj.T_world_object(t))
        T_bo = invert(T_wb) @ T_wo
        batch = episode.estimates.poll(t, dt, T_bo, T_body_camera, q=q, T_world_body=T_wb)
        estimate = feed.step(batch, t, dt, T_wb)
        stop, home = signals.step(t, estimate, q, checks.current(target))
        checks.step(t, estimate.T_body_object, q, T_wb, state.phase)
        cmd, state = servo_tick(robot, state, checks.current(target), estimate, config.servo, t=t, q=q, closure=closure,
                                mission=mission, monitor=monitor, scenes=(scene, grasp_scene), home=home, stop=stop)  # fmt: skip
        arms = target.arms if state.target is None else state.target.arms
        q_next, closure, open_aperture = world_step(robot, lag, q, cmd, arms, closure, open_aperture, dt)
        metrics.add(q, cmd.q_cmd, q_next, dt, T_bo, scene)
        if trace is not None:
            trace.add(t, q, cmd, q_next, T_wb, T_wo, estimate.T_body_object, closure)
        if stop and config.stop_at is not None:
            outcome = Outcome(reason="stopped")
        if cmd.phase is Phase.HOLD and state.target is not None:
            # the grippers finished closing at this tick's start: judge the grasp there, the
            # joints and the true object pose of the same instant (the joints at the tick's end
            # against the pose at its start were one tick apart: 4-7 mm at the 0.13-0.22 m/s
            # relative speed of a 2 cm / 1 Hz hover)
            outcome = judge_grasp(robot, db, state.target, q, T_bo, open_aperture, t, config.contact_tolerance)
            mission.emit("grasped", t)
            break
        q = q_next
    return _episode_result(episode, config, outcome, state, feed, signals, metrics, trace)


def _episode_result(
    episode: Episode, config: SimConfig, outcome: Outcome, state: ServoState, feed: EstimateFeed,
    signals: MissionSignals, metrics: TickMetrics, trace: EpisodeTrace | None,
) -> EpisodeResult:  # fmt: skip
    """The :class:`EpisodeResult` of an episode that ended with ``outcome`` in ``state``."""
    events = tuple(episode.monitor.events) if episode.monitor is not None else ()
    t_near = signals.t_near
    summary = getattr(episode.estimates, "summary", None)
    perception = summary(float(t_near) if np.isfinite(t_near) else None) if callable(summary) else None
    m = metrics
    return EpisodeResult(
        seed=episode.seed, success=outcome.success, time_to_grasp=outcome.time_to_grasp, switches=len(events),
        min_clearance=float(m.min_clearance) if np.isfinite(m.min_clearance) else config.clearance_range,
        max_joint_speed=m.max_speed, max_speed_ratio=m.max_ratio, limit_violations=m.violations,
        intrusions=m.intrusions, support_intrusions=m.support_hits, contact_error=outcome.contact_error,
        reason=outcome.reason, estimates=feed.count, events=events, final_key=state.key,
        trace=trace.arrays(events) if trace is not None else None, t_near=float(t_near), perception=perception,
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
    "EpisodeTrace",
    "EstimateFeed",
    "FallbackChecks",
    "MissionSignals",
    "Outcome",
    "PerceptionEstimates",
    "PoseFilter",
    "SimConfig",
    "SimulationResult",
    "TickEstimate",
    "TickMetrics",
    "TraceEstimates",
    "grasp_success",
    "judge_grasp",
    "planned_contacts_tcp",
    "plot_joints",
    "run_episode",
    "save_record",
    "servo_tick",
    "world_step",
]
