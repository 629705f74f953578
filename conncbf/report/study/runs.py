"""The runs of a study: every completed run (:func:`conncbf.report.loading.load_runs`, checksums
verified) with its swept-key values -- from ``sweep.json`` overrides and the hive path
``key=value/...``; for loose runs, the config keys whose values differ -- its per-run scalars
(:func:`conncbf.pipeline.metrics.metrics`, the one metrics entry point), safety verdict and time
series; and the paper experiments whose config was changed (reported as a study, never as the paper's
figure).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from conncbf.pipeline.metrics import deadlock_time, frame_columns, metrics
from conncbf.report.loading import RunData, Runs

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
    ("min_clearance", "m", False, "min obstacle clearance"),
    ("through_fraction", "1", False, "fraction through"),
    ("time_all_through", "s", True, "time all through"),
    ("edges_formed", "1", False, "edges formed"),
    ("min_lambda2_centres", "1", False, "min λ2 of the robot centres"),
    ("limit_violations", "1", True, "actuator limits exceeded (step × robot × limit)"),
    ("silent_violations", "steps", True, "silent violations: λ2 < ε while every robot's barrier said ≥ ε"),
    ("max_estimate_error", "1", True, "max over steps and robots of |λ̂2,i − λ2|"),
)
#: the metrics of unicycle runs (conncbf/core/dynamics.py): in summary.md when a run is one
UNICYCLE_METRICS = ("min_lambda2_centres", "limit_violations")
#: the metrics of runs with a decentralized estimator (conncbf/core/estimation/): in summary.md
#: when a run has one
ESTIMATOR_METRICS = ("silent_violations", "max_estimate_error")
#: run metrics that need the positions, which the steps table does not hold: read from the
#: manifest's summary (written by the runner from the full result)
FROM_SUMMARY = ("through_fraction", "time_all_through", "edges_formed", "deadlock_kinds", "deadlock_kind")
#: time series of the study figures: (steps column, y label TeX, y label mpl, file stem, the
#: quantity's lower bound, its reference line: "eps" / "d_min" of the runs, or None)
SERIES: tuple[tuple[str, str, str, str, float, str | None], ...] = (
    ("lambda2", r"$\lambda_2$ [1]", "λ2 [1]", "lambda2", 0.0, "eps"),
    ("min_distance", r"min distance [\si{\meter}]", "min distance [m]", "min_distance", 0.0, "d_min"),
    ("locational_cost", r"$H(x)$ [\si{\meter\squared}]", "H(x) [m²]", "H", 0.0, None),
)


@dataclass
class StudyRun:
    path: Path
    manifest: dict[str, Any]
    keys: dict[str, str]  # swept key -> value (as text)
    scalars: dict[str, Any]
    verdict: dict[str, Any]
    series: dict[str, np.ndarray]  # t and SERIES columns
    eps: float = 0.1
    d_min: float = 0.0
    label: str = ""  # the run's path inside the sweep (notes)

    @property
    def seed(self) -> int:
        return int((self.manifest.get("config") or {}).get("seed", 0))

    @property
    def controller(self) -> str:
        return str(((self.manifest.get("config") or {}).get("controller") or {}).get("name", "?"))



# --- swept keys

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


def load_study(paths: Runs | list[RunData], notes: list[str]) -> list[StudyRun]:
    """Every completed run below ``paths`` with its swept-key values, scalars and series."""
    from conncbf.report.loading import read_runs

    datas, more = read_runs(paths)
    notes += more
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
        rm = replace(metrics(frame_columns(r.steps), eps, d_min), deadlock_time=dl,
                     **{k: summ[k] for k in FROM_SUMMARY if summ.get(k) is not None})
        hive = _hive(r.path)
        kv = {k: _value(r.manifest, hive, k) or "?" for k in keys}
        series = {"t": r.t, **{c[0]: r.col(c[0]) for c in SERIES}}
        out.append(StudyRun(r.path, r.manifest, kv, rm.as_dict(), rm.verdict(), series, eps, d_min, r.label))
    return out


# --- paper experiments with a changed config ---------------------------------------------------

def paper_differences(paths: Runs | list[RunData]) -> dict[str, list[str]]:
    """``{run dir: [differing config keys]}`` for completed runs named as a paper experiment whose
    science config differs from the stored experiment (``paper=<name>`` composed)."""
    from conncbf.paper import EXPERIMENTS
    from conncbf.pipeline.config import compose_many, recorded_config
    from conncbf.report.loading import read_runs

    # a run written by the runner records its overrides; manifests without them (fabricated or
    # hand-written) carry no composed config to compare against and are taken as named
    runs = [r for r in read_runs(paths)[0] if r.experiment in EXPERIMENTS and "overrides" in r.manifest]
    names = sorted({r.experiment for r in runs})
    if not names:
        return {}
    ref = {n: _flat(recorded_config(c)) for n, c in zip(names, compose_many([[f"paper={n}"] for n in names]))}
    out = {}
    for r in runs:
        got = _flat({k: v for k, v in r.config.items() if k != "output"})
        want = ref[r.experiment]
        diff = sorted(k for k in set(got) | set(want) if _text(got.get(k)) != _text(want.get(k)))
        if diff:
            out[str(r.path)] = diff
    return out


def is_paper_set(paths: Runs | list[RunData]) -> tuple[bool, list[str]]:
    """(only unmodified paper experiments?, notes flagging modified ones)."""
    from conncbf.paper import EXPERIMENTS
    from conncbf.report.loading import read_runs

    runs = read_runs(paths)[0]
    if not runs:
        return True, []
    if any(r.experiment not in EXPERIMENTS for r in runs):
        return False, []
    diffs = paper_differences(runs)
    by_path = {str(r.path): r for r in runs}
    notes = [f"{by_path[p].label}: named {json.dumps(by_path[p].experiment)} but differs from the stored "
             f"experiment in {', '.join(k)}: reported as a study, not as the paper's figure"
             for p, k in diffs.items()]
    return not diffs, notes


__all__ = ["ESTIMATOR_METRICS", "METRICS", "SERIES", "UNICYCLE_METRICS", "StudyRun", "is_paper_set", "load_study", "paper_differences", "swept_keys"]
