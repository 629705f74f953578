"""The paper's claims on stored runs, and ``summary.md`` / ``summary.csv`` (one row per claim).

The claims are :data:`conncbf.paper.claims.CLAIMS`, evaluated on each stored run's
:func:`conncbf.pipeline.metrics.step_metrics` (full, unthinned series) -- the same table and the same
metrics as ``conncbf regress``. The min-distance claim covers every completed run with d_min > 0.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from conncbf.paper.claims import CLAIMS, Claim, evaluate
from conncbf.report.series import MAX_POINTS
from conncbf.report.specs import AXIS_POINT_BUDGET

if TYPE_CHECKING:
    from collections.abc import Iterable

    from conncbf.report.build import ReportResult
    from conncbf.report.loading import Runs, RunSet

SUMMARY_COLUMNS = ("claim", "experiment", "value", "threshold", "pass")


def claims_from_runs(
    runs: Runs | RunSet, notes: list[str] | None = None, claims: Iterable[Claim] = CLAIMS
) -> list[dict[str, Any]]:
    """One dict per paper claim: claim, experiment, value, threshold, pass (+ run_id, detail).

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


def _fmt_val(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


def write_summary(out: Path, res: ReportResult, rs: RunSet) -> list[Path]:
    """``summary.csv`` (the claims, full precision) and ``summary.md`` (claims, runs used, notes)."""
    import polars as pl

    rows = [{k: c[k] for k in SUMMARY_COLUMNS} for c in res.claims]
    df = pl.DataFrame(rows, schema={"claim": pl.String, "experiment": pl.String, "value": pl.Float64,
                                    "threshold": pl.Float64, "pass": pl.Boolean})
    df.write_csv(out / "summary.csv", float_precision=None)
    md = ["# conncbf report: paper claims", ""]
    n_pass = sum(c["pass"] for c in res.claims)
    n_nb = sum(c.get("verdict") == "not binding" for c in res.claims)
    md.append(f"**{n_pass}/{len(res.claims)} claims pass** "
              f"({'all passed' if res.all_passed else 'NOT all passed'}"
              + (f"; {n_nb} of them not binding: the constraint never shaped u" if n_nb else "") + ").")
    md += ["", "| claim | experiment | value | threshold | verdict | detail |", "|---|---|---|---|---|---|"]
    md += claim_lines(res.claims)
    from conncbf.report.variants import markdown

    md += markdown(res.l2only)
    md += ["", "## Runs used", ""]
    md += [f"- `{e}`: {r.run_id} (`{r.path}`)" for e, r in sorted(rs.by_experiment.items())] or ["- none"]
    md += ["", "## Notes", ""]
    for n in res.notes:
        first, *rest = n.splitlines() or [""]
        md.append(f"- {first}")
        if rest:
            md += ["", "```", *rest, "```", ""]
    if not res.notes:
        md.append("- none")
    md += ["", "Data alignment: series from two runs in one CSV share t when identical, else are linearly "
           "interpolated on a uniform grid with the finest dt (nan outside a run's span); series are "
           f"thinned by evenly spaced indices to <= {MAX_POINTS} rows (distance CSV: "
           f"{AXIS_POINT_BUDGET} coordinates per axis in total). Claims use the full series.", ""]
    (out / "summary.md").write_text("\n".join(md))
    return [out / "summary.csv", out / "summary.md"]


def claim_lines(claims: list[dict]) -> list[str]:
    """One summary.md table row per claim; the verdict column reads PASS, **FAIL** or
    ``not binding`` (a constraint that never shaped u is not reported as a pass)."""
    out = []
    for c in claims:
        verdict = c.get("verdict") or ("PASS" if c["pass"] else "FAIL")
        shown = "**FAIL**" if verdict == "FAIL" else verdict
        out.append(f"| {c['claim']} | {c['experiment']} | {_fmt_val(c['value'])} | {_fmt_val(c['threshold'])} "
                   f"| {shown} | {c.get('detail', '')} |")
    return out
