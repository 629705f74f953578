"""Hostile and careless use of the pipeline (docs/cli.md: paths, locks, damaged files, statuses, checks)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conncbf.cli.app import app
from conncbf.errors import ConnCBFError
from conncbf.pipeline.hydra_app import check_folder_names, check_inside
from tests.helpers import FAST, REPO

runner = CliRunner()


def one_line_error(r, code: int = 2) -> str:
    text = r.output.strip()
    assert r.exit_code == code, text
    assert text.startswith("error:") and "Traceback" not in text, text
    assert len(text.splitlines()) <= 2, text  # may wrap once
    return text


# ----------------------------------------------------------------- 1. paths stay inside the root


@pytest.mark.parametrize(
    "value, needle",
    [
        ("../../../../../../tmp/x", "may not contain '/'"),
        ("a\\b", "may not contain"),
        ("x" * 300, "bytes"),
    ],
)
def test_unsafe_sweep_value_is_refused_before_launch(in_tmp, value, needle):
    before = set(in_tmp.parent.glob("**/experiment=*"))  # other tests' folders
    r = runner.invoke(app, ["sweep", *FAST, f"experiment={value},ok", "--no-progress"])
    assert needle in one_line_error(r)
    assert not (in_tmp / "results").exists()
    assert set(in_tmp.parent.glob("**/experiment=*")) == before


def test_folder_name_check_accepts_the_ordinary_values():
    check_folder_names([["robots.positions=[[0,0],[3.99,0]]", "filter.eps=0.1", "task=coverage"]])
    check_folder_names([["experiment=" + "y" * (255 - len("experiment="))]])  # exactly 255 bytes
    with pytest.raises(ConnCBFError):
        check_folder_names([["experiment=" + "y" * (256 - len("experiment="))]])


def test_check_inside(tmp_path):
    check_inside(tmp_path / "a" / "b", tmp_path)
    with pytest.raises(ConnCBFError, match="outside the results root"):
        check_inside(tmp_path / "a" / ".." / ".." / "x", tmp_path)
    (tmp_path / "link").symlink_to("/tmp")
    with pytest.raises(ConnCBFError):
        check_inside(tmp_path / "link" / "x", tmp_path)


# ----------------------------------------------------------------- 4. checksums, corrupt runs


def _sweep_two(in_tmp) -> Path:
    r = runner.invoke(app, ["sweep", *FAST, "seed=1,2", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    (sweep,) = list((in_tmp / "results").iterdir())
    return sweep


def test_manifest_records_size_and_sha256_of_each_file(in_tmp):
    import hashlib

    sweep = _sweep_two(in_tmp)
    for mp in sweep.rglob("manifest.json"):
        m = json.loads(mp.read_text())
        assert sorted(m["checksums"]) == sorted(m["files"]) and len(m["files"]) == 4
        for name, rec in m["checksums"].items():
            blob = (mp.parent / name).read_bytes()
            assert rec == {"size": len(blob), "sha256": hashlib.sha256(blob).hexdigest()}


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_damaged_run_is_corrupt_skipped_by_load_and_rerun_on_resume(in_tmp, damage):
    import polars as pl

    from conncbf.pipeline.catalog import catalog, load

    sweep = _sweep_two(in_tmp)
    bad_dir = sorted(p.parent for p in sweep.rglob("manifest.json"))[0]
    f = bad_dir / "steps.parquet"
    blob = bytearray(f.read_bytes())
    if damage == "truncate":
        f.write_bytes(bytes(blob[: len(blob) // 2]))
    else:  # same size, one byte changed in the middle
        blob[len(blob) // 2] ^= 0xFF
        f.write_bytes(bytes(blob))
    cat = catalog(sweep)
    row = cat.filter(pl.col("path") == str(bad_dir)).row(0, named=True)
    assert row["status"] == "corrupt" and str(f) in row["error"]
    assert cat.filter(pl.col("status") == "completed").height == 1
    with pytest.warns(UserWarning, match="skipping corrupt run .*steps.parquet"):
        df = load(sweep).collect()
    assert df["run"].n_unique() == 1 and df.height == 7
    r = runner.invoke(app, ["runs", "list", str(sweep)])
    assert "corrupt" in r.output
    r = runner.invoke(app, ["sweep", "--resume", str(sweep), "--no-progress", "-j", "1"])
    assert r.exit_code == 0, r.output
    assert set(catalog(sweep)["status"].to_list()) == {"completed"}
    assert pl.read_parquet(f).height == 7


# ----------------------------------------------------------------- 7. stopped runs


INFEASIBLE = ["task=disgregative", "task.gain=5", "robots.n=2", "robots.layout=explicit",
              "robots.positions=[[0,0],[3.99,0]]", "filter.d_min=0", "filter.u_max=0.001", "sim.T=0.2"]


def test_run_stopped_by_an_infeasible_qp_has_its_own_status(in_tmp):
    r = runner.invoke(app, ["run", *INFEASIBLE, "filter.infeasible=stop"])
    assert r.exit_code == 1 and r.output.startswith("stopped"), r.output
    (mp,) = list((in_tmp / "results").rglob("manifest.json"))
    m = json.loads(mp.read_text())
    assert m["status"] == "stopped" and "infeasible" in m["error"] and m["steps"] < 5
    r = runner.invoke(app, ["runs", "list"])
    assert "stopped" in r.output and "completed" not in r.output


def test_sweep_summary_counts_stopped_runs_as_not_done(in_tmp):
    r = runner.invoke(app, ["sweep", *INFEASIBLE, "filter.infeasible=stop,relax", "-j", "1", "--no-progress"])
    assert r.exit_code == 1
    assert "stopped" in r.output and "1 of 2 runs did not complete" in r.output
    assert "filter.infeasible=stop" in r.output


# ----------------------------------------------------------------- 8, 10. typos Hydra would accept


@pytest.mark.parametrize(
    "args, needle",
    [
        (["paper=consensus_globl"], "paper=consensus_globl: unknown experiment; available: consensus_global"),
        (["+filter.esp=0.2"], "filter.esp: no such key in the config (did you mean filter.eps?)"),
        (["+robots.N=40"], "robots.N: no such key"),
        (["++robots.bogus=1"], "robots.bogus: no such key"),
        (["+nothing=1"], "nothing: no such key"),
        (["robots.positions=[[0,0],[1,0],[0,1],[1,1]]"], "robots.positions"),
    ],
)
def test_silently_ignored_inputs_are_errors(in_tmp, args, needle):
    text = one_line_error(runner.invoke(app, ["run", *args]))
    assert needle in text
    assert not (in_tmp / "results").exists()


def test_plus_a_config_group_is_not_a_key():
    """`+studies=<preset>` adds a defaults entry of the experiments' `studies` group (how
    `conncbf study` launches its preset): the unknown-key check must let it through, and the
    preset's sweep axes must compose."""
    from conncbf.pipeline.config import check_overrides, compose, config_groups

    assert "studies" in config_groups() and "paper" in config_groups()
    check_overrides(["+studies=global_vs_local"])  # raises ConnCBFError if taken for a key
    cfg = compose(["+studies=global_vs_local"])
    assert cfg.experiment == "global_vs_local" and cfg.filter.d_min == 0.8


def test_study_with_a_bad_override_is_one_line(in_tmp):
    r = runner.invoke(app, ["study", "global_vs_local", "filter.eps=-1"])
    assert r.exit_code == 2 and "filter.eps" in one_line_error(r)
    assert not (in_tmp / "results").exists()


def test_a_bad_value_every_job_shares_is_named_before_the_others_are_composed(in_tmp, monkeypatch):
    """The study's hundreds of jobs are composed only once the first job builds: a typo costs one
    composition, not the whole plan."""
    import conncbf.pipeline.sweep as sweep

    sizes = []
    real = sweep._compose
    monkeypatch.setattr(sweep, "_compose", lambda combos: sizes.append(len(combos)) or real(combos))
    r = runner.invoke(app, ["study", "global_vs_local", "filter.eps=-1"])
    assert r.exit_code == 2 and "filter.eps" in one_line_error(r)
    assert sizes == [1]


def test_paper_typo_in_a_sweep_is_an_error(in_tmp):
    r = runner.invoke(app, ["sweep", "paper=coverage_global,consensus_globl", "--no-progress"])
    assert "paper=consensus_globl: unknown experiment" in one_line_error(r)


def test_explicit_positions_still_run(in_tmp):
    r = runner.invoke(app, ["run", *FAST[2:], "task=disgregative", "robots.n=2", "robots.layout=explicit",
                            "robots.positions=[[0,0],[2,0]]"])
    assert r.exit_code == 0, r.output


# ----------------------------------------------------------------- 12. pre-run checks


@pytest.mark.parametrize(
    "args, needle",
    [
        (["robots.R=inf"], "robots.R=inf is invalid: must be finite"),
        (["sim.dt=0.5", "sim.T=0.3"], "sim.dt=0.5 is invalid: must be <= sim.T"),
        (["sim.dt=0.1", "sim.T=0.35"], "sim.T=0.35 is invalid: must be a multiple of sim.dt"),
        (["output.flush_every=0"], "output.flush_every"),
        (["output.flush_every=-3"], "output.flush_every"),
        (["robots.n=2", "robots.layout=explicit", "robots.positions=[[0,0],[0.5,0]]", "filter.d_min=1"],
         "inside the collision distance"),
        (["robots.n=2", "robots.layout=explicit", "robots.positions=[[1,1],[1,1]]", "filter.d_min=0"],
         "inside the collision distance"),
        (["robots.n=100000"], "estimated memory"),
        (["robots.n=3000", "output.distances=false", "sim.T=2"], "estimated wall time"),
    ],
)
def test_pre_run_checks(in_tmp, args, needle):
    text = one_line_error(runner.invoke(app, ["run", "task=disgregative", *args]))
    assert needle in text
    assert not (in_tmp / "results").exists()


def test_collision_start_runs_when_allowed(in_tmp):
    two = ["task=disgregative", "robots.n=2", "robots.layout=explicit", "robots.positions=[[0,0],[0.5,0]]",
           "filter.d_min=1", "sim.T=0.1", "sim.dt=0.05", "checks.allow_collision_start=true"]
    r = runner.invoke(app, ["run", *two])
    assert "inside the collision distance" not in r.output
    m = json.loads(next((in_tmp / "results").rglob("manifest.json")).read_text())
    assert m["status"] in ("completed", "stopped", "failed") and "checks" not in m["config"]


def test_size_check_is_forced_past(in_tmp):
    from conncbf.pipeline.build import build
    from conncbf.pipeline.config import compose
    from conncbf.pipeline.preflight import estimate

    mem, secs = estimate(1000, 2, 0.01, 2.0, "global", True)
    # N = 1000, T = 2: the tables are streamed, so memory is the simulation's own (~0.5 GB here:
    # 201 steps x 499500 edge flags + N x N work arrays); minutes per filtered step
    assert 1e8 < mem < 1e9 and secs > 3600
    assert estimate(100_000, 2, 0.01, 1.0, "none", False)[0] > 1e12  # N x N work arrays alone
    cfg = compose(["robots.n=3000", "output.distances=false", "sim.T=20", "checks.force=true",
                   "robots.layout=grid"])
    build(cfg)  # no size error (grid layout: instant)


def test_output_root_that_is_a_file(in_tmp):
    (in_tmp / "afile").write_text("x")
    text = one_line_error(runner.invoke(app, ["run", *FAST, "output.root=afile"]))
    assert "output.root=afile: exists and is not a directory" in text
    text = one_line_error(runner.invoke(app, ["sweep", *FAST, "seed=1,2", "output.root=afile/sub", "--no-progress"]))
    assert "afile is not a directory" in text


def test_output_root_read_only(in_tmp):
    import os
    import subprocess

    ro = in_tmp / "ro"
    ro.mkdir()
    if os.geteuid() == 0:  # root writes through permission bits: use a read-only file system
        assert subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(ro)]).returncode == 0
    else:
        ro.chmod(0o555)
    try:
        text = one_line_error(runner.invoke(app, ["run", *FAST, f"output.root={ro}/results"]))
        assert "cannot write in" in text and str(ro) in text
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", str(ro)])
        else:
            ro.chmod(0o755)


# ----------------------------------------------------------------- 9, 11. Hydra's flags, --version, help


def _cli(*args: str, cwd: Path, env: dict | None = None):
    import os
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "conncbf.cli.app", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300, env={**os.environ, **(env or {})})


@pytest.mark.parametrize(
    "args, needle",
    [
        (["run", "--cfg", "job", "robots.n=7"], "'n': 7"),
        (["run", "-c", "job", "--resolve", "-p", "sim"], "# @package sim"),
        (["run", "--cfg", "all"], "hydra:"),
        (["run", "--cfg", "hydra"], "sweep:"),
        (["run", "--info"], "Hydra"),
        (["run", "--hydra-help"], "Hydra"),
        (["run", "-sc", "install=bash"], "complete -o nospace -o default -F hydra_bash_completion conncbf"),
        (["-sc", "install=bash"], "hydra_bash_completion"),
        (["sweep", "--cfg", "job", "seed=1,2", "-p", "controller"], "name: global"),
    ],
)
def test_hydra_own_flags_print_without_running(tmp_path, args, needle):
    r = _cli(*args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert needle in r.stdout and "Traceback" not in r.stderr
    assert not (tmp_path / "results").exists()  # nothing ran


def test_shell_completion_query_knows_commands_and_keys(tmp_path):
    r = _cli("-sc", "query=bash", cwd=tmp_path, env={"COMP_LINE": "conncbf ru"})
    assert r.stdout.split() == ["run", "runs"]
    r = _cli("-sc", "query=bash", cwd=tmp_path, env={"COMP_LINE": "conncbf run robots."})
    assert "robots.n=" in r.stdout.split() and "robots.layout=" in r.stdout.split()
    r = _cli("-sc", "query=bash", cwd=tmp_path, env={"COMP_LINE": "conncbf sweep task="})
    assert {"task=coverage", "task=consensus"} <= set(r.stdout.split())


def test_version(tmp_path):
    from importlib.metadata import version

    r = _cli("--version", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.startswith(f"conncbf {version('conncbf')}")


def test_run_help_lists_groups_and_an_example():
    r = runner.invoke(app, ["run", "--help"], terminal_width=100)
    assert r.exit_code == 0
    for g in ("task: consensus, coverage, disgregative", "controller: global, local, none", "paper: "):
        assert g in r.output
    assert "conncbf run task=coverage controller=local" in r.output


def test_command_summaries_are_whole_sentences():
    import typer

    group = typer.main.get_command(app)
    for name in ("run", "sweep", "reproduce"):
        cmd = group.commands[name]
        summary = cmd.short_help or (cmd.help or "").split("\n\n")[0]
        summary = " ".join(summary.split())
        assert summary.endswith(".") and not summary.endswith("e.g."), (name, summary)


# ----------------------------------------------------------------- 3. reproduce reports its own sweep


def test_reproduce_reports_the_sweep_it_launched(in_tmp, monkeypatch):
    import types

    import conncbf.cli.app as cli
    import conncbf.report as report

    seen: dict = {}
    mine = in_tmp / "results" / "mine"

    def fake_sweep(args, jobs, resume, progress, sweep_id=None):
        seen["sweep_id"] = sweep_id
        mine.mkdir(parents=True)
        (in_tmp / "results" / "someone-else").mkdir()  # written later: the newest folder of the root
        return mine

    def fake_report(src, output, pdf, png):
        seen["src"] = Path(src)
        return types.SimpleNamespace(notes=[], out=in_tmp / "r", pdf=None, all_passed=True)

    monkeypatch.setattr(cli, "_sweep_impl", fake_sweep)
    monkeypatch.setattr(report, "build_report", fake_report)
    r = runner.invoke(app, ["reproduce", "--no-pdf"])
    assert r.exit_code == 0, r.output
    assert seen["src"] == mine and seen["sweep_id"].startswith("sweep-")
    assert f"sweep {mine}" in r.output


def test_report_with_no_checkable_claim_exits_nonzero(in_tmp):
    r = runner.invoke(app, ["sweep", *INFEASIBLE, "filter.infeasible=stop", "--no-progress"])
    assert r.exit_code == 1, r.output  # the only run is stopped: nothing to check claims on
    (sweep,) = list((in_tmp / "results").iterdir())
    r = runner.invoke(app, ["report", str(sweep), "--no-png", "-o", str(in_tmp / "rep")])
    assert r.exit_code == 1
    assert "error: no claim of the paper could be checked" in r.output


def test_report_pdf_without_latex_is_an_error(in_tmp, monkeypatch):
    import shutil

    r = runner.invoke(app, ["sweep", *FAST, "seed=1", "--no-progress"])
    assert r.exit_code == 0, r.output
    (sweep,) = list((in_tmp / "results").iterdir())
    real_which = shutil.which
    monkeypatch.setattr(shutil, "which", lambda c, *a, **k: None if "tex" in c or "latexmk" in c else real_which(c))
    r = runner.invoke(app, ["report", str(sweep), "--no-png", "--pdf", "-o", str(in_tmp / "rep")])
    assert r.exit_code == 1 and "error: --pdf: figures.pdf was not built" in r.output


# ----------------------------------------------------------------- 13, 14. provenance, terminal


def test_build_hook_records_the_commit(tmp_path):
    import importlib.util
    import subprocess

    repo = REPO
    spec = importlib.util.spec_from_file_location("conncbf_setup", repo / "setup.py")
    src = spec.loader.get_source("conncbf_setup")
    ns: dict = {}
    exec(compile(src.replace("setup(cmdclass=", "dict(cmdclass="), "setup.py", "exec"), ns)
    info: dict = {}
    exec(ns["build_info"](repo), info)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True).stdout.strip()
    assert info["GIT_SHA"] == head and isinstance(info["GIT_DIRTY"], bool)
    info2: dict = {}
    exec(ns["build_info"](tmp_path), info2)  # not a checkout
    assert info2["GIT_SHA"] is None


def test_installed_package_reads_the_build_info(tmp_path, monkeypatch):
    import sys
    import types

    from conncbf.pipeline import manifest

    monkeypatch.setitem(sys.modules, "conncbf._build_info",
                        types.SimpleNamespace(GIT_SHA="a" * 40, GIT_DIRTY=False))
    assert manifest.git_state(tmp_path) == {"sha": "a" * 40, "dirty": False, "source": "build"}
    assert manifest.git_state()["source"] == "checkout"  # this test runs from the source tree


def test_run_folder_provenance(in_tmp):
    r = runner.invoke(app, ["sweep", *FAST, "seed=1,2", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    for mp in (in_tmp / "results").rglob("manifest.json"):
        d = mp.parent
        assert not list(d.glob("*.log"))  # no empty hydra_app.log
        m = json.loads(mp.read_text())
        assert "???" not in json.dumps(m["config"])
        assert "???" not in (d / ".hydra" / "config.yaml").read_text()
        assert sum(a.startswith("output.root=") for a in m["argv"]) <= 1
        assert m["git"]["sha"] and m["git"]["source"] == "checkout"


def test_sweep_stderr_has_no_hydra_log_lines(tmp_path):
    r = _cli("sweep", *FAST, "seed=1,2", "-j", "2", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "[HYDRA]" not in r.stderr and "Launching jobs" not in r.stderr


def test_summary_at_80_columns_keeps_run_names(in_tmp, monkeypatch):
    import io

    from rich.console import Console

    import conncbf.cli.app as cli
    from conncbf.pipeline.catalog import catalog

    r = runner.invoke(app, ["sweep", *FAST, "controller=global,local", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    buf = io.StringIO()
    monkeypatch.setattr(cli, "out", Console(width=80, file=buf, color_system=None))
    (sweep,) = list((in_tmp / "results").iterdir())
    cli._print_catalog(catalog(sweep))
    text = buf.getvalue()
    assert "…" not in text
    assert max(len(line) for line in text.splitlines()) <= 80
    flat = "".join(line.split("│")[1].strip() for line in text.splitlines() if line.startswith("│"))
    assert "controller=global" in flat and "controller=local" in flat


def test_resume_says_what_it_skipped(in_tmp):
    sweep = _sweep_two(in_tmp)
    victim = sorted(p.parent for p in sweep.rglob("manifest.json"))[0]
    (victim / "robots.parquet").write_bytes(b"PAR1")
    r = runner.invoke(app, ["sweep", "--resume", str(sweep), "--no-progress", "-j", "1"])
    assert r.exit_code == 0, r.output
    assert "resume: skipping 1 of 2 runs (complete or stopped); rerunning 1 (corrupt 1)" in r.output


# ----------------------------------------------------------------- 5. full disk


def test_enospc_in_one_run_is_recorded_and_the_sweep_goes_on(in_tmp, monkeypatch):
    import errno

    from conncbf.pipeline import runner as run_mod

    class FullDisk(run_mod.TableStream):
        def close(self):
            if "seed=1" in str(self.run_dir):
                (self.run_dir / "steps.parquet").write_bytes(b"half a file")
                raise OSError(errno.ENOSPC, "No space left on device")
            return super().close()

    monkeypatch.setattr(run_mod, "TableStream", FullDisk)
    r = runner.invoke(app, ["sweep", *FAST, "seed=1,2", "-j", "1", "--no-progress"])  # -j 1: in this process
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "1 of 2 runs did not complete" in r.output
    ms = {json.loads(p.read_text())["config"]["seed"]: (p.parent, json.loads(p.read_text()))
          for p in (in_tmp / "results").rglob("manifest.json")}
    d1, m1 = ms[1]
    assert m1["status"] == "failed" and m1["error"] == "OSError: [Errno 28] No space left on device"
    assert not (d1 / "steps.parquet").exists()  # the partial file is gone, its space freed
    assert not (d1 / "steps.parquet.partial").exists()  # and the streamed parts
    assert ms[2][1]["status"] == "completed"


def test_enospc_writing_the_final_manifest(in_tmp, monkeypatch):
    import errno

    from conncbf.pipeline import runner as run_mod

    real, calls = run_mod.write_manifest, []

    def once_full(run_dir, m):
        calls.append(m["status"])
        if m["status"] == "completed" and calls.count("completed") == 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(run_dir, m)

    monkeypatch.setattr(run_mod, "write_manifest", once_full)
    r = runner.invoke(app, ["run", *FAST])
    assert r.exit_code == 1 and "No space left on device" in r.output and "Traceback" not in r.output
    (mp,) = list((in_tmp / "results").rglob("manifest.json"))
    m = json.loads(mp.read_text())
    assert m["status"] == "failed" and "writing the manifest: OSError: [Errno 28]" in m["error"]
    assert m["files"] == [] and not (mp.parent / "steps.parquet").exists()


@pytest.mark.skipif(__import__("os").geteuid() != 0, reason="mounts a 80 kB tmpfs (root); the tests above cover it")
def test_enospc_on_a_real_small_file_system(in_tmp):
    import subprocess

    tiny = in_tmp / "tiny"
    tiny.mkdir()
    assert subprocess.run(["mount", "-t", "tmpfs", "-o", "size=80k", "tmpfs", str(tiny)]).returncode == 0
    try:
        r = _cli("run", "task=disgregative", "robots.layout=disgregative_4", "sim.dt=0.01", "sim.T=20",
                 f"output.root={tiny}/res", cwd=in_tmp)
        assert r.returncode == 1 and "No space left on device" in r.stdout + r.stderr
        assert "Traceback" not in r.stdout + r.stderr
        (mp,) = list((tiny / "res").rglob("manifest.json"))
        m = json.loads(mp.read_text())
        assert m["status"] == "failed" and "[Errno 28]" in m["error"] and "No space left on device" in m["error"]
    finally:
        subprocess.run(["umount", str(tiny)])


# ----------------------------------------------------------------- 6. distances bounded by default


def test_distances_every():
    from conncbf.pipeline.store import distances_every

    assert distances_every(2001, 40, 5_000_000) == 1  # the paper's N = 40: full table
    assert distances_every(101, 1000, 5_000_000) == 11  # N = 1000, T = 1: 101 x 499500 rows -> /11
    assert distances_every(101, 1000, 0) == 1  # full on request


def test_decimated_distances_are_the_true_distances_of_the_stored_steps(in_tmp):
    import numpy as np
    import polars as pl

    from conncbf.pipeline.store import table_metadata

    r = runner.invoke(app, ["run", *FAST, "output.distances_max_rows=30"])  # 7 steps x 6 pairs = 42 > 30
    assert r.exit_code == 0, r.output
    (mp,) = list((in_tmp / "results").rglob("manifest.json"))
    d = pl.read_parquet(mp.parent / "distances.parquet")
    assert sorted(set(d["step"].to_list())) == [0, 2, 4, 6]
    assert table_metadata(mp.parent / "distances.parquet")["conncbf.distances_every"] == "2"
    rob = pl.read_parquet(mp.parent / "robots.parquet")
    for row in d.iter_rows(named=True):
        a = rob.filter((pl.col("step") == row["step"]) & (pl.col("robot") == row["i"]))
        b = rob.filter((pl.col("step") == row["step"]) & (pl.col("robot") == row["j"]))
        want = np.hypot(a["x"][0] - b["x"][0], a["y"][0] - b["y"][0])
        assert row["distance"] == pytest.approx(want, rel=1e-12)
    r = runner.invoke(app, ["run", *FAST])  # default: the full table at this size
    assert r.exit_code == 0
    full = next(p for p in (in_tmp / "results").rglob("manifest.json") if p != mp).parent
    assert pl.read_parquet(full / "distances.parquet").height == 42
