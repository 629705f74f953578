"""The catalog: run discovery, one row per run checked against the manifests read with json,
--where filters, and load() against the Parquet files read with pyarrow."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest

from conncbf.core.record import STEP_FIELDS
from conncbf.errors import ConnCBFError
from conncbf.pipeline.catalog import catalog, find_runs, load, resolve_run
from conncbf.pipeline.config import compose
from conncbf.pipeline.runner import execute

FAST = ["task=disgregative", "robots.layout=disgregative_4", "sim.dt=0.05", "sim.T=0.2", "filter.d_min=1.0"]


def fake_run(d: Path, **m) -> Path:
    d.mkdir(parents=True)
    (d / "manifest.json").write_text(json.dumps({"status": "completed", **m}))
    return d


@pytest.fixture
def tree(tmp_path) -> Path:
    """results/{sweep-a/{seed=1,seed=2}, sweep-a/.hidden/x, lone, broken} (manifests only)."""
    root = tmp_path / "results"
    fake_run(root / "sweep-a" / "seed=1", config={"seed": 1, "controller": {"name": "global"}})
    fake_run(root / "sweep-a" / "seed=2", config={"seed": 2, "controller": {"name": "local"}})
    fake_run(root / "sweep-a" / ".hidden" / "x")
    fake_run(root / "lone", status="failed", error="boom")
    (root / "broken").mkdir()
    (root / "broken" / "manifest.json").write_text("{not json")
    (root / "empty").mkdir()
    return root


def test_find_runs_root_sweep_run_and_bare_id(tree, monkeypatch):
    expect = [tree / "broken", tree / "lone", tree / "sweep-a" / "seed=1", tree / "sweep-a" / "seed=2"]
    assert find_runs(tree) == expect  # sorted; the dot-dir is skipped
    assert find_runs(tree / "sweep-a") == expect[2:]
    assert find_runs(tree / "lone") == [tree / "lone"]
    assert find_runs("sweep-a", results=tree) == expect[2:]  # a bare sweep id, as the CLI takes it
    monkeypatch.chdir(tree.parent)
    assert find_runs("sweep-a") == [Path("results/sweep-a/seed=1"), Path("results/sweep-a/seed=2")]
    assert find_runs(tree / "empty") == []


def test_find_runs_missing_is_one_line(tree):
    with pytest.raises(ConnCBFError) as e:
        find_runs("sweep-zzz", results=tree)
    assert "sweep-zzz" in str(e.value) and "\n" not in str(e.value)


def test_resolve_run(tree):
    assert resolve_run("sweep-a/seed=1", tree) == tree / "sweep-a" / "seed=1"
    with pytest.raises(ConnCBFError, match="no run there"):
        resolve_run("sweep-a", tree)


def test_catalog_rows_are_the_manifests(tree):
    cat = catalog(tree)
    assert cat["run"].to_list() == ["broken", "lone", "sweep-a/seed=1", "sweep-a/seed=2"]
    rows = {r["run"]: r for r in cat.iter_rows(named=True)}
    assert rows["broken"]["status"] == "corrupt" and "unreadable" in rows["broken"]["error"]
    assert rows["lone"]["status"] == "failed" and rows["lone"]["error"] == "boom"
    for name in ("sweep-a/seed=1", "sweep-a/seed=2"):
        m = json.loads((tree / name / "manifest.json").read_text())
        assert rows[name]["seed"] == m["config"]["seed"]
        assert rows[name]["controller"] == m["config"]["controller"]["name"]
        assert rows[name]["task"] is None  # absent in the manifest: null, not an error
    got = catalog(tree, ["controller=local"])
    assert got["run"].to_list() == ["sweep-a/seed=2"]
    assert catalog(tree, ["seed=1"])["run"].to_list() == ["sweep-a/seed=1"]


def test_bad_where_is_one_line(tree):
    with pytest.raises(ConnCBFError, match="KEY OP VALUE"):
        catalog(tree, ["controller"])
    with pytest.raises(ConnCBFError, match="bogus: unknown key") as e:
        catalog(tree, ["bogus=1"])  # a key no run has: an error, never a silent empty result
    assert "\n" not in str(e.value)
    with pytest.raises(ConnCBFError, match="needs numbers"):
        catalog(tree, ["controller>global"])


@pytest.mark.parametrize("where,meant", [("seed=>1", "seed>=1"), ("seed=<1", "seed<=1"), ("seed<>1", "seed!=1"),
                                         ("seed===1", None), ("seed!==1", None)])
def test_a_misspelt_operator_is_one_line_not_an_empty_result(tree, where, meant):
    with pytest.raises(ConnCBFError, match="is not an operator") as e:
        catalog(tree, [where])
    assert "\n" not in str(e.value)
    assert (f"did you mean {meant}?" in str(e.value)) if meant else ("did you mean" not in str(e.value))


def test_a_config_that_is_not_a_mapping_matches_no_key(tree):
    fake_run(tree / "odd", config=[1, 2])
    assert catalog(tree, ["seed=1"])["run"].to_list() == ["sweep-a/seed=1"]


@pytest.fixture
def numbered(tmp_path) -> Path:
    root = tmp_path / "results"
    for n, c in ((4, "global"), (8, "local"), (16, "none")):
        fake_run(root / "sw" / f"n={n}", config={"seed": 1, "robots": {"n": n}, "controller": {"name": c}},
                 summary={"min_lambda2": n / 100})
    return root


@pytest.mark.parametrize("where,expect", [
    (["robots.n>4"], [8, 16]), (["robots.n<8"], [4]), (["robots.n>=8"], [8, 16]), (["robots.n<=8"], [4, 8]),
    (["robots.n!=8"], [4, 16]), (["robots.n=16"], [16]), (["n>=8", "controller!=none"], [8]),
    (["min_lambda2<0.1"], [4, 8]), (["controller=local"], [8]), (["controller==local"], [8]),
    (["robots.n==16"], [16]),
])
def test_where_operators(numbered, where, expect):
    assert sorted(catalog(numbered, where)["n"].to_list()) == expect


def test_runs_cli_where_operators_errors_and_bare_sweep_id(numbered, monkeypatch):
    from typer.testing import CliRunner

    from conncbf.cli.app import app

    monkeypatch.chdir(numbered.parent)
    r = CliRunner().invoke(app, ["runs", "list", "sw", "--where", "robots.n>=8", "--csv"])
    assert r.exit_code == 0, r.output
    assert sorted(pl.read_csv(r.stdout.encode())["n"].to_list()) == [8, 16]
    r = CliRunner().invoke(app, ["runs", "list", "sw", "--root", str(numbered), "--csv"])
    assert r.exit_code == 0 and len(r.stdout.strip().splitlines()) == 4
    r = CliRunner().invoke(app, ["runs", "list", "sw", "--where", "bogus=1"])
    assert r.exit_code == 2 and "unknown key" in r.output and "Traceback" not in r.output
    assert len([ln for ln in r.output.splitlines() if ln.strip()]) == 1


def test_runs_compare_n_runs_and_two_groups(numbered, monkeypatch):
    from typer.testing import CliRunner

    from conncbf.cli.app import app

    monkeypatch.chdir(numbered.parent)
    for m in numbered.rglob("manifest.json"):
        d = json.loads(m.read_text())
        d["steps"] = 10
        m.write_text(json.dumps(d))
    r = CliRunner().invoke(app, ["runs", "compare", "sw/n=4", "sw/n=8", "sw/n=16"])
    assert r.exit_code == 0, r.output
    assert "Δ B" in r.output and "ratio C" in r.output and "robots.n" in r.output
    row = next(ln for ln in r.output.splitlines() if "min_lambda2" in ln)
    # A = 0.04, B = 0.08, C = 0.16: Δ B = 0.04, ratio B = 2, Δ C = 0.12, ratio C = 4
    assert [c.strip() for c in row.split("│")[2:-1]] == ["0.04", "0.08", "0.16", "0.04", "2", "0.12", "4"]
    r = CliRunner().invoke(app, ["runs", "compare", "--a", "robots.n<=8", "--b", "robots.n=16"])
    assert r.exit_code == 0, r.output
    row = next(ln for ln in r.output.splitlines() if "min_lambda2" in ln)
    assert [c.strip() for c in row.split("│")[2:-1]] == ["0.06", "0.16", "0.1", "2.667"]
    r = CliRunner().invoke(app, ["runs", "compare", "sw/n=4"])
    assert r.exit_code == 2 and "two or more" in r.output


def test_notebook_api_as_the_readme_writes_it(real_runs):
    import conncbf
    import conncbf.pipeline.catalog  # the function must not become the module

    assert callable(conncbf.catalog) and callable(conncbf.load)
    assert conncbf.catalog(real_runs).height == 2
    steps = conncbf.load(real_runs)
    # the README's example: per-run finals first, then the group statistics
    finals = (steps.sort("t").group_by("run", "controller")
              .agg(pl.col("lambda2").last().alias("final_lambda2"), pl.col("lambda2").min().alias("min_lambda2"))
              .group_by("controller").agg(pl.col("final_lambda2").mean(), pl.col("min_lambda2").min(), pl.len())
              .sort("controller").collect())
    for row in finals.iter_rows(named=True):
        (run,) = [p for p in real_runs.iterdir() if json.loads((p / "manifest.json").read_text())
                  ["config"]["controller"]["name"] == row["controller"]]
        lam = pq.read_table(run / "steps.parquet").column("lambda2").to_numpy()
        assert row["final_lambda2"] == lam[-1] and row["min_lambda2"] == lam.min() and row["len"] == 1


@pytest.fixture(scope="module")
def real_runs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("results")
    for seed, ctrl in ((1, "global"), (2, "none")):
        o = [*FAST, f"seed={seed}", f"controller={ctrl}", "output.mcap=false"]
        execute(compose(o), root / f"s{seed}", f"s{seed}", o)
    return root


def test_catalog_of_real_runs_matches_their_manifests(real_runs):
    cat = catalog(real_runs)
    assert cat.height == 2
    for row in cat.iter_rows(named=True):
        m = json.loads((Path(row["path"]) / "manifest.json").read_text())
        assert row["status"] == m["status"] == "completed"
        assert row["config_hash"] == m["config_hash"] and row["steps"] == m["steps"]
        assert row["min_lambda2"] == m["summary"]["min_lambda2"]
        assert (row["n"], row["R"], row["eps"], row["d_min"]) == (4, 4.0, 0.1, 1.0)


def test_load_is_every_step_with_its_parameters(real_runs):
    df = load(real_runs).collect()
    files = sorted(real_runs.glob("*/steps.parquet"))
    assert df.height == sum(pq.read_metadata(p).num_rows for p in files)
    # the step columns and their types are those of the files (read with pyarrow), i.e. STEP_FIELDS
    arrow_to_polars = {"double": pl.Float64, "int32": pl.Int32, "bool": pl.Boolean, "string": pl.String}
    schema = pq.read_schema(files[0])
    for f in STEP_FIELDS:
        assert df.schema[f.name] == arrow_to_polars[str(schema.field(f.name).type)], f.name
    for p in files:
        part = df.filter(pl.col("run") == p.parent.name).sort("step")
        m = json.loads((p.parent / "manifest.json").read_text())
        assert part["controller"].unique().to_list() == [m["config"]["controller"]["name"]]
        assert part["seed"].unique().to_list() == [m["config"]["seed"]]
        np.testing.assert_array_equal(part["lambda2"].to_numpy(), pq.read_table(p).column("lambda2").to_numpy())
    assert load(real_runs, ["controller=none"]).collect()["run"].unique().to_list() == ["s2"]


def test_load_without_completed_runs_is_one_line(tree):
    with pytest.raises(ConnCBFError, match="no completed run"):
        load(tree / "empty")


def test_a_non_utf8_byte_in_one_manifest_is_that_run_corrupt(real_runs, tmp_path):
    """One bad byte in one manifest: catalog and load() name that run corrupt, the other is read."""
    import shutil

    from typer.testing import CliRunner

    from conncbf.cli.app import app

    root = tmp_path / "r"
    shutil.copytree(real_runs, root)
    mp = root / "s1" / "manifest.json"
    blob = mp.read_bytes()
    i = blob.index(b'"experiment"')
    mp.write_bytes(blob[:i + 2] + b"\xff" + blob[i + 3:])
    cat = catalog(root)
    st = dict(zip(cat["run"].to_list(), cat["status"].to_list()))
    assert st == {"s1": "corrupt", "s2": "completed"}
    assert str(mp) in cat.filter(pl.col("run") == "s1")["error"][0]
    with pytest.warns(UserWarning, match="skipping corrupt run s1"):
        assert load(root).collect()["run"].unique().to_list() == ["s2"]
    r = CliRunner().invoke(app, ["runs", "show", str(root / "s1")])
    assert r.exit_code == 2 and str(mp) in r.output and "Traceback" not in r.output
