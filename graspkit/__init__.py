"""graspkit: kinematics, grasp planning and visual servoing for dual-arm manipulators.

The public names below are imported lazily so that ``import graspkit`` stays fast and never pulls
in meshcat, numba-compiled kernels or the ray tracer until they are used.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> module that defines it
_LAZY = {
    "GraspkitError": "graspkit.errors",
    "load_robot": "graspkit.robot",
    "Robot": "graspkit.robot",
    "ArmSpec": "graspkit.robot",
    "load_mesh": "graspkit.mesh",
    "ObjectMesh": "graspkit.mesh",
    "Gripper": "graspkit.gripper",
    "load_gripper": "graspkit.gripper",
    "generate_contacts": "graspkit.contacts",
    "ContactPairs": "graspkit.contacts",
    "generate_candidates": "graspkit.candidates",
    "GraspCandidates": "graspkit.candidates",
    "GraspDatabase": "graspkit.database",
    "solve_ik": "graspkit.ik",
    "CollisionScene": "graspkit.collision",
    "plan_grasps": "graspkit.planner",
    "GraspPlan": "graspkit.planner",
    "servo_step": "graspkit.servo",
    "Mission": "graspkit.mission",
    "MissionConfig": "graspkit.mission",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'graspkit' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
