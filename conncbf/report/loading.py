"""Stored runs -> frames: every completed run below some paths, one run per experiment.

Run discovery is :func:`conncbf.pipeline.catalog.find_runs` (the one implementation). A run
counts when its status is ``completed`` -- :func:`conncbf.pipeline.manifest.run_status`, the status
``runs list`` and ``conncbf.load`` give it, so a run whose files fail their recorded size or checksum
is ``corrupt`` and skipped -- its config is a mapping and its ``steps.parquet`` reads; anything else
becomes a note naming the run by its path inside the folder given (``controller=global/seed=2``,
not the leaf folder alone). If several runs of one experiment are completed, the one with the lowest
seed (then run_id) feeds the paper's figures and per-experiment claims, and a note says so.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from conncbf.paper.claims import ClaimRun
from conncbf.pipeline.metrics import frame_columns, metrics

Runs = Path | str | Iterable[Path | str]


@dataclass
class RunData:
    """One completed run as stored on disk (steps loaded eagerly, distances lazily)."""

    path: Path
    manifest: dict[str, Any]
    steps: pl.DataFrame
    label: str = ""  # the run's path inside the folder it was found in (notes)

    @property
    def config(self) -> dict[str, Any]:
        return self.manifest.get("config") or {}

    @property
    def run_id(self) -> str:
        return str(self.manifest.get("run_id") or self.path.name)

    @property
    def experiment(self) -> str:
        # exact match only: e.g. "paper/consensus_global" is an ad-hoc run name, not the paper's
        return str(self.config.get("experiment") or "").strip()

    @property
    def eps(self) -> float:
        return float((self.config.get("filter") or {}).get("eps", 0.1))

    @property
    def d_min(self) -> float:
        return float((self.config.get("filter") or {}).get("d_min", 0.0) or 0.0)

    @property
    def R(self) -> float:
        return float((self.config.get("robots") or {}).get("R", np.inf))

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
        """A steps column as float64 (all-NaN when the column is absent)."""
        if name not in self.steps.columns:
            return np.full(self.steps.height, np.nan)
        return self.steps[name].cast(pl.Float64).to_numpy()

    def distances(self) -> pl.LazyFrame:
        return pl.scan_parquet(self.path / "distances.parquet")

    def robots(self) -> pl.DataFrame:
        return pl.read_parquet(self.path / "robots.parquet", columns=["step", "t", "robot", "x", "y"])

    @cached_property
    def metrics(self) -> dict[str, Any]:
        """:func:`conncbf.pipeline.metrics.metrics` of the stored series (as regress computes them)."""
        return metrics(frame_columns(self.steps), self.eps, self.d_min).as_dict()

    def run_metrics(self, label: str = "") -> ClaimRun:
        return ClaimRun(self.experiment, self.run_id, self.eps, self.d_min, self.metrics, label)


@dataclass
class RunSet:
    """Completed runs found under some paths, with the one run per experiment used for figures."""

    completed: list[RunData]
    by_experiment: dict[str, RunData]
    notes: list[str] = field(default_factory=list)


def discover(runs: Runs) -> dict[Path, str]:
    """Run directories in ``runs`` (run dirs or roots), via ``catalog.find_runs``: resolved path ->
    its label, the path relative to the root given (a run dir given itself: its name); sorted,
    unique. A path that does not exist contributes none."""
    from conncbf.pipeline.catalog import find_runs

    roots = [Path(runs)] if isinstance(runs, (str, os.PathLike)) else [Path(r) for r in runs]
    found: dict[Path, str] = {}
    for root in roots:
        if root.exists():
            for p in find_runs(root):
                rel = p.relative_to(root).as_posix() if p != root else ""
                found.setdefault(p.resolve(), rel or p.resolve().name)
    return dict(sorted(found.items()))


#: config sections the report reads; each must be a mapping when present
SECTIONS = ("filter", "robots", "sim", "task", "controller")


def _config_problem(manifest: Any) -> str | None:
    if not isinstance(manifest, dict):
        return "manifest.json is not a JSON object"
    cfg = manifest.get("config")
    if cfg is None:
        return None
    if not isinstance(cfg, dict):
        return f"manifest.json's config is a {type(cfg).__name__}, not a mapping"
    for k in SECTIONS:
        if cfg.get(k) is not None and not isinstance(cfg[k], dict):
            return f"manifest.json's config.{k} is a {type(cfg[k]).__name__}, not a mapping"
    return None


def read_run(d: Path, notes: list[str], label: str | None = None) -> RunData | None:
    """The completed run in ``d``, or None with one note (``ignored <label>: why``)."""
    from conncbf.pipeline.manifest import run_status

    label = label or d.name
    try:
        manifest = json.loads((d / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        notes.append(f"ignored {label}: unreadable manifest.json ({exc})")
        return None
    problem = _config_problem(manifest)
    if problem:
        notes.append(f"ignored {label}: {problem}")
        return None
    try:
        status, damage = run_status(manifest, d)
    except (TypeError, AttributeError, ValueError) as exc:  # e.g. "files" or "checksums" of the wrong type
        notes.append(f"ignored {label}: malformed manifest.json ({type(exc).__name__}: {exc})")
        return None
    if status == "corrupt":
        notes.append(f"ignored {label}: corrupt ({damage})")
        return None
    if status != "completed":
        notes.append(f"ignored {label}: status {status!r} (only 'completed' runs count)")
        return None
    if manifest.get("schema_version") != 1:
        notes.append(f"{label}: schema_version {manifest.get('schema_version')!r} != 1, reading anyway")
    try:
        steps = pl.read_parquet(d / "steps.parquet").sort("step")
    except Exception as exc:
        notes.append(f"ignored {label}: unreadable steps.parquet ({exc})")
        return None
    if steps.height == 0 or "t" not in steps.columns:
        notes.append(f"ignored {label}: steps.parquet is empty or has no t column")
        return None
    return RunData(path=d, manifest=manifest, steps=steps, label=label)


def read_runs(runs: Runs | list[RunData]) -> tuple[list[RunData], list[str]]:
    """Every *completed* run below ``runs`` (already read runs pass through) and the notes on the
    others."""
    if isinstance(runs, list) and all(isinstance(r, RunData) for r in runs) and runs:
        return runs, []
    notes: list[str] = []
    dirs = discover(runs)  # type: ignore[arg-type]
    if not dirs:
        notes.append(f"no run directory (manifest.json) found in {runs!s}")
    return [r for r in (read_run(d, notes, lab) for d, lab in dirs.items()) if r is not None], notes


def group(completed: list[RunData], notes: list[str] | None = None) -> RunSet:
    """``completed`` with the one run per experiment that the paper's figures use (the lowest seed,
    then run_id; a note when there are several)."""
    notes = list(notes or [])
    groups: dict[str, list[RunData]] = {}
    for r in completed:
        groups.setdefault(r.experiment, []).append(r)
    by_experiment: dict[str, RunData] = {}
    for exp, rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: (r.seed, r.run_id))
        by_experiment[exp] = rs[0]
        if len(rs) > 1:
            notes.append(f"{len(rs)} completed runs of {exp}; figures and claims use {rs[0].run_id} (lowest seed)")
    return RunSet(completed=completed, by_experiment=by_experiment, notes=notes)


def load_runs(runs: Runs | list[RunData] | RunSet) -> RunSet:
    """:func:`read_runs`, then :func:`group`."""
    if isinstance(runs, RunSet):
        return runs
    return group(*read_runs(runs))
