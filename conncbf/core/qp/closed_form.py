"""Backend ``closed_form``: one half-space and no speed limit.

The minimiser of ``½‖u − u_des‖²`` over ``{u : g·u ≥ b}`` is the projection
``u = u_des + max(0, b − g·u_des)/‖g‖² · g`` (multiplier ``λ = max(0, b − g·u_des)/‖g‖²``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from conncbf.core.qp.problem import QPProblem, QPStatus, Solution


def applies(problem: QPProblem) -> bool:
    """Exactly one row, no cone block and no speed limit."""
    return problem.u_max is None and not problem.cones and problem.m == 1


def solve(problem: QPProblem) -> Solution:
    ud = problem.ud
    t0 = time.perf_counter()
    blk = next(b for b in problem.explicit_blocks if b.m)  # the one row (COO; repeated columns summed)
    g = np.bincount(blk.cols, weights=blk.vals, minlength=ud.size)
    b = float(blk.b[0])
    gg = float(g @ g)
    gu = float(g @ ud)
    viol = b - gu
    if viol <= 0:
        u, lam, status, sstat = ud.copy(), 0.0, QPStatus.CLOSED_FORM, "Solved"
    elif gg > 0:
        lam = viol / gg
        u, status, sstat = ud + lam * g, QPStatus.CLOSED_FORM, "Solved"
        if not (math.isfinite(lam) and np.isfinite(u).all()):
            # ‖g‖² near the smallest float (an estimated gradient of ~1e-160): the projection
            # lies beyond the floats, so no finite minimiser can be returned; reported as
            # infeasible, the relaxed QP (slack) or the caller's fallback answers instead
            return Solution(ud.copy(), np.zeros(1), QPStatus.INFEASIBLE, "NumericallyInfeasible", 0,
                            time.perf_counter() - t0)
    else:  # 0·u ≥ b > 0
        return Solution(ud.copy(), np.zeros(1), QPStatus.INFEASIBLE, "PrimalInfeasible", 0, time.perf_counter() - t0)
    residual = np.array([float(g @ u) - b])
    return Solution(u, np.array([lam]), status, sstat, 0, time.perf_counter() - t0, residual=residual)
