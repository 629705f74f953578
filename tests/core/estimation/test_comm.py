"""The message channel against hand-built Laplacian products."""

import re

import numpy as np
import pytest

from conncbf.core.estimation import Channel, check_comm
from conncbf.core.estimation.comm import delay_factor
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
        # the exchanges that went through form a symmetric sub-graph: its Laplacian, exactly
        ok = ch.valid
        assert (ok == ok.T).all() and 0 < np.count_nonzero(ok) < np.count_nonzero(W)
        np.testing.assert_allclose(out, dense_laplacian_product(np.where(ok, W, 0.0), S), atol=1e-13)
        np.testing.assert_allclose(out.sum(axis=0), 0.0, atol=1e-12)  # the team mean is preserved


def test_delay_delivers_the_values_sent_d_rounds_ago(W):
    ch = Channel(0.0, 2)
    ch.reset(6, 1, np.random.default_rng(0))
    sent = [np.full((6, 1), float(k)) + np.arange(6)[:, None] for k in range(4)]
    outs = [ch.laplacian(W, s) for s in sent]
    # round 2 exchanges round 0's values at both ends: Σ_j a_ij (s0_i − s0_j)
    expect = dense_laplacian_product(W, sent[0])
    np.testing.assert_allclose(outs[2], expect, atol=1e-13)


def test_an_exchange_counts_only_when_both_directions_arrived():
    W = np.array([[0.0, 1.0, 0.5], [1.0, 0.0, 0.0], [0.5, 0.0, 0.0]])

    class Draws:  # message 1 -> 0 lost (receiver 0, sender 1, in every round drawn), every other one arrives
        def random(self, shape):
            r = np.ones(shape)
            r[..., 0, 1] = 0.0
            return r

    ch = Channel(0.5, 0)
    ch.reset(3, 1, Draws())
    S = np.array([[1.0], [2.0], [4.0]])
    out = ch.laplacian(W, S)
    # the pair (0, 1) is dropped at both ends; (0, 2) goes through
    np.testing.assert_allclose(out, [[0.5 * (1.0 - 4.0)], [0.0], [0.5 * (4.0 - 1.0)]])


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


def delayed_roots(a, d):
    """The roots of ``z^{d+1} − z^d + a``: the modes of ``x_{t+1} = x_t − a·x_{t−d}``."""
    return np.roots([1.0, -1.0] + [0.0] * (d - 1) + [a])


@pytest.mark.parametrize("d", [1, 2, 3, 4])
def test_delay_factor_is_half_the_delayed_stability_limit(d):
    """Against ``np.roots``: ``x_{t+1} = x_t − a·x_{t−d}`` is stable just below ``a = 2 f(d)`` and
    not just above; at ``a ≤ f(d)`` every root has modulus ≤ 0.9; below ``d^d/(d + 1)^{d+1}`` the
    largest root is real and decreases with a (the slowest mode, λ2, keeps the largest root)."""
    f = delay_factor(d)
    assert np.abs(delayed_roots(2 * f * (1 - 1e-3), d)).max() < 1.0
    assert np.abs(delayed_roots(2 * f * (1 + 1e-3), d)).max() > 1.0
    assert max(np.abs(delayed_roots(a, d)).max() for a in np.linspace(d**d / (d + 1) ** (d + 1), f, 50)) <= 0.9
    top = []
    for a in np.linspace(1e-4, d**d / (d + 1) ** (d + 1), 50):
        r = delayed_roots(a, d)
        k = np.argmax(np.abs(r))
        assert abs(r[k].imag) < 1e-6 and r[k].real > 0
        top.append(r[k].real)
    assert np.all(np.diff(top) < 0)
    assert delay_factor(0) == 1.0


@pytest.mark.parametrize("loss", [0.0, 0.3])
@pytest.mark.parametrize("n_sum", [1, 3])
def test_sums_maxes_and_degrees_of_a_round(W, loss, n_sum):
    """A round's neighbour sums (first ``n_sum`` columns), maxes (the others) and degrees, term by
    term over the exchanges that went through (``Channel.valid``; every one on a perfect channel)."""
    S = np.random.default_rng(3).standard_normal((6, 5))
    ch = Channel(loss, 0)
    ch.reset(6, 5, np.random.default_rng(4))
    ch.laplacian(W, S, n_sum)
    ok = ch.valid
    if loss == 0.0:
        np.testing.assert_array_equal(ok, W > 0)
    for i in range(6):
        nb = [j for j in range(6) if ok[i, j]]
        assert ch.degree[i] == pytest.approx(sum(W[i, j] for j in nb), abs=1e-15)
        want_sum = sum((W[i, j] * S[j, :n_sum] for j in nb), np.zeros(n_sum))
        np.testing.assert_allclose(ch.neighbour_sum[i, :n_sum], want_sum, atol=1e-14)
        want_max = np.max(S[nb, n_sum:], axis=0) if nb else np.full(5 - n_sum, -np.inf)
        np.testing.assert_array_equal(ch.neighbour_max[i, n_sum:], want_max)
