"""conncbf.core.control.per_robot (``filter.mode=per_robot``): the split rows against team rows
written out from the paper (dense eigen-solve, eq. der_conn, eq. cbf_collision by hand), each
robot's QP against an independent solve (active sets enumerated in the plane, every pair; at a
crossing cvxpy's PSD form of the robot's share of the eigenspace condition), the guarantee of a short
run recomputed from the positions, the infeasible-robot count against the bound ‖g_i‖·u_max."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from conncbf.core.cbf import collision_constraints, collision_pair_rows, local_constraints
from conncbf.core.control import FilterParams, SafetyFilter
from conncbf.core.control.per_robot import PAIR_SHARE, belief_rows, split_pair_rows, split_rows
from conncbf.core.estimation import Estimate, exact_estimate
from conncbf.core.graph import GraphState, default_sigma, edges
from conncbf.core.layouts import circle
from conncbf.core.obstacles import Obstacles, obstacle_constraints
from conncbf.core.sim import simulate
from conncbf.core.tasks import make_task
from conncbf.errors import ParameterError
from tests.helpers import connected_layout, dense_fiedler, dense_gradient, fd_coefficients, laplacian

R, EPS, D_MIN, K = 4.0, 0.1, 0.7, 1.0


def embed(block, robot: int, n: int, N: int) -> np.ndarray:
    """A robot's rows over its own n inputs, as dense rows over the team's N·n inputs."""
    G = np.zeros((block.m, N * n))
    np.add.at(G, (block.rows, robot * n + block.cols), block.vals)
    return G


def state(seed: int, N: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """A connected layout and a desired input that squeezes the team (collision rows bind) while
    pushing robot 0 out (the λ2 row binds)."""
    rng = np.random.default_rng(seed)
    x = connected_layout(rng, N, 2, R)
    c = x.mean(axis=0)
    u = 2.0 * (c - x) + rng.normal(scale=0.5, size=x.shape)
    u[0] = 3.0 * (x[0] - c) / np.linalg.norm(x[0] - c)
    return x, u


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lambda2_shares_sum_to_the_team_row_by_hand(seed):
    x, _ = state(seed, 6)
    N, n = x.shape
    lam, _, g = dense_fiedler(x, R)
    p = FilterParams(eps=EPS, gain=K, d_min=D_MIN)
    st = GraphState(x, R, default_sigma(R), 2)
    rows = belief_rows(st, exact_estimate(st), p)
    total, b = np.zeros(N * n), 0.0
    for i in range(N):
        mine = split_rows(rows, i, n, 1.0 / N, only=i)
        assert mine.m == 1 and mine.n_vars == n
        G = embed(mine, i, n, N)
        assert np.all(np.delete(G[0].reshape(N, n), i, axis=0) == 0)  # its own input only
        total += G[0]
        b += float(mine.b[0])
    np.testing.assert_allclose(total, g.ravel(), rtol=1e-9, atol=1e-12)  # eq. der_conn (sign-free: squares)
    assert b == pytest.approx(-K * (lam - EPS), rel=1e-9, abs=1e-12)  # −α(λ2 − ε), eq. cbf


def test_lambda2_shares_of_differing_beliefs_sum_to_the_mean_alpha():
    x, _ = state(3, 4)
    N, n = x.shape
    st = GraphState(x, R, default_sigma(R), 2)
    ex = exact_estimate(st)
    beliefs = np.array([0.30, 0.25, 0.20, 0.15])
    rows = belief_rows(st, Estimate(beliefs, ex.vector), FilterParams(eps=EPS, gain=2.0, d_min=D_MIN))
    b = sum(float(split_rows(rows, i, n, 1.0 / N, only=i).b[0]) for i in range(N))
    assert b == pytest.approx(-np.mean(2.0 * (beliefs - EPS)))  # (1/N) Σ α(ĥ_i), linear α


@pytest.mark.parametrize("kind", ["collision", "collision-implicit", "local", "obstacle"])
def test_pair_and_obstacle_shares_sum_to_the_team_rows_by_hand(kind):
    x, _ = state(4, 5)
    N, n = x.shape
    pairs = np.array(list(itertools.combinations(range(N), 2)))
    if kind == "collision":
        block = collision_constraints(x, pairs, D_MIN, "linear", K)
    elif kind == "collision-implicit":
        block = collision_pair_rows(x, pairs, D_MIN, "linear", K)
    elif kind == "local":
        pairs = edges(x, R)
        block = local_constraints(x, pairs, R, "linear", K)
    else:
        obs = Obstacles.of(discs=[[9.0, 9.0, 1.0], [-6.0, 2.0, 0.5]])
        block = obstacle_constraints(x, obs, 0.2, "linear", K)
    share = 1.0 if kind == "obstacle" else PAIR_SHARE
    got: dict[tuple[int, int], list] = {}
    for i in range(N):
        if kind == "collision-implicit":
            mine = split_pair_rows(block, np.flatnonzero((block.i == i) | (block.j == i)), i, share)
        else:
            mine = split_rows(block, i, n, share)
        G = embed(mine, i, n, N)
        for r, q in enumerate(mine.pairs):
            got.setdefault(tuple(q), []).append((G[r], float(mine.b[r])))
    for q, parts in got.items():
        G, b = sum(p[0] for p in parts), sum(p[1] for p in parts)
        if kind == "obstacle":
            i, m = q
            assert len(parts) == 1
            pc = obs.a[m]  # discs: the closest point is the centre
            h = float(np.sum((x[i] - pc) ** 2)) - (obs.r[m] + 0.2) ** 2
            want = np.zeros(N * n)
            want[i * n : i * n + n] = 2.0 * (x[i] - pc)
        else:
            i, j = q
            assert len(parts) == 2  # both robots take half
            d = x[i] - x[j]
            sign = -1.0 if kind == "local" else 1.0
            h = sign * (float(d @ d) - (R**2 if kind == "local" else D_MIN**2))
            want = np.zeros(N * n)
            want[i * n : i * n + n], want[j * n : j * n + n] = sign * 2.0 * d, -sign * 2.0 * d
        np.testing.assert_allclose(G, want, rtol=1e-12, atol=1e-12)
        assert b == pytest.approx(-K * h, rel=1e-12)
    assert len(got) == (N * obs.m if kind == "obstacle" else len(pairs))


def qp2d(ud: np.ndarray, A: np.ndarray, b: np.ndarray, u_max: float | None) -> np.ndarray:
    """argmin ‖u − ud‖² over u ∈ R² s.t. A u ≥ b (and ‖u‖ ≤ u_max), by enumerating active sets:
    in the plane the optimum is ud itself, its projection onto one boundary (a line or the
    circle), or a vertex of two boundaries (two lines, a line and the circle); the feasible
    candidate of least cost is the optimum."""
    cands = [ud, *(ud + max(0.0, bk - a @ ud) / (a @ a) * a for a, bk in zip(A, b))]
    for (a1, b1), (a2, b2) in itertools.combinations(zip(A, b), 2):
        M = np.array([a1, a2])
        if abs(np.linalg.det(M)) > 1e-12:
            cands.append(np.linalg.solve(M, [b1, b2]))
    if u_max is not None:
        cands.append(ud * min(1.0, u_max / np.linalg.norm(ud)))
        for a, bk in zip(A, b):  # the line a·u = bk meets the circle at p0 ± t·(−a2, a1)/‖a‖
            p0 = bk / (a @ a) * a
            t2 = u_max**2 - p0 @ p0
            if t2 >= 0:
                w = np.array([-a[1], a[0]]) / np.linalg.norm(a)
                cands += [p0 + np.sqrt(t2) * w, p0 - np.sqrt(t2) * w]
    ok = [u for u in cands if np.all(A @ u >= b - 1e-9) and (u_max is None or u @ u <= u_max**2 * (1 + 1e-9))]
    return min(ok, key=lambda u: float((u - ud) @ (u - ud)))


def robot_rows_by_hand(x: np.ndarray, i: int, kind: str, E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Robot i's rows written out: its λ2 share (global) or its halves of the initial edges'
    rows (local), and its halves of every collision pair's row."""
    N = x.shape[0]
    A, b = [], []
    if kind == "global":
        lam, _, g = dense_fiedler(x, R)
        A.append(g[i])
        b.append(-K * (lam - EPS) / N)
    else:
        for a, c in E:
            if i in (a, c):
                d = x[a] - x[c]
                A.append(-2.0 * d if i == a else 2.0 * d)
                b.append(-K * (R**2 - d @ d) / 2)
    for j in range(N):
        if j != i:
            d = x[i] - x[j]
            A.append(2.0 * d)  # robot i's half: 2(x_i − x_j)ᵀ u_i ≥ −α(h_ij)/2, whichever is first
            b.append(-K * (d @ d - D_MIN**2) / 2)
    return np.array(A), np.array(b)


@pytest.mark.parametrize("kind, u_max", [("global", None), ("global", 0.9), ("local", None)])
@pytest.mark.parametrize("seed", [0, 5])
def test_each_robots_qp_against_slsqp_and_the_team_rows(kind, u_max, seed):
    x, ud = state(seed)
    N = x.shape[0]
    p = FilterParams(eps=EPS, gain=K, d_min=D_MIN, u_max=u_max, mode="per_robot", crossing="none")
    step = SafetyFilter(kind, R, p, initial_x=x).step(x, ud)
    assert step.result.found and step.per_robot_infeasible == 0
    E = edges(x, R)
    moved = 0.0
    for i in range(N):
        A, b = robot_rows_by_hand(x, i, kind, E)
        want = qp2d(ud[i], A, b, u_max)
        np.testing.assert_allclose(step.u[i], want, atol=2e-6)
        moved = max(moved, float(np.linalg.norm(want - ud[i])))
    assert moved > 0.1  # rows bind: the test compares constrained optima
    # every team row holds at the combined input (the shares sum to it)
    for i, j in itertools.combinations(range(N), 2):
        d = x[i] - x[j]
        assert 2.0 * d @ (step.u[i] - step.u[j]) >= -K * (d @ d - D_MIN**2) - 1e-9
    if kind == "global":
        lam, _, g = dense_fiedler(x, R)
        assert float(np.sum(g * step.u)) >= -K * (lam - EPS) - 1e-9
    # the centralized optimum of the same rows is at least as close to u_des (its feasible set contains ours)
    central = SafetyFilter(kind, R, FilterParams(eps=EPS, gain=K, d_min=D_MIN, u_max=u_max, crossing="none"),
                           initial_x=x).step(x, ud)
    assert np.linalg.norm(central.u - ud) <= np.linalg.norm(step.u - ud) + 1e-9
    assert np.isnan(central.robot_solve_max_s) and central.per_robot_infeasible == 0


SQUARE = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])  # side 3 m: λ2 = λ3


@pytest.mark.parametrize("seed", [1, 5])
def test_lmi_shares_at_a_crossing_against_per_robot_sdps(seed):
    """At the square (λ2 = λ3) the exact per-robot mode splits the eigenspace condition
    ``M(u) = Σ_i C_i u_i + D ⪰ 0`` as ``C_i u_i + D/N ⪰ 0``: each robot's QP (answered by the dense backend's SOC form) against
    cvxpy's PSD form of that share built here (finite-difference C, numpy eigenvectors, every pair's half row),
    and M(u) of the combined input, rebuilt the same way, is PSD."""
    import cvxpy as cp

    x, N, n, d_min = SQUARE, 4, 2, 2.9
    p = FilterParams(d_min=d_min, mode="per_robot")
    ud = np.random.default_rng(seed).normal(size=x.shape)
    ud[0] += [1.5, 0.0]
    ud[1] -= [1.5, 0.0]  # robots 0 and 1 pushed together: their collision halves bind
    got = SafetyFilter("global", R, p, initial_x=x).step(x, ud)
    assert got.eig_dim == 2 and got.result.found and "clarabel" not in got.result.backend
    w, Q = np.linalg.eigh(laplacian(x, R))
    C = fd_coefficients(x, Q[:, 1:3], R)
    D = np.diag(w[1:3] - p.eps)
    for i in range(N):
        u = cp.Variable(n)
        Mi = sum(C[:, :, i * n + c] * u[c] for c in range(n)) + D / N
        cons = [0.5 * (Mi + Mi.T) >> 0]
        for j in range(N):
            if j != i:
                d = x[i] - x[j]
                cons.append(2 * d @ u >= -(d @ d - d_min**2) / 2)
        # cvxpy's own PSD form at tolerance 1e-12 (CVXOPT stops 6e-5 off here: a flat minimum eigenvalue)
        cp.Problem(cp.Minimize(cp.sum_squares(u - ud[i])), cons).solve(
            solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        np.testing.assert_allclose(got.u[i], u.value, atol=1e-6)
    M = np.tensordot(C, got.u.ravel(), axes=([2], [0])) + D
    assert np.linalg.eigvalsh(0.5 * (M + M.T))[0] >= -1e-6
    assert np.linalg.norm(got.u - ud) > 0.1


class _Held:
    """An estimator whose robots hold what :meth:`Believing._estimate` says (no message rounds)."""

    name = "held"

    def reset(self, W, rng):
        pass

    def update(self, W):  # pragma: no cover - Believing._estimate answers instead
        raise AssertionError("not called")


class Believing(SafetyFilter):
    """A filter whose robots hold an estimate (not the eigen-solve): λ̂2,i of its own, the
    eigen-solve's vector."""

    beliefs = np.array([0.30, 0.25, 0.20, 0.15])

    def __init__(self, *args, **kw):
        super().__init__(*args, estimator=_Held(), **kw)

    def _estimate(self, st):
        return Estimate(self.beliefs, exact_estimate(st).vector)


def test_robots_with_an_estimate_take_their_own_lambda2_row():
    """At the square (λ2 = λ3) robots holding an estimate have one vector: the λ2 row of their
    beliefs (one row in the record), each robot's QP against the plane's active sets."""
    x, N = SQUARE, 4
    p = FilterParams(d_min=0.5, mode="per_robot")
    ud = np.random.default_rng(3).normal(size=x.shape) * 2.0
    got = Believing("global", R, p, initial_x=x).step(x, ud)
    assert got.eig_dim == 1 and got.result.found
    # at λ2 = λ3 the vector is the eigen-solver's choice: the one of the filter's own graph state
    v = exact_estimate(GraphState(x, R, default_sigma(R), p.eig_max + 1)).vector
    G = dense_gradient(x, R, v)  # eq. der_conn: robot i's component from its neighbours' v_j
    for i in range(N):
        g = G[i]
        A = [g] + [2.0 * (x[i] - x[j]) for j in range(N) if j != i]
        b = [-(Believing.beliefs[i] - EPS) / N] + [-(np.sum((x[i] - x[j]) ** 2) - 0.25) / 2 for j in range(N) if j != i]
        np.testing.assert_allclose(got.u[i], qp2d(ud[i], np.array(A), np.array(b), None), atol=2e-6)


def test_infeasible_robots_are_counted_and_relaxed_or_stopped():
    """Outside C (λ2 < ε) robot i needs ĝ_i·u_i ≥ α(ε − λ2)/N > 0; with ‖u_i‖ ≤ u_max it can
    reach at most ‖g_i‖·u_max, so the robots with ‖g_i‖·u_max < α(ε − λ2)/N are infeasible."""
    x = circle(4, 2.7)
    N = 4
    lam, _, g = dense_fiedler(x, R)
    assert lam < EPS
    need = K * (EPS - lam) / N
    reach = np.linalg.norm(g, axis=1)
    u_max = float(np.median(need / reach))
    expected = int(np.sum(reach * u_max < need))
    assert 0 < expected < N
    ud = np.zeros_like(x)
    for policy in ("relax", "stop"):
        p = FilterParams(eps=EPS, gain=K, d_min=0.5, u_max=u_max, mode="per_robot", infeasible=policy)
        step = SafetyFilter("global", R, p, initial_x=x).step(x, ud)
        assert step.per_robot_infeasible == expected
        assert step.result.found == (policy == "relax")
        assert str(step.result.status) == ("relaxed" if policy == "relax" else "infeasible")


@pytest.mark.parametrize("task, N, seed", [("disgregative", 4, 0), ("disgregative", 6, 2), ("consensus", 6, 1)])
def test_a_short_per_robot_run_keeps_every_barrier(task, N, seed):
    """From a start in C: the disconnecting input (gain 3) drives λ2 to ε, weighted consensus
    (gain 10) drives pairs to d_min (collision gain 5); every barrier recomputed from the positions stays ≥ −1e-9."""
    x0 = connected_layout(np.random.default_rng(seed), N, 2, R)
    lam0, _, _ = dense_fiedler(x0, R)
    d_min = D_MIN if task == "disgregative" else 0.78
    assert lam0 >= EPS
    p = FilterParams(eps=EPS, gain=K, d_min=d_min, collision_gain=None if task == "disgregative" else 5.0,
                     mode="per_robot")
    T = 4.0 if task == "disgregative" else 2.0
    r = simulate(x0, make_task(task, R, gain=3.0 if task == "disgregative" else 10.0),
                 SafetyFilter("global", R, p, initial_x=x0), dt=0.01, T=T)
    assert not r.stopped
    lam = np.array([dense_fiedler(x, R)[0] for x in r.x])
    dmin = np.array([min(np.linalg.norm(x[i] - x[j]) for i, j in itertools.combinations(range(N), 2)) for x in r.x])
    assert lam.min() >= EPS - 1e-9 and dmin.min() >= d_min - 1e-9
    if task == "disgregative":  # the barrier came close: it was tested
        assert lam.min() < EPS + 0.05
    else:
        assert dmin.min() < d_min + 0.03
    assert np.all(r.robot_solve_max_s > 0) and r.per_robot_infeasible.shape == r.t.shape


def test_mode_is_range_checked():
    with pytest.raises(ParameterError, match=r"filter\.mode"):
        FilterParams(mode="decentralised")


def test_same_start_same_run():
    """Determinism: the robots' QPs in robot order, nothing random; every table but the timings
    is the same from run to run."""
    x0 = connected_layout(np.random.default_rng(7), 5, 2, R)
    p = FilterParams(eps=EPS, d_min=D_MIN, mode="per_robot")
    a, b = (simulate(x0, make_task("disgregative", R, gain=3.0), SafetyFilter("global", R, p, initial_x=x0),
                     dt=0.01, T=0.5) for _ in range(2))
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert np.array_equal(a.qp_status, b.qp_status) and np.array_equal(a.per_robot_infeasible, b.per_robot_infeasible)
