"""Reference implementation of ONE safety-filter step, written from the paper's equations only.

Independent of :mod:`conncbf` (numpy + cvxpy): plain loops over robots and pairs, the dense
Laplacian and ``numpy.linalg.eigh``, every constraint written out, the QP

    u* = argmin ½‖u − u_des‖²   s.t.   connectivity condition, local rows, collision rows, ‖u_i‖ ≤ u_max

solved by cvxpy + Clarabel at tight tolerances, then polished to its exact optimum where that can
be certified (``OracleStep.exact``): with the constraints binding at Clarabel's answer as
equalities, the equality-constrained problem is solved (a projection for rows, Newton's method on
the KKT equations with speed limits, a fixed point over the LMI's kernel), and the result is kept
only if it satisfies the KKT conditions, which prove it optimal (:func:`polish`, :func:`polish_kkt`).
Clarabel alone is off by up to ~6e-8 with a binding speed limit; where the polish does not certify
(an LMI whose kernel is near another eigenvalue, the relaxed LMI, speed limit and relaxation
together) the answer is Clarabel's.

Equations (Capelli & Sabattini, ICRA 2020):

* eq. (weight): ``a_ij = exp((R² − d²)²/σ) − 1`` for ``d ≤ R`` else 0, ``σ = R⁴/ln 2``; ``L = D − A``.
* λ2 = max(λ[1], 0) of the full spectrum; eq. (cbf) ``h = λ2 − ε``; α(h) = k h or k h³.
* eq. (der_conn): ``∂λ/∂x_i = Σ_j ∂a_ij/∂x_i (v_i − v_j)²`` with
  ``∂a_ij/∂x_i = −(4/σ)(R² − d²) exp((R² − d²)²/σ)(x_i − x_j)``.
* the eigenvalues ``λ_k`` (k = 2, …) with ``λ_k − λ2 ≤ eig_band``, at most ``eig_max``:
  crossing ``none``: the λ2 row ``β u ≥ −α(λ2 − ε)``; ``rows``: one such row per eigenvalue;
  ``lmi`` (≥ 2 eigenvalues): ``Vᵀ L̇(u) V + diag(α(λ_j − ε)) ⪰ 0``, ``L̇(u)`` the Laplacian with
  weights ``ȧ_ab = ∂a_ab/∂x_a · (u_a − u_b)``.
* eq. (cbf_collision), every pair: ``2(x_i − x_j)ᵀ(u_i − u_j) ≥ −α_c(d² − d_min²)``.
* local kind (Sec. VI-C), every initial edge: ``−2(x_i − x_j)ᵀ(u_i − u_j) ≥ −α(R² − d²)``.
* obstacles (beyond the paper), capsules ``(a, b, r)`` and a body radius ``r_b``: every robot and
  obstacle, ``2(x_i − p)ᵀu_i ≥ −α_c(‖x_i − p‖² − (r + r_b)²)`` with ``p`` the point of the
  segment closest to ``x_i`` (bisection on the derivative along the segment). Hard.
* relaxed (hard QP infeasible, ``infeasible="relax"``): each connectivity / local row gets a slack
  ``s ≥ 0`` (``g u + s ≥ b``), the LMI ``M(u) + tI ⪰ 0``, ``t ≥ 0``; cost ``ρ(s + ½s²)`` each.
  Collision rows and the speed limit stay hard.

Inputs are robot-major: ``u`` stacked as ``u[i*n + c]``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

#: Clarabel's settings for the oracle's solves, tried in turn while Clarabel fails (a stall at the
#: tightest tolerances); the polish and its KKT check decide how exact the answer is
SETTINGS = tuple({"tol_gap_abs": t, "tol_gap_rel": t, "tol_feas": t, "max_iter": 400} for t in (1e-12, 1e-10, 1e-8))
#: row kinds the relaxation never softens
HARD = ("collision", "obstacle")
#: a row (or the LMI, or a speed limit) with residual below this times (1 + scale) counts as binding
BINDING_RTOL = 1e-7


def default_sigma(R: float) -> float:
    return R**4 / math.log(2.0)


def class_k(h, alpha: str, gain: float):
    h = np.asarray(h, dtype=float)
    if alpha == "linear":
        return gain * h
    if alpha == "cubic":
        return gain * h**3
    raise ValueError(alpha)


def weight(xi: np.ndarray, xj: np.ndarray, R: float, sigma: float) -> float:
    """eq. (weight)."""
    d2 = float((xi - xj) @ (xi - xj))
    if d2 > R * R:
        return 0.0
    return math.expm1((R * R - d2) ** 2 / sigma)  # = exp(...) − 1


def weight_gradient(xi: np.ndarray, xj: np.ndarray, R: float, sigma: float) -> np.ndarray:
    """``∂a_ij/∂x_i`` (= −∂a_ij/∂x_j); zero beyond R."""
    diff = xi - xj
    d2 = float(diff @ diff)
    if d2 > R * R:
        return np.zeros_like(diff)
    s = R * R - d2
    return -(4.0 / sigma) * s * math.exp(s * s / sigma) * diff


def laplacian(x: np.ndarray, R: float, sigma: float) -> np.ndarray:
    N = x.shape[0]
    L = np.zeros((N, N))
    for i in range(N):
        for j in range(i + 1, N):
            a = weight(x[i], x[j], R, sigma)
            L[i, j] -= a
            L[j, i] -= a
            L[i, i] += a
            L[j, j] += a
    return L


def eigenvalue_gradient(x: np.ndarray, R: float, sigma: float, v: np.ndarray) -> np.ndarray:
    """eq. (der_conn) for the eigenvector ``v``: ``∂λ/∂x``, shape (N, n)."""
    N = x.shape[0]
    g = np.zeros_like(x, dtype=float)
    for i in range(N):
        for j in range(N):
            if j != i:
                g[i] += weight_gradient(x[i], x[j], R, sigma) * (v[i] - v[j]) ** 2
    return g


def band_indices(vals: np.ndarray, eig_band: float, eig_max: int) -> list[int]:
    """Indices (into the ascending spectrum) of λ2 and the eigenvalues within ``eig_band`` of it."""
    lam2 = max(vals[1], 0.0)
    ks = [1]
    for k in range(2, len(vals)):
        if len(ks) < eig_max and vals[k] - lam2 <= eig_band:
            ks.append(k)
    return ks


def ldot_operator(x: np.ndarray, R: float, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """``(B, J)``: the incidence matrix B (N, P) of the pairs within R and J (P, N·n) with
    ``ȧ = J u`` (``ȧ_ab = ∂a_ab/∂x_a · (u_a − u_b)``), so ``L̇(u) = B diag(J u) Bᵀ``."""
    N, n = x.shape
    cols_B, rows_J = [], []
    for a in range(N):
        for b in range(a + 1, N):
            if (x[a] - x[b]) @ (x[a] - x[b]) <= R * R:
                e = np.zeros(N)
                e[a], e[b] = 1.0, -1.0
                g = weight_gradient(x[a], x[b], R, sigma)
                row = np.zeros(N * n)
                row[a * n : (a + 1) * n] = g
                row[b * n : (b + 1) * n] = -g
                cols_B.append(e)
                rows_J.append(row)
    B = np.array(cols_B).T if cols_B else np.zeros((N, 0))
    J = np.array(rows_J) if rows_J else np.zeros((0, N * n))
    return B, J


def lmi_linear_part(x: np.ndarray, R: float, sigma: float, V: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``Vᵀ L̇(u) V`` for a numeric ``u`` (N, n): the derivative of ``Vᵀ L(x + τu) V`` at τ = 0."""
    B, J = ldot_operator(x, R, sigma)
    return V.T @ B @ np.diag(J @ np.ravel(u)) @ B.T @ V


def pair_row(x: np.ndarray, i: int, j: int, sign: float) -> np.ndarray:
    """``g`` of the row ``sign·2(x_i − x_j)ᵀ(u_i − u_j)`` over the stacked input."""
    N, n = x.shape
    g = np.zeros(N * n)
    c = sign * 2.0 * (x[i] - x[j])
    g[i * n : (i + 1) * n] += c
    g[j * n : (j + 1) * n] -= c
    return g


@dataclass
class OracleStep:
    u: np.ndarray
    lambda2: float
    h: float
    status: str  # solved | relaxed | infeasible | off
    exact: bool  # the answer was polished and passed the KKT check (see polish, polish_kkt)
    eig_dim: int  # eigenvalues in the connectivity condition (LMI size, or rows)
    lmi: bool  # the eigenspace LMI is part of the QP
    slack: float = 0.0  # largest slack of the relaxed QP
    binding: dict[str, int] = field(default_factory=dict)  # binding rows per kind (+ "lmi", "speed")
    solver_status: str = ""


@dataclass
class _Problem:
    x: np.ndarray
    u_des: np.ndarray
    rows: list[tuple[str, np.ndarray, float]]  # (kind, g, b): g·u ≥ b
    V: np.ndarray | None  # eigenvectors of the LMI (None: no LMI)
    lmi_offset: np.ndarray | None  # α(λ_j − ε)
    R: float
    sigma: float
    u_max: float | None


def closest_on_segment(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The point of the segment [a, b] closest to q: bisection on the sign of the derivative of
    the convex ``t ↦ ‖q − a − t(b − a)‖²`` over [0, 1] (to machine precision in t)."""
    ab = b - a
    slope = lambda t: float(-2.0 * (q - a - t * ab) @ ab)  # noqa: E731
    if slope(0.0) >= 0.0:
        return a.copy()
    if slope(1.0) <= 0.0:
        return b.copy()
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if slope(mid) < 0.0:
            lo = mid
        else:
            hi = mid
    return a + 0.5 * (lo + hi) * ab


def build_problem(kind: str, R: float, x: np.ndarray, u_des: np.ndarray, p, initial_x=None, sigma=None,
                  obstacles=(), robot_radius: float = 0.0):
    """The rows (and LMI) of one step; returns (problem, λ2, eig_dim). ``obstacles``: (a, b, r)
    capsules."""
    x = np.asarray(x, dtype=float)
    N = x.shape[0]
    sigma = default_sigma(R) if sigma is None else sigma
    vals, vecs = np.linalg.eigh(laplacian(x, R, sigma))
    lam2 = max(float(vals[1]), 0.0)
    rows: list[tuple[str, np.ndarray, float]] = []
    V = offset = None
    eig_dim = 0
    if kind == "global":
        ks = band_indices(vals, p.eig_band, p.eig_max)
        if p.crossing == "none":
            ks = ks[:1]
        eig_dim = len(ks)
        lams = np.array([max(float(vals[k]), 0.0) for k in ks])
        if p.crossing == "lmi" and len(ks) >= 2:
            V = vecs[:, ks]
            offset = class_k(lams - p.eps, p.alpha, p.gain)
        else:
            for k, lam in zip(ks, lams):
                g = eigenvalue_gradient(x, R, sigma, vecs[:, k]).ravel()
                rows.append(("connectivity", g, -float(class_k(lam - p.eps, p.alpha, p.gain))))
    if kind == "local":
        x0 = np.asarray(initial_x, dtype=float)
        for i in range(N):
            for j in range(i + 1, N):
                if (x0[i] - x0[j]) @ (x0[i] - x0[j]) <= R * R:  # initial edge
                    h = R * R - (x[i] - x[j]) @ (x[i] - x[j])
                    rows.append(("local", pair_row(x, i, j, -1.0), -float(class_k(h, p.alpha, p.gain))))
    if p.d_min > 0:
        kc = p.gain if p.collision_gain is None else p.collision_gain
        for i in range(N):
            for j in range(i + 1, N):
                h = (x[i] - x[j]) @ (x[i] - x[j]) - p.d_min**2
                rows.append(("collision", pair_row(x, i, j, +1.0), -float(class_k(h, p.alpha, kc))))
    if kind != "off":
        kc = p.gain if p.collision_gain is None else p.collision_gain
        n = x.shape[1]
        for i in range(N):
            for a, b, r in obstacles:
                q = closest_on_segment(x[i], np.asarray(a, float), np.asarray(b, float))
                g = np.zeros(N * n)
                g[i * n:(i + 1) * n] = 2.0 * (x[i] - q)
                h = float((x[i] - q) @ (x[i] - q)) - (r + robot_radius) ** 2
                rows.append(("obstacle", g, -float(class_k(h, p.alpha, kc))))
    prob = _Problem(x, np.asarray(u_des, dtype=float), rows, V, offset, R, sigma, p.u_max)
    return prob, lam2, eig_dim


def _lmi_expression(prob: _Problem, u: cp.Variable):
    """``M(u) = Vᵀ L̇(u) V + diag(α(λ_j − ε))`` as a cvxpy expression (symmetrised)."""
    B, J = ldot_operator(prob.x, prob.R, prob.sigma)
    Ldot = B @ cp.diag(J @ u) @ B.T
    M = prob.V.T @ Ldot @ prob.V + np.diag(prob.lmi_offset)
    return 0.5 * (M + M.T)


def _solve(prob: _Problem, penalty: float | None):
    """Hard QP (``penalty`` None) or the relaxed QP; returns (status, u, soft-row slacks, LMI slack
    t, cvxpy status)."""
    N, n = prob.x.shape
    ud = prob.u_des.ravel()
    u = cp.Variable(N * n)
    cost = 0.5 * cp.sum_squares(u - ud)
    cons = []
    hard = [(g, b) for kind, g, b in prob.rows if kind in HARD]
    soft = [(g, b) for kind, g, b in prob.rows if kind not in HARD]
    if hard:
        cons.append(np.array([g for g, _ in hard]) @ u >= np.array([b for _, b in hard]))
    s = t = None
    if soft:
        G, b = np.array([g for g, _ in soft]), np.array([b for _, b in soft])
        if penalty is None:
            cons.append(G @ u >= b)
        else:
            s = cp.Variable(len(soft), nonneg=True)
            cons.append(G @ u + s >= b)
            cost = cost + penalty * (cp.sum(s) + 0.5 * cp.sum_squares(s))
    if prob.V is not None:
        M = _lmi_expression(prob, u)
        m = M.shape[0]
        if penalty is None:
            cons.append(M >> 0)
        else:
            t = cp.Variable(nonneg=True)
            cons.append(M + t * np.eye(m) >> 0)
            cost = cost + penalty * (t + 0.5 * cp.square(t))
    if prob.u_max is not None:
        cons += [cp.norm(u[i * n : (i + 1) * n]) <= prob.u_max for i in range(N)]
    qp = cp.Problem(cp.Minimize(cost), cons)
    for k, settings in enumerate(SETTINGS):
        try:
            with warnings.catch_warnings():  # "may be inaccurate": the polish decides (OracleStep.exact)
                warnings.simplefilter("ignore", UserWarning)
                qp.solve(solver=cp.CLARABEL, **settings)
            break
        except cp.error.SolverError:
            if k == len(SETTINGS) - 1:
                raise
    if qp.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return "infeasible", np.zeros(N * n), None, None, qp.status
    if qp.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise RuntimeError(f"oracle QP: cvxpy status {qp.status}")
    s_val = np.zeros(0) if s is None else np.maximum(np.asarray(s.value, dtype=float), 0.0)
    t_val = None if t is None else max(float(t.value), 0.0)
    status = "solved" if penalty is None else "relaxed"
    return status, np.asarray(u.value, dtype=float), s_val, t_val, qp.status


def project(A: np.ndarray, c: np.ndarray, z0: np.ndarray, w: np.ndarray | None = None):
    """``argmin ½ Σ w_k (z_k − z0_k)²  s.t.  A z = c`` and its multipliers ``μ`` (``z = z0 + W⁻¹Aᵀμ``),
    by least squares on ``A W^-½`` (no normal equations: ρ = 1e6 weights stay well conditioned)."""
    r = np.ones_like(z0) if w is None else 1.0 / np.sqrt(w)
    As = A * r
    y = np.linalg.lstsq(As, c - A @ z0, rcond=None)[0]  # the minimum-norm y = W^½ (z − z0)
    mu = np.linalg.lstsq(As.T, y, rcond=None)[0]
    return z0 + r * y, mu


def polish(G: np.ndarray, b: np.ndarray, z0: np.ndarray, z_ipm: np.ndarray, w: np.ndarray | None = None):
    """The exact optimum of ``min ½ Σ w_k (z_k − z0_k)² s.t. G z ≥ b`` near the interior-point
    answer ``z_ipm`` (``w``: positive weights, default 1): the rows binding at ``z_ipm`` as
    equalities (:func:`project`), kept only if the KKT conditions hold (every row feasible,
    ``μ ≥ 0``), which prove it optimal; None otherwise."""
    if G.shape[0] == 0:
        return z0.copy()
    act = G @ z_ipm - b <= 1e-7 * (1.0 + np.abs(b))
    z, mu = project(G[act], b[act], z0, w) if act.any() else (z0.copy(), np.zeros(0))
    feasible = np.all(G @ z - b >= -1e-11 * (1.0 + np.abs(b)))
    dual_ok = mu.size == 0 or np.all(mu >= -1e-9 * (1.0 + np.abs(mu).max()))
    return z if feasible and dual_ok else None


def _polish_step(prob: _Problem, u: np.ndarray, slack_vec: np.ndarray | None, penalty: float | None):
    """:func:`polish` of a QP with rows only: the hard QP over ``u``, or the relaxed QP over
    ``(u, s)`` with cost ``½‖u − u_des‖² + ρ Σ(s + ½s²) = ½‖u − u_des‖² + ½ρ‖s + 1‖² + const``."""
    N, n = prob.x.shape
    ud = prob.u_des.ravel()
    G = np.array([g for _, g, _ in prob.rows]).reshape(-1, N * n)
    b = np.array([b for _, _, b in prob.rows])
    if penalty is None:
        return polish(G, b, ud, u)
    soft = np.array([kind not in HARD for kind, _, _ in prob.rows], dtype=bool)
    S = np.zeros((len(prob.rows), int(soft.sum())))
    S[soft.nonzero()[0], np.arange(S.shape[1])] = 1.0  # g·u + s ≥ b on soft rows
    Gz = np.block([[G, S], [np.zeros((S.shape[1], N * n)), np.eye(S.shape[1])]])  # and s ≥ 0
    bz = np.concatenate([b, np.zeros(S.shape[1])])
    z0 = np.concatenate([ud, -np.ones(S.shape[1])])
    w = np.concatenate([np.ones(N * n), penalty * np.ones(S.shape[1])])
    z = polish(Gz, bz, z0, np.concatenate([u, slack_vec]), w)
    return None if z is None else z[: N * n]


def lmi_coefficients(prob: _Problem) -> np.ndarray:
    """``C[k] = Vᵀ L̇(e_k) V`` for every input coordinate k (``M(u) = Σ_k u_k C[k] + diag(α)``):
    with ``W = Vᵀ B``, ``Vᵀ B diag(J e_k) Bᵀ V = Σ_p J[p, k] W[:, p] W[:, p]ᵀ``."""
    B, J = ldot_operator(prob.x, prob.R, prob.sigma)
    W = prob.V.T @ B
    return np.einsum("ap,pk,bp->kab", W, J, W)


def kkt_newton(u0: np.ndarray, ud: np.ndarray, A: np.ndarray, c: np.ndarray, S: list[int], n: int,
               u_max: float | None, max_iter: int = 30):
    """Newton's method on the KKT equations of ``min ½‖u − ud‖²`` with the equalities ``A u = c``
    and the speed limits of the robots ``S`` binding (``‖u_i‖ = u_max``):

        u − ud − Aᵀν + Σ_{i∈S} γ_i P_iᵀ u_i = 0,   A u = c,   ½(‖u_i‖² − u_max²) = 0 (i ∈ S),

    from ``u0`` until the residual stops falling (round-off); returns (u, ν, γ) of the smallest
    residual, or None if that is above 1e-13. Without speed limits one step is the projection onto
    ``A u = c``."""
    nv, k, m = u0.size, A.shape[0], len(S)

    def speed_columns(u: np.ndarray) -> np.ndarray:  # column of robot i: P_iᵀ u_i
        Pu = np.zeros((nv, m))
        for col, i in enumerate(S):
            Pu[i * n : (i + 1) * n, col] = u[i * n : (i + 1) * n]
        return Pu

    u = u0.copy()
    mult = np.linalg.lstsq(np.hstack([-A.T, speed_columns(u)]), ud - u, rcond=None)[0]  # (ν, γ)
    best, prev = None, math.inf
    for _ in range(max_iter):
        Pu = speed_columns(u)
        F = np.concatenate([
            u - ud - A.T @ mult[:k] + Pu @ mult[k:],
            A @ u - c,
            0.5 * (Pu.T @ u - (u_max or 0.0) ** 2),  # ‖u_i‖² = u_iᵀu_i
        ])
        f = float(np.abs(F).max(initial=0.0))
        if best is None or f < best[0]:
            best = (f, u, mult)
        if f > 0.1 * prev or f == 0.0:  # no more (quadratic) progress: round-off reached
            break
        prev = f
        H = np.eye(nv)
        for col, i in enumerate(S):
            H[i * n : (i + 1) * n, i * n : (i + 1) * n] += mult[k + col] * np.eye(n)
        J = np.block([
            [H, -A.T, Pu],
            [A, np.zeros((k, k + m))],
            [Pu.T, np.zeros((m, k + m))],
        ])
        step = np.linalg.lstsq(J, -F, rcond=None)[0]
        u, mult = u + step[:nv], mult + step[nv:]
    f, u, mult = best
    return (u, mult[:k], mult[k:]) if f <= 1e-13 * (1.0 + np.abs(ud).max()) else None


def polish_kkt(prob: _Problem, u_ipm: np.ndarray, max_iter: int = 30) -> np.ndarray | None:
    """The exact optimum of the hard QP with the LMI and/or the speed limit near the
    interior-point answer ``u_ipm``, or None.

    Binding at ``u_ipm``: the rows (as equalities), the speed limits, and for the LMI the r
    eigenvalues of ``M(u)`` that vanish there, with eigenvectors ``Q``: ``Qᵀ M(u) Q = 0``. Solve
    those KKT equations (:func:`kkt_newton`), recompute ``Q`` from the new ``u``, repeat to a fixed
    point. Kept only if the KKT conditions hold there (stationarity holds by construction, with the
    LMI's multiplier ``Z = Q Λ Qᵀ``): ``Λ ⪰ 0``, ``M(u) ⪰ 0``, ``Qᵀ M(u) Q = 0``, every row and
    speed limit satisfied, row and speed multipliers ≥ 0 — which prove it optimal."""
    N, n = prob.x.shape
    ud = prob.u_des.ravel()
    G = np.array([g for _, g, _ in prob.rows]).reshape(-1, N * n)
    b = np.array([b for _, _, b in prob.rows])
    act = G @ u_ipm - b <= 1e-7 * (1.0 + np.abs(b))
    S = []
    if prob.u_max is not None:
        S = [i for i in range(N) if np.linalg.norm(u_ipm[i * n : (i + 1) * n]) >= prob.u_max * (1.0 - 1e-7)]
    r, scale, pairs = 0, 1.0, []
    if prob.V is not None:
        C = lmi_coefficients(prob)
        D = np.diag(prob.lmi_offset)
        scale = 1.0 + float(np.abs(prob.lmi_offset).max()) + float(np.abs(C).max()) * (1.0 + np.abs(ud).max())
        r = int(np.sum(np.linalg.eigvalsh(np.tensordot(u_ipm, C, axes=1) + D) <= 1e-7 * scale))
        pairs = [(a, c) for a in range(r) for c in range(a, r)]
    u = u_ipm
    Q = np.zeros((N, 0))
    for _ in range(max_iter):
        face, rhs = np.zeros((0, N * n)), np.zeros(0)
        if r:
            Q = np.linalg.eigh(np.tensordot(u, C, axes=1) + D)[1][:, :r]
            face = np.array([np.einsum("i,kij,j->k", Q[:, a], C, Q[:, c]) for a, c in pairs])
            rhs = np.array([-(Q[:, a] @ D @ Q[:, c]) for a, c in pairs])
        out = kkt_newton(u, ud, np.vstack([face, G[act]]), np.concatenate([rhs, b[act]]), S, n, prob.u_max)
        if out is None:
            return None
        step = np.abs(out[0] - u).max()
        u, nu, gam = out
        if not r or step <= 1e-12 * (1.0 + np.abs(ud).max()):  # a fixed point: Q spans the kernel of M(u)
            break
    else:
        return None
    mu = nu[len(pairs) :]
    ok = (
        np.all(G @ u - b >= -1e-11 * (1.0 + np.abs(b)))
        and (mu.size == 0 or np.all(mu >= -1e-9 * (1.0 + np.abs(mu).max())))
        and (gam.size == 0 or np.all(gam >= -1e-9 * (1.0 + np.abs(gam).max())))
        and (prob.u_max is None or np.all(np.linalg.norm(u.reshape(N, n), axis=1) <= prob.u_max * (1.0 + 1e-13)))
    )
    if prob.V is not None:
        Lam = np.zeros((r, r))
        for (a, c), v in zip(pairs, nu[: len(pairs)]):
            Lam[a, c] = Lam[c, a] = v if a == c else 0.5 * v  # q_aᵀ C q_c = ⟨C, (q_a q_cᵀ + q_c q_aᵀ)/2⟩
        M = np.tensordot(u, C, axes=1) + D
        ok = ok and np.linalg.eigvalsh(M)[0] >= -1e-12 * scale
        ok = ok and (r == 0 or (np.linalg.eigvalsh(Lam)[0] >= -1e-9 * (1.0 + np.abs(Lam).max())
                                and np.abs(Q.T @ M @ Q).max() <= 1e-12 * scale))
    return u if ok else None


def _binding(prob: _Problem, u: np.ndarray) -> dict[str, int]:
    out: dict[str, int] = {}
    for kind, g, b in prob.rows:
        if g @ u - b <= BINDING_RTOL * (1.0 + abs(b)):
            out[kind] = out.get(kind, 0) + 1
    if prob.V is not None:
        Mv = lmi_linear_part(prob.x, prob.R, prob.sigma, prob.V, u.reshape(prob.x.shape)) + np.diag(prob.lmi_offset)
        if np.linalg.eigvalsh(0.5 * (Mv + Mv.T))[0] <= BINDING_RTOL * (1.0 + np.abs(prob.lmi_offset).max()):
            out["lmi"] = 1
    if prob.u_max is not None:
        sp = np.linalg.norm(u.reshape(prob.x.shape), axis=1)
        out["speed"] = int(np.sum(sp >= prob.u_max * (1.0 - BINDING_RTOL)))
    return {k: v for k, v in out.items() if v}


def oracle_step(kind: str, R: float, x, u_des, params, initial_x=None, sigma=None, obstacles=(),
                robot_radius: float = 0.0) -> OracleStep:
    """One filter step. ``params``: any object with the fields of ``FilterParams`` (eps, gain,
    alpha, d_min, collision_gain, u_max, infeasible, slack_penalty, eig_band, eig_max, crossing);
    ``initial_x`` fixes the local kind's edges."""
    prob, lam2, eig_dim = build_problem(kind, R, x, u_des, params, initial_x, sigma, obstacles, robot_radius)
    h = lam2 - params.eps
    N, n = prob.x.shape
    shape = (N, n)
    if kind == "off":
        return OracleStep(prob.u_des.copy(), lam2, h, "off", True, 0, False)
    penalty = None
    status, u, s, t, sstat = _solve(prob, None)
    if status == "infeasible" and params.infeasible == "relax":
        penalty = params.slack_penalty
        status, u, s, t, sstat = _solve(prob, penalty)
    u_exact = None
    if status == "solved" and (prob.V is not None or prob.u_max is not None):
        u_exact = polish_kkt(prob, u)
    elif status != "infeasible" and prob.V is None and prob.u_max is None:
        u_exact = _polish_step(prob, u, s, penalty)
    exact = u_exact is not None
    if exact:
        u = u_exact
        if penalty is not None:  # the slacks of the exact u: s = max(b − g·u, 0) on the soft rows
            s = np.array([max(b - g @ u, 0.0) for k_, g, b in prob.rows if k_ not in HARD])
    slack = max([*(s if s is not None else []), *([t] if t is not None else [])], default=0.0)
    binding = _binding(prob, u) if status in ("solved", "relaxed") else {}
    return OracleStep(u.reshape(shape), lam2, h, status, exact, eig_dim, prob.V is not None, float(slack), binding, sstat)
