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


# --------------------------------------------------------------- conncbf.pipeline.sweep

from typer.testing import CliRunner  # noqa: E402

from conncbf.cli.app import app  # noqa: E402

runner = CliRunner()
SHORT = [*FAST, "sim.T=0.1"]


def one_line(r, code: int = 2) -> str:
    text = r.output.strip()
    assert r.exit_code == code, text
    assert text.startswith("error:") and "Traceback" not in text, text
    assert len(text.splitlines()) <= 2, text
    return text


def test_plan_composes_each_job_as_hydra_does():
    """The plan's per-job configs (one composition per set of group overrides, plain values
    applied by Hydra's override step) equal Hydra's own composition of each job."""
    from hydra import compose, initialize_config_module
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf, open_dict

    from conncbf.pipeline.sweep import _compose

    combos = [["seed=1", "task=coverage", "robots.n=8"], ["seed=2", "task=coverage", "robots.n=4"],
              ["+studies=global_vs_local", "controller=local", "seed=3", "robots.n=4"],
              ["paper=coverage_global", "sim.T=1"], ["filter.eps=0.2", "output.root=/x", "experiment=e"],
              ["hydra.sweep.subdir=same", "seed=2"], ["sim.dt=0.02", "seed=5"], ["++checks.force=true", "controller=none"]]
    got = _compose(combos)
    with initialize_config_module(config_module="conncbf.conf", version_base="1.3"):
        for combo, (cfg, subdir) in zip(combos, got):
            want = compose(config_name="config", overrides=combo, return_hydra_config=True)
            HydraConfig.instance().set_config(want)
            assert subdir == str(OmegaConf.select(want, "hydra.sweep.subdir")), combo
            with open_dict(want):
                del want["hydra"]
            assert OmegaConf.to_container(cfg) == OmegaConf.to_container(want), combo


def test_the_job_receives_the_validated_spec(in_tmp, monkeypatch):
    """Composed and built once, in the plan: the run itself does not build the config again."""
    from conncbf.pipeline import runner as run_mod

    def again(cfg):
        raise AssertionError("the config was built a second time")

    monkeypatch.setattr(run_mod, "build", again)
    r = runner.invoke(app, ["sweep", *SHORT, "seed=1,2", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["run", *SHORT])
    assert r.exit_code == 0, r.output


def test_a_killed_run_process_costs_only_its_own_run(tmp_path):
    """kill -9 of one run's process (as the OOM killer would): that run is recorded failed with the
    signal, the run beside it and the queued one complete, exit 1, no traceback."""
    slow = ["task=disgregative", "robots.layout=disgregative_4", "sim.dt=0.01", "output.distances=false",
            "output.mcap=false"]
    p = subprocess.Popen([*CONNCBF, "sweep", *slow, "sim.T=40,6,7", "-j", "2", "--no-progress"], cwd=tmp_path,
                         start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    root = tmp_path / "results"
    try:
        victim = None
        deadline = time.time() + 300
        while time.time() < deadline and victim is None and p.poll() is None:
            for m in manifests(root) if root.exists() else []:
                if m["status"] == "running" and m["config"]["sim"]["T"] == 40:
                    victim = m["host"]["pid"]
            time.sleep(0.05)
        assert victim and victim != p.pid
        os.kill(victim, signal.SIGKILL)
        _, err = p.communicate(timeout=600)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 1, err
    assert "Traceback" not in err and "TerminatedWorkerError" not in err
    st = {m["config"]["sim"]["T"]: m for m in manifests(root)}
    assert len(manifests(root)) == 3
    assert st[40]["status"] == "failed" and "SIGKILL" in st[40]["error"]
    assert st[6]["status"] == st[7]["status"] == "completed"
    assert "1 of 3 runs did not complete: " in err and "sim.T=40" in err and "killed by SIGKILL" in err


def test_errors_before_a_run_starts_are_that_runs_failure(in_tmp, monkeypatch):
    """A run folder that is a file, a `.lock` that is a directory, a full disk as the folder is
    made, a path over PATH_MAX: each is its own run's failure; the other runs complete."""
    import errno
    import pathlib

    long = "y" * 240  # a 251-byte folder name (NAME_MAX is 255)
    root = in_tmp
    while len(str(root)) < 3600:  # then 3850 bytes: only the run with the long name passes PATH_MAX
        root = root / ("d" * 200)
    root = root / ("d" * (3850 - len(str(root)) - 1))
    sweep_id = "sweep-x"
    sweep = root / sweep_id
    tail = "robots.layout=disgregative_4/sim.T=0.1/sim.dt=0.05/task=disgregative"  # the rest of the name
    (sweep / "experiment=file").mkdir(parents=True)
    (sweep / "experiment=file" / tail.split("/")[0]).write_text("not a folder")
    (sweep / "experiment=lockdir" / tail / ".lock").mkdir(parents=True)
    real_mkdir = pathlib.Path.mkdir

    def full(self, *a, **k):
        if self.name == "experiment=full":
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_mkdir(self, *a, **k)

    monkeypatch.setattr(pathlib.Path, "mkdir", full)
    from conncbf.cli import app as cli

    out = cli._run_sweep([*SHORT, f"experiment=file,lockdir,full,{long},ok", f"output.root={root}"], 1, None,
                         False, sweep_id=sweep_id)
    st = {r.run.split("/")[0]: r for r in out.results.values()}  # experiment=... sorts first
    assert st["experiment=ok"].status == "completed"
    assert st["experiment=file"].status == "failed" and "Not a directory" in st["experiment=file"].error
    assert st["experiment=lockdir"].status == "failed" and "Is a directory" in st["experiment=lockdir"].error
    assert st["experiment=full"].status == "failed" and "No space left" in st["experiment=full"].error
    assert st[f"experiment={long}"].status == "failed" and "File name too long" in st[f"experiment={long}"].error
    m = json.loads(next((sweep / "experiment=lockdir").rglob("manifest.json")).read_text())
    assert m["status"] == "failed" and "Is a directory" in m["error"]
    line = out.closing_line()
    assert line.startswith("4 of 5 runs did not complete:") and "No space left" in line


def test_resume_reruns_a_run_whose_manifest_has_a_non_utf8_byte(in_tmp):
    r = runner.invoke(app, ["sweep", *SHORT, "seed=1,2", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    (sweep,) = (in_tmp / "results").iterdir()
    mp = sorted(sweep.rglob("manifest.json"))[0]
    mp.write_bytes(mp.read_bytes().replace(b'"experiment"', b'"exp\xffriment"', 1))
    r = runner.invoke(app, ["sweep", "--resume", sweep.name, "--no-progress", "-j", "1"])
    assert r.exit_code == 0, r.output
    assert "skipping 1 of 2 runs (complete or stopped); rerunning 1 (corrupt 1)" in r.output
    assert json.loads(mp.read_text())["status"] == "completed"


def test_output_root_is_resolved_once_after_interpolation(in_tmp, monkeypatch):
    target = in_tmp / "elsewhere"
    monkeypatch.setenv("CONNCBF_TEST_ROOT", str(target))
    r = runner.invoke(app, ["sweep", *SHORT, "seed=1,2", "output.root=${oc.env:CONNCBF_TEST_ROOT}", "-j", "1",
                            "--no-progress"])
    assert r.exit_code == 0, r.output
    (sweep,) = target.iterdir()
    assert (sweep / "sweep.json").exists() and len(list(sweep.rglob("manifest.json"))) == 2
    assert sorted(p.name for p in in_tmp.iterdir()) == ["elsewhere"]  # no `${oc.env:...}` folder, nothing in cwd
    r = runner.invoke(app, ["run", *SHORT, "output.root=${oc.env:CONNCBF_TEST_ROOT}"])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in in_tmp.iterdir()) == ["elsewhere"] and len(list(target.iterdir())) == 2


@pytest.mark.parametrize(
    "args, needle",
    [
        (["seed=1,2", "output.root=a,b"], "one sweep has one results root"),
        (["seed=1,2", "output.sweep_id=x"], "output.sweep_id=x: set by conncbf"),
        (["seed=1,2", "hydra.sweep.dir=/tmp/x"], "hydra.sweep.dir=/tmp/x: conncbf places a sweep"),
        (["seed=1,1"], "seed=1/sim.T=0.1/sim.dt=0.05/task=disgregative: task=disgregative"),
        (["seed=1,2", "hydra.sweep.subdir=same"], "two jobs would write the same folder same:"),
        (["seed=1,2", "output.root=/"], "output.root=/: the file-system root"),
        (["seed=1,2", "experiment=${oc.env:CONNCBF_SURELY_UNSET}"], "experiment"),
        ([], "no key=value override to name its run folder by"),
    ],
)
def test_sweeps_refused_before_launch(in_tmp, args, needle):
    r = runner.invoke(app, ["sweep", *(SHORT if args else []), *args, "--no-progress"])
    assert needle in one_line(r)
    assert list(in_tmp.iterdir()) == []


@pytest.mark.parametrize(
    "args, needle",
    [
        (["hydra.run.dir=/etc/x"], "hydra.run.dir=/etc/x: conncbf places a run"),
        (["output.root=/"], "the file-system root"),
        (["experiment=${oc.env:CONNCBF_SURELY_UNSET}"], "experiment"),
    ],
)
def test_runs_refused_before_launch(in_tmp, args, needle):
    assert needle in one_line(runner.invoke(app, ["run", *SHORT, *args]))
    assert list(in_tmp.iterdir()) == []


def test_a_symlink_planted_in_the_root_is_refused(in_tmp):
    r = runner.invoke(app, ["sweep", *SHORT, "seed=1,2", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    (sweep,) = (in_tmp / "results").iterdir()
    victim = next(sweep.rglob("manifest.json")).parent
    outside = in_tmp / "outside"
    outside.mkdir()
    import shutil

    shutil.rmtree(victim)
    victim.symlink_to(outside)
    assert "outside the results root" in one_line(runner.invoke(app, ["sweep", "--resume", sweep.name, "--no-progress"]))
    assert list(outside.iterdir()) == []


def test_a_locked_run_names_its_holder(in_tmp):
    r = runner.invoke(app, ["sweep", *SHORT, "seed=1,2", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    (sweep,) = (in_tmp / "results").iterdir()
    victim = sorted(sweep.rglob("manifest.json"))[0].parent
    (victim / "steps.parquet").write_bytes(b"damaged")  # so that resume reruns it
    code = ("import sys, time; from conncbf.pipeline.locks import locked\n"
            "with locked(sys.argv[1], 'run'):\n    print('held', flush=True); time.sleep(120)\n")
    q = subprocess.Popen([sys.executable, "-c", code, str(victim)], stdout=subprocess.PIPE, text=True)
    try:
        assert q.stdout.readline().strip() == "held"
        r = runner.invoke(app, ["sweep", "--resume", sweep.name, "--no-progress", "-j", "1"])
    finally:
        q.kill()
        q.wait()
    assert r.exit_code == 1
    assert (f"1 of 2 runs did not complete: {victim.relative_to(sweep)} (locked: in use by pid {q.pid} on host"
            in r.output.replace("\n", "")) and "missing runs" not in r.output


def test_jobs_above_the_cores_are_capped(in_tmp):
    cores = len(os.sched_getaffinity(0))
    r = runner.invoke(app, ["sweep", *SHORT, "seed=1,2", "-j", "500", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert f"note: -j 500 is more than this machine's {cores} cores: running {cores} at a time" in r.output
    (sweep,) = (in_tmp / "results").iterdir()
    assert json.loads((sweep / "sweep.json").read_text())["jobs"] == min(cores, 2)


def test_resume_counts_only_the_sweeps_runs_and_launches_nothing_when_complete(in_tmp):
    import shutil

    r = runner.invoke(app, ["sweep", *SHORT, "seed=1,2", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    (sweep,) = (in_tmp / "results").iterdir()
    run = sorted(sweep.rglob("manifest.json"))[0].parent
    shutil.copytree(run, sweep / "foreign")  # a folder the sweep's overrides do not produce
    meta = (sweep / "sweep.json").read_text()
    r = runner.invoke(app, ["sweep", "--resume", sweep.name, "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "resume: skipping 2 of 2 runs (complete or stopped); rerunning 0\n" in r.output
    assert (sweep / "sweep.json").read_text() == meta  # nothing launched: the record is untouched
    assert not (sweep / ".lock").exists() and f"sweep {sweep.name}: " not in r.output


@pytest.mark.parametrize("blob, needle", [(b"{}", "not a conncbf sweep record"), (b"[1]", "not a conncbf sweep"),
                                          (b"\xff", "unreadable")])
def test_a_broken_sweep_record_is_one_line(in_tmp, blob, needle):
    d = in_tmp / "results" / "sweep-x"
    d.mkdir(parents=True)
    (d / "sweep.json").write_bytes(blob)
    assert needle in one_line(runner.invoke(app, ["sweep", "--resume", "sweep-x", "--no-progress"]))


#: a sweep's runs slow enough to be stopped while one is running
SLOW = ["task=disgregative", "robots.layout=disgregative_4", "sim.dt=0.01", "sim.T=60", "output.distances=false",
        "output.mcap=false"]


def _stop_while_running(tmp_path: Path, sweep_args: list[str], sig: int) -> tuple[subprocess.Popen, str, Path]:
    """Start ``conncbf sweep SLOW + sweep_args`` in ``tmp_path``, send ``sig`` once a run is
    ``running`` (SIGINT to the process group, as Ctrl-C; SIGTERM to the sweep process), and return
    the process, its stderr and the results root."""
    p = subprocess.Popen([*CONNCBF, "sweep", *SLOW, *sweep_args, "-j", "2", "--no-progress"],
                         cwd=tmp_path, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    root = tmp_path / "results"
    try:
        deadline = time.time() + 300
        while time.time() < deadline and p.poll() is None and not [m for m in (manifests(root) if root.exists() else [])
                                              if m["status"] == "running"]:
            time.sleep(0.05)
        os.killpg(p.pid, sig) if sig == signal.SIGINT else os.kill(p.pid, sig)  # Ctrl-C: the group
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    return p, err, root


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_sweep_says_how_to_resume(tmp_path, sig, code):
    p, err, root = _stop_while_running(tmp_path, ["seed=1,2,3"], sig)
    (sweep,) = root.iterdir()
    assert p.returncode == code, err
    assert err.strip().splitlines()[-1] == f"interrupted; resume with `conncbf sweep --resume {sweep.name}`"
    assert "Traceback" not in err and "leaked" not in err
    assert not list(Path("/dev/shm").glob(f"sem.loky-{p.pid}-*"))  # no loky semaphore left behind
    st = catalog(sweep)["status"].to_list()
    assert "interrupted" in st and set(st) <= {"interrupted", "completed"}


def test_a_run_estimated_above_a_few_minutes_says_so_before_it_starts(in_tmp):
    import re

    from conncbf.pipeline.preflight import estimate
    from conncbf.pipeline.sweep import plan_sweep

    long = plan_sweep(["task=disgregative", "robots.n=40", "sim.T=600", "seed=1,2"], 2)
    (line,) = [n for n in long.notes if "estimated" in n]
    mem, secs = estimate(40, 2, 0.01, 600, "global", True)
    assert secs > 120 and re.fullmatch(
        rf"note: estimated {secs / 60:.2g} min and {mem / 1e9:.3g} GB for 60000 steps of 40 robots "
        rf"\(the longest of 2 runs; all in about {secs / 60 * 2 / long.n_jobs:.2g} min at {long.n_jobs} at a time\)",
        line), line
    # the copies take no simulation: exact's two loss rates are one run of the estimate
    same = plan_sweep(["task=disgregative", "robots.n=40", "sim.T=600", "seed=1,2", "comm.loss=0,0.05"], 2)
    assert [n for n in same.notes if "estimated" in n] == [line] and len(same.copies) == 2
    short = plan_sweep([*SHORT, "seed=1,2"], 2)
    assert not [n for n in short.notes if "estimated" in n]
    assert list(in_tmp.iterdir()) == []  # a plan writes nothing


def test_the_estimate_follows_the_measured_per_step_costs():
    """A per-step constant plus the N-dependent cost (Machine.step_s_filter, measured): N = 4 is
    about 1 ms a step, not 2.5e-7·N³ = 16 µs; beyond the last measured N it grows as N³."""
    from conncbf.pipeline.preflight import MACHINE, step_seconds

    for n, s in MACHINE.step_s_filter:
        assert step_seconds(n, "global") == pytest.approx(s)
    assert step_seconds(2, "global") == MACHINE.step_s_filter[0][1]
    assert 3.55e-3 < step_seconds(60, "global") < 8e-3  # between its neighbours (log-log)
    assert step_seconds(2000, "global") == pytest.approx(290.0 * 8)
    assert step_seconds(1000, "none") == pytest.approx(MACHINE.step_s_base + 1e-8 * 1e9)
    assert step_seconds(4, "none") <= step_seconds(4, "global")


@pytest.mark.parametrize("kind,calls", [("power", 1), ("exact", 0)])
def test_the_estimators_kernels_are_compiled_once_before_the_runs_fork(in_tmp, monkeypatch, kind, calls):
    """A sweep with an estimator compiles its kernels in the parent (the forked runs inherit
    them), once for all its runs; one without an estimator does not."""
    from conncbf.core import estimation

    seen = []
    monkeypatch.setattr(estimation, "compile_rounds", lambda: seen.append(1))
    r = runner.invoke(app, ["sweep", *SHORT, f"estimator.kind={kind}", "seed=1,2", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert len(seen) == calls


# ------------------------------------------------------------- one config, one run: copies

LOSSES = ["estimator.kind=exact", "comm.loss=0,0.05"]


def counted(monkeypatch, log: Path) -> None:
    """Every execution of a run (in the forked children too) appends a line to ``log``."""
    from conncbf.pipeline import runner as run_mod

    real = run_mod.execute

    def execute(cfg, run_dir, *a, **k):
        with open(log, "a") as f:
            f.write(f"{run_dir}\n")
        return real(cfg, run_dir, *a, **k)

    monkeypatch.setattr(run_mod, "execute", execute)


def executed(log: Path) -> list[str]:
    return log.read_text().splitlines() if log.exists() else []


def runs_of(sweep: Path) -> dict[str, tuple[Path, dict]]:
    """comm.loss value -> (run folder, manifest)."""
    out = {}
    for p in sweep.rglob("manifest.json"):
        m = json.loads(p.read_text())
        out[next(o.split("=")[1] for o in m["overrides"] if o.startswith("comm.loss="))] = (p.parent, m)
    return out


def test_a_sweep_runs_each_distinct_config_once(in_tmp, monkeypatch):
    """exact reads no message: its two loss rates are one run, the second folder a copy of the first
    (the same tables, hard-linked; a manifest with its own overrides and config, naming the source)."""
    from conncbf.pipeline.manifest import run_status

    log = in_tmp / "executed"
    counted(monkeypatch, log)
    r = runner.invoke(app, ["sweep", *SHORT, *LOSSES, "-j", "2", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "2 runs (1 the same as another: run once)" in r.output
    assert len(executed(log)) == 1
    (sweep,) = (in_tmp / "results").iterdir()
    got = runs_of(sweep)
    (src, ms), (cp, mc) = got["0"], got["0.05"]
    assert ms["same_as"] is None and mc["same_as"] == ms["run_id"] != mc["run_id"]
    assert mc["run_id"] == f"{sweep.name}/{cp.relative_to(sweep)}"
    assert "comm.loss=0.05" in mc["overrides"] and "comm.loss=0" in ms["overrides"]
    assert mc["config"]["comm"]["loss"] == 0.05 and "comm" not in ms["config"]  # each run's own values
    for k in ("status", "summary", "checksums", "files", "wall_s", "config_hash", "started", "steps"):
        assert mc[k] == ms[k], k
    assert run_status(mc, cp, deep=True) == ("completed", None)
    for f in ms["files"]:
        assert pl.read_parquet(cp / f).equals(pl.read_parquet(src / f)) if f.endswith(".parquet") else True
        assert (cp / f).stat().st_ino == (src / f).stat().st_ino  # hard-linked
    from omegaconf import OmegaConf

    assert OmegaConf.load(cp / ".hydra" / "config.yaml").comm.loss == 0.05
    cat = catalog(sweep)
    assert cat.height == 2 and cat["status"].to_list() == ["completed"] * 2
    assert cat.filter(pl.col("run").str.contains("comm.loss=0.05"))["min_lambda2"].to_list() == \
        cat.filter(~pl.col("run").str.contains("comm.loss=0.05"))["min_lambda2"].to_list()
    assert catalog(sweep, where=["comm.loss=0.05"]).height == 1
    from conncbf.report.study.runs import load_study

    notes: list[str] = []
    study = load_study(sweep, notes)  # the study report's runs: the copy under its own loss rate
    assert sorted(r.keys["comm.loss"] for r in study) == ["0", "0.05"] and notes == []


def test_a_sweep_of_an_estimator_that_reads_the_messages_runs_every_loss(in_tmp, monkeypatch):
    log = in_tmp / "executed"
    counted(monkeypatch, log)
    r = runner.invoke(app, ["sweep", *SHORT, "estimator.kind=power", "comm.loss=0,0.05", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "the same as another" not in r.output and len(executed(log)) == 2
    (sweep,) = (in_tmp / "results").iterdir()
    assert all(m["same_as"] is None for _, m in runs_of(sweep).values())


def test_resume_remakes_a_deleted_copy_without_running_it(in_tmp, monkeypatch):
    import shutil

    r = runner.invoke(app, ["sweep", *SHORT, "estimator.kind=exact", "comm.loss=0,0.05,0.2", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    (sweep,) = (in_tmp / "results").iterdir()
    before = runs_of(sweep)
    shutil.rmtree(before["0.2"][0])
    log = in_tmp / "executed"
    counted(monkeypatch, log)
    r = runner.invoke(app, ["sweep", "--resume", sweep.name, "--no-progress", "-j", "1"])
    assert r.exit_code == 0, r.output
    assert "resume: skipping 2 of 3 runs (complete or stopped); rerunning 0; copying 1 (not started 1)" in r.output
    assert "(0 to run, 1 to copy)" in r.output
    assert executed(log) == []
    after = runs_of(sweep)
    assert after["0.2"][1]["same_as"] == before["0"][1]["run_id"] and after["0.2"][1]["status"] == "completed"
    assert after["0.05"][1] == before["0.05"][1]  # the complete copy is left as it was
    assert set(catalog(sweep)["status"].to_list()) == {"completed"}
    # the source deleted: it runs again (once); its complete copies stay
    shutil.rmtree(before["0"][0])
    r = runner.invoke(app, ["sweep", "--resume", sweep.name, "--no-progress", "-j", "1"])
    assert r.exit_code == 0, r.output
    assert len(executed(log)) == 1 and "rerunning 1 (not started 1)" in r.output
    assert set(catalog(sweep)["status"].to_list()) == {"completed"}


def test_a_failed_source_fails_its_copies_and_resume_runs_it_then_copies_it(in_tmp, monkeypatch):
    from conncbf.pipeline import runner as run_mod

    real = run_mod.execute

    def killed(cfg, run_dir, *a, **k):  # the run's process dies once its folder is there (the OOM killer)
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        os.kill(os.getpid(), signal.SIGKILL)

    monkeypatch.setattr(run_mod, "execute", killed)
    r = runner.invoke(app, ["sweep", *SHORT, *LOSSES, "-j", "1", "--no-progress"])
    assert r.exit_code == 1
    (sweep,) = (in_tmp / "results").iterdir()
    got = runs_of(sweep)
    assert got["0"][1]["status"] == got["0.05"][1]["status"] == "failed"
    assert got["0.05"][1]["same_as"] == got["0"][1]["run_id"] and "SIGKILL" in got["0.05"][1]["error"]
    assert not [f for f in got["0.05"][0].iterdir() if f.suffix in (".parquet", ".mcap")]
    assert "2 of 2 runs did not complete" in r.output
    monkeypatch.setattr(run_mod, "execute", real)
    r = runner.invoke(app, ["sweep", "--resume", sweep.name, "--no-progress", "-j", "1"])
    assert r.exit_code == 0, r.output
    assert "rerunning 1 (failed 1); copying 1 (failed 1)" in r.output
    assert set(catalog(sweep)["status"].to_list()) == {"completed"}
    assert runs_of(sweep)["0.05"][1]["same_as"] == runs_of(sweep)["0"][1]["run_id"]


def test_an_interrupted_source_leaves_no_complete_copy(tmp_path):
    p, err, root = _stop_while_running(tmp_path, LOSSES, signal.SIGINT)
    assert p.returncode == 130, err
    (sweep,) = root.iterdir()
    assert len(manifests(sweep)) == 1  # the source, interrupted; the copy was never made
    assert catalog(sweep)["status"].to_list() == ["interrupted"]


def test_a_copy_interrupted_midway_never_reads_complete(tmp_path, monkeypatch):
    """copy_run writes a `running` manifest before the first file and the final one after the last:
    stopped between two files, the copy reads running (interrupted once this process is gone)."""
    from conncbf.pipeline import runner as run_mod
    from conncbf.pipeline.config import compose
    from conncbf.pipeline.manifest import read_manifest, run_status

    src, cp = tmp_path / "src", tmp_path / "cp"
    cfg = compose([*SHORT, "estimator.kind=exact", "comm.loss=0"])
    assert run_mod.execute(cfg, src, "src", [])["status"] == "completed"
    other = compose([*SHORT, "estimator.kind=exact", "comm.loss=0.05"])
    real, calls = os.link, []

    def link(a, b):
        calls.append(a)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(a, b)

    monkeypatch.setattr(run_mod.os, "link", link)
    with pytest.raises(KeyboardInterrupt):
        run_mod.copy_run(src, other, cp, "cp", ["comm.loss=0.05"])
    m = read_manifest(cp)
    assert m["status"] == "running" and m["same_as"] == "src" and m["files"] == []
    assert run_status(m, cp)[0] == "running" and not run_mod.is_complete(cp, m["config_hash"])
    assert not list(cp.glob(".*.tmp-*"))
    # no hard links (another file system): the files are copied
    monkeypatch.setattr(run_mod.os, "link", lambda a, b: (_ for _ in ()).throw(OSError(18, "Invalid cross-device link")))
    m = run_mod.copy_run(src, other, cp, "cp", ["comm.loss=0.05"])
    assert m["status"] == "completed" and run_status(m, cp) == ("completed", None)
    assert (cp / "steps.parquet").stat().st_ino != (src / "steps.parquet").stat().st_ino


def test_a_hydra_launcher_runs_no_copy(in_tmp):
    """With hydra/launcher=joblib each job runs in a worker: a copy's job returns at once and the
    sweep's process makes it after the launch."""
    r = runner.invoke(app, ["sweep", *SHORT, "estimator.kind=exact", "comm.loss=0,0.05,0.2", "hydra/launcher=joblib",
                            "--no-progress"])
    assert r.exit_code == 0, r.output
    (sweep,) = (in_tmp / "results").iterdir()
    got = runs_of(sweep)
    src = got["0"][1]["run_id"]
    assert got["0.05"][1]["same_as"] == got["0.2"][1]["same_as"] == src  # made by the parent, not run
    assert set(catalog(sweep)["status"].to_list()) == {"completed"}
