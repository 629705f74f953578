"""Backend ``closed_form``: one half-space and no speed limit.

The minimiser of ``½‖u − u_des‖²`` over ``{u : g·u ≥ b}`` is the projection
``u = u_des + max(0, b − g·u_des)/‖g‖² · g`` (multiplier ``λ = max(0, b − g·u_des)/‖g‖²``).
"""

from __future__ import annotations

import time

import numpy as np

from conncbf.core.qp.problem import QPProblem, QPStatus, Solution


def applies(problem: QPProblem) -> bool:
    """Exactly one row, no cone block and no speed limit."""
    return problem.u_max is None and not problem.cones and problem.rows.m == 1


def solve(problem: QPProblem) -> Solution:
    G = problem.rows
    ud = problem.ud
    t0 = time.perf_counter()
    g = np.zeros(ud.size)
    np.add.at(g, G.cols, G.vals)
    gg = float(g @ g)
    viol = float(G.b[0] - g @ ud)
    if viol <= 0:
        u, duals, status, sstat = ud.copy(), np.zeros(1), QPStatus.CLOSED_FORM, "Solved"
    elif gg > 0:
        lam = viol / gg
        u, duals, status, sstat = ud + lam * g, np.array([lam]), QPStatus.CLOSED_FORM, "Solved"
    else:  # 0·u ≥ b > 0
        u, duals, status, sstat = ud.copy(), np.zeros(1), QPStatus.INFEASIBLE, "PrimalInfeasible"
    return Solution(u, duals, status, sstat, 0, time.perf_counter() - t0)
