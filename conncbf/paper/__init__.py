"""The paper's experiment set (one list), its claims and its metrics of record.

* :data:`EXPERIMENTS` -- the named Hydra configs ``conncbf/experiments/paper/<name>.yaml`` (paper order);
  :data:`LAUNCH_ORDER` is derived from it (longest runs first).
* :func:`run_experiment` -- compose, build and simulate one of them in-process.
* :mod:`conncbf.paper.claims` -- the ONE claims table (report, regress and tests read it).
* :mod:`conncbf.paper.record` -- the metrics of record (``conncbf/experiments/paper/metrics.csv``):
  measure, compare, ``regress --update``.

Importing this package loads neither Hydra, Polars nor the solver; :func:`run_experiment` does.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    from omegaconf import DictConfig

    from conncbf.core.sim import SimResult
    from conncbf.pipeline.build import RunSpec


class Experiment(NamedTuple):
    name: str  # conncbf/experiments/paper/<name>.yaml
    figure: str  # the paper figure it reproduces
    wall_s: float  # one-worker wall seconds on this machine class (launch order only)


#: The paper set, in the paper's order. The only list of experiments.
PAPER_SET: tuple[Experiment, ...] = (
    Experiment("consensus_global", "fig:consensus", 3.5),
    Experiment("consensus_none", "fig:consensus", 3.1),
    Experiment("disgregative_4", "fig:disgregative", 2.0),
    Experiment("disgregative_40", "fig:disgregative", 6.1),
    Experiment("coverage_global", "fig:coverage", 5.2),
    Experiment("coverage_local", "fig:coverage", 5.0),
    # the paper's QP as written (lambda2's row only), a finding compared in the reproduce summary
    Experiment("disgregative_40_l2only", "finding:l2only", 6.1),
    Experiment("coverage_global_l2only", "finding:l2only", 5.2),
)
EXPERIMENTS: tuple[str, ...] = tuple(e.name for e in PAPER_SET)
#: The same set, longest runs first: handing the longest jobs out first balances parallel workers.
LAUNCH_ORDER: tuple[str, ...] = tuple(e.name for e in sorted(PAPER_SET, key=lambda e: -e.wall_s))


def run_experiment(name: str) -> tuple[DictConfig, RunSpec, SimResult]:
    """Compose, build and simulate one named experiment (in-process, same path as ``conncbf run``)."""
    from conncbf.core.sim import simulate
    from conncbf.pipeline.build import build
    from conncbf.pipeline.config import compose_many

    (cfg,) = compose_many([[f"paper={name}"]])
    spec = build(cfg)
    r = simulate(spec.x0, spec.task, spec.filter(), spec.dt, spec.T)
    return cfg, spec, r


__all__ = ["EXPERIMENTS", "LAUNCH_ORDER", "PAPER_SET", "Experiment", "run_experiment"]
