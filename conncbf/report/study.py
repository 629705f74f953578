"""The study report: ``conncbf report`` on any set of runs that is not (only) the paper set.

Pipeline: completed runs (:func:`conncbf.report.loading.discover`) -> the swept keys (``sweep.json``
overrides and the hive path ``key=value/...``; for loose runs, the config keys whose values differ)
-> groups (every swept key except ``seed``) -> per-run scalars
(:func:`conncbf.pipeline.metrics.metrics`, the one metrics entry point) -> per-group statistics,
paired controller comparisons matched by seed, rates with Wilson intervals and the safety verdict
(:mod:`conncbf.report.stats`) -> ``summary.md`` / ``summary.csv`` / ``pairs.csv`` / ``rates.csv``,
band figures (PGF + CSV data + PNG) and ``figures.tex``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from scipy import stats as sps

from conncbf.pipeline.metrics import deadlock_time, frame_columns, metrics
from conncbf.report import stats

#: (metric, unit, lower is better, label) -- the per-run scalars of a study, in table order
METRICS: tuple[tuple[str, str, bool, str], ...] = (
    ("final_H", "m^2", True, "final H"),
    ("min_lambda2", "1", False, "min λ2"),
    ("final_lambda2", "1", False, "final λ2"),
    ("time_below_eps", "s", True, "time λ2 < ε"),
    ("time_to_eps_minus_delta", "s", True, "time to ε−δ"),
    ("min_distance", "m", False, "min distance"),
    ("min_distance_margin", "m", False, "min distance − d_min"),
    ("edges_lost", "1", True, "edges lost"),
    ("disconnect_time", "s", False, "disconnection time"),
    ("n_relaxed", "steps", True, "relaxed steps"),
    ("n_infeasible", "steps", True, "infeasible steps"),
    ("max_slack", "1", True, "max slack"),
    ("deadlock_time", "s", True, "deadlock time"),
    ("ms_per_step", "ms", True, "median QP ms/step"),
)
UNITS = {m: u for m, u, _, _ in METRICS}
LOWER_BETTER = {m: lb for m, _, lb, _ in METRICS}
#: metrics of the paired controller comparison
PAIRED = ("final_H", "min_lambda2", "time_below_eps", "deadlock_time", "ms_per_step")
#: one colour per controller, the same in every figure (PGF names as in latex.PREAMBLE, RGB for mpl)
CONTROLLER_COLORS = {"global": "color1", "local": "color2", "none": "color4", "off": "color5"}
RGB = {"color1": (0, 0.447, 0.741), "color2": (0.85, 0.325, 0.098), "color4": (0.494, 0.184, 0.556),
       "color5": (0.466, 0.674, 0.188), "color3": (0.929, 0.694, 0.125)}
#: time series of the band figures: (steps column, y label TeX, y label mpl, file stem)
SERIES = (("lambda2", r"$\lambda_2$ [1]", "λ2 [1]", "lambda2"),
          ("min_distance", r"min distance [\si{\meter}]", "min distance [m]", "min_distance"),
          ("locational_cost", r"$H(x)$ [\si{\meter\squared}]", "H(x) [m²]", "H"))
GRID_POINTS = 300


@dataclass
class StudyRun:
    path: Path
    manifest: dict[str, Any]
    keys: dict[str, str]  # swept key -> value (as text)
    scalars: dict[str, Any]
    verdict: dict[str, Any]
    series: dict[str, np.ndarray]  # t and SERIES columns

    @property
    def seed(self) -> int:
        return int((self.manifest.get("config") or {}).get("seed", 0))

    @property
    def controller(self) -> str:
        return str(((self.manifest.get("config") or {}).get("controller") or {}).get("name", "?"))


@dataclass
class StudyResult:
    out: Path
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    pdf: Path | None = None
    group_keys: list[str] = field(default_factory=list)
    groups: dict[tuple[str, ...], list[StudyRun]] = field(default_factory=dict)
    table: list[dict[str, Any]] = field(default_factory=list)
    pairs: list[dict[str, Any]] = field(default_factory=list)
    rates: list[dict[str, Any]] = field(default_factory=list)
    claims: list[dict[str, Any]] = field(default_factory=list)
    all_passed: bool = True  # a study checks no claim of the paper: the report itself is the product
    study: bool = True


# --- swept keys --------------------------------------------------------------------------------

def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}{k}."))
    else:
        out[prefix[:-1]] = d
    return out


def _text(v: Any) -> str:
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return json.dumps(v) if isinstance(v, (list, dict, bool)) or v is None else str(v)


def _sweep_keys(path: Path) -> list[str]:
    """Keys swept by the ``sweep.json`` at or above ``path`` (the overrides with a sweep)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    for p in (path, *path.parents):
        f = p / "sweep.json"
        if f.is_file():
            try:
                ov = json.loads(f.read_text()).get("overrides", [])
                parsed = OverridesParser.create().parse_overrides(overrides=list(ov))
            except Exception:
                return []
            return [o.get_key_element().lstrip("+~") for o in parsed if o.is_sweep_override()]
    return []


def _hive(path: Path) -> dict[str, str]:
    """``key=value`` parts of a run's path (Hydra's override_dirname subdir)."""
    return {k.lstrip("+~"): v for k, _, v in (p.partition("=") for p in path.parts if "=" in p)}


def _value(m: dict, hive: dict[str, str], key: str) -> str | None:
    flat = _flat({k: v for k, v in (m.get("config") or {}).items() if k != "output"})
    for k in (key, f"{key}.name"):
        if k in flat:
            return _text(flat[k])
    return hive.get(key)


def swept_keys(runs: list[tuple[Path, dict]]) -> list[str]:
    """The keys that vary across ``runs`` ((path, manifest) pairs): from ``sweep.json`` and the
    hive path when present, else every config key (minus ``output``) whose value differs."""
    cands: list[str] = []
    for p, _ in runs:
        for k in [*_sweep_keys(p), *_hive(p)]:
            if k not in cands and not k.startswith("hydra"):
                cands.append(k)
    if not cands:
        flats = [_flat({k: v for k, v in (m.get("config") or {}).items() if k != "output"}) for _, m in runs]
        allk = sorted(set().union(*flats)) if flats else []
        cands = [k for k in allk if len({_text(f.get(k)) for f in flats}) > 1]
        cands = [k[:-5] if k.endswith(".name") else k for k in cands]
    return [k for k in cands if len({_value(m, _hive(p), k) for p, m in runs}) > 1]


# --- loading -----------------------------------------------------------------------------------

def _deadlock(d: Path, steps_t: np.ndarray) -> float | None:
    f = d / "robots.parquet"
    if not f.exists():
        return None
    rb = pl.read_parquet(f).sort(["step", "robot"])
    ucols = [c for c in rb.columns if c.startswith("u") and not c.endswith("_des")]
    dcols = [c for c in rb.columns if c.startswith("u") and c.endswith("_des")]
    if not ucols or not dcols:
        return None
    K = rb["step"].n_unique()
    u = rb.select(ucols).to_numpy().reshape(K, -1)
    ud = rb.select(dcols).to_numpy().reshape(K, -1)
    t = rb.group_by("step", maintain_order=True).agg(pl.col("t").first())["t"].to_numpy()
    return deadlock_time(t, u, ud)


def load_study(paths: Path | str | Iterable[Path | str], notes: list[str]) -> list[StudyRun]:
    """Every completed run below ``paths`` with its swept-key values, scalars and series."""
    from conncbf.report.loading import _read, discover

    dirs = discover(paths)
    datas = [r for r in (_read(d, notes) for d in dirs) if r is not None]
    if not datas:
        return []
    keys = swept_keys([(r.path, r.manifest) for r in datas])
    out = []
    for r in datas:
        cfg = r.config
        f = cfg.get("filter") or {}
        eps, d_min = float(f.get("eps", 0.1)), float(f.get("d_min", 0.0) or 0.0)
        summ = r.manifest.get("summary") or {}
        dl = summ.get("deadlock_time")
        if dl is None:
            dl = _deadlock(r.path, r.t)
        rm = replace(metrics(frame_columns(r.steps), eps, d_min), deadlock_time=dl)
        hive = _hive(r.path)
        kv = {k: _value(r.manifest, hive, k) or "?" for k in keys}
        series = {"t": r.t, **{c: r.col(c) for c, *_ in SERIES}}
        out.append(StudyRun(r.path, r.manifest, kv, rm.as_dict(), rm.verdict(), series))
    return out


# --- paper experiments with a changed config ---------------------------------------------------

def paper_differences(paths: Path | str | Iterable[Path | str]) -> dict[str, list[str]]:
    """``{run dir: [differing config keys]}`` for completed runs named as a paper experiment whose
    science config differs from the stored experiment (``paper=<name>`` composed)."""
    from conncbf.paper import EXPERIMENTS
    from conncbf.pipeline.config import compose_many, science_dict
    from conncbf.report.loading import _read, discover

    # a run written by the runner records its overrides; manifests without them (fabricated or
    # hand-written) carry no composed config to compare against and are taken as named
    runs = [r for r in (_read(d, []) for d in discover(paths))
            if r is not None and r.experiment in EXPERIMENTS and "overrides" in r.manifest]
    names = sorted({r.experiment for r in runs})
    if not names:
        return {}
    ref = {n: _flat(science_dict(c)) for n, c in zip(names, compose_many([[f"paper={n}"] for n in names]))}
    out = {}
    for r in runs:
        got = _flat({k: v for k, v in r.config.items() if k != "output"})
        want = ref[r.experiment]
        diff = sorted(k for k in set(got) | set(want) if _text(got.get(k)) != _text(want.get(k)))
        if diff:
            out[str(r.path)] = diff
    return out


def is_paper_set(paths: Path | str | Iterable[Path | str]) -> tuple[bool, list[str]]:
    """(only unmodified paper experiments?, notes flagging modified ones)."""
    from conncbf.paper import EXPERIMENTS
    from conncbf.report.loading import _read, discover

    runs = [r for r in (_read(d, []) for d in discover(paths)) if r is not None]
    if not runs:
        return True, []
    if any(r.experiment not in EXPERIMENTS for r in runs):
        return False, []
    diffs = paper_differences(paths)
    notes = [f"{Path(p).name}: named {json.dumps(_read(Path(p), []).experiment)} but differs from the stored "
             f"experiment in {', '.join(k)}: reported as a study, not as the paper's figure"
             for p, k in diffs.items()]
    return not diffs, notes


# --- statistics --------------------------------------------------------------------------------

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


def paired_table(groups: dict[tuple[str, ...], list[StudyRun]], keys: list[str]) -> list[dict[str, Any]]:
    """Groups that differ only in ``controller``, matched by seed: A - B per metric of PAIRED."""
    if "controller" not in keys:
        return []
    ci = keys.index("controller")
    others = [k for k in keys if k != "controller"]
    by_rest: dict[tuple[str, ...], dict[str, list[StudyRun]]] = {}
    for gk, rs in groups.items():
        rest = gk[:ci] + gk[ci + 1:]
        by_rest.setdefault(rest, {})[gk[ci]] = rs
    order = [c for c in CONTROLLER_COLORS if any(c in v for v in by_rest.values())]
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
    """Per group: any violation (h or d_min), a start outside C (lambda2(0) < eps: the guarantee
    there is the approach from below), any relaxed step, disconnection, solver failure, verdict ok
    -- each as k/n with its Wilson interval."""
    rows = []
    tests = {
        "violation": lambda r: not (r.verdict["h_held"] and r.verdict["d_min_held"]),
        "starts_outside_C": lambda r: not r.verdict.get("starts_in_C", True),
        "relaxed": lambda r: r.verdict["relaxed_steps"] > 0,
        "disconnected": lambda r: r.scalars.get("disconnect_time") is not None,
        "solver_failure": lambda r: r.verdict["solver_failures"] > 0,
        "verdict_ok": lambda r: r.verdict["ok"],
    }
    for gk, rs in groups.items():
        for name, f in tests.items():
            rows.append({**dict(zip(keys, gk)), "event": name, **stats.wilson(sum(bool(f(r)) for r in rs), len(rs))})
    return rows


# --- figures -----------------------------------------------------------------------------------

def _bands(rs: list[StudyRun], col: str, n: int = GRID_POINTS) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Mean and 95 % t-interval of the mean across runs of ``col`` on a common t grid."""
    T = min(float(r.series["t"][-1]) for r in rs)
    grid = np.linspace(0.0, T, n)
    ys = []
    for r in rs:
        y = r.series[col]
        if np.all(~np.isfinite(y)):
            continue
        ys.append(np.interp(grid, r.series["t"], y))
    if not ys:
        return None
    a = np.asarray(ys)
    mean = a.mean(axis=0)
    if a.shape[0] > 1:
        half = sps.t.ppf(0.975, a.shape[0] - 1) * a.std(axis=0, ddof=1) / math.sqrt(a.shape[0])
    else:
        half = np.zeros_like(mean)
    return grid, mean, mean - half, mean + half


def _fmtn(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.6g}"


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


def _tex(s: str) -> str:
    s = s.replace("_", r"\_").replace("%", r"\%").replace("&", r"\&").replace("#", r"\#")
    return s.replace("^2", "$^2$")


def write_figures(res: StudyResult, png: bool) -> list[tuple[str, str]]:
    """Band figures and the strip plot: data/*.csv, fig_*.tex, fig_*.png. Returns (tex, caption)."""
    keys = res.group_keys
    other = [k for k in keys if k != "controller"]
    panels = _panels(res.groups, keys)
    data = res.out / "data"
    data.mkdir(parents=True, exist_ok=True)
    texs: list[tuple[str, str]] = []
    for col, ylab_tex, ylab_mpl, stem in SERIES:
        blocks = []
        png_panels = []
        for pi, (rest, ctrl) in enumerate(panels.items()):
            cols: dict[str, np.ndarray] = {}
            lines = []
            for c, rs in ctrl.items():
                b = _bands(rs, col)
                if b is None:
                    continue
                grid, mean, lo, hi = b
                cols["t"] = grid
                cols[f"{c}_mean"], cols[f"{c}_lo"], cols[f"{c}_hi"] = mean, lo, hi
                lines.append((c, len(rs)))
            if not lines:
                continue
            name = f"study_{stem}_{pi}.csv"
            with (data / name).open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(list(cols))
                for row in zip(*cols.values()):
                    w.writerow([_fmtn(float(v)) for v in row])
            res.files.append(data / name)
            plots = []
            for c, n in lines:
                color = CONTROLLER_COLORS.get(c, "color3")
                plots.append(
                    f"\\addplot[name path={c}lo{pi}, draw=none, forget plot] table[x=t, y={c}_lo, col sep=comma] {{data/{name}}};\n"
                    f"\\addplot[name path={c}hi{pi}, draw=none, forget plot] table[x=t, y={c}_hi, col sep=comma] {{data/{name}}};\n"
                    f"\\addplot[{color}, fill opacity=0.2, forget plot] fill between[of={c}lo{pi} and {c}hi{pi}];\n"
                    f"\\addplot[{color}, line width=0.8pt] table[x=t, y={c}_mean, col sep=comma] {{data/{name}}};\n"
                    f"\\addlegendentry{{{_tex(c)} (n={n})}}")
            title = _tex(_label(other, rest))
            blocks.append("\\begin{tikzpicture}\n\\begin{axis}[height=4.6cm, width=5.6cm, "
                          f"title={{\\scriptsize {title}}}, xlabel={{t [\\si{{\\second}}]}}, ylabel={{{ylab_tex}}}, "
                          "legend style={font=\\tiny}, legend pos=north east, tick label style={font=\\scriptsize}]\n"
                          + "\n".join(plots) + "\n\\end{axis}\n\\end{tikzpicture}")
            png_panels.append((_label(other, rest), cols, lines))
        if not blocks:
            continue
        fname = f"fig_study_{stem}.tex"
        (res.out / fname).write_text("\n".join(blocks) + "\n")
        res.files.append(res.out / fname)
        texs.append((fname, f"{ylab_tex} over time: mean over seeds $\\pm$ 95\\,\\% band (t-interval of the mean) per controller."))
        if png:
            res.files.append(_bands_png(res.out / f"fig_study_{stem}.png", png_panels, ylab_mpl))
    strip = _strip(res, panels, other, png)
    if strip:
        texs.append(strip)
    return texs


def _main_metric(runs: Iterable[StudyRun]) -> str:
    return "final_H" if any(r.scalars.get("final_H") is not None for r in runs) else "min_lambda2"


def _strip(res: StudyResult, panels: dict, other: list[str], png: bool) -> tuple[str, str] | None:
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
        cats = []
        with (res.out / "data" / name).open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["x", "value", "controller", "category"])
            for xi, (xk, c, rs) in enumerate(cells):
                cats.append(f"{c} {xk}".strip())
                for r in rs:
                    v = r.scalars.get(metric)
                    if v is not None and math.isfinite(v):
                        w.writerow([xi, _fmtn(float(v)), c, f"{c} {xk}".strip()])
        res.files.append(res.out / "data" / name)
        unit = UNITS[metric]
        plots = "\n".join(
            f"\\addplot[only marks, mark=*, mark size=1pt, {CONTROLLER_COLORS.get(c, 'color3')}] "
            f"table[x=x, y=value, col sep=comma, restrict expr to domain={{\\thisrow{{x}}}}{{{xi}:{xi}}}] {{data/{name}}};"
            for xi, (_, c, _) in enumerate(cells))
        blocks.append(
            "\\begin{tikzpicture}\n\\begin{axis}[height=5cm, width=12cm, "
            f"title={{\\scriptsize {_tex(split or '')} {_tex(pk)}}}, ylabel={{{_tex(metric)} [{_tex(unit)}]}}, "
            f"xtick={{{','.join(str(i) for i in range(len(cats)))}}}, xticklabels={{{','.join('{' + _tex(c) + '}' for c in cats)}}}, "
            "x tick label style={rotate=45, anchor=east, font=\\tiny}, tick label style={font=\\scriptsize}, "
            f"xmin=-0.5, xmax={len(cats) - 0.5}]\n{plots}\n\\end{{axis}}\n\\end{{tikzpicture}}")
        mpl_panels.append((f"{split or ''} {pk}".strip(), metric, cells))
    if not blocks:
        return None
    (res.out / "fig_study_strip.tex").write_text("\n\n".join(blocks) + "\n")
    res.files.append(res.out / "fig_study_strip.tex")
    if png:
        res.files.append(_strip_png(res.out / "fig_study_strip.png", mpl_panels))
    return "fig_study_strip.tex", "Main scalar per run (final $H$ for coverage, else min $\\lambda_2$), one dot per seed, per controller and swept key."


def _bands_png(path: Path, panels: list, ylabel: str) -> Path:
    from conncbf.report.mpl import STYLE, _figure

    n = len(panels)
    ncol = min(3, n)
    nrow = math.ceil(n / ncol)
    w, h = STYLE["panel_size"]
    fig = _figure(w * ncol, h * nrow)
    axes = fig.subplots(nrow, ncol, squeeze=False).ravel()
    for ax, (title, cols, lines) in zip(axes, panels):
        for c, nr in lines:
            rgb = RGB.get(CONTROLLER_COLORS.get(c, "color3"), RGB["color3"])
            ax.fill_between(cols["t"], cols[f"{c}_lo"], cols[f"{c}_hi"], color=rgb, alpha=0.2, lw=0)
            ax.plot(cols["t"], cols[f"{c}_mean"], color=rgb, lw=1.0, label=f"{c} (n={nr})")
        ax.set_title(title, fontsize=STYLE["title_size"])
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.tick_params(labelsize=STYLE["tick_size"])
        ax.legend(fontsize=STYLE["legend_size"])
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.savefig(path, format="png")
    return path


def _strip_png(path: Path, panels: list) -> Path:
    from conncbf.report.mpl import STYLE, _figure

    w, h = STYLE["panel_size"]
    fig = _figure(w * 1.6, h * len(panels))
    axes = fig.subplots(len(panels), 1, squeeze=False).ravel()
    rng = np.random.default_rng(0)
    for ax, (title, metric, cells) in zip(axes, panels):
        labels = []
        for xi, (xk, c, rs) in enumerate(cells):
            v = np.asarray([r.scalars.get(metric) for r in rs if r.scalars.get(metric) is not None], float)
            rgb = RGB.get(CONTROLLER_COLORS.get(c, "color3"), RGB["color3"])
            if v.size:
                ax.boxplot([v], positions=[xi], widths=0.5, showfliers=False)
                ax.scatter(xi + rng.uniform(-0.15, 0.15, v.size), v, s=8, color=rgb, zorder=3)
            labels.append(f"{c} {xk}".strip())
        ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right", fontsize=STYLE["tick_size"])
        ax.set_ylabel(f"{metric} [{UNITS[metric]}]")
        ax.set_title(title, fontsize=STYLE["title_size"])
    fig.savefig(path, format="png")
    return path


# --- tables out --------------------------------------------------------------------------------

def _write_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return path


def _g(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


MD_METRICS = ("final_H", "min_lambda2", "min_distance_margin", "time_below_eps", "deadlock_time", "ms_per_step")


def summary_md(res: StudyResult, n_runs: int) -> str:
    keys = res.group_keys
    methods = sorted({r["ci_method"] for r in res.table if r["n"] > 1})
    L = [f"# Study report ({n_runs} completed runs, {len(res.groups)} groups)", "",
         f"Grouped by: {', '.join(keys) or '(one group)'}; seeds pooled within a group.",
         f"Cells: mean [95 % CI] (n). CI: bootstrap of the mean, scipy.stats.bootstrap, "
         f"method {'/'.join(methods) or 'BCa'} (percentile where BCa is undefined), 9999 resamples, seed 0.", ""]
    idx = {(tuple(r[k] for k in keys), r["metric"]): r for r in res.table}
    shown = [m for m in MD_METRICS if any(r["metric"] == m for r in res.table)]
    L.append("| " + " | ".join([*keys, *[f"{m} [{UNITS[m]}]" for m in shown]]) + " |")
    L.append("|" + "---|" * (len(keys) + len(shown)))
    for gk in res.groups:
        cells = []
        for m in shown:
            r = idx.get((gk, m))
            cells.append("–" if r is None else f"{_g(r['mean'])} [{_g(r['ci_low'])}, {_g(r['ci_high'])}] ({r['n']})")
        L.append("| " + " | ".join([*gk, *cells]) + " |")
    L += ["", "## Safety verdict per group", "",
          "h held: never disconnected and at no step λ2(t_k) < min(λ2(t_k−1), ε) − 1e-9 — inside C = {λ2 ≥ ε} it "
          "stayed there, from a start below ε it rose towards C without falling back (it need not reach ε within T); "
          "d_min held: min distance ≥ d_min − 1e-9; outside C at start: λ2(0) < ε − 1e-9.",
          "Rates k/n with 95 % Wilson intervals (scipy.stats.binomtest(...).proportion_ci(method='wilson')).", ""]
    rnames = ("verdict_ok", "violation", "starts_outside_C", "relaxed", "disconnected", "solver_failure")
    L.append("| " + " | ".join([*keys, *rnames]) + " |")
    L.append("|" + "---|" * (len(keys) + len(rnames)))
    ridx = {(tuple(r[k] for k in keys), r["event"]): r for r in res.rates}
    for gk in res.groups:
        cells = [f"{ridx[(gk, n)]['k']}/{ridx[(gk, n)]['n']} [{ridx[(gk, n)]['low']:.2f}, {ridx[(gk, n)]['high']:.2f}]"
                 for n in rnames]
        L.append("| " + " | ".join([*gk, *cells]) + " |")
    if res.pairs:
        others = [k for k in keys if k != "controller"]
        L += ["", "## Paired by seed (A − B)", "",
              "Δ = mean of A − B over seeds run by both, [95 % bootstrap CI]; win = share of seeds where A is "
              "better (lower, except λ2 and distances: higher; ties half); p = two-sided Wilcoxon signed-rank "
              "(scipy.stats.wilcoxon).", ""]
        L.append("| " + " | ".join([*others, "A", "B", "metric", "n", "Δ [95 % CI]", "win A", "p"]) + " |")
        L.append("|" + "---|" * (len(others) + 7))
        for r in res.pairs:
            L.append("| " + " | ".join([*(r[k] for k in others), r["A"], r["B"], f"{r['metric']} [{r['unit']}]",
                                        str(r["n"]), f"{_g(r['mean_diff'])} [{_g(r['diff_low'])}, {_g(r['diff_high'])}]",
                                        _g(r["win_rate"]), _g(r["wilcoxon_p"])]) + " |")
    L += ["", "Files: summary.csv (every metric, every group), pairs.csv, rates.csv, runs.csv (per-run scalars "
          "and verdict), data/*.csv + fig_study_*.tex (PGF), fig_study_*.png, figures.tex."]
    if res.notes:
        L += ["", "## Notes", "", *[f"- {n}" for n in res.notes]]
    return "\n".join(L) + "\n"


FIG_PREAMBLE_EXTRA = "\\usepgfplotslibrary{fillbetween}\n\\definecolor{color2}{rgb}{0.8500,0.3250,0.0980}\n"


def figures_tex(figs: list[tuple[str, str]]) -> str:
    from conncbf.report.latex import PREAMBLE

    pre = PREAMBLE.replace("\\begin{document}", FIG_PREAMBLE_EXTRA + "\\begin{document}")
    if "\\begin{document}" not in PREAMBLE:
        pre = PREAMBLE + FIG_PREAMBLE_EXTRA + "\\begin{document}\n"
    parts = [pre]
    for tex, cap in figs:
        parts += ["\\begin{figure}[tbp]\\centering", f"\\input{{{tex}}}", f"\\caption{{{cap}}}", "\\end{figure}", "\\clearpage"]
    if not figs:
        parts.append("No completed run.")
    parts.append("\\end{document}")
    return "\n".join(parts) + "\n"


def build_study(runs: Path | str | Iterable[Path | str], out: Path, *, pdf: bool = False, png: bool = True,
                notes: Iterable[str] = ()) -> StudyResult:
    """Write the study report of ``runs`` into ``out`` (see the module docstring)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = StudyResult(out=out, notes=list(notes))
    rs = load_study(runs, res.notes)
    if not rs:
        res.notes.append("no completed run: nothing to report")
    keys = [k for k in (rs[0].keys if rs else {}) if k != "seed"]
    res.group_keys = keys
    res.groups = group_runs(rs, keys)
    res.table = group_table(res.groups, keys)
    res.pairs = paired_table(res.groups, keys)
    res.rates = rate_table(res.groups, keys)
    per_run = [{"run": str(r.path), **r.keys, "seed": r.seed, **{m: r.scalars.get(m) for m, *_ in METRICS},
                **{f"verdict_{k}": v for k, v in r.verdict.items()}} for r in rs]
    res.files += [_write_csv(out / "summary.csv", res.table), _write_csv(out / "pairs.csv", res.pairs),
                  _write_csv(out / "rates.csv", res.rates), _write_csv(out / "runs.csv", per_run)]
    figs = write_figures(res, png) if rs else []
    (out / "figures.tex").write_text(figures_tex(figs))
    res.files.append(out / "figures.tex")
    if pdf:
        from conncbf.report.latex import compile_latex

        res.pdf, msg = compile_latex(out / "figures.tex")
        res.notes.append(msg)
    (out / "summary.md").write_text(summary_md(res, len(rs)))
    res.files.append(out / "summary.md")
    return res


__all__ = ["METRICS", "StudyResult", "StudyRun", "build_study", "is_paper_set", "load_study",
           "paper_differences", "swept_keys"]


def route_study(runs: Any, out: Path, *, pdf: bool = False, png: bool = True) -> tuple[StudyResult | None, Any]:
    """Split ``runs`` for :func:`conncbf.report.build.build_report`: ``(study, paper_runs)``.

    * only unmodified paper experiments: ``(None, runs)`` -- the paper's figures, as before;
    * none: ``(study report in out, None)``;
    * a mix: the study report of the other runs (modified paper experiments flagged) in
      ``out/study`` and ``paper_runs`` = the unmodified paper runs' directories, so a changed
      experiment is never drawn as the paper's figure.
    """
    from conncbf.paper import EXPERIMENTS
    from conncbf.report.loading import RunSet, _read, discover

    if isinstance(runs, RunSet):
        return None, runs
    only_paper, notes = is_paper_set(runs)
    if only_paper:
        return None, runs
    changed = set(paper_differences(runs))
    read = [r for r in (_read(d, []) for d in discover(runs)) if r is not None]
    dirs = [r.path for r in read]
    paper = [r.path for r in read if str(r.path) not in changed and r.experiment in EXPERIMENTS]
    if not paper:
        return build_study(runs, out, pdf=pdf, png=png, notes=notes), None
    others = [d for d in dirs if d not in paper]
    study = build_study(others, Path(out) / "study", pdf=pdf, png=png, notes=notes)
    return study, paper
