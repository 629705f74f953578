"""The QP backends (closed form, Clarabel, relaxed Clarabel, active set) and their registry,
each against an independent computation: cvxpy/SCS, the projection formula, exact KKT."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from conncbf.core.cbf import collision_pair_rows
from conncbf.core.qp import QPProblem, QPStatus, Solution, available, get, register, solve_problem
from conncbf.errors import ParameterError
from tests.helpers import dense_block, random_feasible


def scs(G, b, u_des, u_max=None):
    N, n = u_des.shape
    u = cp.Variable(N * n)
    cons = [G @ u >= b] + ([cp.norm(u[i * n : (i + 1) * n]) <= u_max for i in range(N)] if u_max else [])
    cp.Problem(cp.Minimize(0.5 * cp.sum_squares(u - u_des.ravel())), cons).solve(solver=cp.SCS, eps=1e-10, max_iters=200000)
    return u.value


def kkt_ok(G, b, u_des, u, lam, tol=1e-6):
    """Stationarity u − u_des = Gᵀλ, λ ≥ 0, primal feasibility, complementarity."""
    r = G @ u - b
    return (
        np.allclose(u - u_des.ravel(), G.T @ lam, atol=tol)
        and lam.min() >= -tol
        and r.min() >= -tol
        and np.abs(lam * r).max() <= tol
    )


def test_registry_lists_the_four_backends_and_rejects_unknown():
    assert set(available()) >= {"closed_form", "clarabel", "relaxed_clarabel", "active_set"}
    with pytest.raises(ParameterError) as e:
        get("osqp")
    assert e.value.name == "qp.backend"


def test_registered_backend_is_what_get_returns():
    def zero(problem: QPProblem) -> Solution:
        return Solution(np.zeros(problem.ud.size), np.zeros(problem.m), QPStatus.FAILED, "Zero")

    register("test_zero", zero)
    assert get("test_zero") is zero and "test_zero" in available()


@pytest.mark.parametrize("viol", [True, False])
def test_closed_form_is_the_half_space_projection(viol):
    rng = np.random.default_rng(1)
    g = rng.normal(size=6)
    u_des = rng.normal(size=(3, 2))
    b = g @ u_des.ravel() + (1.0 if viol else -1.0)
    sol = get("closed_form")(QPProblem(u_des, (dense_block(g[None, :], np.array([b])),)))
    expect = u_des.ravel() + max(0.0, b - g @ u_des.ravel()) / (g @ g) * g  # by hand
    assert sol.status == QPStatus.CLOSED_FORM and np.allclose(sol.u, expect, atol=1e-13)
    assert np.allclose(sol.u, scs(g[None, :], np.array([b]), u_des), atol=1e-6)


def test_closed_form_zero_row_with_positive_bound_is_infeasible():
    sol = get("closed_form")(QPProblem(np.ones((2, 2)), (dense_block(np.zeros((1, 4)) + 0.0, np.array([1.0])),)))
    assert sol.status == QPStatus.INFEASIBLE


def test_closed_form_row_too_small_for_a_finite_projection_is_infeasible_and_relaxed():
    """A row of entries 1e-160 (‖g‖² = 4e-320, a subnormal float) with b = 1: the projection
    u_des + (b − g·u_des)/‖g‖² g is beyond the floats. The backend reports it infeasible instead
    of an infinite input (measured once in a lossy power run: a near-zero estimated gradient), and
    the front end's relaxed QP returns a finite input with the slack: near u_des, since the row
    cannot be met."""
    u_des = np.ones((2, 2))
    blk = dense_block(np.full((1, 4), 1e-160), np.array([1.0]), kind="connectivity")
    sol = get("closed_form")(QPProblem(u_des, (blk,)))
    assert sol.status == QPStatus.INFEASIBLE
    res = solve_problem(QPProblem(u_des, (blk,)), "auto")
    assert res.found and res.status == QPStatus.RELAXED and np.isfinite(res.u).all()
    np.testing.assert_allclose(res.u, u_des, atol=1e-6)


@pytest.mark.parametrize("u_max", [None, 0.7])
def test_clarabel_matches_scs_and_kkt(u_max):
    rng = np.random.default_rng(2)
    G, b, u_des = random_feasible(rng)
    b = np.minimum(b, -0.05)  # u = 0 strictly feasible: feasible with the speed limit too
    sol = get("clarabel")(QPProblem(u_des, (dense_block(G, b),), u_max=u_max))
    assert sol.status == QPStatus.SOLVED
    assert np.allclose(sol.u, scs(G, b, u_des, u_max), atol=1e-5)
    if u_max is None:
        assert kkt_ok(G, b, u_des, sol.u, sol.duals)
    else:
        assert np.linalg.norm(sol.u.reshape(-1, 2), axis=1).max() <= u_max + 1e-7


def test_relaxed_matches_the_slack_qp_by_cvxpy():
    rng = np.random.default_rng(3)
    g = rng.normal(size=6)
    G = np.array([g, -g, rng.normal(size=6)])
    b = np.array([1.0, 1.0, -0.5])  # rows 0 and 1 contradict; row 2 (collision) stays hard
    conn, coll = dense_block(G[:2], b[:2], "connectivity"), dense_block(G[2:], b[2:], "collision")
    u_des = rng.normal(size=(3, 2))
    rho = 10.0
    sol = get("relaxed_clarabel")(QPProblem(u_des, (conn, coll), penalty=rho))
    u, s = cp.Variable(6), cp.Variable(2)
    cost = 0.5 * cp.sum_squares(u - u_des.ravel()) + rho * cp.sum(s + 0.5 * cp.square(s))
    cons = [G[:2] @ u + s >= b[:2], s >= 0, G[2:] @ u >= b[2:]]
    cp.Problem(cp.Minimize(cost), cons).solve(solver=cp.OSQP, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True)
    assert sol.status == QPStatus.RELAXED
    assert np.allclose(sol.u, u.value, atol=1e-5) and np.allclose(sol.slack, s.value, atol=1e-5)


def test_active_set_is_exact_kkt_on_explicit_and_implicit_rows():
    rng = np.random.default_rng(0)  # a start the cold active set certifies (many do not: then Clarabel)
    k = np.arange(12)
    x = np.stack([k % 4, k // 4], axis=1) * 0.8 + rng.uniform(-0.05, 0.05, size=(12, 2))
    pairs = np.array(np.triu_indices(12, 1)).T
    implicit = collision_pair_rows(x, pairs, 0.6)
    u_des = rng.normal(scale=0.3, size=(12, 2))
    sol = get("active_set")(QPProblem(u_des, (implicit,)))
    G = implicit.explicit().dense()
    assert sol.status == QPStatus.SOLVED and sol.solver_status == "ActiveSetSolved"
    assert (sol.duals > 0).sum() >= 3  # rows bind: not the trivial u = u_des
    assert kkt_ok(G, implicit.b, u_des, sol.u, sol.duals, tol=1e-7)
    assert np.allclose(sol.residual, G @ sol.u - implicit.b)


def test_active_set_reports_uncertified_and_front_end_falls_back():
    g = np.array([1.0, 2.0, 0.0, -1.0])
    conn = dense_block(np.array([g, -g]), np.array([1.0, 1.0]), "connectivity")
    p = QPProblem(np.ones((2, 2)), (conn,))
    sol = get("active_set")(p)
    assert sol.status == QPStatus.FAILED and sol.solver_status == "ActiveSetUncertified"
    assert not solve_problem(p, ("active_set",)).found
    res = solve_problem(p, "active_set")
    assert res.status == QPStatus.RELAXED and res.found


def test_front_end_uses_closed_form_for_one_row_and_clarabel_otherwise():
    rng = np.random.default_rng(5)
    G, b, u_des = random_feasible(rng, m=3)
    one = solve_problem(QPProblem(u_des, (dense_block(G[:1], b[:1]),)))
    three = solve_problem(QPProblem(u_des, (dense_block(G, b),)))
    assert one.status == QPStatus.CLOSED_FORM and three.status == QPStatus.SOLVED
    assert np.allclose(three.u.ravel(), scs(G, b, u_des), atol=1e-5)
