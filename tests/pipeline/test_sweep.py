"""Sweeps as a user runs them: real `conncbf` subprocesses, parallel, failing runs, kill -9 + resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import polars as pl
import pytest

from conncbf.pipeline.catalog import catalog
from conncbf.pipeline.mcaplog import read_mcap

CONNCBF = [sys.executable, "-m", "conncbf.cli.app"]
FAST = ["task=disgregative", "robots.layout=disgregative_4", "sim.dt=0.05"]


def conncbf(*args: str, cwd: Path, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([*CONNCBF, *args], cwd=cwd, capture_output=True, text=True, timeout=600, **kw)


def manifests(root: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in root.rglob("manifest.json")]


def test_parallel_sweep_writes_every_run_once(tmp_path):
    args = ["sweep", *FAST, "sim.T=0.5", "controller=global,none", "seed=1,2", "-j", "2", "--no-progress"]
    p = subprocess.Popen([*CONNCBF, *args], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    (sweep,) = [p for p in (tmp_path / "results").iterdir()]
    assert sweep.name.startswith("sweep-")
    ms = manifests(sweep)
    assert len(ms) == 4 and {m["status"] for m in ms} == {"completed"}
    dirs = sorted(str(p.parent.relative_to(sweep)) for p in sweep.rglob("manifest.json"))
    # hive layout: every swept key in the path
    assert dirs[0].startswith("controller=global/") and all("seed=" in d for d in dirs)
    # -j 2: the runs happen in launcher worker processes, not in the CLI's own process
    assert p.pid not in {m["host"]["pid"] for m in ms}
    assert len({m["run_id"] for m in ms}) == 4
    run = sweep / dirs[0]
    scene = read_mcap(run / "run.mcap")["/scene"]
    assert len(scene) == pl.read_parquet(run / "steps.parquet").height == 11


def test_one_failing_run_does_not_stop_the_others(tmp_path):
    two = ["robots.n=2", "robots.layout=explicit", "robots.positions=[[0,0],[3.99,0]]"]
    r = conncbf(
        "sweep", "task=disgregative", "task.gain=5", *two, "filter.d_min=0", "filter.u_max=0.001",
        "filter.infeasible=raise,relax", "sim.T=0.2", "-j", "2", "--no-progress", cwd=tmp_path,
    )
    assert r.returncode == 1
    assert "1 of 2 runs did not complete" in r.stderr and "filter.infeasible=raise" in r.stderr
    st = {m["config"]["filter"]["infeasible"]: m for m in manifests(tmp_path / "results")}
    assert st["raise"]["status"] == "failed" and "InfeasibleError" in st["raise"]["error"]
    assert st["relax"]["status"] == "completed"


def test_bad_sweep_value_fails_before_anything_runs(tmp_path):
    r = conncbf("sweep", *FAST, "filter.eps=0.1,-2", "--no-progress", cwd=tmp_path)
    assert r.returncode == 2 and "filter.eps" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "results").exists()


def test_kill_midway_then_resume(tmp_path):
    args = ["sweep", *FAST, "sim.T=3", "seed=1,2,3,4,5,6", "-j", "1", "--no-progress"]
    p = subprocess.Popen([*CONNCBF, *args], cwd=tmp_path, start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    root = tmp_path / "results"
    deadline = time.time() + 300
    while time.time() < deadline:
        done = [m for m in manifests(root) if m["status"] == "completed"] if root.exists() else []
        if len(done) >= 2:
            break
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    ms = manifests(root)
    before = {m["run_id"]: m for m in ms if m["status"] == "completed"}
    assert 2 <= len(before) < 6, "the kill must land midway"
    (sweep,) = list(root.iterdir())
    # a reader never mistakes the interrupted run for a complete one: the catalog's completed runs
    # are exactly those whose manifest (read above with json) says so, the others "interrupted"
    cat = catalog(sweep)
    assert cat.height == len(ms)
    assert set(cat.filter(pl.col("status") == "completed")["run"].to_list()) == {r.split("/", 1)[1] for r in before}
    assert set(cat.filter(pl.col("status") != "completed")["status"].to_list()) <= {"interrupted"}
    r = conncbf("sweep", "--resume", sweep.name, "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    after = manifests(root)
    assert len(after) == 6 and {m["status"] for m in after} == {"completed"}
    ids = [m["run_id"] for m in after]
    assert len(set(ids)) == 6
    for m in after:
        if m["run_id"] in before:  # skipped, not rerun
            assert m["started"] == before[m["run_id"]]["started"]
    for d in (pth.parent for pth in sweep.rglob("manifest.json")):
        assert pl.read_parquet(d / "steps.parquet").height == 61
        assert len(read_mcap(d / "run.mcap")["/metrics"]) == 61
        assert not list(d.glob(".*.tmp-*")) and not list(d.glob("*.partial"))


@pytest.mark.slow
def test_submitit_local_launcher_same_code_path(tmp_path):
    r = conncbf("sweep", *FAST, "sim.T=0.3", "seed=1,2", "hydra/launcher=submitit_local", "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    ms = manifests(tmp_path / "results")
    assert len(ms) == 2 and {m["status"] for m in ms} == {"completed"}
