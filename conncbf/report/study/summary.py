"""A study's ``summary.md``: per-group seed statistics, safety verdicts with Wilson intervals, paired
controller comparisons, notes; cells built by :mod:`conncbf.report.summary`.

Small samples are flagged where they are shown: a cell from fewer than
:data:`conncbf.report.study.figures.SMALL_N` values carries ``⚠`` and the section starts with what
that n allows (a bootstrap interval from n values has at most C(2n-1, n) distinct resampled means,
3 at n = 2; the two-sided exact Wilcoxon signed-rank p of n pairs is never below 2/2^n: 0.5 at
n = 2, 0.25 at n = 3).
"""

from __future__ import annotations

from typing import Any

from conncbf.report import summary
from conncbf.report.result import Report, StudyTables
from conncbf.report.study.figures import SMALL_N
from conncbf.report.study.runs import ESTIMATOR_METRICS, UNICYCLE_METRICS
from conncbf.report.study.tables import ARMS, UNITS

WARN = "⚠"


def _g(v: Any) -> str:
    return summary.num(v, 4, "–")


def _flag(n: int) -> str:
    return f" {WARN}" if 1 < n < SMALL_N else ""


def _cell(r: dict[str, Any] | None) -> str:
    if r is None:
        return "–"
    return f"{_g(r['mean'])} [{_g(r['ci_low'])}, {_g(r['ci_high'])}] ({r['n']}{_flag(r['n'])})"


def _rate(r: dict[str, Any]) -> str:
    return f"{r['k']}/{r['n']} [{r['low']:.2f}, {r['high']:.2f}]"


def small_n_warning(st: StudyTables) -> list[str]:
    """The warning line when any group or pair has 2..SMALL_N-1 values (empty otherwise)."""
    ns = sorted({int(r["n"]) for r in [*st.table, *st.pairs] if 1 < int(r["n"]) < SMALL_N})
    if not ns:
        return []
    p_min = ", ".join(f"{2 / 2 ** n:.3g} at n = {n}" for n in ns)
    return [f"**{WARN} Small samples (n = {', '.join(map(str, ns))} < {SMALL_N}): the confidence intervals and "
            "p-values of the cells marked " + WARN + " are not meaningful.** A bootstrap of 2-4 values has only a "
            f"handful of distinct resampled means, and the smallest possible two-sided Wilcoxon p is {p_min} "
            "(never significant). Figures show each run instead of a band. Run more seeds (e.g. seed=range(1,11)).",
            ""]


MD_METRICS = ("final_H", "min_lambda2", "min_distance_margin", "time_below_eps", "deadlock_time", "ms_per_step",
              "through_fraction", "time_all_through", "min_clearance")


def summary_md(res: Report, n_runs: int) -> str:
    """The study's summary.md: per-group statistics, safety verdicts, paired comparisons, notes."""
    st = res.study
    assert st is not None
    keys = st.group_keys
    methods = sorted({r["ci_method"] for r in st.table if r["n"] > 1})
    L = [f"# Study report ({n_runs} completed runs, {len(st.groups)} groups)", "",
         f"Grouped by: {', '.join(keys) or '(one group)'}; seeds pooled within a group.",
         f"Cells: mean [95 % CI] (n). CI: bootstrap of the mean, scipy.stats.bootstrap, "
         f"method {'/'.join(methods) or 'BCa'} (percentile where BCa is undefined), 9999 resamples, seed 0.", ""]
    L += small_n_warning(st)
    idx = {(tuple(r[k] for k in keys), r["metric"]): r for r in st.table}
    unicycle = any(((r.manifest.get("config") or {}).get("robots") or {}).get("dynamics") == "unicycle"
                   for g in st.groups.values() for r in g)
    estimated = any(((r.manifest.get("config") or {}).get("estimator") or {}).get("kind", "exact") != "exact"
                    for g in st.groups.values() for r in g)
    wanted = (*MD_METRICS, *(UNICYCLE_METRICS if unicycle else ()), *(ESTIMATOR_METRICS if estimated else ()))
    shown = [m for m in wanted if any(r["metric"] == m for r in st.table)]
    L += summary.table([*keys, *[f"{m} [{UNITS[m]}]" for m in shown]],
                       ([*gk, *(_cell(idx.get((gk, m))) for m in shown)] for gk in st.groups))
    L += ["", "## Safety verdict per group", "",
          "h held: never disconnected and at no step λ2(t_k) < min(λ2(t_k−1), ε) − 1e-9 — inside C = {λ2 ≥ ε} it "
          "stayed there, from a start below ε it rose towards C without falling back (it need not reach ε within T); "
          "d_min held: min distance ≥ d_min − 1e-9; with obstacles also every body's clearance ≥ −1e-9 m; with "
          "unicycles also no actuator limit exceeded by more than 1e-6 of it (a violation is any of these "
          "failing); outside C at start: λ2(0) < ε − 1e-9. With a passage: "
          "all_through — every robot's body past the wall by T; deadlock — some time with the team stuck "
          "(‖u‖ < 1e-3 m/s while ‖u_des‖ > 0.1 m/s). With a decentralized estimator: silent — some step with "
          "the true λ2 < ε while every robot's barrier λ̂2,i − margin said ≥ ε.",
          "Rates k/n with 95 % Wilson intervals (scipy.stats.binomtest(...).proportion_ci(method='wilson')).", ""]
    rnames = ["verdict_ok", "violation", "starts_outside_C", "relaxed", "disconnected", "solver_failure"]
    rnames += [e for e in ("all_through", "deadlock", "silent") if any(r["event"] == e for r in st.rates)]
    ridx = {(tuple(r[k] for k in keys), r["event"]): r for r in st.rates}
    L += summary.table([*keys, *rnames], ([*gk, *(_rate(ridx[(gk, n)]) if (gk, n) in ridx else "–" for n in rnames)]
                                          for gk in st.groups))
    if st.pairs:
        arm = next(k for k in ARMS if k in keys)
        others = [k for k in keys if k != arm]
        L += ["", f"## Paired by seed (A − B, the options of {arm})", "",
              "Δ = mean of A − B over seeds run by both, [95 % bootstrap CI]; win = share of seeds where A is "
              "better (lower, except λ2 and distances: higher; ties half); p = two-sided Wilcoxon signed-rank "
              "(scipy.stats.wilcoxon).", ""]
        L += summary.table([*others, "A", "B", "metric", "n", "Δ [95 % CI]", "win A", "p"],
                           ([*(r[k] for k in others), r["A"], r["B"], f"{r['metric']} [{r['unit']}]",
                             f"{r['n']}{_flag(r['n'])}", f"{_g(r['mean_diff'])} [{_g(r['diff_low'])}, {_g(r['diff_high'])}]",
                             _g(r["win_rate"]), _g(r["wilcoxon_p"])] for r in st.pairs))
    L += ["", "Files: summary.csv (every metric, every group), pairs.csv, rates.csv, runs.csv (per-run scalars "
          "and verdict), data/*.csv + fig_study_*.tex (PGF), fig_study_*.png, figures.tex."]
    L += summary.notes(res.notes)
    return "\n".join(L) + "\n"


__all__ = ["WARN", "small_n_warning", "summary_md"]
