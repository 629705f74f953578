"""Figure specs + stored runs -> the numbers: data files (``data/*.csv``) and resolved panels.

Every figure CSV's numbers come from here, in the layout its :class:`~.specs.DataFile` declares. A
missing experiment never stops the report: its columns are NaN (not plotted) or, when a panel has
no run at all, the panel is skipped with a note.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from conncbf.report.loading import RunData, RunSet
from conncbf.report.paper.specs import AXIS_POINT_BUDGET, FIGURES, DataFile, FigureSpec, PanelSpec
from conncbf.report.pgfplots import fmt
from conncbf.report.series import MAX_POINTS, align_present, decimate_indices

PAPER_PAIRS = 72  # N = 9: the paper's consensus_distance.csv has 72 distance columns


@dataclass
class Table:
    """One data file's numbers: ``header`` and ``columns`` (t last)."""

    spec: DataFile
    header: list[str]
    columns: list[np.ndarray]

    @property
    def t(self) -> np.ndarray:
        return self.columns[-1]


@dataclass
class Panel:
    """A :class:`PanelSpec` resolved against the runs: what both writers draw."""

    spec: PanelSpec
    t: np.ndarray
    ys: list[np.ndarray]  # the present series, in line order (every column for the pairs panel)
    present: list[bool]  # per spec line
    x_index: int
    ref: tuple[float, str, str] | None = None  # value, legend (TeX), legend (matplotlib)
    n_pairs: int | None = None  # pairs panel: number of series drawn by \foreach
    title: str = ""


@dataclass
class Resolved:
    tables: dict[str, Table] = field(default_factory=dict)
    figures: list[tuple[FigureSpec, list[Panel]]] = field(default_factory=list)
    missing: dict[str, list[str]] = field(default_factory=dict)  # figure -> skipped panel names
    notes: list[str] = field(default_factory=list)


def pairs_table(run: RunData, max_points: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(t, D[k, p] for ordered pairs p = (i, j), i != j row-major, N) of a run, decimated to the
    axis budget (:func:`conncbf.report.series.decimate_indices`: every pair's extrema kept)."""
    import polars as pl

    n = run.n_robots
    steps = run.steps["step"].cast(pl.Int64).to_numpy()
    lf = run.distances()
    if n is None:
        n = int(lf.select(pl.max_horizontal(pl.col("i").max(), pl.col("j").max())).collect().item()) + 1
    df = (
        lf.select(pl.col("step").cast(pl.Int64), pl.col("i").cast(pl.Int64), pl.col("j").cast(pl.Int64),
                  pl.col("distance").cast(pl.Float64))
        .collect()
    )
    pos = {int(s): k for k, s in enumerate(steps)}
    sym = np.full((steps.size, n, n), np.nan)
    if df.height:
        k = np.array([pos.get(int(s), -1) for s in df["step"].to_numpy()], dtype=int)
        ok = k >= 0
        i, j, d = df["i"].to_numpy()[ok], df["j"].to_numpy()[ok], df["distance"].to_numpy()[ok]
        sym[k[ok], i, j] = d
        sym[k[ok], j, i] = d
    off = ~np.eye(n, dtype=bool)
    D = sym[:, off]  # the mask flattens row-major: (0,1),(0,2),...,(1,0),(1,2),...
    stored = np.flatnonzero(np.isfinite(D).any(axis=1))  # steps with stored distances (distances_every)
    rows = min(max_points, max(2, AXIS_POINT_BUDGET // max(1, n * (n - 1))))
    idx = stored[decimate_indices(list(D[stored].T), rows)] if stored.size else stored
    return run.t[idx], D[idx], n


def _table(spec: DataFile, rs: RunSet, max_points: int, notes: list[str]) -> Table:
    ex = rs.by_experiment
    if spec.pairs_of:
        t, D, n = pairs_table(ex[spec.pairs_of], max_points)
        if n * (n - 1) != PAPER_PAIRS:
            notes.append(f"{spec.pairs_of} has N={n}: {spec.name} has {n * (n - 1)} distance columns "
                         f"(the paper's N=9 gives {PAPER_PAIRS}), t at index {n * (n - 1)}")
        header = [f"d_{i}_{j}" for i in range(n) for j in range(n) if i != j]
        return Table(spec, [*header, "t"], [*D.T, t])
    runs: list[tuple[np.ndarray, list[np.ndarray]] | None] = []
    width: list[int] = []
    for e in spec.experiments:
        cols = [c for c in spec.columns if c.experiment == e]
        r = ex.get(e)
        if r is None:
            notes.append(f"figure data {spec.name}: no completed run of {e}; its columns are nan and not plotted")
        runs.append((r.t, [r.col(c.field) for c in cols]) if r is not None else None)
        width.append(len(cols))
    t, ys = align_present(runs, max_points, width)
    # align_present orders columns by experiment; put them back in the file's column order
    order = [c for e in spec.experiments for c in spec.columns if c.experiment == e]
    by_col = dict(zip(order, ys, strict=True))
    return Table(spec, [*(c.header for c in spec.columns), "t"], [*(by_col[c] for c in spec.columns), t])


def _ref(p: PanelSpec, rs: RunSet) -> tuple[float, str, str] | None:
    runs = [rs.by_experiment[e] for e in p.experiments if e in rs.by_experiment]
    if p.ref == "eps":
        v = runs[0].eps if runs else 0.1
        return v, f"$\\epsilon = {fmt(v)}$", f"$\\epsilon = {fmt(v)}$"
    if p.ref == "d_min":
        v = runs[0].d_min
        return v, f"$d_{{min}} = {fmt(v)}$", f"$d_{{min}} = {fmt(v)}$"
    return None


def _panel(p: PanelSpec, table: Table, rs: RunSet) -> Panel:
    first = rs.by_experiment[next(e for e in p.experiments if e in rs.by_experiment)]
    title = p.title_mpl.format(n=first.n_robots or first.experiment.rsplit("_", 1)[-1])
    x_index = len(table.columns) - 1
    if p.data.pairs_of:
        return Panel(p, table.t, list(table.columns[:-1]), [], x_index, _ref(p, rs), x_index, title)
    present = [p.experiment_of(ln) in rs.by_experiment for ln in p.lines]
    ys = [table.columns[ln.y_index] for ln, ok in zip(p.lines, present, strict=True) if ok]
    return Panel(p, table.t, ys, present, x_index, _ref(p, rs), None, title)


def resolve(rs: RunSet, figures: Sequence[FigureSpec] = FIGURES, max_points: int = MAX_POINTS) -> Resolved:
    """Every data file and panel of ``figures`` that the runs in ``rs`` can fill."""
    out = Resolved()
    for fig in figures:
        panels: list[Panel] = []
        out.missing[fig.name] = []
        for p in fig.panels:
            absent = [e for e in p.experiments if e not in rs.by_experiment]
            if len(absent) == len(p.experiments):
                out.notes.append(f"figure {p.name} skipped: no completed run of {', '.join(absent)}")
                out.missing[fig.name].append(p.name)
                continue
            if p.data.name not in out.tables:
                try:
                    out.tables[p.data.name] = _table(p.data, rs, max_points, out.notes)
                except Exception as exc:  # e.g. an unreadable distances.parquet
                    out.notes.append(f"figure {p.name} skipped: cannot read the data of {p.data.name} ({exc})")
                    out.missing[fig.name].append(p.name)
                    continue
            panels.append(_panel(p, out.tables[p.data.name], rs))
        if panels:
            out.figures.append((fig, panels))
    return out


@dataclass
class Snapshot:
    """Robot positions at one stored step, their trails up to it, and the edges within R."""

    caption: str
    t: float  # the stored time shown
    R: float
    xy: np.ndarray  # (N, 2)
    trails: list[np.ndarray]  # per robot (k, 2)
    edges: list[tuple[int, int]]
    domain: tuple[float, float, float, float] | None  # coverage domain (xmin, xmax, ymin, ymax)


def snapshot(run: RunData, t: float, caption: str) -> Snapshot:
    """The stored step nearest ``t`` (``t < 0``: the first step with lambda2 <= ZERO_TOL, the paper's
    disconnection snapshot; the last step if it never disconnects)."""
    import polars as pl

    robots = run.robots()
    steps = robots["step"].unique().sort().to_numpy()
    times = robots.filter(pl.col("robot") == 0).sort("step")["t"].to_numpy()
    if t < 0:
        hit = run.metrics["disconnect_time"]
        t = float(hit) if hit is not None else float(run.t[-1])
    k_near = int(np.argmin(np.abs(times - t)))
    k = int(steps[k_near])
    xy = robots.filter(pl.col("step") == k).sort("robot").select("x", "y").to_numpy()
    trail = robots.filter(pl.col("step") <= k).sort("step")
    trails = [g.select("x", "y").to_numpy() for _, g in sorted(trail.group_by("robot"), key=lambda kv: kv[0])]
    d = np.linalg.norm(xy[:, None] - xy[None, :], axis=-1)
    edges = [(int(i), int(j)) for i, j in zip(*np.nonzero(np.triu(d <= run.R, 1)), strict=True)]
    dom = (run.config.get("task") or {}).get("domain") if run.experiment.startswith("coverage") else None
    domain = tuple(float(v) for v in dom[:4]) if dom else None
    return Snapshot(caption, float(times[k_near]), run.R, xy, trails, edges, domain)  # type: ignore[arg-type]
