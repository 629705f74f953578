"""Control Barrier Functions of the paper as linear constraint rows ``G u ≥ b``.

With single-integrator dynamics (eq. sinint) ``ḣ = ∂h/∂x · u``, so the CBF condition
(eq. derivative) ``ḣ ≥ −α(h)`` is one linear row in the stacked input ``u ∈ R^{N·n}``
(robot-major: ``u[i*n + k]`` is component k of robot i).

* global connectivity, eq. (cbf):      ``h = λ2 − ε``,          row ``β``  (eq. beta / der_conn)
* local connectivity, Sec. VI-C:       ``h_ij = R² − d_ij²``,   row ``−2(x_i − x_j)ᵀ(u_i − u_j)``
* collision, eq. (cbf_collision):      ``h_ij = d_ij² − d_min²``, row ``2(x_i − x_j)ᵀ(u_i − u_j)``

Class-K functions (footnote of eq. derivative): linear ``k·h`` and cubic ``k·h³``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit

from conncbf.core.graph import pair_differences
from conncbf.errors import ParameterError, check_positive

CLASS_K = ("linear", "cubic")
_INF = float("inf")


def class_k(h: np.ndarray | float, kind: str = "linear", gain: float = 1.0) -> np.ndarray:
    """Extended class-K function ``α(h)``: ``k·h`` (linear) or ``k·h³`` (cubic)."""
    if not (type(gain) is float and 0.0 < gain < _INF):  # a finite positive float needs no check
        check_positive("filter.gain", gain)
    h = np.asarray(h, dtype=float)
    if kind == "linear":
        return gain * h
    if kind == "cubic":
        return gain * h**3
    raise ParameterError("filter.alpha", kind, "must be one of linear|cubic")


@dataclass(frozen=True)
class Constraints:
    """A block of rows ``G u ≥ b`` in COO form, with the barrier values ``h`` they protect.

    ``pairs`` holds the robot pair ``(i, j)`` of each row for pairwise CBFs (``None`` for the
    single global row).
    """

    kind: str
    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    b: np.ndarray
    h: np.ndarray
    n_vars: int
    pairs: np.ndarray | None = None

    @property
    def m(self) -> int:
        return int(self.b.shape[0])

    def matrix(self) -> sp.csr_matrix:
        return sp.csr_matrix((self.vals, (self.rows, self.cols)), shape=(self.m, self.n_vars))

    def dense(self) -> np.ndarray:
        """``G`` as a dense (m, n_vars) array (repeated entries summed, as in :meth:`matrix`)."""
        flat = self.rows * self.n_vars + self.cols
        return np.bincount(flat, weights=self.vals, minlength=self.m * self.n_vars).reshape(self.m, self.n_vars)

    def residual(self, u: np.ndarray) -> np.ndarray:
        """``G u − b`` (≥ 0 where satisfied) for a stacked or (N, n) input."""
        u = np.ravel(u)
        return np.bincount(self.rows, weights=self.vals * u[self.cols], minlength=self.m) - self.b

    def violated(self, u: np.ndarray, rtol: float, skip: np.ndarray | None = None) -> np.ndarray:
        """The rows (ascending) with ``(G u − b)_r < −rtol·(1 + |b_r|)``, those in ``skip`` left
        out: :meth:`residual` and the threshold in one compiled pass (:func:`_violated_rows_k`,
        the same sums in the same order)."""
        skip = _NO_ROWS if skip is None else np.asarray(skip, dtype=np.intp)
        u = np.ascontiguousarray(np.ravel(u), dtype=np.float64)
        return _violated_rows_k(self.rows, self.cols, self.vals, self.b, u, skip, float(rtol))

    def select(self, idx: np.ndarray) -> Constraints:
        """The rows ``idx`` (ascending) as a new block (:func:`_select_k`: each entry of a kept
        row, in its order, renumbered by the row's position in ``idx``)."""
        idx = np.asarray(idx, dtype=np.intp)
        keep, new_row = _select_k(self.rows, self.m, idx)
        pairs = self.pairs[idx] if self.pairs is not None else None
        return Constraints(
            self.kind, new_row, self.cols[keep], self.vals[keep], self.b[idx], self.h[idx], self.n_vars, pairs
        )


_NO_ROWS = np.zeros(0, dtype=np.intp)


def below(residual: np.ndarray, b: np.ndarray, rtol: float) -> np.ndarray:
    """The one rule of a violated row, as a mask: ``residual < −rtol·(1 + |b|)`` (residual
    ``G u − b``). :func:`_violated_rows_k` applies the same comparison inside its compiled pass."""
    return residual < -rtol * (1.0 + np.abs(b))


@njit(cache=True)
def _violated_rows_k(rows, cols, vals, b, u, skip, rtol):  # pragma: no cover - compiled
    """:meth:`Constraints.violated`: ``acc[rows[e]] += vals[e]·u[cols[e]]`` over the entries in
    order (as ``np.bincount`` sums them), then the rows with ``acc − b < −rtol(1 + |b|)`` (the rule
    of :func:`below`) not in ``skip``."""
    m = b.shape[0]
    acc = np.zeros(m)
    for e in range(rows.shape[0]):
        acc[rows[e]] += vals[e] * u[cols[e]]
    skipped = np.zeros(m, dtype=np.bool_)
    for r in skip:
        skipped[r] = True
    out = np.empty(m, dtype=np.intp)
    k = 0
    for r in range(m):
        if acc[r] - b[r] < -rtol * (1.0 + abs(b[r])) and not skipped[r]:
            out[k] = r
            k += 1
    return out[:k]


@njit(cache=True)
def _select_k(rows, m, idx):  # pragma: no cover - compiled
    """:meth:`Constraints.select`'s entries: those whose row is in ``idx`` (ascending), in order,
    and their row's position in ``idx``."""
    pos = np.full(m, -1, dtype=np.intp)
    for q in range(idx.shape[0]):
        pos[idx[q]] = q
    keep = np.empty(rows.shape[0], dtype=np.intp)
    new_row = np.empty(rows.shape[0], dtype=np.intp)
    k = 0
    for e in range(rows.shape[0]):
        q = pos[rows[e]]
        if q >= 0:
            keep[k] = e
            new_row[k] = q
            k += 1
    return keep[:k], new_row[:k]


def compile_kernels() -> None:
    """Compile (or load from Numba's cache) :meth:`Constraints.violated`,
    :meth:`Constraints.select` and the one-vector gradient of eq. (der_conn) once per process,
    before a filter's first step (a filter calls it when it is built)."""
    global _COMPILED
    if _COMPILED:
        return
    z = np.zeros(1, dtype=np.intp)
    c = Constraints("warm", z, z, np.ones(1), np.ones(1), np.ones(1), 1)
    c.select(c.violated(np.zeros(1), 1e-9, _NO_ROWS))
    # the connectivity row's gradient (eq. der_conn), on a state's read-only pair arrays
    from conncbf.core.graph import GraphState, default_sigma

    GraphState(np.array([[0.0, 0.0], [1.0, 0.0]]), 2.0, default_sigma(2.0)).gradient_of(np.array([1.0, -1.0]))
    _COMPILED = True


_COMPILED = False


@dataclass(frozen=True)
class PairRows:
    """Pairwise rows ``cᵢⱼᵀ(u_i − u_j) ≥ b_ij`` kept implicit: one coefficient vector per pair.

    Same rows as :class:`Constraints` of the same kind (``c = ±2(x_i − x_j)``), without the
    COO triplets: residuals cost one pass over the pairs, and only the rows a solver works on
    are ever materialised (:meth:`select`). Used for the tens of thousands of candidate collision
    pairs of large teams. ``coef`` is component-major (n, m).
    """

    kind: str
    i: np.ndarray
    j: np.ndarray
    coef: np.ndarray
    b: np.ndarray
    h: np.ndarray
    n_vars: int

    @property
    def m(self) -> int:
        return int(self.b.shape[0])

    @property
    def pairs(self) -> np.ndarray:
        return np.stack([self.i, self.j], axis=1)

    def residual(self, u: np.ndarray) -> np.ndarray:
        n = self.coef.shape[0]
        du = pair_differences(np.reshape(u, (-1, n)), self.i, self.j)
        return np.einsum("kp,kp->p", self.coef, du) - self.b

    def residual_of(self, u: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """``(G u − b)[idx]``: :meth:`residual` of the rows ``idx`` only (the same operations)."""
        n = self.coef.shape[0]
        du = pair_differences(np.reshape(u, (-1, n)), self.i.take(idx), self.j.take(idx))
        return np.einsum("kp,kp->p", self.coef.take(idx, axis=1), du) - self.b.take(idx)

    def select(self, idx: np.ndarray) -> Constraints:
        idx = np.asarray(idx, dtype=np.intp)
        i, j, coef = self.i[idx], self.j[idx], self.coef[:, idx].T
        m, n = coef.shape
        k = np.arange(n)
        rows = np.repeat(np.arange(m), 2 * n)
        cols = np.concatenate([i[:, None] * n + k, j[:, None] * n + k], axis=1).ravel()
        vals = np.concatenate([coef, -coef], axis=1).ravel()
        return Constraints(
            self.kind, rows, cols, vals, self.b[idx], self.h[idx], self.n_vars, np.stack([i, j], axis=1)
        )

    def explicit(self) -> Constraints:
        return self.select(np.arange(self.m))


def _implicit_pairs(
    kind: str, x: np.ndarray, pairs: np.ndarray, const: float, sign: float, alpha: str, gain: float
) -> PairRows:
    """``h = sign·(d² − const)`` per pair, row ``sign·2(x_i − x_j)ᵀ(u_i − u_j) ≥ −α(h)``."""
    N, n = x.shape
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    i, j = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])
    d = pair_differences(x, i, j)
    h = sign * (np.einsum("kp,kp->p", d, d) - const)
    return PairRows(kind, i, j, sign * 2.0 * d, -class_k(h, alpha, gain), h, N * n)


def collision_pair_rows(
    x: np.ndarray, pairs: np.ndarray, d_min: float, alpha: str = "linear", gain: float = 1.0
) -> PairRows:
    """eq. (cbf_collision) for each pair, as :class:`PairRows` (same rows as
    :func:`collision_constraints`)."""
    return _implicit_pairs("collision", x, pairs, d_min**2, 1.0, alpha, gain)


def local_pair_rows(
    x: np.ndarray, pairs: np.ndarray, R: float, alpha: str = "linear", gain: float = 1.0
) -> PairRows:
    """``h_local = R² − d_ij²`` for each initial edge, as :class:`PairRows` (same rows as
    :func:`local_constraints`)."""
    return _implicit_pairs("local", x, pairs, R**2, -1.0, alpha, gain)


def empty(kind: str, n_vars: int) -> Constraints:
    z = np.zeros(0)
    zi = np.zeros(0, dtype=np.intp)
    return Constraints(kind, zi, zi, z, z, z, n_vars, np.zeros((0, 2), dtype=np.intp))


def spectral_constraints(
    lambdas: np.ndarray, grads: np.ndarray, eps: float, alpha: str = "linear", gain: float = 1.0
) -> Constraints:
    """One row ``∂λ_k/∂x · u ≥ −α(λ_k − ε)`` per almost-minimal eigenvalue (see
    :func:`conncbf.core.graph.low_spectrum_gradients`); with the single λ2 this is eq. (full_constraint)."""
    check_positive("filter.eps", eps)
    m = len(lambdas)
    G = np.asarray(grads).reshape(m, -1)
    h = np.asarray(lambdas, dtype=float) - eps
    r, c = np.nonzero(G)
    return Constraints("connectivity", r, c, G[r, c], -class_k(h, alpha, gain), h, G.shape[1])


def _pair_rows(
    kind: str,
    x: np.ndarray,
    pairs: np.ndarray,
    h: np.ndarray,
    sign: float,
    alpha: str,
    gain: float,
    d: np.ndarray | None = None,
) -> Constraints:
    """``d`` (optional): ``x[i] − x[j]`` of the pairs, already computed by the caller."""
    N, n = x.shape
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    m = pairs.shape[0]
    if m == 0:
        return empty(kind, N * n)
    i, j = pairs[:, 0], pairs[:, 1]
    diff = sign * 2.0 * (x[i] - x[j] if d is None else d)  # (m, n): coefficient on u_i; −diff on u_j
    k = np.arange(n)
    rows = np.repeat(np.arange(m), 2 * n)
    cols = np.concatenate([i[:, None] * n + k, j[:, None] * n + k], axis=1).ravel()
    vals = np.concatenate([diff, -diff], axis=1).ravel()
    return Constraints(kind, rows, cols, vals, -class_k(h, alpha, gain), h, N * n, pairs)


def collision_constraints(
    x: np.ndarray, pairs: np.ndarray, d_min: float, alpha: str = "linear", gain: float = 1.0
) -> Constraints:
    """eq. (cbf_collision) for each pair: ``2(x_i − x_j)ᵀ(u_i − u_j) ≥ −α(d_ij² − d_min²)``."""
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    d = x[pairs[:, 0]] - x[pairs[:, 1]]
    h = np.einsum("pk,pk->p", d, d) - d_min**2
    return _pair_rows("collision", x, pairs, h, +1.0, alpha, gain, d)


def local_constraints(
    x: np.ndarray, pairs: np.ndarray, R: float, alpha: str = "linear", gain: float = 1.0
) -> Constraints:
    """``h_local = R² − d_ij²`` (Sec. VI-C) for each initial edge: ``−2(x_i − x_j)ᵀ(u_i − u_j) ≥ −α(h)``."""
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    d = x[pairs[:, 0]] - x[pairs[:, 1]]
    h = R**2 - np.einsum("pk,pk->p", d, d)
    return _pair_rows("local", x, pairs, h, -1.0, alpha, gain, d)


def all_pairs(N: int) -> np.ndarray:
    i, j = np.triu_indices(N, k=1)
    return np.stack([i, j], axis=1)
