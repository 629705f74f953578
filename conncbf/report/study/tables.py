"""A study's numbers: runs grouped by every swept key except ``seed``; per group and metric the
seed statistics (:func:`conncbf.report.stats.describe`), paired controller comparisons matched by
seed (:func:`conncbf.report.stats.paired`) and event rates with Wilson intervals
(:func:`conncbf.report.stats.wilson`)."""

from __future__ import annotations

from typing import Any

from conncbf.report import stats
from conncbf.report.study.runs import METRICS, StudyRun
from conncbf.report.style import CONTROLLER_COLORS

UNITS = {m: u for m, u, _, _ in METRICS}
LOWER_BETTER = {m: lb for m, _, lb, _ in METRICS}
#: metrics of the paired controller comparison
PAIRED = ("final_H", "min_lambda2", "time_below_eps", "deadlock_time", "ms_per_step", "through_fraction",
          "time_all_through", "silent_violations")


def group_runs(runs: list[StudyRun], keys: list[str]) -> dict[tuple[str, ...], list[StudyRun]]:
    g: dict[tuple[str, ...], list[StudyRun]] = {}
    for r in runs:
        g.setdefault(tuple(r.keys[k] for k in keys), []).append(r)
    return dict(sorted(g.items(), key=lambda kv: _natural(kv[0])))


def _natural(vals: tuple[str, ...]) -> tuple:
    """Sort key: numbers as numbers (N = 4 < 8 < 16), text as text."""
    out = []
    for v in vals:
        try:
            out.append((0, float(v), ""))
        except ValueError:
            out.append((1, 0.0, v))
    return tuple(out)


def group_table(groups: dict[tuple[str, ...], list[StudyRun]], keys: list[str]) -> list[dict[str, Any]]:
    rows = []
    for gk, rs in groups.items():
        for m, unit, _, _ in METRICS:
            vals = [r.scalars.get(m) for r in rs]
            if all(v is None for v in vals):
                continue
            rows.append({**dict(zip(keys, gk)), "metric": m, "unit": unit, **stats.describe(vals)})
    return rows


#: the swept key whose options are paired, the first of these a study sweeps: the filters, the
#: robots' estimators (exact first: the difference to the eigen-solve), the QP modes, the robots
ARMS = ("controller", "estimator.kind", "filter.mode", "robots")


def paired_table(groups: dict[tuple[str, ...], list[StudyRun]], keys: list[str]) -> list[dict[str, Any]]:
    """Groups that differ only in the arm key (:data:`ARMS`: ``controller`` when it is swept),
    matched by seed: A - B per metric of PAIRED."""
    arm = next((k for k in ARMS if k in keys), None)
    if arm is None:
        return []
    ci = keys.index(arm)
    others = [k for k in keys if k != arm]
    by_rest: dict[tuple[str, ...], dict[str, list[StudyRun]]] = {}
    for gk, rs in groups.items():
        rest = gk[:ci] + gk[ci + 1:]
        by_rest.setdefault(rest, {})[gk[ci]] = rs
    order = [c for c in (*CONTROLLER_COLORS, "exact", "centralized", "default") if any(c in v for v in by_rest.values())]
    rows = []
    for rest, ctrl in by_rest.items():
        names = [c for c in order if c in ctrl] + sorted(c for c in ctrl if c not in order)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                sa = {r.seed: r for r in ctrl[a]}
                sb = {r.seed: r for r in ctrl[b]}
                seeds = sorted(set(sa) & set(sb))
                for m in PAIRED:
                    va = [sa[s].scalars.get(m) for s in seeds]
                    vb = [sb[s].scalars.get(m) for s in seeds]
                    if all(v is None for v in va + vb):
                        continue
                    rows.append({**dict(zip(others, rest)), "A": a, "B": b, "metric": m, "unit": UNITS[m],
                                 **stats.paired(va, vb, lower_is_better=LOWER_BETTER[m])})
    return rows


def rate_table(groups: dict[tuple[str, ...], list[StudyRun]], keys: list[str]) -> list[dict[str, Any]]:
    """Per group: any violation (h, d_min or obstacle clearance), a start outside C (lambda2(0) < eps:
    the guarantee there is the approach from below), any relaxed step, disconnection, solver
    failure, verdict ok -- each as k/n with its Wilson interval; with a passage (runs that report
    ``through_fraction``) also ``all_through`` (every robot through by T) and ``deadlock`` (any time
    with the team stuck); with a decentralized estimator (runs that report ``silent_violations``)
    ``silent`` (some step with λ2 < ε while every robot's barrier said ≥ ε); each over the runs that
    report it."""
    rows = []
    tests: dict[str, Any] = {
        "violation": lambda r: not (r.verdict["h_held"] and r.verdict["d_min_held"] and r.verdict.get("clearance_held", True)
                                    and r.verdict.get("limits_held", True)),
        "starts_outside_C": lambda r: not r.verdict.get("starts_in_C", True),
        "relaxed": lambda r: r.verdict["relaxed_steps"] > 0,
        "disconnected": lambda r: r.scalars.get("disconnect_time") is not None,
        "solver_failure": lambda r: r.verdict["solver_failures"] > 0,
        "verdict_ok": lambda r: r.verdict["ok"],
    }
    #: events defined only for some runs: (name, the scalar they need, the test)
    optional = (("all_through", "through_fraction", lambda r: r.scalars["through_fraction"] >= 1.0),
                ("deadlock", "deadlock_time", lambda r: r.scalars["deadlock_time"] > 0.0),
                ("silent", "silent_violations", lambda r: r.scalars["silent_violations"] > 0))
    for gk, rs in groups.items():
        for name, f in tests.items():
            rows.append({**dict(zip(keys, gk)), "event": name, **stats.wilson(sum(bool(f(r)) for r in rs), len(rs))})
        for name, need, f in optional:
            have = [r for r in rs if r.scalars.get(need) is not None]
            if have and (name != "deadlock" or any(r.scalars.get("through_fraction") is not None for r in rs)):
                rows.append({**dict(zip(keys, gk)), "event": name,
                             **stats.wilson(sum(bool(f(r)) for r in have), len(have))})
    return rows


__all__ = ["ARMS", "LOWER_BETTER", "PAIRED", "UNITS", "group_runs", "group_table", "paired_table", "rate_table"]
