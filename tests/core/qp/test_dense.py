"""The exact dense dual backend (``conncbf.core.qp.dense``, strategy ``filter.solver=dense``)
against independent references: the exact active-set backend and tight Clarabel on the same
problem, the KKT conditions recomputed here (including the cone's multiplier, recovered by least
squares), every row checked; infeasible problems go to the Clarabel path and relax identically."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conncbf import FilterParams, SafetyFilter
from conncbf.core.cbf import Constraints, collision_constraints
from conncbf.core.control.safety_filter import lmi_block
from conncbf.core.eigenspace import eigenspace_basis, eigenspace_coefficients
from conncbf.core.graph import default_sigma, pairs_within
from conncbf.core.layouts import grid
from conncbf.core.qp import ConeBlock, QPProblem, QPStatus, dense, get, solve_problem


def block(G: np.ndarray, b: np.ndarray, kind: str = "collision") -> Constraints:
    r, c = np.nonzero(G)
    return Constraints(kind, r, c, G[r, c], b, b.copy(), G.shape[1])


def soc_block(F: np.ndarray, f: np.ndarray) -> ConeBlock:
    """``F u + f ∈ SOC(3)`` (C, d only feed ``min_eig``: the 2×2 matrix whose PSD-ness is the cone)."""
    nv = F.shape[1]
    # s = (M11 + M22, M11 − M22, 2 M12)  ⇔  M11 = (s0 + s1)/2, M22 = (s0 − s1)/2, M12 = s2/2
    C = np.zeros((2, 2, nv))
    C[0, 0], C[1, 1] = (F[0] + F[1]) / 2, (F[0] - F[1]) / 2
    C[0, 1] = C[1, 0] = F[2] / 2
    d = np.array([(f[0] + f[1]) / 2, (f[0] - f[1]) / 2])
    assert abs(f[2]) == 0.0  # d is diagonal
    return ConeBlock("connectivity", F, f, "soc", 3, np.array([2.0, 0.0, 0.0]), C, d)


def kkt_rows(G, b, u_des, u, lam, tol):
    """Every row: stationarity ``u − u_des = Gᵀλ``, ``λ ≥ 0``, ``Gu ≥ b``, ``λ_i (Gu − b)_i = 0``."""
    r = G @ u - b
    assert np.abs(u - u_des.ravel() - G.T @ lam).max() <= tol
    assert lam.min() >= 0.0 and r.min() >= -tol and np.abs(lam * r).max() <= tol


def reference(problem: QPProblem) -> np.ndarray:
    """The exact active-set backend where it certifies, else Clarabel at tol 1e-12 (1e-10 where
    it cannot reach 1e-12, seen with a PSD cone)."""
    if not problem.cones:
        a = get("active_set")(problem)
        if a.status == QPStatus.SOLVED:
            return a.u
    for tol in (1e-12, 1e-10):
        c = get("clarabel")(QPProblem(problem.u_des, problem.blocks, tol=tol, cones=problem.cones))
        if c.status == QPStatus.SOLVED:
            return c.u
    raise AssertionError("no tight Clarabel reference")


@pytest.mark.parametrize("seed", range(10))
def test_rows_only_equal_the_exact_references_on_every_row(seed):
    rng = np.random.default_rng(seed)
    N, n, m = 12, 2, 6 + 3 * seed
    u0 = rng.normal(size=N * n)
    G = rng.normal(size=(m, N * n))
    b = G @ u0 - rng.uniform(0, 1, size=m)
    u_des = rng.normal(scale=3.0, size=(N, n))
    prob = QPProblem(u_des, (block(G[:2], b[:2], "connectivity"), block(G[2:], b[2:])))
    sol = dense.solve(prob)
    assert sol.status == QPStatus.SOLVED and sol.solver_status == "DenseSolved"
    assert np.abs(G @ u_des.ravel() - b).min() > 0 and (G @ u_des.ravel() < b).any()  # rows bind
    assert np.abs(sol.u - reference(prob)).max() <= 1e-9  # every coordinate
    kkt_rows(G, b, u_des, sol.u, sol.duals, 1e-9)
    assert sol.residual is not None and np.abs(sol.residual - (G @ sol.u - b)).max() <= 1e-12


def test_binding_collision_rows_of_a_packed_team():
    x = grid(40, spacing=0.55, jitter=0.02, seed=3)
    pairs = pairs_within(x, 1.0)
    rows = collision_constraints(x, np.stack([pairs.i, pairs.j], axis=1), 0.5)
    u_des = -2.0 * (x - x.mean(axis=0))  # squeeze: many collision rows bind
    prob = QPProblem(u_des, (rows,))
    if prob.m > dense.MAX_ROWS:  # keep the test on the dense path: the most violated rows
        keep = np.argsort(rows.residual(u_des))[: dense.MAX_ROWS]
        G = rows.dense()[keep]
        prob = QPProblem(u_des, (block(G, rows.b[keep]),))
    G = np.vstack([blk.dense() for blk in prob.blocks])
    b = np.concatenate([blk.b for blk in prob.blocks])
    sol = dense.solve(prob)
    assert sol.status == QPStatus.SOLVED
    assert int((sol.duals > 0).sum()) >= 10  # binding collision rows
    assert np.abs(sol.u - reference(prob)).max() <= 1e-9
    kkt_rows(G, b, u_des, sol.u, sol.duals, 1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_nearly_square_rank_deficient_rows_equal_the_references(seed):
    """Almost as many rows as inputs, some rows sums of others (a singular Gram matrix, as the
    dependent collision rows of a compressed formation give): the dual may not finish within its
    budget (``DUAL_ITERATIONS``), the primal form then answers; certified and equal to the
    references on every coordinate either way."""
    rng = np.random.default_rng(100 + seed)
    nv = 20
    G = rng.normal(size=(nv - 6, nv))
    G = np.vstack([G, G[:4] + G[4:8]])  # 4 dependent rows: rank nv − 6 of nv − 2 rows
    u0 = rng.normal(size=nv)
    b = G @ u0 - np.concatenate([rng.uniform(0, 0.1, size=nv - 6), np.zeros(4)])
    b[nv - 6:] = b[:4] + b[4:8]  # the dependent rows are the sums of theirs (consistent)
    u_des = rng.normal(scale=5.0, size=(nv // 2, 2))
    prob = QPProblem(u_des, (block(G, b),))
    sol = dense.solve(prob)
    assert sol.status == QPStatus.SOLVED
    assert (G @ u_des.ravel() < b).any()  # rows bind
    ref = reference(prob)
    # the references on a singular Gram matrix agree with each other to ~1e-10 relative
    assert np.abs(sol.u - ref).max() <= 1e-9 * (1.0 + np.abs(ref).max())
    # feasible, and no worse than the reference (the multipliers of dependent rows are not unique,
    # so the row-by-row complementarity of kkt_rows is not the check here)
    assert (G @ sol.u - b).min() >= -1e-9 * (1.0 + np.abs(b).max())
    assert objective(prob, sol.u) <= objective(prob, ref) * (1.0 + 1e-12) + 1e-12


def cone_instance(rng, N=10, n=2, m=4, push=3.0):
    nv = N * n
    F = rng.normal(size=(3, nv))
    f = np.array([rng.uniform(0.5, 1.5), rng.normal() * 0.3, 0.0])
    u0 = np.zeros(nv)  # s(0) = f inside the cone (f0 > |f1|): a feasible point
    G = rng.normal(size=(m, nv))
    b = G @ u0 - rng.uniform(0.1, 1.0, size=m)
    u_des = (-push * F[0] + rng.normal(size=nv)).reshape(N, n)  # pushes s0 down: the cone binds
    return G, b, F, f, u_des


def objective(problem: QPProblem, u: np.ndarray) -> float:
    return 0.5 * float(np.sum((u - problem.ud) ** 2))


def close_to_tight_clarabel(problem: QPProblem, u: np.ndarray) -> None:
    """Clarabel at tol 1e-12 is itself only ~1e-7 accurate in u when a cone binds (measured: its
    objective above the dense one by 3e-12 with both feasible); the dense u is at least as good
    (objective no larger) and within 1e-6. The 1e-9 check for cones is the KKT system."""
    ref = reference(problem)
    assert np.abs(u - ref).max() <= 1e-6
    assert objective(problem, u) <= objective(problem, ref) * (1.0 + 1e-13) + 1e-13


def cone_kkt(G, b, F, f, u_des, u, lam, tol):
    """The KKT conditions of rows + SOC with the cone multiplier ``y`` recovered by least squares
    from stationarity: ``u − u_des − Gᵀλ = Fᵀy``, ``y ∈ SOC``, ``s(u) ∈ SOC``, ``yᵀs(u) = 0``."""
    g = u - u_des.ravel() - G.T @ lam
    y, *_ = np.linalg.lstsq(F.T, g, rcond=None)
    assert np.abs(F.T @ y - g).max() <= tol
    s = F @ u + f
    assert s[0] - math.hypot(s[1], s[2]) >= -tol and y[0] - math.hypot(y[1], y[2]) >= -tol
    assert abs(y @ s) <= tol
    r = G @ u - b
    assert lam.min() >= 0 and r.min() >= -tol and np.abs(lam * r).max() <= tol
    return y, s


@pytest.mark.parametrize("seed", range(16))
def test_soc_cone_equals_tight_clarabel_and_satisfies_cone_kkt(seed):
    rng = np.random.default_rng(100 + seed)
    G, b, F, f, u_des = cone_instance(rng, push=[-1.0, 0.5, 3.0, 30.0][seed % 4])
    prob = QPProblem(u_des, (block(G, b),), cones=(soc_block(F, f),))
    assert dense.applies(prob)
    sol = dense.solve(prob)
    assert sol.status == QPStatus.SOLVED
    cone_kkt(G, b, F, f, u_des, sol.u, sol.duals, 1e-9)
    close_to_tight_clarabel(prob, sol.u)


def test_soc_instances_cover_inactive_apex_and_boundary_optima():
    """The three ways the cone can end (its rows are not binding, s(u) = 0, s(u) on the boundary)
    each occur among the instances, so every branch is compared with the references above."""
    kinds = set()
    for seed in range(60):
        rng = np.random.default_rng(100 + seed)
        G, b, F, f, u_des = cone_instance(rng, push=[-1.0, 0.5, 3.0, 30.0][seed % 4])
        prob = QPProblem(u_des, (block(G, b),), cones=(soc_block(F, f),))
        sol = dense.solve(prob)
        assert sol.status == QPStatus.SOLVED
        s = F @ sol.u + f
        if s[0] - math.hypot(s[1], s[2]) > 1e-6:
            kinds.add("inactive")
        elif np.abs(s).max() <= 1e-8:
            kinds.add("apex")
        else:
            kinds.add("boundary")
    assert kinds == {"inactive", "apex", "boundary"}


def test_lmi_of_a_crossing_state_equals_clarabel():
    """The eigenspace LMI (m = 2 as SOC) of a real crossing state, with collision rows."""
    x = grid(40, spacing=2.0, jitter=0.3, seed=0)
    R = 4.0
    sig = default_sigma(R)
    es = eigenspace_basis(x, R, sig, band=np.inf, k_max=2)
    C = eigenspace_coefficients(x, R, sig, es.V)
    p = FilterParams()
    cone = lmi_block(C, es.lambdas, p)
    pairs = pairs_within(x, 2.1)
    rows = collision_constraints(x, np.stack([pairs.i, pairs.j], axis=1), 2.0)
    push = -np.einsum("jjk->k", C)
    u_des = (5.0 * push / np.linalg.norm(push)).reshape(x.shape)
    prob = QPProblem(u_des, (rows,), cones=(cone,))
    assert 3 <= prob.m <= dense.MAX_ROWS and dense.applies(prob)
    sol = dense.solve(prob)
    assert sol.status == QPStatus.SOLVED
    G, b = rows.dense(), rows.b
    cone_kkt(G, b, cone.F, cone.f, u_des, sol.u, sol.duals, 1e-9)
    close_to_tight_clarabel(prob, sol.u)
    assert abs(cone.min_eig(sol.u)) <= 1e-9  # the LMI binds


def test_infeasible_goes_to_clarabel_and_relaxes_like_the_clarabel_strategy():
    N = 3
    u_des = np.zeros((N, 2))
    e0 = np.zeros((1, 2 * N))
    e0[0, 0] = 1.0
    prob = QPProblem(u_des, (block(e0, np.array([1.0]), "connectivity"), block(-e0, np.array([1.0]))))
    assert dense.solve(prob).status == QPStatus.FAILED  # never certified
    a = solve_problem(prob, "auto")
    c = solve_problem(prob, "clarabel")
    assert a.status == QPStatus.RELAXED and np.array_equal(a.u, c.u)


def test_with_a_speed_limit_the_auto_strategy_is_the_clarabel_path():
    rng = np.random.default_rng(7)
    G = rng.normal(size=(5, 10))
    b = G @ rng.normal(size=10) - 1.0
    prob = QPProblem(rng.normal(size=(5, 2)), (block(G, b),), u_max=1.0)
    assert not dense.applies(prob)
    assert np.array_equal(solve_problem(prob, "auto").u, solve_problem(prob, "clarabel").u)


@pytest.mark.parametrize("with_cone", [False, True])
def test_large_problems_by_the_sparse_active_set_equal_the_references(with_cone):
    """Above MAX_ROWS rows the rows solver is the sparse active-set method: hundreds of binding
    collision rows of a squeezed team of 300, alone and with a SOC cone that binds."""
    x = grid(300, spacing=0.7, jitter=0.03, seed=4)
    pairs = pairs_within(x, 0.9)
    rows = collision_constraints(x, np.stack([pairs.i, pairs.j], axis=1), 0.5)
    u_des = -2.0 * (x - x.mean(axis=0)) + np.random.default_rng(0).normal(size=x.shape)
    cones = ()
    G, b = rows.dense(), rows.b
    if with_cone:
        rng = np.random.default_rng(5)
        F = rng.normal(size=(3, x.size)) * 0.05
        f = np.array([0.2, 0.05, 0.0])
        u_des = u_des - 20.0 * F[0].reshape(x.shape)
        cones = (soc_block(F, f),)
    prob = QPProblem(u_des, (rows,), cones=cones)
    assert not dense.small(prob) and dense.applies(prob)
    sol = dense.solve(prob)
    assert sol.status == QPStatus.SOLVED
    assert int((sol.duals > 0).sum()) >= 50  # binding collision rows
    if with_cone:
        cone_kkt(G, b, F, f, u_des, sol.u, sol.duals, 1e-9)
        close_to_tight_clarabel(prob, sol.u)
        s = cone_kkt(G, b, F, f, u_des, sol.u, sol.duals, 1e-9)[1]
        assert np.abs(s).max() <= 1e-9 or sol.iterations >= 3  # binds: apex, or boundary after rows
    else:
        assert np.abs(sol.u - reference(prob)).max() <= 1e-9
        kkt_rows(G, b, u_des, sol.u, sol.duals, 1e-9)


def test_filter_steps_with_the_auto_strategy_match_clarabel():
    """Whole filter steps (eigenspace LMI, collision rows; the QP of each state, without the
    sampled-data check, whose carried tightening depends on each filter's own history) on the
    states of a Clarabel run: the auto strategy agrees within Clarabel's own accuracy at tol 1e-9
    (its u is off the exact optimum by up to ~3e-5 on degenerate steps; the QP tests above compare
    the dense backend with exact references to 1e-9), and every row of every step holds."""
    x0 = grid(40, spacing=0.9, jitter=0.1, seed=1)
    rng = np.random.default_rng(2)
    ref = SafetyFilter("global", 2.5, FilterParams(solver="clarabel", discrete="off"), initial_x=x0)
    fast = SafetyFilter("global", 2.5, FilterParams(discrete="off"), initial_x=x0)
    x = x0.copy()
    dense_steps = 0
    for _ in range(15):
        u_des = 3.0 * (x - x.mean(axis=0)) + rng.normal(size=x.shape)
        a, b = ref.step(x, u_des), fast.step(x, u_des)
        assert a.result is not None and b.result is not None and a.result.found and b.result.found
        assert b.result.residual.min() >= -1e-9 * (1.0 + np.abs(b.result.residual).max())
        assert np.abs(a.u - b.u).max() <= 1e-4
        dense_steps += b.result.backend == "dense"
        x = x + 0.01 * a.u
    assert dense_steps >= 10


def smat(s: np.ndarray, m: int) -> np.ndarray:
    """The symmetric matrix of a scaled triangle (Clarabel's PSDTriangleConeT order), built here
    from the column-by-column order independently of the backend."""
    S = np.zeros((m, m))
    k = 0
    for c in range(m):
        for r in range(c + 1):
            S[r, c] = S[c, r] = s[k] if r == c else s[k] / math.sqrt(2.0)
            k += 1
    return S


def test_psd_lmi_at_its_apex_is_exact_and_off_it_falls_back_to_clarabel():
    """m = 3 eigenspace LMI (PSD triangle) of a crossing state with collision rows: where the
    optimum is the apex M(u) = 0 the dense answer satisfies the KKT conditions (Y = smat(y) ⪰ 0
    recovered by least squares, every row); elsewhere it is not certified and the dense strategy
    returns the Clarabel path's answer. Both occur over the pushes below."""
    x = grid(40, spacing=2.0, jitter=0.3, seed=0)
    R = 4.0
    sig = default_sigma(R)
    es = eigenspace_basis(x, R, sig, band=np.inf, k_max=3)
    C = eigenspace_coefficients(x, R, sig, es.V)
    cone = lmi_block(C, es.lambdas, FilterParams())
    assert cone.cone == "psd" and cone.size == 3
    pairs = pairs_within(x, 2.1)
    rows = collision_constraints(x, np.stack([pairs.i, pairs.j], axis=1), 2.0)
    G, b = rows.dense(), rows.b
    push = -np.einsum("jjk->k", C)
    push /= np.linalg.norm(push)
    rng = np.random.default_rng(9)
    seen = set()
    for scale in (0.05, 0.2, 1.0, 5.0, 20.0):
        u_des = (scale * push + 0.02 * rng.normal(size=push.size)).reshape(x.shape)
        prob = QPProblem(u_des, (rows,), cones=(cone,))
        assert dense.applies(prob)
        sol = dense.solve(prob)
        if sol.status == QPStatus.SOLVED:
            u = sol.u
            g = u - u_des.ravel() - G.T @ sol.duals
            y, *_ = np.linalg.lstsq(cone.F.T, g, rcond=None)
            assert np.abs(cone.F.T @ y - g).max() <= 1e-9
            assert np.linalg.eigvalsh(smat(y, 3))[0] >= -1e-9  # Y ⪰ 0
            assert np.linalg.eigvalsh(cone.matrix(u))[0] >= -1e-9  # M(u) ⪰ 0
            assert abs(float(y @ (cone.F @ u + cone.f))) <= 1e-9  # complementarity
            r = G @ u - b
            assert sol.duals.min() >= 0 and r.min() >= -1e-9 and np.abs(sol.duals * r).max() <= 1e-9
            close_to_tight_clarabel(prob, u)
            seen.add("apex" if np.abs(cone.matrix(u)).max() <= 1e-8 else "inactive")
        else:
            assert sol.solver_status == "DenseUncertified"
            assert np.array_equal(solve_problem(prob, "auto").u, solve_problem(prob, "clarabel").u)
            seen.add("clarabel")
    assert "apex" in seen and "clarabel" in seen


def test_active_set_backend_takes_the_soc_cone_and_equals_the_dense_one():
    """The active-set backend with an SOC(3) eigenspace cone (cone_qp over the sparse active
    set) and the dense backend (DAQP) are two rows solvers of one method: same u, and both
    satisfy the cone's KKT conditions."""
    for seed in range(8):
        G, b, F, f, u_des = cone_instance(np.random.default_rng(200 + seed), push=[0.5, 3.0, 30.0, -1.0][seed % 4])
        prob = QPProblem(u_des, (block(G, b),), cones=(soc_block(F, f),))
        assert get("active_set") is not None and dense.applies(prob)
        a, d = get("active_set")(prob), dense.solve(prob)
        assert a.status == d.status == QPStatus.SOLVED and a.solver_status == "ActiveSetSolved"
        assert np.abs(a.u - d.u).max() <= 1e-9
        cone_kkt(G, b, F, f, u_des, a.u, a.duals, 1e-9)


def test_active_set_filter_takes_the_candidate_path_with_the_eigenspace_cone():
    """filter.solver=active_set on crossing states (the eigenspace LMI as SOC): the candidate-pair
    path answers steps with the cone (no Clarabel), and u matches the Clarabel filter within
    Clarabel's accuracy on every step."""
    x = grid(40, spacing=2.0, jitter=0.1, seed=0)
    rng = np.random.default_rng(3)
    ref = SafetyFilter("global", 4.0, FilterParams(), initial_x=x)
    fast = SafetyFilter("global", 4.0, FilterParams(solver="active_set"), initial_x=x)
    by_active_set = 0
    for _ in range(12):
        u_des = 1.0 * (x - x.mean(axis=0)) + 0.3 * rng.normal(size=x.shape)
        a, b = ref.step(x, u_des), fast.step(x, u_des)
        assert a.result is not None and b.result is not None and b.result.found
        assert np.abs(a.u - b.u).max() <= 1e-4
        by_active_set += b.result.cone_dim > 0 and b.result.solver_status == "ActiveSetSolved"
        x = x + 0.01 * a.u
    assert by_active_set >= 2


def test_auto_strategy_runs_are_deterministic():
    """Same inputs, same numbers: two runs of the dense strategy agree bit for bit."""
    from conncbf import make_task, simulate

    x0 = grid(12, spacing=1.0, jitter=0.05, seed=2)
    runs = [
        simulate(x0, make_task("disgregative", R=2.5), SafetyFilter("global", 2.5, FilterParams()), dt=0.01, T=0.3)
        for _ in range(2)
    ]
    assert np.array_equal(runs[0].u, runs[1].u) and np.array_equal(runs[0].x, runs[1].x)
