"""Per-robot QPs (``filter.mode=per_robot``): robot i solves eq. (qp) over its own input ``u_i``
with its share of every team row (docs/design.md#per-robot-qps).

**The split.** A team row (eq. cbf, cbf_collision, the local rows of Sec. VI-C, the obstacle rows
of :mod:`conncbf.core.obstacles`) reads ``Σ_{i ∈ S} g_i·u_i ≥ b``, ``S`` the robots with a column
in it. Robot i takes

    g_i·u_i ≥ w_i·b,       Σ_{i ∈ S} w_i = 1                                        (share)

**Claim**: an input whose every robot meets its shares meets every team row. *Proof*: summing
(share) over ``i ∈ S`` gives ``Σ_i g_i·u_i ≥ (Σ_i w_i)·b = b``. So when every robot's QP is
feasible, the combined input is feasible for the centralized QP's rows, and the continuous-time
guarantee of the centralized filter (``ḣ ≥ −α(h)`` for every barrier, eq. derivative) carries
over; it is in general not the centralized optimum (the shares shrink the feasible set: the
conservatism measured in ``benchmarks/README.md``). The weights:

* **pair rows** (collision, eq. cbf_collision; local, Sec. VI-C): ``w = 1/2`` each, as in the
  decentralized barrier certificates of Wang, Ames & Egerstedt (2017, IEEE T-RO 33(3), Sec. IV):
  robot i keeps ``2(x_i − x_j)ᵀu_i ≥ −α(h_ij)/2``, robot j ``−2(x_i − x_j)ᵀu_j ≥ −α(h_ij)/2``;
  each needs only the other's position.
* **obstacle rows**: robot i alone has columns, ``w = 1`` (its own row, not split).
* **the connectivity condition**, ``w = 1/N`` (a row: ``1/|S_r|``, the robots with a nonzero
  gradient component; all N in practice). With the exact estimate (the dense eigen-solve,
  :func:`~conncbf.core.estimation.exact_estimate`; the default) the robots split the centralized
  filter's own condition: its rows (eq. full_constraint, one per eigenvalue of the band with
  ``crossing=rows``) as above, and at a crossing its eigenspace LMI ``M(u) = Σ_i C_i u_i + D ⪰ 0``
  (docs/design.md#eigenvalue-crossings) as ``C_i u_i + D/N ⪰ 0`` per robot (:func:`split_cone`):
  a sum of positive semidefinite matrices is positive semidefinite, so the shares imply
  ``M(u) ⪰ 0`` (and a tightening ``M ⪰ μI`` splits as ``(D − μI)/N``). With an estimator's
  estimate (one vector per robot) the λ2 row of eq. (full_constraint) is built from
  robot i's own belief (:class:`~conncbf.core.estimation.Estimate`): ``ĝ_i·u_i ≥ −α(λ̂2,i − ε)/N``
  with ``ĝ_i = Σ_j ∂a_ij/∂x_i (v̂_i − v̂_j)²`` (eq. der_conn/beta: its own and its neighbours'
  components ``v̂_j``; ``∂a_ij/∂x_i = 0`` beyond R, so only neighbours enter). With the exact
  estimate every robot holds λ2 and v2 and the shares sum to the team row exactly. When the
  beliefs differ the shares sum to ``Σ_i ĝ_i·u_i ≥ −(1/N)Σ_i α(ĥ_i)``, ``ĥ_i = λ̂2,i − ε``: the
  team row along the estimated gradient, with ``α(h)`` replaced by the mean of the robots'
  ``α(ĥ_i)``; it implies the true row when (a) ``(1/N)Σ_i α(ĥ_i) ≤ α(h)`` (e.g. every
  ``ĥ_i ≤ h``, which a margin for the estimation error provides: α is increasing) and (b) the
  gradient error ``Σ_i (∂λ2/∂x_i − ĝ_i)·u_i`` is covered by a margin too — neither is given by the
  split itself. **A better split** (not implemented: the split is ``1/N``): when the λ2 row
  ``g·u ≥ b`` binds alone, the team optimum is ``u = u_des + λg``, ``λ = (b − g·u_des)/‖g‖²``;
  the weights ``w_i = (g_i·u_des,i + λ‖g_i‖²)/b`` sum to 1 (``Σ_i w_i = (g·u_des + b − g·u_des)/b``)
  and robot i's projection onto ``g_i·u_i ≥ w_i·b`` is then ``u_des,i + λg_i``: exactly the team
  optimum. The robots would need the two team sums ``g·u_des = Σ_j g_j·u_des,j`` and
  ``‖g‖² = Σ_j ‖g_j‖²`` — two more average consensus quantities over the message rounds. With
  collision rows binding too it is no longer exact; the fixed ``1/N`` needs nothing.

A decentralized estimator provides one vector, not the eigenspace at a crossing: with one the
per-robot QPs take the λ2 row only (as ``crossing=none``), and the sampled-data check below
catches what the row misses at crossings.

**Which collision pairs.** Robot i's share ``2(x_i − x_j)ᵀu_i ≥ −α(h_ij)/2`` holds whenever
``α(h_ij)/2 ≥ 2 d_ij ‖u_i‖``, i.e. ``α(h_ij) ≥ 4 d_ij ‖u_i‖``: the radius ``d*(‖u_i‖)`` of
:func:`~conncbf.core.control.rows.safe_radius` (the same as the team row's). Robot i poses the pairs
within ``d*(U_i)`` of its own speed guess ``U_i`` (``u_max``, else 1.1 × the larger of
``‖u_des,i‖`` and its last input's norm) and solves again with ``U_i = 1.1 ‖u_i‖`` when its
solution is faster, then with every pair: its answer is the optimum over all its pair shares.

**Infeasibility** is per robot, by the filter's policy (``filter.infeasible``): ``relax`` softens
that robot's connectivity and local shares (collision and obstacle shares and ``u_max`` hard),
``stop``/``raise`` as for the team; the team's result is found when every robot's is, and
:attr:`~conncbf.core.qp.QPResult.sub_infeasible` counts the robots whose hard QP was infeasible.

**The sampled-data check** (``filter.discrete=verify``) stays a centralized supervisor over the
combined input: it evaluates the team's next state (λ2 at ``x + dt·u`` needs every robot's
input), tightens the failing team rows — each robot's share of the tightening by the same
weights — and the robots solve again; its fallback scales the whole team's input. This part is
not decentralized.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from conncbf.core.cbf import Constraints, PairRows, empty, spectral_constraints
from conncbf.core.control.params import FilterParams
from conncbf.core.control.rows import RowGenerator, safe_radius
from conncbf.core.estimation import Estimate, estimated_gradient
from conncbf.core.graph import GraphState
from conncbf.core.qp import STRATEGIES, ConeBlock, QPProblem, QPResult, QPStatus, solve_problem

#: each robot's share of a pair row (collision, local): Wang, Ames & Egerstedt 2017
PAIR_SHARE = 0.5
#: speed guesses of one robot before it poses every pair it is in
MAX_SPEED_GUESSES = 8
#: a robot's first speed guess: this factor times the larger of ‖u_des,i‖ and its last ‖u_i‖
SPEED_GUESS_MARGIN = 1.1
#: the next guess after a faster solution: this factor times its speed
SPEED_GUESS_GROWTH = 1.1


def belief_rows(st: GraphState, est: Estimate, p: FilterParams) -> Constraints:
    """The λ2 row of eq. (full_constraint) as each robot believes it: row i is
    ``ĝ·u ≥ −α(λ̂2,i − ε)`` with ``ĝ = ∂λ2/∂x`` of eq. (der_conn) evaluated with the estimated
    vector ``v̂`` (:func:`~conncbf.core.graph.edge_sum`: in-range pairs only) and robot i's
    λ̂2,i, both from ``est``; N rows of :func:`~conncbf.core.cbf.spectral_constraints`. Robot i
    takes row i's columns of its own input (:func:`split_rows`, share 1/N)."""
    g = estimated_gradient(st, est.vector).ravel()
    lam = np.maximum(np.asarray(est.lambda2, dtype=float), 0.0)
    return spectral_constraints(lam, np.broadcast_to(g, (st.N, g.size)), p.eps, p.alpha, p.gain)


def robots_in_rows(block: Constraints, n: int) -> np.ndarray:
    """``|S_r|`` of every row: how many robots have an entry in it (a gradient row of
    :func:`~conncbf.core.cbf.spectral_constraints` keeps its nonzero entries only, so a robot whose
    component is 0 has none)."""
    if not block.m:
        return np.zeros(0, dtype=np.intp)
    key = np.unique(block.rows * (block.n_vars // n) + block.cols // n)
    return np.bincount(key // (block.n_vars // n), minlength=block.m)


def split_rows(block: Constraints, robot: int, n: int, share: float | np.ndarray,
               only: int | None = None) -> Constraints:
    """Robot ``robot``'s share (share) of ``block``: each row with an entry on its columns
    ``robot·n .. robot·n + n − 1`` (``only``: row ``only`` alone), those entries as a row over its
    own ``n`` inputs, right-hand side ``w·b`` (``share``: one weight, or one per row of ``block``).
    The barrier values ``h`` are kept as they are."""
    lo = robot * n
    own = (block.cols >= lo) & (block.cols < lo + n)
    if only is not None:
        own &= block.rows == only
    r = block.rows[own]
    ids = np.unique(r)
    pairs = block.pairs[ids] if block.pairs is not None else None
    w = share[ids] if isinstance(share, np.ndarray) else share
    return Constraints(block.kind, np.searchsorted(ids, r), block.cols[own] - lo, block.vals[own],
                       w * block.b[ids], block.h[ids], n, pairs)


def split_pair_rows(rows: PairRows, idx: np.ndarray, robot: int, share: float) -> Constraints:
    """:func:`split_rows` of the implicit pair rows ``idx`` of ``rows`` (each with ``robot`` as its
    i or j) without making them explicit first: robot i keeps ``c·u_i ≥ share·b``, robot j
    ``−c·u_j ≥ share·b`` (``c ᵀ(u_i − u_j) ≥ b`` the row, :class:`~conncbf.core.cbf.PairRows`)."""
    n = rows.coef.shape[0]
    i, j = rows.i[idx], rows.j[idx]
    coef = rows.coef[:, idx].T * np.where(i == robot, 1.0, -1.0)[:, None]  # (m, n)
    r, c = _share_pattern(idx.size, n)
    return Constraints(rows.kind, r, c, coef.ravel(), share * rows.b[idx], rows.h[idx], n, np.stack([i, j], axis=1))


def split_cone(cone: ConeBlock, robot: int, n: int, share: float) -> ConeBlock:
    """Robot ``robot``'s share of the cone block ``F u + f ∈ K`` of ``M(u) = Σ_i C_i u_i + D``:
    its columns of ``F`` and ``C`` and ``share·f``, ``share·D`` (``f`` is linear in ``D``:
    :func:`~conncbf.core.eigenspace.soc_rows`, :func:`~conncbf.core.eigenspace.psd_triangle_rows`)."""
    sl = slice(robot * n, robot * n + n)
    return ConeBlock(cone.kind, cone.F[:, sl], share * cone.f, cone.cone, cone.size, cone.relax_dir,
                     cone.C[:, :, sl], share * cone.d)


def _pair_distance2(rows_h: np.ndarray, d_min: float) -> np.ndarray:
    """``d²`` of collision rows from their barrier ``h = d² − d_min²``."""
    return rows_h + d_min * d_min


def solve_per_robot(
    gen: RowGenerator, u_des: np.ndarray, conn: list[Constraints], cones: list[ConeBlock], beliefs: bool,
    p: FilterParams, last_u: np.ndarray | None, relax: bool,
) -> QPResult:
    """Every robot's QP at this state (the module docstring's split), assembled into one team
    :class:`~conncbf.core.qp.QPResult`: the stacked input, every robot's rows in robot order, the
    worst status (not found if any robot's is; relaxed if any robot was relaxed), as solve time
    the sum over robots of their wall-clock times, and per robot that time (``sub_solve_s``, summed over its speed
    guesses) and the count of robots whose hard QP was infeasible (``sub_infeasible``).

    ``gen`` holds the team's pair, local and obstacle rows (with any sampled-data tightening),
    ``conn`` and ``cones`` the team's connectivity rows and cone blocks (tightened alike), or with
    ``beliefs`` the :func:`belief_rows` (robot i takes row i)."""
    N, n = u_des.shape
    backends = STRATEGIES[p.solver].backends
    local = gen.local.explicit() if gen.local is not None else None
    weights = [1.0 / np.maximum(robots_in_rows(c, n), 1) for c in conn]
    own = [_own_rows(i, n, N, conn, weights, beliefs, local, gen.obstacle) for i in range(N)]
    own_cones = [tuple(split_cone(c, i, n, 1.0 / N) for c in cones) for i in range(N)]
    base = np.linalg.norm(u_des, axis=1)
    if last_u is not None and last_u.shape == u_des.shape:
        base = np.maximum(base, np.linalg.norm(last_u, axis=1))
    U = np.full(N, p.u_max) if p.u_max is not None else SPEED_GUESS_MARGIN * base
    results: list[QPResult | None] = [None] * N
    times = np.zeros(N)
    todo = list(range(N))
    for attempt in range(MAX_SPEED_GUESSES + 1):
        if not todo:
            break
        every = attempt == MAX_SPEED_GUESSES
        radius = {i: math.inf if every else safe_radius(float(U[i]), p.d_min, p.alpha, p.k_collision) for i in todo}
        rows = None
        if gen.with_collision:
            _, rows = gen.candidate_rows(math.inf if every else float(U[todo].max()))
        nxt = []
        shares = _collision_shares(rows, todo, n, radius, p.d_min) if gen.with_collision else {}
        for i in todo:
            blocks = list(own[i])
            if gen.with_collision:
                blocks.append(shares[i])
            problem = QPProblem(u_des[i : i + 1], tuple(blocks), u_max=p.u_max, policy=p.infeasible,
                                penalty=p.slack_penalty, tol=p.tol, cones=own_cones[i])
            t0 = time.perf_counter()
            res = solve_problem(problem, backends, relax=relax)
            times[i] += time.perf_counter() - t0
            results[i] = res
            s = float(np.linalg.norm(res.u))
            if res.found and gen.with_collision and p.u_max is None and not every and s > U[i]:
                U[i] = SPEED_GUESS_GROWTH * s
                nxt.append(i)
        todo = nxt
    done = [r for r in results if r is not None]
    assert len(done) == N
    return combine(done, times)


def _own_rows(i: int, n: int, N: int, conn: list[Constraints], weights: list[np.ndarray], beliefs: bool,
              local: Constraints | None, obstacle: Constraints | None) -> list[Constraints]:
    """Robot i's shares of the rows that do not depend on its speed guess: the connectivity rows
    (``1/|S_r|``, :func:`robots_in_rows`; of the beliefs its own row only, 1/N), the local edges it
    is in (1/2), its own obstacle rows (1)."""
    if beliefs:
        out = [split_rows(c, i, n, 1.0 / N, only=i) for c in conn]
    else:
        out = [split_rows(c, i, n, w) for c, w in zip(conn, weights)]
    if local is not None:
        out.append(split_rows(local, i, n, PAIR_SHARE))
    if obstacle is not None:
        out.append(split_rows(obstacle, i, n, 1.0))
    return out


def _collision_shares(rows: PairRows | None, robots: list[int], n: int, radius: dict[int, float],
                      d_min: float) -> dict[int, Constraints]:
    """Each robot's halves (:func:`split_pair_rows`, share 1/2) of the collision rows of the pairs
    it is in within its ``radius``, in pair order: every pair's two ends sorted by robot once
    (stable, so each robot's pairs stay in order), then one slice per robot."""
    if rows is None:
        return {i: empty("collision", n) for i in robots}
    ends = np.empty(2 * rows.m, dtype=np.intp)
    ends[0::2], ends[1::2] = rows.i, rows.j
    order = np.argsort(ends, kind="stable")
    first = np.searchsorted(ends[order], np.arange(rows.n_vars // n + 1))
    pair = order // 2
    d2 = _pair_distance2(rows.h, d_min)
    out: dict[int, Constraints] = {}
    for i in robots:
        q = pair[first[i]:first[i + 1]]
        q = q[d2.take(q) <= radius[i] * radius[i]]
        out[i] = split_pair_rows(rows, q, i, PAIR_SHARE) if q.size else empty("collision", n)
    return out


@functools.lru_cache(maxsize=64)
def _share_pattern(m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The COO rows and columns of ``m`` dense rows over ``n`` inputs (shared, read-only)."""
    r, c = np.repeat(np.arange(m), n), np.tile(np.arange(n), m)
    r.flags.writeable = c.flags.writeable = False
    return r, c


#: status order for the team's status: the first one a robot has wins
_WORST = (QPStatus.FAILED, QPStatus.INFEASIBLE, QPStatus.RELAXED, QPStatus.SOLVED, QPStatus.CLOSED_FORM)


def combine(results: list[QPResult], times: np.ndarray) -> QPResult:
    """One team result from the robots' results, in robot order (see :func:`solve_per_robot`)."""
    spans: list[tuple[str, int, int]] = []
    active: dict[str, list[np.ndarray]] = {}
    duals, residual = [], []
    off = 0
    for r in results:
        m = sum(hi - lo for _, lo, hi in r.spans)
        for kind, lo, hi in r.spans:
            spans.append((kind, off + lo, off + hi))
        for kind, idx in r.active.items():
            active.setdefault(kind, []).append(off + idx)
        d = np.zeros(m)
        k = min(m, r.duals.size)
        d[:k] = r.duals[:k]
        duals.append(d)
        residual.append(np.asarray(r.residual, dtype=float)[:m] if r.residual.size >= m else np.full(m, np.nan))
        off += m
    statuses = [r.status for r in results]
    status = next(s for s in (*_WORST, *statuses) if s in statuses)
    infeasible = sum(1 for r in results if not r.found or r.status == QPStatus.RELAXED)
    msgs = [f"robot {i}: {r.message}" for i, r in enumerate(results) if r.message]
    return QPResult(
        u=np.vstack([r.u for r in results]),
        status=status,
        found=all(r.found for r in results),
        solver_status="+".join(sorted({r.solver_status for r in results})),
        iterations=sum(r.iterations for r in results),
        solve_time=float(times.sum()),  # every robot's QP, wall clock, one after the other
        n_constraints=sum(r.n_constraints for r in results),
        active={k: np.concatenate(v) for k, v in active.items()},
        slack=max(r.slack for r in results),
        duals=np.concatenate(duals) if duals else np.zeros(0),
        residual=np.concatenate(residual) if residual else np.zeros(0),
        message="; ".join(msgs),
        spans=tuple(spans),
        backend="+".join(sorted({r.backend for r in results})),
        sub_solve_s=times.copy(),
        sub_infeasible=infeasible,
    )
