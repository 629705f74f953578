"""conncbf: multi-robot connectivity maintenance with Control Barrier Functions.

Reference implementation of Capelli & Sabattini, "Connectivity Maintenance: Global and Optimized
approach through Control Barrier Functions" (ICRA 2020).

``import conncbf`` loads the maths layer only (NumPy, SciPy, Clarabel): no Hydra, Polars,
pyarrow, matplotlib or mcap. ``conncbf.load`` / ``conncbf.catalog`` import the catalog on first use.
"""

from __future__ import annotations

from typing import Any

from conncbf.core.cbf import class_k, collision_constraints, local_constraints
from conncbf.core.control import CONTROLLERS, Filter, FilterParams, FilterStep, SafetyFilter
from conncbf.core.graph import edge_weights, fiedler, lambda2_gradient, laplacian
from conncbf.core.qp import QPProblem, QPResult, QPStatus, solve_problem, solve_qp
from conncbf.core.sim import SimResult, simulate
from conncbf.core.tasks import make_task
from conncbf.errors import ConnCBFError, InfeasibleError, ParameterError

__version__ = "0.1.0"

_LAZY = ("load", "catalog")


def __getattr__(name: str) -> Any:
    # The catalog pulls in Polars: import it only when asked for. Import the module by its full
    # name (never ``from conncbf.pipeline import catalog``, which could resolve to this package's
    # own lazy attribute) and cache the function, so ``conncbf.catalog`` stays the function even
    # after ``import conncbf.pipeline.catalog``.
    if name in _LAZY:
        import importlib

        mod = importlib.import_module("conncbf.pipeline.catalog")
        value = getattr(mod, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'conncbf' has no attribute {name!r}")


__all__ = [
    "CONTROLLERS",
    "ConnCBFError",
    "Filter",
    "FilterParams",
    "FilterStep",
    "InfeasibleError",
    "ParameterError",
    "QPProblem",
    "QPResult",
    "QPStatus",
    "SafetyFilter",
    "SimResult",
    "catalog",
    "class_k",
    "collision_constraints",
    "edge_weights",
    "fiedler",
    "lambda2_gradient",
    "laplacian",
    "load",
    "local_constraints",
    "make_task",
    "simulate",
    "solve_problem",
    "solve_qp",
]
