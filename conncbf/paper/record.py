"""The metrics of record of the paper set (``conncbf/experiments/paper/metrics.csv``).

* :func:`compute_metrics` -- rerun the set in-process; each run's metrics come from
  :func:`conncbf.pipeline.metrics.metrics` (the same entry point the report applies to stored
  runs), and carry what :func:`conncbf.paper.claims.evaluate` needs.
* :func:`compare` -- measured vs stored, with the tolerances stored beside each number.
* :func:`update` -- rewrite the checkout's table (``conncbf regress --update``), never by hand;
  refuses in a non-editable install (:func:`checkout_metrics_path`).
"""

from __future__ import annotations

import datetime as _dt
import io
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import polars as pl

from conncbf.errors import ConnCBFError
from conncbf.paper import EXPERIMENTS, run_experiment
from conncbf.paper.claims import RECORD_METRICS, ClaimRun, record_tolerance, within
from conncbf.pipeline.metrics import metrics

CHECKOUT_TABLE = Path("conncbf") / "experiments" / "paper" / "metrics.csv"


def metrics_path() -> Path:
    """The metrics table this installation reads (the ``conncbf.experiments`` package data)."""
    return Path(str(resources.files("conncbf.experiments") / "paper" / "metrics.csv"))


def package_dir() -> Path:
    """The directory of the imported ``conncbf`` package."""
    import conncbf

    return Path(conncbf.__file__).resolve().parent


def checkout_metrics_path(pkg: Path | None = None) -> Path:
    """``<checkout>/conncbf/experiments/paper/metrics.csv`` when ``conncbf`` is imported from a source
    checkout (its parent holds ``pyproject.toml`` and that table); else :class:`ConnCBFError`."""
    pkg = package_dir() if pkg is None else Path(pkg)
    root = pkg.parent
    table = root / CHECKOUT_TABLE
    if not ((root / "pyproject.toml").is_file() and table.is_file()):
        raise ConnCBFError(
            f"regress --update rewrites a source checkout's {CHECKOUT_TABLE}, but conncbf is imported "
            f"from {pkg}, which is not inside one (no pyproject.toml and {CHECKOUT_TABLE} beside it): "
            "run it from an editable install (pip install -e <checkout>)"
        )
    return table


@dataclass
class Measured:
    experiment: str
    config_hash: str
    metrics: dict[str, float | None]  # the metrics of record
    run: ClaimRun | None = None  # everything the claims need


def measured_of(name: str, cfg: Any, spec: Any, r: Any) -> Measured:
    from conncbf.pipeline.config import config_hash

    m = metrics(r, spec.params.eps, spec.params.d_min).as_dict()
    run = ClaimRun(name, name, float(spec.params.eps), float(spec.params.d_min), m)
    return Measured(name, config_hash(cfg), {k: m.get(k) for k in RECORD_METRICS}, run)


def compute_metrics(names: tuple[str, ...] = EXPERIMENTS) -> list[Measured]:
    """Simulate each named experiment and return its metrics of record."""
    return [measured_of(n, *run_experiment(n)) for n in names]


def to_frame(measured: list[Measured]) -> pl.DataFrame:
    from conncbf.pipeline.manifest import versions

    v = versions()
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    rows = []
    for m in measured:
        for k in RECORD_METRICS:
            val = m.metrics[k]
            atol, rtol = record_tolerance(m.experiment, k)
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


def stored(path: Path | None = None) -> pl.DataFrame:
    return pl.read_csv(path or metrics_path())


def compare(measured: list[Measured], table: pl.DataFrame | None = None) -> pl.DataFrame:
    """One row per (experiment, metric): stored, measured, tolerance, pass."""
    table = stored() if table is None else table
    rows = []
    for m in measured:
        ref = table.filter(pl.col("experiment") == m.experiment)
        for r in ref.iter_rows(named=True):
            got = m.metrics.get(r["metric"])
            want = r["value"]
            rows.append(
                {
                    "experiment": m.experiment,
                    "metric": r["metric"],
                    "stored": want,
                    "measured": got,
                    "abs_tol": r["abs_tol"],
                    "rel_tol": r["rel_tol"],
                    "hash_matches": r["config_hash"] == m.config_hash,
                    "pass": within(got, want, r["abs_tol"], r["rel_tol"]),
                }
            )
    return pl.DataFrame(rows)


def claims_of(measured: list[Measured], notes: list[str] | None = None) -> list[dict[str, Any]]:
    """The paper's claims (:data:`conncbf.paper.claims.CLAIMS`) on in-process runs."""
    from conncbf.paper.claims import evaluate

    return evaluate([m.run for m in measured if m.run is not None], notes)


def update(measured: list[Measured], path: Path | None = None) -> Path:
    """Write the table atomically to ``path`` (default: the checkout's, see :func:`checkout_metrics_path`)."""
    from conncbf.pipeline.store import atomic_write_bytes

    path = checkout_metrics_path() if path is None else path
    buf = io.BytesIO()
    to_frame(measured).write_csv(buf)
    atomic_write_bytes(path, buf.getvalue())
    return path
