"""Backends by name, as in ``qpsolvers.available_solvers``: each maps a :class:`QPProblem` to a
:class:`Solution`. The built-in ones are registered on import of :mod:`conncbf.core.qp`."""

from __future__ import annotations

from collections.abc import Callable

from conncbf.core.qp.problem import QPProblem, Solution
from conncbf.errors import ParameterError

Backend = Callable[[QPProblem], Solution]

_BACKENDS: dict[str, Backend] = {}


def register(name: str, backend: Backend) -> None:
    """Make ``backend`` available as ``name`` (replaces an existing one of that name)."""
    _BACKENDS[name] = backend


def get(name: str) -> Backend:
    """The backend called ``name``, or :class:`ParameterError` naming the known ones."""
    try:
        return _BACKENDS[name]
    except KeyError:
        raise ParameterError("qp.backend", name, "must be one of " + "|".join(sorted(_BACKENDS))) from None


def available() -> tuple[str, ...]:
    """Names of the registered backends."""
    return tuple(sorted(_BACKENDS))
