"""Simulator: single integrator ``ẋ = u`` (eq. sinint), forward Euler ``x⁺ = x + dt·u``; or any
motion model of :mod:`conncbf.core.dynamics` (the filter's ``dynamics``), stepped by its
``advance`` (a unicycle: the exact arc of each step's constant ``(v, ω)``).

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
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from conncbf.core.control import Filter, FilterParams, check_filter_setup
from conncbf.core.dynamics import SINGLE_INTEGRATOR, Dynamics, Transition, Unicycle
from conncbf.core.graph import (
    edges,
    fiedler,
    lambda2_value,
    min_pairwise_distance,
    pairwise_distances,
    upper_pairs,
)
from conncbf.core.record import EDGE_TOL, LIMIT_RTOL, ROBOT_FIELDS, STEP_FIELD_NAMES, StepRecord
from conncbf.core.tasks.base import Task
from conncbf.errors import ConnCBFError, ParameterError, check_positive

#: per-step figures the filter itself reports (FilterStep attributes of the same name)
_FILTER_STEP_KEYS = (
    "eig_dim", "n_collision_rows", "collision_binding", "discrete_margin", "discrete_retries", "fallback_scale",
    "holding", "min_clearance", "per_robot_infeasible", "robot_solve_max_s", "lambda2_hat_min", "lambda2_hat_max", "estimate_error", "gradient_error",
    "silent_violation", "estimate_flags",
)
#: their value for a filter that does not report them
_FILTER_STEP_DEFAULTS: dict[str, Any] = {
    "eig_dim": 0, "n_collision_rows": 0, "collision_binding": 0, "discrete_margin": np.nan, "discrete_retries": 0,
    "fallback_scale": 1.0, "holding": "", "min_clearance": np.nan, "per_robot_infeasible": 0,
    "robot_solve_max_s": np.nan, "lambda2_hat_min": np.nan,
    "lambda2_hat_max": np.nan, "estimate_error": np.nan, "gradient_error": np.nan, "silent_violation": False,
    "estimate_flags": "",
}
#: per-step figures the simulator computes from the robot state (and their "not reported" value)
_ROBOT_STEP_DEFAULTS: dict[str, Any] = {"lambda2_centres": np.nan, "limit_violations": 0}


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
    fallback_scale: np.ndarray = field(default_factory=lambda: np.zeros(0))
    holding: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    #: smallest body clearance to an obstacle per step [m] (NaN: no obstacles)
    min_clearance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: filter.mode=per_robot: robots whose hard QP was infeasible, the slowest robot's solve time [s]
    per_robot_infeasible: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    robot_solve_max_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: λ2 of the robot centres per step (= lambda2 for single integrators)
    lambda2_centres: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: actuator limits exceeded per step (:data:`~conncbf.core.record.LIMIT_RTOL`), summed over robots
    limit_violations: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    #: (K+1, N, len(ROBOT_FIELDS)) unicycle columns theta, v, omega, px, py (None: single integrator)
    robot: np.ndarray | None = None
    #: the estimator's per-step figures (docs/design.md#decentralized-connectivity; NaN/False without one)
    lambda2_hat_min: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lambda2_hat_max: np.ndarray = field(default_factory=lambda: np.zeros(0))
    estimate_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gradient_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    silent_violation: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    estimate_flags: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    #: (K+1, N) each robot's λ̂2,i per step (NaN without an estimator)
    lambda2_hat: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    stopped: bool = False
    message: str = ""
    wall_s: float = 0.0
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        # the filter's own per-step figures (docs/design.md#sampled-data-check) default to "not reported" for results built
        # without them: 0 counts, NaN margins, one per step
        K = int(np.asarray(self.t).shape[0])
        for name, fill in (_FILTER_STEP_DEFAULTS | _ROBOT_STEP_DEFAULTS).items():
            if np.asarray(getattr(self, name)).size != K:
                kind = (bool if isinstance(fill, bool) else float if isinstance(fill, float)
                        else object if isinstance(fill, str) else int)
                setattr(self, name, np.full(K, fill, dtype=kind))
        N = int(np.asarray(self.x).shape[1]) if np.asarray(self.x).ndim == 3 else 0
        if np.asarray(self.lambda2_hat).shape != (K, N):
            self.lambda2_hat = np.full((K, N), np.nan)


    @property
    def n_steps(self) -> int:
        return int(self.t.shape[0])

    @property
    def edges_kept(self) -> np.ndarray:
        return self.edge_kept.sum(axis=1)


#: most steps round(T / dt) a run may have
MAX_STEPS = 10_000_000


def check_run(x0: np.ndarray, R: float, dt: float, T: float, dynamics: Dynamics = SINGLE_INTEGRATOR) -> np.ndarray:
    """Check the run's own parameters (robot state, step, horizon, initial connectivity of the
    points the filter acts on)."""
    x0 = dynamics.check_state(x0)
    check_positive("sim.dt", dt)
    check_positive("sim.T", T)
    if not T / dt <= MAX_STEPS:
        raise ParameterError("sim.T", T, f"gives {T / dt:.3g} steps with sim.dt={dt}; at most {MAX_STEPS:.0e}")
    lam = fiedler(dynamics.points(x0), R).lambda2
    if not lam > 1e-12:
        raise ParameterError(
            "robots.positions",
            f"lambda2={lam:.3g}",
            "the initial graph is disconnected; the paper requires x(0) in D = {lambda2 > 0}",
        )
    return x0


def validate_setup(
    x0: np.ndarray, R: float, params: FilterParams, dt: float, T: float, controller: str,
    dynamics: Dynamics = SINGLE_INTEGRATOR,
) -> np.ndarray:
    """Check every parameter before anything runs; raise :class:`ParameterError` naming it."""
    x0 = dynamics.check_state(x0)
    check_filter_setup(controller, R, params)
    return check_run(x0, R, dt, T, dynamics)


def _min_distance(x: np.ndarray) -> float:
    """:func:`min_pairwise_distance` with a dense path for small teams (same value: ``√`` of the
    smallest component-ordered sum of squares, as the kd-tree computes it)."""
    N, n = x.shape
    if N > _DENSE_MIN_DISTANCE_N:
        return min_pairwise_distance(x)
    i, j = upper_pairs(N)
    c = x[:, 0]
    d = c[i] - c[j]
    d2 = d * d
    for a in range(1, n):
        c = x[:, a]
        d = c[i] - c[j]
        d2 += d * d
    return float(np.sqrt(d2.min()))


#: up to this many robots the smallest distance is computed over all pairs (faster than a kd-tree)
_DENSE_MIN_DISTANCE_N = 60


def _difference_matrix(i: np.ndarray, j: np.ndarray, N: int) -> np.ndarray:
    """``D`` (P, N) with ``(D x)_p = x_{i_p} − x_{j_p}``: one ±1 entry each, the rest 0, so every
    entry of ``D x`` is the rounded difference itself."""
    D = np.zeros((len(i), N))
    r = np.arange(len(i))
    D[r, i] = 1.0
    D[r, j] = -1.0
    return D


def _frozen(view: np.ndarray) -> np.ndarray:
    view.flags.writeable = False  # the view only: the column itself stays writeable
    return view


def _py(v: Any) -> Any:
    """A column entry as the plain Python value a :class:`StepRecord` holds."""
    return v.item() if isinstance(v, np.generic) else v


class _Columns:
    """Preallocated per-step columns of one run (rows ``0..K``): no per-step object churn."""

    def __init__(self, K: int, N: int, n: int, E: int, unicycle: bool = False) -> None:
        rows = K + 1
        self.robot = np.empty((rows, N, len(ROBOT_FIELDS))) if unicycle else None
        self.x = np.empty((rows, N, n))
        self.u = np.empty((rows, N, n))
        self.u_des = np.empty((rows, N, n))
        self.edge_kept = np.empty((rows, E), dtype=bool)
        self.lambda2_hat = np.full((rows, N), np.nan)
        self.scalars: dict[str, np.ndarray] = {
            name: np.empty(rows, dtype=_COLUMN_DTYPES.get(name, float)) for name in STEP_FIELD_NAMES
        }
        self.rows = 0  # rows written
        # small teams: pair differences as one product with a ±1 difference matrix ((D x)_p is
        # x_i − x_j exactly) and squared norms by add.reduce (in order, as einsum sums, for n < 8)
        self.dense = N <= _DENSE_MIN_DISTANCE_N and n < 8
        #: the squared distances of every pair of the row last written (dense teams; None: not kept)
        self.d2: np.ndarray | None = None
        if self.dense:
            i, j = upper_pairs(N)
            self.D_all = _difference_matrix(i, j, N)
            self.D_E: np.ndarray | None = None

    def put(self, k: int, x: np.ndarray, u_des: np.ndarray, step, task: Task, E: np.ndarray, R: float, dt: float) -> None:
        """Write step ``k``'s row (the values :class:`StepRecord` of that step holds)."""
        res = step.result
        self.x[k] = x
        self.u[k] = step.u
        self.u_des[k] = u_des
        kept = self.edge_kept[k]
        if self.dense:
            if E.size:
                if self.D_E is None:
                    self.D_E = _difference_matrix(E[:, 0], E[:, 1], x.shape[0])
                d = self.D_E @ x
                np.less_equal((d * d).sum(axis=1), (R + EDGE_TOL) ** 2, out=kept)
            d = self.D_all @ x
            self.d2 = (d * d).sum(axis=1)  # every pair's, in upper_pairs order (λ2 of the centres reads it)
            min_d = float(np.sqrt(self.d2.min()))  # = _min_distance(x), bit for bit
        else:
            if E.size:
                d = x[E[:, 0]] - x[E[:, 1]]
                np.less_equal(np.einsum("pk,pk->p", d, d), (R + EDGE_TOL) ** 2, out=kept)
            min_d = _min_distance(x)
        c = self.scalars
        c["t"][k] = k * dt
        c["lambda2"][k] = step.lambda2
        c["h"][k] = step.h
        c["min_distance"][k] = min_d
        c["locational_cost"][k] = task.locational_cost(x)
        if res is not None:
            c["n_constraints"][k] = res.n_constraints
            c["n_active"][k] = res.n_active
            c["qp_status"][k] = str(res.status)  # the plain str value
            c["qp_iterations"][k] = res.iterations
            c["qp_solve_s"][k] = res.solve_time
            c["slack"][k] = res.slack
        else:
            c["n_constraints"][k] = 0
            c["n_active"][k] = 0
            c["qp_status"][k] = "off"
            c["qp_iterations"][k] = 0
            c["qp_solve_s"][k] = 0.0
            c["slack"][k] = 0.0
        c["edges_kept"][k] = int(np.count_nonzero(kept))
        c["degenerate"][k] = step.degenerate
        for name in _FILTER_STEP_KEYS:
            c[name][k] = getattr(step, name, _FILTER_STEP_DEFAULTS[name])
        c["lambda2_centres"][k] = step.lambda2
        c["limit_violations"][k] = 0
        est = getattr(step, "estimate", None)
        if est is not None:
            self.lambda2_hat[k] = est.lambda2
        self.rows = k + 1

    def put_unicycle(self, k: int, state: np.ndarray, p: np.ndarray, move: Transition, dyn: Unicycle, R: float,
                     sigma: float | None) -> None:
        """Step ``k``'s unicycle columns (after :meth:`put`): heading, the applied ``(v, ω)`` (the
        step ``move`` under the applied input), the look-ahead point, λ2 of the centres
        (:func:`~conncbf.core.graph.lambda2_value`: the value alone) and the limits exceeded."""
        assert self.robot is not None and move.v is not None and move.omega is not None
        v, w = move.v, move.omega
        r = self.robot[k]
        r[:, 0] = state[:, 2]
        r[:, 1] = v
        r[:, 2] = w
        r[:, 3:5] = p
        # the centres are the row put() wrote: its pair distances serve
        self.scalars["lambda2_centres"][k] = lambda2_value(dyn.centres(state), R, sigma, self.d2)
        self.scalars["limit_violations"][k] = int(dyn.violations(v, w, LIMIT_RTOL).sum())

    def record(self, k: int) -> StepRecord:
        """The :class:`StepRecord` of row ``k``, built only for a listener. Its arrays are
        read-only views of the columns (row ``k`` is final once written: nothing to copy)."""
        sc = {name: _py(self.scalars[name][k]) for name in STEP_FIELD_NAMES}
        robot = _frozen(self.robot[k]) if self.robot is not None else None
        return StepRecord(x=_frozen(self.x[k]), u=_frozen(self.u[k]), u_des=_frozen(self.u_des[k]),
                          edge_kept=_frozen(self.edge_kept[k]), robot=robot, lambda2_hat=_frozen(self.lambda2_hat[k]), **sc)


#: column dtypes of :class:`_Columns` (the rest float64); the SimResult dtypes
_COLUMN_DTYPES: dict[str, type] = {
    "n_constraints": int,
    "n_active": int,
    "qp_status": object,
    "holding": object,
    "qp_iterations": int,
    "edges_kept": int,
    "degenerate": bool,
    "eig_dim": int,
    "n_collision_rows": int,
    "collision_binding": int,
    "discrete_retries": int,
    "per_robot_infeasible": int,
    "limit_violations": int,
    "silent_violation": bool,
    "estimate_flags": object,
}


def _run_loop(
    x: np.ndarray,
    task: Task,
    flt: Filter,
    E: np.ndarray,
    K: int,
    dt: float,
    out: _Columns,
    on_step: Callable[[int, StepRecord], None] | None,
    dyn: Dynamics = SINGLE_INTEGRATOR,
) -> tuple[bool, str]:
    """Steps 0..K of :func:`simulate`, writing each step's row into ``out``. ``x`` is the robot
    state; the task sees the points the filter acts on, the record the robot centres."""
    R = flt.R
    uni = dyn if isinstance(dyn, Unicycle) else None
    sigma = getattr(flt, "sigma", None)
    p = dyn.points(x)
    for k in range(K + 1):
        u_des = np.asarray(task.desired(p, k * dt), dtype=float)
        step = flt.step(x, u_des)
        out.put(k, dyn.centres(x), u_des, step, task, E, R, dt)
        # the step under the applied input: the one the filter's sampled-data check evaluated
        # (the same arc, so the next state is the one it checked), else computed here
        move = getattr(step, "transition", None)
        if move is None or move.u is not step.u or move.state.shape != x.shape:
            move = dyn.transition(x, step.u, dt) if k < K or uni is not None else None
        if uni is not None:
            assert move is not None
            out.put_unicycle(k, x, p, move, uni, R, sigma)
        if on_step is not None:
            on_step(k, out.record(k))
        if step.result is not None and not step.result.found:
            return True, f"step {k} (t={k * dt:.3f}s): {step.result.message}"
        if k < K:
            assert move is not None
            x, p = move.state, move.points
            if not np.all(np.isfinite(x)):
                raise ConnCBFError(f"state became non-finite at step {k + 1}")
    return False, ""


def _describe(flt: Filter, dt: float, T: float) -> dict:
    params = getattr(flt, "robot_params", getattr(flt, "params", None))  # the parameters as given (not the points' d_min + 2l)
    extra = dict(vars(params)) if dataclasses.is_dataclass(params) else {}
    dyn = getattr(flt, "dynamics", SINGLE_INTEGRATOR)
    return {"R": flt.R, "dt": dt, "T": T, "controller": getattr(flt, "kind", type(flt).__name__), **extra,
            **({"dynamics": dyn.name} if dyn is not SINGLE_INTEGRATOR else {})}


def simulate(
    x0: np.ndarray,
    task: Task,
    filter: Filter,
    dt: float = 0.01,
    T: float = 20.0,
    on_step: Callable[[int, StepRecord], None] | None = None,
) -> SimResult:
    """Run ``task`` through ``filter`` from ``x0`` for ``T`` seconds with step ``dt``.

    ``x0`` is the robot state of the filter's ``dynamics`` (:mod:`conncbf.core.dynamics`; none:
    single integrators, (N, n) positions); a unicycle's is (N, 3) ``(x, y, θ)``, and the result's
    ``x`` holds the robot centres, ``robot`` the heading, ``(v, ω)`` and the look-ahead point.

    ``filter`` is e.g. ``SafetyFilter("global", R, FilterParams(), initial_x=x0)``; it is
    ``reset(x0)`` first, so a filter object can run several episodes. ``on_step(k, rec)``
    (optional) receives each step's :class:`StepRecord` as it is produced, e.g. to stream it to a
    log. With the ``stop`` policy an infeasible step ends the run (``stopped=True``).
    """
    if not isinstance(filter, Filter):
        raise ParameterError("filter", type(filter).__name__, "must have R, reset(x0) and step(x, u_des)")
    dyn: Dynamics = getattr(filter, "dynamics", SINGLE_INTEGRATOR)
    x = check_run(x0, filter.R, dt, T, dyn).copy()
    filter.reset(x, dt=dt)
    centres = dyn.centres(x)
    E = edges(centres, filter.R)  # the record's initial edges: of the robots
    K = round(T / dt)
    cols = _Columns(K, centres.shape[0], centres.shape[1], E.shape[0], isinstance(dyn, Unicycle))
    wall0 = time.perf_counter()
    # The per-step matrices are small (tens to a few thousand rows): OpenBLAS' thread pool costs
    # more than it gains there, and parallel sweep workers would oversubscribe the cores.
    blas = threadpool_limits(limits=1, user_api="blas")
    try:
        stopped, message = _run_loop(x, task, filter, E, K, dt, cols, on_step, dyn)
    finally:
        blas.restore_original_limits()
    wall = time.perf_counter() - wall0
    n = cols.rows
    c = {name: col[:n] for name, col in cols.scalars.items()}
    return SimResult(
        t=c["t"],
        x=cols.x[:n],
        u=cols.u[:n],
        u_des=cols.u_des[:n],
        lambda2=c["lambda2"],
        h=c["h"],
        degenerate=c["degenerate"],
        min_distance=c["min_distance"],
        locational_cost=c["locational_cost"],
        qp_status=c["qp_status"],
        qp_iterations=c["qp_iterations"],
        qp_solve_s=c["qp_solve_s"],
        slack=c["slack"],
        n_constraints=c["n_constraints"],
        n_active=c["n_active"],
        initial_edges=E,
        edge_kept=cols.edge_kept[:n],
        **{k: c[k] for k in (*_FILTER_STEP_KEYS, *_ROBOT_STEP_DEFAULTS)},
        robot=cols.robot[:n] if cols.robot is not None else None,
        lambda2_hat=cols.lambda2_hat[:n],
        stopped=stopped,
        message=message,
        wall_s=wall,
        params=_describe(filter, dt, T),
    )


__all__ = ["SimResult", "check_run", "pairwise_distances", "simulate", "validate_setup"]
