"""The sampled-data guarantee, with its condition, on a matrix of runs not tuned to any table.

Condition: the run starts in the safe set (λ2(x0) ≥ ε for the global filter, every pair at
d ≥ d_min, every initial edge within R for the local one). Claim: at every step every barrier is
≥ −1e-9 (``IN_C_TOL``), whatever the filter had to do — re-solve, scale its input or hold it
(``qp_status`` ``scaled`` / ``held``). The matrix crosses team size, dimension, range, step,
class-K function and gain (k·dt from 0.01 to 5, above 1 included: the discrete target is then
clamped at 0), desired inputs much faster than the paper's, each drawn from a seed, and both
filter modes (``filter.mode``: one team QP, or one QP per robot with its share of every row). Each
barrier is recomputed here from the stored positions (all pairs, dense eigenvalues), not read
from the filter's own figures.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from conncbf.core.control import FilterParams, SafetyFilter
from conncbf.core.sim import simulate

EPS = 0.1
TOL = 1e-9


class Push:
    """A constant random desired input of speed ``speed`` per robot (seeded), plus a pull of every
    robot towards robot 0 (``pull``): pushes the team apart and together at once."""

    name = "push"

    def __init__(self, N: int, n: int, speed: float, pull: float, seed: int) -> None:
        rng = np.random.default_rng(seed)
        d = rng.normal(size=(N, n))
        self.u = speed * d / np.linalg.norm(d, axis=1, keepdims=True)
        self.pull = pull

    def desired(self, x: np.ndarray, t: float) -> np.ndarray:
        return self.u + self.pull * (x[0] - x)

    def locational_cost(self, x: np.ndarray) -> float:
        return float("nan")


def lambda2(x: np.ndarray, R: float) -> float:
    """λ2 of eq. (weight)'s Laplacian, written out: every pair, dense ``eigvalsh``."""
    N = x.shape[0]
    sig = R**4 / np.log(2.0)
    A = np.zeros((N, N))
    for i, j in itertools.combinations(range(N), 2):
        d2 = float(np.sum((x[i] - x[j]) ** 2))
        if d2 <= R * R:
            A[i, j] = A[j, i] = np.exp((R * R - d2) ** 2 / sig) - 1.0
    return float(np.linalg.eigvalsh(np.diag(A.sum(axis=1)) - A)[1])


def min_distance(x: np.ndarray) -> float:
    return min(float(np.linalg.norm(x[i] - x[j])) for i, j in itertools.combinations(range(x.shape[0]), 2))


def start_in_C(N: int, n: int, R: float, d_min: float, seed: int, margin: float) -> np.ndarray:
    """A seeded random start with ε ≤ λ2 ≤ ε + margin·something and every pair beyond d_min: a
    random connected cloud scaled (bisection on the scale) until λ2 is just above ε."""
    rng = np.random.default_rng(seed)
    for _ in range(200):
        x = rng.uniform(0.0, R * 0.5 * N ** (1.0 / n), size=(N, n))
        if lambda2(x, R) > EPS and min_distance(x) > d_min:
            break
    else:  # pragma: no cover - the draw above succeeds for every case below
        raise AssertionError("no start")
    c = x.mean(axis=0)
    lo, hi = 1.0, 4.0  # λ2 falls as the cloud grows
    while lambda2(c + hi * (x - c), R) > EPS:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if lambda2(c + mid * (x - c), R) >= EPS + margin else (lo, mid)
    return c + lo * (x - c)


#: (N, n, R, dt, alpha, gain, speed, pull, d_min, kind) — k·dt from 0.01 to 5
CASES = [
    (4, 2, 4.0, 0.01, "linear", 1.0, 3.0, 0.0, 1.0, "global"),
    (4, 2, 4.0, 0.1, "linear", 9.9, 3.0, 0.0, 1.0, "global"),  # k·dt = 0.99
    (6, 2, 3.0, 0.05, "linear", 10.0, 5.0, 2.0, 0.5, "global"),  # k·dt = 0.5, fast input
    (6, 3, 3.0, 0.05, "cubic", 5.0, 4.0, 1.0, 0.5, "global"),
    (9, 2, 3.0, 0.1, "linear", 20.0, 3.0, 3.0, 0.5, "global"),  # k·dt = 2 (clamped)
    (5, 2, 4.0, 0.1, "linear", 50.0, 6.0, 0.0, 1.0, "global"),  # k·dt = 5 (clamped)
    (12, 2, 2.5, 0.05, "linear", 1.0, 4.0, 2.0, 0.4, "global"),
    (16, 3, 2.5, 0.1, "cubic", 20.0, 3.0, 2.0, 0.4, "global"),
    (25, 2, 2.5, 0.05, "linear", 5.0, 2.0, 1.0, 0.3, "global"),
    (6, 2, 3.0, 0.1, "linear", 9.0, 5.0, 3.0, 0.5, "local"),
    (9, 3, 3.0, 0.05, "cubic", 10.0, 4.0, 2.0, 0.5, "local"),
    (8, 2, 3.0, 0.1, "linear", 5.0, 6.0, 5.0, 0.6, "none"),
]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["centralized", "per_robot"])  # per_robot: docs/design.md#per-robot-qps
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("case", CASES, ids=[f"N{c[0]}-d{c[1]}-dt{c[3]}-{c[4]}-k{c[5]}-{c[9]}" for c in CASES])
def test_a_run_that_starts_safe_stays_safe(case, seed, mode):
    N, n, R, dt, alpha, gain, speed, pull, d_min, kind = case
    x0 = start_in_C(N, n, R, d_min, seed, margin=1e-6 if seed == 0 else 0.05)
    assert lambda2(x0, R) >= EPS and min_distance(x0) > d_min
    p = FilterParams(eps=EPS, gain=gain, alpha=alpha, d_min=d_min, mode=mode)
    flt = SafetyFilter(kind, R, p, initial_x=x0)
    r = simulate(x0, Push(N, n, speed, pull, seed), flt, dt=dt, T=40 * dt)
    assert not r.stopped
    edges = r.initial_edges
    for k in range(r.n_steps):
        x = r.x[k]
        assert min_distance(x) >= d_min - TOL, (k, min_distance(x))
        if kind == "global":
            assert lambda2(x, R) >= EPS - TOL, (k, lambda2(x, R))
        if kind == "local":
            d = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)
            assert d.max() <= R + TOL, (k, d.max())
    status = set(r.qp_status.tolist())
    assert status <= {"solved", "closed_form", "scaled", "held"}, status  # nothing relaxed from a safe start
    s = np.asarray(r.fallback_scale)
    assert np.all((s >= 0) & (s <= 1))
    assert np.array_equal(s < 1, np.isin(r.qp_status, ("scaled", "held")))
