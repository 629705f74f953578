"""Backend ``active_set``: exact primal-dual active-set method for eq. (qp) without speed limit.

Only the working rows are ever built as a matrix; the other rows are only evaluated, so blocks may
be implicit :class:`~conncbf.core.cbf.PairRows` (thousands of candidate collision pairs cost one
residual evaluation in the first round; later rounds evaluate only those the round's step can
violate). When the method cannot certify the optimum the backend reports ``status=failed``
(``solver_status="ActiveSetUncertified"``) and the front-end decides the fallback.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse as sp

from conncbf.core.cbf import Constraints, PairRows
from conncbf.core.qp.cone import RowsSolver, cone_applies, cone_qp
from conncbf.core.qp.problem import Block, QPProblem, QPStatus, Solution

#: working sets up to this many rows use a dense Cholesky factorisation of ``G_W G_Wᵀ``; larger
#: ones a sparse LDLᵀ (QDLDL, approximate-minimum-degree ordering)
DENSE_KKT_MAX = 300


def _working_rows(blocks: list[Block], spans: list[tuple[int, int]], idx: np.ndarray, n_vars: int):
    """The rows ``idx`` (global, ascending) of ``blocks`` as one matrix (dense when small; CSR
    straight from the triplets when they come row by row, as every block's do)."""
    parts, off = [], 0
    for blk, (lo, hi) in zip(blocks, spans):
        a, z = np.searchsorted(idx, [lo, hi])
        if z > a:
            c = blk.select(idx[a:z] - lo)
            parts.append((c.rows + off, c.cols, c.vals))
            off += z - a
    rows, cols, vals = (np.concatenate(v) for v in zip(*parts))
    if off <= DENSE_KKT_MAX:
        return np.bincount(rows * n_vars + cols, weights=vals, minlength=off * n_vars).reshape(off, n_vars)
    if rows.size and bool((rows[1:] >= rows[:-1]).all()):
        start = np.zeros(off + 1, dtype=np.intp)
        np.cumsum(np.bincount(rows, minlength=off), out=start[1:])
        return sp.csr_matrix((vals, cols, start), shape=(off, n_vars))
    return sp.csr_matrix((vals, (rows, cols)), shape=(off, n_vars))


def _gram_upper(GW: sp.csr_matrix) -> sp.csc_matrix:
    """The upper triangle of ``M = G_W G_Wᵀ`` in CSC form: M is symmetric, so the lower triangle
    of its CSR arrays (column ≤ row) read as CSC is the upper triangle."""
    M = GW @ GW.T
    M.sort_indices()
    n, ptr = M.shape[0], M.indptr
    row = np.repeat(np.arange(n), np.diff(ptr))
    keep = (M.indices <= row).nonzero()[0]
    cnt = np.bincount(row.take(keep), minlength=n)
    start = np.zeros(n + 1, dtype=ptr.dtype)
    np.cumsum(cnt, out=start[1:])
    return sp.csc_matrix((M.data.take(keep), M.indices.take(keep), start), shape=(n, n))


def _kkt_multipliers(GW, rhs: np.ndarray) -> np.ndarray | None:
    """``λ`` of ``(G_W G_Wᵀ) λ = rhs``, or None when the working rows are (nearly) dependent."""
    if isinstance(GW, np.ndarray):
        M = GW @ GW.T
        c, info = scipy.linalg.lapack.dpotrf(M, lower=0, clean=0, overwrite_a=1)
        d = np.abs(np.diag(c))
        if info != 0 or d.min() < 1e-5 * d.max():  # cond(G_W G_Wᵀ) beyond ~1e10
            return None
        lam, info = scipy.linalg.lapack.dpotrs(c, rhs, lower=0)
        return lam if info == 0 else None
    import qdldl  # loaded on first use

    try:
        ldl = qdldl.Solver(_gram_upper(GW), upper=True)
    except RuntimeError:  # a zero pivot: exactly singular
        return None
    d = ldl.factors()[1]
    if d.min() < 1e-10 * d.max():  # pivots of G_W G_Wᵀ: cond beyond ~1e10 (or not positive)
        return None
    lam = ldl.solve(rhs)
    return lam if np.all(np.isfinite(lam)) else None


#: rows added per round once the active-set method has switched to careful steps
CAREFUL_ADD = 8


@dataclass(frozen=True)
class ActiveSetSolution:
    u: np.ndarray
    duals: np.ndarray  # one multiplier per row of all blocks (0 off the working set)
    residual: np.ndarray  # G u − b over all rows
    rounds: int


def _screens(blocks: list[Block], u: np.ndarray) -> tuple[np.ndarray, list[np.ndarray | None]]:
    """``G u − b`` over all rows, and per block how far the inputs may move from ``u`` before a
    row can become violated: for implicit pair rows ``c_pᵀ(u_i − u_j) ≥ b_p`` the array
    ``r_p / (2‖c_p‖)``, ``r = G u − b`` (a row with ``c_p = 0`` never changes: ``+∞`` if
    ``r_p ≥ 0``, else ``−∞``); None for explicit rows (evaluated in full)."""
    res: list[np.ndarray] = []
    out: list[np.ndarray | None] = []
    for blk in blocks:
        r = blk.residual(u)
        res.append(r)
        if isinstance(blk, PairRows):
            c = blk.coef
            c2 = np.sqrt(np.einsum("kp,kp->p", c, c))
            c2 *= 2.0
            with np.errstate(divide="ignore", invalid="ignore"):
                reach = np.divide(r, c2, out=c2)
            flat = np.isnan(reach).nonzero()[0]  # 0/0; r/0 is already ±∞
            reach[flat] = np.where(r[flat] >= 0.0, np.inf, -np.inf)
            out.append(reach)
        else:
            out.append(None)
    return (np.concatenate(res) if res else np.zeros(0)), out


def _violations(
    blocks: list[Block],
    spans: list[tuple[int, int]],
    screens: list,
    u: np.ndarray,
    shift: float,
    feas: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The rows ``u`` violates (``G u − b < −feas``), global indices ascending, and their residuals.

    ``shift`` = ``max_i ‖u_i − u_ref,i‖`` from the input the :func:`_screens` were taken at. A
    pair row changes from ``u_ref`` to ``u`` by ``c_pᵀ(δ_i − δ_j) ≥ −2‖c_p‖·shift``, so a row of
    reach ``≥ shift`` has ``G u − b ≥ 0`` and is not evaluated; only the others are
    (:meth:`PairRows.residual_of`)."""
    rows, vals = [], []
    for blk, (lo, hi), reach in zip(blocks, spans, screens):
        if reach is None:
            r = blk.residual(u)
            e = (r < -feas[lo:hi]).nonzero()[0]
            rv = r[e]
        else:
            assert isinstance(blk, PairRows)
            e = (reach < shift).nonzero()[0]
            if e.size:
                r = blk.residual_of(u, e)
                bad = (r < -feas.take(lo + e)).nonzero()[0]
                e, rv = e.take(bad), r.take(bad)
            else:
                rv = np.zeros(0)
        rows.append(lo + e)
        vals.append(rv)
    if not rows:
        return np.zeros(0, dtype=np.intp), np.zeros(0)
    return np.concatenate(rows), np.concatenate(vals)


def active_set_qp(
    u_des: np.ndarray,
    blocks: list[Block],
    warm: np.ndarray | None = None,
    tol: float = 1e-9,
    max_rounds: int = 60,
    n_eq: int = 0,
) -> ActiveSetSolution | None:
    """Exact solution of eq. (qp) without speed limit by a primal-dual active-set method.

    For a working set W of rows held with equality, the KKT conditions of
    ``min ½‖u − u_des‖² s.t. G u ≥ b`` give ``u = u_des + G_Wᵀλ`` with
    ``(G_W G_Wᵀ) λ = b_W − G_W u_des``. Each round drops the rows with ``λ_i < 0`` and adds the
    rows the current ``u`` violates (the semismooth-Newton step of Hintermüller, Ito & Kunisch,
    2002). When a round changes nothing, ``u`` is primal feasible (to ``tol·(1+|b|)``), ``λ ≥ 0``
    and complementary: the KKT point of a strictly convex QP, hence its unique minimiser. The
    full step can cycle at degenerate vertices (more rows tight than inputs); on the first
    revisited working set, or when the step leads to dependent working rows, it goes back one
    round and continues carefully: the negative multipliers out and only the
    :data:`CAREFUL_ADD` most violated rows in. A revisit in that mode, dependent working rows
    (more rows than inputs, or a singular ``G_W G_Wᵀ``) or ``max_rounds`` return None and the
    caller falls back to Clarabel. Warm-started from the previous step's active rows it
    typically stops after one to three rounds.

    Only the working rows are ever built as a matrix; all other rows are only evaluated
    (``blocks`` may hold implicit :class:`~conncbf.core.cbf.PairRows`), and of implicit pair rows
    after the first round only those the step from the first round's ``u`` can violate
    (:func:`_violations`; the rows left out hold, so each round adds the same rows as a full
    evaluation would). ``u_des`` is stacked (N·n,). The first ``n_eq`` rows are equalities
    ``g u = b``: always in the working set, multipliers of either sign (``duals`` keeps their sign).
    """
    nv = u_des.size
    spans, off = [], 0
    for blk in blocks:
        spans.append((off, off + blk.m))
        off += blk.m
    m = off
    b = np.concatenate([blk.b for blk in blocks]) if blocks else np.zeros(0)
    feas = tol * (1.0 + np.abs(b))
    n_pair = next((blk.coef.shape[0] for blk in blocks if isinstance(blk, PairRows)), 0)
    screens: list | None = None
    u_ref = u_des
    W = np.zeros(m, dtype=bool)
    W[:n_eq] = True
    if warm is not None and len(warm):
        warm = np.asarray(warm, dtype=np.intp)
        W[warm[(warm >= 0) & (warm < m)]] = True
    seen: set[bytes] = set()
    careful = False
    residual = lambda u: np.concatenate([blk.residual(u) for blk in blocks]) if blocks else b  # noqa: E731
    prev: np.ndarray | None = None
    for rounds in range(1, max_rounds + 1):
        idx = np.flatnonzero(W)
        lam = np.zeros(0) if idx.size == 0 or idx.size > nv else None
        if lam is None:
            GW = _working_rows(blocks, spans, idx, nv)
            lam = _kkt_multipliers(GW, b[idx] - GW @ u_des)
        if lam is None or idx.size > nv:
            # dependent working rows: the full step overshot; go back and take careful steps
            if careful or prev is None:
                return None
            careful, W = True, prev
            continue
        u = u_des + GW.T @ lam if idx.size else u_des.copy()
        if screens is None:  # first round: every row, and the reach of each from this u
            r, screens = _screens(blocks, u)
            u_ref = u
            viol = (r < -feas).nonzero()[0]
            r_viol = r.take(viol)
        else:
            shift = 0.0
            if n_pair:
                du = (u - u_ref).reshape(-1, n_pair)
                shift = float(np.sqrt(np.add.reduce(du * du, axis=1).max()))
            viol, r_viol = _violations(blocks, spans, screens, u, shift, feas)
        new = ~W[viol]
        add, r_add = viol[new], r_viol[new]
        drop = lam < -1e-12 * (1.0 + (np.abs(lam).max() if lam.size else 0.0))
        drop[: np.searchsorted(idx, n_eq)] = False  # equality rows stay
        if not add.size and not drop.any():
            if u is not u_ref:
                r = residual(u)
            if idx.size and np.any(np.abs(r[idx]) > feas[idx]):
                return None  # inconsistent working rows: not a KKT point
            duals = np.zeros(m)
            duals[idx] = np.maximum(lam, 0.0)
            duals[:n_eq] = lam[:n_eq]
            return ActiveSetSolution(u, duals, r, rounds)
        seen.add(W.tobytes())
        prev = W.copy()
        W[idx[drop]] = False
        if careful:  # few rows in per round: slower, but does not oscillate
            if add.size:
                W[add[np.argsort(r_add / (1.0 + np.abs(b[add])))[:CAREFUL_ADD]]] = True
        else:
            W[add] = True
        if W.tobytes() in seen:
            if careful:
                return None
            careful = True  # the full Newton step cycles (degenerate vertex)
            W = prev
    return None


def active_set_rows(problem: QPProblem) -> RowsSolver:
    """Rows solver of large problems: the primal-dual active-set method
    (:func:`conncbf.core.qp.active_set.active_set_qp`, sparse KKT), each call warm-started from
    the binding rows of the previous one (and at first from ``problem.warm``)."""
    ud = problem.ud
    blocks = list(problem.blocks)
    state = {"warm": problem.warm if problem.warm is not None else np.zeros(0, dtype=np.intp)}

    def solve_rows(E: np.ndarray, e: np.ndarray, n_eq: int):
        q = E.shape[0]
        extra: list[Block] = []
        if q:
            r, cc = np.nonzero(E)
            extra = [Constraints("cone", r, cc, E[r, cc], e, e.copy(), ud.size)]
        sol = active_set_qp(ud, extra + blocks, q + state["warm"], tol=problem.tol, n_eq=n_eq)
        if sol is None:
            return None
        state["warm"] = np.flatnonzero(sol.duals[q:] > 0)
        return sol.u, sol.duals, sol.residual[q:]

    return solve_rows


def applies(problem: QPProblem) -> bool:
    """No speed limit, and either more than one row and no cone block (one row is the closed
    form's) or one SOC(3) cone block (the m = 2 eigenspace LMI, by :func:`conncbf.core.qp.cone.cone_qp`);
    other cones go to Clarabel."""
    if problem.u_max is not None:
        return False
    if problem.cones:
        return cone_applies(problem)
    return problem.m > 1


def solve(problem: QPProblem) -> Solution:
    t0 = time.perf_counter()
    if problem.cones:  # rows + SOC(3): apex, boundary or not binding, each solve by the active set
        out = cone_qp(problem, active_set_rows(problem), apex_first=False)
        dt = time.perf_counter() - t0
        if out is None:
            return Solution(problem.ud.copy(), np.zeros(problem.m), QPStatus.FAILED, "ActiveSetUncertified", 0, dt)
        return Solution(out[0], out[1], QPStatus.SOLVED, "ActiveSetSolved", out[3], dt, residual=out[2])
    sol = active_set_qp(problem.ud, list(problem.blocks), problem.warm, tol=problem.tol)
    dt = time.perf_counter() - t0
    if sol is None:
        return Solution(problem.ud.copy(), np.zeros(problem.m), QPStatus.FAILED, "ActiveSetUncertified",
                        0, dt)
    return Solution(sol.u, sol.duals, QPStatus.SOLVED, "ActiveSetSolved", sol.rounds, dt, residual=sol.residual)
