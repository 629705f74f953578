"""Stored runs -> frames: every completed run below some paths, one run per experiment.

Run discovery is :func:`conncbf.pipeline.catalog.find_runs` (the one implementation). A run
counts when its ``manifest.json`` says ``completed`` and its ``steps.parquet`` reads; anything else
becomes a note. If several runs of one experiment are completed, the one with the lowest seed
(then run_id) feeds the figures and the per-experiment claims, and a note says so.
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


def discover(runs: Runs) -> list[Path]:
    """Run directories in ``runs`` (run dirs or roots), via ``catalog.find_runs``; sorted, unique.
    A path that does not exist contributes none."""
    from conncbf.pipeline.catalog import find_runs

    roots = [Path(runs)] if isinstance(runs, (str, os.PathLike)) else [Path(r) for r in runs]
    found: set[Path] = set()
    for root in roots:
        if root.exists():
            found.update(p.resolve() for p in find_runs(root))
    return sorted(found)


def _read(d: Path, notes: list[str]) -> RunData | None:
    try:
        manifest = json.loads((d / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        notes.append(f"ignored {d}: unreadable manifest.json ({exc})")
        return None
    status = manifest.get("status")
    if status != "completed":
        notes.append(f"ignored {d.name}: status {status!r} (only 'completed' runs count)")
        return None
    if manifest.get("schema_version") != 1:
        notes.append(f"{d.name}: schema_version {manifest.get('schema_version')!r} != 1, reading anyway")
    try:
        steps = pl.read_parquet(d / "steps.parquet").sort("step")
    except Exception as exc:
        notes.append(f"ignored {d.name}: unreadable steps.parquet ({exc})")
        return None
    if steps.height == 0 or "t" not in steps.columns:
        notes.append(f"ignored {d.name}: steps.parquet is empty or has no t column")
        return None
    return RunData(path=d, manifest=manifest, steps=steps)


def load_runs(runs: Runs | RunSet) -> RunSet:
    """Load every *completed* run below ``runs``; non-completed or unreadable runs become notes."""
    if isinstance(runs, RunSet):
        return runs
    notes: list[str] = []
    dirs = discover(runs)
    if not dirs:
        notes.append(f"no run directory (manifest.json) found in {runs!s}")
    completed = [r for r in (_read(d, notes) for d in dirs) if r is not None]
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
