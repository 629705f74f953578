"""The main job end to end, as the README runs it: `conncbf reproduce` in a fresh directory."""

from __future__ import annotations

import shutil
import subprocess
import sys

import polars as pl
import pytest

pytestmark = pytest.mark.slow
PNG = b"\x89PNG\r\n\x1a\n"


def test_reproduce_writes_the_paper_figures(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "conncbf.cli.app", "reproduce", "-j", "2", "--pdf"],
        cwd=tmp_path, capture_output=True, text=True, timeout=900,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    rep = tmp_path / "paper_report"
    summary = pl.read_csv(rep / "summary.csv")
    assert summary.height >= 10 and "FAIL" not in summary["verdict"].to_list()
    assert summary["verdict"].to_list().count("pass") >= 10  # tested, not only "not binding"
    # the paper's pgfplots layouts
    assert pl.read_csv(rep / "data" / "consensus_distance.csv").width == 73
    assert pl.read_csv(rep / "data" / "consensus_lambda_2_all.csv").width == 3
    assert pl.read_csv(rep / "data" / "coverage_all.csv").width == 5
    for f in ("disgregative_4_lambda_2.csv", "disgregative_40_lambda_2.csv"):
        assert pl.read_csv(rep / "data" / f).width == 2
    for f in ("fig_consensus.png", "fig_disgregative.png", "fig_coverage.png", "fig_snapshots.png"):
        assert (rep / f).read_bytes()[:8] == PNG
    tex = (rep / "figures.tex").read_text()
    for k in "abc":  # the paper's snapshot figure: t = 0; 0.5 s without h(x); 20 s with h(x)
        assert f"\\input{{fig_snapshot_{k}.tex}}" in tex and (rep / f"fig_snapshot_{k}.tex").is_file()
    assert "0.5 \\si{\\second}$, $h(x)$ disabled" in tex
    md = (rep / "summary.md").read_text()
    assert "## Finding: the paper's QP as written" in md
    for e in ("coverage_global_l2only", "disgregative_40_l2only"):
        assert f"| {e} | lambda2 row only" in md
    if shutil.which("latexmk") or shutil.which("pdflatex"):
        assert (rep / "figures.pdf").read_bytes()[:4] == b"%PDF"
    # six completed runs, every one with its manifest and tables
    runs = list((tmp_path / "results").rglob("manifest.json"))
    from conncbf.paper import EXPERIMENTS as _ALL

    assert len(runs) == len(_ALL)  # the paper set (incl. the lambda2-row-only variants)
    # `report` (stored runs of the sweep) and `regress` (in-process runs) agree claim by claim
    from conncbf.paper import EXPERIMENTS, record
    from conncbf.report.paper.summary import CSV_VERDICT
    from tests.helpers import paper_run

    regress = record.claims_of([record.measured_of(n, *paper_run(n)) for n in EXPERIMENTS])
    rows = summary.to_dicts()
    assert [(r["claim"], r["experiment"], r["verdict"]) for r in rows] == [
        (c["claim"], c["experiment"], CSV_VERDICT[c["verdict"]]) for c in sorted(regress, key=_order(rows))
    ]
    for r, c in zip(rows, sorted(regress, key=_order(rows)), strict=True):
        assert r["value"] == pytest.approx(c["value"], rel=1e-6, nan_ok=True), r
        assert r["threshold"] == pytest.approx(c["threshold"], rel=1e-6, nan_ok=True), r


def _order(rows):
    pos = {(r["claim"], r["experiment"]): k for k, r in enumerate(rows)}
    return lambda c: pos.get((c["claim"], c["experiment"]), len(pos))
