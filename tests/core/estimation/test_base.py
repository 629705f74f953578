"""The exact estimate against an independent dense eigen-solve."""

import numpy as np
import pytest

from conncbf.core.estimation import exact_estimate, neighbourhood_quotients
from conncbf.core.graph import GraphState, default_sigma
from tests.helpers import connected_layout


@pytest.mark.parametrize("N", [4, 10])
def test_exact_estimate_is_the_dense_fiedler_pair(N):
    R = 2.0
    x = connected_layout(np.random.default_rng(N), N, 2, R)
    sig = default_sigma(R)
    est = exact_estimate(GraphState(x, R, sig))
    d2 = ((x[:, None] - x[None]) ** 2).sum(-1)
    A = np.where((d2 <= R * R) & (d2 > 0), np.exp((R * R - d2) ** 2 / sig) - 1.0, 0.0)
    vals, vecs = np.linalg.eigh(np.diag(A.sum(1)) - A)
    assert np.allclose(est.lambda2, vals[1], rtol=1e-10)
    assert abs(abs(est.vector @ vecs[:, 1]) - 1.0) < 1e-9
    assert est.exact  # the per-robot QPs then split the centralized condition (docs/design.md#per-robot-qps)


def _weights(x, R, sig):
    d2 = ((x[:, None] - x[None]) ** 2).sum(-1)
    return np.where((d2 <= R * R) & (d2 > 0), np.exp((R * R - d2) ** 2 / sig) - 1.0, 0.0)


@pytest.mark.parametrize("N", [4, 9, 45])
def test_neighbourhood_quotients_term_by_term(N):
    """Robot i's quotient Σ_{j∈N̄i} w_ij v_j (Lv)_j / Σ_{j∈N̄i} w_ij v_j² (own weight 1), written
    out with loops over eq. (weight), for a random vector; and λ for every robot at an
    eigenvector (the dense eigen-solve's v2 and v_N)."""
    R = 2.0
    sig = default_sigma(R)
    x = connected_layout(np.random.default_rng(N + 1), N, 2, R)
    st = GraphState(x, R, sig)
    A = _weights(x, R, sig)
    v = np.random.default_rng(0).standard_normal(N)
    Lv = [sum(A[i, j] * (v[i] - v[j]) for j in range(N)) for i in range(N)]
    expect = []
    for i in range(N):
        num = v[i] * Lv[i] + sum(A[i, j] * v[j] * Lv[j] for j in range(N))
        den = v[i] ** 2 + sum(A[i, j] * v[j] ** 2 for j in range(N))
        expect.append(num / den if num > 0 else 0.0)
    np.testing.assert_allclose(neighbourhood_quotients(st, v), expect, rtol=1e-12, atol=1e-14)
    vals, vecs = np.linalg.eigh(np.diag(A.sum(1)) - A)
    for k in (1, N - 1):
        np.testing.assert_allclose(neighbourhood_quotients(st, vecs[:, k]), vals[k], rtol=1e-9)
