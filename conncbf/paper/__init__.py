"""The paper's experiment set and its metrics of record (``experiments/paper/metrics.csv``).

* :data:`EXPERIMENTS` -- the named Hydra configs ``experiments/paper/<name>.yaml``.
* :func:`compute_metrics` -- rerun the set in-process (same code path as ``conncbf run``).
* :func:`compare` -- measured vs stored, with the tolerances stored beside each number.
* :func:`update` -- rewrite the stored table (``conncbf regress --update``), never by hand.
"""

from __future__ import annotations

import datetime as _dt
import io
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import polars as pl
from omegaconf import DictConfig

from conncbf.core.control import SafetyFilter
from conncbf.core.sim import SimResult, simulate
from conncbf.pipeline.config import RunSpec, build, compose_many, config_hash
from conncbf.pipeline.manifest import versions
from conncbf.pipeline.runner import summary_metrics
from conncbf.pipeline.store import atomic_write_bytes

EXPERIMENTS = (
    "consensus_global",
    "consensus_none",
    "disgregative_4",
    "disgregative_40",
    "coverage_global",
    "coverage_local",
)

#: The same set, longest runs first (wall seconds on this machine class, one worker: 6.1, 5.2,
#: 5.0, 3.5, 3.1, 2.0): handing the longest jobs out first balances parallel workers.
LAUNCH_ORDER = (
    "disgregative_40",
    "coverage_global",
    "coverage_local",
    "consensus_global",
    "consensus_none",
    "disgregative_4",
)
assert sorted(LAUNCH_ORDER) == sorted(EXPERIMENTS)

#: metric -> (absolute tolerance, relative tolerance). Runs are deterministic on one machine;
#: the tolerances absorb BLAS/eigensolver rounding across machines, amplified over 2000 steps.
TOLERANCES: dict[str, tuple[float, float]] = {
    "min_lambda2": (1e-4, 1e-4),
    "min_distance": (1e-4, 1e-4),
    "final_H": (1e-2, 1e-3),
    "time_to_enter_C": (0.021, 0.0),  # two steps of dt = 0.01
    "disconnect_time": (0.021, 0.0),
    "steps": (0.0, 0.0),
}
METRICS = tuple(TOLERANCES)


def metrics_path() -> Path:
    """The committed metrics table (inside the installed ``conncbf.experiments`` package)."""
    return Path(str(resources.files("conncbf.experiments") / "paper" / "metrics.csv"))


@dataclass
class Measured:
    experiment: str
    config_hash: str
    metrics: dict[str, float | None]


def run_experiment(name: str) -> tuple[DictConfig, RunSpec, SimResult]:
    """Compose, build and simulate one named experiment (in-process)."""
    (cfg,) = compose_many([[f"paper={name}"]])
    spec = build(cfg)
    r = simulate(spec.x0, spec.task, SafetyFilter(spec.controller, spec.R, spec.params, initial_x=spec.x0), spec.dt, spec.T)
    return cfg, spec, r


def measured_of(name: str, cfg: DictConfig, spec: RunSpec, r: SimResult) -> Measured:
    s = summary_metrics(r, spec.params.eps, spec.params.d_min)
    return Measured(name, config_hash(cfg), {m: s.get(m) for m in METRICS})


def compute_metrics(names: tuple[str, ...] = EXPERIMENTS) -> list[Measured]:
    """Simulate each named experiment and return its metrics of record."""
    return [measured_of(n, *run_experiment(n)) for n in names]


def to_frame(measured: list[Measured]) -> pl.DataFrame:
    v = versions()
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    rows = []
    for m in measured:
        for k in METRICS:
            val = m.metrics[k]
            atol, rtol = TOLERANCES[k]
            rows.append(
                {
                    "experiment": m.experiment,
                    "metric": k,
                    "value": None if val is None else float(val),
                    "abs_tol": atol,
                    "rel_tol": rtol,
                    "config_hash": m.config_hash,
                    "conncbf": v["conncbf"],
                    "numpy": v["numpy"],
                    "scipy": v["scipy"],
                    "clarabel": v["clarabel"],
                    "python": v["python"],
                    "recorded": now,
                }
            )
    return pl.DataFrame(rows)


def stored() -> pl.DataFrame:
    return pl.read_csv(metrics_path())


def compare(measured: list[Measured], table: pl.DataFrame | None = None) -> pl.DataFrame:
    """One row per (experiment, metric): stored, measured, tolerance, pass."""
    table = stored() if table is None else table
    rows = []
    for m in measured:
        ref = table.filter(pl.col("experiment") == m.experiment)
        for r in ref.iter_rows(named=True):
            got = m.metrics.get(r["metric"])
            want = r["value"]
            if want is None or (isinstance(want, float) and math.isnan(want)):
                ok = got is None
            elif got is None:
                ok = False
            else:
                ok = abs(got - want) <= r["abs_tol"] + r["rel_tol"] * abs(want)
            rows.append(
                {
                    "experiment": m.experiment,
                    "metric": r["metric"],
                    "stored": want,
                    "measured": got,
                    "abs_tol": r["abs_tol"],
                    "rel_tol": r["rel_tol"],
                    "hash_matches": r["config_hash"] == m.config_hash,
                    "pass": bool(ok),
                }
            )
    return pl.DataFrame(rows)


def update(measured: list[Measured], path: Path | None = None) -> Path:
    path = path or metrics_path()
    buf = io.BytesIO()
    to_frame(measured).write_csv(buf)
    atomic_write_bytes(path, buf.getvalue())
    return path
