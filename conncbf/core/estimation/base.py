"""What a robot team believes about its connectivity after one control step's message rounds."""

from __future__ import annotations

import math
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
    #: (N, 2) the robots' two iterates where the estimator holds an estimated eigenspace
    #: (``power``): λ̂2,i is robot i's neighbourhood Ritz value of their span
    #: (:func:`neighbourhood_quotients`); None: one vector (``vector``)
    basis: np.ndarray | None = None
    #: (N,) with ``basis``: the robots whose λ̂2,i is their pencil's (:func:`pencil_reading`)
    pencil: np.ndarray | None = None
    #: at a repeated λ2 ≈ λ3 (flag ``repeated``): (N,) each robot's second Ritz value (NaN where it
    #: reads none) and (N,) the second Ritz vector, normalised as ``vector``: the filter then keeps
    #: both eigenvalues' rows (neither branch may fall faster than the barrier allows)
    lambda3: np.ndarray | None = None
    vector3: np.ndarray | None = None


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


def neighbourhood_quotients(st: GraphState, vector: np.ndarray, pencil: np.ndarray | None = None) -> np.ndarray:
    """Robot i's neighbourhood value of ``v`` on the graph of ``st`` (the power estimator's λ̂2,i,
    :mod:`~conncbf.core.estimation.power`), (N,), over itself (weight 1) and its in-range
    neighbours (``w_ij = a_ij`` of eq. weight); 0 where it is not positive (an isolated robot:
    ``Lv = 0`` there). Robot i needs its neighbours' ``v_j`` and ``(Lv)_j``: two message rounds
    on that graph (here two compiled passes over the in-range pairs).

    * ``v`` (N,): the quotient ``Σ_{j∈N̄i} w_ij v_j (Lv)_j / Σ_{j∈N̄i} w_ij v_j²``, equal to λ for
      every robot when ``v`` is an eigenvector of eigenvalue λ;
    * ``V`` (N, 2): the smaller neighbourhood Ritz value of the span, :func:`ritz_pair` of the
      pencil ``H_i = Σ_{j∈N̄i} w_ij V_j (LV)_jᵀ``, ``G_i = Σ_{j∈N̄i} w_ij V_j V_jᵀ``. When
      ``V = E M`` spans two eigenvectors ``E`` (``LE = EΛ``, M invertible), ``H_i = Mᵀ E_i Λ M`` and
      ``G_i = Mᵀ E_i M`` with ``E_i = Σ w_ij e_j e_jᵀ``, so ``G_i⁻¹ H_i = M⁻¹ Λ M``: every robot
      reads the two eigenvalues whatever the rotation of its basis (the iterate's quotient reads
      any mix of them). Never above the quotient of ``V[:, 0]`` (the pencil of a basis that is not
      invariant may err either way; the smaller of the two keeps the one-vector reading as a cap),
      which is also the value where :func:`pencil_reading` refuses the pencil (fewer than three
      robots, ``G_i`` singular: :data:`COLLAPSED`) and at the robots not in ``pencil``."""
    V = np.ascontiguousarray(vector, dtype=float)
    p = st.pairs
    if V.ndim == 2:
        use = np.ones(st.N, dtype=np.bool_) if pencil is None else np.ascontiguousarray(pencil, dtype=np.bool_)
        return _pair_ritz(p.i, p.j, st.w, V, use, st.N)
    return _pair_quotients(p.i, p.j, st.w, V, st.N)


@dataclass(frozen=True)
class TeamRitz:
    """The Rayleigh–Ritz pair of the team's span of two iterates on one graph
    (:func:`team_ritz`): the Ritz values ``θ1 ≤ θ2`` and their vectors, unit over the team."""

    theta1: float
    theta2: float
    vector1: np.ndarray
    vector2: np.ndarray | None  # None: one vector, or the span collapsed (``vector1`` = V[:, 0])


def team_ritz(st: GraphState, basis: np.ndarray) -> TeamRitz:
    """The Rayleigh–Ritz pair of the team's span of ``basis`` (N, 2), or the Rayleigh quotient
    ``vᵀLv/vᵀv`` and ``v/‖v‖`` of one vector (N,), on the graph of ``st``: the
    generalized eigenpairs of ``(VᵀLV, VᵀV)``, their vectors ``Vc`` orthonormal. When V
    spans two eigenvectors the values are their eigenvalues; on a nearby graph θ1 errs by the
    square of V's distance from that graph's eigenspace (the Rayleigh–Ritz bound), and θ1 ≥ λ2
    for V ⟂ 1 (Courant–Fischer). θ1's gradient in x at fixed V is eq. (der_conn)'s form of its
    vector (``dθ1 = cᵀVᵀ dL Vc / cᵀVᵀVc``, the generalized Hellmann–Feynman identity): the
    centralized filter's row and its sampled-data check (docs/design.md#decentralized-connectivity)
    then move the same value. Where the Gram matrix is singular (:data:`COLLAPSED`): the first
    vector's quotient and vector."""
    V = np.asarray(basis, dtype=float)
    p = st.pairs
    if V.ndim == 1:  # one vector: its Rayleigh quotient
        d1 = V[p.i] - V[p.j]
        n2 = float(V @ V)
        if not n2 > 0.0:
            return TeamRitz(0.0, math.nan, V.copy(), None)
        return TeamRitz(float(st.w @ (d1 * d1)) / n2, math.nan, V / math.sqrt(n2), None)
    theta1, theta2, w, g11 = _team_values(st, V)
    if w is None:
        return TeamRitz(theta1, math.nan, V[:, 0] / math.sqrt(g11) if g11 > 0.0 else V[:, 0].copy(), None)
    a, b, c, t11, t12, t22 = w
    # the symmetric 2 × 2 in closed form: the rotation by φ diagonalises it
    phi = 0.5 * math.atan2(2.0 * b, a - c)
    cs, sn = math.cos(phi), math.sin(phi)
    W = V @ np.array([[-t11 * sn + t12 * cs, t11 * cs + t12 * sn], [t22 * cs, t22 * sn]])
    return TeamRitz(theta1, theta2, W[:, 0], W[:, 1])


def _team_values(
    st: GraphState, V: np.ndarray
) -> tuple[float, float, tuple[float, float, float, float, float, float] | None, float]:
    """The Ritz values ``θ1 ≤ θ2`` of the team pencil of a basis V (N, 2), its whitened form
    (:func:`_whitened`) and ``VᵀV``'s first entry; where G is singular (whitened None) θ1 is the
    first vector's quotient and θ2 NaN."""
    p = st.pairs
    pencil = _team_pencil(p.i, p.j, st.w, np.ascontiguousarray(V))
    w = _whitened(*pencil)
    h11, g11 = pencil[0], pencil[3]
    if w is None:
        return (h11 / g11 if g11 > 0.0 else 0.0), math.nan, None, g11
    a, b, c = w[0], w[1], w[2]
    r = math.hypot(0.5 * (a - c), b)
    return 0.5 * (a + c) - r, 0.5 * (a + c) + r, w, g11


def _whitened(
    h11: float, h12: float, h22: float, g11: float, g12: float, g22: float
) -> tuple[float, float, float, float, float, float] | None:
    """The team pencil ``(H, G)`` as the standard symmetric 2 × 2 ``M = TᵀHT = [[a, b], [b, c]]``
    with ``T = Rc⁻¹ = [[t11, t12], [0, t22]]`` (``G = RcᵀRc``, Cholesky): ``(a, b, c, t11, t12,
    t22)``; None where G is singular (:data:`COLLAPSED`). V = Q Rc, so QᵀLQ = M, whose orthonormal
    eigenvectors Y give Ritz vectors V T Y, orthonormal even where θ1 = θ2 (a null vector of
    H − θG is then any vector)."""
    if not (g11 > 0.0 and g22 > 0.0 and g11 * g22 - g12 * g12 > COLLAPSED * g11 * g22):
        return None
    r11 = math.sqrt(g11)
    r12 = g12 / r11
    r22 = math.sqrt(g22 - r12 * r12)
    t11, t12, t22 = 1.0 / r11, -r12 / (r11 * r22), 1.0 / r22
    a = t11 * t11 * h11
    b = t11 * (t12 * h11 + t22 * h12)
    c = t12 * t12 * h11 + 2.0 * t12 * t22 * h12 + t22 * t22 * h22
    return a, b, c, t11, t12, t22


@njit(cache=True)
def _team_pencil(i, j, w, V):  # pragma: no cover - compiled
    """``VᵀLV = Σ_pairs a_ij (V_i − V_j)(V_i − V_j)ᵀ`` and ``VᵀV`` of a basis V (N, 2), their
    upper triangles ``(h11, h12, h22, g11, g12, g22)``."""
    h11 = h12 = h22 = 0.0
    for p in range(i.size):
        d0 = V[i[p], 0] - V[j[p], 0]
        d1 = V[i[p], 1] - V[j[p], 1]
        h11 += w[p] * d0 * d0
        h12 += w[p] * d0 * d1
        h22 += w[p] * d1 * d1
    g11 = g12 = g22 = 0.0
    for r in range(V.shape[0]):
        g11 += V[r, 0] * V[r, 0]
        g12 += V[r, 0] * V[r, 1]
        g22 += V[r, 1] * V[r, 1]
    return h11, h12, h22, g11, g12, g22


def team_ritz_value(st: GraphState, basis: np.ndarray) -> float:
    """θ1 of :func:`team_ritz` (:func:`_team_values`, without the vectors): the
    sampled-data check's change of the robots' barrier over a step (docs/design.md)."""
    V = np.asarray(basis, dtype=float)
    if V.ndim == 1:
        return team_ritz(st, V).theta1
    return _team_values(st, V)[0]


#: a neighbourhood Gram matrix with ``det ≤ COLLAPSED·G11·G22`` (the two vectors' neighbourhood
#: correlation |ρ| ≥ 0.9995) spans one direction only: the quotient of the first is read instead
#: (measured on drifting graphs at N = 10: beyond it the smaller Ritz value erred by up to 45 %,
#: below it by ≤ 2.6 %)
COLLAPSED = 1e-3


@njit(cache=True)
def _null_vector(g11, g12, g22, h11, h12, h21, h22, t):  # pragma: no cover - compiled
    """The unit null vector of the 2 × 2 ``H − t G`` from its row of larger norm (a row (p, q)
    gives (q, −p)); (1, 0) where both rows vanish (every direction is one)."""
    p1, q1 = h11 - t * g11, h12 - t * g12
    p2, q2 = h21 - t * g12, h22 - t * g22
    if p1 * p1 + q1 * q1 >= p2 * p2 + q2 * q2:
        c0, c1 = q1, -p1
    else:
        c0, c1 = q2, -p2
    n = np.sqrt(c0 * c0 + c1 * c1)
    if not n > 0.0:
        return 1.0, 0.0
    return c0 / n, c1 / n


@njit(cache=True)
def ritz_pair(g11, g12, g22, h11, h12, h21, h22):  # pragma: no cover - compiled
    """The generalized eigenvalues ``θ1 ≤ θ2`` of ``H c = θ G c`` (G = [[g11, g12], [g12, g22]]
    positive definite, H = [[h11, h12], [h21, h22]]) and their unit vectors: ``(θ1, θ2, c0, c1,
    d0, d1, ok)``. The roots of ``det(H − θG) = det G·θ² − (h11 g22 + h22 g11 − g12 (h12 +
    h21))·θ + det H``, their real part when complex (the pencil of a basis that is not exactly
    invariant); ``ok`` False where G is singular (:data:`COLLAPSED`) or not positive."""
    a = g11 * g22 - g12 * g12
    if not (g11 > 0.0 and g22 > 0.0 and a > COLLAPSED * g11 * g22):
        return 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, False
    b = -(h11 * g22 + h22 * g11 - g12 * (h12 + h21))
    cc = h11 * h22 - h12 * h21
    disc = b * b - 4.0 * a * cc
    r = np.sqrt(disc) if disc > 0.0 else 0.0
    t1 = (-b - r) / (2.0 * a)
    t2 = (-b + r) / (2.0 * a)
    c0, c1 = _null_vector(g11, g12, g22, h11, h12, h21, h22, t1)
    d0, d1 = _null_vector(g11, g12, g22, h11, h12, h21, h22, t2)
    return t1, t2, c0, c1, d0, d1, True


@njit(cache=True)
def pencil_reading(g11, g12, g22, h11, h12, h21, h22, n_terms):  # pragma: no cover - compiled
    """Robot i's reading of its neighbourhood pencil (:func:`ritz_pair`; ``n_terms`` robots in
    N̄i): ``(θ1, θ2, c, d, use)`` with ``use`` where θ1 replaces the first vector's quotient
    ``h11/g11``: a pencil of at least three robots (two points determine a 2 × 2 pencil: a leaf's
    fits any basis) with θ1 in ``(0, h11/g11)`` -- never above the one-vector reading, since the
    pencil of a basis that is not invariant may err either way. θ2 is NaN without a pencil."""
    t1, t2, c0, c1, d0, d1, ok = ritz_pair(g11, g12, g22, h11, h12, h21, h22)
    if not ok:
        return t1, np.nan, c0, c1, d0, d1, False
    use = n_terms >= 3 and 0.0 < t1 < h11 / g11
    return t1, t2, c0, c1, d0, d1, use


@njit(cache=True)
def _pair_ritz(i, j, w, V, use, N):  # pragma: no cover - compiled
    """:func:`neighbourhood_quotients` of a basis ``V`` (N, 2) over the pairs ``(i, j)``: at the
    robots ``use`` their pencil's reading where :func:`pencil_reading` takes it (the rule of the
    power estimator's rounds), elsewhere the first vector's quotient."""
    LV = np.zeros((N, 2))
    for p in range(i.size):
        for k in range(2):
            t = w[p] * (V[i[p], k] - V[j[p], k])
            LV[i[p], k] += t
            LV[j[p], k] -= t
    # each robot's terms (V_a (LV)_b and V_a V_b), own weight 1, then its neighbours'
    T = np.empty((N, 7))
    for r in range(N):
        f1, f2, l1, l2 = V[r, 0], V[r, 1], LV[r, 0], LV[r, 1]
        T[r, 0], T[r, 1], T[r, 2], T[r, 3] = f1 * f1, f1 * f2, f2 * f2, f1 * l1
        T[r, 4], T[r, 5], T[r, 6] = f1 * l2, f2 * l1, f2 * l2
    A = T.copy()
    n_terms = np.ones(N, dtype=np.int64)
    for p in range(i.size):
        n_terms[i[p]] += 1
        n_terms[j[p]] += 1
        for k in range(7):
            A[i[p], k] += w[p] * T[j[p], k]
            A[j[p], k] += w[p] * T[i[p], k]
    out = np.zeros(N)
    for r in range(N):
        q = A[r, 3] / A[r, 0] if A[r, 0] > 0.0 else 0.0  # the first vector's quotient
        if use[r]:
            t1, _, _, _, _, _, pen = pencil_reading(A[r, 0], A[r, 1], A[r, 2], A[r, 3], A[r, 4], A[r, 5], A[r, 6],
                                                    n_terms[r])
            if pen:
                q = t1
        if q > 0.0:
            out[r] = q
    return out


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
    p = st.pairs
    return _adjacency(p.i, p.j, st.w, st.N)


@njit(cache=True)
def _adjacency(i, j, w, N):  # pragma: no cover - compiled
    """:func:`adjacency` from the in-range pairs ``(i, j)`` and their weights ``w``."""
    W = np.zeros((N, N))
    for p in range(i.size):
        W[i[p], j[p]] = w[p]
        W[j[p], i[p]] = w[p]
    return W


def topology_flags(before: np.ndarray | None, after: np.ndarray) -> str:
    """The failure modes a change of neighbour sets shows each robot, from the weighted
    adjacencies (N, N) of two consecutive updates (a link where ``a_ij > 0``; boolean link masks
    also do): ``joined`` -- some robot gained a neighbour (its estimate has not mixed with the
    newcomer's), ``lost-edge`` -- some robot lost one; "+"-joined, "" when nothing changed."""
    if before is None or before.shape != after.shape:
        return ""
    joined, lost = _link_changes(np.ascontiguousarray(before, dtype=float), np.ascontiguousarray(after, dtype=float))
    return "+".join(f for f, on in (("joined", joined), ("lost-edge", lost)) if on)


@njit(cache=True)
def _link_changes(before, after):  # pragma: no cover - compiled
    """(some link of ``after`` not in ``before``, some link of ``before`` not in ``after``)."""
    joined = lost = False
    for i in range(after.shape[0]):
        for j in range(after.shape[1]):
            a, b = after[i, j] > 0.0, before[i, j] > 0.0
            joined = joined or (a and not b)
            lost = lost or (b and not a)
    return joined, lost


@njit(cache=True)
def estimate_spread(lam, lam2):  # pragma: no cover - compiled
    """The recorded spread of the robots' estimates ``lam`` (N,) against the true ``lam2``:
    ``(min_i λ̂2,i, max_i λ̂2,i, max_i |λ̂2,i − λ2|)`` over the robots with an estimate (finite;
    NaN, NaN without one), the error inf when some robot has none."""
    lo, hi, err = np.inf, -np.inf, 0.0
    n = 0
    for v in lam:
        if np.isfinite(v):
            n += 1
            lo = min(lo, v)
            hi = max(hi, v)
            err = max(err, abs(v - lam2))
    if n < lam.size:
        err = np.inf
    if n == 0:
        return np.nan, np.nan, np.inf
    return lo, hi, err


def join_flags(*flags: str) -> str:
    """Flags "+"-joined, empty ones left out."""
    return "+".join(f for f in flags if f)


def exact_estimate(st: GraphState) -> Estimate:
    """The centralized estimate: every robot holds the dense eigen-solve's λ2 and v2 (zero error)."""
    s = st.spectrum()
    N = st.N
    return Estimate(np.full(N, s.lambda2), s.v2, np.zeros(N), "repeated" if s.degenerate else "", exact=True)
