"""Decentralized estimation of the algebraic connectivity (the paper's future work, Sec. VII):
each robot's estimate of λ2 and of its own component of the Fiedler vector.

:class:`Estimate` is what every consumer reads (the filter's connectivity rows, the per-robot
QPs, the per-step tables); :func:`exact_estimate` is the centralized one (every robot knows the
dense eigen-solve of :class:`~conncbf.core.graph.GraphState`)."""

from conncbf.core.estimation.base import (
    Estimate,
    Estimator,
    adjacency,
    estimated_gradient,
    exact_estimate,
    neighbourhood_quotients,
)
from conncbf.core.estimation.comm import Channel, check_comm
from conncbf.core.estimation.params import ESTIMATORS, CommParams, EstimatorParams, make_estimator
from conncbf.core.estimation.power import PowerEstimator
from conncbf.core.estimation.yang import YangEstimator

__all__ = ["ESTIMATORS", "Channel", "CommParams", "Estimate", "Estimator", "EstimatorParams", "PowerEstimator",
           "YangEstimator", "adjacency", "check_comm", "estimated_gradient", "exact_estimate", "make_estimator",
           "neighbourhood_quotients"]
