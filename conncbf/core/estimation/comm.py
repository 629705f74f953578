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

One round is one compiled kernel, :func:`exchange` (Numba) over the graph's neighbour lists
(:func:`neighbour_lists`, built once per control step), which the estimators call from their
own compiled loops (:mod:`~conncbf.core.estimation.power`, :mod:`~conncbf.core.estimation.yang`);
:meth:`Channel.laplacian` runs one round from Python. A control step's 20 rounds are then a few
microseconds each instead of some twenty NumPy calls each. The losses of all of a step's rounds
are drawn in one call (:meth:`Channel.draws`), in the order a round-by-round draw would take them
from the stream."""

from __future__ import annotations

import numpy as np
from numba import njit

from conncbf.errors import ParameterError

#: at most this many loss draws (one per directed message per round) are held at once: an
#: estimator's long call (its warm-up: 50·N rounds for power, 400·N for yang) runs in calls of at
#: most ``MAX_DRAWS // N²`` rounds on a lossy channel (power at N = 200 would otherwise draw
#: 3.2 GB at once); the stream is consumed in the same order either way
MAX_DRAWS = 1 << 20


def rounds_per_call(channel: Channel, N: int, rounds: int) -> int:
    """The rounds of one compiled call: all of them on a loss-free channel, else at most
    :data:`MAX_DRAWS` ``// N²`` (≥ 1)."""
    return max(1, MAX_DRAWS // max(N * N, 1)) if channel.loss > 0.0 else max(rounds, 1)


def delay_factor(delay: int) -> float:
    """``f(d) = sin(π/(2(2d + 1)))``, the estimators' step factor on a channel of delay d (1 at
    d = 0). A round reads every value as sent d rounds ago, the robot's own included, so a
    Laplacian mode whose loss-free step is ``x_{t+1} = x_t − a·x_t`` becomes
    ``x_{t+1} = x_t − a·x_{t−d}``: asymptotically stable iff ``0 < a < 2 f(d)`` (Levin & May 1976,
    "A note on difference-delay equations", Theor. Popul. Biol. 9), against ``a < 2`` at d = 0.
    Scaling the step by f(d) keeps every mode at half that limit or below: there its roots have
    modulus ≤ 0.71, 0.82, 0.87 at d = 1, 2, 3, while a slow mode (small a) keeps its root near
    1 − a (real and decreasing in a up to ``a = d^d/(d + 1)^{d+1}``; checked with ``np.roots``
    in ``tests/core/estimation/test_comm.py``)."""
    return float(np.sin(np.pi / (2.0 * (2 * int(delay) + 1))))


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
def neighbour_lists(W):  # pragma: no cover - compiled
    """The in-range pairs of ``W`` (N, N) as neighbour lists (CSR, each list in increasing j):
    robot i's neighbours are ``idx[ptr[i]:ptr[i + 1]]``, with weights ``wt`` (``a_ij > 0``), and
    its weighted degree ``d[i] = Σ_j a_ij`` (summed over its list in increasing j, as a round's own
    degree). Built once per control step: its rounds all run on the same graph."""
    N = W.shape[0]
    ptr = np.zeros(N + 1, dtype=np.int64)
    for i in range(N):
        n = 0
        for j in range(N):
            if W[i, j] > 0.0:
                n += 1
        ptr[i + 1] = ptr[i] + n
    idx = np.empty(ptr[N], dtype=np.int64)
    wt = np.empty(ptr[N])
    d = np.zeros(N)
    e = 0
    for i in range(N):
        for j in range(N):
            if W[i, j] > 0.0:
                idx[e] = j
                wt[e] = W[i, j]
                d[i] += W[i, j]
                e += 1
    return ptr, idx, wt, d


@njit(cache=True, inline="always")
def _accumulate(acc, w, old, j, n_sum, n_max0, k):  # pragma: no cover - compiled
    """One exchange's terms into a robot's ``acc``: ``w·old_j`` into the sums, ``old_j`` into the
    maxes (a select, no branch: the same as ``if v > a`` on NaN)."""
    for c in range(n_sum):
        acc[c] += w * old[j, c]
    for c in range(n_max0, k):
        v = old[j, c]
        a = acc[c]
        acc[c] = v if v > a else a


@njit(cache=True)
def exchange(ptr, idx, wt, S, n_sum, n_max0, k, buf, head, n_sent, U, r, loss, ok, LS, nsum, nmax, deg):  # pragma: no cover - compiled
    """One round on the graph of :func:`neighbour_lists` ``(ptr, idx, wt)``: every robot sends its
    row of ``S`` (N, k).

    The values exchanged are those sent ``delay`` rounds ago (``buf`` (delay + 1, N, k) is the ring
    of sent rows, ``head`` its next slot, ``n_sent`` ≤ delay + 1 the rows in it; with delay 0 the
    current ``S``). The exchange ``j ↔ i`` counts (``ok[e]`` for the entry e of j in i's list)
    where ``a_ij > 0`` and, on a lossy channel (``U`` not empty), both directions arrived:
    ``U[r, i, j] ≥ loss`` and ``U[r, j, i] ≥ loss`` (``U`` holds one uniform draw per directed
    message per arrived round; ``r`` indexes it). Writes, in the first ``n_sum`` columns, ``LS[i] =
    Σ_j a_ij e_ij (old_i − old_j)`` and ``nsum[i] = Σ_j a_ij e_ij old_j``, in the columns
    ``n_max0..k − 1`` ``nmax[i] = max_{j: e_ij} old_j`` (−inf without one; the columns between are
    not read this round and keep their last outputs), and ``deg[i] = Σ_j a_ij e_ij``; returns ``(head, n_sent, r)`` after the round (nothing has arrived while ``n_sent <
    delay + 1``: every term 0). The sums run over j in increasing order, as a dense scan would.

    Called from a compiled loop with constant ``n_sum``, ``n_max0`` and ``k`` (an estimator's message
    layout), LLVM inlines it with the widths known and keeps one robot's sums and maxes in
    registers (``acc`` is a fresh array, and on a loss-free channel its summing loop touches no
    other written memory): measured 3–4× faster per round than the dense scan with the sums
    written to ``nsum`` as they go (``benchmarks/README.md``)."""
    N = S.shape[0]
    D = buf.shape[0]
    old = S
    if D > 1:
        buf[head] = S
        head = (head + 1) % D
        if n_sent < D:
            n_sent += 1
        if n_sent < D:
            ok[:] = False
            LS[:, :] = 0.0
            nsum[:, :] = 0.0
            nmax[:, :] = -np.inf
            deg[:] = 0.0
            return head, n_sent, r
        old = buf[head]  # the oldest row in the full ring: sent D − 1 = delay rounds ago
    lossy = U.shape[0] > 0
    acc = np.empty(k)  # one robot's sums and maxes: a fresh array, so they stay in registers
    for i in range(N):
        d = 0.0
        for c in range(n_sum):
            acc[c] = 0.0
        for c in range(n_max0, k):
            acc[c] = -np.inf
        lo, hi = ptr[i], ptr[i + 1]
        if lossy:
            for e in range(lo, hi):
                j = idx[e]
                ok[e] = U[r, i, j] >= loss and U[r, j, i] >= loss
                if ok[e]:
                    d += wt[e]
                    _accumulate(acc, wt[e], old, j, n_sum, n_max0, k)
        else:
            # no access to ok in the summing loop: one (a load or a store, to memory LLVM cannot
            # tell from acc's) kept acc out of registers (20 exchanges at N = 40 took 1.7× as
            # long, power's 20 rounds 1.4×)
            ok[lo:hi] = True
            for e in range(lo, hi):
                d += wt[e]
                _accumulate(acc, wt[e], old, idx[e], n_sum, n_max0, k)
        deg[i] = d
        for c in range(n_sum):
            nsum[i, c] = acc[c]
            LS[i, c] = d * old[i, c] - acc[c]
        for c in range(n_max0, k):
            nmax[i, c] = acc[c]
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
        self._no_draws = np.zeros((0, N, N))  # a loss-free channel's draws (read only)
        #: the estimators' step factor on this channel (:func:`delay_factor`)
        self.factor = delay_factor(self.delay)
        self.buf = np.zeros((self.delay + 1, N, width))
        self.head = 0
        self.n_sent = 0
        self._N = N
        #: the graph of the last round and its neighbour lists (consecutive rounds of a control
        #: step share them), and which list entries counted in the last round
        self._W: np.ndarray | None = None
        self._lists = neighbour_lists(np.zeros((N, N)))
        self._ok = np.zeros(0, dtype=np.bool_)
        #: the last round's (N, width) products ``L̃ S``, ``Σ_j a_ij e_ij S_j``, ``max_j S_j``, and
        #: (N,) ``Σ_j a_ij e_ij``
        self.LS = np.zeros((N, width))
        self.neighbour_sum = np.zeros((N, width))
        self.neighbour_max = np.zeros((N, width))
        self.degree = np.zeros(N)

    @property
    def valid(self) -> np.ndarray:
        """The last :meth:`laplacian` round's exchanges that counted, (N, N) boolean (symmetric)."""
        ptr, idx, _, _ = self._lists
        out = np.zeros((self._N, self._N), dtype=np.bool_)
        out[np.repeat(np.arange(self._N), np.diff(ptr)), idx] = self._ok
        return out

    def draws(self, rounds: int) -> np.ndarray:
        """The uniform draws of the next ``rounds`` rounds, one per directed message of each round
        in which messages arrive ((n, N, N); empty on a loss-free channel)."""
        N = self._N
        if self.loss == 0.0:
            return self._no_draws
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
        if self._W is None or not np.array_equal(W, self._W):
            self._W = np.array(W, dtype=float)
            self._lists = neighbour_lists(self._W)
            self._ok = np.zeros(self._lists[1].size, dtype=np.bool_)
        ptr, idx, wt, _ = self._lists
        self.head, self.n_sent, _ = exchange(
            ptr, idx, wt, np.ascontiguousarray(S, dtype=float), k, k, S.shape[1], self.buf, self.head,
            self.n_sent, U, 0, self.loss, self._ok, self.LS, self.neighbour_sum, self.neighbour_max, self.degree)
        out = self.LS.copy()
        out[:, k:] = 0.0
        return out


__all__ = ["MAX_DRAWS", "Channel", "check_comm", "delay_factor", "exchange", "neighbour_lists", "rounds_per_call"]
