"""Structured configs (the schema of ``conf/``) and the translation of a config into library objects.

OmegaConf checks types against these dataclasses when a config is composed; :func:`build` then
checks ranges by constructing the library objects, which raise
:class:`~conncbf.errors.ParameterError` naming the key and the allowed range.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, fields
from typing import Any, List, Optional

import numpy as np
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from conncbf.core import layouts
from conncbf.core.controllers import CONTROLLERS, FilterParams
from conncbf.core.sim import validate_setup
from conncbf.core.tasks import TASKS, Task, make_task
from conncbf.errors import ParameterError


@dataclass
class BumpConf:
    mean: List[float] = field(default_factory=lambda: [5.0, 5.0])
    std: float = 1.0
    weight: float = 1.0


@dataclass
class DensityConf:
    base: float = 1.0
    bumps: List[BumpConf] = field(default_factory=list)


@dataclass
class TaskConf:
    name: str = "consensus"
    gain: float = 1.0
    weighting: str = "weighted"
    domain: List[float] = field(default_factory=lambda: [0.0, 10.0, 0.0, 10.0])
    resolution: int = 100
    density: DensityConf = field(default_factory=DensityConf)


@dataclass
class ControllerConf:
    name: str = "global"


@dataclass
class RobotsConf:
    n: int = 4
    dim: int = 2
    R: float = 4.0
    dynamics: str = "single_integrator"
    layout: str = "random"
    spacing: float = 1.0
    radius: float = 2.0
    box: Optional[float] = None
    jitter: float = 0.0
    positions: Optional[List[Any]] = None  # N points; checked for shape and finiteness in build()


@dataclass
class SimConf:
    dt: float = 0.01
    T: float = 20.0


@dataclass
class FilterConf:
    eps: float = 0.1
    gain: float = 1.0
    alpha: str = "linear"
    d_min: float = 0.5
    collision_gain: Optional[float] = None
    u_max: Optional[float] = None
    infeasible: str = "relax"
    slack_penalty: float = 1e6
    eig_band: float = 0.05
    eig_max: int = 4
    tol: float = 1e-9
    solver: str = "clarabel"


@dataclass
class OutputConf:
    root: str = "results"
    run_id: str = MISSING
    sweep_id: str = MISSING
    mcap: bool = True
    distances: bool = True
    flush_every: int = 50
    mcap_hz: float = 20.0


@dataclass
class Config:
    task: TaskConf = field(default_factory=TaskConf)
    controller: ControllerConf = field(default_factory=ControllerConf)
    robots: RobotsConf = field(default_factory=RobotsConf)
    sim: SimConf = field(default_factory=SimConf)
    filter: FilterConf = field(default_factory=FilterConf)
    output: OutputConf = field(default_factory=OutputConf)
    experiment: str = "adhoc"
    seed: int = 0


def register() -> None:
    ConfigStore.instance().store(name="schema", node=Config)


register()

DYNAMICS = ("single_integrator",)
LAYOUTS = ("random", "grid", "circle", "explicit", *layouts.PAPER_LAYOUTS)

#: Keys that do not change a run's results (excluded from the config hash).
NON_SCIENCE_KEYS = ("output",)


@dataclass
class RunSpec:
    """Everything :func:`conncbf.simulate` needs, built and range-checked from a config."""

    x0: np.ndarray
    task: Task
    controller: str
    R: float
    params: FilterParams
    dt: float
    T: float


def initial_positions(r: Any, seed: int, d_min: float) -> np.ndarray:
    n, dim = int(r.n), int(r.dim)
    if n < 2:
        raise ParameterError("robots.n", n, "must be >= 2")
    if dim < 2:
        raise ParameterError("robots.dim", dim, "must be 2 or 3")
    if dim > 3:
        raise ParameterError("robots.dim", dim, "must be 2 or 3")
    if r.layout not in LAYOUTS:
        raise ParameterError("robots.layout", r.layout, "must be one of " + "|".join(LAYOUTS))
    if r.layout == "random":
        return layouts.random_connected(n, float(r.R), dim, r.box, d_min, seed)
    if r.layout == "grid":
        return layouts.grid(n, float(r.spacing), dim, float(r.jitter), seed)
    if r.layout == "circle":
        return layouts.circle(n, float(r.radius), dim)
    if r.layout == "explicit":
        if r.positions is None:
            raise ParameterError("robots.positions", None, "layout=explicit needs a list of N points")
        x = np.asarray(OmegaConf.to_container(r.positions) if OmegaConf.is_config(r.positions) else r.positions, dtype=float)
        if x.shape != (n, dim):
            raise ParameterError("robots.positions", f"shape {x.shape}", f"must be robots.n x robots.dim = ({n}, {dim})")
        return x
    x = layouts.named(r.layout)
    if x.shape[0] != n or x.shape[1] != dim:
        raise ParameterError("robots.n", n, f"layout {r.layout} has {x.shape[0]} robots in {x.shape[1]}-D")
    return x


def build(cfg: DictConfig | Config) -> RunSpec:
    """Turn a composed config into a :class:`RunSpec`, checking every range first."""
    r, f, s, t = cfg.robots, cfg.filter, cfg.sim, cfg.task
    if "output" in cfg and not float(cfg.output.get("mcap_hz", 0.0)) >= 0:
        raise ParameterError("output.mcap_hz", cfg.output.mcap_hz, "must be >= 0 (0: every step)")
    if r.dynamics not in DYNAMICS:
        raise ParameterError("robots.dynamics", r.dynamics, "must be one of " + "|".join(DYNAMICS))
    if cfg.controller.name not in CONTROLLERS:
        raise ParameterError("controller", cfg.controller.name, "must be one of " + "|".join(CONTROLLERS))
    if t.name not in TASKS:
        raise ParameterError("task", t.name, "must be one of " + "|".join(TASKS))
    # the `filter` group and FilterParams hold the same keys (one place to add a new one)
    params = FilterParams(**{fld.name: f[fld.name] for fld in fields(FilterParams)})
    if not float(r.R) > 0:
        raise ParameterError("robots.R", r.R, "must be > 0")
    if params.d_min >= float(r.R):
        raise ParameterError("filter.d_min", params.d_min, f"must be < robots.R = {r.R}")
    x0 = initial_positions(r, int(cfg.seed), float(f.d_min))
    task_params: dict[str, Any] = {"gain": t.gain}
    if t.name == "consensus":
        task_params["weighting"] = t.weighting
    if t.name == "coverage":
        if int(r.dim) != 2:
            raise ParameterError("robots.dim", r.dim, "task=coverage needs dim = 2")
        task_params.update(
            domain=tuple(t.domain),
            resolution=int(t.resolution),
            density=OmegaConf.to_container(t.density) if OmegaConf.is_config(t.density) else t.density,
        )
    task = make_task(t.name, float(r.R), **task_params)
    validate_setup(x0, float(r.R), params, float(s.dt), float(s.T), cfg.controller.name)
    return RunSpec(x0, task, cfg.controller.name, float(r.R), params, float(s.dt), float(s.T))


def science_dict(cfg: DictConfig) -> dict:
    """The resolved config minus keys that cannot change the results (output paths...)."""
    d = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(d, dict)
    for k in NON_SCIENCE_KEYS:
        d.pop(k, None)
    return d


def config_hash(cfg: DictConfig) -> str:
    """SHA-256 (first 16 hex) of the canonical JSON of :func:`science_dict`."""
    blob = json.dumps(science_dict(cfg), sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def compose(overrides: list[str] | None = None) -> DictConfig:
    """Compose the packaged config with Hydra's Compose API (no output dirs, no launcher)."""
    return compose_many([list(overrides or [])])[0]


def compose_many(override_sets: list[list[str]]) -> list[DictConfig]:
    """Compose one config per override list, inside a single Hydra initialisation."""
    from hydra import compose as _compose
    from hydra import initialize_config_module

    with initialize_config_module(config_module="conncbf.conf", version_base="1.3"):
        return [_compose(config_name="config", overrides=list(o)) for o in override_sets]
