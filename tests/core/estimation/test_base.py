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


@pytest.mark.parametrize("seed", range(6))
def test_ritz_pair_is_the_generalized_eigenproblem(seed):
    """``ritz_pair`` against scipy's generalized eigensolver of ``H c = θ G c`` (G positive
    definite, H any 2 × 2 with real eigenvalues of G⁻¹H): both values and a null vector of
    ``H − θ1 G`` and of ``H − θ2 G``."""
    import scipy.linalg

    from conncbf.core.estimation.base import ritz_pair

    rng = np.random.default_rng(seed)
    B = rng.standard_normal((2, 2))
    G = B @ B.T + 0.1 * np.eye(2)
    M = rng.standard_normal((2, 2))
    H = G @ M @ np.diag(rng.uniform(0.1, 2.0, 2)) @ np.linalg.inv(M)  # G⁻¹H similar to a diagonal
    t1, t2, c0, c1, d0, d1, ok = ritz_pair(G[0, 0], G[0, 1], G[1, 1], H[0, 0], H[0, 1], H[1, 0], H[1, 1])
    ref = np.sort(scipy.linalg.eigvals(H, G).real)
    assert ok and np.allclose([t1, t2], ref, rtol=1e-9)
    for t, c in ((t1, (c0, c1)), (t2, (d0, d1))):
        assert np.linalg.norm((H - t * G) @ np.array(c)) <= 1e-9 * np.linalg.norm(H)


def _local_pencils(A, V, L):
    """Robot i's pencil written out: sums over N̄i (itself weight 1, neighbours a_ij) of
    V_j V_jᵀ and V_j (LV)_jᵀ."""
    N = A.shape[0]
    LV = L @ V
    out = []
    for i in range(N):
        w = A[i].copy()
        w[i] = 1.0
        G = sum(w[j] * np.outer(V[j], V[j]) for j in range(N) if w[j] > 0)
        H = sum(w[j] * np.outer(V[j], LV[j]) for j in range(N) if w[j] > 0)
        out.append((G, H, int((w > 0).sum())))
    return out


@pytest.mark.parametrize("N", [5, 9, 30])
def test_neighbourhood_ritz_values_read_the_eigenvalues_of_any_basis_of_an_eigenspace(N):
    """A basis ``V = [v2 v3] M`` (any invertible M) of the span of two eigenvectors of the dense
    eigen-solve: every robot's pencil, written out with loops, has the eigenvalues λ2 and λ3
    (scipy's generalized solver), whatever M -- where the iterate's own quotient (V's first
    column) reads a mix; and ``neighbourhood_quotients(st, V)`` is min(θ1, that quotient) at every
    robot of three or more (the pencil of a leaf fits any basis), the quotient elsewhere."""
    import scipy.linalg

    R = 2.0
    sig = default_sigma(R)
    x = connected_layout(np.random.default_rng(N + 7), N, 2, R)
    st = GraphState(x, R, sig)
    A = _weights(x, R, sig)
    L = np.diag(A.sum(1)) - A
    vals, vecs = np.linalg.eigh(L)
    M = np.array([[0.8, 0.6], [-0.3, 1.1]])
    V = vecs[:, 1:3] @ M
    got = neighbourhood_quotients(st, V)
    mixed = False
    for i, (G, H, n) in enumerate(_local_pencils(A, V, L)):
        theta = np.sort(scipy.linalg.eigvals(H, G).real)
        assert np.allclose(theta, vals[1:3], rtol=1e-7)
        q = H[0, 0] / G[0, 0]
        mixed |= abs(q - vals[1]) > 1e-3 * vals[1]
        want = min(theta[0], q) if n >= 3 else q
        assert got[i] == pytest.approx(max(want, 0.0), rel=1e-9)
    assert mixed  # the one-vector reading of this basis errs somewhere: the test can tell them apart


@pytest.mark.parametrize("N", [6, 20])
def test_team_ritz_value_is_rayleigh_ritz_on_the_dense_laplacian(N):
    """``team_ritz_value`` against scipy's symmetric generalized solver of ``(VᵀLV, VᵀV)`` with
    L built from eq. (weight) in the test: a random basis; at a basis of [v2 v3] (any mixing) it
    is λ2; on a graph moved by δ it errs by O(δ²) (halving δ quarters the error, within 20 %)."""
    import scipy.linalg

    from conncbf.core.estimation import team_ritz_value

    R = 2.0
    sig = default_sigma(R)
    rng = np.random.default_rng(N)
    x = connected_layout(rng, N, 2, R)
    A = _weights(x, R, sig)
    L = np.diag(A.sum(1)) - A
    V = rng.standard_normal((N, 2))
    want = scipy.linalg.eigh(V.T @ L @ V, V.T @ V, eigvals_only=True)[0]
    assert team_ritz_value(GraphState(x, R, sig), V) == pytest.approx(want, rel=1e-10)
    vals, vecs = np.linalg.eigh(L)
    E = vecs[:, 1:3] @ np.array([[0.8, 0.6], [-0.3, 1.1]])
    assert team_ritz_value(GraphState(x, R, sig), E) == pytest.approx(vals[1], rel=1e-10)
    step = rng.standard_normal(x.shape)
    errs = []
    for delta in (1e-2, 5e-3):
        y = x + delta * step
        Ay = _weights(y, R, sig)
        lam2 = np.linalg.eigvalsh(np.diag(Ay.sum(1)) - Ay)[1]
        errs.append(team_ritz_value(GraphState(y, R, sig), E) - lam2)
    assert errs[0] >= 0.0 and errs[1] >= 0.0  # Courant–Fischer: E ⟂ 1
    assert 0.2 <= errs[1] / errs[0] <= 0.3


@pytest.mark.parametrize("N", [6, 20])
def test_team_ritz_pair_and_its_gradient(N):
    """``team_ritz``: both Ritz values and vectors against scipy's generalized solver of
    ``(VᵀLV, VᵀV)`` (L from eq. (weight) in the test), the vectors orthonormal; θ1's gradient
    at fixed V, central finite differences of θ1 on the moved graphs, equals eq. (der_conn)'s
    form of its vector (the generalized Hellmann–Feynman identity the filter's row relies on);
    one vector: its Rayleigh quotient and unit vector."""
    import scipy.linalg

    from conncbf.core.estimation import estimated_gradient, team_ritz

    R = 2.0
    sig = default_sigma(R)
    rng = np.random.default_rng(100 + N)
    x = connected_layout(rng, N, 2, R)
    A = _weights(x, R, sig)
    L = np.diag(A.sum(1)) - A
    V = rng.standard_normal((N, 2))
    st = GraphState(x, R, sig)
    got = team_ritz(st, V)
    theta, C = scipy.linalg.eigh(V.T @ L @ V, V.T @ V)
    assert (got.theta1, got.theta2) == pytest.approx(tuple(theta), rel=1e-10)
    for v, c in ((got.vector1, C[:, 0]), (got.vector2, C[:, 1])):
        w = V @ c
        assert abs(v @ w) / np.linalg.norm(w) == pytest.approx(1.0, abs=1e-10)
    assert np.linalg.norm(got.vector1) == pytest.approx(1.0) and abs(got.vector1 @ got.vector2) < 1e-10
    h = 1e-6
    fd = np.zeros_like(x)
    for i in range(N):
        for a in range(2):
            xp, xm = x.copy(), x.copy()
            xp[i, a] += h
            xm[i, a] -= h
            Lp = np.diag(_weights(xp, R, sig).sum(1)) - _weights(xp, R, sig)
            Lm = np.diag(_weights(xm, R, sig).sum(1)) - _weights(xm, R, sig)
            tp = scipy.linalg.eigh(V.T @ Lp @ V, V.T @ V, eigvals_only=True)[0]
            tm = scipy.linalg.eigh(V.T @ Lm @ V, V.T @ V, eigvals_only=True)[0]
            fd[i, a] = (tp - tm) / (2 * h)
    np.testing.assert_allclose(estimated_gradient(st, got.vector1), fd, atol=1e-6 * np.abs(fd).max())
    one = team_ritz(st, V[:, 0])
    assert one.theta1 == pytest.approx(V[:, 0] @ L @ V[:, 0] / (V[:, 0] @ V[:, 0]), rel=1e-10)
    assert one.vector2 is None and np.linalg.norm(one.vector1) == pytest.approx(1.0)


def test_coefficients_of_any_basis_are_the_laplacian_derivative():
    """``GraphState.coefficients_of(V)``: ``C[a, b] = v_aᵀ (∂L/∂x) v_b`` for an orthonormal V
    that is no eigenbasis, against central differences of the dense Laplacian of eq. (weight)."""
    R = 2.0
    sig = default_sigma(R)
    rng = np.random.default_rng(5)
    x = connected_layout(rng, 8, 2, R)
    V, _ = np.linalg.qr(rng.standard_normal((8, 2)))
    C = GraphState(x, R, sig).coefficients_of(V)
    h = 1e-6
    for i in range(8):
        for a in range(2):
            xp, xm = x.copy(), x.copy()
            xp[i, a] += h
            xm[i, a] -= h
            dL = ((np.diag(_weights(xp, R, sig).sum(1)) - _weights(xp, R, sig))
                  - (np.diag(_weights(xm, R, sig).sum(1)) - _weights(xm, R, sig))) / (2 * h)
            np.testing.assert_allclose(C[:, :, 2 * i + a], V.T @ dL @ V, atol=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_topology_flags_are_the_changed_links(seed):
    """``joined`` iff some link of the new adjacency is not in the old one, ``lost-edge`` iff the
    reverse (set differences of the links ``a_ij > 0``); none at a first update."""
    from conncbf.core.estimation.base import topology_flags

    rng = np.random.default_rng(seed)
    A, B = (np.triu(rng.uniform(0.1, 1.0, (5, 5)) * (rng.random((5, 5)) < 0.5), 1) for _ in range(2))
    A, B = A + A.T, B + B.T
    if seed == 0:
        B = A * 0.5  # the same links, other weights
    la = {(i, j) for i in range(5) for j in range(5) if A[i, j] > 0}
    lb = {(i, j) for i in range(5) for j in range(5) if B[i, j] > 0}
    want = "+".join(f for f, on in (("joined", bool(lb - la)), ("lost-edge", bool(la - lb))) if on)
    assert topology_flags(A, B) == want
    assert topology_flags(None, B) == ""


def test_estimate_spread_over_the_robots_with_an_estimate():
    """min, max and max |λ̂ − λ2| over the finite estimates; the error inf when some robot has
    none; NaN, NaN, inf when no robot has one."""
    from conncbf.core.estimation import estimate_spread

    lam = np.array([0.3, 0.1, 0.25])
    assert estimate_spread(lam, 0.2) == (0.1, 0.3, pytest.approx(0.1))
    lo, hi, err = estimate_spread(np.array([np.nan, 0.4, 0.2]), 0.3)
    assert (lo, hi, err) == (0.2, 0.4, np.inf)
    lo, hi, err = estimate_spread(np.full(3, np.nan), 0.3)
    assert np.isnan(lo) and np.isnan(hi) and err == np.inf
