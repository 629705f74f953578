"""The passage and obstacle metrics of the one metrics entry point, on hand-made series whose
answers are counted by hand."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from conncbf.pipeline.metrics import DEADLOCK_U_DES, metrics

K = 6  # samples t = 0 .. 5 s


@dataclass
class Series:
    t: np.ndarray
    lambda2: np.ndarray
    min_distance: np.ndarray
    locational_cost: np.ndarray
    qp_status: np.ndarray
    slack: np.ndarray
    qp_solve_s: np.ndarray
    degenerate: np.ndarray | None = None
    edges_kept: np.ndarray | None = None
    n_collision_rows: np.ndarray | None = None
    collision_binding: np.ndarray | None = None
    discrete_retries: np.ndarray | None = None
    discrete_margin: np.ndarray | None = None
    u: np.ndarray | None = None
    u_des: np.ndarray | None = None
    min_clearance: np.ndarray | None = None
    holding: np.ndarray | None = None
    x: np.ndarray | None = None


def series(**kw) -> Series:
    base = dict(t=np.arange(K, dtype=float), lambda2=np.full(K, 0.5), min_distance=np.full(K, 1.0),
                locational_cost=np.full(K, np.nan), qp_status=np.array(["solved"] * K),
                slack=np.zeros(K), qp_solve_s=np.full(K, 1e-4))
    return Series(**{**base, **kw})


def test_robots_through_and_the_time_all_are_through():
    # three robots on the x axis; the crossing line at x = 1: robot 0 crosses at t = 1, robot 1 at
    # t = 3, robot 2 never
    x = np.zeros((K, 3, 2))
    x[:, 0, 0] = [0.5, 1.5, 2, 2, 2, 2]
    x[:, 1, 0] = [0, 0, 0.5, 1.2, 1.5, 1.5]
    x[:, 2, 0] = [-1] * K
    m = metrics(series(x=x), 0.1, 0.0, crossing=1.0)
    assert m.through_fraction == pytest.approx(2 / 3)
    assert m.time_all_through is None
    x[5, 2, 0] = 1.01  # robot 2 gets through in the last sample
    m = metrics(series(x=x), 0.1, 0.0, crossing=1.0)
    assert m.through_fraction == 1.0 and m.time_all_through == 5.0
    assert metrics(series(x=x), 0.1, 0.0).through_fraction is None  # no crossing line: no passage


def test_deadlock_kinds_count_the_rows_holding_the_stuck_team():
    u_des = np.full((K, 2, 2), 1.0)
    u = np.full((K, 2, 2), 0.5)
    u[1:4] = 0.0  # stuck at t = 1, 2, 3 (the last sample never counts)
    u[5] = 0.0
    holding = np.array(["", "collision+obstacle", "obstacle", "collision+obstacle", "", "obstacle"])
    m = metrics(series(u=u, u_des=u_des, holding=holding), 0.1, 0.0)
    assert m.deadlock_time == 3.0
    assert m.deadlock_kinds == {"collision+obstacle": 2, "obstacle": 1}
    assert m.deadlock_kind == "collision+obstacle"
    # a stuck team with no binding row is "none"; a small u_des is not a deadlock
    m = metrics(series(u=u, u_des=u_des, holding=np.array([""] * K)), 0.1, 0.0)
    assert m.deadlock_kinds == {"none": 3}
    small = np.full((K, 2, 2), 0.4 * DEADLOCK_U_DES)
    m = metrics(series(u=u, u_des=small, holding=holding), 0.1, 0.0)
    assert m.deadlock_time == 0.0 and m.deadlock_kinds == {} and m.deadlock_kind is None


def test_edges_formed_are_the_new_pairs_within_R():
    x = np.zeros((K, 4, 2))
    x[0] = [[0, 0], [1, 0], [5, 0], [9, 0]]  # initial edges (R = 1.5): (0, 1)
    x[-1] = [[0, 0], [1, 0], [2, 0], [9, 0]]  # now (0, 1), (1, 2)
    assert metrics(series(x=x), 0.1, 0.0, R=1.5).edges_formed == 1
    assert metrics(series(x=x), 0.1, 0.0).edges_formed is None


def test_clearance_and_the_obstacle_claim():
    m = metrics(series(), 0.1, 0.2)
    assert m.min_clearance is None and m.obstacle_steps is None
    assert "obstacle" not in m.guarantee("global")["claims"]
    clear = np.array([0.3, 0.1, 0.0, -1e-10, 0.05, 0.2])
    m = metrics(series(min_clearance=clear), 0.1, 0.2)
    assert m.min_clearance == -1e-10 and m.obstacle_steps == 0  # within the 1e-9 tolerance
    g = m.guarantee("none")
    assert "obstacle" in g["claims"] and not g["lost"] and g["obstacle_steps"] == 0
    clear[3] = -0.01
    m = metrics(series(min_clearance=clear), 0.1, 0.2)
    assert m.obstacle_steps == 1 and not m.verdict()["clearance_held"] and not m.verdict()["ok"]
    assert m.guarantee("local")["lost"] and m.guarantee("local")["obstacle_steps"] == 1
    assert not m.guarantee("off")["lost"]  # off guarantees nothing
    assert m.as_dict()["min_clearance"] == -0.01
