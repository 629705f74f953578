"""Initial layouts: the generators' geometry and the named paper starts' λ2(0), checked with networkx."""

from __future__ import annotations

import itertools
import math

import networkx as nx
import numpy as np
import pytest

from conncbf.core import layouts
from conncbf.errors import ParameterError
from tests.helpers import disk_graph_connected


def nx_lambda2(x: np.ndarray, R: float) -> float:
    """λ2 of the weighted graph of eq. (weight), a_ij = exp((R² − d²)²/σ) − 1 (d ≤ R), σ = R⁴/ln 2,
    built and solved by networkx (dense Laplacian eigenvalues, not conncbf's code)."""
    sigma = R**4 / math.log(2.0)
    G = nx.Graph()
    G.add_nodes_from(range(len(x)))
    for i, j in itertools.combinations(range(len(x)), 2):
        d2 = float(np.sum((x[i] - x[j]) ** 2))
        if d2 <= R * R:
            G.add_edge(i, j, weight=math.exp((R * R - d2) ** 2 / sigma) - 1.0)
    L = nx.laplacian_matrix(G, nodelist=range(len(x)), weight="weight").toarray()
    return float(np.sort(np.linalg.eigvalsh(L))[1])


@pytest.mark.parametrize(
    "name, R, stated",
    [
        ("disgregative_4", 4.0, 0.058),  # reason: "λ2(0)=0.058 in (0, ε)"
        ("disgregative_40", 4.5, 2.934),  # reason: "λ2(0)=2.934 > ε"
        ("consensus_9", 7.0, 0.1583),  # CONSENSUS_9 comment: "λ2(0) = 0.1583"
        ("coverage_4", 3.0, 2.5),  # reason: "λ2(0)=2.5"
    ],
)
def test_named_layouts_have_the_stated_lambda2(name, R, stated):
    x = layouts.named(name)
    digits = len(str(stated).split(".")[1])
    assert round(nx_lambda2(x, R), digits) == pytest.approx(stated, abs=1e-12)


def test_named_layout_reasons_hold():
    eps = 0.1
    assert 0 < nx_lambda2(layouts.named("disgregative_4"), 4.0) < eps  # x(0) in D \ C
    assert nx_lambda2(layouts.named("disgregative_40"), 4.5) > eps  # x(0) in C
    cov = layouts.named("coverage_4")
    assert cov.shape == (4, 2) and np.all(cov[:, 0] >= 0) and np.all(cov[:, 0] <= 10)
    assert np.all(cov[:, 1] >= 0) and np.all(cov[:, 1] <= 5)  # inside the 10 x 5 domain
    dists = [np.linalg.norm(a - b) for a, b in itertools.combinations(cov, 2)]
    assert max(dists) <= 3.0  # complete initial graph at R = 3
    x9 = layouts.named("consensus_9")
    assert min(np.linalg.norm(a - b) for a, b in itertools.combinations(x9, 2)) > 1.5  # d_min = 1.5


def test_named_returns_a_copy():
    a = layouts.named("consensus_9")
    a[0, 0] = 99.0
    assert layouts.named("consensus_9")[0, 0] == 5.543


@pytest.mark.parametrize("n, dim", [(4, 2), (7, 3)])
def test_circle_geometry(n, dim):
    x = layouts.circle(n, 2.5, dim)
    assert x.shape == (n, dim)
    np.testing.assert_allclose(np.hypot(x[:, 0], x[:, 1]), 2.5, rtol=0, atol=1e-12)
    ang = np.mod(np.arctan2(x[:, 1], x[:, 0]), 2 * np.pi)
    np.testing.assert_allclose(ang, 2 * np.pi * np.arange(1, n + 1) / (n + 1), atol=1e-12)
    if dim == 3:
        assert np.all(x[:, 2] == 0)


def test_grid_geometry():
    x = layouts.grid(40, 1.0)
    assert x.shape == (40, 2)
    np.testing.assert_allclose(x.mean(axis=0), 0.0, atol=1e-12)
    nn = [min(np.linalg.norm(x[i] - x[j]) for j in range(40) if j != i) for i in range(40)]
    np.testing.assert_allclose(nn, 1.0)  # every robot has a neighbour exactly one spacing away
    assert len(np.unique(x[:, 0])) == 7  # ceil(sqrt(40)) columns
    j = layouts.grid(40, 1.0, jitter=0.1, seed=3)
    assert np.max(np.abs(j - x)) <= 0.1 and not np.array_equal(j, x)
    np.testing.assert_array_equal(j, layouts.grid(40, 1.0, jitter=0.1, seed=3))


@pytest.mark.parametrize("n, dim, d_min, seed", [(6, 2, 0.5, 0), (10, 3, 0.3, 4), (5, 2, 0.0, 11)])
def test_random_connected_is_connected_and_spread(n, dim, d_min, seed):
    R = 3.0
    x = layouts.random_connected(n, R, dim, None, d_min, seed)
    assert x.shape == (n, dim)
    assert disk_graph_connected(x, R)
    assert nx_lambda2(x, R) > 1e-6
    assert min(np.linalg.norm(a - b) for a, b in itertools.combinations(x, 2)) > d_min
    np.testing.assert_array_equal(x, layouts.random_connected(n, R, dim, None, d_min, seed))  # seeded


def test_a_large_team_is_placed_one_robot_at_a_time_inside_C():
    # 100 robots at the CLI's defaults (R = 4, d_min = 0.5, ε = 0.1): uniform draws of all at once
    # keep every pair apart with probability ~e^-10 in the densest box; sequential placement does
    R, d_min, eps = 4.0, 0.5, 0.1
    x = layouts.random_connected(100, R, 2, None, d_min, 0, min_lambda2=eps)
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))[np.triu_indices(100, 1)]
    assert d.min() > d_min and disk_graph_connected(x, R)
    assert nx_lambda2(x, R) > eps
    np.testing.assert_array_equal(x, layouts.random_connected(100, R, 2, None, d_min, 0, min_lambda2=eps))


def test_random_connected_box_is_respected():
    x = layouts.random_connected(5, 4.0, 2, box=3.0, seed=1)
    assert np.all((x >= 0) & (x <= 3.0))


def test_impossible_random_layout_is_one_clear_error():
    with pytest.raises(ParameterError, match=r"^filter\.d_min=") as e:
        layouts.random_connected(6, 1.0, 2, box=1.0, d_min=0.9, seed=0)  # 6 points > 0.9 apart in a unit box
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("call, key", [(lambda: layouts.circle(3, -1.0), "robots.radius"),
                                       (lambda: layouts.grid(3, 0.0), "robots.spacing"),
                                       (lambda: layouts.named("nope"), "robots.layout")])
def test_bad_parameters_name_the_key(call, key):
    with pytest.raises(ParameterError) as e:
        call()
    assert str(e.value).startswith(f"{key}=")


@pytest.mark.parametrize("n, seed", [(4, 7), (8, 5), (16, 2)])  # seeds whose connected draw had λ2(0) < 0.1
def test_random_start_inside_C(n, seed):
    R, eps = 4.0, 0.1
    loose = layouts.random_connected(n, R, 2, None, 0.8, seed)
    x = layouts.random_connected(n, R, 2, None, 0.8, seed, min_lambda2=eps)
    assert nx_lambda2(loose, R) < eps < nx_lambda2(x, R)  # the threshold changed the draw, checked by networkx
    assert min(np.linalg.norm(a - b) for a, b in itertools.combinations(x, 2)) > 0.8


def test_min_lambda2_must_be_positive():
    with pytest.raises(ParameterError, match=r"robots\.min_lambda2"):
        layouts.random_connected(4, 4.0, 2, min_lambda2=0.0)
