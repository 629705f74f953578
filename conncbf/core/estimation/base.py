"""What a robot team believes about its connectivity after one control step's message rounds."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numba import njit

from conncbf.core.graph import GraphState


@dataclass(frozen=True)
class Estimate:
    """Each robot's view of λ2 and of the Fiedler vector after one control step.

    ``vector[i]`` is robot i's own component ``v̂_i``; a robot forms its gradient component
    ``∂λ2/∂x_i = Σ_j ∂a_ij/∂x_i (v̂_i − v̂_j)²`` (eq. der_conn) from its own and its neighbours'
    components, so the vector is read only through pairs of neighbours. The vector is normalised
    over the team (``Σ v̂_i² = 1`` when the estimator has converged; its sign is arbitrary)."""

    #: (N,) λ̂2,i: robot i's estimate of λ2
    lambda2: np.ndarray
    #: (N,) v̂_i: robot i's component of the Fiedler-vector estimate
    vector: np.ndarray
    #: (N,) a bound on |λ̂2,i − λ2| where the estimator provides one (None: no bound)
    error_bound: np.ndarray | None = None
    #: failure modes met this step, "+"-joined (e.g. "repeated" for λ2 = λ3, "joined", "lost-edge")
    flags: str = ""
    #: the dense eigen-solve's own λ2 and v2 (:func:`exact_estimate`): every robot then also holds
    #: what the centralized filter holds, e.g. the eigenspace at a crossing
    exact: bool = False


class Estimator(Protocol):
    """A decentralized estimator: robots exchange messages with their current neighbours only."""

    name: str

    def reset(self, W: np.ndarray, rng: np.random.Generator) -> None:
        """Start an episode on the weighted adjacency ``W`` (N, N) of the initial graph."""
        ...

    def update(self, W: np.ndarray) -> Estimate:
        """Run this control step's message rounds on the current graph ``W`` (its ``a_ij``; a
        message passes between i and j only where ``W[i, j] > 0``) and return the estimate."""
        ...


def estimated_gradient(st: GraphState, vector: np.ndarray) -> np.ndarray:
    """``∂λ2/∂x`` of eq. (der_conn) with the estimated vector: robot i's component
    ``Σ_j ∂a_ij/∂x_i (v̂_i − v̂_j)²`` over its in-range neighbours (the slopes are the state's own
    geometry, only ``v̂`` is estimated), shape (N, n). With the exact unit eigenvector it is the
    gradient of λ2 (:meth:`~conncbf.core.graph.GraphState.gradients`)."""
    return st.gradient_of(vector).reshape(st.N, st.n)


def neighbourhood_quotients(st: GraphState, vector: np.ndarray) -> np.ndarray:
    """Robot i's neighbourhood quotient of ``v`` on the graph of ``st`` (the power estimator's
    λ̂2,i, :mod:`~conncbf.core.estimation.power`): ``Σ_{j∈N̄i} w_ij v_j (Lv)_j / Σ_{j∈N̄i} w_ij v_j²``
    over itself (weight 1) and its in-range neighbours (``w_ij = a_ij`` of eq. weight), (N,). Equal
    to λ for every robot when ``v`` is an eigenvector of eigenvalue λ; 0 where it is not positive
    (an isolated robot: ``Lv = 0`` there). Robot i needs its neighbours' ``v_j`` and ``(Lv)_j``:
    two message rounds on that graph (here two compiled passes over the in-range pairs)."""
    p = st.pairs
    return _pair_quotients(p.i, p.j, st.w, np.ascontiguousarray(vector, dtype=float), st.N)


@njit(cache=True)
def _pair_quotients(i, j, w, v, N):  # pragma: no cover - compiled
    """:func:`neighbourhood_quotients` over the pairs ``(i, j)`` of weights ``w``."""
    Lv = np.zeros(N)
    for p in range(i.size):
        t = w[p] * (v[i[p]] - v[j[p]])
        Lv[i[p]] += t
        Lv[j[p]] -= t
    num = v * Lv  # own terms (weight 1)
    den = v * v
    a = num.copy()
    q = den.copy()
    for p in range(i.size):
        num[i[p]] += w[p] * a[j[p]]
        num[j[p]] += w[p] * a[i[p]]
        den[i[p]] += w[p] * q[j[p]]
        den[j[p]] += w[p] * q[i[p]]
    out = np.zeros(N)
    for k in range(N):
        if den[k] > 0.0 and num[k] > 0.0:
            out[k] = num[k] / den[k]
    return out


def adjacency(st: GraphState) -> np.ndarray:
    """The weighted adjacency ``W`` (N, N) of eq. (weight) of a state's graph: ``W[i, j] = a_ij``
    on the in-range pairs, 0 elsewhere (what an :class:`Estimator` is updated with)."""
    p, N = st.pairs, st.N
    W = np.zeros(N * N)
    W.put(p.i * N + p.j, st.w)
    W.put(p.j * N + p.i, st.w)
    return W.reshape(N, N)


def topology_flags(before: np.ndarray | None, after: np.ndarray) -> str:
    """The failure modes a change of neighbour sets (boolean (N, N) link masks) shows each robot:
    ``joined`` -- some robot gained a neighbour (its estimate has not mixed with the newcomer's),
    ``lost-edge`` -- some robot lost one; "+"-joined, "" when nothing changed."""
    if before is None or before.shape != after.shape:
        return ""
    if np.array_equal(before, after):  # the common case: the same neighbours
        return ""
    out = []
    if (after & ~before).any():
        out.append("joined")
    if (before & ~after).any():
        out.append("lost-edge")
    return "+".join(out)


def join_flags(*flags: str) -> str:
    """Flags "+"-joined, empty ones left out."""
    return "+".join(f for f in flags if f)


def exact_estimate(st: GraphState) -> Estimate:
    """The centralized estimate: every robot holds the dense eigen-solve's λ2 and v2 (zero error)."""
    s = st.spectrum()
    N = st.N
    return Estimate(np.full(N, s.lambda2), s.v2, np.zeros(N), "repeated" if s.degenerate else "", exact=True)
