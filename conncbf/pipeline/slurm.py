"""Sweeps on a SLURM cluster: Hydra's submitit launcher, made quiet and robust to lost jobs.

``hydra/launcher=slurm`` (``conf/hydra/launcher/slurm.yaml``) instantiates a subclass of
hydra-submitit-launcher's SLURM launcher. It submits the sweep as one job array exactly as the
plugin does, and changes three things in the submitting process only:

The launcher class is ``hydra_plugins.conncbf_slurm_launcher.slurm_launcher.SlurmLauncher`` (Hydra
takes launchers only from the ``hydra_plugins`` namespace); its ``launch`` is :func:`launch` here.

1. Job states come from ``squeue`` when the cluster keeps no accounting
   (``AccountingStorageType=accounting_storage/none``): submitit's watcher would call ``sacct``,
   print ``Bypassing sacct error … status may be inaccurate`` at every poll, and never learn that
   a cancelled job has ended (it would wait for ever). With accounting, ``sacct`` is used as usual.
   A logging filter on the ``submitit`` logger drops any remaining ``Bypassing sacct error`` line.
2. It waits for every job instead of stopping at the first one that ended without a result
   (``scancel``, time limit, node failure): such a job's run, if its manifest still says
   ``running``, is marked ``failed`` with the scheduler's state, so ``--resume`` reruns it and the
   other runs are still collected.
3. Nothing else: the worker side (``__call__``) is the plugin's, and each run records its SLURM job
   id in its manifest (``scheduler``, see :func:`conncbf.pipeline.manifest.scheduler_info`).
"""

from __future__ import annotations

import json
import logging
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra.core.utils import JobReturn, JobStatus, filter_overrides

log = logging.getLogger(__name__)

#: squeue states after which a job will not produce a result any more
_ENDED = {"COMPLETED", "CANCELLED", "FAILED", "TIMEOUT", "NODE_FAIL", "PREEMPTED", "BOOT_FAIL",
          "DEADLINE", "OUT_OF_MEMORY", "SPECIAL_EXIT", "REVOKED"}


class _NoSacctNoise(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "Bypassing sacct error" not in record.getMessage()


def quiet_submitit() -> None:
    """Install the filter that drops submitit's ``Bypassing sacct error`` warnings (idempotent)."""
    lg = logging.getLogger("submitit")
    if not any(isinstance(f, _NoSacctNoise) for f in lg.filters):
        lg.addFilter(_NoSacctNoise())


def accounting_enabled() -> bool:
    """True unless ``scontrol show config`` says ``AccountingStorageType=accounting_storage/none``."""
    try:
        out = subprocess.run(["scontrol", "show", "config"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return True
    for line in out.splitlines():
        if line.split("=", 1)[0].strip() == "AccountingStorageType":
            return line.split("=", 1)[1].strip() != "accounting_storage/none"
    return True


def squeue_states(job_ids: Sequence[str]) -> dict[str, str] | None:
    """``{"<array>_<task>": STATE}`` for the given array ids; None when squeue cannot be asked.

    Jobs squeue no longer lists (older than ``MinJobAge``) get ``GONE``.
    """
    ids = sorted({j.split("_")[0] for j in job_ids})
    if not ids:
        return {}
    try:
        p = subprocess.run(
            ["squeue", "-h", "-r", "--states=all", "-o", "%i|%T", "-j", ",".join(ids)],
            capture_output=True, text=True, timeout=60,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if p.returncode != 0 and "Invalid job id" not in p.stderr:
        return None
    states = {}
    for line in p.stdout.splitlines():
        jid, _, st = line.partition("|")
        states[jid.strip()] = st.strip().split()[0] if st.strip() else "UNKNOWN"
    return {j: states.get(j, "GONE") for j in job_ids}


def _install_squeue_watcher() -> None:
    """Make submitit's SLURM jobs read their state from squeue (no accounting on this cluster)."""
    from submitit.slurm import slurm as ss

    if isinstance(ss.SlurmJob.watcher, _SqueueWatcher):
        return
    ss.SlurmJob.watcher = _SqueueWatcher(delay_s=10)


try:
    from submitit.slurm.slurm import SlurmInfoWatcher as _Watcher
except ImportError:  # pragma: no cover - submitit is a dependency of the launcher plugin
    _Watcher = object  # type: ignore[assignment,misc]


class _SqueueWatcher(_Watcher):
    def update(self) -> None:
        todo = sorted(self._registered - self._finished)
        if not todo:
            return
        self._num_calls += 1
        st = squeue_states(todo)
        if st is not None:
            for jid, s in st.items():
                self._info_dict[jid] = {"JobID": jid, "State": "ENDED" if s == "GONE" else s}
        self._last_status_check = time.time()
        for jid in todo:
            if self.is_done(jid, mode="cache"):
                self._finished.add(jid)


def _mark_lost(sweep_dir: Path, job_id: str, state: str) -> str | None:
    """Mark ``failed`` the still-``running`` manifest of the run SLURM job ``job_id`` held."""
    from conncbf.pipeline.manifest import now_iso, write_manifest

    for p in sweep_dir.rglob("manifest.json"):
        try:
            m = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if (m.get("scheduler") or {}).get("job_id") == job_id and m.get("status") == "running":
            m.update(status="failed", error=f"SLURM job {job_id} ended {state} before the run finished",
                     ended=now_iso())
            write_manifest(p.parent, m)
            return str(p.parent)
    return None


def launch(launcher: Any, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> list[JobReturn]:
    """The body of ``SlurmLauncher.launch`` (``hydra_plugins/conncbf_slurm_launcher``)."""
    import submitit
    from hydra.core.singleton import Singleton
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
    from omegaconf import OmegaConf

    assert launcher.config is not None
    quiet_submitit()
    if not accounting_enabled():
        _install_squeue_watcher()
    # executor and parameters exactly as the plugin builds them
    init_params: dict[str, Any] = {"folder": launcher.params["submitit_folder"]}
    specific_init_keys = {"max_num_timeout"}
    init_params.update({f"slurm_{x}": y for x, y in launcher.params.items() if x in specific_init_keys})
    init_keys = specific_init_keys | {"submitit_folder"}
    executor = submitit.AutoExecutor(cluster="slurm", **init_params)
    baseparams = set(OmegaConf.structured(BaseQueueConf).keys())
    executor.update_parameters(
        **{x if x in baseparams else f"slurm_{x}": y for x, y in launcher.params.items() if x not in init_keys}
    )
    sweep_dir = Path(str(launcher.config.hydra.sweep.dir))
    sweep_dir.mkdir(parents=True, exist_ok=True)
    job_params: list[Any] = []
    for idx, overrides in enumerate(job_overrides, start=initial_job_idx):
        log.info(f"\t#{idx} : {' '.join(filter_overrides(overrides))}")
        job_params.append((list(overrides), "hydra.sweep.dir", idx, f"job_id_for_{idx}", Singleton.get_state()))
    jobs = executor.map_array(launcher, *zip(*job_params))
    log.info(f"SLURM job array {jobs[0].job_id.split('_')[0]}: {len(jobs)} jobs → {sweep_dir}")

    results: dict[int, JobReturn] = {}
    while len(results) < len(jobs):
        for i, j in enumerate(jobs):
            if i in results or not j.done():
                continue
            state = j.state
            if j.paths.result_pickle.exists() or state in ("COMPLETED", "ENDED"):
                try:  # (submitit waits a little for the result file of a completed job: slow shared FS)
                    results[i] = j.results()[0]
                    continue
                except Exception as e:  # no result pickle after all
                    log.debug(f"{type(e).__name__}: {e}")
            # cancelled, timed out, node lost: no result will come
            where = _mark_lost(sweep_dir, j.job_id, state)
            log.warning(f"SLURM job {j.job_id} ended {state} without a result ({where or 'no run had started'})")
            results[i] = JobReturn(
                overrides=list(job_overrides[i]), status=JobStatus.COMPLETED, _return_value=f"slurm {state}"
            )
        if len(results) < len(jobs):
            time.sleep(1.0)
    return [results[i] for i in range(len(jobs))]


def register_launcher() -> None:
    """Register the launcher with Hydra by hand: an editable install hides ``hydra_plugins`` modules
    from Hydra's scan (setuptools' import hook lists no modules), a wheel install does not."""
    from hydra.core.plugins import Plugins

    from hydra_plugins.conncbf_slurm_launcher.slurm_launcher import SlurmLauncher

    Plugins.instance().register(SlurmLauncher)
