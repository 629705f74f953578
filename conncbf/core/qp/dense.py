"""Backend ``dense``: exact solution of eq. (qp) without speed limit, by its dual or an active set.

The QP ``min ½‖u − u_des‖²  s.t.  A u ≥ b`` (A: the m stacked CBF rows) has the dual

    min_{λ ≥ 0}  ½ λᵀ(A Aᵀ)λ − (b − A u_des)ᵀλ,        u = u_des + Aᵀλ              (dual)

(KKT of eq. (qp): stationarity holds by construction, ``A u − b = (AAᵀ)λ − (b − Au_des)`` is the
dual's gradient). Small problems (:func:`small`) solve (dual), a bound-constrained QP on the
m × m Gram matrix, with DAQP (a dual active-set method, exact up to round-off; the primal form
``H = I`` when there are more rows than inputs or the dual is not certified). Large ones (the
hundreds of binding collision rows of N = 1000) use the sparse primal-dual active-set method of
:mod:`conncbf.core.qp.active_set`, warm-started from solve to solve.

A second-order cone block ``s(u) = F u + f ∈ SOC(3)`` (the m = 2 eigenspace LMI of
:func:`conncbf.core.control.safety_filter.lmi_block`: ``s0 ≥ ‖(s1, s2)‖``) ends in one of three
ways, tried in turn (:func:`conncbf.core.qp.cone.cone_qp`): the cone does not bind (the rows alone); the apex
``s(u*) = 0`` (three equality rows, optimal when their multiplier lies in the cone); or the
boundary. The cone is the intersection of the half-spaces ``s0 − w·(s1, s2) ≥ 0`` over unit
``w = (cos θ, sin θ)``: one cut is a relaxation, and its exact solution ``u_θ`` is optimal when
the cone holds there; the binding cut is the one along ``(s1, s2)(u*)``, so θ is the root of
``g(θ) = angle((s1, s2)(u_θ)) − θ`` (bracketing secant, :func:`_boundary`).

Every answer is certified on every row before it is returned (``λ ≥ 0``,
``A u − b ≥ −tol(1+|b|)``, rows with ``λ > 0`` tight to that tolerance; equality rows held; the
cone ``s0 − ‖(s1, s2)‖ ≥ −tol(1 + ‖f‖∞)``); anything else is reported as not certified
(``DenseUncertified``) and the front-end solves the step by the Clarabel path, which also decides
infeasibility and relaxes. ``residual`` is ``A u − b`` over all rows.
"""

from __future__ import annotations

import functools
import time

import numpy as np

from conncbf.core.qp.active_set import active_set_rows
from conncbf.core.qp.cone import RowsSolver, cone_applies, cone_qp, soc_projection
from conncbf.core.qp.problem import QPProblem, QPStatus, Solution

_INF = 1e30  # DAQP's "no bound"

#: most rows (plus the cone's) solved by DAQP (the dual on the dense Gram matrix when there are
#: fewer rows than inputs, else the primal); larger problems by the sparse primal-dual active-set
#: method. The N = 40 paper run's cold start has 140 collision rows for 80 inputs: DAQP's primal
#: certifies them where the active set cannot
MAX_ROWS = 400
#: most inputs (N·n) of the DAQP path
MAX_VARS = 400
#: the dual's iteration budget per row (plus 10): on a well-conditioned Gram matrix DAQP adds or
#: drops one row per iteration and ends within about k of them (measured ≤ 0.5·k over the paper's
#: N = 40 run), while a nearly singular one (dependent collision rows of a compressed formation,
#: condition 1e19) cycles for thousands -- the primal form (H = I) then answers in about n of them
DUAL_ITERATIONS = 2


def applies(problem: QPProblem) -> bool:
    """No speed limit, and at most one cone block: SOC(3) or a PSD triangle (the eigenspace LMI;
    a PSD cone is certified when it does not bind or binds at its apex ``M(u) = 0``)."""
    return problem.u_max is None and cone_applies(problem)


@functools.lru_cache(maxsize=64)
def _bounds(k: int, free: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """DAQP's empty general-constraint matrix and the bounds ``λ_i ≥ 0`` (``i ≥ free``; cached,
    DAQP only reads them)."""
    lo = np.zeros(k)
    lo[:free] = -_INF
    return np.zeros((0, k)), np.full(k, _INF), lo


def nonnegative_qp(H: np.ndarray, c: np.ndarray, feas: np.ndarray, free: int = 0) -> np.ndarray | None:
    """``argmin ½λᵀHλ − cᵀλ`` over ``λ_i ≥ 0`` for ``i ≥ free`` (the first ``free`` entries are the
    multipliers of equality rows, unconstrained), or None.

    Solved by DAQP (a dual active-set method, exact up to round-off) with simple bounds only.
    ``w = c − Hλ`` is minus the primal residual of each row (``feas``: its tolerance). Round-off
    multipliers DAQP leaves on rows satisfied strictly (``w < −feas``; 1e-31 seen) are cleared,
    larger ones are not accepted; the caller certifies the KKT conditions on the primal rows."""
    import daqp  # loaded on first use

    k = c.size
    A0, hi, lo = _bounds(k, free)
    lam, _, flag, _ = daqp.solve(H, -c, A0, hi, lo, primal_tol=1e-14, iter_limit=DUAL_ITERATIONS * (k + 10))
    if int(flag) != 1:
        return None
    lam = np.asarray(lam, dtype=float)
    if free:
        lb = lam[free:]
        np.maximum(lb, 0.0, out=lb)
        slack = (c[free:] - H[free:] @ lam) < -feas[free:]
    else:
        np.maximum(lam, 0.0, out=lam)
        lb = lam
        slack = (c - H @ lam) < -feas
    if slack.any():
        if lb[slack].max() > 1e-12 * (1.0 + float(lb.max())):
            return None
        lb[slack] = 0.0
    return lam


@functools.lru_cache(maxsize=16)
def _identity(n: int) -> np.ndarray:
    """The primal Hessian ``I`` (cached; DAQP only reads it)."""
    return np.eye(n)


def _multipliers(
    ud: np.ndarray,
    Ab: np.ndarray,
    b: np.ndarray,
    H: np.ndarray,
    c: np.ndarray,
    feas: np.ndarray,
    free: int = 0,
    primal: bool = False,
) -> np.ndarray | None:
    """The multipliers ``λ`` of the rows ``Ab u ≥ b`` (the first ``free`` ones equalities) at the
    optimum, ``u = u_des + Abᵀλ``: from (dual) when the Gram matrix can be positive definite
    (no more rows than inputs), else, or when that is not certified, from the primal QP
    (``H = I``; DAQP's multipliers of lower bounds are ``−λ``), or None."""
    import daqp  # loaded on first use

    k, nv = Ab.shape
    if k <= nv and not primal:
        lam = nonnegative_qp(H, c, feas, free)
        if lam is not None:
            return lam
    sense = np.zeros(k, dtype=np.int32)
    sense[:free] = 5  # DAQP: equality
    _, _, flag, info = daqp.solve(
        _identity(nv), -ud, Ab, np.where(sense == 5, b, _INF), b, sense, primal_tol=1e-14, iter_limit=50 * (k + nv)
    )
    if int(flag) != 1:
        return None
    lam = -np.asarray(info["lam"], dtype=float)
    lam[free:] = np.maximum(lam[free:], 0.0)
    return lam


def _certified_rows(A: np.ndarray, b: np.ndarray, u: np.ndarray, lam: np.ndarray, feas: np.ndarray) -> np.ndarray | None:
    """``A u − b`` when ``λ ≥ 0``, every row holds to ``feas`` and rows with ``λ > 0`` are tight
    (the KKT conditions of eq. (qp) at ``u = u_des + Aᵀλ``), else None."""
    r = A @ u - b
    if not r.size:
        return r
    if (r + feas).min() < 0.0 or lam.min() < 0.0:
        return None
    on = lam > 0
    if on.any() and (np.abs(r[on]) - feas[on]).max() > 0.0:
        return None
    return r


def _dense_rows(problem: QPProblem) -> np.ndarray:
    G = problem.rows
    flat = G.rows * G.n_vars + G.cols
    return np.bincount(flat, weights=G.vals, minlength=G.m * G.n_vars).reshape(G.m, G.n_vars)


def _daqp_rows(problem: QPProblem) -> RowsSolver:
    """Rows solver of small problems: (dual) by DAQP, ``AAᵀ`` formed once."""
    ud = problem.ud
    A = _dense_rows(problem)
    b = problem.rows.b
    feas = problem.tol * (1.0 + np.abs(b))
    AAt = A @ A.T
    c_rows = b - A @ ud

    def solve_rows(E: np.ndarray, e: np.ndarray, n_eq: int):
        q = E.shape[0]
        if q == 0:
            if A.shape[0] == 0:
                return ud.copy(), np.zeros(0), np.zeros(0)
            Ab, bb, H, c, fb = A, b, AAt, c_rows, feas
        else:
            EAt = E @ A.T
            H = np.empty((q + A.shape[0], q + A.shape[0]))
            H[:q, :q] = E @ E.T
            H[:q, q:] = EAt
            H[q:, :q] = EAt.T
            H[q:, q:] = AAt
            Ab, bb = np.concatenate([E, A]), np.concatenate([e, b])
            c = np.concatenate([e - E @ ud, c_rows])
            fb = np.concatenate([problem.tol * (1.0 + np.abs(e)), feas])
        # the dual first (when it can be definite); a rank-deficient Gram matrix (e.g. a local and a
        # collision row of one pair: ± the same row) can leave its answer uncertified, then the
        # primal form (H = I), which does not depend on the rows' rank
        for primal in (False, True) if Ab.shape[0] <= Ab.shape[1] else (True,):
            lam = _multipliers(ud, Ab, bb, H, c, fb, n_eq, primal)
            if lam is None:
                continue
            u = ud + Ab.T @ lam
            rb = _certified_rows(Ab[n_eq:], bb[n_eq:], u, lam[n_eq:], fb[n_eq:])
            if rb is None or (n_eq and float(np.abs(Ab[:n_eq] @ u - bb[:n_eq]).max()) > float(fb[:n_eq].max())):
                continue
            return u, lam, rb[q - n_eq:]
        return None

    return solve_rows


def small(problem: QPProblem) -> bool:
    """At most :data:`MAX_ROWS` rows and :data:`MAX_VARS` inputs: DAQP on the Gram matrix."""
    return problem.m <= MAX_ROWS and problem.ud.size <= MAX_VARS


def solve(problem: QPProblem) -> Solution:
    """The hard QP exactly: small problems by (dual) with DAQP, large ones by the sparse
    primal-dual active-set method, a SOC(3) cone by its apex or cut angle (:func:`cone_qp`);
    status failed (``solver_status="DenseUncertified"``) when the optimum is not certified."""
    t0 = time.perf_counter()
    if problem.cones and not problem.m:  # the cone alone: no rows solver to set up
        c = problem.cones[0]
        out = soc_projection(problem.ud, c.F, c.f, problem.tol * (1.0 + float(np.abs(c.f).max()))) \
            if c.cone == "soc" else None
        if out is not None:
            u, lam, r, it = out
            return Solution(u, lam, QPStatus.SOLVED, "DenseSolved", it, time.perf_counter() - t0, slack=np.zeros(0), residual=r)
    solve_rows = _daqp_rows(problem) if small(problem) else active_set_rows(problem)
    if problem.cones:
        out = cone_qp(problem, solve_rows, apex_first=small(problem))
    else:
        rows = solve_rows(np.zeros((0, problem.ud.size)), np.zeros(0), 0)
        out = None if rows is None else (*rows, 1)
    dt = time.perf_counter() - t0
    if out is None:
        return Solution(problem.ud.copy(), np.zeros(problem.m), QPStatus.FAILED, "DenseUncertified", 0, dt)
    u, lam, r, it = out
    return Solution(u, lam, QPStatus.SOLVED, "DenseSolved", it, dt, slack=np.zeros(0), residual=r)
