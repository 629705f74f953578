"""Obstacle barriers against independent computations: closest points by dense sampling of the
segment, gradients by central differences, convexity by Jensen's inequality, the safe radius by
its defining equation and by the worst input, the rows against a hand-written loop."""

from __future__ import annotations

import numpy as np
import pytest

from conncbf.core.cbf import class_k
from conncbf.core.obstacles import Obstacles, obstacle_constraints, obstacle_safe_radius
from conncbf.errors import ParameterError

WORLD = Obstacles.of(discs=[[1.0, 2.0, 0.5]], walls=[[0.0, -3.0, 0.0, -0.6, 0.2], [-1.0, 1.0, 2.0, 3.0, 0.1]])


def _closest_by_sampling(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    s = np.linspace(0.0, 1.0, 200001)[:, None]
    pts = a + s * (b - a)
    return pts[np.argmin(np.sum((pts - p) ** 2, axis=1))]


@pytest.fixture
def points(rng) -> np.ndarray:
    return rng.uniform(-4.0, 4.0, size=(12, 2))


def test_parsing_and_bad_shapes():
    assert WORLD.m == 3 and WORLD.dim == 2
    assert np.allclose(WORLD.r, [0.5, 0.1, 0.05])  # walls: half their thickness
    assert np.allclose(WORLD.a[0], WORLD.b[0])  # a disc is a capsule of zero length
    with pytest.raises(ParameterError, match=r"world.discs\[0\]"):
        Obstacles.of(discs=[[1.0, 2.0]])
    with pytest.raises(ParameterError, match=r"world.walls\[0\]"):
        Obstacles.of(walls=[[0.0, 0.0, 1.0, 1.0]])
    with pytest.raises(ParameterError, match="radii"):
        Obstacles.of(discs=[[0.0, 0.0, -1.0]])
    assert Obstacles.of().m == 0


def test_closest_points_match_dense_sampling(points):
    got = WORLD.closest(points)
    for i, p in enumerate(points):
        for m in range(WORLD.m):
            want = _closest_by_sampling(p, WORLD.a[m], WORLD.b[m])
            assert np.allclose(got[i, m], want, atol=5e-5)


def test_barrier_gradient_matches_central_differences(points):
    rr = 0.15
    diff, h = WORLD.barrier(points, rr)
    tau = 1e-6
    for i, p in enumerate(points):
        for m in range(WORLD.m):
            fd = np.zeros(2)
            for k in range(2):
                e = np.zeros(2)
                e[k] = tau
                hp = Obstacles(WORLD.a[m:m + 1], WORLD.b[m:m + 1], WORLD.r[m:m + 1]).barrier((p + e)[None], rr)[1][0, 0]
                hm = Obstacles(WORLD.a[m:m + 1], WORLD.b[m:m + 1], WORLD.r[m:m + 1]).barrier((p - e)[None], rr)[1][0, 0]
                fd[k] = (hp - hm) / (2 * tau)
            assert np.allclose(2.0 * diff[i, m], fd, rtol=1e-6, atol=1e-6)
            d = np.linalg.norm(p - _closest_by_sampling(p, WORLD.a[m], WORLD.b[m]))
            assert h[i, m] == pytest.approx(d * d - (WORLD.r[m] + rr) ** 2, abs=1e-4)


def test_barrier_is_convex_along_random_chords(rng):
    """Jensen: h(θx + (1 − θ)y) ≤ θ h(x) + (1 − θ) h(y) (what makes the Euler step safe)."""
    for _ in range(200):
        x, y = rng.uniform(-4, 4, size=(2, 1, 2))
        th = rng.uniform()
        hx, hy = WORLD.barrier(x, 0.1)[1], WORLD.barrier(y, 0.1)[1]
        hm = WORLD.barrier(th * x + (1 - th) * y, 0.1)[1]
        assert np.all(hm <= th * hx + (1 - th) * hy + 1e-12)


@pytest.mark.parametrize("alpha,gain", [("linear", 1.0), ("linear", 3.0), ("cubic", 2.0)])
def test_safe_radius_by_its_equation_and_by_the_worst_input(alpha, gain):
    rho = np.array([0.2, 0.55, 1.0])
    U = 0.7
    d = obstacle_safe_radius(U, rho, alpha, gain)
    assert np.allclose(class_k(d * d - rho * rho, alpha, gain), 2.0 * d * U, rtol=1e-9)
    # beyond d*, the worst input (speed U straight at the obstacle) still meets the row
    for dd, r in zip(d * 1.01, rho):
        x = np.array([[dd, 0.0]])
        obs = Obstacles(np.zeros((1, 2)), np.zeros((1, 2)), np.array([r]))
        c = obstacle_constraints(x, obs, 0.0, alpha, gain)
        assert c.residual(np.array([[-U, 0.0]]))[0] >= 0.0
        x = np.array([[0.99 * dd / 1.01, 0.0]])  # inside d*: the worst input violates it
        c = obstacle_constraints(x, obs, 0.0, alpha, gain)
        assert c.residual(np.array([[-U, 0.0]]))[0] < 0.0


def test_rows_against_a_hand_written_loop(points):
    rr, k = 0.1, 2.0
    c = obstacle_constraints(points, WORLD, rr, "linear", k)
    G = c.dense()
    assert G.shape == (points.shape[0] * WORLD.m, points.size)
    for row, (i, m) in enumerate(c.pairs):
        p = _closest_by_sampling(points[i], WORLD.a[m], WORLD.b[m])
        want = np.zeros(points.size)
        want[2 * i:2 * i + 2] = 2.0 * (points[i] - p)
        assert np.allclose(G[row], want, atol=2e-4)
        h = np.sum((points[i] - p) ** 2) - (WORLD.r[m] + rr) ** 2
        assert c.b[row] == pytest.approx(-k * h, abs=1e-3)
    sub = obstacle_constraints(points, WORLD, rr, "linear", k, pairs=np.array([[3, 2], [0, 1]]))
    assert np.allclose(sub.dense(), G[[3 * WORLD.m + 2, 1]])


def test_clearance_is_the_distance_minus_both_radii(points):
    cl = WORLD.clearance(points, 0.1)
    for i, p in enumerate(points):
        for m in range(WORLD.m):
            d = np.linalg.norm(p - _closest_by_sampling(p, WORLD.a[m], WORLD.b[m]))
            assert cl[i, m] == pytest.approx(d - WORLD.r[m] - 0.1, abs=5e-5)
