"""The report commands' shell: the same --pdf rule for report, reproduce and study, and defaults
that do not nest one report folder in another."""

from __future__ import annotations

import types
from pathlib import Path

import pytest
from typer.testing import CliRunner

import conncbf.cli.app as cli
import conncbf.report as report
from conncbf.cli.app import app

runner = CliRunner()


@pytest.fixture
def seen(monkeypatch, tmp_path):
    """Fake sweep and build_report: records what the commands ask for."""
    got: dict = {}

    def fake_sweep(args, jobs, resume, progress, sweep_id=None):
        root = Path(next(a.split("=", 1)[1] for a in args if a.startswith("output.root=")))
        got["sweeps"] = got.get("sweeps", 0) + 1
        d = root / f"sweep-{got['sweeps']}"  # a new folder each time, as a real sweep makes
        d.mkdir(parents=True)
        return d

    def fake_report(src, output, pdf, png, **kw):
        got.update(output=Path(output), pdf=pdf, **kw)
        return types.SimpleNamespace(notes=[], out=Path(output), pdf=None, all_passed=True, kind="paper",
                                     claims=[{}], companion=None)

    def fake_run_sweep(args, jobs, resume, progress, sweep_id=None):
        d = fake_sweep(args, jobs, resume, progress, sweep_id)
        return types.SimpleNamespace(sweep_dir=d, closing_line=lambda: None)

    monkeypatch.setattr(cli, "_sweep_impl", fake_sweep)  # reproduce
    monkeypatch.setattr(cli, "_run_sweep", fake_run_sweep)  # study
    monkeypatch.setattr(report, "build_report", fake_report)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results" / "s1").mkdir(parents=True)
    return got


@pytest.mark.parametrize("flag, asked", [([], True), (["--pdf"], True), (["--no-pdf"], False)])
def test_pdf_default_is_the_same_for_the_three_commands(seen, monkeypatch, flag, asked):
    monkeypatch.setattr("conncbf.report.latex.latex_toolchain", lambda: None)  # no LaTeX here
    for cmd in (["report", "results/s1"], ["reproduce"], ["study", "global_vs_local"]):
        r = runner.invoke(app, [*cmd, *flag])
        assert seen["pdf"] is asked, cmd
        # not built without a toolchain: only an explicit --pdf makes that an error
        assert (r.exit_code != 0) is (flag == ["--pdf"]), (cmd, r.output)
        if flag == ["--pdf"]:
            assert "error: --pdf: figures.pdf was not built" in r.output
    import typer

    group = typer.main.get_command(app)
    helps = {c: next(p.help for p in group.commands[c].params if p.name == "pdf") for c in ("report", "reproduce", "study")}
    assert len(set(helps.values())) == 1 and "by default built when latexmk or pdflatex" in helps["report"]


def test_study_and_report_default_folders_do_not_nest(seen):
    runner.invoke(app, ["study", "global_vs_local", "--no-pdf"])
    study_out = seen["output"]
    assert study_out == Path("study_report") / "global_vs_local" and seen["kind"] == "study"
    runner.invoke(app, ["report", "results/s1", "--no-pdf"])
    report_out = seen["output"]
    runner.invoke(app, ["reproduce", "--no-pdf"])
    outs = [study_out, report_out, seen["output"]]
    for a in outs:
        for b in outs:
            assert a == b or b not in a.parents, (a, b)
