"""A decentralized deflated power iteration for λ2 and the Fiedler vector (Bertrand & Moonen,
"Distributed computation of the Fiedler vector with application to topology inference in ad hoc
networks", Signal Processing 93(5), 2013), the best of the estimators in the open-loop comparison
of docs/design.md#decentralized-connectivity.

Each robot i holds one component ``f_i`` of the iterate, the two terms of its quotient, a tracker
and three max-floods (one row of messages, :data:`_WIDTH` values, exchanged each round with the
current neighbours over a :class:`~conncbf.core.estimation.comm.Channel`; a control step's
rounds run in one compiled loop, :func:`power_rounds`):

* power step ``f ← (I − L/c) f`` with one team-wide ``c``: in the first window ``2(N − 1)·a_max``
  (every robot knows N and the weight bound a_max of eq. (weight): no message needed), then
  ``c = max(μ̄/2 + λ̃, 2λ̃)`` with λ̃ > 0 the min-flooded λ̂ and μ̄ the max-flooded
  ``μ_i = d_i + Σ_j a_ij d_j / d_i`` (d_i the weighted degree; each robot sends its own, so
  ``Σ_j a_ij d_j`` is one more column of the round's product), and ``c = μ̄`` while λ̃ ≤ 0.
  **Why μ̄ bounds the spectrum**: ``xᵀLx = Σ a_ij (x_i − x_j)² ≤ Σ a_ij (|x_i| + |x_j|)²``, so
  λ_N(L) ≤ ρ(D + W), and ``D⁻¹(D + W)D`` (similar, non-negative) has row sums μ_i, which bound its
  spectral radius: ``λ_N ≤ max_i μ_i`` (Merris 1998, "A note on Laplacian graph eigenvalues",
  LAA 285; ≤ the Gershgorin bound 2·max_i d_i). **Why this c converges**: on vectors orthogonal
  to ``1`` the factors are ``1 − λ_k/c``; v2 dominates iff ``|1 − λ_N/c| < 1 − λ2/c``, i.e.
  ``2c > λ_N + λ2``, which ``c ≥ μ̄/2 + λ̃`` gives whenever λ̃ > λ2/2 (λ̃ ≥ λ2 once converged), and
  the rate ``max(c − λ3, λ_N − c)/(c − λ2)`` per round is that of the half-size constant (about
  twice as fast as ``c = 2·d̄``: ``benchmarks/README.md``). A flood runs over a window of
  N − 1 ≥ diameter rounds, so on a perfect channel every robot ends the window with the same
  value; on a lossy channel μ_i averages the degrees that arrived (an estimate of the bound);
* robot i's estimate is its neighbourhood quotient ``λ̂2,i = Σ_{j∈N̄i} w_ij f_j (Lf)_j / Σ w_ij f_j²``
  (``w_ij = a_ij``, own weight 1; the neighbours' terms of the last round): exact for every robot
  once f is an eigenvector, defined where ``f_i ≈ 0``;
* scale: each round is multiplied by a common growth factor ``s`` (1 at the start; at each
  window boundary ``s ← s·m^{−1/window}`` clipped to [1, 2], m the flooded ``max_j |f_j|`` of the
  window, by which f is then divided), so max |f| stays near 1 -- with a fixed factor
  ``1/(1 − λ̃/c)`` f decayed within each window whenever λ̃ (the min-flooded λ̂: the min, because
  robots far from a weak cut read λ3-like values while the iterate still carries v3, and a
  deflation dividing by λ3 would shrink v2 by λ2/λ3) was below the iterate's own rate, and each
  rescale by 1/m² then grew the tracker's neutral mode (its round-off) relative to f²;
* deflation: ``1`` is the eigenvalue-1 direction of ``I − L/c``; every round preserves the mean
  of f (``1ᵀL = 0``, also on the lossy channel, whose rounds are sub-graph Laplacians), which grows
  from round-off only. At a window boundary once ``(t − t_last)·λ̃ ≥ DEFLATE_LOG·c`` the round is
  ``f ← L f / λ̃`` (mean 0); the v_k component is then multiplied by ``λ_k/λ2`` relative to v2,
  which the rounds since the last deflation have shrunk by more (:data:`DEFLATE_LOG`);
* ``v̂_i = f_i / √(N Z)``: ``zq`` is a first-order dynamic average-consensus tracker of
  ``mean(f²)`` (``z ← (I − L/c) z + Δq``), whose mean is exact (``1ᵀL = 0``: ``Σ zq = Σ f²``,
  also on the lossy and delayed channels) while each robot's own value may be far from it in the
  loop (measured: 0.1–5× the mean); ``Z`` is its max over the team, flooded over the last window
  (rescaled with f) and carried forward by the growth of f² that every robot predicts for
  f ≈ v2: ``ρ² = ((1 − λ̃/c)·s)²`` per power round, 1 per deflation round (the flooded values
  were sent at the window's start, and f grows or decays by up to s per round in between: with Z
  held fixed between boundaries ``Σ v̂²`` ranged over 0.01–49 (5–95 % of the steps) in the paper's
  N = 40 run, with the carried Z over 0.25–1.04). Every robot divides by the same ``Z``, about
  ``≥ mean(f²) > 0`` (exactly so when f ∝ v2 and λ̃ = λ2), so the gradient of
  eq. (der_conn) from v̂ points the right way and is under-scaled by one common factor
  ``mean(f²)/Z`` (a CBF row scaled by s > 0 is the same row with gain α/s). Dividing by
  each robot's own zq_i instead gave gradients 0.02–9× the true norm, pointing up to 116° off
  (disgregative input, N = 10: ``benchmarks/README.md``).

Delay (``comm.delay = d ≥ 1``): a round reads every value as sent d rounds ago, so a mode of the
power step is ``x_{t+1} = x_t − (λ/c)·x_{t−d}``, which the loss-free ``c`` (``λ_N/c`` up to 2)
makes diverge. With delay ``c = μ̄/f(d)``, f the channel's
:func:`~conncbf.core.estimation.comm.delay_factor` (first window ``2(N − 1)·a_max/f(d)``): every
mode sits at half the delayed stability limit, where v2 still decays slowest. A window is
``(N − 1)(d + 1)`` rounds (a flood's hop takes d + 1 rounds), and at its boundary a robot's flood
values still in transit are left out of the new window's floods (as if tagged with the window's
index: otherwise the old window's result re-enters every later flood). Measured on 20 static
graphs at N = 10: median error 0.4 % after 2000 rounds at d = 1 and 2 (< 0.01 % at d = 0), and
0.1–0.3 % after 8000: a floor, likely from the quotient's own terms being d rounds fresher than
its neighbours'.

Error bound: none (``estimator.margin_mode=bound`` is refused). For ``f ⟂ 1`` the team's Rayleigh
quotient is ≥ λ2 (Courant–Fischer), and its residual ``‖Lf − ρf‖/‖f‖`` bounds the distance from
ρ to *some* eigenvalue only; it lower-bounds λ2 only with a known gap to λ3, which the robots do
not have. The neighbourhood quotient is not a Rayleigh quotient of the team and may err either way.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from conncbf.core.estimation.base import Estimate, join_flags, topology_flags
from conncbf.core.estimation.comm import Channel, delay_factor, exchange, neighbour_lists, rounds_per_call
from conncbf.errors import ParameterError, check_positive

#: a deflation round comes once the mean may have grown by e^DEFLATE_LOG relative to v2 (from
#: round-off 1e-16: to ≤ 1e-8), i.e. after ``DEFLATE_LOG·c/λ̃`` rounds. A
#: deflation multiplies each v_k component by λ_k/λ2 relative to v2 (r = λ3/λ2 > 1 for v3), the
#: rounds since the last one by ``((c − λ3)/(c − λ2))^{18c/λ2} ≤ e^{−18(r − 1)}``: net
#: ``r·e^{−18(r − 1)} < 1`` for every r > 1, so deflations never undo the convergence
DEFLATE_LOG = 18.0
#: rounds the robots run at rest on the initial graph in :meth:`PowerEstimator.reset`, per robot
#: (N = 10: 500 rounds, the open-loop target's budget), so that the first control step starts
#: from a converged estimate instead of a random vector
WARMUP_PER_ROBOT = 50
#: message width: (f_i, zq_i, f_i (L f)_i, f_i², d_i) -- the iterate, the tracker of mean(f²),
#: the two terms of the neighbourhood quotient (sent one round late), the robot's own weighted
#: degree: the summed columns -- and the four max-floods (−λ̂, μ, |f|, zq)
_WIDTH = 9
#: the first _SUMMED columns enter the round's sums, the others its max-floods
_SUMMED = 5
#: the columns every round reads the sums of (f, zq); the quotient's and the degree's sums are
#: read only in a window's boundary round (λ̂ and μ start their floods there) and in a step's
#: last round (the estimate), so the other rounds skip them (the same values, fewer products)
_EVERY_ROUND = 2


def check_rounds(rounds: int) -> int:
    """``estimator.rounds``: an integer ≥ 1."""
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or rounds < 1:
        raise ParameterError("estimator.rounds", rounds, "must be an integer >= 1")
    return int(rounds)


@njit(cache=True, error_model="numpy")  # x/0 is ±inf or NaN as in NumPy (the estimate is then flagged)
def power_rounds(W, S, prev, lam, c, g, Z, G, sc, last, deflated, t, window, rounds, dfac,
                 buf, head, n_sent, U, loss, LS, nsum, nmax, deg):  # pragma: no cover - compiled
    """``rounds`` rounds of the iteration (module docstring) on the graph ``W``, in place on the
    robots' states: ``S`` (N, _WIDTH) their messages, ``prev`` the last f_i² the tracker saw,
    ``lam`` the quotients λ̂, ``c`` and ``g`` (λ̃) the iteration constants, ``Z`` the common
    normaliser (the flooded max of the trackers carried forward by the predicted growth, 0 before
    the first window), ``G`` the predicted growth of f² since the last window boundary, ``sc`` the
    per-round growth factors (the scale bullet of the module docstring), ``last`` and
    ``deflated`` the deflation record; the channel's ring and outputs as in
    :func:`~conncbf.core.estimation.comm.exchange`. Returns ``(t, head, n_sent)`` after them."""
    N = S.shape[0]
    ptr, idx, wt, d_own = neighbour_lists(W)
    ok = np.empty(idx.size, dtype=np.bool_)
    r = 0
    delayed = buf.shape[0] > 1
    for k in range(rounds):
        for i in range(N):
            S[i, 4] = d_own[i]
        boundary = t % window == 0
        full = boundary or k == rounds - 1
        if full:
            head, n_sent, r = exchange(ptr, idx, wt, S, _SUMMED, _SUMMED, _WIDTH, buf, head, n_sent, U, r, loss, ok,
                                       LS, nsum, nmax, deg)
        else:
            head, n_sent, r = exchange(ptr, idx, wt, S, _EVERY_ROUND, _SUMMED, _WIDTH, buf, head, n_sent, U, r, loss,
                                       ok, LS, nsum, nmax, deg)
        for i in range(N):
            if t > 0 and full:
                # Σ_{j∈N̄i} a_ij s_j of last round's quotient terms s = (f (Lf), f²), the
                # neighbours' sent with this round's messages, plus the robot's own (weight 1)
                num = nsum[i, 2] + S[i, 2]
                den = nsum[i, 3] + S[i, 3]
                lam[i] = min(num / den, 0.5 * c[i]) if (den > 0.0 and num > 0.0) else 0.0
            # max-floods (−λ̂, μ, |f|, zq) over a window of ≥ diameter rounds: common values
            for col in range(5, 9):
                if nmax[i, col] > S[i, col]:
                    S[i, col] = nmax[i, col]
            f = S[i, 0]
            Lf = LS[i, 0]
            L3 = LS[i, 1]
            if boundary:
                if t > 0:
                    g_prev = g[i]
                    g[i] = -S[i, 5]  # the flooded min λ̂ (the flood carries −λ̂)
                    mu = S[i, 6]
                    if delayed:
                        if mu > 0.0:  # every mode at half the delayed stability limit (delay_factor)
                            c[i] = mu / dfac
                    elif g[i] > 0.0:
                        c[i] = max(0.5 * mu + g[i], 2.0 * g[i])
                    elif not deflated[i] and mu > 0.0:
                        c[i] = mu
                    # else: some robot's quotient was not positive this window, or a robot
                    # heard no degree (isolated: Lf = 0, f stays put): c and λ̃ stay as they
                    # were, so c never jumps to the slow bound and never divides by 0
                    if g[i] <= 0.0 and deflated[i]:
                        g[i] = g_prev
                    m = S[i, 7] if S[i, 7] > 0.0 else 1.0  # common rescale: max |f| = 1
                    m2 = m * m
                    # the per-round growth that would have kept max |f| at 1 over the window
                    sc[i] = min(max(sc[i] * m ** (-1.0 / window), 1.0), 2.0)
                    f /= m
                    Lf /= m
                    L3 /= m2
                    S[i, 1] /= m2
                    prev[i] /= m2
                    # the flooded trackers were sent at the last boundary: carried to this
                    # round by the growth predicted since (G), in the new scale
                    Z[i] = S[i, 8] * G[i] / m2
                    G[i] = 1.0
                    if delayed:
                        # its messages still in transit carry the old scale: the receivers
                        # convert them (the sender tags its later messages with the new one).
                        # Their flood columns belong to the old window: tagged with its index,
                        # the receivers leave them out of the new window's floods (−inf, the
                        # neutral value of a max). Without the tag the old window's result
                        # re-enters every later flood (a λ̂ of 0 then holds λ̃ at 0 for good)
                        for b in range(buf.shape[0]):
                            buf[b, i, 0] /= m
                            for col in range(1, 4):
                                buf[b, i, col] /= m2
                            for col in range(5, 9):
                                buf[b, i, col] = -np.inf
                S[i, 5] = -lam[i]
                S[i, 6] = d_own[i] + nsum[i, 4] / deg[i] if deg[i] > 0.0 else 2.0 * d_own[i]
                S[i, 7] = abs(f)
                S[i, 8] = S[i, 1]
            q = f * f
            S[i, 1] += (q - prev[i]) - L3 / c[i]
            prev[i] = q
            S[i, 2] = f * Lf
            S[i, 3] = q
            # the mean grows by at most (1 − λ2/c)⁻¹ per round relative to v2: deflate once
            # e^{(t − t_last) λ̃/c} would exceed e^DEFLATE_LOG (from round-off 1e-16: 1e-8) (and
            # at the first boundary with messages received: the random start's mean)
            if boundary and deg[i] > 0.0 and (not deflated[i] or (t - last[i]) * g[i] >= DEFLATE_LOG * c[i]):
                deflated[i] = True
                last[i] = t
                S[i, 0] = Lf / (g[i] if g[i] > 0.0 else c[i])
                rho = 1.0  # v2's factor λ2/λ̃, ≈ 1
            else:
                S[i, 0] = (f - Lf / c[i]) * sc[i]
                rho = (1.0 - max(g[i], 0.0) / c[i]) * sc[i]  # v2's factor (1 − λ2/c)·s, λ2 ≈ λ̃
            # mean(f²) grows by ρ² per round once f ≈ v2: the normaliser follows it, so that
            # v̂ = f/√(N Z) keeps its scale between the boundaries that refresh Z
            G[i] *= rho * rho
            Z[i] *= rho * rho
        t += 1
    return t, head, n_sent


@njit(cache=True)
def _read_estimate(S, Z, lam, started):  # pragma: no cover - compiled
    """:meth:`PowerEstimator.estimate`'s arrays: ``(λ̂, v̂, every robot normalised)``."""
    N = S.shape[0]
    lam_out = np.full(N, np.nan)
    v = np.zeros(N)
    all_ok = True
    for i in range(N):
        if started and np.isfinite(lam[i]):
            lam_out[i] = lam[i]
        z = Z[i] if Z[i] > 0.0 else S[i, 1]
        ok = z > 0.0
        for col in range(S.shape[1]):
            ok = ok and np.isfinite(S[i, col])
        if ok:
            v[i] = S[i, 0] / np.sqrt(N * z)
        all_ok = all_ok and ok
    return lam_out, v, all_ok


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
        self._link: np.ndarray | None = None

    def reset(self, W: np.ndarray, rng: np.random.Generator) -> None:
        N = W.shape[0]
        # ≥ the graph's diameter in hops, each hop taking delay + 1 rounds: a max-flood reaches
        # every robot within one window
        self.window = max(N - 1, 1) * (self.channel.delay + 1)
        self.channel.reset(N, _WIDTH, rng)
        self._S = np.zeros((N, _WIDTH))
        self._S[:, 0] = rng.standard_normal(N)
        self._prev = np.zeros(N)  # the last f_i² the tracker saw
        self._lam = np.zeros(N)
        # each robot's c_i (first window: the message-free bound 2(N − 1)·a_max) and λ̃_i
        self._c = np.full(N, 2.0 * max(N - 1, 1) * self.a_max / delay_factor(self.channel.delay))
        self._g = np.zeros(N)
        self._Z = np.zeros(N)
        self._G = np.ones(N)
        self._sc = np.ones(N)
        self._last = np.zeros(N, dtype=np.int64)  # round of each robot's last deflation
        self._deflated = np.zeros(N, dtype=np.bool_)  # each robot's first deflation done
        self._link = None
        self.t = 0
        self._run(W, WARMUP_PER_ROBOT * N if self.warmup is None else self.warmup)  # at rest, before step 0

    @property
    def c(self) -> np.ndarray:
        """(N,) each robot's iteration constant ``c_i`` (equal over the team on a perfect channel)."""
        return self._c

    def _run(self, W: np.ndarray, rounds: int) -> None:
        if rounds <= 0:
            return
        ch = self.channel
        W = np.ascontiguousarray(W, dtype=float)
        # in calls of at most MAX_DRAWS // N² rounds on a lossy channel (the same stream, the same
        # rounds: a call's last round also sums the quotient's columns, whose values the next
        # full round overwrites before anything reads them)
        chunk = rounds_per_call(ch, W.shape[0], rounds)
        while rounds > 0:
            n = min(rounds, chunk)
            self.t, ch.head, ch.n_sent = power_rounds(
                W, self._S, self._prev, self._lam, self._c, self._g, self._Z, self._G, self._sc, self._last,
                self._deflated, self.t, self.window, n, delay_factor(ch.delay), ch.buf, ch.head, ch.n_sent,
                ch.draws(n), ch.loss,
                ch.LS, ch.neighbour_sum, ch.neighbour_max, ch.degree)
            rounds -= n

    def update(self, W: np.ndarray) -> Estimate:
        link = W > 0.0
        flags = topology_flags(self._link, link)
        self._link = link
        self._run(W, self.rounds)
        return self.estimate(flags)

    def estimate(self, flags: str = "") -> Estimate:
        """The robots' current estimates (no further rounds): λ̂2,i the neighbourhood quotient,
        ``v̂_i = f_i/√(N Z)`` with ``Z`` the common normaliser of the module docstring (before the
        first window has flooded it, the robot's own tracker ``zq_i``; 0 where neither is positive:
        flag ``no-norm``)."""
        lam, v, ok = _read_estimate(self._S, self._Z, self._lam, self.t > 1)
        return Estimate(lam, v, None, join_flags(flags, "" if ok else "no-norm"))


__all__ = ["DEFLATE_LOG", "PowerEstimator", "check_rounds", "power_rounds"]
