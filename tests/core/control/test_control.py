"""conncbf.core.control: parameters (one source of defaults), row selection, back-off scheduler,
the safety filter object and the Filter protocol the simulator runs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from omegaconf import OmegaConf

from conncbf import FilterParams as TopLevelFilterParams
from conncbf import make_task, simulate
from conncbf.core.cbf import collision_constraints, local_constraints
from conncbf.core.control import (
    Backoff,
    Filter,
    FilterParams,
    FilterStep,
    RowGenerator,
    SafetyFilter,
    WarmStart,
    safe_radius,
)
from conncbf.core.graph import edge_weights, edges
from conncbf.core.qp import solve_qp
from conncbf.errors import ParameterError


def grid(N: int, spacing: float, seed: int = 0) -> np.ndarray:
    c = math.ceil(math.sqrt(N))
    k = np.arange(N)
    return np.stack([k % c, k // c], axis=1) * spacing + np.random.default_rng(seed).uniform(-0.05, 0.05, (N, 2))


def conf(group: str, name: str) -> dict:
    """The group's defaults as the CLI composes them (Hydra, the structured schema)."""
    from conncbf.pipeline.config import compose_many

    (cfg,) = compose_many([[f"{group}={name}"]])
    return OmegaConf.to_container(cfg[group])  # type: ignore[return-value]


# --- one source of defaults ---------------------------------------------------------------------


def test_filter_params_defaults_equal_the_cli_defaults():
    cli = conf("filter", "default")
    lib = dataclasses.asdict(FilterParams())
    assert set(cli) == set(lib)
    assert {k: cli[k] for k in lib} == lib
    assert TopLevelFilterParams is FilterParams


def test_consensus_default_weighting_equals_the_cli():
    cli = conf("task", "consensus")
    task = make_task("consensus", R=4.0)
    assert task.weighting == cli["weighting"] == "weighted" and task.gain == cli["gain"]
    x = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.5]])
    A = edge_weights(x, 4.0)
    L = np.diag(A.sum(axis=1)) - A
    assert np.allclose(task.desired(x, 0.0), -L @ x)  # docs/configs.md: u = −Lx


@pytest.mark.parametrize("name", ["disgregative", "coverage"])
def test_task_defaults_equal_the_cli(name):
    cli = conf("task", name)
    task = make_task(name, R=4.0)
    assert task.gain == cli["gain"]
    if name == "coverage":
        assert list(task.domain) == cli["domain"] and task.resolution == cli["resolution"]
        assert task.density.base == cli["density"]["base"] and task.density.bumps == cli["density"]["bumps"]


@pytest.mark.parametrize(
    "key, value",
    [("eps", 0.0), ("gain", -1.0), ("d_min", -0.1), ("tol", 0.0), ("slack_penalty", 0.0), ("u_max", 0.0),
     ("collision_gain", -2.0), ("eig_band", -0.1), ("eig_max", 0), ("alpha", "quartic"), ("infeasible", "ignore"),
     ("solver", "osqp")],
)
def test_each_key_is_range_checked_by_the_dataclass(key, value):
    with pytest.raises(ParameterError) as e:
        FilterParams(**{key: value})
    assert e.value.name == f"filter.{key}" and "must" in str(e.value)


# --- row selection ------------------------------------------------------------------------------


@pytest.mark.parametrize("alpha, gain", [("linear", 1.0), ("linear", 3.0), ("cubic", 2.0)])
def test_safe_radius_solves_alpha_of_h_equal_4dU(alpha, gain):
    U, d_min = 0.8, 0.5
    r = safe_radius(U, d_min, alpha, gain)
    h = r * r - d_min * d_min
    a = gain * h if alpha == "linear" else gain * h**3
    assert a == pytest.approx(4.0 * r * U, rel=1e-9)
    assert safe_radius(0.0, d_min, alpha, gain) == d_min


def test_violated_pairs_equal_brute_force_over_all_pairs():
    x = grid(30, 0.7)
    p = FilterParams(d_min=0.6)
    u = np.random.default_rng(1).normal(scale=0.5, size=x.shape)
    allp = np.array(np.triu_indices(30, 1)).T
    r = collision_constraints(x, allp, 0.6).residual(u)
    U = float(np.linalg.norm(u, axis=1).max())
    brute = allp[r < -1e-9 * (1.0 + np.abs(collision_constraints(x, allp, 0.6).b))]
    got = RowGenerator(x, p).violated_pairs(u, U)
    assert brute.size and np.array_equal(got, brute)


def test_candidates_are_the_pairs_within_the_safe_radius():
    x = grid(40, 0.9)
    p = FilterParams(d_min=0.5)
    U = 0.3
    r = safe_radius(U, 0.5, "linear", 1.0)
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    i, j = np.triu_indices(40, 1)
    keep = d[i, j] <= r
    assert np.array_equal(RowGenerator(x, p).candidates(U), np.stack([i[keep], j[keep]], 1))


def test_violated_edges_of_the_local_rows():
    from conncbf.core.cbf import local_pair_rows

    x = grid(9, 1.0)
    E = edges(x, 1.6)
    local = local_pair_rows(x, E, 1.6)
    u = np.random.default_rng(2).normal(scale=2.0, size=x.shape)
    dense = local_constraints(x, E, 1.6)
    expect = np.flatnonzero(dense.residual(u) < -1e-9 * (1.0 + np.abs(dense.b)))
    assert expect.size and np.array_equal(RowGenerator(x, FilterParams(), local).violated_edges(u), expect)


def test_warm_start_fixed_rows():
    w = WarmStart(local=np.array([0, 2]), fixed=np.array([0, 3, 5]))
    assert np.array_equal(w.fixed_rows(4), [0, 3, 4, 6])


# --- back-off -----------------------------------------------------------------------------------


def test_backoff_skips_1_2_4_up_to_64_and_resets_on_success():
    b = Backoff()
    skips = []
    for _ in range(9):
        assert b.ready()
        b.failure()
        n = 0
        while not b.ready():
            b.tick()
            n += 1
        skips.append(n)
    assert skips == [1, 2, 4, 8, 16, 32, 64, 64, 64]
    b.success()
    b.failure()
    assert b.skip == 1


# --- the filter object --------------------------------------------------------------------------


def test_safety_filter_is_the_filter_protocol_and_checks_its_setup():
    x = grid(4, 1.0)
    assert isinstance(SafetyFilter("global", 2.0, FilterParams(), initial_x=x), Filter)
    for args, name in [(("central", 2.0), "controller"), (("global", 0.0), "robots.R"), (("global", 0.4), "filter.d_min")]:
        with pytest.raises(ParameterError) as e:
            SafetyFilter(*args, FilterParams())
        assert e.value.name == name
    with pytest.raises(ParameterError, match="initial_x"):
        SafetyFilter("local", 2.0, FilterParams())


def test_global_step_equals_the_all_pairs_qp():
    from conncbf.core.cbf import spectral_constraints
    from conncbf.core.graph import low_spectrum_gradients

    x = grid(16, 0.8)
    p = FilterParams(d_min=0.6)
    u_des = np.random.default_rng(3).normal(scale=0.5, size=x.shape)
    step = SafetyFilter("global", 2.0, p, initial_x=x).step(x, u_des)
    low = low_spectrum_gradients(x, 2.0, band=p.eig_band, k_max=p.eig_max)
    conn = spectral_constraints(low.lambdas, low.grads, p.eps)
    full = solve_qp(u_des, [conn, collision_constraints(x, np.array(np.triu_indices(16, 1)).T, p.d_min)], solver="clarabel", tol=1e-12)
    assert np.allclose(step.u, full.u, atol=1e-6) and step.n_collision_rows < 120


def test_reused_filter_gives_the_same_run_after_reset():
    x0 = grid(9, 1.0)
    f = SafetyFilter("global", 2.0, FilterParams(d_min=0.5, solver="active_set"), initial_x=x0)
    task = make_task("disgregative", R=2.0)
    a = simulate(x0, task, f, dt=0.05, T=0.5)
    b = simulate(x0, task, f, dt=0.05, T=0.5)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.qp_status, b.qp_status)


class Scaled:
    """A plugged-in filter: halves the desired input (no QP)."""

    R = 3.0

    def __init__(self) -> None:
        self.resets = 0

    def reset(self, x0: np.ndarray, dt: float | None = None) -> None:
        self.resets += 1

    def step(self, x: np.ndarray, u_des: np.ndarray) -> FilterStep:
        return FilterStep(0.5 * u_des, 1.0, 0.9, False, None, 0)


def test_simulate_runs_any_filter_with_the_protocol():
    x0 = grid(4, 1.0)
    f = Scaled()
    r = simulate(x0, make_task("disgregative", R=3.0), f, dt=0.1, T=0.3)
    assert f.resets == 1 and r.n_steps == 4 and set(r.qp_status) == {"off"}
    assert np.allclose(r.x[1:], r.x[:-1] + 0.1 * 0.5 * r.u_des[:-1])
    assert r.params["controller"] == "Scaled" and r.params["R"] == 3.0
    with pytest.raises(ParameterError, match="filter"):
        simulate(x0, make_task("disgregative", R=3.0), object(), dt=0.1, T=0.3)  # type: ignore[arg-type]
