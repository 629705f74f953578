"""Backend ``daqp``: the hard QP of eq. (qp) by DAQP, a dense dual active-set solver (C).

DAQP's form is ``min ½zᵀHz + fᵀz  s.t.  blower ≤ A z ≤ bupper``: with ``H = I``, ``f = −u_des``,
``A = G`` (dense) and ``blower = b``, ``bupper = +∞`` it is eq. (qp) without a speed limit (the
SOC speed limit is not a DAQP constraint: :func:`applies` is False then and Clarabel solves).
Multipliers of lower bounds come back as ``λ ≤ 0``; :class:`Solution` holds ``−λ ≥ 0``.

For the few-hundred-variable, few-row QPs of the filter the dense active-set solve costs tens of
µs where building Clarabel's sparse problem alone costs hundreds. Selected with
``filter.solver=daqp``; :func:`solve_problem` is the strategy (closed form for one row, DAQP,
the Clarabel path when DAQP cannot certify the optimum, e.g. an infeasible QP to relax).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np

from conncbf.core.qp.problem import QPProblem, QPStatus, Solution, make_result, not_found

if TYPE_CHECKING:
    from conncbf.core.qp.problem import QPResult

#: DAQP's exit flags: 1 optimal, 2 soft optimal, -1 primal infeasible (the rest: failed)
_OPTIMAL = (1,)
_INFEASIBLE = (-1,)
_DUAL_UNBOUNDED = -3
_INF = 1e30  # DAQP's "no bound"


@functools.lru_cache(maxsize=8)
def _identity(nu: int) -> np.ndarray:
    """The Hessian ``I`` (cached; DAQP's buffer interface needs it writeable, it only reads it)."""
    return np.eye(nu)


#: Above this many variables the dual form is solved (m multipliers instead of N·n inputs).
PRIMAL_MAX_VARS = 200

#: The dual form is used up to this many rows; beyond it (large teams with hundreds of binding
#: collision rows) the dense m × m active-set solve loses to Clarabel: measured at N = 1000,
#: ≈ 1000 rows, 3 s per step against 0.3 s (``benchmarks/bench_filter.py --sizes 1000``).
DUAL_MAX_ROWS = 64


def applies(problem: QPProblem) -> bool:
    """No speed limit (DAQP has no second-order cones), and a small problem: at most
    :data:`PRIMAL_MAX_VARS` inputs, or at most :data:`DUAL_MAX_ROWS` rows."""
    return problem.u_max is None and (problem.ud.size <= PRIMAL_MAX_VARS or problem.m <= DUAL_MAX_ROWS)


def dense_rows(problem: QPProblem) -> np.ndarray:
    """``G`` as a dense (m, N·n) matrix (duplicate COO entries summed)."""
    G = problem.rows
    flat = G.rows * G.n_vars + G.cols
    return np.bincount(flat, weights=G.vals, minlength=G.m * G.n_vars).reshape(G.m, G.n_vars)


def solve(problem: QPProblem) -> Solution:
    """The hard QP (every row hard) by DAQP; ``residual`` is ``G u − b``.

    Up to :data:`PRIMAL_MAX_VARS` inputs the primal QP (``H = I``). Above, its dual
    ``min_{λ ≥ 0} ½λᵀ(GGᵀ)λ − (b − G u_des)ᵀλ`` with ``u = u_des + Gᵀλ`` (KKT of eq. (qp):
    stationarity holds by construction, feasibility ``Gu − b = GGᵀλ − (b − Gu_des) ≥ 0`` is the
    dual's optimality): an m × m problem instead of a (N·n)² Hessian for large teams."""
    import daqp  # optional dependency, loaded on first use

    ud = problem.ud
    G = problem.rows
    if G.m == 0:
        return Solution(ud.copy(), np.zeros(0), QPStatus.SOLVED, "Solved", residual=np.zeros(0))
    A = dense_rows(problem)
    b = np.ascontiguousarray(G.b, dtype=float)
    iters = max(1000, 50 * problem.max_iter)
    if ud.size <= PRIMAL_MAX_VARS:
        x, _, flag, info = daqp.solve(
            _identity(ud.size), -ud, A, np.full(G.m, _INF), b, primal_tol=problem.tol, iter_limit=iters
        )
        u = np.asarray(x, dtype=float)
        duals = np.maximum(-np.asarray(info["lam"], dtype=float)[: G.m], 0.0)
    else:
        # simple bounds 0 ≤ λ ≤ ∞ (more bounds than rows of an empty A: all are simple bounds)
        lam, _, flag, info = daqp.solve(
            A @ A.T, A @ ud - b, np.zeros((0, G.m)), np.full(G.m, _INF), np.zeros(G.m),
            primal_tol=problem.tol, iter_limit=iters,
        )
        duals = np.maximum(np.asarray(lam, dtype=float), 0.0)
        u = ud + A.T @ duals
        if int(flag) == _DUAL_UNBOUNDED:  # an unbounded dual is an infeasible primal
            flag = _INFEASIBLE[0]
    flag = int(flag)
    if flag in _OPTIMAL:
        status, sstat = QPStatus.SOLVED, "Solved"
    elif flag in _INFEASIBLE:
        status, sstat = QPStatus.INFEASIBLE, "PrimalInfeasible"
    else:
        status, sstat = QPStatus.FAILED, f"DAQP exitflag {flag}"
    return Solution(
        u, duals, status, sstat, int(info["iterations"]), float(info["solve_time"]),
        slack=np.zeros(0), residual=A @ u - b,
    )


def solve_problem(problem: QPProblem, *, closed_form_ok: bool = True, fallback: bool = True) -> QPResult:
    """The ``daqp`` strategy: closed form for one row, else DAQP; when DAQP does not return the
    optimum (infeasible, failed, speed limit) the Clarabel strategy solves the step (and relaxes
    it under the ``relax`` policy), or with ``fallback=False`` a ``found=False`` result."""
    from conncbf.core import qp

    if applies(problem) and not (closed_form_ok and qp.closed_form.applies(problem)):
        sol = solve(problem)
        if sol.status == QPStatus.SOLVED:
            assert sol.residual is not None
            return make_result(problem, sol, sol.residual)
        if not fallback:
            return not_found(problem, sol.solver_status, "DAQP did not return the optimum")
    return qp.solve_problem(problem, "clarabel", closed_form_ok=closed_form_ok)
