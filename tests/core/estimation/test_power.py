"""The deflated power iteration against dense eigen-solves of independently built Laplacians."""

import numpy as np
import pytest

from conncbf.core.estimation import Channel, PowerEstimator
from conncbf.core.estimation.power import check_rounds
from conncbf.core.layouts import random_connected
from conncbf.errors import ParameterError

R = 2.0
SIGMA = R**4 / np.log(2.0)


def weights(x):
    """eq. (weight) written out: a_ij = exp((R² − d²)²/σ) − 1 for d ≤ R."""
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
    A = np.where(d2 <= R * R, np.exp((R * R - d2) ** 2 / SIGMA) - 1.0, 0.0)
    np.fill_diagonal(A, 0.0)
    return A


def fiedler_pair(W):
    vals, vecs = np.linalg.eigh(np.diag(W.sum(1)) - W)
    return vals[1], vecs[:, 1]


def test_static_graphs_median_error_within_500_rounds():
    """The open-loop target on a sample of 20 random connected layouts (N = 10, the package's
    `random_connected` box): median over graphs of the median over robots of |λ̂ − λ2|/λ2 ≤ 1 % after
    500 rounds (the benchmark runs 100 graphs)."""
    errs, align = [], []
    for s in range(20):
        W = weights(random_connected(10, R, seed=s))
        lam, v = fiedler_pair(W)
        est = PowerEstimator(rounds=500, warmup=0)
        est.reset(W, np.random.default_rng(s))
        e = est.update(W)
        errs.append(np.median(np.abs(e.lambda2 - lam) / lam))
        align.append(abs(e.vector @ v) / np.linalg.norm(e.vector))
    assert np.median(errs) <= 0.01
    assert np.median(align) >= 0.99  # the vector converges at the first-order rate (c − λ3)/(c − λ2)


def test_warm_start_tracks_a_moving_graph():
    """Positions drift slowly (0.002 R per control step, 20 rounds each): after the first 40 steps
    the warm-started estimate stays within 2 % of the moving λ2 (median over robots)."""
    rng = np.random.default_rng(3)
    x = random_connected(10, R, seed=3)
    vel = rng.standard_normal(x.shape)
    vel *= 0.002 * R / np.linalg.norm(vel, axis=1, keepdims=True)
    est = PowerEstimator(rounds=20, warmup=0)
    est.reset(weights(x), np.random.default_rng(0))
    errs = []
    for k in range(120):
        x = x + vel
        W = weights(x)
        lam, _ = fiedler_pair(W)
        assert lam > 1e-6  # the drift keeps the graph connected over these steps
        e = est.update(W)
        if k >= 40:
            errs.append(np.median(np.abs(e.lambda2 - lam) / lam))
    assert max(errs) <= 0.02


def test_flags_name_a_joined_and_a_lost_edge():
    x = np.array([[0.0, 0.0], [1.5, 0.0], [3.0, 0.0]])
    est = PowerEstimator(rounds=2)
    W = weights(x)
    est.reset(W, np.random.default_rng(0))
    assert not {"joined", "lost-edge"} & set(est.update(W).flags.split("+"))
    x2 = x.copy()
    x2[2] = [1.0, 1.0]  # 2 now within R of 0 and of 1: a new edge (0, 2)
    assert "joined" in est.update(weights(x2)).flags
    assert "lost-edge" in est.update(W).flags


def test_same_seed_same_estimates_under_loss():
    W = weights(random_connected(8, R, seed=1))
    out = []
    for _ in range(2):
        est = PowerEstimator(rounds=30, channel=Channel(0.1, 1))
        est.reset(W, np.random.default_rng(5))
        out.append([est.update(W).lambda2 for _ in range(5)])
    np.testing.assert_array_equal(np.array(out[0]), np.array(out[1]))


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_rounds_must_be_a_positive_integer(bad):
    with pytest.raises(ParameterError, match=r"estimator\.rounds"):
        check_rounds(bad)


@pytest.mark.parametrize("loss,delay,rounds,bound",
                         [(0.0, 1, 2000, 0.01), (0.0, 2, 2000, 0.01), (0.05, 0, 2000, 0.3)])
def test_faulty_channel_keeps_the_estimate_near_lambda2(loss, delay, rounds, bound):
    """A delayed or lossy channel (every round a sub-graph Laplacian: the mean is preserved) does
    not send the iterate to the consensus direction: median over 20 graphs (N = 10) of the median
    relative error below ``bound`` (measured 0.004 at delays 1 and 2 after 2000 rounds, with
    ``c = μ̄/delay_factor(d)`` and the old window's floods left out; ≈ 0.1 at 5 % loss)."""
    errs = []
    for s in range(20):
        W = weights(random_connected(10, R, seed=s))
        lam, _ = fiedler_pair(W)
        est = PowerEstimator(rounds=rounds, channel=Channel(loss, delay), warmup=0)
        est.reset(W, np.random.default_rng(s))
        with np.errstate(all="ignore"):
            e = est.update(W)
        errs.append(np.median(np.abs(e.lambda2 - lam) / lam))
    assert np.median(errs) <= bound


@pytest.mark.parametrize("kind", ["power", "yang"])
@pytest.mark.parametrize("delay", [1, 2])
def test_a_delayed_channel_in_the_loop(kind, delay):
    """The decentralized study's start seed 3 (disgregative input, N = 10) on a channel of delay
    1 and 2: the run completes with a finite estimate at every step and holds C without a silent
    step (measured min λ2 0.118–0.166; before the delay rules power raised ZeroDivisionError in
    its rounds and yang let λ2 fall to 0; start 2 at delay 2 takes power to 0.090, one of the
    study's delayed runs that leave C)."""
    from conncbf.core.sim import simulate
    from conncbf.pipeline.build import build
    from conncbf.pipeline.config import compose

    spec = build(compose(["+studies=decentralized", "task=disgregative", "robots.n=10", f"estimator.kind={kind}",
                          f"comm.delay={delay}", "seed=3"]))
    res = simulate(spec.x0, spec.task, spec.filter(), dt=spec.dt, T=spec.T)
    assert not res.stopped and np.isfinite(res.lambda2_hat).all()
    assert np.min(res.lambda2) >= 0.1 - 1e-9 and not res.silent_violation.any()


def test_a_robot_reads_its_pencil_only_after_a_window_without_a_lost_message():
    """On a perfect channel robots read their pencils (where it reads below f1's quotient:
    measured 59 % of the robot-steps here); at 5 % loss (each round a different sub-graph, so the
    iterates span no eigenspace) a robot reads it only after N − 1 rounds in which none of its
    exchanges failed, which a robot with several neighbours rarely sees (measured 2 %: leaves)."""
    x = random_connected(10, R, seed=3)
    W = weights(x)
    share = {}
    for loss in (0.0, 0.05):
        est = PowerEstimator(rounds=20, channel=Channel(loss=loss))
        est.reset(W, np.random.default_rng(0))
        share[loss] = np.mean([est.update(W).pencil for _ in range(20)])
    assert share[0.0] >= 0.3 and share[0.05] <= 0.1


def test_a_near_repeated_pair_in_the_loop():
    """The decentralized study's start seed 1 of coverage at N = 4, where λ2 and λ3 stay within a
    few per cent of each other for most of the run and swap again and again: with the robots'
    neighbourhood Ritz values as barrier and the team's Ritz pair of their two iterates in the
    row (the eigenspace LMI over the pair while its values are within the band), the run holds C
    without a silent step (measured min λ2 0.126, the LMI on 188 of 201 steps; its first row
    alone, ``filter.crossing=none``, 0.128; with one iterate it fell to 0: the estimate followed
    v3 while λ2 fell)."""
    from conncbf.core.sim import simulate
    from conncbf.pipeline.build import build
    from conncbf.pipeline.config import compose

    spec = build(compose(["+studies=decentralized", "task=coverage", "robots.n=4", "estimator.kind=power", "seed=1"]))
    res = simulate(spec.x0, spec.task, spec.filter(), dt=spec.dt, T=spec.T)
    assert not res.stopped and np.isfinite(res.lambda2_hat).all()
    assert np.min(res.lambda2) >= 0.1 - 1e-9 and not res.silent_violation.any()
    assert np.sum(res.eig_dim == 2) > len(res.t) // 2  # the run exercises the pair's LMI


def test_a_robot_that_loses_every_neighbour_keeps_a_finite_estimate():
    """A team that splits (robot 0 out of range of all): the isolated robot hears no degree, its
    iteration constant stays as it was (Lf = 0 there), and no value turns NaN (warnings are errors)."""
    x = random_connected(6, R, seed=4)
    W = weights(x)
    est = PowerEstimator(rounds=40, warmup=0)
    est.reset(W, np.random.default_rng(0))
    est.update(W)
    W2 = W.copy()
    W2[0, :] = W2[:, 0] = 0.0
    with np.errstate(all="raise"):
        for _ in range(5):
            e = est.update(W2)
    assert np.isfinite(e.vector).all() and np.isfinite(est.c).all() and (est.c > 0).all()


@pytest.mark.parametrize("seed", range(6))
def test_merris_bound_caps_the_spectrum_and_is_tighter_than_gershgorin(seed):
    """The iteration constant's bound (module docstring): λ_N ≤ max_i (d_i + Σ_j a_ij d_j / d_i)
    ≤ 2 max_i d_i, against numpy's eigenvalues of the weighted Laplacian."""
    W = weights(random_connected(12, R, seed=seed))
    d = W.sum(1)
    lam_max = np.linalg.eigvalsh(np.diag(d) - W)[-1]
    mu = (d + (W @ d) / d).max()
    assert lam_max <= mu * (1 + 1e-12) and mu <= 2 * d.max() * (1 + 1e-12)


def test_static_graphs_at_forty_robots_within_2000_rounds():
    """The open-loop target at N = 40 on 10 random connected layouts: median over graphs of the
    median relative error ≤ 5 % after 2000 rounds (the benchmark runs 100 graphs)."""
    errs = []
    for s in range(10):
        W = weights(random_connected(40, R, seed=s))
        lam, _ = fiedler_pair(W)
        est = PowerEstimator(rounds=2000, warmup=0)
        est.reset(W, np.random.default_rng(s))
        errs.append(np.median(np.abs(est.update(W).lambda2 - lam) / lam))
    assert np.median(errs) <= 0.05


def test_the_tracker_keeps_the_team_sum_of_f_squared():
    """The normalisers' trackers are dynamic average consensus: Σ_i zq_i = Σ_i f_i² after every
    step for each of the two iterates, also while the graph moves (a perfect channel: the floods give every robot one c);
    checked against the sum of the iterate's squares. (Under loss or delay a flood may miss a
    robot within its window, the c_i differ and the sum drifts: not claimed.)"""
    rng = np.random.default_rng(2)
    x = random_connected(10, R, seed=2)
    vel = 0.01 * rng.standard_normal(x.shape)
    est = PowerEstimator(rounds=20, warmup=0)
    est.reset(weights(x), np.random.default_rng(0))
    for _ in range(60):
        x = x + vel
        est.update(weights(x))
        for col, zq in ((0, 1), (1, 3)):  # (f1, zq1), (f2, zq2)
            q = est._prev[:, col].sum()  # the f_i² the tracker last took in
            assert abs(est._S[:, zq].sum() - q) <= 1e-9 * q


@pytest.mark.parametrize(("N", "seed"), [(10, 1), (10, 2), (10, 3), (20, 1), (20, 2), (20, 3)])
def test_the_normaliser_keeps_the_vector_scale_between_windows(N, seed):
    """``Σ v̂_i² = mean(f²)/Z``: with Z carried between the window boundaries by the predicted
    growth of f², the vector's squared norm stays in [0.05, 1.25] at every step on a drifting
    graph (measured 0.17–0.99 here, 0.07–1.2 on the weak cut of N = 20, seed 1, where the vector is
    the Ritz combination of the two iterates scaled as if they were orthogonal; with Z held fixed
    between boundaries it swung to 1.4–3.0 on these graphs, and over 0.01–49 in the paper's N = 40
    run). Against the vector's own squares."""
    rng = np.random.default_rng(seed)
    x = random_connected(N, R, seed=seed)
    vel = rng.standard_normal(x.shape)
    vel *= 0.002 * R / np.linalg.norm(vel, axis=1, keepdims=True)
    est = PowerEstimator(rounds=20)
    est.reset(weights(x), np.random.default_rng(0))
    norms = []
    for _ in range(150):
        x = x + vel
        v = est.update(weights(x)).vector
        norms.append(float(np.sum(v * v)))
    assert min(norms) >= 0.05 and max(norms) <= 1.25


def test_a_crossing_of_lambda2_and_lambda3():
    """Four robots on a rectangle whose sides pass through a square and back (λ2 = λ3 at the
    square, the eigenvectors swap): every robot's λ̂ equals the dense eigen-solve's λ2 to 1e-6 at
    every step, and the vector points along v2 (|cos| ≥ 0.999) wherever λ3 ≥ 1.05 λ2; the pair is
    flagged ``repeated`` near the square. The one-iterate reading (the neighbourhood quotient of
    the first iterate, the estimate before the second one) errs by more than 10 % on this path
    (measured 30 %, and its vector 90° off after the crossing)."""
    from conncbf.core.estimation import neighbourhood_quotients
    from conncbf.core.graph import GraphState

    def rect(a):
        return 1.5 * np.array([[0.0, 0.0], [a, 0.0], [a, 1.0], [0.0, 1.0]])

    path = np.concatenate([np.linspace(1.1, 0.9, 60), np.linspace(0.9, 1.1, 60)])
    est = PowerEstimator(rounds=20)
    est.reset(weights(rect(path[0])), np.random.default_rng(0))
    repeated, one_vector = 0, 0.0
    for a in path:
        x = rect(a)
        W = weights(x)
        e = est.update(W)
        vals, vecs = np.linalg.eigh(np.diag(W.sum(1)) - W)
        assert np.max(np.abs(e.lambda2 - vals[1])) <= 1e-6 * vals[1]
        if vals[2] >= 1.05 * vals[1]:
            assert abs(e.vector @ vecs[:, 1]) >= 0.999 * np.linalg.norm(e.vector)
        repeated += "repeated" in e.flags
        f1 = e.basis[:, 0] if e.basis is not None else e.vector
        q = neighbourhood_quotients(GraphState(x, R, SIGMA), f1)
        one_vector = max(one_vector, float(np.max(np.abs(q - vals[1]) / vals[1])))
    assert repeated > 0 and one_vector > 0.1


@pytest.mark.parametrize("kind", ["power", "yang"])
def test_a_long_lossy_call_in_chunks_is_the_same_call(monkeypatch, kind):
    """On a lossy channel an estimator runs a long call (its warm-up) in calls of at most
    MAX_DRAWS // N² rounds, so the loss draws held at once stay bounded: the same stream in the
    same order, so the same states bit for bit as one call (here 7 rounds a call against one)."""
    from conncbf.core.estimation import YangEstimator, comm

    W = weights(random_connected(12, R, seed=4))
    cls = PowerEstimator if kind == "power" else YangEstimator
    out = []
    for draws in (comm.MAX_DRAWS, 7 * 12 * 12):
        monkeypatch.setattr(comm, "MAX_DRAWS", draws)
        est = cls(rounds=20, channel=Channel(0.1, 0), warmup=300)
        est.reset(W, np.random.default_rng(5))
        e = est.update(W)
        out.append((e.lambda2.copy(), e.vector.copy(), est.t))
    assert comm.rounds_per_call(Channel(0.1, 0), 12, 300) == 7 and comm.rounds_per_call(Channel(), 12, 300) == 300
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])
    assert out[0][2] == out[1][2] == 320


@pytest.mark.parametrize("delay", [1, 2])
def test_a_delayed_channel_keeps_the_pair_in_the_iterates_span(delay):
    """Four robots on a near-square rectangle (λ3 within 6 % of λ2, λ4 twice λ2) on a channel of
    delay 1 and 2, the graph static, 100 control steps of 20 rounds: over the last 50, wherever
    the robots hold two iterates they span [v2 v3] of the dense eigen-solve (the smallest cosine
    of the principal angles ≥ 0.999), and every robot's λ̂ equals λ2 to 1e-6. With the band
    cycle's rounds alone the delayed iteration kept v4 in f2 (cosines ≈ 0.001 in the loop), and
    with the robot's own current terms in its pencil λ̂ read 0.08–0.42 for λ2 = 0.27."""
    x = 1.5 * np.array([[0.0, 0.0], [1.01, 0.0], [1.01, 1.0], [0.0, 1.0]])
    W = weights(x)
    vals, vecs = np.linalg.eigh(np.diag(W.sum(1)) - W)
    assert vals[2] <= 1.06 * vals[1] and vals[3] >= 2.0 * vals[1]
    est = PowerEstimator(rounds=20, channel=Channel(0.0, delay))
    est.reset(W, np.random.default_rng(3))
    for step in range(100):
        e = est.update(W)
        if step >= 50:
            assert np.max(np.abs(e.lambda2 - vals[1])) <= 1e-6 * vals[1]
            # the iterates themselves (the estimate carries them only where a robot reads its
            # pencil, which a converged f1 makes unnecessary)
            Q, _ = np.linalg.qr(est._S[:, [0, 2]])
            assert np.linalg.svd(Q.T @ vecs[:, 1:3], compute_uv=False).min() >= 0.999


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_the_delayed_roots_against_numpy(delay):
    """``fast_mode_modulus`` and ``slow_root`` against ``np.roots`` of ``z^{d+1} − z^d + a``:
    the largest modulus at a = delay_factor(d), and the largest real root for small a; and
    ``delay_rounds`` gives the fastest mode a smaller cycle gain than λ̃'s (the rule it states)."""
    from conncbf.core.estimation.comm import delay_factor
    from conncbf.core.estimation.power import delay_rounds, fast_mode_modulus, slow_root

    def roots(a):
        c = np.zeros(delay + 2)
        c[0], c[1], c[-1] = 1.0, -1.0, a
        return np.roots(c)

    f = delay_factor(delay)
    assert fast_mode_modulus(delay) == pytest.approx(np.abs(roots(f)).max(), rel=1e-12)
    for a in (1e-3, 0.02, 0.08):
        r = roots(a)
        real = r[np.abs(r.imag) < 1e-9].real
        assert slow_root(a, delay) == pytest.approx(real.max(), rel=1e-12)
    c2, g = 10.0, 0.5  # μ̄ = c2·f(d), λ̃ = 0.5
    m = delay_rounds(c2, g, f, delay, fast_mode_modulus(delay), 10_000)
    rl = slow_root(g / c2, delay)
    assert (c2 * f / g) * fast_mode_modulus(delay) ** m <= rl ** m
    assert (c2 * f / g) * fast_mode_modulus(delay) ** (m - 1) > rl ** (m - 1)
