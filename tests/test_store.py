"""Parquet run tables: values round-trip, metadata, atomic writes, 3-D, size/speed."""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from conncbf import FilterParams, SafetyFilter, make_task, simulate
from conncbf.core.sim import SimResult
from conncbf.pipeline.store import (
    COLUMNS,
    SCHEMA_VERSION,
    TABLES,
    atomic_path,
    atomic_write_bytes,
    read_table,
    table_metadata,
    write_run_tables,
)
from tests.conftest import disgregative4_positions as initial_positions

R = 4.0
META = {"run_id": "run-0001", "config_hash": "deadbeef"}


def run_sim(dim: int) -> SimResult:
    task = make_task("disgregative", R=R)
    return simulate(initial_positions(dim), task, SafetyFilter("global", R, FilterParams(d_min=1.0)), dt=0.05, T=1.0)


@pytest.fixture(scope="module", params=[2, 3], ids=["2d", "3d"])
def written(request, tmp_path_factory) -> tuple[SimResult, Path, dict[str, Path]]:
    result = run_sim(request.param)
    run_dir = tmp_path_factory.mktemp(f"run{request.param}d")
    paths = write_run_tables(run_dir, result, META)
    return result, run_dir, paths


def test_files_and_no_leftovers(written):
    result, run_dir, paths = written
    assert set(paths) == set(TABLES)
    assert {p.name for p in run_dir.iterdir()} == {f"{t}.parquet" for t in TABLES}


def test_steps_values(written):
    result, run_dir, _ = written
    df = read_table(run_dir, "steps")
    K = result.n_steps
    assert df.height == K
    assert df.schema["step"] == pl.Int32 and df.schema["n_constraints"] == pl.Int32
    assert df.schema["qp_iterations"] == pl.Int32 and df.schema["edges_kept"] == pl.Int32
    assert df.schema["t"] == pl.Float64 and df.schema["qp_status"] == pl.String
    assert df.schema["degenerate"] == pl.Boolean
    assert df["step"].to_list() == list(range(K))
    for col in ("t", "lambda2", "h", "min_distance", "qp_solve_s", "slack"):
        np.testing.assert_array_equal(df[col].to_numpy(), getattr(result, col), err_msg=col)
    for col in ("n_constraints", "n_active", "qp_iterations", "degenerate"):
        np.testing.assert_array_equal(df[col].to_numpy(), getattr(result, col), err_msg=col)
    np.testing.assert_array_equal(df["edges_kept"].to_numpy(), result.edge_kept.sum(axis=1))
    assert df["qp_status"].to_list() == list(result.qp_status)
    assert df["locational_cost"].is_nan().all()  # disgregative task: NaN, not null
    assert df["locational_cost"].null_count() == 0


def test_robots_values(written):
    result, run_dir, _ = written
    df = read_table(run_dir, "robots")
    K, N, n = result.x.shape
    axes = "xyz"[:n]
    expected = ["step", "t", "robot", *axes, *(f"u{a}" for a in axes), *(f"u{a}_des" for a in axes)]
    assert df.columns == expected
    assert df.height == K * N
    assert df.schema["robot"] == pl.Int32 and df.schema["step"] == pl.Int32
    df = df.sort(["step", "robot"])
    for d, a in enumerate(axes):
        np.testing.assert_array_equal(df[a].to_numpy().reshape(K, N), result.x[:, :, d])
        np.testing.assert_array_equal(df[f"u{a}"].to_numpy().reshape(K, N), result.u[:, :, d])
        np.testing.assert_array_equal(df[f"u{a}_des"].to_numpy().reshape(K, N), result.u_des[:, :, d])
    np.testing.assert_array_equal(df["t"].to_numpy().reshape(K, N)[:, 0], result.t)


def test_distances_values(written):
    result, run_dir, _ = written
    df = read_table(run_dir, "distances")
    K, N, _ = result.x.shape
    assert df.columns == ["step", "t", "i", "j", "distance", "within_range"]
    assert df.height == K * N * (N - 1) // 2
    assert (df["i"] < df["j"]).all()
    got = {(s, i, j): (d, w) for s, i, j, d, w in df.select("step", "i", "j", "distance", "within_range").iter_rows()}
    for k in range(K):
        for i, j in itertools.combinations(range(N), 2):
            dist = float(np.linalg.norm(result.x[k, i] - result.x[k, j]))
            d, w = got[(k, i, j)]
            assert d == pytest.approx(dist, rel=1e-13, abs=1e-13)
            assert w == (dist <= R)
    # joins with steps: the initial edges still within R match the simulator's edges_kept
    kept = set(map(tuple, result.initial_edges.tolist()))
    per_step = (
        df.filter(pl.struct("i", "j").map_elements(lambda s: (s["i"], s["j"]) in kept, return_dtype=pl.Boolean))
        .group_by("step")
        .agg(pl.col("within_range").sum())
        .sort("step")
    )
    np.testing.assert_array_equal(per_step["within_range"].to_numpy(), result.edges_kept)


def test_metadata(written):
    result, run_dir, paths = written
    for name, path in paths.items():
        md = table_metadata(path)
        assert md["conncbf.schema_version"] == SCHEMA_VERSION == "1"
        assert md["conncbf.table"] == name
        assert md["run_id"] == META["run_id"] and md["config_hash"] == META["config_hash"]
        assert "ARROW:schema" not in md
        cols = json.loads(md["conncbf.columns"])
        assert list(cols) == read_table(run_dir, name).columns
        for col, spec in cols.items():
            assert (spec["unit"], spec["description"]) == COLUMNS[name][col]
    assert json.loads(table_metadata(paths["steps"])["conncbf.columns"])["t"]["unit"] == "s"
    assert json.loads(table_metadata(paths["distances"])["conncbf.columns"])["distance"]["unit"] == "m"
    assert json.loads(table_metadata(paths["robots"])["conncbf.columns"])["ux"]["unit"] == "m/s"
    assert float(table_metadata(paths["distances"])["conncbf.R"]) == R


def test_columns_dictionary_is_complete():
    for table, cols in COLUMNS.items():
        assert table in TABLES
        for col, (unit, desc) in cols.items():
            assert isinstance(unit, str) and desc, (table, col)


def test_reserved_metadata_rejected(tmp_path):
    result = run_sim(2)
    with pytest.raises(ValueError, match="reserved"):
        write_run_tables(tmp_path, result, {"conncbf.table": "oops"})
    assert not list(tmp_path.iterdir())


def test_read_table_unknown(tmp_path):
    with pytest.raises(ValueError, match="unknown table"):
        read_table(tmp_path, "nope")


def test_atomic_write_bytes_replaces(tmp_path):
    p = tmp_path / "a.bin"
    atomic_write_bytes(p, b"one")
    atomic_write_bytes(p, b"two")
    assert p.read_bytes() == b"two"
    assert [q.name for q in tmp_path.iterdir()] == ["a.bin"]


def test_atomic_path_temp_is_hidden_sibling(tmp_path):
    target = tmp_path / "steps.parquet"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".steps.parquet.tmp-")
        tmp.write_bytes(b"partial")
        assert not target.exists()
        assert list(tmp_path.glob("*.parquet")) == []
    assert target.read_bytes() == b"partial"


@pytest.mark.parametrize("existing", [False, True])
def test_atomic_path_exception_leaves_nothing(tmp_path, existing):
    target = tmp_path / "steps.parquet"
    if existing:
        target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"), atomic_path(target) as tmp:
        tmp.write_bytes(b"half-written")
        raise RuntimeError("boom")
    names = [p.name for p in tmp_path.iterdir()]
    if existing:
        assert names == ["steps.parquet"] and target.read_bytes() == b"old"
    else:
        assert names == []


def test_glob_scan_ignores_in_progress_write(tmp_path):
    """A run being written beside finished ones does not break a glob scan."""
    result = run_sim(2)
    write_run_tables(tmp_path / "a", result, {"run_id": "a"})
    (tmp_path / "b").mkdir()
    with atomic_path(tmp_path / "b" / "steps.parquet") as tmp:
        tmp.write_bytes(b"PAR1 truncated")
        df = pl.scan_parquet(str(tmp_path / "*" / "steps.parquet")).collect()
        assert df.height == result.n_steps
    # the (garbage) file is now in place: the point of the temp file was to hide it until here
    assert (tmp_path / "b" / "steps.parquet").exists()


def synthetic_result(K: int, N: int, n: int, seed: int = 0) -> SimResult:
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(np.arange(8), np.arange(N // 8)), -1).reshape(-1, 2) * 2.0
    x0 = np.zeros((N, n))
    x0[:, :2] = grid
    x = x0[None] + np.cumsum(rng.normal(0, 0.005, (K, N, n)), axis=0)
    z = np.zeros(K)
    return SimResult(
        t=np.arange(K) * 0.01, x=x, u=rng.normal(size=(K, N, n)), u_des=rng.normal(size=(K, N, n)),
        lambda2=z + 1, h=z + 0.9, degenerate=np.zeros(K, bool), min_distance=z + 2.0,
        locational_cost=z + np.nan, qp_status=np.array(["solved"] * K, dtype=object),
        qp_iterations=np.full(K, 8), qp_solve_s=z + 1e-4, slack=z, n_constraints=np.full(K, 5),
        n_active=np.ones(K, int), initial_edges=np.zeros((0, 2), int), edge_kept=np.zeros((K, 0), bool),
        params={"R": R},
    )  # fmt: skip


def test_large_run_is_fast(tmp_path):
    """2001 steps x 40 robots: 1.56 M distance rows, written well under a second (loose bound here)."""
    result = synthetic_result(2001, 40, 2)
    t0 = time.perf_counter()
    paths = write_run_tables(tmp_path, result, META)
    elapsed = time.perf_counter() - t0
    assert elapsed < 3.0, elapsed  # ~0.15-0.3 s measured; loose against loaded CI machines
    lf = pl.scan_parquet(paths["distances"])
    assert lf.select(pl.len()).collect().item() == 2001 * 780
    last = lf.filter(pl.col("step") == 2000).collect().sort("i", "j")
    iu, ju = np.triu_indices(40, 1)
    np.testing.assert_allclose(last["distance"].to_numpy(), np.linalg.norm(result.x[-1, iu] - result.x[-1, ju], axis=1))
