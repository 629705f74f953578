"""conncbf: multi-robot connectivity maintenance with Control Barrier Functions.

Reference implementation of Capelli & Sabattini, "Connectivity Maintenance: Global and Optimized
approach through Control Barrier Functions" (ICRA 2020).
"""

from __future__ import annotations

from conncbf.core.cbf import class_k, collision_constraints, connectivity_constraint, local_constraints
from conncbf.core.controllers import CONTROLLERS, FilterParams, SafetyController
from conncbf.core.filter import FilterResult, solve_qp
from conncbf.core.graph import edge_weights, fiedler, lambda2_gradient, laplacian
from conncbf.core.sim import SimResult, simulate
from conncbf.core.tasks import make_task
from conncbf.errors import ConnCBFError, InfeasibleError, ParameterError

__version__ = "0.1.0"


def __getattr__(name: str):
    # the catalog pulls in Polars: import it only when asked for
    if name in ("load", "catalog"):
        from conncbf.pipeline import catalog as _catalog

        return getattr(_catalog, name)
    raise AttributeError(f"module 'conncbf' has no attribute {name!r}")


__all__ = [
    "CONTROLLERS",
    "ConnCBFError",
    "FilterParams",
    "FilterResult",
    "InfeasibleError",
    "ParameterError",
    "SafetyController",
    "SimResult",
    "catalog",
    "class_k",
    "collision_constraints",
    "connectivity_constraint",
    "edge_weights",
    "fiedler",
    "lambda2_gradient",
    "laplacian",
    "load",
    "local_constraints",
    "make_task",
    "simulate",
    "solve_qp",
]
