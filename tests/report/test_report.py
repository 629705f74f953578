"""Tests for conncbf.report on synthetic stored runs (written here with polars/json, never simulated)."""

from __future__ import annotations

import csv
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest

from conncbf.report import (
    MAX_POINTS,
    align_on_t,
    build_report,
    claims_from_runs,
    compile_latex,
    latex_toolchain,
    thin_indices,
)
from tests.helpers import REPO
from tests.report.fabricated import (
    D_MIN,
    EPS,
    lam_consensus_global,
    lam_consensus_none,
    lam_disgregative_4,
    make_paper_set,
    read_csv,
    write_run,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def paper_set(tmp_path):
    return make_paper_set(tmp_path / "sweep")


# --------------------------------------------------------------------------------------- tests
def test_csv_layouts(paper_set, tmp_path):
    res = build_report(tmp_path / "sweep", tmp_path / "out", png=False)
    data = tmp_path / "out" / "data"
    expected = {
        "consensus_lambda_2_all.csv": ["lambda2_h", "lambda2_no_h", "t"],
        "disgregative_4_lambda_2.csv": ["lambda2", "t"],
        "disgregative_40_lambda_2.csv": ["lambda2", "t"],
        "coverage_all.csv": ["lambda2_h", "H_h", "lambda2_h_local", "H_h_local", "t"],
    }
    for name, header in expected.items():
        h, a = read_csv(data / name)
        assert h == header, name
        assert a.shape[1] == len(header)
        assert a[0, -1] == 0.0 and a[-1, -1] == pytest.approx(20.0)
    _, a = read_csv(data / "consensus_lambda_2_all.csv")
    np.testing.assert_allclose(a[:, 0], lam_consensus_global(a[:, 2]), rtol=1e-8)
    np.testing.assert_allclose(a[:, 1], lam_consensus_none(a[:, 2]), rtol=1e-8, atol=1e-12)
    _, a = read_csv(data / "coverage_all.csv")
    np.testing.assert_allclose(a[:, 1], 2 + 6 * np.exp(-a[:, 4]), rtol=1e-8)
    np.testing.assert_allclose(a[:, 3], 3 + 5 * np.exp(-a[:, 4]), rtol=1e-8)
    assert res.runs_used.keys() == set(paper_set)


def test_distance_csv_ordered_pairs_match_numpy(tmp_path):
    n = 9
    _, t, pos = write_run(tmp_path / "runs", "cg", "consensus_global", n=n, dt=0.05, T=20.0, d_min=D_MIN,
                          seed=7)
    build_report(tmp_path / "runs", tmp_path / "out", png=False)
    header, a = read_csv(tmp_path / "out" / "data" / "consensus_distance.csv")
    assert len(header) == n * (n - 1) + 1 == 73
    assert header[-1] == "t"
    assert header[:3] == ["d_0_1", "d_0_2", "d_0_3"] and header[8] == "d_1_0"
    k = np.array([int(np.argmin(np.abs(t - tt))) for tt in a[:, 72]])
    np.testing.assert_allclose(t[k], a[:, 72], atol=1e-9)
    col = 0
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            expect = np.sqrt(((pos[k, i, :] - pos[k, j, :]) ** 2).sum(axis=1))
            np.testing.assert_allclose(a[:, col], expect, rtol=1e-9, err_msg=f"d_{i}_{j}")
            col += 1
    # d_ij == d_ji
    assert np.array_equal(a[:, header.index("d_2_5")], a[:, header.index("d_5_2")])


def test_tex_uses_paper_indices(paper_set, tmp_path):
    build_report(tmp_path / "sweep", tmp_path / "out", png=False)
    tex = (tmp_path / "out" / "figures.tex").read_text()
    for f in ("consensus_lambda_2", "consensus_distance", "disgregative_4_lambda_2",
              "disgregative_40_lambda_2", "coverage_lambda_2", "coverage_HC"):
        assert f"\\input{{fig_{f}.tex}}" in tex
    ours = "".join((tmp_path / "out" / f"fig_{f}.tex").read_text()
                   for f in ("consensus", "disgregative", "coverage"))
    pat = re.compile(r"table \[x index=(\w+),\s*y index=(\\?\w+),col sep=comma\] \{(data/[\w.]+)\}")
    got = set(pat.findall(ours))
    expected = {
        ("2", "0", "data/consensus_lambda_2_all.csv"), ("2", "1", "data/consensus_lambda_2_all.csv"),
        ("72", "\\i", "data/consensus_distance.csv"),
        ("1", "0", "data/disgregative_4_lambda_2.csv"), ("1", "0", "data/disgregative_40_lambda_2.csv"),
        ("4", "0", "data/coverage_all.csv"), ("4", "2", "data/coverage_all.csv"),
        ("4", "1", "data/coverage_all.csv"), ("4", "3", "data/coverage_all.csv"),
    }
    assert got == expected
    assert "\\foreach \\i in {0,1,...,71}" in ours
    assert "$d_{min} = 1.5$" in ours and "$\\epsilon = 0.1$" in ours
    paper = (REPO.parent / "shared" / "paper"
             / "connectivity_cbf_capelli_sabattini.tex")
    if paper.is_file():  # same (x index, y index, file) triples as the paper itself
        assert set(pat.findall(paper.read_text())) == expected


def _outside_run(root):
    write_run(root, "covg", "coverage_global", task="coverage",
              lam=lambda t: 0.1 + 2 * np.exp(-t),
              H=lambda t: 40 + 60 * np.exp(-t))


def test_axis_limits_are_the_papers_and_say_when_data_leave_them(tmp_path):
    _outside_run(tmp_path / "runs")
    res = build_report(tmp_path / "runs", tmp_path / "out", png=False)
    hc = (tmp_path / "out" / "fig_coverage_HC.tex").read_text()
    assert "ymin=0, ymax=9" in hc and "xmin=0, xmax=20" in hc  # the paper's axis, not the data's
    assert "% DATA OUTSIDE THE PAPER'S AXIS: y data span [40, 100]" in hc
    assert "restrict y to domain*=-9:18" in hc  # clamped one axis height beyond: no "Dimension too large"
    lam = (tmp_path / "out" / "fig_coverage_lambda_2.tex").read_text()
    assert "ymin=-0.5, ymax=3.5" in lam and "OUTSIDE" not in lam and "restrict" not in lam
    notes = [n for n in res.notes if "outside the paper's axis" in n]
    assert notes == ["fig_coverage_HC: data span [40, 100], outside the paper's axis [0, 9] "
                     "(kept; values clamped at the axis margin)"]
    assert notes[0] in (tmp_path / "out" / "summary.md").read_text()


@pytest.mark.latex
def test_data_outside_the_axis_still_compiles(tmp_path):
    _need_latex()
    _outside_run(tmp_path / "runs")
    res = build_report(tmp_path / "runs", tmp_path / "out", png=False, pdf=True)
    assert res.pdf is not None, "\n".join(res.notes)


def test_thinning_keeps_first_and_last(tmp_path):
    write_run(tmp_path / "runs", "d4", "disgregative_4", dt=0.001, T=20.0, lam=lam_disgregative_4)
    build_report(tmp_path / "runs", tmp_path / "out", png=False)
    _, a = read_csv(tmp_path / "out" / "data" / "disgregative_4_lambda_2.csv")
    assert a.shape[0] <= MAX_POINTS
    assert a[0, 1] == 0.0 and a[-1, 1] == pytest.approx(20.0)
    assert np.all(np.diff(a[:, 1]) > 0)
    np.testing.assert_allclose(a[:, 0], lam_disgregative_4(a[:, 1]), rtol=1e-9)
    idx = thin_indices(20001, 5000)
    assert idx.size == 5000 and idx[0] == 0 and idx[-1] == 20000
    assert np.array_equal(thin_indices(10, 5000), np.arange(10))


def test_decimation_keeps_first_last_extrema_and_narrow_events():
    """decimate_indices on 20001 rows: at most the budget, first and last rows, every column's min and
    max, and a one-step spike far narrower than the evenly spaced rows' spacing (a dip below eps)."""
    from conncbf.report import decimate_indices

    n = 20001
    t = np.linspace(0.0, 20.0, n)
    a = 0.5 + 0.3 * np.sin(3 * t) * np.exp(-0.1 * t)
    b = 0.1 + 3.5 * np.exp(-0.5 * t)
    a[7777] = 0.05  # one step below eps
    b[12345] = 9.0  # one step above everything
    for budget in (1200, 300, 40):
        k = decimate_indices([a, b], budget)
        assert k.size <= budget and np.all(np.diff(k) > 0)
        assert k[0] == 0 and k[-1] == n - 1
        for y in (a, b):
            assert y[k].min() == y.min() and y[k].max() == y.max()
        assert 7777 in k and 12345 in k
    # at full budget the kept rows follow the curve: away from the two one-step spikes (whose
    # neighbours are drawn one bucket wide), linear interpolation between them misses the full
    # series by < 0.5 % of the data span -- below a line's width on a 4.6 cm axis
    k = decimate_indices([a, b], 1200)
    away = (np.abs(np.arange(n) - 7777) > 100) & (np.abs(np.arange(n) - 12345) > 100)
    for y in (a, b):
        err = np.abs(np.interp(np.arange(n), k, y[k]) - y)[away]
        assert err.max() < 0.005 * (y.max() - y.min())
    assert np.array_equal(decimate_indices([a[:500], b[:500]], 1200), np.arange(500))  # short: every row


def test_alignment_of_runs_with_different_dt(tmp_path):
    write_run(tmp_path / "runs", "cg", "consensus_global", n=9, dt=0.01, T=20.0, d_min=D_MIN,
              lam=lambda t: 0.1 + 0.02 * t)
    write_run(tmp_path / "runs", "cn", "consensus_none", n=9, dt=0.04, T=10.0, d_min=D_MIN,
              lam=lambda t: 1.0 - 0.05 * t)
    build_report(tmp_path / "runs", tmp_path / "out", png=False, max_points=5000)  # no decimation
    _, a = read_csv(tmp_path / "out" / "data" / "consensus_lambda_2_all.csv")
    t = a[:, 2]
    assert t[0] == 0.0 and t[-1] == pytest.approx(20.0)
    assert a.shape[0] == 2001  # finest dt (0.01) over the common span
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-9)
    np.testing.assert_allclose(a[:, 0], 0.1 + 0.02 * t, rtol=1e-9)
    inside = t <= 10.0 + 1e-9
    np.testing.assert_allclose(a[inside, 1], 1.0 - 0.05 * t[inside], rtol=1e-9)
    assert np.all(np.isnan(a[~inside, 1]))  # no extrapolation past the shorter run
    # the helper on its own
    grid, (y1, y2) = align_on_t([(np.arange(0, 1.01, 0.1), [np.arange(11.0)]),
                                 (np.arange(0, 1.01, 0.5), [np.array([0.0, 5.0, 10.0])])])
    assert grid.size == 11
    np.testing.assert_allclose(y1, y2, atol=1e-9)


def test_claims_all_pass_on_paper_like_runs(paper_set, tmp_path):
    res = build_report(tmp_path / "sweep", tmp_path / "out", png=False)
    by = {(c["claim"], c["experiment"]): c for c in res.claims}
    assert res.all_passed, [c for c in res.claims if not c["pass"]]
    assert res.pdf is None  # pdf=False: nothing compiled
    assert len(res.claims) == 11  # 9 per-experiment claims + min distance on consensus_global and _none
    t0 = by[("lambda2 reaches 0 without h(x) (disconnection)", "consensus_none")]["value"]
    assert t0 == pytest.approx(0.59, abs=0.011)
    t_enter = by[("N=4 starting below eps approaches eps", "disgregative_4")]["value"]
    assert t_enter == pytest.approx(np.log(70) / 1.5, abs=0.011)  # 0.1 - 0.07 exp(-1.5 t) >= 0.099
    for c in res.claims:
        assert set(c) >= {"claim", "experiment", "value", "threshold", "tolerance", "margin", "compared", "verdict"}
    with (tmp_path / "out" / "summary.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["claim", "experiment", "value", "threshold", "tolerance", "margin", "verdict", "compared"]
    assert len(rows) == 11 and all(r["verdict"] == "pass" for r in rows)
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "**11/11 tested claims pass**." in md and "not binding" not in md


def test_failing_claims_reported_as_fail(tmp_path):
    root = tmp_path / "runs"
    write_run(root, "cg", "consensus_global", n=9, d_min=D_MIN,
              lam=lambda t: 0.1 - 0.05 * np.exp(-((t - 5) ** 2)))
    write_run(root, "cn", "consensus_none", n=9, d_min=D_MIN, lam=lambda t: 0.3 + 0 * t)  # never disconnects
    write_run(root, "d4", "disgregative_4", lam=lambda t: np.where((t > 2) & (t < 3), 0.15, 0.05))
    write_run(root, "covg", "coverage_global", task="coverage", lam=lambda t: 0.5 + 0 * t,
              H=lambda t: 5 + 0 * t)
    write_run(root, "covl", "coverage_local", task="coverage", controller="local", lam=lambda t: 0.5 + 0 * t,
              H=lambda t: 4 + 0 * t, edges_kept=lambda t: np.where(t < 10, 3, 2))
    write_run(root, "col", "consensus_tight", n=9, d_min=50.0)  # d_min far above any distance
    claims = claims_from_runs(root)
    fails = {(c["claim"], c["experiment"]) for c in claims if not c["pass"]}
    assert fails == {
        ("min lambda2 with h(x) stays >= eps", "consensus_global"),
        ("lambda2 reaches 0 without h(x) (disconnection)", "consensus_none"),
        ("N=4 starting below eps approaches eps", "disgregative_4"),
        ("coverage with h_local keeps every initial edge", "coverage_local"),
        ("final locational cost H: h(x) < h_local", "coverage_global vs coverage_local"),
        ("coverage: h_local at a lower lambda2 than h(x)", "coverage_local vs coverage_global"),  # equal
        ("min inter-robot distance stays >= d_min", "consensus_tight"),
    }
    c = next(c for c in claims if c["experiment"] == "consensus_global" and "lambda2" in c["claim"])
    assert c["value"] == pytest.approx(0.05, abs=1e-3) and c["threshold"] == pytest.approx(0.1 - 1e-9, abs=1e-15)
    res = build_report(root, tmp_path / "out", png=False)
    assert not res.all_passed
    assert "**FAIL**" in (tmp_path / "out" / "summary.md").read_text()


def test_missing_experiments_are_notes_not_crashes(tmp_path):
    write_run(tmp_path / "runs", "d40", "disgregative_40", n=40, lam=lambda t: 0.1 + 3 * np.exp(-t))
    write_run(tmp_path / "runs", "covl", "coverage_local", task="coverage", controller="local",
              H=lambda t: 3 + 0 * t)
    res = build_report(tmp_path / "runs", tmp_path / "out", png=True)
    data = tmp_path / "out" / "data"
    assert sorted(p.name for p in data.iterdir()) == ["coverage_all.csv", "disgregative_40_lambda_2.csv",
                                                      "l2only_lambda_2.csv"]  # l2only: disgregative_40 only
    assert "lambda2-row-only comparison for disgregative_40 skipped" in "\n".join(res.notes)
    notes = "\n".join(res.notes)
    assert "consensus_lambda_2 skipped" in notes and "consensus_distance skipped" in notes
    assert "disgregative_4_lambda_2 skipped" in notes
    assert "no completed run of coverage_global" in notes
    assert {"consensus_lambda_2", "consensus_distance", "disgregative_4_lambda_2"} <= set(res.skipped_figures)
    h, a = read_csv(data / "coverage_all.csv")  # layout kept, missing run's columns are nan
    assert len(h) == 5 and np.all(np.isnan(a[:, 0])) and np.all(np.isnan(a[:, 1]))
    assert not (tmp_path / "out" / "fig_consensus.tex").exists()
    cov = (tmp_path / "out" / "fig_coverage.tex").read_text()
    assert "y index=0" not in cov.replace("% series y index=0", "")  # missing series not plotted
    assert (tmp_path / "out" / "fig_disgregative.png").read_bytes()[:8] == PNG_SIGNATURE
    assert {c["experiment"] for c in res.claims} == {"disgregative_40", "coverage_local"}
    # nothing at all
    empty = build_report(tmp_path / "nothing", tmp_path / "out2", png=True)
    assert empty.claims == [] and not empty.all_passed and empty.notes


def test_non_completed_runs_ignored(tmp_path):
    root = tmp_path / "runs"
    write_run(root, "good", "disgregative_40", n=40, lam=lambda t: 0.1 + 3 * np.exp(-t))
    write_run(root, "bad1", "disgregative_40", n=40, lam=lambda t: 0.0 * t, status="failed")
    write_run(root, "bad2", "disgregative_4", lam=lambda t: 0.0 * t, status="running")
    res = build_report(root, tmp_path / "out", png=False)
    assert res.runs_used == {"disgregative_40": str((root / "good").resolve())}
    assert res.all_passed
    assert sum("ignored" in n for n in res.notes) == 2
    assert not (tmp_path / "out" / "data" / "disgregative_4_lambda_2.csv").exists()
    # a list of run dirs works too, and duplicates of one experiment are noted
    write_run(root, "good2", "disgregative_40", n=40, seed=3, lam=lambda t: 0.0 * t)
    res = build_report([root / "good2", root / "good", root / "bad1"], tmp_path / "out3", png=False)
    assert res.runs_used["disgregative_40"].endswith("good")
    assert any("2 completed runs of disgregative_40" in n for n in res.notes)


def test_pngs_written(paper_set, tmp_path):
    res = build_report(tmp_path / "sweep", tmp_path / "out", png=True)
    pngs = sorted((tmp_path / "out").glob("*.png"))
    assert [p.name for p in pngs] == ["fig_consensus.png", "fig_coverage.png", "fig_disgregative.png",
                                      "fig_l2only.png"]  # l2only: the base runs' lines only
    for p in pngs:
        assert p.read_bytes()[:8] == PNG_SIGNATURE
        assert p in res.files
    for f in res.files:
        assert f.is_file()


def test_pdf_without_toolchain_is_a_note(paper_set, tmp_path, monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None)
    res = build_report(tmp_path / "sweep", tmp_path / "out", png=False, pdf=True)
    assert res.pdf is None
    assert sum("no LaTeX toolchain" in n for n in res.notes) == 1


def _need_latex():
    if latex_toolchain() is None:
        pytest.skip("neither latexmk nor pdflatex on PATH (apt-get install texlive-latex-base "
                    "texlive-pictures "
                    "texlive-latex-recommended texlive-latex-extra texlive-science latexmk)")


@pytest.mark.latex
def test_figures_tex_compiles(tmp_path):
    _need_latex()
    make_paper_set(tmp_path / "sweep", dt=0.002)  # 10001 steps: thinned to 5000 rows per series
    res = build_report(tmp_path / "sweep", tmp_path / "out", png=False, pdf=True)
    assert res.pdf is not None, "\n".join(res.notes)
    assert res.pdf.read_bytes()[:5] == b"%PDF-"
    assert res.pdf.parent == tmp_path / "out"


@pytest.mark.latex
def test_latex_failure_reports_log(tmp_path):
    _need_latex()
    tex = tmp_path / "broken.tex"
    tex.write_text("\\documentclass{article}\n\\begin{document}\n\\undefinedmacro\n\\end{document}\n")
    pdf, msg = compile_latex(tex, timeout=120)
    assert pdf is None
    assert "failed" in msg and "Undefined control sequence" in msg


# ------------------------------------------------------------------ module structure and hygiene
def test_import_is_light():
    code = (
        "import sys, conncbf; before = set(sys.modules)\n"
        "import conncbf.report\n"
        "from conncbf.report import build_report, claims_from_runs, FIGURES, thin_indices\n"
        "new = set(sys.modules) - before\n"
        "heavy = {'polars', 'pyarrow', 'hydra', 'omegaconf', 'matplotlib', 'clarabel', 'mcap'}\n"
        "print(sorted(m for m in new if m.split('.')[0] in heavy))\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in {'hydra', 'omegaconf', 'polars', 'matplotlib'}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines() == ["[]", "[]"]


def test_pngs_without_pyplot_or_backend_switch(paper_set, tmp_path):
    code = (
        "import sys, matplotlib; b = dict.__getitem__(matplotlib.rcParams, 'backend')\n"
        "from conncbf.report import build_report\n"
        f"build_report({str(tmp_path / 'sweep')!r}, {str(tmp_path / 'out')!r}, png=True)\n"
        "print('matplotlib.pyplot' in sys.modules, dict.__getitem__(matplotlib.rcParams, 'backend') == b)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "True"]
    assert (tmp_path / "out" / "fig_coverage.png").read_bytes()[:8] == PNG_SIGNATURE


def test_specs_cover_the_paper_set():
    from conncbf.paper import EXPERIMENTS
    from conncbf.report.paper.specs import FIGURES, data_files

    used = set()
    for f in FIGURES:
        for p in f.panels:
            used |= set(p.data.experiments)  # every experiment is in a figure's data file
            for ln in p.lines:
                assert 0 <= ln.y_index < len(p.data.columns), p.name
    assert used == set(EXPERIMENTS)
    names = [d.name for d in data_files()]
    assert len(names) == len(set(names)) == 6  # the paper's five + l2only_lambda_2.csv


def test_finding_figure_names_the_default_crossing_condition():
    """The finding compares λ2's row only with the defaults: the default crossing condition is the
    eigenspace condition (FilterParams), not rows per eigenvalue; and the coverage pair, identical runs
    (λ2 and λ3 separate at once on the 10 x 5 domain), is not drawn as two coinciding curves."""
    from conncbf.core.control import FilterParams
    from conncbf.paper import EXPERIMENTS
    from conncbf.report.paper.specs import L2ONLY_FIGURE

    assert FilterParams().crossing == "lmi"  # the eigenspace condition
    assert "eigenspace condition" in L2ONLY_FIGURE.caption and "eigenvalues near" not in L2ONLY_FIGURE.caption
    assert all("eigenvalue rows" not in ln.label for p in L2ONLY_FIGURE.panels for ln in p.lines)
    drawn = {e for p in L2ONLY_FIGURE.panels for e in p.experiments}
    assert drawn == {"disgregative_40", "disgregative_40_l2only"} and "coverage_global_l2only" in EXPERIMENTS


def test_csv_rows_are_rows_of_the_parquet(tmp_path):
    """Every figure CSV row is a stored step: t and the y columns equal that step's Parquet values."""
    root = tmp_path / "runs"
    write_run(root, "covg", "coverage_global", task="coverage", dt=0.002, lam=lambda t: 0.1 + 2 * np.exp(-t),
              H=lambda t: 2 + 6 * np.exp(-t))
    write_run(root, "covl", "coverage_local", task="coverage", dt=0.002, controller="local",
              lam=lambda t: 0.2 + np.exp(-2 * t), H=lambda t: 3 + 5 * np.exp(-t))
    build_report(root, tmp_path / "out", png=False)
    header, a = read_csv(tmp_path / "out" / "data" / "coverage_all.csv")
    g = pq.read_table(root / "covg" / "steps.parquet").to_pydict()
    loc = pq.read_table(root / "covl" / "steps.parquet").to_pydict()
    t_all = np.asarray(g["t"])
    assert t_all.size == 10001 and a.shape[0] <= MAX_POINTS
    k = np.array([int(np.argmin(np.abs(t_all - tt))) for tt in a[:, 4]])
    np.testing.assert_allclose(a[:, 4], t_all[k], rtol=1e-9, atol=1e-12)  # stored times (%.10g)
    assert k[0] == 0 and k[-1] == t_all.size - 1
    assert np.all(np.diff(k) >= 1)  # rows of the stored steps, in order
    for col, src in ((0, g["lambda2"]), (1, g["locational_cost"]), (2, loc["lambda2"]), (3, loc["locational_cost"])):
        assert a[:, col].min() == pytest.approx(min(src)) and a[:, col].max() == pytest.approx(max(src))
    np.testing.assert_allclose(a[:, 0], np.asarray(g["lambda2"])[k], rtol=1e-9)
    np.testing.assert_allclose(a[:, 1], np.asarray(g["locational_cost"])[k], rtol=1e-9)
    np.testing.assert_allclose(a[:, 2], np.asarray(loc["lambda2"])[k], rtol=1e-9)
    np.testing.assert_allclose(a[:, 3], np.asarray(loc["locational_cost"])[k], rtol=1e-9)
    assert header == ["lambda2_h", "H_h", "lambda2_h_local", "H_h_local", "t"]


def test_claims_use_the_same_metrics_as_regress(paper_set):
    """The report's claim values are conncbf.pipeline.metrics.metrics of the stored steps."""
    from conncbf.pipeline.metrics import frame_columns, metrics

    steps = pq.read_table(paper_set["disgregative_4"] / "steps.parquet").to_pydict()
    m = metrics(frame_columns(pl.read_parquet(paper_set["disgregative_4"] / "steps.parquet")), EPS, 0.0).as_dict()
    c = next(c for c in claims_from_runs(paper_set["disgregative_4"].parent)
             if c["claim"] == "N=4 starting below eps approaches eps")
    assert c["value"] == m["time_to_eps_1e-3"]
    lam = np.asarray(steps["lambda2"])  # and independently: first t with lambda2 >= 0.099
    assert c["value"] == np.asarray(steps["t"])[np.argmax(lam >= EPS - 1e-3)]


# ------------------------------------------------------------------ lambda2-row-only comparison
def test_sign_reversals_and_time_below_by_hand():
    from conncbf.report.paper.variants import sign_reversals, time_below

    # two robots in 1-D; steps: +, +, -, -, + (stacked inner products: >0, <0, >0, <0)
    u = np.array([[[1.0], [0.5]], [[2.0], [1.0]], [[-1.0], [-0.1]], [[-1.0], [-3.0]], [[0.2], [0.1]]])
    assert sign_reversals(u) == 2
    assert sign_reversals(u[:1]) == 0
    assert sign_reversals(np.zeros((4, 3, 2))) == 0  # a zero input is not a reversal
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    lam = np.array([0.2, 0.1, 0.1 - 2e-9, 0.05, 0.2])  # below eps - 1e-9 at steps 2 and 3 only
    assert time_below(t, lam, 0.1) == pytest.approx(0.2, abs=1e-15)
    assert time_below(t, lam + 1.0, 0.1) == 0.0


def test_l2only_section_in_summary(tmp_path):
    for name in ("coverage_global", "coverage_global_l2only"):
        write_run(tmp_path / "runs", name, name, task="coverage",
                  lam=(lambda t: 0.1 + np.exp(-t)) if name == "coverage_global" else (lambda t: 0.05 + 0 * t))
    res = build_report(tmp_path / "runs", tmp_path / "out", png=False)
    assert [r["experiment"] for r in res.l2only] == ["coverage_global", "coverage_global_l2only"]
    base, only = res.l2only
    assert base["time_below_eps_s"] == 0.0 and only["min_lambda2"] == pytest.approx(0.05)
    assert only["time_below_eps_s"] == pytest.approx(base["steps"] * 0.01, rel=1e-9)  # every step below
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "## Finding: the paper's QP as written" in md
    assert "| coverage_global_l2only | lambda2 row only, no sampled-data check (crossing=none, discrete=off) | 0.05 |" in md
    assert "lambda2-row-only comparison for disgregative_40 skipped" in md


@pytest.mark.parametrize(("local_min", "passes"), [(0.056, True), (0.1, False), (0.0, False)])
def test_coverage_lower_lambda2_claims(local_min, passes):
    """h_local 'keeps the group connected, but with a lower value of lambda2' (Sec. VI-C): both claims."""
    from conncbf.paper.claims import ClaimRun, evaluate

    common = {"min_distance": 1.0, "final_H": 4.0, "edges_kept_min": 6.0, "edges_kept_initial": 6.0,
              "edges_kept_changes": 0}
    runs = [ClaimRun("coverage_global", "g", 0.1, 0.5, {**common, "min_lambda2": 0.1}),
            ClaimRun("coverage_local", "l", 0.1, 0.5, {**common, "final_H": 4.2, "min_lambda2": local_min})]
    v = {c["claim"]: c for c in evaluate(runs) if c["claim"].startswith("coverage")}
    lower = v["coverage: h_local at a lower lambda2 than h(x)"]
    assert (lower["value"], lower["threshold"]) == (local_min, 0.1)
    connected = v["coverage with h_local stays connected"]["pass"]
    assert (lower["pass"] and connected) is passes
    assert connected is (local_min > 0)


def test_summary_shows_not_binding_verdicts():
    """A claim whose constraint never shaped u reads "not binding" in summary.md, not PASS."""
    from conncbf.report.paper.summary import claim_rows

    common = {"compared": "≥ x", "margin": 0.5, "tolerance": 0.0}
    claims = [
        {"claim": "min d", "experiment": "a", "value": 1.0, "threshold": 0.5, "verdict": "not binding", **common},
        {"claim": "min d", "experiment": "b", "value": 0.5, "threshold": 0.5, "verdict": "PASS", **common},
        {"claim": "min l2", "experiment": "c", "value": 0.0, "threshold": 0.1, "verdict": "FAIL", **common},
    ]
    rows = claim_rows(claims)
    assert rows[0][5] == "not binding" and rows[1][5] == "PASS" and rows[2][5] == "**FAIL**"


def _no_collision_row_bound(run_dir: Path, binding: int = 0) -> None:
    """Add the filter's collision-row columns to a stored run: ``binding`` rows bound at each step."""
    f = run_dir / "steps.parquet"
    df = pl.read_parquet(f)
    df.with_columns(n_collision_rows=pl.lit(2, pl.Int32), collision_binding=pl.lit(binding, pl.Int32)).write_parquet(f)


def _csv_rows(path: Path) -> dict[tuple[str, str], dict[str, str]]:
    with path.open() as f:
        return {(r["claim"], r["experiment"]): r for r in csv.DictReader(f)}


MIN_D = "min inter-robot distance stays >= d_min"


def test_not_binding_is_neither_counted_nor_written_as_a_pass(paper_set, tmp_path):
    """consensus_none's collision rows never bound: its min-distance claim was not tested. The
    headline counts 10 tested claims of 11 (by hand: 11 rows, 1 not binding), summary.csv says
    'not binding' and has no pass column that could read true."""
    _no_collision_row_bound(paper_set["consensus_none"])
    _no_collision_row_bound(paper_set["consensus_global"], binding=1)  # bound: tested as usual
    res = build_report(tmp_path / "sweep", tmp_path / "out", png=False)
    assert res.all_passed and len(res.claims) == 11
    md = (tmp_path / "out" / "summary.md").read_text()
    assert ("**10/10 tested claims pass**; 1 not binding (the constraint never shaped u, so nothing was tested): "
            f"{MIN_D} (consensus_none).") in md
    assert "11/11" not in md and "claims pass**" not in md.replace("tested claims pass**", "")
    assert f"| {MIN_D} | consensus_none | " in md and "| not binding | not binding: d_min = 1.5" in md
    rows = _csv_rows(tmp_path / "out" / "summary.csv")
    assert "pass" not in next(iter(rows.values()))
    assert rows[(MIN_D, "consensus_none")]["verdict"] == "not binding"
    assert rows[(MIN_D, "consensus_global")]["verdict"] == "pass"
    assert sorted(r["verdict"] for r in rows.values()) == ["not binding"] + ["pass"] * 10
    # polars reads it back without a boolean to .all() over
    assert pl.read_csv(tmp_path / "out" / "summary.csv")["verdict"].to_list().count("pass") == 10


def _set_d_min(run_dir: Path, d_min: float) -> None:
    m = json.loads((run_dir / "manifest.json").read_text())
    m["config"]["filter"]["d_min"] = d_min
    (run_dir / "manifest.json").write_text(json.dumps(m))


def test_fail_stays_fail_in_headline_and_csv(paper_set, tmp_path):
    """A run whose d_min no pair keeps fails, binding or not; the headline names it."""
    _set_d_min(paper_set["consensus_none"], 50.0)
    _no_collision_row_bound(paper_set["consensus_none"])
    res = build_report(tmp_path / "sweep", tmp_path / "out", png=False)
    assert not res.all_passed and len(res.claims) == 11
    md = (tmp_path / "out" / "summary.md").read_text()
    assert f"**10/11 tested claims pass, 1 FAIL**: {MIN_D} (consensus_none)." in md
    assert "| **FAIL** | fails although never binding:" in md
    assert _csv_rows(tmp_path / "out" / "summary.csv")[(MIN_D, "consensus_none")]["verdict"] == "FAIL"


def test_rows_state_the_tolerance_and_a_pass_by_tolerance(paper_set, tmp_path):
    """Thresholds are printed as compared (eps − 1e-9, d_min − 1e-9); a min distance 1e-12 below
    d_min passes by the tolerance only, and the row says so (margin < tolerance, 'within tolerance')."""
    cg = paper_set["consensus_global"]
    d = float(pl.read_parquet(cg / "steps.parquet")["min_distance"].min())
    _set_d_min(cg, d + 1e-12)  # the run stays 1e-12 below d_min, within 1e-9
    build_report(tmp_path / "sweep", tmp_path / "out", png=False)
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "| ≥ eps − 1e-9 = 0.1 − 1e-9 |" in md and "| ≥ d_min − 1e-9 = 1.5 − 1e-9 |" in md  # consensus_none
    row = next(r for r in md.splitlines() if r.startswith(f"| {MIN_D} | consensus_global |"))
    assert "| PASS |" in row and "within tolerance: value − d_min = -1e-12" in row
    csv_row = _csv_rows(tmp_path / "out" / "summary.csv")[(MIN_D, "consensus_global")]
    assert csv_row["verdict"] == "pass" and float(csv_row["tolerance"]) == 1e-9
    assert float(csv_row["threshold"]) == d + 1e-12 - 1e-9
    margin = float(csv_row["margin"])
    assert margin == pytest.approx(1e-9 - 1e-12, rel=1e-3) and 0 <= margin < float(csv_row["tolerance"])
    assert csv_row["compared"].startswith("≥ d_min − 1e-9 = ")
    edges = _csv_rows(tmp_path / "out" / "summary.csv")[("coverage with h_local keeps every initial edge",
                                                         "coverage_local")]
    assert edges["margin"] == "" and float(edges["tolerance"]) == 1e-6  # holds: no margin; d <= R + 1e-6
