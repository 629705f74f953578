"""Yang et al. 2010 (Automatica 46(2), "Decentralized estimation and control of graph
connectivity for mobile sensor networks"): a continuous-time power iteration with PI average
consensus, discretised by forward Euler with a stated stable sub-step, its gains scheduled from a
flooded Rayleigh-quotient bound (beyond the paper).

Robot i holds ``y_i`` and the PI consensus states ``z_i, w_i ∈ R³`` that estimate the team
averages of ``α_i = (y_i, y_i², y_i (L y)_i)`` (Freeman, Yang & Lynch 2006; Yang et al. use the
first two, the third feeds the gain schedule):

    ẏ_i  = −k1 z¹_i − k2 Σ_j a_ij (y_i − y_j) − k3 (z²_i − 1) y_i       (Yang et al. 2010)
    ż_i  = γ (α_i − z_i) − K_P Σ_j a_ij (z_i − z_j) + K_I Σ_j a_ij (w_i − w_j)
    ẇ_i  = −K_I Σ_j a_ij (z_i − z_j)

At the equilibrium ``z¹ = mean(y) = 0`` and ``L y = (k3/k2)(1 − z²) y``: y is an eigenvector with
``mean(y²) = z² = 1 − k2 λ/k3``; it is the Fiedler vector (the stable equilibrium) when
``k3 > k2 λ2`` and ``k1 > k2 λ2`` and the consensus is faster than the iteration. Robot i's
estimates: ``λ̂2,i = (k3/k2)(1 − z²_i)``, ``v̂_i = y_i / √(N z²_i)``. The PI consensus has no
steady-state error for a constant input (``ẇ = 0`` forces ``L z = 0``, the mean of ``ż`` forces
``z̄ = ᾱ``), so on a static graph the estimate is exact at the equilibrium.

**Rates (the linearisation at the equilibrium, Laplacian modes; τ the sub-step).** Per round:

* iteration: the v_k component relative to v2 decays at ``k2 (λ_k − λ2) τ`` (slowest k = 3);
* mean loop: ``ȳ, z̄¹`` obey ``s² + (γ − k2 λ2) s + γ (k1 − k2 λ2) = 0`` -- stable iff
  ``γ > k2 λ2`` and ``k1 > k2 λ2`` (the mean is removed only through the filtered ``z̄¹``);
* amplitude loop: ``mean(y²), z̄²`` obey ``s² + γ s + 2 γ (k3 − k2 λ2) = 0``;
* consensus disagreement in mode λ: ``s² + (γ + K_P λ) s + K_I² λ² = 0``; its slow root
  ``≈ K_I² λ2²/(γ + K_P λ2)`` removes the bias of z at λ2;
* the z¹ feedback: in a slow consensus mode ``z¹_i`` follows the local ``y_i``, so ``−k1 z¹``
  damps that mode of y too. The v2-against-v_k competition slows to
  ``≈ k2 (λ_k − λ2)/(1 + k1 γ/(K_I² λ2²))``: with λ3 ≫ λ2 (a weak cut) and k1, γ of the order of
  λ3, the v3 equilibrium is unstable only by that margin (seed 9 of the benchmark graphs at
  N = 10, λ3/λ2 = 73, gains at λ3, K_P = 3 k2: growth 3.9e-5 against k2 (λ3 − λ2) = 0.12), and the
  estimate sits at λ3. This is the "consensus faster than the iteration" condition in numbers: it
  needs ``K_I λ2 ≳ √(k1 γ)``, i.e. a separation K_P/k2 ∝ λ3/λ2, and τ shrinks as 1/K_P.

Every rate is a graph scale (λ2, λ3 − λ2) times τ ∝ 1/λ̄: the estimator needs ``O(λ̄/λ2)`` rounds
and more on graphs with a weak cut. Measured with the first gains (``K_P = 20 k2``, ``K_I = 5 k2``,
``γ = k3 = 2 k2 λ̄2``, ``k1 = 2 k3``, ``TAU_SAFETY = 0.5``): the slowest mode of the linearised
Euler map decayed at a median 4.1e-4 per round (8 static graphs, N = 10; the power iteration's
``(λ3 − λ2)/(c − λ2)`` is 2.9e-2), and from a random start the amplitude collapsed (``mean(y²)``
0.03 against the equilibrium's 0.53) while ``z̄²`` lagged at the slow rate γ = k3 ∝ λ̄2, and the
mean mode came back (76 % of ``‖y‖²`` after 4000 rounds on one graph) because the mean loop's
damping ``γ − k3 (1 − z²)`` vanishes as z² → 0. The Euler bound below was never violated.

**Gains.** Each robot's gain scale λ̃_i: at reset λ̄2 = N/(N − 1)·min_i d_i ≥ λ2 (Fiedler 1973;
d_i the weighted degree, which a min-flood gives every robot in ≤ diameter rounds); then at the
end of each window of N − 1 rounds (≥ the diameter) the smaller of λ̄2 and the window's max-flood
of the robots' tracked Rayleigh quotients ``ρ̂_i = z³_i/(z²_i − (z¹_i)²)`` of y. Once the consensus
has converged ``ρ̂_i = yᵀL y/‖y − ȳ‖² ≥ λ2`` (Courant–Fischer) for any y, and → λ2 as y → v2, so the
gains approach the best fixed gains for the graph (those with λ̃ = λ2) while keeping the
conditions. ``k3 = GAIN_FACTOR·k2·λ̃``, ``k1 = MEAN_FACTOR·k3``, ``γ = GAMMA_FACTOR·k2·λ̃`` (all
> k2 λ̃ ≥ k2 λ2: the three conditions above), ``K_P = KP_FACTOR·k2`` (the proportional consensus
rate ``K_P λ`` is KP_FACTOR times the iteration's ``k2 λ`` in every mode: the time-scale
separation), ``K_I = KI_FACTOR·K_P``. The factors were picked by the median error after 2000
rounds over the 30 benchmark graphs at N = 10: with (GAIN, MEAN, GAMMA, KI) = (1.5, 1.5, 2, 0.7),
K_P = 3, 4, 6, 10, 15 k2 gave 0.028, 0.038, 0.0074, 0.019, 0.081; MEAN_FACTOR = 1.2 at K_P = 6 k2
gave 0.0057 (the shipped factors). With the gains fixed at λ̃ = λ̄2 (commit 823a504)
the median at N = 10 was 0.2 after 2000 rounds and 0.013 after 4000. A step whose gains fail
``k3, k1, γ > k2·min(λ̄2, Rayleigh quotient of y)`` on its graph is flagged ``gains``.

**Stable sub-step.** Per Laplacian mode λ ∈ [0, λ̄], λ̄ = 2·max_i d_i ≥ λ_N (Gershgorin), the PI
consensus is ``(ż, ẇ) = [[−(γ + K_P λ), K_I λ], [−K_I λ, 0]] (z, w)`` with characteristic
polynomial ``s² + (γ + K_P λ) s + K_I² λ² = 0``. Forward Euler ``|1 + τ s| < 1`` holds for real roots
if ``τ < 2/(γ + K_P λ)`` (|s| ≤ γ + K_P λ) and for complex roots iff ``τ < (γ + K_P λ)/(K_I² λ²)``;
both are smallest at λ = λ̄. The linear part of the y-dynamics, ``−k2 L − k3 (z² − 1) − k1 (z¹ term)``,
has modes ≥ −(k2 λ̄ + k3 + k1) (at z² ≥ 0), stable for ``τ < 2/(k2 λ̄ + k3 + k1)``. So

    τ = TAU_SAFETY · min(2/(γ + K_P λ̄), (γ + K_P λ̄)/(K_I λ̄)², 2/(k2 λ̄ + k3 + k1)),

each robot's from its own gains (equal over the team on a perfect channel), recomputed every
round (the robots would flood the max degree), and multiplied on a channel of delay d by
:func:`~conncbf.core.estimation.comm.delay_factor` (its real modes then stay at half the delayed
Euler map's stability limit; the window is ``(N − 1)(d + 1)`` rounds and a robot's flood value
still in transit at a boundary is left out of the new window's flood, as in ``power``); a
non-finite state resets the estimator (flag ``reset``). One sub-step is one round (one message exchange of ``(y, z, w)`` and the flood). State
and gains are kept across control steps (warm start). A control step's rounds (and the warm-up at
reset) run in one compiled loop, :func:`yang_rounds`, on the graph's neighbour lists, as
:func:`~conncbf.core.estimation.power.power_rounds` does.

**Loss.** On a lossy channel (``comm.py``: an exchange counts in a round with probability
``(1 − p)²``) every Laplacian product is that of a random sub-graph with mean ``(1 − p)² L``, so the
iteration settles at ``k3 (1 − z²) = k2 (1 − p)² λ2`` and ``(k3/k2)(1 − z²)`` reads ``(1 − p)² λ2``
(measured at N = 10 before this correction: λ̂2/λ2 = 0.88–0.95 at p = 0.05, 0.61–0.72 at p = 0.2).
Each robot divides by its own fraction ``q̂_i = Σ_t Σ_j a_ij e_ij / Σ_t Σ_j a_ij`` of weighted
exchanges that went through since reset (it counts its own acknowledgements: no message), an
unbiased estimate of ``(1 − p)²`` for independent losses. The Rayleigh quotient and the gain
schedule see the same factor on both sides (``k3 > k2 (1 − p)² λ2`` is the condition of the mean
dynamics), so they need no correction; the ``gains`` check multiplies its bound by q̂_i.

Error bound: none (``estimator.margin_mode=bound`` is refused): the estimate is an equilibrium of
the dynamics, with no residual the robots could bound.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from conncbf.core.estimation.base import Estimate, join_flags, topology_flags
from conncbf.core.estimation.comm import Channel, delay_factor, exchange, neighbour_lists, rounds_per_call
from conncbf.core.estimation.power import check_rounds

#: k3 = GAIN_FACTOR·k2·λ̃ (λ̃ the gain scale of the window, ≥ λ2): the equilibrium
#: ``z² = 1 − k2 λ2/k3`` amplifies an error δ of z² into ``(k3/(k2 λ2)) δ`` of λ̂2/λ2
GAIN_FACTOR = 1.5
#: k1 = MEAN_FACTOR·k3 (> k2 λ̃ ≥ k2 λ2: the mean loop's condition)
MEAN_FACTOR = 1.2
#: the sub-step is this fraction of the smallest Euler stability bound
TAU_SAFETY = 0.9
#: γ = GAMMA_FACTOR·k2·λ̃ (> k2 λ2: the mean loop's condition), K_P = KP_FACTOR·k2 (the
#: time-scale separation), K_I = KI_FACTOR·K_P (module docstring: "Gains")
GAMMA_FACTOR, KP_FACTOR, KI_FACTOR = 2.0, 6.0, 0.7
#: rounds at rest in :meth:`YangEstimator.reset`, per robot (N = 10: 4000 rounds, where the
#: open-loop median error of benchmarks/README.md is below 1e-4)
WARMUP_PER_ROBOT = 400
#: message width: y, z = (z¹, z², z³), w = (w¹, w², w³) and the max-flood of the Rayleigh quotient
_WIDTH = 8
#: the first _SUMMED columns (y, z, w) enter the round's Laplacian products, the last one its max-flood
_SUMMED = 7
#: a tracked variance of y at or below this fraction of the tracked mean(y²) gives no quotient
_VAR_TINY = 1e-6
#: a tracked z² below this (the equilibrium's is 1 − 1/GAIN_FACTOR = 1/3 at λ̃ = λ2) sends the
#: robot's gain scale back to the Fiedler bound: its k3 is at or below k2 λ2 and y is decaying
Z_LOW = 0.05


def fiedler_upper_bound(W: np.ndarray) -> float:
    """λ2 ≤ N/(N − 1)·min_i d_i (Fiedler 1973), d_i = Σ_j a_ij."""
    N = W.shape[0]
    return N / max(N - 1, 1) * float(W.sum(axis=1).min())


@njit(cache=True, error_model="numpy")  # x/0 is ±inf or NaN as in NumPy (update then resets)
def yang_rounds(W, X, lam_gain, k3, k1, gamma, heard, asked, k2, kp, ki, t, window, rounds, dfac,
                buf, head, n_sent, U, loss, LS, nsum, nmax, deg):  # pragma: no cover - compiled
    """``rounds`` rounds of the Euler-discretised dynamics (module docstring) on the graph ``W``, in
    place on the robots' states: ``X`` (N, _WIDTH) their messages (y, z¹, z², z³, w¹, w², w³, the
    flooded Rayleigh bound), ``lam_gain``, ``k3``, ``k1``, ``gamma`` their gains (rescheduled at
    each window boundary as :meth:`YangEstimator.set_gains`), ``heard`` and ``asked`` the sums of
    the heard fraction q̂ ("Loss"); the channel's ring and outputs as in
    :func:`~conncbf.core.estimation.comm.exchange`. Each round computes what
    :func:`fiedler_upper_bound`, :meth:`YangEstimator.rayleigh` and :meth:`YangEstimator.sub_step`
    do, robot by robot. Returns ``(t, head, n_sent)`` after them.

    The weighted degrees ``d_i = Σ_j a_ij`` are summed over the neighbour lists in increasing j (as
    the round's own degree): on a perfect channel ``heard = asked`` exactly."""
    N = X.shape[0]
    ptr, idx, wt, d_own = neighbour_lists(W)
    ok = np.empty(idx.size, dtype=np.bool_)
    d_min, d_max = np.inf, 0.0
    for i in range(N):
        d_min = min(d_min, d_own[i])
        d_max = max(d_max, d_own[i])
    ub = N / max(N - 1, 1) * d_min  # λ2 ≤ N/(N − 1)·min_i d_i (Fiedler 1973)
    lam_bar = 2.0 * d_max  # ≥ λ_N (Gershgorin): the sub-step's bound
    delayed = buf.shape[0] > 1
    r = 0
    for _ in range(rounds):
        # columns 0-6 summed, 7 (the Rayleigh bound) max-flooded
        head, n_sent, r = exchange(ptr, idx, wt, X, _SUMMED, _SUMMED, _WIDTH, buf, head, n_sent, U, r, loss, ok,
                                   LS, nsum, nmax, deg)
        boundary = t % window == 0
        for i in range(N):
            heard[i] += deg[i]
            asked[i] += d_own[i]
            fl = X[i, 7]
            nm = nmax[i, 7]
            if nm > fl or nm != nm:  # np.maximum: NaN wins
                fl = nm
            y, z1, z2, z3 = X[i, 0], X[i, 1], X[i, 2], X[i, 3]
            if boundary:
                if t > 0:
                    # the flooded max of the robots' Rayleigh quotients; the Fiedler bound where
                    # there is none or where z² has fallen below Z_LOW (no equilibrium: k3 ≤ k2 λ2)
                    lam = min(fl, ub) if (fl > 0.0 and z2 >= Z_LOW) else ub
                    lam_gain[i] = lam
                    k3[i] = GAIN_FACTOR * k2 * lam
                    k1[i] = MEAN_FACTOR * k3[i]
                    gamma[i] = GAMMA_FACTOR * k2 * lam
                # its flood values still in transit belong to the old window: tagged with its
                # index, the receivers leave them out (−inf, the neutral value of a max), as in
                # power_rounds
                for b in range(buf.shape[0] if delayed else 0):
                    buf[b, i, 7] = -np.inf
                # the robot's own tracked Rayleigh quotient z³/(z² − (z¹)²) starts the flood
                # (0: no value, a quotient is > 0)
                den = z2 - z1 * z1
                fl = 0.0
                if den > _VAR_TINY * abs(z2) and z3 > 0.0:
                    q = z3 / den
                    if np.isfinite(q):
                        fl = q
            X[i, 7] = fl
            # the sub-step: TAU_SAFETY · the smallest of the three Euler bounds at the robot's gains
            a = gamma[i] + kp * lam_bar
            b = min(2.0 / a, 2.0 / (k2 * lam_bar + k3[i] + k1[i]))
            if ki > 0.0 and lam_bar > 0.0:
                b = min(b, a / (ki * lam_bar) ** 2)
            tau = TAU_SAFETY * b * dfac  # comm.delay_factor: 1 without delay
            # forward Euler of (ẏ, ż, ẇ) with α = (y, y², y (L y)), all from the round's start
            Ly = LS[i, 0]
            g = gamma[i]
            dy = -k1[i] * z1 - k2 * Ly - k3[i] * (z2 - 1.0) * y
            dz1 = g * (y - z1) - kp * LS[i, 1] + ki * LS[i, 4]
            dz2 = g * (y * y - z2) - kp * LS[i, 2] + ki * LS[i, 5]
            dz3 = g * (y * Ly - z3) - kp * LS[i, 3] + ki * LS[i, 6]
            X[i, 0] = y + tau * dy
            X[i, 1] = z1 + tau * dz1
            X[i, 2] = z2 + tau * dz2
            X[i, 3] = z3 + tau * dz3
            for c in range(3):
                X[i, 4 + c] += tau * (-ki * LS[i, 1 + c])
        t += 1
    return t, head, n_sent


class YangEstimator:
    """``estimator.kind=yang``: Yang et al. 2010, Euler sub-steps of :meth:`sub_step`, gains
    scheduled per window from the flooded Rayleigh bound."""

    name = "yang"

    def __init__(self, rounds: int = 20, channel: Channel | None = None, k2: float = 1.0,
                 warmup: int | None = None) -> None:
        self.rounds = check_rounds(rounds)
        #: rounds at rest in :meth:`reset` (None: WARMUP_PER_ROBOT·N)
        self.warmup = warmup
        self.channel = channel if channel is not None else Channel()
        self.k2 = k2
        self.kp = KP_FACTOR * k2
        self.ki = KI_FACTOR * self.kp
        self.t = 0
        self._X = np.zeros((0, _WIDTH))
        self._heard = self._asked = np.zeros(0)
        self._link: np.ndarray | None = None
        self.set_gains(np.zeros(0))

    def set_gains(self, lam: np.ndarray) -> None:
        """Each robot's ``k3, k1, γ`` from its gain scale ``λ̃_i`` (module docstring: "Gains")."""
        self.lam_gain = np.array(lam, dtype=float)  # a copy: the rounds reschedule it in place
        self.k3 = GAIN_FACTOR * self.k2 * self.lam_gain
        self.k1 = MEAN_FACTOR * self.k3
        self.gamma = GAMMA_FACTOR * self.k2 * self.lam_gain

    def reset(self, W: np.ndarray, rng: np.random.Generator) -> None:
        N = W.shape[0]
        self._rng = rng
        # ≥ the graph's diameter in hops, each taking delay + 1 rounds: a max-flood reaches every robot
        self.window = max(N - 1, 1) * (self.channel.delay + 1)
        self.set_gains(np.full(N, max(fiedler_upper_bound(W), 1e-9)))
        self.channel.reset(N, _WIDTH, rng)
        # rows (y, z¹, z², z³, w¹, w², w³, flood): y random with mean(y²) ≈ 1, z at the local values
        y = rng.standard_normal(N)
        self._X = np.zeros((N, _WIDTH))
        self._X[:, 0], self._X[:, 1], self._X[:, 2] = y, y, y * y
        self._link = None
        self.t = 0
        self._heard = np.zeros(N)  # Σ over rounds of Σ_j a_ij e_ij (the exchanges that went through)
        self._asked = np.zeros(N)  # Σ over rounds of Σ_j a_ij
        self._run(W, WARMUP_PER_ROBOT * N if self.warmup is None else self.warmup)  # at rest, before step 0

    def sub_step(self, W: np.ndarray) -> np.ndarray:
        """Each robot's Euler sub-step τ_i on this graph (module docstring: the three stability
        bounds at its own gains; equal over the team when the gains are)."""
        lam_bar = 2.0 * float(W.sum(axis=1).max())
        a = self.gamma + self.kp * lam_bar
        b = np.minimum(2.0 / a, 2.0 / (self.k2 * lam_bar + self.k3 + self.k1))
        if self.ki > 0.0 and lam_bar > 0.0:
            b = np.minimum(b, a / (self.ki * lam_bar) ** 2)
        return TAU_SAFETY * b * delay_factor(self.channel.delay)

    def rayleigh(self) -> np.ndarray:
        """Each robot's tracked Rayleigh quotient ``z³_i/(z²_i − (z¹_i)²)`` of y (+inf where the
        tracked variance is not above ``_VAR_TINY·z²_i``: a y that has decayed to its mean carries
        no quotient)."""
        z = self._X[:, 1:4]
        den = z[:, 1] - z[:, 0] ** 2
        ok = (den > _VAR_TINY * np.abs(z[:, 1])) & (z[:, 2] > 0.0)
        return np.where(ok, z[:, 2] / np.where(ok, den, 1.0), np.inf)

    def gains_certified(self, W: np.ndarray) -> bool:
        """``k3, k1, γ > k2·q̂_i·λ̄`` for every robot, λ̄ the smaller of the Fiedler bound of this
        graph and the Rayleigh quotient of the team's y on it (both ≥ λ2: Fiedler 1973,
        Courant–Fischer), q̂_i the heard fraction (the lossy iteration's Laplacian is ``q L`` on
        average, "Loss"): the equilibrium is the Fiedler pair and the mean loop is stable (module
        docstring). The quotient is the one the robots' tracker converges to, computed here from
        y directly: the flag is the simulation's diagnostic, not a robot's decision."""
        y = self._X[:, 0] - self._X[:, 0].mean()
        yy = float(y @ y)
        L = np.diag(W.sum(axis=1)) - W
        bound = fiedler_upper_bound(W) if yy <= 0.0 else min(fiedler_upper_bound(W), float(y @ L @ y) / yy)
        gains = np.minimum(np.minimum(self.k3, self.k1), self.gamma)
        return bool((gains > self.k2 * self.heard() * bound).all())

    def _run(self, W: np.ndarray, rounds: int) -> None:
        """``rounds`` rounds of :func:`yang_rounds` on ``W``, the losses of a call drawn at once
        (:meth:`~conncbf.core.estimation.comm.Channel.draws`: the stream's order of a round-by-round
        draw)."""
        ch = self.channel
        W = np.ascontiguousarray(W, dtype=float)
        N = W.shape[0]
        chunk = rounds_per_call(ch, N, rounds)  # N = 40: the 16000-round warm-up, 205 MB of draws in one
        while rounds > 0:
            n = min(rounds, chunk)
            self.t, ch.head, ch.n_sent = yang_rounds(
                W, self._X, self.lam_gain, self.k3, self.k1, self.gamma, self._heard, self._asked,
                float(self.k2), float(self.kp), float(self.ki), self.t, self.window, n, ch.factor,
                ch.buf, ch.head, ch.n_sent,
                ch.draws(n), ch.loss, ch.LS, ch.neighbour_sum, ch.neighbour_max, ch.degree)
            rounds -= n

    def update(self, W: np.ndarray) -> Estimate:
        flags = [topology_flags(self._link, W)]
        self._link = np.array(W, dtype=float)  # a copy: a caller may reuse its buffer
        self._run(W, self.rounds)
        if not np.isfinite(self._X[:, :7]).all():
            self.reset(W, self._rng)
            flags.append("reset")
        if not self.gains_certified(W):
            flags.append("gains")
        return self.estimate(join_flags(*flags))

    def heard(self) -> np.ndarray:
        """Each robot's fraction ``q̂_i`` of weighted exchanges that went through since reset (1 on a
        perfect channel; → (1 − p)² at loss p)."""
        return np.where(self._asked > 0.0, self._heard / np.where(self._asked > 0.0, self._asked, 1.0), 1.0)

    def estimate(self, flags: str = "") -> Estimate:
        """The robots' current estimates (no further rounds): ``λ̂2,i = (k3/k2)(1 − z²_i)/q̂_i``
        (module docstring: "Loss")."""
        X, N = self._X, self._X.shape[0]
        z2 = X[:, 2]
        ok = z2 > 0.0
        q = self.heard()
        lam = (self.k3 / self.k2) * (1.0 - z2) / np.where(q > 0.0, q, 1.0)
        v = np.where(ok, X[:, 0] / np.sqrt(N * np.where(ok, z2, 1.0)), 0.0)
        return Estimate(np.where(np.isfinite(lam), lam, math.nan), v, None,
                        join_flags(flags, "" if ok.all() else "no-norm"))


__all__ = ["GAIN_FACTOR", "TAU_SAFETY", "WARMUP_PER_ROBOT", "YangEstimator", "fiedler_upper_bound", "yang_rounds"]
