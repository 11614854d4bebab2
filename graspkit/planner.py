"""Grasp planner: per-arm feasibility, dual-arm pairing and ranking (paper §4.1–4.2).

For the current object pose relative to the robot body, each arm filters the database's grasp
candidates it can reach without collision (reach prefilter → batched IK for the grasp and the
approaching pose → collision checks), the feasible grasps of the two arms are paired into dual
grasps with distinct contacts, each pair is scored on the four contacts together, and the pairs
are ranked by a cost that combines stability and closeness to the current joints.

Arms with six or more joints reach each candidate's full TCP pose. An arm with fewer (the 4-DoF
arm: base yaw, two pitches, a wrist roll about the tool axis) reaches a *position* and, from
there, only the closing directions its remaining joints allow: as the authors' own IK did
(position only, the closing direction the arm gives), it is planned to the candidate's midpoint
with the closing axis as near the contact line as the arm allows, and the grasp is scored by the
contacts the fingers then actually make (:func:`graspkit.candidates.finger_contacts`): it holds
when both fall inside their friction cones. What the object rests on (:mod:`graspkit.support`)
is part of the collision scene: fingers, palm and arm must stay out of it at the approach and the
grasp.

Every rejected candidate carries a reason (:data:`REASONS`), so an empty plan says why.
:meth:`GraspPlan.update` re-checks the kept feasible set for a new relative pose, warm-starting
the IK from the stored solutions; it is what the servo's fallback monitor calls.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from graspkit.candidates import best_closing_direction, hold_probability
from graspkit.candidates import cone_margin as friction_margin
from graspkit.capability import ApproachBins, CapabilityMap, build_capability_map, chain_key
from graspkit.collision import CollisionScene
from graspkit.database import GraspDatabase
from graspkit.errors import ConfigError, CorruptDatabase
from graspkit.ik import IKTask, solve_ik_batch
from graspkit.quality import QualityConfig, aerial_task_wrenches, evaluate_grasps
from graspkit.robot import Robot
from graspkit.support import Support, make_support
from graspkit.transforms import axis_angle_to_matrix, check_transform, invert, make_transform
from graspkit.typed import BoolArray, FloatArray, IntArray, Transform

#: Why a candidate (or a pair) was rejected, in the order the checks run.
REASONS = (
    "out_of_reach",
    "ik_grasp",
    "friction_cone",
    "ik_approach",
    "collision_support",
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
            (the aperture is the contact width plus twice this); ``None`` takes the gripper's
            own ``clearance`` from the database.
        hysteresis: cost bonus of the previous best grasp in :meth:`GraspPlan.update`, so that
            near-ties do not swap the grasp being executed at every small motion.
        cone_margin: for an arm that reaches only a closing direction, how far inside their
            friction cones [rad] the contacts of a newly planned grasp must lie, so that the
            small motions of the UAV and the estimate do not push them out at once; the
            re-check of :meth:`GraspPlan.update` only asks that they stay inside.
        room_margin: likewise, how far the palm of a newly planned reduced-arm grasp must stay
            from the object beyond not touching it [m] (a pose a millimetre clear is lost at the
            first re-check); the fingers keep the gripper's clearance; re-checks ask for clear.
        support_clearance: how far the arm and the open gripper of a newly planned grasp must stay
            from what the object rests on, at the grasp and at its approaching pose [m] (else
            ``collision_support``). The servo starts closing once the TCP is within its
            ``grasp_tolerance`` (6 mm) of the grasp and tracks it to about that under a hover
            oscillation: a palm planned 2 mm above the ground went 3-5 mm into it in the
            crawler's episodes. Re-checks (:meth:`GraspPlan.update`) ask only for clear.
        pose_uncertainty: ``(position [m], angle [rad])`` standard deviations of where the arm
            really closes relative to the planned grasp: per axis of the TCP, and about its x
            and y axes (the closing and finger axes; the roll about the approach is servoed
            exactly). The cost weighs each grasp's quality by the fraction of such executions at
            which its fingers still hold (``PlannedGrasp.hold_probability``). The default is what
            the servo reaches on the paper's crawler under a 2 cm / 1 Hz hover with 5 mm estimate
            noise (``benchmarks/execution_error.py``: 1.6 mm and 2.9 degrees); ``(0, 0)`` turns
            the weighting off.
        robust_samples: perturbed executions per grasp for ``hold_probability`` (the same
            seeded draws for every grasp).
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
    finger_clearance: float | None = None
    hysteresis: float = 0.05
    cone_margin: float = 0.05
    room_margin: float = 0.0
    support_clearance: float = 0.006
    pose_uncertainty: tuple[float, float] = (0.0016, 0.05)
    robust_samples: int = 32

    def __post_init__(self) -> None:
        for name in ("approach_distance", "position_tol", "orientation_tol", "min_contact_separation", "cone_margin",
                     "room_margin", "support_clearance"):
            if getattr(self, name) < 0:
                raise ConfigError(f"PlannerConfig.{name}", "must be >= 0")
        sigma = tuple(float(v) for v in self.pose_uncertainty)
        if len(sigma) != 2 or not all(np.isfinite(v) and v >= 0 for v in sigma):
            raise ConfigError("PlannerConfig.pose_uncertainty",
                              f"expected (position [m], angle [rad]) >= 0, got {self.pose_uncertainty}")
        object.__setattr__(self, "pose_uncertainty", sigma)
        for name in ("ik_max_iters", "max_candidates_per_arm", "max_feasible_per_arm", "top", "robust_samples"):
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
        width: distance between the contacts along the closing axis [m] (the gripper closes
            to it).
        contacts: (2, 3) where finger a (-y) and finger b (+y) touch the object, object frame
            [m]: the candidate's pair for a full-pose arm, the contacts its fingers actually
            make for an arm that reaches only a closing direction.
        contact_normals: (2, 3) outward unit surface normals at the contacts.
        aperture: opening of the fingers while approaching [m].
        axis_margin: how far the closing axis may turn before a contact leaves its friction
            cone [rad] (``atan(mu)`` minus the larger contact's angle to the axis).
        robustness: fraction of executions under ``PlannerConfig.pose_uncertainty`` at which
            this arm's fingers still hold (1 when the uncertainty is zero).
    """

    arm: str
    candidate: int
    flipped: bool
    T_body_tcp: Transform
    T_body_approach: Transform
    q_grasp: FloatArray
    q_approach: FloatArray
    width: float
    contacts: FloatArray = field(default_factory=lambda: np.full((2, 3), np.nan), repr=False)
    contact_normals: FloatArray = field(default_factory=lambda: np.full((2, 3), np.nan), repr=False)
    aperture: float = float("nan")
    axis_margin: float = float("nan")
    robustness: float = 1.0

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
            "aperture": float(self.aperture),
            "axis_margin": float(self.axis_margin),
            "robustness": float(self.robustness),
            "contacts": np.round(self.contacts, 6).tolist(),
        }


@dataclass(frozen=True)
class PlannedGrasp:
    """A ranked grasp: one :class:`ArmGrasp` per arm and the quality of all contacts together.

    ``hold_probability`` is the product of the arms' ``robustness``: the cost is
    ``−hold_probability · (w_ε ε/ε_best + w_task task/task_best) + w_closeness · travel``, the
    expected quality of executing it (a grasp that does not hold has none).
    """

    arms: dict[str, ArmGrasp]
    force_closure: bool
    ferrari_canny: float
    task: float
    closeness: float
    cost: float
    hold_probability: float = 1.0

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
            "hold_probability": float(self.hold_probability),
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
    contacts: FloatArray  # (k, 2, 3) object frame, finger a then finger b
    contact_normals: FloatArray  # (k, 2, 3) outward
    width: FloatArray  # (k,) contact distance along the closing axis
    aperture: FloatArray  # (k,) finger opening while approaching
    margin: FloatArray  # (k,) friction-cone margin of the closing axis [rad]
    robustness: FloatArray  # (k,) hold fraction under the planner's pose uncertainty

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
            self.contacts[index],
            self.contact_normals[index],
            self.width[index],
            self.aperture[index],
            self.margin[index],
            self.robustness[index],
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

    def why_message(self) -> str:
        """Why the plan is empty, in the user's terms, with what would help ("" when it is not)."""
        if self.grasps:
            return ""
        stats = self.db.meta.get("candidate_stats") or {}
        gripper = self.db.meta.get("gripper") or {}
        if not len(self.db.candidates.width):
            if stats.get("pairs_fit", 1) == 0:
                narrow = float(np.min(np.asarray(self.db.pairs.width))) if len(self.db.pairs) else float("nan")
                return (f"no candidate fits the gripper: the narrowest feature is {narrow:.3f} m, the aperture "
                        f"{float(gripper.get('max_aperture', float('nan'))):.3f} m")
            return "the database has no collision-free candidate (no feature a finger plus its clearance fits around)"
        reason = self.dominant_rejection or self.why_empty or ""
        placed = getattr(self.scene, "support", None)
        support = "none" if placed is None else str(placed.spec)
        texts = {
            "out_of_reach": self._reach_hint(),
            "ik_grasp": "the arms cannot reach the grasp positions (inverse kinematics): the object is at the "
                        "edge of their workspace; graspkit hover finds a better pose",
            "friction_cone": "at the grasp positions it reaches, the arm's closing direction puts a contact outside "
                             "its friction cone (a 4-DoF arm cannot choose its closing direction); graspkit hover "
                             "finds a pose where it can",
            "ik_approach": "the approaching poses are out of reach: the object is at the edge of the workspace",
            "collision_support": f"most candidates approach from below the object or enter what it rests on "
                                 f"(support: {support})",
            "collision_object": "the arms or open fingers would hit the object on the way to the grasps",
            "collision_airframe": "the arms would hit the airframe or enter its safe volume: the object is too "
                                  "close to the UAV; hover higher (graspkit hover)",
            "collision_arms": "the two arms' grasps would make them collide with each other",
            "no_force_closure": "no pair of the arms' grasps holds the object together (no force closure)",
        }
        return texts.get(reason, f"mostly {reason}")

    def _reach_hint(self) -> str:
        """How far and which way the object is beyond the arms' reach."""
        T_tcp = self.T_body_object @ np.asarray(self.db.candidates.T_object_tcp)
        gaps = []
        for arm in self.robot.arm_names:
            base = self.robot.frame_pose(self.robot.arm(arm).base_frame, self.q_current)[:3, 3]
            d = T_tcp[:, :3, 3] - base
            excess = np.linalg.norm(d, axis=1) - arm_reach(self.robot, arm)
            k = int(np.argmin(excess))
            gaps.append((excess[k], d[k] / np.linalg.norm(d[k])))
        excess, direction = max(gaps, key=lambda g: g[0])
        if excess <= 0:
            return "most candidates are out of the arms' reach; graspkit hover finds a pose in reach of both"
        axis = int(np.argmax(np.abs(direction)))
        # the UAV moves toward the object: one below it asks to hover lower
        word = {(2, -1): "lower", (2, 1): "higher", (0, 1): "forward", (0, -1): "back", (1, 1): "left",
                (1, -1): "right"}[(axis, int(np.sign(direction[axis])))]
        return f"object out of reach: hover {excess:.2f} m {word} (or use graspkit hover)"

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
                T_body_object, q_current, config, rejections,
                q_warm=(kept.q_grasp, kept.q_approach, invert(self.T_body_object) @ kept.T_body_tcp),
                robustness=kept.robustness,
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
            "why": self.why_message(),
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
    support: str | Support | None = "ground",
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
        support: what the object rests on: ``ground`` (default), ``pipe:R``, ``none``, a file or a
            :class:`~graspkit.support.Support`; placed under the object along gravity
            (:func:`graspkit.support.make_support`). Ignored when ``scene`` is given: the scene's
            own support is used.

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
        g_object = invert(T_body_object)[:3, :3] @ np.asarray(config.gravity_body, dtype=float)
        scene = scene_for(robot, db, make_support(support, db.mesh(), g_object))
    return _plan(robot, db, T_body_object, q_current, config, scene, arms, t0)


def _plan(robot: Robot, db: GraspDatabase, T_body_object: Transform, q_current: FloatArray, config: PlannerConfig,
          scene: CollisionScene, arms: Sequence[str], t0: float, only: dict[str, IntArray] | None = None) -> GraspPlan:
    """:func:`plan_grasps` on checked arguments; ``only`` restricts each arm to some candidates
    (the hover search's check of the grasps its screening predicts), keeping the planner's order."""
    rejections = dict.fromkeys(REASONS, 0)

    order = _candidate_order(db)
    feasible: dict[str, ArmFeasibleSet] = {}
    checked = 0
    for arm in arms:
        if robot.arms[arm].dof < 6:
            # a reduced arm picks its own approach and closing direction at a pair's midpoint:
            # one candidate per contact pair (the stablest), never flipped
            _, first = np.unique(np.asarray(db.candidates.pair_index)[order], return_index=True)
            arm_order = order[np.sort(first)]
            index, flipped = arm_order, np.zeros(len(arm_order), bool)
        elif config.flip:
            index, flipped = np.repeat(order, 2), np.tile([False, True], len(order))
        else:
            index, flipped = order, np.zeros(len(order), bool)
        if only is not None:
            keep = np.isin(index, only[arm])
            index, flipped = index[keep], flipped[keep]
        T_object_tcp = _candidate_poses(db, index, flipped)
        checked += len(index)
        kept = _check_arm(
            robot, scene, db, arm, index, flipped, T_object_tcp, T_body_object, q_current, config, rejections,
            limit=config.max_candidates_per_arm, cone_margin=config.cone_margin,
            support_clearance=config.support_clearance,
        )
        feasible[arm] = _with_robustness(robot, db, kept.subset(slice(0, config.max_feasible_per_arm)),
                                         T_body_object, config)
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


def scene_for(robot: Robot, db: GraspDatabase, support: Support | None = None) -> CollisionScene:
    """A collision scene with the robot, the database's object (its convex decomposition) and
    what it rests on (``support``, object frame)."""
    return CollisionScene(robot, db.mesh(), support=support)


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


def _clearance(db: GraspDatabase, config: PlannerConfig) -> float:
    """The finger clearance of this plan: the config's, else the database gripper's own."""
    if config.finger_clearance is not None:
        return float(config.finger_clearance)
    return float((db.meta.get("gripper") or {}).get("clearance", 0.005))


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
    q_warm: tuple[FloatArray, ...] | None = None,
    limit: int | None = None,
    cone_margin: float = 0.0,
    support_clearance: float = 0.0,
    robustness: FloatArray | None = None,
) -> ArmFeasibleSet:
    """Reach prefilter, IK of grasp (and, for a reduced arm, the contacts its fingers make and
    their friction-cone margin, at least ``cone_margin``), IK of the approach, collision checks
    (the support kept ``support_clearance`` away); counts the rejections. ``robustness`` (aligned
    with ``index``) is carried to the kept grasps (default ones: see :func:`_with_robustness`)."""
    T_body_tcp = T_body_object @ T_object_tcp
    back = make_transform(translation=[0.0, 0.0, -config.approach_distance])
    T_body_approach = T_body_tcp @ back
    reduced = robot.arms[arm].dof < 6
    clearance = _clearance(db, config)
    n = len(index)
    width = np.asarray(db.candidates.width)[index].astype(float)
    aperture = width + 2.0 * clearance
    contacts = np.asarray(db.candidates.points)[index].copy()
    normals = np.asarray(db.candidates.normals)[index].copy()
    # a flipped candidate is turned half a turn about z: its finger a sits on the pair's point 1
    contacts[flipped] = contacts[flipped][:, ::-1]
    normals[flipped] = normals[flipped][:, ::-1]
    line = contacts[:, 1] - contacts[:, 0]
    margin = friction_margin(normals, line / np.linalg.norm(line, axis=1, keepdims=True),
                          float(db.quality_config.mu))

    base = robot.frame_pose(robot.arm(arm).base_frame, q_current)[:3, 3]
    reach = arm_reach(robot, arm) + config.reach_margin
    ok = np.linalg.norm(T_body_tcp[:, :3, 3] - base, axis=1) <= reach
    rejections["out_of_reach"] += int(np.count_nonzero(~ok))
    if limit is not None:
        # the IK budget goes to the stablest reachable candidates (input order is by ε)
        ok[np.flatnonzero(ok)[limit:]] = False

    dof = robot.arms[arm].dof
    q_grasp = np.zeros((n, dof))
    q_approach = np.zeros((n, dof))
    idx = np.flatnonzero(ok)
    if len(idx) and not reduced:
        warm_g = None if q_warm is None else q_warm[0][idx]
        qg, conv = _solve(robot, arm, T_body_tcp[idx], q_current, warm_g, config)
        q_grasp[idx] = qg
        rejections["ik_grasp"] += int(np.count_nonzero(~conv))
        ok[idx[~conv]] = False
        idx = idx[conv]
        # the pose the arm really reaches (within the IK tolerance) is the one executed
        Q = np.repeat(q_current[None, :], len(idx), axis=0)
        Q[:, robot.arm_q_indices(arm)] = q_grasp[idx]
        T_body_tcp[idx] = robot.tcp_poses(arm, Q)
    if len(idx) and reduced:
        # the arm reaches the midpoint (each of its IK branches), closes along the contact line as
        # far as its approach allows; the grasp is what its fingers then touch, and it holds when
        # both contacts fall inside their friction cones
        reached, holds = _reduced_grasps(robot, db, arm, idx, q_current, q_warm, config, q_grasp, T_body_tcp,
                                         T_body_object, contacts, normals, width, aperture, margin, clearance)
        holds &= margin[idx] >= cone_margin
        rejections["ik_grasp"] += int(np.count_nonzero(~reached))
        rejections["friction_cone"] += int(np.count_nonzero(reached & ~holds))
        ok[idx[~holds]] = False
        idx = idx[holds]
    T_body_approach[idx] = T_body_tcp[idx] @ back
    if len(idx):
        warm_a = q_grasp[idx] if q_warm is None else q_warm[1][idx]
        qa, conv = _solve(robot, arm, T_body_approach[idx], q_current, warm_a, config, approach=True)
        q_approach[idx] = qa
        rejections["ik_approach"] += int(np.count_nonzero(~conv))
        ok[idx[~conv]] = False
        idx = idx[conv]
    if len(idx):
        reason = _collision_reasons(
            robot, scene, arm, q_current, q_grasp[idx], q_approach[idx], aperture[idx], T_body_object
        )
        placed = getattr(scene, "support", None)
        if support_clearance > 0 and placed is not None:
            # the hand's room above the support: the gripper's box model (as the hover screening
            # judges it) at the reached grasp and its approaching pose
            T_object = invert(T_body_object)[None]
            gripper = _arm_gripper(robot, arm, db)
            near = ~(_gripper_clear_of_support(gripper, T_object @ T_body_tcp[idx], placed, aperture[idx],
                                               support_clearance)
                     & _gripper_clear_of_support(gripper, T_object @ T_body_approach[idx], placed, aperture[idx],
                                                 support_clearance))  # fmt: skip
            reason[near & (reason == "")] = "collision_support"
        for name in ("collision_support", "collision_object", "collision_airframe"):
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
        contacts=contacts[keep],
        contact_normals=normals[keep],
        width=width[keep],
        aperture=aperture[keep],
        margin=margin[keep],
        robustness=(np.ones(n) if robustness is None else np.asarray(robustness, dtype=float))[keep],
    )


#: Seed of the perturbed executions behind ``hold_probability`` (the same draws in every plan).
_ROBUST_SEED = 20200312
_PERTURBATIONS: dict[tuple[float, float, int], FloatArray] = {}


def execution_perturbations(position_std: float, angle_std: float, samples: int) -> FloatArray:
    """(samples, 4, 4) seeded TCP-frame errors: translations N(0, ``position_std``) per axis,
    rotations N(0, ``angle_std``) about the TCP x and y axes (see ``PlannerConfig.pose_uncertainty``)."""
    key = (float(position_std), float(angle_std), int(samples))
    cached = _PERTURBATIONS.get(key)
    if cached is None:
        rng = np.random.default_rng(_ROBUST_SEED)
        xyz = rng.normal(0.0, position_std, (samples, 3))
        w = np.zeros((samples, 3))
        w[:, :2] = rng.normal(0.0, angle_std, (samples, 2))
        angle = np.linalg.norm(w, axis=1)
        axis = np.where(angle[:, None] > 0, w / np.maximum(angle, 1e-300)[:, None], [1.0, 0.0, 0.0])
        cached = np.repeat(np.eye(4)[None], samples, axis=0)
        cached[:, :3, :3] = axis_angle_to_matrix(axis, angle)
        cached[:, :3, 3] = xyz
        cached.setflags(write=False)
        _PERTURBATIONS[key] = cached
    return cached


def _with_robustness(robot: Robot, db: GraspDatabase, kept: ArmFeasibleSet, T_body_object: Transform,
                     config: PlannerConfig) -> ArmFeasibleSet:
    """``kept`` with each grasp's hold fraction under ``config.pose_uncertainty``."""
    sigma_p, sigma_r = config.pose_uncertainty
    if not len(kept) or (sigma_p == 0.0 and sigma_r == 0.0):
        return kept
    E = execution_perturbations(sigma_p, sigma_r, config.robust_samples)
    T_object_tcp = invert(T_body_object)[None] @ kept.T_body_tcp
    p = hold_probability(db.mesh(), T_object_tcp, kept.aperture, _arm_gripper(robot, kept.arm, db),
                         float(db.quality_config.mu), E)  # fmt: skip
    return replace(kept, robustness=p)


#: IK branches a reduced arm tries per grasp position (seeds of distinct approach directions).
BRANCHES = 2
#: Closing directions a reduced arm tries beside the contact line's projection, evenly over
#: half a turn about its approach (a parallel gripper turned by pi is the same).
ROLLS = 11
#: A reduced arm's approach this far from perpendicular to the contact line still closes along
#: the line's projection; farther, the pair is left to another arm pose [rad].
MAX_LINE_TILT = np.radians(35.0)


def _reduced_grasps(robot: Robot, db: GraspDatabase, arm: str, idx: IntArray, q_current: FloatArray,
                    q_warm: tuple[FloatArray, ...] | None, config: PlannerConfig, q_grasp: FloatArray,
                    T_body_tcp: Transform, T_body_object: Transform, contacts: FloatArray, normals: FloatArray,
                    width: FloatArray, aperture: FloatArray, margin: FloatArray,
                    clearance: float) -> tuple[BoolArray, BoolArray]:
    """Grasps of an arm that reaches a position and only the closing directions its joints allow.

    The TCP goes to each pair's midpoint from :data:`BRANCHES` seeds of distinct approach (the
    elbow-up and elbow-down solutions of a 4-DoF arm approach from different sides), or from
    the planned joints on a re-check. At each solution the closing axis is the contact line
    projected onto the plane across the approach (a wrist roll turns it there; an arm without
    one is aligned by IK); the fingers' real contacts are found on the mesh and the branch whose
    contacts sit deepest in their friction cones, with the open gripper clear of the object,
    wins. Updates the rows ``idx`` of the arrays in place; returns (reached, holds) per row.
    """
    mu = float(db.quality_config.mu)
    gripper = _gripper_of(db)
    n = len(idx)
    B = 1 if q_warm is not None else BRANCHES
    position = IKTask(T_body_target=np.eye(4), mode="position")
    q_try = np.repeat(q_current[None], n * B, axis=0)
    conv = np.zeros(n * B, dtype=bool)
    # branch 0: the IK from the current joints (restarting from the nearest seeds when it stalls),
    # or from the planned joints on a re-check
    first = _solve(robot, arm, T_body_tcp[idx], q_current, None if q_warm is None else q_warm[0][idx], config)
    q_try[::B, robot.arm_q_indices(arm)], conv[::B] = first
    if B > 1:  # branch 1: a seed whose approach differs from branch 0's (the other elbow)
        Q0 = q_try[::B].copy()
        seeds = _branch_seeds(robot, arm, T_body_tcp[idx], robot.tcp_poses(arm, Q0)[:, :3, 2])
        rows = np.flatnonzero(np.isfinite(seeds[:, 0]))
        start = np.repeat(q_current[None], len(rows), axis=0)
        start[:, robot.arm_q_indices(arm)] = seeds[rows]
        result = solve_ik_batch(robot, arm, T_body_tcp[idx][rows], start, method=config.ik_method,
                                tol=(config.position_tol, np.pi), max_iters=config.ik_max_iters, task=position,
                                restarts=0, seed_first=False)
        q_try[rows * B + 1] = np.asarray(result.q)
        conv[rows * B + 1] = np.asarray(result.converged, dtype=bool)
    Q = q_try
    T = robot.tcp_poses(arm, Q)                                         # (n B, 4, 4) reached
    line_obj = contacts[idx, 1] - contacts[idx, 0]
    line_obj /= np.linalg.norm(line_obj, axis=1, keepdims=True)
    line = np.repeat(line_obj @ T_body_object[:3, :3].T, B, axis=0)     # body frame
    a = T[:, :3, 2]
    if q_warm is not None and len(q_warm) > 2:
        # a re-check keeps the closing direction of the planned grasp (it may be a roll
        # direction, not the line's projection), carried along with the object
        line = np.repeat(q_warm[2][idx][:, :3, 1] @ T_body_object[:3, :3].T, B, axis=0)
    along = np.einsum("ij,ij->i", line, a)
    y = line - along[:, None] * a
    y /= np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)
    usable = conv & (np.abs(along) <= np.sin(MAX_LINE_TILT))
    # besides the line's projection, other closing directions about the approach: a pair's line
    # is a grid direction, the feature under the fingers (a bar at 60° to the grid) may want another
    R = ROLLS if q_warm is None else 0
    turns = np.pi * np.arange(1, R + 1) / (R + 1)
    ys = [y] + [np.cos(t) * y + np.sin(t) * np.cross(a, y) for t in turns]
    K = len(ys)
    Qk, Tk, uk = _turn_closing_axis(robot, arm, np.tile(Q, (K, 1)), np.tile(T, (K, 1, 1)), np.vstack(ys),
                                    np.concatenate([usable] + [conv] * R), config)
    # frames ordered (row, branch, direction)
    order = np.arange(K * n * B).reshape(K, n * B).T.reshape(-1)
    Q, T, usable = Qk[order], Tk[order], uk[order]
    T_obj = invert(T_body_object) @ T
    best = best_closing_direction(db.mesh(), T_obj.reshape(n, B * K, 4, 4), width[idx], gripper, mu,
                                  clearance=clearance, line=line_obj, screen=min(3, B * K),
                                  valid=usable.reshape(n, B * K), margin=config.room_margin if q_warm is None else 0.0)
    reached = np.asarray(conv.reshape(n, B).any(axis=1))
    holds = best.choice >= 0
    pick = np.arange(n) * B * K + np.maximum(best.choice, 0)
    h, f = idx[holds], pick[holds]
    q_grasp[h] = Q[f][:, robot.arm_q_indices(arm)]
    T_body_tcp[h] = T[f]
    contacts[h], normals[h] = best.contacts.points[holds], best.contacts.normals[holds]
    width[h], aperture[h], margin[h] = best.contacts.width[holds], best.aperture[holds], best.margin[holds]
    return reached, holds


def _branch_seeds(robot: Robot, arm: str, T_targets: Transform, approach: FloatArray) -> FloatArray:
    """(n, dof) the seed configuration nearest each target position whose approach axis differs
    from ``approach`` (n, 3) by more than 60° (NaN where none of the 16 nearest does)."""
    from graspkit.ik import seed_table

    table = seed_table(robot, arm)
    near = table.nearest(T_targets, 16, -1)                              # (n, 16) by position
    app = table.poses[near][..., :3, 2]                                  # (n, 16, 3)
    other = np.einsum("nkj,nj->nk", app, approach) < np.cos(np.radians(60.0))
    j = np.argmax(other, axis=1)
    out = table.q_arm[near[np.arange(len(near)), j]].astype(float)
    out[~other.any(axis=1)] = np.nan
    return out


def _turn_closing_axis(robot: Robot, arm: str, Q: FloatArray, T: Transform, y: FloatArray, usable: BoolArray,
                       config: PlannerConfig) -> tuple[FloatArray, Transform, BoolArray]:
    """Turn each TCP's closing axis onto ``y`` (unit, across its approach) without moving it:
    the wrist roll, within its limits (a parallel gripper turned by pi is the same grasp), or
    an IK alignment for an arm without a roll about the approach axis."""
    roll = _roll_joint(robot, arm)
    Q, T, usable = Q.copy(), T.copy(), usable.copy()
    if roll is not None:
        j, sign = roll
        qi = robot.arm_q_indices(arm)[j]
        cur = T[:, :3, 1]
        phi = np.arctan2(np.einsum("ij,ij->i", np.cross(cur, y), T[:, :3, 2]), np.einsum("ij,ij->i", cur, y))
        # of the turns that give this closing line (a parallel gripper turned by pi is the same
        # grasp), the one within the limits that leaves the roll nearest where it is
        shifts = phi[:, None] + np.array([0.0, np.pi, -np.pi])[None, :]
        q_new = Q[:, qi, None] + sign * shifts
        fits = (q_new >= robot.lower[qi]) & (q_new <= robot.upper[qi])
        cost = np.where(fits, np.abs(shifts), np.inf)
        pick = np.argmin(cost, axis=1)
        best = np.where(np.isfinite(cost[np.arange(len(Q)), pick]), shifts[np.arange(len(Q)), pick], np.nan)
        usable &= np.isfinite(best)
        ang = np.nan_to_num(best)
        Q[:, qi] += sign * ang
        c, s = np.cos(ang), np.sin(ang)
        Rz = np.zeros((len(Q), 4, 4))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2], Rz[:, 3, 3] = c, -s, s, c, 1.0, 1.0
        return Q, T @ Rz, usable
    rows = np.flatnonzero(usable)
    target = T[rows].copy()
    target[:, :3, 1] = y[rows]
    target[:, :3, 0] = np.cross(y[rows], target[:, :3, 2])
    align = IKTask(T_body_target=np.eye(4), mode="position_axis", axis="closing",
                   orientation_weights=(_ALIGN_WEIGHT,) * 3, approach_slack=config.approach_slack)
    res = solve_ik_batch(robot, arm, target, Q[rows], method=config.ik_method, tol=(config.position_tol, 1e-4),
                         max_iters=config.ik_max_iters, task=align, restarts=0, seed_first=False)
    Q[rows] = np.asarray(res.q)
    T[rows] = robot.tcp_poses(arm, Q[rows])
    usable[rows] = np.linalg.norm(T[rows, :3, 3] - target[:, :3, 3], axis=1) <= config.position_tol
    return Q, T, usable


_ROLL_CACHE: weakref.WeakKeyDictionary[Robot, dict[str, tuple[int, float] | None]] = weakref.WeakKeyDictionary()


def _roll_joint(robot: Robot, arm: str) -> tuple[int, float] | None:
    """``(index in the arm's joints, sign)`` of a last joint that turns the TCP about its own
    approach axis (z) without moving it, as the 4-DoF arm's wrist roll does; else ``None``."""
    cached = _ROLL_CACHE.setdefault(robot, {})
    if arm not in cached:
        idx = robot.arm_q_indices(arm)
        q = robot.home.copy()
        T0 = robot.tcp_pose(arm, q)
        q[idx[-1]] += 0.3
        T1 = robot.tcp_pose(arm, q)
        R = T0[:3, :3].T @ T1[:3, :3]
        about_z = np.allclose(T0[:3, 3], T1[:3, 3], atol=1e-9) and np.allclose(T0[:3, 2], T1[:3, 2], atol=1e-9)
        cached[arm] = (len(idx) - 1, float(np.sign(R[1, 0]))) if about_z and abs(R[1, 0]) > 0.1 else None
    return cached[arm]


def _gripper_of(db: GraspDatabase) -> Any:
    """The database's gripper (its geometry decides where the fingers touch)."""
    from graspkit.gripper import Gripper

    data = dict(db.meta.get("gripper") or {})
    known = {f for f in Gripper.__dataclass_fields__}
    return Gripper(**{k: v for k, v in data.items() if k in known})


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


#: Orientation weight of the closing-axis alignment of a reduced arm: small, so the position
#: the arm reached stays put while its free joints turn the closing axis toward the contact line.
_ALIGN_WEIGHT = 1e-3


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

    A six-joint arm reaches the full pose. An arm with fewer joints reaches the position (the TCP
    free to slide by ``approach_slack`` along the approach axis on the finger pads), then turns
    its free joints to bring the closing axis as near the target's as it can without leaving
    that position; how near is judged afterwards by the contacts the fingers make. Its
    approaching pose is a position target, warm-started from the grasp so the wrist roll is kept:
    the gripper keeps its closing direction while it closes in.
    """
    dof = robot.arms[arm].dof
    if q_arm_warm is None:
        q0: FloatArray = q_current
    else:
        q0 = np.repeat(q_current[None, :], len(T_targets), axis=0)
        q0[:, robot.arm_q_indices(arm)] = q_arm_warm
    restarts = config.ik_restarts if q_arm_warm is None else 0
    method, iters = config.ik_method, config.ik_max_iters
    if dof >= 6:
        result = solve_ik_batch(robot, arm, T_targets, q0, method, (config.position_tol, config.orientation_tol),
                                iters, IKTask(T_body_target=np.eye(4), mode="pose"), restarts=restarts)
        return np.asarray(result.q)[:, robot.arm_q_indices(arm)], np.asarray(result.converged, dtype=bool)
    position = IKTask(T_body_target=np.eye(4), mode="position")
    result = solve_ik_batch(robot, arm, T_targets, q0, method, (config.position_tol, np.pi), iters, position,
                            restarts=restarts)
    q = np.array(result.q)
    converged = np.asarray(result.converged, dtype=bool)
    if approach or not converged.any() or _roll_joint(robot, arm) is not None:
        # a roll about the approach axis chooses the closing direction later (_closing_direction)
        return q[:, robot.arm_q_indices(arm)], converged
    align = IKTask(T_body_target=np.eye(4), mode="position_axis", axis="closing",
                   orientation_weights=(_ALIGN_WEIGHT,) * 3, approach_slack=config.approach_slack)
    ok = np.flatnonzero(converged)
    # no tolerance on the axis: it turns as far as it goes; the position is checked below
    aligned = solve_ik_batch(robot, arm, T_targets[ok], q[ok], method, (config.position_tol, 1e-4), iters, align,
                             restarts=0, seed_first=False)
    qa = np.asarray(aligned.q)
    p_err = robot.tcp_poses(arm, qa)[:, :3, 3] - T_targets[ok, :3, 3]
    along = np.einsum("ij,ij->i", p_err, T_targets[ok, :3, 2])
    lateral = np.linalg.norm(p_err - along[:, None] * T_targets[ok, :3, 2], axis=1)
    stays = (lateral <= config.position_tol) & (np.abs(along) <= config.position_tol + config.approach_slack)
    q[ok[stays]] = qa[stays]
    return q[:, robot.arm_q_indices(arm)], converged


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
    groups = ("airframe", "object", "support")
    # at the grasp the open gripper was tested on the exact mesh (candidates, or the closing
    # direction of a reduced arm): only the rest of the arm meets the object's convex pieces
    hit = np.concatenate((scene.in_collision_batch(Q[:n], T_body_object, groups=groups, arms=arms),
                          scene.in_collision_batch(Q[n:], T_body_object, groups=groups, arms=arms, skip_hand=True)))
    # the approaching pose is checked first: its hit is the reason when both collide
    bad = np.flatnonzero(hit[:n] | hit[n:])
    if len(bad):
        rows = np.where(hit[bad], bad, bad + n)
        # which group collided is only asked for the (rarer) hits; the support is named first:
        # "approaches from below the object" is what a user can act on
        support = scene.in_collision_batch(Q[rows], T_body_object, groups=("support",), arms=arms)
        airframe = scene.in_collision_batch(Q[rows], T_body_object, groups=("airframe",), arms=arms)
        reason[bad] = np.where(support, "collision_support",
                               np.where(airframe, "collision_airframe", "collision_object"))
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
            contacts=np.array([g.contacts for g in items]).reshape(-1, 2, 3),
            contact_normals=np.array([g.contact_normals for g in items]).reshape(-1, 2, 3),
            width=np.array([g.width for g in items], dtype=float),
            aperture=np.array([g.aperture for g in items], dtype=float),
            margin=np.array([g.axis_margin for g in items], dtype=float),
            robustness=np.array([g.robustness for g in items], dtype=float),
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
        pa, pb = a.contacts[ia], b.contacts[ib]
        separation = np.min(np.linalg.norm(pa[:, :, None, :] - pb[:, None, :, :], axis=-1), axis=(1, 2))
        distinct = separation >= config.min_contact_separation
        ia, ib = ia[distinct], ib[distinct]
        sets = [a, b]
        combo = [ia, ib]
    if len(combo[0]) == 0:
        return (), no_scales

    # the contacts each arm's fingers make (a reduced arm's are not the candidate's pair)
    P = np.concatenate([s.contacts[c] for s, c in zip(sets, combo)], axis=1)
    N = -np.concatenate([s.contact_normals[c] for s, c in zip(sets, combo)], axis=1)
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
    # the expected quality of an execution: a grasp whose fingers do not hold has none
    hold = np.ones(len(combo[0]))
    for s, c in zip(sets, combo):
        hold *= s.robustness[c]
    cost = (
        -hold * (config.weight_epsilon * eps / eps_ref + config.weight_task * task / task_ref)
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
    collide = np.zeros(len(cost), dtype=bool)
    if len(sets) == 2:
        # pairs in rank order, one batched collision query per chunk, until ``top`` are clear
        # (the counts are those of checking them one by one)
        need, start = config.top, 0
        while need > 0 and start < len(order):
            chunk = order[start:start + max(2 * need, _PAIR_CHUNK)]
            collide[chunk] = _arms_collide_batch(robot, scene, sets, [c[chunk] for c in combo], q_current,
                                                 T_body_object)
            need -= int(np.count_nonzero(~collide[chunk]))
            start += len(chunk)
    for k in order:
        if collide[k]:
            rejections["collision_arms"] += 1
            continue
        choice = {s.arm: _arm_grasp(db, s, int(c[k])) for s, c in zip(sets, combo)}
        grasps.append(
            PlannedGrasp(
                arms=choice,
                force_closure=True,
                ferrari_canny=float(eps[k]),
                task=float(task[k]),
                closeness=float(travel[k]),
                cost=float(cost[k]),
                hold_probability=float(hold[k]),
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
        width=float(s.width[k]),
        contacts=s.contacts[k],
        contact_normals=s.contact_normals[k],
        aperture=float(s.aperture[k]),
        axis_margin=float(s.margin[k]),
        robustness=float(s.robustness[k]),
    )


#: Ranked pairs whose arm collisions are checked in one batched query.
_PAIR_CHUNK = 64


def _arms_collide_batch(robot: Robot, scene: CollisionScene, sets: Sequence[ArmFeasibleSet],
                        rows: Sequence[IntArray], q_current: FloatArray, T_body_object: Transform) -> BoolArray:
    """Whether the arms (each other, or themselves) collide at the approach or the grasp, for the
    pairs ``rows[0][k]`` of ``sets[0]`` and ``rows[1][k]`` of ``sets[1]`` (both phases of every
    pair in one batched query)."""
    m = len(rows[0])
    if m == 0:
        return np.zeros(0, dtype=bool)
    Q = np.repeat(np.asarray(q_current, dtype=float)[None, :], 2 * m, axis=0)  # approach, grasp per pair
    for s, r in zip(sets, rows):
        idx = robot.arm_q_indices(s.arm)
        Q[0::2, idx] = s.q_approach[r]
        Q[1::2, idx] = s.q_grasp[r]
        fingers = robot.finger_q_indices(s.arm)
        if len(fingers):  # robot.set_aperture for every row at once
            opening = np.clip(np.asarray(s.aperture[r], dtype=float)[:, None] / len(fingers), robot.lower[fingers],
                              robot.upper[fingers])
            Q[0::2, fingers] = opening
            Q[1::2, fingers] = opening
    hit = scene.in_collision_batch(Q, T_body_object, groups=("arms",))
    return np.asarray(hit.reshape(m, 2).any(axis=1))


# --- where to hover -----------------------------------------------------------------------------
#
# The search is coarse to fine. A screening predicts, for every object pose of a grid, which
# grasps each arm's planner would keep, by lookups in the arm's capability map
# (graspkit.capability): a full-pose arm keeps a candidate whose TCP pose and approaching pose it
# reaches and whose own open gripper (not necessarily the database's) clears the object's exact
# surface, a reduced arm keeps a pair whose midpoint it reaches along an approach the closing table
# holds (the planner's own closing-direction search, run once per database). Grippers entering
# the support never count. The predicted dual grasps of a pose are the pairs of the two predicted
# sets whose contacts are apart and whose arms do not reach across each other. The best coarse
# poses are screened again on a finer grid around them; at the most robust fine pose of each, the
# planner itself is run on the predicted grasps only (what lookups cannot see: the IK's own
# convergence, the forearms meeting each other), and the best of those checks get full plans:
# only these rank the poses.


@dataclass(frozen=True, kw_only=True)
class HoverConfig:
    """Settings of :func:`search_hover`.

    Attributes:
        coarse_step: spacing of the object positions of the coarse screening [m].
        step: spacing of the fine screening around the best coarse poses [m].
        yaw_step: spacing of the object yaws of the coarse screening [rad]; the fine screening
            adds the yaws half a step either side.
        region: ``((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi))`` of object positions in the body
            frame [m], or ``None``: every position where both arms reach some candidate.
        approach_tolerance: a full-pose arm is taken to reach an approach within this angle of
            one its capability map holds [rad] (its IK converges within the planner's
            orientation tolerance).
        min_samples: a full-pose arm's map entry counts when at least this many of the map's
            samples fell in it (entries reached by a few samples lie at the thin edges of the
            workspace, where the planner's IK rarely converges).
        arm_separation: two grasps whose TCPs are closer than this are expected to make the
            arms collide [m]; 0 (the default) leaves arm-arm collisions to the check. The TCP
            distance predicts them poorly: on the crawler over 43 poses, of the planner-feasible
            4-DoF pairs 18 % of 262 closer than 0.05 m collide and none of 5415 beyond, the 6-DoF
            arms' forearms collide in 86-89 % of the pairs at any distance up to the 0.09 m their
            feasible grasps span, and 0.05 m leaves a 4 cm cube no predicted dual grasp where the
            4-DoF planner finds 50.
        seeds: best coarse poses screened again on the fine grid, and checked by the planner
            on their predicted grasps.
        refine: checked poses that get a full plan (the best of them wins).
        min_airframe_clearance: the airframe must stay this far above what the object rests on,
            and the object this far below the airframe [m].
        cache: keep capability maps and their grid tables in the cache folder
            (:func:`graspkit.database.default_cache_dir`), besides memory.
    """

    coarse_step: float = 0.05
    step: float = 0.025
    yaw_step: float = float(np.radians(30.0))
    region: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] | None = None
    approach_tolerance: float = 0.0
    min_samples: int = 10
    arm_separation: float = 0.0
    seeds: int = 8
    refine: int = 3
    min_airframe_clearance: float = 0.05
    cache: bool = True

    def __post_init__(self) -> None:
        for name in ("coarse_step", "step", "yaw_step"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"HoverConfig.{name}", "must be > 0")
        for name in ("approach_tolerance", "arm_separation", "min_airframe_clearance"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"HoverConfig.{name}", "must be >= 0")
        if self.seeds < 1 or self.refine < 1:
            raise ConfigError("HoverConfig", f"seeds and refine must be >= 1, got {self.seeds}, {self.refine}")
        if self.region is not None and (np.shape(self.region) != (3, 2)
                                        or not all(lo <= hi for lo, hi in self.region)):
            raise ConfigError("HoverConfig.region", f"expected ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)), got "
                              f"{self.region}")


@dataclass(frozen=True)
class HoverPose:
    """An object pose in the body frame and the dual plan found there.

    Attributes:
        T_body_object: (4, 4) object pose in the body frame.
        xyz_yaw: (x, y, z, yaw) of that pose [m, rad] (the object's up stays up).
        dual_grasps: ranked grasps of the plan there.
        best_cost: cost of the best grasp with ε and the task metric normalised by their best
            over all the planned poses (so costs compare across poses; ``inf`` without a grasp).
        ferrari_canny: ε of that grasp (0 without one).
        task: task metric of that grasp (0 without one).
        screened: the screening's predicted dual grasps there (the smallest over the pose and its
            neighbours on the fine grid, times ``pose_score``).
        predicted: the screening's predicted feasible grasps per arm there.
        checked: dual grasps of the planner run on the grasps the screening predicts there (what
            ranked the pose for a full plan).
        pose_score: the factor ``search_hover(pose_score=...)`` gave the pose (1 without one).
        plan: the plan (``None`` when only screened).
    """

    T_body_object: Transform
    xyz_yaw: tuple[float, float, float, float]
    dual_grasps: int
    best_cost: float
    ferrari_canny: float
    task: float
    screened: float
    predicted: dict[str, float] = field(default_factory=dict)
    checked: int = 0
    pose_score: float = 1.0
    plan: GraspPlan | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """``{"object_pose": [x, y, z, roll, pitch, yaw], "dual_grasps", "best_cost",
        "ferrari_canny", "task"}`` (the ``--json`` of ``graspkit hover``)."""
        x, y, z, yaw = self.xyz_yaw
        return {
            "object_pose": [round(float(x), 6), round(float(y), 6), round(float(z), 6), 0.0, 0.0, round(float(yaw), 6)],
            "dual_grasps": int(self.dual_grasps),
            "best_cost": None if not np.isfinite(self.best_cost) else float(self.best_cost),
            "ferrari_canny": float(self.ferrari_canny),
            "task": float(self.task),
        }


@dataclass(frozen=True)
class HoverSearch:
    """Result of :func:`search_hover`: the planned poses ranked, and the coarse screening grid.

    Attributes:
        poses: fully planned poses, best first (most dual grasps, then lowest cost).
        grid_xyz: (G, 3) positions of the coarse screening [m]; ``grid_yaw`` (Y,) its yaws
            [rad]; ``grid_score`` (Y, G) the predicted dual grasps per yaw and position (0 where
            excluded).
        support: the support the poses were searched on.
        seconds: wall time of the search [s].
        stages: wall time of its stages [s] (``maps``, ``coarse``, ``fine``, ``plans``).
    """

    poses: tuple[HoverPose, ...]
    grid_xyz: FloatArray = field(repr=False)
    grid_yaw: FloatArray = field(repr=False)
    grid_score: FloatArray = field(repr=False)
    support: Support | None = field(repr=False)
    seconds: float
    stages: dict[str, float] = field(default_factory=dict)

    @property
    def best(self) -> HoverPose | None:
        """The best pose with a dual plan, or ``None``."""
        return self.poses[0] if self.poses and self.poses[0].dual_grasps > 0 else None

    def to_dict(self, top: int | None = None) -> dict[str, Any]:
        """``{"poses": [...], "seconds": s}`` (the ``--json`` of ``graspkit hover``)."""
        return {"poses": [p.to_dict() for p in self.poses[:top]], "seconds": float(self.seconds)}


def search_hover(
    robot: Robot,
    db: GraspDatabase,
    support: str | Support | None = "ground",
    *,
    config: HoverConfig | None = None,
    planner: PlannerConfig | None = None,
    q_current: Any | None = None,
    top: int | None = None,
    pose_score: Callable[[Robot, Transform], float] | None = None,
) -> HoverSearch:
    """Where to put the object relative to the UAV body for the best dual plans (paper Fig. 2a).

    The object's pose in the body frame is searched over position and yaw with its up kept up:
    a coarse screening of every position and yaw predicts the dual grasps there from the arms'
    capability maps (see the comment at the top of this section), the best coarse poses are
    screened again on a finer grid, the most robust fine pose of each (the smallest prediction
    over the pose and its neighbours: a pose the UAV's motion does not push out of the feasible
    region) is checked by the planner on the grasps predicted there, and the best checked poses
    get a full :func:`plan_grasps`. Those are ranked by their number of dual grasps, then their
    best cost. Poses where the airframe would come near the support, or the object near the
    airframe, are excluded.

    Args:
        robot: the robot (two arms for dual grasps).
        db: the object's grasp database.
        support: what the object rests on (``ground``, ``pipe:R``, ``none``, a file, a
            :class:`~graspkit.support.Support`), placed for gravity along the body's -z.
        config: search settings.
        planner: settings of the full plans.
        q_current: joints the plans start from (default ``robot.home``).
        top: poses kept (default ``config.refine``).
        pose_score: optional factor of a pose ``f(robot, T_body_object) >= 0`` (e.g. how well
            the camera sees the object there,
            :class:`graspkit.perception.visibility.HoverVisibility`): it multiplies the coarse
            prediction of every pose that has one (the fine seeds are picked from the products),
            the fine poses' (0 excludes a pose) and the dual grasps the ranking compares. Called
            once per coarse pose with a prediction (a few thousand) and once per seed.

    Returns:
        A :class:`HoverSearch`; ``best`` is ``None`` when no pose has a dual plan.
    """
    t0 = time.perf_counter()
    config = config or HoverConfig()
    planner = planner or PlannerConfig()
    q = robot.home.copy() if q_current is None else robot.check_q(q_current, "q_current")
    _check_database(db)
    mesh = db.mesh()
    # the object's up stays up: gravity in the object frame is the body's for every yaw
    placed = make_support(support, mesh, np.asarray(planner.gravity_body, dtype=float))
    scene = _search_scene(robot, db, support, placed, planner)
    arms = list(robot.arm_names)
    models = {arm: _arm_model(robot, arm, config) for arm in arms}
    items = {arm: _arm_items(db, robot, arm, models[arm].exact, placed if placed else None, planner, config.cache)
             for arm in arms}
    together = _together(robot, items, arms, config, planner)
    stages = {"maps": time.perf_counter() - t0}

    t1 = time.perf_counter()
    grid, yaws, steps = _coarse_grid(robot, db, scene, models, items, config, placed if placed else None)
    coarse = np.zeros((len(yaws), len(grid)))
    allowed = _allowed_poses(scene, db, placed, grid, yaws, config)
    for yi, yaw in enumerate(yaws):
        # each arm only where the arms before it have some grasp (most of the box has none)
        active = allowed[yi].copy()
        L = {}
        for arm in arms:
            L[arm] = _coarse_values(models[arm], items[arm], float(yaw), steps[yi], active, planner)
            active &= L[arm].any(axis=1)
        coarse[yi] = np.where(active, _duals(L, arms, together.at(float(yaw))), 0.0)
    # the seeds come from poses the score allows: a factor of 0 (e.g. out of the camera's view)
    # must not leave every seed where it excludes the fine poses
    seeding = coarse if pose_score is None else _scored_coarse(robot, coarse, grid, yaws, pose_score)
    stages["coarse"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    fine = _fine(robot, models, items, together, arms, grid, yaws, seeding, config, planner, pose_score,
                 scene, db, placed, q)
    stages["fine"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    poses = [_planned(robot, db, scene, q, planner, f) for f in fine[: config.refine]]
    poses = _ranked(poses, planner)
    stages["plans"] = time.perf_counter() - t1
    return HoverSearch(poses=tuple(poses[: top or config.refine]), grid_xyz=grid, grid_yaw=yaws, grid_score=coarse,
                       support=placed if placed else None, seconds=time.perf_counter() - t0, stages=stages)


#: The last searches' collision scenes: (robot, database, support, gravity, scene). Building one
#: (the object's ~180 convex pieces) is a quarter of a search; a new search of the same robot and
#: object on the same support (a re-search from other joints, the next robot of a benchmark) reuses
#: it. Queries do not change a scene (they start from fixed GJK guesses), and nothing edits one
#: after it is built.
_SCENES: list[tuple[Robot, GraspDatabase, str, tuple[float, float, float], CollisionScene]] = []
_SCENES_KEPT = 2


def _search_scene(robot: Robot, db: GraspDatabase, support: str | Support | None, placed: Support | None,
                  planner: PlannerConfig) -> CollisionScene:
    """The collision scene of a search: a recent one of the same robot, database and support
    (``ground``, ``none``, ``pipe:R``: not a file, which may change), else a new one."""
    spec = "none" if support is None else support.strip().lower() if isinstance(support, str) else None
    if spec is not None and spec not in ("ground", "none") and not spec.startswith("pipe:"):
        spec = None
    if spec is not None:
        for r, d, sp, g, scene in _SCENES:
            if r is robot and d is db and sp == spec and g == planner.gravity_body:
                return scene
    scene = scene_for(robot, db, placed if placed else None)
    if spec is not None:
        _SCENES.insert(0, (robot, db, spec, planner.gravity_body, scene))
        del _SCENES[_SCENES_KEPT:]
    return scene


# --- arm models and items ------------------------------------------------------------------------

#: Approach bins a reduced arm's capability map lists per position (its IK branches, a bin or two
#: wide each).
_K_APPROACHES = 8


@dataclass(frozen=True, eq=False)
class _ArmModel:
    """One arm's capability map and the coarse grid table made from it."""

    arm: str
    full: bool                      # reaches full TCP poses (six or more joints)
    exact: CapabilityMap
    query: CapabilityMap            # dilated by the approach tolerance (full-pose arms)
    lo: IntArray                    # (3,) grid index of the table's first cell
    shape: tuple[int, int, int]
    table: np.ndarray               # full: (cells, bins) bool; reduced: (cells, K) body bin or -1
    reach: BoolArray                # (cells,) reached with some approach
    bins: ApproachBins              # body-frame approach bins of the table
    step: float                     # the table's cell size (the coarse step)


#: Capability map settings of the search (:func:`graspkit.capability.build_capability_map`): a
#: full-pose arm's table is 4-D (cells × approaches), sampled; a reduced arm's is a dense 2-D
#: grid, exact to 5 mm.
_MAP_PARAMS: dict[bool, dict[str, Any]] = {
    True: {"step": 0.02, "rows": 24, "samples": 2_000_000},
    False: {"step": 0.005, "rows": 24, "samples": 0},
}

_MAPS: weakref.WeakKeyDictionary[Robot, dict[tuple[Any, ...], _ArmModel]] = weakref.WeakKeyDictionary()


def _cache_folder() -> Path:
    from graspkit.database import default_cache_dir

    return default_cache_dir() / "capability"


def _stored(name: str, cache: bool, load: Callable[[Path], Any], make: Callable[[], Any],
            save: Callable[[Any, Path], Any]) -> Any:
    """A map or table: the bundled one (``grasp_db/hover/``, made by
    ``scripts/build_hover_tables.py``), the cache folder's, or made (then kept in the cache
    folder). A file that does not load, or does not fit (``load`` returns ``None``), is
    rebuilt; a cache folder that cannot be written is skipped."""
    if cache:
        from graspkit.assets import asset_dir

        for folder in (asset_dir("grasp_db") / "hover", _cache_folder()):
            if (folder / name).is_file():
                try:
                    value = load(folder / name)
                except (OSError, ValueError, KeyError, ConfigError):
                    value = None
                if value is not None:
                    return value
    value = make()
    if cache:
        try:
            _cache_folder().mkdir(parents=True, exist_ok=True)
            save(value, _cache_folder() / name)
        except OSError:
            pass
    return value


def _save_npz(path: Path, **arrays: Any) -> None:
    """Write ``arrays`` to ``path`` atomically (a temporary file, then renamed)."""
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)


def _arm_model(robot: Robot, arm: str, config: HoverConfig) -> _ArmModel:
    """The arm's capability map and coarse table, from memory, the bundled files, the cache
    folder or built."""
    memo = _MAPS.setdefault(robot, {})
    key = (arm, config.coarse_step, config.approach_tolerance, config.min_samples, config.cache)
    if key in memo:
        return memo[key]
    full = robot.arms[arm].dof >= 6
    params = dict(_MAP_PARAMS[full])
    name = chain_key(robot, arm, **params)
    exact = _stored(f"map_{name}.npz", config.cache, lambda p: CapabilityMap.load(p).placed(robot, arm),
                    lambda: build_capability_map(robot, arm, **params), lambda m, p: m.save(p))
    query = exact.confident(config.min_samples).dilated(config.approach_tolerance) if full else exact
    bins = ApproachBins.make(24)
    step = config.coarse_step
    box_lo, box_hi = exact.box()
    lo = np.floor(box_lo / step).astype(np.int64)
    nx, ny, nz = (int(v) for v in np.floor(box_hi / step).astype(np.int64) - lo + 1)
    shape = (nx, ny, nz)
    centres = _cell_centres(lo, shape, step)
    if full:
        def load(path: Path) -> np.ndarray | None:
            with np.load(path) as f:
                bits = np.unpackbits(f["bits"], axis=1, count=bins.size).astype(bool)
            return bits if bits.shape == (len(centres), bins.size) else None

        tkey = _float_key(step, config.approach_tolerance, config.min_samples)
        table = _stored(f"table_{name}_{tkey}_{'_'.join(map(str, lo))}.npz", config.cache, load,
                        lambda: query.body_table(lo.astype(float) * step, shape, step, bins),
                        lambda t, p: _save_npz(p, bits=np.packbits(t, axis=1)))
        reach = np.asarray(table.any(axis=1))
    else:
        app, valid = exact.approaches(centres, _K_APPROACHES)
        table = np.where(valid, bins.index(app.reshape(-1, 3)).reshape(valid.shape), -1)
        reach = np.asarray(valid.any(axis=1))
    model = _ArmModel(arm=arm, full=full, exact=exact, query=query, lo=lo, shape=shape,
                      table=np.ascontiguousarray(table), reach=reach, bins=bins, step=step)
    memo[key] = model
    return model


def _float_key(*values: float) -> str:
    return "_".join(f"{v:.6g}" for v in values)


def _cell_centres(lo: IntArray, shape: tuple[int, int, int], step: float) -> FloatArray:
    axes = [(lo[k] + np.arange(n)) * step for k, n in enumerate(shape)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class _Items:
    """What one arm's planner checks, in the object frame (the same for every yaw-only pose).

    A full-pose arm: every candidate, turned (``flips`` 2) or not; a reduced arm: one per contact
    pair (the candidate the planner takes for it), with the approaches of all the pair's
    candidates whose gripper stays out of the support.
    """

    candidate: IntArray             # (n,) the candidate index the plan reports
    points: FloatArray              # (flips, n, 3) table points of the grasps
    approach: FloatArray            # (n, 3) approach axes (full-pose arms)
    x_axis: FloatArray              # (flips, n, 3) TCP x axes (full-pose arms: the roll)
    clear: BoolArray                # (flips, n) gripper out of the support at grasp and approach
    hold: np.ndarray                # (n, bins) reduced: holds along each object-frame approach bin
    hold_bins: ApproachBins | None  # reduced: those bins
    entry: np.ndarray               # (n, bins) reduced: the closing table's entry there (-1: none)
    table: _ClosingTable | None     # reduced: the closing table
    tcp: FloatArray                 # (n, 3) grasp centre (pair midpoint)
    contacts: FloatArray            # (n, 2, 3)
    normals: FloatArray             # (n, 2, 3) outward, at the contacts


def _arm_items(db: GraspDatabase, robot: Robot, arm: str, cmap: CapabilityMap, support: Support | None,
               planner: PlannerConfig, cache: bool = True) -> _Items:
    T_c = np.asarray(db.candidates.T_object_tcp)
    order = _candidate_order(db)
    pair = np.asarray(db.candidates.pair_index)
    back = make_transform(translation=[0.0, 0.0, -planner.approach_distance])
    clear_c = np.ones(len(T_c), dtype=bool)
    if support:
        # the arm's own gripper meets the support (the database's judged the mesh contacts)
        gripper = _arm_gripper(robot, arm, db)
        aperture = np.asarray(db.candidates.width) + 2.0 * _clearance(db, planner)
        gap = planner.support_clearance
        clear_c = np.asarray(_gripper_clear_of_support(gripper, T_c, support, aperture, gap)
                             & _gripper_clear_of_support(gripper, T_c @ back, support, aperture, gap))
    points_c = np.asarray(db.candidates.points)
    normals_c = np.asarray(db.candidates.normals)
    if robot.arms[arm].dof >= 6:
        index = order
        T = T_c[index]
        flips = np.stack([T, T @ _FLIP]) if planner.flip else T[None]
        pts = np.stack([cmap.points(f) for f in flips])
        # the planner checks the arm's own open hand on the object's exact surface at the grasp;
        # the database's candidates were cleared for the database's gripper, which need not be the
        # arm's (the 6-DoF robot's parallel gripper is longer and narrower than the strong one)
        clear = clear_c[index][None] & _hand_clear_of_object(db, robot, arm, index, flips, planner)
        return _Items(candidate=index, points=pts, approach=T[:, :3, 2], x_axis=flips[:, :, :3, 0],
                      clear=clear,
                      hold=np.zeros((len(index), 0), np.float32), hold_bins=None,
                      entry=np.zeros((len(index), 0), np.int32), table=None, tcp=T[:, :3, 3],
                      contacts=points_c[index], normals=normals_c[index])
    _, first = np.unique(pair[order], return_index=True)
    index = order[np.sort(first)]
    table = _closing_table(db, index, planner, cache)
    entry = table.entry.copy()
    if support:
        # the gripper of each holding approach (its chosen closing axis) must stay out of the support
        k, b = np.nonzero(entry >= 0)
        e = entry[k, b]
        T = np.repeat(np.eye(4)[None], len(k), axis=0)
        a, y = table.bins.centres()[b], table.closing[e].astype(float)
        T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = np.cross(y, a), y, a, T_c[index[k], :3, 3]
        gripper = _arm_gripper(robot, arm, db)
        aperture = table.aperture[e].astype(float)
        gap = planner.support_clearance
        clear = (_gripper_clear_of_support(gripper, T, support, aperture, gap)
                 & _gripper_clear_of_support(gripper, T @ back, support, aperture, gap))
        entry[k[~clear], b[~clear]] = -1
    hold = (entry >= 0).astype(np.float32)
    mid = T_c[index, :3, 3]
    return _Items(candidate=index, points=mid[None], approach=T_c[index, :3, 2], x_axis=T_c[index, :3, 0][None],
                  clear=np.asarray(hold.any(axis=1))[None], hold=hold, hold_bins=table.bins, entry=entry,
                  table=table, tcp=mid, contacts=points_c[index], normals=normals_c[index])


#: Approach bins of the closing table (bands; bins about 7° wide) and how far from a pair's
#: candidates it looks [rad] (beyond 35°, 1 in 10 approaches held, measured on the crawler).
_CLOSING_ROWS = 16
_CLOSING_CAP = float(np.radians(35.0))
#: Version of the cached closing tables (bump when their layout or meaning changes).
_CLOSING_FORMAT = 1


@dataclass(frozen=True, eq=False)
class _ClosingTable:
    """Whether a reduced arm at a pair's midpoint, approaching along each object-frame bin, holds
    the pair (the planner's own closing-direction search: :func:`_reduced_grasps`)."""

    bins: ApproachBins
    entry: np.ndarray               # (n, bins) int32: the entry of each holding (pair, bin), else -1
    closing: np.ndarray             # (E, 3) float32 chosen closing axis (object frame)
    aperture: np.ndarray            # (E,) float32 opening while approaching [m]
    contacts: np.ndarray            # (E, 2, 3) float32 where the fingers touch (object frame)
    normals: np.ndarray             # (E, 2, 3) float32 outward normals there

    @property
    def hold(self) -> BoolArray:
        """(n, bins) whether each pair is held along each approach bin."""
        return np.asarray(self.entry >= 0)


_CLOSING: weakref.WeakKeyDictionary[GraspDatabase, dict[str, _ClosingTable]] = weakref.WeakKeyDictionary()


def _closing_key(db: GraspDatabase, index: IntArray, planner: PlannerConfig) -> str:
    import hashlib
    import json

    h = hashlib.sha256()
    for a in (db.candidates.points, db.candidates.normals, db.candidates.T_object_tcp, db.candidates.width, index):
        h.update(np.ascontiguousarray(a).tobytes())
    params = {"gripper": db.meta.get("gripper"), "mu": float(db.quality_config.mu),
              "clearance": _clearance(db, planner), "cone_margin": planner.cone_margin,
              "room_margin": planner.room_margin, "rolls": ROLLS,
              "tilt": float(MAX_LINE_TILT), "rows": _CLOSING_ROWS, "cap": _CLOSING_CAP, "format": _CLOSING_FORMAT}
    h.update(json.dumps(params, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def _closing_table(db: GraspDatabase, index: IntArray, planner: PlannerConfig, cache: bool) -> _ClosingTable:
    """The closing table of the pairs of candidates ``index``, from memory, the cache folder or
    computed: every approach bin within :data:`_CLOSING_CAP` of one of the pair's candidates
    (about 60 per candidate), judged at the bin's centre."""
    key = _closing_key(db, index, planner)
    memo = _CLOSING.setdefault(db, {})
    if key in memo:
        return memo[key]
    bins = ApproachBins.make(_CLOSING_ROWS)

    def load(path: Path) -> _ClosingTable | None:
        with np.load(path) as f:
            table = _ClosingTable(bins, f["entry"], f["closing"], f["aperture"], f["contacts"], f["normals"])
        return table if table.entry.shape == (len(index), bins.size) else None

    table = _stored(f"closing_{key}.npz", cache, load, lambda: _compute_closing(db, index, bins, planner),
                    lambda t, p: _save_npz(p, entry=t.entry, closing=t.closing, aperture=t.aperture,
                                           contacts=t.contacts, normals=t.normals))
    memo[key] = table
    return table


def _compute_closing(db: GraspDatabase, index: IntArray, bins: ApproachBins, planner: PlannerConfig,
                     chunk: int = 1500) -> _ClosingTable:
    """Run the planner's closing-direction search for every (pair, approach bin) near the pair's
    candidates: the contact line projected across the approach and :data:`ROLLS` other rolls,
    judged by the contacts the fingers make and the open gripper's clearance of the mesh."""
    T_c = np.asarray(db.candidates.T_object_tcp)
    pair = np.asarray(db.candidates.pair_index)
    centres = bins.centres()
    near = np.zeros((len(index), bins.size), dtype=bool)
    row_of_pair = np.full(int(pair.max()) + 1, -1, dtype=np.int64)
    row_of_pair[pair[index]] = np.arange(len(index))
    rows = row_of_pair[pair]
    near_c = centres @ T_c[:, :3, 2].T >= np.cos(_CLOSING_CAP)                              # (bins, candidates)
    np.logical_or.at(near, rows, near_c.T)
    k_all, b_all = np.nonzero(near)
    entry = np.full((len(index), bins.size), -1, dtype=np.int32)
    closing: list[np.ndarray] = []
    aperture: list[np.ndarray] = []
    contacts: list[np.ndarray] = []
    normals: list[np.ndarray] = []
    stored = 0
    points = np.asarray(db.candidates.points)[index]
    width = np.asarray(db.candidates.width)[index].astype(float)
    mesh, gripper, mu = db.mesh(), _gripper_of(db), float(db.quality_config.mu)
    clearance = _clearance(db, planner)
    for lo in range(0, len(k_all), chunk):
        k, b = k_all[lo:lo + chunk], b_all[lo:lo + chunk]
        line = points[k, 1] - points[k, 0]
        line /= np.linalg.norm(line, axis=1, keepdims=True)
        a = centres[b]
        along = np.einsum("ij,ij->i", line, a)
        y = line - along[:, None] * a
        y /= np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)
        turns = np.pi * np.arange(ROLLS + 1) / (ROLLS + 1)
        ys = np.stack([np.cos(t) * y + np.sin(t) * np.cross(a, y) for t in turns], axis=1)   # (m, K, 3)
        T = np.repeat(np.repeat(np.eye(4)[None, None], len(k), axis=0), len(turns), axis=1)
        T[..., :3, 1], T[..., :3, 2] = ys, a[:, None]
        T[..., :3, 0] = np.cross(ys, a[:, None])
        T[..., :3, 3] = points[k].mean(axis=1)[:, None]
        valid = np.ones((len(k), len(turns)), dtype=bool)
        valid[:, 0] = np.abs(along) <= np.sin(MAX_LINE_TILT)
        best = best_closing_direction(mesh, T, width[k], gripper, mu, clearance=clearance, line=line,
                                      screen=min(3, len(turns)), valid=valid, margin=planner.room_margin)
        ok = (best.choice >= 0) & (best.margin >= planner.cone_margin)
        entry[k[ok], b[ok]] = stored + np.arange(int(ok.sum()))
        stored += int(ok.sum())
        closing.append(ys[np.flatnonzero(ok), best.choice[ok]])
        aperture.append(best.aperture[ok])
        contacts.append(best.contacts.points[ok])
        normals.append(best.contacts.normals[ok])
    def stack(parts: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
        return np.concatenate(parts).astype(np.float32) if parts else np.zeros((0, *shape), np.float32)

    return _ClosingTable(bins, entry, stack(closing, (3,)), stack(aperture, ()), stack(contacts, (2, 3)),
                         stack(normals, (2, 3)))


@dataclass(frozen=True, eq=False)
class _Together:
    """Which grasps of the first two arms can be taken together at an object yaw: TCPs at least
    ``arm_separation`` apart, contacts ``min_contact_separation`` apart (both in the object
    frame), and the arms not reaching across each other: the first arm's TCP lies on its own
    mount's side of the second's, along the line between their mounts in the body frame
    (measured on the crawler: of the pairs of planner-feasible 6-DoF grasps that cross, 99 % of
    1834 collide; the 4-DoF arms' feasible pairs cross once in 5677)."""

    base: BoolArray                 # (n_a, n_b) distinct enough, any yaw
    d_xy: FloatArray                # (n_a, n_b, 2) TCP a - TCP b, object frame x and y
    side: FloatArray                # (2,) body-frame horizontal direction from mount b to mount a

    def at(self, yaw: float) -> BoolArray:
        """(n_a, n_b) the pairs that can be taken together with the object at ``yaw``."""
        if not len(self.side):
            return self.base
        c, s = np.cos(yaw), np.sin(yaw)
        # (R_z(yaw) d) . side, with only the horizontal part of d mattering
        u = np.array([c * self.side[0] + s * self.side[1], -s * self.side[0] + c * self.side[1]])
        return np.asarray(self.base & (self.d_xy @ u >= 0.0))


def _together(robot: Robot, items: dict[str, _Items], arms: Sequence[str], config: HoverConfig,
              planner: PlannerConfig) -> _Together:
    """The pairs of grasps of the first two arms that can be taken together (:class:`_Together`)."""
    if len(arms) < 2:
        n = len(items[arms[0]].candidate)
        return _Together(np.ones((n, 0), dtype=bool), np.zeros((n, 0, 2)), np.zeros(0))
    a, b = items[arms[0]], items[arms[1]]
    far = np.linalg.norm(a.tcp[:, None] - b.tcp[None], axis=2) >= config.arm_separation
    gap = np.linalg.norm(a.contacts[:, None, :, None] - b.contacts[None, :, None], axis=-1).min(axis=(2, 3))
    mounts = [robot.frame_pose(robot.arm(arm).base_frame, robot.home)[:2, 3] for arm in arms[:2]]
    side = mounts[0] - mounts[1]
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-9 else np.zeros(0)
    return _Together(np.asarray(far & (gap >= planner.min_contact_separation)),
                     np.asarray(a.tcp[:, None, :2] - b.tcp[None, :, :2]), side)


def _arm_gripper(robot: Robot, arm: str, db: GraspDatabase) -> Any:
    """The gripper the arm carries (mounted on its flange, or its preset), else the database's."""
    gripper = robot.gripper_of(arm)
    return gripper if gripper is not None else _gripper_of(db)


#: Per database, which candidates each (gripper, clearance) leaves clear of the object.
_HAND_CLEAR: weakref.WeakKeyDictionary[GraspDatabase, dict[str, BoolArray]] = weakref.WeakKeyDictionary()


def _hand_clear_of_object(db: GraspDatabase, robot: Robot, arm: str, index: IntArray, T_object_tcp: Transform,
                          planner: PlannerConfig) -> BoolArray:
    """(flips, n) whether the arm's own open gripper at each candidate pose ``T_object_tcp``
    (flips, n, 4, 4) stays clear of the object's exact surface (the planner's hand check at the
    grasp), opened as the planner opens it (contact width plus twice the clearance, at most the
    gripper's aperture)."""
    import json

    from graspkit.candidates import collision_free

    gripper = _arm_gripper(robot, arm, db)
    clearance = _clearance(db, planner)
    flips, n = T_object_tcp.shape[:2]
    geometry = {k: v for k, v in gripper.to_dict().items() if k not in ("name", "description", "clearance")}
    own = {k: v for k, v in _gripper_of(db).to_dict().items() if k not in ("name", "description", "clearance")}
    if geometry == own and clearance == _gripper_of(db).clearance:
        # the database's candidates were generated clear of this very gripper and opening
        return np.ones((flips, n), dtype=bool)
    key = json.dumps([geometry, clearance], sort_keys=True)
    memo = _HAND_CLEAR.setdefault(db, {})
    if key not in memo:
        T_all = np.asarray(db.candidates.T_object_tcp)
        aperture = np.minimum(np.asarray(db.candidates.width) + 2.0 * clearance, gripper.max_aperture)
        memo[key] = np.asarray(collision_free(db.mesh(), T_all, aperture, gripper), dtype=bool)
    # the gripper's boxes are symmetric under the half turn about the approach: a turned
    # candidate is as clear as the unturned one
    return np.repeat(memo[key][index][None], flips, axis=0)


def _gripper_clear_of_support(gripper: Any, T_object_tcp: Transform, support: Support,
                              aperture: FloatArray, clearance: float = 0.0) -> BoolArray:
    """Whether each open gripper (fingers and palm boxes, opened to ``aperture``) at
    ``T_object_tcp`` stays ``clearance`` [m] or more away from the support."""
    ext, centres = gripper.box_geometry(np.minimum(np.asarray(aperture), gripper.max_aperture))
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) / 2.0
    corners = (centres[:, :, None, :] + ext[:, :, None, :] * signs[None, None]).reshape(len(ext), -1, 3)  # TCP
    R, t = T_object_tcp[:, :3, :3], T_object_tcp[:, :3, 3]
    if all(sh.kind == "halfspace" for sh in support.shapes):
        # a plane: the lowest corner along its normal, without moving every corner (the ground)
        clear = np.ones(len(t), dtype=bool)
        for sh in support.shapes:
            n_tcp = np.einsum("nji,j->ni", R, sh.normal)                                   # normal, TCP frame
            lowest = np.einsum("nkj,nj->nk", corners, n_tcp).min(axis=1)
            clear &= (t - sh.T_object_shape[:3, 3]) @ sh.normal + lowest >= clearance
        return clear
    pts = corners @ R.transpose(0, 2, 1) + t[:, None]
    d = support.signed_distance(pts.reshape(-1, 3)).reshape(len(T_object_tcp), -1)
    return np.asarray(d.min(axis=1) >= clearance)


# --- coarse screening ----------------------------------------------------------------------------


def _coarse_grid(robot: Robot, db: GraspDatabase, scene: CollisionScene, models: dict[str, _ArmModel],
                 items: dict[str, _Items], config: HoverConfig, support: Support | None
                 ) -> tuple[FloatArray, FloatArray, list[dict[str, Any]]]:
    """Positions (G, 3) on multiples of ``coarse_step``, yaws (Y,) and, per yaw, each arm's
    item shifts in grid cells. The positions span the configured region, or every translation
    that brings some item of every arm into its arm's table."""
    step = config.coarse_step
    yaws = np.arange(0.0, 2 * np.pi - 1e-9, config.yaw_step)
    if config.region is not None:
        lo = np.ceil(np.array([r[0] for r in config.region]) / step - 1e-9).astype(np.int64)
        hi = np.floor(np.array([r[1] for r in config.region]) / step + 1e-9).astype(np.int64)
    else:
        lo = np.full(3, -(10**6), dtype=np.int64)
        hi = np.full(3, 10**6, dtype=np.int64)
        for arm, m in models.items():
            # every yaw moves an item within the ball of its largest distance from the object origin
            r = float(np.max(np.linalg.norm(items[arm].points, axis=-1)))
            reached = (np.argwhere(m.reach.reshape(m.shape)) + m.lo) * m.step
            lo = np.maximum(lo, np.floor((reached.min(axis=0) - r) / step).astype(np.int64))
            hi = np.minimum(hi, np.ceil((reached.max(axis=0) + r) / step).astype(np.int64))
    # the object stays below everything fixed to the body, with the clearance
    frame = scene.airframe_points()
    if len(frame):
        top = float(np.max(np.asarray(db.mesh().vertices)[:, 2]))  # yaw-only poses keep the object's z
        hi[2] = min(hi[2], int(np.floor((float(frame[:, 2].min()) - config.min_airframe_clearance - top) / step)))
    if np.any(hi < lo):
        return np.zeros((0, 3)), yaws, [{} for _ in yaws]
    axes = [np.arange(lo[k], hi[k] + 1) for k in range(3)]
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    steps = []
    for yaw in yaws:
        R = _rz(float(yaw))
        shift: dict[str, Any] = {"cells": cells}
        for arm, it in items.items():
            shift[arm] = np.rint(it.points @ R.T / models[arm].step).astype(np.int64)        # (flips, n, 3)
        steps.append(shift)
    return np.asarray(cells * step, dtype=float), np.asarray(yaws, dtype=float), steps


def _coarse_values(model: _ArmModel, it: _Items, yaw: float, shift: dict[str, Any], active: BoolArray,
                   planner: PlannerConfig) -> np.ndarray:
    """(G, n) float32: each item's predicted feasibility (1 or 0) for one arm at the ``active``
    coarse positions of one yaw (0 elsewhere). Only the items whose gripper can be there at all
    (``clear``) are looked up."""
    cells = shift["cells"][active]
    n = len(it.candidate)
    k = np.flatnonzero(it.clear.any(axis=0))
    full_out = np.zeros((len(active), n), dtype=np.float32)
    out = np.zeros((len(cells), len(k)), dtype=np.float32)
    if len(cells) == 0 or len(k) == 0:
        return full_out
    R = _rz(yaw)
    s = np.ascontiguousarray(shift[model.arm][:, k])
    back = planner.approach_distance / model.step
    if model.full:
        a_body = it.approach[k] @ R.T
        b = model.bins.index(a_body)
        # the approaching pose's table point, in cells: the grasp's shifted back along the approach
        s_back = np.rint(it.points[:, k] @ R.T / model.step - back * a_body[None]).astype(np.int64)
        _coarse_full(cells, s, s_back, b, np.ascontiguousarray(it.clear[:, k]), model.lo, np.array(model.shape),
                     model.table, out)
    else:
        # reduced: how well an approach (body bin) of the arm matches each pair's candidate approaches
        centres = model.bins.centres()
        assert it.hold_bins is not None
        H = np.ascontiguousarray(it.hold[k][:, it.hold_bins.index(centres @ R)])          # (m, B) object frame
        _coarse_reduced(cells, s[0], H, model.table, model.reach, centres, back, model.lo,
                        np.array(model.shape), out)
    rows = np.flatnonzero(active)
    full_out[np.ix_(rows, k)] = out
    return full_out


@njit(cache=True)
def _coarse_full(cells, s, s_back, b, clear, lo, shape, table, out):  # pragma: no cover
    """out[g, k] = 1 where some turn f of item k is clear of the support and the arm's table holds
    both its grasp cell (cells[g] + s[f, k]) and its approach cell with approach bin b[k]."""
    n_f, n = s.shape[0], s.shape[1]
    for g in range(cells.shape[0]):
        for k in range(n):
            for f in range(n_f):
                if not clear[f, k]:
                    continue
                i0 = cells[g, 0] + s[f, k, 0] - lo[0]
                i1 = cells[g, 1] + s[f, k, 1] - lo[1]
                i2 = cells[g, 2] + s[f, k, 2] - lo[2]
                if i0 < 0 or i1 < 0 or i2 < 0 or i0 >= shape[0] or i1 >= shape[1] or i2 >= shape[2]:
                    continue
                if not table[(i0 * shape[1] + i1) * shape[2] + i2, b[k]]:
                    continue
                j0 = cells[g, 0] + s_back[f, k, 0] - lo[0]
                j1 = cells[g, 1] + s_back[f, k, 1] - lo[1]
                j2 = cells[g, 2] + s_back[f, k, 2] - lo[2]
                if j0 < 0 or j1 < 0 or j2 < 0 or j0 >= shape[0] or j1 >= shape[1] or j2 >= shape[2]:
                    continue
                if table[(j0 * shape[1] + j1) * shape[2] + j2, b[k]]:
                    out[g, k] = 1.0
                    break


@njit(cache=True)
def _coarse_reduced(cells, s, H, table, reach, centres, back, lo, shape, out):  # pragma: no cover
    """out[g, k] = the best hold estimate H[k, bin] over the approach bins the arm reaches at
    item k's cell whose approaching position (backed off along the approach) it reaches too."""
    n = s.shape[0]
    K = table.shape[1]
    for g in range(cells.shape[0]):
        for k in range(n):
            i0 = cells[g, 0] + s[k, 0] - lo[0]
            i1 = cells[g, 1] + s[k, 1] - lo[1]
            i2 = cells[g, 2] + s[k, 2] - lo[2]
            if i0 < 0 or i1 < 0 or i2 < 0 or i0 >= shape[0] or i1 >= shape[1] or i2 >= shape[2]:
                continue
            cell = (i0 * shape[1] + i1) * shape[2] + i2
            best = 0.0
            for j in range(K):
                bb = table[cell, j]
                if bb < 0:
                    break
                h = H[k, bb]
                if h <= best:
                    continue
                j0 = int(round(i0 - back * centres[bb, 0]))
                j1 = int(round(i1 - back * centres[bb, 1]))
                j2 = int(round(i2 - back * centres[bb, 2]))
                if j0 < 0 or j1 < 0 or j2 < 0 or j0 >= shape[0] or j1 >= shape[1] or j2 >= shape[2]:
                    continue
                if reach[(j0 * shape[1] + j1) * shape[2] + j2]:
                    best = h
            out[g, k] = best


def _duals(L: dict[str, np.ndarray], arms: Sequence[str], together: BoolArray) -> FloatArray:
    """(G,) predicted dual grasps per pose: Σ L_a[i] L_b[j] over the grasp pairs ``together``
    (the predicted feasible grasps of a one-arm robot)."""
    if len(arms) < 2:
        return np.asarray(L[arms[0]].sum(axis=1), dtype=float)
    out = np.zeros(len(L[arms[0]]))
    _dual_sums(L[arms[0]], L[arms[1]], together, out)
    return out


@njit(cache=True)
def _dual_sums(La, Lb, together, out):  # pragma: no cover
    na, nb = La.shape[1], Lb.shape[1]
    ia = np.empty(na, dtype=np.int64)
    ib = np.empty(nb, dtype=np.int64)
    for g in range(La.shape[0]):
        ka = 0
        for i in range(na):
            if La[g, i] > 0:
                ia[ka] = i
                ka += 1
        if ka == 0:
            continue
        kb = 0
        for j in range(nb):
            if Lb[g, j] > 0:
                ib[kb] = j
                kb += 1
        acc = 0.0
        for x in range(ka):
            i = ia[x]
            for y in range(kb):
                j = ib[y]
                if together[i, j]:
                    acc += La[g, i] * Lb[g, j]
        out[g] = acc


def _allowed_poses(scene: CollisionScene, db: GraspDatabase, support: Support | None, grid: FloatArray,
                   yaws: FloatArray, config: HoverConfig) -> BoolArray:
    """(Y, G) poses where the object stays below the airframe and the airframe clear of the
    support (both by ``min_airframe_clearance``)."""
    ok = np.ones((len(yaws), len(grid)), dtype=bool)
    frame = scene.airframe_points()
    if len(frame) and len(grid):
        top = float(np.max(np.asarray(db.mesh().vertices)[:, 2]))
        ok[:, grid[:, 2] + top > float(frame[:, 2].min()) - config.min_airframe_clearance] = False
    if support and len(grid):
        ok &= _airframe_clear(scene, support, grid, yaws, config)
    return ok


def _airframe_clear(scene: CollisionScene, support: Support, grid: FloatArray, yaws: FloatArray,
                    config: HoverConfig) -> BoolArray:
    """(Y, G) whether the airframe stays ``min_airframe_clearance`` away from the support with
    the object at each yaw and grid position."""
    pts = scene.airframe_points()
    out = np.ones((len(yaws), len(grid)), dtype=bool)
    if not len(pts):
        return out
    if all(sh.kind == "halfspace" for sh in support.shapes):
        # linear: the lowest airframe point along each plane's normal, for every yaw at once
        for sh in support.shapes:
            n_obj, o = sh.normal, sh.T_object_shape[:3, 3]
            for yi, yaw in enumerate(yaws):
                n_body = _rz(float(yaw)) @ n_obj
                d = float(np.min(pts @ n_body)) - grid @ n_body - float(n_obj @ o)
                out[yi] &= d >= config.min_airframe_clearance
        return out
    for yi, yaw in enumerate(yaws):
        R = _rz(float(yaw))
        # airframe points in the object frame: R^T (p - t) for every grid translation t
        local = (pts[None, :, :] - grid[:, None, :]) @ R
        d = support.signed_distance(local.reshape(-1, 3)).reshape(len(grid), len(pts))
        out[yi] = d.min(axis=1) >= config.min_airframe_clearance
    return out


# --- fine screening and plans --------------------------------------------------------------------


@dataclass(frozen=True)
class _FinePose:
    xyz_yaw: tuple[float, float, float, float]
    screened: float
    predicted: dict[str, float]
    pose_score: float
    check: GraspPlan


def _fine(robot: Robot, models: dict[str, _ArmModel], items: dict[str, _Items], together: _Together,
          arms: Sequence[str], grid: FloatArray, yaws: FloatArray, coarse: FloatArray, config: HoverConfig,
          planner: PlannerConfig, pose_score: Callable[[Robot, Transform], float] | None,
          scene: CollisionScene, db: GraspDatabase, support: Support | None, q: FloatArray) -> list[_FinePose]:
    """Screen the neighbourhood of the best coarse poses exactly (the items' own positions, not
    their grid cells), keep the most robust fine pose of each, check it with the planner on the
    grasps the screening predicts there, and return them best first as the final ranking ranks
    full plans (dual grasps times the pose score, then the best cost on common scales)."""
    seeds = _distinct_best(coarse, grid, yaws, config.seeds, config.coarse_step)
    # the fine grid spans the coarse cell around each seed (at least one fine step either side)
    half = max(1, int(round(config.coarse_step / config.step)) // 2)
    span = np.arange(-half, half + 1)
    offsets = np.stack(np.meshgrid(span, span, span, indexing="ij"), axis=-1).reshape(-1, 3)
    found: list[_FinePose] = []
    for yi, gi in seeds:
        fine_yaws = yaws[yi] + np.array([-0.5, 0.0, 0.5]) * config.yaw_step
        positions = grid[gi] + offsets * config.step
        allowed = _allowed_poses(scene, db, support, positions, fine_yaws, config)
        duals = np.zeros((len(fine_yaws), len(positions)))
        values = []
        for k, yaw in enumerate(fine_yaws):
            L = {arm: _exact_values(models[arm], items[arm], float(yaw), positions, config, planner)[0]
                 for arm in arms}
            duals[k] = _duals(L, arms, together.at(float(yaw)))
            values.append(L)
        duals[~allowed] = 0.0
        robust = _neighbourhood_min(duals, offsets)
        factors = np.ones_like(robust)
        if pose_score is not None:
            # the most robust fine pose the score allows (its best may be out of the camera's view)
            for kk, gg in zip(*np.nonzero(robust > 0)):
                T_kg = make_transform(_rz(float(fine_yaws[kk])), positions[gg])
                factors[kk, gg] = _pose_factor(pose_score, robot, T_kg)
        k, g = (int(v) for v in np.unravel_index(int(np.argmax(robust * factors)), robust.shape))
        if robust[k, g] * factors[k, g] <= 0:
            continue
        factor = float(factors[k, g])
        T = make_transform(_rz(float(fine_yaws[k])), positions[g])
        at = {a: values[k][a][g] for a in arms}
        # what the lookups cannot see (the IK's own convergence, the forearms meeting each other:
        # measured on the 6-DoF arms, 88 % of the pairs of feasible grasps collide, at any
        # distance of their TCPs) the planner itself checks, on the predicted grasps only
        only = {a: items[a].candidate[at[a] > 0] for a in arms}
        check = _plan(robot, db, T, q, planner, scene, arms, time.perf_counter(), only)
        x, y, z = (float(v) for v in positions[g])
        found.append(_FinePose((x, y, z, float(np.mod(fine_yaws[k], 2 * np.pi))), float(robust[k, g] * factor),
                               {a: float(at[a].sum()) for a in arms}, factor, check))
    costs = _common_costs([f.check for f in found], planner)
    order = sorted(range(len(found)), key=lambda i: (-len(found[i].check) * found[i].pose_score, costs[i][0]))
    return [found[i] for i in order]


def _common_costs(plans: Sequence[GraspPlan | None], planner: PlannerConfig) -> list[tuple[float, int]]:
    """Per plan, the best cost of its grasps with ε and the task metric normalised by their best
    over all the plans (each plan normalises by its own best, so its own costs do not compare
    across plans), and which grasp that is (``(inf, -1)`` without one)."""
    grasps = [g for p in plans if p is not None for g in p.grasps]
    eps_ref = max((g.ferrari_canny for g in grasps), default=0.0) or 1e-12
    task_ref = max((g.task for g in grasps), default=0.0) or 1e-12
    out = []
    for p in plans:
        if p is None or not p.grasps:
            out.append((float("inf"), -1))
            continue
        costs = [-planner.weight_epsilon * g.ferrari_canny / eps_ref - planner.weight_task * g.task / task_ref
                 + planner.weight_closeness * g.closeness for g in p.grasps]
        k = int(np.argmin(costs))
        out.append((float(costs[k]), k))
    return out


def _neighbourhood_min(values: FloatArray, offsets: IntArray) -> FloatArray:
    """(Y, P) the smallest value over each position and its face neighbours on the fine grid
    (those inside the block), at the same yaw."""
    index = {tuple(o): i for i, o in enumerate(offsets.tolist())}
    out = values.copy()
    for i, o in enumerate(offsets.tolist()):
        for axis in range(3):
            for d in (-1, 1):
                n = list(o)
                n[axis] += d
                j = index.get(tuple(n))
                if j is not None:
                    out[:, i] = np.minimum(out[:, i], values[:, j])
    return out


def _exact_values(model: _ArmModel, it: _Items, yaw: float, positions: FloatArray, config: HoverConfig,
                  planner: PlannerConfig) -> tuple[np.ndarray, IntArray]:
    """(P, n) each item's predicted feasibility for one arm at object positions ``positions``
    (P, 3) and ``yaw``, from the capability map at the items' own points; and (P, n) for a
    reduced arm the closing-table entry of the approach that holds (-1: none, or a full-pose
    arm). Only the items whose gripper can be there at all (``clear``) are looked up."""
    R = _rz(yaw)
    P, n = len(positions), len(it.candidate)
    d = planner.approach_distance
    ok = np.zeros((P, n), dtype=bool)
    if model.full:
        for f in range(len(it.points)):
            k = np.flatnonzero(it.clear[f])
            if not len(k):
                continue
            a = np.broadcast_to(it.approach[k] @ R.T, (P, len(k), 3)).reshape(-1, 3)
            pts = (positions[:, None, :] + (it.points[f, k] @ R.T)[None]).reshape(-1, 3)
            x = np.broadcast_to(it.x_axis[f, k] @ R.T, (P, len(k), 3)).reshape(-1, 3)
            hit = model.query.reaches(pts, a, x) & model.query.reaches(pts - d * a, a, x)
            ok[:, k] |= hit.reshape(P, len(k))
        return ok.astype(np.float32), np.full((P, n), -1, dtype=np.int64)
    chosen = np.full((P, n), -1, dtype=np.int64)
    k = np.flatnonzero(it.clear[0])
    if not len(k):
        return ok.astype(np.float32), chosen
    mid = (positions[:, None, :] + (it.points[0, k] @ R.T)[None]).reshape(-1, 3)
    app, valid = model.exact.approaches(mid, _K_APPROACHES)                                # (P m, K, 3) body
    rows, cols = np.nonzero(valid)
    valid[rows, cols] = model.exact.reachable(mid[rows] - d * app[rows, cols])   # the approaching position
    assert it.hold_bins is not None
    b = it.hold_bins.index((app @ R).reshape(-1, 3)).reshape(P, len(k), -1)                # object-frame bins
    entry = np.where(valid.reshape(P, len(k), -1), it.entry[k[None, :, None], b], -1)
    first = np.argmax(entry >= 0, axis=2)
    chosen[:, k] = np.take_along_axis(entry, first[..., None], axis=2)[..., 0]
    return (chosen >= 0).astype(np.float32), chosen


def _planned(robot: Robot, db: GraspDatabase, scene: CollisionScene, q: FloatArray, planner: PlannerConfig,
             f: _FinePose) -> HoverPose:
    x, y, z, yaw = f.xyz_yaw
    T = make_transform(_rz(yaw), [x, y, z])
    plan = plan_grasps(robot, db, T, q, planner, scene=scene)
    return HoverPose(T_body_object=T, xyz_yaw=f.xyz_yaw, dual_grasps=len(plan), best_cost=np.inf, ferrari_canny=0.0,
                     task=0.0, screened=f.screened, predicted=f.predicted, checked=len(f.check),
                     pose_score=f.pose_score, plan=plan)


def _ranked(poses: list[HoverPose], planner: PlannerConfig) -> list[HoverPose]:
    """The planned poses with their best cost on common (ε, task) scales, ranked by dual grasps
    (times their pose score), then that cost."""
    out = []
    for p, (cost, k) in zip(poses, _common_costs([p.plan for p in poses], planner)):
        if k < 0 or p.plan is None:
            out.append(p)
            continue
        best = p.plan.grasps[k]
        out.append(replace(p, best_cost=cost, ferrari_canny=best.ferrari_canny, task=best.task))
    out.sort(key=lambda h: (-h.dual_grasps * h.pose_score, h.best_cost))
    return out


def _rz(yaw: float) -> FloatArray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose_factor(pose_score: Callable[[Robot, Transform], float], robot: Robot, T: Transform) -> float:
    factor = float(pose_score(robot, T))
    if not np.isfinite(factor) or factor < 0:
        raise ConfigError("pose_score", f"must return a finite factor >= 0, got {factor}")
    return factor


def _scored_coarse(robot: Robot, coarse: FloatArray, grid: FloatArray, yaws: FloatArray,
                   pose_score: Callable[[Robot, Transform], float]) -> FloatArray:
    """The coarse predictions times ``pose_score`` at every pose that has some (the others stay 0)."""
    out = coarse.copy()
    for yi, gi in zip(*np.nonzero(coarse > 0)):
        out[yi, gi] *= _pose_factor(pose_score, robot, make_transform(_rz(float(yaws[yi])), grid[gi]))
    return out


def _distinct_best(score: FloatArray, grid: FloatArray, yaws: FloatArray, n: int,
                   step: float) -> list[tuple[int, int]]:
    """The ``n`` best (yaw, position) cells, none within two steps and a yaw step of a better one."""
    order = np.argsort(-score, axis=None, kind="stable")
    picks: list[tuple[int, int]] = []
    n_yaw = len(yaws)
    for flat in order:
        yi, gi = (int(v) for v in np.unravel_index(flat, score.shape))
        if score[yi, gi] <= 0 or len(picks) >= n:
            break
        near = any(min(abs(yi - yj), n_yaw - abs(yi - yj)) <= 1
                   and np.max(np.abs(grid[gj] - grid[gi])) < 2 * step - 1e-9 for yj, gj in picks)
        if not near:
            picks.append((yi, gi))
    return picks


__all__ = [
    "REASONS",
    "ArmFeasibleSet",
    "ArmGrasp",
    "GraspPlan",
    "HoverConfig",
    "HoverPose",
    "HoverSearch",
    "PlannedGrasp",
    "PlannerConfig",
    "arm_reach",
    "plan_grasps",
    "scene_for",
    "search_hover",
]
