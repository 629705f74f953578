"""The Hydra application: Hydra's own flags (``--cfg``, ``--info``, shell completion) and sweeps
handed to a Hydra launcher (``hydra/launcher=joblib|submitit_local|slurm``).

:func:`call_hydra` sets ``sys.argv`` and calls :func:`hydra_main`; Hydra composes the config,
applies the overrides and, for sweeps, hands each job to the launcher. Each job runs
:func:`conncbf.pipeline.runner.execute` (composing and building its config where it runs). Local
sweeps and ``conncbf run`` do not come here: :mod:`conncbf.pipeline.sweep` composes each config
once and runs it itself.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import threading
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from conncbf.errors import ConnCBFError
from conncbf.pipeline import config as _config  # noqa: F401  (registers the structured schema)
from conncbf.pipeline.runner import execute
from conncbf.pipeline.slurm import register_launcher

log = logging.getLogger(__name__)
register_launcher()  # hydra/launcher=slurm (conncbf.pipeline.slurm)


#: set by ``conncbf sweep`` to its own pid; a launcher worker that is its direct child watches it
PARENT_ENV = "CONNCBF_SWEEP_PID"
_watching = False


def watch_parent(parent: int | None = None, interval_s: float = 0.5) -> bool:
    """In a launcher worker (a direct child of the ``conncbf sweep`` process: ``parent``, by default
    read from :data:`PARENT_ENV`), exit as soon as that process is gone, so that no worker outlives
    a ``kill -9`` of the sweep.

    The orphaned worker is re-parented, so ``os.getppid()`` changes: it then exits at once
    (``os._exit``, exit code 137 as for SIGKILL), leaving its run's manifest ``running``, which
    readers show as ``interrupted`` and ``--resume`` reruns. Processes that are not direct children
    (the sweep's own process with ``-j 1``, SLURM jobs under ``slurmstepd``) watch nothing.
    Returns True when a watcher is (already) running in this process.
    """
    global _watching
    if _watching:
        return True
    if parent is None:
        try:
            parent = int(os.environ.get(PARENT_ENV, ""))
        except ValueError:
            return False
    if os.getppid() != parent or parent == os.getpid():
        return False

    def loop() -> None:
        while os.getppid() == parent:
            time.sleep(interval_s)
        os._exit(137)

    threading.Thread(target=loop, name="conncbf-watch-parent", daemon=True).start()
    _watching = True
    return True


def is_copy(sweep_dir: Path, subdir: str) -> bool:
    """Is the job in ``subdir`` of the sweep a copy (``sweep.json``'s ``same_as``: the same config
    hash as an earlier job, :func:`conncbf.pipeline.sweep.run_sweep`)? A copy is not run."""
    try:
        meta = json.loads((sweep_dir / "sweep.json").read_bytes())
    except (OSError, ValueError):
        return False
    same = meta.get("same_as") if isinstance(meta, dict) else None
    return isinstance(same, dict) and subdir in same


@hydra.main(config_path="pkg://conncbf.conf", config_name="config", version_base="1.3")
def hydra_main(cfg: DictConfig) -> str:
    watch_parent()
    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    if hc.mode == RunMode.MULTIRUN:
        run_id = f"{cfg.output.sweep_id}/{hc.sweep.subdir}".rstrip("/")
        if is_copy(Path(str(cfg.output.root)) / str(cfg.output.sweep_id), str(hc.sweep.subdir)):
            return "copy"  # the same run as an earlier job: the sweep's process copies it after the launch
    else:
        run_id = str(cfg.output.run_id)
    try:  # never write outside the results root (check_folder_names refused such sweeps already)
        check_inside(run_dir, Path(str(cfg.output.root)))
    except ConnCBFError as e:
        log.error(str(e))
        return "rejected"
    return execute(cfg, run_dir, run_id, list(hc.overrides.task))["status"]


def call_hydra(argv: list[str]) -> None:
    """Run :func:`hydra_main` with ``argv`` as its command line (Hydra reads ``sys.argv``); a
    non-zero exit of Hydra's becomes :class:`~conncbf.errors.ConnCBFError` (Hydra printed why)."""
    import sys

    old = sys.argv
    sys.argv = ["conncbf", *argv]
    try:
        hydra_main()
    except SystemExit as e:
        if e.code not in (0, None):
            raise ConnCBFError("Hydra stopped with an error (see above)") from None
    finally:
        sys.argv = old


def expand_sweep(overrides: list[str]) -> list[list[str]]:
    """The jobs of a basic sweep: the cartesian product of every ``key=a,b,c`` / range / glob.

    Hydra's own parser is used, so the expansion is the one the basic sweeper performs.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides=overrides)
    axes: list[list[str]] = []
    for o in parsed:
        key = o.get_key_element()
        if o.is_sweep_override():
            axes.append([f"{key}={v}" for v in o.sweep_string_iterator()])
        else:
            axes.append([o.input_line or f"{key}={o.get_value_element_as_str()}"])
    return [list(c) for c in itertools.product(*axes)] if axes else [[]]


#: Keys Hydra leaves out of a job's folder name (``hydra.job.config.override_dirname.exclude_keys``)
_EXCLUDED = ("output.root", "output.sweep_id", "output.run_id", "hydra.launcher.n_jobs")
#: The longest file or folder name most file systems allow (bytes)
NAME_MAX = 255


def check_folder_names(combos: list[list[str]]) -> None:
    """Refuse, before anything is launched, a job whose ``key=value`` folder name is unsafe.

    Hydra puts each job's overrides into its folder name (``${hydra:job.override_dirname}``,
    joined with ``/``) unchanged: a value holding ``/`` (``../../tmp/x``) would write outside the
    sweep folder, a NUL byte or a name over 255 bytes makes the write fail mid-sweep.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    for combo in combos:
        for o in parser.parse_overrides(overrides=combo):
            key = o.get_key_element().lstrip("+~")
            if key.startswith("hydra") or key in _EXCLUDED:
                continue
            value = o.get_value_element_as_str() if o.value() is not None else ""
            name = f"{key}={value}"
            if "/" in value or "\\" in value or "\0" in value:
                raise ConnCBFError(
                    f"{key}={value!r}: a swept value becomes a folder name and may not contain '/', '\\' or NUL"
                )
            if len(name.encode()) > NAME_MAX:
                raise ConnCBFError(
                    f"{key}=…: the folder name '{key}=<value>' would be {len(name.encode())} bytes "
                    f"(file systems allow {NAME_MAX}); use a shorter value or a named config"
                )


def check_inside(path: Path, root: Path) -> None:
    """Raise :class:`~conncbf.errors.ConnCBFError` unless ``path`` resolves inside ``root``."""

    p, r = Path(path).resolve(), Path(root).resolve()
    if p != r and not p.is_relative_to(r):
        raise ConnCBFError(f"{path}: resolves to {p}, outside the results root {r}; nothing written")


def check_output_root(root: Path) -> None:
    """Refuse an ``output.root`` that is not a directory or cannot be written (probed with a
    temporary file in the nearest existing folder, which is removed: nothing is left behind)."""
    import tempfile

    root = Path(root)
    if root.exists() and not root.is_dir():
        raise ConnCBFError(f"output.root={root}: exists and is not a directory")
    probe = root
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise ConnCBFError(f"output.root={root}: {probe} is not a directory")
    try:
        with tempfile.TemporaryFile(dir=probe, prefix=".conncbf-probe-"):
            pass
    except OSError as e:
        raise ConnCBFError(f"output.root={root}: cannot write in {probe} ({e.strerror or e})") from None
