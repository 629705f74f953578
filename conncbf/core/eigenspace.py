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

Functions here are pure (numpy, scipy, clarabel): a later integration step plugs them into the
filter's QP.

* :func:`eigenspace_basis` -- ``Λ_V`` and ``V`` within a band of λ2 (:func:`eigenspace_from_eigs`
  from eigenpairs already computed).
* :func:`eigenspace_coefficients` -- ``C`` of shape (m, m, N·n), one sparse edge sum.
* :func:`eigenspace_matrix` -- ``M(u)``.
* :func:`psd_triangle_rows` -- ``A u + s = b`` with ``s ∈ PSDTriangleConeT(m)`` (Clarabel).
* :func:`soc_rows` -- the exact m = 2 alternative: a 2×2 matrix is PSD iff
  ``(M11 + M22, M11 − M22, 2 M12)`` lies in the second-order cone.
* :func:`solve_eigenspace_qp` -- ``min ½‖u − u_des‖²`` s.t. (LMI) and optional rows ``G u ≥ b``.
* :func:`one_sided_derivative` -- ``(λ2(x + τu) − λ2(x))/τ``, the check of issue 9.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from conncbf.core.cbf import class_k
from conncbf.core.graph import (
    DENSE_MAX_N,
    SHIFT,
    Pairs,
    _shifted_inverse,
    check_positions,
    default_sigma,
    eigh_subset,
    fiedler,
    pair_weights,
    pairs_within,
)
from conncbf.core.qp.clarabel_backend import settings as clarabel_settings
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

    The Laplacian is that of eq. (weight) over in-range pairs (Sec. III-A). Dense ``eigh`` up to
    :data:`conncbf.core.graph.DENSE_MAX_N` robots; above, a sparse Laplacian with shift-invert
    ``eigsh`` followed by a Rayleigh–Ritz step (orthonormal ``V`` even inside a repeated
    eigenspace)."""
    x = check_positions(x)
    sig = _sig(R, sigma)
    if k_max < 1:
        raise ParameterError("k_max", k_max, "must be >= 1")
    N = x.shape[0]
    p = pairs_within(x, R, sort=False)
    w = pair_weights(p.d2, R, sig)
    hi = min(k_max + 1, N - 1)
    if N <= DENSE_MAX_N or hi + 3 > N:
        L = np.zeros((N, N))
        L[p.i, p.j] = -w
        L[p.j, p.i] = -w
        L[np.arange(N), np.arange(N)] = -L.sum(axis=1)
        vals, vecs = eigh_subset(L, hi)
    else:
        deg = np.bincount(p.i, weights=w, minlength=N) + np.bincount(p.j, weights=w, minlength=N)
        Ls = sp.csc_matrix(
            (np.concatenate([-w, -w, deg]), (np.concatenate([p.i, p.j, np.arange(N)]), np.concatenate([p.j, p.i, np.arange(N)]))),
            shape=(N, N),
        )
        v0 = np.linspace(1.0, 2.0, N)  # fixed start: deterministic
        OPinv = _shifted_inverse(p, w, x)  # banded Cholesky of L + 1e-3·I (None: ARPACK's SuperLU)
        _, Y = spla.eigsh(Ls, k=hi + 1, sigma=-SHIFT, which="LM", v0=v0, tol=1e-12, OPinv=OPinv)
        Q, _ = np.linalg.qr(Y)
        vals, Z = np.linalg.eigh(Q.T @ (Ls @ Q))  # Rayleigh–Ritz
        vecs = Q @ Z
    return eigenspace_from_eigs(vals, vecs, band, k_max)


def eigenspace_from_eigs(vals: np.ndarray, vecs: np.ndarray, band: float = 0.0, k_max: int = 4) -> Eigenspace:
    """The :class:`Eigenspace` within ``band`` of λ2 (at most ``k_max`` eigenvalues) from the
    Laplacian's lowest eigenpairs ``λ1..λ_{hi+1}`` (ascending, ``hi = min(k_max + 1, N − 1)``), as
    :func:`eigenspace_basis` selects them (λ2 not clipped at 0 for the band)."""
    if k_max < 1:
        raise ParameterError("k_max", k_max, "must be >= 1")
    lam2 = float(vals[1])
    ks = [k for k in range(1, min(len(vals), k_max + 1)) if k == 1 or vals[k] - lam2 <= band]
    left = [k for k in range(1, len(vals)) if k not in ks]
    gap = float(vals[left[0]] - lam2) if left else math.inf
    return Eigenspace(np.maximum(vals[ks], 0.0), np.ascontiguousarray(vecs[:, ks]), gap)


def eigenspace_coefficients(
    x: np.ndarray, R: float, sigma: float | None, V: np.ndarray, pairs: Pairs | None = None
) -> np.ndarray:
    """``C[j, k, i*n + c] = v_jᵀ (∂L/∂x_{i,c}) v_k`` (the LMI's linear part), shape (m, m, N·n).

    One pass over the in-range pairs ``(a, b)``: pair p adds
    ``c_p (x_a − x_b) (v_j,a − v_j,b)(v_k,a − v_k,b)`` to robot a and subtracts it from robot b,
    with ``c_p = −(4/σ)(R² − d²) exp((R² − d²)²/σ)`` (eq. der_conn). Symmetric in (j, k). Holds for
    any fixed ``V`` (N, m) or a single vector (N,), which gives shape (1, 1, N·n). ``pairs``
    (from :func:`conncbf.core.graph.pairs_within` at the same x and R) saves recomputing them.
    """
    x = check_positions(x)
    sig = _sig(R, sigma)
    Vm = np.asarray(V, dtype=float)
    if Vm.ndim == 1:
        Vm = Vm[:, None]
    N, n = x.shape
    if Vm.ndim != 2 or Vm.shape[0] != N:
        raise ParameterError("V", f"array of shape {Vm.shape}", f"must have shape ({N}, m)")
    m = Vm.shape[1]
    p = pairs_within(x, R, sort=False) if pairs is None else pairs
    if p.i.size == 0:
        return np.zeros((m, m, N * n))
    s = R * R - p.d2
    cp = -(4.0 / sig) * s * np.exp(s * s / sig)  # (P,)
    D = Vm[p.i] - Vm[p.j]  # (P, m)
    diff = x[p.i] - x[p.j]  # (P, n)
    # T[p, j, k, c] = c_p D[p, j] D[p, k] diff[p, c]
    T = (cp[:, None, None] * D[:, :, None] * D[:, None, :])[..., None] * diff[:, None, None, :]
    K = m * m * n
    T = T.reshape(-1, K)
    cols = np.arange(K)
    idx = np.concatenate([(p.i[:, None] * K + cols).ravel(), (p.j[:, None] * K + cols).ravel()])
    wts = np.concatenate([T.ravel(), -T.ravel()])
    acc = np.bincount(idx, weights=wts, minlength=N * K).reshape(N, m, m, n)
    return np.ascontiguousarray(acc.transpose(1, 2, 0, 3).reshape(m, m, N * n))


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


def _extra(extra_rows: Any, nu: int) -> tuple[sp.csc_matrix, np.ndarray]:
    """``G u ≥ b`` from (G dense/sparse, b), (rows, cols, vals, b) or an object with
    ``rows, cols, vals, b`` attributes (e.g. :class:`conncbf.core.cbf.Constraints`)."""
    if hasattr(extra_rows, "rows") and hasattr(extra_rows, "b"):
        extra_rows = (extra_rows.rows, extra_rows.cols, extra_rows.vals, extra_rows.b)
    if len(extra_rows) == 4:
        r, c, v, b = (np.asarray(a) for a in extra_rows)
        b = np.asarray(b, dtype=float).ravel()
        G = sp.csc_matrix((np.asarray(v, dtype=float), (r, c)), shape=(b.size, nu))
    elif len(extra_rows) == 2:
        G0, b = extra_rows
        b = np.asarray(b, dtype=float).ravel()
        G = sp.csc_matrix(G0, dtype=float)
    else:
        raise ParameterError("extra_rows", type(extra_rows).__name__, "must be (G, b) or (rows, cols, vals, b)")
    if G.shape != (b.size, nu):
        raise ParameterError("extra_rows", f"G of shape {G.shape}", f"must have shape ({b.size}, {nu})")
    return G, b


@dataclass(frozen=True)
class EigenspaceSolution:
    """Result of :func:`solve_eigenspace_qp`; ``min_eig`` is ``λ_min(M(u))`` at the returned u."""

    u: np.ndarray
    status: str
    min_eig: float
    iterations: int
    solve_time: float
    cone: str


def _dense_csc(A: np.ndarray) -> sp.csc_matrix:
    """CSC of a dense block without scipy's conversion (column-major data, every entry stored)."""
    r, c = A.shape
    return sp.csc_matrix(
        (np.ascontiguousarray(A.T).ravel(), np.tile(np.arange(r, dtype=np.int64), c), np.arange(0, r * c + 1, r, dtype=np.int64)),
        shape=(r, c),
    )


@functools.lru_cache(maxsize=8)
def _identity(n: int) -> sp.csc_matrix:
    return sp.identity(n, format="csc")



def solve_eigenspace_qp(
    u_des: np.ndarray,
    C: np.ndarray,
    lambdas: np.ndarray,
    eps: float,
    alpha: str = "linear",
    gain: float = 1.0,
    extra_rows: Any = None,
    cone: str = "auto",
    tol: float = 1e-10,
    max_iter: int = 200,
) -> EigenspaceSolution:
    """eq. (qp) with the connectivity row replaced by (LMI): ``min ½‖u − u_des‖²`` s.t.
    ``M(u) ⪰ 0`` and ``G u ≥ b`` (``extra_rows``), solved by Clarabel (``A z + s = b``, s ∈ K).

    ``cone``: ``psd`` (``PSDTriangleConeT(m)``), ``soc`` (exact for m = 2, see :func:`soc_rows`) or
    ``auto`` (m = 1: one nonnegative row, which is eq. (full_constraint); m = 2: soc; else psd).
    With m = 1 every choice is the single row ``C_11 u ≥ −α(λ2 − ε)``. ``tol`` is Clarabel's gap and
    feasibility tolerance; near a degenerate optimum u converges roughly like √tol (measured: 1e-9
    gives u to ~1e-6, 1e-12 to ~1e-7).
    """
    ud = np.ravel(np.asarray(u_des, dtype=float))
    C = np.asarray(C, dtype=float)
    nu = ud.size
    m = C.shape[0]
    if C.ndim != 3 or C.shape[1] != m or C.shape[2] != nu:
        raise ParameterError("C", f"array of shape {C.shape}", f"must have shape (m, m, {nu})")
    if len(np.atleast_1d(lambdas)) != m:
        raise ParameterError("lambdas", len(np.atleast_1d(lambdas)), f"must have {m} entries")
    if cone not in ("auto", "psd", "soc"):
        raise ParameterError("cone", cone, "must be one of auto|psd|soc")
    kind = cone
    if m == 1:
        kind = "row"
    elif kind == "auto":
        kind = "soc" if m == 2 else "psd"
    blocks_A: list[Any] = []
    blocks_b: list[np.ndarray] = []
    cones: list[Any] = []
    if extra_rows is not None:
        G, gb = _extra(extra_rows, nu)
        if gb.size:
            blocks_A.append(-G)
            blocks_b.append(-gb)
            cones.append(clarabel.NonnegativeConeT(gb.size))
    if kind == "row":
        A, b = -C[0, 0][None, :], _offset(lambdas, eps, alpha, gain)
        cones.append(clarabel.NonnegativeConeT(1))
    elif kind == "soc":
        A, b = soc_rows(C, lambdas, eps, alpha, gain)
        cones.append(clarabel.SecondOrderConeT(3))
    else:
        A, b = psd_triangle_rows(C, lambdas, eps, alpha, gain)
        cones.append(clarabel.PSDTriangleConeT(m))
    blocks_A.append(_dense_csc(A))
    blocks_b.append(b)
    Aall = blocks_A[0] if len(blocks_A) == 1 else sp.vstack(blocks_A, format="csc")
    ball = np.concatenate(blocks_b)
    solver = clarabel.DefaultSolver(_identity(nu), -ud, Aall, ball, cones, clarabel_settings(tol, max_iter))
    sol = solver.solve()
    u = np.asarray(sol.x, dtype=float)
    Mu = eigenspace_matrix(C, lambdas, eps, u, alpha, gain)
    return EigenspaceSolution(
        u,
        str(sol.status),
        float(np.linalg.eigvalsh(Mu)[0]),
        int(sol.iterations),
        float(sol.solve_time),
        kind,
    )


def one_sided_derivative(
    x: np.ndarray, u: np.ndarray, R: float, sigma: float | None = None, tau: float = 1e-7
) -> float:
    """``(λ2(x + τu) − λ2(x))/τ``: the one-sided derivative of λ2 along u (issue 9's check), which
    at a repeated λ2 equals ``λ_min(Vᵀ L̇(u) V)`` up to O(τ). λ2 from :func:`conncbf.core.graph.fiedler`."""
    x = check_positions(x)
    check_positive("tau", tau)
    du = np.asarray(u, dtype=float).reshape(x.shape)
    l0 = fiedler(x, R, sigma).lambda2
    l1 = fiedler(x + tau * du, R, sigma).lambda2
    return (l1 - l0) / tau
