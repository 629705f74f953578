"""Backend ``dense``: exact solution of small instances of eq. (qp) through their dual, in NumPy.

The QP ``min ½‖u − u_des‖²  s.t.  A u ≥ b`` (A: the m stacked CBF rows, dense) has the dual

    min_{λ ≥ 0}  ½ λᵀ(A Aᵀ)λ − (b − A u_des)ᵀλ,        u = u_des + Aᵀλ              (dual)

(KKT of eq. (qp): stationarity holds by construction, ``A u − b = (AAᵀ)λ − (b − Au_des)`` is the
dual's gradient). (dual) is a bound-constrained convex QP on an m × m Gram matrix, solved exactly
by the Lawson–Hanson active-set method (Lawson & Hanson 1974, ch. 23; in the normal-equation form
of Bro & de Jong 1997): the passive rows are held with equality, the most violated row enters,
a row whose multiplier would turn negative leaves on the segment back to a feasible λ. It
terminates finitely with linearly independent passive rows; dependent rows, an ill-conditioned
Gram block or the iteration limit return None (the caller falls back to Clarabel, which also
detects infeasibility and relaxes).

A second-order cone block ``s(u) = F u + f ∈ SOC(3)`` (the m = 2 eigenspace LMI of
:func:`conncbf.core.control.safety_filter.lmi_block`: ``s0 ≥ ‖(s1, s2)‖``) is the intersection of
the half-spaces ``s0 − w·(s1, s2) ≥ 0`` over unit ``w = (cos θ, sin θ)``. For one ``θ`` that cut is a
relaxation; its exact solution ``u_θ`` is feasible, hence optimal, when the cone holds at
``u_θ``. At the optimum the binding cut is the one along ``(s1, s2)(u*)``, so θ solves
``g(θ) = angle((s1, s2)(u_θ)) − θ = 0``, found by the secant method (fixed-point first step).

Every answer is certified on every row before it is returned: ``λ ≥ 0``, ``A u − b ≥ −tol(1+|b|)``,
passive rows tight to that tolerance, and for a cone ``s0 − ‖(s1, s2)‖ ≥ −tol(1 + ‖f‖∞)`` with the
angle converged to :data:`ANGLE_TOL`; ``residual`` is ``A u − b`` over all rows.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from conncbf.core.qp.problem import QPProblem, QPStatus, Solution

_INF = 1e30  # DAQP's "no bound"

#: a certified answer: ``u``, the rows' multipliers, ``A u − b``, and the solves it took
Answer = tuple[np.ndarray, np.ndarray, np.ndarray, int]

#: most rows (plus one cut) the dense path takes; larger problems go to Clarabel
MAX_ROWS = 48
#: most inputs (N·n) of the dense path
MAX_VARS = 400
#: Lawson–Hanson rounds (entering rows) before giving up
MAX_ROUNDS = 200
#: secant steps on the cut angle before giving up
MAX_ANGLE_STEPS = 40
#: the cut angle counts as converged when |g(θ)| ≤ ANGLE_TOL (radians)
ANGLE_TOL = 1e-13


def applies(problem: QPProblem) -> bool:
    """No speed limit, at most :data:`MAX_ROWS` rows and :data:`MAX_VARS` inputs, and no cone
    block other than one second-order cone of dimension 3."""
    if problem.u_max is not None or problem.m > MAX_ROWS or problem.ud.size > MAX_VARS:
        return False
    cones = problem.cones
    return not cones or (len(cones) == 1 and cones[0].cone == "soc" and cones[0].F.shape[0] == 3)


@functools.lru_cache(maxsize=64)
def _bounds(k: int, free: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """DAQP's empty general-constraint matrix and the bounds ``λ_i ≥ 0`` (``i ≥ free``; cached,
    DAQP only reads them)."""
    lo = np.zeros(k)
    lo[:free] = -_INF
    return np.zeros((0, k)), np.full(k, _INF), lo


def nonnegative_qp(H: np.ndarray, c: np.ndarray, feas: np.ndarray, free: int = 0) -> np.ndarray | None:
    """``argmin ½λᵀHλ − cᵀλ`` over ``λ_i ≥ 0`` for ``i ≥ free`` (the first ``free`` entries are the
    multipliers of equality rows, unconstrained), or None.

    Solved by DAQP (a dual active-set method, exact up to round-off) with simple bounds only.
    ``w = c − Hλ`` is minus the primal residual of each row (``feas``: its tolerance). Round-off
    multipliers DAQP leaves on rows satisfied strictly (``w < −feas``; 1e-31 seen) are cleared,
    larger ones are not accepted; the caller certifies the KKT conditions on the primal rows."""
    import daqp  # loaded on first use

    k = c.size
    A0, hi, lo = _bounds(k, free)
    lam, _, flag, _ = daqp.solve(H, -c, A0, hi, lo, primal_tol=1e-14, iter_limit=50 * (k + 10))
    if int(flag) != 1:
        return None
    lam = np.asarray(lam, dtype=float)
    if free:
        lb = lam[free:]
        np.maximum(lb, 0.0, out=lb)
        slack = (c[free:] - H[free:] @ lam) < -feas[free:]
    else:
        np.maximum(lam, 0.0, out=lam)
        lb = lam
        slack = (c - H @ lam) < -feas
    if slack.any():
        if lb[slack].max() > 1e-12 * (1.0 + float(lb.max())):
            return None
        lb[slack] = 0.0
    return lam


@functools.lru_cache(maxsize=16)
def _identity(n: int) -> np.ndarray:
    """The primal Hessian ``I`` (cached; DAQP only reads it)."""
    return np.eye(n)


def _multipliers(
    ud: np.ndarray, Ab: np.ndarray, b: np.ndarray, H: np.ndarray, c: np.ndarray, feas: np.ndarray, free: int = 0
) -> np.ndarray | None:
    """The multipliers ``λ`` of the rows ``Ab u ≥ b`` (the first ``free`` ones equalities) at the
    optimum, ``u = u_des + Abᵀλ``: from (dual) when the Gram matrix can be positive definite
    (no more rows than inputs), else, or when that is not certified, from the primal QP
    (``H = I``; DAQP's multipliers of lower bounds are ``−λ``), or None."""
    import daqp  # loaded on first use

    k, nv = Ab.shape
    if k <= nv:
        lam = nonnegative_qp(H, c, feas, free)
        if lam is not None:
            return lam
    sense = np.zeros(k, dtype=np.int32)
    sense[:free] = 5  # DAQP: equality
    _, _, flag, info = daqp.solve(
        _identity(nv), -ud, Ab, np.where(sense == 5, b, _INF), b, sense, primal_tol=1e-14, iter_limit=50 * (k + nv)
    )
    if int(flag) != 1:
        return None
    lam = -np.asarray(info["lam"], dtype=float)
    lam[free:] = np.maximum(lam[free:], 0.0)
    return lam


def _certified_rows(A: np.ndarray, b: np.ndarray, u: np.ndarray, lam: np.ndarray, feas: np.ndarray) -> np.ndarray | None:
    """``A u − b`` when ``λ ≥ 0``, every row holds to ``feas`` and rows with ``λ > 0`` are tight
    (the KKT conditions of eq. (qp) at ``u = u_des + Aᵀλ``), else None."""
    r = A @ u - b
    if not r.size:
        return r
    if (r + feas).min() < 0.0 or lam.min() < 0.0:
        return None
    on = lam > 0
    if on.any() and (np.abs(r[on]) - feas[on]).max() > 0.0:
        return None
    return r


def _dense_rows(problem: QPProblem) -> np.ndarray:
    G = problem.rows
    flat = G.rows * G.n_vars + G.cols
    return np.bincount(flat, weights=G.vals, minlength=G.m * G.n_vars).reshape(G.m, G.n_vars)


def _solve_linear(
    ud: np.ndarray, A: np.ndarray, b: np.ndarray, feas: np.ndarray, H: np.ndarray, c: np.ndarray
) -> Answer | None:
    """The rows alone: ``H = AAᵀ``, ``c = b − A u_des`` (dual)."""
    if A.shape[0] == 0:
        return ud.copy(), np.zeros(0), np.zeros(0), 0
    lam = _multipliers(ud, A, b, H, c, feas)
    if lam is None:
        return None
    u = ud + A.T @ lam
    r = _certified_rows(A, b, u, lam, feas)
    return None if r is None else (u, lam, r, 1)


def _soc_margin(s: np.ndarray) -> float:
    """``s0 − ‖(s1, s2)‖`` (≥ 0 inside SOC(3))."""
    return float(s[0]) - math.hypot(float(s[1]), float(s[2]))


def _solve_soc(problem: QPProblem, A: np.ndarray, b: np.ndarray, feas: np.ndarray) -> Answer | None:
    """Linear rows plus ``s(u) = F u + f ∈ SOC(3)``: the rows alone; else the apex ``s(u) = 0``
    (three equality rows with free multipliers ``y``, optimal when ``y ∈ SOC``: then ``s = 0 ∈ K``,
    ``y ∈ K* = K``, ``yᵀs = 0``); else the boundary by the cut angle (module docstring)."""
    cone = problem.cones[0]
    ud = problem.ud
    F, f = cone.F, np.asarray(cone.f, dtype=float)
    cfeas = problem.tol * (1.0 + float(np.abs(f).max()))
    m = A.shape[0]
    Ab = np.concatenate([F, A]) if m else F
    Hb = Ab @ Ab.T  # [[FFᵀ, FAᵀ], [AFᵀ, AAᵀ]]
    s_ud = F @ ud + f
    cb = np.concatenate([-s_ud, b - A @ ud]) if m else -s_ud
    first = _solve_linear(ud, A, b, feas, np.ascontiguousarray(Hb[3:, 3:]), cb[3:])
    if first is None:
        return None
    if _soc_margin(F @ first[0] + f) >= -cfeas:  # the cone does not bind
        return first
    fb = np.concatenate([np.full(3, cfeas), feas])
    lam = _multipliers(ud, Ab, np.concatenate([-f, b]), Hb, cb, fb, free=3)
    if lam is not None:
        y = lam[:3]
        if _soc_margin(y) >= -cfeas * (1.0 + abs(float(y[0]))):
            u = ud + Ab.T @ lam
            r = _certified_rows(A, b, u, lam[3:], feas)
            if r is not None and float(np.abs(F @ u + f).max()) <= cfeas:
                return u, lam[3:], r, 2
    return _boundary(problem, A, b, feas, F, f, Hb, cb, cfeas, first[0])


def _boundary(
    problem: QPProblem,
    A: np.ndarray,
    b: np.ndarray,
    feas: np.ndarray,
    F: np.ndarray,
    f: np.ndarray,
    Hb: np.ndarray,
    cb: np.ndarray,
    cfeas: float,
    u0: np.ndarray,
) -> Answer | None:
    """``s(u*)`` on the cone's boundary: the cut ``eᵀs(u) ≥ 0``, ``e = (1, −cos θ, −sin θ)``, with θ
    the root of ``g(θ) = angle((s1, s2)(u_θ)) − θ`` (secant; fixed-point first step)."""
    ud = problem.ud
    m = A.shape[0]
    FFt, FAt = Hb[:3, :3], Hb[:3, 3:]
    s_ud = -cb[:3]
    H = np.empty((m + 1, m + 1))
    H[:m, :m] = Hb[3:, 3:]
    c = np.empty(m + 1)
    c[:m] = cb[3:]
    fe = np.append(feas, cfeas)
    s0 = F @ u0 + f

    def at(theta: float) -> tuple[float, np.ndarray, np.ndarray, bool] | None:
        """Cut θ: its solution's ``(g, e, λ)`` and whether ``u_θ`` is already certified optimal."""
        e = np.array([1.0, -math.cos(theta), -math.sin(theta)])
        col = e @ FAt
        H[:m, m] = col
        H[m, :m] = col
        H[m, m] = e @ FFt @ e
        c[m] = -(e @ s_ud)
        lam = _multipliers(ud, np.vstack([A, e @ F]), np.append(b, -(e @ f)), H, c, fe)
        if lam is None:
            return None
        su = s_ud + FAt @ lam[:m] + lam[m] * (FFt @ e)
        rho = math.hypot(su[1], su[2])
        if rho <= 1e-9 * (1.0 + float(np.abs(su).max())):
            return None  # near the apex the angle is undefined: leave it to Clarabel
        g = math.remainder(math.atan2(su[2], su[1]) - theta, 2.0 * math.pi)
        done = abs(g) <= ANGLE_TOL or (lam[m] == 0.0 and su[0] - rho >= -cfeas)
        return g, e, lam, done

    def finish(e: np.ndarray, lam: np.ndarray, steps: int) -> Answer | None:
        u = ud + A.T @ lam[:m] + lam[m] * (e @ F)
        r = _certified_rows(A, b, u, lam[:m], feas)
        if r is None or _soc_margin(F @ u + f) < -cfeas:
            return None
        return u, lam[:m], r, steps + 2

    # root of g: fixed-point steps θ ← θ + g until g changes sign, then a bracketing secant
    # (Illinois) that cannot leave the bracket
    ta = math.atan2(s0[2], s0[1])  # the cut separating u0
    out = at(ta)
    if out is None:
        return None
    ga = out[0]
    if out[3]:
        return finish(out[1], out[2], 1)
    tb = ta + ga
    bracket: tuple[float, float] | None = None  # the end (θ, g) opposite the latest point
    for step in range(2, MAX_ANGLE_STEPS + 1):
        out = at(tb)
        if out is None:
            return None
        gb, e, lam, done = out
        if done:
            return finish(e, lam, step)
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


def solve(problem: QPProblem) -> Solution:
    """The hard QP by the dense dual (and the SOC cone's apex or cut angle); status failed
    (``solver_status="DenseUncertified"``) when it cannot certify the optimum."""
    t0 = time.perf_counter()
    A = _dense_rows(problem)
    b = problem.rows.b
    feas = problem.tol * (1.0 + np.abs(b))
    if problem.cones:
        out = _solve_soc(problem, A, b, feas)
    else:
        out = _solve_linear(problem.ud, A, b, feas, A @ A.T, b - A @ problem.ud)
    dt = time.perf_counter() - t0
    if out is None:
        return Solution(problem.ud.copy(), np.zeros(problem.m), QPStatus.FAILED, "DenseUncertified", 0, dt)
    u, lam, r, it = out
    return Solution(u, lam, QPStatus.SOLVED, "DenseSolved", it, dt, slack=np.zeros(0), residual=r)
