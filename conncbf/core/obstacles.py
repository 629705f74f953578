"""Static obstacles and their CBF rows (beyond the paper: the narrow passage of its Sec. I).

An obstacle is a *capsule*: the points within ``r`` of the segment ``[a, b]`` -- a disc (a ball
in 3-D) when ``a = b``, a wall of thickness ``2r`` with rounded ends when ``a ≠ b``. For robot ``i``
and obstacle ``m``, with ``p*(x_i)`` the point of the segment closest to ``x_i``, the barrier is

    h_im(x) = ‖x_i − p*(x_i)‖² − ρ_m²,      ρ_m = r_m + r_robot,

the squared distance to a closed convex set minus ``ρ²``. It is C¹ everywhere with
``∂h_im/∂x_i = 2(x_i − p*(x_i))`` (the gradient of the squared distance to a convex set is twice
the residual of the projection; Moreau), it depends on ``x_i`` alone, and it is convex in ``x_i``.
With single integrators (eq. sinint) the CBF condition (eq. derivative) is one row per pair,

    2(x_i − p*(x_i))ᵀ u_i ≥ −α(h_im),

with the class-K family of the collision rows (eq. cbf_collision). Two consequences used by the
filter:

* **sampled data**: by convexity ``h(x + dt·u) ≥ h(x) + dt·∇h·u``, so a satisfied row with
  ``k·dt ≤ 1`` keeps ``h ≥ 0`` at the next sampling instant (as for the collision rows); the
  filter's check evaluates ``h`` at ``x + dt·u`` anyway.
* **which rows can bind**: ``|∇h·u_i| ≤ 2 d ‖u_i‖``, so with ``‖u_i‖ ≤ U`` the row cannot be
  violated when ``α(d² − ρ²) ≥ 2dU``, i.e. beyond the radius of :func:`obstacle_safe_radius`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from conncbf.core.cbf import Constraints, class_k
from conncbf.errors import ParameterError


@dataclass(frozen=True)
class Obstacles:
    """``M`` capsules: segment ends ``a``, ``b`` (M, n) and radii ``r`` (M,)."""

    a: np.ndarray
    b: np.ndarray
    r: np.ndarray

    def __post_init__(self) -> None:
        a, b, r = np.asarray(self.a, float), np.asarray(self.b, float), np.asarray(self.r, float)
        if a.ndim != 2 or a.shape != b.shape or r.shape != (a.shape[0],):
            raise ParameterError("world.obstacles", f"shapes {a.shape}, {b.shape}, {r.shape}",
                                 "must be segment ends (M, n), (M, n) and radii (M,)")
        if not (np.isfinite(a).all() and np.isfinite(b).all() and np.isfinite(r).all()) or (r < 0).any():
            raise ParameterError("world.obstacles", "a non-finite or negative entry", "must be finite, radii ≥ 0")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "r", r)

    @property
    def m(self) -> int:
        return int(self.r.shape[0])

    @property
    def dim(self) -> int:
        return int(self.a.shape[1])

    @classmethod
    def none(cls, dim: int = 2) -> Obstacles:
        return cls(np.zeros((0, dim)), np.zeros((0, dim)), np.zeros(0))

    @classmethod
    def of(cls, discs: Sequence[Sequence[float]] = (), walls: Sequence[Sequence[float]] = (), dim: int = 2) -> Obstacles:
        """From ``discs`` ``[*centre, radius]`` and ``walls`` ``[*a, *b, thickness]`` (n = ``dim``)."""
        a, b, r = [], [], []
        for k, d in enumerate(discs):
            d = [float(v) for v in d]
            if len(d) != dim + 1:
                raise ParameterError(f"world.discs[{k}]", d, f"must be [{'x, y' if dim == 2 else 'x, y, z'}, radius]")
            a.append(d[:dim])
            b.append(d[:dim])
            r.append(d[dim])
        for k, w in enumerate(walls):
            w = [float(v) for v in w]
            if len(w) != 2 * dim + 1:
                raise ParameterError(f"world.walls[{k}]", w, f"must be [{2 * dim} end coordinates, thickness]")
            a.append(w[:dim])
            b.append(w[dim:2 * dim])
            r.append(0.5 * w[2 * dim])
        if not r:
            return cls.none(dim)
        return cls(np.array(a), np.array(b), np.array(r))

    def closest(self, x: np.ndarray) -> np.ndarray:
        """``p*(x_i)`` for every robot and obstacle, (N, M, n): the point of each segment closest
        to each robot (``t* = clip((x − a)·(b − a)/‖b − a‖², 0, 1)``)."""
        ab = self.b - self.a  # (M, n)
        L2 = np.einsum("mk,mk->m", ab, ab)
        t = np.einsum("imk,mk->im", x[:, None, :] - self.a[None], ab)
        t = np.clip(np.divide(t, L2, out=np.zeros_like(t), where=L2 > 0), 0.0, 1.0)
        return self.a[None] + t[..., None] * ab[None]

    def barrier(self, x: np.ndarray, robot_radius: float) -> tuple[np.ndarray, np.ndarray]:
        """``(x_i − p*(x_i), h_im)``: the residuals (N, M, n) and barriers (N, M)."""
        st = self.state(x, robot_radius)
        return st.diff, st.h

    def clearance(self, x: np.ndarray, robot_radius: float) -> np.ndarray:
        """Surface-to-body distance ``d_im − ρ_m`` (N, M) [m]: negative inside an obstacle."""
        return self.state(x, robot_radius).clearance()

    def state(self, x: np.ndarray, robot_radius: float) -> ObstacleState:
        """The obstacle geometry of one state, computed once for its rows, its check and its record."""
        diff = x[:, None, :] - self.closest(x)
        d2 = np.einsum("imk,imk->im", diff, diff)
        rho = self.r + robot_radius
        return ObstacleState(diff, d2 - rho[None] ** 2, d2, rho)


@dataclass(frozen=True)
class ObstacleState:
    """One state's residuals ``x_i − p*(x_i)`` (N, M, n), barriers ``h`` and squared distances
    ``d²`` (N, M), and the radii ``ρ`` (M,)."""

    diff: np.ndarray
    h: np.ndarray
    d2: np.ndarray
    rho: np.ndarray

    def clearance(self) -> np.ndarray:
        """``d_im − ρ_m`` (N, M) [m]."""
        return np.sqrt(self.d2) - self.rho[None]

    def min_clearance(self) -> float:
        return float(self.clearance().min())


def obstacle_safe_radius(U: float, rho: np.ndarray, alpha: str, gain: float) -> np.ndarray:
    """Per obstacle, the distance beyond which ``α(d² − ρ²) ≥ 2dU``: no input with ``‖u_i‖ ≤ U``
    violates the row there. Linear α: the positive root of ``k(d² − ρ²) = 2dU``; cubic α:
    bisection on ``α(d² − ρ²)/d = 2U`` (increasing in d)."""
    rho = np.asarray(rho, dtype=float)
    if U <= 0:
        return rho.copy()
    if alpha == "linear":
        a = 2.0 * U / gain
        return 0.5 * (a + np.sqrt(a * a + 4.0 * rho * rho))
    lo = rho.copy()
    hi = np.maximum(2.0 * rho, 1.0)
    f = lambda d: np.asarray(class_k(d * d - rho * rho, alpha, gain)) / d - 2.0 * U  # noqa: E731
    while (f(hi) < 0).any():
        hi = np.where(f(hi) < 0, 2.0 * hi, hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        below = f(mid) < 0
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return hi


def obstacle_constraints(
    x: np.ndarray, obstacles: Obstacles, robot_radius: float, alpha: str = "linear", gain: float = 1.0,
    pairs: np.ndarray | None = None, state: ObstacleState | None = None,
) -> Constraints:
    """The rows ``2(x_i − p*(x_i))ᵀ u_i ≥ −α(h_im)`` of the (robot, obstacle) ``pairs`` (K, 2)
    (default: every pair, robot-major), as :class:`~conncbf.core.cbf.Constraints` of kind
    ``obstacle`` whose ``pairs`` are ``(i, m)``; ``state``: :meth:`Obstacles.state` of ``x``, if
    already computed."""
    N, n = x.shape
    st = obstacles.state(x, robot_radius) if state is None else state
    diff, h = st.diff, st.h
    if pairs is None:
        i, m = np.divmod(np.arange(N * obstacles.m), max(obstacles.m, 1))
        pairs = np.stack([i, m], axis=1).astype(np.intp) if obstacles.m else np.zeros((0, 2), dtype=np.intp)
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    i, m = pairs[:, 0], pairs[:, 1]
    g = 2.0 * diff[i, m]  # (K, n): the coefficients on u_i
    hk = h[i, m]
    K = pairs.shape[0]
    k = np.arange(n)
    rows = np.repeat(np.arange(K), n)
    cols = (i[:, None] * n + k).ravel()
    return Constraints("obstacle", rows, cols, g.ravel(), -class_k(hk, alpha, gain), hk, N * n, pairs)
