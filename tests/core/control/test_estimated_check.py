"""The sampled-data check with a decentralized estimate (docs/design.md#decentralized-connectivity):
what it does in the loop on a start of the decentralized study where the first-order row alone
leaves C. (Its quotients are checked term by term in tests/core/estimation/test_base.py.)"""

from __future__ import annotations

import numpy as np

from conncbf.core.sim import simulate
from conncbf.pipeline.build import build
from conncbf.pipeline.config import compose

EPS = 0.1


def study_run(seed: int, *extra: str):
    """Disgregative input, N = 10, power estimator, the decentralized study's settings."""
    spec = build(compose(["+studies=decentralized", "task=disgregative", "robots.n=10", "estimator.kind=power",
                          f"seed={seed}", *extra]))
    flt = spec.filter()
    return simulate(spec.x0, spec.task, flt, dt=spec.dt, T=spec.T)


def test_the_check_holds_c_where_the_first_order_row_alone_does_not():
    """Seed 19 (measured: min λ2 0.084 with `filter.discrete=off`, 0.112 with it; of seeds 1–20 the
    only one whose row alone leaves C since the robots read their two-iterate pencil): with the
    check, λ2 ≥ ε − 1e-9 at every step; without it the run leaves C (the test fails if either flips)."""
    on = study_run(19)
    off = study_run(19, "filter.discrete=off")
    assert np.min(on.lambda2) >= EPS - 1e-9
    assert np.min(off.lambda2) < EPS - 1e-9
