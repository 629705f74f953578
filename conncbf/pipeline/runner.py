"""One run, end to end: config → simulation → datasets + MCAP → manifest.

Called inside each Hydra job (local, joblib worker, SLURM node). Never raises for a run's own
failure: the error goes into the manifest (``status: failed``) so one bad run cannot stop a sweep.
"""

from __future__ import annotations

import time
import traceback
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from conncbf.core.record import StepRecord
from conncbf.core.control import SafetyFilter
from conncbf.core.sim import SimResult, simulate
from conncbf.pipeline.config import build, config_hash, science_dict
from conncbf.pipeline.manifest import base_manifest, now_iso, read_manifest, write_manifest
from conncbf.pipeline.mcaplog import McapLogger
from conncbf.pipeline.store import write_run_tables

DATA_FILES = ("steps.parquet", "robots.parquet", "distances.parquet", "run.mcap")


def summary_metrics(r: SimResult, eps: float, d_min: float) -> dict:
    """Per-run figures of the paper's claims (also the catalog's columns)."""
    s = r.summary()
    lam = r.lambda2
    hit0 = np.flatnonzero(lam <= 1e-9)
    inC = np.flatnonzero(lam >= eps - 1e-3)
    s.update(
        disconnect_time=float(r.t[hit0[0]]) if hit0.size else None,
        time_to_enter_C=float(r.t[inC[0]]) if inC.size else None,
        stays_in_C_after_entry=bool(inC.size and np.all(lam[inC[0] :] >= eps - 1e-3)),
        min_distance_margin=float(r.min_distance.min() - d_min),
        edges_kept_min=int(r.edges_kept.min()) if r.edge_kept.size else 0,
        initial_edges=int(r.initial_edges.shape[0]),
        qp_solve_s_median=float(np.median(r.qp_solve_s)),
        sim_wall_s=r.wall_s,
    )
    return s


def expected_files(cfg: DictConfig) -> list[str]:
    files = ["steps.parquet", "robots.parquet"]
    if cfg.output.distances:
        files.append("distances.parquet")
    if cfg.output.mcap:
        files.append("run.mcap")
    return files


def is_complete(run_dir: Path, h: str) -> bool:
    """True when ``run_dir`` holds a completed run of the same config hash with all its files."""
    try:
        m = read_manifest(run_dir)
    except Exception:
        return False
    return bool(
        m
        and m.get("status") == "completed"
        and m.get("config_hash") == h
        and all((run_dir / f).exists() for f in m.get("files", []))
    )


def execute(cfg: DictConfig, run_dir: Path, run_id: str, overrides: list[str]) -> dict:
    """Run ``cfg`` into ``run_dir``; return the final manifest (status completed/failed/skipped)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    h = config_hash(cfg)
    if is_complete(run_dir, h):
        m = read_manifest(run_dir)
        assert m is not None
        return {**m, "status": "skipped"}
    for f in DATA_FILES:  # stale files of an interrupted or failed attempt
        (run_dir / f).unlink(missing_ok=True)
        (run_dir / (f + ".partial")).unlink(missing_ok=True)
    for tmp in run_dir.glob(".*.tmp-*"):  # temp files of an atomic write cut short
        tmp.unlink(missing_ok=True)
    config = science_dict(cfg)
    config["output"] = OmegaConf.to_container(cfg.output, resolve=True)
    m = base_manifest(run_id, config, h, overrides)
    write_manifest(run_dir, m)
    t0 = time.perf_counter()
    logger: McapLogger | None = None
    try:
        spec = build(cfg)
        if cfg.output.mcap:
            logger = McapLogger(
                run_dir / "run.mcap",
                spec.R,
                spec.x0.shape[1],
                int(cfg.output.flush_every),
                hz=float(cfg.output.mcap_hz),
            )
        mcap_s = [0.0]

        def log_step(k: int, rec: StepRecord) -> None:
            t = time.perf_counter()
            logger.on_step(k, rec)  # type: ignore[union-attr]
            mcap_s[0] += time.perf_counter() - t

        result = simulate(spec.x0, spec.task, SafetyFilter(spec.controller, spec.R, spec.params, initial_x=spec.x0), spec.dt, spec.T, on_step=log_step if logger else None)
        if logger:
            t = time.perf_counter()
            logger.close(ok=True)
            mcap_s[0] += time.perf_counter() - t
            logger = None
        t_io = time.perf_counter()
        write_run_tables(
            run_dir, result, {"run_id": run_id, "config_hash": h}, distances=bool(cfg.output.distances)
        )
        io_s = time.perf_counter() - t_io
        summary = summary_metrics(result, spec.params.eps, spec.params.d_min)
        summary["io_s"] = io_s  # Parquet tables
        summary["mcap_s"] = mcap_s[0]  # MCAP log (inside the simulation loop, included in sim_wall_s)
        m.update(status="completed", steps=result.n_steps, summary=summary, files=expected_files(cfg))
    except Exception as e:  # recorded, not raised: the sweep goes on
        if logger:
            try:
                logger.close(ok=False)
            except Exception:
                pass
        m.update(
            status="failed",
            error=f"{type(e).__name__}: {e}",
            traceback=traceback.format_exc(limit=8),
        )
    m.update(ended=now_iso(), wall_s=time.perf_counter() - t0)
    write_manifest(run_dir, m)
    return m
