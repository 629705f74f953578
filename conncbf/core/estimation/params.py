"""Parameters of the robots' estimator (config group ``estimator``) and of their messages
(``comm``): the one source of their defaults and range checks, and the one builder."""

from __future__ import annotations

from dataclasses import dataclass

from conncbf.core.estimation.base import Estimator
from conncbf.core.estimation.comm import Channel, check_comm
from conncbf.core.estimation.power import PowerEstimator, check_rounds
from conncbf.core.estimation.yang import YangEstimator
from conncbf.errors import ParameterError, check_positive

#: ``estimator.kind``: exact -- the dense eigen-solve (no estimator object, today's filter); yang --
#: Yang et al. 2010; power -- the deflated power iteration (Bertrand & Moonen 2013)
ESTIMATORS = ("exact", "yang", "power")
#: ``estimator.margin_mode``: fixed -- ``estimator.margin``; bound -- the estimator's own error
#: bound plus ``estimator.margin`` (only estimators that give an honest bound: exact)
MARGIN_MODES = ("fixed", "bound")
#: the estimators whose Estimate.error_bound bounds |λ̂2,i − λ2| (docs/design.md#decentralized-connectivity)
BOUNDED = ("exact",)


@dataclass(frozen=True)
class EstimatorParams:
    """The robots' estimate of λ2 and v2 (config group ``estimator``)."""

    kind: str = "exact"  # exact | yang | power (ESTIMATORS)
    rounds: int = 20  # message rounds per control step
    margin: float = 0.0  # the barrier's margin for the estimation error: h = min_i λ̂2,i − ε − margin
    margin_mode: str = "fixed"  # fixed: margin | bound: the estimator's error bound + margin

    def __post_init__(self) -> None:
        if self.kind not in ESTIMATORS:
            raise ParameterError("estimator.kind", self.kind, "must be one of " + "|".join(ESTIMATORS))
        check_rounds(self.rounds)
        check_positive("estimator.margin", self.margin, strict=False)
        if self.margin_mode not in MARGIN_MODES:
            raise ParameterError("estimator.margin_mode", self.margin_mode, "must be one of " + "|".join(MARGIN_MODES))
        if self.margin_mode == "bound" and self.kind not in BOUNDED:
            raise ParameterError("estimator.margin_mode", self.margin_mode,
                                 f"estimator.kind={self.kind} gives no error bound on lambda2 (use fixed)")


@dataclass(frozen=True)
class CommParams:
    """The robots' messages (config group ``comm``): :class:`~conncbf.core.estimation.comm.Channel`."""

    loss: float = 0.0  # probability that one message (one direction, one round) is lost
    delay: int = 0  # rounds between sending and receiving a message

    def __post_init__(self) -> None:
        check_comm(self.loss, self.delay)


def make_estimator(p: EstimatorParams, comm: CommParams | None = None, a_max: float = 1.0) -> Estimator | None:
    """The estimator of ``p`` over the channel of ``comm`` (None for ``exact``: the filter's exact
    eigen-solve). ``a_max`` bounds the weights a_ij (1 with the default σ of eq. weight)."""
    comm = CommParams() if comm is None else comm
    if p.kind == "exact":
        return None
    channel = Channel(comm.loss, comm.delay)
    if p.kind == "power":
        return PowerEstimator(p.rounds, channel, a_max)
    return YangEstimator(p.rounds, channel)


__all__ = ["BOUNDED", "ESTIMATORS", "MARGIN_MODES", "CommParams", "EstimatorParams", "make_estimator"]
