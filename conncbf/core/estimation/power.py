"""A decentralized deflated power iteration for λ2 and the Fiedler vector (Bertrand & Moonen,
"Distributed computation of the Fiedler vector with application to topology inference in ad hoc
networks", Signal Processing 93(5), 2013), the best of the estimators in the open-loop comparison
of docs/design.md#decentralized-connectivity.

Each robot i holds one component ``f_i`` of the iterate, the two terms of its quotient, a tracker
and three max-floods (one row of messages, :data:`_WIDTH` values, exchanged each round with the
current neighbours over a :class:`~conncbf.core.estimation.comm.Channel`):

* power step ``f ← (I − L/c) f`` with one team-wide ``c``: in the first window ``2(N − 1)·a_max``
  (every robot knows N and the weight bound a_max of eq. (weight): no message needed), then
  ``max(2·d̄, 2·λ̃)`` with d̄ the max-flooded weighted degree and λ̃ the min-flooded λ̂
  (Gershgorin: ``λ_N ≤ 2 max_i d_i``),
  so the eigenvalues ``1 − λ_k/c`` lie in [0, 1] and, on vectors orthogonal to ``1``, the largest
  is ``1 − λ2/c``: the iterate turns to v2 at the rate ``(c − λ3)/(c − λ2)`` per round. A flood
  runs over a window of N − 1 ≥ diameter rounds, so on a perfect channel every robot ends the
  window with the same value;
* robot i's estimate is its neighbourhood quotient ``λ̂2,i = Σ_{j∈N̄i} w_ij f_j (Lf)_j / Σ w_ij f_j²``
  (``w_ij = a_ij``, own weight 1; the neighbours' terms of the last round): exact for every robot
  once f is an eigenvector, defined where ``f_i ≈ 0``;
* scale: each round is multiplied by the common ``1/(1 − λ̃/c)`` (λ̃ the min-flooded λ̂ of the
  last window: the min, because robots far from a weak cut read λ3-like values while the iterate
  still carries v3, and a deflation dividing by λ3 would shrink v2 by λ2/λ3), and at each window boundary f is divided by the flooded ``max_j |f_j|``;
* deflation: ``1`` is the eigenvalue-1 direction of ``I − L/c``; every round preserves the mean
  of f (``1ᵀL = 0``, also on the lossy channel, whose rounds are sub-graph Laplacians), which grows
  from round-off only. At a window boundary once ``(t − t_last)·λ̃ ≥ DEFLATE_LOG·c`` the round is
  ``f ← L f / λ̃`` (mean 0); the v_k component is then multiplied by ``λ_k/λ2`` relative to v2,
  which the rounds since the last deflation have shrunk by more (:data:`DEFLATE_LOG`);
* ``v̂_i = f_i / √(N zq_i)`` with ``zq`` a first-order dynamic average-consensus tracker of
  ``mean(f²)`` (``z ← (I − L/c) z + Δq``), so ``Σ v̂_i² ≈ 1``.

Error bound: none (``estimator.margin_mode=bound`` is refused). For ``f ⟂ 1`` the team's Rayleigh
quotient is ≥ λ2 (Courant–Fischer), and its residual ``‖Lf − ρf‖/‖f‖`` bounds the distance from
ρ to *some* eigenvalue only; it lower-bounds λ2 only with a known gap to λ3, which the robots do
not have. The neighbourhood quotient is not a Rayleigh quotient of the team and may err either way.
"""

from __future__ import annotations

import math

import numpy as np

from conncbf.core.estimation.base import Estimate, join_flags, topology_flags
from conncbf.core.estimation.comm import Channel
from conncbf.errors import ParameterError, check_positive

#: a deflation round comes once the mean may have grown by e^DEFLATE_LOG relative to v2 (from
#: round-off 1e-16: to ≤ 1e-8), i.e. after ``DEFLATE_LOG·c/λ̃`` rounds. A
#: deflation multiplies each v_k component by λ_k/λ2 relative to v2 (r = λ3/λ2 > 1 for v3), the
#: rounds since the last one by ``((c − λ3)/(c − λ2))^{18c/λ2} ≤ e^{−18(r − 1)}``: net
#: ``r·e^{−18(r − 1)} < 1`` for every r > 1, so deflations never undo the convergence
DEFLATE_LOG = 18.0
#: a tracked quotient below this (or a non-positive zq) is not used as a divisor (the deflation
#: round divides by c instead)
_TINY = 1e-12
#: rounds the robots run at rest on the initial graph in :meth:`PowerEstimator.reset`, per robot
#: (N = 10: 500 rounds, the open-loop target's budget), so that the first control step starts
#: from a converged estimate instead of a random vector
WARMUP_PER_ROBOT = 50
#: message width: (f_i, f_i (L f)_i, f_i², zq_i) -- the iterate, the two terms of the
#: neighbourhood quotient (sent one round late), the tracker of mean(f²) -- and the three
#: max-floods (λ̂, weighted degree, |f|)
_WIDTH = 7


def check_rounds(rounds: int) -> int:
    """``estimator.rounds``: an integer ≥ 1."""
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or rounds < 1:
        raise ParameterError("estimator.rounds", rounds, "must be an integer >= 1")
    return int(rounds)


class PowerEstimator:
    """``estimator.kind=power``: the deflated power iteration with consensus normalisation."""

    name = "power"

    def __init__(self, rounds: int = 20, channel: Channel | None = None, a_max: float = 1.0,
                 warmup: int | None = None) -> None:
        self.rounds = check_rounds(rounds)
        #: rounds at rest in :meth:`reset` (None: WARMUP_PER_ROBOT·N)
        self.warmup = warmup
        self.channel = channel if channel is not None else Channel()
        self.a_max = check_positive("estimator.a_max", a_max)
        self.t = 0  # rounds run this episode (known to every robot: the control steps are synchronous)
        self._S = np.zeros((0, _WIDTH))  # each robot's row of messages
        self._prev = np.zeros(0)  # the last f_i² the tracker saw
        self._link: np.ndarray | None = None

    def reset(self, W: np.ndarray, rng: np.random.Generator) -> None:
        N = W.shape[0]
        self.window = max(N - 1, 1)  # ≥ the graph's diameter: a max-flood reaches every robot
        self.channel.reset(N, _WIDTH, rng)
        self._S = np.zeros((N, _WIDTH))
        self._S[:, 0] = rng.standard_normal(N)
        self._prev = np.zeros(N)
        self._lam = np.zeros(N)
        # each robot's c_i (first window: the message-free bound 2(N − 1)·a_max) and λ̃_i
        self._c = np.full(N, 2.0 * max(N - 1, 1) * self.a_max)
        self._g = np.zeros(N)
        self._last = np.zeros(N, dtype=np.int64)  # round of each robot's last deflation
        self._deflated = np.zeros(N, dtype=bool)  # each robot's first deflation done
        self._link = None
        self.t = 0
        for _ in range(WARMUP_PER_ROBOT * N if self.warmup is None else self.warmup):  # at rest, before step 0
            self._round(W)

    @property
    def c(self) -> np.ndarray:
        """(N,) each robot's iteration constant ``c_i`` (equal over the team on a perfect channel)."""
        return self._c

    def _round(self, W: np.ndarray) -> None:
        S, t, c = self._S, self.t, self._c
        ch = self.channel
        LS = ch.laplacian(W, S)
        f = S[:, 0].copy()
        Lf = LS[:, 0]
        if t > 0:
            # Σ_{j∈N̄i} a_ij s_j of last round's quotient terms s = (f (Lf), f²), the neighbours'
            # sent with this round's messages, plus the robot's own term (weight 1)
            acc = ch.neighbour_sum[:, 1:3] + S[:, 1:3]
            num, den = acc[:, 0], acc[:, 1]
            ok = (den > 0.0) & (num > 0.0)
            self._lam = np.where(ok, np.minimum(num / np.where(ok, den, 1.0), 0.5 * c), 0.0)
        # max-floods (−λ̂, weighted degree, |f|) over a window of ≥ diameter rounds: common values
        fl = S[:, 4:7]
        np.maximum(fl, ch.held_max(W, S, slice(4, 7)), out=fl)
        boundary = t % self.window == 0
        if boundary:
            if t > 0:
                self._g = -fl[:, 0]  # the flooded min λ̂ (the flood carries −λ̂)
                # a robot that heard no degree this window (isolated: Lf = 0, f stays put) keeps
                # its c, so it never divides by 0
                cn = np.maximum(2.0 * fl[:, 1], 2.0 * self._g)
                self._c = c = np.where(cn > 0.0, cn, self._c)
                m = np.where(fl[:, 2] > 0.0, fl[:, 2], 1.0)  # common rescale: max |f| = 1
                m2 = m * m
                f /= m
                Lf = Lf / m
                LS[:, 3] /= m2
                S[:, 3] /= m2
                ch.rescale(np.column_stack([m, m2, m2, m2]), slice(0, 4))
                self._prev /= m2
            fl[:, 0], fl[:, 1], fl[:, 2] = -self._lam, W.sum(axis=1), np.abs(f)
        q = f * f
        S[:, 3] += (q - self._prev) - LS[:, 3] / c
        self._prev = q
        S[:, 1] = f * Lf
        S[:, 2] = q
        g = self._g
        if boundary:
            # the mean grows by at most (1 − λ2/c)⁻¹ per round relative to v2: deflate once
            # e^{(t − t_last) λ̃/c} would exceed e^DEFLATE_LOG (from round-off 1e-16: 1e-8)
            # (and at the first boundary with messages received: the random start's mean)
            got = ch.degree > 0.0
            deflate = got & (~self._deflated | ((t - self._last) * g >= DEFLATE_LOG * c))
            self._deflated |= deflate
            if deflate.any():
                self._last = np.where(deflate, t, self._last)
                S[:, 0] = np.where(deflate, Lf / np.where(g > 0.0, g, c), (f - Lf / c) / np.maximum(1.0 - g / c, 0.5))
                self.t += 1
                return
        S[:, 0] = (f - Lf / c) * self._scale(g, c)
        self.t += 1

    @staticmethod
    def _scale(g: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The common growth factor ``1/(1 − λ̃/c)`` (λ̃ ≤ c/2: at most 2)."""
        return 1.0 / np.maximum(1.0 - g / c, 0.5)

    def update(self, W: np.ndarray) -> Estimate:
        link = W > 0.0
        flags = topology_flags(self._link, link)
        self._link = link
        for _ in range(self.rounds):
            self._round(W)
        return self.estimate(flags)

    def estimate(self, flags: str = "") -> Estimate:
        """The robots' current estimates (no further rounds): λ̂2,i the neighbourhood quotient,
        ``v̂_i = f_i/√(N zq_i)`` (0 where the tracker is not yet positive: flag ``no-norm``)."""
        S, N = self._S, self._S.shape[0]
        zq = S[:, 3]
        ok = np.isfinite(S).all(axis=1) & (zq > 0.0)
        lam = np.where(np.isfinite(self._lam) & (self.t > 1), self._lam, math.nan)
        v = np.where(ok, S[:, 0] / np.sqrt(N * np.where(ok, zq, 1.0)), 0.0)
        return Estimate(lam, v, None, join_flags(flags, "" if ok.all() else "no-norm"))


__all__ = ["DEFLATE_LOG", "PowerEstimator", "check_rounds"]
