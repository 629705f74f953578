"""Row selection: which collision pairs, local edges and obstacle rows enter the QP.

Constraint generation is exact. A pair's collision row (eq. cbf_collision, ``h = d² − d_min²``)
reads ``2(x_i − x_j)ᵀ(u_i − u_j) ≥ −α(h)``. With ``‖u_i‖ ≤ U`` the left side is at least
``−4 d U``, so the row cannot be violated when ``α(d² − d_min²) ≥ 4 d U``, i.e. for
``d ≥ d*(U)`` (:func:`safe_radius`). Starting from a few rows, the filter solves, checks every pair
closer than ``d*(max ‖u_i‖)`` (and every local edge) against the solution, adds the violated ones
and solves again until none is: that ``u`` is optimal for a relaxation of the full QP and feasible
for it, hence the optimum of the QP with all N(N−1)/2 pairs. Obstacle rows
(:mod:`conncbf.core.obstacles`; N·M of them, M obstacles) are generated the same way: every one is
evaluated on each solution and the violated ones join the next solve. A unicycle's limit rows
(:meth:`conncbf.core.dynamics.Unicycle.limit_rows`, hard, 4–8 per robot) likewise: each is
evaluated on every solution, so none is ever left out of the optimum, but only those that bind
(last step's, or the violated ones) make the QP larger.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from conncbf.core.cbf import (
    Constraints,
    PairRows,
    below,
    class_k,
    collision_constraints,
    collision_pair_rows,
    empty,
)
from conncbf.core.control.params import FilterParams
from conncbf.core.graph import DenseGeometry, pair_differences, pairs_within
from conncbf.core.qp import QPResult

#: a row counts as violated below ``−VIOLATION_RTOL·(1 + |b|)``
VIOLATION_RTOL = 1e-9


def safe_radius(U: float, d_min: float, alpha: str, gain: float) -> float:
    """``d*(U)``: beyond it a collision row cannot be violated by inputs with ``‖u_i‖ ≤ U``.

    Linear α: the positive root of ``k(d² − d_min²) = 4dU``; cubic: bisection on
    ``α(d² − d_min²)/d = 4U`` (increasing in d)."""
    if U <= 0:
        return d_min
    if alpha == "linear":
        a = 4.0 * U / gain
        return 0.5 * (a + math.sqrt(a * a + 4.0 * d_min * d_min))
    lo, hi = d_min, max(2.0 * d_min, 1.0)
    f = lambda d: float(class_k(d * d - d_min * d_min, alpha, gain)) / d - 4.0 * U  # noqa: E731
    while f(hi) < 0:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return hi


def speed(u: np.ndarray) -> float:
    """``max_i ‖u_i‖`` of an (N, n) input.

    For float64 ``u``: ``√max_i Σ_k u_ik²`` with the sums of ``np.linalg.norm(u, axis=1)`` (its
    ``add.reduce`` of ``u·u``), one square root instead of N (√ is correctly rounded and
    monotone, so the same float)."""
    if type(u) is np.ndarray and u.dtype == np.float64 and u.ndim == 2 and u.size:
        return float(np.sqrt(np.add.reduce(u * u, axis=1).max()))
    return float(np.linalg.norm(u, axis=1).max())


def _pair_array(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``np.stack([i, j], axis=1)`` of two 1-D index arrays, without ``stack``'s checks."""
    out = np.empty((i.shape[0], 2), dtype=np.result_type(i, j))
    out[:, 0] = i
    out[:, 1] = j
    return out


@functools.lru_cache(maxsize=32)
def _no_rows(kind: str, n_vars: int) -> Constraints:
    """An empty block of ``kind`` (shared: its arrays are empty and never written)."""
    return empty(kind, n_vars)


@dataclass
class WarmStart:
    """What the last solved step leaves to the next one: its binding rows and its speed."""

    pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.intp))  # collision
    local: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))  # local edges
    obstacle: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))  # (robot, obstacle) rows
    limit: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))  # actuator limit rows
    fixed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))  # connectivity rows
    speed: float = 0.0
    ready: bool = False  # a solved step exists
    u: np.ndarray | None = None  # the input of the last solved QP, (N, n)

    def solved(self, res: QPResult) -> None:
        """Note a solved QP (any solve of the step): its input and speed, and that a start exists."""
        self.ready = True
        self.u = res.u
        self.speed = speed(res.u) if res.u.size else 0.0

    def remember(self, res: QPResult, pairs: np.ndarray, local_ids: np.ndarray | None,
                 obstacle_ids: np.ndarray | None = None) -> None:
        """Keep the binding rows of ``res``: collision rows map to ``pairs``, local rows to
        ``local_ids`` and obstacle rows to ``obstacle_ids`` (None: the block holds every row in
        order)."""
        act = res.binding("collision")
        self.pairs = pairs[act - res.offset("collision")] if act.size else np.zeros((0, 2), dtype=np.intp)
        b_loc = res.binding("local")
        if local_ids is None:
            self.local = b_loc - (res.offset("local") if b_loc.size else 0)
        else:
            self.local = local_ids[b_loc - res.offset("local")] if b_loc.size else np.zeros(0, dtype=np.intp)
        b_obs = res.binding("obstacle")
        if not b_obs.size:
            self.obstacle = np.zeros(0, dtype=np.intp)
        elif obstacle_ids is None:
            self.obstacle = b_obs - res.offset("obstacle")
        else:
            self.obstacle = obstacle_ids[b_obs - res.offset("obstacle")]
        self.fixed = res.binding("connectivity")

    def fixed_rows(self, n_conn: int, n_local: int = 0) -> np.ndarray:
        """Warm rows among connectivity rows ``0..n_conn`` followed by the full local block
        (``n_local`` rows) and the full obstacle block."""
        return np.concatenate([self.fixed[self.fixed < n_conn], n_conn + self.local, n_conn + n_local + self.obstacle])


@dataclass
class RowGenerator:
    """Collision pairs, local edges and obstacle rows of one state ``x``, for constraint generation."""

    x: np.ndarray
    params: FilterParams
    local: PairRows | None = None
    #: every (robot, obstacle) row at ``x`` (None: no obstacles)
    obstacle: Constraints | None = None
    #: sampled-data tightening (docs/design.md#sampled-data-check): the row of pair (i, j) reads ``… ≥ b + pair_mu[(i, j)]``
    pair_mu: dict[tuple[int, int], float] = field(default_factory=dict)
    #: the pair geometry of ``x`` (:class:`~conncbf.core.graph.DenseGeometry`, small teams): the
    #: candidate searches of every round read its distances instead of recomputing them
    geometry: DenseGeometry | None = None
    #: every actuator limit row at ``x`` (kind ``limit``, hard; None: no limits)
    limit: Constraints | None = None
    with_collision: bool = field(init=False)  # d_min > 0: collision rows exist
    #: the local rows as built, before any sampled-data tightening of ``local``
    base_local: PairRows | None = field(init=False)
    #: the obstacle rows as built, before any sampled-data tightening of ``obstacle``
    base_obstacle: Constraints | None = field(init=False)

    def __post_init__(self) -> None:
        self.with_collision = self.params.d_min > 0
        self.base_local = self.local
        if self.obstacle is not None and self.obstacle.m == 0:
            self.obstacle = None
        self.base_obstacle = self.obstacle

    def candidates(self, U: float, sort: bool = True) -> np.ndarray:
        """Pairs closer than ``d*(U)``, shape (P, 2): the only ones inputs ``‖u_i‖ ≤ U`` can violate."""
        p = self.params
        r = safe_radius(U, p.d_min, p.alpha, p.k_collision)
        pairs = self.geometry.pairs(r) if self.geometry is not None else pairs_within(self.x, r, sort=sort)
        return _pair_array(pairs.i, pairs.j)

    def pair_rows(self, pairs: np.ndarray) -> PairRows:
        p = self.params
        rows = collision_pair_rows(self.x, pairs, p.d_min, p.alpha, p.k_collision)
        return replace(rows, b=self._tight(pairs, rows.b)) if self.pair_mu else rows

    def _tight(self, pairs: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``b`` plus the tightening of each listed pair."""
        mu = np.array([self.pair_mu.get((int(a), int(c)), 0.0) for a, c in np.asarray(pairs).reshape(-1, 2)])
        return b + mu if mu.size else b

    def candidate_rows(self, U: float) -> tuple[np.ndarray, PairRows | None]:
        """:meth:`candidates` (lexicographic) and their :meth:`pair_rows` (None without pairs).

        With the geometry of ``x`` the rows take its differences ``x_i − x_j`` instead of
        gathering them again: :func:`~conncbf.core.cbf.collision_pair_rows` written out on the
        same numbers (the same operations, so the same rows bit for bit; tested)."""
        geo = self.geometry
        if geo is None:
            cand = self.candidates(U)
            return cand, (self.pair_rows(cand) if cand.size else None)
        p = self.params
        r = safe_radius(U, p.d_min, p.alpha, p.k_collision)
        keep = (geo.d2 <= r * r).nonzero()[0]  # one nonzero, then takes (= boolean masks)
        i, j = geo.iu.take(keep), geo.ju.take(keep)
        cand = _pair_array(i, j)
        if cand.size == 0:
            return cand, None
        N, n = geo.shape
        d = np.ascontiguousarray(geo.diff.take(keep, axis=0).T)  # (n, P), as pair_differences gives it
        sign = 1.0
        h = sign * (np.einsum("kp,kp->p", d, d) - p.d_min**2)
        rows = PairRows("collision", i, j, sign * 2.0 * d, -class_k(h, p.alpha, p.k_collision), h, N * n)
        return cand, (replace(rows, b=self._tight(cand, rows.b)) if self.pair_mu else rows)

    def violated_pairs(self, u: np.ndarray, U: float) -> np.ndarray:
        """Candidate pairs (bound ``U``) whose collision row ``u`` violates.

        With the geometry of ``x``: :meth:`candidate_rows` and ``PairRows.residual`` fused (the
        same operations on the same numbers, without the row object; tested against the path
        without geometry)."""
        geo = self.geometry
        if geo is None:
            cand, c = self.candidate_rows(U)
            if c is None:
                return cand
            return cand[below(c.residual(u), c.b, VIOLATION_RTOL)]
        p = self.params
        r = safe_radius(U, p.d_min, p.alpha, p.k_collision)
        keep = (geo.d2 <= r * r).nonzero()[0]  # one nonzero, then takes (= boolean masks)
        i, j = geo.iu.take(keep), geo.ju.take(keep)
        if i.size == 0:
            return _pair_array(i, j)
        n = geo.shape[1]
        d = np.ascontiguousarray(geo.diff.take(keep, axis=0).T)  # (n, P), as candidate_rows takes it
        b = -class_k(np.einsum("kp,kp->p", d, d) - p.d_min**2, p.alpha, p.k_collision)
        if self.pair_mu:
            b = self._tight(_pair_array(i, j), b)
        du = pair_differences(np.reshape(u, (-1, n)), i, j)
        bad = below(np.einsum("kp,kp->p", 2.0 * d, du) - b, b, VIOLATION_RTOL)
        return _pair_array(i[bad], j[bad])

    def violated_edges(self, u: np.ndarray) -> np.ndarray:
        """Indices of the local edges whose row ``u`` violates."""
        assert self.local is not None
        return np.flatnonzero(below(self.local.residual(u), self.local.b, VIOLATION_RTOL))

    def violated_obstacles(self, u: np.ndarray) -> np.ndarray:
        """Indices of the obstacle rows ``u`` violates."""
        assert self.obstacle is not None
        return self.obstacle.violated(u, VIOLATION_RTOL)

    def limit_start(self, u_des: np.ndarray, warm: WarmStart) -> np.ndarray:
        """First limit rows: last step's binding ones, or on a cold start those ``u_des`` violates."""
        if self.limit is None:
            return np.zeros(0, dtype=np.intp)
        if warm.ready:
            return warm.limit[warm.limit < self.limit.m]
        return self.limit.violated(u_des, VIOLATION_RTOL)

    def limit_blocks(self, lim: np.ndarray) -> list[Constraints]:
        """The limit rows ``lim`` (ascending) as a block (none without limits or rows: an empty
        block would only cost the QP's assembly)."""
        return [] if self.limit is None or not len(lim) else [self.limit.select(lim)]

    def new_limits(self, u: np.ndarray, lim: np.ndarray) -> np.ndarray:
        """Limit rows not in ``lim`` that ``u`` violates (every row is evaluated)."""
        if self.limit is None:
            return lim[:0]
        return self.limit.violated(u, VIOLATION_RTOL, lim)

    def start(self, u_des: np.ndarray, warm: WarmStart) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First pairs, local edges and obstacle rows: last step's binding rows, or on a cold
        start those ``u_des`` itself violates."""
        active = np.zeros((0, 2), dtype=np.intp)
        if self.with_collision:
            active = self.violated_pairs(u_des, speed(u_des)) if not warm.ready else warm.pairs
        loc = np.zeros(0, dtype=np.intp)
        if self.local is not None:
            loc = self.violated_edges(u_des) if not warm.ready else warm.local
        obs = np.zeros(0, dtype=np.intp)
        if self.obstacle is not None:
            obs = self.violated_obstacles(u_des) if not warm.ready else warm.obstacle[warm.obstacle < self.obstacle.m]
        return active, loc, obs

    def blocks(self, pairs: np.ndarray, loc: np.ndarray, obs: np.ndarray | None = None) -> list[Constraints]:
        """The rows of the local edges ``loc``, of the obstacle rows ``obs`` and of the
        collision ``pairs``."""
        p = self.params
        out: list[Constraints] = []
        if self.local is not None:
            out.append(self.local.select(loc))
        if self.obstacle is not None:
            out.append(self.obstacle.select(np.zeros(0, dtype=np.intp) if obs is None else obs))
        if self.with_collision:
            if not pairs.size:
                out.append(_no_rows("collision", self.x.size))
                return out
            c = collision_constraints(self.x, pairs, p.d_min, p.alpha, p.k_collision)
            out.append(replace(c, b=self._tight(pairs, c.b)) if self.pair_mu else c)
        return out

    def new_rows(
        self, u: np.ndarray, seen: set[tuple[int, int]], loc: np.ndarray, obs: np.ndarray
    ) -> tuple[list, np.ndarray, np.ndarray]:
        """Pairs not in ``seen``, edges not in ``loc`` and obstacle rows not in ``obs`` whose rows
        ``u`` violates."""
        new_loc = np.setdiff1d(self.violated_edges(u), loc) if self.local is not None else loc[:0]
        new_obs = np.setdiff1d(self.violated_obstacles(u), obs) if self.obstacle is not None else obs[:0]
        new: list = []
        if self.with_collision:
            p = self.params
            U = p.u_max if p.u_max is not None else speed(u)
            new = [q for q in self.violated_pairs(u, U).tolist() if tuple(q) not in seen]
        return new, new_loc, new_obs
