"""Yang et al. 2010 (Automatica 46(2), "Decentralized estimation and control of graph
connectivity for mobile sensor networks"): a continuous-time power iteration with PI average
consensus, discretised by forward Euler with a stated stable sub-step.

Robot i holds ``y_i`` and the PI consensus states ``z_i, w_i ∈ R²`` that estimate the team
averages of ``α_i = (y_i, y_i²)`` (Freeman, Yang & Lynch 2006):

    ẏ_i  = −k1 z¹_i − k2 Σ_j a_ij (y_i − y_j) − k3 (z²_i − 1) y_i
    ż_i  = γ (α_i − z_i) − K_P Σ_j a_ij (z_i − z_j) + K_I Σ_j a_ij (w_i − w_j)
    ẇ_i  = −K_I Σ_j a_ij (z_i − z_j)

At the equilibrium ``z¹ = mean(y) = 0`` and ``L y = (k3/k2)(1 − z²) y``: y is an eigenvector with
``mean(y²) = z² = 1 − k2 λ/k3``; it is the Fiedler vector (the stable equilibrium) when
``k3 > k2 λ2`` and ``k1 > k2 λ2`` and the consensus is faster than the iteration. Robot i's
estimates: ``λ̂2,i = (k3/k2)(1 − z²_i)``, ``v̂_i = y_i / √(N z²_i)``.

**Gain conditions at run time.** λ2 ≤ N/(N − 1)·min_i d_i (Fiedler 1973; d_i the weighted degree,
which a min-flood gives every robot in ≤ diameter rounds). The gains are set at reset from that
bound (``k3 = GAIN_FACTOR·k2·λ̄2``, ``k1 = MEAN_FACTOR·k3``); a later step whose bound exceeds ``k3/k2`` or ``k1/k2`` is
flagged ``gains`` (the condition can no longer be certified).

**Stable sub-step.** Per Laplacian mode λ ∈ [0, λ̄], λ̄ = 2·max_i d_i ≥ λ_N (Gershgorin), the PI
consensus is ``(ż, ẇ) = [[−(γ + K_P λ), K_I λ], [−K_I λ, 0]] (z, w)`` with characteristic
polynomial ``s² + (γ + K_P λ) s + K_I² λ² = 0``. Forward Euler ``|1 + τ s| < 1`` holds for real roots
if ``τ < 2/(γ + K_P λ)`` (|s| ≤ γ + K_P λ) and for complex roots iff ``τ < (γ + K_P λ)/(K_I² λ²)``;
both are smallest at λ = λ̄. The linear part of the y-dynamics, ``−k2 L − k3 (z² − 1) − k1 (z¹ term)``,
has modes ≥ −(k2 λ̄ + k3 + k1) (at z² ≥ 0), stable for ``τ < 2/(k2 λ̄ + k3 + k1)``. The sub-step is
``τ = TAU_SAFETY × min`` of the three bounds, recomputed from each step's graph (the robots
would flood the max degree); a non-finite state resets the estimator (flag ``reset``). One
sub-step is one round (one message exchange of ``(y, z, w)``).

Error bound: none (``estimator.margin_mode=bound`` is refused): the estimate is an equilibrium of
the dynamics, with no residual the robots could bound.
"""

from __future__ import annotations

import math

import numpy as np

from conncbf.core.estimation.base import Estimate, join_flags, topology_flags
from conncbf.core.estimation.comm import Channel
from conncbf.core.estimation.power import WARMUP_PER_ROBOT, check_rounds

#: k1 = k3 = GAIN_FACTOR·k2·λ̄2 at reset (λ̄2 the Fiedler bound of the initial graph)
GAIN_FACTOR = 2.0
#: k1 = MEAN_FACTOR·k3: the mean mode of y grows at k3 (1 − z²) − k1 (≤ k3 − k1 while z² ≥ 0), so
#: k1 > k3 removes the mean from the first round on, not only at the equilibrium (k1 > k2 λ2)
MEAN_FACTOR = 2.0
#: the sub-step is this fraction of the smallest Euler stability bound
TAU_SAFETY = 0.5
#: PI consensus gains relative to k3 (γ) and to k2 (K_P, K_I): the consensus runs faster than the
#: iteration: the disagreement modes decay at ≈ K_P λ ≫ k2 λ, while γ = k3 keeps z a local low-pass
GAMMA_FACTOR, KP_FACTOR, KI_FACTOR = 1.0, 20.0, 5.0


def fiedler_upper_bound(W: np.ndarray) -> float:
    """λ2 ≤ N/(N − 1)·min_i d_i (Fiedler 1973), d_i = Σ_j a_ij."""
    N = W.shape[0]
    return N / max(N - 1, 1) * float(W.sum(axis=1).min())


class YangEstimator:
    """``estimator.kind=yang``: Yang et al. 2010, Euler sub-steps of :func:`sub_step`."""

    name = "yang"

    def __init__(self, rounds: int = 20, channel: Channel | None = None, k2: float = 1.0,
                 warmup: int | None = None) -> None:
        self.rounds = check_rounds(rounds)
        #: rounds at rest in :meth:`reset` (None: WARMUP_PER_ROBOT·N)
        self.warmup = warmup
        self.channel = channel if channel is not None else Channel()
        self.k2 = k2
        self._X = np.zeros((0, 5))
        self._link: np.ndarray | None = None

    def reset(self, W: np.ndarray, rng: np.random.Generator) -> None:
        N = W.shape[0]
        self._rng = rng
        lam_ub = max(fiedler_upper_bound(W), 1e-9)
        self.k3 = GAIN_FACTOR * self.k2 * lam_ub
        self.k1 = MEAN_FACTOR * self.k3
        self.gamma = GAMMA_FACTOR * self.k3
        self.kp, self.ki = KP_FACTOR * self.k2, KI_FACTOR * self.k2
        self.channel.reset(N, 5, rng)
        # rows (y, z¹, z², w¹, w²): y random with mean(y²) ≈ 1, z at the local values
        y = rng.standard_normal(N)
        self._X = np.column_stack([y, y, y * y, np.zeros(N), np.zeros(N)])
        self._link = None
        tau = self.sub_step(W)
        for _ in range(WARMUP_PER_ROBOT * N if self.warmup is None else self.warmup):  # at rest, before step 0
            self._round(W, tau)

    def sub_step(self, W: np.ndarray) -> float:
        """The Euler sub-step τ of this graph (module docstring: the three stability bounds)."""
        lam_bar = 2.0 * float(W.sum(axis=1).max())
        a = self.gamma + self.kp * lam_bar
        bounds = [2.0 / a, 2.0 / (self.k2 * lam_bar + self.k3 + self.k1)]
        if self.ki > 0.0 and lam_bar > 0.0:
            bounds.append(a / (self.ki * lam_bar) ** 2)
        return TAU_SAFETY * min(bounds)

    def _round(self, W: np.ndarray, tau: float) -> None:
        X = self._X
        LX = self.channel.laplacian(W, X)
        y, z = X[:, 0], X[:, 1:3]
        alpha = np.column_stack([y, y * y])
        dy = -self.k1 * z[:, 0] - self.k2 * LX[:, 0] - self.k3 * (z[:, 1] - 1.0) * y
        dz = self.gamma * (alpha - z) - self.kp * LX[:, 1:3] + self.ki * LX[:, 3:5]
        dw = -self.ki * LX[:, 1:3]
        X[:, 0] += tau * dy
        X[:, 1:3] += tau * dz
        X[:, 3:5] += tau * dw

    def update(self, W: np.ndarray) -> Estimate:
        link = W > 0.0
        flags = [topology_flags(self._link, link)]
        self._link = link
        lam_ub = fiedler_upper_bound(W)
        if not (self.k3 > self.k2 * lam_ub and self.k1 > self.k2 * lam_ub):
            flags.append("gains")
        tau = self.sub_step(W)
        for _ in range(self.rounds):
            self._round(W, tau)
        if not np.isfinite(self._X).all():
            self.reset(W, self._rng)
            flags.append("reset")
        return self.estimate(join_flags(*flags))

    def estimate(self, flags: str = "") -> Estimate:
        """The robots' current estimates (no further rounds)."""
        X, N = self._X, self._X.shape[0]
        z2 = X[:, 2]
        ok = z2 > 0.0
        lam = (self.k3 / self.k2) * (1.0 - z2)
        v = np.where(ok, X[:, 0] / np.sqrt(N * np.where(ok, z2, 1.0)), 0.0)
        return Estimate(np.where(np.isfinite(lam), lam, math.nan), v, None,
                        join_flags(flags, "" if ok.all() else "no-norm"))


__all__ = ["GAIN_FACTOR", "TAU_SAFETY", "YangEstimator", "fiedler_upper_bound"]
