"""The QP front-end of eq. (qp): a problem type, backends behind a registry, one result type.

    u* = argmin_u ½‖u − u_des‖²   s.t.   G u ≥ b,   ‖u_i‖ ≤ u_max (optional)

Backends (one module each): ``closed_form`` (one half-space), ``clarabel`` (interior point),
``relaxed_clarabel`` (soft connectivity rows), ``active_set`` (exact, warm-started, no speed limit).

Infeasibility is real (the paper's Theorem 1 covers the connectivity row alone, not its
interaction with collision rows). Policies, for the rows of kind ``connectivity``/``local``:

* ``relax`` (default): solve the hard QP; if it is infeasible, solve again with one slack per
  connectivity row (backend ``relaxed_clarabel``), collision rows and speed limit staying hard.
* ``stop``: report the infeasibility (``found=False``, ``u`` = zeros) so the caller stops.
* ``raise``: raise :class:`~conncbf.errors.InfeasibleError`.

``u_des`` is never returned in place of a solution, and the result is never ``None``.
"""

from __future__ import annotations

import numpy as np

from conncbf.core.qp import active_set, clarabel_backend, closed_form, dense, relaxed
from conncbf.core.qp.active_set import ActiveSetSolution, active_set_qp
from conncbf.core.qp.problem import (
    FOUND,
    POLICIES,
    SOFT_KINDS,
    SOLVERS,
    Block,
    ConeBlock,
    QPProblem,
    QPResult,
    QPStatus,
    Solution,
    make_result,
    not_found,
)
from conncbf.core.qp.registry import available, get, register
from conncbf.errors import InfeasibleError, ParameterError

register("closed_form", closed_form.solve)
register("clarabel", clarabel_backend.solve)
register("relaxed_clarabel", relaxed.solve)
register("active_set", active_set.solve)
register("dense", dense.solve)


def _relax(problem: QPProblem, hard: Solution) -> tuple[Solution, str]:
    """With the ``relax`` policy, re-solve an infeasible hard QP with soft connectivity rows."""
    if hard.status != QPStatus.INFEASIBLE or problem.policy != "relax":
        return hard, ""
    if relaxed.soft_rows(problem).size == 0 and not any(relaxed.soft_cones(problem)):
        return hard, f"hard QP {hard.solver_status}; no connectivity row to relax"
    soft = get("relaxed_clarabel")(problem)
    merged = Solution(
        soft.u, soft.duals, soft.status, soft.solver_status,
        hard.iterations + soft.iterations, hard.solve_time + soft.solve_time, slack=soft.slack,
    )
    return merged, f"hard QP {hard.solver_status}; relaxed QP {soft.solver_status}"


def _finish(problem: QPProblem, sol: Solution, message: str) -> QPResult:
    """Apply the policy to an unsuccessful solve and assemble the result."""
    u = sol.u
    if sol.status not in FOUND:
        message = message or f"QP {sol.solver_status}"
        if problem.policy == "raise":
            raise InfeasibleError(f"safety filter: {message}")
        u = np.zeros_like(problem.ud)  # never hand back u_des as if it were safe
    G = problem.rows
    residual = G.times(u) - G.b if G.m else np.zeros(0)
    return make_result(problem, sol, residual, message, u=u)


def solve_problem(
    problem: QPProblem,
    solver: str = "clarabel",
    *,
    closed_form_ok: bool = True,
    fallback: bool = True,
) -> QPResult:
    """Solve ``problem`` with the strategy ``solver`` (``filter.solver``: clarabel|active_set|dense).

    ``active_set`` (no speed limit, more than one row) tries the active-set backend first; when it
    does not certify the optimum, the Clarabel path solves the step, or with ``fallback=False`` a
    result with ``found=False`` (status failed) comes back so the caller can choose its fallback.
    The Clarabel path is the closed form for a single row without speed limit or cone, else Clarabel,
    then the relaxation if the policy says so. ``dense`` is the Clarabel path with the exact dense
    dual backend (:mod:`conncbf.core.qp.dense`) tried first on a small problem
    (:func:`~conncbf.core.qp.dense.small`: DAQP on the Gram matrix; one SOC(3) or PSD cone at
    most): when it certifies the optimum that is the answer, else (e.g. an infeasible QP, which it
    never certifies) the Clarabel path solves the step. Larger problems go to Clarabel: within
    constraint generation each one is a cold solve, where the sparse active set loses to Clarabel
    (measured at N = 200: 27 against 17 ms per step).
    """
    if solver not in SOLVERS:
        raise ParameterError("filter.solver", solver, "must be one of " + "|".join(SOLVERS))
    if solver == "active_set" and active_set.applies(problem):
        sol = get("active_set")(problem)
        if sol.status == QPStatus.SOLVED:
            assert sol.residual is not None
            return make_result(problem, sol, sol.residual)
        if not fallback:
            return not_found(problem, sol.solver_status, "active set did not certify the optimum")
    if closed_form_ok and closed_form.applies(problem):
        hard = get("closed_form")(problem)
    else:
        if solver == "dense" and dense.applies(problem) and dense.small(problem):
            sol = get("dense")(problem)
            if sol.status == QPStatus.SOLVED:
                assert sol.residual is not None
                return make_result(problem, sol, sol.residual)
        hard = get("clarabel")(problem)
    sol, message = _relax(problem, hard)
    return _finish(problem, sol, message)


def solve_qp(
    u_des: np.ndarray,
    blocks: list[Block],
    *,
    u_max: float | None = None,
    policy: str = "relax",
    penalty: float = 1e6,
    tol: float = 1e-9,
    max_iter: int = 200,
    active_tol: float = 1e-6,
    closed_form: bool = True,
    solver: str = "clarabel",
    warm: np.ndarray | None = None,
    fallback: bool = True,
    cones: tuple[ConeBlock, ...] = (),
) -> QPResult:
    """Solve eq. (qp) for the stacked CBF rows of ``blocks`` and the cone blocks ``cones``;
    ``u_des`` has shape (N, n).

    Convenience wrapper: builds a :class:`QPProblem` and calls :func:`solve_problem`."""
    if solver not in SOLVERS:
        raise ParameterError("filter.solver", solver, "must be one of " + "|".join(SOLVERS))
    problem = QPProblem(
        np.asarray(u_des, dtype=float), tuple(blocks), u_max=u_max, policy=policy, penalty=penalty,
        tol=tol, max_iter=max_iter, active_tol=active_tol, warm=warm, cones=tuple(cones),
    )
    return solve_problem(problem, solver, closed_form_ok=closed_form, fallback=fallback)


#: the previous name of :class:`QPResult`
FilterResult = QPResult

__all__ = [
    "FOUND",
    "POLICIES",
    "SOFT_KINDS",
    "SOLVERS",
    "ActiveSetSolution",
    "Block",
    "ConeBlock",
    "FilterResult",
    "QPProblem",
    "QPResult",
    "QPStatus",
    "Solution",
    "active_set_qp",
    "available",
    "get",
    "register",
    "solve_problem",
    "solve_qp",
]
