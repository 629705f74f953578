"""Graph maths of the paper: edge weights, weighted Laplacian, Fiedler value and its gradient.

Positions ``x`` have shape ``(N, n)``: N robots in n-dimensional space (paper, Sec. IV).
All functions are pure NumPy/SciPy, but one compiled pass for λ2 alone (:func:`lambda2_value`).

* :func:`edge_weights` -- eq. (weight): ``a_ij = exp((R² − d_ij²)²/σ) − 1`` for ``d_ij ≤ R``, else 0.
* :func:`laplacian`    -- ``L = D − A`` (Sec. III-A).
* :func:`fiedler`      -- ``λ2`` and the unit-norm eigenvector ``v2``.
* :func:`lambda2_gradient` -- eq. (der_conn):
  ``∂λ2/∂x_i = Σ_{j∈N_i} ∂a_ij/∂x_i (v2_i − v2_j)²`` with
  ``∂a_ij/∂x_i = −(4/σ)(R² − d²) exp((R² − d²)²/σ) (x_i − x_j)``.

Pairs beyond R contribute nothing to the weight nor to the gradient; the exponential is only
evaluated inside range (evaluating it for far pairs overflows).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit
from scipy.spatial import cKDTree

from conncbf.errors import ParameterError, check_positive

#: Above this many robots :func:`fiedler` switches (``method="auto"``) from dense ``eigh`` to a
#: sparse Laplacian with shift-invert ``eigsh`` (measured crossover, see ``conncbf bench``).
DENSE_MAX_N = 150

#: Up to this many robots :func:`pairs_within` tests every pair densely; above it a kd-tree.
#: Measured crossover (grid of spacing 1, radius 2.5 and 0.9, one core): dense and kd-tree are
#: equal near N = 60 at radius 2.5 and near N = 40 at radius 0.9; at N = 150 the kd-tree is 2-7x
#: faster (``benchmarks/pairs_threshold.py``).
PAIRS_DENSE_MAX_N = 60

#: Relative spectral gap ``(λ3 − λ2)/max(λ2, 1)`` below which λ2 is flagged as (nearly) repeated.
DEGENERATE_RTOL = 1e-6


def default_sigma(R: float) -> float:
    """``σ = R⁴/ln 2``, the normalisation that gives ``a_ij(d=0) = 1`` so that ``a_ij ≤ 1``."""
    return R**4 / math.log(2.0)


def check_positions(x: np.ndarray, name: str = "x") -> np.ndarray:
    """Return ``x`` as a float array of shape (N, n) with N ≥ 2, or raise :class:`ParameterError`."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 2:
        raise ParameterError(name, f"array of shape {x.shape}", "must have shape (N, n)")
    if x.shape[0] < 2:
        raise ParameterError("robots.n", x.shape[0], "must be >= 2")
    if x.shape[1] < 1:
        raise ParameterError("robots.dim", x.shape[1], "must be >= 1")
    if not np.all(np.isfinite(x)):
        raise ParameterError(name, "non-finite entries", "positions must be finite (no NaN/inf)")
    return x


def _sigma(R: float, sigma: float | None) -> float:
    check_positive("robots.R", R)
    return default_sigma(R) if sigma is None else check_positive("sigma", sigma)


@dataclass(frozen=True)
class Pairs:
    """Unordered pairs ``i < j`` within range R, with their squared distances."""

    i: np.ndarray
    j: np.ndarray
    d2: np.ndarray
    n_robots: int


@functools.lru_cache(maxsize=16)
def upper_pairs(N: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(N, k=1)``, cached (read-only arrays): every pair ``i < j``, row-major."""
    i, j = np.triu_indices(N, k=1)
    i.flags.writeable = False
    j.flags.writeable = False
    return i, j


def pair_differences(x: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``x_i − x_j`` for every pair, component-major (n, P).

    Gathering one contiguous coordinate at a time is ~5× faster than ``x[i] − x[j]`` on rows
    for the 10⁵ candidate pairs of large teams (one ``take`` along the pairs axis of ``xᵀ`` per
    endpoint: the same differences, C-contiguous (n, P), without a per-component list and stack).
    """
    xt = np.ascontiguousarray(np.asarray(x).T)
    return np.take(xt, i, axis=1) - np.take(xt, j, axis=1)


def pairs_within(x: np.ndarray, R: float, sort: bool = True) -> Pairs:
    """All pairs ``i < j`` with ``d_ij ≤ R`` (dense up to :data:`PAIRS_DENSE_MAX_N`, else kd-tree).

    Lexicographically sorted unless ``sort=False`` (the kd-tree order is deterministic too).
    The one implementation of "pairs within r" (graph edges, collision candidates)."""
    N = x.shape[0]
    if N <= PAIRS_DENSE_MAX_N:
        i, j = upper_pairs(N)
        diff = x[i] - x[j]
        d2 = np.einsum("pk,pk->p", diff, diff)
        keep = d2 <= R * R
        return Pairs(i[keep], j[keep], d2[keep], N)
    ij = cKDTree(x).query_pairs(R, output_type="ndarray")
    if len(ij) == 0:
        e = np.zeros(0, dtype=np.intp)
        return Pairs(e, e, np.zeros(0), N)
    if sort:
        ij = ij[np.lexsort((ij[:, 1], ij[:, 0]))]
    i, j = np.ascontiguousarray(ij[:, 0]), np.ascontiguousarray(ij[:, 1])
    diff = pair_differences(x, i, j)
    d2 = np.einsum("kp,kp->p", diff, diff)
    keep = d2 <= R * R  # kd-tree uses <= too; guards rounding differences
    if keep.all():
        return Pairs(i, j, d2, N)
    return Pairs(i[keep], j[keep], d2[keep], N)


def pair_weights(d2: np.ndarray, R: float, sigma: float) -> np.ndarray:
    """eq. (weight) for squared distances already known to be ``≤ R²``."""
    s = R * R - d2
    return np.expm1(s * s / sigma)


def edge_weights(x: np.ndarray, R: float, sigma: float | None = None) -> np.ndarray:
    """Weighted adjacency matrix ``A`` of eq. (weight), shape (N, N), zero diagonal."""
    x = check_positions(x)
    sig = _sigma(R, sigma)
    p = pairs_within(x, R)
    A = np.zeros((p.n_robots, p.n_robots))
    w = pair_weights(p.d2, R, sig)
    A[p.i, p.j] = w
    A[p.j, p.i] = w
    return A


def laplacian(A: np.ndarray) -> np.ndarray:
    """Weighted Laplacian ``L = D − A`` with ``D = diag(Σ_j a_ij)`` (Sec. III-A)."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ParameterError("A", f"array of shape {A.shape}", "must be a square matrix")
    return np.diag(A.sum(axis=1)) - A


def _sparse_laplacian(p: Pairs, w: np.ndarray) -> sp.csc_matrix:
    N = p.n_robots
    deg = np.bincount(p.i, weights=w, minlength=N) + np.bincount(p.j, weights=w, minlength=N)
    rows = np.concatenate([p.i, p.j, np.arange(N)])
    cols = np.concatenate([p.j, p.i, np.arange(N)])
    vals = np.concatenate([-w, -w, deg])
    return sp.csc_matrix((vals, (rows, cols)), shape=(N, N))


@dataclass(frozen=True)
class Spectrum:
    """λ2, its unit-norm eigenvector and the next eigenvalue (to judge simplicity)."""

    lambda2: float
    v2: np.ndarray
    lambda3: float
    degenerate: bool

    def __iter__(self) -> Iterator:
        # ``lam, v = fiedler(...)`` keeps working: the public contract is (lambda2, v2).
        return iter((self.lambda2, self.v2))


def _sparse_eigs(p: Pairs, w: np.ndarray, k_hi: int, x: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues ``λ1..λ_{k_hi+1}`` (ascending) and eigenvectors of the weighted Laplacian by
    shift-invert ``eigsh`` just below 0 (large teams). ``x`` (positions) lets the factorisation
    order the robots for a narrow band (:func:`_shifted_inverse`)."""
    N = p.n_robots
    # a fixed start vector keeps the result deterministic (ARPACK's default start is random)
    v0 = np.linspace(1.0, 2.0, N)
    OPinv = _shifted_inverse(p, w, x)
    L = _laplacian_operator(p, w) if OPinv is not None else _sparse_laplacian(p, w)
    vals, vecs = spla.eigsh(L, k=k_hi + 1, sigma=-SHIFT, which="LM", v0=v0, tol=1e-12, OPinv=OPinv)
    order = np.argsort(vals)
    return vals[order], vecs[:, order]


@functools.lru_cache(maxsize=64)
def _syevr_lwork(N: int) -> tuple[int, int]:
    """Workspace sizes of LAPACK ``dsyevr`` for order N, as :func:`scipy.linalg.eigh` computes them."""
    lwork_fn = scipy.linalg.get_lapack_funcs("syevr_lwork", (np.zeros((1, 1)),))
    lw = scipy.linalg.lapack._compute_lwork(lwork_fn, n=N, lower=True)
    return int(lw[0]), int(lw[1])


def eigh_lowest(L: np.ndarray, k_hi: int, finite: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The ``k_hi + 1`` smallest eigenpairs of the symmetric ``L`` by LAPACK ``dsyevr``.

    The very call ``scipy.linalg.eigh(L, subset_by_index=[0, k_hi], driver="evr")`` makes (same
    routine, arguments and workspace, so bit-identical results) without its ~50 µs of argument
    checking per call; falls back to ``eigh`` for anything but a finite float64 square matrix
    (``finite=True``: the caller knows L is finite)."""
    N = L.shape[0]
    if L.dtype != np.float64 or L.ndim != 2 or L.shape[1] != N or not 0 <= k_hi < N:
        return eigh_subset(L, k_hi)
    if not finite and not np.isfinite(L).all():
        raise ValueError("array must not contain infs or NaNs")
    lwork, liwork = _syevr_lwork(N)
    w, v, m, _, info = scipy.linalg.lapack.dsyevr(
        L, compute_v=1, range="I", lower=1, il=1, iu=k_hi + 1, lwork=lwork, liwork=liwork
    )
    if info != 0:
        return eigh_subset(L, k_hi)
    return w[:m], v[:, :m]


def lambda2_value(x: np.ndarray, R: float, sigma: float | None = None, d2: np.ndarray | None = None) -> float:
    """``λ2`` alone of the weighted Laplacian of ``x`` (eq. weight, Sec. III-A): no eigenvectors.

    Up to :data:`PAIRS_DENSE_MAX_N` robots one compiled pass (:func:`_lambda2_k`): the Laplacian
    of :class:`GraphState` (the same pairs and weights), its tridiagonal form by Householder
    reflections (an orthogonal similarity, LAPACK ``dsytd2``'s algorithm) and ``λ2`` of that by
    Sturm-count bisection (``dstebz``'s method) finished by a bracketed Newton iteration: the
    LAPACK pair ``dsytrd`` + ``dstebz`` without their calls, workspace and the Laplacian's
    assembly in NumPy (measured 64 → 29 µs at N = 40 on random teams, ``benchmarks/README.md``),
    to round-off (≈ 1e-15·‖L‖, against ``eigvalsh`` in the tests). Beyond that, :func:`fiedler`. Clipped at 0 as :attr:`GraphState.lambda2`. For a
    quantity recorded, not controlled (a unicycle's centres, docs/design.md#unicycles). ``d2``:
    the squared distances of every pair ``i < j`` in :func:`upper_pairs` order, when the caller
    has them (``x`` is then not read again)."""
    sig = _sigma(R, sigma)
    if d2 is None:
        x = check_positions(x)
        if not DenseGeometry.applies(x):
            return fiedler(x, R, sig).lambda2
        d2 = DenseGeometry(x).d2
    N = x.shape[0]
    if N < 2:
        return fiedler(x, R, sig).lambda2  # its error: a team needs two robots
    return max(_lambda2_k(np.ascontiguousarray(d2, dtype=np.float64), N, float(R), float(sig)), 0.0) + 0.0


@njit(cache=True)
def _lambda2_k(d2, N, R, sig):  # pragma: no cover - compiled
    """:func:`lambda2_value`'s pass. (1) ``L`` (upper triangle, row-major) from the pairs' ``d²``
    (eq. weight: ``a = exp((R² − d²)²/σ) − 1`` for ``d² ≤ R²``). (2) Householder tridiagonalisation:
    for column k the reflector ``H = I − β v vᵀ`` with ``v = x − α e₁``, ``α = −sign(x₀)‖x‖``,
    ``β = 2/‖v‖²``, and the two-sided update ``A ← A − v wᵀ − w vᵀ``, ``w = p − (β/2)(vᵀp) v``,
    ``p = β A v`` (Golub & Van Loan, Alg. 8.3.1). (3) The second smallest eigenvalue of the
    tridiagonal ``T`` by bisection on Gershgorin's interval with Sturm counts (:func:`_sturm`,
    ``dstebz``'s method) until the interval holds ``λ2`` alone (one eigenvalue below its lower
    end, two below its upper), then Newton's method on ``det(T − μI)`` safeguarded by that
    bracket (a step leaving it is a bisection) until a step is ≤ 4 ulp; at a repeated ``λ2``
    (the bracket never isolates it) bisection until the interval cannot be halved."""
    A = np.zeros((N, N))
    RR = R * R
    q = 0
    for i in range(N):
        for j in range(i + 1, N):
            if d2[q] <= RR:
                s = RR - d2[q]
                w = math.expm1(s * s / sig)
                A[i, j] = -w
                A[i, i] += w
                A[j, j] += w
            q += 1
    n = N
    d = np.empty(n)
    e = np.zeros(n - 1)
    v = np.empty(n)
    p = np.empty(n)
    for k in range(n - 2):
        d[k] = A[k, k]
        x2 = 0.0
        for i in range(k + 1, n):
            x2 += A[k, i] * A[k, i]
        if x2 == 0.0:
            continue  # the column is already reduced: e[k] = 0
        x0 = A[k, k + 1]
        alpha = -math.sqrt(x2) if x0 > 0.0 else math.sqrt(x2)
        for i in range(k + 1, n):
            v[i] = A[k, i]
        v[k + 1] = x0 - alpha
        v2 = x2 - x0 * x0 + v[k + 1] * v[k + 1]
        e[k] = alpha
        beta = 2.0 / v2
        for i in range(k + 1, n):
            p[i] = 0.0
        for j in range(k + 1, n):  # p = A v from the upper triangle
            vj = v[j]
            s = A[j, j] * vj
            for i in range(j + 1, n):
                a = A[j, i]
                p[i] += a * vj
                s += a * v[i]
            p[j] += s
        vp = 0.0
        for i in range(k + 1, n):
            p[i] *= beta
            vp += v[i] * p[i]
        half = 0.5 * beta * vp
        for i in range(k + 1, n):
            p[i] -= half * v[i]
        for j in range(k + 1, n):
            vj = v[j]
            pj = p[j]
            for i in range(j, n):
                A[j, i] -= v[i] * pj + p[i] * vj
    d[n - 2] = A[n - 2, n - 2]
    d[n - 1] = A[n - 1, n - 1]
    e[n - 2] = A[n - 2, n - 1]
    lo = math.inf
    hi = -math.inf
    emax = 1.0
    for i in range(n):
        r = 0.0
        if i > 0:
            r += abs(e[i - 1])
        if i < n - 1:
            r += abs(e[i])
            emax = max(emax, e[i] * e[i])
        lo = min(lo, d[i] - r)
        hi = max(hi, d[i] + r)
    pivmin = _SAFMIN * emax
    e2 = np.empty(n - 1)
    for i in range(n - 1):
        e2[i] = e[i] * e[i]
    n_lo, n_hi = 0, n
    mu = 0.5 * (lo + hi)
    while lo < mu < hi:
        below, s, ok = _sturm(d, e2, mu, pivmin)
        if below >= 2:
            hi, n_hi = mu, below
        else:
            lo, n_lo = mu, below
        nxt = 0.5 * (lo + hi)
        if n_lo == 1 and n_hi == 2 and ok and s != 0.0:
            # λ2 is the one eigenvalue in (lo, hi), a simple root of det(T − μI): Newton's step
            # μ − det/det' = μ − 1/s, kept inside the bracket (else the bisection's midpoint)
            newton = mu - 1.0 / s
            if lo < newton < hi:
                if abs(newton - mu) <= 4.0 * _EPS * abs(newton):
                    return newton
                nxt = newton
        mu = nxt
    return 0.5 * (lo + hi)


@njit(cache=True)
def _sturm(d, e2, mu, pivmin):  # pragma: no cover - compiled
    """Sturm count of the tridiagonal ``T`` (diagonal ``d``, squared off-diagonal ``e2``) at
    ``μ``: the number of negative pivots ``q_i = d_i − μ − e²_{i−1}/q_{i−1}`` of ``T − μI`` (=
    eigenvalues below ``μ``; a pivot of magnitude ≤ pivmin replaced by −pivmin as in ``dstebz``),
    with ``s = Σ q'_i/q_i = det'/det`` (``q'_i = −1 + e²_{i−1} q'_{i−1}/q²_{i−1}``) and whether no
    pivot was replaced (``s`` is then the log-derivative of ``det(T − μI)``)."""
    below = 0
    ok = True
    q = d[0] - mu
    dq = -1.0
    if abs(q) <= pivmin:
        q = -pivmin
        ok = False
    if q < 0.0:
        below += 1
    s = dq / q
    for i in range(1, d.shape[0]):
        r = e2[i - 1] / q
        dq = -1.0 + r * dq / q
        q = d[i] - mu - r
        if abs(q) <= pivmin:
            q = -pivmin
            ok = False
        if q < 0.0:
            below += 1
        s += dq / q
    return below, s, ok and math.isfinite(s)


#: the smallest normal float64 (LAPACK's ``safmin``): :func:`_lambda2_k`'s pivot floor
_SAFMIN = float(np.finfo(np.float64).tiny)
_EPS = float(np.finfo(np.float64).eps)


def eigh_subset(L: np.ndarray, k_hi: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k_hi + 1`` smallest eigenpairs by ``scipy.linalg.eigh``: the MRRR driver ``evr``
    first; LAPACK's MRRR can fail to converge ("Internal Error", seen on Laplacians of
    disconnected teams), then bisection + inverse iteration (``evx``) and, last, the full
    divide-and-conquer decomposition, sliced."""
    try:
        return scipy.linalg.eigh(L, subset_by_index=[0, k_hi], driver="evr")
    except np.linalg.LinAlgError:
        pass
    try:
        return scipy.linalg.eigh(L, subset_by_index=[0, k_hi], driver="evx")
    except np.linalg.LinAlgError:
        vals, vecs = scipy.linalg.eigh(L, driver="evd")
        return vals[: k_hi + 1], vecs[:, : k_hi + 1]


def _laplacian_operator(p: Pairs, w: np.ndarray) -> spla.LinearOperator:
    """``v ↦ L v`` straight from the pair list (no sparse matrix to assemble)."""
    N = p.n_robots
    deg = np.bincount(p.i, weights=w, minlength=N) + np.bincount(p.j, weights=w, minlength=N)

    def mv(v: np.ndarray) -> np.ndarray:
        v = np.ravel(v)
        a = np.bincount(p.i, weights=w * np.take(v, p.j), minlength=N)
        return deg * v - a - np.bincount(p.j, weights=w * np.take(v, p.i), minlength=N)

    return spla.LinearOperator((N, N), matvec=mv, dtype=float)


#: shift-invert point: the factorised matrix is L + SHIFT·I, symmetric positive definite
SHIFT = 1e-3


def _shifted_inverse(p: Pairs, w: np.ndarray, x: np.ndarray | None) -> spla.LinearOperator | None:
    """``(L + SHIFT·I)⁻¹`` as an operator, by a banded Cholesky factorisation (LAPACK ``dpbtrf``).

    Robots interact only within R, so sorted along the axis of largest spread the Laplacian is
    banded (band ≈ robots in a strip of width R): ~3 ms at N = 1000, where SuperLU with its
    default ordering takes ~50 ms. None when the positions are unknown, the band is too wide to
    pay off or the factorisation fails (ARPACK then factorises with SuperLU itself).
    """
    if x is None:
        return None
    N = p.n_robots
    axis = int(np.argmax(np.ptp(x, axis=0)))
    perm = np.argsort(x[:, axis], kind="stable")
    pos = np.empty(N, dtype=np.intp)
    pos[perm] = np.arange(N)
    a, c = np.take(pos, p.i), np.take(pos, p.j)
    lo, hi = np.minimum(a, c), np.maximum(a, c)
    bw = int((hi - lo).max(initial=0))
    if (bw + 1) ** 2 * N > 2e8:  # band Cholesky flops; beyond this SuperLU wins
        return None
    ab = np.zeros((bw + 1, N))
    ab[bw + lo - hi, hi] = -w
    deg = np.bincount(p.i, weights=w, minlength=N) + np.bincount(p.j, weights=w, minlength=N)
    ab[bw, pos] = deg + SHIFT
    fac, info = scipy.linalg.lapack.dpbtrf(ab, lower=0)
    if info != 0:
        return None

    def solve(b: np.ndarray) -> np.ndarray:
        B = np.asarray(b).reshape(N, -1)
        return scipy.linalg.lapack.dpbtrs(fac, B[perm], lower=0)[0][pos].reshape(np.shape(b))

    return spla.LinearOperator((N, N), matvec=solve, matmat=solve, dtype=float)


def fiedler(x: np.ndarray, R: float, sigma: float | None = None, method: str = "auto") -> Spectrum:
    """Algebraic connectivity ``λ2`` of the weighted Laplacian and its unit-norm eigenvector.

    Returns a :class:`Spectrum`, which unpacks as ``(lambda2, v2)``. ``degenerate`` is True when
    λ2 is (numerically) repeated: then ``v2`` is not unique and eq. (der_conn) is not defined.
    """
    x = check_positions(x)
    return GraphState(x, R, _sigma(R, sigma), 2, method).spectrum()


@dataclass(frozen=True)
class FiedlerGradient:
    """λ2 and ``∂λ2/∂x`` (eq. der_conn); unpacks as ``(lambda2, grad)``."""

    lambda2: float
    grad: np.ndarray
    v2: np.ndarray
    lambda3: float
    degenerate: bool
    pairs: Pairs
    weights: np.ndarray

    def __iter__(self) -> Iterator:
        return iter((self.lambda2, self.grad))


def edge_sum(i: np.ndarray, j: np.ndarray, c: np.ndarray, D: np.ndarray, diff: np.ndarray, N: int) -> np.ndarray:
    """``C[k, l, a·n + c'] = Σ_(a,b) c_p (x_a − x_b)_c' D[p, k] D[p, l]`` over the pairs ``p = (i, j)``
    (each pair adds to robot i and subtracts from robot j), shape (m, m, N·n), in one compiled
    pass over the pairs.

    The one kernel of eq. (der_conn) and of the eigenspace condition: with ``c_p = ∂a_p/∂d²·2 =
    −(4/σ)(R² − d²) exp((R² − d²)²/σ)`` and ``D = V[i] − V[j]`` (eigenvectors as columns), the
    diagonal ``C[k, k]`` is ``∂λ_k/∂x`` (eq. der_conn for v_k) and ``C`` the coefficients of
    ``Vᵀ L̇(u) V`` (:mod:`conncbf.core.eigenspace`). ``diff`` is (P, n)."""
    P, n = diff.shape
    m = D.shape[1]
    if P == 0:
        return np.zeros((m, m, N * n))
    if m == 1:  # one vector: the gradient of eq. (der_conn), one compiled pass over the pairs
        return _vector_gradient(i, j, c, np.ascontiguousarray(D[:, 0]), diff, N)[None, None, :]
    return _pair_coefficients(i, j, c, np.ascontiguousarray(D), diff, N)


@njit(cache=True)
def _pair_coefficients(i, j, c, D, diff, N):  # pragma: no cover - compiled
    """:func:`edge_sum` for m vectors, (m, m, N·n): each entry sums the pairs of robot r as the
    first index in pair order, then subtracts those of r as the second in pair order."""
    P, n = diff.shape
    m = D.shape[1]
    out = np.zeros((m, m, N * n))
    for side in range(2):
        rob, sign = (i, 1.0) if side == 0 else (j, -1.0)  # a sign flip is exact
        for p in range(P):
            base = rob[p] * n
            for k in range(m):
                ck = c[p] * D[p, k]
                for q in range(m):
                    t = ck * D[p, q]
                    for d in range(n):
                        out[k, q, base + d] += sign * (t * diff[p, d])
    return out


@njit(cache=True)
def _vector_gradient(i, j, c, d, diff, N):  # pragma: no cover - compiled
    """:func:`edge_sum` for one vector, ``d = v_i − v_j`` (P,): robot r's components
    ``Σ_(r,b) c_p d_p² (x_r − x_b) − Σ_(a,r) c_p d_p² (x_a − x_r)``, flat (N·n,), each sum taken in
    pair order (the two sums as np.bincount forms them)."""
    P, n = diff.shape
    plus = np.zeros(N * n)
    minus = np.zeros(N * n)
    for p in range(P):
        cd = c[p] * d[p] * d[p]
        for k in range(n):
            w = cd * diff[p, k]
            plus[i[p] * n + k] += w
            minus[j[p] * n + k] += w
    return plus - minus


def weight_slope(s: np.ndarray, sigma: float) -> np.ndarray:
    """``c = −(4/σ)(R² − d²) exp((R² − d²)²/σ)`` of each in-range pair (``s = R² − d²``): eq.
    (der_conn) ``∂a_ij/∂x_i = c (x_i − x_j)``."""
    return -(4.0 / sigma) * s * np.exp(s * s / sigma)


def gradient_from_pairs(
    x: np.ndarray, p: Pairs, v2: np.ndarray, R: float, sigma: float
) -> np.ndarray:
    """eq. (der_conn) summed over the in-range pairs ``p`` only.

    ``v2`` may also be a matrix of eigenvectors (N, K): the result is then (K, N, n).
    """
    v = np.asarray(v2)
    V = v[:, None] if v.ndim == 1 else v
    N, n = x.shape
    c = weight_slope(R * R - p.d2, sigma)
    diff = pair_differences(x, p.i, p.j).T
    D = V[p.i] - V[p.j]
    grads = np.stack([edge_sum(p.i, p.j, c, D[:, k : k + 1], diff, N)[0, 0] for k in range(V.shape[1])])
    grads = grads.reshape(V.shape[1], N, n)
    return grads[0].copy() if v.ndim == 1 else grads


def lambda2_gradient(
    x: np.ndarray, R: float, sigma: float | None = None, method: str = "auto"
) -> FiedlerGradient:
    """``λ2`` and its gradient ``β = ∂λ2/∂x`` of shape (N, n), eq. (der_conn)/(beta).

    When λ2 is (nearly) repeated the gradient is not defined; it is still returned (from the
    eigenvector the solver gives) with ``degenerate=True`` so callers can flag the step.
    """
    x = check_positions(x)
    st = GraphState(x, R, _sigma(R, sigma), 2, method)
    spec = st.spectrum()
    grad = edge_sum(st.pairs.i, st.pairs.j, st.c, (spec.v2[st.pairs.i] - spec.v2[st.pairs.j])[:, None], st.diff, st.N)
    return FiedlerGradient(spec.lambda2, grad[0, 0].reshape(x.shape), spec.v2, spec.lambda3, spec.degenerate, st.pairs, st.w)


@dataclass(frozen=True)
class LowSpectrum:
    """The eigenvalues ``λ2 ≤ … ≤ λ_m`` within ``band`` of λ2 and their gradients (m−1, N, n)."""

    lambdas: np.ndarray
    grads: np.ndarray
    degenerate: bool


def low_spectrum_gradients(
    x: np.ndarray,
    R: float,
    sigma: float | None = None,
    band: float = 0.0,
    k_max: int = 4,
    method: str = "auto",
) -> LowSpectrum:
    """Every nontrivial eigenvalue within ``band`` of λ2 (at most ``k_max``) with its gradient.

    λ2 = min_{k≥2} λ_k is not differentiable where eigenvalues cross. Each λ_k is smooth where
    simple, with eq. (der_conn) applied to its own eigenvector v_k; imposing the CBF row of every
    almost-minimal λ_k (Glotfelter et al.'s almost-active set for a min of barriers) keeps the
    next eigenvalue from taking over from below within one step.
    """
    x = check_positions(x)
    st = GraphState(x, R, _sigma(R, sigma), k_max + 1, method)
    ks = st.band(band, k_max, clip=True)
    return LowSpectrum(np.maximum(st.vals[ks], 0.0), st.gradients(ks), st.degenerate)


class DenseGeometry:
    """Every pair's difference ``x_i − x_j`` and squared distance of one state of a small team
    (N ≤ :data:`PAIRS_DENSE_MAX_N`, where :func:`pairs_within` is dense), computed once.

    :meth:`pairs` is ``pairs_within(x, r)`` for any radius."""

    __slots__ = ("N", "d2", "diff", "iu", "ju", "shape")

    def __init__(self, x: np.ndarray) -> None:
        N = x.shape[0]
        self.N, self.shape = N, x.shape
        self.iu, self.ju = upper_pairs(N)
        self.diff = x.take(self.iu, axis=0) - x.take(self.ju, axis=0)  # = x[iu] − x[ju], faster
        self.d2 = np.einsum("pk,pk->p", self.diff, self.diff)
        self.diff.flags.writeable = False
        self.d2.flags.writeable = False

    @staticmethod
    def applies(x: object) -> bool:
        """``x`` is a finite float64 (N, n) array with 2 ≤ N ≤ :data:`PAIRS_DENSE_MAX_N`."""
        return (
            type(x) is np.ndarray
            and x.dtype == np.float64
            and x.ndim == 2
            and 2 <= x.shape[0] <= PAIRS_DENSE_MAX_N
            and x.shape[1] >= 1
            and bool(np.isfinite(x).all())
        )

    def pairs(self, r: float) -> Pairs:
        """``pairs_within(x, r)`` (lexicographic)."""
        keep = (self.d2 <= r * r).nonzero()[0]
        return Pairs(self.iu.take(keep), self.ju.take(keep), self.d2.take(keep), self.N)


_PATTERNS: dict[tuple[int, bytes], tuple[np.ndarray, ...]] = {}


def _pattern(N: int, inside: np.ndarray) -> tuple[np.ndarray, ...]:
    """Index arrays of the in-range pairs ``inside`` (a mask over all pairs ``i < j``): their
    positions, ``i``, ``j`` and the flat Laplacian entries ``(i, j)``, ``(j, i)``. The set changes
    rarely from state to state, so they are kept by the mask's bytes (read-only)."""
    key = (N, inside.tobytes())
    out = _PATTERNS.get(key)
    if out is None:
        iu, ju = upper_pairs(N)
        keep = inside.nonzero()[0]
        i, j = iu.take(keep), ju.take(keep)
        out = (keep, i, j, i * N + j, j * N + i)
        for a in out:
            a.flags.writeable = False
        if len(_PATTERNS) >= 256:
            _PATTERNS.clear()
        _PATTERNS[key] = out
    return out


def _dense_laplacian(N: int, d2_all: np.ndarray, R: float, sig: float) -> tuple[np.ndarray, np.ndarray, Pairs, np.ndarray, np.ndarray]:
    """The Laplacian ``L = D − A`` (Sec. III-A) of N robots from the squared distances ``d2_all``
    of every pair ``i < j`` (:func:`upper_pairs` order), with the in-range pairs' positions among
    all pairs, the pairs, their weights ``a = exp(s²/σ) − 1`` (eq. weight) and ``s = R² − d²``."""
    keep, i, j, fij, fji = _pattern(N, d2_all <= R * R)
    d2 = d2_all.take(keep)
    s = R * R - d2
    w = np.expm1(s * s / sig)  # eq. (weight)
    Lf = np.zeros(N * N)
    Lf[fij] = -w
    Lf[fji] = -w
    L = Lf.reshape(N, N)
    Lf[:: N + 1] = -L.sum(axis=1)
    return L, keep, Pairs(i, j, d2, N), w, s


class GraphState:
    """The graph of one state, computed once and read by every consumer of that state: the pair
    geometry (small teams: every pair, :class:`DenseGeometry`), the in-range pairs with their
    weights (eq. weight) and slopes (eq. der_conn), the Laplacian (Sec. III-A), and its lowest
    eigenpairs ``λ1..λ_{k_hi+1}`` (one eigen-solve: dense ``dsyevr`` up to :data:`DENSE_MAX_N`
    robots, else shift-invert ``eigsh``, followed where two of them nearly coincide by a
    Rayleigh–Ritz step, so that ``V`` is orthonormal even inside a repeated eigenspace).

    The safety filter builds one per state: the connectivity rows or cone, the collision
    candidates, the sampled-data check at ``x + dt·u`` and — when that state is the next one — the
    next step all read it."""

    __slots__ = ("N", "R", "_L", "_degenerate", "_lambda2", "_lambda3", "_method", "_vals", "_vecs", "c",
                 "diff", "geo", "k_hi", "n", "pairs", "sig", "w", "x")

    def __init__(self, x: np.ndarray, R: float, sig: float, k_hi: int = 2, method: str = "auto") -> None:
        N, n = x.shape
        self.x, self.N, self.n, self.R, self.sig = x, N, n, R, sig
        self.k_hi = k_hi = max(1, min(int(k_hi), N - 1))
        if method not in ("auto", "dense", "sparse"):
            raise ParameterError("method", method, "must be one of auto|dense|sparse")
        L = None
        self.geo: DenseGeometry | None = None
        if N <= PAIRS_DENSE_MAX_N and DenseGeometry.applies(x):
            geo = self.geo = DenseGeometry(x)
            L, keep, self.pairs, self.w, s = _dense_laplacian(N, geo.d2, R, sig)
            self.diff = geo.diff.take(keep, axis=0)  # (P, n): x_i − x_j
            self.c = (-4.0 / sig) * s * (self.w + 1.0)  # eq. (der_conn): weight_slope, exp(q) = w + 1
        else:
            self.x = x = check_positions(x)
            p = pairs_within(x, R, sort=False)
            self.pairs, self.w = p, pair_weights(p.d2, R, sig)
            self.diff = pair_differences(x, p.i, p.j).T
            self.c = weight_slope(R * R - p.d2, sig)
        self._L, self._method = L, method
        self._vals: np.ndarray | None = None  # the eigen-solve runs on first use (_solve)

    def _solve(self) -> None:
        """The eigen-solve of the state's Laplacian, on the first read of its spectrum: a state
        only built for its pairs (e.g. a sampled-data check with an estimator, whose input is
        then rejected) never pays for it."""
        N, k_hi, method = self.N, self.k_hi, self._method
        if method == "dense" or (method == "auto" and N <= DENSE_MAX_N) or k_hi + 3 > N:
            L = self._L
            if L is None:
                L = np.zeros((N, N))
                p = self.pairs
                L[p.i, p.j] = -self.w
                L[p.j, p.i] = -self.w
                L[np.arange(N), np.arange(N)] = -L.sum(axis=1)
            vals, vecs = eigh_lowest(L, k_hi, finite=True)
        else:
            vals, vecs = _sparse_eigs(self.pairs, self.w, k_hi, self.x)
            gaps = np.diff(vals[1:])
            if gaps.size and float(gaps.min()) <= DEGENERATE_RTOL * max(1.0, float(vals[-1])):
                # a (nearly) repeated eigenvalue: make V orthonormal within it by Rayleigh–Ritz
                Q, _ = np.linalg.qr(vecs)
                vals, Z = np.linalg.eigh(Q.T @ (_sparse_laplacian(self.pairs, self.w) @ Q))
                vecs = Q @ Z
        self._L = None
        self._vals, self._vecs = vals, vecs
        vl = vals[:3].tolist()
        self._lambda2 = max(vl[1], 0.0) + 0.0
        self._lambda3 = vl[2] if len(vl) > 2 else math.inf
        self._degenerate = bool(self._lambda3 - self._lambda2 <= DEGENERATE_RTOL * max(self._lambda2, 1.0))

    def _solved(self) -> GraphState:
        if self._vals is None:
            self._solve()
        return self

    @property
    def vals(self) -> np.ndarray:
        """The lowest eigenvalues ``λ1..λ_{k_hi+1}`` (ascending)."""
        return self._solved()._vals  # type: ignore[return-value]

    @property
    def vecs(self) -> np.ndarray:
        """Their orthonormal eigenvectors, as columns (N, k_hi + 1)."""
        return self._solved()._vecs

    @property
    def lambda2(self) -> float:
        """λ2, clipped at 0."""
        return self._solved()._lambda2

    @property
    def lambda3(self) -> float:
        """λ3 (inf for a pair)."""
        return self._solved()._lambda3

    @property
    def degenerate(self) -> bool:
        """λ3 − λ2 within DEGENERATE_RTOL of max(λ2, 1): λ2 is (nearly) repeated."""
        return self._solved()._degenerate

    def spectrum(self) -> Spectrum:
        """λ2, its unit-norm eigenvector, λ3 and the degeneracy flag."""
        v = self.vecs[:, 1]
        return Spectrum(self.lambda2, v / np.linalg.norm(v), self.lambda3, self.degenerate)

    def within(self, r: float) -> Pairs:
        """``pairs_within(x, r)`` (lexicographic)."""
        return self.geo.pairs(r) if self.geo is not None else pairs_within(self.x, r, sort=True)

    def band(self, band: float, k_max: int, clip: bool = False) -> list[int]:
        """Indices ``k ≥ 1`` of the eigenvalues within ``band`` of λ2 (at most ``k_max``); λ2 is
        compared clipped at 0 (``clip``, the rows) or as computed (the eigenspace condition)."""
        vl = self.vals.tolist()
        lam2 = max(vl[1], 0.0) if clip else vl[1]
        return [k for k in range(1, min(len(vl), k_max + 1)) if k == 1 or vl[k] - lam2 <= band]

    def rate_bound(self, U: float) -> float:
        """``B ≥ |λ̇_k|`` for every eigenvalue and every input with ``‖u_i‖ ≤ U``: by Weyl,
        ``|λ̇_k| ≤ ‖L̇(u)‖₂``, and by Gershgorin ``‖L̇(u)‖₂ ≤ max_a 2 Σ_b |ȧ_ab|`` with
        ``|ȧ_ab| = |c_ab (x_a − x_b)ᵀ(u_a − u_b)| ≤ 2U |c_ab| d_ab`` (eq. der_conn)."""
        p = self.pairs
        if p.i.size == 0:
            return 0.0
        t = np.abs(self.c) * np.sqrt(p.d2)
        row = np.bincount(p.i, weights=t, minlength=self.N) + np.bincount(p.j, weights=t, minlength=self.N)
        return 4.0 * U * float(row.max())

    def gradient_of(self, v: np.ndarray) -> np.ndarray:
        """``Σ_j ∂a_ij/∂x_i (v_i − v_j)²`` of eq. (der_conn) for any vector ``v`` (N,) on this
        state's pairs, flat (N·n,): ``∂λ2/∂x`` at the unit v2, an estimated gradient at an
        estimated vector."""
        p = self.pairs
        v = np.asarray(v, dtype=float)
        if p.i.size == 0:
            return np.zeros(self.N * self.n)
        return _vector_gradient(p.i, p.j, self.c, v.take(p.i) - v.take(p.j), self.diff, self.N)

    def coefficients(self, ks: list[int]) -> np.ndarray:
        """``C[a, b] = v_aᵀ (∂L/∂x) v_b`` over the eigenvectors ``ks`` (:func:`edge_sum`), (m, m, N·n)."""
        return self.coefficients_of(self.vecs[:, ks])

    def coefficients_of(self, V: np.ndarray) -> np.ndarray:
        """``C[a, b] = v_aᵀ (∂L/∂x) v_b`` over the columns of any ``V`` (N, m) on this state's
        pairs (an estimated eigenspace's orthonormal basis), (m, m, N·n)."""
        p = self.pairs
        return edge_sum(p.i, p.j, self.c, V[p.i] - V[p.j], self.diff, self.N)

    def gradients(self, ks: list[int]) -> np.ndarray:
        """``∂λ_k/∂x`` (eq. der_conn) for the eigenvectors ``ks``, shape (len(ks), N, n)."""
        p = self.pairs
        if len(ks) == 1:  # eq. (der_conn) for one eigenvector: edge_sum's one-vector path
            return self.gradient_of(self.vecs[:, ks[0]]).reshape(1, self.N, self.n)
        V = self.vecs[:, ks]
        D = V[p.i] - V[p.j]
        return np.stack([edge_sum(p.i, p.j, self.c, D[:, a : a + 1], self.diff, self.N)[0, 0] for a in range(len(ks))]).reshape(
            len(ks), self.N, self.n
        )


def pairwise_distances(x: np.ndarray) -> np.ndarray:
    """Euclidean distance matrix, shape (N, N)."""
    diff = x[:, None, :] - x[None, :, :]
    return np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))


def min_pairwise_distance(x: np.ndarray) -> float:
    """Smallest distance between two distinct robots (kd-tree, O(N log N))."""
    d, _ = cKDTree(x).query(x, k=2)
    return float(d[:, 1].min())


def edges(x: np.ndarray, R: float, sort: bool = True) -> np.ndarray:
    """Pairs ``(i, j)``, ``i < j``, with ``d_ij ≤ R``, shape (E, 2): the communication graph's
    edges for ``R`` the range (lexicographic unless ``sort=False``, see :func:`pairs_within`)."""
    p = pairs_within(np.asarray(x, dtype=float), R, sort=sort)
    return np.stack([p.i, p.j], axis=1)
