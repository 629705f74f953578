"""Synthetic stored runs for the report tests, written with polars/json (never simulated)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import polars as pl

EPS, D_MIN = 0.1, 1.5


def _positions(n: int, t: np.ndarray, seed: int) -> np.ndarray:
    """(steps, n, 2) trajectories: jittered grid contracting towards its centroid, pairs stay >= ~1.7 m."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(3.5 * (k % side), 3.5 * (k // side)) for k in range(n)], dtype=float)
    p0 = grid + rng.uniform(-0.3, 0.3, size=(n, 2))
    c = p0.mean(axis=0)
    scale = 0.6 + 0.4 * np.exp(-0.3 * t)
    return c + (p0 - c)[None, :, :] * scale[:, None, None]


def write_run(
    root: Path,
    name: str,
    experiment: str,
    *,
    n: int = 4,
    dt: float = 0.01,
    T: float = 20.0,
    lam=None,
    H=None,
    status: str = "completed",
    d_min: float = 0.0,
    eps: float = EPS,
    edges_kept=None,
    seed: int = 0,
    controller: str = "global",
    task: str = "consensus",
) -> tuple[Path, np.ndarray, np.ndarray]:
    """Write manifest.json, steps.parquet, distances.parquet; returns (dir, t, positions)."""
    d = root / name
    d.mkdir(parents=True)
    steps = round(T / dt) + 1
    t = np.arange(steps) * dt
    pos = _positions(n, t, seed)
    iu, ju = np.triu_indices(n, k=1)
    dist = np.linalg.norm(pos[:, iu, :] - pos[:, ju, :], axis=-1)  # (steps, pairs)
    lam_v = np.asarray(lam(t) if lam is not None else 0.5 + 0.3 * np.exp(-t), dtype=float)
    H_v = np.asarray(H(t) if H is not None else np.full(steps, np.nan), dtype=float)
    ek = np.asarray(edges_kept(t) if edges_kept is not None else np.full(steps, 3), dtype=np.int32)
    pl.DataFrame(
        {
            "step": pl.Series(np.arange(steps, dtype=np.int32)),
            "t": t,
            "lambda2": lam_v,
            "h": lam_v - eps,
            "min_distance": dist.min(axis=1),
            "locational_cost": H_v,
            "n_constraints": np.full(steps, 1 + len(iu), dtype=np.int32),
            "n_active": np.zeros(steps, dtype=np.int32),
            "qp_status": ["solved"] * steps,
            "qp_iterations": np.full(steps, 7, dtype=np.int32),
            "qp_solve_s": np.full(steps, 1e-4),
            "slack": np.zeros(steps),
            "edges_kept": pl.Series(ek, dtype=pl.Int32),
            "degenerate": np.zeros(steps, dtype=bool),
        }
    ).write_parquet(d / "steps.parquet")
    k = np.repeat(np.arange(steps), len(iu))
    pl.DataFrame(
        {
            "step": pl.Series(k.astype(np.int32)),
            "t": t[k],
            "i": pl.Series(np.tile(iu, steps).astype(np.int32)),
            "j": pl.Series(np.tile(ju, steps).astype(np.int32)),
            "distance": dist.ravel(),
            "within_range": dist.ravel() <= 4.0,
        }
    ).write_parquet(d / "distances.parquet")
    manifest = {
        "schema_version": 1,
        "run_id": name,
        "status": status,
        "config": {
            "experiment": experiment,
            "task": {"name": task},
            "controller": {"name": controller},
            "robots": {"n": n, "dim": 2, "R": 4.0},
            "sim": {"dt": dt, "T": T},
            "filter": {"eps": eps, "d_min": d_min},
            "seed": seed,
        },
        "summary": {},
    }
    (d / "manifest.json").write_text(json.dumps(manifest))
    return d, t, pos


def lam_consensus_global(t):
    return 0.1 + 0.6 * np.exp(-0.8 * t) + 0.05 * (1 - np.exp(-0.2 * t))


def lam_consensus_none(t):
    return np.clip(0.7 - 1.2 * t, 0.0, None)  # disconnects at t = 0.583 s


def lam_disgregative_4(t):
    return 0.1 - 0.07 * np.exp(-1.5 * t)  # starts at 0.03 < eps, approaches eps from below


def make_paper_set(root: Path, *, dt: float = 0.01, T: float = 20.0) -> dict[str, Path]:
    runs = {}
    runs["consensus_global"] = write_run(root, "cg", "consensus_global", n=9, dt=dt, T=T, d_min=D_MIN,
                                         lam=lam_consensus_global, seed=1)[0]
    runs["consensus_none"] = write_run(root, "cn", "consensus_none", n=9, dt=dt, T=T, d_min=D_MIN,
                                       lam=lam_consensus_none, controller="none", seed=1)[0]
    runs["disgregative_4"] = write_run(root, "d4", "disgregative_4", n=4, dt=dt, T=T,
                                       lam=lam_disgregative_4, task="disgregative")[0]
    runs["disgregative_40"] = write_run(root, "d40", "disgregative_40", n=40, dt=dt, T=T,
                                        lam=lambda t: 0.1 + 3.5 * np.exp(-0.5 * t), task="disgregative")[0]
    runs["coverage_global"] = write_run(root, "covg", "coverage_global", n=4, dt=dt, T=T, task="coverage",
                                        lam=lambda t: 0.1 + 2.9 * np.exp(-t),
                                        H=lambda t: 2 + 6 * np.exp(-t))[0]
    runs["coverage_local"] = write_run(root, "covl", "coverage_local", n=4, dt=dt, T=T, task="coverage",
                                       controller="local", lam=lambda t: 0.03 + 2.97 * np.exp(-t),
                                       H=lambda t: 3 + 5 * np.exp(-t))[0]
    return runs


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open() as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


