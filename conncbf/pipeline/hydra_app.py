"""The Hydra application behind ``conncbf run`` / ``conncbf sweep``.

The Typer CLI sets ``sys.argv`` and calls :func:`hydra_main`; Hydra composes the config, applies
the overrides and, for sweeps, hands each job to the launcher (joblib locally, submitit/SLURM
or Ray beyond one machine). Each job runs :func:`conncbf.pipeline.runner.execute`.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from conncbf.pipeline import config as _config  # noqa: F401  (registers the structured schema)
from conncbf.pipeline.runner import execute
from conncbf.pipeline.slurm import register_launcher

register_launcher()  # hydra/launcher=slurm (conncbf.pipeline.slurm)


@hydra.main(config_path="pkg://conncbf.conf", config_name="config", version_base="1.3")
def hydra_main(cfg: DictConfig) -> str:
    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    if hc.mode == RunMode.MULTIRUN:
        run_id = f"{cfg.output.sweep_id}/{hc.sweep.subdir}".rstrip("/")
    else:
        run_id = str(cfg.output.run_id)
    return execute(cfg, run_dir, run_id, list(hc.overrides.task))["status"]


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
            axes.append([o.input_line])
    return [list(c) for c in itertools.product(*axes)] if axes else [[]]
