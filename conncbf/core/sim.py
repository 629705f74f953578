"""Simulator: single integrator ``ẋ = u`` (eq. sinint), forward Euler ``x⁺ = x + dt·u``.

:func:`simulate` composes a task (desired input), a :class:`~conncbf.core.controllers.SafetyController`
and the integrator, and returns a :class:`SimResult` with one entry per step ``k = 0..K``
(``K = round(T/dt)``): the state at ``t_k = k·dt``, the input computed there, and the figures of
the filter. The input of the last row is computed (so every row is complete) but not applied.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from conncbf.core.controllers import CONTROLLERS, FilterParams, SafetyController
from conncbf.core.graph import check_positions, fiedler, min_pairwise_distance, pairwise_distances
from conncbf.core.record import STEP_FIELD_NAMES, StepRecord
from conncbf.core.tasks.base import Task
from conncbf.errors import ConnCBFError, ParameterError, check_positive

_REC_KEYS = ("x", "u", "u_des", "edge_kept", *STEP_FIELD_NAMES)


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
    stopped: bool = False
    message: str = ""
    wall_s: float = 0.0
    params: dict = field(default_factory=dict)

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


def validate_setup(
    x0: np.ndarray, R: float, params: FilterParams, dt: float, T: float, controller: str
) -> np.ndarray:
    """Check every parameter before anything runs; raise :class:`ParameterError` naming it."""
    x0 = check_positions(x0, "robots.positions")
    check_positive("robots.R", R)
    check_positive("sim.dt", dt)
    check_positive("sim.T", T)
    if controller not in CONTROLLERS:
        raise ParameterError("controller", controller, "must be one of " + "|".join(CONTROLLERS))
    if params.d_min >= R:
        raise ParameterError("filter.d_min", params.d_min, f"must be < robots.R = {R}")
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


def _run_loop(
    x: np.ndarray,
    task: Task,
    ctrl: SafetyController,
    E: np.ndarray,
    K: int,
    dt: float,
    R: float,
    out: dict[str, list],
    on_step: Callable[[int, StepRecord], None] | None,
) -> tuple[bool, str]:
    """Steps 0..K of :func:`simulate`, appending each step's record to ``out``."""
    for k in range(K + 1):
        t = k * dt
        u_des = np.asarray(task.desired(x, t), dtype=float)
        step = ctrl.step(x, u_des)
        res = step.result
        if E.size:
            d = x[E[:, 0]] - x[E[:, 1]]
            kept = np.einsum("pk,pk->p", d, d) <= R * R
        else:
            kept = np.zeros(0, dtype=bool)
        rec = StepRecord(
            x=x.copy(),
            u=step.u,
            u_des=u_des,
            edge_kept=kept,
            t=t,
            lambda2=step.lambda2,
            h=step.h,
            min_distance=min_pairwise_distance(x),
            locational_cost=task.locational_cost(x),
            n_constraints=res.n_constraints if res else 0,
            n_active=res.n_active if res else 0,
            qp_status=res.status if res else "off",
            qp_iterations=res.iterations if res else 0,
            qp_solve_s=res.solve_time if res else 0.0,
            slack=res.slack if res else 0.0,
            edges_kept=int(kept.sum()),
            degenerate=step.degenerate,
        )
        for key in _REC_KEYS:
            out[key].append(getattr(rec, key))
        if on_step is not None:
            on_step(k, rec)
        if res is not None and not res.success:
            return True, f"step {k} (t={t:.3f}s): {res.message}"
        if k < K:
            x = x + dt * step.u
            if not np.all(np.isfinite(x)):
                raise ConnCBFError(f"state became non-finite at step {k + 1}")
    return False, ""


def simulate(
    x0: np.ndarray,
    task: Task,
    controller: str,
    R: float,
    params: FilterParams | None = None,
    dt: float = 0.01,
    T: float = 20.0,
    sigma: float | None = None,
    on_step: Callable[[int, StepRecord], None] | None = None,
) -> SimResult:
    """Run ``task`` under ``controller`` from ``x0`` (N, n) for ``T`` seconds with Euler step ``dt``.

    ``on_step(k, row)`` (optional) receives each step's record as it is produced, e.g. to stream
    it to a log. With the ``stop`` policy an infeasible step ends the run (``stopped=True``).
    """
    params = params or FilterParams()
    x = validate_setup(x0, R, params, dt, T, controller).copy()
    ctrl = SafetyController(controller, R, params, initial_x=x, sigma=sigma)
    E = ctrl.initial_edges
    K = int(round(T / dt))
    N, n = x.shape
    rec: dict[str, list] = {k: [] for k in _REC_KEYS}
    wall0 = time.perf_counter()
    # The per-step matrices are small (tens to a few thousand rows): OpenBLAS' thread pool costs
    # more than it gains there, and parallel sweep workers would oversubscribe the cores.
    blas = threadpool_limits(limits=1, user_api="blas")
    try:
        stopped, message = _run_loop(x, task, ctrl, E, K, dt, R, rec, on_step)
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
        stopped=stopped,
        message=message,
        wall_s=wall,
        params={"R": R, "dt": dt, "T": T, "controller": controller, **params.__dict__},
    )


__all__ = ["SimResult", "pairwise_distances", "simulate", "validate_setup"]
