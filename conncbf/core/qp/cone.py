"""The conic part of eq. (qp) for the exact backends: one cone block ``s(u) = F u + f ∈ K`` (SOC(3)
or a PSD triangle: the eigenspace LMI) on top of any exact rows solver.

The QP ends in one of three ways, tried in turn (:func:`cone_qp`): the cone does not bind (the
rows alone); the apex ``s(u*) = 0`` (equality rows, optimal when their multiplier lies in the
cone); or, for SOC(3), the boundary, found by a bracketed root over the angle of the separating
cut (:func:`_boundary`). Each solve is certified by the rows solver; None means "not certified"
and the strategy table moves on (:data:`conncbf.core.qp.STRATEGIES`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.linalg.lapack as lapack

from conncbf.core.qp.problem import QPProblem

_potrf, _potrs, _syev, _trtrs = lapack.dpotrf, lapack.dpotrs, lapack.dsyev, lapack.dtrtrs

#: a certified answer: ``u``, the rows' multipliers, ``A u − b``, and the solves it took
Answer = tuple[np.ndarray, np.ndarray, np.ndarray, int]

#: ``solve_rows(E, e, n_eq)``: the QP with the extra rows ``E u ≥ e`` (the first ``n_eq`` of them
#: equalities) before the problem's rows; ``u``, the multipliers of all rows (extra first) and the
#: residual of the problem's rows, every row certified, or None
RowsSolver = Callable[[np.ndarray, np.ndarray, int], "tuple[np.ndarray, np.ndarray, np.ndarray] | None"]


#: secant steps on the cut angle before giving up
MAX_ANGLE_STEPS = 40
#: the cut angle counts as converged when |g(θ)| ≤ ANGLE_TOL (radians)
ANGLE_TOL = 1e-13


def cone_applies(problem: QPProblem) -> bool:
    """At most one cone block: SOC(3) or a PSD triangle (a PSD cone is certified when it does not
    bind or binds at its apex ``M(u) = 0``)."""
    cones = problem.cones
    return not cones or (len(cones) == 1 and (cones[0].cone == "psd" or cones[0].F.shape[0] == 3))


def _soc_margin(s: np.ndarray) -> float:
    """``s0 − ‖(s1, s2)‖`` (≥ 0 inside SOC(3))."""
    return float(s[0]) - math.hypot(float(s[1]), float(s[2]))


def _psd_margin(s: np.ndarray, size: int) -> float:
    """``λ_min`` of the symmetric matrix whose scaled triangle (Clarabel's ``PSDTriangleConeT``:
    upper triangle by columns, off-diagonal × √2) is ``s``."""
    r, c = np.triu_indices(size)
    order = np.lexsort((r, c))  # column by column, as svec
    r, c = r[order], c[order]
    S = np.zeros((size, size))
    S[r, c] = np.where(r == c, s, s / math.sqrt(2.0))
    S[c, r] = S[r, c]
    return float(np.linalg.eigvalsh(S)[0])


def cone_qp(problem: QPProblem, solve_rows: RowsSolver, apex_first: bool = True) -> Answer | None:
    """Rows plus the cone block ``s(u) = F u + f ∈ K`` (SOC(3) or PSD triangle): the apex
    ``s(u) = 0`` (equality rows ``F u = −f`` with free multipliers ``y``) when ``y ∈ K`` (then
    ``s = 0 ∈ K``, ``y ∈ K* = K`` (both self-dual in the scaled triangle's inner product),
    ``yᵀs = 0``: the KKT conditions); else the rows alone when ``s(u)`` lies in the cone; else, for
    SOC(3), the boundary by the cut angle (module docstring). Each solve is certified by
    ``solve_rows``. ``apex_first=False`` tries the rows alone first (large problems, where a solve
    costs milliseconds and the cone is often slack: the benchmark's N = 1000 crossing states)."""
    cone = problem.cones[0]
    nv = problem.ud.size
    F, f = cone.F, np.asarray(cone.f, dtype=float)
    k = F.shape[0]
    margin = _soc_margin if cone.cone == "soc" else lambda v: _psd_margin(v, cone.size)
    cfeas = problem.tol * (1.0 + float(np.abs(f).max()))
    if problem.m == 0 and cone.cone == "soc" and (out := soc_projection(problem.ud, F, f, cfeas)) is not None:
        return out

    def at_apex(solves: int) -> Answer | None:
        apex = solve_rows(F, -f, k)
        if apex is None:
            return None
        u, lam, r = apex
        y = lam[:k]
        if margin(y) >= -cfeas * (1.0 + float(np.abs(y).max())) and float(np.abs(F @ u + f).max()) <= cfeas:
            return u, lam[k:], r, solves
        return None

    if apex_first and (out := at_apex(1)) is not None:
        return out
    first = solve_rows(np.zeros((0, nv)), np.zeros(0), 0)
    if first is None:
        return None
    if margin(F @ first[0] + f) >= -cfeas:  # the cone does not bind
        return first[0], first[1], first[2], 2
    if not apex_first and (out := at_apex(2)) is not None:
        return out
    if cone.cone != "soc":
        return None  # a PSD cone binding off its apex: Clarabel
    return _boundary(F, f, cfeas, first[0], solve_rows)


def soc_projection(ud: np.ndarray, F: np.ndarray, f: np.ndarray, cfeas: float) -> Answer | None:
    """``argmin ½‖u − u_des‖²`` s.t. ``s = F u + f ∈ SOC(3)`` (the cone alone, no rows), certified,
    or None (rank-deficient F, or an answer that fails its KKT check).

    KKT: ``u = u_des + Fᵀz``, ``z ∈ K``, ``s ∈ K``, ``zᵀs = 0``. With ``s_d = F u_des + f``,
    ``s = s_d + G z``, ``G = F Fᵀ = L Lᵀ``. Either ``s_d ∈ K`` (u = u_des); or the apex ``s = 0``,
    ``z = −G⁻¹ s_d ∈ K``; or both on the boundary with ``z = μ J s``, ``J = diag(1, −1, −1)``,
    ``μ > 0``: then ``s = L w``, ``w = (I − μB)⁻¹ L⁻¹ s_d`` with ``B = Lᵀ J L = Q diag(β) Qᵀ``
    (inertia (1, 2): one ``β₊ > 0``), and ``s`` on the boundary reads
    ``φ(μ) = sᵀ J s = Σ_k β_k c_k² / (1 − μ β_k)² = 0``, ``c = Qᵀ L⁻¹ s_d``. On ``(0, 1/β₊)`` φ
    increases strictly (each term's derivative is ``2β_k² c_k²/(1 − μβ_k)³ > 0`` there), so with
    ``φ(0) = s_dᵀ J s_d < 0`` it has one root there; beyond the pole it falls from +∞ towards
    0 with the sign of ``Σ c_k²/β_k``, and a sign change is bracketed by doubling. Each root is
    found by safeguarded Newton steps and kept only when the KKT conditions hold (``s, z ∈ K``,
    ``zᵀs = 0``; stationarity holds by construction): the problem is convex, so a KKT point is
    its optimum."""
    sd = F @ ud + f
    if _soc_margin(sd) >= -cfeas:
        return ud.copy(), np.zeros(0), np.zeros(0), 1
    # 3 × 3 LAPACK calls without numpy.linalg's wrappers (a few µs instead of ~10 each)
    L, info = _potrf(F @ F.T, lower=1, clean=1)
    if info != 0:
        return None  # F rank-deficient
    z, info = _potrs(L, sd, lower=1)
    z = -z  # the apex: s = 0, z = −G⁻¹ s_d
    if info == 0 and _soc_margin(z) >= -cfeas * (1.0 + float(np.abs(z).max())):
        return ud + F.T @ z, np.zeros(0), np.zeros(0), 1
    J = np.array([1.0, -1.0, -1.0])
    beta, Q, info = _syev(L.T @ (J[:, None] * L))
    if info != 0:
        return None
    wd, info = _trtrs(L, sd, lower=1)
    c = Q.T @ wd
    bl, cl = beta.tolist(), (c * c).tolist()
    bp = max(bl)
    if not bp > 0.0:
        return None

    (b0, b1, b2), (c0, c1, c2) = bl, cl

    def phi(mu: float) -> float:
        t0, t1, t2 = 1.0 - mu * b0, 1.0 - mu * b1, 1.0 - mu * b2
        return b0 * c0 / (t0 * t0) + b1 * c1 / (t1 * t1) + b2 * c2 / (t2 * t2)

    def dphi(mu: float) -> float:
        t0, t1, t2 = 1.0 - mu * b0, 1.0 - mu * b1, 1.0 - mu * b2
        return 2.0 * (b0 * b0 * c0 / (t0 * t0 * t0) + b1 * b1 * c1 / (t1 * t1 * t1) + b2 * b2 * c2 / (t2 * t2 * t2))

    def root(lo: float, hi: float) -> float:
        """The root of φ in the bracket ``(lo, hi)`` (a sign change): Newton steps, a bisection
        step whenever Newton would leave the bracket; to ``|Δμ| ≤ 1e-15·μ``."""
        neg_lo = phi(lo) < 0.0
        mu = 0.5 * (lo + hi)
        for _ in range(100):
            v = phi(mu)
            if v == 0.0:
                return mu
            if (v < 0.0) == neg_lo:
                lo = mu
            else:
                hi = mu
            d = dphi(mu)
            nxt = mu - v / d if d != 0.0 else 0.5 * (lo + hi)
            if not lo < nxt < hi:
                nxt = 0.5 * (lo + hi)
            if abs(nxt - mu) <= 1e-15 * abs(mu) or not lo < 0.5 * (lo + hi) < hi:
                return nxt
            mu = nxt
        return mu

    def answer(mu: float) -> Answer | None:
        w = Q @ (c / (1.0 - mu * beta))
        z = mu * J * (L @ w)
        u = ud + F.T @ z
        s_u = F @ u + f
        zmax = 1.0 + float(np.abs(z).max())
        if _soc_margin(s_u) < -cfeas or _soc_margin(z) < -cfeas * zmax or \
                abs(float(z @ s_u)) > cfeas * zmax * (1.0 + float(np.abs(s_u).max())):
            return None
        return u, np.zeros(0), np.zeros(0), 1

    pole = 1.0 / bp
    if phi(0.0) < 0.0 and (out := answer(root(0.0, pole))) is not None:
        return out
    # beyond the pole φ starts at +∞; it ends with the sign of Σ c_k²/β_k as μ → ∞
    a = pole * (1.0 + 1e-12)
    b = 2.0 * pole
    for _ in range(80):
        if phi(b) < 0.0:
            return answer(root(a, b))
        a, b = b, 2.0 * b
    return None


def _boundary(F: np.ndarray, f: np.ndarray, cfeas: float, u0: np.ndarray, solve_rows: RowsSolver) -> Answer | None:
    """``s(u*)`` on the cone's boundary: the cut ``eᵀs(u) ≥ 0``, ``e = (1, −cos θ, −sin θ)``, with θ
    the root of ``g(θ) = angle((s1, s2)(u_θ)) − θ``: fixed-point steps ``θ ← θ + g`` until g
    changes sign, then a bracketing secant (Illinois) that cannot leave the bracket."""

    def at(theta: float) -> tuple[float, tuple[np.ndarray, np.ndarray, np.ndarray], bool] | None:
        e = np.array([1.0, -math.cos(theta), -math.sin(theta)])
        out = solve_rows((e @ F)[None, :], np.array([-(e @ f)]), 0)
        if out is None:
            return None
        su = F @ out[0] + f
        rho = math.hypot(su[1], su[2])
        if rho <= 1e-9 * (1.0 + float(np.abs(su).max())):
            return None  # near the apex the angle is undefined: leave it to Clarabel
        g = math.remainder(math.atan2(su[2], su[1]) - theta, 2.0 * math.pi)
        done = abs(g) <= ANGLE_TOL or (out[1][0] == 0.0 and su[0] - rho >= -cfeas)
        return g, out, done

    def finish(out: tuple[np.ndarray, np.ndarray, np.ndarray], steps: int) -> Answer | None:
        u, lam, r = out
        return None if _soc_margin(F @ u + f) < -cfeas else (u, lam[1:], r, steps + 2)  # + apex, rows

    s0 = F @ u0 + f
    ta = math.atan2(s0[2], s0[1])  # the cut separating u0
    res = at(ta)
    if res is None:
        return None
    ga = res[0]
    if res[2]:
        return finish(res[1], 1)
    tb = ta + ga
    bracket: tuple[float, float] | None = None  # the end (θ, g) opposite the latest point
    for step in range(2, MAX_ANGLE_STEPS + 1):
        res = at(tb)
        if res is None:
            return None
        gb, out, done = res
        if done:
            return finish(out, step)
        if bracket is None:
            if (ga > 0) == (gb > 0):  # no sign change yet: another fixed-point step
                ta, ga, tb = tb, gb, tb + gb
                continue
            bracket = (ta, ga)
        elif (gb > 0) != (ga > 0):
            bracket = (ta, ga)  # the root lies between the last two points
        else:
            bracket = (bracket[0], 0.5 * bracket[1])  # Illinois: the kept end's value halved
        t0, g0 = bracket
        if abs(tb - t0) <= 1e-15 * (1.0 + abs(tb)):
            return None
        ta, ga = tb, gb
        tb = tb - gb * (tb - t0) / (gb - g0)  # secant between the bracket ends
    return None


