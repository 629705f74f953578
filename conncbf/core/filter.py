"""Former home of the QP; it now lives in :mod:`conncbf.core.qp` (re-exported here so existing
imports keep working)."""

from __future__ import annotations

from conncbf.core.qp import (
    POLICIES,
    SOFT_KINDS,
    SOLVERS,
    ActiveSetSolution,
    FilterResult,
    QPProblem,
    QPResult,
    QPStatus,
    active_set_qp,
    solve_problem,
    solve_qp,
)

__all__ = [
    "POLICIES",
    "SOFT_KINDS",
    "SOLVERS",
    "ActiveSetSolution",
    "FilterResult",
    "QPProblem",
    "QPResult",
    "QPStatus",
    "active_set_qp",
    "solve_problem",
    "solve_qp",
]
