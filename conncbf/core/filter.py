"""The safety filter: the QP of eq. (qp), solved with Clarabel.

    u* = argmin_u ½‖u − u_des‖²   s.t.   G u ≥ b   (CBF rows, :mod:`conncbf.core.cbf`)
                                         ‖u_i‖ ≤ u_max  (optional, a second-order cone per robot)

Clarabel's form is ``min ½zᵀPz + qᵀz  s.t.  A z + s = b_c, s ∈ K``: a row ``G u ≥ b`` becomes
``−G u + s = −b`` with ``s`` in the nonnegative cone, and ``‖u_i‖ ≤ u_max`` is
``s = (u_max, u_i) ∈ SOC``.

Infeasibility is real (the paper's Theorem 1 covers the connectivity row alone, not its
interaction with collision rows). Policies, for the rows of kind ``connectivity``/``local``:

* ``relax`` (default): solve the hard QP; if it is infeasible, solve again with one slack
  ``s_r ≥ 0`` per connectivity row (``G_r u + s_r ≥ b_r``), penalised by ``ρ(s_r + ½s_r²)``,
  collision rows and speed limit staying hard. The slack is reported.
* ``stop``: report the infeasibility (``success=False``, ``u`` = zeros) so the caller stops.
* ``raise``: raise :class:`~conncbf.errors.InfeasibleError`.

``u_des`` is never returned in place of a solution.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from conncbf.core.cbf import Constraints, PairRows
from conncbf.errors import InfeasibleError, ParameterError

POLICIES = ("relax", "stop", "raise")
SOLVERS = ("clarabel", "active_set")
SOFT_KINDS = ("connectivity", "local")


@dataclass
class FilterResult:
    """Outcome of one filter step, in the spirit of ``scipy.optimize.OptimizeResult``.

    ``status`` is one of ``solved`` (hard QP optimal), ``closed_form`` (single half-space,
    projected analytically), ``relaxed`` (hard QP infeasible, slack QP optimal),
    ``infeasible`` and ``failed`` (numerical trouble); ``success`` is False for the last two.
    """

    u: np.ndarray
    status: str
    success: bool
    solver_status: str
    iterations: int
    solve_time: float
    n_constraints: int
    active: dict[str, np.ndarray]
    slack: float
    duals: np.ndarray
    residual: np.ndarray
    message: str = ""
    spans: tuple[tuple[str, int, int], ...] = ()  # (kind, first row, end row) per block

    @property
    def kinds(self) -> list[str]:
        """The kind of every row."""
        return [kind for kind, lo, hi in self.spans for _ in range(hi - lo)]

    def binding(self, kind: str, rtol: float = 1e-7) -> np.ndarray:
        """Rows of ``kind`` with a positive multiplier (``> rtol·max(1, max λ)``): the rows that
        shape ``u``, unlike weakly active ones (zero residual, zero multiplier) of degenerate
        steps. Used to warm-start the next step."""
        d = self.duals
        if d.size == 0:
            return np.zeros(0, dtype=np.intp)
        thr = rtol * max(1.0, float(d.max()))
        out = [lo + np.flatnonzero(d[lo:hi] > thr) for k, lo, hi in self.spans if k == kind and hi <= d.size]
        return np.concatenate(out) if out else np.zeros(0, dtype=np.intp)

    @property
    def n_active(self) -> int:
        return int(sum(len(v) for v in self.active.values()))


@dataclass(frozen=True)
class _Rows:
    """All CBF rows stacked, as COO triplets (``m`` rows over ``n_vars`` inputs)."""

    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    b: np.ndarray
    spans: tuple[tuple[str, int, int], ...]  # (kind, first row, end row) of each block
    m: int
    n_vars: int

    def kinds(self) -> list[str]:
        """The kind of every row."""
        out: list[str] = []
        for kind, lo, hi in self.spans:
            out += [kind] * (hi - lo)
        return out

    def rows_of(self, kinds: tuple[str, ...]) -> np.ndarray:
        """Indices of the rows whose kind is in ``kinds``."""
        idx = [np.arange(lo, hi) for kind, lo, hi in self.spans if kind in kinds]
        return np.concatenate(idx) if idx else np.zeros(0, dtype=np.intp)

    def times(self, u: np.ndarray) -> np.ndarray:
        """``G u`` without building a sparse matrix (hot path)."""
        return np.bincount(self.rows, weights=self.vals * u[self.cols], minlength=self.m)


def _stack(blocks: list[Constraints], n_vars: int) -> _Rows:
    rows, spans, off = [], [], 0
    for blk in blocks:
        rows.append(blk.rows + off)
        spans.append((blk.kind, off, off + blk.m))
        off += blk.m
    cat = lambda xs, dt=float: np.concatenate(xs) if xs else np.zeros(0, dtype=dt)  # noqa: E731
    return _Rows(
        cat(rows, np.intp),
        cat([blk.cols for blk in blocks], np.intp),
        cat([blk.vals for blk in blocks]),
        cat([blk.b for blk in blocks]),
        tuple(spans),
        off,
        n_vars,
    )


_SETTINGS_CACHE: dict[tuple, clarabel.DefaultSettings] = {}


def _settings(tol: float, max_iter: int) -> clarabel.DefaultSettings:
    key = (tol, max_iter)
    s = _SETTINGS_CACHE.get(key)
    if s is None:
        s = clarabel.DefaultSettings()
        s.verbose = False
        s.tol_gap_abs = tol
        s.tol_gap_rel = tol
        s.tol_feas = tol
        s.max_iter = max_iter
        _SETTINGS_CACHE[key] = s
    return s


def _csc(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, shape: tuple[int, int]) -> sp.csc_matrix:
    return sp.csc_matrix((vals, (rows, cols)), shape=shape)


def _clarabel(
    u_des: np.ndarray,
    G: _Rows,
    soft_rows: np.ndarray,
    n_robots: int,
    dim: int,
    u_max: float | None,
    penalty: float,
    tol: float,
    max_iter: int,
):
    """Build and solve one Clarabel problem; returns (u, slack, z_nonneg, status, iters, time).

    The matrices are assembled once from COO triplets (no sparse stacking): this is on the
    per-step hot path.
    """
    nu = u_des.size
    ns = soft_rows.size
    nz = nu + ns
    m = G.m
    rows, cols, vals = [G.rows], [G.cols], [-G.vals]
    rhs = [-G.b]
    cones: list = []
    if ns:
        # G_r u + s_r ≥ b_r for the soft rows, and s ≥ 0
        k = np.arange(ns)
        rows += [soft_rows, m + k]
        cols += [nu + k, nu + k]
        vals += [-np.ones(ns), -np.ones(ns)]
        rhs.append(np.zeros(ns))
    n_nonneg = m + ns
    if n_nonneg:
        cones.append(clarabel.NonnegativeConeT(n_nonneg))
    if u_max is not None:
        # per robot: s = (u_max, u_i) ∈ SOC(dim+1)  ⇔  rows [0; −I] z + s = [u_max; 0]
        r = n_nonneg + (np.arange(nu) // dim) * (dim + 1) + 1 + np.arange(nu) % dim
        rows.append(r)
        cols.append(np.arange(nu))
        vals.append(-np.ones(nu))
        c = np.zeros(n_robots * (dim + 1))
        c[:: dim + 1] = u_max
        rhs.append(c)
        cones.extend(clarabel.SecondOrderConeT(dim + 1) for _ in range(n_robots))
    bc = np.concatenate(rhs)
    if bc.size == 0:  # unconstrained: the minimiser is u_des itself
        return u_des.copy(), np.zeros(0), np.zeros(0), "Solved", 0, 0.0
    A = _csc(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), (bc.size, nz))
    pdiag = np.ones(nz)
    pdiag[nu:] = penalty
    P = sp.csc_matrix((pdiag, np.arange(nz), np.arange(nz + 1)), shape=(nz, nz))
    q = np.concatenate([-u_des, np.full(ns, penalty)])
    solver = clarabel.DefaultSolver(P, q, A, bc, cones, _settings(tol, max_iter))
    sol = solver.solve()
    x = np.asarray(sol.x)
    z = np.asarray(sol.z)
    return x[:nu], x[nu:], z[:m], str(sol.status), int(sol.iterations), float(sol.solve_time)


Block = Constraints | PairRows

#: working sets up to this many rows use a dense Cholesky factorisation of ``G_W G_Wᵀ``; larger
#: ones a sparse LU (SuperLU, minimum-degree ordering of ``M + Mᵀ``)
DENSE_KKT_MAX = 300


def _working_rows(blocks: list[Block], spans: list[tuple[int, int]], idx: np.ndarray, n_vars: int):
    """The rows ``idx`` (global, ascending) of ``blocks`` as one matrix (dense when small)."""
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
    return sp.csr_matrix((vals, (rows, cols)), shape=(off, n_vars))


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
    try:
        lu = spla.splu((GW @ GW.T).tocsc(), permc_spec="MMD_AT_PLUS_A")
    except RuntimeError:  # exactly singular
        return None
    d = np.abs(lu.U.diagonal())
    if d.min() < 1e-10 * d.max():  # pivots of G_W G_Wᵀ: cond beyond ~1e10
        return None
    lam = lu.solve(rhs)
    return lam if np.all(np.isfinite(lam)) else None


#: rows added per round once the active-set method has switched to careful steps
CAREFUL_ADD = 8


@dataclass(frozen=True)
class ActiveSetSolution:
    u: np.ndarray
    duals: np.ndarray  # one multiplier per row of all blocks (0 off the working set)
    residual: np.ndarray  # G u − b over all rows
    rounds: int


def active_set_qp(
    u_des: np.ndarray,
    blocks: list[Block],
    warm: np.ndarray | None = None,
    tol: float = 1e-9,
    max_rounds: int = 60,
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
    (``blocks`` may hold implicit :class:`~conncbf.core.cbf.PairRows`). ``u_des`` is stacked (N·n,).
    """
    nv = u_des.size
    spans, off = [], 0
    for blk in blocks:
        spans.append((off, off + blk.m))
        off += blk.m
    m = off
    b = np.concatenate([blk.b for blk in blocks]) if blocks else np.zeros(0)
    feas = tol * (1.0 + np.abs(b))
    W = np.zeros(m, dtype=bool)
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
        r = residual(u)
        add = (r < -feas) & ~W
        drop = lam < -1e-12 * (1.0 + (np.abs(lam).max() if lam.size else 0.0))
        if not add.any() and not drop.any():
            if idx.size and np.any(np.abs(r[idx]) > feas[idx]):
                return None  # inconsistent working rows: not a KKT point
            duals = np.zeros(m)
            duals[idx] = np.maximum(lam, 0.0)
            return ActiveSetSolution(u, duals, r, rounds)
        seen.add(W.tobytes())
        prev = W.copy()
        if careful:  # few rows in per round: slower, but does not oscillate
            W[idx[drop]] = False
            if add.any():
                cand = np.flatnonzero(add)
                worst = cand[np.argsort(r[cand] / (1.0 + np.abs(b[cand])))[:CAREFUL_ADD]]
                W[worst] = True
        else:
            W[idx[drop]] = False
            W |= add
        if W.tobytes() in seen:
            if careful:
                return None
            careful = True  # the full Newton step cycles (degenerate vertex)
            W = prev
    return None


def _status_class(status: str) -> str:
    if status in ("Solved", "AlmostSolved"):
        return "ok"
    if "Infeasible" in status:
        return "infeasible"
    return "failed"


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
) -> FilterResult | None:
    """Solve eq. (qp) for the stacked CBF rows of ``blocks``; ``u_des`` has shape (N, n).

    With a single row and no speed limit the solution is the closed-form projection onto the
    half-space ``{u : g·u ≥ b}``: ``u = u_des + max(0, b − g·u_des)/‖g‖² g``.

    ``solver="active_set"`` (no speed limit only) first tries :func:`active_set_qp`, warm-started
    from the row indices ``warm``; when it does not certify the optimum, Clarabel solves the step
    (or, with ``fallback=False``, None is returned so the caller can choose its own fallback).
    Blocks may be implicit :class:`~conncbf.core.cbf.PairRows`; Clarabel gets them made explicit.
    """
    if solver not in SOLVERS:
        raise ParameterError("filter.solver", solver, "must be one of " + "|".join(SOLVERS))
    if policy not in POLICIES:
        raise ParameterError("filter.infeasible", policy, "must be one of relax|stop|raise")
    if u_max is not None and not (u_max > 0):
        raise ParameterError("filter.u_max", u_max, "must be > 0 or null")
    u_des = np.asarray(u_des, dtype=float)
    N, n = u_des.shape
    ud = u_des.ravel()
    m_all = sum(blk.m for blk in blocks)
    if solver == "active_set" and u_max is None and m_all > 1:
        t0 = time.perf_counter()
        sol = active_set_qp(ud, blocks, warm, tol=tol)
        if sol is not None:
            return _result(
                sol.u.reshape(N, n), "solved", "ActiveSetSolved", sol.rounds, time.perf_counter() - t0,
                blocks, sol.residual, sol.duals, 0.0, "", active_tol,
            )
        if not fallback:
            return None
    blocks = [blk.explicit() if isinstance(blk, PairRows) else blk for blk in blocks]
    G = _stack(blocks, ud.size)
    b, m = G.b, G.m
    t0 = time.perf_counter()
    slack = np.zeros(0)
    if closed_form and m == 1 and u_max is None:
        g = np.zeros(ud.size)
        np.add.at(g, G.cols, G.vals)
        gg = float(g @ g)
        viol = float(b[0] - g @ ud)
        if viol <= 0:
            u, duals, sstat = ud.copy(), np.zeros(1), "Solved"
        elif gg > 0:
            lam = viol / gg
            u, duals, sstat = ud + lam * g, np.array([lam]), "Solved"
        else:
            u, duals, sstat = ud.copy(), np.zeros(1), "PrimalInfeasible"
        status, iters, stime = ("closed_form" if sstat == "Solved" else "infeasible"), 0, time.perf_counter() - t0
    else:
        u, _, duals, sstat, iters, stime = _clarabel(
            ud, G, np.zeros(0, dtype=np.intp), N, n, u_max, penalty, tol, max_iter
        )
        status = {"ok": "solved", "infeasible": "infeasible", "failed": "failed"}[_status_class(sstat)]
    message = ""
    if status == "infeasible" and policy == "relax":
        soft = G.rows_of(SOFT_KINDS)
        if soft.size:
            u, slack, duals, sstat2, it2, st2 = _clarabel(
                ud, G, soft, N, n, u_max, penalty, tol, max_iter
            )
            iters += it2
            stime += st2
            cls = _status_class(sstat2)
            status = "relaxed" if cls == "ok" else ("infeasible" if cls == "infeasible" else "failed")
            message = f"hard QP {sstat}; relaxed QP {sstat2}"
            sstat = sstat2
        else:
            message = f"hard QP {sstat}; no connectivity row to relax"
    success = status in ("solved", "closed_form", "relaxed")
    if not success:
        msg = message or f"QP {sstat}"
        if policy == "raise":
            raise InfeasibleError(f"safety filter: {msg}")
        u = np.zeros_like(ud)  # never hand back u_des as if it were safe
        message = msg
    residual = G.times(u) - b if m else np.zeros(0)
    slack_max = float(slack.max()) if slack.size else 0.0
    return _result(
        u.reshape(N, n), status, sstat, iters, stime, blocks, residual, duals, slack_max, message, active_tol
    )


def _result(
    u: np.ndarray,
    status: str,
    sstat: str,
    iters: int,
    stime: float,
    blocks: list[Block],
    residual: np.ndarray,
    duals: np.ndarray,
    slack: float,
    message: str,
    active_tol: float,
) -> FilterResult:
    spans, active, off = [], {}, 0
    for blk in blocks:
        lo, hi = off, off + blk.m
        spans.append((blk.kind, lo, hi))
        hit = lo + np.flatnonzero(np.abs(residual[lo:hi]) <= active_tol * (1.0 + np.abs(blk.b)))
        active[blk.kind] = np.concatenate([active[blk.kind], hit]) if blk.kind in active else hit
        off = hi
    return FilterResult(
        u=u,
        status=status,
        success=status in ("solved", "closed_form", "relaxed"),
        solver_status=sstat,
        iterations=iters,
        solve_time=stime,
        n_constraints=off,
        active=active,
        slack=slack,
        duals=np.asarray(duals),
        residual=residual,
        message=message,
        spans=tuple(spans),
    )
