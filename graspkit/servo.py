"""Position-based visual servoing of both arms toward a planned dual grasp (paper §4.2).

:func:`servo_step` is pure: it takes the servo's state (measured joints, the last command, the
phase), the grasp to execute, the latest object-pose estimate and the settings, and returns one
joint command for both arms and the grippers plus the next state. The caller owns the loop
(simulator, examples, a robot driver) and its rate: every limit is expressed per second and
scaled by ``ServoConfig.dt``, so the same settings run at 30 Hz or 1 kHz.

Phases (``Phase``): ``approach`` (to the approaching pose, backed off along the approach axis,
speed limited) → ``close_in`` (to the grasp pose) → ``close`` (gripper closing while the arms keep
tracking) → ``hold``. ``home`` (the mission's watchdog: estimates stopped) and ``stop``
(emergency stop: the command freezes at the measured joints on the same tick) override them.

The target follows the estimate every tick: ``T_body_tcp* = T_body_object_estimate @
T_object_tcp`` for each arm. The command is integrated from the previous command (a smooth
reference the lagging arm follows) leashed to the measured joints; the IK step is the QP of
:func:`graspkit.ik.qp_step` (joint position and velocity bounds, collision velocity dampers when a
scene is given, both arms in one QP) or the DLS step of :func:`graspkit.ik.dls_step` (position
limits and a per-tick step bound; with a scene, a step into collision is refused).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import numpy as np

from graspkit.errors import ConfigError
from graspkit.ik import IKConfig, IKTask, dls_step, qp_step
from graspkit.planner import GraspPlan, PlannedGrasp, _roll_joint
from graspkit.robot import Robot
from graspkit.transforms import advance, invert, make_transform
from graspkit.typed import BoolArray, FloatArray, Transform, readonly

#: the servo's IK backends: constrained QP or damped least squares (paper Eq. 9)
BACKENDS = ("qp", "dls")


class Phase(str, Enum):
    """Phases of the servo (paper §4.2: approaching pose, close in, grasp)."""

    APPROACH = "approach"
    CLOSE_IN = "close_in"
    CLOSE = "close"
    HOLD = "hold"
    HOME = "home"
    STOP = "stop"


_TRACKING = (Phase.APPROACH, Phase.CLOSE_IN)



@dataclass(frozen=True, kw_only=True, eq=False)
class GraspTarget:
    """What the servo needs of a planned dual grasp: object-frame TCP poses and widths.

    Attributes:
        key: identity of the grasp (:attr:`PlannedGrasp.key`), compared across re-plans.
        arms: arm names, in the order of the arrays.
        T_object_tcp: (n_arms, 4, 4) TCP pose of each arm's grasp in the object frame.
        width: (n_arms,) contact distance of each arm's grasp [m].
        approach_distance: back-off of the approaching pose along the TCP z axis [m].
        q_approach: (n_arms, dof) the planner's joints at the approaching pose, or None (kept
            for callers that want a joint-space pre-catch move; the servo itself works in
            Cartesian space).
        contacts: (n_arms, 2, 3) where each arm's fingers touch the object, object frame [m],
            or None (then the database candidates' contact pairs are the planned contacts).
        axis_tolerance: (n_arms,) closing-axis error [rad] each arm may close with at most (the
            grasp's friction-cone margin, for arms that reach only a closing direction; the servo
            takes the smaller of it and :attr:`ServoConfig.axis_tolerance`), or None.
        aperture: (n_arms,) opening the planner checked the open fingers at (contact width plus
            twice the gripper's clearance), or None: ``width + ServoConfig.open_margin``.
    """

    key: tuple[Any, ...]
    arms: tuple[str, ...]
    T_object_tcp: Transform
    width: FloatArray
    approach_distance: float = 0.05
    q_approach: FloatArray | None = None
    contacts: FloatArray | None = None
    axis_tolerance: FloatArray | None = None
    aperture: FloatArray | None = None

    def __post_init__(self) -> None:
        T = readonly(self.T_object_tcp, float)
        w = readonly(self.width, float)
        n = len(self.arms)
        if n == 0 or T.shape != (n, 4, 4) or w.shape != (n,):
            raise ConfigError(
                "GraspTarget", f"expected ({n}, 4, 4) poses and ({n},) widths, got {T.shape}, {w.shape}"
            )
        if not (np.isfinite(self.approach_distance) and self.approach_distance >= 0):
            raise ConfigError("GraspTarget.approach_distance", f"must be >= 0 [m], got {self.approach_distance}")
        object.__setattr__(self, "T_object_tcp", T)
        object.__setattr__(self, "width", w)
        object.__setattr__(self, "key", tuple(self.key))
        if self.q_approach is not None:
            qa = readonly(self.q_approach, float)
            if qa.ndim != 2 or len(qa) != n:
                raise ConfigError("GraspTarget.q_approach", f"expected ({n}, dof) joints, got {qa.shape}")
            object.__setattr__(self, "q_approach", qa)
        if self.contacts is not None:
            c = readonly(self.contacts, float)
            if c.shape != (n, 2, 3):
                raise ConfigError("GraspTarget.contacts", f"expected ({n}, 2, 3) points, got {c.shape}")
            object.__setattr__(self, "contacts", c)
        if self.aperture is not None:
            ap = readonly(self.aperture, float)
            if ap.shape != (n,) or not np.all(ap > 0):
                raise ConfigError("GraspTarget.aperture", f"expected ({n},) positive openings [m], got {ap}")
            object.__setattr__(self, "aperture", ap)
        if self.axis_tolerance is not None:
            a = readonly(self.axis_tolerance, float)
            if a.shape != (n,) or not np.all(a > 0):
                raise ConfigError("GraspTarget.axis_tolerance", f"expected ({n},) positive angles, got {a}")
            object.__setattr__(self, "axis_tolerance", a)

    @classmethod
    def from_planned(
        cls, grasp: PlannedGrasp, T_body_object: Transform, approach_distance: float = 0.05
    ) -> GraspTarget:
        """The target of ``grasp``, planned with the object at ``T_body_object``."""
        T_object_body = invert(np.asarray(T_body_object, dtype=float))
        arms = tuple(grasp.arms)
        return cls(
            key=grasp.key,
            arms=arms,
            T_object_tcp=np.stack([T_object_body @ grasp.arms[a].T_body_tcp for a in arms]),
            width=np.array([grasp.arms[a].width for a in arms]),
            approach_distance=approach_distance,
            q_approach=np.stack([grasp.arms[a].q_approach for a in arms]),
            contacts=contacts if np.all(np.isfinite(contacts := np.stack([grasp.arms[a].contacts for a in arms])))
            else None,
            axis_tolerance=_axis_tolerance(grasp, arms),
            aperture=aperture if np.all(np.isfinite(aperture := np.array([grasp.arms[a].aperture for a in arms])))
            else None,
        )

    @classmethod
    def from_plan(cls, plan: GraspPlan, grasp: PlannedGrasp | None = None) -> GraspTarget:
        """The target of ``grasp`` (default the plan's best) of ``plan``.

        Raises:
            ConfigError: the plan is empty (its ``why_empty`` is in the message).
        """
        grasp = plan.best if grasp is None else grasp
        if grasp is None:
            raise ConfigError("plan", f"the plan has no grasp ({plan.why_empty})")
        return cls.from_planned(grasp, plan.T_body_object, plan.config.approach_distance)

    def T_body_tcp(self, T_body_object: Transform, *, approach: bool = False) -> Transform:
        """(n_arms, 4, 4) grasp (or approaching) TCP poses for the object at ``T_body_object``."""
        T = np.asarray(T_body_object, dtype=float) @ self.T_object_tcp
        if approach:
            T = T @ make_transform(translation=[0.0, 0.0, -self.approach_distance])
        return T


def _axis_tolerance(grasp: PlannedGrasp, arms: tuple[str, ...]) -> FloatArray | None:
    """Per arm, the friction-cone margin of an arm that reaches only a closing direction (its
    closing axis cannot be servoed to an exact target), else None for all."""
    margins = np.array([grasp.arms[a].axis_margin for a in arms], dtype=float)
    reduced = np.array([len(grasp.arms[a].q_grasp) < 6 for a in arms])
    if not reduced.any() or not np.all(np.isfinite(margins[reduced])) or np.any(margins[reduced] <= 0):
        return None
    return np.where(reduced, margins, np.inf)


def as_target(plan_or_grasp: GraspPlan | GraspTarget) -> GraspTarget:
    """A :class:`GraspTarget` from a target (itself) or a plan (its best grasp)."""
    if isinstance(plan_or_grasp, GraspTarget):
        return plan_or_grasp
    if isinstance(plan_or_grasp, GraspPlan):
        return GraspTarget.from_plan(plan_or_grasp)
    raise ConfigError(
        "plan_or_grasp", f"expected a GraspPlan or a GraspTarget, got {type(plan_or_grasp).__name__}"
    )


@dataclass(frozen=True, kw_only=True)
class ServoConfig:
    """Settings of :func:`servo_step` (units in brackets; rates are per second).

    Attributes:
        dt: period of one servo tick [s] (30 Hz … 1 kHz).
        backend: ``qp`` (constrained, both arms in one QP) or ``dls``.
        velocity_scale: fraction of the URDF joint velocity limits the command may use; below 1
            it leaves room for the arm's own lag overshoot (a first-order lag following a
            rate-limited command peaks at ``(dt/τ)/(1 − e^{−dt/τ})`` times the command rate:
            1.37 at 30 Hz and τ = 0.05 s, so at most 0.73; the default 0.7 peaks at 0.96 of the
            limit and leaves the arms the speed a 2 cm / 1 Hz hover oscillation asks of them).
        approach_speed: TCP speed bound toward the approaching pose [m/s].
        close_in_speed: TCP speed bound from the approaching pose to the grasp [m/s].
        approach_tolerance: position error at the approaching pose that starts closing in [m].
        grasp_tolerance: position error at the grasp that starts closing the gripper [m].
        axis_tolerance: closing/approach axis (or orientation) error allowed at both [rad].
        gripper_time: time the gripper needs to close [s] (when its closure is not measured).
        open_margin: aperture beyond the grasp width while approaching [m].
        squeeze: the closed aperture command is ``width − squeeze`` [m] (the fingers press).
        max_lead: largest distance of the command from the measured joints [rad].
        pre_catch_radius: an arm farther than this from its approaching pose [m] first goes to
            the planner's approach joints in joint space (:func:`pre_catch_path`, the paper's
            pre-catch move), when the target carries them.
        pre_catch_wait: how long the arms hold where they are while no pre-catch step is clear
            [s] (a swaying object blocks a path for part of the period) before they servo in
            Cartesian space instead; 0 (the default) servos at once. Measured under a 2 cm /
            1 Hz hover (``docs/benchmarks.md``): a 1 s wait grasped less often (tracked crawler,
            4-DoF 85 % of 40 against 95 %, 6-DoF 60 % of 20 against 75 %).
        standoff: extra back-off along the approach axis while the TCP is off that axis [m]
            (the arm comes down the axis instead of through the object).
        lead_time: with an estimate velocity, the target is predicted this far ahead [s]
            (the arm's lag plus a tick; the estimate's own latency is the caller's to remove).
        position_weights: IK weights of the position rows (target x, y, z).
        orientation_weights: IK weights of the rotation rows.
        grasp_xi: ξ of the collision dampers while closing in and closing [m/s] (the
            ``grasp_scene`` phases), or None: ``ik.d_influence / dt``, which makes them a
            non-penetration constraint of one tick. A planned grasp's palm sits 0–2 mm from the
            object; the approach's ξ (``ik.xi``) lets a pair that close approach at 1 cm/s
            only, so an object swaying toward the palm pushed the TCP back along its approach
            axis by up to 9 mm while the gripper closed.
        ik: IK settings (damping, solver, collision dampers); ``dt`` and the step bounds are
            overridden from this config.
    """

    dt: float = 1.0 / 30.0
    backend: str = "qp"
    velocity_scale: float = 0.7
    approach_speed: float = 0.3
    close_in_speed: float = 0.15
    approach_tolerance: float = 0.02
    grasp_tolerance: float = 0.006
    axis_tolerance: float = 0.15
    gripper_time: float = 0.3
    open_margin: float = 0.02
    squeeze: float = 0.004
    max_lead: float = 0.25
    lead_time: float = 0.0
    standoff: float = 0.1
    pre_catch_radius: float = 0.06
    pre_catch_wait: float = 0.0
    position_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    orientation_weights: tuple[float, float, float] = (0.02, 0.02, 0.02)
    grasp_xi: float | None = None
    ik: IKConfig = field(default_factory=IKConfig)
    _ik: IKConfig = field(init=False, repr=False, compare=False)
    _ik_grasp: IKConfig = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError("ServoConfig.backend", f"expected one of {BACKENDS}, got {self.backend!r}")
        positive = (
            "dt", "velocity_scale", "approach_speed", "close_in_speed", "approach_tolerance",
            "grasp_tolerance", "axis_tolerance", "max_lead",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"ServoConfig.{name}", f"must be a positive finite number, got {value}")
        for name in ("gripper_time", "open_margin", "squeeze", "lead_time", "standoff", "pre_catch_radius",
                     "pre_catch_wait"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"ServoConfig.{name}", f"must be >= 0, got {value}")
        if self.velocity_scale > 1:
            raise ConfigError("ServoConfig.velocity_scale", f"must be in (0, 1], got {self.velocity_scale}")
        if self.dt > 0.1:
            raise ConfigError("ServoConfig.dt", f"a servo tick of {self.dt} s is slower than 10 Hz")
        # derived once: the IK settings of one tick (the loop must not rebuild them); the
        # tolerances sit far below one tick's speed-limited step (0.3 mm at 1 kHz), else a
        # fast loop would call its small per-tick targets converged and never move
        ik = replace(self.ik, dt=self.dt, velocity_scale=self.velocity_scale, gain=1.0,
                     tol_position=1e-6, tol_orientation=1e-5)  # fmt: skip
        object.__setattr__(self, "_ik", ik)
        if self.grasp_xi is not None and not (np.isfinite(self.grasp_xi) and self.grasp_xi > 0):
            raise ConfigError("ServoConfig.grasp_xi", f"must be None or a positive number [m/s], got {self.grasp_xi}")
        xi = ik.d_influence / self.dt if self.grasp_xi is None else self.grasp_xi
        object.__setattr__(self, "_ik_grasp", replace(ik, xi=xi))

    @property
    def rate(self) -> float:
        """Tick rate [Hz]."""
        return 1.0 / self.dt


@dataclass(frozen=True, kw_only=True, eq=False)
class ServoState:
    """What the servo carries from one tick to the next.

    Attributes:
        t: time of the tick [s].
        q: (nq,) measured joints (set by the loop each tick with :meth:`sensed`).
        q_cmd: (nq,) the last command (the reference the arms follow).
        phase: current :class:`Phase`.
        phase_since: time the phase began [s].
        target: the grasp being executed (None before the first), committed once the gripper
            closes.
        closure: (n_arms,) measured gripper closure in [0, 1], or None (then ``gripper_time``).
        ticks: servo ticks taken.
        path: (m, nq) joint waypoints of the pre-catch move to the planned approach joints
            (computed once per grasp), or None.
        path_key: key of the grasp the path was made for.
        path_index: next waypoint of ``path``.
        path_wait_since: time the arms began waiting for a clear pre-catch step [s], or None.
        path_arms: the arms that ``path`` moves (the others hold along it).
    """

    t: float
    q: FloatArray
    q_cmd: FloatArray
    phase: Phase = Phase.APPROACH
    phase_since: float = 0.0
    target: GraspTarget | None = None
    closure: FloatArray | None = None
    ticks: int = 0
    path: FloatArray | None = None
    path_key: tuple[Any, ...] | None = None
    path_index: int = 0
    path_wait_since: float | None = None
    path_arms: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", readonly(self.q, float))
        object.__setattr__(self, "q_cmd", readonly(self.q_cmd, float))
        object.__setattr__(self, "phase", Phase(self.phase))
        if self.closure is not None:
            object.__setattr__(self, "closure", readonly(self.closure, float))

    @classmethod
    def initial(cls, robot: Robot, q: Any | None = None, t: float = 0.0) -> ServoState:
        """A state at rest at ``q`` (default ``robot.home``), about to approach."""
        q = robot.home if q is None else robot.check_q(q)
        return cls(t=float(t), q=q, q_cmd=q, phase=Phase.APPROACH, phase_since=float(t))

    @property
    def key(self) -> tuple[Any, ...] | None:
        """Key of the grasp being executed, or None."""
        return None if self.target is None else self.target.key

    def sensed(self, q: Any, closure: Any | None = None, t: float | None = None) -> ServoState:
        """This state with the joints (and gripper closure) measured at the start of a tick."""
        return replace(
            self,
            q=np.asarray(q, dtype=float),
            closure=None if closure is None else np.asarray(closure, dtype=float),
            t=self.t if t is None else float(t),
        )


@dataclass(frozen=True, kw_only=True, eq=False)
class ServoCommand:
    """One tick's command for both arms and grippers.

    Attributes:
        q_cmd: (nq,) joint targets (arm joints and finger joints at ``aperture``).
        dq: (nq,) commanded joint velocity ``(q_cmd − previous q_cmd) / dt`` [rad/s].
        aperture: (n_arms,) finger aperture commanded [m].
        gripper_close: (n_arms,) whether each gripper is told to close.
        phase: the phase this command belongs to.
        key: key of the grasp it servos to (None when there is none).
        position_error: (n_arms,) distance of the measured TCP from this phase's target [m]
            (NaN without a target).
        axis_error: (n_arms,) task orientation error of the measured TCP [rad].
        ik_reason: the IK step's ``reason`` (``step``, ``converged``, ``infeasible``, ``hold``,
            ``home``, ``stop``, ``pre_catch`` (a joint-space move along the pre-catch path),
            ``pre_catch_wait`` (the arms hold while no pre-catch step is clear),
            ``collision`` (a step into collision refused: the arms hold),
            ``undamped`` (the collision dampers had no solution; the step taken without them
            ends collision free where the object will be) or ``relaxed`` (that step would
            collide too and the object moves, e.g. the ground rising under a hand faster than
            the arm may retreat: the step that violates the dampers least,
            :func:`graspkit.ik.qp_step` with ``soft_dampers``; with a still object the arms
            hold: ``collision``)).
    """

    q_cmd: FloatArray
    dq: FloatArray
    aperture: FloatArray
    gripper_close: BoolArray
    phase: Phase
    key: tuple[Any, ...] | None
    position_error: FloatArray
    axis_error: FloatArray
    ik_reason: str

    def __post_init__(self) -> None:
        for name in ("q_cmd", "dq", "aperture", "position_error", "axis_error"):
            object.__setattr__(self, name, readonly(getattr(self, name), float))
        g = np.array(self.gripper_close, dtype=bool)
        g.setflags(write=False)
        object.__setattr__(self, "gripper_close", g)


def _tasks(
    robot: Robot, arms: tuple[str, ...], T: Transform, config: ServoConfig, *, approach: bool = False
) -> list[IKTask]:
    """The IK task of each arm: the full pose for arms with six joints or more; for fewer, the
    position and the closing axis at the grasp, and the position alone at the approaching pose
    (backing off along the forearm turns it, so the axis cannot be kept there; the planner
    plans the approaching pose the same way)."""
    tasks = []
    for k, a in enumerate(arms):
        tasks.append(
            IKTask(
                T_body_target=T[k], mode=_task_mode(robot, a), axis="closing", position_weights=config.position_weights,
                orientation_weights=config.orientation_weights,
            )
        )  # fmt: skip
    return tasks


def _task_mode(robot: Robot, arm: str) -> str:
    """What the IK of a tick steers: the whole pose; for an arm with fewer than six joints the
    position only when its wrist roll turns the closing axis (:func:`_align_rolls` sets it: the
    roll costs no position, and an IK weighing the axis against the position trades centimetres
    for it), else the position and the closing axis."""
    if robot.arm(arm).dof >= 6:
        return "pose"
    return "position" if _roll_joint(robot, arm) is not None else "position_axis"


def _align_rolls(robot: Robot, arms: tuple[str, ...], q_cmd: FloatArray, q_ref: FloatArray, T: Transform,
                 config: ServoConfig, planned: FloatArray | None = None) -> FloatArray:
    """Turn the wrist roll of each reduced arm toward the target's closing axis, within its limits
    and speed budget. A parallel gripper turned by pi closes on the same line: of the two senses
    the one ending nearest the planned roll (``planned`` (n_arms, dof), the planner's joints) is
    taken, so the approach and the close-in never turn opposite ways."""
    out = q_cmd.copy()
    for k, arm in enumerate(arms):
        roll = _roll_joint(robot, arm) if robot.arm(arm).dof < 6 else None
        if roll is None:
            continue
        j, sign = roll
        qi = int(robot.arm_q_indices(arm)[j])
        vi = int(robot.arm_v_indices(arm)[j])
        X = robot.tcp_pose(arm, out)
        y, y_t, z = X[:3, 1], T[k, :3, 1], X[:3, 2]
        y_t = y_t - (y_t @ z) * z  # the target axis across the approach the arm has
        if np.linalg.norm(y_t) < 1e-9:
            continue
        phi = float(np.arctan2(np.cross(y, y_t) @ z, y @ y_t))
        turns = [phi + shift for shift in (0.0, np.pi, -np.pi)]
        fits = [t for t in turns if robot.lower[qi] <= out[qi] + sign * t <= robot.upper[qi]]
        if not fits:
            continue
        prefer = out[qi] if planned is None else float(planned[k][j])
        turn = min(fits, key=lambda t: abs(out[qi] + sign * t - prefer))
        # the speed budget counts from the reference the IK stepped from (the IK may have moved
        # the roll already), so the roll's command never runs ahead faster than the other joints
        budget = min(config.velocity_scale * float(robot.velocity_limit[vi]) * config.dt, config.max_lead)
        out[qi] = float(np.clip(out[qi] + sign * turn, q_ref[qi] - budget, q_ref[qi] + budget))
    return out


def _mode(robot: Robot, arm: str, approach: bool) -> str:
    """What the phase decisions measure: a reduced arm's approach is judged on its position."""
    if robot.arm(arm).dof >= 6:
        return "pose"
    return "position" if approach else "position_axis"


def _errors(
    robot: Robot, arms: tuple[str, ...], q: FloatArray, T: Transform, *, approach: bool = False
) -> tuple[FloatArray, FloatArray]:
    """Position [m] and task orientation [rad] errors of the TCPs at ``q`` against targets ``T``.

    The same norms as :func:`graspkit.ik.task_residual` for the servo's tasks (all position
    weights equal, no slack), computed without building tasks: this runs several times a tick.
    """
    pe = np.empty(len(arms))
    re = np.empty(len(arms))
    for k, arm in enumerate(arms):
        X = robot.tcp_pose(arm, q)
        pe[k] = float(np.linalg.norm(T[k, :3, 3] - X[:3, 3]))
        mode = _mode(robot, arm, approach)
        if mode == "pose":
            c = (np.trace(T[k, :3, :3] @ X[:3, :3].T) - 1.0) / 2.0
            re[k] = float(np.arccos(np.clip(c, -1.0, 1.0)))
        elif mode == "position_axis":
            c = X[:3, 1] @ T[k, :3, 1]
            # a parallel gripper turned by pi closes on the same line (the roll picks the nearer)
            re[k] = float(np.arccos(np.clip(abs(c) if _roll_joint(robot, arm) is not None else c, -1.0, 1.0)))
        else:
            re[k] = 0.0
    return pe, re


def _speed_limited(
    robot: Robot, arms: tuple[str, ...], q: FloatArray, T: Transform, step: float, feed: FloatArray
) -> Transform:
    """Targets whose positions are at most ``step + |feed_k|`` [m] from the TCPs at ``q``.

    ``feed (n_arms,)`` is how far each target point moves in one tick [m]: the bound is relative
    to the moving target, so a moving object is caught up with at the same speed as a still one.
    """
    out = np.array(T, dtype=float)
    for k, arm in enumerate(arms):
        p = robot.tcp_pose(arm, q)[:3, 3]
        d = out[k, :3, 3] - p
        n = float(np.linalg.norm(d))
        limit = step + float(feed[k])
        if n > limit:
            out[k, :3, 3] = p + d * (limit / n)
    return out


def _tcp_bounded(
    robot: Robot, arms: tuple[str, ...], q_ref: FloatArray, q_cmd: FloatArray, limit: FloatArray
) -> FloatArray:
    """``q_cmd`` with each arm's joint step shortened so its TCP moves at most ``limit_k`` [m].

    The speed-limited target bounds the position rows only: a closing axis far off (the 4-DoF
    approach does not align it) pulls the TCP through the axis rows, and with the wrist at its
    velocity bound the QP turned the axis with the shoulder, moving the TCP 2x the close-in bound.
    A shorter step along the same joint direction keeps the limits and the dampers' sign.
    """
    out = np.array(q_cmd, dtype=float)
    for k, arm in enumerate(arms):
        moved = float(np.linalg.norm(robot.tcp_pose(arm, q_cmd)[:3, 3] - robot.tcp_pose(arm, q_ref)[:3, 3]))
        if moved > limit[k] > 0.0:
            idx = robot.arm_q_indices(arm)
            out[idx] = q_ref[idx] + (q_cmd[idx] - q_ref[idx]) * (limit[k] / moved)
    return out


def _point_speeds(T_points: Transform, T_body_object: Transform, twist: FloatArray | None) -> FloatArray:
    """Speeds [m/s] of target points fixed to the object moving with ``twist`` about its origin."""
    if twist is None:
        return np.zeros(len(T_points))
    r = T_points[:, :3, 3] - T_body_object[:3, 3]
    return np.linalg.norm(twist[:3] + np.cross(twist[3:], r), axis=1)  # type: ignore[no-any-return]


def _apertures(robot: Robot, q: FloatArray, arms: tuple[str, ...], aperture: FloatArray) -> FloatArray:
    for arm, a in zip(arms, aperture):
        q = robot.set_aperture(q, arm, float(a))
    return q


def _ik(
    robot: Robot,
    arms: tuple[str, ...],
    q_ref: FloatArray,
    tasks: list[IKTask],
    config: ServoConfig,
    scene: Any,
    T_body_object: Transform | None,
    grasping: bool = False,
    twist: FloatArray | None = None,
) -> tuple[FloatArray, str]:
    ik = config._ik_grasp if grasping else config._ik
    if config.backend == "qp":
        # the dampers keep the clearance from where the object and its support move to
        r = qp_step(robot, arms, q_ref, tasks, ik, scene=scene, T_body_object=T_body_object, dt=config.dt,
                    obstacle_twist=twist)  # fmt: skip
        if r.reason != "infeasible" or scene is None:
            return np.asarray(r.q), r.reason
        # the dampers cannot all be met (the object or its support moves toward a link faster
        # than the arm may retreat): the step without them if it ends clear where the object
        # will be, else the step that violates them least (holding still lets the obstacle run
        # in; the least-violating step first gave up the grasp for a palm grazing the object)
        T_after = None if T_body_object is None else advance(T_body_object, twist, config.dt)
        r = qp_step(robot, arms, q_ref, tasks, ik, dt=config.dt)
        if not scene.in_collision(np.asarray(r.q), T_after):
            return np.asarray(r.q), "undamped"
        if twist is None or not np.any(twist):
            return q_ref, "collision"  # nothing moves in on arms that hold
        r = qp_step(robot, arms, q_ref, tasks, ik, scene=scene, T_body_object=T_body_object, dt=config.dt,
                    obstacle_twist=twist, soft_dampers=True)  # fmt: skip
        if r.reason == "relaxed":
            return np.asarray(r.q), "relaxed"
        return q_ref, "collision"
    # DLS: one arm at a time, the step bounded by the slowest joint's velocity budget
    vmax = float(min(robot.velocity_limit[robot.arm_v_indices(a)].min() for a in arms))
    ik = replace(ik, max_step=config.velocity_scale * vmax * config.dt)
    q = q_ref
    reason = "converged"
    for arm, task in zip(arms, tasks):
        r = dls_step(robot, arm, q, task, ik)
        q = np.asarray(r.q)
        if r.reason == "step":
            reason = "step"
    if scene is not None and scene.in_collision(q, T_body_object):
        return q_ref, "collision"
    return q, reason


def pre_catch_path(
    robot: Robot, q: FloatArray, target: GraspTarget, scene: Any, T_body_object: Transform,
    config: ServoConfig, samples: int = 6, arms: tuple[str, ...] | None = None,
) -> FloatArray | None:
    """Collision-checked joint waypoints from ``q`` to the target's planned approach joints.

    Tries the straight joint-space line, then one joint at a time from the base outward, then
    from the wrist inward (a folded arm must often swing its shoulder before unfolding its elbow
    around the object), then the shoulder pitch and elbow before the base and the wrist. Each
    segment is checked at ``samples`` points with the open fingers. ``arms`` (default: all the
    target's) are the arms that move; the others keep their joints of ``q`` along the path.
    Returns ``(m, nq)`` waypoints (the last is the approach configuration) or None when every
    candidate collides.
    """
    if target.q_approach is None:
        return None
    moving = target.arms if arms is None else tuple(arms)
    goal = q.copy()
    for k, arm in enumerate(target.arms):
        if arm in moving:
            goal[robot.arm_q_indices(arm)] = target.q_approach[k]
    goal = _apertures(robot, goal, target.arms, np.asarray(target.width) + config.open_margin)
    dof = len(target.q_approach[0])
    orders = [[list(range(dof))], [[j] for j in range(dof)], [[j] for j in reversed(range(dof))]]
    if dof >= 3:
        # shoulder pitch and elbow first, then the base, then the wrist: the arm changes its
        # reach and height before it swings around the object (the 6-DoF right arm's way to the
        # crawler's far track: 22 of its 720 one-joint orders are clear, this one among them)
        orders.append([[1], [2], [0]] + [[j] for j in range(3, dof)])
    for order in orders:
        points, cur = [], q.copy()
        for joints in order:
            nxt = cur.copy()
            for arm in target.arms:
                qi = robot.arm_q_indices(arm)[joints]
                nxt[qi] = goal[qi]
            nxt[np.concatenate([robot.finger_q_indices(a) for a in target.arms])] = goal[
                np.concatenate([robot.finger_q_indices(a) for a in target.arms])
            ]
            points.append(nxt)
            cur = nxt
        path = np.array(points)
        if scene is None:
            return path  # type: ignore[no-any-return]
        start = np.vstack([q[None], path[:-1]])
        s = np.linspace(0.0, 1.0, samples + 1)[1:, None, None]
        checks = (start[None] + s * (path - start)[None]).reshape(-1, robot.nq)
        if not _blocked(scene, checks, T_body_object).any():
            return path  # type: ignore[no-any-return]
    return None


def _blocked(scene: Any, Q: FloatArray, T_body_object: Transform) -> BoolArray:
    """(N,) whether each joint-space configuration collides or comes within the scene's support
    clearance of the support (a joint-space move has no dampers to keep that clearance; under a
    hover oscillation the ground rises toward a hand that follows the path)."""
    Q = np.asarray(Q, dtype=float).reshape(-1, scene.robot.nq)
    hit = np.asarray(scene.in_collision_batch(Q, T_body_object))
    margin = float(getattr(scene, "support_d_safe", 0.0))
    if getattr(scene, "support", None) is not None and margin > 0 and not hit.all():
        rest = np.flatnonzero(~hit)
        hit[rest] = scene.in_collision_batch(Q[rest], T_body_object, groups=("support",), margin=margin)
    return hit


def _follow(
    robot: Robot, arms: tuple[str, ...], q_ref: FloatArray, path: FloatArray, index: int, config: ServoConfig
) -> tuple[FloatArray, int]:
    """One rate-limited joint step along ``path`` from waypoint ``index``; the next index."""
    q = q_ref.copy()
    goal = path[index]
    for arm in arms:
        qi = robot.arm_q_indices(arm)
        budget = config.velocity_scale * robot.velocity_limit[robot.arm_v_indices(arm)] * config.dt
        step = goal[qi] - q_ref[qi]
        # one scale for all joints of the arm: the arm stays on the straight joint-space segment
        # the path was collision-checked along (clipping each joint alone bends it)
        scale = min(1.0, float(np.min(budget / np.maximum(np.abs(step), 1e-12))))
        q[qi] = q_ref[qi] + scale * step
    arm_q = np.concatenate([robot.arm_q_indices(a) for a in arms])
    if np.max(np.abs(q[arm_q] - goal[arm_q])) < 1e-6:
        index += 1
    return q, index


def _standoff_poses(
    robot: Robot, arms: tuple[str, ...], q: FloatArray, T_grasp: Transform, distance: float, config: ServoConfig
) -> Transform:
    """Approach targets on each grasp's approach axis, higher up while the TCP is off that axis.

    The back-off is ``distance + min(standoff, lateral)`` where ``lateral`` is the TCP's distance
    from the axis line: an arm coming from the side aims above the object and slides down the
    axis as it lines up, instead of cutting straight through the object to the approaching pose.
    """
    out = np.empty_like(T_grasp)
    for k, arm in enumerate(arms):
        p = robot.tcp_pose(arm, q)[:3, 3]
        z = T_grasp[k, :3, 2]
        rel = p - T_grasp[k, :3, 3]
        lateral = float(np.linalg.norm(rel - z * (rel @ z)))
        back = distance + min(config.standoff, lateral)
        out[k] = T_grasp[k] @ make_transform(translation=[0.0, 0.0, -back])
    return out


def _home_step(robot: Robot, arms: tuple[str, ...], q_ref: FloatArray, config: ServoConfig) -> FloatArray:
    """Joint-space move toward ``robot.home`` at the velocity budget (arm joints only)."""
    q = q_ref.copy()
    for arm in arms:
        qi = robot.arm_q_indices(arm)
        vi = robot.arm_v_indices(arm)
        budget = config.velocity_scale * robot.velocity_limit[vi] * config.dt
        q[qi] = q_ref[qi] + np.clip(robot.home[qi] - q_ref[qi], -budget, budget)
    return q


def lag_lead_time(time_constant: float, dt: float) -> float:
    """The lead [s] that keeps a first-order lag ``time_constant`` [s], commanded once per tick
    of ``dt`` [s], on a target moving at constant velocity at every tick boundary.

    The arm after a tick is ``c + (q − c)·e^{−dt/τ}`` for the command ``c``: on a ramp it trails
    its commands by ``dt / (1 − e^{−dt/τ})`` (0.068 s at 30 Hz and τ = 0.05 s; τ + dt/2 at fast
    rates), so commanding the target that far ahead puts the arm on it.

    Raises:
        ConfigError: ``dt`` not positive or ``time_constant`` negative.
    """
    if not (np.isfinite(dt) and dt > 0 and np.isfinite(time_constant) and time_constant >= 0):
        raise ConfigError("lag_lead_time", f"need dt > 0 and time_constant >= 0, got {dt}, {time_constant}")
    if time_constant == 0.0:
        return float(dt)
    return float(dt / -np.expm1(-dt / time_constant))


def servo_step(
    robot: Robot,
    state: ServoState,
    plan_or_grasp: GraspPlan | GraspTarget | None,
    estimate: Transform | None,
    config: ServoConfig,
    *,
    scene: Any = None,
    home: bool = False,
    stop: bool = False,
    estimate_velocity: FloatArray | None = None,
    estimate_acceleration: FloatArray | None = None,
) -> tuple[ServoCommand, ServoState]:
    """One servo tick; pure.

    Args:
        robot: the robot (its arms are the grasp's arms).
        state: the state after :meth:`ServoState.sensed` with this tick's measured joints.
        plan_or_grasp: the grasp to execute (a :class:`GraspTarget`, e.g. the fallback monitor's
            current one, or a :class:`GraspPlan`, whose best grasp is used). A different key
            than the state's restarts the approach, unless the gripper is already closing.
        estimate: latest ``T_body_object`` estimate (4, 4), or None (no estimate yet: hold).
        config: servo settings.
        scene: a :class:`~graspkit.collision.CollisionScene` for the collision constraints.
        home: the mission asks for the arms at home (the estimate watchdog).
        stop: emergency stop: the command freezes at the measured joints, this tick.
        estimate_velocity: (6,) ``[v, ω]`` of the object relative to the body [m/s, rad/s]
            (body axes, about the object origin), e.g. from a pose filter; the target is then
            predicted ``config.lead_time`` ahead and the speed bound is taken relative to it.
        estimate_acceleration: (6,) ``[a, α]`` of the same relative motion [m/s², rad/s²], e.g.
            from the UAV's odometry, or None: the prediction adds ``½ a L²``. A hover oscillation
            of 2 cm at 1 Hz accelerates by 0.8 m/s² per axis: over the 0.07 s lead a constant
            velocity misses by up to 2 mm per axis, and the arms came up to 4 mm off.

    Returns:
        ``(command, next_state)``; ``next_state.t`` is ``state.t + config.dt``.
    """
    q_meas = robot.check_q(state.q, "state.q")
    q_prev = np.asarray(state.q_cmd)
    t = state.t
    target = state.target
    if plan_or_grasp is not None and state.phase not in (Phase.CLOSE, Phase.HOLD):
        target = as_target(plan_or_grasp)
    arms = target.arms if target is not None else robot.arm_names
    phase, since = state.phase, state.phase_since
    # a new grasp restarts the approach; the gripper, once closing, commits to its grasp
    if target is not None and state.target is not None and target.key != state.target.key and phase in _TRACKING:
        phase, since = Phase.APPROACH, t

    def _out(q_cmd: FloatArray, aperture: FloatArray, close: bool, pe: FloatArray, re: FloatArray, reason: str,
             new_phase: Phase, new_since: float) -> tuple[ServoCommand, ServoState]:  # fmt: skip
        cmd = ServoCommand(
            q_cmd=q_cmd, dq=(q_cmd - q_prev) / config.dt, aperture=aperture,
            gripper_close=np.full(len(arms), close), phase=new_phase,
            key=None if target is None else target.key, position_error=pe, axis_error=re, ik_reason=reason,
        )  # fmt: skip
        nxt = replace(state, t=t + config.dt, q_cmd=q_cmd, phase=new_phase, phase_since=new_since,
                      target=target, ticks=state.ticks + 1, **path_state)  # fmt: skip
        return cmd, nxt

    nan = np.full(len(arms), np.nan)
    path_state: dict[str, Any] = {}

    if stop or home:  # a new pre-catch path afterwards
        path_state.update(path=None, path_key=None, path_index=0, path_wait_since=None, path_arms=None)
    if stop:
        # the e-stop holds the arms where they are now: zero commanded motion from this tick
        aperture = _current_aperture(robot, q_meas, arms)
        return _out(q_meas.copy(), aperture, False, nan, nan, "stop", Phase.STOP,
                    t if phase is not Phase.STOP else since)  # fmt: skip
    if phase is Phase.STOP:  # released: start over from where the arms are
        phase, since = Phase.APPROACH, t
        q_prev = q_meas.copy()

    # the reference the command integrates from: the last command, leashed to the measurement
    q_ref = q_meas + np.clip(q_prev - q_meas, -config.max_lead, config.max_lead)

    if home and phase is not Phase.HOLD:
        q_cmd = _apertures(robot, _home_step(robot, arms, q_ref, config), arms,
                           _current_aperture(robot, robot.home, arms))  # fmt: skip
        return _out(q_cmd, _current_aperture(robot, q_cmd, arms), False, nan, nan, "home", Phase.HOME,
                    t if phase is not Phase.HOME else since)  # fmt: skip
    if phase is Phase.HOME:
        phase, since = Phase.APPROACH, t

    if target is None or estimate is None:
        aperture = _current_aperture(robot, q_prev, arms)
        return _out(q_ref, aperture, phase in (Phase.CLOSE, Phase.HOLD), nan, nan, "hold", phase, since)

    twist = None if estimate_velocity is None else np.asarray(estimate_velocity, dtype=float).reshape(6)
    accel = None if estimate_acceleration is None else np.asarray(estimate_acceleration, dtype=float).reshape(6)
    now = np.asarray(estimate, dtype=float)
    # the arms aim where the target will be once they get there; the phase decisions compare
    # the arms with where it is now
    ahead = advance(now, twist, config.lead_time, accel)
    # open as wide as the planner checked the fingers clear of the object, no wider
    open_ap = np.asarray(target.width) + config.open_margin if target.aperture is None else np.asarray(target.aperture)
    closed_ap = np.maximum(np.asarray(target.width) - config.squeeze, 0.0)
    # how far the aim moves in a tick: at the speed the prediction has at the lead
    twist_ahead = twist if twist is None or accel is None else twist + accel * config.lead_time
    feed = _point_speeds(target.T_body_tcp(ahead), ahead, twist_ahead) * config.dt
    if phase is Phase.APPROACH:
        pe, re = _errors(robot, arms, q_meas, target.T_body_tcp(now, approach=True), approach=True)
        if np.all(pe <= config.approach_tolerance) and np.all(re <= config.axis_tolerance):
            phase, since = Phase.CLOSE_IN, t
        else:
            if target.q_approach is not None and np.any(pe > config.pre_catch_radius):
                path, index = state.path, state.path_index
                # only the arms still far go the joint-space way; an arm already near its
                # approaching pose holds meanwhile (a path of both arms dragged it back)
                far = tuple(a for a, e in zip(arms, pe) if e > config.pre_catch_radius)
                # no clear path yet: look again from where the arms are now (a noisy estimate or
                # the swaying body may have closed the one gap the first look found)
                if state.path_key != target.key or path is None or state.path_arms != far:
                    path, index = pre_catch_path(robot, q_ref, target, scene, now, config, arms=far), 0
                    path_state.update(path=path, path_key=target.key, path_index=0, path_arms=far)
                    if state.path_key != target.key:
                        path_state["path_wait_since"] = None
                if path is not None and index < len(path):
                    q_js, index = _follow(robot, arms, q_ref, path, index, config)
                    if scene is None or not _blocked(scene, q_js, ahead)[0]:
                        path_state.update(path_index=index, path_wait_since=None)
                        q_js = _apertures(robot, q_js, arms, open_ap)
                        return _out(q_js, open_ap, False, pe, re, "pre_catch", phase, since)
                # no clear path or step now: the swaying object may clear it within the wait; a
                # Cartesian step from here can take an arm into another IK branch for good
                if path is None or index < len(path):
                    since_wait = path_state.get("path_wait_since", state.path_wait_since)
                    waited = t if since_wait is None else since_wait
                    q_wait = _apertures(robot, q_ref.copy(), arms, open_ap)
                    # (an arm the object swings into is left to the Cartesian servo's dampers)
                    if t - waited < config.pre_catch_wait - 1e-9 and (
                            scene is None or not scene.in_collision(q_wait, ahead)):
                        path_state["path_wait_since"] = waited
                        return _out(q_wait, open_ap, False, pe, re, "pre_catch_wait", phase, since)
            T_goal = _standoff_poses(robot, arms, q_meas, target.T_body_tcp(ahead), target.approach_distance, config)
            return _track(robot, arms, q_ref, T_goal, True, config, config.approach_speed, feed, scene, now,
                          open_ap, False, pe, re, phase, since, _out, target.q_approach, twist)  # fmt: skip
    pe, re = _errors(robot, arms, q_meas, target.T_body_tcp(now))
    T_aim = target.T_body_tcp(ahead)
    # an arm that reaches only a closing direction closes within its grasp's friction-cone margin too
    axis_tol = config.axis_tolerance if target.axis_tolerance is None else np.minimum(
        target.axis_tolerance, config.axis_tolerance)
    if phase is Phase.CLOSE_IN:
        if np.all(pe <= config.grasp_tolerance) and np.all(re <= axis_tol):
            phase, since = Phase.CLOSE, t
        else:
            return _track(robot, arms, q_ref, T_aim, False, config, config.close_in_speed, feed, scene, now,
                          open_ap, False, pe, re, phase, since, _out, target.q_approach, twist)  # fmt: skip
    if phase is Phase.CLOSE:
        closed = (
            bool(np.all(state.closure >= 1.0)) if state.closure is not None
            else t - since >= config.gripper_time - 1e-9
        )  # fmt: skip
        if closed:
            phase, since = Phase.HOLD, t
        else:
            # keep tracking the grasp while the fingers close (the object and the UAV move)
            return _track(robot, arms, q_ref, T_aim, False, config, config.close_in_speed, feed, scene, now,
                          closed_ap, True, pe, re, phase, since, _out, target.q_approach, twist)  # fmt: skip
    # hold: the arms keep their command, the grippers stay closed
    return _out(_apertures(robot, q_prev.copy(), arms, closed_ap), closed_ap, True, pe, re, "hold",
                Phase.HOLD, since)  # fmt: skip


def _current_aperture(robot: Robot, q: FloatArray, arms: tuple[str, ...]) -> FloatArray:
    return np.array([float(np.sum(q[robot.finger_q_indices(a)])) for a in arms])


def _track(
    robot: Robot,
    arms: tuple[str, ...],
    q_ref: FloatArray,
    T: Transform,
    approach: bool,
    config: ServoConfig,
    speed: float,
    feed: FloatArray,
    scene: Any,
    T_body_object: Transform | None,
    aperture: FloatArray,
    close: bool,
    pe: FloatArray,
    re: FloatArray,
    phase: Phase,
    since: float,
    out: Any,
    planned: FloatArray | None = None,
    twist: FloatArray | None = None,
) -> tuple[ServoCommand, ServoState]:
    """One speed-limited IK step of the arms toward ``tasks`` and the gripper command; ``planned``
    (n_arms, dof) the planner's joints, whose wrist roll a reduced arm turns toward; ``twist`` the
    object's velocity relative to the body, for the collision dampers."""
    limited = _speed_limited(robot, arms, q_ref, T, speed * config.dt, feed)
    tasks = _tasks(robot, arms, limited, config, approach=approach)
    q_cmd, reason = _ik(robot, arms, q_ref, tasks, config, scene, T_body_object,
                        grasping=phase in (Phase.CLOSE_IN, Phase.CLOSE), twist=twist)
    if reason not in ("undamped", "relaxed", "collision"):  # an escape from a collision may go faster
        q_cmd = _tcp_bounded(robot, arms, q_ref, q_cmd, speed * config.dt + feed)
    if reason not in ("collision", "hold"):  # a refused step holds the roll too
        q_cmd = _align_rolls(robot, arms, q_cmd, q_ref, T, config, planned)  # the roll moves no TCP
    # the fingers get their set-point: the gripper's own controller times the closing
    q_cmd = _apertures(robot, q_cmd, arms, aperture)
    return out(q_cmd, _current_aperture(robot, q_cmd, arms), close, pe, re, reason, phase, since)  # type: ignore[no-any-return]


__all__ = [
    "BACKENDS",
    "GraspTarget",
    "Phase",
    "ServoCommand",
    "ServoConfig",
    "ServoState",
    "as_target",
    "lag_lead_time",
    "pre_catch_path",
    "servo_step",
]
