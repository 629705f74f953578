"""The figures a new user reads: titles, axis labels with units, reference lines (paper and study)."""

from __future__ import annotations

import numpy as np

from conncbf.report.loading import load_runs
from conncbf.report.paper import figures, tables
from conncbf.report.paper.specs import FIGURES
from tests.report.fabricated import make_paper_set


def _texts(fig):
    return [(ax.get_title(), ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes if ax.get_visible()]


def test_each_paper_png_has_its_figure_title_and_labelled_axes(tmp_path):
    rs = load_runs(make_paper_set(tmp_path / "sweep", dt=0.05).values())
    fig = tables.resolve(rs)
    assert len(fig.figures) == len(FIGURES)
    for spec, panels in fig.figures:
        f = figures.figure(panels, spec.title_png)
        assert f._suptitle.get_text() == spec.title_png  # the figure's title, not its last panel's
        assert len({t for t, _, _ in _texts(f)}) == len(panels)  # every panel keeps its own title
        for title, x, y in _texts(f):
            assert x == "t [s]" and y, (spec.name, title)
        for ax, p in zip(f.axes, panels, strict=True):
            if p.spec.ref is not None:  # ε on λ2, d_min on distances: a red line at the runs' value
                red = [ln for ln in ax.get_lines() if ln.get_color() == "red"]
                assert len(red) == 1 and np.allclose(red[0].get_ydata(), p.ref[0])
    by = {p.spec.name: p for _, ps in fig.figures for p in ps}
    assert by["consensus_distance"].spec.ref == "d_min" and by["consensus_distance"].ref[0] == 1.5
    assert all(by[n].spec.ref == "eps" for n in by if "lambda_2" in n)
    assert "[m²]" in by["coverage_HC"].spec.ylabel_mpl and "squared" in by["coverage_HC"].spec.ylabel_tex


def test_snapshot_png_axes_have_units(tmp_path):
    snap = tables.Snapshot("consensus, t = 0 s", 0.0, 4.0, np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]),
                           [np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]]), np.array([[0.0, 2.0]])], [(0, 1)], None)
    f = figures.snapshots([snap, snap])
    assert [(x, y) for _, x, y in _texts(f)] == [("x [m]", "y [m]")] * 2
    tex = figures.snapshot_tex(snap)
    assert r"xlabel = {$x$ [\si{\m}]}" in tex and r"ylabel = {$y$ [\si{\m}]}" in tex
