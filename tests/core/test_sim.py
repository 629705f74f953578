"""Simulator: Euler integration, records, validation, determinism, policies."""

from __future__ import annotations

import numpy as np
import pytest

from conncbf import FilterParams, InfeasibleError, ParameterError, SafetyFilter, make_task, simulate
from conncbf.core.graph import fiedler, pairwise_distances
from conncbf.core.layouts import circle

X4 = circle(4, 2.7)


def test_euler_and_records():
    task = make_task("disgregative", R=4.0)
    r = simulate(X4, task, SafetyFilter("global", 4.0, FilterParams(d_min=1.0), initial_x=X4), dt=0.05, T=1.0)
    assert r.n_steps == 21 and np.allclose(r.t, 0.05 * np.arange(21))
    assert np.allclose(r.x[1:], r.x[:-1] + 0.05 * r.u[:-1])  # forward Euler, eq. (sinint)
    assert np.allclose(r.u_des[0], task.desired(X4, 0.0))
    for k in (0, 7, 20):
        assert r.lambda2[k] == pytest.approx(fiedler(r.x[k], 4.0).lambda2)
        d = pairwise_distances(r.x[k])[np.triu_indices(4, 1)]
        assert r.min_distance[k] == pytest.approx(d.min())
    assert np.allclose(r.h, r.lambda2 - 0.1)
    assert r.initial_edges.shape[1] == 2 and r.edge_kept.shape == (21, len(r.initial_edges))
    assert set(r.qp_status) <= {"solved", "closed_form", "relaxed"}
    assert np.all(np.isnan(r.locational_cost))


def test_off_applies_u_des_and_none_keeps_distance():
    task = make_task("consensus", R=4.0)
    x0 = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.9]])
    off = simulate(x0, task, SafetyFilter("off", 4.0, FilterParams(d_min=0.8), initial_x=x0), dt=0.01, T=3.0)
    assert np.allclose(off.u, off.u_des) and set(off.qp_status) == {"off"}
    assert off.min_distance.min() < 0.8  # consensus collapses the group
    none = simulate(x0, task, SafetyFilter("none", 4.0, FilterParams(d_min=0.8), initial_x=x0), dt=0.01, T=3.0)
    assert none.min_distance.min() >= 0.8 - 1e-3


def test_deterministic():
    task = make_task("coverage", R=4.0)
    x0 = np.array([[1.0, 1.0], [2.0, 1.0], [1.0, 2.0], [2.0, 2.0]])
    a = simulate(x0, task, SafetyFilter("global", 4.0, FilterParams(), initial_x=x0), dt=0.05, T=1.0)
    b = simulate(x0, make_task("coverage", R=4.0), SafetyFilter("global", 4.0, FilterParams(), initial_x=x0), dt=0.05, T=1.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.lambda2, b.lambda2)
    assert np.array_equal(a.locational_cost, b.locational_cost)


def test_stop_and_raise_policies_on_disconnection():
    # two robots just in range, pushed apart hard, speed-limited: the filter cannot hold λ2 ≥ ε
    x0 = np.array([[0.0, 0.0], [3.99, 0.0]])
    task = make_task("disgregative", R=4.0, gain=5.0)
    p = dict(eps=0.1, d_min=0.0, u_max=1e-3)
    r = simulate(x0, task, SafetyFilter("global", 4.0, FilterParams(infeasible="stop", **p), initial_x=x0), dt=0.01, T=1.0)
    assert r.stopped and r.n_steps == 1 and "infeasible" in r.message.lower()
    assert np.array_equal(r.u[-1], np.zeros((2, 2)))
    with pytest.raises(InfeasibleError):
        simulate(x0, task, SafetyFilter("global", 4.0, FilterParams(infeasible="raise", **p), initial_x=x0), dt=0.01, T=1.0)
    relaxed = simulate(x0, task, SafetyFilter("global", 4.0, FilterParams(**p), initial_x=x0), dt=0.01, T=0.1)
    assert not relaxed.stopped and relaxed.slack.max() > 0 and "relaxed" in set(relaxed.qp_status)


@pytest.mark.parametrize(
    "x0, R, fp, dt, T, controller, name",
    [
        (np.zeros((1, 2)), 4.0, {}, 0.01, 1.0, "global", "robots.n"),
        (X4, 0.0, {}, 0.01, 1.0, "global", "robots.R"),
        (X4, 4.0, {"eps": 0.0}, 0.01, 1.0, "global", "filter.eps"),
        (X4, 4.0, {"eps": -1.0}, 0.01, 1.0, "global", "filter.eps"),
        (X4, 4.0, {"d_min": -0.1}, 0.01, 1.0, "global", "filter.d_min"),
        (X4, 4.0, {"d_min": 4.0}, 0.01, 1.0, "global", "filter.d_min"),
        (X4, 4.0, {}, 0.0, 1.0, "global", "sim.dt"),
        (X4, 4.0, {}, -0.1, 1.0, "global", "sim.dt"),
        (X4, 4.0, {}, 0.01, 0.0, "global", "sim.T"),
        (np.array([[0.0, 0.0], [np.nan, 1.0]]), 4.0, {}, 0.01, 1.0, "global", "robots.positions"),
        (np.array([[0.0, 0.0], [np.inf, 1.0]]), 4.0, {}, 0.01, 1.0, "global", "robots.positions"),
        (np.array([[0.0, 0.0], [9.0, 0.0]]), 4.0, {}, 0.01, 1.0, "global", "robots.positions"),
        (X4, 4.0, {}, 0.01, 1.0, "centralised", "controller"),
        (X4, 4.0, {"alpha": "quartic"}, 0.01, 1.0, "global", "filter.alpha"),
        (X4, 4.0, {"infeasible": "ignore"}, 0.01, 1.0, "global", "filter.infeasible"),
        (X4, 4.0, {"u_max": 0.0}, 0.01, 1.0, "global", "filter.u_max"),
    ],
)
def test_bad_setup_names_parameter_and_range(x0, R, fp, dt, T, controller, name):
    with pytest.raises(ParameterError) as e:
        simulate(x0, make_task("disgregative", R=4.0), SafetyFilter(controller, R, FilterParams(**fp), initial_x=x0), dt=dt, T=T)
    assert e.value.name == name
    assert name in str(e.value) and ("must" in str(e.value) or "requires" in str(e.value))
