"""``build_report``: the one entry point of every report (``conncbf report``, ``reproduce``, ``study``).

It owns what every report shares: the report folder (refused when it holds runs; the previous
report's own files removed, :mod:`conncbf.report.files`), reading the runs once (checksums verified,
:func:`conncbf.report.loading.read_runs`), the routing -- decided here and only here
(:func:`route`) -- and the record of what was written. The two writers are
:func:`conncbf.report.paper.build.write_paper` and :func:`conncbf.report.study.build.write_study`.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from conncbf.report import files
from conncbf.report.result import Report
from conncbf.report.series import MAX_POINTS

if TYPE_CHECKING:  # Polars is imported when a report is built, not with this module
    from conncbf.report.loading import RunData, RunSet

#: where the study report of a mixed set goes, inside the paper report's folder
COMPANION = "study"


def route(runs: list[RunData], kind: Literal["paper", "study"] | None = None
          ) -> tuple[list[RunData] | None, list[RunData] | None, list[str]]:
    """``(paper runs, study runs, notes)``: which runs get the paper's figures and which the study.

    * ``kind="study"``: every run is a study;
    * only unmodified paper experiments (or none at all): the paper report;
    * no unmodified paper experiment: the study report;
    * a mix: the paper report of the unmodified paper runs and the study report of the others
      (modified paper experiments flagged in the notes), so a changed experiment is never drawn as
      the paper's figure.
    """
    from conncbf.paper import EXPERIMENTS
    from conncbf.report.study.runs import is_paper_set, paper_differences

    if kind == "study":
        return None, runs, []
    only_paper, notes = is_paper_set(runs)
    if only_paper or kind == "paper":
        return runs, None, notes
    changed = set(paper_differences(runs))
    paper = [r for r in runs if str(r.path) not in changed and r.experiment in EXPERIMENTS]
    if not paper:
        return None, runs, notes
    return paper, [r for r in runs if r not in paper], notes


def build_report(
    runs: Path | str | Iterable[Path | str] | RunSet, out: Path, *, pdf: bool = False, png: bool = True,
    max_points: int = MAX_POINTS, kind: Literal["paper", "study"] | None = None,
) -> Report:
    """Write the report of ``runs`` into ``out`` (the paper's, a study, or both: :func:`route`)."""
    from conncbf.report.loading import RunSet, group, read_runs
    from conncbf.report.paper.build import write_paper
    from conncbf.report.study.build import write_study

    out = Path(out)
    files.check_output_dir(out)
    cleared = files.clear_previous(out)
    out.mkdir(parents=True, exist_ok=True)
    before = files.present(out)  # the user's files: never recorded, so never removed
    res: Report | None = None
    try:
        if isinstance(runs, RunSet):
            paper, study, notes, more = runs.completed, None, [], []
        else:
            completed, notes = read_runs(runs)
            paper, study, more = route(completed, kind)
            notes += more
        if paper is None:
            res = write_study(study or [], Report("study", out, notes=cleared + notes), pdf=pdf, png=png)
        else:
            rs = runs if isinstance(runs, RunSet) else group(paper)
            res = write_paper(rs, Report("paper", out, notes=cleared + notes), pdf=pdf, png=png,
                              max_points=max_points)
            if study:
                res.companion = write_study(study, Report("study", out / COMPANION, notes=list(more)), pdf=pdf,
                                            png=png)
                res.files += res.companion.files
    finally:  # also when a writer failed half-way: what it wrote is the next report's to remove
        files.record(out, [*(res.files if res else []), *(files.present(out) - before)])
    return res


__all__ = ["COMPANION", "build_report", "route"]
