"""Paper figures and claim checks from stored runs (never re-simulates).

``build_report(runs, out)`` reads completed run directories (``manifest.json`` + ``steps.parquet`` +
``distances.parquet``) and writes, under ``out``:

* ``data/*.csv`` in exactly the column layout read by the ``\\addplot table [x index=..., y index=...]``
  lines of Capelli & Sabattini (ICRA 2020), with a header row:

  - ``consensus_lambda_2_all.csv``: lambda2 with h, lambda2 without h, t
  - ``consensus_distance.csv``: the N(N-1) ordered-pair distances d_ij (i != j, row-major over i then
    j; d_ij = d_ji taken from the unordered i<j table) of ``consensus_global``, then t
  - ``disgregative_4_lambda_2.csv`` / ``disgregative_40_lambda_2.csv``: lambda2, t
  - ``coverage_all.csv``: lambda2 with h, H with h, lambda2 with h_local, H with h_local, t

* ``fig_*.tex`` (tikzpicture only, to ``\\input`` into the paper, which defines ``\\conn``, ``color1``,
  ``color6`` and ``MyCyclelist``), ``figures.tex`` (standalone document defining those), ``fig_*.png``
  matplotlib previews, ``summary.md`` / ``summary.csv`` (one row per paper claim), and optionally
  ``figures.pdf``.

Alignment: two runs written into one CSV are joined on t. If their t columns are identical they are
used as they are; otherwise every series is *linearly interpolated* onto a common uniform grid spanning
[earliest start, latest end] with the finest step size among the runs (capped at ``MAX_POINTS`` points),
and is NaN (written ``nan``, which pgfplots discards) outside its own run's time span: no extrapolation.

Thinning: a series is subsampled by evenly spaced indices, always keeping the first and the last row, to
at most ``MAX_POINTS`` rows. The consensus distance CSV carries N(N-1) series that pgfplots draws in a
single axis; pdflatex's main memory holds only ~20k coordinates per axis, so that file is thinned to
``AXIS_POINT_BUDGET // (N(N-1))`` rows (208 for N = 9). Claims are always evaluated on the full,
unthinned series.

If one run of an experiment is completed it is used; if several are, the one with the lowest seed (then
run_id) feeds the figures and the per-experiment claims, and a note says so. The min-distance claim is
checked on every completed run with d_min > 0.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from conncbf.paper import EXPERIMENTS

__all__ = [
    "AXIS_POINT_BUDGET",
    "MAX_POINTS",
    "PAPER_EXPERIMENTS",
    "ReportResult",
    "RunData",
    "RunSet",
    "align_on_t",
    "build_report",
    "claims_from_runs",
    "compile_latex",
    "discover_runs",
    "latex_toolchain",
    "load_runs",
    "thin_indices",
]

MAX_POINTS = 5000
AXIS_POINT_BUDGET = 15000
CLAIM_TOL = 1e-3
ZERO_TOL = 1e-9
LATEX_TIMEOUT_S = 600.0
PAPER_EXPERIMENTS = EXPERIMENTS  # experiments/paper/*.yaml
SUMMARY_COLUMNS = ("claim", "experiment", "value", "threshold", "pass")

# paper preamble colours (MATLAB palette) and the distance plot cycle list
_COLORS = {
    "color1": (0.0, 0.4470, 0.7410),
    "color3": (0.9290, 0.6940, 0.1250),
    "color4": (0.4940, 0.1840, 0.5560),
    "color5": (0.4660, 0.6740, 0.1880),
    "color6": (19 / 255, 122 / 255, 16 / 255),
}
_CYCLE = ("color1", "color3", "color4", "color5", "color4")


# --------------------------------------------------------------------------------------------- runs
@dataclass
class RunData:
    """One completed run as stored on disk (steps loaded eagerly, distances lazily)."""

    path: Path
    manifest: dict[str, Any]
    steps: pl.DataFrame

    @property
    def config(self) -> dict[str, Any]:
        return self.manifest.get("config") or {}

    @property
    def run_id(self) -> str:
        return str(self.manifest.get("run_id") or self.path.name)

    @property
    def experiment(self) -> str:
        return _normalise_experiment(self.config.get("experiment"))

    @property
    def eps(self) -> float:
        return float((self.config.get("filter") or {}).get("eps", 0.1))

    @property
    def d_min(self) -> float:
        return float((self.config.get("filter") or {}).get("d_min", 0.0) or 0.0)

    @property
    def seed(self) -> int:
        try:
            return int(self.config.get("seed", 0))
        except (TypeError, ValueError):
            return 0

    @property
    def n_robots(self) -> int | None:
        n = (self.config.get("robots") or {}).get("n")
        return int(n) if n is not None else None

    @property
    def t(self) -> np.ndarray:
        return self.steps["t"].cast(pl.Float64).to_numpy()

    def col(self, name: str) -> np.ndarray:
        if name not in self.steps.columns:
            return np.full(self.steps.height, np.nan)
        return self.steps[name].cast(pl.Float64).to_numpy()

    def distances(self) -> pl.LazyFrame:
        return pl.scan_parquet(self.path / "distances.parquet")


@dataclass
class RunSet:
    """Completed runs found under some paths, with the one run per experiment used for figures."""

    completed: list[RunData]
    by_experiment: dict[str, RunData]
    notes: list[str] = field(default_factory=list)


def _normalise_experiment(name: Any) -> str:
    # exact match only: e.g. "paper/consensus_global" is an ad-hoc run name, not the paper's experiment
    return str(name or "").strip()


def discover_runs(runs: Path | str | Iterable[Path | str]) -> list[Path]:
    """Run directories (holding manifest.json) in ``runs``: run dirs themselves or roots searched
    recursively. Sorted, de-duplicated."""
    roots = [Path(runs)] if isinstance(runs, (str, os.PathLike)) else [Path(r) for r in runs]
    found: dict[Path, None] = {}
    for root in roots:
        if (root / "manifest.json").is_file():
            found[root.resolve()] = None
        elif root.is_dir():
            for m in sorted(root.rglob("manifest.json")):
                found[m.parent.resolve()] = None
    return sorted(found)


def load_runs(runs: Path | str | Iterable[Path | str] | RunSet) -> RunSet:
    """Load every *completed* run below ``runs``; non-completed or unreadable runs become notes."""
    if isinstance(runs, RunSet):
        return runs
    notes: list[str] = []
    completed: list[RunData] = []
    dirs = discover_runs(runs)
    if not dirs:
        notes.append(f"no run directory (manifest.json) found in {runs!s}")
    for d in dirs:
        try:
            manifest = json.loads((d / "manifest.json").read_text())
        except (OSError, ValueError) as exc:
            notes.append(f"ignored {d}: unreadable manifest.json ({exc})")
            continue
        status = manifest.get("status")
        if status != "completed":
            notes.append(f"ignored {d.name}: status {status!r} (only 'completed' runs count)")
            continue
        if manifest.get("schema_version") != 1:
            notes.append(f"{d.name}: schema_version {manifest.get('schema_version')!r} != 1, reading anyway")
        try:
            steps = pl.read_parquet(d / "steps.parquet").sort("step")
        except Exception as exc:
            notes.append(f"ignored {d.name}: unreadable steps.parquet ({exc})")
            continue
        if steps.height == 0 or "t" not in steps.columns:
            notes.append(f"ignored {d.name}: steps.parquet is empty or has no t column")
            continue
        completed.append(RunData(path=d, manifest=manifest, steps=steps))

    groups: dict[str, list[RunData]] = {}
    for r in completed:
        groups.setdefault(r.experiment, []).append(r)
    by_experiment: dict[str, RunData] = {}
    for exp, rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: (r.seed, r.run_id))
        by_experiment[exp] = rs[0]
        if len(rs) > 1:
            notes.append(
                f"{len(rs)} completed runs of {exp}; figures and claims use {rs[0].run_id} (lowest seed)"
            )
    return RunSet(completed=completed, by_experiment=by_experiment, notes=notes)


# ------------------------------------------------------------------------------ numeric helpers
def _finite(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return a[np.isfinite(a)]


def _nanmin(a: np.ndarray) -> float:
    f = _finite(a)
    return float(f.min()) if f.size else math.nan


def _last_finite(a: np.ndarray) -> float:
    f = _finite(a)
    return float(f[-1]) if f.size else math.nan


def thin_indices(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """Evenly spaced row indices, at most ``max_points``, always including 0 and n-1."""
    if n <= 0:
        return np.zeros(0, dtype=int)
    max_points = max(2, int(max_points))
    if n <= max_points:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, max_points)).astype(int))


def _step_size(t: np.ndarray) -> float:
    d = np.diff(np.asarray(t, dtype=float))
    d = d[np.isfinite(d) & (d > 0)]
    return float(np.median(d)) if d.size else math.nan


def align_on_t(
    series: Sequence[tuple[np.ndarray, Sequence[np.ndarray]]], max_points: int = MAX_POINTS
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Join runs on t. ``series`` is ``[(t, [y, ...]), ...]`` one entry per run; returns the common grid
    and every y on it, in order. Identical t columns are used as they are (then thinned by index);
    otherwise linear interpolation on a uniform grid with the finest step, NaN outside each run's own
    span. Result has at most ``max_points`` rows and keeps the first and last t."""
    ts = [np.asarray(t, dtype=float) for t, _ in series]
    if not ts:
        return np.zeros(0), []
    same = all(t.shape == ts[0].shape and np.allclose(t, ts[0], rtol=0, atol=1e-12) for t in ts[1:])
    out: list[np.ndarray] = []
    if same:
        idx = thin_indices(ts[0].size, max_points)
        for _, ys in series:
            out.extend(np.asarray(y, dtype=float)[idx] for y in ys)
        return ts[0][idx], out
    t0 = min(float(t[0]) for t in ts if t.size)
    t1 = max(float(t[-1]) for t in ts if t.size)
    steps = [s for s in (_step_size(t) for t in ts) if math.isfinite(s)]
    dt = min(steps) if steps else (t1 - t0)
    n = int(math.floor((t1 - t0) / dt + 0.5)) + 1 if dt > 0 else 1
    grid = np.linspace(t0, t1, max(1, min(n, max(2, int(max_points)))))
    for t, ys in series:
        for y in ys:
            y = np.asarray(y, dtype=float)
            if t.size == 0:
                out.append(np.full(grid.size, np.nan))
            else:
                out.append(np.interp(grid, t, y, left=np.nan, right=np.nan))
    return grid, out


def _write_csv(path: Path, header: Sequence[str], columns: Sequence[np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    arr = np.column_stack([np.asarray(c, dtype=float) for c in columns]) if columns else np.zeros((0, 0))
    np.savetxt(path, arr, fmt="%.10g", delimiter=",", header=",".join(header), comments="")


# ------------------------------------------------------------------------------------ claims
def _claim(claim: str, run: RunData | None, exp: str, value: float, threshold: float, ok: bool,
           detail: str = "") -> dict[str, Any]:
    return {
        "claim": claim,
        "experiment": exp,
        "value": float(value) if value is not None else math.nan,
        "threshold": float(threshold),
        "pass": bool(ok),
        "run_id": run.run_id if run is not None else "",
        "detail": detail,
    }


def _min_distance(run: RunData) -> float:
    v = _nanmin(run.col("min_distance"))
    if math.isfinite(v):
        return v
    try:
        d = run.distances().select(pl.col("distance").min()).collect()
        return float(d.item()) if d.height and d.item() is not None else math.nan
    except Exception:
        return math.nan


def claims_from_runs(
    runs: Path | str | Iterable[Path | str] | RunSet, notes: list[str] | None = None,
    *, tol: float = CLAIM_TOL,
) -> list[dict[str, Any]]:
    """One dict per paper claim: claim, experiment, value, threshold, pass (+ run_id, detail).

    Claims whose experiment is missing are not listed; a line saying so is appended to ``notes``
    (when given)."""
    rs = load_runs(runs)
    if notes is None:
        notes = []
    ex = rs.by_experiment
    claims: list[dict[str, Any]] = []

    def missing(claim: str, *exps: str) -> bool:
        absent = [e for e in exps if e not in ex]
        if absent:
            notes.append(f"claim '{claim}' skipped: no completed run of {', '.join(absent)}")
        return bool(absent)

    def min_lambda2(claim: str, exp: str) -> None:
        if missing(claim, exp):
            return
        r = ex[exp]
        v = _nanmin(r.col("lambda2"))
        thr = r.eps - tol
        claims.append(_claim(claim, r, exp, v, thr, math.isfinite(v) and v >= thr, f"eps = {r.eps:g}"))

    min_lambda2("min lambda2 with h(x) stays >= eps", "consensus_global")

    c = "lambda2 reaches 0 without h(x) (disconnection)"
    if not missing(c, "consensus_none"):
        r = ex["consensus_none"]
        lam = r.col("lambda2")
        hit = np.flatnonzero(np.isfinite(lam) & (lam <= ZERO_TOL))
        t_hit = float(r.t[hit[0]]) if hit.size else math.nan
        claims.append(_claim(c, r, "consensus_none", t_hit, ZERO_TOL, bool(hit.size),
                             f"value = first t [s] with lambda2 <= threshold; min lambda2 = "
                             f"{_nanmin(lam):.4g}"))

    c = "min inter-robot distance stays >= d_min"
    seen_ids: set[int] = set()
    dist_runs: list[RunData] = []
    if "consensus_global" in ex:
        dist_runs.append(ex["consensus_global"])
    else:
        notes.append(f"claim '{c}' for consensus_global skipped: no completed run of consensus_global")
    dist_runs += [r for r in rs.completed if r.d_min > 0]
    exp_count: dict[str, int] = {}
    for r in rs.completed:
        exp_count[r.experiment] = exp_count.get(r.experiment, 0) + 1
    for r in dist_runs:
        if id(r) in seen_ids:
            continue
        seen_ids.add(id(r))
        v = _min_distance(r)
        thr = r.d_min - tol
        label = r.experiment if exp_count.get(r.experiment, 0) <= 1 else f"{r.experiment} [{r.run_id}]"
        claims.append(_claim(c, r, label, v, thr, math.isfinite(v) and v >= thr, f"d_min = {r.d_min:g}"))

    c = "N=4 starting below eps enters C and stays"
    if not missing(c, "disgregative_4"):
        r = ex["disgregative_4"]
        lam = r.col("lambda2")
        thr = r.eps - tol
        inside = np.isfinite(lam) & (lam >= thr)
        first = np.flatnonzero(inside)
        if first.size:
            t_enter = float(r.t[first[0]])
            stays = bool(inside[first[0]:].all())
        else:
            t_enter, stays = math.nan, False
        claims.append(_claim(c, r, "disgregative_4", t_enter, thr, stays,
                             f"value = first t [s] with lambda2 >= threshold; lambda2(0) = {lam[0]:.4g}"
                             + ("" if stays or not first.size else "; left C again afterwards")))

    min_lambda2("min lambda2 (N=40, starts in C) stays >= eps", "disgregative_40")
    min_lambda2("coverage with h(x): min lambda2 stays >= eps", "coverage_global")

    c = "coverage with h_local keeps every initial edge"
    if not missing(c, "coverage_local"):
        r = ex["coverage_local"]
        if "edges_kept" not in r.steps.columns:
            notes.append(f"claim '{c}': steps.parquet of {r.run_id} has no edges_kept column")
            claims.append(_claim(c, r, "coverage_local", math.nan, math.nan, False, "no edges_kept column"))
        else:
            ek = r.steps["edges_kept"].cast(pl.Float64).to_numpy()
            e0 = float(ek[0])
            bad = int(np.sum(ek != e0))
            claims.append(_claim(c, r, "coverage_local", _nanmin(ek), e0, bad == 0,
                                 f"value = min edges_kept, threshold = edges_kept at step 0; "
                                 f"{bad} step(s) differ"))

    c = "final locational cost H: h(x) < h_local"
    if not missing(c, "coverage_global", "coverage_local"):
        g, loc = ex["coverage_global"], ex["coverage_local"]
        hg, hl = _last_finite(g.col("locational_cost")), _last_finite(loc.col("locational_cost"))
        ok = math.isfinite(hg) and math.isfinite(hl) and hg < hl
        claims.append(_claim(c, g, "coverage_global vs coverage_local", hg, hl, ok,
                             "value = final H with h(x), threshold = final H with h_local"))
    return claims


# ------------------------------------------------------------------------------------ figures
@dataclass
class _Series:
    csv: str
    y_index: int
    label: str  # description (matplotlib legend, captions)
    color: str
    width: float
    present: bool


@dataclass
class _Panel:
    name: str  # fig_<name>.tex / .png
    figure: str  # paper figure group
    subcaption: str
    label: str
    ylabel_tex: str
    ylabel_mpl: str
    ylim: tuple[float, float]
    xlim: tuple[float, float]
    yticks: tuple[float, ...] | None
    series: list[_Series]
    x_index: int
    ref_line: tuple[float, str, str] | None = None  # value, legend tex, legend mpl
    legend_pos: str | None = None
    foreach: tuple[str, int] | None = None  # (csv, n_series) for the distance panel
    title_mpl: str = ""  # PNG panel title
    # filled at build time
    data: dict[str, np.ndarray] = field(default_factory=dict)
    t: np.ndarray | None = None
    ys: list[np.ndarray] = field(default_factory=list)


def _fmt(x: float) -> str:
    s = f"{x:.6g}"
    return "0" if s == "-0" else s


def _limits(panel: _Panel) -> tuple[tuple[float, float], tuple[float, float], bool]:
    """Paper limits widened to the data (5 % margin); flag says whether y was widened."""
    (x0, x1), (y0, y1) = panel.xlim, panel.ylim
    vals = np.concatenate([_finite(y) for y in panel.ys] + [np.zeros(0)])
    if panel.ref_line is not None:
        vals = np.concatenate([vals, [panel.ref_line[0]]])
    widened = False
    if vals.size:
        lo, hi = float(vals.min()), float(vals.max())
        pad = 0.05 * max(hi - lo, abs(hi), 1e-12)
        if lo < y0:
            y0, widened = lo - pad, True
        if hi > y1:
            y1, widened = hi + pad, True
    if panel.t is not None and panel.t.size:
        tf = _finite(panel.t)
        if tf.size:
            x0, x1 = min(x0, float(tf.min())), max(x1, float(tf.max()))
    return (x0, x1), (y0, y1), widened


def _panel_tex(panel: _Panel) -> str:
    (x0, x1), (y0, y1), widened = _limits(panel)
    opts = [
        "height = 4.6cm",
        "width = 4.6cm",
        "xlabel near ticks",
        r"xlabel = {t [\si{\second}]}",
        "ylabel near ticks",
        "ylabel shift={-4pt}",
        f"ylabel = {{{panel.ylabel_tex}}}",
        f"ymin={_fmt(y0)}, ymax={_fmt(y1)}",
    ]
    if panel.yticks is not None and not widened:
        opts.append("ytick={" + ", ".join(_fmt(v) for v in panel.yticks) + "}")
        opts.append("yticklabels = {" + ", ".join(f"${_fmt(v)}$" for v in panel.yticks) + "}")
    opts.append(f"xmin={_fmt(x0)}, xmax={_fmt(x1)}")
    if panel.foreach is not None:
        opts.append("cycle list name=MyCyclelist")
    if panel.legend_pos:
        opts.append(f"legend pos={panel.legend_pos}")
    if panel.ref_line is not None:
        opts.append("legend image post style={only marks, mark=-}")
        opts.append(r"legend style={font=\footnotesize}")
    lines = [
        f"% {panel.name}: generated by conncbf.report from stored runs; reads data/*.csv",
        r"\begin{tikzpicture}",
        r"\begin{axis}[",
        ",\n".join("\t" + o for o in opts),
        "\t]",
    ]
    if panel.ref_line is not None:
        v, leg, _ = panel.ref_line
        w = "1pt" if panel.foreach is not None else "1.0pt"
        lines += [
            f"\\addplot [line width={w}, color=red]",
            "table[x = x_pos, y = y_pos]",
            "{",
            "\tx_pos\ty_pos",
            f"\t{_fmt(x0)}  {_fmt(v)}",
            f"\t{_fmt(x1)}  {_fmt(v)}",
            "};",
        ]
    if panel.foreach is not None:
        csv_name, n = panel.foreach
        lines.append(
            f"\\foreach \\i in {{0,1,...,{n - 1}}} {{\\addplot+  table [x index={n},y index=\\i,"
            f"col sep=comma] {{data/{csv_name}}}; }}%"
        )
    for s in panel.series:
        if not s.present:
            lines.append(f"% series y index={s.y_index} of data/{s.csv} omitted: {s.label} missing")
            continue
        lines.append(
            f"\\addplot [line width={s.width}pt, color={s.color}] table [x index={panel.x_index},"
            f"y index={s.y_index},col sep=comma] {{data/{s.csv}}};"
        )
    if panel.ref_line is not None:
        lines.append(f"\\legend{{{panel.ref_line[1]}}}")
    lines += [r"\end{axis}", r"\end{tikzpicture}", ""]
    return "\n".join(lines)


_PREAMBLE = r"""\documentclass[10pt]{article}
% Standalone preview of the paper figures, generated by conncbf.report. Needs only Debian's
% texlive-latex-base / -pictures / -latex-recommended / -latex-extra / -science.
\usepackage[margin=2cm]{geometry}
\usepackage{amsmath,amssymb}
\usepackage[dvipsnames]{xcolor}
\usepackage{siunitx}
\usepackage{tikz}
\usepackage{pgfplots}
\pgfplotsset{compat=1.16}
\usepackage{caption}
\usepackage[labelformat=simple]{subcaption}
\usepackage{pifont}
\newcommand{\conn}{\lambda_2}
\definecolor{color1}{rgb}{0,0.4470,0.7410}
\definecolor{color2}{rgb}{0.8500,0.3250,0.0980}
\definecolor{color3}{rgb}{0.9290,0.6940,0.1250}
\definecolor{color4}{rgb}{0.4940,0.1840,0.5560}
\definecolor{color5}{rgb}{0.4660,0.6740,0.1880}
\definecolor{color6}{RGB}{19,122,16}
\pgfplotscreateplotcyclelist{MyCyclelist}{%
	{color1, mark = none, line width=0.6pt},
	{color3, mark = none, line width=0.6pt},
	{color4, mark = none, line width=0.6pt},
	{color5, mark = none, line width=0.6pt},
	{color4, mark = none, line width=0.6pt}
}
\begin{document}
"""

_FIGURE_CAPTIONS = {
    "consensus": (r"Graphs of the consensus simulation.", "fig:consensus"),
    "disgregative": (r"Value of $\conn$ in simulations with disconnecting $u_{des}$.", "fig:disgregative"),
    "coverage": (
        r"Coverage simulation with comparison between: \color{color1}\ding{110} \color{black}$h(x)$ "
        r"and \color{color6}\ding{110} \color{black}$h_{local}$.",
        "fig:coverage",
    ),
}


def _tex_escape(s: str) -> str:
    special = {"\\": r"\textbackslash{}", "_": r"\_", "%": r"\%", "&": r"\&", "#": r"\#", "$": r"\$",
               "{": r"\{", "}": r"\}", "^": r"\^{}", "~": r"\~{}"}
    return "".join(special.get(ch, ch) for ch in s)


def _figures_tex(groups: dict[str, list[_Panel]], missing: dict[str, list[str]]) -> str:
    parts = [_PREAMBLE]
    width = {"consensus": "0.48", "disgregative": "0.48", "coverage": "0.48"}
    for fig, panels in groups.items():
        cap, label = _FIGURE_CAPTIONS[fig]
        parts.append(r"\begin{figure}[tbp]")
        parts.append(r"\renewcommand\thesubfigure{(\alph{subfigure})}")
        parts.append(r"\centering")
        for p in panels:
            parts += [
                f"\\begin{{subfigure}}{{{width[fig]}\\textwidth}}",
                r"\centering",
                f"\\input{{fig_{p.name}.tex}}",
                f"\\subcaption{{{p.subcaption}}}",
                f"\\label{{{p.label}}}",
                r"\end{subfigure}",
            ]
        extra = ""
        if missing.get(fig):
            extra = r" \textit{Not shown (no completed run): " + _tex_escape(", ".join(missing[fig])) + ".}"
        parts.append(f"\\caption{{{cap}{extra}}}")
        parts.append(f"\\label{{{label}}}")
        parts.append(r"\end{figure}")
        parts.append(r"\clearpage")
    if not groups:
        parts.append(r"No paper experiment found among the completed runs.")
    parts.append(r"\end{document}")
    return "\n".join(parts) + "\n"


def _figure_tex(panels: list[_Panel]) -> str:
    """Whole paper figure (both panels) as bare tikzpictures, to \\input in place of the originals."""
    return "\\hfill\n".join(_panel_tex(p) for p in panels)


def _png(path: Path, panels: list[_Panel], title: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # lazy: Agg only, no pyplot state
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * len(panels), 3.4), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, p in zip(axes, panels, strict=True):
        (x0, x1), (y0, y1), widened = _limits(p)
        t = p.t if p.t is not None else np.zeros(0)
        if p.ref_line is not None:
            ax.plot([x0, x1], [p.ref_line[0], p.ref_line[0]], color="red", lw=1.0, label=p.ref_line[2],
                    zorder=3)
        if p.foreach is not None:
            for k, y in enumerate(p.ys):
                ax.plot(t, y, color=_COLORS[_CYCLE[k % len(_CYCLE)]], lw=0.6)
        else:
            for s, y in zip((s for s in p.series if s.present), p.ys, strict=True):
                ax.plot(t, y, color=_COLORS[s.color], lw=s.width, label=s.label)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        if p.yticks is not None and not widened:
            ax.set_yticks(list(p.yticks))
        ax.set_xlabel("t [s]")
        ax.set_ylabel(p.ylabel_mpl)
        ax.set_title(p.title_mpl or p.name, fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper left" if p.legend_pos == "north west" else "best")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, format="png")


# ------------------------------------------------------------------------------------ LaTeX
def _snapshots_png(path: Path, snaps: list[tuple[RunData, float, str]]) -> None:
    """Robot positions and communication edges at given times (the paper's Fig. snapshot)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(snaps), figsize=(3.2 * len(snaps), 3.4), squeeze=False)
    for ax, (run, t, cap) in zip(axes[0], snaps):
        robots = pl.read_parquet(run.path / "robots.parquet", columns=["step", "t", "robot", "x", "y"])
        steps = robots["step"].unique().sort().to_numpy()
        times = robots.filter(pl.col("robot") == 0).sort("step")["t"].to_numpy()
        if t < 0:  # the first step with λ2 = 0 (the paper's disconnection snapshot)
            lam = run.col("lambda2")
            hit = np.flatnonzero(lam <= ZERO_TOL)
            t = float(run.t[hit[0]]) if hit.size else float(run.t[-1])
        k = int(steps[int(np.argmin(np.abs(times - t)))])
        xy = robots.filter(pl.col("step") == k).sort("robot").select("x", "y").to_numpy()
        trail = robots.filter(pl.col("step") <= k).sort("step")
        R = float((run.config.get("robots") or {}).get("R", np.inf))
        d = np.linalg.norm(xy[:, None] - xy[None, :], axis=-1)
        for i, j in zip(*np.nonzero(np.triu(d <= R, 1))):
            ax.plot(xy[[i, j], 0], xy[[i, j], 1], color="0.6", lw=0.8, zorder=1)
        for rid, g in trail.group_by("robot"):
            ax.plot(g["x"].to_numpy(), g["y"].to_numpy(), lw=0.5, color="tab:blue", alpha=0.4)
        ax.scatter(xy[:, 0], xy[:, 1], s=25, color="tab:blue", zorder=2)
        dom = (run.config.get("task") or {}).get("domain") if run.experiment.startswith("coverage") else None
        if dom:
            ax.add_patch(plt.Rectangle((dom[0], dom[2]), dom[1] - dom[0], dom[3] - dom[2], fill=False, lw=0.8))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{cap}\n(t = {times[int(np.argmin(np.abs(times - t)))]:.2f} s, R = {R:g})", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def latex_toolchain() -> list[str] | None:
    """Command to compile a .tex to PDF (latexmk preferred), or None when none is on PATH."""
    if shutil.which("latexmk"):
        return ["latexmk", "-pdf", "-interaction=nonstopmode", "-halt-on-error", "-file-line-error"]
    if shutil.which("pdflatex"):
        return ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "-file-line-error"]
    return None


def _log_excerpt(log: str, n: int = 25) -> str:
    lines = log.splitlines()
    err = [i for i, ln in enumerate(lines) if ln.startswith("!") or re.match(r"^\S+\.tex:\d+: ", ln)]
    if err:
        i = err[0]
        return "\n".join(lines[max(0, i - 2): i + n])
    return "\n".join(lines[-n:])


def compile_latex(tex: Path, *, timeout: float = LATEX_TIMEOUT_S) -> tuple[Path | None, str]:
    """Compile ``tex`` (and the files beside it) in a temporary copy of its directory; the PDF is copied
    next to ``tex``. Returns (pdf path or None, message); never raises for a LaTeX problem."""
    cmd = latex_toolchain()
    if cmd is None:
        return None, "no LaTeX toolchain (latexmk or pdflatex) on PATH; figures.tex not compiled"
    tex = Path(tex).resolve()
    with tempfile.TemporaryDirectory(prefix="conncbf_tex_") as tmp:
        work = Path(tmp) / "build"
        shutil.copytree(tex.parent, work, ignore=shutil.ignore_patterns("*.png", "*.pdf", "*.md"))
        try:
            proc = subprocess.run(
                [*cmd, tex.name], cwd=work, capture_output=True, text=True, timeout=timeout,
                stdin=subprocess.DEVNULL, check=False,
            )
        except subprocess.TimeoutExpired:
            return None, f"LaTeX ({cmd[0]}) timed out after {timeout:g} s"
        log_path = work / (tex.stem + ".log")
        log = log_path.read_text(errors="replace") if log_path.is_file() else (proc.stdout + proc.stderr)
        pdf = work / (tex.stem + ".pdf")
        if proc.returncode != 0 or not pdf.is_file():
            return None, f"LaTeX ({cmd[0]}) failed (exit {proc.returncode}):\n{_log_excerpt(log)}"
        dest = tex.with_suffix(".pdf")
        shutil.copy2(pdf, dest)
        return dest, f"compiled {tex.name} with {cmd[0]}"


# ------------------------------------------------------------------------------------ report
@dataclass
class ReportResult:
    out: Path
    files: list[Path] = field(default_factory=list)
    claims: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    pdf: Path | None = None
    runs_used: dict[str, str] = field(default_factory=dict)  # experiment -> run dir
    skipped_figures: list[str] = field(default_factory=list)
    all_passed: bool = False  # at least one claim was checked and every checked claim passed


def _eps_of(rs: RunSet, *exps: str) -> float:
    for e in exps:
        if e in rs.by_experiment:
            return rs.by_experiment[e].eps
    return 0.1


def _pairs_table(run: RunData, max_points: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(t, D[k, p] for ordered pairs p = (i, j), i != j row-major, n) of a run, thinned."""
    n = run.n_robots
    steps = run.steps["step"].cast(pl.Int64).to_numpy()
    t_all = run.t
    lf = run.distances()
    if n is None:
        n = int(lf.select(pl.max_horizontal(pl.col("i").max(), pl.col("j").max())).collect().item()) + 1
    n_series = n * (n - 1)
    rows = min(max_points, max(2, AXIS_POINT_BUDGET // max(1, n_series)))
    idx = thin_indices(steps.size, rows)
    keep = steps[idx]
    df = (
        lf.filter(pl.col("step").cast(pl.Int64).is_in(keep.tolist()))
        .select(pl.col("step").cast(pl.Int64), pl.col("i").cast(pl.Int64), pl.col("j").cast(pl.Int64),
                pl.col("distance").cast(pl.Float64))
        .collect()
    )
    pos = {int(s): k for k, s in enumerate(keep)}
    sym = np.full((keep.size, n, n), np.nan)
    if df.height:
        k = np.array([pos[int(s)] for s in df["step"].to_numpy()], dtype=int)
        i, j, d = df["i"].to_numpy(), df["j"].to_numpy(), df["distance"].to_numpy()
        sym[k, i, j] = d
        sym[k, j, i] = d
    off = ~np.eye(n, dtype=bool)
    return t_all[idx], sym[:, off], n  # boolean mask flattens row-major: (0,1),(0,2),...,(1,0),(1,2),...


def build_report(
    runs: Sequence[Path] | Path, out: Path, *, pdf: bool = False, png: bool = True,
    max_points: int = MAX_POINTS,
) -> ReportResult:
    """Write data/*.csv, fig_*.tex, figures.tex, fig_*.png, summary.md/.csv (and figures.pdf) to ``out``."""
    out = Path(out)
    (out / "data").mkdir(parents=True, exist_ok=True)
    rs = load_runs(runs)
    res = ReportResult(out=out, notes=list(rs.notes))
    ex = rs.by_experiment
    res.runs_used = {e: str(r.path) for e, r in sorted(ex.items())}
    unknown = sorted(set(ex) - set(PAPER_EXPERIMENTS))
    if unknown:
        res.notes.append(f"completed runs outside the paper set (not plotted): {', '.join(unknown)}")

    def wrote(p: Path) -> Path:
        res.files.append(p)
        return p

    panels: list[_Panel] = []
    missing_by_fig: dict[str, list[str]] = {"consensus": [], "disgregative": [], "coverage": []}

    def skip(fig: str, what: str, exps: Sequence[str]) -> None:
        absent = [e for e in exps if e not in ex]
        msg = f"figure {what} skipped: no completed run of {', '.join(absent)}"
        res.notes.append(msg)
        res.skipped_figures.append(what)
        missing_by_fig[fig].append(what)

    def partial(what: str, exp: str) -> None:
        res.notes.append(f"figure {what}: no completed run of {exp}; its column is nan and not plotted")

    def eps_line(e: float) -> tuple[float, str, str]:
        return (e, f"$\\epsilon = {_fmt(e)}$", f"$\\epsilon = {_fmt(e)}$")

    xlim = (0.0, 20.0)

    # --- consensus lambda2 (fig:consensus_lambda_2)
    exps = ("consensus_global", "consensus_none")
    if any(e in ex for e in exps):
        series = []
        for e in exps:
            r = ex.get(e)
            if r is None:
                partial("consensus_lambda_2", e)
            series.append((r.t, [r.col("lambda2")]) if r else (None, None))
        t, ys = _align_present(series, max_points)
        _write_csv(wrote(out / "data" / "consensus_lambda_2_all.csv"), ["lambda2_h", "lambda2_no_h", "t"],
                   [*ys, t])
        p = _Panel(
            name="consensus_lambda_2", figure="consensus",
            subcaption=r"Value of $\conn$ for: \color{color1}\ding{110} \color{black}$h(x)$ \\ enabled, "
                       r"\color{color6}\ding{110} \color{black}$h(x)$ disabled.",
            label="fig:consensus_lambda_2", ylabel_tex=r"$\conn$ ", ylabel_mpl=r"$\lambda_2$",
            ylim=(-0.1, 1.05), xlim=xlim, yticks=(0, 0.5, 1), x_index=2, legend_pos="north west",
            ref_line=eps_line(_eps_of(rs, *exps)),
            series=[
                _Series("consensus_lambda_2_all.csv", 0, "h(x) enabled", "color1", 1.4,
                        "consensus_global" in ex),
                _Series("consensus_lambda_2_all.csv", 1, "h(x) disabled", "color6", 1.4,
                        "consensus_none" in ex),
            ],
        )
        p.t, p.ys = t, [y for y, s in zip(ys, p.series, strict=True) if s.present]
        p.title_mpl = "lambda2: h(x) enabled (blue), disabled (green)"
        panels.append(p)
    else:
        skip("consensus", "consensus_lambda_2", exps)

    # --- consensus distances (fig:consensus_distance)
    if "consensus_global" in ex:
        r = ex["consensus_global"]
        try:
            t, D, n = _pairs_table(r, max_points)
        except Exception as exc:
            res.notes.append(f"figure consensus_distance skipped: cannot read distances.parquet of "
                             f"{r.run_id} ({exc})")
            res.skipped_figures.append("consensus_distance")
            missing_by_fig["consensus"].append("consensus_distance")
        else:
            header = [f"d_{i}_{j}" for i in range(n) for j in range(n) if i != j] + ["t"]
            _write_csv(wrote(out / "data" / "consensus_distance.csv"), header, [*D.T, t])
            if n * (n - 1) != 72:
                res.notes.append(f"consensus_global has N={n}: consensus_distance.csv has {n * (n - 1)} "
                                 f"distance columns (the paper's N=9 gives 72), t at index {n * (n - 1)}")
            p = _Panel(
                name="consensus_distance", figure="consensus",
                subcaption="Distance between the neighboring robots.", label="fig:consensus_distance",
                ylabel_tex=r"$d_{i,j}$ [\si{\m}]", ylabel_mpl=r"$d_{i,j}$ [m]", ylim=(0, 16), xlim=xlim,
                yticks=(0, 5, 10, 15), x_index=n * (n - 1), series=[],
                ref_line=(r.d_min, f"$d_{{min}} = {_fmt(r.d_min)}$", f"$d_{{min}} = {_fmt(r.d_min)}$"),
                foreach=("consensus_distance.csv", n * (n - 1)),
            )
            p.t, p.ys = t, list(D.T)
            p.title_mpl = "distances d_ij, h(x) enabled"
            panels.append(p)
    else:
        skip("consensus", "consensus_distance", ("consensus_global",))

    # --- disgregative (fig:disgregative_4_lambda_2, fig:disgregative_40)
    for e, lim, ticks, sub, lab in (
        ("disgregative_4", (-0.05, 0.35), (0, 0.1, 0.2, 0.3), r"$N = 4$, $\conn(x(0)) < \epsilon$. ",
         "fig:disgregative_4_lambda_2"),
        ("disgregative_40", (-0.5, 4.5), (0, 2, 4), r"$N = 40$, $\conn(x(0)) > \epsilon$.",
         "fig:disgregative_40"),
    ):
        if e not in ex:
            skip("disgregative", f"{e}_lambda_2", (e,))
            continue
        r = ex[e]
        idx = thin_indices(r.steps.height, max_points)
        t, lam = r.t[idx], r.col("lambda2")[idx]
        _write_csv(wrote(out / "data" / f"{e}_lambda_2.csv"), ["lambda2", "t"], [lam, t])
        p = _Panel(
            name=f"{e}_lambda_2", figure="disgregative", subcaption=sub, label=lab,
            ylabel_tex=r"$\conn$", ylabel_mpl=r"$\lambda_2$",
            ylim=lim, xlim=xlim, yticks=ticks, x_index=1, ref_line=eps_line(r.eps),
            series=[_Series(f"{e}_lambda_2.csv", 0, e, "color1", 1.4, True)],
        )
        p.t, p.ys = t, [lam]
        p.title_mpl = f"lambda2, N = {r.n_robots or e.rsplit('_', 1)[-1]}"
        panels.append(p)

    # --- coverage (fig:coverage_lambda_2, fig:coverage_HC)
    exps = ("coverage_global", "coverage_local")
    if any(e in ex for e in exps):
        series = []
        for e in exps:
            r = ex.get(e)
            if r is None:
                partial("coverage", e)
            series.append((r.t, [r.col("lambda2"), r.col("locational_cost")]) if r else (None, None))
        t, ys = _align_present(series, max_points, width=2)
        _write_csv(wrote(out / "data" / "coverage_all.csv"),
                   ["lambda2_h", "H_h", "lambda2_h_local", "H_h_local", "t"], [*ys, t])
        g, loc = "coverage_global" in ex, "coverage_local" in ex
        p1 = _Panel(
            name="coverage_lambda_2", figure="coverage", subcaption=r"Value of $\conn$.",
            label="fig:coverage_lambda_2", ylabel_tex=r"$\conn$", ylabel_mpl=r"$\lambda_2$",
            ylim=(-0.5, 3.5), xlim=xlim, yticks=(0, 1, 2, 3), x_index=4,
            ref_line=eps_line(_eps_of(rs, *exps)),
            series=[_Series("coverage_all.csv", 0, "h(x)", "color1", 1.4, g),
                    _Series("coverage_all.csv", 2, "h_local", "color6", 1.4, loc)],
        )
        p1.t, p1.ys = t, [y for y, ok in ((ys[0], g), (ys[2], loc)) if ok]
        p1.title_mpl = "lambda2: h(x) (blue), h_local (green)"
        p2 = _Panel(
            name="coverage_HC", figure="coverage", subcaption=r"Value of $H(x)$.", label="fig:coverage_HC",
            ylabel_tex="HC", ylabel_mpl="HC", ylim=(0, 9), xlim=xlim, yticks=None, x_index=4,
            series=[_Series("coverage_all.csv", 1, "h(x)", "color1", 0.8, g),
                    _Series("coverage_all.csv", 3, "h_local", "color6", 0.8, loc)],
        )
        p2.t, p2.ys = t, [y for y, ok in ((ys[1], g), (ys[3], loc)) if ok]
        p2.title_mpl = "locational cost H: h(x) (blue), h_local (green)"
        panels += [p1, p2]
    else:
        skip("coverage", "coverage_lambda_2", exps)
        skip("coverage", "coverage_HC", exps)

    # --- TeX files
    groups: dict[str, list[_Panel]] = {}
    for p in panels:
        groups.setdefault(p.figure, []).append(p)
        (out / f"fig_{p.name}.tex").write_text(_panel_tex(p))
        wrote(out / f"fig_{p.name}.tex")
    for fig, ps in groups.items():
        (out / f"fig_{fig}.tex").write_text(_figure_tex(ps))
        wrote(out / f"fig_{fig}.tex")
    (out / "figures.tex").write_text(_figures_tex(groups, missing_by_fig))
    wrote(out / "figures.tex")

    # --- PNG previews
    if png:
        titles = {"consensus": "Consensus (fig:consensus)", "disgregative": "Disconnecting u_des "
                  "(fig:disgregative)", "coverage": "Coverage (fig:coverage)"}
        for fig, ps in groups.items():
            _png(wrote(out / f"fig_{fig}.png"), ps, titles[fig])
        snaps = [
            (e, t, cap)
            for e, t, cap in (
                ("consensus_global", 0.0, "consensus, t = 0 s"),
                ("consensus_none", -1.0, "h(x) disabled: first disconnection"),
                ("consensus_global", 20.0, "t = 20 s, h(x) enabled"),
                ("coverage_global", 20.0, "coverage, h(x), t = 20 s"),
                ("coverage_local", 20.0, "coverage, h_local, t = 20 s"),
            )
            if e in ex and (ex[e].path / "robots.parquet").exists()
        ]
        if snaps:
            _snapshots_png(wrote(out / "fig_snapshots.png"), [(ex[e], t, c) for e, t, c in snaps])

    # --- claims
    res.claims = claims_from_runs(rs, res.notes)
    res.all_passed = bool(res.claims) and all(c["pass"] for c in res.claims)
    _write_summary(out, res, rs)
    wrote(out / "summary.csv")
    wrote(out / "summary.md")

    # --- PDF
    if pdf:
        res.pdf, msg = compile_latex(out / "figures.tex")
        res.notes.append(msg)
        if res.pdf is not None:
            wrote(res.pdf)
            _write_summary(out, res, rs)  # record the compile outcome in summary.md too
    return res


def _align_present(
    series: list[tuple[np.ndarray | None, list[np.ndarray] | None]], max_points: int, width: int = 1
) -> tuple[np.ndarray, list[np.ndarray]]:
    """align_on_t over the runs present; a missing run contributes ``width`` all-nan columns."""
    present = [(t, ys) for t, ys in series if t is not None]
    t, ys = align_on_t(present, max_points)
    it = iter(ys)
    cols: list[np.ndarray] = []
    for tt, yy in series:
        if tt is None:
            cols += [np.full(t.size, np.nan) for _ in range(width)]
        else:
            cols += [next(it) for _ in yy]
    return t, cols


def _fmt_val(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


def _write_summary(out: Path, res: ReportResult, rs: RunSet) -> None:
    rows = [{k: c[k] for k in SUMMARY_COLUMNS} for c in res.claims]
    df = pl.DataFrame(rows, schema={"claim": pl.String, "experiment": pl.String, "value": pl.Float64,
                                    "threshold": pl.Float64, "pass": pl.Boolean})
    df.write_csv(out / "summary.csv", float_precision=None)
    md = ["# conncbf report: paper claims", ""]
    n_pass = sum(c["pass"] for c in res.claims)
    md.append(f"**{n_pass}/{len(res.claims)} claims pass** "
              f"({'all passed' if res.all_passed else 'NOT all passed'}).")
    md += ["", "| claim | experiment | value | threshold | pass | detail |", "|---|---|---|---|---|---|"]
    for c in res.claims:
        md.append(f"| {c['claim']} | {c['experiment']} | {_fmt_val(c['value'])} | {_fmt_val(c['threshold'])} "
                  f"| {'PASS' if c['pass'] else '**FAIL**'} | {c.get('detail', '')} |")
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
