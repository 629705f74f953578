"""Consensus (Sec. VI-A): ``u_i = k Σ_{j∈N_i} w_ij (x_j − x_i)``.

``weighting="weighted"`` (default, as the CLI's ``conf/task/consensus.yaml``) uses the edge
weights ``a_ij`` of eq. (weight), i.e. ``u = −k L x``. ``weighting="binary"`` is the standard
consensus the paper cites (Ji & Egerstedt): ``w_ij = 1`` for every neighbour within R.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from conncbf.core.graph import edge_weights
from conncbf.errors import ParameterError, check_positive


@dataclass
class Consensus:
    R: float
    gain: float = 1.0
    weighting: str = "weighted"
    name: str = "consensus"

    def __post_init__(self) -> None:
        check_positive("robots.R", self.R)
        check_positive("task.gain", self.gain)
        if self.weighting not in ("binary", "weighted"):
            raise ParameterError("task.weighting", self.weighting, "must be one of binary|weighted")

    def desired(self, x: np.ndarray, t: float) -> np.ndarray:
        A = edge_weights(x, self.R)
        W = (A > 0).astype(float) if self.weighting == "binary" else A
        # Σ_j w_ij (x_j − x_i) = (W x)_i − deg_i x_i  = −(L x)_i
        return self.gain * (W @ x - W.sum(axis=1)[:, None] * x)

    def locational_cost(self, x: np.ndarray) -> float:
        return float("nan")
