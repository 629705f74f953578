"""The message channel against hand-built Laplacian products."""

import re

import numpy as np
import pytest

from conncbf.core.estimation import Channel, check_comm
from conncbf.errors import ParameterError


@pytest.fixture
def W():
    rng = np.random.default_rng(0)
    A = rng.uniform(0.1, 1.0, (6, 6)) * (rng.random((6, 6)) < 0.6)
    A = np.triu(A, 1)
    return A + A.T


def dense_laplacian_product(W, S):
    """Σ_j a_ij (S_i − S_j), term by term."""
    N = W.shape[0]
    out = np.zeros_like(S)
    for i in range(N):
        for j in range(N):
            out[i] += W[i, j] * (S[i] - S[j])
    return out


@pytest.mark.parametrize("loss,delay", [(0.0, 0), (0.3, 0), (0.0, 2)])
def test_first_product_matches_the_messages_that_arrived(W, loss, delay):
    S = np.random.default_rng(1).standard_normal((6, 3))
    ch = Channel(loss, delay)
    ch.reset(6, 3, np.random.default_rng(2))
    out = ch.laplacian(W, S)
    if loss == 0.0 and delay == 0:
        np.testing.assert_allclose(out, dense_laplacian_product(W, S), rtol=1e-13, atol=1e-13)
    elif delay:
        # nothing has arrived in the first `delay` rounds: every term is 0
        np.testing.assert_array_equal(out, np.zeros_like(S))
    else:
        # the arrived messages form a directed sub-graph; lost ones count 0 before any arrived
        assert 0 < np.count_nonzero(ch._valid) < np.count_nonzero(W)
        np.testing.assert_allclose(out, dense_laplacian_product(np.where(ch._valid, W, 0.0), S), atol=1e-13)


def test_delay_delivers_the_values_sent_d_rounds_ago(W):
    ch = Channel(0.0, 2)
    ch.reset(6, 1, np.random.default_rng(0))
    sent = [np.full((6, 1), float(k)) + np.arange(6)[:, None] for k in range(4)]
    outs = [ch.laplacian(W, s) for s in sent]
    # round 2 delivers round 0's values: Σ_j a_ij (s2_i − s0_j)
    expect = W.sum(1)[:, None] * sent[2] - W @ sent[0]
    np.testing.assert_allclose(outs[2], expect, atol=1e-13)


def test_a_lost_message_is_replaced_by_the_last_received_value():
    W = np.array([[0.0, 1.0], [1.0, 0.0]])

    class Draws:  # round 0 delivers everything, round 1 loses everything
        def __init__(self):
            self.k = 0

        def random(self, shape):
            self.k += 1
            return np.ones(shape) if self.k == 1 else np.zeros(shape)

    ch = Channel(0.5, 0)
    ch.reset(2, 1, Draws())
    ch.laplacian(W, np.array([[1.0], [2.0]]))
    out = ch.laplacian(W, np.array([[5.0], [7.0]]))
    # robot 0 holds robot 1's old value 2, robot 1 holds 1
    np.testing.assert_allclose(out, [[5.0 - 2.0], [7.0 - 1.0]])


def test_same_seed_same_losses(W):
    S = np.random.default_rng(1).standard_normal((6, 2))
    outs = []
    for _ in range(2):
        ch = Channel(0.2, 1)
        ch.reset(6, 2, np.random.default_rng(7))
        outs.append([ch.laplacian(W, S * k) for k in range(5)])
    np.testing.assert_array_equal(np.array(outs[0]), np.array(outs[1]))


@pytest.mark.parametrize("loss,delay,key", [(1.0, 0, "comm.loss"), (-0.1, 0, "comm.loss"), ("x", 0, "comm.loss"),
                                            (0.0, -1, "comm.delay"), (0.0, 1.5, "comm.delay")])
def test_bad_values_name_their_key(loss, delay, key):
    with pytest.raises(ParameterError, match=re.escape(key)):
        check_comm(loss, delay)
