"""Safety controllers: which CBF rows go into the QP of eq. (qp).

* ``global`` -- the paper's method: ``h(x) = λ2 − ε`` (eq. cbf) + collision CBFs (eq. cbf_collision)
* ``local``  -- ``h_local = R² − d_ij²`` on every edge of the initial graph + collision CBFs
* ``none``   -- collision CBFs only (the paper's "h(x) disabled")
* ``off``    -- the raw desired input, no filter at all

Collision rows are only built for pairs that bind (constraint generation). For a pair at
distance d and any u with ``max_i ‖u_i‖ ≤ U``, ``2(x_i − x_j)ᵀ(u_i − u_j) ≥ −4dU``; so its row holds
whenever ``α(d² − d_min²) ≥ 4dU``. ``α(d² − d_min²)/d`` is increasing in d for d > d_min (linear
and cubic α), hence no pair beyond the root ``d*(U)`` can be violated. The filter solves with the
pairs ``u_des`` violates, checks every pair closer than ``d*(max ‖u_i‖)`` against the solution, adds
the violated ones and solves again until none is. The returned ``u`` is then optimal for a
relaxation of the full QP (fewer rows) and feasible for the full QP (every pair's row holds), so
it is the optimum of the QP with all N(N−1)/2 pairs. The local CBF rows of the initial edges are
generated the same way (every edge's row is checked on the solution: they are known and cheap to
evaluate, so no radius is needed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from conncbf.core.cbf import (
    CLASS_K,
    Constraints,
    PairRows,
    class_k,
    collision_constraints,
    collision_pair_rows,
    local_pair_rows,
    spectral_constraints,
)
from conncbf.core.filter import POLICIES, SOLVERS, FilterResult, solve_qp
from conncbf.core.graph import DENSE_MAX_N, default_sigma, edges, fiedler, low_spectrum_gradients, upper_pairs
from conncbf.errors import ParameterError, check_positive

CONTROLLERS = ("global", "local", "none", "off")


@dataclass(frozen=True)
class FilterParams:
    """Parameters of the safety filter (config group ``filter``)."""

    eps: float = 0.1
    gain: float = 1.0
    alpha: str = "linear"
    d_min: float = 0.0
    collision_gain: float | None = None
    u_max: float | None = None
    infeasible: str = "relax"
    slack_penalty: float = 1e6
    tol: float = 1e-9
    eig_band: float = 0.05
    eig_max: int = 4
    solver: str = "clarabel"

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ParameterError("filter.solver", self.solver, "must be one of " + "|".join(SOLVERS))
        check_positive("filter.eig_band", self.eig_band, strict=False)
        if not (isinstance(self.eig_max, int) and self.eig_max >= 1):
            raise ParameterError("filter.eig_max", self.eig_max, "must be an integer >= 1")
        check_positive("filter.eps", self.eps)
        check_positive("filter.gain", self.gain)
        check_positive("filter.d_min", self.d_min, strict=False)
        check_positive("filter.slack_penalty", self.slack_penalty)
        check_positive("filter.tol", self.tol)
        if self.collision_gain is not None:
            check_positive("filter.collision_gain", self.collision_gain)
        if self.u_max is not None:
            check_positive("filter.u_max", self.u_max)
        if self.alpha not in CLASS_K:
            raise ParameterError("filter.alpha", self.alpha, "must be one of linear|cubic")
        if self.infeasible not in POLICIES:
            raise ParameterError("filter.infeasible", self.infeasible, "must be one of relax|stop|raise")

    @property
    def k_collision(self) -> float:
        return self.gain if self.collision_gain is None else self.collision_gain


@dataclass
class ControlStep:
    """What one control step computed: the filtered input and the figures behind it."""

    u: np.ndarray
    lambda2: float
    h: float
    degenerate: bool
    result: FilterResult | None
    n_collision_rows: int


def safe_radius(U: float, d_min: float, alpha: str, gain: float) -> float:
    """``d*(U)``: beyond it a collision row cannot be violated by inputs with ``‖u_i‖ ≤ U``."""
    if U <= 0:
        return d_min
    if alpha == "linear":
        a = 4.0 * U / gain
        return 0.5 * (a + math.sqrt(a * a + 4.0 * d_min * d_min))
    lo, hi = d_min, max(2.0 * d_min, 1.0)
    f = lambda d: float(class_k(d * d - d_min * d_min, alpha, gain)) / d - 4.0 * U  # noqa: E731
    while f(hi) < 0:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return hi


def pairs_closer_than(x: np.ndarray, r: float, sort: bool = True) -> np.ndarray:
    """Pairs ``i < j`` with ``d_ij ≤ r``, shape (P, 2) (lexicographically sorted if ``sort``)."""
    N = x.shape[0]
    if N <= DENSE_MAX_N:
        i, j = upper_pairs(N)
        d = x[i] - x[j]
        keep = np.einsum("pk,pk->p", d, d) <= r * r
        return np.stack([i[keep], j[keep]], axis=1)
    ij = cKDTree(x).query_pairs(r, output_type="ndarray")
    if len(ij) == 0:
        return np.zeros((0, 2), dtype=np.intp)
    return ij[np.lexsort((ij[:, 1], ij[:, 0]))] if sort else ij


def _rows_of(res: FilterResult, kind: str) -> int:
    return int(sum(hi - lo for k, lo, hi in res.spans if k == kind))


class SafetyController:
    """Composes the graph maths, the CBF rows and the QP for one of :data:`CONTROLLERS`.

    ``initial_x`` fixes the edge set of the ``local`` controller (the initial graph).
    """

    def __init__(
        self,
        kind: str,
        R: float,
        params: FilterParams,
        initial_x: np.ndarray | None = None,
        sigma: float | None = None,
    ) -> None:
        if kind not in CONTROLLERS:
            raise ParameterError("controller", kind, "must be one of " + "|".join(CONTROLLERS))
        self.kind = kind
        self.R = check_positive("robots.R", R)
        self.sigma = default_sigma(R) if sigma is None else check_positive("sigma", sigma)
        self.params = params
        self.initial_edges = (
            edges(initial_x, R) if initial_x is not None else np.zeros((0, 2), dtype=np.intp)
        )
        self._last_active = np.zeros((0, 2), dtype=np.intp)
        self._last_fixed_active = np.zeros(0, dtype=np.intp)  # binding connectivity rows
        self._last_local = np.zeros(0, dtype=np.intp)  # binding local edges (indices)
        self._last_speed = 0.0
        self._warm = False  # a solved step exists to warm-start from
        self._skip_active_set = 0  # steps left before the active-set method is tried again
        self._backoff = 1
        if kind == "local" and initial_x is None:
            raise ParameterError("initial_x", None, "the local controller needs the initial positions")

    def step(self, x: np.ndarray, u_des: np.ndarray) -> ControlStep:
        p = self.params
        blocks: list[Constraints] = []
        if self.kind == "global":
            low = low_spectrum_gradients(x, self.R, self.sigma, p.eig_band, p.eig_max)
            lam, degenerate = float(low.lambdas[0]), low.degenerate
            blocks.append(spectral_constraints(low.lambdas, low.grads, p.eps, p.alpha, p.gain))
        else:
            spec = fiedler(x, self.R, self.sigma)
            lam, degenerate = spec.lambda2, spec.degenerate
        h = lam - p.eps
        if self.kind == "off":
            return ControlStep(np.array(u_des, dtype=float), lam, h, degenerate, None, 0)
        local = (
            local_pair_rows(x, self.initial_edges, self.R, p.alpha, p.gain) if self.kind == "local" else None
        )
        if p.solver == "active_set" and p.u_max is None and self._warm and self._skip_active_set == 0:
            res, n_rows = self._solve_with_candidates(x, u_des, blocks, local)
        else:
            self._skip_active_set = max(0, self._skip_active_set - 1)
            res, n_rows = self._solve_lazily(x, u_des, blocks, local)
        return ControlStep(res.u, lam, h, degenerate, res, n_rows)

    def _solve_with_candidates(
        self, x: np.ndarray, u_des: np.ndarray, blocks: list[Constraints], local: PairRows | None
    ) -> tuple[FilterResult, int]:
        """``filter.solver=active_set``: every pair closer than ``d*(U)`` is a row, in one QP.

        Rows outside the working set cost the active-set method one residual evaluation, not a
        factorisation, so instead of constraint generation it gets all local rows and all
        candidate pairs (kept implicit, :class:`~conncbf.core.cbf.PairRows`) for a guessed bound ``U``
        on the speeds (1.25 × the larger of ``max ‖u_des,i‖`` and last step's ``max ‖u_i‖``). If
        the solution is faster than ``U`` the guess grows and the QP is solved again; otherwise
        every pair left out is beyond ``d*(U)`` and cannot be violated (module docstring), so
        ``u`` is the optimum of the QP with all N(N−1)/2 pairs. When the active-set method does
        not certify its answer, the step falls back to Clarabel with constraint generation, and
        the next 1, 2, 4, … 64 steps (doubling while failures repeat) go straight to Clarabel.
        """
        p = self.params
        kc = p.k_collision
        N = x.shape[0]
        speed = lambda u: float(np.linalg.norm(u.reshape(N, -1), axis=1).max())  # noqa: E731
        U = 1.25 * max(speed(u_des), self._last_speed)
        fixed = blocks + ([local] if local is not None else [])
        n_conn = sum(blk.m for blk in blocks)
        n_fixed = sum(blk.m for blk in fixed)
        warm_fixed = np.concatenate(
            [self._last_fixed_active[self._last_fixed_active < n_conn], n_conn + self._last_local]
        )
        last = self._last_active[:, 0] * N + self._last_active[:, 1]
        res, cand = None, np.zeros((0, 2), dtype=np.intp)
        for _ in range(8):
            extra: list = []
            was = np.zeros(0, dtype=np.intp)
            if p.d_min > 0:
                cand = pairs_closer_than(x, safe_radius(U, p.d_min, p.alpha, kc), sort=False)
                extra = [collision_pair_rows(x, cand, p.d_min, p.alpha, kc)]
                if last.size:
                    was = np.flatnonzero(np.isin(cand[:, 0] * N + cand[:, 1], last, kind="table"))
            res = self._solve(u_des, fixed + extra, np.concatenate([warm_fixed, n_fixed + was]), fallback=False)
            if res is None or not res.success or p.d_min <= 0 or speed(res.u) <= U:
                break
            U = 1.25 * speed(res.u)
        if res is None or not res.success:
            # back off: a failed attempt costs about a Clarabel step, and degenerate stretches
            # (many more tight rows than inputs) tend to last; skip 1, 2, 4, ... 64 steps
            self._skip_active_set = self._backoff
            self._backoff = min(64, 2 * self._backoff)
            return self._solve_lazily(x, u_des, blocks, local)
        self._backoff = 1
        act = res.binding("collision")
        self._last_active = cand[act - n_fixed] if act.size else np.zeros((0, 2), dtype=np.intp)
        self._last_local = res.binding("local") - n_conn
        self._remember_fixed(res)
        return res, _rows_of(res, "collision")

    def _solve_lazily(
        self, x: np.ndarray, u_des: np.ndarray, blocks: list[Constraints], local: PairRows | None
    ) -> tuple[FilterResult, int]:
        """Constraint generation over collision pairs and local edges (exact, module docstring).

        Start with the rows that were binding last step (on the first step: those ``u_des``
        itself violates); after each solve, check every local edge and every pair closer than
        ``d*(max ‖u_i‖)`` against the solution and add the violated ones. Stops when none is
        violated: the solution of the smaller QP then satisfies every row of the full one, so
        it is the full QP's optimum.
        """
        p = self.params
        kc = p.k_collision
        with_coll = p.d_min > 0

        def violated(u: np.ndarray, U: float) -> np.ndarray:
            cand = pairs_closer_than(x, safe_radius(U, p.d_min, p.alpha, kc))
            if cand.size == 0:
                return cand
            c = collision_pair_rows(x, cand, p.d_min, p.alpha, kc)
            return cand[c.residual(u) < -1e-9 * (1.0 + np.abs(c.b))]

        def violated_local(u: np.ndarray) -> np.ndarray:
            assert local is not None
            return np.flatnonzero(local.residual(u) < -1e-9 * (1.0 + np.abs(local.b)))

        speed = lambda u: float(np.linalg.norm(u, axis=1).max())  # noqa: E731
        cold = not self._warm
        active = np.zeros((0, 2), dtype=np.intp)
        if with_coll:
            active = violated(u_des, speed(u_des)) if cold else self._last_active
        loc = np.zeros(0, dtype=np.intp)
        if local is not None:
            loc = violated_local(u_des) if cold else self._last_local
        seen: set[tuple[int, int]] = {tuple(q) for q in active.tolist()}
        res = None
        for _ in range(12):
            extra: list = []
            if local is not None:
                extra.append(local.select(loc))
            if with_coll:
                extra.append(collision_constraints(x, active, p.d_min, p.alpha, kc))
            res = self._solve(u_des, blocks + extra, solver="clarabel")
            if not res.success:
                break
            new_loc = np.setdiff1d(violated_local(res.u), loc) if local is not None else loc[:0]
            new: list = []
            if with_coll:
                U = p.u_max if p.u_max is not None else speed(res.u)
                new = [q for q in violated(res.u, U).tolist() if tuple(q) not in seen]
            if not new and not new_loc.size:
                break
            seen.update(tuple(q) for q in new)
            if new:
                active = np.vstack([active.reshape(-1, 2), np.asarray(new)])
            loc = np.union1d(loc, new_loc)
        else:  # pragma: no cover - safety net: every row that could ever bind
            U = p.u_max if p.u_max is not None else 2.0 * speed(res.u)
            active = pairs_closer_than(x, safe_radius(U, p.d_min, p.alpha, kc)) if with_coll else active
            loc = np.arange(local.m) if local is not None else loc
            extra = ([local.select(loc)] if local is not None else []) + (
                [collision_constraints(x, active, p.d_min, p.alpha, kc)] if with_coll else []
            )
            res = self._solve(u_des, blocks + extra, solver="clarabel")
        assert res is not None
        off = dict((kind, lo) for kind, lo, _ in res.spans)
        act = res.binding("collision")
        self._last_active = active[act - off["collision"]] if act.size else np.zeros((0, 2), dtype=np.intp)
        b_loc = res.binding("local")
        self._last_local = loc[b_loc - off["local"]] if b_loc.size else np.zeros(0, dtype=np.intp)
        self._remember_fixed(res)
        return res, _rows_of(res, "collision")

    def _remember_fixed(self, res: FilterResult) -> None:
        """Keep the binding connectivity rows (row indices) to warm-start the next step."""
        self._last_fixed_active = res.binding("connectivity")

    def _solve(
        self,
        u_des: np.ndarray,
        blocks: list,
        warm: np.ndarray | None = None,
        fallback: bool = True,
        solver: str | None = None,
    ) -> FilterResult | None:
        p = self.params
        if warm is None:
            warm = self._last_fixed_active
        res = solve_qp(
            u_des,
            blocks,
            u_max=p.u_max,
            policy=p.infeasible,
            penalty=p.slack_penalty,
            tol=p.tol,
            solver=solver or p.solver,
            warm=warm,
            fallback=fallback,
        )
        if res is not None and res.success:
            self._warm = True
            self._last_speed = float(np.linalg.norm(res.u, axis=1).max()) if res.u.size else 0.0
        return res
