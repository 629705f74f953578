"""The paper's claims on stored runs, and ``summary.md`` / ``summary.csv`` (one row per claim, with
its verdict ``pass`` / ``FAIL`` / ``not binding``; columns: :func:`write_summary`).

The claims are :data:`conncbf.paper.claims.CLAIMS`, evaluated on each stored run's
:func:`conncbf.pipeline.metrics.metrics` (full, unthinned series) -- the same table and the same
metrics as ``conncbf regress``. The min-distance claim covers every completed run with d_min > 0.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from conncbf.paper.claims import CLAIMS, Claim, evaluate, headline
from conncbf.report import files, summary
from conncbf.report.paper.specs import AXIS_POINT_BUDGET
from conncbf.report.paper.variants import markdown
from conncbf.report.series import MAX_POINTS

if TYPE_CHECKING:
    from collections.abc import Iterable

    from conncbf.report.loading import Runs, RunSet
    from conncbf.report.result import Report

#: summary.csv's columns, in order (meaning: :func:`write_summary`)
SUMMARY_COLUMNS = ("claim", "experiment", "value", "threshold", "tolerance", "margin", "verdict", "compared")
#: the ``verdict`` column's words for :mod:`conncbf.paper.claims` verdicts
CSV_VERDICT = {"PASS": "pass", "FAIL": "FAIL", "not binding": "not binding"}


def claims_from_runs(
    runs: Runs | RunSet, notes: list[str] | None = None, claims: Iterable[Claim] = CLAIMS
) -> list[dict[str, Any]]:
    """One verdict dict per paper claim (:func:`conncbf.paper.claims.evaluate`: claim, experiment,
    value, threshold, tolerance, margin, compared, verdict, pass, run_id, detail).

    Claims whose experiment is missing are not listed; a line saying so goes to ``notes``."""
    from conncbf.report.loading import load_runs

    rs = load_runs(runs)
    count: dict[str, int] = {}
    for r in rs.completed:
        count[r.experiment] = count.get(r.experiment, 0) + 1

    def label(r: Any) -> str:  # a run of an experiment that has several is named by its id
        return r.experiment if count.get(r.experiment, 0) <= 1 else f"{r.experiment} [{r.run_id}]"

    chosen = {id(r): r.run_metrics(label(r)) for r in rs.by_experiment.values()}
    everyone = [chosen.get(id(r)) or r.run_metrics(label(r)) for r in rs.completed]
    one_each = [chosen[id(r)] for r in rs.by_experiment.values()]
    return evaluate(one_each, notes, claims, all_runs=everyone)


def write_summary(out: Path, res: Report, rs: RunSet) -> list[Path]:
    """``summary.csv`` (the claims, full precision) and ``summary.md`` (the headline of
    :func:`conncbf.paper.claims.headline`, the claims, runs used, notes).

    summary.csv has one row per claim and the columns :data:`SUMMARY_COLUMNS`:

    * ``claim``, ``experiment``, ``value`` -- the claim, where it was checked, the value measured;
    * ``threshold`` -- the number the value is compared with, tolerance included (``0.1 - 1e-9``
      for "lambda2 >= eps" at eps = 0.1); ``tolerance`` -- the tolerance in it (1e-9);
    * ``margin`` -- value - threshold (>= 0 passes; threshold - value for a strict "<" claim, > 0
      passes; empty for an exists/holds claim). A pass that only the tolerance decides has
      0 <= margin < tolerance (summary.md's detail says "within tolerance");
    * ``verdict`` -- ``pass``, ``FAIL`` or ``not binding`` (the constraint never shaped u: not tested);
    * ``compared`` -- the test in words, e.g. ``≥ d_min − 1e-9 = 1.5 − 1e-9``.

    There is deliberately no boolean ``pass`` column: a not-binding claim has neither passed nor
    failed, which a boolean cannot say (true would count it as a pass; a null would be skipped by
    ``.all()``). Test ``verdict == "pass"`` for a pass, ``verdict != "FAIL"`` for "nothing failed".
    """
    rows = [{**{k: c[k] for k in SUMMARY_COLUMNS}, "verdict": CSV_VERDICT[c["verdict"]],
             "margin": c["margin"] if math.isfinite(c["margin"]) else None} for c in res.claims]
    written = [files.write_rows(out / "summary.csv", rows, SUMMARY_COLUMNS)]
    md = ["# conncbf report: paper claims", "", headline(res.claims, bold=True), ""]
    md += summary.table(["claim", "experiment", "value", "threshold (compared with)", "margin", "verdict", "detail"],
                        claim_rows(res.claims))
    md += markdown(res.l2only)
    md += ["", "## Runs used", ""]
    md += [f"- `{e}`: {r.run_id} (`{r.path}`)" for e, r in sorted(rs.by_experiment.items())] or ["- none"]
    md += summary.notes(res.notes)
    md += ["", "Data alignment: series from two runs in one CSV share t when identical, else are linearly "
           "interpolated on a uniform grid with the finest dt (nan outside a run's span); figure CSVs are "
           f"decimated to <= {MAX_POINTS} rows (half evenly spaced, the rest every column's min and max per "
           f"bucket: extrema, first and last row kept; distance CSV: {AXIS_POINT_BUDGET} coordinates per axis "
           "in total). Claims use the full series.", ""]
    written.append(files.write_text(out / "summary.md", "\n".join(md)))
    return written


def claim_rows(claims: list[dict]) -> list[list[str]]:
    """One summary.md table row per claim; the threshold column is the test with its tolerance
    (``compared``, e.g. "≥ eps − 1e-9 = 0.1 − 1e-9"), the verdict column reads PASS, **FAIL** or
    ``not binding`` (a constraint that never shaped u is not reported as a pass)."""
    out = []
    for c in claims:
        verdict = c["verdict"]
        shown = "**FAIL**" if verdict == "FAIL" else verdict
        margin = "" if not math.isfinite(c["margin"]) else summary.num(c["margin"])
        out.append([c["claim"], c["experiment"], summary.num(c["value"]), c["compared"], margin, shown,
                    c.get("detail", "")])
    return out
