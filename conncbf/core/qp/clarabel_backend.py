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
) -> Solution:
    """Build and solve one Clarabel problem from COO triplets (no sparse stacking: hot path).

    ``duals`` are the multipliers of the ``m`` CBF rows; ``slack`` the soft rows' slacks followed
    by the soft cones' ``t``. Row order: CBF rows, soft-row and soft-cone slacks ``≥ 0`` (one
    nonnegative cone), speed-limit SOCs, cone blocks."""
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
    A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(bc.size, nz))
    pdiag = np.ones(nz)
    pdiag[nu:] = penalty
    P = sp.csc_matrix((pdiag, np.arange(nz), np.arange(nz + 1)), shape=(nz, nz))
    q = np.concatenate([-ud, np.full(ns + nt, penalty)])
    sol = clarabel.DefaultSolver(P, q, A, bc, cones, settings(tol, max_iter)).solve()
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
