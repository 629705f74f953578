"""The one result type of ``build_report`` (paper and study reports alike)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal


@dataclass
class StudyTables:
    """What a study report computed (:mod:`conncbf.report.study`): the swept keys it groups by, the
    groups of runs, and the rows of summary.csv, pairs.csv and rates.csv."""

    group_keys: list[str] = field(default_factory=list)
    groups: dict[tuple[str, ...], list[Any]] = field(default_factory=dict)  # -> StudyRun
    table: list[dict[str, Any]] = field(default_factory=list)
    pairs: list[dict[str, Any]] = field(default_factory=list)
    rates: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class Report:
    """A report written into ``out``.

    ``kind`` is ``"paper"`` (the paper's figures and claims: ``claims``, ``runs_used``,
    ``skipped_figures``, ``l2only``) or ``"study"`` (``study``: grouped statistics). ``all_passed``
    is the exit status of ``conncbf report``: for a paper report, at least one claim was tested and
    none failed (:func:`conncbf.paper.claims.tally`); a study checks no claim of the paper, so it is
    True. ``companion`` is the study report of the other runs of a mixed set (in ``out/study``).
    """

    kind: Literal["paper", "study"]
    out: Path
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    pdf: Path | None = None
    all_passed: bool = False
    claims: list[dict[str, Any]] = field(default_factory=list)
    runs_used: dict[str, str] = field(default_factory=dict)  # experiment -> run dir
    skipped_figures: list[str] = field(default_factory=list)
    l2only: list[dict[str, Any]] = field(default_factory=list)  # conncbf.report.paper.variants rows
    study: StudyTables | None = None
    companion: Report | None = None


__all__ = ["Report", "StudyTables"]
