"""Simulator: single integrator ``ẋ = u`` (eq. sinint), forward Euler ``x⁺ = x + dt·u``.

:func:`simulate` composes a task (desired input), a safety filter (the
:class:`~conncbf.core.control.SafetyFilter` a user builds, or any object with the
:class:`~conncbf.core.control.Filter` protocol) and the integrator, Gymnasium style
(``filter.reset(x0)``, then ``filter.step(x, u_des)`` per step), and returns a :class:`SimResult` with one entry per step ``k = 0..K``
(``K = round(T/dt)``): the state at ``t_k = k·dt``, the input computed there, and the figures of
the filter. The input of the last row is computed (so every row is complete) but not applied.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from conncbf.core.control import Filter, FilterParams, check_filter_setup
from conncbf.core.graph import check_positions, edges, fiedler, min_pairwise_distance, pairwise_distances
from conncbf.core.record import EDGE_TOL, STEP_FIELD_NAMES, StepRecord
from conncbf.core.tasks.base import Task
from conncbf.errors import ConnCBFError, ParameterError, check_positive

_REC_KEYS = ("x", "u", "u_des", "edge_kept", *STEP_FIELD_NAMES)
#: per-step figures the filter itself reports (FilterStep attributes of the same name)
_FILTER_STEP_KEYS = ("eig_dim", "n_collision_rows", "collision_binding", "discrete_margin", "discrete_retries")


@dataclass
class SimResult:
    """Per-step arrays of one simulation (index 0 is the initial state)."""

    t: np.ndarray
    x: np.ndarray  # (K+1, N, n)
    u: np.ndarray  # (K+1, N, n)
    u_des: np.ndarray  # (K+1, N, n)
    lambda2: np.ndarray
    h: np.ndarray
    degenerate: np.ndarray
    min_distance: np.ndarray
    locational_cost: np.ndarray
    qp_status: np.ndarray
    qp_iterations: np.ndarray
    qp_solve_s: np.ndarray
    slack: np.ndarray
    n_constraints: np.ndarray
    n_active: np.ndarray
    initial_edges: np.ndarray  # (E, 2)
    edge_kept: np.ndarray  # (K+1, E) bool: initial edge still within R
    eig_dim: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    n_collision_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    collision_binding: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    discrete_margin: np.ndarray = field(default_factory=lambda: np.zeros(0))
    discrete_retries: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    stopped: bool = False
    message: str = ""
    wall_s: float = 0.0
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        # the filter's own per-step figures (issue 9) default to "not reported" for results built
        # without them: 0 counts, NaN margins, one per step
        K = int(np.asarray(self.t).shape[0])
        for name in _FILTER_STEP_KEYS:
            if np.asarray(getattr(self, name)).size != K:
                setattr(self, name, np.full(K, np.nan) if name == "discrete_margin" else np.zeros(K, dtype=int))

    @property
    def n_steps(self) -> int:
        return int(self.t.shape[0])

    @property
    def edges_kept(self) -> np.ndarray:
        return self.edge_kept.sum(axis=1)

    def summary(self) -> dict:
        H = self.locational_cost
        return {
            "steps": self.n_steps,
            "min_lambda2": float(np.min(self.lambda2)),
            "final_lambda2": float(self.lambda2[-1]),
            "min_distance": float(np.min(self.min_distance)),
            "final_H": float(H[-1]) if np.isfinite(H[-1]) else None,
            "max_slack": float(np.max(self.slack)),
            "n_relaxed": int(np.sum(self.qp_status == "relaxed")),
            "n_degenerate": int(np.sum(self.degenerate)),
            "stopped": self.stopped,
            "message": self.message,
        }


def check_run(x0: np.ndarray, R: float, dt: float, T: float) -> np.ndarray:
    """Check the run's own parameters (positions, step, horizon, initial connectivity)."""
    x0 = check_positions(x0, "robots.positions")
    check_positive("sim.dt", dt)
    check_positive("sim.T", T)
    if T / dt > 10_000_000:
        raise ParameterError("sim.T", T, f"gives {T / dt:.0f} steps with sim.dt={dt}; at most 1e7")
    lam = fiedler(x0, R).lambda2
    if not lam > 1e-12:
        raise ParameterError(
            "robots.positions",
            f"lambda2={lam:.3g}",
            "the initial graph is disconnected; the paper requires x(0) in D = {lambda2 > 0}",
        )
    return x0


def validate_setup(
    x0: np.ndarray, R: float, params: FilterParams, dt: float, T: float, controller: str
) -> np.ndarray:
    """Check every parameter before anything runs; raise :class:`ParameterError` naming it."""
    x0 = check_positions(x0, "robots.positions")
    check_filter_setup(controller, R, params)
    return check_run(x0, R, dt, T)


def _record(k: int, x: np.ndarray, u_des: np.ndarray, step, task: Task, E: np.ndarray, R: float, dt: float):
    """The :class:`StepRecord` of step ``k``."""
    res = step.result
    if E.size:
        d = x[E[:, 0]] - x[E[:, 1]]
        kept = np.einsum("pk,pk->p", d, d) <= (R + EDGE_TOL) ** 2
    else:
        kept = np.zeros(0, dtype=bool)
    return StepRecord(
        x=x.copy(),
        u=step.u,
        u_des=u_des,
        edge_kept=kept,
        t=k * dt,
        lambda2=step.lambda2,
        h=step.h,
        min_distance=min_pairwise_distance(x),
        locational_cost=task.locational_cost(x),
        n_constraints=res.n_constraints if res else 0,
        n_active=res.n_active if res else 0,
        qp_status=str(res.status) if res else "off",  # the plain str value
        qp_iterations=res.iterations if res else 0,
        qp_solve_s=res.solve_time if res else 0.0,
        slack=res.slack if res else 0.0,
        edges_kept=int(kept.sum()),
        degenerate=step.degenerate,
        **{k: getattr(step, k) for k in _FILTER_STEP_KEYS if hasattr(step, k)},
    )


def _run_loop(
    x: np.ndarray,
    task: Task,
    flt: Filter,
    E: np.ndarray,
    K: int,
    dt: float,
    out: dict[str, list],
    on_step: Callable[[int, StepRecord], None] | None,
) -> tuple[bool, str]:
    """Steps 0..K of :func:`simulate`, appending each step's record to ``out``."""
    for k in range(K + 1):
        u_des = np.asarray(task.desired(x, k * dt), dtype=float)
        step = flt.step(x, u_des)
        rec = _record(k, x, u_des, step, task, E, flt.R, dt)
        for key in _REC_KEYS:
            out[key].append(getattr(rec, key))
        if on_step is not None:
            on_step(k, rec)
        if step.result is not None and not step.result.found:
            return True, f"step {k} (t={rec.t:.3f}s): {step.result.message}"
        if k < K:
            x = x + dt * step.u
            if not np.all(np.isfinite(x)):
                raise ConnCBFError(f"state became non-finite at step {k + 1}")
    return False, ""


def _describe(flt: Filter, dt: float, T: float) -> dict:
    params = getattr(flt, "params", None)
    extra = dict(vars(params)) if dataclasses.is_dataclass(params) else {}
    return {"R": flt.R, "dt": dt, "T": T, "controller": getattr(flt, "kind", type(flt).__name__), **extra}


def simulate(
    x0: np.ndarray,
    task: Task,
    filter: Filter,
    dt: float = 0.01,
    T: float = 20.0,
    on_step: Callable[[int, StepRecord], None] | None = None,
) -> SimResult:
    """Run ``task`` through ``filter`` from ``x0`` (N, n) for ``T`` seconds with Euler step ``dt``.

    ``filter`` is e.g. ``SafetyFilter("global", R, FilterParams(), initial_x=x0)``; it is
    ``reset(x0)`` first, so a filter object can run several episodes. ``on_step(k, rec)``
    (optional) receives each step's :class:`StepRecord` as it is produced, e.g. to stream it to a
    log. With the ``stop`` policy an infeasible step ends the run (``stopped=True``).
    """
    if not isinstance(filter, Filter):
        raise ParameterError("filter", type(filter).__name__, "must have R, reset(x0) and step(x, u_des)")
    x = check_run(x0, filter.R, dt, T).copy()
    filter.reset(x, dt=dt)
    E = edges(x, filter.R)
    K = round(T / dt)
    rec: dict[str, list] = {k: [] for k in _REC_KEYS}
    wall0 = time.perf_counter()
    # The per-step matrices are small (tens to a few thousand rows): OpenBLAS' thread pool costs
    # more than it gains there, and parallel sweep workers would oversubscribe the cores.
    blas = threadpool_limits(limits=1, user_api="blas")
    try:
        stopped, message = _run_loop(x, task, filter, E, K, dt, rec, on_step)
    finally:
        blas.restore_original_limits()
    wall = time.perf_counter() - wall0
    return SimResult(
        t=np.asarray(rec["t"]),
        x=np.asarray(rec["x"]),
        u=np.asarray(rec["u"]),
        u_des=np.asarray(rec["u_des"]),
        lambda2=np.asarray(rec["lambda2"]),
        h=np.asarray(rec["h"]),
        degenerate=np.asarray(rec["degenerate"], dtype=bool),
        min_distance=np.asarray(rec["min_distance"]),
        locational_cost=np.asarray(rec["locational_cost"], dtype=float),
        qp_status=np.asarray(rec["qp_status"], dtype=object),
        qp_iterations=np.asarray(rec["qp_iterations"], dtype=int),
        qp_solve_s=np.asarray(rec["qp_solve_s"]),
        slack=np.asarray(rec["slack"]),
        n_constraints=np.asarray(rec["n_constraints"], dtype=int),
        n_active=np.asarray(rec["n_active"], dtype=int),
        initial_edges=E,
        edge_kept=np.asarray(rec["edge_kept"], dtype=bool).reshape(len(rec["t"]), E.shape[0]),
        **{k: np.asarray(rec[k]) for k in _FILTER_STEP_KEYS},
        stopped=stopped,
        message=message,
        wall_s=wall,
        params=_describe(filter, dt, T),
    )


__all__ = ["SimResult", "check_run", "pairwise_distances", "simulate", "validate_setup"]
