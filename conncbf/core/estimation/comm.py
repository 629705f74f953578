"""The robots' messages: one round = every robot reads its current neighbours' last messages.

A round of a decentralized estimator is a Laplacian product ``(L̃ s)_i = Σ_j a_ij e_ij (s_i − s_j)``
(Sec. III-A, ``L = D − W``), every value as sent ``d`` rounds ago. :class:`Channel` models the
issue's two faults:

* **loss** (``comm.loss = p``): each directed message ``j → i`` of each round is lost with
  probability p, independently (Bernoulli, drawn from the run's seeded generator). An exchange
  counts (``e_ij = e_ji = 1``) only when **both** directions arrived (each message carries the
  acknowledgement of the last one received; a pair survives a round with probability (1 − p)²);
  otherwise both robots drop the term for that round;
* **delay** (``comm.delay = d``): the values exchanged at round ``t`` are those sent at round
  ``t − d``, both ends alike (a ring buffer of the last ``d + 1`` sent values; nothing arrives in
  the first ``d`` rounds).

Why drop both ends and not hold the last received value: with either one-sided rule (hold the
last value, or drop at the receiver only) ``1ᵀL̃ ≠ 0``, so the team mean — the eigenvalue-1
direction of the power iteration — is fed every lost message and overtakes the Fiedler direction
(measured for the hold rule: the power iteration stopped converging at 0.1 % loss). With the
symmetric rule every round is the Laplacian of a sub-graph, which preserves the mean exactly.
A pair out of range (``a_ij = 0``) exchanges nothing.

One round is one compiled kernel, :func:`exchange` (Numba), which the estimators call from their
own compiled loops (:mod:`~conncbf.core.estimation.power`) or once per round through
:meth:`Channel.laplacian`: a control step's 20 rounds are then a few microseconds each instead
of some twenty NumPy calls each. The losses of all of a step's rounds are drawn in one call
(:meth:`Channel.draws`), in the order a round-by-round draw would take them from the stream."""

from __future__ import annotations

import numpy as np
from numba import njit

from conncbf.errors import ParameterError


def check_comm(loss: float, delay: int) -> tuple[float, int]:
    """``comm.loss`` ∈ [0, 1) and ``comm.delay`` an integer ≥ 0 (one-line errors naming the key)."""
    try:
        loss_f = float(loss)
    except (TypeError, ValueError):
        raise ParameterError("comm.loss", loss, "must be a real number in [0, 1)") from None
    if not 0.0 <= loss_f < 1.0:
        raise ParameterError("comm.loss", loss, "must be in [0, 1)")
    if isinstance(delay, bool) or not isinstance(delay, (int, np.integer)) or delay < 0:
        raise ParameterError("comm.delay", delay, "must be an integer >= 0 (rounds)")
    return loss_f, int(delay)


@njit(cache=True)
def exchange(W, S, n_sum, buf, head, n_sent, U, r, loss, ok, LS, nsum, nmax, deg):  # pragma: no cover - compiled
    """One round on the graph ``W`` (N, N): every robot sends its row of ``S`` (N, k).

    The values exchanged are those sent ``delay`` rounds ago (``buf`` (delay + 1, N, k) is the ring
    of sent rows, ``head`` its next slot, ``n_sent`` ≤ delay + 1 the rows in it; with delay 0 the
    current ``S``). The exchange ``j ↔ i`` counts (``ok[i, j]``) where ``a_ij > 0`` and, on a lossy
    channel (``U`` not empty), both directions arrived: ``U[r, i, j] ≥ loss`` and ``U[r, j, i] ≥
    loss`` (``U`` holds one uniform draw per directed message per arrived round; ``r`` indexes it).
    Writes, in the first ``n_sum`` columns, ``LS[i] = Σ_j a_ij e_ij (old_i − old_j)`` and ``nsum[i]
    = Σ_j a_ij e_ij old_j``, in the others ``nmax[i] = max_{j: e_ij} old_j`` (−inf without one),
    and ``deg[i] = Σ_j a_ij e_ij``; returns ``(head, n_sent, r)`` after the round (nothing has
    arrived while ``n_sent < delay + 1``: every term 0)."""
    N, k = S.shape
    D = buf.shape[0]
    old = S
    if D > 1:
        buf[head] = S
        head = (head + 1) % D
        if n_sent < D:
            n_sent += 1
        if n_sent < D:
            ok[:, :] = False
            LS[:, :] = 0.0
            nsum[:, :] = 0.0
            nmax[:, :] = -np.inf
            deg[:] = 0.0
            return head, n_sent, r
        old = buf[head]  # the oldest row in the full ring: sent D − 1 = delay rounds ago
    lossy = U.shape[0] > 0
    for i in range(N):
        d = 0.0
        for c in range(k):
            nsum[i, c] = 0.0
            nmax[i, c] = -np.inf
        for j in range(N):
            w = W[i, j]
            e = w > 0.0
            if e and lossy:
                e = U[r, i, j] >= loss and U[r, j, i] >= loss
            ok[i, j] = e
            if e:
                d += w
                for c in range(n_sum):
                    nsum[i, c] += w * old[j, c]
                for c in range(n_sum, k):
                    if old[j, c] > nmax[i, c]:
                        nmax[i, c] = old[j, c]
        deg[i] = d
        for c in range(n_sum):
            LS[i, c] = d * old[i, c] - nsum[i, c]
    if lossy:
        r += 1
    return head, n_sent, r


class Channel:
    """Message passing between neighbours with seeded Bernoulli loss and a fixed delay in rounds:
    the rounds' state (:func:`exchange`'s ring of sent rows and its outputs) and the loss draws."""

    def __init__(self, loss: float = 0.0, delay: int = 0) -> None:
        self.loss, self.delay = check_comm(loss, delay)
        self.reset(0, 0, np.random.default_rng(0))

    @property
    def perfect(self) -> bool:
        """No loss and no delay: a round is the exact product ``L s``."""
        return self.loss == 0.0 and self.delay == 0

    def reset(self, N: int, width: int, rng: np.random.Generator) -> None:
        """Forget every message; ``width`` values per message; ``rng`` draws the losses."""
        self._rng = rng
        self.buf = np.zeros((self.delay + 1, N, width))
        self.head = 0
        self.n_sent = 0
        #: the last round's exchanges that counted (symmetric (N, N))
        self._valid = np.zeros((N, N), dtype=np.bool_)
        #: the last round's (N, width) products ``L̃ S``, ``Σ_j a_ij e_ij S_j``, ``max_j S_j``, and
        #: (N,) ``Σ_j a_ij e_ij``
        self.LS = np.zeros((N, width))
        self.neighbour_sum = np.zeros((N, width))
        self.neighbour_max = np.zeros((N, width))
        self.degree = np.zeros(N)

    def draws(self, rounds: int) -> np.ndarray:
        """The uniform draws of the next ``rounds`` rounds, one per directed message of each round
        in which messages arrive ((n, N, N); empty on a loss-free channel)."""
        N = self._valid.shape[0]
        if self.loss == 0.0:
            return np.zeros((0, N, N))
        waiting = max(0, min(rounds, self.delay - self.n_sent))  # rounds before the first arrival
        return np.asarray(self._rng.random((rounds - waiting, N, N)), dtype=float)

    def laplacian(self, W: np.ndarray, S: np.ndarray, n_sum: int | None = None) -> np.ndarray:
        """One round: every robot sends its row of ``S`` (N, width); returns ``(L̃ S)_i =
        Σ_j a_ij e_ij (S_i − S_j)`` at the values sent ``delay`` rounds ago, over the exchanges
        ``e_ij = e_ji`` that went through (perfect channel: ``L S``), in the first ``n_sum``
        columns (None: all; the others are 0). Also sets :attr:`degree` (``Σ_j a_ij e_ij``),
        :attr:`neighbour_sum` (``Σ_j a_ij e_ij S_j``, first ``n_sum`` columns) and
        :attr:`neighbour_max` (``max_{j: e_ij} S_j``, the other columns; −inf without one)."""
        U = self.draws(1)
        k = S.shape[1] if n_sum is None else n_sum
        self.head, self.n_sent, _ = exchange(
            np.ascontiguousarray(W, dtype=float), np.ascontiguousarray(S, dtype=float), k, self.buf, self.head,
            self.n_sent, U, 0, self.loss, self._valid, self.LS, self.neighbour_sum, self.neighbour_max, self.degree)
        out = self.LS.copy()
        out[:, k:] = 0.0
        return out


__all__ = ["Channel", "check_comm", "exchange"]
