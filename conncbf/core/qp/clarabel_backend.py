"""Backend ``clarabel``: the hard QP of eq. (qp) by the interior-point solver Clarabel.

Clarabel's form is ``min ½zᵀPz + qᵀz  s.t.  A z + s = b_c, s ∈ K``: a row ``G u ≥ b`` becomes
``−G u + s = −b`` with ``s`` in the nonnegative cone, and ``‖u_i‖ ≤ u_max`` is
``s = (u_max, u_i) ∈ SOC``. With ``soft_rows``, one slack ``s_r ≥ 0`` per soft row
(``G_r u + s_r ≥ b_r``) is added with cost ``ρ(s_r + ½s_r²)`` (used by :mod:`.relaxed`).
A cone block ``F u + f ∈ K`` (:class:`~conncbf.core.qp.problem.ConeBlock`, the eigenspace LMI) is
``−F u + s = f``, ``s ∈ K`` (``PSDTriangleConeT`` or ``SecondOrderConeT``); a soft one gets one
slack ``t ≥ 0`` in ``F u + f + t·e ∈ K`` (``M(u) + tI ⪰ 0``) with the same cost ``ρ(t + ½t²)``.
The cone rows come after the nonnegative rows, so the first ``m`` duals stay the CBF rows'.
"""

from __future__ import annotations

from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from conncbf.core.qp.problem import ConeBlock, QPProblem, QPStatus, Solution, StackedRows

_SETTINGS_CACHE: dict[tuple[float, int], clarabel.DefaultSettings] = {}


def settings(tol: float, max_iter: int) -> clarabel.DefaultSettings:
    """Clarabel settings with gap and feasibility tolerances ``tol`` (cached per key)."""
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


def status_of(solver_status: str) -> QPStatus:
    """Clarabel's status string as a :class:`QPStatus` (solved, infeasible or failed)."""
    if solver_status in ("Solved", "AlmostSolved"):
        return QPStatus.SOLVED
    if "Infeasible" in solver_status:
        return QPStatus.INFEASIBLE
    return QPStatus.FAILED


class CanonicalCsc:
    """A canonical CSC matrix (sorted row indices, no duplicates) as Clarabel's Python interface
    reads it (``data``, ``indices``, ``indptr``, ``shape``, ``nnz``, ``has_canonical_format``),
    without scipy's constructor and its format checks."""

    __slots__ = ("data", "has_canonical_format", "has_sorted_indices", "indices", "indptr", "nnz", "shape")

    def __init__(self, data: Any, indices: Any, indptr: Any, shape: tuple[int, int], nnz: int) -> None:
        self.data, self.indices, self.indptr, self.shape, self.nnz = data, indices, indptr, shape, nnz
        self.has_canonical_format = True
        self.has_sorted_indices = True

    def tocsc(self) -> sp.csc_matrix:
        """The same matrix as a scipy ``csc_matrix``."""
        return sp.csc_matrix(
            (np.asarray(self.data, dtype=float), np.asarray(self.indices), np.asarray(self.indptr)), shape=self.shape
        )


def canonical_csc(
    vals: np.ndarray, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(data, indices, indptr)`` of the COO triplets in canonical CSC order (column-major, rows
    ascending within a column: what scipy's COO → CSC conversion gives, explicit zeros kept), or
    None when an entry repeats (scipy would sum the duplicates; the caller leaves that to it)."""
    nrows, ncols = shape
    key = cols.astype(np.int64) * nrows + rows
    order = np.argsort(key, kind="stable")
    ks = key[order]
    if ks.size > 1 and bool((ks[1:] == ks[:-1]).any()):
        return None
    indptr = np.zeros(ncols + 1, dtype=np.int64)
    np.cumsum(np.bincount(cols, minlength=ncols), out=indptr[1:])
    return vals[order], rows[order].astype(np.int64), indptr


#: whether Clarabel accepts :class:`CanonicalCsc` (checked on first use; else scipy, same numbers)
_DUCK_CSC = [True]


def _matrix_A(vals: np.ndarray, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], scipy_ctor: bool) -> Any:
    built = None if scipy_ctor or not _DUCK_CSC[0] else canonical_csc(vals, rows, cols, shape)
    if built is None:
        return sp.csc_matrix((vals, (rows, cols)), shape=shape)
    data, indices, indptr = built
    # Clarabel reads plain lists faster than arrays (the same doubles and integers)
    return CanonicalCsc(data.tolist(), indices.tolist(), indptr.tolist(), shape, int(data.size))


_P_CACHE: dict[tuple[int, int, float], CanonicalCsc] = {}


def _matrix_P(nz: int, nu: int, penalty: float, scipy_ctor: bool) -> Any:
    """``diag(1, …, 1, ρ, …, ρ)`` (``nu`` ones, then the slacks' penalty), cached per key."""
    if scipy_ctor or not _DUCK_CSC[0]:
        pdiag = np.ones(nz)
        pdiag[nu:] = penalty
        return sp.csc_matrix((pdiag, np.arange(nz), np.arange(nz + 1)), shape=(nz, nz))
    key = (nz, nu, penalty)
    P = _P_CACHE.get(key)
    if P is None:
        pdiag = np.ones(nz)
        pdiag[nu:] = penalty
        if len(_P_CACHE) > 64:
            _P_CACHE.clear()
        P = _P_CACHE[key] = CanonicalCsc(pdiag.tolist(), list(range(nz)), list(range(nz + 1)), (nz, nz), nz)
    return P


def _solve_clarabel(P: Any, q: np.ndarray, A: Any, b: np.ndarray, cones: list, s: clarabel.DefaultSettings) -> Any:
    try:
        return clarabel.DefaultSolver(P, q, A, b, cones, s).solve()
    except (AttributeError, TypeError):
        if not (isinstance(A, CanonicalCsc) or isinstance(P, CanonicalCsc)):
            raise
        _DUCK_CSC[0] = False  # this Clarabel wants scipy matrices: the same numbers from now on
        P, A = (M.tocsc() if isinstance(M, CanonicalCsc) else M for M in (P, A))
        return clarabel.DefaultSolver(P, q, A, b, cones, s).solve()


def _speed_limit(nu: int, dim: int, n_robots: int, first: int, u_max: float):
    """Rows, cols, vals, rhs and cones of ``(u_max, u_i) ∈ SOC(dim+1)`` for every robot."""
    r = first + (np.arange(nu) // dim) * (dim + 1) + 1 + np.arange(nu) % dim
    c = np.zeros(n_robots * (dim + 1))
    c[:: dim + 1] = u_max
    cones = [clarabel.SecondOrderConeT(dim + 1) for _ in range(n_robots)]
    return r, np.arange(nu), -np.ones(nu), c, cones


def solve_rows(
    ud: np.ndarray,
    G: StackedRows,
    soft_rows: np.ndarray,
    n_robots: int,
    dim: int,
    u_max: float | None,
    penalty: float,
    tol: float,
    max_iter: int,
    cone_blocks: tuple[ConeBlock, ...] = (),
    soft_cones: tuple[bool, ...] = (),
    *,
    scipy_ctor: bool = False,
    build_only: bool = False,
) -> Solution:
    """Build and solve one Clarabel problem from COO triplets (no sparse stacking: hot path).

    ``duals`` are the multipliers of the ``m`` CBF rows; ``slack`` the soft rows' slacks followed
    by the soft cones' ``t``. Row order: CBF rows, soft-row and soft-cone slacks ``≥ 0`` (one
    nonnegative cone), speed-limit SOCs, cone blocks. ``P`` and ``A`` go to Clarabel as canonical
    CSC arrays built with NumPy (:func:`canonical_csc`); ``scipy_ctor=True`` builds them with
    scipy's COO → CSC constructor instead (the reference, for the tests). ``build_only=True``
    returns ``(P, q, A, b, cones)`` instead of solving (for the tests)."""
    nu = ud.size
    ns = soft_rows.size
    soft_c = [i for i, blk in enumerate(cone_blocks) if i < len(soft_cones) and soft_cones[i]]
    nt = len(soft_c)
    nz = nu + ns + nt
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
    if nt:  # t ≥ 0 of the soft cones
        k = np.arange(nt)
        rows.append(m + ns + k)
        cols.append(nu + ns + k)
        vals.append(-np.ones(nt))
        rhs.append(np.zeros(nt))
    n_nonneg = m + ns + nt
    if n_nonneg:
        cones.append(clarabel.NonnegativeConeT(n_nonneg))
    first = n_nonneg
    if u_max is not None:
        r, c, v, cb, soc = _speed_limit(nu, dim, n_robots, n_nonneg, u_max)
        rows.append(r)
        cols.append(c)
        vals.append(v)
        rhs.append(cb)
        cones.extend(soc)
        first += cb.size
    for ci, blk in enumerate(cone_blocks):
        k = blk.F.shape[0]
        rr, cc = np.nonzero(blk.F)
        rows.append(first + rr)
        cols.append(cc)
        vals.append(-blk.F[rr, cc])
        if ci in soft_c:  # F u + f + t·e ∈ K
            re = np.flatnonzero(blk.relax_dir)
            rows.append(first + re)
            cols.append(np.full(re.size, nu + ns + soft_c.index(ci)))
            vals.append(-blk.relax_dir[re])
        rhs.append(np.asarray(blk.f, dtype=float))
        cones.append(clarabel.PSDTriangleConeT(blk.size) if blk.cone == "psd" else clarabel.SecondOrderConeT(k))
        first += k
    bc = np.concatenate(rhs)
    if bc.size == 0:  # unconstrained: the minimiser is u_des itself
        return Solution(ud.copy(), np.zeros(0), QPStatus.SOLVED, "Solved", slack=np.zeros(0))
    shape = (bc.size, nz)
    A = _matrix_A(np.concatenate(vals), np.concatenate(rows), np.concatenate(cols), shape, scipy_ctor)
    P = _matrix_P(nz, nu, penalty, scipy_ctor)
    q = np.concatenate([-ud, np.full(ns + nt, penalty)])
    if build_only:
        return P, q, A, bc, cones  # type: ignore[return-value]
    sol = _solve_clarabel(P, q, A, bc, cones, settings(tol, max_iter))
    x = np.asarray(sol.x)
    z = np.asarray(sol.z)
    sstat = str(sol.status)
    return Solution(
        x[:nu], z[:m], status_of(sstat), sstat, int(sol.iterations), float(sol.solve_time), slack=x[nu:]
    )


def solve(problem: QPProblem) -> Solution:
    """The hard QP (every row hard)."""
    N, n = problem.shape
    return solve_rows(
        problem.ud, problem.rows, np.zeros(0, dtype=np.intp), N, n,
        problem.u_max, problem.penalty, problem.tol, problem.max_iter, problem.cones,
    )
