"""Lean step of :class:`~conncbf.core.control.SafetyFilter` for small teams (issue 12).

At N = 4 the reference step costs ≈ 0.45 ms of which the arithmetic (two or three 4×4 LAPACK
``dsyevr`` calls, a projection or a tiny Clarabel solve) is a small part: the rest is Python-level
object churn (the QP problem/result objects, the row generator, argument checks, scipy sparse
constructors) repeated for every solve of the constraint-generation loop and of the sampled-data
check (``filter.discrete=verify``). This module computes the same step with the same
floating-point operations in the same order on plain arrays, for the global kind (``crossing``
lmi, rows or none; ``discrete`` verify or off) whenever the QP has no collision row: the single
connectivity row of eq. (full_constraint) solved in closed form, or the eigenspace cone (issue 9
§1) solved by Clarabel with exactly the problem :mod:`~conncbf.core.qp.clarabel_backend` poses.
Any other step — a collision row entering the QP (cold start, warm start or a violated row), an
infeasible or unsolved QP, several eigenvalue rows, a non-finite state — and the other filters
(``local``/``none``/``off`` kinds, a speed limit, solver ``active_set``/``daqp``, N > 16) are
handed, before any state changes, to the reference path (:meth:`SafetyFilter.reference_step`).

Next-state cache: the sampled-data check evaluates the pair geometry, weights and Laplacian at
``x⁺ = x + dt·u`` (eq. sinint); :func:`~conncbf.core.sim.simulate` then steps to exactly that array
(``x + dt * step.u``, the same operation), so the next step finds them by the state's bytes instead
of recomputing them. The eigendecomposition itself is not shared: the check asks LAPACK
``dsyevr`` for eigenpairs 1..3 (λ2, as ``fiedler``), the step for 1..k_max+2 (at N = 4 all four:
MRRR ``dstemr``; three: bisection and inverse iteration), and the two can differ in the last bit.

Exactness: every value the reference computes (u, λ2, h, the discrete margin and retries, the QP
result's status, residual, duals, active rows and cone figures, the warm start and back-off) is
reproduced bit for bit; ``tests/test_perf_paths.py`` runs both paths side by side over whole
paper runs and on random states in lockstep.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import clarabel
import numpy as np
import scipy.linalg.lapack
import scipy.sparse as sp
from numpy.linalg import _umath_linalg

from conncbf.core.cbf import class_k
from conncbf.core.graph import DEGENERATE_RTOL, _syevr_lwork, eigh_subset, upper_pairs
from conncbf.core.qp import ConeBlock, QPResult, QPStatus
from conncbf.core.qp.clarabel_backend import settings as clarabel_settings
from conncbf.core.qp.clarabel_backend import status_of

if TYPE_CHECKING:  # pragma: no cover
    from conncbf.core.control.safety_filter import FilterStep, SafetyFilter

_dsyevr = scipy.linalg.lapack.dsyevr

#: the warm start's empty index arrays (read-only: shared from step to step)
_NO_PAIRS = np.zeros((0, 2), dtype=np.intp)
_NO_PAIRS.flags.writeable = False
_NO_ROWS = np.zeros(0, dtype=np.intp)
_NO_ROWS.flags.writeable = False

#: teams up to this size take the lean path (the dense pair and eigen kernels of the reference)
SMALL_MAX_N = 16
#: states whose geometry is kept (the checked next states of one step: first try + retries)
_CACHE_SIZE = 8


class Pattern:
    """Index arrays of one set of pairs within R (a boolean mask over all pairs ``i < j``):
    changes rarely from step to step, so they are kept by the mask's bytes."""

    __slots__ = ("Dk", "bi", "bj", "fij", "fji", "i", "idx", "j")

    def __init__(self, sn: SmallN, keep: np.ndarray) -> None:
        n = sn.shape[1]  # type: ignore[index]
        self.i, self.j = sn.iu[keep], sn.ju[keep]
        self.fij, self.fji = sn.fij[keep], sn.fji[keep]  # flat Laplacian entries (i, j), (j, i)
        self.Dk = np.ascontiguousarray(sn.D[keep])  # (Dk v)_p = v_i − v_j exactly
        # bins of the gradient's scatter-add, robot-major (i·n + k) over weights laid out
        # component-major (k, p): each bin sums its pairs in pair order, as the reference's
        # k·N + i bins do, so the sums are the same bit for bit
        k = np.arange(n)[:, None]
        self.bi = (self.i[None, :] * n + k).reshape(-1)
        self.bj = (self.j[None, :] * n + k).reshape(-1)
        self.idx: dict[int, np.ndarray] = {}  # eigenspace_coefficients' bins, per m


class Geometry:
    """Pair geometry of one state: all pairs ``i < j`` (dense), those within R with their
    weights, and the Laplacian, by the same operations as the reference
    (:func:`~conncbf.core.graph._low_spectrum_small`, ``fiedler``); the collision rows of every
    pair for the violation screen are built on first use."""

    __slots__ = ("A", "L", "S", "b", "d2_all", "diff_all", "keep", "pat", "q", "s")

    def __init__(self, diff_all, d2_all, keep, pat, s, q, L) -> None:
        self.diff_all, self.d2_all, self.keep, self.pat, self.s, self.q, self.L = diff_all, d2_all, keep, pat, s, q, L
        self.A: np.ndarray | None = None  # (P, N·n) collision rows of all pairs (on first use)
        self.b: np.ndarray | None = None  # their right-hand sides −α(d² − d_min²)
        self.S = 0.0  # ≥ max_p Σ|a_p|


def _min_eig(blk: ConeBlock, u: np.ndarray) -> float:
    """:meth:`ConeBlock.min_eig` by the same operations without the wrappers: ``tensordot`` is
    ``dot(C.reshape(m², N·n), u.reshape(N·n, 1))``, ``eigvalsh`` the gufunc it calls (its
    non-convergence check: a NaN sends the call to ``min_eig`` itself)."""
    C = blk.C
    m = C.shape[0]
    M = np.dot(C.reshape(m * m, -1), u.reshape(-1, 1)).reshape(m, m)
    w = _umath_linalg.eigvalsh_lo(0.5 * (M + M.T) + np.diag(blk.d), signature="d->d")
    e = float(w[0])
    return blk.min_eig(u) if math.isnan(e) else e


class _HandOver(Exception):
    """A step the lean path leaves to the reference (raised before any state changed)."""


class _Csc:
    """A canonical CSC matrix as Clarabel's Python interface reads it (``data``, ``indices``,
    ``indptr``, ``shape``, ``nnz``, ``has_canonical_format``), without scipy's checks."""

    __slots__ = ("data", "has_canonical_format", "has_sorted_indices", "indices", "indptr", "nnz", "shape")

    def __init__(self, data: np.ndarray, indices: np.ndarray, indptr: np.ndarray, shape: tuple[int, int]) -> None:
        self.data, self.indices, self.indptr, self.shape = data, indices, indptr, shape
        self.nnz = int(data.size)
        self.has_canonical_format = True
        self.has_sorted_indices = True


def _csc(data: np.ndarray, indices: np.ndarray, indptr: np.ndarray, shape: tuple[int, int], lists: bool = False) -> Any:
    if not _DUCK_CSC[0]:
        return sp.csc_matrix((data, indices, indptr), shape=shape)
    m = _Csc(data, indices, indptr, shape)
    if lists:  # the same numbers as Python lists, which Clarabel's interface reads fastest
        m.data, m.indices, m.indptr = data.tolist(), indices.tolist(), indptr.tolist()
    return m


#: whether Clarabel accepts :class:`_Csc` (checked on first use; else scipy matrices, same numbers)
_DUCK_CSC = [True]


def _solve_clarabel(P: Any, q: np.ndarray, A: Any, b: np.ndarray, cones: list, settings: Any) -> Any:
    try:
        return clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
    except (AttributeError, TypeError):
        if not isinstance(A, _Csc):
            raise
        _DUCK_CSC[0] = False
        P = sp.csc_matrix((np.asarray(P.data), np.asarray(P.indices), np.asarray(P.indptr)), shape=P.shape)
        A = sp.csc_matrix((np.asarray(A.data), np.asarray(A.indices), np.asarray(A.indptr)), shape=A.shape)
        return clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()


def _eigh(L: np.ndarray, k_hi: int, lwork: int, liwork: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~conncbf.core.graph.eigh_lowest` for a finite float64 Laplacian (the same LAPACK
    call; ``lwork, liwork`` from ``_syevr_lwork``)."""
    # positional: (a, compute_v, range, lower, vl, vu, il, iu, abstol, lwork, liwork) with the
    # defaults vl = 0, vu = 1, abstol = 0 that eigh_lowest's keyword call leaves
    w, v, m, _, info = _dsyevr(L, 1, "I", 1, 0.0, 1.0, 1, k_hi + 1, 0.0, lwork, liwork)
    if info != 0:
        return eigh_subset(L, k_hi)
    return w[:m], v[:, :m]


class SmallN:
    """The lean step of one :class:`SafetyFilter` (see the module docstring)."""

    def __init__(self, flt: SafetyFilter) -> None:
        from conncbf.core.control import safety_filter as sf

        self.lmi_block = sf.lmi_block

        self.f = flt
        self.FilterStep = sf.FilterStep
        self._A: dict[int, tuple[Any, np.ndarray]] = {}
        self._P: dict[int, Any] = {}
        self._dense_pattern: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.tol = sf.DISCRETE_TOL
        self.max_retries = sf.MAX_DISCRETE_RETRIES
        p = flt.params
        self.R2 = flt.R * flt.R
        self.sig = flt.sigma
        self.c4 = -(4.0 / flt.sigma)
        self.d_min = p.d_min
        self.dmin2 = p.d_min * p.d_min
        self.dmin2p = p.d_min**2
        self.cache: dict[bytes, Geometry] = {}
        self.shape: tuple[int, int] | None = None

    @staticmethod
    def applies(flt: SafetyFilter) -> bool:
        """The lean path can run this filter (its steps; each state is checked in :meth:`step`)."""
        p = flt.params
        return flt.kind == "global" and p.solver in ("auto", "clarabel") and p.u_max is None

    # -- geometry -----------------------------------------------------------------------------
    def _setup(self, N: int, n: int) -> None:
        self.shape = (N, n)
        self.iu, self.ju = upper_pairs(N)
        P = self.iu.size
        # difference operator: (D x)_p = x_i − x_j exactly (one ±1 product per entry, the rest 0)
        self.D = np.zeros((P, N))
        self.D[np.arange(P), self.iu] = 1.0
        self.D[np.arange(P), self.ju] = -1.0
        self.fij = self.iu * N + self.ju
        self.fji = self.ju * N + self.iu
        self.einsum_d2 = n >= 8  # below 8 terms add.reduce sums in order, as einsum does
        # the collision rows of all pairs over the stacked input (robot-major):
        # A[p, i·n + k] = 2·diff_pk, A[p, j·n + k] = −2·diff_pk, i.e. D2 ∘ diff[:, rep]
        self.D2 = 2.0 * np.repeat(self.D, n, axis=1)
        self.rep = np.tile(np.arange(n), N)
        self.zeros_nnz: dict[int, np.ndarray] = {}
        self.lwork = _syevr_lwork(N)
        self.cache.clear()
        self.patterns: dict[bytes, Pattern] = {}

    def geometry(self, x: np.ndarray, key: bytes) -> Geometry:
        g = self.cache.get(key)
        if g is not None:
            return g
        N = x.shape[0]
        diff_all = self.D @ x  # x[iu] − x[ju], bit for bit
        d2_all = np.einsum("pk,pk->p", diff_all, diff_all) if self.einsum_d2 else (diff_all * diff_all).sum(axis=1)
        keep = d2_all <= self.R2
        kb = keep.tobytes()
        pat = self.patterns.get(kb)
        if pat is None:
            if len(self.patterns) >= _CACHE_SIZE * 8:
                self.patterns.clear()
            pat = self.patterns[kb] = Pattern(self, keep)
        s = self.R2 - d2_all[keep]
        q = s * s / self.sig
        nw = -np.expm1(q)  # −a_ij, eq. (weight)
        Lf = np.zeros(N * N)
        Lf[pat.fij] = nw
        Lf[pat.fji] = nw
        L = Lf.reshape(N, N)
        Lf[:: N + 1] = -L.sum(axis=1)
        g = Geometry(diff_all, d2_all, keep, pat, s, q, L)
        if len(self.cache) >= _CACHE_SIZE:
            self.cache.clear()
        self.cache[key] = g
        return g

    # -- pieces of the reference step ----------------------------------------------------------
    def _violated(self, geo: Geometry, u: np.ndarray, umax: float, mu: dict[tuple[int, int], float]) -> bool:
        """Whether some collision row (eq. cbf_collision, tightened by ``mu``) may be violated by
        ``u`` (stacked; ``umax`` ≥ max|u_k|): then the reference adds it to the QP and solves it
        by Clarabel.

        The reference checks the pairs closer than ``d*(max ‖u_i‖)`` (no other can be violated,
        :mod:`conncbf.core.control.rows`) for ``residual < −1e-9·(1 + |b|)``; this flags every
        pair with ``residual < 1e-12 + 1e-13·S·umax``, ``S = 4√(n·max d²) ≥ Σ|a_p|``: above any
        rounding of either residual (≤ 4·2n·2⁻⁵³·Σ|a_p||u|), so it never misses a row the
        reference adds — a "no" here is the reference's "no"; a "yes" (a violated or an active
        collision row) sends the step to the reference."""
        if geo.A is None:
            p = self.f.params
            geo.A = self.D2 * geo.diff_all[:, self.rep]  # rows 2(x_i − x_j)ᵀ(u_i − u_j)
            geo.b = -(p.k_collision * (geo.d2_all - self.dmin2p)) if p.alpha == "linear" else \
                -class_k(geo.d2_all - self.dmin2p, p.alpha, p.k_collision)
            geo.S = 4.0 * math.sqrt(self.shape[1] * float(geo.d2_all.max()))  # type: ignore[index]
        assert geo.b is not None
        b = geo.b
        if mu:
            b = b + np.array([mu.get((int(a), int(c)), 0.0) for a, c in zip(self.iu, self.ju)])
        return float((geo.A @ u - b).min()) < 1e-12 + 1e-13 * geo.S * umax

    def step(self, x: np.ndarray, u_des: np.ndarray) -> FilterStep | None:
        """The reference :meth:`SafetyFilter.step` for a step whose QP has no collision row, or
        None (nothing changed: run the reference)."""
        try:
            return self._step(x, u_des)
        except _HandOver:
            return None

    def _step(self, x: np.ndarray, u_des: np.ndarray) -> FilterStep | None:
        flt = self.f
        p = flt.params
        if not (type(x) is np.ndarray and x.dtype == np.float64 and x.ndim == 2 and type(u_des) is np.ndarray):
            return None
        N, n = x.shape
        if not (2 <= N <= SMALL_MAX_N):
            return None
        if self.shape != (N, n):
            self._setup(N, n)
        if u_des.shape != (N, n) or u_des.dtype != np.float64:
            return None
        warm = flt.warm
        with_collision = p.d_min > 0
        if with_collision and warm.ready and warm.pairs.size:
            return None  # last step's binding collision rows start the QP: Clarabel with rows
        key = x.tobytes()
        hit = key in self.cache  # cached states are finite (see _check)
        if not ((hit or np.isfinite(x).all()) and np.isfinite(u_des).all()):
            return None  # the reference raises its own error
        geo = self.geometry(x, key)
        # λ2 and the eigenvalues within the band (low_spectrum_gradients, eigenspace_basis)
        k_hi = min(p.eig_max + 1, N - 1)
        vals, vecs = _eigh(geo.L, k_hi, *self.lwork)
        vl = vals.tolist()  # the same doubles: comparisons below as on numpy scalars
        lam2 = max(vl[1], 0.0)
        top = min(len(vl), p.eig_max + 1)
        ks = [k for k in range(1, top) if k == 1 or vl[k] - lam2 <= p.eig_band]
        nxt = vl[2] if len(vl) > 2 else math.inf
        degenerate = bool(nxt - lam2 <= DEGENERATE_RTOL * max(lam2, 1.0))
        lam = lam2  # float(np.maximum(vals[ks], 0.0)[0])
        h = lam - p.eps
        ud = u_des.reshape(-1)
        cone: ConeBlock | None = None
        if len(ks) > 1 and p.crossing != "none":
            if p.crossing != "lmi":
                return None  # one row per eigenvalue: Clarabel with rows
            raw = vl[1]  # eigenspace_basis compares with λ2 unclipped
            ks_es = [k for k in range(1, top) if k == 1 or vl[k] - raw <= p.eig_band]
            if len(ks_es) < 2:
                return None  # the reference falls back to several rows
            cone = self._cone(geo, vals, vecs, ks_es, N, n)
        else:
            g, gg, gud, b0f, cols, vals_row = self._row(geo, vecs[:, 1], h, ud, x, n)
        # bounds of max|u_k| for the collision screen: ‖u‖₂ ≤ ‖u_des‖₂ + dual·‖g‖₂ on the row path
        udmax = math.sqrt(float(np.dot(ud, ud))) if with_collision and (cone is None or not warm.ready) else 0.0
        gmax = math.sqrt(gg) if with_collision and cone is None else 0.0
        # cold start: the rows u_des itself violates would start the QP
        if with_collision and not warm.ready and self._violated(geo, ud, udmax, {}):
            return None
        pair_mu: dict[tuple[int, int], float] = {}

        def solve(mu: float) -> tuple | None:
            """One solve of the QP with the connectivity condition tightened by ``mu``; None
            when it is not solved (or its collision rows would enter): the reference."""
            if cone is None:
                t0 = time.perf_counter()
                bval = b0f + mu if mu else b0f
                viol = bval - gud
                if viol <= 0:
                    u, dual = ud.copy(), 0.0
                elif gg > 0:
                    dual = viol / gg
                    u = ud + dual * g
                else:
                    return None  # 0·u ≥ b > 0: infeasible, the relax policy (reference)
                out: tuple = (u, dual, time.perf_counter() - t0, bval, None)
                umax = (udmax + dual * gmax) * (1.0 + 1e-12)  # ≥ max|u_k|
            else:
                blk = cone.tightened(mu) if mu else cone
                out_c = self._clarabel(ud, blk)
                if out_c is None:
                    return None
                out = (*out_c, blk)
                umax = float(np.abs(out[0]).max()) if with_collision else 0.0
            if with_collision and self._violated(geo, out[0], umax, pair_mu):
                return None
            return out

        sol = solve(0.0)
        if sol is None:
            return None
        margin, retries = math.nan, 0
        dt = flt.dt
        if p.discrete == "verify" and dt is not None:
            target = h - dt * (p.gain * h if p.alpha == "linear" else float(class_k(h, p.alpha, p.gain)))
            margin, conn_def, pair_def = self._check(x, sol[0].reshape(N, n), dt, target)
            mu_conn = 0.0
            while margin < -self.tol and retries < self.max_retries:
                uf = sol[0]
                any_u = bool(uf.any())
                uu = float(np.dot(uf, uf))  # as secant_curvature / initial_margin compute it

                def grow(mu: float, deficit: float, uu: float = uu, any_u: bool = any_u) -> float:
                    # initial_margin(secant_curvature(deficit, u, dt), u, dt), written out
                    if any_u:
                        M = 0.0 if uu == 0.0 else 2.0 * max(float(deficit), 0.0) / (dt * dt * uu)
                        first = 0.5 * float(M) * dt * uu
                    else:
                        first = deficit / dt
                    return first if mu == 0.0 else max(2.0 * mu, mu + first)

                if conn_def > 0:
                    mu_conn = grow(mu_conn, conn_def)
                for qq, dfc in pair_def.items():
                    pair_mu[qq] = grow(pair_mu.get(qq, 0.0), dfc)
                new = solve(mu_conn)
                retries += 1
                if new is None:
                    return None
                sol = new
                margin, conn_def, pair_def = self._check(x, sol[0].reshape(N, n), dt, target)
        u = sol[0]
        U = u.reshape(N, n)
        if cone is None:
            res = self._row_result(sol, cols, vals_row, U, with_collision)
            flt.backoff.tick()  # the reference's _attempt_active_set (not reached with a cone)
        else:
            res = self._cone_result(sol, U, with_collision, p.tol)
        # WarmStart.solved (speed: np.linalg.norm(u, axis=1).max(), the same reduction) + remember
        warm.ready = True
        warm.speed = math.sqrt(float(np.add.reduce(U * U, axis=1).max()))  # √ is monotone: √max = max √
        warm.pairs = _NO_PAIRS  # no collision row bound (empty, read-only)
        warm.local = _NO_ROWS
        warm.fixed = _NO_ROWS if cone is not None or not sol[1] > 1e-7 * max(1.0, sol[1]) else np.zeros(1, dtype=np.intp)
        eig_dim = 1 if cone is None else cone.m
        return self.FilterStep(U, lam, h, degenerate, res, 0, margin, retries, eig_dim, 0)

    def _row(self, geo: Geometry, v: np.ndarray, h: float, ud: np.ndarray, x: np.ndarray, n: int) -> tuple:
        """The connectivity row β u ≥ −α(λ2 − ε) (eq. full_constraint), β by eq. (der_conn) for
        v2 as the reference's fused kernel sums it, and the closed form's quantities."""
        p = self.f.params
        pat = geo.pat
        dv = pat.Dk @ v  # v[i] − v[j]
        c = (self.c4 * geo.s * np.exp(geo.q)) * dv * dv
        wk = ((pat.Dk @ x).T * c).ravel()  # c_p (x_i − x_j)_k, component-major
        nN = ud.size
        G = np.bincount(pat.bi, weights=wk, minlength=nN) - np.bincount(pat.bj, weights=wk, minlength=nN)
        cols = G.nonzero()[0]
        b0f = -(p.gain * h) if p.alpha == "linear" else float(-class_k(np.array([h]), p.alpha, p.gain)[0])
        g = G + 0.0  # the closed form's scatter of the row: -0.0 entries become +0.0
        return g, float(g @ g), float(g @ ud), b0f, cols, G[cols]

    def _row_result(self, sol: tuple, cols: np.ndarray, vals_row: np.ndarray, U: np.ndarray, with_collision: bool) -> QPResult:
        """The QP result as make_result assembles it (the row, then an empty collision block)."""
        u, dual, solve_time, bval, _ = sol
        b = np.array([bval])
        rows0 = self.zeros_nnz.get(cols.size)
        if rows0 is None:
            rows0 = self.zeros_nnz[cols.size] = np.zeros(cols.size, dtype=np.intp)
        residual = np.bincount(rows0, weights=vals_row * u[cols], minlength=1) - b
        act = np.zeros(1, dtype=np.intp) if abs(float(residual[0])) <= 1e-6 * (1.0 + abs(bval)) else np.zeros(0, dtype=np.intp)
        active = {"connectivity": act}
        spans: tuple[tuple[str, int, int], ...] = (("connectivity", 0, 1),)
        if with_collision:
            active["collision"] = np.zeros(0, dtype=np.intp)
            spans = (("connectivity", 0, 1), ("collision", 1, 1))
        return QPResult(
            u=U, status=QPStatus.CLOSED_FORM, found=True, solver_status="Solved", iterations=0,
            solve_time=solve_time, n_constraints=1, active=active, slack=0.0, duals=np.array([dual]),
            residual=residual, message="", spans=spans,
        )

    def _cone(self, geo: Geometry, vals: np.ndarray, vecs: np.ndarray, ks: list[int], N: int, n: int) -> ConeBlock:
        """The eigenspace condition as :func:`~conncbf.core.control.safety_filter.eigenspace_condition`
        builds it (eigenspace_coefficients + lmi_block), from this step's eigenpairs."""
        p = self.f.params
        lambdas = np.maximum(vals[ks], 0.0)
        V = np.ascontiguousarray(vecs[:, ks])
        m = V.shape[1]
        pat = geo.pat
        i, j = pat.i, pat.j
        K = m * m * n
        if i.size == 0:
            C = np.zeros((m, m, N * n))
        else:
            cp = self.c4 * geo.s * np.exp(geo.q)
            D = pat.Dk @ V  # V[i] − V[j]
            diff = geo.diff_all[geo.keep]
            T = (cp[:, None, None] * D[:, :, None] * D[:, None, :])[..., None] * diff[:, None, None, :]
            idx = pat.idx.get(m)
            if idx is None:
                colk = np.arange(K)
                idx = pat.idx[m] = np.concatenate([(i[:, None] * K + colk).ravel(), (j[:, None] * K + colk).ravel()])
            Tf = T.reshape(-1)
            acc = np.bincount(idx, weights=np.concatenate([Tf, -Tf]), minlength=N * K).reshape(N, m, m, n)
            C = np.ascontiguousarray(acc.transpose(1, 2, 0, 3).reshape(m, m, N * n))
        if m != 2:
            return self.lmi_block(C, lambdas, p)
        # lmi_block → soc_rows for m = 2, written out: d = α(λ − ε); F = −A = the stacked rows
        # (A = −stack, negated back exactly); f = (d1 + d2, d1 − d2, 0)
        d = np.atleast_1d(np.asarray(class_k(lambdas - p.eps, p.alpha, p.gain), dtype=float))
        F = np.empty((3, N * n))
        np.add(C[0, 0], C[1, 1], out=F[0])
        np.subtract(C[0, 0], C[1, 1], out=F[1])
        np.multiply(2.0, C[0, 1], out=F[2])
        d0, d1 = d.tolist()
        return ConeBlock("connectivity", F, np.array([d0 + d1, d0 - d1, 0.0]), "soc", 3, np.array([2.0, 0.0, 0.0]), C, d)

    def _clarabel(self, ud: np.ndarray, blk: ConeBlock) -> tuple | None:
        """The cone-only QP as :func:`~conncbf.core.qp.clarabel_backend.solve_rows` poses it
        (``P = I``, ``q = −u_des``, ``A = −F`` in canonical CSC, ``b = f``, one cone), solved by
        Clarabel with the backend's settings; None unless solved."""
        p = self.f.params
        nu = ud.size
        F = blk.F
        key = id(F)
        A = self._A.get(key)
        if A is None:
            k = F.shape[0]
            if F.all():  # every entry stored: the canonical column-major pattern is fixed
                dense = self._dense_pattern.get((k, nu))
                if dense is None:
                    dense = self._dense_pattern[(k, nu)] = (
                        np.tile(np.arange(k, dtype=np.int64), nu), np.arange(0, k * nu + 1, k, dtype=np.int64)
                    )
                A = _csc(-F.T.ravel(), dense[0], dense[1], (k, nu), lists=True)
            else:
                cc, rr = np.nonzero(F.T)  # column-major: the canonical order of COO → CSC
                indptr = np.zeros(nu + 1, dtype=np.int64)
                np.cumsum(np.bincount(cc, minlength=nu), out=indptr[1:])
                A = _csc(-F[rr, cc], rr.astype(np.int64), indptr, (k, nu))
            self._A = {key: (A, F)}  # F kept alive: its id stays valid
        else:
            A = A[0]
        P = self._P.get(nu)
        if P is None:
            P = self._P[nu] = _csc(np.ones(nu), np.arange(nu, dtype=np.int64), np.arange(nu + 1, dtype=np.int64), (nu, nu), lists=True)
        k = F.shape[0]
        cones = [clarabel.PSDTriangleConeT(blk.size) if blk.cone == "psd" else clarabel.SecondOrderConeT(k)]
        f = blk.f if blk.f.dtype == np.float64 else np.asarray(blk.f, dtype=float)
        # Clarabel reads plain lists faster than arrays (the same doubles)
        sol = _solve_clarabel(P, (-ud).tolist(), A, f.tolist(), cones, clarabel_settings(p.tol, 200))
        sstat = str(sol.status)
        if status_of(sstat) != QPStatus.SOLVED:
            return None  # infeasible (relax policy) or failed: the reference
        x = np.asarray(sol.x)
        return x[:nu], sstat, int(sol.iterations), float(sol.solve_time)

    def _cone_result(self, sol: tuple, U: np.ndarray, with_collision: bool, tol: float) -> QPResult:
        """The QP result as make_result assembles it (an empty collision block and the cone)."""
        u, sstat, iters, solve_time, blk = sol
        e = _min_eig(blk, u)
        cmin = e  # np.fmin(nan, e) of make_result: e itself
        cact = int(abs(e) <= 1e-6 * (1.0 + max(abs(v) for v in blk.d.tolist())))
        active: dict[str, np.ndarray] = {}
        spans: tuple[tuple[str, int, int], ...] = ()
        if with_collision:
            active["collision"] = np.zeros(0, dtype=np.intp)
            spans = (("collision", 0, 0),)
        return QPResult(
            u=U, status=QPStatus.SOLVED, found=True, solver_status=sstat, iterations=iters,
            solve_time=solve_time, n_constraints=blk.m, active=active, slack=0.0,
            duals=u[:0].copy(), residual=np.zeros(0), message="", spans=spans,
            cone_min_eig=cmin, cone_dim=blk.m, cone_active=cact,
        )

    def _check(
        self, x: np.ndarray, u: np.ndarray, dt: float, target: float
    ) -> tuple[float, float, dict[tuple[int, int], float]]:
        """:meth:`SafetyFilter._discrete_check` (global kind) at ``x + dt·u``: the smallest
        margin, the connectivity deficit and the collision pairs' deficits."""
        DISCRETE_TOL = self.tol
        p = self.f.params
        x1 = x + dt * u
        if not math.isfinite(x1.sum()):
            raise _HandOver  # an overflowing x + dt·u: the reference reports it (only finite states are cached)
        geo = self.geometry(x1, x1.tobytes())
        vals, _ = _eigh(geo.L, min(2, x.shape[0] - 1), *self.lwork)
        lam2 = float(max(vals[1], 0.0)) + 0.0
        m = float((lam2 - p.eps) - target)
        margin = min(math.inf, m)
        conn_def = -m if m < -DISCRETE_TOL else 0.0
        pair_def: dict[tuple[int, int], float] = {}
        if p.d_min > 0 and float(geo.d2_all.min()) <= self.dmin2:
            close = geo.d2_all <= self.dmin2
            gvals = geo.d2_all[close] - self.dmin2p
            margin = min(margin, float(gvals.min()))
            for a, c, gv in zip(self.iu[close], self.ju[close], gvals):
                if gv < -DISCRETE_TOL:
                    pair_def[(int(a), int(c))] = float(-gv)
        return margin, conn_def, pair_def
