"""Inverse kinematics: one signature, two backends (DLS, paper Eq. 9; constrained QP).

``dls_step`` and ``qp_step`` compute one step and return the same :class:`IKResult`;
``solve_ik`` iterates either for one target, ``solve_ik_batch`` runs the DLS iteration for many
targets at once. See ``docs/ik.md`` for the maths and the solver choice.
"""

from __future__ import annotations

from graspkit.ik.batch import SeedTable, SerialChain
from graspkit.ik.config import DEFAULT_CONFIG, QP_SOLVERS, IKBatchResult, IKConfig, IKResult
from graspkit.ik.dls import damped_solve, dls_step, manipulability
from graspkit.ik.qp import build_qp, qp_step
from graspkit.ik.solve import METHODS, seed_table, solve_ik, solve_ik_batch
from graspkit.ik.task import MODES, IKTask, default_task, task_residual

__all__ = [
    "DEFAULT_CONFIG",
    "METHODS",
    "MODES",
    "QP_SOLVERS",
    "IKBatchResult",
    "IKConfig",
    "IKResult",
    "IKTask",
    "SeedTable",
    "SerialChain",
    "build_qp",
    "damped_solve",
    "default_task",
    "dls_step",
    "manipulability",
    "qp_step",
    "seed_table",
    "solve_ik",
    "solve_ik_batch",
    "task_residual",
]
