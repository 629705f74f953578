"""Decentralized estimation of the algebraic connectivity (the paper's future work, Sec. VII):
each robot's estimate of λ2 and of its own component of the Fiedler vector.

:class:`Estimate` is what every consumer reads (the filter's connectivity rows, the per-robot
QPs, the per-step tables); :func:`exact_estimate` is the centralized one (every robot knows the
dense eigen-solve of :class:`~conncbf.core.graph.GraphState`)."""

from conncbf.core.estimation.base import (
    Estimate,
    Estimator,
    TeamRitz,
    adjacency,
    estimate_spread,
    estimated_gradient,
    exact_estimate,
    neighbourhood_quotients,
    team_ritz,
    team_ritz_value,
)
from conncbf.core.estimation.comm import Channel, check_comm
from conncbf.core.estimation.params import ESTIMATORS, CommParams, EstimatorParams, make_estimator
from conncbf.core.estimation.power import PowerEstimator
from conncbf.core.estimation.yang import YangEstimator


def compile_rounds() -> None:
    """Compile (or load from Numba's cache) the estimators' kernels now: a sweep does it once
    before forking its runs, which inherit the compiled code instead of loading it each (≈ 0.6 s
    a process, measured under load)."""
    import numpy as np

    from conncbf.core.estimation.base import (
        _adjacency,
        _link_changes,
        _pair_quotients,
        _pair_ritz,
        _team_pencil,
        estimate_spread,
        ritz_pair,
    )

    W = np.array([[0.0, 1.0], [1.0, 0.0]])
    rng = np.random.default_rng(0)
    for est in (PowerEstimator(rounds=1, warmup=0), YangEstimator(rounds=1, warmup=0)):
        est.reset(W, rng)
        est.update(W)
        est.estimate()
    ch = Channel()
    ch.reset(2, 1, rng)
    ch.laplacian(W, np.zeros((2, 1)))
    _pair_quotients(np.zeros(1, dtype=np.intp), np.ones(1, dtype=np.intp), np.ones(1), np.ones(2), 2)
    _pair_ritz(np.zeros(1, dtype=np.intp), np.ones(1, dtype=np.intp), np.ones(1), np.eye(2), np.ones(2, dtype=np.bool_), 2)
    ritz_pair(1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 2.0)
    _team_pencil(np.zeros(1, dtype=np.intp), np.ones(1, dtype=np.intp), np.ones(1), np.eye(2))
    _adjacency(np.zeros(1, dtype=np.intp), np.ones(1, dtype=np.intp), np.ones(1), 2)
    _link_changes(W, W)
    estimate_spread(np.ones(2), 1.0)


__all__ = ["ESTIMATORS", "Channel", "CommParams", "Estimate", "Estimator", "EstimatorParams", "PowerEstimator", "TeamRitz",
           "YangEstimator", "adjacency", "check_comm", "compile_rounds", "estimate_spread", "estimated_gradient", "exact_estimate", "make_estimator",
           "neighbourhood_quotients", "team_ritz", "team_ritz_value"]
