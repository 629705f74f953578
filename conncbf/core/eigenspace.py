"""The eigenspace (crossing) condition of the connectivity CBF as a linear matrix inequality.

The paper's row, eq. (full_constraint) ``β u + α(λ2 − ε) ≥ 0`` with ``β`` from eq. (der_conn),
assumes a simple λ2 (the assumption below eq. weight). Where λ2 is repeated (or nearly so) λ2 is
not differentiable; its one-sided directional derivative along ``u`` is ``λ_min(Vᵀ L̇(u) V)`` with
``V`` an orthonormal basis of the eigenspace (Ong, Capelli, Sabattini, Cortés, arXiv 2112.05935).
The CBF condition eq. (derivative) then reads, basis-free,

    M(u) = Vᵀ L̇(u) V + diag(α(λ_j − ε)) ⪰ 0,                                         (LMI)

with ``V = [v2 … vm]`` the eigenvectors whose eigenvalues lie within a band of λ2 and
``Λ_V = diag(λ2 … λm)``. ``L = Σ_(a,b) a_ab (e_a − e_b)(e_a − e_b)ᵀ`` (Sec. III-A), so every entry
is affine in the stacked input ``u`` (robot-major, ``u[i*n + c]``):

    M_jk(u) = Σ_{i,c} C_jk[i,c] u_{i,c} + α(λ_j − ε) δ_jk,
    C_jk[i,c] = Σ_(a,b) ∂a_ab/∂x_{i,c} (v_j,a − v_j,b)(v_k,a − v_k,b),

where ``∂a_ab/∂x_a = −(4/σ)(R² − d²) exp((R² − d²)²/σ)(x_a − x_b) = −∂a_ab/∂x_b`` (eq. der_conn,
derivative of eq. weight). The diagonal ``C_jj`` is eq. (der_conn) for ``v_j``; with ``m = 1``
(LMI) is exactly eq. (full_constraint). It is the compression onto the eigenspace of the
matrix-CBF ``L − εI + 11ᵀ/N ⪰ 0`` (arXiv 2508.11795).

Functions here are pure NumPy; the filter (:mod:`conncbf.core.control.safety_filter`) poses the
cone in its QP.

* :func:`eigenspace_basis` -- ``Λ_V`` and ``V`` within a band of λ2 (:func:`eigenspace_of` from a
  state's :class:`~conncbf.core.graph.GraphState`).
* :func:`eigenspace_coefficients` -- ``C`` of shape (m, m, N·n), one sparse edge sum.
* :func:`eigenspace_matrix` -- ``M(u)``.
* :func:`psd_triangle_rows` -- ``A u + s = b`` with ``s ∈ PSDTriangleConeT(m)`` (Clarabel).
* :func:`soc_rows` -- the exact m = 2 alternative: a 2×2 matrix is PSD iff
  ``(M11 + M22, M11 − M22, 2 M12)`` lies in the second-order cone.
* :func:`one_sided_derivative` -- ``(λ2(x + τu) − λ2(x))/τ``, the check of docs/design.md#eigenvalue-crossings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from conncbf.core.cbf import class_k
from conncbf.core.graph import (
    GraphState,
    Pairs,
    check_positions,
    default_sigma,
    edge_sum,
    fiedler,
    pairs_within,
    weight_slope,
)
from conncbf.errors import ParameterError, check_positive

SQRT2 = math.sqrt(2.0)


def _sig(R: float, sigma: float | None) -> float:
    check_positive("robots.R", R)
    return default_sigma(R) if sigma is None else check_positive("sigma", sigma)


@dataclass(frozen=True)
class Eigenspace:
    """Eigenvalues ``λ2 ≤ … ≤ λm`` within the band of λ2 and their orthonormal eigenvectors (N, m−1).

    ``next_gap`` is the distance from λ2 to the first eigenvalue left out (inf if none)."""

    lambdas: np.ndarray
    V: np.ndarray
    next_gap: float


def eigenspace_basis(
    x: np.ndarray, R: float, sigma: float | None = None, band: float = 0.0, k_max: int = 4
) -> Eigenspace:
    """Nontrivial Laplacian eigenpairs with ``λ_k − λ2 ≤ band`` (at most ``k_max``).

    The Laplacian is that of eq. (weight) over in-range pairs (Sec. III-A), its eigenpairs those
    of :class:`~conncbf.core.graph.GraphState` (dense ``eigh`` up to
    :data:`conncbf.core.graph.DENSE_MAX_N` robots; above, shift-invert ``eigsh`` and a
    Rayleigh–Ritz step: orthonormal ``V`` even inside a repeated eigenspace)."""
    x = check_positions(x)
    if k_max < 1:
        raise ParameterError("k_max", k_max, "must be >= 1")
    return eigenspace_of(GraphState(x, R, _sig(R, sigma), k_max + 1), band, k_max)


def eigenspace_of(st: GraphState, band: float = 0.0, k_max: int = 4) -> Eigenspace:
    """The :class:`Eigenspace` of a state's graph within ``band`` of λ2 (at most ``k_max``
    eigenvalues; λ2 not clipped at 0 for the band)."""
    if k_max < 1:
        raise ParameterError("k_max", k_max, "must be >= 1")
    ks = st.band(band, k_max)
    left = [k for k in range(1, len(st.vals)) if k not in ks]
    gap = float(st.vals[left[0]] - st.vals[1]) if left else math.inf
    return Eigenspace(np.maximum(st.vals[ks], 0.0), np.ascontiguousarray(st.vecs[:, ks]), gap)


def eigenspace_coefficients(
    x: np.ndarray, R: float, sigma: float | None, V: np.ndarray, pairs: Pairs | None = None
) -> np.ndarray:
    """``C[j, k, i*n + c] = v_jᵀ (∂L/∂x_{i,c}) v_k`` (the LMI's linear part), shape (m, m, N·n).

    One pass over the in-range pairs ``(a, b)`` (:func:`~conncbf.core.graph.edge_sum`): pair p
    adds ``c_p (x_a − x_b) (v_j,a − v_j,b)(v_k,a − v_k,b)`` to robot a and subtracts it from robot
    b, with ``c_p = −(4/σ)(R² − d²) exp((R² − d²)²/σ)`` (eq. der_conn). Symmetric in (j, k). Holds
    for any fixed ``V`` (N, m) or a single vector (N,), which gives shape (1, 1, N·n). ``pairs``
    (from :func:`conncbf.core.graph.pairs_within` at the same x and R) saves recomputing them.
    """
    x = check_positions(x)
    sig = _sig(R, sigma)
    Vm = np.asarray(V, dtype=float)
    if Vm.ndim == 1:
        Vm = Vm[:, None]
    N = x.shape[0]
    if Vm.ndim != 2 or Vm.shape[0] != N:
        raise ParameterError("V", f"array of shape {Vm.shape}", f"must have shape ({N}, m)")
    p = pairs_within(x, R, sort=False) if pairs is None else pairs
    diff = x[p.i] - x[p.j]
    return edge_sum(p.i, p.j, weight_slope(R * R - p.d2, sig), Vm[p.i] - Vm[p.j], diff, N)


def _offset(lambdas: np.ndarray, eps: float, alpha: str, gain: float) -> np.ndarray:
    check_positive("filter.eps", eps)
    lam = np.atleast_1d(np.asarray(lambdas, dtype=float))
    return np.asarray(class_k(lam - eps, alpha, gain), dtype=float)


def eigenspace_matrix(
    C: np.ndarray, lambdas: np.ndarray, eps: float, u: np.ndarray, alpha: str = "linear", gain: float = 1.0
) -> np.ndarray:
    """``M(u) = Σ C u + diag(α(λ_j − ε))`` (LMI), shape (m, m)."""
    M = np.tensordot(np.asarray(C), np.ravel(u), axes=([2], [0]))
    M = 0.5 * (M + M.T)
    return M + np.diag(_offset(lambdas, eps, alpha, gain))


def svec_index(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Row/column ``(r, c)``, ``r ≤ c``, of each entry of Clarabel's ``PSDTriangleConeT(m)`` vector:
    upper triangle column by column, ``(0,0), (0,1), (1,1), (0,2), (1,2), (2,2), …``."""
    r = np.concatenate([np.arange(c + 1) for c in range(m)])
    c = np.concatenate([np.full(c + 1, c) for c in range(m)])
    return r, c


def svec(S: np.ndarray) -> np.ndarray:
    """Clarabel's scaled triangle of a symmetric matrix: off-diagonal entries times √2."""
    r, c = svec_index(S.shape[0])
    return np.where(r == c, 1.0, SQRT2) * S[r, c]


def psd_triangle_rows(
    C: np.ndarray, lambdas: np.ndarray, eps: float, alpha: str = "linear", gain: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """(LMI) as ``A u + s = b``, ``s ∈ PSDTriangleConeT(m)``: ``s = svec(M(u))``, so
    ``A = −svec(C)`` (m(m+1)/2, N·n) and ``b = svec(diag(α(λ − ε)))``."""
    m = C.shape[0]
    r, c = svec_index(m)
    scale = np.where(r == c, 1.0, SQRT2)
    A = -(scale[:, None] * C[r, c, :])
    d = _offset(lambdas, eps, alpha, gain)
    b = np.where(r == c, d[r], 0.0)
    return A, b


def soc_rows(
    C: np.ndarray, lambdas: np.ndarray, eps: float, alpha: str = "linear", gain: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """m = 2: ``M ⪰ 0 ⇔ ‖(M11 − M22, 2 M12)‖ ≤ M11 + M22`` (the eigenvalues of a symmetric 2×2
    matrix are ``(tr ± ‖(M11 − M22, 2 M12)‖)/2``). As ``A u + s = b``, ``s ∈ SecondOrderConeT(3)``."""
    if C.shape[0] != 2:
        raise ParameterError("m", C.shape[0], "the second-order-cone form needs m = 2")
    d = _offset(lambdas, eps, alpha, gain)
    A = -np.stack([C[0, 0] + C[1, 1], C[0, 0] - C[1, 1], 2.0 * C[0, 1]])
    b = np.array([d[0] + d[1], d[0] - d[1], 0.0])
    return A, b


def one_sided_derivative(
    x: np.ndarray, u: np.ndarray, R: float, sigma: float | None = None, tau: float = 1e-7
) -> float:
    """``(λ2(x + τu) − λ2(x))/τ``: the one-sided derivative of λ2 along u (the crossings' check), which
    at a repeated λ2 equals ``λ_min(Vᵀ L̇(u) V)`` up to O(τ). λ2 from :func:`conncbf.core.graph.fiedler`."""
    x = check_positions(x)
    check_positive("tau", tau)
    du = np.asarray(u, dtype=float).reshape(x.shape)
    l0 = fiedler(x, R, sigma).lambda2
    l1 = fiedler(x + tau * du, R, sigma).lambda2
    return (l1 - l0) / tau
