"""The paper report: loaded runs -> data/*.csv, fig_*.tex, figures.tex, PNGs, summary (and a PDF).

A short composition: :mod:`.tables` (the figure specs of :mod:`.specs` filled from the runs),
:mod:`.figures` (pgfplots and PNG), :mod:`conncbf.report.latex` (figures.tex, the PDF),
:mod:`.variants` and :mod:`.summary` (the paper's claims). Routing and the report folder are
:func:`conncbf.report.build.build_report`'s.
"""

from __future__ import annotations

from conncbf.report import files
from conncbf.report.latex import Input, compile_latex, document, figure_env, tex_escape
from conncbf.report.loading import RunSet
from conncbf.report.result import Report
from conncbf.report.series import MAX_POINTS


def write_paper(rs: RunSet, res: Report, *, pdf: bool, png: bool, max_points: int = MAX_POINTS) -> Report:
    """Write the paper report of ``rs`` into ``res.out``; fills ``res`` and returns it."""
    from conncbf.paper import EXPERIMENTS
    from conncbf.paper.claims import tally
    from conncbf.report.paper import figures, summary, tables, variants
    from conncbf.report.paper.specs import CONSENSUS_SNAPSHOTS, SNAPSHOT_CAPTION, SNAPSHOTS

    out = res.out
    res.notes += rs.notes
    res.runs_used = {e: str(r.path) for e, r in sorted(rs.by_experiment.items())}
    unknown = sorted(set(rs.by_experiment) - set(EXPERIMENTS))
    if unknown:
        res.notes.append(f"completed runs outside the paper set (not plotted): {', '.join(unknown)}")

    fig = tables.resolve(rs, max_points=max_points)
    res.notes += fig.notes
    res.skipped_figures = [p for ps in fig.missing.values() for p in ps]
    for name, table in fig.tables.items():
        res.files.append(files.write_columns(out / "data" / name, table.header, table.columns))
    envs: list[list[str]] = []
    ex = rs.by_experiment
    snap_inputs: list[Input] = []
    for k, (e, t, sub) in enumerate(CONSENSUS_SNAPSHOTS):
        if e in ex and (ex[e].path / "robots.parquet").exists():
            name = f"fig_snapshot_{'abc'[k]}.tex"
            res.files.append(files.write_text(out / name, figures.snapshot_tex(tables.snapshot(ex[e], t, sub))))
            snap_inputs.append(Input(name, sub, f"fig:consensus_{k + 1}"))
    if len(snap_inputs) < len(CONSENSUS_SNAPSHOTS):
        res.notes.append("snapshot figure not in figures.tex: needs robots.parquet of consensus_global and "
                         "consensus_none")
    else:
        envs.append(figure_env(snap_inputs, SNAPSHOT_CAPTION, "fig:consensus_snapshots", "0.32"))
    for spec, panels in fig.figures:
        for p in panels:
            res.files.append(files.write_text(out / f"fig_{p.spec.name}.tex", figures.panel_tex(p)))
            note = figures.outside_note(p)
            if note is not None:
                res.notes.append(note)
        res.files.append(files.write_text(out / f"fig_{spec.name}.tex", figures.figure_tex(panels)))
        caption = spec.caption
        if fig.missing.get(spec.name):
            caption += r" \textit{Not shown (no completed run): " + tex_escape(", ".join(fig.missing[spec.name])) + ".}"
        envs.append(figure_env([Input(f"fig_{p.spec.name}.tex", p.spec.subcaption, p.spec.label) for p in panels],
                               caption, spec.label))
    res.files.append(files.write_text(out / "figures.tex",
                                      document(envs, "No paper experiment found among the completed runs.")))

    if png:
        for spec, panels in fig.figures:
            res.files.append(files.save_figure(figures.figure(panels, spec.title_png), out / f"fig_{spec.name}.png"))
        snaps = [tables.snapshot(ex[e], t, cap) for e, t, cap in SNAPSHOTS
                 if e in ex and (ex[e].path / "robots.parquet").exists()]
        if snaps:
            res.files.append(files.save_figure(figures.snapshots(snaps), out / "fig_snapshots.png"))

    res.l2only, vnotes = variants.comparison(rs)
    res.notes += vnotes
    res.claims = summary.claims_from_runs(rs, res.notes)
    res.all_passed = tally(res.claims).all_passed
    res.files += summary.write_summary(out, res, rs)
    if pdf:
        res.pdf, msg = compile_latex(out / "figures.tex")
        res.notes.append(msg)
        if res.pdf is not None:
            res.files.append(res.pdf)
            summary.write_summary(out, res, rs)  # record the compile outcome in summary.md too
    return res


__all__ = ["write_paper"]
