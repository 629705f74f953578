"""The study report: runs -> groups -> summary.md / summary.csv / pairs.csv / rates.csv / runs.csv,
the figures of :mod:`.figures` and figures.tex (the one preamble of :mod:`conncbf.report.latex`).
Routing and the report folder are :func:`conncbf.report.build.build_report`'s."""

from __future__ import annotations

from conncbf.report import files
from conncbf.report.latex import compile_latex, document
from conncbf.report.loading import RunData, Runs
from conncbf.report.result import Report, StudyTables
from conncbf.report.study import figures, runs, summary, tables


def write_study(source: Runs | list[RunData], res: Report, *, pdf: bool, png: bool) -> Report:
    """Write the study report of ``source`` into ``res.out``; fills ``res`` and returns it."""
    out = res.out
    rs = runs.load_study(source, res.notes)
    if not rs:
        res.notes.append("no completed run: nothing to report")
    keys = [k for k in (rs[0].keys if rs else {}) if k != "seed"]
    groups = tables.group_runs(rs, keys)
    res.study = st = StudyTables(keys, groups, tables.group_table(groups, keys), tables.paired_table(groups, keys),
                                 tables.rate_table(groups, keys))
    res.all_passed = True  # a study checks no claim of the paper: the report itself is the product
    per_run = [{"run": str(r.path), **r.keys, "seed": r.seed, **{m: r.scalars.get(m) for m, *_ in runs.METRICS},
                **{f"verdict_{k}": v for k, v in r.verdict.items()}} for r in rs]
    res.files += [files.write_rows(out / "summary.csv", st.table), files.write_rows(out / "pairs.csv", st.pairs),
                  files.write_rows(out / "rates.csv", st.rates), files.write_rows(out / "runs.csv", per_run)]
    envs = figures.write_figures(res, png) if rs else []
    res.files.append(files.write_text(out / "figures.tex", document(envs, "No completed run.")))
    if pdf:
        res.pdf, msg = compile_latex(out / "figures.tex")
        res.notes.append(msg)
        if res.pdf is not None:
            res.files.append(res.pdf)
    res.files.append(files.write_text(out / "summary.md", summary.summary_md(res, len(rs))))
    return res


__all__ = ["write_study"]
