"""Robot motion models: the single integrator of the paper and the differential-drive unicycle.

The filter (:class:`~conncbf.core.control.SafetyFilter`) always acts on an (N, n) array of
*points* with ``ṗ_i = u_i`` (eq. sinint), so every CBF row of :mod:`conncbf.core.cbf` applies
unchanged. A motion model says what the points of a robot state are, how a state moves under a
point input held for one step, and which input rows its actuators impose.

* :class:`SingleIntegrator` (the paper, eq. sinint): the state is the points, ``x⁺ = x + dt·u``,
  no limit rows.
* :class:`Unicycle` (beyond the paper): state ``(x, y, θ)`` per robot, inputs ``(v, ω)``,
  ``ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω``. The filter acts on the look-ahead point
  ``p = (x, y) + l (cos θ, sin θ)`` (the near-identity map of the Robotarium's barrier
  certificates; Wilson et al., "The Robotarium", IEEE Control Systems 2020, Sec. "Barrier
  certificates"), whose velocity is

      ṗ = v (cos θ, sin θ) + l ω (−sin θ, cos θ) =: T(θ) (v, l ω),

  ``T(θ)`` a rotation, so a point input ``u`` is realised exactly by
  ``v = (cos θ, sin θ)·u``, ``ω = (−sin θ, cos θ)·u / l`` (:meth:`Unicycle.to_robot`).
  Each step holds ``(v, ω)`` constant over ``dt`` and integrates the arc in closed form
  (:meth:`Unicycle.advance`); the point then does not move exactly by ``dt·u``, which is why the
  filter's sampled-data check evaluates :meth:`next_points`, the actual next point.

Actuator limits are linear in ``u`` at a fixed heading (the map is linear in ``u``), so they are
hard rows ``G u ≥ b`` of kind ``"limit"`` (:meth:`Unicycle.limit_rows`): never relaxed (not in
:data:`conncbf.core.qp.problem.SOFT_KINDS`) and never left out of the optimum (constraint
generation evaluates every limit row on every solution, :mod:`conncbf.core.control.rows`). They are symmetric about ``u = 0``, so the sampled-data
fallback's ``s·u`` (``0 ≤ s ≤ 1``) and ``u = 0`` satisfy them whenever ``u`` does; ``u = 0`` gives
``v = ω = 0``: the robot, and so its point, stays where it is (``x⁺ = x``), which is the argument
of the filter's "held" fallback.

Guarantees on the robots (``‖c − p‖ = l`` for centre ``c`` and point ``p``):

* bodies: ``‖c_i − c_j‖ ≥ ‖p_i − p_j‖ − 2l`` (triangle inequality), so collision rows on the
  points with distance ``d_min + 2l`` keep the centres ``d_min`` apart (:attr:`Dynamics.pad`);
  the same ``l`` is added to the body radius kept clear of obstacles.
* connectivity: the filter holds λ2 of the *points* (``hold=points``, the default); λ2 of the
  *centres* (what the radio sees) differs by at most :func:`centre_lambda2_gap` (Weyl's
  inequality and the weight's Lipschitz bound over a ``2l`` perturbation of each distance),
  recorded per step as ``lambda2_centres``. ``hold=centres`` holds the points' barrier with that
  margin, ``λ2(p) ≥ ε + Δ(p)`` (:meth:`Unicycle.lambda2_margin`), so ``λ2(centres) ≥ ε`` at every
  step where the points' barrier holds.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numba import njit

from conncbf.core.cbf import Constraints
from conncbf.core.graph import check_positions, default_sigma, lambda2_value
from conncbf.errors import ParameterError, check_positive

#: float64's machine epsilon (what numpy's ``sinc`` puts in place of 0)
_F64_EPS = float(np.finfo(np.float64).eps)
#: the motion models (``robots.dynamics``)
DYNAMICS = ("single_integrator", "unicycle")
#: default look-ahead distance l [m] (the Robotarium's ``projection_distance``)
DEFAULT_LOOKAHEAD = 0.05
#: which λ2 the filter holds ≥ ε (``robots.hold``): the points' (the default) or the centres'
#: (by the points' barrier with the margin of :func:`centre_lambda2_gap`)
HOLDS = ("points", "centres")


@dataclass(frozen=True)
class Wheels:
    """Differential-drive wheels: radius ``r`` [m], axle length ``b`` [m] (wheel to wheel) and the
    largest wheel speed [rad/s]. Wheel speeds ``ω_R,L = (v ± b ω / 2) / r``."""

    radius: float
    axle: float
    omega_max: float

    def __post_init__(self) -> None:
        for key in ("radius", "axle", "omega_max"):
            check_positive(f"robots.wheels.{key}", getattr(self, key))


#: the Robotarium's GRITSbot (FIELD_NOTES, "Beyond the paper": r = 0.016 m, b = 0.105 m, 12.5 rad/s)
GRITSBOT = Wheels(radius=0.016, axle=0.105, omega_max=12.5)
#: named wheel presets (``robots.wheels``)
WHEEL_PRESETS = {"gritsbot": GRITSBOT}


@runtime_checkable
class Dynamics(Protocol):
    """A motion model: what :func:`~conncbf.core.sim.simulate` and the filter need of it."""

    @property
    def name(self) -> str:
        """The ``robots.dynamics`` value."""
        ...

    @property
    def lookahead(self) -> float:
        """The body's offset from the filter's point [m] (0: the point is the robot)."""
        ...

    @property
    def pad(self) -> float:
        """Extra collision distance on the points that keeps the bodies ``d_min`` apart (``2l``)."""
        ...

    def check_state(self, state: np.ndarray) -> np.ndarray:
        """``state`` as a float (N, ·) array, or raise :class:`ParameterError`."""
        ...

    def points(self, state: np.ndarray) -> np.ndarray:
        """The (N, n) points the filter acts on."""
        ...

    def centres(self, state: np.ndarray) -> np.ndarray:
        """The (N, n) robot centres (what the tables' ``x, y`` hold)."""
        ...

    def advance(self, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """The state one step later under the point input ``u`` held for ``dt``."""
        ...

    def next_points(self, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """``points(advance(state, u, dt))``: the same operations, so the same floats."""
        ...

    def transition(self, state: np.ndarray, u: np.ndarray, dt: float) -> Transition:
        """One step under ``u`` held for ``dt``: the next state (= ``advance``), its points
        (= ``next_points``) and the robot inputs, computed once."""
        ...

    def limit_rows(self, state: np.ndarray) -> Constraints | None:
        """The actuator limits as hard rows ``G u ≥ b`` of kind ``"limit"`` (None: no limits)."""
        ...

    def lambda2_margin(self, points: np.ndarray, R: float, sigma: float) -> float:
        """``Δ ≥ 0`` the connectivity barrier keeps above ε at these points: it holds
        ``λ2(points) ≥ ε + Δ`` (0: λ2 of the points itself; docs/design.md#unicycles)."""
        ...


@dataclass(frozen=True)
class Transition:
    """One step of a motion model from ``state`` under the point input ``u`` held for ``dt``
    (:meth:`Dynamics.transition`): the next robot ``state`` (:meth:`Dynamics.advance`), its
    ``points`` (:meth:`Dynamics.next_points`, bit for bit) and, for a unicycle, the held
    ``(v, ω)`` (:meth:`Unicycle.to_robot`; None for single integrators). The filter's
    sampled-data check computes it for the input it accepts and hands it to the simulator, which
    steps to ``state`` and records ``(v, ω)``: the arc is computed once per step."""

    u: np.ndarray
    state: np.ndarray
    points: np.ndarray
    v: np.ndarray | None = None
    omega: np.ndarray | None = None


@dataclass(frozen=True)
class SingleIntegrator:
    """``ẋ = u`` (eq. sinint), forward Euler ``x⁺ = x + dt·u``: the points are the state."""

    name: str = "single_integrator"
    lookahead: float = 0.0

    @property
    def pad(self) -> float:
        return 0.0

    def check_state(self, state: np.ndarray) -> np.ndarray:
        return check_positions(state, "robots.positions")

    def points(self, state: np.ndarray) -> np.ndarray:
        return state

    def centres(self, state: np.ndarray) -> np.ndarray:
        return state

    def advance(self, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        return state + dt * u

    def next_points(self, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        return state + dt * u  # exactly advance(): the simulator steps to this array

    def transition(self, state: np.ndarray, u: np.ndarray, dt: float) -> Transition:
        nxt = state + dt * u  # advance(): the state is its points
        return Transition(u, nxt, nxt)

    def limit_rows(self, state: np.ndarray) -> Constraints | None:
        return None

    def lambda2_margin(self, points: np.ndarray, R: float, sigma: float) -> float:
        return 0.0  # the points are the robots


#: the paper's model (shared: it holds no state)
SINGLE_INTEGRATOR = SingleIntegrator()


@dataclass(frozen=True)
class Unicycle:
    """Differential-drive robots, state ``(x, y, θ)`` (N, 3), filtered at the look-ahead point.

    ``v_max`` [m/s] bounds ``|v|``, ``omega_max`` [rad/s] bounds ``|ω|``, ``wheels`` bounds each
    wheel's speed ``|v ± bω/2| ≤ r·ω_wheel,max`` (any subset; None: no such limit). ``hold``
    (:data:`HOLDS`) says which λ2 the filter holds ≥ ε: ``points`` (the look-ahead points') or
    ``centres`` (:meth:`lambda2_margin`)."""

    lookahead: float = DEFAULT_LOOKAHEAD
    v_max: float | None = None
    omega_max: float | None = None
    wheels: Wheels | None = None
    name: str = "unicycle"
    hold: str = "points"

    def __post_init__(self) -> None:
        if self.hold not in HOLDS:
            raise ParameterError("robots.hold", self.hold, "must be one of " + "|".join(HOLDS))
        check_positive("robots.lookahead", self.lookahead)
        for key in ("v_max", "omega_max"):
            if getattr(self, key) is not None:
                check_positive(f"robots.{key}", getattr(self, key))
        compile_kernels()  # before the first step: loading them is not a step's cost

    @property
    def pad(self) -> float:
        return 2.0 * self.lookahead

    def check_state(self, state: np.ndarray) -> np.ndarray:
        s = np.asarray(state, dtype=float)
        if s.ndim != 2 or s.shape[1] != 3:
            raise ParameterError("robots.positions", f"array of shape {s.shape}",
                                 "a unicycle state must have shape (N, 3): x, y, theta")
        if s.shape[0] < 2:
            raise ParameterError("robots.n", s.shape[0], "must be >= 2")
        if not np.isfinite(s).all():
            raise ParameterError("robots.positions", "a non-finite entry", "must be finite")
        return s

    @classmethod
    def from_points(cls, p: np.ndarray, theta: np.ndarray, lookahead: float) -> np.ndarray:
        """The state whose look-ahead points are ``p`` (N, 2) at headings ``theta`` (N,):
        centres ``p − l (cos θ, sin θ)``."""
        p = np.asarray(p, dtype=float)
        th = np.broadcast_to(np.asarray(theta, dtype=float), (p.shape[0],))
        c = p - lookahead * np.stack([np.cos(th), np.sin(th)], axis=1)
        return np.column_stack([c, th])

    def points(self, state: np.ndarray) -> np.ndarray:
        """``p_i = (x_i, y_i) + l (cos θ_i, sin θ_i)`` (N, 2)."""
        return _points_k(_c64(state), self.lookahead)

    def centres(self, state: np.ndarray) -> np.ndarray:
        return state[:, :2]

    def to_robot(self, state: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(v, ω)`` (each (N,)) that make the point move at ``u``: ``T(θ)⁻¹ u`` with
        ``v = cos θ u_x + sin θ u_y``, ``ω = (−sin θ u_x + cos θ u_y) / l``."""
        return _robot_inputs_k(_c64(state), _c64(u), self.lookahead)

    def from_robot(self, state: np.ndarray, v: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """The point velocity ``ṗ = v (cos θ, sin θ) + l ω (−sin θ, cos θ)`` (N, 2) of ``(v, ω)``."""
        c, s = np.cos(state[:, 2]), np.sin(state[:, 2])
        lw = self.lookahead * np.asarray(omega)
        return np.stack([c * v - s * lw, s * v + c * lw], axis=1)

    def advance(self, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """The exact solution after ``dt`` with ``(v, ω) = to_robot(state, u)`` held constant:
        with ``φ = ω·dt``,

            θ⁺ = θ + φ,   (x, y)⁺ = (x, y) + v·dt·sinc(φ/2)·(cos(θ + φ/2), sin(θ + φ/2)),

        ``sinc z = sin z / z`` (the arc's chord: ``(v/ω)(sin(θ+φ) − sin θ) = v·dt·sinc(φ/2)·cos(θ + φ/2)``
        by the sum-to-product identity, likewise for y). ``sinc`` is analytic at 0, so the
        formula is continuous in ω and is the straight line ``v·dt (cos θ, sin θ)`` at ω = 0;
        no threshold on |ω|. θ⁺ is wrapped into [−π, π)."""
        return self.transition(state, u, dt).state

    def next_points(self, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        return self.transition(state, u, dt).points

    def transition(self, state: np.ndarray, u: np.ndarray, dt: float) -> Transition:
        """:meth:`advance` and :meth:`next_points` in one (one compiled pass: :meth:`to_robot`,
        the arc, :meth:`points` of the next state), with the held ``(v, ω)``."""
        v, w, nxt, pts = _transition_k(_c64(state), _c64(u), float(dt), self.lookahead)
        return Transition(u, nxt, pts, v, w)

    @functools.cached_property
    def _limit_basis(self) -> tuple[np.ndarray, np.ndarray]:
        """Each limit ``k`` as ``(a_k, b_k)`` (K, 2) with direction ``a_k e_θ + b_k n_θ`` and its
        bound ``β_k`` (K,) (:meth:`limit_rows`); they do not depend on the state."""
        ab, bounds = [], []
        if self.v_max is not None:
            ab.append((1.0, 0.0))
            bounds.append(self.v_max)
        if self.omega_max is not None:
            ab.append((0.0, 1.0))
            bounds.append(self.lookahead * self.omega_max)
        if self.wheels is not None:
            k = 0.5 * self.wheels.axle / self.lookahead
            lim = self.wheels.radius * self.wheels.omega_max
            ab += [(1.0, k), (1.0, -k)]
            bounds += [lim, lim]
        return np.asarray(ab, dtype=float).reshape(-1, 2), np.asarray(bounds, dtype=float)

    @functools.cached_property
    def _limit_key(self) -> tuple[float, ...]:
        return tuple(self._limit_basis[1].tolist())

    def limit_rows(self, state: np.ndarray) -> Constraints | None:
        """The limits as ``|w_i,k · u_i| ≤ β_k``, each as the two rows ``w·u_i ≥ −β`` and
        ``−w·u_i ≥ −β``, robot-major (robot i's rows together: for each limit k, +w then −w),
        kind ``"limit"``; ``h`` holds each row's bound ``β`` (its margin at ``u = 0``). None
        without limits.

        From :meth:`to_robot`: ``v = e_θ·u`` with ``e_θ = (cos θ, sin θ)`` and
        ``l ω = n_θ·u`` with ``n_θ = (−sin θ, cos θ)``, so ``|v| ≤ v_max`` is ``|e_θ·u| ≤ v_max``,
        ``|ω| ≤ ω_max`` is ``|n_θ·u| ≤ l ω_max``, and the wheel speeds
        ``|v ± bω/2| ≤ r ω_w`` are ``|(e_θ ± (b/2l) n_θ)·u| ≤ r ω_w``: each direction is
        ``w = a_k e_θ + b_k n_θ = (a_k cos θ − b_k sin θ, a_k sin θ + b_k cos θ)``
        (:attr:`_limit_basis`), computed for all robots and limits at once (elementwise, no fused
        multiply-add: ``e_θ`` itself for (1, 0), ``n_θ`` for (0, 1))."""
        ab, beta = self._limit_basis
        K, N = beta.size, state.shape[0]
        if K == 0:
            return None
        rows, cols, bb, h = _limit_pattern(N, self._limit_key)
        return Constraints("limit", rows, cols, _limit_coef_k(_c64(state), ab), bb, h, 2 * N)

    def lambda2_margin(self, points: np.ndarray, R: float, sigma: float) -> float:
        """``hold=points``: 0. ``hold=centres``: ``Δ(p)`` = :func:`centre_lambda2_gap` of the
        points, so that the points' barrier ``h = λ2(p) − ε − Δ(p) ≥ 0`` gives
        ``λ2(c) ≥ λ2(p) − Δ(p) ≥ ε`` for the centres ``c`` (``‖c_i − p_i‖ = l``; Weyl's inequality,
        the proof at :func:`centre_lambda2_gap`)."""
        if self.hold == "points":
            return 0.0
        return centre_lambda2_gap(points, R, self.lookahead, sigma)

    def wheel_speeds(self, v: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Right and left wheel speeds ``(v ± bω/2)/r`` [rad/s] (needs ``wheels``)."""
        if self.wheels is None:
            raise ParameterError("robots.wheels", None, "wheel speeds need a wheel model")
        w = self.wheels
        v, omega = np.broadcast_arrays(np.asarray(v, dtype=float), np.asarray(omega, dtype=float))
        right, left = _wheel_speeds_k(_c64(v.ravel()), _c64(omega.ravel()), w.radius, w.axle)
        return right.reshape(v.shape), left.reshape(v.shape)

    def violations(self, v: np.ndarray, omega: np.ndarray, tol: float) -> np.ndarray:
        """Per robot, the number of limits ``|v| ≤ v_max``, ``|ω| ≤ ω_max``, wheel speeds exceeded by
        more than ``tol`` (relative to each limit, ``|q| > (1 + tol)·limit``), computed from
        ``(v, ω)`` themselves (not from the rows; one compiled pass, :func:`_violations_k`)."""
        w = self.wheels
        inf = math.inf
        return _violations_k(_c64(v), _c64(omega), float(tol), inf if self.v_max is None else self.v_max,
                             inf if self.omega_max is None else self.omega_max, w is not None,
                             1.0 if w is None else w.radius, 0.0 if w is None else w.axle,
                             inf if w is None else w.omega_max)


@functools.lru_cache(maxsize=16)
def _limit_pattern(N: int, beta: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The index pattern, right-hand sides and bounds of :meth:`Unicycle.limit_rows` for N robots
    and the bounds ``beta`` (they do not depend on the state; shared, read-only)."""
    K = len(beta)
    m = N * 2 * K
    rows = np.repeat(np.arange(m), 2)
    robot = np.repeat(np.arange(N), 2 * K)
    cols = (robot[:, None] * 2 + np.arange(2)).ravel()
    b = -np.tile(np.repeat(np.asarray(beta), 2), N)
    h = -b
    for a in (rows, cols, b, h):
        a.flags.writeable = False
    return rows, cols, b, h


def weight_slope_bound(lo: np.ndarray, hi: np.ndarray, R: float, sigma: float | None = None) -> np.ndarray:
    """An upper bound of ``|da/dd|`` on ``[lo, hi]`` for the weight of eq. (weight),
    ``a(d) = exp((R² − d²)²/σ) − 1`` for ``d < R`` and 0 beyond (C¹ at R).

    ``|a'(d)| = (4 d (R² − d²)/σ)·exp((R² − d²)²/σ)`` on ``[0, R]``: a product of nonnegative
    factors, ``d`` increasing and ``R² − d²`` decreasing in d, so on ``[lo, hi] ∩ [0, R]`` it is at
    most ``(4 hi' (R² − lo'²)/σ)·exp((R² − lo'²)²/σ)`` with ``lo' = max(lo, 0)``,
    ``hi' = clip(hi, 0, R)`` (distances are ≥ 0); 0 where ``lo ≥ R``."""
    s = default_sigma(R) if sigma is None else sigma
    lo = np.maximum(np.asarray(lo, dtype=float), 0.0)
    hi = np.clip(np.asarray(hi, dtype=float), 0.0, R)
    g = R * R - lo * lo
    out = 4.0 * hi * g / s * np.exp(g * g / s)
    return np.where(lo < R, out, 0.0)


def centre_lambda2_gap(points: np.ndarray, R: float, lookahead: float, sigma: float | None = None) -> float:
    """A bound ``Δ`` with ``|λ2(centres) − λ2(points)| ≤ Δ`` for any centres within ``l`` of their
    points (the unicycle's ``‖c_i − p_i‖ = l``).

    Proof: ``|d_ij(c) − d_ij(p)| ≤ 2l`` (triangle inequality), so by the mean-value theorem
    ``|Δa_ij| ≤ 2l·S_ij``, ``S_ij`` = :func:`weight_slope_bound` on ``[d_ij − 2l, d_ij + 2l]``.
    ``ΔL = L(c) − L(p)`` is symmetric, so ``‖ΔL‖₂ ≤ ‖ΔL‖_∞ = max_i (|Σ_j Δa_ij| + Σ_j |Δa_ij|)
    ≤ 2 max_i Σ_j |Δa_ij|``, and Weyl's inequality gives ``|λ_k(L(c)) − λ_k(L(p))| ≤ ‖ΔL‖₂`` for
    every k, λ2 included. Hence ``Δ = 4l·max_i Σ_j S_ij``. Dense over all pairs: O(N²)."""
    p = np.asarray(points, dtype=float)
    diff = p[:, None, :] - p[None, :, :]
    d = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    S = weight_slope_bound(d - 2.0 * lookahead, d + 2.0 * lookahead, R, sigma)
    np.fill_diagonal(S, 0.0)
    return float(4.0 * lookahead * S.sum(axis=1).max())


def make_dynamics(name: str, lookahead: float = DEFAULT_LOOKAHEAD, v_max: float | None = None,
                  omega_max: float | None = None, wheels: str | Wheels | None = None,
                  hold: str = "points") -> Dynamics:
    """The motion model ``robots.dynamics`` names, with its keys range-checked."""
    if name not in DYNAMICS:
        raise ParameterError("robots.dynamics", name, "must be one of " + "|".join(DYNAMICS))
    if hold not in HOLDS:
        raise ParameterError("robots.hold", hold, "must be one of " + "|".join(HOLDS))
    if name == "single_integrator":
        for key, val in (("robots.v_max", v_max), ("robots.omega_max", omega_max), ("robots.wheels", wheels)):
            if val is not None:
                raise ParameterError(key, val, "is used only with robots.dynamics=unicycle")
        if hold != "points":
            raise ParameterError("robots.hold", hold, "is used only with robots.dynamics=unicycle")
        return SINGLE_INTEGRATOR
    if isinstance(wheels, str):
        if wheels not in WHEEL_PRESETS:
            raise ParameterError("robots.wheels", wheels, "must be null or one of " + "|".join(WHEEL_PRESETS))
        wheels = WHEEL_PRESETS[wheels]
    return Unicycle(float(lookahead), v_max, omega_max, wheels, hold=hold)


__all__ = [
    "DEFAULT_LOOKAHEAD", "DYNAMICS", "GRITSBOT", "HOLDS", "SINGLE_INTEGRATOR", "WHEEL_PRESETS", "Dynamics",
    "SingleIntegrator", "Transition", "Unicycle", "Wheels", "centre_lambda2_gap", "make_dynamics", "weight_slope_bound",
]


# -- the unicycle's compiled kernels (one pass over the robots each; the same operations as the
# formulas in the methods' docstrings, elementwise, no fused multiply-add) ---------------------


def _c64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


@njit(cache=True)
def _robot_inputs_k(state, u, look):  # pragma: no cover - compiled
    """:meth:`Unicycle.to_robot`: ``v = cos θ u_x + sin θ u_y``, ``ω = (−sin θ u_x + cos θ u_y)/l``."""
    N = state.shape[0]
    v = np.empty(N)
    w = np.empty(N)
    for i in range(N):
        c = math.cos(state[i, 2])
        s = math.sin(state[i, 2])
        v[i] = c * u[i, 0] + s * u[i, 1]
        w[i] = (-s * u[i, 0] + c * u[i, 1]) / look
    return v, w


@njit(cache=True)
def _arc_k(state, v, w, dt):  # pragma: no cover - compiled
    """The closed-form arc of :meth:`Unicycle.advance` for the held ``(v, ω)``: ``chord = v·dt·
    sinc(φ/2)`` with ``sinc(φ/2) = sin(y)/y``, ``y = π·(φ/2π)`` (numpy's ``sinc`` by its own
    operations, 0 replaced by float64's eps), θ⁺ wrapped into [−π, π) (Python's floor ``%``, as
    ``np.remainder``)."""
    N = state.shape[0]
    out = np.empty((N, 3))
    for i in range(N):
        phi = w[i] * dt
        half = state[i, 2] + 0.5 * phi
        y = math.pi * (phi / (2.0 * math.pi))
        if y == 0.0:
            y = _F64_EPS
        chord = v[i] * dt * (math.sin(y) / y)
        out[i, 0] = state[i, 0] + chord * math.cos(half)
        out[i, 1] = state[i, 1] + chord * math.sin(half)
        out[i, 2] = (state[i, 2] + phi + math.pi) % (2.0 * math.pi) - math.pi
    return out


@njit(cache=True)
def _points_k(state, look):  # pragma: no cover - compiled
    """:meth:`Unicycle.points`: ``p_i = (x_i, y_i) + l (cos θ_i, sin θ_i)``."""
    N = state.shape[0]
    out = np.empty((N, 2))
    for i in range(N):
        out[i, 0] = state[i, 0] + look * math.cos(state[i, 2])
        out[i, 1] = state[i, 1] + look * math.sin(state[i, 2])
    return out


@njit(cache=True)
def _transition_k(state, u, dt, look):  # pragma: no cover - compiled
    """:meth:`Unicycle.transition`: ``(v, ω, state⁺, points⁺)`` (``look`` the look-ahead l)."""
    v, w = _robot_inputs_k(state, u, look)
    nxt = _arc_k(state, v, w, dt)
    return v, w, nxt, _points_k(nxt, look)


@njit(cache=True)
def _limit_coef_k(state, ab):  # pragma: no cover - compiled
    """:meth:`Unicycle.limit_rows`' coefficients, robot-major (N, K, 2, 2) flattened: for robot i
    and limit k the direction ``w = (a cos θ − b sin θ, a sin θ + b cos θ)`` and ``−w``."""
    N, K = state.shape[0], ab.shape[0]
    out = np.empty((N, K, 2, 2))
    for i in range(N):
        c = math.cos(state[i, 2])
        s = math.sin(state[i, 2])
        for k in range(K):
            a, b = ab[k, 0], ab[k, 1]
            wx = c * a - s * b
            wy = s * a + c * b
            out[i, k, 0, 0] = wx
            out[i, k, 0, 1] = wy
            out[i, k, 1, 0] = -wx
            out[i, k, 1, 1] = -wy
    return out.ravel()


@njit(cache=True)
def _wheels_k(v, w, radius, axle):  # pragma: no cover - compiled
    """One robot's wheel speeds ``ω_R,L = (v ± (b/2) ω)/r``."""
    return (v + 0.5 * axle * w) / radius, (v - 0.5 * axle * w) / radius


@njit(cache=True)
def _wheel_speeds_k(v, w, radius, axle):  # pragma: no cover - compiled
    """:meth:`Unicycle.wheel_speeds`: :func:`_wheels_k` of every robot."""
    right = np.empty(v.shape[0])
    left = np.empty(v.shape[0])
    for i in range(v.shape[0]):
        right[i], left[i] = _wheels_k(v[i], w[i], radius, axle)
    return right, left


@njit(cache=True)
def _violations_k(v, w, tol, v_max, w_max, wheels, radius, axle, wheel_max):  # pragma: no cover - compiled
    """:meth:`Unicycle.violations`: per robot ``[|v| > (1+tol) v_max] + [|ω| > (1+tol) ω_max]`` and,
    with wheels, ``[|ω_R| > (1+tol) ω_w] + [|ω_L| > (1+tol) ω_w]`` with ``ω_R,L = (v ± (b/2) ω)/r``
    (:func:`_wheels_k`, as :meth:`Unicycle.wheel_speeds`); an absent limit is ``inf``."""
    N = v.shape[0]
    out = np.zeros(N, dtype=np.int64)
    vl = (1.0 + tol) * v_max
    wl = (1.0 + tol) * w_max
    ql = (1.0 + tol) * wheel_max
    for i in range(N):
        c = 0
        if abs(v[i]) > vl:
            c += 1
        if abs(w[i]) > wl:
            c += 1
        if wheels:
            right, left = _wheels_k(v[i], w[i], radius, axle)
            if abs(right) > ql:
                c += 1
            if abs(left) > ql:
                c += 1
        out[i] = c
    return out


_COMPILED = False


def compile_kernels() -> None:
    """Compile (or load from Numba's cache) the unicycle's kernels once per process: a unicycle
    model does it when built, so that its runs' steps never pay for it (≈ 0.4 s in a process
    that has not run a compiled kernel yet, Numba's own start, then ≈ 10 ms a kernel: measured
    under load 2.8, ``benchmarks/README.md``); a sweep builds every run's spec before it forks the runs, which
    inherit them."""
    global _COMPILED
    if _COMPILED:
        return
    state, u = np.zeros((1, 3)), np.zeros((1, 2))
    _points_k(state, 0.05)
    _robot_inputs_k(state, u, 0.05)
    _transition_k(state, u, 0.1, 0.05)
    _limit_coef_k(state, np.ones((1, 2)))
    _violations_k(np.zeros(1), np.zeros(1), 0.0, 1.0, 1.0, True, 1.0, 1.0, 1.0)
    _wheel_speeds_k(np.zeros(1), np.zeros(1), 1.0, 1.0)
    lambda2_value(np.zeros((2, 2)), 1.0)  # the centres' λ2, recorded every step
    _COMPILED = True
