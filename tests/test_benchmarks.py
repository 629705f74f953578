"""Fast checks of benchmarks/bench_filter.py (N = 4 and 10, 3 recorded states)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import bench_filter as bf
from conncbf.core.cbf import collision_constraints, local_constraints, spectral_constraints
from conncbf.core.graph import low_spectrum_gradients
from tests.helpers import REPO

SETUP = bf.Setup()
STEPS = 3


@pytest.fixture(scope="module", params=[4, 10])
def traj(request) -> bf.Trajectory:
    return bf.record_trajectory(request.param, STEPS, SETUP)


def _ctx(traj: bf.Trajectory, scenario: str) -> bf.Ctx:
    return bf.Ctx.make(SETUP, scenario, traj.x0)


def _exact(traj: bf.Trajectory, scenario: str, k: int) -> np.ndarray:
    x, ud = traj.xs[k], traj.uds[k]
    u_ref = bf.reference(x, ud, _ctx(traj, scenario))
    u_star, ok = bf.polish(x, ud, u_ref, _ctx(traj, scenario))
    assert ok
    return u_star


def test_layout_is_safe_start():
    for N in (4, 10, 40):
        x = bf.layout(N, SETUP)
        lam, _, _ = bf.dense_spectral_rows(x, SETUP)
        assert lam[0] > SETUP.eps
        d = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.eye(N) * 1e9
        assert d.min() > SETUP.d_min
    np.testing.assert_array_equal(bf.layout(10, SETUP), bf.layout(10, SETUP))


@pytest.mark.parametrize("scenario", bf.SCENARIOS)
@pytest.mark.parametrize("name", bf.METHOD_ORDER)
def test_methods_return_right_shape(traj, scenario, name):
    m = bf.METHODS[name]
    ctx = _ctx(traj, scenario)
    if m.prepare:
        m.prepare(ctx)
    for x, ud in zip(traj.xs, traj.uds):
        u = m.fn(x, ud, ctx)
        assert u.shape == (traj.N, 2)
        assert np.all(np.isfinite(u))


@pytest.mark.parametrize("scenario", bf.SCENARIOS)
@pytest.mark.parametrize("name", ["conncbf", "conncbf_active_set", "cvxpy_typical", "rps_style", "reference"])
def test_methods_agree_with_reference(traj, scenario, name):
    tol_err, tol_viol = bf.TOLERANCES[name]
    m = bf.METHODS[name]
    ctx = _ctx(traj, scenario)
    if m.prepare:
        m.prepare(ctx)
    for k, (x, ud) in enumerate(zip(traj.xs, traj.uds)):
        u = m.fn(x, ud, ctx)
        assert np.max(np.abs(u - _exact(traj, scenario, k))) <= tol_err
        assert bf.violation(x, u, _ctx(traj, scenario)).max <= tol_viol
    assert bf.TOLERANCES["rps_style"][0] >= 1e-2  # rps runs at reltol = feastol = 1e-2


def test_rows_match_conncbf(traj):
    """The benchmark builds its own rows (reference, evaluation): they must be conncbf's rows."""
    x = traj.xs[-1]
    lam, G, b = bf.dense_spectral_rows(x, SETUP)
    low = low_spectrum_gradients(x, SETUP.R, SETUP.sigma, SETUP.band, SETUP.k_max)
    np.testing.assert_allclose(lam, low.lambdas, rtol=1e-9, atol=1e-12)
    c = spectral_constraints(low.lambdas, low.grads, SETUP.eps)
    # eigenvectors have a sign ambiguity but gradient rows are quadratic in them
    np.testing.assert_allclose(G, c.dense(), rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(b, c.b, rtol=1e-9, atol=1e-12)
    pairs = bf.all_pairs(traj.N)
    Gp, bp = bf.pair_matrix(x, pairs, "collision", SETUP)
    cc = collision_constraints(x, pairs, SETUP.d_min)
    np.testing.assert_allclose(Gp.toarray(), cc.dense())
    np.testing.assert_allclose(bp, cc.b)
    E = _ctx(traj, "local").initial_edges
    Gl, bl = bf.pair_matrix(x, E, "local", SETUP)
    cl = local_constraints(x, E, SETUP.R)
    np.testing.assert_allclose(Gl.toarray(), cl.dense())
    np.testing.assert_allclose(bl, cl.b)
    u = np.random.default_rng(0).normal(size=x.shape)
    np.testing.assert_allclose(bf.pair_residual(x, u, pairs, "collision", SETUP), cc.residual(u))


def test_violation_counts_far_pairs():
    """Robot 2 is 9-10 m from the others (far beyond R and any pair cutoff) and rushes at them."""
    x = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0]])
    ctx = bf.Ctx.make(SETUP, "local", x)  # only edge (0, 1); collision rows for all 3 pairs
    u = np.array([[0.0, 0.0], [0.0, 0.0], [-100.0, 0.0]])
    v = bf.violation(x, u, ctx)
    # pair (0, 2): 2·(−10)·100 = −2000 ≥ −(100 − 0.25) fails by 1900.25
    assert v.kind == "collision" and v.pair == (0, 2)
    assert v.max == pytest.approx(2000 - (100 - SETUP.d_min**2))
    assert np.linalg.norm(x[0] - x[2]) > SETUP.R
    # a check restricted to pairs within R would have seen nothing
    near = np.array([[0, 1]])
    assert bf.pair_residual(x, u, near, "collision", SETUP).min() >= 0
    assert bf.violation(x, np.zeros_like(x), ctx).max == 0.0


def test_runner_reports_far_pair_violation(monkeypatch):
    """A wrong method that only breaks far pairs shows up in the runner's table as WRONG."""
    # a connected cluster {0, 1, 2} and robot 3 far away (no edge, collision rows only)
    x = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8], [10.0, 0.0]])
    ud = np.array([[-0.3, 0.1], [0.4, 0.0], [0.0, 0.5], [0.2, 0.2]])
    traj = bf.Trajectory(4, x, np.stack([x] * STEPS), np.stack([ud] * STEPS), ["-"] * STEPS, 0.0)

    def far_breaker(x, ud, ctx):
        u = bf.reference(x, ud, ctx).copy()
        u[3] = (-100.0, 0.0)  # rushes at the cluster, 8.5–10 m away
        return u

    monkeypatch.setitem(bf.METHODS, "far_breaker", bf.Method("far_breaker", far_breaker))
    monkeypatch.setattr(bf, "METHOD_ORDER", (*bf.METHOD_ORDER, "far_breaker"))
    opts = bf.Options(methods=("conncbf", "far_breaker"), budget_s=5, max_step_s=5)
    summary, _ = bf.run_size(traj, "local", SETUP, opts)
    by = {r["method"]: r for r in summary}
    assert by["conncbf"]["verdict"] == "ok"
    row = by["far_breaker"]
    assert row["verdict"] == "WRONG"
    u = far_breaker(x, ud, bf.Ctx.make(SETUP, "local", x))
    worst = -bf.pair_residual(x, u, np.array([[0, 3]]), "collision", SETUP)[0]
    assert worst > 1800 and row["max_violation"] == pytest.approx(worst)
    assert row["worst_row"] == "collision(0, 3)"
    # every pair within R is satisfied: only a check over all pairs sees the violation
    near = bf.all_pairs(4)[np.linalg.norm(x[bf.all_pairs(4)[:, 0]] - x[bf.all_pairs(4)[:, 1]], axis=1) <= SETUP.R]
    assert len(near) == 3 and bf.pair_residual(x, u, near, "collision", SETUP).min() >= -1e-9


def test_table_columns_and_parquet(tmp_path):
    traj = bf.record_trajectory(4, STEPS, SETUP)
    opts = bf.Options(budget_s=5, max_step_s=5)
    summary, steps = bf.run_size(traj, "global", SETUP, opts)
    assert [r["method"] for r in summary] == list(bf.METHOD_ORDER)
    for r in summary:
        assert tuple(r) == bf.TABLE_COLUMNS
        assert r["steps"] == STEPS
    by = {r["method"]: r for r in summary}
    assert by["conncbf"]["ratio_to_conncbf"] == pytest.approx(1.0)
    assert all(by[m]["verdict"] == "ok" for m in ("conncbf", "cvxpy_typical", "rps_style", "reference"))
    # the fast lower bound ignores collision rows: its answer must be flagged
    assert by["bound_closed_form"]["verdict"] == "WRONG"
    df = bf.summary_frame(summary)
    assert tuple(df.columns) == bf.TABLE_COLUMNS
    out, steps_path = bf.save(summary, steps, tmp_path / "b.parquet", {"conncbf_git": "x"})
    import polars as pl

    back = pl.read_parquet(out)
    assert set(bf.TABLE_COLUMNS) <= set(back.columns) and back.height == len(summary)
    assert pl.read_parquet(steps_path).height == len(steps)
    bf.print_table(summary)


def test_cli_quick(tmp_path, capsys):
    out = tmp_path / "q.parquet"
    rc = bf.main(["--quick", "--sizes", "4", "--steps", "2", "--scenarios", "local", "--out", str(out)])
    assert rc == 0 and out.exists()
    assert "conncbf" in capsys.readouterr().out


@pytest.mark.parametrize("module", sorted(p.stem for p in (REPO / "benchmarks").glob("*.py") if p.stem != "__init__"))
def test_every_benchmark_imports(module):
    """A benchmark that no longer imports (it calls a removed function) fails here, not when someone
    needs its numbers."""
    import importlib

    importlib.import_module(f"benchmarks.{module}")
