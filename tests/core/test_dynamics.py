"""The motion models against independent computations: the map and its inverse against finite
differences of the point trajectory, the exact arc against a fine numerical integration, the
limit rows against v, ω and wheel speeds evaluated directly, the centres' λ2 bound against a
dense eigen-solve."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conncbf.core.dynamics import (
    GRITSBOT,
    SINGLE_INTEGRATOR,
    Unicycle,
    Wheels,
    centre_lambda2_gap,
    make_dynamics,
    weight_slope_bound,
)
from conncbf.errors import ParameterError


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def _state(rng: np.random.Generator, N: int = 5) -> np.ndarray:
    return np.column_stack([rng.uniform(-2, 2, (N, 2)), rng.uniform(-math.pi, math.pi, N)])


def _unicycle_rhs(v: np.ndarray, w: np.ndarray):
    def f(_t: float, z: np.ndarray) -> np.ndarray:
        x = z.reshape(-1, 3)
        return np.column_stack([v * np.cos(x[:, 2]), v * np.sin(x[:, 2]), w]).ravel()
    return f


@pytest.mark.parametrize("ell", [0.05, 0.3])
def test_to_robot_makes_the_point_move_at_u(rng, ell):
    """ṗ under the mapped (v, ω), by central finite differences of p(t) along the robot's own ODE."""
    dyn = Unicycle(lookahead=ell)
    s = _state(rng)
    u = rng.normal(size=(5, 2))
    v, w = dyn.to_robot(s, u)
    f = _unicycle_rhs(v, w)
    h = 1e-6
    # one explicit RK-free step: the ODE's own derivative gives s(±h) to O(h²), the point's to O(h²)
    sp_ = s + h * f(0, s.ravel()).reshape(-1, 3)
    sm = s - h * f(0, s.ravel()).reshape(-1, 3)
    pdot = (dyn.points(sp_) - dyn.points(sm)) / (2 * h)
    np.testing.assert_allclose(pdot, u, atol=1e-6)


def test_from_robot_inverts_to_robot(rng):
    dyn = Unicycle(lookahead=0.05)
    s = _state(rng)
    v, w = rng.normal(size=5), rng.normal(size=5)
    u = dyn.from_robot(s, v, w)
    v2, w2 = dyn.to_robot(s, u)
    np.testing.assert_allclose(v2, v, atol=1e-12)
    np.testing.assert_allclose(w2, w, atol=1e-10)
    # and the closed form of ṗ itself: d/dt (x + l cos θ, y + l sin θ)
    th = s[:, 2]
    expect = np.column_stack([v * np.cos(th) - 0.05 * w * np.sin(th), v * np.sin(th) + 0.05 * w * np.cos(th)])
    np.testing.assert_allclose(u, expect, atol=1e-14)


@pytest.mark.parametrize("omega_scale", [0.0, 1e-9, 1e-4, 1.0, 40.0])
def test_advance_is_the_exact_arc(rng, omega_scale):
    """advance() against solve_ivp at rtol = atol = 1e-12, from straight lines to tight turns."""
    dyn = Unicycle(lookahead=0.05)
    s = _state(rng)
    v = rng.normal(size=5)
    w = omega_scale * rng.normal(size=5)
    u = dyn.from_robot(s, v, w)
    vv, ww = dyn.to_robot(s, u)  # the (v, ω) advance will apply
    dt = 0.05
    sol = solve_ivp(_unicycle_rhs(vv, ww), (0, dt), s.ravel(), rtol=1e-12, atol=1e-12, method="DOP853")
    ref = sol.y[:, -1].reshape(-1, 3)
    got = dyn.advance(s, u, dt)
    np.testing.assert_allclose(got[:, :2], ref[:, :2], atol=1e-10)
    dth = np.angle(np.exp(1j * (got[:, 2] - ref[:, 2])))
    np.testing.assert_allclose(dth, 0.0, atol=1e-10)
    assert (got[:, 2] >= -math.pi).all() and (got[:, 2] < math.pi).all()


def test_advance_is_continuous_in_omega():
    dyn = Unicycle(lookahead=0.05)
    s = np.array([[0.0, 0.0, 0.3], [1.0, 1.0, -2.0]])
    base = dyn.advance(s, dyn.from_robot(s, np.array([1.0, 0.5]), np.zeros(2)), 0.1)
    # ω = 0: the straight line v·dt (cos θ, sin θ)
    np.testing.assert_allclose(base[:, :2], s[:, :2] + 0.1 * np.array([[1.0], [0.5]]) * np.column_stack(
        [np.cos(s[:, 2]), np.sin(s[:, 2])]), atol=1e-15)
    for w in (1e-14, 1e-10, 1e-7):
        nxt = dyn.advance(s, dyn.from_robot(s, np.array([1.0, 0.5]), np.full(2, w)), 0.1)
        assert np.abs(nxt[:, :2] - base[:, :2]).max() < 10 * w


def test_single_integrator_is_the_euler_step(rng):
    x = rng.normal(size=(4, 2))
    u = rng.normal(size=(4, 2))
    assert SINGLE_INTEGRATOR.points(x) is x
    np.testing.assert_array_equal(SINGLE_INTEGRATOR.advance(x, u, 0.01), x + 0.01 * u)
    assert SINGLE_INTEGRATOR.limit_rows(x) is None and SINGLE_INTEGRATOR.pad == 0.0


def test_points_and_from_points_are_inverse(rng):
    p = rng.normal(size=(6, 2))
    th = rng.uniform(-3, 3, 6)
    s = Unicycle.from_points(p, th, 0.05)
    dyn = Unicycle(lookahead=0.05)
    np.testing.assert_allclose(dyn.points(s), p, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(dyn.centres(s) - p, axis=1), 0.05, atol=1e-15)


@pytest.mark.parametrize("wheels", [None, GRITSBOT])
def test_limit_rows_are_the_limits(rng, wheels):
    """A random u satisfies every row iff |v| ≤ v_max, |ω| ≤ ω_max and both |wheel speeds| ≤ max,
    with v, ω from the closed form (not from the rows), and each row's residual is the slack of
    one limit."""
    dyn = Unicycle(lookahead=0.05, v_max=0.2, omega_max=3.0, wheels=wheels)
    s = _state(rng, 3)
    G = None
    for _ in range(400):
        u = rng.normal(scale=0.25, size=(3, 2))
        rows = dyn.limit_rows(s)
        assert rows is not None and rows.kind == "limit"
        if G is None:
            G = rows.dense()
            assert rows.m == 3 * (8 if wheels else 4)
        ok_rows = bool((G @ u.ravel() - rows.b >= 0).all())
        th = s[:, 2]
        v = np.cos(th) * u[:, 0] + np.sin(th) * u[:, 1]
        w = (-np.sin(th) * u[:, 0] + np.cos(th) * u[:, 1]) / 0.05
        ok = (np.abs(v) <= 0.2).all() and (np.abs(w) <= 3.0).all()
        if wheels is not None:
            wr = (v + 0.105 / 2 * w) / 0.016
            wl = (v - 0.105 / 2 * w) / 0.016
            ok = ok and (np.abs(wr) <= 12.5).all() and (np.abs(wl) <= 12.5).all()
        assert ok_rows == ok
        assert (dyn.violations(v, w, 0.0).sum() == 0) == ok
    # robot 0's first two rows: v ≤ v_max and −v ≤ v_max, residual = v_max ∓ v
    u = rng.normal(size=(3, 2))
    v0 = math.cos(s[0, 2]) * u[0, 0] + math.sin(s[0, 2]) * u[0, 1]
    r = dyn.limit_rows(s).residual(u)
    assert r[0] == pytest.approx(0.2 + v0, abs=1e-14) and r[1] == pytest.approx(0.2 - v0, abs=1e-14)


@pytest.mark.parametrize("wheels", [None, GRITSBOT])
def test_violated_and_selected_limit_rows_against_the_dense_rows(rng, wheels):
    """``Constraints.violated`` of the limit rows against ``G u − b < −rtol (1 + |b|)`` of the dense
    rows (minus the rows skipped), ``Constraints.select`` against the dense rows picked by index, and ``violations``' counts
    per robot against v, ω and wheel speeds counted here."""
    dyn = Unicycle(lookahead=0.05, v_max=0.2, omega_max=3.0, wheels=wheels)
    s = _state(rng, 6)
    rows = dyn.limit_rows(s)
    G = rows.dense()
    for _ in range(50):
        u = rng.normal(scale=0.3, size=(6, 2))
        bad = np.flatnonzero(G @ u.ravel() - rows.b < -1e-9 * (1.0 + np.abs(rows.b)))
        skip = np.sort(rng.choice(rows.m, size=3, replace=False))
        np.testing.assert_array_equal(rows.violated(u, 1e-9, skip), np.setdiff1d(bad, skip))
        pick = np.sort(rng.choice(rows.m, size=5, replace=False))
        sel = rows.select(pick)
        np.testing.assert_array_equal(sel.dense(), G[pick])
        np.testing.assert_array_equal(sel.b, rows.b[pick])
        th = s[:, 2]
        v = np.cos(th) * u[:, 0] + np.sin(th) * u[:, 1]
        w = (-np.sin(th) * u[:, 0] + np.cos(th) * u[:, 1]) / 0.05
        want = (np.abs(v) > 0.2).astype(int) + (np.abs(w) > 3.0)
        if wheels is not None:
            want += (np.abs((v + 0.105 / 2 * w) / 0.016) > 12.5).astype(int) + (np.abs((v - 0.105 / 2 * w) / 0.016) > 12.5)
            right, left = dyn.wheel_speeds(v, w)
            np.testing.assert_allclose(right, (v + 0.105 / 2 * w) / 0.016, rtol=1e-14)
            np.testing.assert_allclose(left, (v - 0.105 / 2 * w) / 0.016, rtol=1e-14)
            assert np.shape(dyn.wheel_speeds(0.1, 2.0)[0]) == ()  # scalars in, scalars out
        np.testing.assert_array_equal(dyn.violations(v, w, 0.0), want)
    assert rows.violated(np.zeros((6, 2)), 1e-9).size == 0  # u = 0 is inside


def test_no_limits_no_rows(rng):
    assert Unicycle().limit_rows(_state(rng)) is None


def test_weight_slope_bound_bounds_the_derivative():
    """Against a dense grid of |a'(d)| from central differences of eq. (weight) itself."""
    R = 4.0
    sigma = R**4 / math.log(2)
    a = lambda d: np.where(d < R, np.expm1((R * R - d * d) ** 2 / sigma), 0.0)  # noqa: E731
    rng = np.random.default_rng(3)
    for _ in range(200):
        lo = rng.uniform(0.0, 4.3)
        hi = lo + rng.uniform(0, 0.3)
        d = np.linspace(lo, hi, 400)
        slope = np.abs((a(d + 1e-7) - a(d - 1e-7)) / 2e-7)
        assert slope.max() <= weight_slope_bound(np.array(lo), np.array(hi), R) * (1 + 1e-6) + 1e-9


@pytest.mark.parametrize("N,ell", [(4, 0.05), (8, 0.05), (8, 0.3)])
def test_centre_lambda2_gap_bounds_the_dense_eigen_solve(N, ell):
    R = 4.0
    sigma = R**4 / math.log(2)
    rng = np.random.default_rng(N)

    def lam2(x: np.ndarray) -> float:
        d2 = ((x[:, None] - x[None]) ** 2).sum(-1)
        A = np.where(d2 < R * R, np.expm1((R * R - d2) ** 2 / sigma), 0.0)
        np.fill_diagonal(A, 0.0)
        return float(np.linalg.eigvalsh(np.diag(A.sum(1)) - A)[1])

    for _ in range(50):
        p = rng.uniform(0, 4, (N, 2))
        th = rng.uniform(-math.pi, math.pi, N)
        c = Unicycle.from_points(p, th, ell)[:, :2]
        gap = centre_lambda2_gap(p, R, ell)
        assert abs(lam2(c) - lam2(p)) <= gap + 1e-12
        assert gap > 0


@pytest.mark.parametrize(
    "kw,key",
    [
        ({"name": "bicycle"}, "robots.dynamics"),
        ({"name": "single_integrator", "v_max": 1.0}, "robots.v_max"),
        ({"name": "unicycle", "lookahead": 0.0}, "robots.lookahead"),
        ({"name": "unicycle", "v_max": -1.0}, "robots.v_max"),
        ({"name": "unicycle", "omega_max": float("nan")}, "robots.omega_max"),
        ({"name": "unicycle", "wheels": "roomba"}, "robots.wheels"),
    ],
)
def test_bad_parameters_name_the_key(kw, key):
    with pytest.raises(ParameterError) as e:
        make_dynamics(**kw)
    assert e.value.name == key


def test_wheels_check_their_keys():
    with pytest.raises(ParameterError, match=r"robots\.wheels\.radius"):
        Wheels(0.0, 0.1, 1.0)


def test_unicycle_state_shape():
    with pytest.raises(ParameterError, match="shape"):
        Unicycle().check_state(np.zeros((3, 2)))
