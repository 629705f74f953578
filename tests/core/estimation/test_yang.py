"""Yang et al. 2010: the compiled rounds against a NumPy oracle of one round, the Euler sub-step
against the spectral radius of the iteration matrices built here, the equilibrium and the
convergence against dense eigen-solves, the gain check."""

import numpy as np
import pytest

from conncbf.core.estimation import Channel, YangEstimator
from conncbf.core.estimation.yang import Z_LOW, fiedler_upper_bound
from conncbf.core.layouts import random_connected
from tests.core.estimation.test_power import R, fiedler_pair, weights


@pytest.fixture(params=[4, 10])
def graph(request):
    return weights(random_connected(request.param, R, seed=request.param))


def laplacian(W):
    return np.diag(W.sum(1)) - W


def at_fiedler_gains(W):
    """An estimator whose gain scale is λ2 (dense eigen-solve): the scale the schedule tends to."""
    lam2, _ = fiedler_pair(W)
    est = YangEstimator(rounds=1, warmup=0)
    est.reset(W, np.random.default_rng(0))
    est.set_gains(np.full(W.shape[0], lam2))
    return est, lam2


def oracle_round(est, W):
    """One round of the module docstring's dynamics in NumPy, the robots side by side: the exchange
    of ``Channel.laplacian``, the heard fraction's sums, the max-flood of the Rayleigh quotient and
    the gains rescheduled at a window boundary (``set_gains``, ``rayleigh``), then one forward Euler
    step of ``(ẏ, ż, ẇ)`` at ``sub_step``."""
    X, ch = est._X, est.channel
    LX = ch.laplacian(W, X, n_sum=7)  # columns 0-6 summed, 7 (the Rayleigh bound) max-flooded
    est._heard += ch.degree
    est._asked += W.sum(axis=1)
    fl = X[:, 7]
    np.maximum(fl, ch.neighbour_max[:, 7], out=fl)
    if est.t % est.window == 0:
        if est.t > 0:
            ub = fiedler_upper_bound(W)
            keep = (fl > 0.0) & (X[:, 2] >= Z_LOW)
            est.set_gains(np.where(keep, np.minimum(fl, ub), ub))
        r = est.rayleigh()
        fl[:] = np.where(np.isfinite(r), r, 0.0)
    tau = est.sub_step(W)
    y, z = X[:, 0], X[:, 1:4]
    Ly = LX[:, 0]
    alpha = np.column_stack([y, y * y, y * Ly])
    dy = -est.k1 * z[:, 0] - est.k2 * Ly - est.k3 * (z[:, 1] - 1.0) * y
    dz = est.gamma[:, None] * (alpha - z) - est.kp * LX[:, 1:4] + est.ki * LX[:, 4:7]
    dw = -est.ki * LX[:, 1:4]
    X[:, 0] += tau * dy
    X[:, 1:4] += tau[:, None] * dz
    X[:, 4:7] += tau[:, None] * dw
    est.t += 1


@pytest.mark.parametrize("loss", [0.0, 0.1])
def test_compiled_rounds_equal_the_oracle(loss):
    """300 compiled rounds (15 control steps of 20, across window boundaries) against 300 rounds
    of :func:`oracle_round` from the same seed on a random graph, N = 12: the states, the gains,
    the heard fraction and the estimates agree to 1e-10 (the degrees are summed in a different
    order: round-off only)."""
    W = weights(random_connected(12, R, seed=5))
    fast = YangEstimator(rounds=20, channel=Channel(loss, 0), warmup=0)
    slow = YangEstimator(rounds=20, channel=Channel(loss, 0), warmup=0)
    fast.reset(W, np.random.default_rng(7))
    slow.reset(W, np.random.default_rng(7))
    for _ in range(15):
        e = fast.update(W)
        for _ in range(20):
            oracle_round(slow, W)
    assert fast.t == slow.t == 300
    np.testing.assert_allclose(fast._X, slow._X, rtol=0.0, atol=1e-10)
    for a, b in ((fast.lam_gain, slow.lam_gain), (fast.k3, slow.k3), (fast.k1, slow.k1),
                 (fast.gamma, slow.gamma), (fast.heard(), slow.heard())):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=0.0)
    np.testing.assert_allclose(e.lambda2, slow.estimate().lambda2, rtol=1e-10, atol=0.0)
    if loss > 0.0:
        assert (fast.heard() < 1.0).all()  # the losses were drawn and applied


def test_sub_step_makes_the_consensus_and_y_iterations_stable(graph):
    """The PI consensus with its input frozen is the linear map ``(z, w) ← M (z, w)`` with
    ``M = [[I − τ(γI + K_P L), τ K_I L], [−τ K_I L, I]]`` built here: at the docstring's τ its
    spectral radius is 1 only on the invariant mean of w (one eigenvalue exactly 1), < 1 on every
    other direction; the linear y map ``I − τ(k2 L + k3 (z² − 1) I)`` has no eigenvalue ≤ −1 (no
    Euler overshoot; those above 1 are the intended growth while z² < 1) for z² ∈ [0, 2]."""
    N = graph.shape[0]
    L = laplacian(graph)
    Id = np.eye(N)
    for scale in (fiedler_pair(graph)[0], N / (N - 1) * graph.sum(1).min()):
        est = YangEstimator(rounds=1, warmup=0)
        est.reset(graph, np.random.default_rng(0))
        est.set_gains(np.full(N, scale))
        tau = est.sub_step(graph)
        assert np.ptp(tau) == 0.0
        t, g, kp, ki = tau[0], est.gamma[0], est.kp, est.ki
        M = np.block([[Id - t * (g * Id + kp * L), t * ki * L], [-t * ki * L, Id]])
        mu = np.sort(np.abs(np.linalg.eigvals(M)))[::-1]
        assert abs(mu[0] - 1.0) < 1e-9 and mu[1] < 1.0 - 1e-9
        for z2 in (0.0, 1.0, 2.0):
            My = Id - t * (est.k2 * L + est.k3[0] * (z2 - 1.0) * Id)
            assert np.linalg.eigvalsh(My).min() > -1.0


def test_euler_map_is_contracting_at_the_fiedler_equilibrium(graph):
    """The Jacobian of the whole continuous dynamics (y, z¹, z², z³, w¹, w², w³) at the Fiedler
    equilibrium, built here from the module docstring's equations: the Euler map ``I + τ J`` has
    eigenvalue 1 on the three invariant means of w and modulus < 1 elsewhere (the equilibrium is
    stable for the discretised iteration, not only for the flow)."""
    N = graph.shape[0]
    L = laplacian(graph)
    est, lam2 = at_fiedler_gains(graph)
    _, v2 = fiedler_pair(graph)
    k1, k2, k3, g, kp, ki = est.k1[0], est.k2, est.k3[0], est.gamma[0], est.kp, est.ki
    y = np.sqrt(N * (1.0 - k2 * lam2 / k3)) * v2
    Id, Z, Y = np.eye(N), np.zeros((N, N)), np.diag(y)
    C = -g * Id - kp * L  # consensus block of each channel
    J = np.block([
        [-k2 * (L - lam2 * Id), -k1 * Id, -k3 * Y, Z, Z, Z, Z],
        [g * Id, C, Z, Z, ki * L, Z, Z],
        [2 * g * Y, Z, C, Z, Z, ki * L, Z],
        [g * (lam2 * Y + Y @ L), Z, Z, C, Z, Z, ki * L],  # ∂(y·Ly)/∂y = diag(Ly) + diag(y) L
        [Z, -ki * L, Z, Z, Z, Z, Z],
        [Z, Z, -ki * L, Z, Z, Z, Z],
        [Z, Z, Z, -ki * L, Z, Z, Z],
    ])
    mu = np.linalg.eigvals(np.eye(7 * N) + est.sub_step(graph)[0] * J)
    one = np.argsort(np.abs(mu - 1.0))[:3]
    assert np.abs(mu[one] - 1.0).max() < 1e-9
    assert np.abs(np.delete(mu, one)).max() < 1.0


def test_equilibrium_is_the_fiedler_pair(graph):
    """At ``y = √(N(1 − k2 λ2/k3)) v2``, ``z = (0, mean y², mean y·Ly)`` and the ``w`` with ``ż = 0``
    (gain scale λ2) the dynamics and the gain schedule stay put and every robot reads
    ``λ̂2,i = λ2`` (dense eigen-solve)."""
    N = graph.shape[0]
    L = laplacian(graph)
    est, lam2 = at_fiedler_gains(graph)
    _, v2 = fiedler_pair(graph)
    y = np.sqrt(N * (1.0 - est.k2 * lam2 / est.k3[0])) * v2
    alpha = np.column_stack([y, y * y, y * (L @ y)])
    z = np.tile(alpha.mean(0), (N, 1))
    z[:, 0] = 0.0
    w = -est.gamma[0] * np.linalg.pinv(L) @ (alpha - z) / est.ki  # K_I L w = −γ (α − z)
    est._X = np.column_stack([y, z, w, np.full(N, lam2)])
    X0 = est._X.copy()
    e = est.update(graph)
    est.rounds = 3 * est.window  # across window boundaries: the schedule's flooded quotient is λ2
    e = est.update(graph)
    np.testing.assert_allclose(est._X[:, :7], X0[:, :7], atol=1e-10)
    np.testing.assert_allclose(est.lam_gain, lam2, rtol=1e-9)
    np.testing.assert_allclose(e.lambda2, lam2, rtol=1e-8)
    assert abs(abs(e.vector @ v2) - 1.0) < 1e-9


def test_static_graphs_without_a_weak_cut_converge_within_3000_rounds():
    """N = 10, the layouts ``random_connected(10, R, seed=s)``, s < 30, whose λ3/λ2 ≤ 3.5 (dense
    eigen-solve; 13 of the 30): from a random start every one reads λ2 within 1 % (median over
    robots) after 3000 rounds, its gain scale within 1 % of λ2 and its vector aligned with v2.
    Graphs with a weak cut (λ3 ≫ λ2) are outside the claim (module docstring: the v3
    equilibrium is left at a rate ∝ (λ2/λ3)²)."""
    used = 0
    for s in range(30):
        W = weights(random_connected(10, R, seed=s))
        vals, vecs = np.linalg.eigh(laplacian(W))
        if vals[2] > 3.5 * vals[1]:
            continue
        used += 1
        est = YangEstimator(rounds=3000, warmup=0)
        est.reset(W, np.random.default_rng(s))
        e = est.update(W)
        assert np.median(np.abs(e.lambda2 - vals[1]) / vals[1]) <= 0.01, s
        assert abs(np.median(est.lam_gain) / vals[1] - 1.0) <= 0.01, s
        assert abs(e.vector @ vecs[:, 1]) / np.linalg.norm(e.vector) >= 0.99, s
    assert used == 13


@pytest.mark.parametrize(("delay", "rounds"), [(1, 6000), (2, 12000)])
def test_a_delayed_channel_converges_with_the_delay_factor(delay, rounds):
    """The same 13 graphs on a channel of delay 1 and 2 (every value d rounds old, the sub-step
    multiplied by ``comm.delay_factor``): each reads λ2 within 1 % after 6000 and 12000 rounds
    (measured ≤ 7e-4 and ≤ 2e-4; before the factor the delayed Euler map diverged and a run in
    the loop disconnected the team)."""
    used = 0
    for s in range(30):
        W = weights(random_connected(10, R, seed=s))
        vals = np.linalg.eigvalsh(laplacian(W))
        if vals[2] > 3.5 * vals[1]:
            continue
        used += 1
        est = YangEstimator(rounds=rounds, channel=Channel(0.0, delay), warmup=0)
        est.reset(W, np.random.default_rng(s))
        e = est.update(W)
        assert np.median(np.abs(e.lambda2 - vals[1]) / vals[1]) <= 0.01, s
    assert used == 13


def test_gain_condition_is_flagged_when_it_cannot_be_certified():
    """From a sparse graph to a dense one (λ2 × 400): with the sparse graph's gains the condition
    is not certified on the dense one (flag); y decays, z² falls below Z_LOW, the schedule goes
    back to the Fiedler bound, and 2000 rounds later the condition holds again, with
    ``k3, k1, γ > k2 λ2`` and λ̂2 within 1e-3 of λ2 of the dense graph (dense eigen-solve)."""
    sparse = weights(np.array([[0.0, 0.0], [1.9, 0.0], [3.8, 0.0]]))
    dense = weights(np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.3]]))
    est = YangEstimator(rounds=200, warmup=0)
    est.reset(sparse, np.random.default_rng(0))
    assert "gains" not in est.update(sparse).flags.split("+")
    est.rounds = 1
    assert "gains" in est.update(dense).flags.split("+")
    est.rounds = 2000
    e = est.update(dense)
    assert "gains" not in e.flags.split("+")
    lam2 = fiedler_pair(dense)[0]
    assert (np.minimum(np.minimum(est.k3, est.k1), est.gamma) > est.k2 * lam2).all()
    np.testing.assert_allclose(e.lambda2, lam2, rtol=1e-3)


def test_loss_bias_is_removed_by_the_heard_fraction():
    """At 5 % loss every exchange counts with probability (1 − p)² (``comm.py``): the iteration
    settles at ``(k3/k2)(1 − z²) ≈ (1 − p)² λ2`` (dense eigen-solve), and dividing by each robot's
    heard fraction reads λ2 again (median over 5 graphs without a weak cut, 4000 rounds)."""
    p = 0.05
    raw, corrected = [], []
    for s in (1, 2, 6, 7, 8):
        W = weights(random_connected(10, R, seed=s))
        lam2, _ = fiedler_pair(W)
        est = YangEstimator(rounds=4000, channel=Channel(p, 0), warmup=0)
        est.reset(W, np.random.default_rng(s))
        e = est.update(W)
        raw.append(np.median(est.k3 / est.k2 * (1.0 - est._X[:, 2])) / lam2)
        corrected.append(np.median(e.lambda2) / lam2)
    assert abs(np.median(raw) - (1.0 - p) ** 2) <= 0.02
    assert abs(np.median(corrected) - 1.0) <= 0.02


def test_gain_check_accounts_for_the_heard_fraction():
    """At 20 % loss the scheduled gains sit near (1 − p)² = 0.64 of the loss-free ones: measured
    against k2·q̂·λ̄ they are certified (against k2·λ̄ alone, with k3 ≈ 1.5·0.65 k2 λ2 < k2 λ2, 8 of
    these 10 steps were flagged)."""
    W = weights(random_connected(10, R, seed=2))
    est = YangEstimator(rounds=20, channel=Channel(0.2, 0), warmup=3000)
    est.reset(W, np.random.default_rng(0))
    flags = [est.update(W).flags.split("+") for _ in range(10)]
    assert not any("gains" in f for f in flags)
    assert abs(np.median(est.heard()) - 0.64) <= 0.02


def test_warm_start_tracks_a_moving_graph_without_a_weak_cut_or_a_crossing():
    """Positions drift slowly (0.002 R per control step, 20 rounds each, the default warm-up at
    reset): of the layouts s = 1..12, those that stay connected with 1.25 ≤ λ3/λ2 ≤ 3.5 at every
    step (dense eigen-solve; 4 of them) keep the warm-started estimate within 2 % of the moving
    λ2 after the first 40 steps (median over robots). Near a crossing (λ3/λ2 → 1) or a weak cut
    the error reached 8–41 % on the others (seeds 1, 4, 6, 11, 12)."""
    used = 0
    for seed in range(1, 13):
        rng = np.random.default_rng(seed)
        x = random_connected(10, R, seed=seed)
        vel = rng.standard_normal(x.shape)
        vel *= 0.002 * R / np.linalg.norm(vel, axis=1, keepdims=True)
        steps = [weights(x + (k + 1) * vel) for k in range(120)]
        vals = [np.linalg.eigvalsh(laplacian(W))[1:3] for W in steps]
        if min(v[0] for v in vals) < 1e-6 or not all(1.25 <= v[1] / v[0] <= 3.5 for v in vals):
            continue
        used += 1
        est = YangEstimator(rounds=20)
        est.reset(weights(x), np.random.default_rng(0))
        errs = [np.median(np.abs(est.update(W).lambda2 - v[0]) / v[0]) for W, v in zip(steps, vals)]
        assert max(errs[40:]) <= 0.02, seed
    assert used == 4
