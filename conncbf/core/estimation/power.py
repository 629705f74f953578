"""A decentralized deflated power iteration for λ2 and the Fiedler vector (Bertrand & Moonen,
"Distributed computation of the Fiedler vector with application to topology inference in ad hoc
networks", Signal Processing 93(5), 2013), the best of the estimators in the open-loop comparison
of docs/design.md#decentralized-connectivity.

Each robot i holds its components ``f_i`` of two iterates, the terms of its neighbourhood pencil,
two trackers and seven max-floods (one row of messages, :data:`_WIDTH` values, exchanged each
round with the current neighbours over a :class:`~conncbf.core.estimation.comm.Channel`; a
control step's rounds run in one compiled loop, :func:`power_rounds`). The first iterate ``f1``
is the power iteration below; the second ``f2`` keeps the eigenvector next to v2 (the band
bullet), so that the two span v2 and v3 and the robots read λ2 in their span whatever its
rotation: a single iterate follows the old eigenvector through a crossing (λ2 = λ3, where the
eigenvectors swap) and reads λ3 while λ2 falls.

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
* robot i's estimate: the smaller generalized eigenvalue θ1 of its neighbourhood pencil
  ``H_i = Σ_{j∈N̄i} w_ij F_j (LF)_jᵀ``, ``G_i = Σ_{j∈N̄i} w_ij F_j F_jᵀ`` of ``F = [f1 f2]``
  (``w_ij = a_ij``, own weight 1; the neighbours' terms of the last round), exact for every robot
  once F spans two eigenvectors (:func:`~conncbf.core.estimation.base.neighbourhood_quotients`),
  capped at f1's own quotient ``Σ w_ij f_j (Lf)_j / Σ w_ij f_j²`` (a basis that is not invariant
  may err either way), which is the reading of a robot with fewer than two neighbours or whose
  ``G_i`` is singular (:func:`~conncbf.core.estimation.base.pencil_reading`), and of a robot
  one of whose exchanges failed within the last window: on a lossy channel every round iterates
  another sub-graph and the iterates span no eigenspace (at 5 % loss the pencil took 5 of 20
  coverage runs at N = 10 out of C, f1's quotient 1). The Ritz vector of
  θ1 of the robot with the smallest λ̂ (the barrier's robot) is the estimate's vector
  (:func:`_read_estimate`); where its two Ritz values are within :data:`REPEATED_GAP` the pair
  is flagged ``repeated`` and the second Ritz vector comes too (the filter then keeps both
  eigenvalues' rows);
* band: f2 runs ``m`` rounds ``f ← (I − L/c2)·s f`` (``c2 = μ̄`` ≥ λ_N: every factor in [0, 1])
  and one ``f ← L f/λ̃`` (:func:`band_rounds`): the cycle's gain ``λ(1 − λ/c2)^m`` is the same at
  λ̃ and at λ̃3, the min-flooded second Ritz value, so the two eigenvectors near λ2 keep their mix
  in f2 while the mean and every other mode die out. With the gain peaked at λ̃ alone (the first
  version) f2 fell onto v2 within a few hundred rounds on drifting graphs, and the pencil of two
  near-parallel iterates read anything (0 for λ2 = 0.037, N = 20). Without a λ̃3 (no robot has a
  pencil: f2 has fallen onto f1's direction) the L round is ``f ← (L − λ̃) f/λ̃``, which removes the
  λ̃-eigenvector from f2;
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
* ``v̂_i = f_i / √(N Z)`` (one iterate; the Ritz combination of both: :func:`_combination`): ``zq``
  (one per iterate) is a first-order dynamic average-consensus tracker of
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
index: otherwise the old window's result re-enters every later flood). A robot's pencil terms are
those of the iterates its ``Lf`` was computed from (its own values as sent d rounds ago), and it
reads its own terms and iterates from the ring, as sent with the neighbours' terms it adds them to
(with the current ones the pencil mixed two times: a floor of 0.1–0.3 % after 8000 rounds on
static graphs, and 0.08–0.42 for λ2 = 0.27 at N = 4). f2's cycle keeps at least
:func:`delay_rounds` power rounds: the delayed iteration's fast modes decay at a root modulus
of up to :func:`fast_mode_modulus` (0.71 at d = 1, against ``1 − λ/c2`` ≈ 0 without delay), so
the band cycle's few rounds let the L round's gain ``λ_N/λ̃`` keep v_N in f2 (v4 in a team of four).
Measured on 20 static graphs at N = 10: rounds to 1 % 500 at d = 1 and 2 (100 at d = 0), median
error < 1e-8 after 8000.

Error bound: none (``estimator.margin_mode=bound`` is refused). For ``f ⟂ 1`` the team's Rayleigh
quotient is ≥ λ2 (Courant–Fischer), and its residual ``‖Lf − ρf‖/‖f‖`` bounds the distance from
ρ to *some* eigenvalue only; it lower-bounds λ2 only with a known gap to λ3, which the robots do
not have. The neighbourhood quotient is not a Rayleigh quotient of the team and may err either way.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from conncbf.core.estimation.base import Estimate, join_flags, pencil_reading, topology_flags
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
#: message columns: the every-round sums (f1, zq1, f2, zq2) -- the two iterates and their
#: trackers of mean(f²); the neighbourhood pencil's terms (f1·Lf1, f1², f2·Lf2, f2², f1·f2,
#: f1·Lf2, f2·Lf1: sent one round late); the robot's own weighted degree -- and the seven
#: max-floods (−λ̂, μ, |f1|, zq1, |f2|, zq2, −θ2)
_WIDTH = 19
#: the first _SUMMED columns enter the round's sums, the others its max-floods
_SUMMED = 12
#: the columns every round reads the sums of (f1, zq1, f2, zq2); the pencil's and the degree's
#: sums are read only in a window's boundary round (λ̂ and μ start their floods there) and in a
#: step's last round (the estimate), so the other rounds skip them (the same values, fewer products)
_EVERY_ROUND = 4
#: the flood columns: −λ̂, μ, max |f1|, max zq1, max |f2|, max zq2, −θ2 (θ2 a robot's second Ritz value)
_F_LAM, _F_MU, _F_F1, _F_Z1, _F_F2, _F_Z2, _F_TH2 = 12, 13, 14, 15, 16, 17, 18
#: two Ritz values within this relative gap are flagged ``repeated`` (λ2 ≈ λ3: the Fiedler
#: direction inside the estimated eigenspace is not unique)
REPEATED_GAP = 0.05
#: the estimate's vector is the Ritz combination of f1 and f2 only where the barrier robot's
#: neighbourhood correlation of the two is |ρ| ≤ MIXED; closer to parallel the pencil's second
#: direction is round-off and f1 is the vector (at 0.95 the guard also refused the combination
#: on a rectangle past its square, where f1 sat on v3 and the combination was v2)
MIXED = 0.99


def check_rounds(rounds: int) -> int:
    """``estimator.rounds``: an integer ≥ 1."""
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or rounds < 1:
        raise ParameterError("estimator.rounds", rounds, "must be an integer >= 1")
    return int(rounds)


@njit(cache=True, error_model="numpy")  # x/0 is ±inf or NaN as in NumPy (the estimate is then flagged)
def power_rounds(W, S, prev, lam, th2, pen, quiet, C, rho, At, P, c, c2, g, g3, Z, G, sc, last, deflated, t, window, rounds, dfac,
                 rhigh, buf, Ah, head, n_sent, U, loss, LS, nsum, nmax, deg):  # pragma: no cover - compiled
    """``rounds`` rounds of the iteration (module docstring) on the graph ``W``, in place on the
    robots' states: ``S`` (N, _WIDTH) their messages, ``prev`` (N, 2) the last f1², f2² the
    trackers saw, ``lam`` the robots' λ̂ (the smaller neighbourhood Ritz value), ``th2`` the larger
    one (NaN without a pencil), ``pen`` where λ̂ is the pencil's, ``quiet`` the rounds since the
    robot's last failed exchange, ``C`` (N, 4) the Ritz vectors of
    the two in (f1, f2) and ``rho`` the neighbourhood correlation of f1 and f2, ``At`` (N, 4) the
    (f1, f2, Z1, Z2) of the robot's last pencil terms and ``P`` those of its last pencil (the
    iterates its λ̂ and Ritz vectors belong to), ``c``, ``c2`` and ``g`` (λ̃) the iteration constants of f1 and f2, ``Z`` (N, 2) the
    common normalisers (the flooded max of the trackers carried forward by the predicted growth, 0
    before the first window), ``G`` (N, 2) the predicted growth of f² since the last window
    boundary, ``sc`` (N, 2) the per-round growth factors (the scale bullet of the module
    docstring), ``last`` (N, 2) the rounds of f1's last deflation and of f2's last L round and
    ``deflated`` the first deflation done; the channel's ring and outputs as in
    :func:`~conncbf.core.estimation.comm.exchange`. Returns ``(t, head, n_sent)`` after them."""
    N = S.shape[0]
    lag = buf.shape[0] - 1  # the channel's delay in rounds
    ptr, idx, wt, d_own = neighbour_lists(W)
    ok = np.empty(idx.size, dtype=np.bool_)
    r = 0
    delayed = buf.shape[0] > 1
    for k in range(rounds):
        for i in range(N):
            S[i, 11] = d_own[i]
        boundary = t % window == 0
        full = boundary or k == rounds - 1
        if delayed:
            Ah[head] = At  # the terms this round sends are of these iterates (exchange's slot)
        if full:
            head, n_sent, r = exchange(ptr, idx, wt, S, _SUMMED, _SUMMED, _WIDTH, buf, head, n_sent, U, r, loss, ok,
                                       LS, nsum, nmax, deg)
        else:
            head, n_sent, r = exchange(ptr, idx, wt, S, _EVERY_ROUND, _SUMMED, _WIDTH, buf, head, n_sent, U, r, loss,
                                       ok, LS, nsum, nmax, deg)
        # every exchange went through: no loss draw, and a delayed channel's ring is full
        every = U.shape[0] == 0 and (not delayed or n_sent >= buf.shape[0])
        for i in range(N):
            # the exchanges that went through this round; rounds since one failed (a lost
            # message): the robot reads its pencil only after more than a window of them
            n_ok = ptr[i + 1] - ptr[i]
            if not every:
                n_ok = 0
                for e in range(ptr[i], ptr[i + 1]):
                    if ok[e]:
                        n_ok += 1
            quiet[i] = 0 if n_ok < ptr[i + 1] - ptr[i] else quiet[i] + 1
            if t > 0 and full:
                # the neighbourhood pencil of last round's terms (the neighbours' sent with this
                # round's messages, plus the robot's own, weight 1): λ̂ its smaller Ritz value
                # (a delayed channel: the robot's own terms as sent with the values its
                # neighbours' terms arrived with, from the ring, and the iterates of those terms)
                own = buf[head, i] if delayed else S[i]
                a = np.empty(7)
                for col in range(7):
                    a[col] = nsum[i, 4 + col] + own[4 + col]
                # columns: f1·Lf1, f1², f2·Lf2, f2², f1·f2, f1·Lf2, f2·Lf1
                num, den = a[0], a[1]  # f1's quotient
                t1, t2, r0, r1, s0, s1, use = pencil_reading(a[1], a[4], a[3], a[0], a[5], a[6], a[2], n_ok + 1)
                th2[i] = t2  # (NaN without a pencil)
                use = use and quiet[i] > window
                pen[i] = use
                for col in range(4):
                    P[i, col] = Ah[head, i, col] if delayed else At[i, col]
                if use:
                    num, den = t1, 1.0
                    C[i, 0], C[i, 1], C[i, 2], C[i, 3] = r0, r1, s0, s1
                    rho[i] = a[4] / np.sqrt(a[1] * a[3])
                else:
                    C[i, 0], C[i, 1], C[i, 2], C[i, 3] = 1.0, 0.0, 0.0, 1.0
                    rho[i] = 0.0
                lam[i] = min(num / den, 0.5 * c[i]) if (den > 0.0 and num > 0.0) else 0.0
            # max-floods (−λ̂, μ, |f1|, zq1, |f2|, zq2, −θ2) over a window of ≥ diameter rounds: common values
            for col in range(_SUMMED, _WIDTH):
                if nmax[i, col] > S[i, col]:
                    S[i, col] = nmax[i, col]
            f1 = S[i, 0]
            Lf1 = LS[i, 0]
            Lz1 = LS[i, 1]
            f2 = S[i, 2]
            Lf2 = LS[i, 2]
            Lz2 = LS[i, 3]
            if boundary:
                if t > 0:
                    g_prev = g[i]
                    g[i] = -S[i, _F_LAM]  # the flooded min λ̂ (the flood carries −λ̂)
                    g3[i] = -S[i, _F_TH2]  # the flooded min of the second Ritz values
                    mu = S[i, _F_MU]
                    if mu > 0.0:
                        c2[i] = mu / dfac  # f2's factors 1 − λ/c2 in [0, 1] (delay: at half its limit)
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
                    # common rescales: max |f1| = max |f2| = 1
                    m1 = S[i, _F_F1] if S[i, _F_F1] > 0.0 else 1.0
                    m2 = S[i, _F_F2] if S[i, _F_F2] > 0.0 else 1.0
                    # the per-round growth that would have kept max |f| at 1 over the window
                    sc[i, 0] = min(max(sc[i, 0] * m1 ** (-1.0 / window), 1.0), 2.0)
                    sc[i, 1] = min(max(sc[i, 1] * m2 ** (-1.0 / window), 1.0), 2.0)
                    f1 /= m1
                    Lf1 /= m1
                    Lz1 /= m1 * m1
                    S[i, 1] /= m1 * m1
                    prev[i, 0] /= m1 * m1
                    f2 /= m2
                    Lf2 /= m2
                    Lz2 /= m2 * m2
                    S[i, 3] /= m2 * m2
                    prev[i, 1] /= m2 * m2
                    # the flooded trackers were sent at the last boundary: carried to this
                    # round by the growth predicted since (G), in the new scale
                    Z[i, 0] = S[i, _F_Z1] * G[i, 0] / (m1 * m1)
                    Z[i, 1] = S[i, _F_Z2] * G[i, 1] / (m2 * m2)
                    G[i, 0] = 1.0
                    G[i, 1] = 1.0
                    if delayed:
                        # its messages still in transit carry the old scale: the receivers
                        # convert them (the sender tags its later messages with the new one).
                        # Their flood columns belong to the old window: tagged with its index,
                        # the receivers leave them out of the new window's floods (−inf, the
                        # neutral value of a max). Without the tag the old window's result
                        # re-enters every later flood (a λ̂ of 0 then holds λ̃ at 0 for good)
                        for slot in range(buf.shape[0]):
                            row = buf[slot, i]
                            row[0] /= m1
                            row[2] /= m2
                            for col in (1, 4, 5):
                                row[col] /= m1 * m1
                            for col in (3, 6, 7):
                                row[col] /= m2 * m2
                            for col in (8, 9, 10):
                                row[col] /= m1 * m2
                            for col in range(_SUMMED, _WIDTH):
                                row[col] = -np.inf
                            Ah[slot, i, 0] /= m1
                            Ah[slot, i, 1] /= m2
                            Ah[slot, i, 2] /= m1 * m1
                            Ah[slot, i, 3] /= m2 * m2
                S[i, _F_LAM] = -lam[i]
                S[i, _F_MU] = d_own[i] + nsum[i, 11] / deg[i] if deg[i] > 0.0 else 2.0 * d_own[i]
                S[i, _F_F1] = abs(f1)
                S[i, _F_Z1] = S[i, 1]
                S[i, _F_F2] = abs(f2)
                S[i, _F_Z2] = S[i, 3]
                S[i, _F_TH2] = -th2[i] if np.isfinite(th2[i]) else -np.inf
            q1 = f1 * f1
            q2 = f2 * f2
            S[i, 1] += (q1 - prev[i, 0]) - Lz1 / c[i]
            S[i, 3] += (q2 - prev[i, 1]) - Lz2 / c[i]
            prev[i, 0] = q1
            prev[i, 1] = q2
            # the pencil terms of the iterates Lf was computed from: the current ones, or on a
            # delayed channel those sent `lag` rounds ago, in this round's scale (with the current
            # ones the pencil mixed two times and read 0.08–0.42 for λ2 = 0.27 at delay 2)
            e1, e2 = (buf[head, i, 0], buf[head, i, 2]) if delayed else (f1, f2)
            At[i, 0], At[i, 1], At[i, 2], At[i, 3] = e1, e2, Z[i, 0], Z[i, 1]
            S[i, 4] = e1 * Lf1
            S[i, 5] = e1 * e1
            S[i, 6] = e2 * Lf2
            S[i, 7] = e2 * e2
            S[i, 8] = e1 * e2
            S[i, 9] = e1 * Lf2
            S[i, 10] = e2 * Lf1
            # the mean grows by at most (1 − λ2/c)⁻¹ per round relative to v2: deflate once
            # e^{(t − t_last) λ̃/c} would exceed e^DEFLATE_LOG (from round-off 1e-16: 1e-8) (and
            # at the first boundary with messages received: the random start's mean)
            first = boundary and deg[i] > 0.0 and not deflated[i]
            if first or (boundary and deg[i] > 0.0 and (t - last[i, 0]) * g[i] >= DEFLATE_LOG * c[i]):
                deflated[i] = True
                last[i, 0] = t
                S[i, 0] = Lf1 / (g[i] if g[i] > 0.0 else c[i])
                rho1 = 1.0  # v2's factor λ2/λ̃, ≈ 1
            else:
                S[i, 0] = (f1 - Lf1 / c[i]) * sc[i, 0]
                rho1 = (1.0 - max(g[i], 0.0) / c[i]) * sc[i, 0]  # v2's factor (1 − λ2/c)·s, λ2 ≈ λ̃
            # f2, the band iterate: band_rounds rounds f ← (I − L/c2) f, then one f ← L f/λ̃, a
            # cycle whose gain λ(1 − λ/c2)^m is the same at λ̃ and λ̃3: the pair near λ2 keeps
            # its mix in f2 and the other modes (and the mean) die out. Without a λ̃3 (no robot's
            # pencil: f2 has fallen onto f1's direction) the round is f ← (L − λ̃) f/λ̃, which
            # removes the λ̃-eigenvector and leaves f2 the rest of the spectrum
            band = band_rounds(c2[i], g[i], g3[i]) if g[i] > 0.0 else window
            if delayed and g[i] > 0.0:
                band = max(band, delay_rounds(c2[i], g[i], dfac, lag, rhigh, window))
            since = t - last[i, 1]
            if first or (deg[i] > 0.0 and g[i] > 0.0 and since > band):
                last[i, 1] = t
                if g[i] > 0.0 and not np.isfinite(g3[i]):
                    S[i, 2] = Lf2 / g[i] - f2
                else:
                    S[i, 2] = Lf2 / (g[i] if g[i] > 0.0 else c2[i])
                rho2 = 1.0
            else:
                S[i, 2] = (f2 - Lf2 / c2[i]) * sc[i, 1]
                rho2 = (1.0 - max(g[i], 0.0) / c2[i]) * sc[i, 1]
            # mean(f²) grows by ρ² per round once f ≈ v2: the normaliser follows it, so that
            # v̂ = f/√(N Z) keeps its scale between the boundaries that refresh Z
            G[i, 0] *= rho1 * rho1
            Z[i, 0] *= rho1 * rho1
            G[i, 1] *= rho2 * rho2
            Z[i, 1] *= rho2 * rho2
        t += 1
    return t, head, n_sent


def fast_mode_modulus(delay: int) -> float:
    """The largest root modulus of ``z^{d+1} − z^d + f(d)`` (``f = delay_factor``): the slowest
    decay per round of f2's fastest mode ``λ_N ≤ μ̄ = c2·f(d)`` on a channel of delay d (its
    step ``a = λ_N/c2 ≤ f(d)``; 0 without delay, where it is not used)."""
    if delay <= 0:
        return 0.0
    coeffs = np.zeros(delay + 2)
    coeffs[0], coeffs[1], coeffs[-1] = 1.0, -1.0, delay_factor(delay)
    return float(np.abs(np.roots(coeffs)).max())


@njit(cache=True)
def slow_root(a, lag):  # pragma: no cover - compiled
    """The real root near ``1 − a`` of ``z^{lag+1} − z^lag + a``: the per-round factor of a slow
    mode of ``x_{t+1} = x_t − a·x_{t−lag}`` (Newton from 1; NaN where it has no real root above
    ``lag/(lag + 1)``, ``a > lag^lag/(lag + 1)^{lag+1}``)."""
    z = 1.0
    for _ in range(60):
        p = z ** (lag + 1) - z ** lag + a
        dp = (lag + 1) * z ** lag - lag * z ** (lag - 1)
        if dp <= 0.0:
            return np.nan
        step = p / dp
        z -= step
        if abs(step) < 1e-15:
            break
    return z if z > lag / (lag + 1.0) else np.nan


@njit(cache=True)
def delay_rounds(c2, g, dfac, lag, rhigh, window):  # pragma: no cover - compiled
    """On a channel of delay ``lag``: f2's power rounds between two L rounds such that the
    fastest mode (root modulus ≤ ``rhigh``, :func:`fast_mode_modulus`), amplified by at most
    ``μ̄/λ̃`` in the L round, loses against λ̃'s slow root ``r`` (:func:`slow_root`) over the cycle:
    ``m = ln(μ̄/λ̃)/ln(r/rhigh)`` (at most a window). Without it the band cycle's few rounds let
    the delayed iteration's complex roots (modulus ≈ √a at delay 1, against 1 − a without delay)
    keep v_N, and f2 fell onto v4 in a team of four."""
    r = slow_root(g / c2, lag)
    mu = c2 * dfac
    if not (r > rhigh) or not (mu > g):
        return window
    return min(window, max(1, int(np.ceil(np.log(mu / g) / np.log(r / rhigh)))))


@njit(cache=True)
def band_rounds(c2, g, g3):  # pragma: no cover - compiled
    """f2's power rounds m between two of its L rounds: the cycle's gain ``λ (1 − λ/c2)^m`` is the
    same at λ̃ and at λ̃3 (the flooded second Ritz value), ``m = ln(λ̃3/λ̃)/ln((c2 − λ̃)/(c2 − λ̃3))``,
    so that neither v2 nor v3 gains on the other in f2 and every mode outside [λ̃, λ̃3] loses;
    ``c2/λ̃ − 1`` (the gain's peak at λ̃) without a λ̃3 above λ̃."""
    if np.isfinite(g3) and g < g3 < c2:
        return max(1, int(np.log(g3 / g) / np.log((c2 - g) / (c2 - g3))))
    return max(1, int(c2 / g) - 1)


@njit(cache=True)
def _combination(P, c0, c1, best, v):  # pragma: no cover - compiled
    """``v = (c0 f1 + c1 f2)/√(N m)`` in place over the iterates of the robots' last pencils
    (``P``: the values the Ritz vectors belong to; the iterates have moved on since, each mode by
    its own factor), ``m = c0² Z1 + c1² Z2`` with the barrier robot's normalisers of those
    iterates (the two taken as orthogonal: their neighbourhood correlation is no estimate of the
    team's, it took the opposite sign on drifting graphs); False where m is not positive."""
    N = P.shape[0]
    m = c0 * c0 * P[best, 2] + c1 * c1 * P[best, 3]
    if not m > 0.0:
        return False
    s = 1.0 / np.sqrt(N * m)
    for i in range(N):
        v[i] = (c0 * P[i, 0] + c1 * P[i, 1]) * s
    return True


@njit(cache=True)
def _read_estimate(S, Z, P, lam, th2, pen, C, rho, started):  # pragma: no cover - compiled
    """:meth:`PowerEstimator.estimate`'s arrays: ``(λ̂, v̂, every robot normalised, repeated, θ2,
    v̂3)``. The vector is the Ritz vector of the robot with the smallest λ̂ (the barrier's robot)
    over the team's two iterates (:func:`_combination`): one vector, one common scale; f1 with its
    own normaliser where that robot does not read its pencil or has no Z yet. At a repeated pair
    (the two Ritz values of that robot within :data:`REPEATED_GAP`) also its second Ritz vector."""
    N = S.shape[0]
    lam_out = np.full(N, np.nan)
    lam3 = np.full(N, np.nan)
    v = np.zeros(N)
    v3 = np.zeros(N)
    all_ok = True
    best = -1
    for i in range(N):
        if started and np.isfinite(lam[i]):
            lam_out[i] = lam[i]
            if pen[i]:
                lam3[i] = th2[i]
            if best < 0 or lam[i] < lam[best]:
                best = i
    for i in range(N):
        for col in range(_SUMMED):  # the state (a flood may be −inf: nothing heard yet)
            all_ok = all_ok and np.isfinite(S[i, col])
    mixed = best >= 0 and P[best, 2] > 0.0 and P[best, 3] > 0.0 and pen[best] and abs(rho[best]) <= MIXED
    mixed = mixed and all_ok and _combination(P, C[best, 0], C[best, 1], best, v)
    repeated = mixed and th2[best] - lam[best] <= REPEATED_GAP * lam[best]
    if repeated:
        repeated = _combination(P, C[best, 2], C[best, 3], best, v3)
    if not mixed:
        for i in range(N):
            z = Z[i, 0] if Z[i, 0] > 0.0 else S[i, 1]
            ok = z > 0.0
            if ok:
                v[i] = S[i, 0] / np.sqrt(N * z)
            all_ok = all_ok and ok
    return lam_out, v, all_ok, repeated, lam3, v3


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
        self._rhigh = fast_mode_modulus(self.channel.delay)
        self.channel.reset(N, _WIDTH, rng)
        self._S = np.zeros((N, _WIDTH))
        self._S[:, 0] = rng.standard_normal(N)
        self._S[:, 2] = rng.standard_normal(N)
        self._prev = np.zeros((N, 2))  # the last f1², f2² the trackers saw
        self._lam = np.zeros(N)
        self._th2 = np.full(N, np.nan)  # the larger neighbourhood Ritz value
        self._pen = np.zeros(N, dtype=np.bool_)  # λ̂ from the pencil (pencil_reading)
        self._quiet = np.zeros(N, dtype=np.int64)  # rounds since the robot's last failed exchange
        self._At = np.zeros((N, 4))  # (f1, f2, Z1, Z2) of the last pencil terms
        self._P = np.zeros((N, 4))  # ... of the last pencil
        # a delayed channel: the At of each row in the channel's ring (the iterates its terms are of)
        self._Ah = np.zeros((self.channel.delay + 1, N, 4))
        self._C = np.zeros((N, 4))  # the Ritz vectors of λ̂ and of the second value in (f1, f2)
        self._C[:, 0] = 1.0
        self._C[:, 3] = 1.0
        self._rho = np.zeros(N)  # the neighbourhood correlation of f1 and f2
        # each robot's c_i (first window: the message-free bound 2(N − 1)·a_max), c2_i and λ̃_i
        self._c = np.full(N, 2.0 * max(N - 1, 1) * self.a_max / delay_factor(self.channel.delay))
        self._c2 = 2.0 * self._c
        self._g = np.zeros(N)
        self._g3 = np.full(N, np.nan)  # the flooded second Ritz value
        self._Z = np.zeros((N, 2))
        self._G = np.ones((N, 2))
        self._sc = np.ones((N, 2))
        self._last = np.zeros((N, 2), dtype=np.int64)  # rounds of f1's last deflation, f2's last L round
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
                W, self._S, self._prev, self._lam, self._th2, self._pen, self._quiet, self._C, self._rho, self._At, self._P, self._c, self._c2, self._g, self._g3,
                self._Z, self._G, self._sc, self._last,
                self._deflated, self.t, self.window, n, ch.factor, self._rhigh, ch.buf, self._Ah, ch.head,
                ch.n_sent,
                ch.draws(n), ch.loss,
                ch.LS, ch.neighbour_sum, ch.neighbour_max, ch.degree)
            rounds -= n

    def update(self, W: np.ndarray) -> Estimate:
        flags = topology_flags(self._link, W)
        self._link = np.array(W, dtype=float)  # a copy: a caller may reuse its buffer
        self._run(W, self.rounds)
        return self.estimate(flags)

    def estimate(self, flags: str = "") -> Estimate:
        """The robots' current estimates (no further rounds): λ̂2,i the neighbourhood quotient,
        ``v̂_i = f_i/√(N Z)`` with ``Z`` the common normaliser of the module docstring (before the
        first window has flooded it, the robot's own tracker ``zq_i``; 0 where neither is positive:
        flag ``no-norm``)."""
        lam, v, ok, repeated, lam3, v3 = _read_estimate(self._S, self._Z, self._P, self._lam, self._th2, self._pen, self._C,
                                                        self._rho, self.t > 1)
        return Estimate(lam, v, None, join_flags(flags, "repeated" if repeated else "", "" if ok else "no-norm"),
                        basis=self._P[:, :2].copy() if self._pen.any() else None, pencil=self._pen.copy(),
                        lambda3=lam3 if repeated else None, vector3=v3 if repeated else None)


__all__ = ["DEFLATE_LOG", "MIXED", "REPEATED_GAP", "PowerEstimator", "band_rounds", "check_rounds", "power_rounds"]
