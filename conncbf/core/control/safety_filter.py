"""The safety filter: graph maths + CBF rows + row selection + the QP front-end, one step at a time.

``SafetyFilter(kind, R, params, initial_x=x0)`` is the object a user builds and the object
:func:`conncbf.core.sim.simulate` runs (Gymnasium style: ``reset(x0)``, then ``step(x, u_des)``).
Any object with the :class:`Filter` protocol can be run instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Protocol, runtime_checkable

import numpy as np

from conncbf.core.cbf import Constraints, PairRows, class_k, local_pair_rows, spectral_constraints
from conncbf.core.control.backoff import Backoff
from conncbf.core.control.params import CONTROLLERS, FilterParams
from conncbf.core.control.rows import VIOLATION_RTOL, RowGenerator, WarmStart, speed
from conncbf.core.control.small_n import SmallN
from conncbf.core.discrete import discrete_cbf_margin, initial_margin, secant_curvature
from conncbf.core.eigenspace import (
    Eigenspace,
    eigenspace_basis,
    eigenspace_coefficients,
    eigenspace_from_eigs,
    psd_triangle_rows,
    soc_rows,
    svec_index,
)
from conncbf.core.graph import (
    DenseGeometry,
    Pairs,
    check_positions,
    default_sigma,
    edges,
    fiedler,
    fiedler_of,
    fiedler_value_of,
    low_spectrum_eigs,
    low_spectrum_gradients,
    pairs_within,
)
from conncbf.core.qp import ConeBlock, QPProblem, QPResult, daqp_backend, solve_qp
from conncbf.errors import ParameterError, check_positive

#: constraint-generation rounds before the safety net (every row that could bind)
MAX_GENERATION_ROUNDS = 12
#: speed-bound guesses of the active-set path before giving up the step to Clarabel
MAX_SPEED_GUESSES = 8
#: the active-set path's speed bound: this factor times the larger of max ‖u_des,i‖ and last
#: step's max ‖u_i‖ (times the speed of a solution that exceeded the previous guess)
SPEED_GUESS_MARGIN = 1.1
#: re-solves of the sampled-data check (``filter.discrete=verify``) per step
MAX_DISCRETE_RETRIES = 4
#: a discrete CBF margin ≥ −DISCRETE_TOL (barrier units) counts as satisfied: round-off of λ2 and
#: of d² at the next state, three orders below the 1e-9 of the guarantee
DISCRETE_TOL = 1e-12
#: ``filter.solver=auto`` (the default): the strategy of the QPs with local or collision rows
#: (:meth:`SafetyFilter._solve_lazily`), the exact dense backend (Clarabel where it cannot certify)
ROWS_SOLVER = "dense"


@dataclass
class FilterStep:
    """What one filter step computed: the filtered input and the figures behind it."""

    u: np.ndarray
    lambda2: float
    h: float
    degenerate: bool
    result: QPResult | None  # None: no QP ran (kind "off")
    n_collision_rows: int
    discrete_margin: float = math.nan  # smallest discrete CBF margin at x + dt·u (NaN: not checked)
    discrete_retries: int = 0  # re-solves of the sampled-data check
    eig_dim: int = 0  # dimension m of the eigenspace condition (0: no connectivity condition)
    collision_binding: int = 0  # collision rows with a positive multiplier at the solution


@runtime_checkable
class Filter(Protocol):
    """What :func:`~conncbf.core.sim.simulate` needs from a safety filter."""

    R: float  # communication range: the simulator records which initial edges stay within it

    def reset(self, x0: np.ndarray, dt: float | None = None) -> None:
        """Start an episode at ``x0`` (N, n) with Euler step ``dt`` (None: unknown, no sampled-data
        check): forget warm starts, fix initial edges. :func:`~conncbf.core.sim.simulate` passes dt."""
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

    ``crossing`` (issue 9 §1): with ``lmi`` the eigenvalues within the band enter as one cone
    ``Vᵀ L̇(u) V + α(Λ_V − εI) ⪰ 0`` (:func:`eigenspace_condition`); with one eigenvalue in the band
    it is the paper's row itself, so such steps are bit for bit those of ``rows``.
    ``discrete`` (issue 9 §2): with ``verify`` and a known ``dt`` (``reset(x0, dt=...)``) each
    solution is checked at ``x + dt·u`` (:meth:`_verify`) and the failing rows tightened.
    """

    def __init__(
        self,
        kind: str,
        R: float,
        params: FilterParams | None = None,
        initial_x: np.ndarray | None = None,
        sigma: float | None = None,
        fast: bool = True,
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
        self.dt: float | None = None
        #: the lean small-team path (:mod:`conncbf.core.control.small_n`, same numbers bit for bit);
        #: ``fast=False`` runs every step on the reference path
        self.fast = bool(fast)
        self._small = SmallN(self) if self.fast and SmallN.applies(self) else None
        #: pair geometry of the states checked by the last step's sampled-data check, by the
        #: state's bytes (:meth:`_geometry`)
        self._next_geo: dict[bytes, DenseGeometry] = {}
        if initial_x is not None:
            self.reset(initial_x)

    def reset(self, x0: np.ndarray, dt: float | None = None) -> None:
        """Start an episode at ``x0`` with Euler step ``dt``: initial edges from ``x0``, no warm
        start, no back-off. ``dt`` enables the sampled-data check (``filter.discrete=verify``);
        None (e.g. a filter stepped by hand) leaves it off."""
        x0 = check_positions(x0, "robots.positions")
        self.initial_edges = edges(x0, self.R)
        self.warm = WarmStart()
        self.backoff.reset()
        self._next_geo.clear()
        self.dt = None if dt is None else check_positive("sim.dt", dt)

    def step(self, x: np.ndarray, u_des: np.ndarray) -> FilterStep:
        if self._small is not None:
            out = self._small.step(x, u_des)
            if out is not None:
                return out
        return self.reference_step(x, u_des)

    def reference_step(self, x: np.ndarray, u_des: np.ndarray) -> FilterStep:
        """The step on the reference path (what the lean path reproduces, and runs otherwise)."""
        geo = self._geometry(x)
        lam, degenerate, blocks, cones = self._connectivity(x, geo)
        h = lam - self.params.eps
        eig_dim = sum(b.m for b in blocks) + sum(c.m for c in cones)
        if self.kind == "off":
            return FilterStep(np.array(u_des, dtype=float), lam, h, degenerate, None, 0)
        local = None
        if self.kind == "local":
            local = local_pair_rows(x, self.initial_edges, self.R, self.params.alpha, self.params.gain)
        gen = RowGenerator(x, self.params, local, geometry=geo)
        if all(c.cone == "soc" for c in cones) and self._attempt_active_set():
            res = self._solve_with_candidates(gen, u_des, blocks, cones)
        else:
            res = self._solve_lazily(gen, u_des, blocks, cones)
        margin, retries = math.nan, 0
        if self.params.discrete == "verify" and self.dt is not None and res.found:
            res, margin, retries = self._verify(x, u_des, h, gen, blocks, cones, res)
        return FilterStep(
            res.u, lam, h, degenerate, res, res.rows_of_kind("collision"), margin, retries, eig_dim,
            int(res.binding("collision").size),
        )

    def _geometry(self, x: np.ndarray) -> DenseGeometry | None:
        """The pair geometry of ``x`` for a small team (:class:`~conncbf.core.graph.DenseGeometry`,
        None otherwise): that of last step's sampled-data check when ``x`` is one of its checked
        states — :func:`~conncbf.core.sim.simulate` steps to exactly ``x + dt·u`` — else computed.
        The other checked states are forgotten."""
        cache = self._next_geo
        geo = None
        if cache:
            if type(x) is np.ndarray and x.dtype == np.float64 and x.ndim == 2:
                geo = cache.get(x.tobytes())
                if geo is not None and geo.shape != x.shape:
                    geo = None
            cache.clear()
        if geo is None and DenseGeometry.applies(x):
            geo = DenseGeometry(x)
        return geo

    def _connectivity(
        self, x: np.ndarray, geo: DenseGeometry | None = None
    ) -> tuple[float, bool, list[Constraints], list[ConeBlock]]:
        """λ2, its degeneracy flag and the connectivity rows / cone of the global kind.

        With the geometry of ``x`` one eigendecomposition serves the eigenvalue rows and the
        eigenspace condition (both ask LAPACK for eigenpairs 1..min(eig_max + 2, N))."""
        p = self.params
        if self.kind == "global":
            es: Eigenspace | None = None
            pairs: Pairs | None = None
            if geo is not None:
                lap = geo.laplacian(self.R, self.sigma)
                low, vals, vecs = low_spectrum_eigs(lap, p.eig_band, p.eig_max)
                pairs = lap.pairs
            else:
                low = low_spectrum_gradients(x, self.R, self.sigma, p.eig_band, p.eig_max)
            lambdas, grads = (low.lambdas[:1], low.grads[:1]) if p.crossing == "none" else (low.lambdas, low.grads)
            if p.crossing == "lmi" and len(lambdas) > 1:
                if geo is not None:
                    es = eigenspace_from_eigs(vals, vecs, p.eig_band, p.eig_max)
                cone = eigenspace_condition(x, self.R, self.sigma, p, es, pairs)
                if cone is not None:
                    return float(low.lambdas[0]), low.degenerate, [], [cone]
            rows = spectral_constraints(lambdas, grads, p.eps, p.alpha, p.gain)
            return float(low.lambdas[0]), low.degenerate, [rows], []
        spec = fiedler_of(geo.laplacian(self.R, self.sigma)) if geo is not None else fiedler(x, self.R, self.sigma)
        return spec.lambda2, spec.degenerate, [], []

    @property
    def _lazy_solver(self) -> str:
        """Strategy of the constraint-generation solves: daqp or dense when chosen, else Clarabel
        (``auto``: of the solves with connectivity rows only, :meth:`_solve_lazily`)."""
        return self.params.solver if self.params.solver in ("daqp", "dense") else "clarabel"

    def _attempt_active_set(self) -> bool:
        p = self.params
        if p.solver == "active_set" and p.u_max is None and self.warm.ready and self.backoff.ready():
            return True
        self.backoff.tick()
        return False

    def _solve_with_candidates(
        self, gen: RowGenerator, u_des: np.ndarray, blocks: list[Constraints], cones: list[ConeBlock]
    ) -> QPResult:
        """``filter.solver=active_set``: every pair closer than ``d*(U)`` is a row, in one QP.

        Rows outside the working set cost the active-set method one residual evaluation, not a
        factorisation, so instead of constraint generation it gets all local rows and all
        candidate pairs (implicit :class:`~conncbf.core.cbf.PairRows`) for a guessed bound ``U`` on
        the speeds (:data:`SPEED_GUESS_MARGIN` × the larger of ``max ‖u_des,i‖`` and last step's
        ``max ‖u_i‖``). If the solution is faster than ``U`` the guess grows and the QP is solved
        again; otherwise every pair left out is beyond ``d*(U)`` and cannot be violated, so ``u``
        is the optimum over all pairs. When the active-set method does not certify its answer, the step goes to Clarabel
        with constraint generation and :class:`~conncbf.core.control.backoff.Backoff` schedules
        the next attempt.
        """
        fixed: list[Constraints | PairRows] = [*blocks, *([gen.local] if gen.local is not None else [])]
        n_conn = sum(blk.m for blk in blocks)
        warm_rows = self.warm.fixed_rows(n_conn)
        res, cand = self._guess_speed_bound(gen, u_des, fixed, warm_rows, cones)
        if not res.found:
            self.backoff.failure()
            return self._solve_lazily(gen, u_des, blocks, cones)
        self.backoff.success()
        self.warm.remember(res, cand, None)
        return res

    def _guess_speed_bound(
        self, gen: RowGenerator, u_des: np.ndarray, fixed: list, warm_rows: np.ndarray, cones: list[ConeBlock]
    ) -> tuple[QPResult, np.ndarray]:
        """Solve with the candidate pairs of a growing speed bound until the solution respects it.

        The first guess is :data:`SPEED_GUESS_MARGIN` × the larger of ``max ‖u_des,i‖`` and last
        step's ``max ‖u_i‖``, warm-started from last step's binding rows and the candidate rows last
        step's input violates at this state; a solution faster than its guess sets the next guess
        to the margin × its speed, and the next solve starts from its binding rows (the
        candidates of a larger bound include the previous ones)."""
        N = u_des.shape[0]
        n_fixed = sum(blk.m for blk in fixed)
        last = self.warm.pairs[:, 0] * N + self.warm.pairs[:, 1]
        hint = self.warm.u if self.warm.u is not None and self.warm.u.shape == u_des.shape else None
        U = SPEED_GUESS_MARGIN * max(speed(u_des), self.warm.speed)
        cand = np.zeros((0, 2), dtype=np.intp)
        for _ in range(MAX_SPEED_GUESSES):
            extra: list = []
            was = np.zeros(0, dtype=np.intp)
            if gen.with_collision:
                cand = gen.candidates(U, sort=False)
                rows = gen.pair_rows(cand)
                extra = [rows]
                if last.size:
                    was = np.flatnonzero(np.isin(cand[:, 0] * N + cand[:, 1], last, kind="table"))
                if hint is not None:
                    bad = (rows.residual(hint) < -VIOLATION_RTOL * (1.0 + np.abs(rows.b))).nonzero()[0]
                    was = np.union1d(was, bad)
                    hint = None
            res = self._solve(u_des, fixed + extra, np.concatenate([warm_rows, n_fixed + was]), fallback=False, cones=cones)
            if not res.found or not gen.with_collision or speed(res.u) <= U:
                break
            U = SPEED_GUESS_MARGIN * speed(res.u)
            warm_rows = res.binding("connectivity")
            if gen.local is not None:
                warm_rows = np.concatenate([warm_rows, res.binding("local")])
            hit = cand[res.binding("collision") - res.offset("collision")]
            last = hit[:, 0] * N + hit[:, 1]
        return res, cand

    def _solve_lazily(
        self,
        gen: RowGenerator,
        u_des: np.ndarray,
        blocks: list[Constraints],
        cones: list[ConeBlock] | None = None,
    ) -> QPResult:
        """Constraint generation over collision pairs and local edges (exact, see
        :mod:`conncbf.core.control.rows`): start from last step's binding rows, add the violated
        ones after each solve, stop when none is violated. The cone blocks (eigenspace LMI) are in
        every solve; the residual checks use each solve's u.

        With ``filter.solver=auto`` each solve with local or collision rows is the exact dense
        backend (:data:`ROWS_SOLVER`; Clarabel where it does not apply or certify): Clarabel at
        tol 1e-9 is off the optimum of these QPs by up to 3.1e-5 on the N = 40 paper run
        (tests/test_filter.py). A solve with connectivity rows only is Clarabel's (the closed form
        for one row): the step of the small-team path (:mod:`~conncbf.core.control.small_n`),
        which it must equal.
        """
        cones = cones or []
        active, loc = gen.start(u_des, self.warm)
        seen: set[tuple[int, int]] = {(int(a), int(b)) for a, b in active.tolist()}
        auto = self.params.solver == "auto"
        for _ in range(MAX_GENERATION_ROUNDS):
            extra = gen.blocks(active, loc)
            dense = auto and any(blk.m for blk in extra)
            res = self._solve(u_des, blocks + extra, solver=ROWS_SOLVER if dense else self._lazy_solver, cones=cones)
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
            res = self._solve(u_des, blocks + gen.blocks(active, loc), solver=self._lazy_solver, cones=cones)
        self.warm.remember(res, active, loc)
        return res

    def _discrete_check(
        self, x: np.ndarray, u: np.ndarray, h0: float, gen: RowGenerator
    ) -> tuple[float, float, np.ndarray, dict[tuple[int, int], float]]:
        """The discrete CBF conditions of the Euler step ``x⁺ = x + dt·u`` (:mod:`conncbf.core.discrete`).

        Returns the smallest margin (barrier units) and the failing parts: the connectivity
        deficit (``(h − dt·α(h)) − h(x⁺)`` of ``h = λ2 − ε``, global kind; 0 if satisfied), the
        local edges' deficits (``h = R² − d²``, same discrete condition) and the collision
        pairs with ``d(x⁺)² < d_min²`` with their deficits."""
        p = self.params
        dt = self.dt
        assert dt is not None
        x1 = x + dt * u
        geo = None
        if DenseGeometry.applies(x1):  # kept for the next step, which starts at x1 if u is applied
            geo = self._next_geo[x1.tobytes()] = DenseGeometry(x1)
        margins = [math.inf]
        conn_def = 0.0
        if self.kind == "global":
            lam1 = (
                fiedler_value_of(geo.laplacian(self.R, self.sigma))
                if geo is not None
                else fiedler(x1, self.R, self.sigma).lambda2
            )
            m = float(discrete_cbf_margin(lam1 - p.eps, h0, dt, p.alpha, p.gain))
            margins.append(m)
            conn_def = -m if m < -DISCRETE_TOL else 0.0
        loc_def = np.zeros(0)
        if gen.local is not None and gen.local.m:
            i, j = gen.local.i, gen.local.j
            h1 = self.R**2 - np.einsum("pk,pk->p", x1[i] - x1[j], x1[i] - x1[j])
            m_loc = discrete_cbf_margin(h1, gen.local.h, dt, p.alpha, p.gain)
            margins.append(float(m_loc.min()))
            loc_def = np.where(m_loc < -DISCRETE_TOL, -m_loc, 0.0)
        pair_def: dict[tuple[int, int], float] = {}
        if gen.with_collision:
            close = geo.pairs(p.d_min) if geo is not None else pairs_within(x1, p.d_min, sort=True)
            if close.i.size:
                g = close.d2 - p.d_min**2
                margins.append(float(g.min()))
                bad = (g < -DISCRETE_TOL).nonzero()[0]
                pair_def = dict(
                    zip(zip(close.i[bad].tolist(), close.j[bad].tolist()), (-g[bad]).tolist())
                )
        return min(margins), conn_def, loc_def, pair_def

    def _verify(
        self,
        x: np.ndarray,
        u_des: np.ndarray,
        h0: float,
        gen: RowGenerator,
        blocks: list[Constraints],
        cones: list[ConeBlock],
        res: QPResult,
    ) -> tuple[QPResult, float, int]:
        """Sampled-data check (issue 9 §2) of ``res``: evaluate the discrete CBF conditions at
        ``x + dt·u``; while one fails, raise the failing rows' right-hand sides and solve again
        (at most :data:`MAX_DISCRETE_RETRIES` times).

        A failing row's first margin (row units) is ``½·M·dt·‖u‖²`` with ``M`` the secant
        curvature of the failed step (:func:`~conncbf.core.discrete.initial_margin`; = deficit/dt),
        after a further failure ``max(2μ, μ + deficit/dt)``. The connectivity row / LMI
        (``M(u) ⪰ μI``), local edges and collision pairs are tightened independently. A re-solve
        that finds nothing keeps the last solution; the margin recorded is that of the applied u.
        Returns the result, the discrete margin and the retries."""
        dt = self.dt
        assert dt is not None
        margin, conn_def, loc_def, pair_def = self._discrete_check(x, res.u, h0, gen)
        mu_conn = 0.0
        mu_loc = np.zeros(loc_def.size)
        retries = 0

        def grow(mu: float, deficit: float) -> float:
            first = initial_margin(secant_curvature(deficit, res.u, dt), res.u, dt) if np.any(res.u) else deficit / dt
            return first if mu == 0.0 else max(2.0 * mu, mu + first)

        base_local = gen.local
        while margin < -DISCRETE_TOL and retries < MAX_DISCRETE_RETRIES:
            if conn_def > 0:
                mu_conn = grow(mu_conn, conn_def)
            for k in np.flatnonzero(loc_def > 0):
                mu_loc[k] = grow(float(mu_loc[k]), float(loc_def[k]))
            for q, dfc in pair_def.items():
                gen.pair_mu[q] = grow(gen.pair_mu.get(q, 0.0), dfc)
            if base_local is not None and mu_loc.any():
                gen.local = replace(base_local, b=base_local.b + mu_loc)
            t_blocks = [replace(b, b=b.b + mu_conn) for b in blocks] if mu_conn else blocks
            t_cones = [c.tightened(mu_conn) for c in cones] if mu_conn else cones
            new = self._solve_lazily(gen, u_des, t_blocks, t_cones)
            retries += 1
            if not new.found:
                break
            res = new
            margin, conn_def, loc_def, pair_def = self._discrete_check(x, res.u, h0, gen)
        return res, margin, retries

    def _solve(
        self,
        u_des: np.ndarray,
        blocks: list,
        warm: np.ndarray | None = None,
        fallback: bool = True,
        solver: str | None = None,
        cones: list[ConeBlock] | None = None,
    ) -> QPResult:
        p = self.params
        solver = solver or p.solver
        if solver == "auto":
            solver = "clarabel"
        if solver == "daqp" and cones:
            solver = "clarabel"  # DAQP has no cones: a step with the eigenspace condition goes to Clarabel
        if solver == "daqp":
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
            solver=solver,
            warm=self.warm.fixed if warm is None else warm,
            fallback=fallback,
            cones=tuple(cones or ()),
        )
        if res.found:
            self.warm.solved(res)
        return res


def eigenspace_condition(
    x: np.ndarray,
    R: float,
    sigma: float,
    p: FilterParams,
    es: Eigenspace | None = None,
    pairs: Pairs | None = None,
) -> ConeBlock | None:
    """The eigenspace condition ``M(u) = Vᵀ L̇(u) V + α(Λ_V − εI) ⪰ 0`` (issue 9 §1,
    :mod:`conncbf.core.eigenspace`) over the eigenvalues within ``eig_band`` of λ2 (at most
    ``eig_max``), as a cone block (:func:`lmi_block`). None when only λ2 is in the band (then the
    paper's row applies, eq. full_constraint). ``es`` (the eigenspace of ``x``, e.g. from
    :func:`~conncbf.core.eigenspace.eigenspace_from_eigs`) and ``pairs`` (``pairs_within(x, R)``)
    are computed when not given."""
    if es is None:
        es = eigenspace_basis(x, R, sigma, p.eig_band, p.eig_max)
    if es.lambdas.size < 2:
        return None
    return lmi_block(eigenspace_coefficients(x, R, sigma, es.V, pairs), es.lambdas, p)


def lmi_block(C: np.ndarray, lambdas: np.ndarray, p: FilterParams) -> ConeBlock:
    """``M(u) = Σ C u + diag(α(λ_j − ε)) ⪰ 0`` (C of shape (m, m, N·n), m ≥ 2) as a cone block:
    m = 2 the exact second-order cone ``(M11 + M22, M11 − M22, 2 M12) ∈ SOC(3)``
    (:func:`~conncbf.core.eigenspace.soc_rows`), m ≥ 3 Clarabel's PSD triangle
    (:func:`~conncbf.core.eigenspace.psd_triangle_rows`)."""
    lambdas = np.asarray(lambdas, dtype=float)
    m = lambdas.size
    d = np.atleast_1d(np.asarray(class_k(lambdas - p.eps, p.alpha, p.gain), dtype=float))
    if m == 2:
        A, b = soc_rows(C, lambdas, p.eps, p.alpha, p.gain)
        return ConeBlock("connectivity", -A, b, "soc", 3, np.array([2.0, 0.0, 0.0]), C, d)
    A, b = psd_triangle_rows(C, lambdas, p.eps, p.alpha, p.gain)
    r, c = svec_index(m)
    return ConeBlock("connectivity", -A, b, "psd", m, (r == c).astype(float), C, d)


#: the previous names
SafetyController = SafetyFilter
ControlStep = FilterStep
