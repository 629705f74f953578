"""Sampled-data CBF check (conncbf.core.discrete; the filter's check, SafetyFilter._verify) on problems whose
answer is known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conncbf.core import discrete as dc
from conncbf.core.graph import fiedler

R = 4.0
SIG = R**4 / math.log(2.0)


def lam2_pair(d: float) -> float:
    """λ2 of two robots: L = a [[1, −1], [−1, 1]] has eigenvalues 0 and 2a (eq. weight)."""
    return 2.0 * (math.exp((R * R - d * d) ** 2 / SIG) - 1.0) if d <= R else 0.0


def dlam2_pair(d: float) -> float:
    s = R * R - d * d
    return 2.0 * math.exp(s * s / SIG) * 2.0 * s * (-2.0 * d) / SIG


def _ok(h_next: float, h_now: float, dt: float, alpha: str, k: float) -> bool:
    """The explicit-Euler condition h_{k+1} ≥ target holds (margin ≥ 0)."""
    return bool(np.all(dc.discrete_cbf_margin(h_next, h_now, dt, alpha, k) >= 0.0))


# ---------------------------------------------------------------- the conditions by hand
def test_linear_condition_hand_numbers():
    # h = 0.2, k = 2, dt = 0.1: target (1 − 0.2)·0.2 = 0.16
    assert math.isclose(float(dc.discrete_target(0.2, 0.1, "linear", 2.0)), 0.16)
    assert _ok(0.16, 0.2, 0.1, "linear", 2.0)
    assert not _ok(0.159, 0.2, 0.1, "linear", 2.0)
    assert math.isclose(float(dc.discrete_cbf_margin(0.17, 0.2, 0.1, "linear", 2.0)), 0.01)


def test_cubic_condition_hand_numbers():
    # h = 0.5, k = 2, dt = 0.1: target 0.5 − 0.2·0.125 = 0.475
    assert math.isclose(float(dc.discrete_target(0.5, 0.1, "cubic", 2.0)), 0.475)
    assert _ok(0.475, 0.5, 0.1, "cubic", 2.0)
    assert not _ok(0.474, 0.5, 0.1, "cubic", 2.0)


@pytest.mark.parametrize("h0,k,dt", [(0.3, 1.0, 0.5), (1.2, 2.0, 0.1), (0.05, 5.0, 0.01)])
def test_exact_boundary_trajectories_satisfy_the_discrete_conditions(h0, k, dt):
    """ḣ = −α(h) solved exactly is convex and decreasing, so it lies above its Euler step."""
    assert _ok(h0 * math.exp(-k * dt), h0, dt, "linear", k)
    exact_cubic = h0 / math.sqrt(1.0 + 2.0 * k * h0 * h0 * dt)  # solves ḣ = −k h³
    assert _ok(exact_cubic, h0, dt, "cubic", k)
    # and the first-order Euler target is tight: the exact value exceeds it by O(dt²) only
    assert exact_cubic - float(dc.discrete_target(h0, dt, "cubic", k)) < 3 * k * k * h0**5 * dt * dt


def test_invariance_when_k_dt_at_most_one():
    h = np.linspace(0.0, 1.0, 11)
    assert np.all(dc.discrete_target(h, 0.5, "linear", 2.0) >= 0)  # k·dt = 1
    assert np.all(dc.discrete_target(h, 0.5, "cubic", 2.0) >= 0)  # k·dt·h² ≤ 1 for h ≤ 1


# ---------------------------------------------------------------- the target never changes sign
#: h values on both sides of 0 (and at it), and k·dt on both sides of 1
H_GRID = (-3.0, -1.0, -0.5, -1e-3, 0.0, 1e-3, 0.5, 0.99, 1.0, 1.5, 3.0)
KDT_GRID = (0.1, 0.5, 0.9, 1.0, 1.1, 1.5, 2.0, 10.0)


def _euler_target_by_hand(h: float, kdt: float, alpha: str) -> float:
    """The unclamped explicit-Euler target h − dt·α(h), written out (α(h) = k·h or k·h³)."""
    return h - kdt * h if alpha == "linear" else h - kdt * h * h * h


@pytest.mark.parametrize("alpha", ["linear", "cubic"])
def test_discrete_target_never_changes_sign_and_is_euler_where_that_does_not(alpha):
    dt = 0.1
    for kdt in KDT_GRID:
        k = kdt / dt
        for h in H_GRID:
            got = float(dc.discrete_target(h, dt, alpha, k))
            euler = _euler_target_by_hand(h, kdt, alpha)
            assert got * h >= 0.0, (alpha, kdt, h, got)  # sign(target) never opposite to sign(h)
            assert (got >= 0.0) if h >= 0.0 else (got <= 0.0)
            assert min(h, 0.0) <= got <= max(h, 0.0)  # between h and 0: never overshoots 0
            if euler * h >= 0.0:  # the Euler target keeps h's sign (k·dt ≤ 1; cubic k·dt·h² ≤ 1)
                assert got == pytest.approx(euler, rel=1e-12, abs=1e-15)
            else:  # it would flip the sign: the target is 0
                assert got == 0.0
            if kdt <= 1.0 and (alpha == "linear" or kdt * h * h <= 1.0):
                assert got == pytest.approx(euler, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("alpha", ["linear", "cubic"])
def test_discrete_target_array_is_the_entrywise_target(alpha):
    h = np.array(H_GRID)
    for kdt in KDT_GRID:
        arr = dc.discrete_target(h, 0.1, alpha, kdt / 0.1)
        assert arr.shape == h.shape
        assert [float(v) for v in arr] == [float(dc.discrete_target(x, 0.1, alpha, kdt / 0.1)) for x in H_GRID]
    assert np.isnan(dc.discrete_target(np.array([np.nan]), 0.1, alpha, 1.0)).all()


def test_k_dt_above_one_no_longer_lets_a_step_leave_C():
    # h = 0.5, k·dt = 2: the Euler target (1 − 2)·0.5 = −0.5 accepted h_{k+1} = −0.1 (margin 0.4)
    h0, h1, k, dt = 0.5, -0.1, 20.0, 0.1
    assert h1 - _euler_target_by_hand(h0, k * dt, "linear") == pytest.approx(0.4)
    assert float(dc.discrete_target(h0, dt, "linear", k)) == 0.0
    assert float(dc.discrete_cbf_margin(h1, h0, dt, "linear", k)) == pytest.approx(-0.1)
    assert not _ok(h1, h0, dt, "linear", k)
    assert _ok(0.0, h0, dt, "linear", k)  # all of h may be used up, not more
    # cubic: h = 2, k·dt = 0.5, k·dt·h² = 2 > 1: Euler target 2 − 0.5·8 = −2
    assert float(dc.discrete_target(2.0, dt, "cubic", 5.0)) == 0.0
    assert not _ok(-0.01, 2.0, dt, "cubic", 5.0)
    # outside C, k·dt = 2: the Euler target (1 − 2)·(−0.5) = +0.5 asked to overshoot into C; now 0
    assert float(dc.discrete_target(-0.5, dt, "linear", k)) == 0.0
    assert _ok(0.0, -0.5, dt, "linear", k) and not _ok(-1e-3, -0.5, dt, "linear", k)


def test_collision_barrier_euler_remainder_is_nonnegative():
    """h = d² − d_min² is quadratic: h(x + dt u) = h + dt ∇h·u + dt²‖u_i − u_j‖² exactly."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        xi, xj, ui, uj = rng.normal(size=(4, 2))
        dt = rng.uniform(0.01, 1.0)
        h = lambda a, b: float(np.sum((a - b) ** 2)) - 1.0  # noqa: E731
        lin = h(xi, xj) + dt * 2.0 * float((xi - xj) @ (ui - uj))
        assert math.isclose(h(xi + dt * ui, xj + dt * uj), lin + dt * dt * float(np.sum((ui - uj) ** 2)))


def test_secant_curvature_and_first_margin():
    u = np.array([3.0, 4.0])  # ‖u‖² = 25
    M = dc.secant_curvature(0.5, u, 0.1)  # 2·0.5/(0.01·25) = 4
    assert math.isclose(M, 4.0)
    assert math.isclose(dc.initial_margin(M, u, 0.1), 0.5 * 4.0 * 0.1 * 25)  # = deficit/dt = 5


# ---------------------------------------------------------------- two robots separating
D0, EPS, K, DT = 1.0, 1.5, 1.0, 0.5
X0 = np.array([[0.0, 0.0], [D0, 0.0]])
U_DES = np.array([[-5.0, 0.0], [5.0, 0.0]])  # pull apart at 10 m/s relative


def _beta(x: np.ndarray) -> np.ndarray:
    """∂λ2/∂x for two robots on the x axis (robot 1 to the right of robot 0)."""
    g = dlam2_pair(float(x[1, 0] - x[0, 0]))
    return np.array([-g, 0.0, g, 0.0])


def _projection(k: float) -> np.ndarray:
    """Closed-form projection of U_DES onto the row β u ≥ −k·h (eq. full_constraint)."""
    beta = _beta(X0)
    viol = -k * (lam2_pair(D0) - EPS) - beta @ U_DES.ravel()
    return (U_DES.ravel() + max(0.0, viol) / (beta @ beta) * beta).reshape(2, 2)


def _pair_filter(k: float, dt: float):
    from conncbf.core.control import FilterParams, SafetyFilter

    flt = SafetyFilter("global", R, FilterParams(eps=EPS, gain=k, d_min=0.0), sigma=SIG)
    flt.reset(X0, dt=dt)
    return flt


def test_pair_lambda2_closed_form_matches_fiedler():
    for d in (0.5, 1.0, 2.5, 3.9):
        x = np.array([[0.0, 0.0], [d, 0.0]])
        assert abs(fiedler(x, R, SIG).lambda2 - lam2_pair(d)) < 1e-12


def test_continuous_row_lets_an_euler_violation_through_and_the_filter_tightens_it():
    """λ2(d) is concave near d = 1: the projection onto the continuous row (closed form) ends the
    Euler step below the linear target; the filter's sampled-data check re-solves with a tightened
    row and its step meets the target, by the closed form λ2 = 2·a_12."""
    u0 = _projection(K)
    h0 = lam2_pair(D0) - EPS
    assert h0 > 0
    x1 = X0 + DT * u0
    h1 = lam2_pair(float(x1[1, 0] - x1[0, 0])) - EPS
    assert h1 < (1 - K * DT) * h0 - 1e-3  # hand check: 0.0846 < 0.0890
    step = _pair_filter(K, DT).step(X0, U_DES)
    assert step.result is not None and step.result.found and step.fallback == ""
    assert step.discrete_retries >= 1
    assert np.allclose(step.u, u0, atol=0.5) and not np.allclose(step.u, u0, atol=1e-6)  # a tightened u
    xs = X0 + DT * step.u
    assert lam2_pair(float(xs[1, 0] - xs[0, 0])) - EPS >= (1 - K * DT) * h0 - 1e-12


@pytest.mark.parametrize("k,dt,below", [(1.0, 1.0, 1e-3), (2.0, 1.0, 0.1), (4.0, 0.5, 0.1), (3.0, 1.0, 0.1)])
def test_with_k_dt_one_or_more_the_row_alone_leaves_C_and_the_filter_keeps_it(k, dt, below):
    """k·dt = 1: the continuous row aims at h_{k+1} = 0 to first order, so any concavity of λ2
    lands below ε. k·dt > 1: it aims at (1 − k·dt)·h < 0. The filter's sampled-data check (target
    clamped at 0) keeps λ2(x_{k+1}) ≥ ε (closed form λ2 = 2 a_12)."""
    u0 = _projection(k)
    x1 = X0 + dt * u0
    assert lam2_pair(float(x1[1, 0] - x1[0, 0])) < EPS - below  # the row alone: λ2 below ε
    step = _pair_filter(k, dt).step(X0, U_DES)
    xs = X0 + dt * step.u
    assert lam2_pair(float(xs[1, 0] - xs[0, 0])) >= EPS - 1e-9
    assert step.discrete_retries >= 1 or step.fallback in ("scaled", "held")


# ---------------------------------------------------------------- the filter with k·dt > 1
def _high_gain_run():
    """N = 4 disgregative (starts below ε), linear α with k·dt = 30·0.05 = 1.5, 6 steps."""
    from conncbf import FilterParams
    from conncbf.core import layouts
    from conncbf.core.control import SafetyFilter
    from conncbf.core.sim import simulate
    from conncbf.core.tasks import make_task

    x0 = layouts.named("disgregative_4")
    flt = SafetyFilter("global", R, FilterParams(gain=30.0), initial_x=x0)
    return simulate(x0, make_task("disgregative", R), flt, 0.05, 0.3)


def test_with_k_dt_above_one_the_filter_enters_C_and_stays():
    from conncbf.pipeline.metrics import IN_C_TOL, c_violations

    r = _high_gain_run()
    assert r.lambda2[0] < 0.1  # h(0) < 0: the clamped target 0 asks the first step to reach C
    assert np.all(r.lambda2[1:] >= 0.1 - IN_C_TOL)
    assert c_violations(r.lambda2, 0.1) == 0
