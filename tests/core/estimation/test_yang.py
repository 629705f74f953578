"""Yang et al. 2010: the Euler sub-step against the eigenvalues of the discretised modes, the
equilibrium against a dense eigen-solve, the run-time gain check."""

import numpy as np
import pytest

from conncbf.core.estimation import YangEstimator
from conncbf.core.layouts import random_connected
from tests.core.estimation.test_power import R, fiedler_pair, weights


@pytest.fixture(params=[4, 10])
def graph(request):
    return weights(random_connected(request.param, R, seed=request.param))


def test_sub_step_makes_every_discretised_mode_stable(graph):
    est = YangEstimator(rounds=1)
    est.reset(graph, np.random.default_rng(0))
    tau = est.sub_step(graph)
    lams = np.linalg.eigvalsh(np.diag(graph.sum(1)) - graph)
    for lam in lams:
        A = np.array([[-(est.gamma + est.kp * lam), est.ki * lam], [-est.ki * lam, 0.0]])
        assert max(abs(np.linalg.eigvals(np.eye(2) + tau * A))) < 1.0 or lam < 1e-12
        assert abs(1.0 - tau * (est.k2 * lam + est.k3 + est.k1)) < 1.0


def test_equilibrium_is_the_fiedler_pair(graph):
    """At ``y = √(N(1 − k2 λ2/k3)) v2``, ``z = (0, mean y²)`` and the ``w`` with ``ż = 0`` the
    dynamics stay put and every robot reads ``λ̂2,i = λ2`` (dense eigen-solve)."""
    N = graph.shape[0]
    lam2, v2 = fiedler_pair(graph)
    est = YangEstimator(rounds=1)
    est.reset(graph, np.random.default_rng(0))
    z2 = 1.0 - est.k2 * lam2 / est.k3
    y = np.sqrt(N * z2) * v2
    z = np.column_stack([np.zeros(N), np.full(N, (y * y).mean())])
    alpha = np.column_stack([y, y * y])
    L = np.diag(graph.sum(1)) - graph
    w = -est.gamma * np.linalg.pinv(L) @ (alpha - z) / est.ki  # K_I L w = −γ (α − z)
    est._X = np.column_stack([y, z, w])
    X0 = est._X.copy()
    e = est.update(graph)
    np.testing.assert_allclose(est._X, X0, atol=1e-10)
    np.testing.assert_allclose(e.lambda2, lam2, rtol=1e-8)
    assert abs(abs(e.vector @ v2) - 1.0) < 1e-9


def test_gain_condition_is_flagged_when_it_cannot_be_certified():
    sparse = weights(np.array([[0.0, 0.0], [1.9, 0.0], [3.8, 0.0]]))
    dense = weights(np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.3]]))
    est = YangEstimator(rounds=5)
    est.reset(sparse, np.random.default_rng(0))
    assert "gains" not in est.update(sparse).flags.split("+")
    # the dense graph's bound N/(N − 1)·min d_i exceeds k3/k2 chosen for the sparse one
    assert "gains" in est.update(dense).flags.split("+")
