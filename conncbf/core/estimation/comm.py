"""The robots' messages: one round = every robot reads its current neighbours' last messages.

A round of a decentralized estimator is a Laplacian-type product ``(L̃ s)_i = Σ_j a_ij (s_i − s̃_ij)``
(``s̃_ij``: what robot i holds from neighbour j). On a perfect channel ``s̃_ij = s_j`` and the product
is ``L s`` (Sec. III-A, ``L = D − W``). :class:`Channel` models the two faults of the issue:

* **loss** (``comm.loss``): each directed message ``j → i`` of each round is lost with probability
  ``loss``, independently (Bernoulli, drawn from the run's seeded generator);
* **delay** (``comm.delay = d``): a message delivered at round ``t`` was sent at round ``t − d``
  (a ring buffer of the last ``d + 1`` sent values; nothing arrives in the first ``d`` rounds).

A lost message is replaced by the **last value received** from that sender (hold), not dropped:
dropping the term ``a_ij (s_i − s_j)`` removes the edge from this round's Laplacian (a different
graph every round, and ``1ᵀL̃ ≠ 0`` by a whole edge term), while holding errs by
``a_ij (s_j − s̃_ij)`` — the change of the sender's state since its last delivered message, which is
small for the slowly varying states of a warm-started iteration. A pair that is not in range
(``a_ij = 0``) forgets what it held, so a neighbour that (re)joins starts from a fresh message, and
until its first message arrives the term is 0 (as if the edge were absent)."""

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
        self._held = np.zeros((0, 0, 0))
        self._valid = np.zeros((0, 0), dtype=bool)
        self._sent: list[np.ndarray] = []
        #: (N,) Σ_j a_ij over the messages each robot held in the last round
        self.degree = np.zeros(0)

    @property
    def perfect(self) -> bool:
        """No loss and no delay: a round is the exact product ``L s``."""
        return self.loss == 0.0 and self.delay == 0

    def reset(self, N: int, width: int, rng: np.random.Generator) -> None:
        """Forget every message; ``width`` values per message; ``rng`` draws the losses."""
        self._rng = rng
        self._held = np.zeros((N, N, width))
        self._valid = np.zeros((N, N), dtype=bool)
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
        Σ_j a_ij (S_i − S̃_ij)`` over the messages robot i holds (perfect channel: ``L S``)."""
        if self.perfect:
            self._prepare(W)
            self.degree = self._d
            return self._d[:, None] * S - W @ S
        link = W > 0.0
        self._sent.append(S.copy())
        if len(self._sent) > self.delay + 1:
            self._sent.pop(0)
        self._valid &= link  # out of range: forget (a re-joining neighbour starts afresh)
        if len(self._sent) == self.delay + 1:  # the message sent `delay` rounds ago arrives now
            arrive = link & (self._rng.random(link.shape) >= self.loss)
            old = self._sent[0]
            self._held = np.where(arrive[:, :, None], old[None, :, :], self._held)
            self._valid |= arrive
        Wv = np.where(self._valid, W, 0.0)
        self.degree = Wv.sum(axis=1)
        return Wv.sum(axis=1)[:, None] * S - np.einsum("ij,ijk->ik", Wv, self._held)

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
        return np.where(self._valid[:, :, None], self._held[:, :, cols], -np.inf).max(axis=1)


__all__ = ["Channel", "check_comm"]
