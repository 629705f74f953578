"""The per-step record: one definition of what every simulation step produces.

:data:`STEP_FIELDS` is the single source of the per-step scalar schema. The simulator's
:class:`~conncbf.core.sim.SimResult` arrays, the ``steps`` Parquet table and its key-value
metadata, the MCAP ``/metrics`` schema, the catalog's per-step columns and docs/data.md's column
table are all derived from it (or checked against it by a test). Adding a metric is one entry here
plus the line of the simulation loop that computes it.

:class:`StepRecord` is what ``simulate(..., on_step=...)`` hands to a listener for step ``k``: typed
attributes, not a dict, so a misspelt key fails loudly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: an initial edge counts as kept while ``d_ij ≤ R + EDGE_TOL`` [m] (docs/design.md#claims-and-tolerances): the QP holds the
#: local rows to Clarabel's tolerance 1e-9 and the sampled-data check holds ``R² − d²`` at the
#: next state to 1e-12, so an edge at ``d − R = +1e-9`` is solver noise, not a lost edge
EDGE_TOL = 1e-6


@dataclass(frozen=True)
class Field:
    """One per-step scalar column.

    ``dtype`` is a NumPy dtype name (``float64``, ``int32``, ``bool``, ``str``); ``unit`` is ``""``
    for an index, count, flag or label and ``"1"`` for a dimensionless number.
    """

    name: str
    dtype: str
    unit: str
    description: str
    nullable: bool = False  # NaN / missing allowed (e.g. H outside coverage)


#: The per-step scalars, in table order (``step`` is the row index k, written by the store).
STEP_FIELDS: tuple[Field, ...] = (
    Field("t", "float64", "s", "time t_k = k*dt"),
    Field("lambda2", "float64", "1", "algebraic connectivity (Fiedler value) of the weighted graph at t_k"),
    Field("h", "float64", "1", "connectivity CBF h = lambda2 - eps"),
    Field("min_distance", "float64", "m", "smallest pairwise robot distance"),
    Field(
        "locational_cost",
        "float64",
        "m^2",
        "coverage cost H(x) (density-weighted); NaN unless the task is coverage",
        nullable=True,
    ),
    Field("n_constraints", "int32", "", "CBF rows in the QP (0 without a filter)"),
    Field("n_active", "int32", "", "active QP rows at the solution"),
    Field("qp_status", "str", "", "solved | closed_form | relaxed | infeasible | failed | off | scaled | held"),
    Field("qp_iterations", "int32", "", "solver iterations"),
    Field("qp_solve_s", "float64", "s", "QP solve time (wall clock)"),
    Field("slack", "float64", "row units", "largest slack of the relaxed connectivity/local rows (0 unless relaxed)"),
    Field("edges_kept", "int32", "", "initial edges still within R (d <= R + 1e-6 m, EDGE_TOL)"),
    Field("degenerate", "bool", "", "lambda2 (nearly) repeated: its gradient is not unique"),
    Field("eig_dim", "int32", "", "eigenvalues in the connectivity condition (>1: eigenspace LMI or rows; 0: none)"),
    Field("n_collision_rows", "int32", "", "collision CBF rows in the QP"),
    Field("collision_binding", "int32", "", "collision rows with a positive multiplier at the solution"),
    Field(
        "discrete_margin",
        "float64",
        "barrier units",
        "smallest discrete CBF margin at x + dt*u (h(x+) - (h - dt*alpha(h)); d^2 - d_min^2); NaN unless verified",
        nullable=True,
    ),
    Field("discrete_retries", "int32", "", "re-solves of the sampled-data check at this step"),
    Field(
        "fallback_scale",
        "float64",
        "1",
        "s of the applied input s*u_QP: 1 the QP's input; 0 < s < 1 scaled, 0 held by the sampled-data fallback",
    ),
    Field(
        "holding",
        "str",
        "",
        "row kinds with a positive multiplier at the solution, '+'-joined (connectivity, local, collision, obstacle, limit;"
        " cone blocks -- the eigenspace LMI, the speed limit -- not counted)",
    ),
    Field(
        "min_clearance",
        "float64",
        "m",
        "smallest body clearance to an obstacle, d(x_i, O) - r_O - r_robot; NaN without obstacles"
        " (unicycles: of the look-ahead points with radius r_robot + l, a lower bound of the bodies')",
        nullable=True,
    ),
    Field("per_robot_infeasible", "int32", "", "filter.mode=per_robot: robots whose hard QP was infeasible (0 centralized)"),
    Field(
        "robot_solve_max_s",
        "float64",
        "s",
        "filter.mode=per_robot: the slowest robot's QP solve time (wall clock); NaN centralized",
        nullable=True,
    ),
    Field(
        "lambda2_centres",
        "float64",
        "1",
        "lambda2 of the robot centres (what the radio sees); lambda2 is that of the points the filter holds"
        " (equal for single integrators, whose points are the robots); NaN where not recorded",
        nullable=True,
    ),
    Field(
        "limit_violations",
        "int32",
        "",
        "actuator limits (|v|, |omega|, each wheel's speed) exceeded by more than LIMIT_RTOL = 1e-6 of the"
        " limit, summed over robots (0 without limits)",
    ),
    Field("lambda2_hat_min", "float64", "1", "min over robots of the estimate lambda2_hat_i; NaN without an estimator",
          nullable=True),
    Field("lambda2_hat_max", "float64", "1", "max over robots of the estimate lambda2_hat_i; NaN without an estimator",
          nullable=True),
    Field("estimate_error", "float64", "1", "max over robots of |lambda2_hat_i - lambda2|; NaN without an estimator",
          nullable=True),
    Field(
        "gradient_error",
        "float64",
        "1",
        "relative error ||grad_hat - grad|| / ||grad|| of the connectivity row's gradient (eq. der_conn from the"
        " estimated vector); NaN without an estimator",
        nullable=True,
    ),
    Field(
        "silent_violation",
        "bool",
        "",
        "true lambda2 < eps while every robot's barrier lambda2_hat_i - margin said >= eps (False without an estimator)",
    ),
    Field("estimate_flags", "str", "", "the estimator's failure modes this step, '+'-joined (joined, lost-edge,"
          " no-norm, repeated, gains, reset; empty without an estimator)"),
)

#: a unicycle limit counts as violated beyond ``(1 + LIMIT_RTOL)·limit`` (the QP holds its rows
#: to ``filter.tol`` = 1e-9 in row units; ω's row is ``l·ω``, so 1e-9 there is 1e-9/l in ω)
LIMIT_RTOL = 1e-6

#: Per-robot columns of a unicycle run (name, unit, description), in ``robots.parquet`` after the
#: inputs; absent for single integrators
ROBOT_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("theta", "rad", "heading theta_i in [-pi, pi) (unicycles only)"),
    ("v", "m/s", "forward speed v_i applied over [t_k, t_k+1) (unicycles only)"),
    ("omega", "rad/s", "turn rate omega_i applied over [t_k, t_k+1) (unicycles only)"),
    ("px", "m", "look-ahead point x + l cos(theta), x component: what the filter acts on (unicycles only)"),
    ("py", "m", "look-ahead point y + l sin(theta), y component (unicycles only)"),
)

STEP_FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in STEP_FIELDS)
FIELDS_BY_NAME: dict[str, Field] = {f.name: f for f in STEP_FIELDS}


@dataclass(frozen=True)
class StepRecord:
    """Everything step ``k`` produced: the state at ``t_k``, the inputs computed there and the
    per-step scalars of :data:`STEP_FIELDS` (same names, same order)."""

    x: np.ndarray  # (N, n) state at t_k
    u: np.ndarray  # (N, n) applied (filtered) input
    u_des: np.ndarray  # (N, n) desired (task) input
    edge_kept: np.ndarray  # (E,) bool: initial edge still within R
    t: float
    lambda2: float
    h: float
    min_distance: float
    locational_cost: float
    n_constraints: int
    n_active: int
    qp_status: str
    qp_iterations: int
    qp_solve_s: float
    slack: float
    edges_kept: int
    degenerate: bool
    eig_dim: int = 0
    n_collision_rows: int = 0
    collision_binding: int = 0
    discrete_margin: float = float("nan")
    discrete_retries: int = 0
    fallback_scale: float = 1.0
    holding: str = ""
    min_clearance: float = float("nan")
    per_robot_infeasible: int = 0
    robot_solve_max_s: float = float("nan")
    lambda2_centres: float = float("nan")
    limit_violations: int = 0
    #: (N, len(ROBOT_FIELDS)) per-robot unicycle columns (None: single integrator)
    robot: np.ndarray | None = None
    lambda2_hat_min: float = float("nan")
    lambda2_hat_max: float = float("nan")
    estimate_error: float = float("nan")
    gradient_error: float = float("nan")
    silent_violation: bool = False
    estimate_flags: str = ""
    #: (N,) each robot's λ̂2,i (NaN: no estimator); not a per-step scalar (the robots table)
    lambda2_hat: np.ndarray | None = None

    def scalars(self) -> dict[str, object]:
        """The per-step scalars as ``{name: value}`` in :data:`STEP_FIELDS` order."""
        return {name: getattr(self, name) for name in STEP_FIELD_NAMES}


def _check_record_matches_fields() -> None:
    names = [f for f in StepRecord.__dataclass_fields__ if f not in ("x", "u", "u_des", "edge_kept", "robot", "lambda2_hat")]
    if tuple(names) != STEP_FIELD_NAMES:  # pragma: no cover - import-time guard
        raise AssertionError(f"StepRecord fields {names} != STEP_FIELDS {STEP_FIELD_NAMES}")


_check_record_matches_fields()

__all__ = ["EDGE_TOL", "FIELDS_BY_NAME", "LIMIT_RTOL", "ROBOT_FIELDS", "STEP_FIELDS", "STEP_FIELD_NAMES", "Field", "StepRecord"]
