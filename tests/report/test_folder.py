"""A report folder holds one report: the previous report's own files go, a user's files stay; a
folder of stored runs is refused; runs marked corrupt are skipped and named by their path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conncbf.cli.app import app
from conncbf.errors import ConnCBFError
from conncbf.pipeline.manifest import record_files
from conncbf.report import build_report
from conncbf.report.files import RECORD
from tests.report.fabricated import write_run

runner = CliRunner()


def _study_set(root: Path) -> Path:
    for c in ("global", "local"):
        write_run(root, f"controller={c}/seed=1", "probe", dt=0.05, T=2.0, controller=c)
    return root


def _paper_run(root: Path) -> Path:
    write_run(root, "d40", "disgregative_40", n=40, dt=0.05, T=2.0, lam=lambda t: 0.1 + 3 * np.exp(-t))
    return root


def test_a_report_replaces_the_previous_reports_files_only(tmp_path):
    out = tmp_path / "rep"
    first = build_report(_study_set(tmp_path / "study"), out, png=True, pdf=False)
    assert first.kind == "study" and (out / "fig_study_lambda2.png").is_file()
    (out / "figures.pdf").write_bytes(b"%PDF- stale")  # as a compile would have left it
    listed = json.loads((out / RECORD).read_text())["files"]
    (out / RECORD).write_text(json.dumps({"files": [*listed, "figures.pdf"]}))
    (out / "my_notes.txt").write_text("mine")  # a user's file in the folder
    (out / "data" / "mine.csv").write_text("x\n1\n")
    second = build_report(_paper_run(tmp_path / "paper"), out, png=False, pdf=False)
    assert second.kind == "paper"
    left = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert not [f for f in left if "study" in f or f.endswith(".png") or f == "figures.pdf"], left
    assert (out / "my_notes.txt").read_text() == "mine" and (out / "data" / "mine.csv").is_file()
    now = set(json.loads((out / RECORD).read_text())["files"])
    assert now == {str(f.relative_to(out)) for f in second.files}  # the record is what this report wrote
    assert set(left) == now | {RECORD, "my_notes.txt", "data/mine.csv"}


def test_a_record_never_removes_files_outside_the_folder(tmp_path):
    out = tmp_path / "rep"
    out.mkdir()
    victim = tmp_path / "precious.txt"
    victim.write_text("keep")
    (out / RECORD).write_text(json.dumps({"files": ["../precious.txt", str(victim)]}))
    build_report(_paper_run(tmp_path / "paper"), out, png=False, pdf=False)
    assert victim.read_text() == "keep"


def test_a_folder_of_runs_is_refused_in_one_line(tmp_path):
    runs = _paper_run(tmp_path / "runs")
    with pytest.raises(ConnCBFError, match="holds stored runs"):
        build_report(runs, runs, png=False, pdf=False)
    r = runner.invoke(app, ["report", str(runs), "-o", str(runs), "--no-png", "--no-pdf"])
    assert r.exit_code == 2 and "holds stored runs" in r.output and "Traceback" not in r.output
    assert (runs / "d40" / "steps.parquet").is_file()
    (tmp_path / "results" / "sweep-1").mkdir(parents=True)
    (tmp_path / "results" / "sweep-1" / "sweep.json").write_text("{}")  # a results root
    with pytest.raises(ConnCBFError, match="holds stored runs"):
        build_report(runs, tmp_path / "results", png=False, pdf=False)


def _checksummed(d: Path) -> None:
    m = json.loads((d / "manifest.json").read_text())
    m["files"] = ["steps.parquet", "distances.parquet"]
    m["checksums"] = record_files(d, m["files"])
    (d / "manifest.json").write_text(json.dumps(m))


def test_corrupt_runs_are_skipped_and_named_by_their_path_in_the_sweep(tmp_path):
    sweep = tmp_path / "sweep"
    for T in ("0.5", "1.0"):
        for c in ("global", "local"):
            write_run(sweep, f"controller={c}/sim.T={T}", "probe", dt=0.05, T=float(T), controller=c)
            _checksummed(sweep / f"controller={c}" / f"sim.T={T}")
    bad = sweep / "controller=local" / "sim.T=0.5" / "steps.parquet"
    data = bytearray(bad.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, other bytes: only the checksum tells
    bad.write_bytes(bytes(data))
    from conncbf.pipeline.catalog import catalog

    assert catalog(sweep).filter(status="corrupt").height == 1  # what `runs list` says
    res = build_report(sweep, tmp_path / "rep", png=False, pdf=False)
    assert res.kind == "study"
    notes = [n for n in res.notes if n.startswith("ignored")]
    assert len(notes) == 1 and notes[0].startswith("ignored controller=local/sim.T=0.5: corrupt (")
    assert sum(len(v) for v in res.study.groups.values()) == 3  # the corrupt run is not reported


def test_a_manifest_with_malformed_file_records_is_one_note(tmp_path):
    root = _paper_run(tmp_path / "runs")
    d = write_run(root, "odd", "disgregative_4", dt=0.05, T=2.0)[0]
    m = json.loads((d / "manifest.json").read_text())
    m["files"], m["checksums"] = ["steps.parquet"], ["not", "a", "mapping"]
    (d / "manifest.json").write_text(json.dumps(m))
    res = build_report(root, tmp_path / "rep", png=False, pdf=False)
    assert any(n.startswith("ignored odd: malformed manifest.json") for n in res.notes), res.notes
    assert res.runs_used.keys() == {"disgregative_40"}


def test_a_manifest_whose_config_is_a_list_is_one_note(tmp_path):
    root = _paper_run(tmp_path / "runs")
    d = write_run(root, "odd", "disgregative_4", dt=0.05, T=2.0)[0]
    m = json.loads((d / "manifest.json").read_text())
    m["config"] = ["experiment", "disgregative_4"]
    (d / "manifest.json").write_text(json.dumps(m))
    res = build_report(root, tmp_path / "rep", png=False, pdf=False)
    assert "ignored odd: manifest.json's config is a list, not a mapping" in res.notes
    assert res.runs_used.keys() == {"disgregative_40"}
    only = tmp_path / "only"
    only.mkdir()
    d.rename(only / "odd")
    r = runner.invoke(app, ["report", str(only), "-o", str(tmp_path / "rep2"), "--no-png", "--no-pdf"])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "config is a list" in r.output and "error: no claim of the paper could be checked" in r.output


def test_a_report_that_fails_half_way_still_records_what_it_wrote(tmp_path, monkeypatch):
    import conncbf.report.paper.summary as paper_summary

    out = tmp_path / "rep"
    out.mkdir()
    (out / "mine.txt").write_text("mine")

    def broken(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(paper_summary, "write_summary", broken)
    with pytest.raises(OSError):
        build_report(_paper_run(tmp_path / "paper"), out, png=False, pdf=False)
    listed = set(json.loads((out / RECORD).read_text())["files"])
    assert "data/disgregative_40_lambda_2.csv" in listed and "mine.txt" not in listed
    monkeypatch.undo()
    build_report(_study_set(tmp_path / "study"), out, png=False, pdf=False)
    assert not (out / "data" / "disgregative_40_lambda_2.csv").exists() and (out / "mine.txt").is_file()
