"""Each fast path against the reference path it replaces (issue 12): same numbers, every entry.

The kernels that keep the floating-point order are checked bit for bit (``array_equal``); the DAQP
backend, a different algorithm, against the exact active-set backend and an exact KKT check to
1e-9 on every row.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial import cKDTree

from conncbf import FilterParams, SafetyFilter, make_task, simulate
from conncbf.core import sim as sim_mod
from conncbf.core.cbf import Constraints
from conncbf.core.graph import (
    default_sigma,
    eigh_lowest,
    gradient_from_pairs,
    pair_differences,
    pairs_within,
)
from conncbf.core.layouts import circle
from conncbf.core.qp import QPProblem, QPStatus, daqp_backend, get, solve_problem
from conncbf.core.tasks.coverage import (
    Coverage,
    Density,
    GaussianBump,
    grid_voronoi_integrals,
    voronoi_integrals,
    voronoi_integrals_reference,
)


def random_laplacian(rng: np.random.Generator, N: int) -> np.ndarray:
    A = np.triu(rng.uniform(0, 1, (N, N)) * (rng.uniform(0, 1, (N, N)) < 0.5), 1)
    A = A + A.T
    return np.diag(A.sum(axis=1)) - A


@pytest.mark.parametrize("N", [2, 3, 4, 9, 40, 61])
def test_eigh_lowest_is_scipy_eigh_bit_for_bit(N):
    rng = np.random.default_rng(N)
    for _ in range(5):
        L = random_laplacian(rng, N)
        for k in range(min(4, N - 1) + 1):
            w0, v0 = scipy.linalg.eigh(L, subset_by_index=[0, k], driver="evr")
            w1, v1 = eigh_lowest(L, k)
            assert np.array_equal(w0, w1) and np.array_equal(v0, v1)


def test_eigh_lowest_rejects_nonfinite_like_eigh():
    L = np.eye(3)
    L[0, 1] = np.nan
    with pytest.raises(ValueError):
        eigh_lowest(L, 1)


def gradient_reference(x, p, V, R, sigma):
    """The per-(eigenvector, coordinate) loop of bincounts the fused kernel replaces."""
    s = R * R - p.d2
    dv = np.stack([np.take(V[:, k], p.i) - np.take(V[:, k], p.j) for k in range(V.shape[1])])
    c = (-(4.0 / sigma) * s * np.exp(s * s / sigma)) * dv * dv
    diff = pair_differences(x, p.i, p.j)
    N, n = x.shape
    K = V.shape[1]
    grad = np.empty((K, n, N))
    for k in range(K):
        for a in range(n):
            w = c[k] * diff[a]
            grad[k, a] = np.bincount(p.i, weights=w, minlength=N) - np.bincount(p.j, weights=w, minlength=N)
    return grad.transpose(0, 2, 1)


@pytest.mark.parametrize(("N", "n", "K"), [(4, 2, 1), (4, 2, 3), (40, 2, 4), (12, 3, 2), (200, 2, 3)])
def test_fused_gradient_equals_per_coordinate_bincounts(N, n, K):
    rng = np.random.default_rng(N * 10 + K)
    R = 2.5
    x = rng.uniform(0, np.sqrt(N), (N, n))
    p = pairs_within(x, R, sort=False)
    V = rng.normal(size=(N, K))
    sig = default_sigma(R)
    ref = gradient_reference(x, p, V, R, sig)
    assert np.array_equal(gradient_from_pairs(x, p, V, R, sig), ref)
    assert np.array_equal(gradient_from_pairs(x, p, V[:, 0], R, sig), ref[0])


@pytest.mark.parametrize("n", [1, 2, 3])
def test_dense_min_distance_equals_kd_tree(n):
    rng = np.random.default_rng(n)
    for N in (2, 3, 4, 17, 40, 60):
        for scale in (1e-3, 1.0, 1e4):
            x = rng.normal(scale=scale, size=(N, n))
            d, _ = cKDTree(x).query(x, k=2)
            assert sim_mod._min_distance(x) == float(d[:, 1].min())


def coverage_cases():
    rng = np.random.default_rng(7)
    dens = Density(0.5, [GaussianBump((2.0, 2.0), 1.0, 2.0)])
    for cov in (Coverage(), Coverage(domain=(-1.0, 3.0, 0.0, 7.0), resolution=37, density=dens)):
        for t in range(60):
            N = int(rng.integers(1, 33))
            # half of the states on a half-grid: many exact ties between robots
            x = rng.uniform(-2, 12, (N, 2)) if t % 2 else np.round(rng.uniform(0, 10, (N, 2)) * 2) / 2
            yield cov, x


def test_grid_voronoi_integrals_equal_the_reference_bit_for_bit():
    n = 0
    for cov, x in coverage_cases():
        a = voronoi_integrals_reference(x, cov.raster)
        b = grid_voronoi_integrals(x, cov.raster)
        for f in ("mass", "centroid", "cost"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), (f, x)
        n += 1
    assert n == 120


def test_voronoi_integrals_dispatch():
    cov = Coverage()
    x = np.random.default_rng(3).uniform(0, 10, (40, 2))  # above DENSE_MAX_N: the kd-tree reference
    a, b = voronoi_integrals(x, cov.raster), voronoi_integrals_reference(x, cov.raster)
    assert np.array_equal(a.cost, b.cost) and np.array_equal(a.centroid, b.centroid)
    # H stays the definition: Σ_i Σ_{q ∈ V_i} w(q) ‖q − x_i‖², recomputed here by brute force
    x = np.array([[1.0, 1.0], [2.0, 1.5], [1.5, 3.0], [3.0, 3.0]])
    q, w = cov.raster.points, cov.raster.weights
    d2 = ((q[:, None, :] - x[None]) ** 2).sum(-1)
    H = float(np.sum(w * d2.min(axis=1)))
    assert cov.locational_cost(x) == pytest.approx(H, rel=1e-13)


def test_columns_equal_step_records_and_listener_sees_them():
    x0 = circle(4, 2.7)
    recs: list = []
    flt = SafetyFilter("global", 4.0, FilterParams(eps=0.1, d_min=1.0), initial_x=x0)
    task = make_task("disgregative", 4.0)
    r = simulate(x0, task, flt, dt=0.01, T=0.3, on_step=lambda k, rec: recs.append((k, rec)))
    r2 = simulate(x0, task, flt, dt=0.01, T=0.3)
    assert [k for k, _ in recs] == list(range(r.n_steps))
    for name in ("x", "u", "u_des", "lambda2", "h", "min_distance", "slack", "n_constraints", "qp_status"):
        assert np.array_equal(getattr(r, name), getattr(r2, name))
    for k, rec in recs:
        assert np.array_equal(rec.x, r.x[k]) and np.array_equal(rec.u, r.u[k]) and np.array_equal(rec.u_des, r.u_des[k])
        assert np.array_equal(rec.edge_kept, r.edge_kept[k]) and rec.edges_kept == int(r.edge_kept[k].sum())
        assert rec.t == r.t[k] and rec.lambda2 == r.lambda2[k] and rec.min_distance == r.min_distance[k]
        assert rec.qp_status == r.qp_status[k] and isinstance(rec.qp_status, str)
        assert isinstance(rec.n_constraints, int) and isinstance(rec.degenerate, bool)
    # and against the reference per-step record builder
    flt.reset(x0, dt=0.01)  # as simulate does (the sampled-data check needs dt)
    E = r.initial_edges
    step = flt.step(r.x[0], r.u_des[0])
    ref = sim_mod._record(0, r.x[0], r.u_des[0], step, task, E, flt.R, 0.01)
    got = recs[0][1].scalars()
    for name, v in ref.scalars().items():
        if name == "qp_solve_s":  # wall clock
            continue
        assert type(got[name]) is type(v) and (got[name] == v or (np.isnan(v) and np.isnan(got[name]))), name


# ---------------------------------------------------------------------------------------- DAQP


def block(G: np.ndarray, b: np.ndarray, kind: str = "collision") -> Constraints:
    r, c = np.nonzero(G)
    return Constraints(kind, r, c, G[r, c], b, b.copy(), G.shape[1])


def kkt_residual(G, b, u_des, u, lam) -> float:
    r = G @ u - b
    return max(
        float(np.abs(u - u_des.ravel() - G.T @ lam).max()),
        float(max(0.0, -r.min())),
        float(max(0.0, -lam.min())),
        float(np.abs(lam * r).max()),
    )


@pytest.mark.parametrize("N", [6, 150])  # primal form; dual form (N·n > PRIMAL_MAX_VARS)
@pytest.mark.parametrize("seed", range(8))
def test_daqp_equals_active_set_and_satisfies_kkt(seed, N):
    rng = np.random.default_rng(seed)
    n, m = 2, 10 + seed
    u0 = rng.normal(size=N * n)
    G = rng.normal(size=(m, N * n))
    b = G @ u0 - rng.uniform(0, 1, size=m)
    u_des = rng.normal(scale=3.0, size=(N, n))
    prob = QPProblem(u_des, (block(G[:3], b[:3], "connectivity"), block(G[3:], b[3:])), tol=1e-12)
    d = get("daqp")(prob)
    a = get("active_set")(prob)
    assert d.status == QPStatus.SOLVED
    if a.status != QPStatus.SOLVED:  # the active-set backend did not certify: exact KKT decides
        a = get("clarabel")(QPProblem(u_des, prob.blocks, tol=1e-12))
    assert np.abs(d.u - a.u).max() <= 1e-9  # every coordinate
    assert kkt_residual(G, b, u_des, d.u, d.duals) <= 1e-9
    assert d.residual is not None and np.abs(d.residual - (G @ d.u - b)).max() <= 1e-12  # every row
    res = daqp_backend.solve_problem(prob)
    assert res.found and np.array_equal(res.u.ravel(), d.u)
    assert daqp_backend._identity(N * n).tolist() == np.eye(N * n).tolist()  # DAQP only reads H


@pytest.mark.parametrize("N", [2, 120])
def test_daqp_strategy_falls_back_to_clarabel_and_relaxes(N):
    u_des = np.zeros((N, 2))
    u_des[0, 0] = 1.0
    # u_0x ≥ 1 (connectivity) and u_0x ≤ −1 (collision): infeasible, the relax policy softens row 0
    e0 = np.zeros((1, 2 * N))
    e0[0, 0] = 1.0
    conn = block(e0, np.array([1.0]), "connectivity")
    col = block(-e0, np.array([1.0]))
    prob = QPProblem(u_des, (conn, col))
    assert get("daqp")(prob).status == QPStatus.INFEASIBLE
    res = daqp_backend.solve_problem(prob)
    ref = solve_problem(prob, "clarabel")
    assert res.status == ref.status == QPStatus.RELAXED and np.array_equal(res.u, ref.u)
    assert not daqp_backend.solve_problem(prob, fallback=False).found
    # a speed limit is Clarabel's (second-order cones)
    lim = QPProblem(u_des, (col,), u_max=0.5)
    assert not daqp_backend.applies(lim)
    assert np.array_equal(daqp_backend.solve_problem(lim).u, solve_problem(lim, "clarabel").u)


def test_daqp_is_a_valid_filter_solver():
    assert FilterParams(solver="daqp").solver == "daqp"


@pytest.mark.parametrize(("N", "n"), [(2, 2), (4, 2), (9, 2), (40, 2), (60, 2), (7, 3)])
def test_small_low_spectrum_equals_the_general_path(N, n):
    from conncbf.core import graph

    rng = np.random.default_rng(N + n)
    R = 2.5
    for _ in range(6):
        x = rng.uniform(0, 0.6 * np.sqrt(N), (N, n))
        for band, k_max in ((0.0, 4), (0.05, 4), (10.0, 3), (10.0, 1)):
            sig = default_sigma(R)
            fast = graph._low_spectrum_small(x, R, sig, band, k_max)
            # the general path, written out
            p = pairs_within(x, R, sort=False)
            w = graph.pair_weights(p.d2, R, sig)
            vals, vecs = graph._eigs(p, w, "dense", k_max + 1, x)
            lam2 = max(float(vals[1]), 0.0)
            ks = [k for k in range(1, min(len(vals), k_max + 1)) if k == 1 or vals[k] - lam2 <= band]
            assert np.array_equal(fast.lambdas, np.maximum(vals[ks], 0.0))
            assert np.array_equal(fast.grads, gradient_from_pairs(x, p, vecs[:, ks], R, sig))
            nxt = float(vals[2]) if len(vals) > 2 else np.inf
            assert fast.degenerate == bool(nxt - lam2 <= graph.DEGENERATE_RTOL * max(lam2, 1.0))


def test_listener_arrays_are_read_only_and_results_intact():
    x0 = circle(4, 2.7)
    flt = SafetyFilter("global", 4.0, FilterParams(eps=0.1, d_min=1.0), initial_x=x0)
    seen: list = []

    def listener(k, rec):
        with pytest.raises(ValueError):
            rec.x[0, 0] = 1e9
        seen.append(rec.x)

    r = simulate(x0, make_task("disgregative", 4.0), flt, dt=0.01, T=0.05, on_step=listener)
    assert np.array_equal(r.x[0], x0) and len(seen) == r.n_steps
    assert all(np.array_equal(s, r.x[k]) for k, s in enumerate(seen))


def test_dense_rows_sum_duplicates_like_the_sparse_matrix():
    rows, cols = np.array([0, 0, 1, 1, 1]), np.array([2, 2, 0, 3, 0])
    vals = np.array([1.0, 2.5, -1.0, 4.0, 0.25])
    blk = Constraints("collision", rows, cols, vals, np.zeros(2), np.zeros(2), 4)
    prob = QPProblem(np.zeros((2, 2)), (blk,))
    assert np.array_equal(daqp_backend.dense_rows(prob), blk.dense())


def test_daqp_strategy_leaves_large_many_row_problems_to_clarabel():
    rng = np.random.default_rng(5)
    N, m = 120, daqp_backend.DUAL_MAX_ROWS + 1
    u0 = rng.normal(size=2 * N)
    G = rng.normal(size=(m, 2 * N))
    prob = QPProblem(rng.normal(size=(N, 2)), (block(G, G @ u0 - 0.5),))
    assert not daqp_backend.applies(prob)
    assert np.array_equal(daqp_backend.solve_problem(prob).u, solve_problem(prob, "clarabel").u)


# ------------------------------------------------------------------- lean small-N filter step


def _lean_and_reference(kind, R, params, x0, dt=0.01):
    """Two filters on the same setup: the lean path (with a counter of the steps it hands to the
    reference) and the reference path itself (``fast=False``)."""
    fast = SafetyFilter(kind, R, params, initial_x=x0)
    ref = SafetyFilter(kind, R, params, initial_x=x0, fast=False)
    assert ref._small is None
    handed = [0]
    inner = fast.reference_step

    def counted(x, u):
        handed[0] += 1
        return inner(x, u)

    fast.reference_step = counted
    for f in (fast, ref):
        f.reset(x0, dt=dt)
    return fast, ref, handed


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")


def assert_same_step(s1, s2, f1, f2):
    """Every figure of two FilterSteps, their QP results and the filters' warm starts, bit for bit."""
    assert _same(s1.u, s2.u)
    for name in ("lambda2", "h", "degenerate", "n_collision_rows", "discrete_retries", "eig_dim", "collision_binding"):
        assert getattr(s1, name) == getattr(s2, name), name
    assert _same(s1.discrete_margin, s2.discrete_margin)
    r1, r2 = s1.result, s2.result
    for name in ("status", "found", "solver_status", "iterations", "n_constraints", "slack", "message", "spans",
                 "cone_dim", "cone_active", "n_active"):
        assert getattr(r1, name) == getattr(r2, name), name
    for name in ("u", "duals", "residual"):
        assert _same(getattr(r1, name), getattr(r2, name)), name
    assert _same(r1.cone_min_eig, r2.cone_min_eig)
    assert r1.active.keys() == r2.active.keys() and all(_same(r1.active[k], r2.active[k]) for k in r1.active)
    for name in ("pairs", "local", "fixed"):
        assert _same(getattr(f1.warm, name), getattr(f2.warm, name)), name
    assert (f1.warm.speed, f1.warm.ready) == (f2.warm.speed, f2.warm.ready)
    assert (f1.backoff.skip, f1.backoff.next_skip) == (f2.backoff.skip, f2.backoff.next_skip)


#: the paper runs the lean path takes (global kind, N ≤ 16): (steps it must run itself, at least)
LEAN_RUNS = {"disgregative_4": 2001, "coverage_global": 2001, "coverage_global_l2only": 2001, "consensus_global": 0}


@pytest.mark.parametrize("name", sorted(LEAN_RUNS))
def test_lean_step_equals_the_reference_over_whole_paper_runs(name):
    """Whole paper runs, lean path against the reference path: every per-step column bit for bit
    (consensus_global: collision rows bind on every step, so the reference runs them all)."""
    from conncbf.pipeline.config import build, compose_many

    (cfg,) = compose_many([[f"paper={name}"]])
    spec = build(cfg)
    fast, ref, handed = _lean_and_reference(spec.controller, spec.R, spec.params, spec.x0)
    a = simulate(spec.x0, spec.task, fast, spec.dt, spec.T)
    b = simulate(spec.x0, spec.task, ref, spec.dt, spec.T)
    assert a.n_steps == b.n_steps == 2001
    for f in dataclasses.fields(a):
        if f.name in ("qp_solve_s", "wall_s", "params"):
            continue
        assert _same(getattr(a, f.name), getattr(b, f.name)) if isinstance(getattr(a, f.name), np.ndarray) \
            else getattr(a, f.name) == getattr(b, f.name), f.name
    assert a.n_steps - handed[0] >= LEAN_RUNS[name]
    if name == "coverage_global":  # both branches: the eigenspace cone and the closed form
        assert (a.eig_dim == 2).sum() > 1000 and (a.qp_status == "closed_form").sum() > 100
    if name == "disgregative_4":  # the sampled-data check retries on most steps
        assert (a.discrete_retries > 0).sum() > 1000


def _states(rng, N, kind):
    """Random states of the cases the lean path must get right or hand over."""
    if kind == "random":  # a jittered grid of spacing 1.1
        c = int(np.ceil(np.sqrt(N)))
        g = 1.1 * np.array([(k % c, k // c) for k in range(N)], dtype=float)
        return g + rng.uniform(-0.2, 0.2, (N, 2))
    if kind == "polygon":  # regular polygon: λ2 = λ3 exactly in exact arithmetic (crossing)
        a = 2 * np.pi * np.arange(N) / N + rng.uniform(0, 1)
        return 1.2 * np.c_[np.cos(a), np.sin(a)] * rng.uniform(0.8, 1.2) + rng.normal(scale=1e-9, size=(N, 2))
    if kind == "close":  # two robots just outside d_min: collision rows bind
        x = _states(rng, N, "random")
        x[1] = x[0] + 0.52 * np.array([1.0, 0.0])
        return x
    if kind == "stretched":  # λ2 near ε: the connectivity row binds and the check retries
        return np.c_[np.linspace(0, 2.2 * (N - 1), N), rng.normal(scale=0.05, size=N)]
    raise AssertionError(kind)


@pytest.mark.parametrize(
    "params",
    [
        FilterParams(d_min=0.5),
        FilterParams(d_min=0.5, crossing="rows"),
        FilterParams(d_min=0.5, crossing="none"),
        FilterParams(d_min=0.0, alpha="cubic", gain=3.0),
        FilterParams(d_min=0.5, discrete="off", eig_band=0.3, eig_max=2),
        FilterParams(d_min=0.5, gain=20.0),  # k·dt = 0.2: large discrete deficits, several retries
    ],
    ids=["lmi", "rows", "none", "cubic-nocollision", "off-band", "high-gain"],
)
def test_lean_step_equals_the_reference_on_random_states(params):
    """Random states and inputs, stepped in lockstep: both filters carry their warm starts from
    state to state, so every branch (closed form, eigenspace cone, hand-over to the reference
    with collision rows, cold and warm starts, retries) is met and compared field by field."""
    rng = np.random.default_rng(12)
    ran: dict[str, int] = {}
    for N in (2, 3, 4, 5, 9, 16):
        R = 2.5
        for kind in ("random", "polygon", "close", "stretched"):
            x0 = _states(rng, N, kind)
            fast, ref, handed = _lean_and_reference("global", R, params, x0)
            for t in range(6):
                x = x0 + rng.normal(scale=0.02 * t, size=x0.shape)
                u_des = rng.normal(scale=[0.1, 0.3, 1.0][t % 3], size=x.shape)
                before = handed[0]
                s1, s2 = fast.step(x, u_des), ref.step(x, u_des)
                assert_same_step(s1, s2, fast, ref)
                path = "reference" if handed[0] > before else ("cone" if s1.eig_dim > 1 else "row")
                ran[path] = ran.get(path, 0) + 1
                ran["retry"] = ran.get("retry", 0) + int(s1.discrete_retries > 0 and path != "reference")
    assert ran.get("row", 0) >= 20 and ran.get("reference", 0) >= (10 if params.d_min > 0 else 1), ran
    if params.crossing == "lmi":
        assert ran.get("cone", 0) >= 5, ran
    if params.discrete == "verify" and params.d_min > 0:
        assert ran["retry"] >= 3, ran


def test_lean_step_leaves_other_filters_to_the_reference():
    x0 = circle(4, 1.0)
    for kind, params in (("local", FilterParams()), ("none", FilterParams()), ("off", FilterParams()),
                         ("global", FilterParams(solver="active_set")), ("global", FilterParams(u_max=1.0))):
        assert SafetyFilter(kind, 2.5, params, initial_x=x0)._small is None, (kind, params)
    fast, ref, handed = _lean_and_reference("global", 2.5, FilterParams(), x0)
    for x in (x0.astype(np.float32), np.vstack([x0 + 3 * k for k in range(5)])):  # not float64 / N = 20
        fast.reset(np.asarray(x, dtype=float), dt=0.01)
        ref.reset(np.asarray(x, dtype=float), dt=0.01)
        before = handed[0]
        u = np.ones(np.shape(x))
        assert_same_step(fast.step(x, u), ref.step(x, u), fast, ref)
        assert handed[0] == before + 1
    bad = x0.copy()
    bad[0, 0] = np.nan
    with pytest.raises(Exception) as e1:
        ref.step(bad, np.ones_like(bad))
    with pytest.raises(type(e1.value)):
        fast.step(bad, np.ones_like(bad))


def test_lean_cone_step_with_scipy_matrices_is_the_same(monkeypatch):
    """The Clarabel problem handed over without scipy's constructor equals the one with it."""
    from conncbf.core.control import small_n

    x0 = _states(np.random.default_rng(3), 4, "polygon")
    outs = []
    for duck in (True, False):
        monkeypatch.setattr(small_n, "_DUCK_CSC", [duck])
        fast, ref, handed = _lean_and_reference("global", 2.5, FilterParams(), x0)
        s = fast.step(x0, np.ones_like(x0))
        assert handed[0] == 0 and s.eig_dim == 2
        assert_same_step(s, ref.step(x0, np.ones_like(x0)), fast, ref)
        outs.append(s.u)
    assert np.array_equal(*outs)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_dense_recording_equals_the_reference_distances(n):
    """The recorder's difference-matrix path: min distance and kept edges as _min_distance and
    the einsum of the reference record, bit for bit (scales 1e-3..1e4, ties on a half grid)."""
    from types import SimpleNamespace

    rng = np.random.default_rng(40 + n)
    step = SimpleNamespace(u=None, result=None, lambda2=0.0, h=0.0, degenerate=False)
    for N in (2, 3, 4, 17, 60):
        for scale in (1e-3, 1.0, 1e4):
            x = rng.normal(scale=scale, size=(N, n))
            if scale == 1.0:
                x = np.round(x * 2) / 2
            R = float(np.median(np.abs(x))) + 1e-12
            E = np.stack(np.triu_indices(N, 1), axis=1)[:: max(1, N // 3)]
            cols = sim_mod._Columns(1, N, n, E.shape[0])
            assert cols.dense
            step.u = np.zeros((N, n))
            cols.put(0, x, np.zeros((N, n)), step, make_task("disgregative", 1.0), E, R, 0.01)
            assert cols.scalars["min_distance"][0] == sim_mod._min_distance(x)
            d = x[E[:, 0]] - x[E[:, 1]]
            assert np.array_equal(cols.edge_kept[0], np.einsum("pk,pk->p", d, d) <= (R + sim_mod.EDGE_TOL) ** 2)


@pytest.mark.parametrize("m", [2, 3, 4])
def test_lean_min_eig_equals_cone_block_min_eig(m):
    from conncbf.core.control import small_n
    from conncbf.core.qp import ConeBlock

    rng = np.random.default_rng(m)
    for _ in range(200):
        Nn = int(rng.integers(2, 33))
        C = rng.normal(size=(m, m, Nn))
        C = C + C.transpose(1, 0, 2)
        blk = ConeBlock("connectivity", np.zeros((1, Nn)), np.zeros(1), "psd", m, np.zeros(1), C, rng.normal(size=m))
        u = rng.normal(scale=10.0 ** rng.integers(-3, 4), size=Nn)
        assert small_n._min_eig(blk, u) == blk.min_eig(u)


# ------------------------------------------- reference path: one geometry and one eigh per state


def _geometry_states(rng, N, n=2):
    """States for the shared-geometry tests: jittered grids, regular polygons (λ2 = λ3 up to
    round-off: a crossing), a team split in two (λ2 ≈ 0, LAPACK may return it slightly negative)."""
    out = []
    if n == 2:
        out += [_states(rng, N, "random"), _states(rng, N, "polygon"), _states(rng, N, "stretched")]
        a = 2 * np.pi * np.arange(N) / N
        out.append(1.5 * np.c_[np.cos(a), np.sin(a)])  # exact polygon, no jitter
    x = rng.uniform(0, 0.6 * np.sqrt(N), (N, n))
    split = x.copy()
    split[: N // 2] += 50.0  # two components: λ2 = 0
    return [*out, x, split]


@pytest.mark.parametrize(("N", "n"), [(2, 2), (3, 2), (5, 2), (12, 2), (40, 2), (60, 2), (9, 3)])
def test_dense_geometry_equals_the_independent_functions(N, n):
    """DenseGeometry and what is derived from it (pair searches at any radius, weights, λ2 of
    ``fiedler``, the eigenvalue rows and the eigenspace from one eigendecomposition) against the
    public functions that recompute everything from x, bit for bit."""
    from conncbf.core import graph
    from conncbf.core.eigenspace import eigenspace_basis, eigenspace_from_eigs

    rng = np.random.default_rng(100 + N + n)
    R = 2.5
    sig = default_sigma(R)
    crossings = 0
    for x in _geometry_states(rng, N, n):
        geo = graph.DenseGeometry(x)
        assert graph.DenseGeometry.applies(x)
        for r in (0.0, 0.5, 1.1, 1.7, R, 100.0):
            a, b = geo.pairs(r), pairs_within(x, r, sort=True)
            assert all(_same(getattr(a, k), getattr(b, k)) for k in ("i", "j", "d2")) and a.n_robots == b.n_robots
        lap = geo.laplacian(R, sig)
        assert geo.laplacian(R, sig) is lap and geo.laplacian(R + 0.5, sig) is not lap
        lap = geo.laplacian(R, sig)
        p = pairs_within(x, R, sort=False)
        assert all(_same(getattr(lap.pairs, k), getattr(p, k)) for k in ("i", "j", "d2"))
        assert _same(lap.w, graph.pair_weights(p.d2, R, sig))
        s1, s2 = graph.fiedler_of(lap), graph.fiedler(x, R, sig)
        assert (s1.lambda2, s1.lambda3, s1.degenerate) == (s2.lambda2, s2.lambda3, s2.degenerate)
        assert _same(s1.v2, s2.v2)
        for band, k_max in ((0.0, 4), (0.05, 4), (1e-6, 4), (10.0, 3), (10.0, 1)):
            low, vals, vecs = graph.low_spectrum_eigs(lap, band, k_max)
            ref = graph.low_spectrum_gradients(x, R, sig, band, k_max)
            assert _same(low.lambdas, ref.lambdas) and _same(low.grads, ref.grads) and low.degenerate == ref.degenerate
            es, es_ref = eigenspace_from_eigs(vals, vecs, band, k_max), eigenspace_basis(x, R, sig, band, k_max)
            assert _same(es.lambdas, es_ref.lambdas) and _same(es.V, es_ref.V) and es.next_gap == es_ref.next_gap
            crossings += int(es.lambdas.size > 1 and band <= 1e-6)
    if N >= 5 and n == 2:
        assert crossings >= 1  # the polygon's λ2 = λ3 is within 1e-6


def _same_blocks(c1, c2):
    assert len(c1) == len(c2)
    for a, b in zip(c1, c2):
        for f in dataclasses.fields(a):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            assert _same(va, vb) if isinstance(va, np.ndarray) else va == vb, f.name


@pytest.mark.parametrize("crossing", ["lmi", "rows", "none"])
def test_reference_connectivity_with_one_eigh_equals_recomputing(crossing):
    """``_connectivity`` from the state's geometry (one eigendecomposition for the eigenvalue rows
    and the eigenspace cone) against the same method recomputing everything per call."""
    from conncbf.core.graph import DenseGeometry

    rng = np.random.default_rng(7)
    cones = 0
    for N in (5, 12, 40):
        for x in _geometry_states(rng, N):
            for band in (0.05, 0.5):
                p = FilterParams(d_min=0.5, crossing=crossing, eig_band=band)
                flt = SafetyFilter("global", 2.5, p, fast=False)
                a = flt._connectivity(x, DenseGeometry(x))
                b = flt._connectivity(x, None)
                assert a[:2] == b[:2]
                _same_blocks(a[2], b[2])
                _same_blocks(a[3], b[3])
                cones += len(a[3])
    assert cones >= (5 if crossing == "lmi" else 0)


def _no_geometry(monkeypatch):
    """The reference path without any shared geometry (every function recomputes from x)."""
    from conncbf.core.control import safety_filter as sf

    monkeypatch.setattr(sf.DenseGeometry, "applies", staticmethod(lambda x: False))


def test_reference_run_with_next_state_geometry_equals_recomputing(monkeypatch):
    """The N = 40 paper run on the reference path (lmi cones from step ≈ 927, retries, collisions):
    with the geometry shared within the step and carried from the sampled-data check to the next
    step, against the same run recomputing it in every call; every column bit for bit, and the
    carried geometry is met on every step."""
    from conncbf.pipeline.config import build, compose_many

    (cfg,) = compose_many([["paper=disgregative_40"]])
    spec = build(cfg)
    T = spec.T
    flt = SafetyFilter(spec.controller, spec.R, spec.params, initial_x=spec.x0)
    hits = [0]

    def count(k, rec):  # the next state, as simulate computes it, among the kept geometries
        hits[0] += int((rec.x + spec.dt * rec.u).tobytes() in flt._next_geo)

    a = simulate(spec.x0, spec.task, flt, spec.dt, T, on_step=count)
    with monkeypatch.context() as m:
        _no_geometry(m)
        b = simulate(spec.x0, spec.task, SafetyFilter(spec.controller, spec.R, spec.params, initial_x=spec.x0), spec.dt, T)
    assert a.n_steps == b.n_steps == 2001 and hits[0] >= a.n_steps - 1
    assert (a.eig_dim > 1).any() and (a.discrete_retries > 0).any() and (a.n_collision_rows > 0).any()
    for f in dataclasses.fields(a):
        if f.name in ("qp_solve_s", "wall_s", "params"):
            continue
        va, vb = getattr(a, f.name), getattr(b, f.name)
        assert _same(va, vb) if isinstance(va, np.ndarray) else va == vb, f.name


@pytest.mark.parametrize("kind", ["global", "local", "none"])
def test_reference_steps_with_shared_geometry_equal_recomputing_on_random_states(kind, monkeypatch):
    """Random states stepped by hand on the reference path, some exactly at the last checked
    next state (the carried geometry is used) and some not (it must not be): every figure of
    each step equal to the path that recomputes everything."""
    def run(rng):
        out = []
        for N in (5, 24, 40):
            for sk in ("random", "polygon", "close", "stretched"):
                x0 = _states(rng, N, sk)
                flt = SafetyFilter(kind, 2.5, FilterParams(d_min=0.5, gain=5.0), initial_x=x0, fast=False)
                flt.reset(x0, dt=0.05)
                x = x0
                for t in range(5):
                    u_des = rng.normal(scale=[0.1, 0.3, 1.0][t % 3], size=x.shape)
                    s = flt.step(x, u_des)
                    out.append((s, dataclasses.replace(flt.warm), len(flt._next_geo)))
                    x = x + 0.05 * s.u if t % 2 == 0 else x + rng.normal(scale=1e-3, size=x.shape)
        return out

    a = run(np.random.default_rng(3))
    with monkeypatch.context() as m:
        _no_geometry(m)
        b = run(np.random.default_rng(3))
    assert len(a) == len(b)
    for (s1, w1, n1), (s2, w2, n2) in zip(a, b):
        assert n1 >= 1 and n2 == 0
        assert _same(s1.u, s2.u) and _same(s1.discrete_margin, s2.discrete_margin)
        for name in ("lambda2", "h", "degenerate", "n_collision_rows", "discrete_retries", "eig_dim", "collision_binding"):
            assert getattr(s1, name) == getattr(s2, name), name
        r1, r2 = s1.result, s2.result
        for name in ("status", "iterations", "n_constraints", "spans", "cone_dim"):
            assert getattr(r1, name) == getattr(r2, name), name
        assert _same(r1.duals, r2.duals) and _same(r1.residual, r2.residual)
        assert _same(w1.pairs, w2.pairs) and _same(w1.local, w2.local) and w1.speed == w2.speed


@pytest.mark.parametrize("n", [2, 3])
def test_candidate_rows_from_the_geometry_equal_collision_pair_rows(n):
    """The collision candidates and their implicit rows from the state's geometry against
    ``pairs_within`` + ``collision_pair_rows`` recomputed from x (with and without tightening)."""
    from conncbf.core.cbf import collision_pair_rows
    from conncbf.core.control.rows import RowGenerator, safe_radius
    from conncbf.core.graph import DenseGeometry

    rng = np.random.default_rng(40 + n)
    seen = 0
    for N in (2, 7, 40):
        for alpha, gain in (("linear", 1.0), ("cubic", 3.0)):
            p = FilterParams(d_min=0.5, alpha=alpha, gain=gain)
            x = rng.uniform(0, 0.5 * np.sqrt(N), (N, n))
            gen = RowGenerator(x, p, geometry=DenseGeometry(x))
            ref = RowGenerator(x, p)
            for U in (0.0, 0.05, 0.3, 2.0):
                cand, rows = gen.candidate_rows(U)
                pr = pairs_within(x, safe_radius(U, p.d_min, p.alpha, p.k_collision))
                assert _same(cand, np.stack([pr.i, pr.j], axis=1)) and _same(cand, ref.candidates(U))
                if rows is None:
                    assert cand.size == 0
                    continue
                seen += 1
                for mu in ({}, {tuple(int(v) for v in cand[0]): 0.25}):
                    gen.pair_mu, ref.pair_mu = dict(mu), dict(mu)
                    rows = gen.candidate_rows(U)[1]
                    want = ref.pair_rows(cand) if mu else collision_pair_rows(x, cand, p.d_min, p.alpha, p.k_collision)
                    for f in dataclasses.fields(want):
                        assert _same(getattr(rows, f.name), getattr(want, f.name)) if f.name != "kind" \
                            else rows.kind == want.kind, f.name
                    u = rng.normal(size=(N, n))
                    assert _same(gen.violated_pairs(u, U), ref.violated_pairs(u, U))
                gen.pair_mu, ref.pair_mu = {}, {}
    assert seen >= 8


def _random_rows(rng: np.random.Generator, N: int, n: int, n_pairs: int):
    """A global connectivity row (dense gradient, one explicit zero) and ``n_pairs`` collision
    rows ``2(x_i − x_j)·(u_i − u_j) ≥ b`` over random robot pairs, stacked as the filter stacks them."""
    from conncbf.core.qp.problem import stack

    nu = N * n
    g = rng.normal(size=nu)
    g[rng.integers(nu)] = 0.0
    blocks = [Constraints("connectivity", np.zeros(nu, dtype=np.intp), np.arange(nu), g, rng.normal(size=1),
                          rng.normal(size=1), nu)]
    if n_pairs:
        ij = np.array([rng.choice(N, 2, replace=False) for _ in range(n_pairs)])
        d = rng.normal(size=(n_pairs, n))
        rows = np.repeat(np.arange(n_pairs), 2 * n)
        cols = np.concatenate([np.concatenate([ij[k, 0] * n + np.arange(n), ij[k, 1] * n + np.arange(n)])
                               for k in range(n_pairs)])
        vals = np.concatenate([np.concatenate([2 * d[k], -2 * d[k]]) for k in range(n_pairs)])
        blocks.append(Constraints("collision", rows, cols, vals, rng.normal(size=n_pairs), rng.normal(size=n_pairs),
                                  nu, ij))
    return stack(blocks, nu)


def _random_cone(rng: np.random.Generator, nu: int, m: int):
    """A random ``F u + f ∈ K`` block: SOC(3) for m = 2, PSD triangle of size 3 for m = 3, with
    some structural zeros in ``F`` (the shape of the eigenspace LMI, not its values)."""
    from conncbf.core.qp.problem import ConeBlock

    cone, k = ("soc", 3) if m == 2 else ("psd", 6)
    F = rng.normal(size=(k, nu)) * (rng.uniform(size=(k, nu)) < 0.7)
    e = np.array([2.0, 0.0, 0.0]) if m == 2 else np.array([1.0, 0, 1.0, 0, 0, 1.0])
    return ConeBlock("connectivity", F, rng.normal(size=k), cone, 2 if m == 2 else 3, e,
                     np.zeros((m, m, nu)), np.zeros(m))


def test_clarabel_csc_from_numpy_equals_scipys_constructor():
    """The P and A that :func:`solve_rows` hands Clarabel (CSC built with NumPy) against scipy's
    COO → CSC constructor on the same problem: same shape, data, indices and indptr, entry for
    entry; over hard, relaxed (soft rows and soft cones), speed-limited and conic problems."""
    from conncbf.core.qp import clarabel_backend as cb

    rng = np.random.default_rng(7)
    seen = set()
    for trial in range(60):
        N, n = int(rng.integers(2, 12)), int(rng.integers(2, 4))
        nu = N * n
        G = _random_rows(rng, N, n, int(rng.integers(0, 3 * N)))
        soft = np.sort(rng.choice(G.m, int(rng.integers(0, G.m + 1)), replace=False)).astype(np.intp)
        ms = [int(m) for m in rng.choice([2, 3], int(rng.integers(0, 3)))]
        cones = tuple(_random_cone(rng, nu, m) for m in ms)
        soft_c = tuple(bool(b) for b in rng.uniform(size=len(cones)) < 0.5)
        u_max = None if trial % 3 == 0 else float(rng.uniform(0.1, 2.0))
        args = (rng.normal(size=nu), G, soft, N, n, u_max, 10.0, 1e-8, 200, cones, soft_c)
        P, q, A, b, K = cb.solve_rows(*args, build_only=True)
        P0, q0, A0, b0, K0 = cb.solve_rows(*args, build_only=True, scipy_ctor=True)
        assert isinstance(A, cb.CanonicalCsc) and isinstance(A0, scipy.sparse.csc_matrix)
        for M, M0 in ((P, P0), (A, A0)):
            assert M0.has_canonical_format and tuple(M.shape) == M0.shape and M.nnz == M0.nnz
            for name in ("data", "indices", "indptr"):
                assert np.array_equal(np.asarray(getattr(M, name)), getattr(M0, name)), name
        assert _same(q, q0) and _same(b, b0) and [str(c) for c in K] == [str(c) for c in K0]
        seen.add((soft.size > 0, any(soft_c), u_max is not None, *sorted(set(ms))))
    assert len(seen) >= 10


def test_clarabel_csc_repeated_entries_go_to_scipy_and_solve_bit_identical():
    """A repeated (row, col) entry is summed as scipy sums it (the fallback); and the solution from
    the NumPy-built matrices equals the scipy-built one bit for bit."""
    from conncbf.core.qp import clarabel_backend as cb
    from conncbf.core.qp.problem import stack

    rng = np.random.default_rng(8)
    assert cb.canonical_csc(np.ones(2), np.array([1, 1]), np.array([0, 0]), (2, 1)) is None
    assert cb.canonical_csc(np.ones(2), np.array([1, 0]), np.array([0, 0]), (2, 1)) is not None
    nu = 4
    dup = stack([Constraints("collision", np.array([0, 0, 0]), np.array([1, 1, 2]), np.array([1.0, 2.0, 3.0]),
                             np.zeros(1), np.zeros(1), nu)], nu)
    _, _, A, _, _ = cb.solve_rows(np.ones(nu), dup, np.zeros(0, dtype=np.intp), 2, 2, None, 1.0, 1e-8, 200,
                                  build_only=True)
    assert isinstance(A, scipy.sparse.csc_matrix) and _same(A.toarray(), [[0.0, -3.0, -3.0, 0.0]])
    for _ in range(10):
        N, n = 6, 2
        G = _random_rows(rng, N, n, 8)
        soft = np.arange(0, G.m, 2, dtype=np.intp)
        args = (rng.normal(size=N * n), G, soft, N, n, 1.0, 10.0, 1e-8, 200, (_random_cone(rng, N * n, 3),), (True,))
        s1, s0 = cb.solve_rows(*args), cb.solve_rows(*args, scipy_ctor=True)
        assert s1.status == s0.status and s1.iterations == s0.iterations
        assert _same(s1.u, s0.u) and _same(s1.duals, s0.duals) and _same(s1.slack, s0.slack)


def test_trimmed_helpers_match_their_references():
    """The trimmed helpers against the code they replace, bit for bit: ``pair_differences`` (one
    ``take`` per endpoint against the per-component stack), ``speed`` (one square root against
    ``np.linalg.norm``), ``fiedler_value_of`` against ``fiedler_of(...).lambda2``, the pair arrays
    against ``np.stack`` and ``QPResult.binding`` (threshold computed once) against its formula."""
    from conncbf.core.control.rows import _pair_array, speed
    from conncbf.core.graph import DenseGeometry, fiedler_of, fiedler_value_of, pair_differences
    from conncbf.core.qp.problem import QPResult

    rng = np.random.default_rng(11)
    for N, n, P in [(5, 2, 0), (40, 2, 30), (40, 3, 780), (300, 2, 5000)]:
        x = rng.normal(size=(N, n))
        i, j = rng.integers(0, N, P), rng.integers(0, N, P)
        ref = np.stack([np.take(c, i) - np.take(c, j) for c in np.ascontiguousarray(x.T)])
        got = pair_differences(x, i, j)
        assert got.shape == ref.shape and got.flags.c_contiguous and np.array_equal(got, ref)
        u = rng.normal(size=(N, n)) * 10.0 ** rng.integers(-8, 4)
        assert speed(u) == float(np.linalg.norm(u, axis=1).max())
        st = _pair_array(i, j)
        assert st.dtype == np.stack([i, j], axis=1).dtype and np.array_equal(st, np.stack([i, j], axis=1))
    for N in (3, 12, 40):
        x = rng.uniform(0.0, 0.4 * N, size=(N, 2))
        lap = DenseGeometry(x).laplacian(2.0, 1.0)
        assert fiedler_value_of(lap) == fiedler_of(lap).lambda2
    duals = np.abs(rng.normal(size=9)) * (rng.random(9) > 0.4)
    spans = (("connectivity", 0, 1), ("collision", 1, 5), ("local", 5, 7), ("collision", 7, 9))
    res = QPResult(np.zeros((2, 2)), QPStatus.SOLVED, True, "Solved", 0, 0.0, 9, {}, 0.0, duals, np.zeros(9),
                   spans=spans)
    for kind in ("collision", "local", "connectivity", "absent", "collision"):
        thr = 1e-7 * max(1.0, float(duals.max()))
        out = [lo + np.flatnonzero(duals[lo:hi] > thr) for k, lo, hi in spans if k == kind]
        ref = np.concatenate(out) if out else np.zeros(0, dtype=np.intp)
        got = res.binding(kind)
        assert got.dtype == ref.dtype and np.array_equal(got, ref)
