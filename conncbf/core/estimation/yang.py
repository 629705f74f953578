"""Yang et al. 2010 (Automatica 46(2), "Decentralized estimation and control of graph
connectivity for mobile sensor networks"): a continuous-time power iteration with PI average
consensus, discretised by forward Euler with a stated stable sub-step.

Robot i holds ``y_i`` and the PI consensus states ``z_i, w_i ∈ R²`` that estimate the team
averages of ``α_i = (y_i, y_i²)`` (Freeman, Yang & Lynch 2006, eq. (5) of Yang et al.):

    ẏ_i  = −k1 z¹_i − k2 Σ_j a_ij (y_i − y_j) − k3 (z²_i − 1) y_i       (Yang et al., eq. (9))
    ż_i  = γ (α_i − z_i) − K_P Σ_j a_ij (z_i − z_j) + K_I Σ_j a_ij (w_i − w_j)
    ẇ_i  = −K_I Σ_j a_ij (z_i − z_j)

At the equilibrium ``z¹ = mean(y) = 0`` and ``L y = (k3/k2)(1 − z²) y``: y is an eigenvector with
``mean(y²) = z² = 1 − k2 λ/k3``; it is the Fiedler vector (the stable equilibrium, Yang et al.
Thm. 1) when ``k3 > k2 λ2`` and ``k1 > k2 λ2`` and the consensus is faster than the iteration.
Robot i's estimates: ``λ̂2,i = (k3/k2)(1 − z²_i)``, ``v̂_i = y_i / √(N z²_i)``. The PI consensus
has no steady-state error for a constant input (``ẇ = 0`` forces ``L z = 0``, the mean of ``ż``
forces ``z̄ = ᾱ``), so on a static graph the estimate is exact at the equilibrium.

**Rates (the linearisation at the equilibrium, modes of L; τ the sub-step).** Per round:

* iteration: the v_k component relative to v2 decays at ``k2 (λ_k − λ2) τ`` (slowest k = 3);
* mean loop: ``ȳ, z̄¹`` obey ``s² + (γ − k2 λ2) s + γ (k1 − k2 λ2) = 0`` -- stable iff
  ``γ > k2 λ2`` and ``k1 > k2 λ2`` (the filtered mean feeds back through ``k1``);
* amplitude loop: ``mean(y²), z̄²`` obey ``s² + γ s + 2 γ (k3 − k2 λ2) = 0``;
* consensus disagreement in mode λ: ``s² + (γ + K_P λ) s + K_I² λ² = 0``, whose slow root
  ``≈ K_I² λ2² / (γ + K_P λ2)`` removes the bias of z at λ2 (it is ≤ K_I² λ2/K_P: the PI
  consensus is never faster than the graph's λ2);
* the z¹ feedback slows the v_k (k ≥ 3) iteration by ``1 + k1 γ/(K_I² λ_k²)`` (the local
  ``z¹_i`` follows the local ``y_i``).

Every rate is a graph scale (λ2, λ3 − λ2) times τ ∝ 1/λ̄, so the estimator needs ``O(λ̄/λ2)``
rounds whatever the gains; the consensus and mean rates are ∝ λ2 where the iteration's is ∝
λ3 − λ2. Measured (docs/design.md#decentralized-connectivity, 10 static graphs, N = 10): the
slowest mode of the linearised Euler map decays at a median 3.5e-3 per round (the power
iteration's ``(λ3 − λ2)/(c − λ2)`` is 2.9e-2); with the gains before issue 24 (``K_P = 20 k2``,
``γ = k3``, ``TAU_SAFETY = 0.5``) at 4.1e-4.

**Gains.** λ2 ≤ λ̄2 = N/(N − 1)·min_i d_i (Fiedler 1973; d_i the weighted degree, which a
min-flood gives every robot in ≤ diameter rounds). At reset ``k3 = GAIN_FACTOR·k2·λ̄2``,
``k1 = MEAN_FACTOR·k3``, ``γ = GAMMA_FACTOR·k2·λ̄2`` (all > k2 λ̄2 ≥ k2 λ2: the three conditions
above), ``K_P = KP_FACTOR·k2`` (the consensus's proportional rate ``K_P λ`` is KP_FACTOR times the
iteration's ``k2 λ`` in every mode: the time-scale separation), ``K_I = KI_FACTOR·K_P``. The
factors maximise the median slowest rate of the linearised Euler map over static random graphs
(N = 10; KP_FACTOR = 2 gives a median 3.0e-3 per round, 3 gives 3.5e-3, 6 gives 2.9e-3, and
1 leaves the equilibrium unstable on some graphs): τ shrinks as 1/K_P, so the separation is the
smallest that keeps the equilibrium stable with margin. A later step whose bound exceeds ``k3/k2``, ``k1/k2`` or
``γ/k2`` is flagged ``gains`` (the conditions can no longer be certified).

**Stable sub-step.** Per Laplacian mode λ ∈ [0, λ̄], λ̄ = 2·max_i d_i ≥ λ_N (Gershgorin), the PI
consensus is ``(ż, ẇ) = [[−(γ + K_P λ), K_I λ], [−K_I λ, 0]] (z, w)`` with characteristic
polynomial ``s² + (γ + K_P λ) s + K_I² λ² = 0``. Forward Euler ``|1 + τ s| < 1`` holds for real roots
if ``τ < 2/(γ + K_P λ)`` (|s| ≤ γ + K_P λ) and for complex roots iff ``τ < (γ + K_P λ)/(K_I² λ²)``;
both are smallest at λ = λ̄. The linear part of the y-dynamics, ``−k2 L − k3 (z² − 1) − k1 (z¹ term)``,
has modes ≥ −(k2 λ̄ + k3 + k1) (at z² ≥ 0), stable for ``τ < 2/(k2 λ̄ + k3 + k1)``. So

    τ = TAU_SAFETY · min(2/(γ + K_P λ̄), (γ + K_P λ̄)/(K_I λ̄)², 2/(k2 λ̄ + k3 + k1)),

recomputed from each step's graph (the robots would flood the max degree); a non-finite state
resets the estimator (flag ``reset``). One sub-step is one round (one message exchange of
``(y, z, w)``). The gains are kept across control steps and so is the state (warm start).

Error bound: none (``estimator.margin_mode=bound`` is refused): the estimate is an equilibrium of
the dynamics, with no residual the robots could bound.
"""

from __future__ import annotations

import math

import numpy as np

from conncbf.core.estimation.base import Estimate, join_flags, topology_flags
from conncbf.core.estimation.comm import Channel
from conncbf.core.estimation.power import check_rounds

#: k3 = GAIN_FACTOR·k2·λ̄2 at reset (λ̄2 the Fiedler bound of the initial graph): the equilibrium
#: ``z² = 1 − k2 λ2/k3`` amplifies an error δ of z² into ``(k3/(k2 λ2)) δ`` of λ̂2/λ2, so k3 is
#: kept near the bound
GAIN_FACTOR = 1.2
#: k1 = MEAN_FACTOR·k3 (> k2 λ̄2: the mean loop's condition)
MEAN_FACTOR = 1.5
#: the sub-step is this fraction of the smallest Euler stability bound
TAU_SAFETY = 0.9
#: γ = GAMMA_FACTOR·k2·λ̄2 (> k2 λ2: the mean loop's condition; larger slows the consensus's
#: slow root K_I² λ2²/(γ + K_P λ2)), K_P = KP_FACTOR·k2 (the time-scale separation), K_I =
#: KI_FACTOR·K_P (module docstring: "Gains")
GAMMA_FACTOR, KP_FACTOR, KI_FACTOR = 1.1, 3.0, 0.7
#: rounds at rest in :meth:`YangEstimator.reset`, per robot (N = 10: 3000 rounds, where the
#: open-loop median error is below 1e-4 in benchmarks/README.md)
WARMUP_PER_ROBOT = 300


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
        self.gamma = GAMMA_FACTOR * self.k2 * lam_ub
        self.kp = KP_FACTOR * self.k2
        self.ki = KI_FACTOR * self.kp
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

    def gains_certified(self, W: np.ndarray) -> bool:
        """``k3, k1, γ > k2·λ̄2`` on this graph (λ̄2 ≥ λ2 the Fiedler bound): the equilibrium is the
        Fiedler pair and the mean loop is stable (module docstring: "Rates")."""
        bound = self.k2 * fiedler_upper_bound(W)
        return min(self.k3, self.k1, self.gamma) > bound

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
        if not self.gains_certified(W):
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


__all__ = ["GAIN_FACTOR", "TAU_SAFETY", "WARMUP_PER_ROBOT", "YangEstimator", "fiedler_upper_bound"]
