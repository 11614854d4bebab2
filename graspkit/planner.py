"""Grasp planner: per-arm feasibility, dual-arm pairing and ranking (paper §4.1–4.2).

For the current object pose relative to the robot body, each arm filters the database's grasp
candidates it can reach without collision (reach prefilter → batched IK for the grasp and the
approaching pose → collision checks), the feasible grasps of the two arms are paired into dual
grasps with distinct contacts, each pair is scored on the four contacts together, and the pairs
are ranked by a cost that combines stability and closeness to the current joints.

Every rejected candidate carries a reason (:data:`REASONS`), so an empty plan says why.
:meth:`GraspPlan.update` re-checks the kept feasible set for a new relative pose, warm-starting
the IK from the stored solutions; it is what the servo's fallback monitor calls.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from graspkit.collision import CollisionScene
from graspkit.database import GraspDatabase
from graspkit.errors import ConfigError, CorruptDatabase
from graspkit.ik import IKTask, solve_ik_batch
from graspkit.quality import QualityConfig, aerial_task_wrenches, evaluate_grasps
from graspkit.robot import Robot
from graspkit.transforms import check_transform, invert, make_transform
from graspkit.typed import BoolArray, FloatArray, IntArray, Transform

#: Why a candidate (or a pair) was rejected, in the order the checks run.
REASONS = (
    "out_of_reach",
    "ik_grasp",
    "ik_approach",
    "collision_object",
    "collision_airframe",
    "collision_arms",
    "no_force_closure",
)

_FLIP = make_transform(np.diag([-1.0, -1.0, 1.0]))  # half turn about the approach axis (z)


@dataclass(frozen=True, kw_only=True)
class PlannerConfig:
    """Settings of :func:`plan_grasps`.

    Attributes:
        approach_distance: back-off of the approaching pose along the approach axis [m].
        position_tol: IK position tolerance [m].
        orientation_tol: IK orientation (or closing-axis) tolerance [rad].
        ik_method: ``dls`` or ``qp`` backend of the batched IK.
        ik_max_iters: IK iterations per target.
        ik_restarts: IK restarts from other seeds per target (first planning only; updates
            are warm-started and never restart).
        approach_slack: how far the TCP may slide along the approach axis on the finger pads
            for arms that get the reduced task (fewer than six joints) [m].
        max_candidates_per_arm: best reachable candidates (single-gripper ε) sent to IK per arm;
            the rest are not checked (and not counted as rejected).
        max_feasible_per_arm: feasible grasps per arm kept for pairing and re-planning.
        min_contact_separation: minimum distance between a left and a right contact [m].
        top: ranked dual grasps kept in the plan.
        weight_epsilon: cost weight of the dual ε, normalised by the best ε of the plan.
        weight_task: cost weight of the task metric (largest scale of the aerial task set inside
            the dual grasp's wrench space), normalised by the best of the plan.
        weight_closeness: cost weight per radian of joint travel from ``q_current``.
        flip: also try each candidate turned half a turn about its approach axis (the two
            fingers swapped), the same grasp for a symmetric parallel gripper.
        gravity_body: gravity in the body frame [m/s²], for the task metric.
        max_acceleration: UAV acceleration bound of the aerial task wrench set [m/s²].
        reach_margin: extra distance allowed beyond the arm's sampled maximum reach [m].
        finger_clearance: gap between each open finger and its contact while approaching [m]
            (the aperture is the contact width plus twice this).
        hysteresis: cost bonus of the previous best grasp in :meth:`GraspPlan.update`, so that
            near-ties do not swap the grasp being executed at every small motion.
    """

    approach_distance: float = 0.05
    position_tol: float = 0.005
    orientation_tol: float = 0.2
    ik_method: str = "dls"
    ik_max_iters: int = 60
    ik_restarts: int = 2
    approach_slack: float = 0.01
    max_candidates_per_arm: int = 1500
    max_feasible_per_arm: int = 60
    min_contact_separation: float = 0.03
    top: int = 50
    weight_epsilon: float = 1.0
    weight_task: float = 0.5
    weight_closeness: float = 0.15
    flip: bool = True
    gravity_body: tuple[float, float, float] = (0.0, 0.0, -9.81)
    max_acceleration: float = 2.0
    reach_margin: float = 0.0
    finger_clearance: float = 0.005
    hysteresis: float = 0.05

    def __post_init__(self) -> None:
        for name in ("approach_distance", "position_tol", "orientation_tol", "min_contact_separation"):
            if getattr(self, name) < 0:
                raise ConfigError(f"PlannerConfig.{name}", "must be >= 0")
        for name in ("ik_max_iters", "max_candidates_per_arm", "max_feasible_per_arm", "top"):
            if getattr(self, name) < 1:
                raise ConfigError(f"PlannerConfig.{name}", "must be >= 1")
        if self.ik_method not in ("dls", "qp"):
            raise ConfigError("PlannerConfig.ik_method", f"expected 'dls' or 'qp', got {self.ik_method!r}")


@dataclass(frozen=True)
class ArmGrasp:
    """One arm's part of a planned grasp.

    Attributes:
        arm: arm name.
        candidate: index of the candidate in the database.
        flipped: whether the candidate is used turned half a turn about its approach axis.
        T_body_tcp: TCP pose of the grasp in the body frame.
        T_body_approach: the approaching pose (backed off along the approach axis).
        q_grasp: arm joints at the grasp ``(dof,)``.
        q_approach: arm joints at the approaching pose ``(dof,)``.
        width: contact distance of the candidate [m] (the gripper closes to it).
    """

    arm: str
    candidate: int
    flipped: bool
    T_body_tcp: Transform
    T_body_approach: Transform
    q_grasp: FloatArray
    q_approach: FloatArray
    width: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly view."""
        return {
            "arm": self.arm,
            "candidate": int(self.candidate),
            "flipped": bool(self.flipped),
            "T_body_tcp": np.round(self.T_body_tcp, 6).tolist(),
            "T_body_approach": np.round(self.T_body_approach, 6).tolist(),
            "q_grasp": np.round(self.q_grasp, 6).tolist(),
            "q_approach": np.round(self.q_approach, 6).tolist(),
            "width": float(self.width),
        }


@dataclass(frozen=True)
class PlannedGrasp:
    """A ranked grasp: one :class:`ArmGrasp` per arm and the quality of all contacts together."""

    arms: dict[str, ArmGrasp]
    force_closure: bool
    ferrari_canny: float
    task: float
    closeness: float
    cost: float

    @property
    def left(self) -> ArmGrasp:
        """The left arm's grasp (dual-arm robots)."""
        return self.arms["left"]

    @property
    def right(self) -> ArmGrasp:
        """The right arm's grasp (dual-arm robots)."""
        return self.arms["right"]

    @property
    def key(self) -> tuple[tuple[int, bool], ...]:
        """Identity of the grasp across re-plans: the candidate (and flip) of each arm."""
        return tuple((g.candidate, g.flipped) for g in self.arms.values())

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly view."""
        return {
            "arms": {name: g.to_dict() for name, g in self.arms.items()},
            "force_closure": bool(self.force_closure),
            "ferrari_canny": float(self.ferrari_canny),
            "task": float(self.task),
            "closeness": float(self.closeness),
            "cost": float(self.cost),
        }


@dataclass(frozen=True)
class ArmFeasibleSet:
    """The grasps one arm can execute at the pose it was checked for (structure of arrays)."""

    arm: str
    candidate: IntArray
    flipped: BoolArray
    q_grasp: FloatArray  # (k, dof)
    q_approach: FloatArray  # (k, dof)
    T_body_tcp: Transform  # (k, 4, 4)
    T_body_approach: Transform  # (k, 4, 4)

    def __len__(self) -> int:
        return len(self.candidate)

    def subset(self, index: Any) -> ArmFeasibleSet:
        """The entries selected by a mask or index array."""
        return ArmFeasibleSet(
            self.arm,
            self.candidate[index],
            self.flipped[index],
            self.q_grasp[index],
            self.q_approach[index],
            self.T_body_tcp[index],
            self.T_body_approach[index],
        )


@dataclass(frozen=True)
class GraspPlan:
    """Result of :func:`plan_grasps`: ranked grasps, feasible sets and rejection counts."""

    grasps: tuple[PlannedGrasp, ...]
    feasible: dict[str, ArmFeasibleSet]
    rejections: dict[str, int]
    T_body_object: Transform
    q_current: FloatArray
    seconds: float
    robot: Robot = field(repr=False)
    db: GraspDatabase = field(repr=False)
    scene: CollisionScene = field(repr=False)
    config: PlannerConfig = field(repr=False)
    candidates_checked: int = 0
    #: (ε, task) normalisers of the cost, fixed at planning time so updates stay comparable
    scales: tuple[float, float] = (1.0, 1.0)

    @property
    def best(self) -> PlannedGrasp | None:
        """The best-ranked grasp, or ``None`` for an empty plan."""
        return self.grasps[0] if self.grasps else None

    def __len__(self) -> int:
        return len(self.grasps)

    @property
    def why_empty(self) -> str | None:
        """Why an empty plan is empty (``None`` otherwise): the check that stopped the candidates
        which got furthest through the pipeline (the last reason of :data:`REASONS` with a
        non-zero count). An object inside the safe volume gives ``collision_airframe`` even when
        most candidates already failed the IK."""
        if self.grasps:
            return None
        hit = [r for r in REASONS if self.rejections.get(r, 0)]
        return hit[-1] if hit else "no candidates in the database"

    @property
    def dominant_rejection(self) -> str | None:
        """The reason that rejected the most candidates, or ``None`` if none was rejected."""
        if not any(self.rejections.values()):
            return None
        return max(self.rejections, key=lambda r: self.rejections[r])

    def update(
        self, T_body_object: Transform, q_current: Any, *, top: int | None = None, gravity_body: Any | None = None
    ) -> GraspPlan:
        """Re-check grasps of this plan for a new relative pose and re-rank them.

        With ``top=None`` the whole kept feasible set of each arm is re-checked and re-paired;
        with ``top=k`` only the ``k`` best-ranked grasps are (the fast path of the fallback
        monitor: a few milliseconds). The IK is warm-started from the stored solutions, so a small
        motion costs a few iterations per grasp. Grasps not feasible in this plan are never
        considered: when the object has moved far, call :func:`plan_grasps` again.
        ``gravity_body`` updates the gravity direction of the task metric (the UAV tilts).
        """
        t0 = time.perf_counter()
        T_body_object = check_transform(T_body_object, "T_body_object")
        q_current = self.robot.check_q(q_current, "q_current")
        config = self.config if gravity_body is None else replace(self.config, gravity_body=_gravity(gravity_body))
        rejections = dict.fromkeys(REASONS, 0)
        sources = self.feasible if top is None else _ranked_sets(self.grasps[:top], self.feasible)
        feasible: dict[str, ArmFeasibleSet] = {}
        for arm, kept in sources.items():
            T_object_tcp = _candidate_poses(self.db, kept.candidate, kept.flipped)
            feasible[arm] = _check_arm(
                self.robot, self.scene, self.db, arm, kept.candidate, kept.flipped, T_object_tcp,
                T_body_object, q_current, config, rejections, q_warm=(kept.q_grasp, kept.q_approach),
            )
        combos = None if top is None else _ranked_combos(self.grasps[:top], feasible)
        grasps, _ = _pair_and_rank(
            self.robot, self.scene, self.db, feasible, T_body_object, q_current, config, rejections,
            combos=combos, scales=self.scales, sticky=None if self.best is None else self.best.key,
        )
        return replace(
            self,
            grasps=grasps,
            feasible=feasible if top is None else self.feasible,
            rejections=rejections,
            T_body_object=T_body_object,
            q_current=q_current,
            config=config,
            seconds=time.perf_counter() - t0,
            candidates_checked=sum(len(f) for f in sources.values()),
        )

    def to_dict(self, top: int | None = None) -> dict[str, Any]:
        """JSON-friendly view (``--json`` of ``graspkit plan``)."""
        return {
            "plans": [g.to_dict() for g in self.grasps[:top]],
            "rejections": dict(self.rejections),
            "feasible": {arm: len(f) for arm, f in self.feasible.items()},
            "candidates_checked": int(self.candidates_checked),
            "why_empty": self.why_empty,
            "dominant_rejection": self.dominant_rejection,
            "seconds": float(self.seconds),
        }


def plan_grasps(
    robot: Robot,
    db: GraspDatabase,
    T_body_object: Transform,
    q_current: Any | None = None,
    config: PlannerConfig | None = None,
    *,
    scene: CollisionScene | None = None,
    arms: Sequence[str] | None = None,
    gravity_body: Any | None = None,
) -> GraspPlan:
    """Plan ranked grasps of the database's object at ``T_body_object`` for ``robot``.

    Args:
        robot: the robot (one or two arms).
        db: grasp database of the object (candidates in the object frame).
        T_body_object: object pose in the robot's body frame.
        q_current: current joints ``(nq,)`` (default ``robot.home``); IK starts here and the
            closeness term of the cost measures travel from here.
        config: planner settings.
        scene: collision scene holding the robot and the object's convex pieces; built from the
            database's mesh when omitted (pass it to reuse its caches).
        arms: arms to plan for (default all; two arms give dual grasps).
        gravity_body: gravity in the body frame [m/s²] for the task metric, e.g.
            ``R_world_bodyᵀ @ (0, 0, −9.81)`` for a tilted UAV (default ``config.gravity_body``).

    Returns:
        A :class:`GraspPlan`; an empty one carries the rejection counts instead of raising.
    """
    t0 = time.perf_counter()
    config = config or PlannerConfig()
    T_body_object = check_transform(T_body_object, "T_body_object")
    q_current = robot.home.copy() if q_current is None else robot.check_q(q_current, "q_current")
    _check_database(db)
    if gravity_body is not None:
        config = replace(config, gravity_body=_gravity(gravity_body))
    arms = tuple(robot.arm_names if arms is None else arms)
    for arm in arms:
        robot.arm(arm)
    if scene is None:
        scene = scene_for(robot, db)
    rejections = dict.fromkeys(REASONS, 0)

    order = _candidate_order(db)
    feasible: dict[str, ArmFeasibleSet] = {}
    checked = 0
    for arm in arms:
        index = np.repeat(order, 2) if config.flip else order
        flipped = np.tile([False, True], len(order)) if config.flip else np.zeros(len(order), bool)
        T_object_tcp = _candidate_poses(db, index, flipped)
        checked += len(index)
        kept = _check_arm(
            robot, scene, db, arm, index, flipped, T_object_tcp, T_body_object, q_current, config, rejections,
            limit=config.max_candidates_per_arm,
        )
        feasible[arm] = kept.subset(slice(0, config.max_feasible_per_arm))
    grasps, scales = _pair_and_rank(robot, scene, db, feasible, T_body_object, q_current, config, rejections)
    return GraspPlan(
        grasps=grasps,
        feasible=feasible,
        rejections=rejections,
        T_body_object=T_body_object,
        q_current=q_current,
        seconds=time.perf_counter() - t0,
        robot=robot,
        db=db,
        scene=scene,
        config=config,
        candidates_checked=checked,
        scales=scales,
    )


def scene_for(robot: Robot, db: GraspDatabase) -> CollisionScene:
    """A collision scene with the robot and the database's object (its convex decomposition)."""
    return CollisionScene(robot, db.mesh())


# --- per-arm feasibility ------------------------------------------------------------------------
_DB_KEYS = ("center_of_mass", "rho", "mass")


def _check_database(db: GraspDatabase) -> None:
    """The planner needs the object's centre of mass, ρ and mass from the database metadata."""
    missing = [k for k in _DB_KEYS if k not in db.meta]
    if missing:
        raise CorruptDatabase(
            getattr(db, "path", None) or "<database>",
            f"metadata lacks {', '.join(missing)} (needed for the dual-grasp quality); rebuild it",
        )


def _gravity(g: Any) -> tuple[float, float, float]:
    v = np.asarray(g, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ConfigError("gravity_body", f"expected a finite 3-vector [m/s²], got {v}")
    return (float(v[0]), float(v[1]), float(v[2]))




def _candidate_order(db: GraspDatabase) -> IntArray:
    """Candidates by decreasing single-gripper ε (force-closure first), ties by index."""
    q = db.quality
    key = np.where(q.force_closure, q.ferrari_canny, -1.0)
    return np.lexsort((np.arange(len(key)), -key)).astype(np.int64)


def _candidate_poses(db: GraspDatabase, index: IntArray, flipped: BoolArray) -> Transform:
    T = np.asarray(db.candidates.T_object_tcp)[index]
    return np.where(flipped[:, None, None], T @ _FLIP, T)


def _check_arm(
    robot: Robot,
    scene: CollisionScene,
    db: GraspDatabase,
    arm: str,
    index: IntArray,
    flipped: BoolArray,
    T_object_tcp: Transform,
    T_body_object: Transform,
    q_current: FloatArray,
    config: PlannerConfig,
    rejections: dict[str, int],
    q_warm: tuple[FloatArray, FloatArray] | None = None,
    limit: int | None = None,
) -> ArmFeasibleSet:
    """Reach prefilter, IK of grasp and approach, collision checks; counts the rejections."""
    T_body_tcp = T_body_object @ T_object_tcp
    back = make_transform(translation=[0.0, 0.0, -config.approach_distance])
    T_body_approach = T_body_tcp @ back

    base = robot.frame_pose(robot.arm(arm).base_frame, q_current)[:3, 3]
    reach = arm_reach(robot, arm) + config.reach_margin
    ok = np.linalg.norm(T_body_tcp[:, :3, 3] - base, axis=1) <= reach
    rejections["out_of_reach"] += int(np.count_nonzero(~ok))
    if limit is not None:
        # the IK budget goes to the stablest reachable candidates (input order is by ε)
        ok[np.flatnonzero(ok)[limit:]] = False

    n = len(index)
    dof = robot.arms[arm].dof
    q_grasp = np.zeros((n, dof))
    q_approach = np.zeros((n, dof))
    idx = np.flatnonzero(ok)
    if len(idx):
        warm_g = None if q_warm is None else q_warm[0][idx]
        qg, conv = _solve(robot, arm, T_body_tcp[idx], q_current, warm_g, config)
        q_grasp[idx] = qg
        rejections["ik_grasp"] += int(np.count_nonzero(~conv))
        ok[idx[~conv]] = False
        idx = idx[conv]
    if len(idx):
        # the reduced task of a 4-DoF arm leaves the approach axis (and a slide along it) free:
        # back off along the axis the TCP really has at the grasp
        Q = np.repeat(q_current[None, :], len(idx), axis=0)
        Q[:, robot.arm_q_indices(arm)] = q_grasp[idx]
        T_body_tcp[idx] = robot.tcp_poses(arm, Q)
        T_body_approach[idx] = T_body_tcp[idx] @ back
        warm_a = q_grasp[idx] if q_warm is None else q_warm[1][idx]
        qa, conv = _solve(robot, arm, T_body_approach[idx], q_current, warm_a, config, approach=True)
        q_approach[idx] = qa
        rejections["ik_approach"] += int(np.count_nonzero(~conv))
        ok[idx[~conv]] = False
        idx = idx[conv]
    if len(idx):
        aperture = np.asarray(db.candidates.width)[index[idx]] + 2.0 * config.finger_clearance
        reason = _collision_reasons(
            robot, scene, arm, q_current, q_grasp[idx], q_approach[idx], aperture, T_body_object
        )
        for name in ("collision_object", "collision_airframe"):
            rejections[name] += int(np.count_nonzero(reason == name))
        ok[idx[reason != ""]] = False

    keep = np.flatnonzero(ok)
    if len(keep):
        # both turns of a candidate may be feasible: one grasp, keep the first (unturned) one
        _, first = np.unique(index[keep], return_index=True)
        keep = keep[np.sort(first)]
        # several rolls of one pair often end at the same joints (a 4-DoF arm ignores the roll):
        # keep the first, i.e. the stablest, of each distinct solution
        _, first = np.unique(np.round(q_grasp[keep], 2), axis=0, return_index=True)
        keep = keep[np.sort(first)]
    # keep the input order (best single-gripper ε first) so truncation keeps the stablest grasps
    return ArmFeasibleSet(
        arm=arm,
        candidate=index[keep],
        flipped=flipped[keep],
        q_grasp=q_grasp[keep],
        q_approach=q_approach[keep],
        T_body_tcp=T_body_tcp[keep],
        T_body_approach=T_body_approach[keep],
    )


_REACH_CACHE: weakref.WeakKeyDictionary[Robot, dict[str, float]] = weakref.WeakKeyDictionary()


def arm_reach(robot: Robot, arm: str, samples: int = 4000) -> float:
    """Largest TCP distance from the arm's base frame over random configurations [m] (cached).

    Sampling underestimates the true maximum slightly; the full extension is among the samples'
    neighbourhood for the arms here, and ``PlannerConfig.reach_margin`` covers the rest.
    """
    cached = _REACH_CACHE.setdefault(robot, {})
    if arm not in cached:
        Q = robot.random_configurations(samples, rng=0)
        Q[0] = robot.home
        Q[1, robot.arm_q_indices(arm)] = 0.0
        tcp = robot.tcp_poses(arm, Q)[:, :3, 3]
        base = robot.frame_poses(robot.arm(arm).base_frame, Q)[:, :3, 3]
        cached[arm] = float(np.max(np.linalg.norm(tcp - base, axis=1))) * 1.01
    return cached[arm]


def _solve(
    robot: Robot,
    arm: str,
    T_targets: Transform,
    q_current: FloatArray,
    q_arm_warm: FloatArray | None,
    config: PlannerConfig,
    approach: bool = False,
) -> tuple[FloatArray, BoolArray]:
    """Batched IK for one arm: ``(q_arm (n, dof), converged (n,))``.

    Arms with fewer than six joints get the reduced task (position plus the closing axis, the
    TCP free to slide by ``approach_slack`` along the approach axis on the finger pads). Their
    approaching pose cannot keep the grasp's closing axis (backing off along the forearm turns
    the forearm), so it is a position target, warm-started from the grasp so the wrist roll is
    kept: the gripper aligns while it closes in.
    """
    dof = robot.arms[arm].dof
    if dof >= 6:
        template = IKTask(T_body_target=np.eye(4), mode="pose")
    elif approach:
        template = IKTask(T_body_target=np.eye(4), mode="position")
    else:
        template = IKTask(
            T_body_target=np.eye(4), mode="position_axis", axis="closing", approach_slack=config.approach_slack
        )
    if q_arm_warm is None:
        q0: FloatArray = q_current
    else:
        q0 = np.repeat(q_current[None, :], len(T_targets), axis=0)
        q0[:, robot.arm_q_indices(arm)] = q_arm_warm
    result = solve_ik_batch(
        robot,
        arm,
        T_targets,
        q0,
        method=config.ik_method,
        tol=(config.position_tol, config.orientation_tol),
        max_iters=config.ik_max_iters,
        task=template,
        restarts=config.ik_restarts if q_arm_warm is None else 0,
    )
    q_arm = np.asarray(result.q)[:, robot.arm_q_indices(arm)]
    return q_arm, np.asarray(result.converged, dtype=bool)


def _collision_reasons(
    robot: Robot,
    scene: CollisionScene,
    arm: str,
    q_current: FloatArray,
    q_grasp: FloatArray,
    q_approach: FloatArray,
    aperture: FloatArray,
    T_body_object: Transform,
) -> np.ndarray:
    """Per grasp: ``""`` when collision free, else the first failing check's reason.

    Both the approaching pose and the grasp are checked with the fingers open to the grasp's
    aperture (contact width plus clearance): open fingers must clear the object, so the whole
    gripper is checked, the finger pads included.
    """
    n = len(q_grasp)
    reason = np.full(n, "", dtype=object)
    if n == 0:
        return reason
    # rows 0..n-1: the approaching poses, n..2n-1: the grasps, all in one batched query
    Q = np.repeat(np.asarray(q_current, dtype=float)[None, :], 2 * n, axis=0)
    fingers = robot.finger_q_indices(arm)
    if len(fingers):  # robot.set_aperture for every row at once
        opening = np.clip(np.asarray(aperture, dtype=float)[:, None] / len(fingers), robot.lower[fingers],
                          robot.upper[fingers])
        Q[:, fingers] = np.concatenate([opening, opening])
    idx = robot.arm_q_indices(arm)
    Q[:n, idx] = q_approach
    Q[n:, idx] = q_grasp
    arms = (arm,)
    hit = scene.in_collision_batch(Q, T_body_object, groups=("airframe", "object"), arms=arms)
    # the approaching pose is checked first: its hit is the reason when both collide
    bad = np.flatnonzero(hit[:n] | hit[n:])
    if len(bad):
        rows = np.where(hit[bad], bad, bad + n)
        # which group collided is only asked for the (rarer) hits
        airframe = scene.in_collision_batch(Q[rows], T_body_object, groups=("airframe",), arms=arms)
        reason[bad] = np.where(airframe, "collision_airframe", "collision_object")
    return reason


def _ranked_sets(grasps: Sequence[PlannedGrasp], feasible: dict[str, ArmFeasibleSet]) -> dict[str, ArmFeasibleSet]:
    """Per arm, the distinct arm grasps of ``grasps`` as feasible sets (in rank order)."""
    out = {}
    for arm, full in feasible.items():
        seen: dict[tuple[int, bool], ArmGrasp] = {}
        for g in grasps:
            seen.setdefault((g.arms[arm].candidate, g.arms[arm].flipped), g.arms[arm])
        items = list(seen.values())
        dof = full.q_grasp.shape[1]
        out[arm] = ArmFeasibleSet(
            arm=arm,
            candidate=np.array([g.candidate for g in items], dtype=np.int64),
            flipped=np.array([g.flipped for g in items], dtype=bool),
            q_grasp=np.array([g.q_grasp for g in items]).reshape(-1, dof),
            q_approach=np.array([g.q_approach for g in items]).reshape(-1, dof),
            T_body_tcp=np.array([g.T_body_tcp for g in items]).reshape(-1, 4, 4),
            T_body_approach=np.array([g.T_body_approach for g in items]).reshape(-1, 4, 4),
        )
    return out


def _ranked_combos(grasps: Sequence[PlannedGrasp], feasible: dict[str, ArmFeasibleSet]) -> list[IntArray]:
    """Indices into the re-checked feasible sets of the ranked grasps whose arms all survived."""
    where = {
        arm: {(int(c), bool(f)): i for i, (c, f) in enumerate(zip(s.candidate, s.flipped))}
        for arm, s in feasible.items()
    }
    rows = []
    for g in grasps:
        idx = [where[arm].get((g.arms[arm].candidate, g.arms[arm].flipped)) for arm in feasible]
        if all(i is not None for i in idx):
            rows.append(idx)
    table = np.array(rows, dtype=np.int64).reshape(-1, len(feasible))
    return [table[:, k] for k in range(len(feasible))]


# --- pairing and ranking ------------------------------------------------------------------------


def _pair_and_rank(
    robot: Robot,
    scene: CollisionScene,
    db: GraspDatabase,
    feasible: dict[str, ArmFeasibleSet],
    T_body_object: Transform,
    q_current: FloatArray,
    config: PlannerConfig,
    rejections: dict[str, int],
    combos: list[IntArray] | None = None,
    scales: tuple[float, float] | None = None,
    sticky: tuple[tuple[int, bool], ...] | None = None,
) -> tuple[tuple[PlannedGrasp, ...], tuple[float, float]]:
    """Pair the arms' feasible grasps (all combinations, or the given ``combos``), score, rank.

    ``scales`` are the (ε, task) normalisers (default: the best values found here); ``sticky`` is
    the key of a grasp whose cost gets ``config.hysteresis`` off. Returns the ranked grasps and
    the scales used.
    """
    arms = list(feasible)
    no_scales = scales if scales is not None else (0.0, 0.0)
    if any(len(f) == 0 for f in feasible.values()):
        return (), no_scales
    points = np.asarray(db.candidates.points)
    normals = np.asarray(db.candidates.normals)
    if combos is not None:
        sets = [feasible[a] for a in arms]
        combo = combos
    elif len(arms) == 1:
        sets = [feasible[arms[0]]]
        combo = [np.arange(len(sets[0]))]
    else:
        a, b = feasible[arms[0]], feasible[arms[1]]
        ia = np.repeat(np.arange(len(a)), len(b))
        ib = np.tile(np.arange(len(b)), len(a))
        pa, pb = points[a.candidate[ia]], points[b.candidate[ib]]
        separation = np.min(np.linalg.norm(pa[:, :, None, :] - pb[:, None, :, :], axis=-1), axis=(1, 2))
        distinct = separation >= config.min_contact_separation
        ia, ib = ia[distinct], ib[distinct]
        sets = [a, b]
        combo = [ia, ib]
    if len(combo[0]) == 0:
        return (), no_scales

    P = np.concatenate([points[s.candidate[c]] for s, c in zip(sets, combo)], axis=1)
    N = -np.concatenate([normals[s.candidate[c]] for s, c in zip(sets, combo)], axis=1)
    quality = _score(db, P, N, T_body_object, config)
    fc = np.asarray(quality.force_closure)
    rejections["no_force_closure"] += int(np.count_nonzero(~fc))
    eps = np.asarray(quality.ferrari_canny)
    task = np.asarray(quality.task)

    travel = np.zeros(len(combo[0]))
    for s, c in zip(sets, combo):
        travel += np.linalg.norm(s.q_grasp[c] - q_current[robot.arm_q_indices(s.arm)], axis=1)
    if scales is None:
        scales = (
            max(float(eps[fc].max()) if np.any(fc) else 0.0, 1e-12),
            max(float(task[fc].max()) if np.any(fc) else 0.0, 1e-12),
        )
    eps_ref, task_ref = scales
    cost = (
        -config.weight_epsilon * eps / eps_ref
        - config.weight_task * task / task_ref
        + config.weight_closeness * travel
    )
    if sticky is not None:
        keys = np.array(
            [tuple((int(s.candidate[c[k]]), bool(s.flipped[c[k]])) for s, c in zip(sets, combo)) == sticky
             for k in range(len(cost))],
            dtype=bool,
        )
        cost = cost - config.hysteresis * keys
    order = np.flatnonzero(fc)[np.argsort(cost[fc], kind="stable")]

    grasps: list[PlannedGrasp] = []
    for k in order:
        choice = {s.arm: _arm_grasp(db, s, int(c[k])) for s, c in zip(sets, combo)}
        if len(sets) == 2 and _arms_collide(robot, scene, choice, q_current, T_body_object, config.finger_clearance):
            rejections["collision_arms"] += 1
            continue
        grasps.append(
            PlannedGrasp(
                arms=choice,
                force_closure=True,
                ferrari_canny=float(eps[k]),
                task=float(task[k]),
                closeness=float(travel[k]),
                cost=float(cost[k]),
            )
        )
        if len(grasps) >= config.top:
            break
    return tuple(grasps), scales


def _score(db: GraspDatabase, P: FloatArray, N: FloatArray, T_body_object: Transform, config: PlannerConfig) -> Any:
    meta = db.meta
    center = np.asarray(meta["center_of_mass"], dtype=float)
    rho = float(meta["rho"])
    g_object = invert(T_body_object)[:3, :3] @ np.asarray(config.gravity_body, dtype=float)
    task = aerial_task_wrenches(
        float(meta["mass"]), center, rho, gravity=g_object, max_acceleration=config.max_acceleration
    )
    qconf = db.quality_config
    dual = QualityConfig(mu=qconf.mu, edges=qconf.edges, soft_mu=qconf.soft_mu)
    return evaluate_grasps(P, N, center, rho, dual, task=task, metrics=("force_closure", "ferrari_canny", "task"))


def _arm_grasp(db: GraspDatabase, s: ArmFeasibleSet, k: int) -> ArmGrasp:
    return ArmGrasp(
        arm=s.arm,
        candidate=int(s.candidate[k]),
        flipped=bool(s.flipped[k]),
        T_body_tcp=s.T_body_tcp[k],
        T_body_approach=s.T_body_approach[k],
        q_grasp=s.q_grasp[k],
        q_approach=s.q_approach[k],
        width=float(np.asarray(db.candidates.width)[s.candidate[k]]),
    )


def _arms_collide(
    robot: Robot,
    scene: CollisionScene,
    choice: dict[str, ArmGrasp],
    q_current: FloatArray,
    T_body_object: Transform,
    clearance: float,
) -> bool:
    """Whether the arms (each other, or themselves) collide at the approach or the grasp."""
    Q = np.repeat(np.asarray(q_current, dtype=float)[None, :], 2, axis=0)  # approach, grasp
    for arm, g in choice.items():
        idx = robot.arm_q_indices(arm)
        Q[0, idx] = g.q_approach
        Q[1, idx] = g.q_grasp
        fingers = robot.finger_q_indices(arm)
        if len(fingers):
            Q[:, fingers] = robot.set_aperture(Q[0], arm, g.width + 2.0 * clearance)[fingers]
    # both phases in one batched query (one broad-phase call)
    return bool(scene.in_collision_batch(Q, T_body_object, groups=("arms",)).any())


__all__ = [
    "REASONS",
    "ArmFeasibleSet",
    "ArmGrasp",
    "GraspPlan",
    "PlannedGrasp",
    "PlannerConfig",
    "arm_reach",
    "plan_grasps",
    "scene_for",
]
