"""The exact estimate against an independent dense eigen-solve."""

import numpy as np
import pytest

from conncbf.core.estimation import exact_estimate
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
