"""The MuJoCo world of a grasp: robot from its Pinocchio model, object, support, UAV base.

This is the only module of graspkit that imports ``mujoco``. :class:`PhysicsWorld` builds an
``MjSpec`` from graspkit's own types and compiles it:

- **Robot.** One MuJoCo body per Pinocchio joint, placed by the joint placements of the model
  Pinocchio built from the URDF (fixed links are already merged by Pinocchio, their inertias
  summed), with that body's mass, centre of mass and inertia; hinge and slide joints with the URDF
  limits; the collision geometry of the URDF (the CoACD pieces of the bundled arms, boxes and
  meshes of the Panda) as convex geoms. The safe volume is virtual: it has no geom here (the
  episode measures it kinematically, as the kinematic simulator does).
- **Arm joints** are smart servos (:class:`ServoModel`): MuJoCo's PID actuator with the set-point
  slewed at the URDF velocity limit, the torque clipped at the URDF effort limit, proportional gain
  ``effort / saturation_error``, critically damped, an integral term (a servo's own loop removes the
  gravity droop) and the geared motor's reflected inertia as joint armature.
- **Grippers.** An arm's finger joints are coupled by a joint equality (one motor drives a
  symmetric mechanism) and driven by one position actuator slewed at the finger velocity limit and
  clipped at ``n_fingers × grip_force``, so each pad presses with at most ``grip_force`` [N] once it
  is ``finger_saturation`` past first contact; the default force is the fingers' URDF effort limit.
- **Object.** A free body of the object's convex pieces (the committed CoACD decomposition, else its
  hull), with the database's mass and centre of mass and the mesh's inertia scaled to that mass.
- **Support.** The static shapes of :mod:`graspkit.support` (plane, cylinder, box, mesh) placed
  at the object's initial pose.
- **UAV base.** An aerial robot's root body has a free joint, is welded to a mocap body that the
  caller moves along the prescribed trajectory, and is gravity-compensated (the thrust carries the
  airframe; the weld carries the arms, the object and the inertial loads). A fixed-base arm's root
  is the world.

Contacts: robot–object, robot–support and object–support. Robot–robot contacts are off (the servo
keeps the arms apart and out of the airframe; the episode measures that kinematically).
Friction μ on every geom (contacts take the larger of the two geoms' values, so all equal μ);
contacts with the object have ``condim`` 4 with the quality model's torsional coefficient, the soft
finger of :mod:`graspkit.quality`. Solver settings are :class:`PhysicsConfig`'s (why each value:
``docs/physics.md``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from graspkit.errors import ConfigError
from graspkit.physics.config import Contacts, ObjectBody, PhysicsConfig, ServoModel
from graspkit.robot import Robot
from graspkit.transforms import check_transform, make_transform, quaternion_to_matrix
from graspkit.typed import FloatArray, Transform

#: contact filter bits: robot geoms touch the object and the support, the object touches the
#: support, nothing touches itself (contype & conaffinity, MuJoCo's rule)
_ROBOT, _OBJECT, _SUPPORT = 1, 2, 4
_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
_UAV_TARGET = "uav_target"
#: a position loop counts as saturated when its proportional force exceeds its bound this many
#: times: to switch to the hold's coarse step, and to stay on it (``hold_substeps``)
_HOLD_ENTER, _HOLD_STAY = 1.2, 1.0
_OBJECT_BODY = "object"


def _wxyz(R: FloatArray) -> FloatArray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


def _pose(element: Any, T: Transform) -> None:
    element.pos = np.asarray(T[:3, 3], dtype=float)
    element.quat = _wxyz(T[:3, :3])


def _se3(M: Any) -> Transform:
    return np.asarray(M.homogeneous, dtype=float)


_HINGE = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
_SLIDE = {"JointModelPX": (1.0, 0.0, 0.0), "JointModelPY": (0.0, 1.0, 0.0), "JointModelPZ": (0.0, 0.0, 1.0)}


class PhysicsWorld:
    """A compiled MuJoCo model and data of one robot, object and support (module docstring).

    Args:
        robot: the robot.
        obj: the object body, or None (an empty world, e.g. to test the robot model).
        T_world_object: (4, 4) initial object pose.
        support: a :class:`~graspkit.support.Support` (shapes in the object frame) or None.
        T_world_body: (4, 4) initial pose of the robot's root (the UAV body, or the arm's base).
        q0: (nq,) initial joints (default ``robot.home``).
        config: contact and solver settings.
        floating: the root is a UAV welded to a mocap trajectory (default: the robot has a safe
            volume, i.e. an airframe); False: the root is fixed to the world.
        quality_mu: the quality model's ``(mu, soft_mu)`` used when the config leaves them None.
    """

    def __init__(
        self,
        robot: Robot,
        obj: ObjectBody | None,
        T_world_object: Any = None,
        *,
        support: Any = None,
        T_world_body: Any = None,
        q0: Any = None,
        config: PhysicsConfig | None = None,
        floating: bool | None = None,
        quality_mu: tuple[float, float] = (0.5, 0.0),
    ) -> None:
        self.robot = robot
        self.config = config or PhysicsConfig()
        self.floating = bool(robot.safe_volume_links) if floating is None else bool(floating)
        self.mu = float(quality_mu[0] if self.config.mu is None else self.config.mu)
        self.torsional = float(quality_mu[1] if self.config.torsional is None else self.config.torsional)
        self.T_world_body0 = np.eye(4) if T_world_body is None else check_transform(T_world_body, "T_world_body")
        self.T_world_object0 = np.eye(4) if T_world_object is None else check_transform(T_world_object, "T_world_object")
        self.obj = obj
        q0 = robot.home if q0 is None else robot.check_q(q0, "q0")
        spec = self._build_spec(obj, support)
        try:
            self.model = spec.compile()
        except ValueError as exc:
            raise ConfigError("PhysicsWorld", f"MuJoCo refused the model of {robot.name}: {exc}") from None
        self.data = mujoco.MjData(self.model)
        self._index()
        self.reset(q0)

    # --- building ---------------------------------------------------------------------------------

    def _build_spec(self, obj: ObjectBody | None, support: Any) -> Any:
        cfg = self.config
        spec = mujoco.MjSpec()
        spec.modelname = f"graspkit_{self.robot.name}"
        spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
        spec.compiler.degree = False  # joint ranges in radians, as the URDF
        opt = spec.option
        opt.timestep = cfg.timestep
        opt.cone = _CONES[cfg.cone]
        opt.impratio = cfg.impratio
        opt.noslip_iterations = int(cfg.noslip_iterations)
        opt.iterations = int(cfg.iterations)
        # implicit in the joint damping and actuator velocity terms: stiff servos stay stable
        opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        self._spec_robot(spec)
        if obj is not None:
            self._spec_object(spec, obj)
        if support is not None:
            self._spec_support(spec, support)
        return spec

    def _geom_defaults(self, geom: Any, kind: int) -> None:
        geom.friction = [self.mu, self.torsional, 0.0]
        if kind == _ROBOT:
            geom.contype, geom.conaffinity, geom.condim = _ROBOT, 0, 3
        elif kind == _OBJECT:
            geom.contype, geom.conaffinity, geom.condim = _OBJECT, _ROBOT | _SUPPORT, 4
        else:
            geom.contype, geom.conaffinity, geom.condim = _SUPPORT, _ROBOT | _OBJECT, 3

    def _spec_robot(self, spec: Any) -> None:
        robot, model = self.robot, self.robot.model
        cfg, servo = self.config, self.config.servo
        root = spec.worldbody.add_body(name=model.names[0] if model.names[0] != "universe" else "body")
        root.name = "robot_root"
        _pose(root, self.T_world_body0)
        bodies = {0: root}
        self._set_inertia(root, model.inertias[0], minimum=1e-3)
        if self.floating:
            root.add_freejoint(name="uav_free")
            root.gravcomp = 1.0  # the thrust carries the airframe itself
            target = spec.worldbody.add_body(name=_UAV_TARGET, mocap=True)
            _pose(target, self.T_world_body0)
            weld = spec.add_equality(name="uav_weld", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                                     name1=root.name, name2=_UAV_TARGET)  # fmt: skip
            weld.data[:11] = [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1]
            weld.solref = [cfg.weld_timeconst, 1.0]
        fingers = {j for a in robot.arm_names for j in robot.arm(a).finger_joints}
        for j in range(1, model.njoints):
            parent = bodies[int(model.parents[j])]
            name = model.names[j]
            body = parent.add_body(name=f"link_{name}")
            _pose(body, _se3(model.jointPlacements[j]))
            self._set_inertia(body, model.inertias[j], minimum=1e-4)
            jm = model.joints[j]
            short = jm.shortname()
            if short in _HINGE or short == "JointModelRevoluteUnaligned":
                kind, fixed = mujoco.mjtJoint.mjJNT_HINGE, _HINGE.get(short)
            elif short in _SLIDE or short == "JointModelPrismaticUnaligned":
                kind, fixed = mujoco.mjtJoint.mjJNT_SLIDE, _SLIDE.get(short)
            else:
                raise ConfigError(f"joint {name}", f"{short} is not supported by the physics (hinge or slide joints only)")
            axis = list(fixed) if fixed is not None else [float(a) for a in np.asarray(jm.extract().axis).ravel()]
            iq = jm.idx_q
            lo, hi = float(model.lowerPositionLimit[iq]), float(model.upperPositionLimit[iq])
            joint = body.add_joint(name=name, type=kind, axis=axis)
            if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
                joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
                joint.range = [lo, hi]
                # a stiff end stop (the default 0.02 s lets a servo at full torque 0.02 rad past it)
                joint.solref_limit = [cfg.limit_timeconst, 1.0]
            joint.armature = servo.finger_armature if name in fingers else servo.armature
            bodies[j] = body
        # the arms' TCP and base frames as sites (what the episode and the tests compare)
        for name in sorted({f for a in robot.arm_names for f in (robot.arm(a).tcp_frame, robot.arm(a).base_frame)}):
            frame = model.frames[robot.frame_id(name)]
            site = bodies[int(frame.parentJoint)].add_site(name=f"frame_{name}")
            _pose(site, _se3(frame.placement))
        safe = set(robot.safe_volume_links)
        for k, g in enumerate(robot.collision_model.geometryObjects):
            if robot.model.frames[g.parentFrame].name in safe:
                continue
            self._add_robot_geom(spec, bodies[int(g.parentJoint)], g, k)
        self._spec_actuators(spec)

    @staticmethod
    def _set_inertia(body: Any, inertia: Any, minimum: float) -> None:
        body.explicitinertial = True
        mass = float(inertia.mass)
        J = np.asarray(inertia.inertia, dtype=float)
        if mass < minimum:  # a massless link (a frame holder): MuJoCo needs mass on moving bodies
            mass, J = minimum, np.eye(3) * minimum * 1e-4
        body.mass = mass
        body.ipos = np.asarray(inertia.lever, dtype=float)
        body.fullinertia = [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]

    def _add_robot_geom(self, spec: Any, body: Any, g: Any, k: int) -> None:
        shape = g.geometry
        T = _se3(g.placement)
        kind = type(shape).__name__
        geom = body.add_geom(name=f"robot_{k}_{g.name}")
        if kind == "Box":
            geom.type = mujoco.mjtGeom.mjGEOM_BOX
            geom.size = np.asarray(shape.halfSide, dtype=float)
        elif kind == "Cylinder":
            geom.type = mujoco.mjtGeom.mjGEOM_CYLINDER
            geom.size = [float(shape.radius), float(shape.halfLength), 0.0]
        elif kind == "Sphere":
            geom.type = mujoco.mjtGeom.mjGEOM_SPHERE
            geom.size = [float(shape.radius), 0.0, 0.0]
        elif kind == "Capsule":
            geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE
            geom.size = [float(shape.radius), float(shape.halfLength), 0.0]
        elif hasattr(shape, "vertices"):
            V = np.asarray(shape.vertices(), dtype=float)
            mesh = spec.add_mesh(name=f"robot_mesh_{k}")
            mesh.uservert = V.ravel().tolist()
            geom.type = mujoco.mjtGeom.mjGEOM_MESH
            geom.meshname = mesh.name
        else:
            raise ConfigError(f"collision geometry {g.name}", f"{kind} is not supported by the physics")
        _pose(geom, T)
        self._geom_defaults(geom, _ROBOT)

    def _spec_actuators(self, spec: Any) -> None:
        robot, model = self.robot, self.robot.model
        cfg, servo = self.config, self.config.servo
        for arm in robot.arm_names:
            for name in robot.arm(arm).joints:
                jid = robot.joint_id(name)
                iv = model.joints[jid].idx_v
                effort = float(model.effortLimit[iv])
                if not (np.isfinite(effort) and effort > 0):
                    raise ConfigError(f"joint {name}", "needs a positive URDF effort limit to model its servo")
                kp = effort / servo.saturation_error
                ki = kp / servo.integral_time
                act = spec.add_actuator(name=f"servo_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
                # MuJoCo clamps the integral state [rad s]: imax · ki is the largest integral torque
                act.set_to_pid(kp=kp, dampratio=servo.damping_ratio, ki=ki,
                               imax=servo.integral_share * effort / ki, slewmax=float(model.velocityLimit[iv]),
                               ctrlspec=int(mujoco.mjtCtrlInput.mjINPUT_POS))  # fmt: skip
                act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
                act.forcerange = [-effort, effort]
            fingers = robot.arm(arm).finger_joints
            if not fingers:
                continue
            for other in fingers[1:]:
                eq = spec.add_equality(name=f"couple_{other}", type=mujoco.mjtEq.mjEQ_JOINT,
                                       objtype=mujoco.mjtObj.mjOBJ_JOINT, name1=other, name2=fingers[0])  # fmt: skip
                eq.data[:5] = [0, 1, 0, 0, 0]
            iv = model.joints[robot.joint_id(fingers[0])].idx_v
            force = self.grip_force(arm) * len(fingers)
            # the coupled fingers' inertia: their links and drives
            inertia = sum(float(model.inertias[robot.joint_id(f)].mass) + servo.finger_armature for f in fingers)
            # the position gain is explicit in MuJoCo's integrators: keep ω h <= 1 (a 100 N Panda
            # finger at 5 mm would be at ω h ≈ 2, unstable); the bound is then reached farther in
            kp = min(force / servo.finger_saturation, inertia / cfg.timestep**2)
            act = spec.add_actuator(name=f"gripper_{arm}", target=fingers[0], trntype=mujoco.mjtTrn.mjTRN_JOINT)
            # ki = 0: a pure position loop; the bound is the force, not a position
            act.set_to_pid(kp=kp, dampratio=servo.finger_damping_ratio,
                           slewmax=float(model.velocityLimit[iv]), ctrlspec=int(mujoco.mjtCtrlInput.mjINPUT_POS))  # fmt: skip
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-force, force]

    def grip_force(self, arm: str) -> float:
        """The force bound of one finger pad of ``arm`` [N] (the config's, else the URDF effort)."""
        if self.config.grip_force is not None:
            return float(self.config.grip_force)
        fingers = self.robot.arm(arm).finger_joints
        if not fingers:
            return 0.0
        iv = self.robot.model.joints[self.robot.joint_id(fingers[0])].idx_v
        return float(self.robot.model.effortLimit[iv])

    def _spec_object(self, spec: Any, obj: ObjectBody) -> None:
        body = spec.worldbody.add_body(name=_OBJECT_BODY)
        _pose(body, self.T_world_object0)
        body.add_freejoint(name="object_free")
        body.explicitinertial = True
        body.mass = obj.mass
        body.ipos = np.asarray(obj.center_of_mass, dtype=float)
        J = np.asarray(obj.inertia, dtype=float)
        body.fullinertia = [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]
        for k, V in enumerate(obj.pieces):
            mesh = spec.add_mesh(name=f"object_mesh_{k}")
            mesh.uservert = np.asarray(V, dtype=float).ravel().tolist()
            geom = body.add_geom(name=f"object_{k}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name)
            self._geom_defaults(geom, _OBJECT)

    def _spec_support(self, spec: Any, support: Any) -> None:
        for k, s in enumerate(support.shapes):
            T = self.T_world_object0 @ np.asarray(s.T_object_shape)
            geom = spec.worldbody.add_geom(name=f"support_{k}")
            if s.kind == "halfspace":
                geom.type, geom.size = mujoco.mjtGeom.mjGEOM_PLANE, [0.0, 0.0, 1.0]
            elif s.kind == "cylinder":
                geom.type, geom.size = mujoco.mjtGeom.mjGEOM_CYLINDER, [s.size[0], s.size[1] / 2, 0.0]
            elif s.kind == "box":
                geom.type, geom.size = mujoco.mjtGeom.mjGEOM_BOX, np.asarray(s.size, dtype=float) / 2
            else:  # MuJoCo collides with a mesh's convex hull (docs/physics.md)
                mesh = spec.add_mesh(name=f"support_mesh_{k}")
                mesh.uservert = np.asarray(s.vertices, dtype=float).ravel().tolist()
                geom.type, geom.meshname = mujoco.mjtGeom.mjGEOM_MESH, mesh.name
            _pose(geom, T)
            self._geom_defaults(geom, _SUPPORT)

    # --- indices -----------------------------------------------------------------------------------

    def _index(self) -> None:
        m, robot = self.model, self.robot
        self._sites: dict[str, int] = {}
        self._qadr = np.empty(robot.nq, dtype=np.int64)
        self._dadr = np.empty(robot.nq, dtype=np.int64)
        for name in robot.joint_names:
            jm = robot.model.joints[robot.joint_id(name)]
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            self._qadr[jm.idx_q] = m.jnt_qposadr[jid]
            self._dadr[jm.idx_q] = m.jnt_dofadr[jid]
        self._arm_act: list[int] = []
        self._arm_q: list[int] = []
        for arm in robot.arm_names:
            for name in robot.arm(arm).joints:
                self._arm_act.append(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"servo_{name}"))
                self._arm_q.append(int(robot.model.joints[robot.joint_id(name)].idx_q))
        self._grip_act = {a: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"gripper_{a}") for a in robot.arm_names}
        # an actuator's control input (the position reference) sits at its ctrladr
        self._arm_act_a = np.asarray(m.actuator_ctrladr[self._arm_act], dtype=np.int64)
        # the position loops (for hold_substeps): actuator, joint qpos address, kp, force bound and
        # the inertia its gain was built for (a gripper: its coupled fingers and drives)
        loops: list[tuple[int, int, float, float, float]] = []
        for a in range(m.nu):
            jnt = int(m.actuator_trnid[a, 0])
            kp = -float(m.actuator_biasprm[a, 1])  # a PID actuator's bias is -kp q - kv qdot
            dofs = [int(m.jnt_dofadr[jnt])]
            for arm, g in self._grip_act.items():
                if g == a:
                    dofs = [int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f)])
                            for f in robot.arm(arm).finger_joints]  # fmt: skip
            loops.append((a, int(m.jnt_qposadr[jnt]), kp, float(m.actuator_forcerange[a, 1]),
                          float(np.sum(m.dof_M0[dofs]))))  # fmt: skip
        self._pos_act = np.array([x[0] for x in loops], dtype=np.int64)
        self._pos_qadr = np.array([x[1] for x in loops], dtype=np.int64)
        self._pos_kp = np.array([x[2] for x in loops], dtype=float)
        self._pos_force = np.array([x[3] for x in loops], dtype=float)
        self._pos_inertia = np.array([x[4] for x in loops], dtype=float)
        self._contact_timeconst = float(np.min(m.geom_solref[:, 0])) if m.ngeom else np.inf
        self._arm_q_a = np.asarray(self._arm_q, dtype=np.int64)
        self.root_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot_root")
        self.object_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, _OBJECT_BODY)
        self._mocap = int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, _UAV_TARGET)]) if self.floating else -1
        # which finger (arm, index) each robot geom belongs to, for the contact readout
        self._finger_keys: list[tuple[str, int]] = []
        self._finger_slot = np.full(m.nbody, -1, dtype=np.int64)
        for arm in robot.arm_names:
            for i, name in enumerate(robot.arm(arm).finger_joints):
                self._finger_slot[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"link_{name}")] = len(self._finger_keys)
                self._finger_keys.append((arm, i))
        self._geom_kind = np.asarray(m.geom_contype, dtype=np.int64).copy()
        # the contact readout sums normal forces into bins: 0 object–support, 1 robot–support,
        # 2 robot–object other than a pad, 3 + slot a finger pad on the object. A geom's code is
        # 0 support, 1 object, 2 robot, 3 + slot a pad; a contact's bin is ``_contact_bin[code1, code2]``
        n_pads = len(self._finger_keys)
        pad = self._finger_slot[np.asarray(m.geom_bodyid)]
        code = np.where(self._geom_kind == _SUPPORT, 0, np.where(self._geom_kind == _OBJECT, 1, 2))
        code = np.where((code == 2) & (pad >= 0), 3 + pad, code)
        size = 3 + n_pads
        table = np.zeros((size, size), dtype=np.int64)
        for c in range(2, size):  # robot and pads: on the support, on the object
            table[c, 0] = table[0, c] = 1
            table[c, 1] = table[1, c] = c
        self._contact_code = code.astype(np.int64)
        self._contact_bin = table

    # --- state ----------------------------------------------------------------------------------------

    def reset(self, q0: Any = None, *, T_world_body: Any = None, T_world_object: Any = None) -> None:
        """Back to the initial poses at rest, with joints ``q0`` (default ``robot.home``), the
        UAV at ``T_world_body`` (default its initial pose; a fixed base stays where it was built)
        and the object at ``T_world_object`` (default its initial pose; the support stays)."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        q0 = self.robot.home if q0 is None else self.robot.check_q(q0, "q0")
        d.qpos[self._qadr] = q0
        if self.floating:
            T_wb = self.T_world_body0 if T_world_body is None else check_transform(T_world_body, "T_world_body")
            adr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "uav_free")]
            d.qpos[adr : adr + 3] = T_wb[:3, 3]
            d.qpos[adr + 3 : adr + 7] = _wxyz(T_wb[:3, :3])
            self.set_body_target(T_wb)
        if self.object_id >= 0:
            T_wo = self.T_world_object0 if T_world_object is None else check_transform(T_world_object, "T_world_object")
            adr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object_free")]
            d.qpos[adr : adr + 3] = T_wo[:3, 3]
            d.qpos[adr + 3 : adr + 7] = _wxyz(T_wo[:3, :3])
        # the servos start at rest on the initial joints (their set-point and integral states)
        self.set_arm_command(q0)
        for k, a in enumerate(self._arm_act):
            d.act[m.actuator_actadr[a]] = q0[self._arm_q[k]]
        for arm, a in self._grip_act.items():
            fingers = self.robot.finger_q_indices(arm)
            if a < 0:  # an arm without fingers (a bare UR5 flange)
                continue
            d.ctrl[m.actuator_ctrladr[a]] = q0[fingers[0]]
            d.act[m.actuator_actadr[a]] = q0[fingers[0]]
        mujoco.mj_forward(m, d)

    def set_arm_command(self, q_cmd: Any) -> None:
        """Set the arm servos' targets from a full configuration ``(nq,)`` (fingers ignored)."""
        self.data.ctrl[self._arm_act_a] = np.asarray(q_cmd, dtype=float)[self._arm_q_a]

    def set_gripper(self, arm: str, aperture: float | None) -> None:
        """Open the gripper of ``arm`` to ``aperture`` [m] (split evenly), or close it (None):
        the set-point goes to the closed limit and the actuator's force bound does the rest."""
        a = self._grip_act[arm]
        if a < 0:
            return
        fingers = self.robot.finger_q_indices(arm)
        lo = float(self.robot.lower[fingers[0]])
        target = lo if aperture is None else float(np.clip(aperture / len(fingers), lo, self.robot.upper[fingers[0]]))
        self.data.ctrl[self.model.actuator_ctrladr[a]] = target

    @property
    def weld_lead(self) -> float:
        """How far the weld lags its target [s] (a critically damped constraint lags ``2 τ``):
        a caller that knows the trajectory sets the target this far ahead."""
        # MuJoCo stiffens no constraint beyond two steps (its refsafe): at a coarse hold step
        # the weld's time constant is 2 h
        tau = max(self.config.weld_timeconst, 2.0 * float(self.model.opt.timestep))
        return 2.0 * tau if self.floating else 0.0

    def set_body_target(self, T_world_body: Transform) -> None:
        """Move the UAV's mocap target (floating robots; ignored for a fixed base)."""
        if self._mocap < 0:
            return
        self.data.mocap_pos[self._mocap] = T_world_body[:3, 3]
        self.data.mocap_quat[self._mocap] = _wxyz(T_world_body[:3, :3])

    def set_timestep(self, timestep: float) -> None:
        """Change the physics step [s]: at most the configured one (the episode fits it to its
        tick), or at most ``hold_timestep`` (a step :meth:`hold_substeps` chose)."""
        cap = max(self.config.timestep, self.config.hold_timestep or 0.0)
        if not (np.isfinite(timestep) and 0 < timestep <= cap + 1e-12):
            raise ConfigError("timestep", f"must be in (0, {cap}] s, got {timestep}")
        self.model.opt.timestep = float(timestep)

    def hold_substeps(self, dt: float) -> int:
        """Physics steps per control tick ``dt`` [s] for the state now, once the grippers hold.

        The fewest steps, not coarser than ``hold_timestep`` nor finer than ``timestep``, such that
        every position loop (arm servos, grippers) is either stable at the step, ``ω h <= 1`` with
        ``ω = sqrt(kp / m)`` on its joint's inertia (the rule the gripper gain is built with), or
        saturated: its proportional force above its force bound (by 20 % to switch to the coarse
        step, at all to keep it), so the actuator applies its bound and its gain does not act (a
        gripper squeezing the object); and every contact's time constant spans at least two steps.
        A loop that leaves saturation (a finger slipping shut) brings the fine step back at the
        next call. The weld and the end stops are then as stiff as MuJoCo allows at that step
        (``2 h``; ``weld_lead`` follows).
        """
        cfg = self.config
        fine = max(1, int(np.ceil(dt / cfg.timestep - 1e-9)))
        if cfg.hold_timestep is None:
            return fine
        m, d = self.model, self.data
        act = self._pos_act
        error = d.act[m.actuator_actadr[act]] - d.qpos[self._pos_qadr]
        fine_h = dt / fine
        margin = _HOLD_STAY if m.opt.timestep > fine_h * (1 + 1e-9) else _HOLD_ENTER
        saturated = self._pos_kp * np.abs(error) >= margin * self._pos_force
        omega = np.sqrt(self._pos_kp / self._pos_inertia)[~saturated]
        coarse = max(1, int(np.ceil(dt / cfg.hold_timestep - 1e-9)))
        for n in range(coarse, fine):
            h = dt / n
            if np.all(omega * h <= 1.0) and self._contact_timeconst >= 2.0 * h:
                return n
        return fine

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps; the poses read afterwards are those of the new state."""
        mujoco.mj_step(self.model, self.data, nstep=int(n))
        self._kinematics()

    def _kinematics(self) -> None:
        # mj_step computes the poses (xpos, sites) of the state it starts from, then integrates:
        # without this the body, object and TCP poses would lag the joints by one physics step
        # (3.7 ms: up to 0.5 mm of the oscillating body, a few mm of a moving arm)
        mujoco.mj_kinematics(self.model, self.data)

    def step_along(self, T_world_targets: Any) -> None:
        """One physics step per pose of ``T_world_targets`` ``(n, 4, 4)``, the UAV's mocap target
        moved to that pose before its step (a fixed base: ``n`` plain steps).

        The same steps as ``set_body_target`` then ``step()`` per pose, without their per-call
        overhead (the episode's inner loop: 9 steps per servo tick).
        """
        T = np.asarray(T_world_targets, dtype=float)
        m, d, k = self.model, self.data, self._mocap
        if k < 0:
            self.step(len(T))
            return
        pos = T[:, :3, 3]
        R = np.ascontiguousarray(T[:, :3, :3]).reshape(len(T), 9)
        quat = np.empty((len(T), 4))
        for i in range(len(T)):
            mujoco.mju_mat2Quat(quat[i], R[i])
        mocap_pos, mocap_quat = d.mocap_pos, d.mocap_quat
        for i in range(len(T)):
            mocap_pos[k] = pos[i]
            mocap_quat[k] = quat[i]
            mujoco.mj_step(m, d)
        self._kinematics()

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return float(self.data.time)

    def q(self) -> FloatArray:
        """Measured robot joints ``(nq,)`` in the Pinocchio order."""
        return np.array(self.data.qpos[self._qadr])

    def dq(self) -> FloatArray:
        """Measured robot joint velocities ``(nq,)`` [rad/s or m/s]."""
        return np.array(self.data.qvel[self._dadr])

    def frame_pose(self, name: str) -> Transform:
        """World pose of an arm's TCP or base frame (a site of the model)."""
        return self.frame_poses((name,))[0]

    def frame_poses(self, names: Sequence[str]) -> Transform:
        """World poses ``(n, 4, 4)`` of arms' TCP or base frames (sites of the model)."""
        sids = []
        for name in names:
            sid = self._sites.get(name)
            if sid is None:
                sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, f"frame_{name}")
                if sid < 0:
                    raise ConfigError("frame", f"{name!r} is not an arm TCP or base frame of {self.robot.name}")
                self._sites[name] = sid
            sids.append(sid)
        d = self.data
        return make_transform(d.site_xmat[sids].reshape(-1, 3, 3), d.site_xpos[sids])

    def body_pose(self, joint: str) -> Transform:
        """World pose of the body moved by the Pinocchio joint ``joint`` (its joint frame)."""
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f"link_{joint}")
        if bid < 0:
            raise ConfigError("joint", f"{joint!r} is not a joint of {self.robot.name}")
        return self._body_pose(bid)

    def set_q(self, q: Any) -> None:
        """Set the robot joints (positions only) and recompute the kinematics (no dynamics)."""
        self.data.qpos[self._qadr] = self.robot.check_q(q, "q")
        mujoco.mj_kinematics(self.model, self.data)

    def _body_pose(self, body: int) -> Transform:
        d = self.data
        return make_transform(np.asarray(d.xmat[body]).reshape(3, 3), np.asarray(d.xpos[body]))

    def T_world_body(self) -> Transform:
        """Actual pose of the robot's root [m]."""
        return self._body_pose(self.root_id)

    def T_world_object(self) -> Transform:
        """Actual object pose (the object frame, not its centre of mass)."""
        if self.object_id < 0:
            raise ConfigError("PhysicsWorld", "this world has no object")
        return self._body_pose(self.object_id)

    def object_velocity(self) -> FloatArray:
        """Object origin's world linear velocity (3,) [m/s] (from the free joint)."""
        m = self.model
        adr = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object_free")]
        return np.array(self.data.qvel[adr : adr + 3])

    def apply_object_force(self, force_world: Any) -> None:
        """Apply an external world force [N] at the object's centre of mass until changed."""
        self.data.xfrc_applied[self.object_id, :3] = np.asarray(force_world, dtype=float)
        self.data.xfrc_applied[self.object_id, 3:] = 0.0

    def contacts(self) -> Contacts:
        """The object's contacts now: per finger pad, with the support, and the largest force."""
        m, d = self.model, self.data
        n = int(d.ncon)
        if n == 0:
            return Contacts(finger={}, support=0.0, robot_support=0.0, robot_object=0.0, max_force=0.0)
        c = d.contact
        geom = c.geom
        if m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC:
            # an elliptic contact's rows are its normal force then its tangential forces (every
            # contact here has condim >= 3); a contact outside the constraint set has no rows
            adr = c.efc_address
            f = d.efc_force
            ok = adr >= 0
            if ok.all():
                fn, t1, t2 = f[adr], f[adr + 1], f[adr + 2]
            else:
                a = np.where(ok, adr, 0)
                fn, t1, t2 = (np.where(ok, f[a + i], 0.0) for i in range(3))
            total = np.sqrt(fn * fn + t1 * t1 + t2 * t2)
        else:
            f6 = np.zeros(6)
            fn, total = np.zeros(n), np.zeros(n)
            for i in range(n):
                mujoco.mj_contactForce(m, d, i, f6)
                fn[i], total[i] = abs(f6[0]), np.linalg.norm(f6[:3])
        code = self._contact_code
        bins = self._contact_bin[code[geom[:, 0]], code[geom[:, 1]]]
        sums = np.bincount(bins, weights=fn, minlength=len(self._contact_bin)).tolist()
        finger = {key: sums[3 + i] for i, key in enumerate(self._finger_keys) if sums[3 + i] > 0}
        return Contacts(finger=finger, support=sums[0], robot_support=sums[1], robot_object=sums[2],
                        max_force=float(total.max()))  # fmt: skip


def quaternion_pose(quat_wxyz: Any, pos: Any) -> Transform:
    """A transform from a MuJoCo ``(w, x, y, z)`` quaternion and a position."""
    q = np.asarray(quat_wxyz, dtype=float)
    return make_transform(quaternion_to_matrix(np.r_[q[1:], q[0]]), pos)


__all__ = ["Contacts", "ObjectBody", "PhysicsConfig", "PhysicsWorld", "ServoModel", "quaternion_pose"]
