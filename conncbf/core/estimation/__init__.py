"""Decentralized estimation of the algebraic connectivity (the paper's future work, Sec. VII):
each robot's estimate of λ2 and of its own component of the Fiedler vector.

:class:`Estimate` is what every consumer reads (the filter's connectivity rows, the per-robot
QPs, the per-step tables); :func:`exact_estimate` is the centralized one (every robot knows the
dense eigen-solve of :class:`~conncbf.core.graph.GraphState`)."""

from conncbf.core.estimation.base import Estimate, Estimator, exact_estimate

__all__ = ["Estimate", "Estimator", "exact_estimate"]
