"""The filter's connectivity row from a decentralized estimate: its gradient against finite
differences of a dense eigen-solve, its right-hand side against the margin rule, the silent
violation against its definition, the recorded figures in a simulated run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conncbf.core.control import FilterParams, SafetyFilter
from conncbf.core.estimation import Estimate, PowerEstimator
from conncbf.core.graph import GraphState, default_sigma
from conncbf.core.sim import simulate
from conncbf.core.tasks import Disgregative
from conncbf.errors import ParameterError
from conncbf.pipeline.metrics import metrics
from tests.core.estimation.test_power import R, fiedler_pair, weights

X = np.array([[0.0, 0.0], [1.4, 0.2], [2.6, -0.3], [1.2, 1.5], [3.5, 0.9]])


class Fixed:
    """An Estimator whose robots report given values (the QP side tested alone)."""

    name = "fixed"

    def __init__(self, lam=None, vec=None):
        self.lam, self.vec = lam, vec

    def reset(self, W, rng):
        pass

    def update(self, W):
        lam2, v2 = fiedler_pair(W)
        N = W.shape[0]
        lam = np.full(N, lam2) if self.lam is None else np.asarray(self.lam, float)
        return Estimate(lam, v2 if self.vec is None else self.vec, None, "")


def lambda2_of(x):
    return fiedler_pair(weights(x))[0]


def fd_gradient(x, h=1e-5):
    """Central differences with one Richardson step (error O(h⁴))."""
    def d(i, a, s):
        xp, xm = x.copy(), x.copy()
        xp[i, a] += s
        xm[i, a] -= s
        return (lambda2_of(xp) - lambda2_of(xm)) / (2 * s)

    g = np.zeros_like(x)
    for i in range(x.shape[0]):
        for a in range(x.shape[1]):
            g[i, a] = (4 * d(i, a, h / 2) - d(i, a, h)) / 3
    return g


@pytest.mark.parametrize("margin", [0.0, 0.05])
def test_row_from_the_exact_pair_is_the_gradient_and_the_margin_shifts_h(margin):
    p = FilterParams(eps=0.1, gain=2.0)
    flt = SafetyFilter("global", R, p, initial_x=X, estimator=Fixed(), estimate_margin=margin)
    st = GraphState(X, R, default_sigma(R))
    est = flt._estimate(st)
    row = flt._estimated_rows(st, np.zeros_like(X), est)[0][0]
    np.testing.assert_allclose(row.dense()[0], fd_gradient(X).ravel(), atol=1e-7)
    lam2 = lambda2_of(X)
    np.testing.assert_allclose(row.b, [-2.0 * (lam2 - margin - 0.1)], rtol=1e-12)


def test_barrier_uses_the_smallest_robot_estimate():
    lam = np.array([0.9, 0.5, 0.7, 0.8, 0.6])
    flt = SafetyFilter("global", R, FilterParams(eps=0.1), initial_x=X, estimator=Fixed(lam=lam), estimate_margin=0.1)
    st = GraphState(X, R, default_sigma(R))
    row = flt._estimated_rows(st, np.zeros_like(X), flt._estimate(st))[0][0]
    np.testing.assert_allclose(row.h, [0.5 - 0.1 - 0.1])


@pytest.mark.parametrize("margin,silent", [(0.0, True), (0.95, False)])
def test_silent_violation_is_true_lambda2_below_eps_while_every_barrier_says_above(margin, silent):
    far = np.array([[0.0, 0.0], [1.95, 0.0], [3.9, 0.0]])  # a chain at the range limit: λ2 ≪ 0.1
    assert lambda2_of(far) < 0.1
    flt = SafetyFilter("global", R, FilterParams(eps=0.1, d_min=0.0), initial_x=far,
                       estimator=Fixed(lam=[1.0, 1.0, 1.0]), estimate_margin=margin)
    step = flt.step(far, np.zeros_like(far))
    assert step.silent_violation is silent
    np.testing.assert_allclose(step.estimate_error, 1.0 - lambda2_of(far), rtol=1e-9)


def test_no_estimator_records_nothing():
    flt = SafetyFilter("global", R, FilterParams(), initial_x=X)
    step = flt.step(X, np.zeros_like(X))
    assert step.estimate is None and np.isnan(step.estimate_error) and not step.silent_violation


def test_margin_must_be_nonnegative():
    with pytest.raises(ParameterError, match=r"estimator\.margin"):
        SafetyFilter("global", R, FilterParams(), initial_x=X, estimator=Fixed(), estimate_margin=-0.1)


class Logged(PowerEstimator):
    """The power estimator, its flags joined with the update's number (every step's flags differ),
    keeping each update's flags."""

    def reset(self, W, rng):
        self.log = []
        super().reset(W, rng)

    def update(self, W):
        e = super().update(W)
        e = dataclasses.replace(e, flags="+".join(f for f in (e.flags, f"update{len(self.log)}") if f))
        self.log.append(e.flags)
        return e


def test_simulated_run_records_each_robot_estimate_and_the_metrics():
    est = Logged(rounds=20, warmup=0)
    flt = SafetyFilter("global", R, FilterParams(), initial_x=X, estimator=est)
    res = simulate(X, Disgregative(), flt, dt=0.05, T=0.5)
    K = res.n_steps
    assert res.lambda2_hat.shape == (K, 5)
    # the recorded error is the robots' estimate against the recorded exact λ2
    np.testing.assert_allclose(res.estimate_error, np.abs(res.lambda2_hat - res.lambda2[:, None]).max(axis=1))
    # the estimator's failure modes, step by step
    assert list(res.estimate_flags) == est.log and any(est.log)
    m = metrics(res, eps=0.1, d_min=0.5)
    assert m.silent_violations == int(res.silent_violation.sum())
    assert m.max_estimate_error == pytest.approx(float(res.estimate_error.max()))


class Counted(PowerEstimator):
    """The power estimator, counting its resets (each one runs the warm-up rounds)."""

    resets = 0

    def reset(self, W, rng):
        self.resets += 1
        super().reset(W, rng)


def test_the_warm_up_runs_once_per_episode():
    """A filter built at ``initial_x`` and then reset by ``simulate`` at that same start warms up
    once (the reset is a function of the start and the seed); an episode after steps warms up
    again and gives the same tables."""
    est = Counted(rounds=5, warmup=40)
    flt = SafetyFilter("global", R, FilterParams(), initial_x=X, estimator=est)
    assert est.resets == 1
    first = simulate(X, Disgregative(), flt, dt=0.05, T=0.3)
    assert est.resets == 1
    second = simulate(X, Disgregative(), flt, dt=0.05, T=0.3)
    assert est.resets == 2
    np.testing.assert_array_equal(first.x, second.x)
    np.testing.assert_array_equal(first.lambda2_hat, second.lambda2_hat)
    flt.reset(X + 0.01)  # another start: a new warm-up
    assert est.resets == 3


#: the mixing of Span's basis: any invertible M gives the same span
MIX = np.array([[0.8, 0.6], [-0.3, 1.1]])


class Span:
    """An Estimator whose robots hold two iterates spanning the exact [v2 v3] (mixed by MIX)
    and read the exact λ2."""

    name = "span"

    def reset(self, W, rng):
        pass

    def update(self, W):
        L = np.diag(W.sum(1)) - W
        vals, vecs = np.linalg.eigh(L)
        E = vecs[:, 1:3] @ MIX
        N = W.shape[0]
        return Estimate(np.full(N, vals[1]), E[:, 0], None, "", basis=E, pencil=np.ones(N, dtype=bool))


def test_two_iterates_at_a_crossing_give_the_exact_eigenspace_condition():
    """A square (λ2 = λ3 exactly): with the robots' two iterates spanning the eigenspace in any
    mixing, the filter's input equals the exact path's (its eigenspace LMI over the dense
    eigenvectors) to 1e-9; the first Ritz vector's row alone (``crossing=none``) is another
    input (the test can tell them apart)."""
    sq = np.array([[0.0, 0.0], [1.5, 0.0], [1.5, 1.5], [0.0, 1.5]])
    vals = GraphState(sq, R, default_sigma(R)).vals
    assert abs(vals[2] - vals[1]) < 1e-12
    u_des = 3.0 * (sq - sq.mean(0))
    p = FilterParams(eps=0.1, d_min=0.0)
    exact = SafetyFilter("global", R, p, initial_x=sq).step(sq, u_des)
    est = SafetyFilter("global", R, p, initial_x=sq, estimator=Span()).step(sq, u_des)
    assert exact.eig_dim == est.eig_dim == 2
    np.testing.assert_allclose(est.u, exact.u, atol=1e-9)
    one = SafetyFilter("global", R, dataclasses.replace(p, crossing="none"), initial_x=sq, estimator=Span()).step(sq, u_des)
    assert np.abs(one.u - exact.u).max() > 0.1
