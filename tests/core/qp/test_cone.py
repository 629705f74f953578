"""The cone alone: :func:`conncbf.core.qp.cone.soc_projection` against cvxpy's SOC projection
(an independent solver at tight tolerance) on random instances where the optimum is inside the
cone, at its apex, and on its boundary on either side of the pole of φ."""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np
import pytest

from conncbf.core.qp.cone import _soc_margin, soc_projection


def cvx_projection(ud: np.ndarray, F: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, str]:
    u = cp.Variable(ud.size)
    s = F @ u + f
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(u - ud)), [cp.SOC(s[0], s[1:])])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # an inaccurate cvxpy answer is judged by its objective below
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return np.asarray(u.value), prob.status


def instance(seed: int, shift: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    nv = int(rng.integers(4, 12))
    F = rng.normal(size=(3, nv))
    ud = rng.normal(size=nv)
    f = rng.normal(size=3) + np.array([shift, 0.0, 0.0]) - F @ ud * 0.0
    return ud, F, f


@pytest.mark.parametrize("seed", range(40))
@pytest.mark.parametrize("shift", [-8.0, -1.0, 0.0, 3.0])
def test_soc_projection_is_cvxpys(seed, shift):
    ud, F, f = instance(seed, shift)
    out = soc_projection(ud, F, f, 1e-10)
    assert out is not None  # certified on every instance of the matrix
    ref, status = cvx_projection(ud, F, f)
    u = out[0]
    s = F @ u + f
    assert _soc_margin(s) >= -1e-9
    # KKT, independently: u − u_des = Fᵀz with z in the cone and zᵀs = 0
    z = np.linalg.lstsq(F.T, u - ud, rcond=None)[0]
    assert np.abs(F.T @ z - (u - ud)).max() <= 1e-9 * (1.0 + np.abs(u - ud).max())
    assert _soc_margin(z) >= -1e-9 * (1.0 + np.abs(z).max()) and abs(z @ s) <= 1e-8 * (1.0 + np.abs(z).max())
    obj, obj_ref = 0.5 * np.sum((u - ud) ** 2), 0.5 * np.sum((ref - ud) ** 2)
    assert obj <= obj_ref + 1e-9 * (1.0 + obj_ref)  # never worse than cvxpy's
    if status == cp.OPTIMAL:
        assert np.abs(u - ref).max() <= 1e-6 * (1.0 + np.abs(ref).max())  # cvxpy's own accuracy


def test_soc_projection_certifies_every_case_of_the_matrix_and_hits_each_kind():
    kinds = {"inside": 0, "apex": 0, "boundary": 0}
    for seed in range(40):
        for shift in (-8.0, -1.0, 0.0, 3.0):
            ud, F, f = instance(seed, shift)
            out = soc_projection(ud, F, f, 1e-10)
            assert out is not None, (seed, shift)
            s = F @ out[0] + f
            if np.array_equal(out[0], ud):
                kinds["inside"] += 1
            elif np.abs(s).max() <= 1e-8:
                kinds["apex"] += 1
            else:
                assert abs(_soc_margin(s)) <= 1e-8  # on the boundary
                kinds["boundary"] += 1
    assert min(kinds.values()) >= 5, kinds
