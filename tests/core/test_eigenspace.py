"""The eigenspace (crossing) LMI of docs/design.md#eigenvalue-crossings against independent computations.

Independent references built here, not in conncbf: a dense Laplacian from the paper's weight
formula (eq. weight), central finite differences of ``Vᵀ L(x) V``, cvxpy SDPs (its own PSD
packing), the full N × N matrix-CBF, and closed-form projections onto one half-space.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conncbf.core import eigenspace as es
from conncbf.core.cbf import Constraints, spectral_constraints
from conncbf.core.control import FilterParams
from conncbf.core.control.safety_filter import lmi_block
from conncbf.core.graph import DENSE_MAX_N, low_spectrum_gradients
from conncbf.core.qp import solve_qp


def solve_lmi(u_des, C, lams, eps, alpha="linear", gain=1.0, extra_rows=None, cone="auto", tol=1e-10):
    """eq. (qp) with the LMI (m ≥ 2) or, m = 1, the paper's row, and optional rows ``G u ≥ b``
    (``(G, b)`` dense or ``(rows, cols, vals, b)``), by the filter's own QP front-end with Clarabel:
    ``(u, solver status, λ_min(M(u)), cone used)``."""
    p = FilterParams(eps=eps, alpha=alpha, gain=gain)
    nu = C.shape[2]
    blocks = []
    if extra_rows is not None:
        if len(extra_rows) == 2:
            G, b = extra_rows
            r, c = np.nonzero(G)
            extra_rows = (r, c, G[r, c], b)
        r, c, v, b = extra_rows
        blocks.append(Constraints("collision", np.asarray(r), np.asarray(c), np.asarray(v, float), np.asarray(b, float), np.zeros(len(b)), nu))
    cones = ()
    if C.shape[0] == 1:
        blocks.append(spectral_constraints(np.atleast_1d(lams), C[0, 0][None, :], eps, alpha, gain))
        kind = "row"
    else:
        blk = lmi_block(C, lams, p, cone="psd" if cone == "psd" else None)
        cones, kind = (blk,), blk.cone
    res = solve_qp(np.reshape(u_des, (-1, 1)), blocks, cones=cones, tol=tol, solver="clarabel")
    u = res.u.ravel()
    min_eig = float(np.linalg.eigvalsh(es.eigenspace_matrix(C, lams, eps, u, alpha, gain))[0])
    return SimpleNamespace(u=u, status=res.solver_status, min_eig=min_eig, cone=kind)

R = 4.0
SIG = R**4 / math.log(2.0)
SQUARE = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])
EPS_SQ = 0.1
TIGHT = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11}  # cvxpy → Clarabel settings


def dense_L(x: np.ndarray, R: float = R, sigma: float = SIG) -> np.ndarray:
    """Weighted Laplacian from eq. (weight), pair by pair (no conncbf code)."""
    N = len(x)
    L = np.zeros((N, N))
    for a in range(N):
        for b in range(a + 1, N):
            d = float(np.linalg.norm(x[a] - x[b]))
            if d <= R:
                w = math.exp((R * R - d * d) ** 2 / sigma) - 1.0
                L[a, b] = L[b, a] = -w
    L[np.diag_indices(N)] = -L.sum(axis=1)
    return L


def dL_tensor(x: np.ndarray, delta: float = 1e-6) -> np.ndarray:
    """``∂L/∂x_{i,c}`` by central differences, shape (N·n, N, N), robot-major."""
    N, n = x.shape
    out = np.empty((N * n, N, N))
    for k in range(N * n):
        e = np.zeros(N * n)
        e[k] = delta
        out[k] = (dense_L(x + e.reshape(N, n)) - dense_L(x - e.reshape(N, n))) / (2 * delta)
    return out


def random_team(seed: int, N: int = 6, box: float = 5.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    while True:
        x = rng.uniform(0, box, size=(N, 2))
        ev = np.linalg.eigvalsh(dense_L(x))
        far = any(np.linalg.norm(x[a] - x[b]) > R for a in range(N) for b in range(a))
        if ev[1] > 0.05 and far:  # connected and at least one pair out of range
            return x


def cvx_lmi(u_des, C, D, G=None, gb=None):
    """min ½‖u − u_des‖² s.t. Σ C u + D ⪰ 0 (and G u ≥ gb), cvxpy + Clarabel."""
    u = cp.Variable(u_des.size)
    M = sum(C[:, :, k] * u[k] for k in range(u_des.size)) + D
    cons = [(M + M.T) / 2 >> 0]
    if G is not None:
        cons.append(G @ u >= gb)
    cp.Problem(cp.Minimize(0.5 * cp.sum_squares(u - u_des)), cons).solve(solver=cp.CLARABEL, **TIGHT)
    return np.asarray(u.value)


# ---------------------------------------------------------------- coefficients
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_coefficients_equal_central_differences_of_VtLV(seed):
    x = random_team(seed)
    N, n = x.shape
    rng = np.random.default_rng(100 + seed)
    V, _ = np.linalg.qr(rng.normal(size=(N, 3)))  # any fixed V: C_jk = v_jᵀ ∂L/∂x v_k
    C = es.eigenspace_coefficients(x, R, SIG, V)
    assert C.shape == (3, 3, N * n)
    dL = dL_tensor(x)
    ref = np.einsum("aj,kab,bl->jlk", V, dL, V)
    assert np.abs(C - ref).max() < 1e-7
    assert np.abs(C - C.transpose(1, 0, 2)).max() < 1e-15
    # not a vacuous comparison: the coefficients are O(1e-2) or larger
    assert np.abs(ref).max() > 1e-2


def test_single_eigenvector_is_der_conn_gradient():
    x = random_team(4)
    N, n = x.shape
    lam, vec = np.linalg.eigh(dense_L(x))
    assert lam[2] - lam[1] > 1e-3  # simple λ2: the gradient exists
    C = es.eigenspace_coefficients(x, R, SIG, vec[:, 1])
    g = np.empty(N * n)
    for k in range(N * n):
        e = np.zeros(N * n)
        e[k] = 1e-6
        g[k] = (np.linalg.eigvalsh(dense_L(x + e.reshape(N, n)))[1]
                - np.linalg.eigvalsh(dense_L(x - e.reshape(N, n)))[1]) / 2e-6
    assert C.shape == (1, 1, N * n)
    assert np.abs(C[0, 0] - g).max() < 1e-7


@pytest.mark.parametrize("alpha,gain", [("linear", 1.0), ("cubic", 3.0), ("linear", 0.5)])
@pytest.mark.parametrize("cone", ["auto", "psd", "soc"])
def test_m1_is_the_papers_row_closed_form_projection(alpha, gain, cone):
    x = random_team(5)
    lam, vec = np.linalg.eigh(dense_L(x))
    eps = 0.5 * lam[1]
    C = es.eigenspace_coefficients(x, R, SIG, vec[:, 1])
    beta = C[0, 0]
    a = gain * (lam[1] - eps) ** (1 if alpha == "linear" else 3)
    rng = np.random.default_rng(7)
    active = 0
    for _ in range(10):
        u_des = -rng.uniform(0.5, 3) * beta / np.linalg.norm(beta) + 0.3 * rng.normal(size=beta.size)
        viol = -(beta @ u_des + a)
        u_ref = u_des + max(0.0, viol) / (beta @ beta) * beta  # eq. (full_constraint), projection
        active += viol > 0
        sol = solve_lmi(u_des, C, lam[1:2], eps, alpha, gain, cone=cone)
        assert sol.status == "Solved"
        assert sol.cone == "row"
        assert np.abs(sol.u - u_ref).max() < 1e-6
    assert active >= 3
    A, b = es.psd_triangle_rows(C, lam[1:2], eps, alpha, gain)
    assert np.allclose(A[0], -beta) and np.isclose(b[0], a)


# ---------------------------------------------------------------- packing and solve
def test_svec_layout_is_clarabels_column_major_upper_triangle():
    S = np.array([[1.0, 2.0, 4.0], [2.0, 3.0, 5.0], [4.0, 5.0, 6.0]])
    r2 = math.sqrt(2.0)
    # Clarabel examples/python/example_sdp.py: (X11, √2 X12, X22, √2 X13, √2 X23, X33)
    assert np.allclose(es.svec(S), [1.0, 2 * r2, 3.0, 4 * r2, 5 * r2, 6.0])


def _lmi_instance(seed: int, m: int, N: int = 6):
    x = random_team(seed, N=N)
    lam, vec = np.linalg.eigh(dense_L(x))
    V = vec[:, 1 : 1 + m]
    eps = 0.6 * lam[1]
    C = es.eigenspace_coefficients(x, R, SIG, V)
    return x, lam[1 : 1 + m], V, eps, C


@pytest.mark.parametrize("seed,m", [(0, 2), (1, 3), (2, 4), (3, 3)])
def test_lmi_solution_matches_cvxpy_sdp(seed, m):
    _x, lams, _, eps, C = _lmi_instance(seed, m)
    nu = C.shape[2]
    D = np.diag(lams - eps)
    rng = np.random.default_rng(seed)
    # push along −(Σ diagonal gradients): decreases the low eigenvalues, so the LMI binds
    u_des = -4.0 * np.einsum("jjk->k", C) + rng.normal(size=nu)
    assert np.linalg.eigvalsh(es.eigenspace_matrix(C, lams, eps, u_des))[0] < -0.1
    G = rng.normal(size=(3, nu))
    gb = G @ u_des + np.array([0.5, -1.0, 0.2])  # two of three violated at u_des
    for extra in (None, (G, gb)):
        ref = cvx_lmi(u_des, C, D, *(extra or (None, None)))
        for cone in ("psd", "auto"):
            sol = solve_lmi(u_des, C, lams, eps, extra_rows=extra, cone=cone)
            assert sol.status == "Solved"
            assert np.abs(sol.u - ref).max() < 1e-5
            assert sol.min_eig > -1e-7
            if extra is not None:
                assert (G @ sol.u - gb).min() > -1e-7
    # COO form of the extra rows gives the same answer
    r, c = np.nonzero(G)
    s1 = solve_lmi(u_des, C, lams, eps, extra_rows=(r, c, G[r, c], gb))
    s2 = solve_lmi(u_des, C, lams, eps, extra_rows=(G, gb))
    assert np.abs(s1.u - s2.u).max() < 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_soc_form_equals_psd_cone_for_m2(seed):
    _x, lams, _, eps, C = _lmi_instance(seed, 2)
    rng = np.random.default_rng(seed)
    u_des = -3.0 * (C[0, 0] + C[1, 1]) + rng.normal(size=C.shape[2])
    # interior-point u converges like the square root of the gap: compare at a tight tolerance
    a = solve_lmi(u_des, C, lams, eps, cone="psd", tol=1e-12)
    b = solve_lmi(u_des, C, lams, eps, cone="soc", tol=1e-12)
    assert a.cone == "psd" and b.cone == "soc"
    assert np.abs(a.u - b.u).max() < 1e-6
    assert abs(a.min_eig) < 1e-6 and abs(b.min_eig) < 1e-6  # active at the optimum


def test_cubic_alpha_offsets_each_eigenvalue():
    _x, lams, _, eps, C = _lmi_instance(1, 3)
    rng = np.random.default_rng(3)
    u_des = -4.0 * np.einsum("jjk->k", C) + rng.normal(size=C.shape[2])
    ref = cvx_lmi(u_des, C, np.diag(2.0 * (lams - eps) ** 3))
    sol = solve_lmi(u_des, C, lams, eps, "cubic", 2.0)
    assert np.abs(sol.u - ref).max() < 1e-5


# ---------------------------------------------------------------- the full N × N form
@pytest.mark.parametrize("seed", [0, 1])
def test_restriction_of_full_matrix_form(seed):
    x = random_team(seed, N=5)
    N, n = x.shape
    L = dense_L(x)
    lam, vec = np.linalg.eigh(L)
    m = 2
    V, lams = vec[:, 1 : 1 + m], lam[1 : 1 + m]
    eps = 0.6 * lam[1]
    dL = dL_tensor(x)
    rng = np.random.default_rng(seed)
    C = es.eigenspace_coefficients(x, R, SIG, V)
    u_des = -4.0 * (C[0, 0] + C[1, 1]) + rng.normal(size=N * n)

    u = cp.Variable(N * n)
    Ldot = sum(dL[k] * u[k] for k in range(N * n))
    obj = cp.Minimize(0.5 * cp.sum_squares(u - u_des))
    # (a) Vᵀ L̇(u) V + (Λ − εI) ⪰ 0 with L̇ from finite differences of the dense L
    Mr = V.T @ Ldot @ V + np.diag(lams - eps)
    cp.Problem(obj, [(Mr + Mr.T) / 2 >> 0]).solve(solver=cp.CLARABEL, **TIGHT)
    u_restricted = np.asarray(u.value)
    sol = solve_lmi(u_des, C, lams, eps)
    assert np.abs(sol.u - u_restricted).max() < 1e-5
    # (b) the matrix CBF of H = L − εI + 11ᵀ (arXiv 2508.11795): Ḣ + H ⪰ 0 on all of R^N
    H = L - eps * np.eye(N) + np.ones((N, N))
    Mf = Ldot + H
    full = cp.Problem(obj, [(Mf + Mf.T) / 2 >> 0])
    full.solve(solver=cp.CLARABEL)
    assert full.status == cp.OPTIMAL
    u_full = np.asarray(u.value)
    # the full condition implies its compression onto the eigenspace, so it costs at least as much
    assert np.linalg.eigvalsh(es.eigenspace_matrix(C, lams, eps, u_full))[0] > -1e-6
    assert np.sum((u_full - u_des) ** 2) >= np.sum((sol.u - u_des) ** 2) - 1e-6


def test_one_sided_derivative_is_min_eig_at_the_repeated_square():
    L = dense_L(SQUARE)
    lam, vec = np.linalg.eigh(L)
    assert abs(lam[1] - lam[2]) < 1e-12 and abs(lam[1] - 0.2838) < 1e-4
    V = vec[:, 1:3]
    C = es.eigenspace_coefficients(SQUARE, R, SIG, V)
    rng = np.random.default_rng(11)
    for _ in range(20):
        u = rng.normal(size=8)
        lmin = np.linalg.eigvalsh(np.tensordot(C, u, axes=([2], [0])))[0]
        tau = 1e-7
        own = (np.linalg.eigvalsh(dense_L(SQUARE + tau * u.reshape(4, 2)))[1] - lam[1]) / tau
        assert abs(own - lmin) < 1e-5
        assert abs(es.one_sided_derivative(SQUARE, u, R, SIG) - lmin) < 1e-5
        # hence M(u) = Vᵀ L̇(u) V + α(h) I ⪰ 0  ⇔  D⁺λ2(u) ≥ −α(h) (λ2 = λ3 exactly here)
        h = lam[1] - EPS_SQ
        for scale in (0.1, 1.0, 3.0):
            Mmin = np.linalg.eigvalsh(es.eigenspace_matrix(C, lam[1:3], EPS_SQ, scale * u))[0]
            dd = es.one_sided_derivative(SQUARE, scale * u, R, SIG) + h
            if abs(Mmin) > 1e-4:
                assert (Mmin >= 0) == (dd >= 0)


def test_eigenspace_basis_dense_and_sparse_paths_agree_with_numpy():
    rng = np.random.default_rng(5)
    x = np.vstack([SQUARE + 3.5 * np.array([i % 14, i // 14]) for i in range(0, 50)])  # 200 robots
    x = x + 1e-3 * rng.normal(size=x.shape)
    assert len(x) > DENSE_MAX_N  # exercises the sparse path
    lam = np.linalg.eigvalsh(dense_L(x))
    E = es.eigenspace_basis(x, R, SIG, band=np.inf, k_max=3)
    assert np.allclose(E.lambdas, lam[1:4], atol=1e-9)
    assert np.abs(E.V.T @ E.V - np.eye(3)).max() < 1e-9
    Lx = dense_L(x)
    assert np.abs(Lx @ E.V - E.V * E.lambdas).max() < 1e-7
    Es = es.eigenspace_basis(SQUARE, R, SIG, band=1e-9, k_max=4)  # dense path: λ2 = λ3 only
    assert len(Es.lambdas) == 2 and Es.next_gap > 0.1


# ---------------------------------------------------------------- basis invariance
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_basis_invariance_rotating_V(seed):
    rng = np.random.default_rng(seed)
    lam, vec = np.linalg.eigh(dense_L(SQUARE))
    V = vec[:, 1:3]
    Q, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    lams = lam[1:3]
    Ca = es.eigenspace_coefficients(SQUARE, R, SIG, V)
    Cb = es.eigenspace_coefficients(SQUARE, R, SIG, V @ Q)
    moved_diag = 0.0
    for _ in range(10):
        u_des = 2.0 * rng.normal(size=8)
        a = solve_lmi(u_des, Ca, lams, EPS_SQ)
        b = solve_lmi(u_des, Cb, lams, EPS_SQ)
        assert np.abs(a.u - b.u).max() < 1e-6
        da = _diag_rows_qp(u_des, Ca, lams, EPS_SQ)
        db = _diag_rows_qp(u_des, Cb, lams, EPS_SQ)
        moved_diag = max(moved_diag, float(np.abs(da - db).max()))
    assert moved_diag > 1e-2  # the diagonal rows, by contrast, depend on the basis


# ---------------------------------------- the square of docs/design.md#eigenvalue-crossings
def _diag_rows_qp(u_des, C, lams, eps, gain=1.0):
    """Today's eig_band rows: v_kᵀ L̇(u) v_k ≥ −α(λ_k − ε), one per eigenvector (cvxpy)."""
    return _rows_qp(u_des, np.einsum("jjk->jk", C), lams, eps, gain)


def _rows_qp(u_des, G, lams, eps, gain=1.0):
    u = cp.Variable(u_des.size)
    cp.Problem(cp.Minimize(0.5 * cp.sum_squares(u - u_des)), [G @ u >= -gain * (lams - eps)]).solve(
        solver=cp.CLARABEL, **TIGHT
    )
    return np.asarray(u.value)


def test_square_200_random_inputs_zero_violations():
    lam, vec = np.linalg.eigh(dense_L(SQUARE))
    lams, V = lam[1:3], vec[:, 1:3]
    E = es.eigenspace_basis(SQUARE, R, SIG, band=1e-6)
    assert len(E.lambdas) == 2 and np.allclose(E.lambdas, lams)
    h = lam[1] - EPS_SQ
    bound = -h - 1e-5  # −α(h) with α(h) = h
    C = es.eigenspace_coefficients(SQUARE, R, SIG, E.V)
    Cd = es.eigenspace_coefficients(SQUARE, R, SIG, V)  # the basis numpy's eigh returns
    low = low_spectrum_gradients(SQUARE, R, SIG, band=1e-6)  # today's filter.eig_band rows
    assert len(low.lambdas) == 2
    G_today = low.grads.reshape(2, -1)
    rng = np.random.default_rng(2024)
    bad_lmi = bad_diag = bad_today = 0
    worst_diag = 0.0
    for _ in range(200):
        u_des = rng.normal(size=8)
        sol = solve_lmi(u_des, C, E.lambdas, EPS_SQ)
        assert sol.status == "Solved"
        bad_lmi += es.one_sided_derivative(SQUARE, sol.u, R, SIG) < bound
        ud = _diag_rows_qp(u_des, Cd, lams, EPS_SQ)
        dd = es.one_sided_derivative(SQUARE, ud, R, SIG)
        bad_diag += dd < bound
        worst_diag = max(worst_diag, bound - dd)
        ut = _rows_qp(u_des, G_today, low.lambdas, EPS_SQ)
        bad_today += es.one_sided_derivative(SQUARE, ut, R, SIG) < bound
    print(f"square, 200 inputs: eigenspace LMI violations {bad_lmi}, diagonal rows (numpy basis) "
          f"{bad_diag} (worst {worst_diag:.3f} /s below −α(h)), today's eig_band rows {bad_today}")
    assert bad_lmi == 0
    assert bad_diag >= 20
    assert bad_today >= 20


# ------------------------------------------------------------------ properties (hypothesis)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 2 * math.pi))
def test_lmi_coefficients_follow_a_change_of_orthonormal_basis(seed, angle):
    """A repeated λ2 has no preferred eigenvector basis: with V' = V Q (Q orthogonal) the LMI's
    coefficients are C' = Qᵀ C Q in the (j, k) indices, so M(u) changes by a congruence and its
    least eigenvalue -- the LMI's verdict -- not at all. At the square (λ2 = λ3) and a rotation of
    its 2-D eigenspace by ``angle``, at a point jittered by ``seed``."""
    R = 4.0
    x = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    x = x + np.random.default_rng(seed).normal(scale=1e-3, size=x.shape)
    space = es.eigenspace_basis(x, R, band=0.05, k_max=2)
    assert space.V.shape[1] == 2  # λ2 and λ3 of the (nearly) symmetric square
    Q = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    C = es.eigenspace_coefficients(x, R, None, space.V)
    C2 = es.eigenspace_coefficients(x, R, None, space.V @ Q)
    np.testing.assert_allclose(C2, np.einsum("jk,jlc,lm->kmc", Q, C, Q), atol=1e-10)
    u = np.random.default_rng(seed + 1).normal(size=x.size)
    lams = np.full(2, space.lambdas.mean())  # one eigenvalue: the offset diag(α(λ − ε)) is then Q-invariant
    M, M2 = es.eigenspace_matrix(C, lams, 0.1, u), es.eigenspace_matrix(C2, lams, 0.1, u)
    np.testing.assert_allclose(np.linalg.eigvalsh(M2), np.linalg.eigvalsh(M), atol=1e-10)
