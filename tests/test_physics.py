"""Physics: the MuJoCo model against Pinocchio, and physical sanity cases with analytic answers.

The gripper rig below is a small primitive-only robot (a root body and one or two grippers of box
pads) written into a temporary folder: friction, grip force and oscillation cases run on it in a
fraction of a simulated second to two seconds each.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from graspkit.errors import ConfigError
from graspkit.physics import ObjectBody, PhysicsConfig, PhysicsWorld
from graspkit.robot import load_robot
from graspkit.scenario import UavMotion
from graspkit.transforms import invert, log_so3, make_transform, pose_from_xyz_rpy

G = 9.81
PAD = (0.03, 0.01, 0.03)  # pad box (x, y thickness, z) [m]


def _rig(tmp_path: Path, sides: tuple[str, ...] = ("left",), grip_effort: float = 10.0) -> Path:
    """A root body with one gripper per side; fingers close along the TCP's y axis (body -x).

    The hand's yaw servo is the bundled arms' base yaw (1.5 N m, kp 30 N m/rad).
    """
    links = ["<link name='body'><inertial><mass value='1.0'/><inertia ixx='0.01' iyy='0.01' izz='0.01' "
             "ixy='0' ixz='0' iyz='0'/></inertial></link>"]
    joints = []
    arms = []
    for s, y in zip(sides, (0.12, -0.12)):
        links += [f"<link name='{s}_mount'/>",
                  f"<link name='{s}_hand'><inertial><mass value='0.1'/><inertia ixx='1e-4' iyy='1e-4' "
                  "izz='1e-4' ixy='0' ixz='0' iyz='0'/></inertial></link>", f"<link name='{s}_tcp'/>"]
        joints += [f"<joint name='{s}_mount_joint' type='fixed'><parent link='body'/><child link='{s}_mount'/>"
                   f"<origin xyz='0 {y} 0' rpy='0 0 1.5707963267949'/></joint>",
                   f"<joint name='{s}_yaw' type='revolute'><parent link='{s}_mount'/><child link='{s}_hand'/>"
                   "<axis xyz='0 0 1'/><limit lower='-1' upper='1' effort='1.5' velocity='1'/></joint>",
                   f"<joint name='{s}_tcp_joint' type='fixed'><parent link='{s}_hand'/><child link='{s}_tcp'/>"
                   "<origin xyz='0 0 -0.05'/></joint>"]
        for f, sign in (("a", -1), ("b", 1)):
            links.append(
                f"<link name='{s}_finger_{f}'><inertial><origin xyz='0 {sign * PAD[1] / 2} 0'/><mass value='0.02'/>"
                "<inertia ixx='1e-6' iyy='1e-6' izz='1e-6' ixy='0' ixz='0' iyz='0'/></inertial><collision>"
                f"<origin xyz='0 {sign * PAD[1] / 2} 0'/><geometry><box size='{PAD[0]} {PAD[1]} {PAD[2]}'/>"
                "</geometry></collision></link>")  # fmt: skip
            joints.append(
                f"<joint name='{s}_finger_{f}_joint' type='prismatic'><parent link='{s}_hand'/>"
                f"<child link='{s}_finger_{f}'/><origin xyz='0 0 -0.05'/><axis xyz='0 {sign} 0'/>"
                f"<limit lower='0' upper='0.05' effort='{grip_effort}' velocity='0.05'/></joint>")  # fmt: skip
        arms.append({"name": s, "joints": [f"{s}_yaw"], "tcp_frame": f"{s}_tcp", "base_frame": f"{s}_mount",
                     "finger_joints": [f"{s}_finger_a_joint", f"{s}_finger_b_joint"]})  # fmt: skip
    urdf = tmp_path / "rig.urdf"
    urdf.write_text("<robot name='rig'>" + "".join(links + joints) + "</robot>")
    home = {j: 0.0 for a in arms for j in a["joints"]}
    home.update({f: 0.03 for a in arms for f in a["finger_joints"]})
    (tmp_path / "rig.arms.json").write_text(json.dumps({"arms": arms, "home": home}))
    return urdf


def _box(size: tuple[float, float, float], mass: float) -> ObjectBody:
    half = np.asarray(size) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * half
    a, b, c = size
    inertia = mass / 12 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    return ObjectBody(name="box", pieces=(corners,), mass=mass, center_of_mass=np.zeros(3), inertia=inertia)


def _pinch(tmp_path: Path, *, mass: float, grip: float, mu: float = 0.5, sides: tuple[str, ...] = ("left",),
           size: tuple[float, float, float] = (0.04, 0.04, 0.04), config: PhysicsConfig | None = None,
           floating: bool = False) -> PhysicsWorld:  # fmt: skip
    """A box hanging between the pads of each gripper (no support), the grippers closed on it."""
    robot = load_robot(_rig(tmp_path, sides))
    config = replace(config or PhysicsConfig(), mu=mu, grip_force=grip)
    T_world_body = make_transform(translation=[0.0, 0.0, 1.0])
    tcp = robot.tcp_pose(robot.arm_names[0], robot.home)
    # the box centred between the pads of the grippers (the rig's TCPs sit at the same x and z)
    T_world_object = T_world_body @ make_transform(translation=[tcp[0, 3], 0.0 if len(sides) > 1 else tcp[1, 3], tcp[2, 3]])
    world = PhysicsWorld(robot, _box(size, mass), T_world_object, T_world_body=T_world_body, config=config,
                         floating=floating)  # fmt: skip
    # the pads start touching the box (else it falls before they close) and then squeeze
    q0 = robot.home.copy()
    for arm in robot.arm_names:
        q0[robot.finger_q_indices(arm)] = size[0] / 2
    world.reset(q0)
    for arm in robot.arm_names:
        world.set_gripper(arm, None)
    return world


def _settle(world: PhysicsWorld) -> None:
    """Let the grip build up (0.3 s) without gravity, then switch gravity on."""
    g = world.model.opt.gravity.copy()
    world.model.opt.gravity[:] = 0.0
    world.step(int(round(0.3 / world.model.opt.timestep)))
    world.model.opt.gravity[:] = g


TICK = 1.0 / 30.0  # the servo tick of the episodes [s]


def _hold_step(world: PhysicsWorld) -> None:
    """Switch to the physics step the episodes hold with (the rig's grip saturates: 4 per tick)."""
    n = world.hold_substeps(TICK)
    assert n == 4
    world.set_timestep(TICK / n)


def _drop(world: PhysicsWorld, seconds: float) -> float:
    """How far the object moved [m] in ``seconds`` with gravity on, after :func:`_settle`."""
    p0 = world.T_world_object()[:3, 3].copy()
    world.step(int(round(seconds / world.model.opt.timestep)))
    return float(np.linalg.norm(world.T_world_object()[:3, 3] - p0))


# --- the model against Pinocchio ------------------------------------------------------------------


@pytest.mark.parametrize("name", ["aerial_dual_arm_4dof", "aerial_dual_arm_6dof", "panda", "ur5"])
def test_model_has_pinocchios_masses_limits_and_frames(name: str) -> None:
    robot = load_robot(name)
    T_world_body = pose_from_xyz_rpy((0.3, -0.2, 1.0, 0.1, -0.05, 0.4))
    world = PhysicsWorld(robot, None, T_world_body=T_world_body)
    m = world.model
    import mujoco

    for j in range(1, robot.model.njoints):
        joint = robot.model.names[j]
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"link_{joint}")
        inertia = robot.model.inertias[j]
        assert m.body_mass[bid] == pytest.approx(max(inertia.mass, 1e-4), rel=1e-9)
        if inertia.mass > 1e-4:
            np.testing.assert_allclose(m.body_ipos[bid], inertia.lever, atol=1e-9)
            # MuJoCo stores principal moments and axes: rebuild the full tensor
            q = m.body_iquat[bid]
            Rq = np.zeros(9)
            mujoco.mju_quat2Mat(Rq, q)
            Rq = Rq.reshape(3, 3)
            np.testing.assert_allclose(Rq @ np.diag(m.body_inertia[bid]) @ Rq.T, inertia.inertia, atol=1e-9)
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)
        iq = robot.model.joints[j].idx_q
        np.testing.assert_allclose(m.jnt_range[jid], [robot.lower[iq], robot.upper[iq]], atol=1e-12)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = robot.random_configuration(rng)
        world.set_q(q)
        T_body_root = invert(world.T_world_body())
        for j in range(1, robot.model.njoints):
            joint = robot.model.names[j]
            pin_T = robot.frame_pose(joint, q) if robot.model.existFrame(joint) else None
            if pin_T is None:
                continue
            np.testing.assert_allclose(T_body_root @ world.body_pose(joint), pin_T, atol=1e-9)
        for arm in robot.arm_names:
            for frame in (robot.arm(arm).tcp_frame, robot.arm(arm).base_frame):
                np.testing.assert_allclose(T_body_root @ world.frame_pose(frame), robot.frame_pose(frame, q), atol=1e-9)


def test_actuators_take_the_urdf_effort_velocity_and_the_grip_force() -> None:
    robot = load_robot("aerial_dual_arm_4dof")
    world = PhysicsWorld(robot, None, config=PhysicsConfig(grip_force=7.0))
    import mujoco

    m = world.model
    for name in robot.arm("left").joints:
        a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"servo_{name}")
        iv = robot.model.joints[robot.joint_id(name)].idx_v
        np.testing.assert_allclose(m.actuator_forcerange[a], [-robot.model.effortLimit[iv], robot.model.effortLimit[iv]])
    a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "gripper_left")
    np.testing.assert_allclose(m.actuator_forcerange[a], [-14.0, 14.0])  # two coupled pads × 7 N
    assert PhysicsWorld(robot, None).grip_force("left") == 20.0  # the fingers' URDF effort


def test_bad_settings_name_the_field() -> None:
    with pytest.raises(ConfigError, match="cone"):
        PhysicsConfig(cone="square")
    with pytest.raises(ConfigError, match="weld_timeconst"):
        PhysicsConfig(timestep=0.01, weld_timeconst=0.01)
    with pytest.raises(ConfigError, match="grip_force"):
        PhysicsConfig(grip_force=-1.0)
    with pytest.raises(ConfigError, match="hold_timestep"):
        PhysicsConfig(hold_timestep=float("nan"))
    world = PhysicsWorld(load_robot("aerial_dual_arm_4dof"), None)
    with pytest.raises(ConfigError, match="'wrist' is not an arm TCP or base frame"):
        world.frame_poses(["left_tcp", "wrist"])
    with pytest.raises(ConfigError, match="timestep"):
        world.set_timestep(0.0086)  # coarser than hold_timestep


# --- physical sanity ---------------------------------------------------------------------------------


@pytest.mark.parametrize("hold_step", [False, True])
@pytest.mark.parametrize(("ratio", "holds"), [(1.25, True), (0.8, False)])
def test_critical_friction_two_pads_hold_above_and_slip_below_m_g(tmp_path: Path, ratio: float, holds: bool,
                                                                  hold_step: bool) -> None:  # fmt: skip
    """Two pads pressing with F hold a box of weight m g by friction iff 2 μ F >= m g (at the
    configured step and at the coarser one of the episodes' hold)."""
    mu, grip = 0.5, 6.0
    mass = 2 * mu * grip / (ratio * G)
    world = _pinch(tmp_path, mass=mass, grip=grip, mu=mu)
    _settle(world)
    contacts = world.contacts()
    # each pad presses with the bound
    assert contacts.finger[("left", 0)] == pytest.approx(grip, rel=0.05)
    assert contacts.finger[("left", 1)] == pytest.approx(grip, rel=0.05)
    if hold_step:
        _hold_step(world)
    moved = _drop(world, 0.5)
    if holds:
        assert moved < 1e-3
    else:
        # 20 % short: the box slides out at about 0.2 g (2.5 cm in 0.5 s)
        assert moved > 0.01


@pytest.mark.parametrize("hold_step", [False, True])
def test_a_well_held_box_creeps_less_than_a_millimetre_over_the_hold(tmp_path: Path, hold_step: bool) -> None:
    """Friction 4x the weight: MuJoCo's soft friction must not let the box creep out over 3 s."""
    world = _pinch(tmp_path, mass=0.2, grip=8.0, mu=0.5)
    _settle(world)
    if hold_step:
        _hold_step(world)
    assert _drop(world, 3.0) < 1e-3


@pytest.mark.parametrize("hold_step", [False, True])
def test_a_centred_dual_box_grasp_survives_2cm_1hz_oscillation(tmp_path: Path, hold_step: bool) -> None:
    world = _pinch(tmp_path, mass=0.3, grip=10.0, sides=("left", "right"), size=(0.04, 0.3, 0.04), floating=True)
    uav = UavMotion(T_world_hover=world.T_world_body0, amplitude=0.02, frequency=1.0, attitude_amplitude=0.01, seed=4)
    _settle(world)
    if hold_step:
        _hold_step(world)
    h = world.model.opt.timestep
    t0 = world.time
    T_tcp_object0 = [invert(world.frame_pose(f"{s}_tcp")) @ world.T_world_object() for s in ("left", "right")]
    hover = world.T_world_body0

    def target(t: float) -> np.ndarray:
        # the oscillation fades in over 0.5 s (a jump onto the trajectory would be a jolt)
        T = uav.T_world_body(t)
        T[:3, 3] = hover[:3, 3] + min(1.0, t / 0.5) * (T[:3, 3] - hover[:3, 3])
        return T

    worst = tracking = turn = 0.0
    offsets = []
    for k in range(int(round(2.5 / h))):
        world.set_body_target(target(world.time - t0 + world.weld_lead))
        world.step()
        T_target = target(world.time - t0)  # where the body should be now
        if k % 10 == 0:
            for s, T0 in zip(("left", "right"), T_tcp_object0):
                T = invert(world.frame_pose(f"{s}_tcp")) @ world.T_world_object()
                worst = max(worst, float(np.linalg.norm(T[:3, 3] - T0[:3, 3])))
                turn = max(turn, float(np.degrees(np.linalg.norm(log_so3(T[:3, :3] @ T0[:3, :3].T)))))
            offsets.append(T[:3, 3] - T0[:3, 3])
            tracking = max(tracking, float(np.linalg.norm(world.T_world_body()[:3, 3] - T_target[:3, 3])))
    # held within the hold tolerance (10 mm, 10°) relative to both grippers ...
    assert worst < 0.01 and turn < 10.0
    # ... and it does not creep: the offset swings with the oscillation but does not drift
    one_period = int(round(1.0 / (10 * h)))
    drift = np.linalg.norm(np.mean(offsets[-one_period:], axis=0) - np.mean(offsets[-2 * one_period:-one_period], axis=0))
    assert drift < 1e-3
    assert tracking < 2e-3  # the body followed its trajectory through the weld


def test_the_hold_step_is_coarse_only_while_every_fast_loop_is_saturated(tmp_path: Path) -> None:
    """``hold_substeps``: 4 steps per tick (8.3 ms) while the pads squeeze a box at their bound;
    the fine 9 with ``hold_timestep=None``; an open gripper's loop (ω = sqrt(kp/m) = 151 rad/s on the
    rig) must keep ω h <= 1: 6 steps (5.6 ms); the weld's lead follows MuJoCo's 2 h floor."""
    world = _pinch(tmp_path, mass=0.2, grip=8.0, floating=True)
    _settle(world)
    assert world.hold_substeps(TICK) == 4
    world.set_timestep(TICK / 4)
    assert world.weld_lead == pytest.approx(2 * 2 * TICK / 4)  # τ = max(8 ms, 2 h) = 16.7 ms
    world.set_timestep(TICK / 9)
    assert world.weld_lead == pytest.approx(2 * 0.008)
    fine = _pinch(tmp_path, mass=0.2, grip=8.0, config=PhysicsConfig(hold_timestep=None))
    _settle(fine)
    assert fine.hold_substeps(TICK) == 9
    # the gripper opened: its loop is not saturated, ω = sqrt(3200 N/m / 0.14 kg)
    world.set_gripper("left", 0.07)
    world.step(int(round(0.3 / world.model.opt.timestep)))
    omega = np.sqrt(2 * 8.0 / 0.005 / 0.14)
    assert world.hold_substeps(TICK) == int(np.ceil(omega * TICK)) == 6
    with pytest.raises(ConfigError, match="hold_timestep"):
        PhysicsConfig(hold_timestep=0.001)


def test_fingers_closing_on_air_leave_the_object_on_its_support(tmp_path: Path) -> None:
    from graspkit.support import Support, SupportShape

    robot = load_robot(_rig(tmp_path, ("left",)))
    T_world_body = make_transform(translation=[0.0, 0.0, 0.2])
    tcp = T_world_body @ robot.tcp_pose("left", robot.home)
    size = (0.04, 0.04, 0.04)
    # the box beside the gripper, resting on the ground: the pads close on air
    T_world_object = make_transform(translation=[tcp[0, 3] + 0.08, tcp[1, 3], tcp[2, 3]])
    ground = Support("ground", (SupportShape("halfspace", make_transform(translation=[0, 0, -0.02])),))
    world = PhysicsWorld(robot, _box(size, 0.1), T_world_object, support=ground, T_world_body=T_world_body,
                         floating=True)  # fmt: skip
    world.set_gripper("left", None)
    h = world.model.opt.timestep
    world.step(int(round(0.8 / h)))
    assert world.q()[robot.finger_q_indices("left")].max() < 1e-3  # the fingers met
    for k in range(int(round(0.5 / h))):
        world.set_body_target(T_world_body @ make_transform(translation=[0, 0, 0.1 * min(1.0, k * h / 0.4)]))
        world.step()
    assert world.T_world_object()[2, 3] == pytest.approx(T_world_object[2, 3], abs=1e-3)
    assert world.contacts().support == pytest.approx(0.1 * G, rel=0.05)


def test_the_contact_readout_matches_mujocos_per_contact_forces_summed_by_name() -> None:
    """``contacts()`` against a brute-force sum of ``mj_contactForce`` over contacts classified by
    their geoms' and bodies' names, at random arm poses with the body lowered onto the crawler."""
    import mujoco

    from graspkit.demo import ScenarioConfig, load_database, physics_world

    robot = load_robot("aerial_dual_arm_4dof")
    world = physics_world(robot, load_database("crawler"), ScenarioConfig(object_pose=(0.375, 0.025, -0.325, 0, 0, 6.02)))
    m, d = world.model, world.data
    pads = {f"link_{j}": (a, i) for a in robot.arm_names for i, j in enumerate(robot.arm(a).finger_joints)}
    rng = np.random.default_rng(0)
    seen: set[str] = set()
    f6 = np.zeros(6)
    for _ in range(60):
        world.reset(robot.random_configuration(rng), T_world_body=make_transform(translation=[0, 0, rng.uniform(-0.3, 0.05)]))
        want = {"support": 0.0, "robot_support": 0.0, "robot_object": 0.0}
        finger: dict[tuple[str, int], float] = {}
        largest = 0.0
        for k in range(d.ncon):
            mujoco.mj_contactForce(m, d, k, f6)
            largest = max(largest, float(np.linalg.norm(f6[:3])))
            names = sorted(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g).split("_")[0] for g in d.contact.geom[k])
            if names == ["object", "support"]:
                want["support"] += f6[0]
            elif names == ["robot", "support"]:
                want["robot_support"] += f6[0]
            else:
                assert names == ["object", "robot"]
                robot_geom = next(g for g in d.contact.geom[k] if m.geom_contype[g] == 1)
                body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[robot_geom])
                if body in pads:
                    finger[pads[body]] = finger.get(pads[body], 0.0) + f6[0]
                else:
                    want["robot_object"] += f6[0]
        got = world.contacts()
        for key, value in want.items():
            assert getattr(got, key) == pytest.approx(value, rel=1e-9, abs=1e-9)
            seen |= {key} if value > 0 else set()
        assert got.finger.keys() == {k for k, v in finger.items() if v > 0}
        for key, value in finger.items():
            assert got.finger.get(key, 0.0) == pytest.approx(value, rel=1e-9, abs=1e-9)
        seen |= {"finger"} if finger else set()
        assert got.max_force == pytest.approx(largest, rel=1e-9, abs=1e-9)
    assert seen == {"support", "robot_support", "robot_object", "finger"}  # every bin was exercised


def test_stepping_along_targets_is_setting_each_target_then_stepping(tmp_path: Path) -> None:
    uav = UavMotion(amplitude=0.02, frequency=1.0, attitude_amplitude=0.01, seed=2)
    worlds = [_pinch(tmp_path, mass=0.2, grip=8.0, floating=True) for _ in range(2)]
    h = worlds[0].model.opt.timestep
    for tick in range(20):
        targets = np.asarray(uav.T_world_body(h * np.arange(9 * tick + 1, 9 * tick + 10))) @ worlds[0].T_world_body0
        worlds[0].step_along(targets)
        for T in targets:
            worlds[1].set_body_target(T)
            worlds[1].step()
    np.testing.assert_array_equal(worlds[0].data.qpos, worlds[1].data.qpos)
    np.testing.assert_array_equal(worlds[0].data.mocap_quat, worlds[1].data.mocap_quat)
    assert worlds[0].time == pytest.approx(180 * h, rel=1e-12)


def test_poses_read_after_stepping_belong_to_the_joints_read_with_them() -> None:
    """After ``step``/``step_along`` the TCP site, the body and Pinocchio's FK of ``q()`` agree,
    while the arms swing at several rad/s (MuJoCo's own poses would lag one step behind)."""
    robot = load_robot("aerial_dual_arm_4dof")
    world = PhysicsWorld(robot, None, T_world_body=make_transform(translation=[0.0, 0.0, 1.0]))
    rng = np.random.default_rng(5)
    for k in range(6):
        world.set_arm_command(robot.random_configuration(rng))
        T = world.T_world_body()
        T[:3, 3] += [0.01, 0.0, 0.01]
        if k % 2:
            world.step_along(np.repeat(T[None], 9, axis=0))
        else:
            world.set_body_target(T)
            world.step(9)
        assert np.abs(world.dq()).max() > 1.0  # the arms are moving
        for arm in robot.arm_names:
            tcp = robot.arm(arm).tcp_frame
            np.testing.assert_allclose(world.frame_pose(tcp), world.T_world_body() @ robot.frame_pose(tcp, world.q()),
                                       atol=1e-9)  # fmt: skip


def test_only_the_world_module_imports_mujoco() -> None:
    import ast

    root = Path(__file__).resolve().parents[1] / "graspkit"
    users = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])  # fmt: skip
            if any(n == "mujoco" or n.startswith("mujoco.") for n in names):
                users.append(str(path.relative_to(root)))
    assert sorted(set(users)) == ["physics/world.py"]


@pytest.mark.parametrize(("obj", "support"), [("tracked_crawler", "pipe:0.1"), ("tracked_crawler", "ground"),
                                              ("cylinder", "ground")])  # fmt: skip
def test_an_object_rests_on_its_support_with_its_weight(obj: str, support: str) -> None:
    from graspkit.demo import ScenarioConfig, load_database, physics_world

    db = load_database(obj)
    world = physics_world(load_robot("aerial_dual_arm_4dof"), db, ScenarioConfig(), support=support)
    p0 = world.T_world_object()[:3, 3].copy()
    world.step(int(round(1.0 / world.model.opt.timestep)))
    assert np.linalg.norm(world.T_world_object()[:3, 3] - p0) < 1e-3  # settles by the contact softness only
    assert world.contacts().support == pytest.approx(db.meta["mass"] * G, rel=1e-3)
