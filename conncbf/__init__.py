"""conncbf: multi-robot connectivity maintenance with Control Barrier Functions.

Reference implementation of Capelli & Sabattini, "Connectivity Maintenance: Global and Optimized
approach through Control Barrier Functions" (ICRA 2020).

The public surface (:data:`__all__`): the safety filter of eq. (qp) and its parameters
(:class:`SafetyFilter`, :class:`FilterParams`, the :class:`Filter` protocol, :class:`FilterStep`,
:data:`CONTROLLERS`), the simulator (:func:`simulate`, :class:`SimResult`), the tasks
(:func:`make_task` and the task classes), the motion models (:class:`SingleIntegrator`,
:class:`Unicycle`, :func:`make_dynamics`), λ2 and its gradient (:func:`fiedler`,
:func:`lambda2_gradient`), the errors, and the stored-run readers :func:`load` / :func:`catalog`.
Everything else is importable under its module (``conncbf.core.qp``, ``conncbf.core.cbf``, ...).

Every name is imported on first use (a module ``__getattr__`` over :data:`_PUBLIC`): ``import
conncbf`` loads this file only, and a module below it loads what that module imports and nothing
more (``import conncbf.pipeline.manifest`` loads no solver, SciPy, Hydra or Polars).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: public name -> the module that defines it
_PUBLIC: dict[str, str] = {
    "CONTROLLERS": "conncbf.core.control",
    "Filter": "conncbf.core.control",
    "FilterParams": "conncbf.core.control",
    "FilterStep": "conncbf.core.control",
    "SafetyFilter": "conncbf.core.control",
    "SimResult": "conncbf.core.sim",
    "simulate": "conncbf.core.sim",
    "Consensus": "conncbf.core.tasks",
    "Coverage": "conncbf.core.tasks",
    "Disgregative": "conncbf.core.tasks",
    "Task": "conncbf.core.tasks",
    "make_task": "conncbf.core.tasks",
    "SingleIntegrator": "conncbf.core.dynamics",
    "Unicycle": "conncbf.core.dynamics",
    "make_dynamics": "conncbf.core.dynamics",
    "fiedler": "conncbf.core.graph",
    "lambda2_gradient": "conncbf.core.graph",
    "ConnCBFError": "conncbf.errors",
    "InfeasibleError": "conncbf.errors",
    "ParameterError": "conncbf.errors",
    "catalog": "conncbf.pipeline.catalog",
    "load": "conncbf.pipeline.catalog",
}

if TYPE_CHECKING:
    from conncbf.core.control import CONTROLLERS, Filter, FilterParams, FilterStep, SafetyFilter
    from conncbf.core.dynamics import SingleIntegrator, Unicycle, make_dynamics
    from conncbf.core.graph import fiedler, lambda2_gradient
    from conncbf.core.sim import SimResult, simulate
    from conncbf.core.tasks import Consensus, Coverage, Disgregative, Task, make_task
    from conncbf.errors import ConnCBFError, InfeasibleError, ParameterError
    from conncbf.pipeline.catalog import catalog, load


def __getattr__(name: str) -> Any:
    # Import the defining module by its full name (never ``from conncbf.pipeline import catalog``,
    # which could resolve to this package's own lazy attribute and recurse) and cache the value, so
    # ``conncbf.catalog`` stays the function even after ``import conncbf.pipeline.catalog``.
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'conncbf' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_PUBLIC})


__all__ = [
    "CONTROLLERS",
    "ConnCBFError",
    "Consensus",
    "Coverage",
    "Disgregative",
    "Filter",
    "FilterParams",
    "FilterStep",
    "InfeasibleError",
    "ParameterError",
    "SafetyFilter",
    "SimResult",
    "SingleIntegrator",
    "Task",
    "Unicycle",
    "catalog",
    "fiedler",
    "lambda2_gradient",
    "load",
    "make_dynamics",
    "make_task",
    "simulate",
]
