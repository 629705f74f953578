"""Comparisons of stored runs (``conncbf runs compare``): pure data, rendered by the CLI.

* :func:`compare_runs`   -- two or more runs side by side: the config keys that differ, then each
  run metric with Δ and ratio against the first run.
* :func:`compare_groups` -- two groups of completed runs (``--a`` / ``--b`` filters of the catalog)
  by their mean metrics, **one table per task**: a mean over runs of different tasks (a consensus
  λ2 beside a coverage λ2, H ≈ 4 beside H ≈ 540) is not a comparison, so runs are never pooled
  across tasks. Each mean says over how many runs it is taken: a metric that only some runs have
  (``disconnect_time`` exists only for the runs that disconnected) shows its count.

Only run outcomes are compared (:data:`METRICS`); configuration constants (ε, R, dt, N, ...) are
what the groups are selected by, never rows of the metric table.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from conncbf.errors import ConnCBFError

#: run outcomes compared, in table order: manifest summary keys (``steps`` and ``wall_s`` are
#: top-level manifest keys)
METRICS = ("steps", "wall_s", "min_lambda2", "final_lambda2", "min_distance", "min_distance_margin", "final_H",
           "time_to_enter_C", "disconnect_time", "time_below_eps", "max_slack", "n_relaxed", "deadlock_time",
           "qp_solve_s_median")
#: catalog columns a group comparison averages: outcomes only (booleans as the fraction of runs)
GROUP_METRICS = ("steps", "wall_s", "min_lambda2", "min_distance", "final_H", "time_to_enter_C", "disconnect_time",
                 "max_slack", "deadlock_time", "relaxed_steps", "solver_failures", "h_held", "d_min_held",
                 "starts_in_C", "verdict_ok")
#: config keys left out of the differences (where the files went, not what was run)
NOT_COMPARED = ("output",)


def _number(v: Any) -> float | None:
    if isinstance(v, bool):
        return float(v)
    return float(v) if isinstance(v, (int, float)) else None


def delta_ratio(a: Any, b: Any) -> tuple[float | None, float | None]:
    """(b − a, b / a) for two numbers (booleans excluded); None where undefined (a = 0 for the ratio)."""
    if isinstance(a, bool) or isinstance(b, bool):
        return None, None
    x, y = _number(a), _number(b)
    if x is None or y is None:
        return None, None
    return y - x, (y / x if x != 0 else None)


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    o: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            o.update(flatten(v, f"{prefix}{k}."))
        else:
            o[f"{prefix}{k}"] = v
    return o


@dataclass(frozen=True)
class RunsComparison:
    """Runs side by side (:func:`compare_runs`); ``names`` are A, B, C, ... in argument order."""

    names: tuple[str, ...]
    refs: tuple[str, ...]
    status: tuple[Any, ...]
    #: (dotted config key, value per run) for the keys whose values differ
    config_diff: tuple[tuple[str, tuple[Any, ...]], ...]
    #: (metric, value per run) for the metrics any run has
    metrics: tuple[tuple[str, tuple[Any, ...]], ...]


def _config_of(m: dict, where: str) -> dict:
    cfg = m.get("config") or {}
    if not isinstance(cfg, dict):
        raise ConnCBFError(f"{where}: the manifest's config is a {type(cfg).__name__}, not a mapping (corrupt manifest)")
    return cfg


def _values(m: dict) -> dict[str, Any]:
    s = m.get("summary") or {}
    if not isinstance(s, dict):
        s = {}
    v = {k: s.get(k) for k in METRICS}
    v["steps"], v["wall_s"] = m.get("steps"), m.get("wall_s")
    return v


def compare_runs(refs: Sequence[str], root: Path | str) -> RunsComparison:
    """Two or more runs (paths, or ids relative to ``root``)."""
    from conncbf.pipeline.catalog import resolve_run
    from conncbf.pipeline.manifest import read_manifest

    if len(refs) < 2:
        raise ConnCBFError("runs compare needs two or more runs, or two groups --a ... --b ...")
    ms = []
    flats = []
    for r in refs:
        d = resolve_run(r, root)
        m = read_manifest(d) or {}
        ms.append(m)
        flats.append(flatten({k: v for k, v in _config_of(m, str(d)).items() if k not in NOT_COMPARED}))
    names = tuple(chr(ord("A") + i) if i < 26 else f"R{i}" for i in range(len(ms)))
    diff = []
    for k in sorted(set().union(*flats)):
        vals = tuple(f.get(k) for f in flats)
        if any(v != vals[0] for v in vals[1:]):
            diff.append((k, vals))
    vals = [_values(m) for m in ms]
    rows = tuple((k, tuple(v[k] for v in vals)) for k in METRICS if any(v[k] is not None for v in vals))
    return RunsComparison(names, tuple(refs), tuple(m.get("status") for m in ms), tuple(diff), rows)


@dataclass(frozen=True)
class GroupMetric:
    """One metric of one task: each group's mean over the runs that have a value (``n_a`` / ``n_b``
    of the group's runs), Δ = B − A and ratio = B / A."""

    metric: str
    a: float | None
    n_a: int
    b: float | None
    n_b: int
    delta: float | None
    ratio: float | None


@dataclass(frozen=True)
class TaskComparison:
    task: str | None
    runs_a: int
    runs_b: int
    metrics: tuple[GroupMetric, ...]


@dataclass(frozen=True)
class GroupsComparison:
    """Two groups of completed runs by task (:func:`compare_groups`)."""

    where_a: tuple[str, ...]
    where_b: tuple[str, ...]
    tasks: tuple[TaskComparison, ...]
    #: task -> completed runs of that task found in one group only (nothing to compare them with)
    only_a: dict[str | None, int]
    only_b: dict[str | None, int]


def _group_metrics(a: Any, b: Any) -> tuple[GroupMetric, ...]:
    import polars as pl

    out = []
    for c in GROUP_METRICS:
        sa, sb = a[c], b[c]
        name = c
        if sa.dtype == pl.Boolean:
            sa, sb, name = sa.cast(pl.Float64), sb.cast(pl.Float64), f"{c} (fraction)"
        na, nb = sa.len() - sa.null_count(), sb.len() - sb.null_count()
        if na == 0 and nb == 0:
            continue
        ma, mb = sa.mean(), sb.mean()
        ma = float(ma) if isinstance(ma, (int, float)) else None
        mb = float(mb) if isinstance(mb, (int, float)) else None
        out.append(GroupMetric(name, ma, na, mb, nb, *delta_ratio(ma, mb)))
    return tuple(out)


def compare_groups(root: Path | str, where_a: Iterable[str], where_b: Iterable[str],
                   results: Path | str | None = None) -> GroupsComparison:
    """Completed runs matching ``where_a`` against those matching ``where_b`` (catalog filters),
    task by task. Raises :class:`ConnCBFError` when no task has completed runs in both groups."""
    import polars as pl

    from conncbf.pipeline.catalog import RESULTS, catalog

    wa, wb = tuple(where_a), tuple(where_b)
    res = RESULTS if results is None else results
    a = catalog(root, wa, results=res).filter(pl.col("status") == "completed")
    b = catalog(root, wb, results=res).filter(pl.col("status") == "completed")
    for name, g, w in (("A", a, wa), ("B", b, wb)):
        if g.is_empty():
            raise ConnCBFError(f"no completed run in group {name} ({' '.join(w)})")
    tasks_a = dict(a.group_by("task").len().iter_rows())
    tasks_b = dict(b.group_by("task").len().iter_rows())
    common = sorted(set(tasks_a) & set(tasks_b), key=lambda t: (t is None, str(t)))
    if not common:
        raise ConnCBFError(
            f"the groups share no task (A: {', '.join(map(str, sorted(tasks_a, key=str)))}; "
            f"B: {', '.join(map(str, sorted(tasks_b, key=str)))}): runs of different tasks are not compared"
        )
    tables = []
    for t in common:
        ga = a.filter(pl.col("task").is_null() if t is None else pl.col("task") == t)
        gb = b.filter(pl.col("task").is_null() if t is None else pl.col("task") == t)
        tables.append(TaskComparison(t, len(ga), len(gb), _group_metrics(ga, gb)))
    only_a = {t: n for t, n in tasks_a.items() if t not in tasks_b}
    only_b = {t: n for t, n in tasks_b.items() if t not in tasks_a}
    return GroupsComparison(wa, wb, tuple(tables), only_a, only_b)
