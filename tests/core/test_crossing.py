"""docs/design.md#eigenvalue-crossings and #sampled-data-check: the eigenspace (crossing) condition in the safety filter and the sampled-data check.

Every expected value is computed here independently: Laplacians and their derivatives by finite
differences of a dense Laplacian built in this file, eigenvectors by ``numpy.linalg.eigh``, the
reference SDP by cvxpy (CVXOPT interior point, not Clarabel), λ2 of the next state by ``eigvalsh``.
"""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest

from conncbf.core.control import FilterParams, SafetyFilter
from conncbf.core.control.safety_filter import lmi_block
from conncbf.core.eigenspace import eigenspace_coefficients, one_sided_derivative
from conncbf.core.qp import ConeBlock, QPStatus, solve_qp
from conncbf.core.sim import simulate
from conncbf.core.tasks import make_task
from tests.helpers import fd_coefficients, laplacian

R = 4.0
SQUARE = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])  # side 3 m: λ2 = λ3


def lam2(x: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(laplacian(x, R))[1])


def test_test_laplacian_matches_the_square_of_the_issue():
    ev = np.linalg.eigvalsh(laplacian(SQUARE, R))
    assert ev[1] == pytest.approx(0.2838, abs=1e-4) and ev[2] - ev[1] < 1e-12


def _violations(crossing: str, n: int = 200) -> tuple[int, float]:
    p = FilterParams(crossing=crossing)
    f = SafetyFilter("global", R, p, initial_x=SQUARE)
    a = p.gain * (lam2(SQUARE) - p.eps)
    rng = np.random.default_rng(9)
    bad, worst = 0, -math.inf
    for _ in range(n):
        u = f.step(SQUARE, rng.normal(size=SQUARE.shape)).u
        dd = one_sided_derivative(SQUARE, u, R)
        bad += dd < -a - 1e-6 * (1 + abs(a))
        worst = max(worst, -a - dd)
    return bad, worst


def test_lmi_no_one_sided_derivative_below_minus_alpha_h_tol_1e6_rel():
    """crossing=lmi at the 4-robot square (R = 4, side 3, λ2 = λ3): for 0 of 200 seeded u_des is
    the one-sided derivative (λ2(x + τu) − λ2(x))/τ, τ = 1e-7, below −α(h) − 1e-6·(1 + |α(h)|)."""
    bad, worst = _violations("lmi")
    assert bad == 0, worst


def test_rows_and_none_violate_at_the_square():
    """Today's per-eigenvalue rows (and the λ2 row alone) let λ2 fall faster than −α(h) for most
    of the same 200 inputs (measured: 123 of 200 both, by up to 0.82 /s)."""
    for crossing in ("rows", "none"):
        bad, worst = _violations(crossing)
        assert bad >= 100 and worst > 0.5, (crossing, bad, worst)


def test_lmi_solution_is_basis_invariant():
    """Rotating V inside the eigenspace changes C but not the QP's solution."""
    L = laplacian(SQUARE, R)
    w, Q = np.linalg.eigh(L)
    V = Q[:, 1:3]
    th = 0.7
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    p = FilterParams()
    ud = np.random.default_rng(3).normal(size=SQUARE.shape)
    us = []
    for B in (V, V @ rot):
        C = eigenspace_coefficients(SQUARE, R, None, B)
        res = solve_qp(ud, [], cones=(lmi_block(C, w[1:3], p),), tol=1e-10)
        assert res.status == QPStatus.SOLVED
        us.append(res.u)
    assert np.allclose(us[0], us[1], atol=1e-6)
    assert not np.allclose(us[0], ud, atol=1e-3)  # the condition binds for this u_des


def test_lmi_with_collision_rows_matches_an_independent_sdp():
    """SafetyFilter (crossing=lmi, d_min = 2.9 so collision rows bind) vs cvxpy/CVXOPT on the same
    problem built here: finite-difference C, numpy eigenvectors, every pair's collision row."""
    p = FilterParams(d_min=2.9)
    rng = np.random.default_rng(5)
    ud = rng.normal(size=SQUARE.shape)
    ud[0] += [1.5, 0.0]
    ud[1] -= [1.5, 0.0]  # robots 0 and 1 pushed together
    got = SafetyFilter("global", R, p, initial_x=SQUARE).step(SQUARE, ud)
    L = laplacian(SQUARE, R)
    w, Q = np.linalg.eigh(L)
    V = Q[:, 1:3]
    C = fd_coefficients(SQUARE, V, R)
    u = cp.Variable(8)
    M = sum(C[:, :, k] * u[k] for k in range(8)) + np.diag(w[1:3] - p.eps)
    cons = [0.5 * (M + M.T) >> 0]
    for i in range(4):
        for j in range(i + 1, 4):
            dij = SQUARE[i] - SQUARE[j]
            cons.append(2 * dij @ (u[2 * i : 2 * i + 2] - u[2 * j : 2 * j + 2]) >= -(dij @ dij - p.d_min**2))
    cp.Problem(cp.Minimize(0.5 * cp.sum_squares(u - ud.ravel())), cons).solve(solver="CVXOPT")
    assert got.result is not None and got.result.status == QPStatus.SOLVED
    assert got.n_collision_rows >= 1 and got.collision_binding >= 1
    assert np.allclose(got.u.ravel(), u.value, atol=2e-5)


def test_single_eigenvalue_in_band_gives_the_rows_filter_bit_for_bit():
    """m = 1 (λ2 simple, nothing within the band): crossing=lmi is the paper's row, the same u."""
    x = np.array([[0.0, 0.0], [2.0, 0.3], [3.5, 1.8], [1.0, 2.9], [4.2, 3.9]])
    rng = np.random.default_rng(1)
    for _ in range(20):
        ud = rng.normal(size=x.shape)
        a = SafetyFilter("global", 5.0, FilterParams(crossing="lmi"), initial_x=x).step(x, ud)
        b = SafetyFilter("global", 5.0, FilterParams(crossing="rows"), initial_x=x).step(x, ud)
        assert a.eig_dim == 1 and np.array_equal(a.u, b.u)


def test_infeasible_cone_is_relaxed_by_t_identity():
    """``M(u) + tI ⪰ 0``: a cone with M = diag(−1, −2) independent of u needs t = 2, u = u_des."""
    C = np.zeros((2, 2, 4))
    blk = lmi_block(C, np.array([-0.9, -1.9]), FilterParams(eps=0.1))  # α(λ − ε) = (−1, −2)
    ud = np.array([[0.3, -0.2], [1.0, 0.5]])
    res = solve_qp(ud, [], cones=(blk,), policy="relax", tol=1e-10)
    assert res.status == QPStatus.RELAXED and res.slack == pytest.approx(2.0, abs=1e-6)
    assert np.allclose(res.u, ud, atol=1e-7)
    assert blk.cone == "soc" and blk.min_eig(ud) == pytest.approx(-2.0)
    psd = ConeBlock("connectivity", np.zeros((6, 4)), np.array([-1.0, 0, -2.0, 0, 0, -3.0]), "psd", 3,
                    np.array([1.0, 0, 1.0, 0, 0, 1.0]), np.zeros((3, 3, 4)), np.array([-1.0, -2.0, -3.0]))
    res3 = solve_qp(ud, [], cones=(psd,), policy="relax", tol=1e-10)
    assert res3.status == QPStatus.RELAXED and res3.slack == pytest.approx(3.0, abs=1e-6)


def test_three_fold_eigenspace_uses_the_psd_cone():
    """m ≥ 3 (PSD triangle): the solution's M(u), rebuilt from finite-difference C and numpy
    eigenvectors, is PSD (hexagon with its centre, R = 2.5)."""
    x = np.array([[math.cos(t), math.sin(t)] for t in np.linspace(0, 2 * math.pi, 7)[:-1]]) * 2.0
    x = np.vstack([x, [[0.0, 0.0]]])
    Rh = 2.5
    ev, Q = np.linalg.eigh(laplacian(x, Rh))
    p = FilterParams(eig_band=float(ev[4] - ev[1]) + 1e-6)
    st = SafetyFilter("global", Rh, p, initial_x=x).step(x, np.random.default_rng(2).normal(size=x.shape))
    assert st.eig_dim == 4  # λ2 = λ3 and λ4 = λ5 (two repeated pairs) within the band
    V = Q[:, 1:5]
    C = fd_coefficients(x, V, Rh)
    M = np.tensordot(C, st.u.ravel(), axes=([2], [0])) + np.diag(ev[1:5] - p.eps)
    assert np.linalg.eigvalsh(0.5 * (M + M.T))[0] >= -1e-6


# --- §2: the sampled-data check ------------------------------------------------------------


def _layout(seed: int, n: int, Rr: float) -> np.ndarray:
    from tests.helpers import connected_layout

    return connected_layout(np.random.default_rng(seed), n, 2, Rr)


@pytest.mark.parametrize("discrete", ["off", "verify"])
def test_discrete_cbf_condition_at_every_euler_step(discrete):
    """N = 8 disgregative, dt = 0.05: with filter.discrete=verify every step meets the explicit-Euler
    condition h(x_{k+1}) ≥ (1 − k·dt)·h(x_k) (h = λ2 − ε, λ2 by eigvalsh here, tolerance 1e-12)
    and keeps d ≥ d_min − 1e-9; with off the same run misses it at some steps (measured: 40)."""
    Rr, dt, p = 3.0, 0.05, FilterParams(discrete=discrete)
    x0 = _layout(2, 8, Rr)
    r = simulate(x0, make_task("disgregative", R=Rr), SafetyFilter("global", Rr, p, initial_x=x0), dt=dt, T=3.0)
    h = np.array([np.linalg.eigvalsh(laplacian(x, Rr))[1] for x in r.x]) - p.eps
    margin = h[1:] - (1 - p.gain * dt) * h[:-1]
    d = np.array([min(np.linalg.norm(x[i] - x[j]) for i in range(8) for j in range(i)) for x in r.x])
    if discrete == "verify":
        assert margin.min() >= -1e-12 and h[0] > 0 and h.min() >= -1e-9
        assert d.min() >= p.d_min - 1e-9
        assert r.discrete_retries.sum() > 0 and np.all(r.discrete_margin >= -1e-12)
    else:
        assert (margin < -1e-9).sum() >= 10 and r.discrete_retries.sum() == 0
        assert np.all(np.isnan(r.discrete_margin))


def test_discrete_check_keeps_local_edges_within_R():
    """kind local, dt = 0.1: every initial edge meets (R² − d²)_{k+1} ≥ (1 − k·dt)(R² − d²)_k at
    every step with verify (the Euler remainder −dt²‖u_i − u_j‖² is what the tightening covers)."""
    Rr, dt = 3.0, 0.1
    x0 = _layout(0, 7, Rr)
    p = FilterParams(discrete="verify")
    f = SafetyFilter("local", Rr, p, initial_x=x0)
    r = simulate(x0, make_task("disgregative", R=Rr), f, dt=dt, T=10.0)
    E = r.initial_edges
    hl = Rr**2 - ((r.x[:, E[:, 0]] - r.x[:, E[:, 1]]) ** 2).sum(-1)
    assert (hl[1:] - (1 - dt) * hl[:-1]).min() >= -1e-12 and hl.min() >= -1e-9
    off = simulate(x0, make_task("disgregative", R=Rr), SafetyFilter("local", Rr, FilterParams(discrete="off"), initial_x=x0), dt=dt, T=10.0)
    ho = Rr**2 - ((off.x[:, E[:, 0]] - off.x[:, E[:, 1]]) ** 2).sum(-1)
    assert ho.min() < -1e-3  # without the check an edge ends beyond R (measured: R² − d² = −2.4e-3)
