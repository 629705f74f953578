"""Backend ``relaxed_clarabel``: eq. (qp) with the rows of ``soft_kinds`` softened.

One slack ``s_r ≥ 0`` per soft row, ``G_r u + s_r ≥ b_r``, penalised by ``ρ(s_r + ½s_r²)``;
the other rows (collision) and the speed limit stay hard. A cone block of a soft kind (the
eigenspace LMI ``M(u) ⪰ 0``) is relaxed the same way: ``M(u) + tI ⪰ 0``, ``t ≥ 0``, cost
``ρ(t + ½t²)`` — with m = 1 exactly the row's slack. Solved by Clarabel
(:func:`conncbf.core.qp.clarabel_backend.solve_rows`). The front-end uses it with the ``relax``
policy when the hard QP is infeasible; its ``status`` is ``relaxed`` when the slack QP is optimal.
"""

from __future__ import annotations

import numpy as np

from conncbf.core.qp.clarabel_backend import solve_rows
from conncbf.core.qp.problem import QPProblem, QPStatus, Solution


def soft_rows(problem: QPProblem) -> np.ndarray:
    """Indices of the rows the relaxation may soften."""
    return problem.rows.rows_of(problem.soft_kinds)


def soft_cones(problem: QPProblem) -> tuple[bool, ...]:
    """For each cone block: may the relaxation soften it."""
    return tuple(c.kind in problem.soft_kinds for c in problem.cones)


def solve(problem: QPProblem) -> Solution:
    N, n = problem.shape
    sol = solve_rows(
        problem.ud, problem.rows, soft_rows(problem), N, n,
        problem.u_max, problem.penalty, problem.tol, problem.max_iter, problem.cones, soft_cones(problem),
    )
    if sol.status == QPStatus.SOLVED:
        return Solution(sol.u, sol.duals, QPStatus.RELAXED, sol.solver_status, sol.iterations,
                        sol.solve_time, slack=sol.slack)
    return sol
