"""The sampled-data check with a decentralized estimate (docs/design.md#decentralized-connectivity):
with two iterates the robots' barrier at x⁺ is their barrier at x moved by the change of the team's
Ritz value of the held span. Here that value is recomputed by scipy's generalized eigensolver on
the dense Laplacian of eq. (weight), and the accepted input is checked against the discrete
condition ``h(x⁺) ≥ (1 − dt·k)·h(x)`` (linear α) written out in the test."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg

from conncbf.core.control import FilterParams, SafetyFilter
from tests.core.control.test_safety_filter_estimate import MIX, Span, X
from tests.core.estimation.test_power import R, weights

EPS = 0.1


def oracle_margin(x: np.ndarray, u: np.ndarray, dt: float, gain: float) -> float:
    """``h(x⁺) − (1 − dt·k)·h(x)`` with ``h(x) = λ2(x) − ε`` (Span's robots read the exact λ2)
    and ``h(x⁺) = h(x) + θ1(x⁺) − θ1(x)``, θ1 the smaller Ritz value of Span's basis at x."""
    L = np.diag(weights(x).sum(1)) - weights(x)
    vals, vecs = np.linalg.eigh(L)
    E = vecs[:, 1:3] @ MIX
    W1 = weights(x + dt * u)
    th1 = scipy.linalg.eigh(E.T @ (np.diag(W1.sum(1)) - W1) @ E, E.T @ E, eigvals_only=True)[0]
    h0 = vals[1] - EPS
    return float(h0 + th1 - vals[1] - (1.0 - dt * gain) * h0)


@pytest.mark.parametrize("dt,scale", [(0.05, 1.0), (0.2, 3.0)])
def test_the_accepted_input_meets_the_discrete_condition_the_first_order_row_misses(dt, scale):
    """X (λ2 = 0.105, h = 0.005) under an outward input: the first-order input alone
    (``filter.discrete=off``) fails the discrete condition of the oracle; with the check the
    step re-solves (and at dt = 0.2 scales its input), its recorded margin equals the oracle's
    to 1e-9 and is ≥ 0."""
    p = FilterParams(eps=EPS, d_min=0.0, gain=2.0)
    u_des = scale * (X - X.mean(0))
    off = SafetyFilter("global", R, dataclasses.replace(p, discrete="off"), initial_x=X, estimator=Span())
    off.reset(X, dt=dt)
    assert oracle_margin(X, off.step(X, u_des).u, dt, p.gain) < -1e-6
    flt = SafetyFilter("global", R, p, initial_x=X, estimator=Span())
    flt.reset(X, dt=dt)
    step = flt.step(X, u_des)
    assert step.discrete_retries >= 1
    want = oracle_margin(X, step.u, dt, p.gain)
    assert want >= -1e-9
    assert step.discrete_margin == pytest.approx(want, abs=1e-9)
