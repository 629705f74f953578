"""Per-run scalar metrics of the paper's claims, computed one way for every consumer.

:func:`step_metrics` reads the per-step series (the ``steps`` table columns of
:data:`conncbf.core.record.STEP_FIELDS`, equally a :class:`~conncbf.core.sim.SimResult`'s arrays),
so ``conncbf regress`` (in-process results) and ``conncbf report`` (stored Parquet) evaluate the
claims of :mod:`conncbf.paper.claims` on the same numbers. :func:`summary_metrics` is the run
summary written into each manifest (and read by the catalog).

Set membership (Sec. III): the safe set is C = {x : lambda2(x) >= eps} (Eq. 7, h(x) = lambda2 - eps);
"inside C" is lambda2 >= eps - ``IN_C_TOL`` with IN_C_TOL = 1e-9 (the QP's tolerance; issue 9 §3:
no hidden 1e-3), "disconnected" as lambda2 <= ``ZERO_TOL`` (an eigenvalue at round-off level).
:func:`approach_metrics` (time to reach eps - delta) and :func:`filter_metrics` (collision rows in
the QP / binding, sampled-data retries) are the issue-9 metrics, kept in separate functions.

numpy only: importing this module loads no solver, Hydra or Polars.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from conncbf.core.sim import SimResult

#: lambda2 >= eps - IN_C_TOL counts as inside C (Eq. 7): the solver's tolerance, nothing hidden
IN_C_TOL = 1e-9
#: the N = 4 run starting below eps approaches eps asymptotically (linear alpha: h = h0 e^(-t));
#: it is reported by the time to reach eps - delta for these delta
APPROACH_DELTAS = (1e-3, 1e-6)
#: lambda2 <= ZERO_TOL counts as disconnected (lambda2 = 0 iff the graph is disconnected)
ZERO_TOL = 1e-9


def _f(a: Any) -> np.ndarray:
    return np.asarray(a, dtype=float)


def c_violations(lambda2: np.ndarray, eps: float) -> int:
    """Steps k >= 1 with lambda2(t_k) < min(lambda2(t_{k-1}), eps) - IN_C_TOL.

    What the CBF guarantees at the sampling instants, for any start: the discrete condition
    h(x_{k+1}) >= max(0, 1 - k dt) h(x_k) (linear alpha; likewise for the cubic alpha, see
    :func:`conncbf.core.discrete.discrete_target`) keeps h >= 0 once h >= 0 (forward invariance of C, Eq. 7-9) and makes h increase while h < 0
    (a start in D \\ C approaches C from below, e.g. h = h0 e^(-t), without ever reaching eps). Both
    are "lambda2 never falls below min(its previous value, eps)"; this counts the steps where it does.
    """
    lam = _f(lambda2)
    if lam.size < 2:
        return 0
    return int(np.sum(lam[1:] < np.minimum(lam[:-1], eps) - IN_C_TOL))


def step_metrics(
    t: np.ndarray,
    lambda2: np.ndarray,
    min_distance: np.ndarray,
    locational_cost: np.ndarray,
    edges_kept: np.ndarray | None,
    eps: float,
) -> dict[str, Any]:
    """Scalar metrics of one run from its per-step series.

    Keys: ``steps``, ``min_lambda2``, ``lambda2_initial``, ``min_distance``, ``final_H`` (None
    when H(x) is undefined, e.g. not a coverage run), ``disconnect_time`` (first t with
    lambda2 <= ZERO_TOL, None if never), ``time_to_enter_C`` (first t with lambda2 >= eps - IN_C_TOL,
    None if never), ``stays_in_C_after_entry``, ``starts_in_C`` (lambda2(0) >= eps - IN_C_TOL),
    ``c_violations`` (:func:`c_violations`), ``edges_kept_min``, ``edges_kept_initial`` and
    ``edges_kept_changes`` (steps whose kept-edge count differs from step 0's; None without the
    column).
    """
    t, lam, dist, H = _f(t), _f(lambda2), _f(min_distance), _f(locational_cost)
    hit0 = np.flatnonzero(lam <= ZERO_TOL)
    in_c = lam >= eps - IN_C_TOL
    first = np.flatnonzero(in_c)
    out: dict[str, Any] = {
        "steps": int(lam.size),
        "min_lambda2": float(np.min(lam)) if lam.size else math.nan,
        "lambda2_initial": float(lam[0]) if lam.size else math.nan,
        "min_distance": float(np.min(dist)) if dist.size else math.nan,
        "final_H": float(H[-1]) if H.size and np.isfinite(H[-1]) else None,
        "disconnect_time": float(t[hit0[0]]) if hit0.size else None,
        "time_to_enter_C": float(t[first[0]]) if first.size else None,
        "stays_in_C_after_entry": bool(first.size and np.all(in_c[first[0] :])),
        "starts_in_C": bool(lam.size and in_c[0]),
        "c_violations": c_violations(lam, eps),
        "edges_kept_min": None,
        "edges_kept_initial": None,
        "edges_kept_changes": None,
    }
    if edges_kept is not None and len(edges_kept):
        ek = _f(edges_kept)
        out["edges_kept_min"] = float(np.min(ek))
        out["edges_kept_initial"] = float(ek[0])
        out["edges_kept_changes"] = int(np.sum(ek != ek[0]))
    return out


def approach_key(delta: float) -> str:
    """Metric name of the time to reach eps - delta: ``time_to_eps_1e-03`` style, e.g. ``time_to_eps_1e-3``."""
    mant, _, ex = f"{delta:.0e}".partition("e")
    return f"time_to_eps_{mant}e{int(ex)}"


def approach_metrics(t: np.ndarray, lambda2: np.ndarray, eps: float) -> dict[str, Any]:
    """How a run starting below eps approaches it (issue 9 §3).

    Keys: ``time_to_eps_1e-3`` / ``time_to_eps_1e-6`` (first t with lambda2 >= eps - delta, None if
    never), ``approaches_eps`` (lambda2(0) < eps, each band reached, later reached for the smaller
    delta, and never left after reaching it), ``max_h`` (max lambda2 - eps: < 0 means eps itself
    is never reached, as for h = h0 e^(-t))."""
    t, lam = _f(t), _f(lambda2)
    out: dict[str, Any] = {"max_h": float(np.max(lam) - eps) if lam.size else math.nan}
    ok = bool(lam.size and lam[0] < eps)
    last = -math.inf
    for delta in APPROACH_DELTAS:
        inside = lam >= eps - delta
        first = np.flatnonzero(inside)
        tt = float(t[first[0]]) if first.size else None
        out[approach_key(delta)] = tt
        ok = ok and tt is not None and tt >= last and bool(np.all(inside[first[0] :]))
        last = tt if tt is not None else math.inf
    out["approaches_eps"] = ok
    return out


def filter_metrics(
    n_collision_rows: np.ndarray | None,
    collision_binding: np.ndarray | None,
    discrete_retries: np.ndarray | None = None,
    discrete_margin: np.ndarray | None = None,
) -> dict[str, Any]:
    """What the filter did (issue 9 §2–§3), from the per-step record; None where a column is absent.

    Keys: ``collision_rows_steps`` (steps with a collision row in the QP), ``collision_binding_steps``
    (steps where one had a positive multiplier: the collision CBF shaped u), ``discrete_retries``
    (total re-solves of the sampled-data check), ``discrete_margin_min`` (smallest recorded margin,
    None if never checked)."""

    def count(a: np.ndarray | None) -> int | None:
        return None if a is None or not len(a) else int(np.sum(_f(a) > 0))

    out: dict[str, Any] = {
        "collision_rows_steps": count(n_collision_rows),
        "collision_binding_steps": count(collision_binding),
        "discrete_retries": None if discrete_retries is None or not len(discrete_retries) else int(np.sum(_f(discrete_retries))),
        "discrete_margin_min": None,
    }
    if discrete_margin is not None and np.isfinite(_f(discrete_margin)).any():
        out["discrete_margin_min"] = float(np.nanmin(_f(discrete_margin)))
    return out


def summary_metrics(r: SimResult, eps: float, d_min: float) -> dict:
    """Per-run figures of the paper's claims (the manifest's ``summary``, the catalog's columns)."""
    s = r.summary()
    m = step_metrics(r.t, r.lambda2, r.min_distance, r.locational_cost, None, eps)
    s.update(
        disconnect_time=m["disconnect_time"],
        time_to_enter_C=m["time_to_enter_C"],
        stays_in_C_after_entry=m["stays_in_C_after_entry"],
        min_distance_margin=float(r.min_distance.min() - d_min),
        edges_kept_min=int(r.edges_kept.min()) if r.edge_kept.size else 0,
        initial_edges=int(r.initial_edges.shape[0]),
        qp_solve_s_median=float(np.median(r.qp_solve_s)),
        sim_wall_s=r.wall_s,
    )
    return s


def result_metrics(r: SimResult, eps: float) -> dict[str, Any]:
    """:func:`step_metrics`, :func:`approach_metrics` and :func:`filter_metrics` of an in-process
    result (what the steps table of that run holds)."""
    out = step_metrics(r.t, r.lambda2, r.min_distance, r.locational_cost, r.edges_kept, eps)
    out.update(approach_metrics(r.t, r.lambda2, eps))
    out.update(filter_metrics(r.n_collision_rows, r.collision_binding, r.discrete_retries, r.discrete_margin))
    return out


def steps_metrics(columns: Any, eps: float) -> dict[str, Any]:
    """The same metrics from a stored ``steps`` table (anything with ``columns`` and ``[name]``,
    e.g. a Polars DataFrame); the issue-9 columns are optional (older runs lack them)."""

    def col(name: str) -> np.ndarray | None:
        if name not in columns.columns:
            return None
        c = columns[name]
        return np.asarray(c.to_numpy() if hasattr(c, "to_numpy") else c, dtype=float)  # nulls -> NaN

    t, lam = col("t"), col("lambda2")
    out = step_metrics(t, lam, col("min_distance"), col("locational_cost"), col("edges_kept"), eps)  # type: ignore[arg-type]
    out.update(approach_metrics(t, lam, eps))  # type: ignore[arg-type]
    out.update(filter_metrics(col("n_collision_rows"), col("collision_binding"), col("discrete_retries"), col("discrete_margin")))
    return out


# --- study scalars, deadlock and the safety verdict (issue 10) ------------------------------------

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
    K = t.size
    un = np.linalg.norm(_f(u).reshape(K, -1), axis=1)
    dn = np.linalg.norm(_f(u_des).reshape(K, -1), axis=1)
    stuck = (un < DEADLOCK_U) & (dn > DEADLOCK_U_DES)
    return float(np.sum(np.diff(t)[stuck[:-1]]))


def study_metrics(
    t: np.ndarray,
    lambda2: np.ndarray,
    min_distance: np.ndarray,
    locational_cost: np.ndarray,
    edges_kept: np.ndarray | None,
    qp_status: np.ndarray,
    slack: np.ndarray,
    qp_solve_s: np.ndarray,
    eps: float,
    d_min: float,
    deadlock_s: float | None = None,
    fallback: np.ndarray | None = None,
) -> dict[str, Any]:
    """The per-run scalars of a study (``conncbf report`` on any sweep), from the per-step series.

    Keys (units): ``min_lambda2``, ``final_lambda2`` (1); ``time_below_eps`` [s] (time with
    lambda2 < eps - IN_C_TOL, i.e. outside C of Eq. 7); ``time_to_eps_minus_delta`` [s] (first t
    with lambda2 >= eps - DELTA_FRAC*eps; None if never); ``min_distance``, ``min_distance_margin``
    (min distance - d_min) [m]; ``final_H`` [m^2] (None unless coverage); ``edges_lost`` (initial
    minus final kept initial edges); ``disconnect_time`` [s] (None if never); ``n_relaxed``,
    ``n_infeasible`` (steps with status relaxed / infeasible or failed); ``max_slack``;
    ``deadlock_time`` [s] (:func:`deadlock_time`, given); ``ms_per_step`` (median QP solve time
    [ms]); the step counts of :func:`guarantee`: ``steps_below_eps`` (lambda2 < eps - IN_C_TOL),
    ``collision_steps`` (min distance < d_min - D_MIN_TOL; 0 when d_min = 0), ``edge_loss_steps``
    (steps with fewer initial edges kept than at step 0; None without the column) and
    ``fallback`` (:func:`fallback_counts`: steps whose ``qp_status`` is a sampled-data fallback,
    ``scaled`` or ``held``, unless a ``fallback`` series is given).
    """
    base = step_metrics(t, lambda2, min_distance, locational_cost, edges_kept, eps)
    t, lam = _f(t), _f(lambda2)
    status = np.asarray(qp_status).astype(str)
    dt = np.diff(t, append=t[-1]) if t.size else t
    below = lam < eps - IN_C_TOL
    reach = np.flatnonzero(lam >= eps - DELTA_FRAC * eps)
    ek = None if edges_kept is None or not len(edges_kept) else _f(edges_kept)
    sl = _f(slack)
    qs = _f(qp_solve_s)
    return {
        "min_lambda2": base["min_lambda2"],
        "final_lambda2": float(lam[-1]) if lam.size else math.nan,
        "time_below_eps": float(np.sum(dt[below])),
        "time_to_eps_minus_delta": float(t[reach[0]]) if reach.size else None,
        "min_distance": base["min_distance"],
        "min_distance_margin": base["min_distance"] - float(d_min),
        "final_H": base["final_H"],
        "edges_lost": float(ek[0] - ek[-1]) if ek is not None else None,
        "disconnect_time": base["disconnect_time"],
        "n_relaxed": int(np.sum(status == "relaxed")),
        "n_infeasible": int(np.sum(np.isin(status, FAILED_STATUSES))),
        "max_slack": float(np.max(sl)) if sl.size else 0.0,
        "deadlock_time": deadlock_s,
        "ms_per_step": float(np.median(qs) * 1e3) if qs.size else math.nan,
        "stays_in_C_after_entry": base["stays_in_C_after_entry"],
        "starts_in_C": base["starts_in_C"],
        "c_violations": base["c_violations"],
        "time_to_enter_C": base["time_to_enter_C"],
        "steps_below_eps": int(np.sum(below)),
        "collision_steps": int(np.sum(_f(min_distance) < d_min - D_MIN_TOL)) if d_min > 0 else 0,
        "edge_loss_steps": base["edges_kept_changes"],
        "fallback": fallback_counts(
            np.where(np.isin(status, FALLBACK_STATUSES), status, "") if fallback is None else fallback, lam.size
        ),
    }


#: the ``qp_status`` values of the sampled-data fallback (:mod:`conncbf.core.control.safety_filter`)
FALLBACK_STATUSES = ("scaled", "held")


def fallback_counts(fallback: Any, steps: int) -> dict[str, int] | None:
    """``{kind: steps}`` of a per-step ``fallback`` series (``""``: none, else the safety fallback
    used at that step, e.g. ``{"held": 1, "scaled": 2}``); None when there is no such series (or
    not one value per step). Missing values (None, NaN) count as no fallback."""
    if fallback is None:
        return None
    vals = list(np.asarray(fallback, dtype=object).ravel())
    if len(vals) != steps:
        return None
    out: dict[str, int] = {}
    for v in vals:
        if v is None or v == "" or (isinstance(v, float) and math.isnan(v)):
            continue
        out[str(v)] = out.get(str(v), 0) + 1
    return dict(sorted(out.items()))


def safety_verdict(m: dict[str, Any], d_min: float) -> dict[str, Any]:
    """The safety verdict of one run from its :func:`study_metrics`.

    * ``h_held``: the connectivity guarantee of Eq. 7-9 held at every step -- never disconnected
      and no :func:`c_violations` step: inside C (lambda2 >= eps - IN_C_TOL) it stayed there
      (forward invariance of C), and a run starting in D \\ C approached C from below without
      falling back (it need not reach eps within T: with linear alpha h = h0 e^(-t)).
    * ``starts_in_C``: lambda2(0) >= eps - IN_C_TOL (the forward-invariance claim proper).
    * ``d_min_held``: min distance >= d_min - D_MIN_TOL (collision CBFs), True when d_min = 0.
    * ``relaxed_steps``, ``solver_failures``: steps whose QP was relaxed / infeasible or failed.
    * ``ok``: all of the above held with no relaxed step and no failure.
    """
    h_held = bool(m.get("disconnect_time") is None and m["c_violations"] == 0)
    dmin_held = bool(d_min <= 0 or m["min_distance"] >= d_min - D_MIN_TOL)
    relaxed, failures = int(m.get("n_relaxed") or 0), int(m.get("n_infeasible") or 0)
    return {
        "h_held": h_held,
        "starts_in_C": bool(m["starts_in_C"]),
        "d_min_held": dmin_held,
        "relaxed_steps": relaxed,
        "solver_failures": failures,
        "ok": h_held and dmin_held and relaxed == 0 and failures == 0,
    }


#: what each controller's filter guarantees (``conf/controller``): connectivity -- the lambda2 CBF
#: (``h_held`` of :func:`safety_verdict`); edges -- the initial edges (h_local); collision -- the
#: collision CBFs, when d_min > 0; ``off`` guarantees nothing
CLAIMS = {"global": ("connectivity", "collision"), "local": ("edges", "collision"), "none": ("collision",), "off": ()}


def guarantee(m: dict[str, Any], verdict: dict[str, Any], controller: str, d_min: float) -> dict[str, Any]:
    """Whether the guarantee the run's filter claims held, with the steps where it did not, from
    :func:`study_metrics` and its :func:`safety_verdict` (nothing is recomputed).

    ``claims``: the parts of :data:`CLAIMS` that apply (collision only with d_min > 0). ``lost``
    (never without a claim): a claimed part failed -- connectivity: not ``h_held``; edges: a step with an initial edge
    beyond R; collision: not ``d_min_held`` -- or a step was relaxed (the QP's rows traded for a
    penalty) or the solver failed. Counts (None where the part is not claimed):
    ``steps_below_eps``, ``c_violations`` (the count that applies to a start outside C: steps where
    lambda2 fell back), ``edge_loss_steps``, ``collision_steps``; ``relaxed_steps``,
    ``solver_failures``; ``fallback`` (steps per safety fallback, None without the per-step
    column; a fallback alone loses nothing); ``starts_in_C`` and ``disconnect_time``."""
    claims = [c for c in CLAIMS.get(controller, ()) if c != "collision" or d_min > 0]
    lost = bool(claims) and (("connectivity" in claims and not verdict["h_held"])
                             or ("edges" in claims and bool(m.get("edge_loss_steps")))
                             or ("collision" in claims and not verdict["d_min_held"])
                             or verdict["relaxed_steps"] > 0 or verdict["solver_failures"] > 0)
    return {
        "claims": claims,
        "lost": bool(lost),
        "starts_in_C": verdict["starts_in_C"],
        "disconnect_time": m.get("disconnect_time"),
        "steps_below_eps": m["steps_below_eps"] if "connectivity" in claims else None,
        "c_violations": m["c_violations"] if "connectivity" in claims else None,
        "edge_loss_steps": (m.get("edge_loss_steps") or 0) if "edges" in claims else None,
        "collision_steps": m["collision_steps"] if "collision" in claims else None,
        "relaxed_steps": verdict["relaxed_steps"],
        "solver_failures": verdict["solver_failures"],
        "fallback": m.get("fallback"),
    }


def result_study_summary(r: SimResult, eps: float, d_min: float, controller: str | None = None) -> dict[str, Any]:
    """``deadlock_time``, ``verdict`` and (given the controller) ``guarantee`` of an in-process
    run, for the manifest's ``summary`` (the runner's summary step calls this once)."""
    m = study_metrics(r.t, r.lambda2, r.min_distance, r.locational_cost, r.edges_kept, r.qp_status,
                      r.slack, r.qp_solve_s, eps, d_min, deadlock_time(r.t, r.u, r.u_des))
    out = {"deadlock_time": m["deadlock_time"], "time_below_eps": m["time_below_eps"],
           "verdict": safety_verdict(m, d_min)}
    if controller is not None:
        out["guarantee"] = guarantee(m, out["verdict"], controller, d_min)
    return out
