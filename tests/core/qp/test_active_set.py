"""The active-set QP on large implicit pair-row problems (screened violation checks, sparse LDLᵀ of
the working rows) and the active-set filter's speed-bound guesses, each against an independent
computation: Clarabel at tight tolerance, the KKT conditions over the explicit rows, the Clarabel
filter."""

from __future__ import annotations

import numpy as np
import pytest

import conncbf.core.control.safety_filter as sf
from conncbf.core.cbf import all_pairs, collision_constraints, collision_pair_rows
from conncbf.core.control import FilterParams, SafetyFilter
from conncbf.core.qp import QPProblem, active_set_qp, get
from conncbf.core.qp.active_set import DENSE_KKT_MAX


def packed_grid(rng: np.random.Generator, c: int, spacing: float = 0.6) -> np.ndarray:
    k = np.arange(c * c)
    return np.stack([k % c, k // c], axis=1) * spacing + rng.uniform(-0.04, 0.04, size=(c * c, 2))


def test_pair_rows_residual_of_is_residual_of_those_rows():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 5, size=(40, 2))
    rows = collision_pair_rows(x, all_pairs(40), 0.5)
    u = rng.normal(size=80)
    idx = np.sort(rng.choice(rows.m, size=200, replace=False))
    np.testing.assert_array_equal(rows.residual_of(u, idx), rows.residual(u)[idx])


@pytest.mark.parametrize("scale", [0.1, 0.2, 0.3])
def test_warm_started_active_set_on_many_pair_rows_is_the_optimum(scale):
    """225 robots on a packed grid pushed together: several hundred binding collision rows (the
    sparse LDLᵀ path) and over 25 000 implicit rows, most of them screened out after round one.
    Warm start: the binding rows of a nearby problem, as in the filter."""
    rng = np.random.default_rng(1)
    x = packed_grid(rng, 15)
    rows = collision_pair_rows(x, all_pairs(len(x)), 0.5)
    ud = -(x - x.mean(axis=0)) * scale + rng.normal(scale=0.3, size=x.shape)
    near = get("clarabel")(QPProblem(ud, (rows,), tol=1e-10))
    warm = np.flatnonzero(near.duals > 1e-7 * near.duals.max())
    ud2 = ud + rng.normal(scale=0.01, size=x.shape)
    sol = active_set_qp(ud2.ravel(), [rows], warm=warm)
    assert sol is not None
    lam = sol.duals
    assert (lam > 0).sum() > DENSE_KKT_MAX
    G = rows.explicit().matrix()
    r = G @ sol.u - rows.b
    np.testing.assert_allclose(sol.residual, r, rtol=0, atol=1e-12)
    assert np.linalg.norm(sol.u - ud2.ravel() - G.T @ lam) <= 1e-10 * (1 + np.linalg.norm(ud2))
    assert lam.min() >= 0.0 and r.min() >= -1e-9 * (1 + np.abs(rows.b).max())
    assert np.abs(lam * r).max() <= 1e-8
    ref = get("clarabel")(QPProblem(ud2, (rows,), tol=1e-10))
    assert np.abs(sol.u - ref.u).max() <= 1e-4


def test_dependent_large_working_set_is_not_certified_and_the_front_end_falls_back():
    """Every pair row twice: the working rows are dependent, which the LDLᵀ pivots detect; the
    active set returns None and ``solver=active_set`` answers with Clarabel's optimum."""
    from conncbf.core.qp import solve_qp

    rng = np.random.default_rng(1)
    x = packed_grid(rng, 15)
    rows = collision_pair_rows(x, all_pairs(len(x)), 0.5)
    ud = -(x - x.mean(axis=0)) * 0.2 + rng.normal(scale=0.3, size=x.shape)
    near = get("clarabel")(QPProblem(ud, (rows,), tol=1e-10))
    warm = np.flatnonzero(near.duals > 1e-7 * near.duals.max())
    assert active_set_qp(ud.ravel(), [rows, rows], warm=np.concatenate([warm, rows.m + warm])) is None
    res = solve_qp(ud, [rows, rows], solver="active_set")
    ref = get("clarabel")(QPProblem(ud, (rows,), tol=1e-10))
    assert res.found and res.solver_status != "ActiveSetSolved"
    assert np.abs(res.u.ravel() - ref.u).max() <= 1e-4


def test_speed_bound_guesses_that_fall_short_grow_and_stay_exact(monkeypatch):
    """A margin below one makes every first guess of the speed bound too small: the filter
    re-solves with the larger candidate set (warm-started from the short solve) and still returns
    the all-pairs optimum (the Clarabel filter as reference) without violating any pair."""
    from conncbf.core.tasks import make_task

    monkeypatch.setattr(sf, "SPEED_GUESS_MARGIN", 0.7)
    solves = []
    real = sf.SafetyFilter._solve

    def counting(self, *a, **k):
        solves.append(k.get("backends"))  # ("active_set",): a solve of the all-candidates QP
        return real(self, *a, **k)

    monkeypatch.setattr(sf.SafetyFilter, "_solve", counting)
    R = 2.5
    x = packed_grid(np.random.default_rng(0), 6)
    task = make_task("disgregative", R=R)
    fast = SafetyFilter("global", R, FilterParams(eps=0.1, d_min=0.5, solver="active_set"), initial_x=x)
    ref = SafetyFilter("global", R, FilterParams(eps=0.1, d_min=0.5), initial_x=x)
    pairs = all_pairs(len(x))
    by_active_set = grown = 0
    for _ in range(12):
        u_des = task.desired(x, 0.0)
        solves.clear()
        a = fast.step(x, u_des)
        tries = solves.count(("active_set",))
        by_active_set += a.result.backend == "active_set" and tries > 0
        grown += tries >= 2  # the first guess fell short
        c = ref.step(x, u_des)
        assert np.abs(a.u - c.u).max() <= 1e-5
        assert collision_constraints(x, pairs, 0.5).residual(a.u).min() >= -1e-8
        x = x + 0.02 * a.u
    assert by_active_set >= 8 and grown >= 4


def test_gram_upper_triangle_is_that_of_the_dense_product():
    import scipy.sparse as sp

    from conncbf.core.qp.active_set import _gram_upper

    G = sp.random(350, 120, density=0.03, format="csr", random_state=3)
    U = _gram_upper(G)
    assert U.format == "csc"
    np.testing.assert_allclose(U.toarray(), np.triu((G @ G.T).toarray()), rtol=0, atol=1e-14)
