"""Per-run scalar metrics of the paper's claims, computed one way for every consumer.

:func:`metrics` is the one entry point: it reads the per-step series of a run (:class:`Columns`,
the ``steps`` table columns of :data:`conncbf.core.record.STEP_FIELDS`) and returns a
:class:`RunMetrics`. A :class:`~conncbf.core.sim.SimResult` is such a set of columns as it is; a
stored ``steps`` table (a Polars frame) becomes one through :func:`frame_columns`. So the
manifest's summary (the runner), the catalog's columns (read from that summary), ``conncbf
regress`` (in-process results), ``conncbf report`` and the study report (stored Parquet) evaluate
the claims of :mod:`conncbf.paper.claims` on the same numbers. :meth:`RunMetrics.as_dict` gives
the metrics under their stored names; :meth:`RunMetrics.verdict` and :meth:`RunMetrics.guarantee`
judge the run from them.

Set membership (Sec. III): the safe set is C = {x : lambda2(x) >= eps} (Eq. 7, h(x) = lambda2 - eps);
"inside C" is lambda2 >= eps - ``IN_C_TOL`` with IN_C_TOL = 1e-9 (the QP's tolerance, no hidden
1e-3), "disconnected" as lambda2 <= ``ZERO_TOL`` (an eigenvalue at round-off level).

numpy only: importing this module loads no solver, Hydra or Polars.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Protocol

import numpy as np

#: lambda2 >= eps - IN_C_TOL counts as inside C (Eq. 7): the solver's tolerance, nothing hidden
IN_C_TOL = 1e-9
#: the N = 4 run starting below eps approaches eps asymptotically (linear alpha: h = h0 e^(-t));
#: it is reported by the time to reach eps - delta for these delta
APPROACH_DELTAS = (1e-3, 1e-6)
#: lambda2 <= ZERO_TOL counts as disconnected (lambda2 = 0 iff the graph is disconnected)
ZERO_TOL = 1e-9
#: a team input ||u|| below this [m/s] counts as "not moving" (deadlock metric)
DEADLOCK_U = 1e-3
#: ... while the desired input ||u_des|| exceeds this [m/s]
DEADLOCK_U_DES = 0.1
#: "time to reach eps - delta": delta = DELTA_FRAC * eps
DELTA_FRAC = 0.1
#: min distance >= d_min - D_MIN_TOL [m] counts as the collision constraints held (the same
#: 1e-9 as the claims: the sampled-data check keeps d >= d_min at every Euler step)
D_MIN_TOL = 1e-9
#: qp_status values that are solver failures (no input satisfying the constraints was found)
FAILED_STATUSES = ("infeasible", "failed")
#: the ``qp_status`` values of the sampled-data fallback (:mod:`conncbf.core.control.safety_filter`)
FALLBACK_STATUSES = ("scaled", "held")
#: what each controller's filter guarantees (``conf/controller``): connectivity -- the lambda2 CBF
#: (``h_held`` of :meth:`RunMetrics.verdict`); edges -- the initial edges (h_local); collision --
#: the collision CBFs, when d_min > 0; ``off`` guarantees nothing
CLAIMS = {"global": ("connectivity", "collision"), "local": ("edges", "collision"), "none": ("collision",), "off": ()}
#: every filter kind but ``off`` also guarantees the obstacle clearance when the world has obstacles
#: (min_clearance >= -D_MIN_TOL at every step)
OBSTACLE_CLAIM = "obstacle"


class Columns(Protocol):
    """The per-step series :func:`metrics` reads (index 0 is the initial state); None where a run
    has no such column (older stored runs lack the filter's own figures; a ``steps`` table holds
    no inputs, so ``u`` / ``u_des`` are None there)."""

    @property
    def t(self) -> np.ndarray: ...
    @property
    def lambda2(self) -> np.ndarray: ...
    @property
    def min_distance(self) -> np.ndarray: ...
    @property
    def locational_cost(self) -> np.ndarray: ...
    @property
    def qp_status(self) -> np.ndarray | None: ...
    @property
    def slack(self) -> np.ndarray: ...
    @property
    def qp_solve_s(self) -> np.ndarray: ...
    @property
    def degenerate(self) -> np.ndarray | None: ...
    @property
    def edges_kept(self) -> np.ndarray | None: ...
    @property
    def n_collision_rows(self) -> np.ndarray | None: ...
    @property
    def collision_binding(self) -> np.ndarray | None: ...
    @property
    def discrete_retries(self) -> np.ndarray | None: ...
    @property
    def discrete_margin(self) -> np.ndarray | None: ...
    @property
    def u(self) -> np.ndarray | None: ...  # (K+1, N, n) or (K+1, N*n)
    @property
    def u_des(self) -> np.ndarray | None: ...
    @property
    def min_clearance(self) -> np.ndarray | None: ...  # NaN where the world has no obstacles
    @property
    def holding(self) -> np.ndarray | None: ...  # str per step (FilterStep.holding)
    @property
    def x(self) -> np.ndarray | None: ...  # (K+1, N, n) positions
    @property
    def per_robot_infeasible(self) -> np.ndarray | None: ...  # filter.mode=per_robot: robots relaxed per step
    @property
    def robot_solve_max_s(self) -> np.ndarray | None: ...  # the slowest robot's QP per step (NaN: centralized)
    @property
    def lambda2_centres(self) -> np.ndarray | None: ...  # λ2 of the robot centres (unicycles: ≠ lambda2)
    @property
    def limit_violations(self) -> np.ndarray | None: ...  # actuator limits exceeded per step


@dataclass(frozen=True)
class FrameColumns:
    """:class:`Columns` of a stored ``steps`` table (see :func:`frame_columns`)."""

    t: np.ndarray
    lambda2: np.ndarray
    min_distance: np.ndarray
    locational_cost: np.ndarray
    qp_status: np.ndarray | None
    slack: np.ndarray
    qp_solve_s: np.ndarray
    degenerate: np.ndarray | None
    edges_kept: np.ndarray | None
    n_collision_rows: np.ndarray | None
    collision_binding: np.ndarray | None
    discrete_retries: np.ndarray | None
    discrete_margin: np.ndarray | None
    u: np.ndarray | None = None
    u_des: np.ndarray | None = None
    min_clearance: np.ndarray | None = None
    holding: np.ndarray | None = None
    x: np.ndarray | None = None
    per_robot_infeasible: np.ndarray | None = None
    robot_solve_max_s: np.ndarray | None = None
    lambda2_centres: np.ndarray | None = None
    limit_violations: np.ndarray | None = None
    estimate_error: np.ndarray | None = None
    silent_violation: np.ndarray | None = None


def frame_columns(frame: Any) -> FrameColumns:
    """The :class:`Columns` of a ``steps`` table: anything with ``columns`` and ``[name]`` (e.g. a
    Polars DataFrame), numbers as float64 (nulls -> NaN); an absent column is None, an absent
    core series (t, lambda2, ...) all-NaN."""
    n = len(frame[frame.columns[0]]) if len(frame.columns) else 0

    def col(name: str, dtype: Any = float) -> np.ndarray | None:
        if name not in frame.columns:
            return None
        c = frame[name]
        return np.asarray(c.to_numpy() if hasattr(c, "to_numpy") else c, dtype=dtype)

    def core(name: str) -> np.ndarray:
        c = col(name)
        return np.full(n, np.nan) if c is None else c

    return FrameColumns(
        t=core("t"), lambda2=core("lambda2"), min_distance=core("min_distance"),
        locational_cost=core("locational_cost"), qp_status=col("qp_status", str), slack=core("slack"),
        qp_solve_s=core("qp_solve_s"), degenerate=col("degenerate"), edges_kept=col("edges_kept"),
        n_collision_rows=col("n_collision_rows"), collision_binding=col("collision_binding"),
        discrete_retries=col("discrete_retries"), discrete_margin=col("discrete_margin"),
        min_clearance=col("min_clearance"), holding=col("holding", str),
        per_robot_infeasible=col("per_robot_infeasible"), robot_solve_max_s=col("robot_solve_max_s"),
        lambda2_centres=col("lambda2_centres"), limit_violations=col("limit_violations"),
        estimate_error=col("estimate_error"), silent_violation=col("silent_violation"),
    )


def approach_key(delta: float) -> str:
    """Metric name of the time to reach eps - delta: ``time_to_eps_1e-3`` style."""
    mant, _, ex = f"{delta:.0e}".partition("e")
    return f"time_to_eps_{mant}e{int(ex)}"


@dataclass(frozen=True)
class RunMetrics:
    """The scalar metrics of one run (:func:`metrics`); :meth:`as_dict` gives them by their
    stored names (the manifest's ``summary``, the claims' and the study's metrics).

    Units: times in s, distances in m, H in m^2, lambda2 and h dimensionless; counts are steps."""

    eps: float
    d_min: float
    steps: int
    lambda2_initial: float
    min_lambda2: float
    final_lambda2: float
    #: max lambda2 - eps: < 0 means eps itself is never reached (as for h = h0 e^(-t))
    max_h: float
    min_distance: float
    #: min distance - d_min
    min_distance_margin: float
    #: H(x) at the last step; None when undefined (not a coverage run)
    final_H: float | None
    #: first t with lambda2 <= ZERO_TOL; None if never
    disconnect_time: float | None
    #: first t with lambda2 >= eps - IN_C_TOL; None if never
    time_to_enter_C: float | None
    stays_in_C_after_entry: bool
    #: lambda2(0) >= eps - IN_C_TOL
    starts_in_C: bool
    #: steps k >= 1 with lambda2(t_k) < min(lambda2(t_{k-1}), eps) - IN_C_TOL (:func:`c_violations`)
    c_violations: int
    #: steps with lambda2 < eps - IN_C_TOL, and the time spent there
    steps_below_eps: int
    time_below_eps: float
    #: first t with lambda2 >= eps - DELTA_FRAC*eps; None if never
    time_to_eps_minus_delta: float | None
    #: first t with lambda2 >= eps - delta for each delta of APPROACH_DELTAS (None if never)
    approach_times: tuple[float | None, ...]
    #: lambda2(0) < eps, each band of APPROACH_DELTAS reached in order and never left again
    approaches_eps: bool
    #: kept initial edges (None without the column): at step 0, the least, initial minus final,
    #: and the steps whose count differs from step 0's
    edges_kept_initial: int | None
    edges_kept_min: int | None
    edges_lost: int | None
    edges_kept_changes: int | None
    #: steps with qp_status relaxed / infeasible or failed; steps reported degenerate
    n_relaxed: int
    n_infeasible: int
    n_degenerate: int
    #: steps per sampled-data fallback (``qp_status`` scaled / held); None without qp_status
    fallback: dict[str, int] | None
    max_slack: float
    qp_solve_s_median: float
    #: :func:`deadlock_time`; None without the inputs
    deadlock_time: float | None
    #: steps with min distance < d_min - D_MIN_TOL (0 when d_min = 0)
    collision_steps: int
    #: steps with a collision row in the QP / with one binding (positive multiplier)
    collision_rows_steps: int | None
    collision_binding_steps: int | None
    #: total re-solves of the sampled-data check; its smallest recorded margin (None if never checked)
    discrete_retries: int | None
    discrete_margin_min: float | None
    #: obstacles (None without): the smallest body clearance [m], the steps below -D_MIN_TOL
    min_clearance: float | None = None
    obstacle_steps: int | None = None
    #: passage (None without a crossing line): the fraction of robots through at the end, the
    #: first t with every robot through
    through_fraction: float | None = None
    time_all_through: float | None = None
    #: the row kinds holding the team at its deadlock steps (FilterStep.holding, e.g.
    #: "collision+obstacle"): steps per kind, and the most frequent (None: no deadlock step).
    #: The kinds with a positive multiplier at the QP optimum: by the KKT conditions
    #: ``u − u_des = Σ λ_k g_k``, ``λ ≥ 0``, so at a stalled ``u ≈ 0`` they certify that ``u_des``
    #: lies in the cone of their rows' negated gradients -- the deadlock test of Zhang et al.
    #: (T-RO 2025); tests/pipeline/test_deadlock_cone.py checks it by NNLS on independent rows
    deadlock_kinds: dict[str, int] | None = None
    deadlock_kind: str | None = None
    #: edges (d <= R) at the end that were not initial edges (None without positions and R)
    edges_formed: int | None = None
    #: filter.mode=per_robot (None for a centralized run): steps with a robot whose hard QP was
    #: infeasible, the robot-steps summed, and the median over steps of the slowest robot's QP [s]
    per_robot_infeasible_steps: int | None = None
    per_robot_infeasible: int | None = None
    robot_solve_max_s_median: float | None = None
    #: the smallest lambda2 of the robot centres (= min_lambda2 for single integrators; None
    #: without the column): what the radio sees, where lambda2 is what the filter holds
    min_lambda2_centres: float | None = None
    #: actuator limits exceeded (core.record.LIMIT_RTOL), summed over steps and robots (None
    #: without the column)
    limit_violations: int | None = None
    #: a decentralized estimator (None without): steps with true λ2 < ε while every robot's barrier
    #: said ≥ ε (silent violations), the largest max_i |λ̂2,i − λ2| over the run
    silent_violations: int | None = None
    max_estimate_error: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """The metrics by their stored names (``eps`` and ``d_min`` are the run's config, not
        metrics): every field, the approach times as ``time_to_eps_1e-3`` ..., and the names
        other readers use for the same numbers (``edge_loss_steps`` = ``edges_kept_changes``,
        ``ms_per_step`` = 1e3 ``qp_solve_s_median``, ``n_scaled`` / ``n_held`` from ``fallback``)."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("eps", "d_min", "approach_times")}
        d["fallback"] = None if self.fallback is None else dict(self.fallback)
        d["deadlock_kinds"] = None if self.deadlock_kinds is None else dict(self.deadlock_kinds)
        d.update({approach_key(delta): v for delta, v in zip(APPROACH_DELTAS, self.approach_times)})
        fb = self.fallback or {}
        d.update(edge_loss_steps=self.edges_kept_changes, ms_per_step=self.qp_solve_s_median * 1e3,
                 n_scaled=fb.get("scaled", 0), n_held=fb.get("held", 0))
        return d

    def verdict(self) -> dict[str, Any]:
        """The safety verdict of the run.

        * ``h_held``: the connectivity guarantee of Eq. 7-9 held at every step -- never
          disconnected and no :func:`c_violations` step: inside C it stayed there (forward
          invariance of C), and a run starting in D \\ C approached C from below without falling
          back (it need not reach eps within T: with linear alpha h = h0 e^(-t)).
        * ``starts_in_C``: lambda2(0) >= eps - IN_C_TOL (the forward-invariance claim proper).
        * ``d_min_held``: min distance >= d_min - D_MIN_TOL (collision CBFs), True when d_min = 0.
        * ``clearance_held``: min clearance >= -D_MIN_TOL (obstacle CBFs); True without obstacles.
        * ``limits_held``: no actuator limit exceeded (``limit_violations`` = 0, unicycles'
          hard limit rows; :data:`conncbf.core.record.LIMIT_RTOL`); True without the column.
        * ``relaxed_steps``, ``solver_failures``: steps whose QP was relaxed / infeasible or failed.
        * ``ok``: all of the above held with no relaxed step and no failure.
        """
        h_held = self.disconnect_time is None and self.c_violations == 0
        dmin_held = bool(self.d_min <= 0 or self.min_distance >= self.d_min - D_MIN_TOL)
        clear_held = not self.obstacle_steps
        limits_held = not self.limit_violations
        return {
            "h_held": h_held,
            "starts_in_C": self.starts_in_C,
            "d_min_held": dmin_held,
            "clearance_held": clear_held,
            "limits_held": limits_held,
            "relaxed_steps": self.n_relaxed,
            "solver_failures": self.n_infeasible,
            "ok": (h_held and dmin_held and clear_held and limits_held and self.n_relaxed == 0
                   and self.n_infeasible == 0),
        }

    def guarantee(self, controller: str) -> dict[str, Any]:
        """Whether the guarantee the run's filter claims held, with the steps where it did not.

        ``claims``: the parts of :data:`CLAIMS` that apply (collision only with d_min > 0).
        ``lost`` (never without a claim): a claimed part failed -- connectivity: not ``h_held``;
        edges: a step with an initial edge beyond R; collision: not ``d_min_held`` -- or a step
        was relaxed (the QP's rows traded for a penalty) or the solver failed. Counts (None where
        the part is not claimed): ``steps_below_eps``, ``c_violations`` (the count that applies
        to a start outside C: steps where lambda2 fell back), ``edge_loss_steps``,
        ``collision_steps``; ``relaxed_steps``, ``solver_failures``; ``fallback`` (steps per
        safety fallback; a fallback alone loses nothing); ``starts_in_C`` and ``disconnect_time``;
        ``silent_steps`` (with an estimator: steps with λ2 < ε while every robot's barrier said
        ≥ ε; None without one)."""
        v = self.verdict()
        claims = [c for c in CLAIMS.get(controller, ()) if c != "collision" or self.d_min > 0]
        if self.min_clearance is not None and controller in CLAIMS and controller != "off":
            claims.append(OBSTACLE_CLAIM)
        lost = bool(claims) and (("connectivity" in claims and not v["h_held"])
                                 or ("edges" in claims and bool(self.edges_kept_changes))
                                 or ("collision" in claims and not v["d_min_held"])
                                 or (OBSTACLE_CLAIM in claims and not v["clearance_held"])
                                 or self.n_relaxed > 0 or self.n_infeasible > 0)
        return {
            "claims": claims,
            "lost": lost,
            "starts_in_C": self.starts_in_C,
            "disconnect_time": self.disconnect_time,
            "steps_below_eps": self.steps_below_eps if "connectivity" in claims else None,
            "c_violations": self.c_violations if "connectivity" in claims else None,
            "edge_loss_steps": (self.edges_kept_changes or 0) if "edges" in claims else None,
            "collision_steps": self.collision_steps if "collision" in claims else None,
            "obstacle_steps": self.obstacle_steps if OBSTACLE_CLAIM in claims else None,
            "relaxed_steps": self.n_relaxed,
            "solver_failures": self.n_infeasible,
            "fallback": None if self.fallback is None else dict(self.fallback),
            "silent_steps": self.silent_violations if "connectivity" in claims else None,
        }


def _f(a: Any) -> np.ndarray:
    return np.asarray(a, dtype=float)


def c_violations(lambda2: np.ndarray, eps: float) -> int:
    """Steps k >= 1 with lambda2(t_k) < min(lambda2(t_{k-1}), eps) - IN_C_TOL.

    What the CBF guarantees at the sampling instants, for any start: the discrete condition
    h(x_{k+1}) >= max(0, 1 - k dt) h(x_k) (linear alpha; likewise for the cubic alpha, see
    :func:`conncbf.core.discrete.discrete_target`) keeps h >= 0 once h >= 0 (forward invariance
    of C, Eq. 7-9) and makes h increase while h < 0 (a start in D \\ C approaches C from below,
    e.g. h = h0 e^(-t), without ever reaching eps). Both are "lambda2 never falls below min(its
    previous value, eps)"; this counts the steps where it does.
    """
    lam = _f(lambda2)
    if lam.size < 2:
        return 0
    return int(np.sum(lam[1:] < np.minimum(lam[:-1], eps) - IN_C_TOL))


def deadlock_time(t: np.ndarray, u: np.ndarray, u_des: np.ndarray) -> float:
    """Total time [s] the team is stuck: ``||u|| < DEADLOCK_U`` while ``||u_des|| > DEADLOCK_U_DES``.

    Team-wide: ``u`` and ``u_des`` are ``(K+1, N, n)`` (or ``(K+1, N*n)``) and the norm is that of
    the stacked team vector, so the team counts as stuck when the filter stops it as a whole while
    the task still asks it to move (a CBF deadlock: the QP of Eq. 9 returns u = 0 with u_des != 0).
    Step k's input acts for ``t[k+1] - t[k]``; the last sample (never applied) is not counted.
    """
    t = _f(t)
    if t.size < 2:
        return 0.0
    return float(np.sum(np.diff(t)[deadlock_steps(u, u_des)[:-1]]))


def fallback_counts(qp_status: np.ndarray | None, steps: int) -> dict[str, int] | None:
    """``{kind: steps}`` of the sampled-data fallbacks in a per-step ``qp_status`` series (e.g.
    ``{"held": 1, "scaled": 2}``); None without the series (or not one value per step)."""
    if qp_status is None:
        return None
    status = np.asarray(qp_status).astype(str).ravel()
    if status.size != steps:
        return None
    return {s: int(np.sum(status == s)) for s in sorted(FALLBACK_STATUSES) if np.any(status == s)}


def _first_t(t: np.ndarray, mask: np.ndarray) -> float | None:
    hit = np.flatnonzero(mask)
    return float(t[hit[0]]) if hit.size else None


def _count(a: np.ndarray | None) -> int | None:
    return None if a is None or not len(a) else int(np.sum(_f(a) > 0))


def _approach(t: np.ndarray, lam: np.ndarray, eps: float) -> tuple[tuple[float | None, ...], bool]:
    """The times to reach eps - delta (APPROACH_DELTAS) and whether a start below eps approaches
    it: each band reached, later for the smaller delta, and never left after reaching it."""
    ok = bool(lam.size and lam[0] < eps)
    last = -math.inf
    times: list[float | None] = []
    for delta in APPROACH_DELTAS:
        inside = lam >= eps - delta
        tt = _first_t(t, inside)
        times.append(tt)
        ok = ok and tt is not None and tt >= last and bool(np.all(inside[np.argmax(inside):]))
        last = tt if tt is not None else math.inf
    return tuple(times), ok


def deadlock_steps(u: np.ndarray, u_des: np.ndarray) -> np.ndarray:
    """The steps (bool, one per sample) where the team is stuck (:func:`deadlock_time`'s test)."""
    K = np.asarray(u).shape[0]
    un = np.linalg.norm(_f(u).reshape(K, -1), axis=1)
    dn = np.linalg.norm(_f(u_des).reshape(K, -1), axis=1)
    return (un < DEADLOCK_U) & (dn > DEADLOCK_U_DES)


def _kinds(holding: np.ndarray | None, stuck: np.ndarray | None) -> tuple[dict[str, int] | None, str | None]:
    """Steps per holding kind at the stuck steps (the last sample excluded, as in
    :func:`deadlock_time`), and the most frequent kind ('none': no row binding)."""
    if holding is None or stuck is None or np.asarray(holding).size != stuck.size:
        return None, None
    at = np.asarray(holding).astype(str)[:-1][stuck[:-1]]
    if not at.size:
        return {}, None
    names, counts = np.unique(np.where(at == "", "none", at), return_counts=True)
    kinds = {str(k): int(c) for k, c in zip(names, counts)}
    return kinds, max(sorted(kinds), key=lambda k: kinds[k])


def _through(t: np.ndarray, x: np.ndarray | None, crossing: float | None) -> tuple[float | None, float | None]:
    """The fraction of robots beyond the line ``x_0 = crossing`` at the end, and the first t with
    all of them beyond it."""
    if x is None or crossing is None:
        return None, None
    beyond = _f(x)[..., 0] > crossing  # (K+1, N)
    return float(beyond[-1].mean()), _first_t(t, np.asarray(beyond.all(axis=1)))


def _edges_formed(x: np.ndarray | None, R: float | None) -> int | None:
    """Pairs within R at the last step that were not within R at the first."""
    if x is None or R is None:
        return None
    x = _f(x)

    def within(p: np.ndarray) -> np.ndarray:
        d = p[:, None, :] - p[None, :, :]
        return np.triu(np.einsum("ijk,ijk->ij", d, d) <= R * R, 1)

    return int(np.sum(within(x[-1]) & ~within(x[0])))


def metrics(columns: Columns, eps: float, d_min: float, *, R: float | None = None,
            crossing: float | None = None) -> RunMetrics:
    """The :class:`RunMetrics` of one run from its per-step series (a ``SimResult``, or the
    :func:`frame_columns` of a stored ``steps`` table), with the run's ``filter.eps`` and
    ``filter.d_min``; ``R`` (the range) for the edges formed and ``crossing`` (the first
    coordinate beyond which a robot is through a passage) for the passage metrics, both from the
    positions (``columns.x``)."""
    t, lam = _f(columns.t), _f(columns.lambda2)
    dist, H = _f(columns.min_distance), _f(columns.locational_cost)
    n = int(lam.size)
    in_c = lam >= eps - IN_C_TOL
    below = lam < eps - IN_C_TOL
    entry = np.flatnonzero(in_c)
    dt = np.diff(t, append=t[-1]) if t.size else t
    status = None if columns.qp_status is None else np.asarray(columns.qp_status).astype(str)
    ek = columns.edges_kept
    ek = None if ek is None or not len(ek) else _f(ek)
    sl, qs = _f(columns.slack), _f(columns.qp_solve_s)
    degenerate = columns.degenerate
    u, u_des = columns.u, columns.u_des
    retries = columns.discrete_retries
    margin = None if columns.discrete_margin is None else _f(columns.discrete_margin)
    approach_times, approaches = _approach(t, lam, eps)
    min_distance = float(np.min(dist)) if dist.size else math.nan
    clear = getattr(columns, "min_clearance", None)
    clear = None if clear is None or not np.isfinite(_f(clear)).any() else _f(clear)
    x = getattr(columns, "x", None)
    stuck = None if u is None or u_des is None or not len(t) else deadlock_steps(u, u_des)
    kinds, kind = _kinds(getattr(columns, "holding", None), stuck)
    through, all_through = _through(t, x, crossing)
    pr_inf, pr_steps, pr_solve = _per_robot(getattr(columns, "per_robot_infeasible", None),
                                            getattr(columns, "robot_solve_max_s", None))
    lam_c = getattr(columns, "lambda2_centres", None)
    lam_c = None if lam_c is None or not np.isfinite(_f(lam_c)).any() else _f(lam_c)
    limits = getattr(columns, "limit_violations", None)
    est_err = getattr(columns, "estimate_error", None)
    est_err = None if est_err is None or not np.isfinite(_f(est_err)).any() else _f(est_err)
    silent = getattr(columns, "silent_violation", None)
    return RunMetrics(
        eps=float(eps),
        d_min=float(d_min),
        steps=n,
        lambda2_initial=float(lam[0]) if n else math.nan,
        min_lambda2=float(np.min(lam)) if n else math.nan,
        final_lambda2=float(lam[-1]) if n else math.nan,
        max_h=float(np.max(lam) - eps) if n else math.nan,
        min_distance=min_distance,
        min_distance_margin=min_distance - float(d_min),
        final_H=float(H[-1]) if H.size and np.isfinite(H[-1]) else None,
        disconnect_time=_first_t(t, lam <= ZERO_TOL),
        time_to_enter_C=float(t[entry[0]]) if entry.size else None,
        stays_in_C_after_entry=bool(entry.size and np.all(in_c[entry[0]:])),
        starts_in_C=bool(n and in_c[0]),
        c_violations=c_violations(lam, eps),
        steps_below_eps=int(np.sum(below)),
        time_below_eps=float(np.sum(dt[below])),
        time_to_eps_minus_delta=_first_t(t, lam >= eps - DELTA_FRAC * eps),
        approach_times=approach_times,
        approaches_eps=approaches,
        edges_kept_initial=None if ek is None else int(ek[0]),
        edges_kept_min=None if ek is None else int(np.min(ek)),
        edges_lost=None if ek is None else int(ek[0] - ek[-1]),
        edges_kept_changes=None if ek is None else int(np.sum(ek != ek[0])),
        n_relaxed=0 if status is None else int(np.sum(status == "relaxed")),
        n_infeasible=0 if status is None else int(np.sum(np.isin(status, FAILED_STATUSES))),
        n_degenerate=0 if degenerate is None else int(np.sum(_f(degenerate) > 0)),
        fallback=fallback_counts(status, n),
        max_slack=float(np.max(sl)) if sl.size else 0.0,
        qp_solve_s_median=float(np.median(qs)) if qs.size else math.nan,
        deadlock_time=None if u is None or u_des is None else deadlock_time(t, u, u_des),
        collision_steps=int(np.sum(dist < d_min - D_MIN_TOL)) if d_min > 0 else 0,
        collision_rows_steps=_count(columns.n_collision_rows),
        collision_binding_steps=_count(columns.collision_binding),
        discrete_retries=None if retries is None or not len(retries) else int(np.sum(_f(retries))),
        discrete_margin_min=float(np.nanmin(margin)) if margin is not None and np.isfinite(margin).any() else None,
        min_clearance=None if clear is None else float(np.nanmin(clear)),
        obstacle_steps=None if clear is None else int(np.sum(clear < -D_MIN_TOL)),
        through_fraction=through,
        time_all_through=all_through,
        deadlock_kinds=kinds,
        deadlock_kind=kind,
        edges_formed=_edges_formed(x, R),
        per_robot_infeasible_steps=pr_steps,
        per_robot_infeasible=pr_inf,
        robot_solve_max_s_median=pr_solve,
        min_lambda2_centres=None if lam_c is None else float(np.nanmin(lam_c)),
        limit_violations=None if limits is None or not len(limits) else int(np.sum(_f(limits))),
        silent_violations=None if est_err is None or silent is None else int(np.sum(_f(silent) > 0)),
        max_estimate_error=None if est_err is None else float(np.nanmax(est_err)),
    )


def _per_robot(infeasible: np.ndarray | None, solve_max: np.ndarray | None) -> tuple[int | None, int | None, float | None]:
    """The per-robot figures (robot-steps infeasible, steps with one, median slowest solve); all None
    for a centralized run (its ``robot_solve_max_s`` is NaN at every step) or without the columns."""
    if solve_max is None or infeasible is None or not np.isfinite(_f(solve_max)).any():
        return None, None, None
    inf = _f(infeasible)
    return int(inf.sum()), int(np.sum(inf > 0)), float(np.nanmedian(_f(solve_max)))


__all__ = [
    "APPROACH_DELTAS", "CLAIMS", "DEADLOCK_U", "DEADLOCK_U_DES", "DELTA_FRAC", "D_MIN_TOL", "FAILED_STATUSES",
    "FALLBACK_STATUSES", "IN_C_TOL", "ZERO_TOL", "Columns", "FrameColumns", "RunMetrics", "approach_key",
    "c_violations", "deadlock_steps", "deadlock_time", "fallback_counts", "frame_columns", "metrics",
]
