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

from dataclasses import dataclass

import numpy as np

from conncbf.core.qp import active_set, clarabel_backend, closed_form, dense, relaxed
from conncbf.core.qp.active_set import ActiveSetSolution, active_set_qp
from conncbf.core.qp.problem import (
    FOUND,
    POLICIES,
    SOFT_KINDS,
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


@dataclass(frozen=True)
class Strategy:
    """One value of ``filter.solver``: how the filter's QPs are solved.

    ``backends`` -- the backends tried in order for a QP (:func:`solve_problem`): each is tried
    when it applies (:func:`applies`) and kept when it certifies its answer (status solved or
    closed form); the closed form's exact infeasibility (``0·u ≥ b > 0``) ends the list; Clarabel,
    last, always applies, and when its hard QP is infeasible the ``relax`` policy solves
    ``relaxed_clarabel``. ``candidates`` -- when not empty, the filter first poses every candidate
    collision pair (within the provable radius of a guessed speed bound) as an implicit row of one
    QP solved by these backends alone, warm-started from the last step; when they do not certify
    it (or the back-off skips the attempt) the step generates rows, each QP by ``backends``."""

    backends: tuple[str, ...]
    candidates: tuple[str, ...] = ()


#: ``filter.solver`` → its :class:`Strategy`: the only place the choice is made.
#:
#: * ``auto`` -- the closed form (one row), the exact dense backend (:mod:`.dense`: DAQP on the dual
#:   or primal up to 400 rows and inputs, the SOC(3) cone alone by projection, the sparse active set
#:   above), Clarabel.
#: * ``clarabel`` -- the closed form, Clarabel (interior point, tolerance ``filter.tol``).
#: * ``active_set`` -- every candidate pair in one QP by the sparse primal-dual active-set method
#:   (:mod:`.active_set`; large teams), warm-started from step to step; the generated QPs of a step
#:   it does not certify as ``auto``.
STRATEGIES: dict[str, Strategy] = {
    "auto": Strategy(("closed_form", "dense", "clarabel")),
    "clarabel": Strategy(("closed_form", "clarabel")),
    "active_set": Strategy(("closed_form", "dense", "clarabel"), ("active_set",)),
}

#: when each backend applies to a problem (the backends' own ``applies``)
_APPLIES = {
    "closed_form": closed_form.applies,
    "dense": dense.applies,
    "active_set": active_set.applies,
    "clarabel": lambda p: True,
}


def applies(backend: str, problem: QPProblem) -> bool:
    """Whether ``backend`` (a name of :data:`STRATEGIES`' lists) can solve ``problem``."""
    return _APPLIES[backend](problem)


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


def _finish(problem: QPProblem, sol: Solution, message: str, backend: str, policy: bool = True) -> QPResult:
    """Apply the policy (``policy=False``: none) to an unsuccessful solve and assemble the result."""
    u = sol.u
    if sol.status not in FOUND:
        message = message or f"QP {sol.solver_status}"
        if policy and problem.policy == "raise":
            raise InfeasibleError(f"safety filter: {message}")
        u = np.zeros_like(problem.ud)  # never hand back u_des as if it were safe
    G = problem.rows
    residual = G.times(u) - G.b if G.m else np.zeros(0)
    return make_result(problem, sol, residual, message, u=u, backend=backend)


def solve_problem(problem: QPProblem, solver: str | tuple[str, ...] = "auto", *, relax: bool = True) -> QPResult:
    """Solve ``problem`` with the strategy ``solver`` (a key of :data:`STRATEGIES`: its backends, or a
    tuple of backend names: those alone, e.g. ``("active_set",)`` to learn whether it certifies).

    The result's ``backend`` names the backend that answered. ``relax=False`` reports an
    infeasible hard QP (``found=False``, status infeasible) instead of solving the relaxed QP,
    whatever the policy: the sampled-data re-solves use it (a tightened QP that is infeasible
    goes to the filter's fallback, not to the slack)."""
    try:
        order = solver if isinstance(solver, tuple) else STRATEGIES[solver].backends
    except KeyError:
        raise ParameterError("filter.solver", solver, "must be one of " + "|".join(STRATEGIES)) from None
    sol: Solution | None = None
    for name in order:
        if not _APPLIES[name](problem):
            continue
        sol = get(name)(problem)
        if sol.status == QPStatus.SOLVED or sol.status == QPStatus.CLOSED_FORM:
            if sol.residual is not None:
                return make_result(problem, sol, sol.residual, backend=name)
            return _finish(problem, sol, "", name)
        if sol.status == QPStatus.INFEASIBLE and name == "closed_form":
            break  # exact: 0·u ≥ b > 0
    if sol is None:
        return not_found(problem, "NotApplicable", f"no backend of {order} applies")
    if not relax or order[-1] != "clarabel":
        return _finish(problem, sol, f"hard QP {sol.solver_status}", name, policy=False)
    soft, message = _relax(problem, sol)
    return _finish(problem, soft, message, "relaxed_clarabel" if soft is not sol else name)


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
    solver: str = "auto",
    warm: np.ndarray | None = None,
    cones: tuple[ConeBlock, ...] = (),
) -> QPResult:
    """Solve eq. (qp) for the stacked CBF rows of ``blocks`` and the cone blocks ``cones``;
    ``u_des`` has shape (N, n).

    Convenience wrapper: builds a :class:`QPProblem` and calls :func:`solve_problem`."""
    problem = QPProblem(
        np.asarray(u_des, dtype=float), tuple(blocks), u_max=u_max, policy=policy, penalty=penalty,
        tol=tol, max_iter=max_iter, active_tol=active_tol, warm=warm, cones=tuple(cones),
    )
    return solve_problem(problem, solver)

__all__ = [
    "FOUND",
    "POLICIES",
    "SOFT_KINDS",
    "STRATEGIES",
    "ActiveSetSolution",
    "Block",
    "ConeBlock",
    "QPProblem",
    "QPResult",
    "QPStatus",
    "Solution",
    "Strategy",
    "active_set_qp",
    "applies",
    "available",
    "get",
    "register",
    "solve_problem",
    "solve_qp",
]
