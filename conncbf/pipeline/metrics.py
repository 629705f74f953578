"""Per-run scalar metrics of the paper's claims, computed one way for every consumer.

:func:`step_metrics` reads the per-step series (the ``steps`` table columns of
:data:`conncbf.core.record.STEP_FIELDS`, equally a :class:`~conncbf.core.sim.SimResult`'s arrays),
so ``conncbf regress`` (in-process results) and ``conncbf report`` (stored Parquet) evaluate the
claims of :mod:`conncbf.paper.claims` on the same numbers. :func:`summary_metrics` is the run
summary written into each manifest (and read by the catalog).

Set membership (Sec. III): the safe set is C = {x : lambda2(x) >= eps} (Eq. 7, h(x) = lambda2 - eps);
"inside C" is tested with the tolerance ``IN_C_TOL`` (the QP's accuracy over a step), "disconnected"
as lambda2 <= ``ZERO_TOL`` (an eigenvalue at round-off level).

numpy only: importing this module loads no solver, Hydra or Polars.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from conncbf.core.sim import SimResult

#: lambda2 >= eps - IN_C_TOL counts as inside C (Eq. 7)
IN_C_TOL = 1e-3
#: lambda2 <= ZERO_TOL counts as disconnected (lambda2 = 0 iff the graph is disconnected)
ZERO_TOL = 1e-9


def _f(a: Any) -> np.ndarray:
    return np.asarray(a, dtype=float)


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
    None if never), ``stays_in_C_after_entry``, ``edges_kept_min``, ``edges_kept_initial`` and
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
    """:func:`step_metrics` of an in-process result (what the steps table of that run holds)."""
    return step_metrics(r.t, r.lambda2, r.min_distance, r.locational_cost, r.edges_kept, eps)
