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
A pair out of range (``a_ij = 0``) exchanges nothing."""

from __future__ import annotations

import numpy as np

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


class Channel:
    """Message passing between neighbours with seeded Bernoulli loss and a fixed delay in rounds."""

    def __init__(self, loss: float = 0.0, delay: int = 0) -> None:
        self.loss, self.delay = check_comm(loss, delay)
        self._rng = np.random.default_rng(0)
        self._valid = np.zeros((0, 0), dtype=bool)
        self._old = np.zeros((0, 0))
        self._sent: list[np.ndarray] = []
        #: (N,) Σ_j a_ij e_ij and (N, width) Σ_j a_ij e_ij S_j of the last round
        self.degree = np.zeros(0)
        self.neighbour_sum = np.zeros((0, 0))

    @property
    def perfect(self) -> bool:
        """No loss and no delay: a round is the exact product ``L s``."""
        return self.loss == 0.0 and self.delay == 0

    def reset(self, N: int, width: int, rng: np.random.Generator) -> None:
        """Forget every message; ``width`` values per message; ``rng`` draws the losses."""
        self._rng = rng
        self._valid = np.zeros((N, N), dtype=bool)
        self._old = np.zeros((N, width))
        self._sent = []

    def _prepare(self, W: np.ndarray) -> None:
        """Cache the graph's degrees and its "−inf off the neighbours" mask (one graph per
        control step, many rounds on it)."""
        if W is not getattr(self, "_W", None):
            self._W = W
            self._d = W.sum(axis=1)
            self._neg = np.where(W > 0.0, 0.0, -np.inf)
            self._buf = np.empty((0, 0, 0))

    def laplacian(self, W: np.ndarray, S: np.ndarray) -> np.ndarray:
        """One round: every robot sends its row of ``S`` (N, width); returns ``(L̃ S)_i =
        Σ_j a_ij e_ij (S_i − S_j)`` at the values sent ``delay`` rounds ago, over the exchanges
        ``e_ij = e_ji`` that went through (perfect channel: ``L S``). Also sets :attr:`degree`
        (``Σ_j a_ij e_ij``) and :attr:`neighbour_sum` (``Σ_j a_ij e_ij S_j``)."""
        if self.perfect:
            self._prepare(W)
            self.degree = self._d
            self.neighbour_sum = W @ S
            return self._d[:, None] * S - self.neighbour_sum
        self._sent.append(S.copy())
        if len(self._sent) > self.delay + 1:
            self._sent.pop(0)
        N = W.shape[0]
        if len(self._sent) < self.delay + 1:  # nothing has arrived yet
            self._valid = np.zeros((N, N), dtype=bool)
            self.degree = np.zeros(N)
            self.neighbour_sum = np.zeros_like(S)
            return np.zeros_like(S)
        old = self._sent[0]
        ok = (W > 0.0) & (self._rng.random((N, N)) >= self.loss)
        ok &= ok.T  # an exchange counts only when both directions arrived
        self._valid = ok
        self._old = old
        Wv = np.where(ok, W, 0.0)
        self.degree = Wv.sum(axis=1)
        self.neighbour_sum = Wv @ old
        return self.degree[:, None] * old - self.neighbour_sum

    def rescale(self, factors: np.ndarray, cols: slice) -> None:
        """Divide the messages still in transit (sent, not yet exchanged) by their sender's
        ``factors`` (N, k) in columns ``cols``: a sender that rescales its state tags its later
        messages with the new scale, and the receiver converts the older ones it gets."""
        for old in self._sent:
            old[:, cols] /= factors

    def held_max(self, W: np.ndarray, S: np.ndarray, cols: slice) -> np.ndarray:
        """``max_j S̃_ij`` over robot i's neighbours' messages, columns ``cols`` of the last round's
        (perfect channel: ``max_{j: a_ij > 0} S_j``), −inf without one; (N, k)."""
        if self.perfect:
            self._prepare(W)
            T = S[:, cols].T
            if self._buf.shape != (T.shape[0], *W.shape):  # one buffer: a fresh (k, N, N) array per round costs 5×
                self._buf = np.empty((T.shape[0], *W.shape))
            np.add(self._neg[None, :, :], T[:, None, :], out=self._buf)
            return self._buf.max(axis=2).T
        if not self._valid.any():
            return np.full((S.shape[0], S[:, cols].shape[1]), -np.inf)
        return np.where(self._valid[:, :, None], self._old[None, :, cols], -np.inf).max(axis=1)


__all__ = ["Channel", "check_comm"]
