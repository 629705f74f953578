"""``build_report``: stored runs -> data/*.csv, fig_*.tex, figures.tex, PNGs, summary (and a PDF).

A short composition of the report's parts: :mod:`.loading` (runs), :mod:`.tables` (the figure
specs of :mod:`.specs` filled from the runs), :mod:`.pgfplots` and :mod:`.latex` (TeX),
:mod:`.mpl` (PNG previews), :mod:`.summary` (the paper's claims). Polars and matplotlib are
imported only when a report is built.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from conncbf.report.series import MAX_POINTS


@dataclass
class ReportResult:
    out: Path
    files: list[Path] = field(default_factory=list)
    claims: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    pdf: Path | None = None
    runs_used: dict[str, str] = field(default_factory=dict)  # experiment -> run dir
    skipped_figures: list[str] = field(default_factory=list)
    all_passed: bool = False  # at least one claim was tested and none failed (conncbf.paper.claims.tally)
    l2only: list[dict[str, Any]] = field(default_factory=list)  # conncbf.report.variants rows


def build_report(
    runs: Path | str | Iterable[Path | str], out: Path, *, pdf: bool = False, png: bool = True,
    max_points: int = MAX_POINTS,
) -> ReportResult:
    """Write data/*.csv, fig_*.tex, figures.tex, fig_*.png, summary.md/.csv (and figures.pdf) to ``out``."""
    from conncbf.paper import EXPERIMENTS
    from conncbf.paper.claims import tally
    from conncbf.report import latex, pgfplots, summary, tables
    from conncbf.report.loading import load_runs
    from conncbf.report.specs import CONSENSUS_SNAPSHOTS, SNAPSHOT_CAPTION, SNAPSHOTS
    from conncbf.report.study import route_study  # study hook (issue 10): any non-paper run set

    study, runs = route_study(runs, out, pdf=pdf, png=png)  # runs: the unmodified paper runs
    if runs is None:
        return study  # type: ignore[return-value]
    out = Path(out)
    (out / "data").mkdir(parents=True, exist_ok=True)
    rs = load_runs(runs)
    res = ReportResult(out=out, notes=list(rs.notes))
    res.runs_used = {e: str(r.path) for e, r in sorted(rs.by_experiment.items())}
    unknown = sorted(set(rs.by_experiment) - set(EXPERIMENTS))
    if unknown:
        res.notes.append(f"completed runs outside the paper set (not plotted): {', '.join(unknown)}")

    fig = tables.resolve(rs, max_points=max_points)
    res.notes += fig.notes
    res.skipped_figures = [p for ps in fig.missing.values() for p in ps]
    for name, table in fig.tables.items():
        res.files.append(tables.write_csv(out / "data" / name, table))
    for spec, panels in fig.figures:
        for p in panels:
            res.files.append(_write(out / f"fig_{p.spec.name}.tex", pgfplots.panel_tex(p)))
            note = pgfplots.outside_note(p)
            if note is not None:
                res.notes.append(note)
        res.files.append(_write(out / f"fig_{spec.name}.tex", pgfplots.figure_tex(panels)))
    ex = rs.by_experiment
    snap_tex: list[tuple[str, str]] = []
    for k, (e, t, sub) in enumerate(CONSENSUS_SNAPSHOTS):
        if e in ex and (ex[e].path / "robots.parquet").exists():
            name = f"fig_snapshot_{'abc'[k]}.tex"
            res.files.append(_write(out / name, pgfplots.snapshot_tex(tables.snapshot(ex[e], t, sub))))
            snap_tex.append((name, sub))
    if len(snap_tex) < len(CONSENSUS_SNAPSHOTS):
        res.notes.append("snapshot figure not in figures.tex: needs robots.parquet of consensus_global and "
                         "consensus_none")
        snap_tex = []
    res.files.append(_write(out / "figures.tex", latex.figures_tex(fig.figures, fig.missing, snap_tex,
                                                                   SNAPSHOT_CAPTION)))

    if png:
        from conncbf.report import mpl

        for spec, panels in fig.figures:
            res.files.append(mpl.figure_png(out / f"fig_{spec.name}.png", panels, spec.title_png))
        snaps = [tables.snapshot(ex[e], t, cap) for e, t, cap in SNAPSHOTS
                 if e in ex and (ex[e].path / "robots.parquet").exists()]
        if snaps:
            res.files.append(mpl.snapshots_png(out / "fig_snapshots.png", snaps))

    from conncbf.report import variants

    res.l2only, vnotes = variants.comparison(rs)
    res.notes += vnotes
    res.claims = summary.claims_from_runs(rs, res.notes)
    res.all_passed = tally(res.claims).all_passed
    res.files += summary.write_summary(out, res, rs)
    if pdf:
        res.pdf, msg = latex.compile_latex(out / "figures.tex")
        res.notes.append(msg)
        if res.pdf is not None:
            res.files.append(res.pdf)
            summary.write_summary(out, res, rs)  # record the compile outcome in summary.md too
    return res


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path
