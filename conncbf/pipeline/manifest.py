"""Run manifests: what a run was (config, hash, versions, host) and how it ended.

``manifest.json`` is rewritten atomically at each status change: ``running`` when the run starts,
then ``completed`` (after every data file is in place, each with its size and SHA-256 in
``checksums``), ``stopped`` (the simulation ended early at an infeasible QP, ``filter.infeasible=stop``;
its tables hold the steps up to there) or ``failed`` (with the error). Two more statuses are
derived when reading (:func:`run_status`): ``interrupted`` for a ``running`` manifest whose process
is gone (or has ended and awaits its parent's reaping), and ``corrupt`` for a completed run whose files are missing or differ from their recorded
size or checksum. A reader trusts a run's tables only when its status is ``completed``.
"""

from __future__ import annotations

import datetime as _dt
import functools
import hashlib
import json
import os
import platform
import secrets
import socket
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from conncbf.errors import ConnCBFError
from conncbf.pipeline.atomic import atomic_write_bytes

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
#: statuses written into manifests
STATUSES = ("running", "completed", "stopped", "failed")
#: statuses derived when reading (never written)
DERIVED = ("interrupted", "corrupt")
_CHUNK = 1 << 20
_PACKAGES = ("conncbf", "numpy", "scipy", "clarabel", "hydra-core", "omegaconf", "polars", "pyarrow", "mcap")


#: set by the ``conncbf`` entry point to the user's command line (JSON list), read in every worker
ARGV_ENV = "CONNCBF_ARGV"


def command_line() -> list[str]:
    """The command that started the run as the user typed it (``conncbf sweep ...``), else ``sys.argv``."""
    try:
        argv = json.loads(os.environ.get(ARGV_ENV, ""))
        if isinstance(argv, list) and all(isinstance(a, str) for a in argv):
            return argv
    except ValueError:
        pass
    return list(sys.argv)


def new_id(prefix: str = "") -> str:
    """Timestamp + random suffix: sortable and collision-free across parallel starts."""
    now = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return f"{prefix}{now}-{secrets.token_hex(3)}"


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


def versions() -> dict[str, str | None]:
    """The interpreter's and the pinned packages' versions: read once per process (the code that
    runs is the code imported at its start), a fresh copy each call."""
    return dict(_versions())


@functools.cache
def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    return out


def _checkout_state(here: Path) -> dict[str, Any] | None:
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return {"sha": sha.stdout.strip(), "dirty": bool(dirty.stdout.strip()), "source": "checkout"}
    except (OSError, subprocess.SubprocessError):
        return None


def _build_state() -> dict[str, Any] | None:
    try:
        from conncbf import _build_info  # written by setup.py's build_py
    except ImportError:
        return None
    sha = getattr(_build_info, "GIT_SHA", None)
    return {"sha": sha, "dirty": getattr(_build_info, "GIT_DIRTY", None), "source": "build"} if sha else None


def git_state(here: Path | None = None) -> dict[str, Any]:
    """Commit and dirty flag of the conncbf source that is running.

    Inside a git checkout (editable install, or run from the source tree): the working tree's
    commit (``source: checkout``). Otherwise (``pip install .``): the commit recorded at build time
    in ``conncbf/_build_info.py`` by ``setup.py`` (``source: build``). ``sha: None`` only when
    neither is known (e.g. built from an sdist outside git).
    """
    here = Path(__file__).resolve().parent if here is None else Path(here)
    return dict(_git_state(here))


@functools.cache
def _git_state(here: Path) -> dict[str, Any]:
    """:func:`git_state`, once per process and directory: the commit of the code this process
    imported (a sweep's runs, forked from it, inherit it; a commit made while it runs is not the
    code that runs)."""
    return _checkout_state(here) or _build_state() or {"sha": None, "dirty": None, "source": None}


def host_info() -> dict[str, Any]:
    return {"host": socket.gethostname(), "pid": os.getpid(), "platform": platform.platform()}


def scheduler_info() -> dict[str, Any] | None:
    """The batch job this run is part of (SLURM's environment in the worker), or None."""
    env = os.environ
    if "SLURM_JOB_ID" not in env:
        return None
    array, task = env.get("SLURM_ARRAY_JOB_ID"), env.get("SLURM_ARRAY_TASK_ID")
    return {"kind": "slurm", "job_id": f"{array}_{task}" if array and task else env["SLURM_JOB_ID"],
            "slurm_job_id": env["SLURM_JOB_ID"], "array_job_id": array, "array_task_id": task,
            "node": env.get("SLURMD_NODENAME"), "partition": env.get("SLURM_JOB_PARTITION")}


def write_manifest(run_dir: Path, manifest: dict) -> None:
    blob = json.dumps(manifest, indent=2, sort_keys=False, default=_json_default).encode()
    atomic_write_bytes(Path(run_dir) / MANIFEST, blob + b"\n")


def _json_default(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_manifest(run_dir: Path) -> dict | None:
    """The manifest of ``run_dir``, or None if absent; a corrupt one raises ConnCBFError."""
    p = Path(run_dir) / MANIFEST
    if not p.exists():
        return None
    try:
        m = json.loads(p.read_bytes())  # bytes: a non-UTF-8 byte is a ValueError here, not a crash
    except (OSError, ValueError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ConnCBFError(f"{p}: unreadable manifest ({' '.join(str(e).split())})") from None
    if not isinstance(m, dict) or "status" not in m:
        raise ConnCBFError(f"{p}: not a conncbf manifest")
    return m


def file_record(path: Path) -> dict[str, Any]:
    """``{"size": bytes, "sha256": hex}`` of one file (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return {"size": Path(path).stat().st_size, "sha256": h.hexdigest()}


def record_files(run_dir: Path, names: list[str]) -> dict[str, dict[str, Any]]:
    """The ``checksums`` entry of a manifest: :func:`file_record` of each data file."""
    return {n: file_record(Path(run_dir) / n) for n in names}


def verify_files(run_dir: Path, m: dict, *, deep: bool = True) -> str | None:
    """The first problem with a run's data files, or None when they are as recorded.

    Every file in ``m["files"]`` must exist; where ``m["checksums"]`` records it (manifests
    written since schema 1.1), its size must match and, with ``deep``, its SHA-256 too.
    """
    sums = m.get("checksums") or {}
    for name in m.get("files") or []:
        p = Path(run_dir) / name
        try:
            size = p.stat().st_size
        except OSError:
            return f"{p}: missing"
        rec = sums.get(name)
        if not rec:
            continue
        if size != rec.get("size"):
            return f"{p}: {size} bytes, {rec.get('size')} recorded (truncated or overwritten)"
        if deep:
            try:
                got = file_record(p)["sha256"]
            except OSError as e:
                return f"{p}: unreadable ({e.strerror or e})"
            if got != rec.get("sha256"):
                return f"{p}: SHA-256 differs from the one recorded (damaged)"
    return None


def run_status(m: dict, run_dir: Path | None = None, *, deep: bool = True) -> tuple[str, str | None]:
    """``(status, problem)``: :func:`effective_status`, plus ``corrupt`` (with the problem, naming
    the file) for a ``completed`` or ``stopped`` run whose files fail :func:`verify_files` when ``run_dir`` is given."""
    st = effective_status(m)
    if st in ("completed", "stopped") and run_dir is not None:
        problem = verify_files(run_dir, m, deep=deep)
        if problem:
            return "corrupt", problem
    return st, None


def effective_status(m: dict, run_dir: Path | None = None) -> str:
    """``interrupted`` for a ``running`` manifest whose process no longer exists on this host or
    has ended unreaped (a zombie);
    with ``run_dir``, ``corrupt`` for a completed run whose files are damaged (:func:`run_status`)."""
    if run_dir is not None:
        return run_status(m, run_dir)[0]
    if m.get("status") != "running":
        return str(m.get("status"))
    h = m.get("host") or {}
    if h.get("host") == socket.gethostname() and isinstance(h.get("pid"), int):
        try:
            os.kill(h["pid"], 0)
        except ProcessLookupError:
            return "interrupted"
        except PermissionError:
            pass
        if _zombie(h["pid"]):  # killed, not yet reaped by its parent (e.g. a sweep killed as a group)
            return "interrupted"
    return "running"


def _zombie(pid: int) -> bool:
    """Whether ``pid`` has ended but not been reaped (``Z``/``X`` in ``/proc/<pid>/stat``; False
    where there is no ``/proc``): its id still answers a signal, yet it runs nothing."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return False
    state = stat[stat.rfind(b")") + 2:stat.rfind(b")") + 3]  # the field after "(comm)"
    return state in (b"Z", b"X")


def base_manifest(run_id: str, config: dict, config_hash: str | None, overrides: list[str]) -> dict:
    return {
        "schema_version": SCHEMA_VERSION,
        "run_id": run_id,
        "status": "running",
        "config_hash": config_hash,
        "config": config,
        "overrides": list(overrides),
        "git": git_state(),
        "versions": versions(),
        "host": host_info(),
        "scheduler": scheduler_info(),
        "argv": command_line(),
        "started": now_iso(),
        "ended": None,
        "wall_s": None,
        "steps": None,
        "error": None,
        "warnings": [],  # config_warnings of the run's config (e.g. filter.gain × sim.dt > 1)
        "summary": None,
        "files": [],
        "checksums": {},
        "same_as": None,  # a sweep's copy: the run_id of the run whose results these are (conncbf.pipeline.runner.copy_run)
    }
