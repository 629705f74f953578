"""The one filter path with unicycles: limits hard, bodies apart, λ2 of the points held, the
sampled-data check on the actual arc (checked against an independent closed-form arc and a dense
eigen-solve)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conncbf import FilterParams, SafetyFilter, make_task, simulate
from conncbf.core.dynamics import GRITSBOT, Unicycle
from conncbf.core.layouts import circle
from conncbf.core.qp import QPStatus

R, EPS, D_MIN, L = 4.0, 0.1, 0.5, 0.05


def _lambda2(x: np.ndarray) -> float:
    """Dense λ2 of eq. (weight)'s Laplacian, written out independently of conncbf.core.graph."""
    sigma = R**4 / math.log(2)
    d2 = ((x[:, None] - x[None]) ** 2).sum(-1)
    A = np.where(d2 < R * R, np.expm1((R * R - d2) ** 2 / sigma), 0.0)
    np.fill_diagonal(A, 0.0)
    return float(np.linalg.eigvalsh(np.diag(A.sum(1)) - A)[1])


def _arc(state: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """The closed-form arc (v/ω)(sin(θ+ωdt) − sin θ, cos θ − cos(θ+ωdt)); |ω| > 0 here."""
    th = state[:, 2]
    th1 = th + w * dt
    return np.column_stack([state[:, 0] + v / w * (np.sin(th1) - np.sin(th)),
                            state[:, 1] + v / w * (np.cos(th) - np.cos(th1)), th1])


@pytest.fixture
def start() -> np.ndarray:
    p0 = circle(6, 2.0)
    return Unicycle.from_points(p0, np.random.default_rng(0).uniform(-math.pi, math.pi, 6), L)


@pytest.mark.parametrize("task", ["consensus", "disgregative", "coverage"])
@pytest.mark.parametrize("kind", ["global", "local", "none"])
@pytest.mark.parametrize("wheels", [None, GRITSBOT])
def test_short_run_keeps_limits_bodies_and_lambda2(start, task, kind, wheels):
    dyn = Unicycle(L, v_max=0.2, omega_max=3.0, wheels=wheels)
    flt = SafetyFilter(kind, R, FilterParams(eps=EPS, d_min=D_MIN), initial_x=start, dynamics=dyn)
    res = simulate(start, make_task(task, R=R), flt, dt=0.02, T=1.0)
    assert not res.stopped
    # limits from the recorded (v, ω), evaluated here, not by the filter's rows
    v, w = res.robot[..., 1], res.robot[..., 2]
    assert np.abs(v).max() <= 0.2 * (1 + 1e-6)
    assert np.abs(w).max() <= 3.0 * (1 + 1e-6)
    if wheels is not None:
        for sgn in (1, -1):
            assert np.abs((v + sgn * 0.105 / 2 * w) / 0.016).max() <= 12.5 * (1 + 1e-6)
    assert res.limit_violations.sum() == 0
    # bodies: the centres keep d_min
    d = np.linalg.norm(res.x[:, :, None] - res.x[:, None], axis=-1)
    d[:, np.arange(6), np.arange(6)] = np.inf
    assert d.min() >= D_MIN - 1e-9
    # the centres are the records' x; the points are l ahead
    th = res.robot[..., 0]
    np.testing.assert_allclose(res.robot[..., 3:5], res.x + L * np.stack([np.cos(th), np.sin(th)], -1), atol=1e-14)
    if kind == "global":
        lam_p = np.array([_lambda2(p) for p in res.robot[..., 3:5]])
        assert lam_p.min() >= EPS - 1e-9
        np.testing.assert_allclose(res.lambda2, lam_p, atol=1e-10)
    np.testing.assert_allclose(res.lambda2_centres, [_lambda2(c) for c in res.x], atol=1e-10)


def test_check_evaluates_the_arc_and_the_cache_is_used(start, monkeypatch):
    dyn = Unicycle(L, v_max=0.3, omega_max=4.0)
    flt = SafetyFilter("global", R, FilterParams(eps=EPS, d_min=D_MIN), dynamics=dyn)
    dt = 0.05
    flt.reset(start, dt=dt)
    u_des = make_task("disgregative", R=R).desired(dyn.points(start), 0.0)
    step = flt.step(start, u_des)
    (kept,) = flt._next.values()
    v, w = dyn.to_robot(start, step.u)
    assert np.abs(w).min() > 1e-6
    nxt = _arc(start, v, w, dt)
    p1 = nxt[:, :2] + L * np.column_stack([np.cos(nxt[:, 2]), np.sin(nxt[:, 2])])
    np.testing.assert_allclose(kept.x, p1, atol=1e-12)
    # not p + dt·u: the arc moves the point off the straight line (by O(dt²·ω·|u|))
    assert np.abs(kept.x - (dyn.points(start) + dt * step.u)).max() > 1e-8
    # the next step reads the kept graph: no GraphState is built for the state simulate steps to
    import conncbf.core.control.safety_filter as sf

    built = []
    real = sf.GraphState
    monkeypatch.setattr(sf, "GraphState", lambda *a, **k: built.append(a[0]) or real(*a, **k))
    flt.step(dyn.advance(start, step.u, dt), u_des)
    assert not any(np.array_equal(b, kept.x) for b in built)


def test_the_arc_is_computed_once_per_step(start):
    """The simulator steps to the state the filter's sampled-data check evaluated for the applied
    input (its Transition) and records that step's (v, ω): the only arcs computed are the
    check's, one per solve; the trajectory is the closed-form arc of the recorded (v, ω)."""
    calls = []

    class Counting(Unicycle):
        def transition(self, state, u, dt):
            calls.append(1)
            return super().transition(state, u, dt)

    dyn = Counting(L, v_max=0.3, omega_max=4.0)
    flt = SafetyFilter("global", R, FilterParams(eps=EPS, d_min=D_MIN), initial_x=start, dynamics=dyn)
    dt = 0.02
    res = simulate(start, make_task("disgregative", R=R), flt, dt=dt, T=0.4)
    assert (res.fallback_scale == 1.0).all()
    assert len(calls) == res.n_steps + int(res.discrete_retries.sum())
    th, v, w = res.robot[..., 0], res.robot[..., 1], res.robot[..., 2]
    for k in range(res.n_steps - 1):
        s = np.column_stack([res.x[k], th[k]])
        nxt = _arc(s, v[k], w[k], dt)
        np.testing.assert_allclose(res.x[k + 1], nxt[:, :2], atol=1e-12)


def test_limit_rows_stay_hard_when_connectivity_is_relaxed():
    """Two robots at the edge of the range driven apart at the speed limit's scale: λ2's row needs
    more speed than the limits allow, so the QP is relaxed; the limits still hold."""
    dyn = Unicycle(L, v_max=0.01, omega_max=0.1)
    p0 = np.array([[0.0, 0.0], [3.9, 0.0]])
    x0 = Unicycle.from_points(p0, np.array([0.0, math.pi / 2]), L)
    lam = _lambda2(p0)
    flt = SafetyFilter("global", R, FilterParams(eps=lam + 0.05, d_min=D_MIN, discrete="off"), dynamics=dyn)
    flt.reset(x0)
    step = flt.step(x0, np.array([[-1.0, 0.0], [1.0, 0.0]]))
    assert step.result is not None and step.result.status == QPStatus.RELAXED and step.result.slack > 0
    v, w = dyn.to_robot(x0, step.u)
    assert np.abs(v).max() <= 0.01 * (1 + 1e-7) and np.abs(w).max() <= 0.1 * (1 + 1e-7)


def test_held_input_keeps_the_robot_still(start):
    dyn = Unicycle(L, v_max=0.2, omega_max=3.0)
    nxt = dyn.advance(start, np.zeros((6, 2)), 0.1)
    np.testing.assert_array_equal(nxt[:, :2], start[:, :2])
    np.testing.assert_allclose(nxt[:, 2], start[:, 2], atol=1e-15)


def test_single_integrator_records_its_points_as_centres():
    x0 = circle(5, 2.0)
    a = simulate(x0, make_task("disgregative", R=R), SafetyFilter("global", R, FilterParams()), dt=0.02, T=0.4)
    np.testing.assert_allclose(a.lambda2_centres, [_lambda2(x) for x in a.x], atol=1e-10)
    assert a.robot is None and a.limit_violations.sum() == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_generated_limit_rows_give_the_qp_with_every_row(seed):
    """Limit rows enter by constraint generation; the result is the optimum of the QP with every
    limit and collision row, solved here independently by SLSQP from the rows written out by hand."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(seed)
    N = 5
    p = np.array([[0.0, 0.0], [0.7, 0.1], [1.4, -0.2], [0.3, 0.8], [1.1, 0.9]])
    th = rng.uniform(-math.pi, math.pi, N)
    x0 = Unicycle.from_points(p, th, L)
    dyn = Unicycle(L, v_max=0.3, omega_max=2.0, wheels=GRITSBOT)
    flt = SafetyFilter("none", R, FilterParams(d_min=D_MIN, discrete="off"), dynamics=dyn)
    flt.reset(x0)
    u_des = rng.normal(scale=0.6, size=(N, 2))
    u = flt.step(x0, u_des).u
    d_pts = D_MIN + 2 * L
    cons = []
    for i in range(N):
        for j in range(i + 1, N):
            dij = p[i] - p[j]
            cons.append(lambda z, i=i, j=j, dij=dij: 2 * dij @ (z[2 * i:2 * i + 2] - z[2 * j:2 * j + 2])
                        + (dij @ dij - d_pts**2))
    e = np.column_stack([np.cos(th), np.sin(th)])
    n = np.column_stack([-np.sin(th), np.cos(th)])
    for i in range(N):
        for w, beta in ((e[i], 0.3), (n[i], L * 2.0), (e[i] + 0.105 / (2 * L) * n[i], 0.016 * 12.5),
                        (e[i] - 0.105 / (2 * L) * n[i], 0.016 * 12.5)):
            cons.append(lambda z, i=i, w=w, beta=beta: beta - w @ z[2 * i:2 * i + 2])
            cons.append(lambda z, i=i, w=w, beta=beta: beta + w @ z[2 * i:2 * i + 2])
    ref = minimize(lambda z: 0.5 * np.sum((z - u_des.ravel()) ** 2), np.zeros(2 * N), jac=lambda z: z - u_des.ravel(),
                   constraints=[{"type": "ineq", "fun": c} for c in cons], method="SLSQP",
                   options={"ftol": 1e-14, "maxiter": 500})
    assert ref.success
    np.testing.assert_allclose(u.ravel(), ref.x, atol=1e-6)
    assert min(c(u.ravel()) for c in cons) >= -1e-9
    n_pairs = N * (N - 1) // 2
    assert min(c(ref.x) for c in cons[n_pairs:]) < 1e-8  # a limit binds: the test exercises them
