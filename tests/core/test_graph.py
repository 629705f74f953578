"""Graph maths against independent references: networkx, finite differences, closed forms."""

from __future__ import annotations

import math
import warnings

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from conncbf.core.graph import (
    default_sigma,
    edge_sum,
    edge_weights,
    fiedler,
    lambda2_gradient,
    lambda2_value,
    laplacian,
    low_spectrum_gradients,
)
from conncbf.errors import ParameterError
from tests.helpers import connected_layout


def test_weight_formula_and_normalisation():
    R = 3.0
    x = np.array([[0.0, 0.0], [0.0, 1e-9], [1.7, 0.0], [10.0, 0.0]])
    A = edge_weights(x, R)
    # a(0) = 1 with sigma = R^4/ln 2; closed form at d = 1.7; beyond R exactly 0
    assert A[0, 1] == pytest.approx(1.0, abs=1e-12)
    assert A[0, 2] == pytest.approx(math.exp((R**2 - 1.7**2) ** 2 / default_sigma(R)) - 1)
    assert A[0, 3] == 0.0 and A[2, 3] == 0.0
    assert np.all(np.diag(A) == 0) and np.allclose(A, A.T)
    assert A.max() <= 1.0 + 1e-12


def test_far_pairs_do_not_overflow():
    x = np.array([[0.0, 0.0], [1.0, 0.0], [1e6, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        A = edge_weights(x, 2.0)  # exp((R² − d²)²/σ) at d = 1e6 would overflow
    assert A[0, 2] == 0.0


def test_laplacian_properties(rng):
    x = connected_layout(rng, 12, 2, 2.0)
    L = laplacian(edge_weights(x, 2.0))
    assert np.allclose(L.sum(axis=1), 0.0)
    assert np.allclose(L, L.T)
    assert np.all(np.linalg.eigvalsh(L) > -1e-12)


def _nx_lambda2(x: np.ndarray, R: float) -> float:
    A = edge_weights(x, R)
    G = nx.from_numpy_array(A)
    return nx.algebraic_connectivity(G, weight="weight", method="tracemin_lu", tol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("n", [3, 5, 10, 25, 60])
def test_lambda2_against_networkx(n, dim):
    rng = np.random.default_rng(n * 10 + dim)
    R = 2.5
    x = connected_layout(rng, n, dim, R)
    lam, v = fiedler(x, R)
    assert lam == pytest.approx(_nx_lambda2(x, R), rel=1e-7, abs=1e-10)
    assert np.linalg.norm(v) == pytest.approx(1.0)
    L = laplacian(edge_weights(x, R))
    assert np.allclose(L @ v, lam * v, atol=1e-9)


def test_dense_and_sparse_agree():
    rng = np.random.default_rng(7)
    x = connected_layout(rng, 200, 2, 2.5)
    d = lambda2_gradient(x, 2.5, method="dense")
    s = lambda2_gradient(x, 2.5, method="sparse")
    assert s.lambda2 == pytest.approx(d.lambda2, rel=1e-8)
    assert np.allclose(s.grad, d.grad, atol=1e-8 * np.abs(d.grad).max())


def _fd_gradient(x: np.ndarray, R: float, h: float = 1e-6, method: str = "auto") -> np.ndarray:
    g = np.zeros_like(x)
    for i in range(x.shape[0]):
        for k in range(x.shape[1]):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += h
            xm[i, k] -= h
            g[i, k] = (fiedler(xp, R, method=method).lambda2 - fiedler(xm, R, method=method).lambda2) / (2 * h)
    return g


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", range(4))
def test_gradient_against_finite_differences(seed, dim):
    rng = np.random.default_rng(seed)
    R = 3.0
    x = connected_layout(rng, 8, dim, R)
    res = lambda2_gradient(x, R)
    assert not res.degenerate
    fd = _fd_gradient(x, R)
    rel = np.linalg.norm(res.grad - fd) / np.linalg.norm(fd)
    assert rel <= 1e-5


def test_gradient_sparse_path_against_finite_differences():
    rng = np.random.default_rng(3)
    x = connected_layout(rng, 160, 2, 2.5)
    res = lambda2_gradient(x, 2.5, method="sparse")
    # FD on a few coordinates (the whole gradient would take 320 eigen-solves twice)
    for i in [0, 17, 80, 159]:
        for k in range(2):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += 1e-6
            xm[i, k] -= 1e-6
            fd = (fiedler(xp, 2.5, method="dense").lambda2 - fiedler(xm, 2.5, method="dense").lambda2) / 2e-6
            assert res.grad[i, k] == pytest.approx(fd, rel=1e-4, abs=1e-9)


def test_far_pairs_contribute_nothing_to_the_gradient():
    """A robot beyond R of robot 0 must not enter ∂λ2/∂x_0 (the public C++ code's bug)."""
    R = 2.0
    x = np.array([[0.0, 0.0], [1.5, 0.0], [3.2, 0.0], [3.2, 1.0]])  # robot 0 only sees robot 1
    g = lambda2_gradient(x, R).grad
    fd = _fd_gradient(x, R)
    assert np.allclose(g, fd, atol=1e-7)
    # the buggy all-pairs sum differs: check our value is not it
    _, v = fiedler(x, R)
    sig = default_sigma(R)
    buggy0 = np.zeros(2)
    for j in range(1, 4):
        s = R**2 - np.sum((x[0] - x[j]) ** 2)
        buggy0 += -(4 / sig) * s * np.exp(s * s / sig) * (v[0] - v[j]) ** 2 * (x[0] - x[j])
    assert not np.allclose(buggy0, g[0], atol=1e-6)


def test_repeated_lambda2_is_flagged_not_crashing():
    # equilateral triangle: complete graph with equal weights, λ2 = λ3
    x = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, math.sqrt(3) / 2]])
    res = lambda2_gradient(x, 2.0)
    assert res.degenerate
    assert np.all(np.isfinite(res.grad))
    low = low_spectrum_gradients(x, 2.0, band=1e-6)
    assert low.degenerate and len(low.lambdas) == 2


def test_low_spectrum_gradients_each_match_finite_differences():
    rng = np.random.default_rng(11)
    R = 3.0
    x = connected_layout(rng, 7, 2, R)
    low = low_spectrum_gradients(x, R, band=10.0, k_max=3)
    assert len(low.lambdas) == 3
    L = lambda z: np.linalg.eigvalsh(laplacian(edge_weights(z, R)))  # noqa: E731
    for m, k in enumerate([1, 2, 3]):
        fd = np.zeros_like(x)
        for i in range(x.shape[0]):
            for c in range(2):
                xp, xm = x.copy(), x.copy()
                xp[i, c] += 1e-6
                xm[i, c] -= 1e-6
                fd[i, c] = (L(xp)[k] - L(xm)[k]) / 2e-6
        assert low.lambdas[m] == pytest.approx(L(x)[k])
        assert np.linalg.norm(low.grads[m] - fd) <= 1e-5 * np.linalg.norm(fd)


@pytest.mark.parametrize(
    "x, R, name",
    [
        (np.zeros((1, 2)), 1.0, "robots.n"),
        (np.array([[0.0, np.nan], [1.0, 0.0]]), 1.0, "x"),
        (np.array([[0.0, np.inf], [1.0, 0.0]]), 1.0, "x"),
        (np.zeros((2, 2)), 0.0, "robots.R"),
        (np.zeros((2, 2)), -1.0, "robots.R"),
    ],
)
def test_bad_input_names_the_parameter(x, R, name):
    with pytest.raises(ParameterError) as e:
        fiedler(x, R)
    assert e.value.name == name


@pytest.mark.parametrize("dim", [2, 3])
def test_banded_shifted_inverse_solves_the_shifted_laplacian(dim):
    """The sparse path's banded Cholesky operator against a direct solve of (L + shift·I)."""
    from conncbf.core.graph import SHIFT, _shifted_inverse, pair_weights, pairs_within

    rng = np.random.default_rng(11 + dim)
    R = 2.5
    x = connected_layout(rng, 180, dim, R)
    p = pairs_within(x, R, sort=False)
    w = pair_weights(p.d2, R, default_sigma(R))
    op = _shifted_inverse(p, w, x)
    assert op is not None
    L = laplacian(edge_weights(x, R)) + SHIFT * np.eye(len(x))
    B = rng.normal(size=(len(x), 3))
    np.testing.assert_allclose(L @ op.matmat(B), B, atol=1e-9 * np.abs(B).max())
    np.testing.assert_allclose(L @ op.matvec(B[:, 0]), B[:, 0], atol=1e-9)
    assert _shifted_inverse(p, w, None) is None  # no positions: ARPACK factorises itself


@pytest.mark.parametrize("dim", [2, 3])
def test_low_spectrum_sparse_path_against_dense(dim):
    rng = np.random.default_rng(40 + dim)
    x = connected_layout(rng, 220, dim, 2.5)
    d = low_spectrum_gradients(x, 2.5, band=0.05, k_max=4, method="dense")
    s = low_spectrum_gradients(x, 2.5, band=0.05, k_max=4, method="sparse")
    np.testing.assert_allclose(s.lambdas, d.lambdas, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(s.grads, d.grads, atol=1e-7 * np.abs(d.grads).max())


@pytest.mark.parametrize("N, r", [(30, 1.3), (200, 2.5), (200, 0.0)])
def test_pairs_within_dense_and_kdtree_agree_with_brute_force(N, r, monkeypatch):
    """Both branches of the one "pairs within r" give the brute-force pair set, sorted."""
    import conncbf.core.graph as graph

    x = np.random.default_rng(N).uniform(0, 10, size=(N, 2))
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    i, j = np.triu_indices(N, 1)
    brute = np.stack([i, j], 1)[d[i, j] <= r]
    for threshold in (0, 10_000):  # force kd-tree, force dense
        monkeypatch.setattr(graph, "PAIRS_DENSE_MAX_N", threshold)
        assert np.array_equal(graph.edges(x, r), brute)
        unsorted = graph.edges(x, r, sort=False)
        assert np.array_equal(unsorted[np.lexsort((unsorted[:, 1], unsorted[:, 0]))], brute)
        p = graph.pairs_within(x, r)
        assert np.allclose(np.sqrt(p.d2), d[p.i, p.j])


def test_eigh_subset_falls_back_when_mrrr_fails(monkeypatch):
    """LAPACK's MRRR (driver evr) can fail with "Internal Error" (seen on disconnected teams):
    the low eigenpairs then come from evx / evd and equal numpy's."""
    import scipy.linalg

    from conncbf.core import graph

    rng = np.random.default_rng(3)
    A = rng.uniform(0, 1, (7, 7))
    A = np.triu(A, 1) + np.triu(A, 1).T
    L = np.diag(A.sum(axis=1)) - A
    real = scipy.linalg.eigh

    def failing(a, *args, driver=None, **kw):
        if driver == "evr":
            raise np.linalg.LinAlgError("Internal Error.")
        return real(a, *args, driver=driver, **kw)

    monkeypatch.setattr(scipy.linalg, "eigh", failing)
    ref = np.linalg.eigvalsh(L)[:3]
    vals, vecs = graph.eigh_subset(L, 2)
    assert np.allclose(vals, ref, atol=1e-12)
    assert np.allclose(L @ vecs, vecs * vals, atol=1e-10)
    # and the fast path's own fallback (LAPACK info != 0) goes the same way
    monkeypatch.setattr(scipy.linalg.lapack, "dsyevr", lambda *a, **k: (None, None, 0, None, 1))
    vals2, _ = graph.eigh_lowest(L, 2)
    assert np.allclose(vals2, ref, atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_rate_bound_bounds_every_eigenvalue_rate(seed):
    """``GraphState.rate_bound(U)`` ≥ |dλ_k/dt| for every eigenvalue and inputs with ‖u_i‖ ≤ U:
    central differences of the eigenvalues of the dense Laplacian (numpy ``eigvalsh``, written out
    here) along random inputs, some scaled to the bound's worst case (every robot at speed U)."""
    from conncbf.core.graph import GraphState, default_sigma

    rng = np.random.default_rng(seed)
    N, n, R = 7, 2 + seed % 2, 2.5
    x = rng.uniform(0.0, 2.5, size=(N, n))
    sig = default_sigma(R)

    def eigs(y):
        A = np.zeros((N, N))
        for a in range(N):
            for b in range(a + 1, N):
                d2 = float(np.sum((y[a] - y[b]) ** 2))
                if d2 <= R * R:
                    A[a, b] = A[b, a] = np.expm1((R * R - d2) ** 2 / sig)
        return np.linalg.eigvalsh(np.diag(A.sum(axis=1)) - A)

    U = 1.3
    B = GraphState(x, R, sig, N - 1).rate_bound(U)
    assert B > 0
    worst = 0.0
    for _ in range(40):
        u = rng.normal(size=(N, n))
        u = U * u / np.linalg.norm(u, axis=1, keepdims=True) * (1.0 if rng.random() < 0.5 else rng.random())
        tau = 1e-6
        rate = np.abs(eigs(x + tau * u) - eigs(x - tau * u)) / (2 * tau)
        worst = max(worst, float(rate.max()))
    assert worst <= B
    assert worst >= 0.05 * B  # the bound is not vacuous on these states


# ------------------------------------------------------------------ properties (hypothesis)


#: layouts of 2..7 robots in a 6 m square (R = 4: connected or not, sparse or complete)
LAYOUTS = st.integers(2, 7).flatmap(
    lambda n: arrays(np.float64, (n, 2), elements=st.floats(0.0, 6.0, allow_nan=False, allow_infinity=False))
)


@settings(max_examples=40, deadline=None)
@given(LAYOUTS)
def test_lambda2_between_zero_and_n_times_the_largest_weight(x):
    """0 ≤ λ2 ≤ N·max a_ij (Fiedler: λ2 ≤ N/(N−1)·min degree ≤ N·max weight), with λ2 = 0 when
    the graph has no edge at all."""
    R = 4.0
    lam = fiedler(x, R).lambda2
    A = edge_weights(x, R)
    assert -1e-9 <= lam <= x.shape[0] * A.max() + 1e-9
    # and against numpy's dense eigenvalues of D - A (independent of GraphState's solvers)
    assert lam == pytest.approx(np.linalg.eigvalsh(np.diag(A.sum(1)) - A)[1], abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_edge_sum_against_a_dense_oracle(data):
    """edge_sum (its compiled paths for one vector, m = 1, and for m vectors) equals the sum
    written out pair by pair: pair p adds c_p diff_p D[p,k] D[p,l] to robot i_p, subtracts it from j_p."""
    N = data.draw(st.integers(2, 6))
    n = data.draw(st.integers(1, 3))
    m = data.draw(st.integers(1, 3))
    i, j = np.triu_indices(N, 1)
    keep = np.array(data.draw(st.lists(st.booleans(), min_size=i.size, max_size=i.size)), bool)
    i, j = i[keep], j[keep]
    P = i.size
    fl = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
    c = data.draw(arrays(np.float64, (P,), elements=fl))
    D = data.draw(arrays(np.float64, (P, m), elements=fl))
    diff = data.draw(arrays(np.float64, (P, n), elements=fl))
    want = np.zeros((m, m, N * n))
    for p in range(P):
        term = c[p] * np.einsum("k,l,d->kld", D[p], D[p], diff[p])
        want[:, :, i[p] * n:(i[p] + 1) * n] += term
        want[:, :, j[p] * n:(j[p] + 1) * n] -= term
    np.testing.assert_allclose(edge_sum(i, j, c, D, diff, N), want, atol=1e-12, rtol=1e-12)


@pytest.mark.parametrize("N, spread, seed", [(2, 3.0, 0), (7, 6.0, 0), (40, 14.0, 0), (40, 10.0, 1), (40, 8.0, 2),
                                             (40, 30.0, 0), (70, 20.0, 0)])
def test_lambda2_value_against_a_dense_eigvalsh(N, spread, seed):
    """λ2 alone (no eigenvectors; dense for N ≤ 60, else the eigenpair path) against numpy
    ``eigvalsh`` of the Laplacian of eq. (weight) written out here, connected or not (spread 30:
    a disconnected team, λ2 = 0 up to round-off, clipped at 0)."""
    R = 4.0
    x = np.random.default_rng(N + 100 * seed).uniform(0.0, spread, size=(N, 2))
    sig = R**4 / math.log(2)
    d2 = ((x[:, None] - x[None]) ** 2).sum(-1)
    A = np.where(d2 <= R * R, np.expm1(np.clip(R * R - d2, 0.0, None) ** 2 / sig), 0.0)
    np.fill_diagonal(A, 0.0)
    ref = max(float(np.linalg.eigvalsh(np.diag(A.sum(1)) - A)[1]), 0.0)
    got = lambda2_value(x, R)
    assert got >= 0.0
    assert got == pytest.approx(ref, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("layout", ["square", "hexagon", "grid", "pair", "coincident"])
def test_lambda2_value_at_a_repeated_eigenvalue(layout):
    """Symmetric layouts where λ2 = λ3 (square, hexagon, grid: the bisection must return the
    double eigenvalue, not λ4), two robots (no reflector at all) and robots on one spot (equal
    weights everywhere): against numpy ``eigvalsh``, and against the pair's closed form
    ``λ2 = 2 a`` for two robots."""
    R = 4.0
    sig = R**4 / math.log(2)

    def ring(k: int, r: float) -> np.ndarray:
        a = 2 * np.pi * np.arange(k) / k
        return r * np.stack([np.cos(a), np.sin(a)], 1)

    grid = np.stack(np.meshgrid(np.arange(3.0), np.arange(3.0)), -1).reshape(-1, 2) * 1.5
    x = {"square": ring(4, 2.0), "hexagon": ring(6, 2.5), "grid": grid, "pair": np.array([[0.0, 0.0], [3.0, 1.0]]),
         "coincident": np.zeros((5, 2))}[layout]
    d2 = ((x[:, None] - x[None]) ** 2).sum(-1)
    A = np.where(d2 <= R * R, np.expm1(np.clip(R * R - d2, 0.0, None) ** 2 / sig), 0.0)
    np.fill_diagonal(A, 0.0)
    ev = np.linalg.eigvalsh(np.diag(A.sum(1)) - A)
    got = lambda2_value(x, R)
    assert got == pytest.approx(ev[1], rel=1e-12, abs=1e-12)
    if layout == "pair":
        assert got == pytest.approx(2.0 * math.expm1((R * R - 10.0) ** 2 / sig), rel=1e-14)
    if layout in ("square", "hexagon", "grid"):
        assert ev[2] - ev[1] < 1e-9 * ev[1]  # the layout does repeat λ2


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_a_state_solves_its_spectrum_once_and_only_when_read(monkeypatch, method):
    """The pairs, weights and slopes come at construction; the eigen-solve on the first read of
    the spectrum (a checked state whose input is rejected never needs it), once, with the
    eigenvalues of an independently built Laplacian."""
    import conncbf.core.graph as g

    R = 2.0
    x = connected_layout(np.random.default_rng(3), 30, 2, R)
    calls = []
    for name in ("eigh_lowest", "_sparse_eigs"):
        real = getattr(g, name)
        monkeypatch.setattr(g, name, lambda *a, _real=real, _n=name, **k: calls.append(_n) or _real(*a, **k))
    st = g.GraphState(x, R, g.default_sigma(R), 2, method)
    assert st.pairs.i.size and st.w.size and calls == []
    lam2, vals, vecs, deg = st.lambda2, st.vals, st.vecs, st.degenerate
    assert len(calls) == 1 and vecs.shape == (30, 3) and isinstance(deg, bool)
    d2 = ((x[:, None] - x[None]) ** 2).sum(-1)
    A = np.where(d2 <= R * R, np.exp((R * R - d2) ** 2 / g.default_sigma(R)) - 1.0, 0.0)
    np.fill_diagonal(A, 0.0)
    ref = np.linalg.eigvalsh(np.diag(A.sum(1)) - A)[:3]
    np.testing.assert_allclose(vals, ref, atol=1e-8)
    assert lam2 == pytest.approx(ref[1], abs=1e-8)
