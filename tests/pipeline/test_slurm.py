"""Sweeps on a real SLURM scheduler (the single-node cluster of `.ci/slurm-up`).

Every test runs the `conncbf` CLI as a user would, with `hydra/launcher=slurm`, against the
cluster's `debug` partition. They skip, saying why, only when no cluster is up (`sinfo` missing or
no idle node). Polls have deadlines; nothing sleeps blindly.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import polars as pl
import pytest

from conncbf.core.record import STEP_FIELDS
from conncbf.pipeline.catalog import catalog
from conncbf.pipeline.manifest import effective_status

CONNCBF = [sys.executable, "-m", "conncbf.cli.app"]
FAST = ["task=disgregative", "robots.layout=disgregative_4", "sim.dt=0.05"]
SLURM = ["hydra/launcher=slurm", "hydra.launcher.partition=debug", "hydra.launcher.timeout_min=5"]
NOISE = ("Bypassing sacct error", "status may be inaccurate")
# columns that are measurements of the machine, not of the simulation
TIMING = {f.name for f in STEP_FIELDS if "wall clock" in f.description}


def _no_cluster() -> str | None:
    if shutil.which("sinfo") is None:
        return "no SLURM cluster: `sinfo` not found (bring one up with `bash .ci/slurm-up`)"
    try:
        p = subprocess.run(["sinfo", "-h", "-N", "-o", "%t"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as e:
        return f"no SLURM cluster: sinfo failed ({e})"
    states = p.stdout.split()
    if p.returncode != 0 or not any(s.startswith(("idle", "mix")) for s in states):
        why = p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"node states {states or 'none'}"
        return f"no SLURM cluster with an idle node ({why}); bring one up with `bash .ci/slurm-up`"
    return None


_WHY = _no_cluster()
pytestmark = [pytest.mark.slurm, pytest.mark.skipif(_WHY is not None, reason=_WHY or "")]


def conncbf(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*CONNCBF, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def runs(root: Path) -> dict[str, dict]:
    """Manifests of the one sweep under ``root``, keyed by the run's path inside the sweep."""
    (sweep,) = list((root / "results").iterdir())
    return {str(p.parent.relative_to(sweep)): json.loads(p.read_text()) for p in sweep.rglob("manifest.json")
            if ".submitit" not in p.parts}


def science(path: Path) -> pl.DataFrame:
    return pl.read_parquet(path).drop([c for c in TIMING if c in pl.read_parquet_schema(path)])


def test_slurm_sweep_matches_joblib_and_tracks_jobs(tmp_path):
    sl, jl = tmp_path / "slurm", tmp_path / "joblib"
    sl.mkdir(), jl.mkdir()
    args = ["sweep", *FAST, "seed=1,2", "sim.T=0.2"]
    r = conncbf(*args, *SLURM, cwd=sl)  # with the progress bar (stderr is not a terminal: final state)
    assert r.returncode == 0, r.stdout + r.stderr
    assert not any(n in r.stdout + r.stderr for n in NOISE)
    rj = conncbf(*args, "-j", "2", "--no-progress", cwd=jl)
    assert rj.returncode == 0, rj.stderr
    ms, mj = runs(sl), runs(jl)
    assert len(ms) == 2 and set(ms) == set(mj)
    assert {m["status"] for m in [*ms.values(), *mj.values()]} == {"completed"}
    # the same seeds give the same science, bit for bit, whichever launcher ran them
    assert {"qp_solve_s", "robot_solve_max_s"} == TIMING, "only the QP solve times are wall-clock columns"
    (sweep_s,), (sweep_j,) = list((sl / "results").iterdir()), list((jl / "results").iterdir())
    for run in ms:
        for table in ("steps.parquet", "robots.parquet"):
            a, b = science(sweep_s / run / table), science(sweep_j / run / table)
            assert a.height > 0 and a.equals(b), f"{run}/{table} differs between slurm and joblib"
    # each run knows its SLURM job; the summary names it; joblib runs have no scheduler entry
    jobs = {run: m["scheduler"]["job_id"] for run, m in ms.items()}
    assert all(re.fullmatch(r"\d+_\d+", j) for j in jobs.values()) and len(set(jobs.values())) == 2
    assert len({j.split("_")[0] for j in jobs.values()}) == 1, "one job array per sweep"
    assert all(m["scheduler"]["partition"] == "debug" for m in ms.values())
    assert all(m["scheduler"] is None for m in mj.values())
    lines = r.stdout.splitlines()
    for run, job in jobs.items():
        assert any(run in ln and job in ln and "completed" in ln for ln in lines), r.stdout
    # the progress bar counted the runs the SLURM jobs finished
    assert re.search(r"2/2\s+done 2 · failed 0", r.stderr), r.stderr


def _wait_for(pred, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def test_scancel_midway_then_resume_reruns_exactly_it(tmp_path):
    # long enough (thousands of steps) that the cancel lands while the run is simulating
    args = ["sweep", *FAST, "seed=1,2", "sim.T=1200", *SLURM, "--no-progress"]
    p = subprocess.Popen([*CONNCBF, *args], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def one_running():
            root = tmp_path / "results"
            if not root.exists() or not list(root.iterdir()):
                return None
            for m in runs(tmp_path).values():
                if m["status"] == "running" and m.get("scheduler"):
                    return m["scheduler"]["job_id"]
            return None

        victim = _wait_for(one_running, 180, "a run whose manifest says running")
        subprocess.run(["scancel", victim], check=True, timeout=30)
        out, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 1, out + err
    assert "1 of 2 runs did not complete" in err and "Traceback" not in err
    assert not any(n in out + err for n in NOISE)
    before = runs(tmp_path)
    (cut,) = [k for k, m in before.items() if m["scheduler"]["job_id"] == victim]
    (other,) = [k for k in before if k != cut]
    m = before[cut]
    assert m["status"] == "failed" and effective_status(m) != "completed"
    assert f"SLURM job {victim} ended CANCELLED" in m["error"]
    (sweep,) = list((tmp_path / "results").iterdir())
    assert not (sweep / cut / "steps.parquet").exists()
    assert before[other]["status"] == "completed"
    cat = catalog(sweep)
    assert cat.filter(pl.col("status") == "completed")["run"].to_list() == [other]
    assert re.search(rf"{re.escape(cut)}\s.*failed.*{victim}", out), out

    r = conncbf("sweep", "--resume", sweep.name, "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    after = runs(tmp_path)
    assert set(after) == set(before) and {a["status"] for a in after.values()} == {"completed"}
    assert after[other]["started"] == before[other]["started"], "the completed run was not rerun"
    assert after[other]["scheduler"]["job_id"] == before[other]["scheduler"]["job_id"]
    rerun = after[cut]
    assert rerun["scheduler"]["job_id"] != victim and rerun["started"] > before[cut]["started"]
    a, b = science(sweep / cut / "steps.parquet"), science(sweep / other / "steps.parquet")
    assert a.height == b.height == 24001


def test_a_raising_run_is_isolated(tmp_path):
    two = ["robots.n=2", "robots.layout=explicit", "robots.positions=[[0,0],[3.99,0]]"]
    r = conncbf(
        "sweep", "task=disgregative", "task.gain=5", *two, "filter.d_min=0", "filter.u_max=0.001",
        "filter.infeasible=raise,relax", "sim.T=0.2", *SLURM, "--no-progress", cwd=tmp_path,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    assert "1 of 2 runs did not complete" in r.stderr and "filter.infeasible=raise" in r.stderr
    st = {m["config"]["filter"]["infeasible"]: m for m in runs(tmp_path).values()}
    assert st["raise"]["status"] == "failed" and "InfeasibleError" in st["raise"]["error"]
    assert st["relax"]["status"] == "completed"
    assert st["raise"]["scheduler"]["job_id"] != st["relax"]["scheduler"]["job_id"]
