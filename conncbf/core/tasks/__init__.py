"""Desired controllers (tasks): the paper's evaluation (Sec. VI) and the narrow passage (Sec. I)."""

from __future__ import annotations

from typing import Any

from conncbf.core.tasks.base import Task
from conncbf.core.tasks.consensus import Consensus
from conncbf.core.tasks.coverage import Coverage, Density, GaussianBump
from conncbf.core.tasks.disgregative import Disgregative
from conncbf.core.tasks.passage import Passage
from conncbf.errors import ParameterError

TASKS = ("consensus", "disgregative", "coverage", "passage")


def make_task(name: str, R: float, **params: Any) -> Task:
    """Build a task by name; ``params`` are the task's own fields (gain, domain, density, ...)."""
    if name == "consensus":
        return Consensus(R=R, **params)
    if name == "disgregative":
        return Disgregative(**params)
    if name == "coverage":
        dens = params.pop("density", None)
        if isinstance(dens, dict):
            bumps = [GaussianBump(tuple(b["mean"]), b["std"], b.get("weight", 1.0)) for b in dens.get("bumps", [])]
            dens = Density(base=dens.get("base", 1.0), bumps=bumps)
        if dens is not None:
            params["density"] = dens
        return Coverage(**params)
    if name == "passage":
        return Passage(**params)
    raise ParameterError("task", name, "must be one of " + "|".join(TASKS))


__all__ = ["TASKS", "Consensus", "Coverage", "Density", "Disgregative", "GaussianBump", "Passage", "Task", "make_task"]
