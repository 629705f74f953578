"""The safety filter: graph maths + CBF rows + row selection + the QP front-end, one step at a time.

``SafetyFilter(kind, R, params, initial_x=x0)`` is the object a user builds and the object
:func:`conncbf.core.sim.simulate` runs (Gymnasium style: ``reset(x0)``, then ``step(x, u_des)``).
Any object with the :class:`Filter` protocol can be run instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from conncbf.core.cbf import Constraints, PairRows, local_pair_rows, spectral_constraints
from conncbf.core.control.backoff import Backoff
from conncbf.core.control.params import CONTROLLERS, FilterParams
from conncbf.core.control.rows import RowGenerator, WarmStart, speed
from conncbf.core.graph import check_positions, default_sigma, edges, fiedler, low_spectrum_gradients
from conncbf.core.qp import QPProblem, QPResult, daqp_backend, solve_qp
from conncbf.errors import ParameterError, check_positive

#: constraint-generation rounds before the safety net (every row that could bind)
MAX_GENERATION_ROUNDS = 12
#: speed-bound guesses of the active-set path before giving up the step to Clarabel
MAX_SPEED_GUESSES = 8


@dataclass
class FilterStep:
    """What one filter step computed: the filtered input and the figures behind it."""

    u: np.ndarray
    lambda2: float
    h: float
    degenerate: bool
    result: QPResult | None  # None: no QP ran (kind "off")
    n_collision_rows: int


@runtime_checkable
class Filter(Protocol):
    """What :func:`~conncbf.core.sim.simulate` needs from a safety filter."""

    R: float  # communication range: the simulator records which initial edges stay within it

    def reset(self, x0: np.ndarray) -> None:
        """Start an episode at ``x0`` (N, n): forget warm starts, fix initial edges."""
        ...

    def step(self, x: np.ndarray, u_des: np.ndarray) -> FilterStep:
        """The safe input at ``x`` for the desired input ``u_des`` (both (N, n))."""
        ...


def check_filter_setup(kind: str, R: float, params: FilterParams) -> None:
    """The cross-key checks of a filter (each key's own range is checked by its dataclass)."""
    check_positive("robots.R", R)
    if kind not in CONTROLLERS:
        raise ParameterError("controller", kind, "must be one of " + "|".join(CONTROLLERS))
    if params.d_min >= R:
        raise ParameterError("filter.d_min", params.d_min, f"must be < robots.R = {R}")


class SafetyFilter:
    """The safety filter of eq. (qp) for one of :data:`CONTROLLERS`.

    ``initial_x`` fixes the edge set of the ``local`` filter (the initial graph); ``reset(x0)``
    fixes it anew. Rows: global kind, every eigenvalue row of eq. (cbf) within ``eig_band`` of λ2;
    local kind, one row per initial edge (Sec. VI-C); collision rows of eq. (cbf_collision) for
    ``d_min > 0``, by constraint generation (:mod:`conncbf.core.control.rows`).
    """

    def __init__(
        self,
        kind: str,
        R: float,
        params: FilterParams | None = None,
        initial_x: np.ndarray | None = None,
        sigma: float | None = None,
    ) -> None:
        params = FilterParams() if params is None else params
        check_filter_setup(kind, R, params)
        self.kind = kind
        self.R = float(R)
        self.sigma = default_sigma(R) if sigma is None else check_positive("sigma", sigma)
        self.params = params
        if kind == "local" and initial_x is None:
            raise ParameterError("initial_x", None, "the local controller needs the initial positions")
        self.initial_edges = np.zeros((0, 2), dtype=np.intp)
        self.warm = WarmStart()
        self.backoff = Backoff()
        if initial_x is not None:
            self.reset(initial_x)

    def reset(self, x0: np.ndarray) -> None:
        """Start an episode at ``x0``: initial edges from ``x0``, no warm start, no back-off."""
        x0 = check_positions(x0, "robots.positions")
        self.initial_edges = edges(x0, self.R)
        self.warm = WarmStart()
        self.backoff.reset()

    def step(self, x: np.ndarray, u_des: np.ndarray) -> FilterStep:
        lam, degenerate, blocks = self._connectivity(x)
        h = lam - self.params.eps
        if self.kind == "off":
            return FilterStep(np.array(u_des, dtype=float), lam, h, degenerate, None, 0)
        local = None
        if self.kind == "local":
            local = local_pair_rows(x, self.initial_edges, self.R, self.params.alpha, self.params.gain)
        gen = RowGenerator(x, self.params, local)
        if self._attempt_active_set():
            res = self._solve_with_candidates(gen, u_des, blocks)
        else:
            res = self._solve_lazily(gen, u_des, blocks)
        return FilterStep(res.u, lam, h, degenerate, res, res.rows_of_kind("collision"))

    def _connectivity(self, x: np.ndarray) -> tuple[float, bool, list[Constraints]]:
        """λ2, its degeneracy flag and the connectivity rows of the global kind."""
        p = self.params
        if self.kind == "global":
            low = low_spectrum_gradients(x, self.R, self.sigma, p.eig_band, p.eig_max)
            rows = spectral_constraints(low.lambdas, low.grads, p.eps, p.alpha, p.gain)
            return float(low.lambdas[0]), low.degenerate, [rows]
        spec = fiedler(x, self.R, self.sigma)
        return spec.lambda2, spec.degenerate, []

    @property
    def _lazy_solver(self) -> str:
        """Strategy of the constraint-generation solves: DAQP when chosen, else Clarabel."""
        return "daqp" if self.params.solver == "daqp" else "clarabel"

    def _attempt_active_set(self) -> bool:
        p = self.params
        if p.solver == "active_set" and p.u_max is None and self.warm.ready and self.backoff.ready():
            return True
        self.backoff.tick()
        return False

    def _solve_with_candidates(self, gen: RowGenerator, u_des: np.ndarray, blocks: list[Constraints]) -> QPResult:
        """``filter.solver=active_set``: every pair closer than ``d*(U)`` is a row, in one QP.

        Rows outside the working set cost the active-set method one residual evaluation, not a
        factorisation, so instead of constraint generation it gets all local rows and all
        candidate pairs (implicit :class:`~conncbf.core.cbf.PairRows`) for a guessed bound ``U`` on
        the speeds (1.25 × the larger of ``max ‖u_des,i‖`` and last step's ``max ‖u_i‖``). If the
        solution is faster than ``U`` the guess grows and the QP is solved again; otherwise every
        pair left out is beyond ``d*(U)`` and cannot be violated, so ``u`` is the optimum over all
        pairs. When the active-set method does not certify its answer, the step goes to Clarabel
        with constraint generation and :class:`~conncbf.core.control.backoff.Backoff` schedules
        the next attempt.
        """
        fixed: list[Constraints | PairRows] = [*blocks, *([gen.local] if gen.local is not None else [])]
        n_conn = sum(blk.m for blk in blocks)
        warm_rows = self.warm.fixed_rows(n_conn)
        res, cand = self._guess_speed_bound(gen, u_des, fixed, warm_rows)
        if not res.found:
            self.backoff.failure()
            return self._solve_lazily(gen, u_des, blocks)
        self.backoff.success()
        self.warm.remember(res, cand, None)
        return res

    def _guess_speed_bound(
        self, gen: RowGenerator, u_des: np.ndarray, fixed: list, warm_rows: np.ndarray
    ) -> tuple[QPResult, np.ndarray]:
        """Solve with the candidate pairs of a growing speed bound until the solution respects it."""
        N = u_des.shape[0]
        n_fixed = sum(blk.m for blk in fixed)
        last = self.warm.pairs[:, 0] * N + self.warm.pairs[:, 1]
        U = 1.25 * max(speed(u_des), self.warm.speed)
        cand = np.zeros((0, 2), dtype=np.intp)
        for _ in range(MAX_SPEED_GUESSES):
            extra: list = []
            was = np.zeros(0, dtype=np.intp)
            if gen.with_collision:
                cand = gen.candidates(U, sort=False)
                extra = [gen.pair_rows(cand)]
                if last.size:
                    was = np.flatnonzero(np.isin(cand[:, 0] * N + cand[:, 1], last, kind="table"))
            res = self._solve(u_des, fixed + extra, np.concatenate([warm_rows, n_fixed + was]), fallback=False)
            if not res.found or not gen.with_collision or speed(res.u) <= U:
                break
            U = 1.25 * speed(res.u)
        return res, cand

    def _solve_lazily(self, gen: RowGenerator, u_des: np.ndarray, blocks: list[Constraints]) -> QPResult:
        """Constraint generation over collision pairs and local edges (exact, see
        :mod:`conncbf.core.control.rows`): start from last step's binding rows, add the violated
        ones after each solve, stop when none is violated."""
        active, loc = gen.start(u_des, self.warm)
        seen: set[tuple[int, int]] = {(int(a), int(b)) for a, b in active.tolist()}
        for _ in range(MAX_GENERATION_ROUNDS):
            res = self._solve(u_des, blocks + gen.blocks(active, loc), solver=self._lazy_solver)
            if not res.found:
                break
            new, new_loc = gen.new_rows(res.u, seen, loc)
            if not new and not new_loc.size:
                break
            seen.update(tuple(q) for q in new)
            if new:
                active = np.vstack([active.reshape(-1, 2), np.asarray(new)])
            loc = np.union1d(loc, new_loc)
        else:  # pragma: no cover - safety net: every row that could ever bind
            p = self.params
            U = p.u_max if p.u_max is not None else 2.0 * speed(res.u)
            active = gen.candidates(U) if gen.with_collision else active
            loc = np.arange(gen.local.m) if gen.local is not None else loc
            res = self._solve(u_des, blocks + gen.blocks(active, loc), solver=self._lazy_solver)
        self.warm.remember(res, active, loc)
        return res

    def _solve(
        self,
        u_des: np.ndarray,
        blocks: list,
        warm: np.ndarray | None = None,
        fallback: bool = True,
        solver: str | None = None,
    ) -> QPResult:
        p = self.params
        if (solver or p.solver) == "daqp":
            problem = QPProblem(
                np.asarray(u_des, dtype=float), tuple(blocks), u_max=p.u_max, policy=p.infeasible,
                penalty=p.slack_penalty, tol=p.tol, warm=self.warm.fixed if warm is None else warm,
            )
            res = daqp_backend.solve_problem(problem, fallback=fallback)
            if res.found:
                self.warm.solved(res)
            return res
        res = solve_qp(
            u_des,
            blocks,
            u_max=p.u_max,
            policy=p.infeasible,
            penalty=p.slack_penalty,
            tol=p.tol,
            solver=solver or p.solver,
            warm=self.warm.fixed if warm is None else warm,
            fallback=fallback,
        )
        if res.found:
            self.warm.solved(res)
        return res


#: the previous names
SafetyController = SafetyFilter
ControlStep = FilterStep
