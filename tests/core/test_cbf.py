"""CBF rows: G u must equal the time derivative of h along ẋ = u (finite differences)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from conncbf.core.cbf import (
    Constraints,
    all_pairs,
    below,
    class_k,
    collision_constraints,
    local_constraints,
    spectral_constraints,
)
from conncbf.core.graph import fiedler, low_spectrum_gradients
from conncbf.errors import ParameterError
from tests.helpers import connected_layout


def _hdot_fd(h, x, u, tau=1e-6):
    return (h(x + tau * u) - h(x - tau * u)) / (2 * tau)


@pytest.mark.parametrize("dim", [2, 3])
def test_collision_rows_are_hdot(rng, dim):
    x = rng.normal(size=(6, dim))
    u = rng.normal(size=(6, dim))
    pairs = all_pairs(6)
    c = collision_constraints(x, pairs, d_min=0.3, alpha="linear", gain=2.0)
    hfun = lambda z: np.array([np.sum((z[i] - z[j]) ** 2) - 0.09 for i, j in pairs])  # noqa: E731
    assert np.allclose(c.matrix() @ u.ravel(), _hdot_fd(hfun, x, u), atol=1e-6)
    assert np.allclose(c.h, hfun(x))
    assert np.allclose(c.b, -2.0 * hfun(x))


def test_local_rows_are_hdot(rng):
    x = rng.normal(size=(5, 2))
    u = rng.normal(size=(5, 2))
    pairs = np.array([[0, 1], [1, 3], [2, 4]])
    c = local_constraints(x, pairs, R=3.0, alpha="cubic", gain=0.5)
    hfun = lambda z: np.array([9.0 - np.sum((z[i] - z[j]) ** 2) for i, j in pairs])  # noqa: E731
    assert np.allclose(c.matrix() @ u.ravel(), _hdot_fd(hfun, x, u), atol=1e-6)
    assert np.allclose(c.b, -0.5 * hfun(x) ** 3)


def test_connectivity_row_is_lambda2_dot(rng):
    R = 3.0
    x = connected_layout(rng, 7, 2, R)
    u = rng.normal(size=x.shape)
    low = low_spectrum_gradients(x, R, band=0.0)
    c = spectral_constraints(low.lambdas, low.grads, eps=0.1)
    fd = _hdot_fd(lambda z: fiedler(z, R).lambda2, x, u)
    assert c.m == 1
    assert (c.matrix() @ u.ravel())[0] == pytest.approx(fd, rel=1e-5)
    assert c.h[0] == pytest.approx(fiedler(x, R).lambda2 - 0.1)


def test_class_k():
    h = np.array([-2.0, 0.0, 0.5])
    assert np.allclose(class_k(h, "linear", 3.0), 3 * h)
    assert np.allclose(class_k(h, "cubic", 3.0), 3 * h**3)
    with pytest.raises(ParameterError, match=r"filter\.alpha"):
        class_k(h, "quadratic")
    with pytest.raises(ParameterError, match=r"filter\.gain"):
        class_k(h, "linear", 0.0)


def test_pair_rows_are_the_collision_rows():
    """The implicit rows of large teams are exactly eq. (cbf_collision)'s explicit rows."""
    from conncbf.core.cbf import all_pairs, collision_pair_rows

    rng = np.random.default_rng(5)
    for dim in (2, 3):
        x = rng.uniform(0, 4, size=(12, dim))
        pairs = all_pairs(12)
        c = collision_constraints(x, pairs, 0.3, "cubic", 2.0)
        pr = collision_pair_rows(x, pairs, 0.3, "cubic", 2.0)
        np.testing.assert_allclose(pr.explicit().dense(), c.dense())
        np.testing.assert_allclose(pr.b, c.b)
        u = rng.normal(size=x.shape)
        np.testing.assert_allclose(pr.residual(u), c.residual(u), atol=1e-12)
        idx = np.array([1, 5, 7, 60])
        np.testing.assert_allclose(pr.select(idx).dense(), c.dense()[idx])
        np.testing.assert_allclose(c.select(idx).dense(), c.dense()[idx])
        np.testing.assert_array_equal(pr.select(idx).pairs, pairs[idx])
        # a row by hand: 2 (x_i − x_j)ᵀ(u_i − u_j) + 2 (d² − d_min²)³ for pair (0, 1)
        d = x[0] - x[1]
        assert pr.residual(u)[0] == pytest.approx(2 * d @ (u[0] - u[1]) + 2.0 * (d @ d - 0.09) ** 3)


def test_dense_sums_repeated_entries_like_scipy(rng):
    """``Constraints.dense`` against SciPy's COO → dense conversion (repeated entries summed)."""
    m, n_vars = 3, 7
    rows = rng.integers(0, m, 20)
    cols = rng.integers(0, n_vars, 20)  # 20 entries in 21 slots: some repeat
    vals = rng.standard_normal(20)
    c = Constraints("collision", rows, cols, vals, np.zeros(m), np.zeros(m), n_vars)
    expect = sp.coo_matrix((vals, (rows, cols)), shape=(m, n_vars)).toarray()
    assert len(set(zip(rows.tolist(), cols.tolist()))) < 20
    np.testing.assert_allclose(c.dense(), expect, rtol=0, atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_violated_and_select_against_the_dense_block(seed):
    """``Constraints.violated`` and :func:`below` against ``G u − b < −rtol (1 + |b|)`` of the dense matrix (repeated
    entries summed; minus the rows skipped) and ``select`` against the dense rows picked, on a
    random COO block with unsorted, repeated entries."""
    rng = np.random.default_rng(seed)
    m, n, nnz = 12, 7, 40
    c = Constraints("test", rng.integers(0, m, nnz), rng.integers(0, n, nnz), rng.normal(size=nnz),
                    rng.normal(size=m), rng.normal(size=m), n, rng.integers(0, 5, (m, 2)))
    G = np.zeros((m, n))
    np.add.at(G, (c.rows, c.cols), c.vals)
    for _ in range(20):
        u = rng.normal(size=n)
        bad = np.flatnonzero(G @ u - c.b < -1e-9 * (1.0 + np.abs(c.b)))
        skip = np.sort(rng.choice(m, size=3, replace=False))
        np.testing.assert_array_equal(c.violated(u, 1e-9, skip), np.setdiff1d(bad, skip))
        np.testing.assert_array_equal(c.violated(u, 1e-9), bad)
        # the NumPy form of the rule (implicit pair rows, local edges) on the same residuals
        np.testing.assert_array_equal(np.flatnonzero(below(c.residual(u), c.b, 1e-9)), bad)
        pick = np.sort(rng.choice(m, size=5, replace=False))
        sel = c.select(pick)
        np.testing.assert_allclose(sel.dense(), G[pick], atol=1e-14)
        np.testing.assert_array_equal(sel.b, c.b[pick])
        np.testing.assert_array_equal(sel.pairs, c.pairs[pick])
    assert c.select(np.zeros(0, dtype=np.intp)).m == 0
