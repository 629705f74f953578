"""Obstacle rows in the one filter step, against the independent reference step
(:mod:`tests.oracles.filter_oracle`, obstacles written out with a bisected closest point),
and the clearance guarantee on simulated runs (sampled-data check on): every robot's body keeps
clear of every obstacle, ``d − ρ ≥ −1e-9`` m at every step, with obstacle rows binding."""

from __future__ import annotations

import numpy as np
import pytest

from conncbf.core.control import FilterParams, SafetyFilter
from conncbf.core.obstacles import Obstacles
from conncbf.core.sim import simulate
from conncbf.core.tasks import Passage
from tests.oracles.filter_oracle import closest_on_segment, oracle_step

R = 2.0
#: a wall along x = 0 with a gap of 0.6 m around y = 0 (capsules of radius 0.05), and a disc
WALLS = [[0.0, 0.35, 0.0, 3.0, 0.1], [0.0, -0.35, 0.0, -3.0, 0.1]]
DISCS = [[-1.2, 1.0, 0.25]]
WORLD = Obstacles.of(DISCS, WALLS)
CAPSULES = [(WORLD.a[m], WORLD.b[m], WORLD.r[m]) for m in range(WORLD.m)]
BODY = 0.1


def team(rng, N: int) -> np.ndarray:
    """N robots left of the wall, in range of each other, clear of every obstacle."""
    while True:
        x = np.c_[rng.uniform(-1.6, -0.4, N), rng.uniform(-0.9, 0.9, N)]
        d = np.linalg.norm(x[:, None] - x[None], axis=2)[np.triu_indices(N, 1)]
        if d.min() > 0.25 and WORLD.clearance(x, BODY).min() > 0.02 and d.max() < R:
            return x


@pytest.mark.parametrize("kind", ["global", "local", "none"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_step_with_obstacles_matches_the_reference(kind, seed):
    rng = np.random.default_rng(seed)
    x = team(rng, 5)
    u_des = np.c_[np.full(5, 1.5), rng.normal(0, 0.4, 5)]  # drive into the wall
    u_des[0] = (np.array(DISCS[0][:2]) - x[0]) * 2.0  # and one robot into the disc
    p = FilterParams(discrete="off", d_min=0.2, eps=0.05)
    flt = SafetyFilter(kind, R, p, initial_x=x, obstacles=WORLD, robot_radius=BODY)
    got = flt.step(x, u_des)
    ref = oracle_step(kind, R, x, u_des, p, initial_x=x, obstacles=CAPSULES, robot_radius=BODY)
    assert ref.status == "solved" and got.result is not None and got.result.found
    assert ref.binding.get("obstacle", 0) >= 1  # the case is built for the obstacle rows
    tol = 1e-9 if ref.exact and got.eig_dim <= 1 else 1e-7
    assert np.abs(got.u - ref.u).max() <= tol * (1.0 + np.abs(u_des).max())


def test_without_obstacles_the_step_is_unchanged(rng):
    x = team(rng, 5)
    u_des = rng.normal(size=x.shape)
    p = FilterParams(discrete="off", d_min=0.2)
    a = SafetyFilter("global", R, p, initial_x=x).step(x, u_des)
    b = SafetyFilter("global", R, p, initial_x=x, obstacles=Obstacles.of()).step(x, u_des)
    assert np.array_equal(a.u, b.u)


@pytest.mark.parametrize("kind,dt", [("global", 0.05), ("local", 0.05), ("none", 0.1), ("global", 0.2)])
def test_bodies_stay_clear_of_every_obstacle_at_every_step(kind, dt):
    rng = np.random.default_rng(7)
    x0 = team(rng, 4)
    p = FilterParams(d_min=0.2, eps=0.05, gain=2.0)
    flt = SafetyFilter(kind, R, p, initial_x=x0, obstacles=WORLD, robot_radius=BODY)
    clear: list[float] = []
    binding: list[int] = []

    def watch(k, rec):
        clear.append(float(WORLD.clearance(rec.x, BODY).min()))

    orig = flt.step

    def step(x, u_des):
        s = orig(x, u_des)
        if s.result is not None:
            binding.append(int(s.result.binding("obstacle").size))
        return s

    flt.step = step  # type: ignore[method-assign]
    r = simulate(x0, Passage(goal=[1.5, 0.0], spacing=0.4), flt, dt, 6.0, on_step=watch)
    assert len(clear) == r.n_steps
    assert min(clear) >= -1e-9
    for k in range(0, r.n_steps, max(1, r.n_steps // 10)):  # the recorded clearance, recomputed
        want = min(np.linalg.norm(xi - closest_on_segment(xi, a, b)) - rad - BODY
                   for xi in r.x[k] for a, b, rad in CAPSULES)
        assert r.min_clearance[k] == pytest.approx(want, abs=1e-12)
    assert max(binding) >= 1  # the obstacle rows shaped the input (not "not binding")
    assert r.min_distance.min() >= 0.2 - 1e-9
    if kind == "global":
        assert r.lambda2.min() >= 0.05 - 1e-9
