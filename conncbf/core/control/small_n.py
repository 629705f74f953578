"""Lean step of :class:`~conncbf.core.control.SafetyFilter` for small teams (issue 12).

At N = 4 the reference step costs ≈ 0.4 ms of which the arithmetic (two or three 4×4 LAPACK
``dsyevr`` calls and a projection) is ≈ 20 µs: the rest is Python-level object churn (the QP
problem/result objects, the row generator, argument checks) repeated for every solve of the
constraint-generation loop and of the sampled-data check (``filter.discrete=verify``). This module
computes the same step with the same floating-point operations in the same order on plain arrays,
for the steps the reference solves in closed form (eq. qp with the single connectivity row of
eq. full_constraint and no binding collision row); any other step — an eigenspace (crossing) cone,
a collision row in the QP, an infeasible projection, the ``local``/``none`` kinds, a speed limit,
solver ``active_set``/``daqp`` — is handed, before any state changes, to the reference path.

Next-state cache: the sampled-data check evaluates the pair geometry, weights and Laplacian at
``x⁺ = x + dt·u`` (eq. sinint); :func:`~conncbf.core.sim.simulate` then steps to exactly that array
(``x + dt * step.u``, the same operation), so the next step finds them by the state's bytes instead
of recomputing them. The eigendecomposition itself is not shared: the check needs λ2 (LAPACK
``dsyevr`` for eigenpairs 1..3) and the step λ2..λ_{k_max+1} (eigenpairs 1..k_max+2), which take
different LAPACK code paths (MRRR ``dstemr`` when all eigenpairs are asked for, bisection and
inverse iteration otherwise) and can differ in the last bit.

Exactness: every value the reference computes (u, λ2, h, the discrete margin, the retries, the
QP result's residual, duals, active rows and status, the warm start) is reproduced bit for bit
(``tests/test_perf_paths.py`` runs both paths side by side on whole runs and random states).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg.lapack

from conncbf.core.cbf import class_k
from conncbf.core.control.rows import VIOLATION_RTOL
from conncbf.core.discrete import initial_margin, secant_curvature
from conncbf.core.graph import DEGENERATE_RTOL, _syevr_lwork, eigh_subset, upper_pairs
from conncbf.core.qp import QPResult, QPStatus

if TYPE_CHECKING:  # pragma: no cover
    from conncbf.core.control.safety_filter import FilterStep, SafetyFilter

#: teams up to this size take the lean path (the dense pair and eigen kernels of the reference)
SMALL_MAX_N = 16
#: states whose geometry is kept (the checked next states of one step: first try + retries)
_CACHE_SIZE = 8


class Geometry:
    """Pair geometry of one state: all pairs ``i < j`` (dense), those within R with their
    weights, and the Laplacian, by the same operations as the reference
    (:func:`~conncbf.core.graph._low_spectrum_small`, ``fiedler``); the collision rows of every
    pair for the violation screen are built on first use."""

    __slots__ = ("A", "L", "d2_all", "diff", "diff_all", "i", "j", "q", "s", "thr")

    def __init__(self, diff_all, d2_all, i, j, diff, s, q, L) -> None:
        self.diff_all, self.d2_all, self.i, self.j, self.diff, self.s, self.q, self.L = (
            diff_all, d2_all, i, j, diff, s, q, L
        )
        self.A: np.ndarray | None = None  # (P, N·n) collision rows 2(x_i − x_j)ᵀ(u_i − u_j)
        self.thr: np.ndarray | None = None


def _eigh(L: np.ndarray, k_hi: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~conncbf.core.graph.eigh_lowest` for a finite float64 Laplacian (the same LAPACK call)."""
    lwork, liwork = _syevr_lwork(L.shape[0])
    w, v, m, _, info = scipy.linalg.lapack.dsyevr(
        L, compute_v=1, range="I", lower=1, il=1, iu=k_hi + 1, lwork=lwork, liwork=liwork
    )
    if info != 0:
        return eigh_subset(L, k_hi)
    return w[:m], v[:, :m]


class SmallN:
    """The lean step of one :class:`SafetyFilter` (see the module docstring)."""

    def __init__(self, flt: SafetyFilter) -> None:
        from conncbf.core.control import safety_filter as sf

        self.f = flt
        self.FilterStep = sf.FilterStep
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
        return flt.kind == "global" and p.solver == "clarabel" and p.u_max is None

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
        self.off = (np.arange(n) * N)[:, None]
        self.einsum_d2 = n >= 8  # below 8 terms add.reduce sums in order, as einsum does
        # the collision rows of all pairs over the stacked input (robot-major)
        k = np.arange(n)
        self.A_rows = np.repeat(np.arange(P), n)
        self.A_ci = (self.iu[:, None] * n + k).ravel()
        self.A_cj = (self.ju[:, None] * n + k).ravel()
        self.zeros_nnz: dict[int, np.ndarray] = {}
        self.cache.clear()

    def geometry(self, x: np.ndarray, key: bytes) -> Geometry:
        g = self.cache.get(key)
        if g is not None:
            return g
        N = x.shape[0]
        diff_all = self.D @ x  # x[iu] − x[ju], bit for bit
        d2_all = np.einsum("pk,pk->p", diff_all, diff_all) if self.einsum_d2 else (diff_all * diff_all).sum(axis=1)
        keep = d2_all <= self.R2
        i, j, diff = self.iu[keep], self.ju[keep], diff_all[keep]
        s = self.R2 - d2_all[keep]
        q = s * s / self.sig
        nw = -np.expm1(q)  # −a_ij, eq. (weight)
        Lf = np.zeros(N * N)
        Lf[self.fij[keep]] = nw
        Lf[self.fji[keep]] = nw
        L = Lf.reshape(N, N)
        Lf[:: N + 1] = -L.sum(axis=1)
        g = Geometry(diff_all, d2_all, i, j, diff, s, q, L)
        if len(self.cache) >= _CACHE_SIZE:
            self.cache.clear()
        self.cache[key] = g
        return g

    # -- pieces of the reference step ----------------------------------------------------------
    def _violated(self, geo: Geometry, u: np.ndarray, mu: dict[tuple[int, int], float]) -> bool:
        """Whether some collision row (eq. cbf_collision, tightened by ``mu``) may be violated by
        ``u`` (stacked): then the reference adds it to the QP and solves it by Clarabel.

        The reference checks the pairs closer than ``d*(max ‖u_i‖)`` (no other can be violated,
        :mod:`conncbf.core.control.rows`) at ``residual < −1e-9·(1 + |b|)``; this checks every
        pair, with the threshold widened by ``1e-12·(1 + |b| + |residual|)`` (far above the
        rounding of a residual), so it never misses a row the reference adds: a "no" here is the
        reference's "no"; a "yes" sends the step to the reference."""
        if geo.thr is None:
            p = self.f.params
            N, n = self.shape  # type: ignore[misc]
            A = np.zeros((self.iu.size, N * n))
            c2 = 2.0 * geo.diff_all
            A[self.A_rows, self.A_ci] = c2.ravel()
            A[self.A_rows, self.A_cj] = -c2.ravel()
            geo.A = A
            b = -class_k(geo.d2_all - self.dmin2p, p.alpha, p.k_collision)
            geo.thr = b - (VIOLATION_RTOL - 1e-12) * (1.0 + np.abs(b))
        assert geo.A is not None
        r = geo.A @ u
        thr = geo.thr
        if mu:
            p = self.f.params
            b = -class_k(geo.d2_all - self.dmin2p, p.alpha, p.k_collision)
            b = b + np.array([mu.get((int(a), int(c)), 0.0) for a, c in zip(self.iu, self.ju)])
            thr = b - (VIOLATION_RTOL - 1e-12) * (1.0 + np.abs(b))
        return bool((r - 1e-12 * np.abs(r) < thr).any())

    def step(self, x: np.ndarray, u_des: np.ndarray) -> FilterStep | None:
        """The reference :meth:`SafetyFilter.step` for a step it solves in closed form, or None
        (nothing changed: run the reference)."""
        DISCRETE_TOL, MAX_DISCRETE_RETRIES = self.tol, self.max_retries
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
        if not (np.isfinite(x).all() and np.isfinite(u_des).all()):
            return None  # the reference raises its own error
        warm = flt.warm
        with_collision = p.d_min > 0
        if with_collision and warm.ready and warm.pairs.size:
            return None  # last step's binding collision rows start the QP: Clarabel
        geo = self.geometry(x, x.tobytes())
        # λ2 and the rows of the eigenvalues within the band (low_spectrum_gradients)
        k_hi = min(p.eig_max + 1, N - 1)
        vals, vecs = _eigh(geo.L, k_hi)
        lam2 = max(float(vals[1]), 0.0)
        ks = [k for k in range(1, min(len(vals), p.eig_max + 1)) if k == 1 or vals[k] - lam2 <= p.eig_band]
        if len(ks) > 1 and p.crossing != "none":
            return None  # eigenspace cone (lmi) or several rows (rows): Clarabel
        nxt = float(vals[2]) if len(vals) > 2 else math.inf
        degenerate = bool(nxt - lam2 <= DEGENERATE_RTOL * max(lam2, 1.0))
        lam = float(np.maximum(vals[1], 0.0))
        # eq. (der_conn) for v2, as the reference's fused kernel sums it
        v = vecs[:, 1]
        i, j = geo.i, geo.j
        dv = v[i] - v[j]
        c = (self.c4 * geo.s * np.exp(geo.q)) * dv * dv
        P = i.shape[0]
        wk = (c[None, :] * geo.diff.T).reshape(n * P)
        bi = (self.off + i[None, :]).reshape(-1)
        bj = (self.off + j[None, :]).reshape(-1)
        gk = np.bincount(bi, weights=wk, minlength=n * N) - np.bincount(bj, weights=wk, minlength=n * N)
        G = np.ascontiguousarray(gk.reshape(n, N).T).reshape(-1)  # robot-major row β
        cols = np.flatnonzero(G)
        vals_row = G[cols]
        h = lam - p.eps
        b0 = -class_k(np.array([h]), p.alpha, p.gain)
        g = G + 0.0  # the closed form's scatter of the row: -0.0 entries become +0.0
        gg = float(g @ g)
        ud = u_des.reshape(-1)
        # cold start: the rows u_des itself violates would start the QP
        if with_collision and not warm.ready and self._violated(geo, u_des.reshape(-1), {}):
            return None
        rows0 = self.zeros_nnz.get(cols.size)
        if rows0 is None:
            rows0 = self.zeros_nnz[cols.size] = np.zeros(cols.size, dtype=np.intp)

        def solve(b: np.ndarray) -> tuple[np.ndarray, float, float, float] | None:
            t0 = time.perf_counter()
            viol = float(b[0] - g @ ud)
            if viol <= 0:
                u, dual = ud.copy(), 0.0
            elif gg > 0:
                dual = viol / gg
                u = ud + dual * g
            else:
                return None  # 0·u ≥ b > 0: infeasible, the relax policy (reference)
            return u, dual, time.perf_counter() - t0, viol

        pair_mu: dict[tuple[int, int], float] = {}
        b = b0
        sol = solve(b)
        if sol is None or (with_collision and self._violated(geo, sol[0], pair_mu)):
            return None
        margin, retries = math.nan, 0
        dt = flt.dt
        if p.discrete == "verify" and dt is not None:
            target = h - dt * float(class_k(h, p.alpha, p.gain))
            margin, conn_def, pair_def = self._check(x, sol[0].reshape(N, n), dt, target)
            mu_conn = 0.0
            while margin < -DISCRETE_TOL and retries < MAX_DISCRETE_RETRIES:
                u_cur = sol[0].reshape(N, n)

                def grow(mu: float, deficit: float, u_cur: np.ndarray = u_cur) -> float:
                    first = (
                        initial_margin(secant_curvature(deficit, u_cur, dt), u_cur, dt)
                        if np.any(u_cur) else deficit / dt
                    )
                    return first if mu == 0.0 else max(2.0 * mu, mu + first)

                if conn_def > 0:
                    mu_conn = grow(mu_conn, conn_def)
                for qq, dfc in pair_def.items():
                    pair_mu[qq] = grow(pair_mu.get(qq, 0.0), dfc)
                b = b0 + mu_conn if mu_conn else b0
                new = solve(b)
                retries += 1
                if new is None or (with_collision and self._violated(geo, new[0], pair_mu)):
                    return None
                sol = new
                margin, conn_def, pair_def = self._check(x, sol[0].reshape(N, n), dt, target)
        u, dual, solve_time, _ = sol
        # the QP result as make_result assembles it (rows: connectivity, then an empty collision block)
        residual = np.bincount(rows0, weights=vals_row * u[cols], minlength=1) - b
        act = np.flatnonzero(np.abs(residual[0:1]) <= 1e-6 * (1.0 + np.abs(b)))
        active = {"connectivity": act}
        spans: tuple[tuple[str, int, int], ...] = (("connectivity", 0, 1),)
        if with_collision:
            active["collision"] = 1 + np.flatnonzero(np.zeros(0, dtype=bool))
            spans = (("connectivity", 0, 1), ("collision", 1, 1))
        duals = np.array([dual])
        res = QPResult(
            u=u.reshape(N, n), status=QPStatus.CLOSED_FORM, found=True, solver_status="Solved",
            iterations=0, solve_time=solve_time, n_constraints=1, active=active, slack=0.0,
            duals=duals, residual=residual, message="", spans=spans,
        )
        # the state the reference leaves: Backoff.tick (no active-set attempt), WarmStart.solved
        # (speed: np.linalg.norm(u, axis=1).max(), the same reduction) and WarmStart.remember
        flt.backoff.tick()
        warm.ready = True
        u2 = res.u
        warm.speed = float(np.sqrt(np.add.reduce(u2 * u2, axis=1)).max())
        warm.pairs = np.zeros((0, 2), dtype=np.intp)
        warm.local = np.zeros(0, dtype=np.intp)
        thr = 1e-7 * max(1.0, dual)
        warm.fixed = np.flatnonzero(duals > thr)
        return self.FilterStep(res.u, lam, h, degenerate, res, 0, margin, retries, 1, 0)

    def _check(
        self, x: np.ndarray, u: np.ndarray, dt: float, target: float
    ) -> tuple[float, float, dict[tuple[int, int], float]]:
        """:meth:`SafetyFilter._discrete_check` (global kind) at ``x + dt·u``: the smallest
        margin, the connectivity deficit and the collision pairs' deficits."""
        DISCRETE_TOL = self.tol
        p = self.f.params
        x1 = x + dt * u
        geo = self.geometry(x1, x1.tobytes())
        vals, _ = _eigh(geo.L, min(2, x.shape[0] - 1))
        lam2 = float(max(vals[1], 0.0)) + 0.0
        m = float((lam2 - p.eps) - target)
        margin = min(math.inf, m)
        conn_def = -m if m < -DISCRETE_TOL else 0.0
        pair_def: dict[tuple[int, int], float] = {}
        if p.d_min > 0:
            close = geo.d2_all <= self.dmin2
            if close.any():
                gvals = geo.d2_all[close] - self.dmin2p
                margin = min(margin, float(gvals.min()))
                for a, c, gv in zip(self.iu[close], self.ju[close], gvals):
                    if gv < -DISCRETE_TOL:
                        pair_def[(int(a), int(c))] = float(-gv)
        return margin, conn_def, pair_def
