"""One run, end to end: config → simulation → datasets + MCAP → manifest.

Called inside each Hydra job (local, joblib worker, SLURM node). Never raises for a run's own
failure: the error goes into the manifest (``status: failed``) so one bad run cannot stop a sweep.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from conncbf.core.record import StepRecord
from conncbf.core.sim import simulate
from conncbf.errors import ConnCBFError
from conncbf.pipeline.atomic import atomic_path, atomic_write_bytes
from conncbf.pipeline.build import RunSpec, build, config_warnings
from conncbf.pipeline.config import config_hash, recorded_config
from conncbf.pipeline.locks import LockedError, locked
from conncbf.pipeline.manifest import (
    base_manifest,
    now_iso,
    read_manifest,
    record_files,
    run_status,
    write_manifest,
)
from conncbf.pipeline.mcaplog import McapLogger, ns_from_iso
from conncbf.pipeline.metrics import metrics
from conncbf.pipeline.store import TableStream

log = logging.getLogger(__name__)
#: steps per streamed chunk of the Parquet tables (fewer when a chunk would exceed store.CHUNK_ROWS)
TABLE_CHUNK_STEPS = 500
DATA_FILES = ("steps.parquet", "robots.parquet", "distances.parquet", "run.mcap")


def expected_files(cfg: DictConfig) -> list[str]:
    files = ["steps.parquet", "robots.parquet"]
    if cfg.output.distances:
        files.append("distances.parquet")
    if cfg.output.mcap:
        files.append("run.mcap")
    return files


def prior_state(run_dir: Path, h: str) -> str:
    """What ``run_dir`` holds for a run of config hash ``h`` before it is (re)run: ``completed`` or
    ``stopped`` (final: a resume skips it; every file there with its recorded size and checksum),
    else ``not started``, ``changed`` (another config's run), ``failed``, ``interrupted``, ``running``
    or ``corrupt`` (an unreadable manifest, or damaged files)."""
    try:
        m = read_manifest(run_dir)
    except ConnCBFError:
        return "corrupt"
    except OSError:
        return "not started"
    if m is None:
        return "not started"
    if m.get("config_hash") != h:
        return "changed"
    try:
        return run_status(m, run_dir)[0]
    except OSError:
        return "corrupt"


def is_complete(run_dir: Path, h: str) -> bool:
    """True when ``run_dir`` holds a completed (or stopped: the same config stops at the same step
    again) run of config hash ``h`` whose files are intact (:func:`prior_state`)."""
    return prior_state(run_dir, h) in ("completed", "stopped")


def _timed(listener: Callable[[int, StepRecord], None], acc: list[float]) -> Callable[[int, StepRecord], None]:
    """``listener`` (an ``on_step``) with its wall time added to ``acc[0]`` (its share of the run)."""

    def log_step(k: int, rec: StepRecord) -> None:
        t = time.perf_counter()
        listener(k, rec)
        acc[0] += time.perf_counter() - t

    return log_step


def execute(cfg: DictConfig, run_dir: Path, run_id: str, overrides: list[str], *, spec: RunSpec | None = None,
            save_config: bool = False, progress: Callable[[int, int], None] | None = None) -> dict:
    """Run ``cfg`` into ``run_dir``; return the final manifest (status completed/failed/stopped/skipped).

    ``spec`` is ``build(cfg)`` when the caller has built it already (it is built here otherwise);
    ``save_config`` writes ``.hydra/config.yaml`` and ``.hydra/overrides.yaml`` as a Hydra job does
    (when Hydra did not launch the run); ``progress(k, n_steps)`` is called after each step. Never raises for the run's own trouble: what goes wrong
    before the run starts (the folder cannot be made, a ``.lock`` that is a directory, a full
    disk, a value that does not resolve) is that run's recorded failure, as is what goes wrong
    during it. The run folder is locked while the run executes (:mod:`conncbf.pipeline.locks`): a
    second process given the same folder returns ``{"status": "locked", "error": ...}`` (naming
    the holder) and touches nothing.
    """
    run_dir = Path(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with locked(run_dir, "run"):
            return _execute(cfg, run_dir, run_id, overrides, spec, save_config, progress)
    except LockedError as e:
        return {"run_id": run_id, "status": "locked", "error": str(e)}
    except Exception as e:  # before the run could start (its own errors are caught in _execute)
        why = _oserror(e) if isinstance(e, OSError) else f"{type(e).__name__}: {e}"
        return mark_failed(cfg, run_dir, run_id, overrides, f"before the run started: {why}", lock=False)


def mark_failed(cfg: DictConfig, run_dir: Path, run_id: str, overrides: list[str], error: str, *,
                lock: bool = True) -> dict:
    """Record ``run_dir``'s run ``failed`` with ``error`` when it could not record its end itself:
    its process was killed (``lock``: taken here; a ``running`` manifest is updated, a missing or
    unreadable one replaced, a final one left alone, a folder another process holds not touched),
    or it failed before it started (``lock=False``: the caller could not take it; any manifest is
    replaced). Best effort, never raises; returns the manifest as recorded (or as it would be)."""
    m: dict = {"run_id": run_id, "status": "failed", "error": error}
    try:
        with locked(run_dir, "run") if lock else contextlib.nullcontext():
            try:
                old = read_manifest(run_dir)
            except ConnCBFError:
                old = None
            if lock and old is not None and old.get("status") != "running":
                return old
            if old is None or not lock:
                try:
                    config = manifest_config(cfg)
                    h = config_hash(cfg)
                except Exception:  # the config itself may be what failed: record what is known
                    config, h = {}, None
                old = base_manifest(run_id, config, h, overrides)
            _remove_data_files(run_dir)
            old.update(status="failed", error=error, ended=now_iso(), files=[], checksums={})
            m = old
            write_manifest(run_dir, m)
    except Exception as e:  # no folder, no disk, held elsewhere: the caller still reports `error`
        log.error(f"{run_dir}: run failed ({error}); its manifest could not be written: {type(e).__name__}: {e}")
    return m


def manifest_config(cfg: DictConfig) -> dict:
    """The ``config`` a manifest records: :func:`recorded_config` with the run's ``output``."""
    config = recorded_config(cfg)
    config["output"] = OmegaConf.to_container(cfg.output, resolve=True)
    return config


#: the statuses a copy takes over from its source with the source's data files
COPIED = ("completed", "stopped")


def copy_run(src_dir: Path, cfg: DictConfig, run_dir: Path, run_id: str, overrides: list[str], *,
             save_config: bool = False) -> dict:
    """Make ``run_dir`` the same run as the one in ``src_dir`` (a sweep's job whose config hash is
    the source's: :mod:`conncbf.pipeline.sweep` runs such jobs once); return its manifest.

    A ``completed`` or ``stopped`` source: its data files are hard-linked into ``run_dir`` (copied
    where a link cannot be made), each through a temporary name, and ``run_dir`` gets a manifest of
    its own: its ``run_id``, ``overrides`` and ``config`` (:func:`recorded_config`, with its
    ``output``), ``same_as`` the source's run_id, everything else (status, summary, files,
    checksums, wall_s, started, host...) the source's. A ``running`` manifest (this process) is
    written before the first file and the final one after the last, so an interruption leaves a
    copy that reads ``interrupted``, never one that reads complete. A ``failed`` source: ``run_dir``
    is recorded ``failed`` with the source's error (``--resume`` reruns the source, then copies
    it). Any other source (interrupted, running, corrupt, absent): nothing is written and
    ``{"status": "not started", "error": ...}`` is returned. Like :func:`execute`, never raises
    for the copy's own trouble, and a folder another process holds is ``locked``.
    """
    run_dir, src_dir = Path(run_dir), Path(src_dir)
    try:
        src = read_manifest(src_dir)
        st, problem = run_status(src, src_dir, deep=False) if src is not None else ("not started", None)
    except (ConnCBFError, OSError) as e:
        src, st, problem = None, "corrupt", str(e)
    src_id = str((src or {}).get("same_as") or (src or {}).get("run_id") or src_dir.name)
    h = config_hash(cfg)
    if src is not None and src.get("config_hash") != h:
        st, problem = "changed", f"{src_dir} holds another config's run"
    if src is None or st not in (*COPIED, "failed"):
        why = f": {problem}" if problem else ""
        return {"run_id": run_id, "status": "not started", "error": f"the same run as {src_id}, which is {st}{why}"}
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with locked(run_dir, "run"):
            if is_complete(run_dir, h):
                m = read_manifest(run_dir)
                assert m is not None
                return {**m, "status": "skipped"}
            _remove_data_files(run_dir)
            if save_config:
                save_job_config(run_dir, cfg, overrides)
            config = manifest_config(cfg)
            own = {"run_id": run_id, "overrides": list(overrides), "config": config, "same_as": src_id}
            if st == "failed":
                m = {**src, **own, "files": [], "checksums": {},
                     "error": f"the same run as {src_id}, which failed: {src.get('error')}"}
                write_manifest(run_dir, m)
                return m
            write_manifest(run_dir, {**base_manifest(run_id, config, h, overrides), "same_as": src_id})
            for name in src.get("files") or []:
                if Path(name).name != name or name.startswith("."):
                    raise ConnCBFError(f"{src_dir}: data file {name!r} is not a plain name")
                with atomic_path(run_dir / name) as tmp:
                    try:
                        os.link(src_dir / name, tmp)
                    except OSError:  # another file system, or links not allowed: a copy
                        shutil.copyfile(src_dir / name, tmp)
            m = {**src, **own}
            write_manifest(run_dir, m)
            return m
    except LockedError as e:
        return {"run_id": run_id, "status": "locked", "error": str(e)}
    except Exception as e:
        why = _oserror(e) if isinstance(e, OSError) else f"{type(e).__name__}: {e}"
        return mark_failed(cfg, run_dir, run_id, overrides, f"copying the run {src_id}: {why}")


def save_job_config(run_dir: Path, cfg: DictConfig, overrides: list[str]) -> None:
    """``.hydra/config.yaml`` (the composed config) and ``.hydra/overrides.yaml``, as Hydra writes
    them for a job it launches; refused when ``.hydra`` leads out of the run folder (a symlink)."""
    d = run_dir / ".hydra"
    d.mkdir(exist_ok=True)
    if d.is_symlink() or not d.resolve().is_relative_to(run_dir.resolve()):
        raise ConnCBFError(f"{d}: leads out of the run folder (a symlink); nothing written there")
    atomic_write_bytes(d / "config.yaml", OmegaConf.to_yaml(cfg).encode())
    atomic_write_bytes(d / "overrides.yaml", OmegaConf.to_yaml(OmegaConf.create(list(overrides))).encode())


def _execute(cfg: DictConfig, run_dir: Path, run_id: str, overrides: list[str], spec: RunSpec | None,
             save_config: bool, progress: Callable[[int, int], None] | None) -> dict:
    h = config_hash(cfg)
    if is_complete(run_dir, h):
        m = read_manifest(run_dir)
        assert m is not None
        return {**m, "status": "skipped"}
    _remove_data_files(run_dir)  # stale files (and stream parts) of an interrupted or failed attempt
    if save_config:
        save_job_config(run_dir, cfg, overrides)
    config = manifest_config(cfg)
    m = base_manifest(run_id, config, h, overrides)
    try:
        write_manifest(run_dir, m)
    except OSError as e:  # e.g. ENOSPC before anything ran: report it, do not stop the sweep
        log.error(f"{run_dir}: cannot write the manifest: {_oserror(e)}")
        return {**m, "status": "failed", "error": _oserror(e)}
    t0 = time.perf_counter()
    logger: McapLogger | None = None
    try:
        spec = spec or build(cfg)
        m["warnings"] = config_warnings(spec)  # the lines `conncbf run` printed before the run
        if cfg.output.mcap:
            logger = McapLogger(
                run_dir / "run.mcap",
                spec.R,
                spec.positions.shape[1],
                int(cfg.output.flush_every),
                hz=float(cfg.output.mcap_hz),
                start_ns=ns_from_iso(m["started"]),
                obstacles=spec.obstacles,
            )
        mcap_s, io_acc = [0.0], [0.0]
        log_step = _timed(logger.on_step, mcap_s) if logger else None
        # the Parquet tables are streamed in chunks while the run goes (store.TableStream)
        stream = TableStream(
            run_dir, spec.R, spec.x0.shape[0], round(spec.T / spec.dt) + 1, {"run_id": run_id, "config_hash": h},
            distances=bool(cfg.output.distances), distances_max_rows=int(cfg.output.distances_max_rows),
            chunk_steps=TABLE_CHUNK_STEPS,
        )
        store_step = _timed(stream.on_step, io_acc)

        n_steps = round(spec.T / spec.dt) + 1

        def on_step(k: int, rec: StepRecord) -> None:
            store_step(k, rec)
            if log_step:
                log_step(k, rec)
            if progress:
                progress(k + 1, n_steps)

        result = simulate(spec.x0, spec.task, spec.filter(), spec.dt, spec.T, on_step=on_step)
        if logger:
            t = time.perf_counter()
            logger.close(ok=True)
            mcap_s[0] += time.perf_counter() - t
            logger = None
        t_io = time.perf_counter()
        stream.close()
        io_s = io_acc[0] + time.perf_counter() - t_io
        run_metrics = metrics(result, spec.params.eps, spec.params.d_min, R=spec.R, crossing=spec.crossing)
        summary = {**run_metrics.as_dict(), "verdict": run_metrics.verdict(),
                   "guarantee": run_metrics.guarantee(spec.controller), "stopped": result.stopped,
                   "message": result.message, "initial_edges": int(result.initial_edges.shape[0]),
                   "sim_wall_s": result.wall_s}
        summary["io_s"] = io_s  # Parquet tables
        summary["mcap_s"] = mcap_s[0]  # MCAP log (inside the simulation loop, included in sim_wall_s)
        files = expected_files(cfg)
        m.update(status="stopped" if result.stopped else "completed", steps=result.n_steps, summary=summary,
                 files=files, checksums=record_files(run_dir, files))
        if result.stopped:  # an infeasible QP under filter.infeasible=stop: the tables end there
            m["error"] = f"stopped at an infeasible QP: {result.message}"
    except Exception as e:  # recorded, not raised: the sweep goes on
        if logger:
            with contextlib.suppress(Exception):  # the run's own error is the one to record
                logger.close(ok=False)
        if isinstance(e, OSError):  # the data files of a failed write are garbage: free their space
            _remove_data_files(run_dir)
        m.update(
            status="failed",
            error=_oserror(e) if isinstance(e, OSError) else f"{type(e).__name__}: {e}",
            traceback=traceback.format_exc(limit=8),
        )
    m.update(ended=now_iso(), wall_s=time.perf_counter() - t0)
    _write_final(run_dir, m)
    return m


def _oserror(e: OSError) -> str:
    """``OSError: [Errno 28] No space left on device: 'path'`` on one line."""
    return " ".join(f"{type(e).__name__}: {e}".split())


def _remove_data_files(run_dir: Path) -> None:
    for f in DATA_FILES:
        for p in (run_dir / f, run_dir / (f + ".partial")):
            with contextlib.suppress(OSError):
                if p.is_dir():
                    shutil.rmtree(p)
                else:
                    p.unlink(missing_ok=True)
    for tmp in run_dir.glob(".*.tmp-*"):
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


def _write_final(run_dir: Path, m: dict) -> None:
    """Write the final manifest; when the disk is full, record the failure in place of the run
    (its data files removed to make room) and, failing that too, say so on one line. Never raises:
    the other jobs of a sweep go on."""
    try:
        write_manifest(run_dir, m)
        return
    except OSError as e:
        first = _oserror(e)
    _remove_data_files(run_dir)
    if m.get("status") != "failed":
        m.update(status="failed", error=f"writing the manifest: {first}", files=[], checksums={})
    try:
        write_manifest(run_dir, m)
    except OSError as e:
        log.error(f"{run_dir}: run {m.get('status')} ({m.get('error')}); the manifest could not be written: {_oserror(e)}")
