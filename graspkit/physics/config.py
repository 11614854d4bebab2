"""Settings and value types of the physics (no MuJoCo here: ``world`` is the only module using it).

:class:`PhysicsConfig` (contact and solver settings, with the arm and gripper :class:`ServoModel`),
:class:`ObjectBody` (the object as a rigid body) and :class:`Contacts` (summed contact forces at one
instant). Why each default: ``docs/physics.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graspkit.errors import ConfigError
from graspkit.typed import FloatArray

#: friction cones MuJoCo offers
CONES = ("elliptic", "pyramidal")


@dataclass(frozen=True, kw_only=True)
class ServoModel:
    """How an arm joint's servo and a gripper are modelled (units in brackets).

    Attributes:
        saturation_error: position error at which the proportional torque reaches the effort
            limit [rad]; ``kp = effort / saturation_error`` (2 N·m / 0.05 rad = 40 N·m/rad for a
            shoulder of the bundled arms).
        integral_time: the integral term's time constant [s]: ``ki = kp / integral_time``.
        integral_share: the integral term is clamped at this fraction of the effort limit (an
            anti-windup: an arm blocked for a while must not push at full torque once released).
        damping_ratio: of the position loop (MuJoCo computes ``kv`` from the joint's inertia).
        armature: reflected motor inertia of a revolute joint [kg m²] (a 1e-7 kg m² rotor
            through a ~1:150 gear).
        finger_armature: reflected inertia of a finger drive [kg].
        finger_saturation: closing past first contact at which the grip force reaches its bound [m]
            (farther when that gain would be unstable at the timestep: ``kp <= m / h²``).
        finger_damping_ratio: of the finger position loop.
    """

    saturation_error: float = 0.05
    integral_time: float = 0.1
    integral_share: float = 0.5
    damping_ratio: float = 1.0
    armature: float = 0.002
    finger_armature: float = 0.05
    finger_saturation: float = 0.005
    finger_damping_ratio: float = 1.0

    def __post_init__(self) -> None:
        for name in ("saturation_error", "integral_time", "integral_share", "damping_ratio", "armature", "finger_armature",
                     "finger_saturation", "finger_damping_ratio"):  # fmt: skip
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"ServoModel.{name}", f"must be > 0, got {value}")


@dataclass(frozen=True, kw_only=True)
class PhysicsConfig:
    """Contact and solver settings of a :class:`PhysicsWorld` (reasons in ``docs/physics.md``).

    Attributes:
        timestep: physics step [s].
        hold_timestep: largest physics step once the grippers hold the object (the lift and the
            hold) [s], used only while every position loop is either saturated with a margin (a
            gripper pressing at its bound) or stable at it (ωh <= 1) and the contacts stay
            resolvable (time constant >= 2 steps): :meth:`PhysicsWorld.hold_substeps`; None:
            ``timestep`` throughout.
        cone: friction cone, ``elliptic`` (the quality model's circular cone) or ``pyramidal``.
        impratio: friction-to-normal impedance ratio (higher: stiffer friction, less creep).
        noslip_iterations: iterations of MuJoCo's no-slip post-pass (0: off).
        iterations: main solver iterations.
        mu: sliding friction of every geom; None: the database's quality model μ (0.5 if none).
        torsional: torsional friction coefficient [m] of contacts with the object; None: the
            quality model's soft-finger ``soft_mu``.
        grip_force: largest force of one finger pad [N]; None: the finger joints' URDF effort.
        weld_timeconst: time constant of the UAV's weld to its trajectory [s].
        limit_timeconst: time constant of the joint end stops [s].
        servo: the arm and gripper servo model.
    """

    timestep: float = 0.004
    hold_timestep: float | None = 0.0085
    cone: str = "elliptic"
    impratio: float = 10.0
    noslip_iterations: int = 3
    iterations: int = 50
    mu: float | None = None
    torsional: float | None = None
    grip_force: float | None = None
    weld_timeconst: float = 0.008
    limit_timeconst: float = 0.008
    servo: ServoModel = field(default_factory=ServoModel)

    def __post_init__(self) -> None:
        if self.cone not in CONES:
            raise ConfigError("PhysicsConfig.cone", f"expected one of {CONES}, got {self.cone!r}")
        for name in ("timestep", "impratio", "weld_timeconst", "limit_timeconst"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"PhysicsConfig.{name}", f"must be > 0, got {value}")
        if self.weld_timeconst < 2 * self.timestep:
            raise ConfigError("PhysicsConfig.weld_timeconst", f"must be >= 2 timesteps ({2 * self.timestep} s) "
                              f"for a stable weld, got {self.weld_timeconst}")  # fmt: skip
        if self.hold_timestep is not None and not (np.isfinite(self.hold_timestep) and self.hold_timestep >= self.timestep):
            raise ConfigError("PhysicsConfig.hold_timestep", f"must be >= timestep ({self.timestep} s) or None, "
                              f"got {self.hold_timestep}")  # fmt: skip
        for name in ("noslip_iterations", "iterations"):
            if int(getattr(self, name)) < 0:
                raise ConfigError(f"PhysicsConfig.{name}", f"must be >= 0, got {getattr(self, name)}")
        for name in ("mu", "torsional", "grip_force"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"PhysicsConfig.{name}", f"must be >= 0 or None, got {value}")


@dataclass(frozen=True, eq=False)
class ObjectBody:
    """The object as a rigid body: convex pieces and inertia in the object frame.

    Attributes:
        name: object name.
        pieces: convex pieces, each ``(k, 3)`` vertices [m].
        mass: [kg].
        center_of_mass: (3,) [m].
        inertia: (3, 3) about the centre of mass [kg m²].
    """

    name: str
    pieces: tuple[FloatArray, ...]
    mass: float
    center_of_mass: FloatArray
    inertia: FloatArray

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mass) and self.mass > 0):
            raise ConfigError("ObjectBody.mass", f"must be > 0 [kg], got {self.mass}")
        if not self.pieces or any(np.asarray(p).ndim != 2 or len(p) < 4 for p in self.pieces):
            raise ConfigError("ObjectBody.pieces", "expected convex pieces of at least 4 vertices each")

    @classmethod
    def from_database(cls, db: Any) -> ObjectBody:
        """The object of a grasp database: its mesh's pieces, the database's mass and centre of mass."""
        mesh = db.mesh()
        return cls.from_mesh(mesh, mass=float(db.meta["mass"]),
                             center_of_mass=np.asarray(db.meta["center_of_mass"], dtype=float))  # fmt: skip

    @classmethod
    def from_mesh(cls, mesh: Any, *, mass: float | None = None, center_of_mass: Any = None) -> ObjectBody:
        """A mesh's committed CoACD pieces (else its hull), mass (default ``mesh.mass()``) and inertia."""
        from graspkit.collision import bundled_decomposition

        found = bundled_decomposition(mesh)
        pieces = tuple(np.asarray(p, dtype=float) for p in found) if found else (np.asarray(mesh.vertices, dtype=float),)
        m = float(mesh.mass() if mass is None else mass)
        tm = mesh.trimesh
        # trimesh's inertia is about the centre of mass at its own density: scale to the mass
        inertia = np.asarray(tm.moment_inertia, dtype=float) * (m / float(tm.mass))
        com = np.asarray(mesh.center_of_mass if center_of_mass is None else center_of_mass, dtype=float)
        return cls(name=str(mesh.name), pieces=pieces, mass=m, center_of_mass=com, inertia=inertia)


@dataclass(frozen=True)
class Contacts:
    """Summed normal forces [N] of the contacts at one instant.

    Attributes:
        finger: ``{(arm, finger index): force}`` on the object, per finger pad that touches it.
        support: object on the support.
        robot_support: robot on the support.
        robot_object: robot links other than the finger pads (palm, wrist) on the object.
        max_force: largest contact force of any contact (normal and friction) [N].
    """

    finger: dict[tuple[str, int], float]
    support: float
    robot_support: float
    robot_object: float
    max_force: float

    def touching(self, arm: str, n_fingers: int, threshold: float = 0.1) -> bool:
        """Whether every finger pad of ``arm`` presses on the object with more than ``threshold`` N."""
        return all(self.finger.get((arm, i), 0.0) > threshold for i in range(n_fingers))



__all__ = ["CONES", "Contacts", "ObjectBody", "PhysicsConfig", "ServoModel"]
