"""``hydra/launcher=slurm``: hydra-submitit-launcher's SLURM launcher, quiet and robust to lost jobs.

The behaviour lives in :mod:`conncbf.pipeline.slurm`; Hydra only accepts launcher classes defined
under ``hydra_plugins``, hence this module.
"""

from __future__ import annotations

from collections.abc import Sequence

from hydra.core.utils import JobReturn
from hydra_plugins.hydra_submitit_launcher.submitit_launcher import SlurmLauncher as _PluginSlurmLauncher


class SlurmLauncher(_PluginSlurmLauncher):
    """Submits the sweep as one job array; waits for every job; marks runs of lost jobs failed."""

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from conncbf.pipeline.slurm import launch

        return launch(self, job_overrides, initial_job_idx)
