"""conncbf.core.qp.problem: the problem type, the status enum, the result's ``found`` flag."""

from __future__ import annotations

import numpy as np
import pytest

from conncbf.core.cbf import Constraints
from conncbf.core.qp import FOUND, QPProblem, QPStatus, solve_qp
from conncbf.core.record import FIELDS_BY_NAME
from conncbf.errors import ParameterError


def block(G: np.ndarray, b: np.ndarray, kind: str = "collision") -> Constraints:
    r, c = np.nonzero(G)
    return Constraints(kind, r, c, G[r, c], b, b.copy(), G.shape[1])


def test_status_values_are_the_documented_column_values():
    documented = {v.strip() for v in FIELDS_BY_NAME["qp_status"].description.split("|")}
    assert {s.value for s in QPStatus} == documented
    assert {s.value for s in FOUND} == {"solved", "closed_form", "relaxed", "scaled", "held"}


@pytest.mark.parametrize(
    "kwargs, name",
    [({"policy": "ignore"}, "filter.infeasible"), ({"u_max": 0.0}, "filter.u_max"), ({"u_max": -1.0}, "filter.u_max")],
)
def test_problem_rejects_bad_keys_by_name(kwargs, name):
    with pytest.raises(ParameterError) as e:
        QPProblem(np.zeros((2, 2)), (), **kwargs)
    assert e.value.name == name


def test_problem_rejects_flat_u_des():
    with pytest.raises(ParameterError, match="u_des"):
        QPProblem(np.zeros(4), ())


def test_stacked_rows_equal_the_dense_matrix():
    rng = np.random.default_rng(0)
    G1, G2 = rng.normal(size=(2, 6)), rng.normal(size=(3, 6))
    b1, b2 = rng.normal(size=2), rng.normal(size=3)
    p = QPProblem(np.zeros((3, 2)), (block(G1, b1, "connectivity"), block(G2, b2)))
    u = rng.normal(size=6)
    assert p.m == 5 and p.rows.spans == (("connectivity", 0, 2), ("collision", 2, 5))
    assert np.allclose(p.rows.times(u), np.vstack([G1, G2]) @ u)
    assert np.array_equal(p.rows.rows_of(("collision",)), [2, 3, 4])


@pytest.mark.parametrize("policy, found", [("relax", True), ("stop", False)])
def test_found_follows_status_and_result_is_never_none(policy, found):
    g = np.array([1.0, 0.0, 0.0, 0.0])
    conn = block(np.array([g, -g]), np.array([1.0, 1.0]), "connectivity")  # u0 ≥ 1 and −u0 ≥ 1
    res = solve_qp(np.ones((2, 2)), [conn], policy=policy)
    assert res is not None and res.found is found and res.success is found
    assert res.found == (res.status in FOUND)
    if not found:
        assert res.status == QPStatus.INFEASIBLE and np.all(res.u == 0) and res.message
