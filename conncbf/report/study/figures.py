"""A study's figures: one figure per time series of :data:`~.runs.SERIES` (λ2, min distance, H) with
one panel per value of the swept keys other than ``controller``, and the strip plot of the main
scalar; each as data/*.csv + fig_study_*.tex (pgfplots) + fig_study_*.png.

What a panel draws per controller, by the number n of runs in it:

* n >= :data:`SMALL_N`: the mean over seeds and its 95 % t-interval, intersected with the
  quantity's range (λ2, distances and H are >= 0: the interval of a mean that cannot be negative
  keeps its coverage when cut at 0);
* n < :data:`SMALL_N`: every run as its own line -- a t-interval from 2-4 runs is mostly the
  t quantile (12.7 at n = 2) and says little.

The legend gives n either way; the ε (λ2) and d_min (min distance, when > 0) of the panel's runs
are dashed red reference lines.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
from scipy import stats as sps

from conncbf.report import files
from conncbf.report.latex import Input, figure_env, tex_escape
from conncbf.report.mpl import STYLE, finish, panel_grid, ref_line
from conncbf.report.pgfplots import axis, band, fmt, hline, table_plot
from conncbf.report.result import Report
from conncbf.report.series import GRID_CAP, align_on_t, decimate_indices
from conncbf.report.study.runs import SERIES, StudyRun
from conncbf.report.study.tables import UNITS
from conncbf.report.style import COLORS, controller_color

#: fewer runs than this in a panel: every run drawn, no interval (and a warning in summary.md)
SMALL_N = 5
LEVEL = 0.95
#: rows of a study figure CSV (see conncbf.report.series.decimate_indices)
MAX_ROWS = 1200
T_TEX, T_MPL = r"t [\si{\second}]", "t [s]"


def curves(rs: list[StudyRun], col: str, lower: float) -> tuple[np.ndarray, dict[str, np.ndarray], str, int] | None:
    """The t grid, the columns a panel draws for one controller's runs (see the module docstring),
    keyed ``mean``/``lo``/``hi`` (``"band"``) or ``seed<k>`` (``"runs"``), the kind and n (the runs
    with the column); None when no run has the column. The runs are joined on t by :func:`conncbf.report.series.align_on_t` (every row), up to
    the shortest run's end."""
    rs = [r for r in rs if np.any(np.isfinite(r.series[col]))]
    if not rs:
        return None
    grid, ys = align_on_t([(r.series["t"], [r.series[col]]) for r in rs], GRID_CAP)
    keep = grid <= min(float(r.series["t"][-1]) for r in rs) + 1e-12
    grid, ys = grid[keep], [y[keep] for y in ys]
    if len(ys) < SMALL_N:
        return grid, {f"seed{r.seed}": y for r, y in zip(rs, ys, strict=True)}, "runs", len(ys)
    a = np.asarray(ys)
    mean = a.mean(axis=0)
    half = sps.t.ppf(0.5 + LEVEL / 2, a.shape[0] - 1) * a.std(axis=0, ddof=1) / math.sqrt(a.shape[0])
    return grid, {"mean": mean, "lo": np.maximum(mean - half, lower), "hi": mean + half}, "band", len(ys)


def _panels(groups: dict[tuple[str, ...], list[StudyRun]], keys: list[str]) -> dict[tuple[str, ...], dict[str, list[StudyRun]]]:
    """Panel (the swept keys other than controller) -> controller -> runs."""
    ci = keys.index("controller") if "controller" in keys else None
    out: dict[tuple[str, ...], dict[str, list[StudyRun]]] = {}
    for gk, rs in groups.items():
        rest = gk if ci is None else gk[:ci] + gk[ci + 1:]
        ctrl = rs[0].controller if ci is None else gk[ci]
        out.setdefault(rest, {}).setdefault(ctrl, []).extend(rs)
    return out


def _label(keys: list[str], vals: tuple[str, ...]) -> str:
    return ", ".join(f"{k}={v}" for k, v in zip(keys, vals)) or "all runs"


def refs(rs: Iterable[StudyRun], ref: str | None) -> list[tuple[float, str, str]]:
    """The panel's reference lines: (value, TeX legend, matplotlib legend) per distinct ε / d_min > 0."""
    if ref is None:
        return []
    vals = sorted({r.eps if ref == "eps" else r.d_min for r in rs})
    sym = ("\\epsilon", "ε") if ref == "eps" else ("d_{min}", "d_min")
    return [(v, f"${sym[0]} = {fmt(v)}$", f"{sym[1]} = {fmt(v)}") for v in vals if ref == "eps" or v > 0]


def legend(c: str, kind: str, n: int) -> str:
    return f"{c}: mean, {LEVEL:.0%} CI (n = {n})" if kind == "band" else f"{c}: each run (n = {n})"


def write_figures(res: Report, png: bool) -> list[list[str]]:
    """Every study figure of ``res.study`` into ``res.out``; returns their figures.tex environments."""
    assert res.study is not None
    keys = res.study.group_keys
    other = [k for k in keys if k != "controller"]
    panels = _panels(res.study.groups, keys)
    envs: list[list[str]] = []
    for col, ylab_tex, ylab_mpl, stem, lower, ref in SERIES:
        blocks, drawn = [], []
        for pi, (rest, ctrl) in enumerate(panels.items()):
            runs = [r for rs in ctrl.values() for r in rs]
            got = {c: g for c, rs in ctrl.items() if (g := curves(rs, col, lower)) is not None}
            if not got:
                continue
            # one grid per panel: the controllers' grids joined on t (identical for one sweep's runs)
            grid, joined = align_on_t([(g[0], list(g[1].values())) for g in got.values()], GRID_CAP)
            it = iter(joined)
            cols = {f"{c}_{k}": next(it) for c, g in got.items() for k in g[1]}
            lines = [(c, g[2], g[3], list(g[1])) for c, g in got.items()]
            idx = decimate_indices(list(cols.values()), MAX_ROWS)
            name = f"study_{stem}_{pi}.csv"
            res.files.append(files.write_columns(res.out / "data" / name, ["t", *cols],
                                                 [grid[idx], *(v[idx] for v in cols.values())]))
            title = _label(other, rest)
            x1 = float(grid[-1])
            rl = refs(runs, ref)
            body: list[str] = []
            for v, tex, _ in rl:
                body += [*hline(v, 0.0, x1, "0.8pt", "red, dashed"), f"\\addlegendentry{{{tex}}}"]
            for c, kind, n, ks in lines:
                color = controller_color(c)
                if kind == "band":
                    body += band(f"{c}{pi}", color, name, "t", f"{c}_lo", f"{c}_hi")
                    body.append(table_plot(f"{color}, line width=0.8pt", name, "t", f"{c}_mean"))
                else:
                    for k, key in enumerate(ks):
                        body.append(table_plot(f"{color}, line width=0.6pt{', forget plot' if k else ''}",
                                               name, "t", f"{c}_{key}"))
                body.append(f"\\addlegendentry{{{tex_escape(legend(c, kind, n))}}}")
            opts = ["height=4.6cm, width=5.6cm", f"title={{\\scriptsize {tex_escape(title)}}}", f"xlabel={{{T_TEX}}}",
                    f"ylabel={{{ylab_tex}}}", f"xmin=0, xmax={fmt(x1)}", r"legend style={font=\tiny}",
                    "legend pos=north east", r"tick label style={font=\scriptsize}"]
            blocks.append(axis(opts, body))
            drawn.append((title, grid[idx], {k: v[idx] for k, v in cols.items()}, lines, rl))
        if not blocks:
            continue
        fname = f"fig_study_{stem}.tex"
        res.files.append(files.write_text(res.out / fname, "\n".join(blocks)))
        caption = (f"{ylab_tex} over time per controller: with {SMALL_N} or more runs the mean over seeds and "
                   f"its {LEVEL * 100:.0f}\\,\\% t-interval (cut at the quantity's lower bound {fmt(lower)}); with fewer, "
                   "every run. n in the legend" + ("; dashed red: the runs' reference value." if ref else "."))
        envs.append(figure_env([Input(fname)], caption))
        if png:
            res.files.append(files.save_figure(bands_png(drawn, ylab_mpl), res.out / f"fig_study_{stem}.png"))
    strip = _strip(res, panels, other, png)
    if strip:
        envs.append(strip)
    passage = passage_snapshots(res, [r for rs in res.study.groups.values() for r in rs], png)
    if passage:
        envs.append(passage)
    return envs


def bands_png(panels: list, ylabel: str) -> Any:
    fig, axes = panel_grid(len(panels), 3)
    for ax, (title, t, cols, lines, rl) in zip(axes, panels, strict=True):
        for v, _, lab in rl:
            ref_line(ax, v, float(t[0]), float(t[-1]), lab, dashed=True)
        for c, kind, n, ks in lines:
            rgb = COLORS[controller_color(c)]
            if kind == "band":
                ax.fill_between(t, cols[f"{c}_lo"], cols[f"{c}_hi"], color=rgb, alpha=0.2, lw=0)
                ax.plot(t, cols[f"{c}_mean"], color=rgb, lw=1.0, label=legend(c, kind, n))
            else:
                for k, key in enumerate(ks):
                    ax.plot(t, cols[f"{c}_{key}"], color=rgb, lw=0.7, label=None if k else legend(c, kind, n))
        finish(ax, T_MPL, ylabel, title)
    return fig


def _main_metric(runs: Iterable[StudyRun]) -> str:
    return "final_H" if any(r.scalars.get("final_H") is not None for r in runs) else "min_lambda2"


def _strip(res: Report, panels: dict, other: list[str], png: bool) -> list[str] | None:
    """Strip plot of the main scalar (final H for coverage, else min λ2) per controller x other key."""
    split = other[0] if other else None  # the panel key (e.g. task); the rest go on the x axis
    by_panel: dict[str, list[tuple[str, str, list[StudyRun]]]] = {}
    for rest, ctrl in panels.items():
        pk = rest[0] if split else "all"
        xk = _label(other[1:], rest[1:]) if split else ""
        for c, rs in ctrl.items():
            by_panel.setdefault(pk, []).append((xk, c, rs))
    blocks, mpl_panels = [], []
    for pi, (pk, cells) in enumerate(sorted(by_panel.items())):
        metric = _main_metric(r for _, _, rs in cells for r in rs)
        name = f"study_strip_{pi}.csv"
        cats = [f"{c} {xk}".strip() for xk, c, _ in cells]
        rows = [{"x": xi, "value": float(v), "controller": c, "category": cats[xi]}
                for xi, (_, c, rs) in enumerate(cells) for r in rs
                if (v := r.scalars.get(metric)) is not None and math.isfinite(v)]
        res.files.append(files.write_rows(res.out / "data" / name, rows, ["x", "value", "controller", "category"]))
        body = [f"\\addplot [only marks, mark=*, mark size=1pt, {controller_color(c)}] "
                f"table [x=x, y=value, col sep=comma, restrict expr to domain={{\\thisrow{{x}}}}{{{xi}:{xi}}}] "
                f"{{data/{name}}};" for xi, (_, c, _) in enumerate(cells)]
        ptitle = f"{split or ''} {pk}".strip()
        unit = tex_escape(UNITS[metric]).replace(r"\^{}2", "$^2$")
        opts = ["height=5cm, width=12cm", f"title={{\\scriptsize {tex_escape(ptitle)}}}",
                f"ylabel={{{tex_escape(metric)} [{unit}]}}",
                f"xtick={{{','.join(str(i) for i in range(len(cats)))}}}",
                f"xticklabels={{{','.join('{' + tex_escape(c) + '}' for c in cats)}}}",
                r"x tick label style={rotate=45, anchor=east, font=\tiny}", r"tick label style={font=\scriptsize}",
                f"xmin=-0.5, xmax={len(cats) - 0.5}"]
        blocks.append(axis(opts, body))
        mpl_panels.append((ptitle, metric, cells))
    if not blocks:
        return None
    res.files.append(files.write_text(res.out / "fig_study_strip.tex", "\n".join(blocks)))
    if png:
        res.files.append(files.save_figure(strip_png(mpl_panels), res.out / "fig_study_strip.png"))
    return figure_env([Input("fig_study_strip.tex")],
                      "Main scalar per run (final $H$ for coverage, else min $\\lambda_2$), one dot per seed, "
                      "per controller and swept key.")


def strip_png(panels: list) -> Any:
    w, h = STYLE["panel_size"]
    fig, axes = panel_grid(len(panels), 1, (w * 1.6, h))
    rng = np.random.default_rng(0)
    for ax, (title, metric, cells) in zip(axes, panels, strict=True):
        labels = []
        for xi, (xk, c, rs) in enumerate(cells):
            v = np.asarray([r.scalars.get(metric) for r in rs if r.scalars.get(metric) is not None], float)
            if v.size:
                ax.boxplot([v], positions=[xi], widths=0.5, showfliers=False)
                ax.scatter(xi + rng.uniform(-0.15, 0.15, v.size), v, s=8, color=COLORS[controller_color(c)], zorder=3)
            labels.append(f"{c} {xk}".strip())
        ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right", fontsize=STYLE["tick_size"])
        finish(ax, "", f"{metric} [{UNITS[metric]}]", title)
    return fig


__all__ = ["LEVEL", "SMALL_N", "curves", "refs", "write_figures"]


#: the passage snapshots: these fractions of the horizon
PASSAGE_TIMES = (0.0, 0.35, 1.0)


def passage_snapshots(res: Report, rs: list[StudyRun], png: bool) -> list[str] | None:
    """Snapshots of one global and one local run through the same gap (robots, edges within R,
    trails, the wall) at :data:`PASSAGE_TIMES` of the horizon, PGF + PNG: the narrowest gap both
    controllers ran, the deepest channel (``world.depth``), the largest team, the smallest seed
    both ran. None without such a pair."""
    from conncbf.report.loading import read_runs
    from conncbf.report.paper.figures import snapshot_tex, snapshots
    from conncbf.report.paper.tables import snapshot

    def world(r: StudyRun) -> dict:
        return (r.manifest.get("config") or {}).get("world") or {}

    def n(r: StudyRun) -> int:
        return int(((r.manifest.get("config") or {}).get("robots") or {}).get("n", 0))

    cand = [r for r in rs if world(r).get("name") == "passage" and r.controller in ("global", "local")
            and (r.path / "robots.parquet").exists()]
    by: dict[tuple[float, float, int, int], dict[str, StudyRun]] = {}
    for r in cand:
        key = (float(world(r).get("gap", 0.0)), -float(world(r).get("depth", 0.0)), -n(r), r.seed)
        by.setdefault(key, {})[r.controller] = r
    pairs = sorted(k for k, v in by.items() if {"global", "local"} <= set(v))
    if not pairs:
        return None
    key = pairs[0]
    chosen = by[key]
    where = f"gap {key[0]:g} m" + (f", channel {-key[1]:g} m long" if key[1] else "")
    inputs: list[Input] = []
    snaps = []
    for ctrl in ("global", "local"):
        (data,), _ = read_runs([chosen[ctrl].path])
        T = float(data.t[-1])
        for k, f in enumerate(PASSAGE_TIMES):
            s = snapshot(data, f * T, f"{ctrl}, {where}")
            snaps.append(s)
            name = f"fig_study_passage_{ctrl}_{k}.tex"
            res.files.append(files.write_text(res.out / name, snapshot_tex(s)))
            inputs.append(Input(name, f"{ctrl}, t = {s.t:.1f} s"))
    if png:
        res.files.append(files.save_figure(snapshots(snaps), res.out / "fig_study_passage.png"))
    caption = (f"The passage: one global and one local run through the same gap ({key[0]:g} m free"
               + (f", a channel {-key[1]:g} m long" if key[1] else "") + f"), N = {-key[2]}, "
               f"seed {key[3]}: robots, edges within R, trails and the wall at "
               f"{', '.join(f'{f:g}' for f in PASSAGE_TIMES)} of the horizon.")
    return figure_env(inputs, caption, "fig:passage", "0.32")
