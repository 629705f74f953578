"""Per-step cost and accuracy of the FULL safety filter: conncbf against typical baselines.

One step of every method does all of its own work from ``(x, u_des)``: λ2 and its gradient,
assembly of the CBF rows and the QP. The problem every exact method solves is

    min ½‖u − u_des‖²   s.t.   G u ≥ b

* scenario ``global``: one row per almost-minimal Laplacian eigenvalue
  (``∂λ_k/∂x · u ≥ −k(λ_k − ε)``, conncbf's ``eig_band``/``eig_max`` defaults: with a clear spectral
  gap this is the single λ2 row of the paper) + the collision row of EVERY pair
  (``2(x_i − x_j)ᵀ(u_i − u_j) ≥ −k(d_ij² − d_min²)``);
* scenario ``local``: ``−2(x_i − x_j)ᵀ(u_i − u_j) ≥ −k(R² − d_ij²)`` on every edge of the initial
  graph + the collision row of every pair.

Methods (each a function ``(x, u_des, ctx) -> u``, shape (N, 2)):

``conncbf``            ``SafetyFilter(scenario, ...).step(x, u_des).u``, default settings
                       (``filter.solver=auto``: constraint generation over collision pairs, each
                       QP by the closed form (one row), the exact dense backend when small, else
                       Clarabel) except ``filter.crossing=rows``: the band rows above, the
                       problem of the reference.
``conncbf_clarabel``   the same with ``filter.solver=clarabel`` (every QP by Clarabel, tol 1e-9).
``conncbf_active_set`` the same with ``filter.solver=active_set`` (warm-started primal-dual
                       active-set QP over every candidate pair; Clarabel fallback).
``cvxpy_typical``      dense numpy ``eigh`` + one cvxpy constraint per pair in a Python loop,
                       ``prob.solve(solver=cp.CLARABEL)``, rebuilt every step.
``rps_style``          Robotarium ``rps`` barrier certificate re-created: dense constraint matrix
                       filled pair by pair in a double loop, ``cvxopt.solvers.qp`` with
                       reltol = feastol = 1e-2, maxiters = 50 (rps' settings).
``bound_closed_form``  lower bound on cost: eigen-solve + closed-form projection onto the single
                       λ2 half-space, NO collision rows (fast and, in general, wrong).
``reference``          Clarabel called directly at tol 1e-10. All pairs as rows up to
                       ``--ref-full-max-n`` robots; above, constraint generation whose stopping
                       test checks every pair (rows left out are strictly satisfied, so the
                       result is the optimum of the all-pairs QP).

Every method's answer is checked against the exact optimum u* (the reference's tight
interior-point solution polished by an active-set KKT solve) as max |u − u*|, and against every
row of the problem, all N(N−1)/2 collision pairs included, as max(0, b − G u), whatever rows the
method itself looked at. A method is "WRONG" when either exceeds its stated tolerance.

Timing: for each N the states come from one recorded conncbf run (jittered grid, disgregative
task, controller ``global``, dt = 0.01, every ``stride``-th state). Within each recorded state the
methods run one after the other in an order rotated from state to state, so machine noise hits
all alike. Methods that would exceed ``--max-step-s`` per step (extrapolated from the previous
size or measured by the untimed warm-up) are recorded as not run; slow methods run on an evenly
spaced subset of the states that fits ``--budget-s``.

    PYTHONPATH=. .venv/bin/python -m benchmarks.bench_filter            # full run
    PYTHONPATH=. .venv/bin/python -m benchmarks.bench_filter --quick
    PYTHONPATH=. .venv/bin/python -m benchmarks.bench_filter --profile 40,1000
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import subprocess
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg
import scipy.sparse as sp

import conncbf
from conncbf import FilterParams, SafetyFilter, make_task, simulate
from conncbf.core.graph import default_sigma, edges, lambda2_gradient

SIZES = (4, 10, 40, 100, 200, 1000)
SCENARIOS = ("global", "local")
METHOD_ORDER = ("conncbf", "conncbf_clarabel", "conncbf_active_set", "cvxpy_typical", "rps_style", "bound_closed_form", "reference")

#: Columns of the summary table (printed and saved).
TABLE_COLUMNS = (
    "N",
    "scenario",
    "method",
    "steps",
    "median_ms",
    "p90_ms",
    "ratio_to_conncbf",
    "max_abs_err",
    "max_violation",
    "worst_row",
    "verdict",
    "rows_all",
    "rows_used",
    "note",
)

#: Stated tolerances for the verdict: (max |u − u*|, max violation), u* the exact optimum (the
#: reference polished by an active-set KKT solve, see :func:`polish`). An interior-point method
#: stopped at duality gap τ leaves ½‖u − u*‖² ≲ τ(1 + f*), f* ≈ 1…100 here: conncbf (tol 1e-9) and
#: cvxpy + Clarabel defaults (1e-8) may differ from u* by up to ~1e-4. rps_style runs cvxopt at
#: reltol = feastol = 1e-2, so it is judged against a looser bound.
TOLERANCES: dict[str, tuple[float, float]] = {
    "conncbf": (1e-4, 1e-6),
    "conncbf_clarabel": (1e-4, 1e-6),
    "conncbf_active_set": (1e-4, 1e-6),
    "cvxpy_typical": (1e-4, 1e-6),
    "rps_style": (5e-2, 5e-2),
    "bound_closed_form": (1e-4, 1e-6),
    "reference": (1e-4, 1e-6),
}


# --------------------------------------------------------------------------------------------
# Problem definition
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Setup:
    """Scenario parameters shared by all methods (the filter's, from conncbf's defaults)."""

    R: float = 2.5
    d_min: float = 0.5
    eps: float = 0.1
    spacing: float = 0.6
    jitter: float = 0.04
    dt: float = 0.01
    stride: int = 5
    seed: int = 0
    # conncbf FilterParams defaults (read at import so the problem follows "default settings")
    gain: float = FilterParams().gain
    band: float = FilterParams().eig_band
    k_max: int = FilterParams().eig_max

    def __post_init__(self) -> None:
        fp = FilterParams()
        if fp.alpha != "linear" or fp.collision_gain is not None or fp.u_max is not None:
            raise RuntimeError("bench_filter assumes linear α, collision gain = gain, no u_max")

    @property
    def sigma(self) -> float:
        return default_sigma(self.R)

    def params(self, solver: str = "auto") -> FilterParams:
        # crossing="rows": one row per band eigenvalue, the problem the reference below solves
        # (the eigenspace LMI default is timed by bench_steps and bench_eigenspace)
        return FilterParams(eps=self.eps, d_min=self.d_min, solver=solver, crossing="rows")


def layout(N: int, setup: Setup) -> np.ndarray:
    """Jittered square grid, reproducible per (seed, N).

    Spacing 0.6 (not 1.0): with R = 2.5 a spacing-1.0 grid starts with λ2 < ε = 0.1 from N = 200 on
    (λ2 ≈ 0.08 at 200, 0.019 at 1000), i.e. outside the safe set, where the hard QP can be
    infeasible and the filter relaxes it. At 0.6, λ2(x0) ≥ 0.14 for every N here and every pair
    starts at ≥ 0.52 > d_min.
    """
    rng = np.random.default_rng([setup.seed, N])
    c = math.ceil(math.sqrt(N))
    k = np.arange(N)
    grid = np.stack([k % c, k // c], axis=1).astype(float) * setup.spacing
    return grid + rng.uniform(-setup.jitter, setup.jitter, size=grid.shape)


def dense_laplacian_parts(x: np.ndarray, setup: Setup) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L, C, mask): dense weighted Laplacian, ∂a_ij/∂x_i coefficients c_ij, in-range mask.

    The exponential is only evaluated for in-range pairs (far pairs would overflow).
    """
    R2, sig = setup.R**2, setup.sigma
    diff = x[:, None, :] - x[None, :, :]
    d2 = np.einsum("ijk,ijk->ij", diff, diff)
    mask = d2 <= R2
    np.fill_diagonal(mask, False)
    s = R2 - d2[mask]
    e = np.exp(s * s / sig)
    A = np.zeros_like(d2)
    A[mask] = e - 1.0
    C = np.zeros_like(d2)
    C[mask] = -(4.0 / sig) * s * e
    L = np.diag(A.sum(axis=1)) - A
    return L, C, mask


def dense_spectral_rows(x: np.ndarray, setup: Setup) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Connectivity rows with plain numpy (full ``eigh``): ``(lambdas, G (m, 2N), b (m,))``.

    Same row set as conncbf: λ2 and every λ_k (k ≤ k_max+1) within ``band`` of λ2; gradient
    eq. (der_conn) ``∂λ_k/∂x_i = Σ_j c_ij (x_i − x_j)(v_i − v_j)²`` over in-range pairs.
    """
    N = x.shape[0]
    L, C, _ = dense_laplacian_parts(x, setup)
    vals, vecs = np.linalg.eigh(L)
    lam2 = max(float(vals[1]), 0.0)
    ks = [k for k in range(1, min(N, setup.k_max + 1)) if k == 1 or vals[k] - lam2 <= setup.band]
    G = np.empty((len(ks), 2 * N))
    for r, k in enumerate(ks):
        v = vecs[:, k]
        W = C * (v[:, None] - v[None, :]) ** 2
        G[r] = (W.sum(axis=1)[:, None] * x - W @ x).ravel()
    lambdas = np.maximum(vals[ks], 0.0)
    return lambdas, G, -setup.gain * (lambdas - setup.eps)


def all_pairs(N: int) -> np.ndarray:
    i, j = np.triu_indices(N, k=1)
    return np.stack([i, j], axis=1)


def pair_residual(
    x: np.ndarray, u: np.ndarray, pairs: np.ndarray, kind: str, setup: Setup
) -> np.ndarray:
    """``G u − b`` (≥ 0 where satisfied) of pairwise rows, vectorised over ``pairs``."""
    if len(pairs) == 0:
        return np.zeros(0)
    i, j = pairs[:, 0], pairs[:, 1]
    d = x[i] - x[j]
    d2 = np.einsum("pk,pk->p", d, d)
    du = np.einsum("pk,pk->p", d, u[i] - u[j])
    if kind == "collision":
        return 2.0 * du + setup.gain * (d2 - setup.d_min**2)
    if kind == "local":
        return -2.0 * du + setup.gain * (setup.R**2 - d2)
    raise ValueError(kind)


def pair_matrix(
    x: np.ndarray, pairs: np.ndarray, kind: str, setup: Setup
) -> tuple[sp.csr_matrix, np.ndarray]:
    """Sparse ``(G, b)`` of pairwise rows (robot-major stacked input)."""
    N = x.shape[0]
    m = len(pairs)
    if m == 0:
        return sp.csr_matrix((0, 2 * N)), np.zeros(0)
    i, j = pairs[:, 0], pairs[:, 1]
    d = x[i] - x[j]
    d2 = np.einsum("pk,pk->p", d, d)
    sign, h = (1.0, d2 - setup.d_min**2) if kind == "collision" else (-1.0, setup.R**2 - d2)
    coef = sign * 2.0 * d
    rows = np.repeat(np.arange(m), 4)
    cols = np.stack([2 * i, 2 * i + 1, 2 * j, 2 * j + 1], axis=1).ravel()
    vals = np.concatenate([coef, -coef], axis=1).ravel()
    G = sp.csr_matrix((vals, (rows, cols)), shape=(m, 2 * N))
    return G, -setup.gain * h


@dataclass
class Ctx:
    """What a method may know besides (x, u_des): the setup, scenario and initial graph."""

    setup: Setup
    scenario: str
    x0: np.ndarray
    initial_edges: np.ndarray
    state: dict = field(default_factory=dict)

    @classmethod
    def make(cls, setup: Setup, scenario: str, x0: np.ndarray) -> Ctx:
        if scenario not in SCENARIOS:
            raise ValueError(f"scenario must be one of {SCENARIOS}")
        return cls(setup, scenario, x0, edges(x0, setup.R))

    @property
    def N(self) -> int:
        return self.x0.shape[0]

    def n_rows_all(self) -> int:
        N = self.N
        n = N * (N - 1) // 2
        return n + (len(self.initial_edges) if self.scenario == "local" else 0)


def full_problem(
    x: np.ndarray, ctx: Ctx, conn: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[sp.csr_matrix, np.ndarray]:
    """Every row ``G u ≥ b`` of the scenario, all N(N−1)/2 collision pairs included."""
    s = ctx.setup
    if ctx.scenario == "global":
        Gc, bc = conn if conn is not None else dense_spectral_rows(x, s)[1:]
        Gf, bf = sp.csr_matrix(Gc), bc
    else:
        Gf, bf = pair_matrix(x, ctx.initial_edges, "local", s)
    Gp, bp = pair_matrix(x, all_pairs(x.shape[0]), "collision", s)
    return sp.vstack([Gf, Gp], format="csr"), np.concatenate([bf, bp])


def polish(
    x: np.ndarray, u_des: np.ndarray, u0: np.ndarray, ctx: Ctx, conn=None, max_rounds: int = 50
) -> tuple[np.ndarray, bool]:
    """Exact KKT solution near ``u0`` by a primal-dual active-set iteration (``u0``: tight IPM).

    With the active rows A: ``u = u_des + G_Aᵀλ``, ``(G_A G_Aᵀ) λ = b_A − G_A u_des``. Accept when
    λ ≥ 0 and every row holds (to 1e-12 relative): then u satisfies the KKT conditions of the
    strictly convex all-pairs QP, so it is its unique minimiser. Returns (u, accepted).
    """
    G, b = full_problem(x, ctx, conn)
    ud = u_des.ravel()
    scale = 1.0 + np.abs(b)
    act = np.flatnonzero(G @ u0.ravel() - b < 1e-7 * scale)
    for _ in range(max_rounds):
        if act.size == 0:
            u = ud.copy()
        else:
            GA = G[act].toarray()
            M, rhs = GA @ GA.T, b[act] - GA @ ud
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("error", scipy.linalg.LinAlgWarning)
                    lam = scipy.linalg.solve(M, rhs, assume_a="pos")
            except (np.linalg.LinAlgError, scipy.linalg.LinAlgWarning):
                lam = np.linalg.lstsq(M, rhs, rcond=None)[0]  # dependent active rows
            u = ud + GA.T @ lam
        r = G @ u - b
        add = np.setdiff1d(np.flatnonzero(r < -1e-12 * scale), act)
        drop = act[lam < -1e-12] if act.size else act
        if add.size == 0 and drop.size == 0:
            ok = act.size == 0 or np.allclose(GA @ u, b[act], rtol=0, atol=1e-9 * scale[act].max())
            return u.reshape(x.shape), bool(ok)
        act = np.union1d(np.setdiff1d(act, drop), add)
    return u0, False


@dataclass
class Violation:
    max: float
    kind: str
    index: int  # row index within its kind (pair index for pairwise rows)
    pair: tuple[int, int] | None
    by_kind: dict[str, float]


def violation(
    x: np.ndarray, u: np.ndarray, ctx: Ctx, conn: tuple[np.ndarray, np.ndarray] | None = None
) -> Violation:
    """Worst ``max(0, b − G u)`` over ALL rows of the scenario (every collision pair).

    ``conn`` = (G, b) of the connectivity rows (computed with :func:`dense_spectral_rows` if
    omitted, global scenario only).
    """
    u = np.asarray(u, dtype=float).reshape(x.shape)
    if not np.all(np.isfinite(u)):
        return Violation(math.inf, "nonfinite", -1, None, {"nonfinite": math.inf})
    res: dict[str, np.ndarray] = {}
    pairs_of: dict[str, np.ndarray] = {}
    if ctx.scenario == "global":
        if conn is None:
            _, Gc, bc = dense_spectral_rows(x, ctx.setup)
        else:
            Gc, bc = conn
        res["connectivity"] = Gc @ u.ravel() - bc
    else:
        pairs_of["local"] = ctx.initial_edges
        res["local"] = pair_residual(x, u, ctx.initial_edges, "local", ctx.setup)
    pairs_of["collision"] = all_pairs(x.shape[0])
    res["collision"] = pair_residual(x, u, pairs_of["collision"], "collision", ctx.setup)
    by_kind = {k: float(max(0.0, -r.min())) if r.size else 0.0 for k, r in res.items()}
    worst = max(by_kind, key=lambda k: by_kind[k])
    if by_kind[worst] <= 0.0:
        return Violation(0.0, "", -1, None, by_kind)
    idx = int(np.argmin(res[worst]))
    pair = tuple(int(v) for v in pairs_of[worst][idx]) if worst in pairs_of else None
    return Violation(by_kind[worst], worst, idx, pair, by_kind)


# --------------------------------------------------------------------------------------------
# Methods
# --------------------------------------------------------------------------------------------


def conncbf_prepare(ctx: Ctx, solver: str = "auto") -> None:
    ctx.state["ctrl"] = SafetyFilter(ctx.scenario, ctx.setup.R, ctx.setup.params(solver), initial_x=ctx.x0)


def conncbf_method(x: np.ndarray, u_des: np.ndarray, ctx: Ctx) -> np.ndarray:
    if "ctrl" not in ctx.state:
        conncbf_prepare(ctx)
    step = ctx.state["ctrl"].step(x, u_des)
    res = step.result
    ctx.state["rows"] = res.n_constraints if res is not None else 0
    # the solver status tells an active-set answer from a Clarabel fallback
    ctx.state["status"] = res.solver_status if res is not None else "off"
    return step.u


def conncbf_clarabel_prepare(ctx: Ctx) -> None:
    conncbf_prepare(ctx, "clarabel")


def conncbf_active_set_prepare(ctx: Ctx) -> None:
    conncbf_prepare(ctx, "active_set")


def cvxpy_typical(x: np.ndarray, u_des: np.ndarray, ctx: Ctx) -> np.ndarray:
    """What a typical user writes: dense numpy eigh, one cvxpy constraint per pair, rebuilt."""
    import cvxpy as cp

    s = ctx.setup
    N = x.shape[0]
    u = cp.Variable((N, 2))
    cons = []
    if ctx.scenario == "global":
        _, Gc, bc = dense_spectral_rows(x, s)
        for g, bk in zip(Gc, bc):
            cons.append(cp.sum(cp.multiply(g.reshape(N, 2), u)) >= bk)
    else:
        for i, j in ctx.initial_edges:
            d = x[i] - x[j]
            cons.append(-2 * d @ (u[i] - u[j]) >= -s.gain * (s.R**2 - d @ d))
    for i in range(N):
        for j in range(i + 1, N):
            d = x[i] - x[j]
            cons.append(2 * d @ (u[i] - u[j]) >= -s.gain * (d @ d - s.d_min**2))
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(u - u_des)), cons)
    prob.solve(solver=cp.CLARABEL)
    ctx.state["rows"] = len(cons)
    ctx.state["status"] = prob.status
    if u.value is None:
        return np.full((N, 2), np.nan)
    return np.asarray(u.value)


RPS_OPTIONS = {"show_progress": False, "reltol": 1e-2, "feastol": 1e-2, "maxiters": 50}


def rps_style(x: np.ndarray, u_des: np.ndarray, ctx: Ctx) -> np.ndarray:
    """Robotarium ``rps`` barrier certificate (create_single_integrator_barrier_certificate) style.

    Same rows as the other methods (linear α with the scenario's gain instead of rps' cubic α, no
    pre-QP magnitude limit) so that the answers are comparable.
    """
    from cvxopt import matrix, solvers, sparse

    s = ctx.setup
    N = x.shape[0]
    xs = x.T  # rps stores states as (2, N)
    n_pairs = N * (N - 1) // 2
    if ctx.scenario == "global":
        _, Gc, bc = dense_spectral_rows(x, s)
        n_extra = len(bc)
    else:
        n_extra = len(ctx.initial_edges)
    A = np.zeros((n_extra + n_pairs, 2 * N))
    b = np.zeros(n_extra + n_pairs)
    count = 0
    if ctx.scenario == "global":
        A[:n_extra] = -Gc
        b[:n_extra] = -bc
        count = n_extra
    else:
        for i, j in ctx.initial_edges:
            error = xs[:, i] - xs[:, j]
            h = s.R**2 - (error[0] * error[0] + error[1] * error[1])
            A[count, (2 * i, (2 * i + 1))] = 2 * error
            A[count, (2 * j, (2 * j + 1))] = -2 * error
            b[count] = s.gain * h
            count += 1
    for i in range(N - 1):
        for j in range(i + 1, N):
            error = xs[:, i] - xs[:, j]
            h = (error[0] * error[0] + error[1] * error[1]) - s.d_min**2
            A[count, (2 * i, (2 * i + 1))] = -2 * error
            A[count, (2 * j, (2 * j + 1))] = 2 * error
            b[count] = s.gain * h
            count += 1
    H = sparse(matrix(2 * np.identity(2 * N)))
    f = -2 * np.reshape(u_des.T, 2 * N, order="F")
    sol = solvers.qp(H, matrix(f), matrix(A), matrix(b), options=RPS_OPTIONS)
    ctx.state["rows"] = count
    ctx.state["status"] = sol["status"]
    return np.reshape(np.asarray(sol["x"]).ravel(), (2, N), order="F").T


def bound_closed_form(x: np.ndarray, u_des: np.ndarray, ctx: Ctx) -> np.ndarray:
    """Cost lower bound: λ2 + gradient (conncbf.core.graph) and the projection onto one half-space."""
    s = ctx.setup
    fg = lambda2_gradient(x, s.R, s.sigma)
    g = fg.grad.ravel()
    ud = u_des.ravel()
    viol = -s.gain * (fg.lambda2 - s.eps) - g @ ud
    gg = g @ g
    u = ud + (max(0.0, viol) / gg) * g if gg > 0 else ud.copy()
    ctx.state["rows"] = 1
    return u.reshape(x.shape)


REF_TOL = 1e-10

#: Solver statuses not worth a note in the table.
NORMAL_STATUS = ("None", "solved", "closed_form", "Solved", "optimal", "ActiveSetSolved")


def _clarabel(ud: np.ndarray, G: sp.spmatrix, b: np.ndarray) -> tuple[np.ndarray, str]:
    import clarabel

    n = ud.size
    if G.shape[0] == 0:
        return ud.copy(), "Solved"
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = REF_TOL
    st.tol_ktratio = 1e-8
    st.max_iter = 500
    P = sp.identity(n, format="csc")
    A = (-sp.csr_matrix(G)).tocsc()
    solver = clarabel.DefaultSolver(P, -ud, A, -b, [clarabel.NonnegativeConeT(G.shape[0])], st)
    sol = solver.solve()
    return np.asarray(sol.x), str(sol.status)


def reference(x: np.ndarray, u_des: np.ndarray, ctx: Ctx) -> np.ndarray:
    """Tight-tolerance reference: Clarabel directly, rows built here with numpy/scipy.

    Up to ``ctx.state['full_max_n']`` robots (default 100) every pair is a row. Above, constraint
    generation: solve with the pairs that are violated or nearly active (residual < margin),
    check ALL pairs at the solution and add those below the margin; stop when every left-out
    pair is strictly satisfied (residual ≥ margin > 0). Left-out rows are then inactive with zero
    multiplier, so the KKT conditions of the all-pairs QP hold: same optimum.
    """
    s = ctx.setup
    N = x.shape[0]
    ud = u_des.ravel()
    blocks_G, blocks_b = [], []
    if ctx.scenario == "global":
        _, Gc, bc = dense_spectral_rows(x, s)
        blocks_G.append(sp.csr_matrix(Gc))
        blocks_b.append(bc)
    else:
        Gl, bl = pair_matrix(x, ctx.initial_edges, "local", s)
        blocks_G.append(Gl)
        blocks_b.append(bl)
    pairs = all_pairs(N)
    full_max_n = ctx.state.get("full_max_n", 100)
    statuses = []
    if full_max_n >= N:
        Gp, bp = pair_matrix(x, pairs, "collision", s)
        u, st = _clarabel(ud, sp.vstack([*blocks_G, Gp]), np.concatenate([*blocks_b, bp]))
        statuses.append(st)
        rows = len(pairs)
    else:
        margin = 1e-6
        r = pair_residual(x, u_des, pairs, "collision", s)
        keep = r < 1.0  # violated by u_des or close to it
        for _ in range(100):
            Gp, bp = pair_matrix(x, pairs[keep], "collision", s)
            u, st = _clarabel(ud, sp.vstack([*blocks_G, Gp]), np.concatenate([*blocks_b, bp]))
            statuses.append(st)
            r = pair_residual(x, u.reshape(N, 2), pairs, "collision", s)
            add = (r < margin) & ~keep
            if not add.any():
                break
            keep |= add
        else:
            statuses.append("NotConverged")
        rows = int(keep.sum())
    ctx.state["rows"] = rows + sum(g.shape[0] for g in blocks_G)
    ctx.state["status"] = statuses[-1] if all(t == statuses[-1] for t in statuses) else "/".join(statuses)
    ctx.state["rounds"] = len(statuses)
    return u.reshape(N, 2)


@dataclass(frozen=True)
class Method:
    name: str
    fn: Callable[[np.ndarray, np.ndarray, Ctx], np.ndarray]
    prepare: Callable[[Ctx], None] | None = None
    #: per-step cost ~ N**scale_exp, to predict the next size from the previous one
    scale_exp: float = 2.0
    #: bytes of memory one step needs (None: small)
    mem_bytes: Callable[[int, Ctx], float] | None = None


METHODS: dict[str, Method] = {
    "conncbf": Method("conncbf", conncbf_method, conncbf_prepare, 1.5),
    "conncbf_clarabel": Method("conncbf_clarabel", conncbf_method, conncbf_clarabel_prepare, 1.5),
    "conncbf_active_set": Method("conncbf_active_set", conncbf_method, conncbf_active_set_prepare, 1.5),
    "cvxpy_typical": Method("cvxpy_typical", cvxpy_typical, None, 2.0),
    # dense rows x vars matrix; cvxopt forms Gᵀ W G: ~ rows·vars² ∝ N⁴ flops
    "rps_style": Method(
        "rps_style", rps_style, None, 3.0, lambda N, ctx: 2 * 8.0 * (ctx.n_rows_all() + 4) * 2 * N
    ),
    "bound_closed_form": Method("bound_closed_form", bound_closed_form, None, 1.5),
    "reference": Method("reference", reference, None, 2.0),
}


# --------------------------------------------------------------------------------------------
# Recording, timing, evaluation
# --------------------------------------------------------------------------------------------


@dataclass
class Trajectory:
    N: int
    x0: np.ndarray
    xs: np.ndarray  # (K, N, 2)
    uds: np.ndarray  # (K, N, 2)
    statuses: list[str]
    record_s: float


def record_trajectory(N: int, steps: int, setup: Setup) -> Trajectory:
    """Simulate conncbf (controller ``global``, disgregative task) and keep every stride-th state."""
    x0 = layout(N, setup)
    K = max(1, (steps - 1) * setup.stride)
    t0 = time.perf_counter()
    sim = simulate(x0, make_task("disgregative", R=setup.R), SafetyFilter("global", setup.R, setup.params()), dt=setup.dt, T=K * setup.dt)
    idx = np.arange(0, sim.n_steps, setup.stride)[:steps]
    return Trajectory(
        N, x0, sim.x[idx], sim.u_des[idx], [str(v) for v in sim.qp_status[idx]], time.perf_counter() - t0
    )


@dataclass
class Options:
    methods: tuple[str, ...] = METHOD_ORDER
    scenarios: tuple[str, ...] = SCENARIOS
    budget_s: float = 45.0  # timed seconds per (N, scenario, method)
    max_step_s: float = 20.0  # a method whose step would exceed this is not run at that size
    min_steps: int = 3
    ref_full_max_n: int = 100


def _plan(
    m: Method, ctx_factory: Callable[[], Ctx], traj: Trajectory, opts: Options, prev: dict | None
) -> tuple[np.ndarray, str]:
    """Which recorded states method ``m`` runs on, or an empty array and why not."""
    K = len(traj.xs)
    N = traj.N
    if m.mem_bytes is not None:
        need = m.mem_bytes(N, ctx_factory())
        if need > 2 * 2**30:
            return np.zeros(0, int), f"not run: needs ~{need / 2**30:.0f} GiB (dense matrix)"
    if prev is not None and m.name != "reference":
        pred = prev["median_s"] * (N / prev["N"]) ** m.scale_exp
        if pred > opts.max_step_s:
            return np.zeros(0, int), f"not run: predicted {pred:.0f} s/step > {opts.max_step_s:g} s"
    ctx = ctx_factory()
    if m.prepare:
        m.prepare(ctx)
    t0 = time.perf_counter()
    m.fn(traj.xs[0], traj.uds[0], ctx)  # warm-up, untimed; also measures the cost
    t_warm = time.perf_counter() - t0
    if m.prepare is not None and K > 1:
        # stateful (warm-started) methods: the first step is a cold start, the second is typical
        t0 = time.perf_counter()
        m.fn(traj.xs[1], traj.uds[1], ctx)
        t_warm = time.perf_counter() - t0
    if m.name == "reference":
        return np.arange(K), ""
    if t_warm > opts.max_step_s:
        return np.zeros(0, int), f"not run: warm-up step took {t_warm:.0f} s > {opts.max_step_s:g} s"
    n = int(min(K, max(opts.min_steps, opts.budget_s // max(t_warm, 1e-9))))
    idx = np.unique(np.linspace(0, K - 1, n).round().astype(int))
    return idx, ("" if len(idx) == K else f"{len(idx)}/{K} states (time budget)")


def run_size(
    traj: Trajectory, scenario: str, setup: Setup, opts: Options, prev: dict[str, dict] | None = None
) -> tuple[list[dict], list[dict]]:
    """Time and evaluate every method on one recorded trajectory; returns (summary, per-step)."""
    prev = prev or {}
    names = [n for n in METHOD_ORDER if n in opts.methods or n == "reference"]

    def factory() -> Ctx:
        c = Ctx.make(setup, scenario, traj.x0)
        c.state["full_max_n"] = opts.ref_full_max_n
        return c

    plans: dict[str, np.ndarray] = {}
    notes: dict[str, str] = {}
    ctxs: dict[str, Ctx] = {}
    for name in names:
        m = METHODS[name]
        plans[name], notes[name] = _plan(m, factory, traj, opts, prev.get(name))
        ctxs[name] = factory()
        if m.prepare:
            m.prepare(ctxs[name])
    K = len(traj.xs)
    us: dict[str, dict[int, np.ndarray]] = {n: {} for n in names}
    ts: dict[str, dict[int, float]] = {n: {} for n in names}
    info: dict[str, dict[int, dict]] = {n: {} for n in names}
    active = [n for n in names if len(plans[n])]
    for k in range(K):
        r = k % len(active)
        for name in active[r:] + active[:r]:
            if k not in plans[name]:
                continue
            ctx = ctxs[name]
            gc.collect()
            t0 = time.perf_counter()
            u = METHODS[name].fn(traj.xs[k], traj.uds[k], ctx)
            ts[name][k] = time.perf_counter() - t0
            us[name][k] = np.asarray(u, dtype=float)
            info[name][k] = {key: ctx.state.get(key) for key in ("rows", "status")}

    steps_rows: list[dict] = []
    summary: list[dict] = []
    ref_ctx = factory()
    conn_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    u_star: dict[int, np.ndarray] = {}
    polished = 0
    for k in range(K):
        if scenario == "global":
            _, Gc, bc = dense_spectral_rows(traj.xs[k], setup)
            conn_cache[k] = (Gc, bc)
        u_star[k], ok = polish(traj.xs[k], traj.uds[k], us["reference"][k], ref_ctx, conn_cache.get(k))
        polished += ok
    if polished < K:
        notes["reference"] = "; ".join(
            n for n in [notes["reference"], f"exact polish failed on {K - polished}/{K} states"] if n
        )
    for name in names:
        for k, u in us[name].items():
            x = traj.xs[k]
            ok_shape = u.shape == x.shape
            err = float(np.max(np.abs(u - u_star[k]))) if ok_shape else math.inf
            if not np.isfinite(err):
                err = math.inf
            v = violation(x, u, ref_ctx, conn_cache.get(k)) if ok_shape else None
            steps_rows.append(
                {
                    "N": traj.N,
                    "scenario": scenario,
                    "method": name,
                    "step": k,
                    "time_s": ts[name][k],
                    "abs_err": err,
                    "violation": v.max if v else math.inf,
                    "worst_row": (v.kind + (f"{v.pair}" if v.pair else "")) if v and v.kind else "",
                    "rows_used": info[name][k].get("rows"),
                    "status": str(info[name][k].get("status")),
                    "record_status": traj.statuses[k],
                }
            )
    conn_med = np.median(list(ts["conncbf"].values())) if ts.get("conncbf") else math.nan
    for name in names:
        mine = [r for r in steps_rows if r["method"] == name]
        row = {c: None for c in TABLE_COLUMNS}
        row.update(N=traj.N, scenario=scenario, method=name, steps=len(mine), note=notes[name])
        row["rows_all"] = factory().n_rows_all() + (
            len(conn_cache[0][1]) if scenario == "global" and conn_cache else 0
        )
        if mine:
            t = np.array([r["time_s"] for r in mine])
            med = float(np.median(t))
            row.update(
                median_ms=1e3 * med,
                p90_ms=1e3 * float(np.percentile(t, 90)),
                ratio_to_conncbf=med / conn_med if np.isfinite(conn_med) else None,
                max_abs_err=float(max(r["abs_err"] for r in mine)),
                max_violation=float(max(r["violation"] for r in mine)),
                rows_used=float(np.mean([r["rows_used"] or 0 for r in mine])),
            )
            worst = max(mine, key=lambda r: r["violation"])
            row["worst_row"] = worst["worst_row"] if worst["violation"] > 0 else ""
            stats = sorted({r["status"] for r in mine if r["status"] not in NORMAL_STATUS})
            tol_e, tol_v = TOLERANCES.get(name, (1e-6, 1e-6))
            good = row["max_abs_err"] <= tol_e and row["max_violation"] <= tol_v
            row["verdict"] = "ok" if good else "WRONG"
            extra = [f"status {','.join(stats)}"] if stats else []
            if name == "conncbf_active_set":
                fb = sum(r["status"] != "ActiveSetSolved" for r in mine)
                extra.append(f"answered by Clarabel {fb}/{len(mine)} steps (fallback or back-off)")
            row["note"] = "; ".join([n for n in [notes[name], *extra] if n])
        else:
            row["verdict"] = "not run"
        summary.append(row)
    return summary, steps_rows


def _git_state() -> str:
    try:
        root = Path(__file__).resolve().parent.parent
        sha = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "conncbf"], cwd=root, capture_output=True, text=True
        ).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except Exception:
        return "unknown"


def run(
    sizes: tuple[int, ...] = SIZES,
    steps: int = 30,
    steps_large: int = 8,
    opts: Options | None = None,
    setup: Setup | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[dict], list[dict]]:
    """The whole benchmark: record each trajectory once, then run every scenario on it."""
    opts = opts or Options()
    setup = setup or Setup()
    summary: list[dict] = []
    steps_rows: list[dict] = []
    prev: dict[str, dict[str, dict]] = {s: {} for s in opts.scenarios}
    for N in sorted(sizes):
        K = steps if N < 1000 else min(steps, steps_large)
        traj = record_trajectory(N, K, setup)
        if progress:
            progress(f"N={N}: recorded {len(traj.xs)} states in {traj.record_s:.1f} s")
        for scen in opts.scenarios:
            t0 = time.perf_counter()
            summ, st = run_size(traj, scen, setup, opts, prev[scen])
            for r in summ:
                if r["median_ms"] is not None:
                    prev[scen][r["method"]] = {"N": N, "median_s": r["median_ms"] / 1e3}
            summary += summ
            steps_rows += st
            if progress:
                progress(f"N={N} {scen}: {time.perf_counter() - t0:.1f} s")
    return summary, steps_rows


# --------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------


def summary_frame(summary: list[dict]):
    import polars as pl

    schema = {
        "N": pl.Int64,
        "scenario": pl.Utf8,
        "method": pl.Utf8,
        "steps": pl.Int64,
        "median_ms": pl.Float64,
        "p90_ms": pl.Float64,
        "ratio_to_conncbf": pl.Float64,
        "max_abs_err": pl.Float64,
        "max_violation": pl.Float64,
        "worst_row": pl.Utf8,
        "verdict": pl.Utf8,
        "rows_all": pl.Int64,
        "rows_used": pl.Float64,
        "note": pl.Utf8,
    }
    return pl.DataFrame([{c: r.get(c) for c in TABLE_COLUMNS} for r in summary], schema=schema)


def _fmt(v, spec: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return format(v, spec)


def print_table(summary: list[dict], title: str = "Full filter step (λ2 + gradient + rows + QP)") -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title, show_lines=False)
    for c, j in [
        ("N", "right"),
        ("scenario", "left"),
        ("method", "left"),
        ("steps", "right"),
        ("median ms", "right"),
        ("p90 ms", "right"),
        ("× conncbf", "right"),
        ("max|u−u*|", "right"),
        ("max viol", "right"),
        ("verdict", "left"),
        ("rows used/all", "right"),
        ("note", "left"),
    ]:
        t.add_column(c, justify=j)
    prev_key = None
    for r in summary:
        key = (r["N"], r["scenario"])
        if prev_key is not None and key != prev_key:
            t.add_section()
        prev_key = key
        verdict = r["verdict"]
        style = {"ok": "green", "WRONG": "bold red"}.get(verdict, "dim")
        note = r["note"] or ""
        if verdict == "WRONG" and r.get("worst_row"):
            note = f"worst {r['worst_row']}" + (f"; {note}" if note else "")
        t.add_row(
            str(r["N"]),
            r["scenario"],
            r["method"],
            str(r["steps"]),
            _fmt(r["median_ms"], ".3g"),
            _fmt(r["p90_ms"], ".3g"),
            _fmt(r["ratio_to_conncbf"], ".3g"),
            _fmt(r["max_abs_err"], ".1e"),
            _fmt(r["max_violation"], ".1e"),
            f"[{style}]{verdict}[/{style}]",
            f"{_fmt(r['rows_used'], '.0f')}/{r['rows_all']}",
            note,
        )
    Console(width=200).print(t)


def save(summary: list[dict], steps_rows: list[dict], out: Path, meta: dict) -> tuple[Path, Path]:
    """Write the summary to ``out`` and the per-step records next to it (atomic replace)."""
    import polars as pl

    out.parent.mkdir(parents=True, exist_ok=True)
    df = summary_frame(summary).with_columns(*[pl.lit(v).alias(k) for k, v in meta.items()])
    steps_path = out.with_name(out.stem + ".steps.parquet")
    sdf = pl.DataFrame(steps_rows, infer_schema_length=None)
    for frame, path in ((df, out), (sdf, steps_path)):
        tmp = path.with_name(f".{path.name}.tmp")
        frame.write_parquet(tmp)
        os.replace(tmp, path)
    return out, steps_path


# --------------------------------------------------------------------------------------------
# Profiling conncbf's step
# --------------------------------------------------------------------------------------------


def profile_conncbf(N: int, scenario: str = "global", steps: int = 5, top: int = 18, setup: Setup | None = None) -> str:
    """cProfile of conncbf's step over a recorded trajectory (after one warm-up step)."""
    import cProfile
    import io
    import pstats

    setup = setup or Setup()
    traj = record_trajectory(N, steps, setup)
    ctx = Ctx.make(setup, scenario, traj.x0)
    conncbf_prepare(ctx)
    conncbf_method(traj.xs[0], traj.uds[0], ctx)
    pr = cProfile.Profile()
    t0 = time.perf_counter()
    pr.enable()
    for k in range(1, len(traj.xs)):
        conncbf_method(traj.xs[k], traj.uds[k], ctx)
    pr.disable()
    per = (time.perf_counter() - t0) / max(1, len(traj.xs) - 1)
    buf = io.StringIO()
    buf.write(f"conncbf {scenario} N={N}: {1e3 * per:.2f} ms/step (profiled, {len(traj.xs) - 1} steps)\n")
    pstats.Stats(pr, stream=buf).sort_stats(os.environ.get("BENCH_SORT", "tottime")).print_stats(top)
    return buf.getvalue()


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def _ints(s: str) -> tuple[int, ...]:
    return tuple(int(v) for v in s.split(",") if v.strip())


def _names(s: str, allowed: tuple[str, ...]) -> tuple[str, ...]:
    out = tuple(v.strip() for v in s.split(",") if v.strip())
    bad = [v for v in out if v not in allowed]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown {bad}; choose from {allowed}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_filter", description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=_ints, default=SIZES, help="comma list of N (default 4,10,40,100,200,1000)")
    ap.add_argument("--steps", type=int, default=30, help="recorded states per N (default 30)")
    ap.add_argument("--steps-large", type=int, default=8, help="recorded states for N >= 1000 (default 8)")
    ap.add_argument("--methods", type=lambda s: _names(s, METHOD_ORDER), default=METHOD_ORDER,
                    help="comma list; 'reference' always runs (accuracy needs it)")
    ap.add_argument("--scenarios", type=lambda s: _names(s, SCENARIOS), default=SCENARIOS)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_filter.parquet"))
    ap.add_argument("--quick", action="store_true", help="N = 4,10,40, 5 states, small budgets")
    ap.add_argument("--budget-s", type=float, default=45.0, help="timed seconds per (N, scenario, method)")
    ap.add_argument("--max-step-s", type=float, default=20.0, help="skip a method whose step exceeds this")
    ap.add_argument("--ref-full-max-n", type=int, default=100,
                    help="reference uses all pairs as rows up to this N, verified constraint generation above")
    ap.add_argument("--stride", type=int, default=5, help="keep every stride-th simulated state")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--blas-threads", type=int, default=1, help="BLAS threads for every method (default 1)")
    ap.add_argument("--profile", type=_ints, default=None, help="only profile conncbf's step at these N")
    a = ap.parse_args(argv)
    setup = Setup(stride=a.stride, seed=a.seed)
    if a.profile:
        for N in a.profile:
            for scen in a.scenarios:
                print(profile_conncbf(N, scen, steps=6 if N >= 1000 else 11, setup=setup))
        return 0
    sizes, steps = a.sizes, a.steps
    opts = Options(methods=a.methods, scenarios=a.scenarios, budget_s=a.budget_s, max_step_s=a.max_step_s,
                   ref_full_max_n=a.ref_full_max_n)
    if a.quick:
        sizes = tuple(n for n in sizes if n <= 40) or (4, 10, 40)
        steps = min(steps, 5)
        opts.budget_s, opts.max_step_s = min(opts.budget_s, 5.0), min(opts.max_step_s, 5.0)

    from rich.console import Console

    con = Console(stderr=True)
    t0 = time.perf_counter()
    from threadpoolctl import threadpool_limits

    # Every method runs with the same BLAS thread count (default 1, as in a conncbf sweep
    # worker; the per-step matrices are too small for OpenBLAS threads to pay off).
    with threadpool_limits(limits=a.blas_threads, user_api="blas"):
        summary, steps_rows = run(sizes, steps, a.steps_large, opts, setup, progress=lambda s: con.log(s))
    print_table(summary)
    meta = {
        "conncbf_version": conncbf.__version__,
        "conncbf_git": _git_state(),
        "spacing": setup.spacing,
        "R": setup.R,
        "d_min": setup.d_min,
        "eps": setup.eps,
        "stride": setup.stride,
        "seed": setup.seed,
        "cpu_count": os.cpu_count(),
        "blas_threads": a.blas_threads,
    }
    out, sp_path = save(summary, steps_rows, a.out, meta)
    con.log(f"wrote {out} and {sp_path} ({time.perf_counter() - t0:.0f} s total)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
