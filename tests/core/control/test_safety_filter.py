"""The QP of eq. (qp): against an independent solver (cvxpy + OSQP/SCS), KKT residuals, policies."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest

from conncbf.core.cbf import collision_constraints, spectral_constraints
from conncbf.core.control import FilterParams, SafetyFilter, safe_radius
from conncbf.core.graph import edges, low_spectrum_gradients
from conncbf.core.qp import QPProblem, active_set_qp, solve_problem, solve_qp
from conncbf.errors import InfeasibleError, ParameterError
from tests.helpers import connected_layout, dense_block, random_feasible


def cvxpy_reference(G, b, u_des, u_max=None):
    N, n = u_des.shape
    u = cp.Variable(N * n)
    cons = [G @ u >= b]
    if u_max is not None:
        cons += [cp.norm(u[i * n : (i + 1) * n]) <= u_max for i in range(N)]
    cp.Problem(cp.Minimize(0.5 * cp.sum_squares(u - u_des.ravel())), cons).solve(
        solver=cp.SCS, eps=1e-10, max_iters=200000
    )
    return u.value.reshape(N, n)


@pytest.mark.parametrize("seed", range(6))
def test_matches_independent_solver(seed):
    rng = np.random.default_rng(seed)
    G, b, u_des = random_feasible(rng)
    res = solve_qp(u_des, [dense_block(G, b)])
    assert res.status == "solved" and res.success
    assert np.allclose(res.u, cvxpy_reference(G, b, u_des), atol=1e-5)


@pytest.mark.parametrize("seed", range(4))
def test_matches_independent_solver_with_speed_limit(seed):
    rng = np.random.default_rng(100 + seed)
    N, n = 4, 2
    G = rng.normal(size=(5, N * n))
    b = -rng.uniform(0.1, 1.0, size=5)  # u = 0 strictly feasible
    u_des = rng.normal(scale=3.0, size=(N, n))
    res = solve_qp(u_des, [dense_block(G, b)], u_max=0.7)
    assert res.success
    assert np.all(np.linalg.norm(res.u, axis=1) <= 0.7 + 1e-7)
    assert np.allclose(res.u, cvxpy_reference(G, b, u_des, u_max=0.7), atol=1e-5)


@pytest.mark.parametrize("seed", range(6))
def test_kkt_residuals(seed):
    """u is optimal iff u − u_des = Gᵀλ, λ ≥ 0, Gu ≥ b, λ·(Gu − b) = 0 (convex QP)."""
    rng = np.random.default_rng(200 + seed)
    G, b, u_des = random_feasible(rng, m=12)
    res = solve_qp(u_des, [dense_block(G, b)])
    lam = res.duals
    u = res.u.ravel()
    assert np.linalg.norm(u - u_des.ravel() - G.T @ lam) <= 1e-7 * (1 + np.linalg.norm(u_des))
    assert lam.min() >= -1e-9
    assert (G @ u - b).min() >= -1e-8
    assert np.abs(lam * (G @ u - b)).max() <= 1e-7
    assert res.n_active == int(np.sum(lam > 1e-6))


def test_closed_form_single_row(rng):
    g = rng.normal(size=6)
    u_des = rng.normal(size=(3, 2))
    b = np.array([g @ u_des.ravel() + 2.0])  # violated by u_des
    res = solve_qp(u_des, [dense_block(g[None, :], b, "connectivity")])
    assert res.status == "closed_form"
    assert np.allclose(res.u, cvxpy_reference(g[None, :], b, u_des), atol=1e-6)
    inactive = solve_qp(u_des, [dense_block(g[None, :], b - 10.0, "connectivity")])
    assert np.array_equal(inactive.u, u_des) and inactive.n_active == 0


def _infeasible_blocks():
    # connectivity row demands g·u ≥ 5 but the collision rows force u = 0 (±u1 ≥ 0)
    g = np.array([[1.0, 0.0, 0.0, 0.0]])
    conn = dense_block(g, np.array([5.0]), "connectivity")
    coll = dense_block(np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0]]), np.zeros(2), "collision")
    return [conn, coll]


def test_relax_policy_keeps_collision_hard_and_reports_slack():
    u_des = np.array([[2.0, 1.0], [0.0, -1.0]])
    res = solve_qp(u_des, _infeasible_blocks(), policy="relax")
    assert res.status == "relaxed" and res.success
    assert res.slack == pytest.approx(5.0, rel=1e-5)
    assert abs(res.u[0, 0]) <= 1e-7  # collision rows hold
    assert np.allclose(res.u[1], u_des[1], atol=1e-6)  # unconstrained robot keeps u_des


def test_stop_policy_never_returns_u_des():
    u_des = np.array([[2.0, 1.0], [0.0, -1.0]])
    res = solve_qp(u_des, _infeasible_blocks(), policy="stop")
    assert not res.success and res.status == "infeasible"
    assert np.array_equal(res.u, np.zeros_like(u_des))


def test_raise_policy():
    with pytest.raises(InfeasibleError, match="Infeasible"):
        solve_qp(np.ones((2, 2)), _infeasible_blocks(), policy="raise")
    with pytest.raises(ParameterError, match=r"filter\.infeasible"):
        solve_qp(np.ones((2, 2)), _infeasible_blocks(), policy="ignore")


def barbell(s: float) -> np.ndarray:
    """Two 4-robot squares (side 1.6) joined by one bridge robot ``s`` to the right of the first."""
    left = np.array([[0, 0], [1.6, 0], [0, 1.6], [1.6, 1.6]], float)
    return np.vstack([left, [[1.6 + s, 0.8]], left + [1.6 + 2 * s, 0]])  # noqa: RUF005 - array shift


def test_barbell_below_eps_with_collisions_is_relaxed_not_unsafe():
    """Field notes: 9-robot barbell at λ2 ≈ 0.002 < ε with collision CBFs (d_min 1.5), α = 1·h."""
    R, d_min = 4.0, 1.5
    x = barbell(3.75)
    p = FilterParams(eps=0.1, d_min=d_min)
    step = SafetyFilter("global", R, p, initial_x=x).step(x, np.zeros_like(x))
    assert 0 < step.lambda2 < 0.003
    # independent check that the hard QP is infeasible: SCS on the same rows
    low = low_spectrum_gradients(x, R, band=p.eig_band, k_max=p.eig_max)
    allp = np.array(np.triu_indices(9, 1)).T
    conn, coll = spectral_constraints(low.lambdas, low.grads, p.eps), collision_constraints(x, allp, d_min)
    u = cp.Variable(18)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(u)), [conn.matrix() @ u >= conn.b, coll.matrix() @ u >= coll.b])
    prob.solve(solver=cp.SCS)
    assert prob.status in ("infeasible", "infeasible_inaccurate")
    res = step.result
    assert res.status == "relaxed" and res.success and res.slack > 0
    assert coll.residual(step.u).min() >= -1e-7  # every collision row holds (all pairs)
    assert not np.allclose(step.u, 0.0)  # it does move to raise λ2


def test_pair_cutoff_is_exact(rng):
    """The controller's collision pair list gives the QP optimum over all pairs."""
    R = 3.0
    x = connected_layout(rng, 30, 2, R)
    u_des = rng.normal(scale=0.3, size=x.shape)
    p = FilterParams(eps=0.1, d_min=0.4)
    step = SafetyFilter("global", R, p, initial_x=x).step(x, u_des)
    low = low_spectrum_gradients(x, R, band=p.eig_band, k_max=p.eig_max)
    conn = spectral_constraints(low.lambdas, low.grads, p.eps)
    allp = np.array(np.triu_indices(30, 1)).T
    full = solve_qp(u_des, [conn, collision_constraints(x, allp, p.d_min)], solver="clarabel", tol=1e-12)
    assert step.n_collision_rows < len(allp)
    assert np.allclose(step.u, full.u, atol=1e-6)


def test_safe_radius_bound(rng):
    """No pair beyond d*(U) can violate its collision row for any ‖u_i‖ ≤ U."""
    for alpha in ("linear", "cubic"):
        r = safe_radius(1.3, 0.5, alpha, 2.0)
        x = np.array([[0.0, 0.0], [r * 1.0001, 0.0]])
        c = collision_constraints(x, np.array([[0, 1]]), 0.5, alpha, 2.0)
        worst = np.array([[1.3, 0.0], [-1.3, 0.0]])  # head-on at full speed
        assert c.residual(worst)[0] >= -1e-9
        x2 = np.array([[0.0, 0.0], [r * 0.99, 0.0]])
        assert collision_constraints(x2, np.array([[0, 1]]), 0.5, alpha, 2.0).residual(worst)[0] < 0
    assert len(edges(np.array([[0, 0], [1, 0], [5, 0.0]]), 1.5)) == 1


# ---------------------------------------------------------------- the active-set mode


@pytest.mark.parametrize("seed", range(8))
def test_active_set_matches_independent_solver(seed):
    """``active_set_qp`` from a cold start against cvxpy/SCS, and its KKT conditions exactly."""
    rng = np.random.default_rng(300 + seed)
    G, b, u_des = random_feasible(rng, N=6, m=10)
    sol = active_set_qp(u_des.ravel(), [dense_block(G, b)])
    assert sol is not None
    assert np.allclose(sol.u.reshape(u_des.shape), cvxpy_reference(G, b, u_des), atol=1e-5)
    u, lam = sol.u, sol.duals
    assert np.linalg.norm(u - u_des.ravel() - G.T @ lam) <= 1e-10 * (1 + np.linalg.norm(u_des))
    assert lam.min() >= 0.0
    assert (G @ u - b).min() >= -1e-9 * (1 + np.abs(b).max())
    assert np.abs(lam * (G @ u - b)).max() <= 1e-9
    np.testing.assert_allclose(sol.residual, G @ u - b, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_active_set_warm_start_gives_the_same_optimum(seed):
    rng = np.random.default_rng(400 + seed)
    G, b, u_des = random_feasible(rng, N=6, m=10)
    cold = active_set_qp(u_des.ravel(), [dense_block(G, b)])
    warm = rng.choice(10, size=4, replace=False)  # an arbitrary, partly wrong guess
    again = active_set_qp(u_des.ravel(), [dense_block(G, b)], warm=warm)
    assert cold is not None and again is not None
    np.testing.assert_allclose(again.u, cold.u, atol=1e-10)
    exact = active_set_qp(u_des.ravel(), [dense_block(G, b)], warm=np.flatnonzero(cold.duals > 0))
    assert exact.rounds == 1  # the right working set is certified in one round


def test_solve_qp_active_set_and_clarabel_agree(rng):
    G, b, u_des = random_feasible(rng, N=5, m=9)
    a = solve_problem(QPProblem(u_des, (dense_block(G, b),)), ("active_set",))
    c = solve_qp(u_des, [dense_block(G, b)], solver="clarabel")
    assert a.backend == "active_set" and c.backend == "clarabel"
    assert np.allclose(a.u, c.u, atol=1e-6)
    np.testing.assert_array_equal(a.binding("collision"), np.flatnonzero(a.duals > 0))


def test_active_set_infeasible_falls_back_to_clarabel_and_relaxes(rng):
    g = rng.normal(size=6)
    conn = dense_block(np.array([g, -g]), np.array([1.0, 1.0]), kind="connectivity")  # g·u ≥ 1, −g·u ≥ 1
    u_des = rng.normal(size=(3, 2))
    assert active_set_qp(u_des.ravel(), [conn]) is None
    miss = solve_problem(QPProblem(u_des, (conn,)), ("active_set",))
    assert not miss.found and miss.status == "failed" and np.all(miss.u == 0) and miss.backend == "active_set"
    res = solve_qp(u_des, [conn], solver="active_set")
    assert res.status == "relaxed" and res.backend == "relaxed_clarabel" and res.slack > 0


def test_active_set_speed_limit_goes_to_clarabel(rng):
    G = rng.normal(size=(5, 8))
    b = -rng.uniform(0.1, 1.0, size=5)  # u = 0 strictly feasible
    u_des = rng.normal(scale=3.0, size=(4, 2))
    res = solve_qp(u_des, [dense_block(G, b)], solver="active_set", u_max=0.5)
    assert res.success and res.solver_status == "Solved"
    assert np.all(np.linalg.norm(res.u, axis=1) <= 0.5 + 1e-7)


def test_unknown_solver_is_rejected(rng):
    G, b, u_des = random_feasible(rng)
    with pytest.raises(ParameterError, match=r"filter\.solver"):
        solve_qp(u_des, [dense_block(G, b)], solver="osqp")
    with pytest.raises(ParameterError, match=r"filter\.solver"):
        FilterParams(solver="osqp")


def test_active_set_controller_is_exact_over_a_packed_trajectory():
    """Packed grid, robots pushed in all directions (many binding collision rows): at every step
    the active-set controller returns the all-pairs optimum (Clarabel controller as reference)
    and violates no pair's row."""
    from conncbf.core.cbf import all_pairs
    from conncbf.core.tasks import make_task

    R, N = 2.5, 25
    k = np.arange(N)
    x = np.stack([k % 5, k // 5], axis=1) * 0.6 + np.random.default_rng(0).uniform(-0.04, 0.04, (N, 2))
    task = make_task("disgregative", R=R)
    p = FilterParams(eps=0.1, d_min=0.5)
    fast = SafetyFilter("global", R, FilterParams(eps=0.1, d_min=0.5, solver="active_set"), initial_x=x)
    ref = SafetyFilter("global", R, p, initial_x=x)
    pairs = all_pairs(N)
    statuses = []
    for _ in range(25):
        u_des = task.desired(x, 0.0)
        a, c = fast.step(x, u_des), ref.step(x, u_des)
        statuses.append(a.result.backend)
        assert np.allclose(a.u, c.u, atol=1e-5)
        assert collision_constraints(x, pairs, p.d_min).residual(a.u).min() >= -1e-8
        x = x + 0.02 * a.u
    assert statuses[0] == "dense"  # cold start: constraint generation, the exact dense backend
    assert statuses.count("active_set") >= 20


@pytest.mark.parametrize("solver", ["clarabel", "active_set"])
def test_local_rows_by_constraint_generation_are_exact(solver):
    """The local controller adds initial-edge rows lazily: over a trajectory that stretches the
    graph, each step equals the QP with every initial edge and every pair as explicit rows."""
    from conncbf.core.cbf import all_pairs, local_constraints
    from conncbf.core.graph import edges
    from conncbf.core.tasks import make_task

    rng = np.random.default_rng(8)
    R, N = 2.5, 16
    x = connected_layout(rng, N, 2, R)
    E = edges(x, R)
    task = make_task("disgregative", R=R)
    p = FilterParams(eps=0.1, d_min=0.3, solver=solver)
    ctl = SafetyFilter("local", R, p, initial_x=x)
    pairs = all_pairs(N)
    lazy_rows = []
    for _ in range(15):
        u_des = task.desired(x, 0.0)
        step = ctl.step(x, u_des)
        full = solve_qp(u_des, [local_constraints(x, E, R), collision_constraints(x, pairs, p.d_min)], solver="clarabel", tol=1e-12)
        assert np.allclose(step.u, full.u, atol=1e-5)
        assert local_constraints(x, E, R).residual(step.u).min() >= -1e-8
        lazy_rows.append(step.result.n_constraints)
        x = x + 0.05 * step.u
    if solver == "clarabel":
        assert max(lazy_rows) < len(E) + len(pairs)  # rows were left out, and it still matched


def test_active_set_backs_off_after_failures(monkeypatch):
    """A failed all-candidates attempt sends the next 1, 2, 4, ... steps straight to constraint
    generation."""
    import conncbf.core.qp.active_set as active_set_mod

    monkeypatch.setattr(active_set_mod, "active_set_qp", lambda *a, **k: None)  # never certifies
    attempts: list[int] = []
    guess = SafetyFilter._guess_speed_bound
    monkeypatch.setattr(SafetyFilter, "_guess_speed_bound", lambda self, *a: (attempts.append(k), guess(self, *a))[1])
    rng = np.random.default_rng(2)
    x = connected_layout(rng, 8, 2, 3.0)
    ctl = SafetyFilter("global", 3.0, FilterParams(d_min=0.3, solver="active_set"), initial_x=x)
    for k in range(13):  # noqa: B007 - read by the patched method
        step = ctl.step(x, rng.normal(scale=0.2, size=x.shape))
        assert step.result.success and step.result.backend in ("closed_form", "dense", "clarabel")
    assert attempts == [1, 3, 6, 11]  # step 0 is a cold start; then skips of 1, 2, 4 steps


@pytest.mark.slow
def test_qps_with_collision_rows_are_solved_to_the_optimum():
    """``filter.solver=auto`` (the default): every QP with collision rows of the N = 40 paper run
    (``paper=disgregative_40``, steps 0..1100: first solves, constraint-generation rounds and the
    sampled-data re-solves from step 647 on) that the exact dense backend certifies is the optimum
    an independent tight solve gives: Clarabel at tolerance 1e-12 on the same rows and cone,
    1e-7 per coordinate. (Clarabel at the filter's 1e-9, ``filter.solver=clarabel``, is off by
    up to 3.1e-5 on these QPs.) Most QPs are certified; row and cone (eigenspace LMI) QPs occur."""
    from conncbf.core.qp import solve_qp
    from conncbf.pipeline.build import build
    from conncbf.pipeline.config import compose_many

    (cfg,) = compose_many([["paper=disgregative_40", "sim.T=11"]])
    spec = build(cfg)
    assert spec.params.solver == "auto"
    flt = SafetyFilter(spec.controller, spec.R, spec.params)
    flt.reset(spec.x0, dt=spec.dt)
    solves: list = []
    solve = SafetyFilter._solve

    def recorded(self, u_des, blocks, cones, warm=None, relax=True, backends=None):
        res = solve(self, u_des, blocks, cones, warm, relax, backends)
        solves.append((u_des, list(blocks), tuple(cones or ()), res))
        return res

    seen = {"cone": 0, "rows": 0, "clarabel": 0}
    x = spec.x0.copy()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(SafetyFilter, "_solve", recorded)
        for k in range(round(spec.T / spec.dt)):
            solves.clear()
            step = flt.step(x, spec.task.desired(x, k * spec.dt))
            for u_des, blocks, cones, res in solves if k % 4 == 0 or step.discrete_retries else ():
                if res.backend != "dense":
                    seen["clarabel"] += 1
                    continue
                tight = solve_qp(u_des, blocks, cones=cones, tol=1e-12, solver="clarabel")
                if tight.solver_status != "Solved":
                    continue  # the tight solve itself stalled (InsufficientProgress): no reference
                assert np.abs(res.u - tight.u).max() <= 1e-7, k
                seen["cone" if cones else "rows"] += 1
            x = x + spec.dt * step.u
    assert seen["cone"] > 0 and seen["rows"] > 0 and seen["clarabel"] < seen["cone"] + seen["rows"], seen


@pytest.mark.parametrize("shape", ["smooth", "kink", "wall", "steep"])
def test_fallback_search_finds_the_boundary_of_the_passing_scales(shape):
    """The fallback's bracketed search (regula falsi with the Illinois rule, bisection
    safeguards) on margins of known root ``s*`` (passing iff ``s ≤ s*``): its scale passes, lies
    within ``FALLBACK_WIDTH`` of ``s*``, and the search checks at most ``FALLBACK_STEPS + 1``
    inputs (smooth margins: fewer than the twenty-one of a plain bisection). ``wall``: the margin
    is −inf beyond s* (a non-finite next state), so only bisection steps apply there."""
    from dataclasses import replace as dc_replace

    import conncbf.core.control.safety_filter as sf

    root = {"smooth": 0.3**0.5, "kink": 0.62, "wall": 0.41, "steep": 0.05}[shape]

    def margin(s: float) -> float:
        if shape == "smooth":
            return 0.3 - s * s
        if shape == "kink":
            return min(0.9 - s, 2.0 * (0.62 - s))  # two conditions, the kink at s = 0.34
        if shape == "wall":
            return 1.0 - s if s <= root else -math.inf
        return math.expm1(40.0 * (root - s))  # steep, convex

    x = np.zeros((4, 2))
    flt = SafetyFilter("global", 3.0, FilterParams(eps=0.1))
    u = np.ones_like(x)
    calls: list[float] = []

    def fake_check(st, us, h0, gen):
        s = float(us.flat[0])
        calls.append(s)
        return sf._Check(margin(s), margin(s), np.zeros(0), {}, None)

    flt._check = fake_check
    res0 = solve_problem(QPProblem(u, ()), ("dense",))
    res0 = dc_replace(res0, u=u)
    out, _, fb, s = flt._fallback(None, 0.0, None, res0, sf._Check(margin(1.0), margin(1.0), np.zeros(0), {}, None))
    assert fb == "scaled" and margin(s) >= -sf.DISCRETE_TOL
    assert root - sf.FALLBACK_WIDTH <= s <= root + sf.DISCRETE_TOL  # passing: margin ≥ −DISCRETE_TOL (slopes ≥ 1 here)
    assert np.array_equal(out.u, s * u)
    assert len(calls) <= sf.FALLBACK_STEPS + 1
    if shape in ("smooth", "kink"):
        assert len(calls) < 21
