"""The paper's scenarios (Sec. VI), run from the shipped experiment configs (conncbf/experiments/paper/).

Two views of the same runs: the paper's claims table (conncbf.paper.claims, what `report` and
`regress` check) must pass, and each claim is also re-derived here with numpy from the raw series.
"""

from __future__ import annotations

import numpy as np
import pytest

from conncbf.paper import EXPERIMENTS, record
from conncbf.paper.claims import CLAIMS, evaluate
from tests.helpers import paper_run

pytestmark = pytest.mark.slow
EPS, TOL = 0.1, 1e-3


def run(name: str):
    _, spec, r = paper_run(name)
    return spec, r


def test_claims_table_passes_on_the_paper_set():
    notes: list[str] = []
    v = evaluate([record.measured_of(n, *paper_run(n)).run for n in EXPERIMENTS], notes)
    assert notes == []
    assert {x["claim"] for x in v} == {c.name for c in CLAIMS}
    assert not [x for x in v if x["verdict"] == "FAIL"]  # PASS, or not binding (nothing tested)
    assert sum(x["verdict"] == "PASS" for x in v) >= 10  # most of them tested


def test_consensus_disconnects_without_h():
    spec, r = run("consensus_none")
    assert r.lambda2[0] >= EPS  # starts in C ...
    hit = np.flatnonzero(r.lambda2 <= 1e-9)
    assert hit.size and r.t[hit[0]] <= 0.5  # ... and is disconnected by 0.5 s (the paper's snapshot (b))
    assert r.min_distance.min() >= spec.params.d_min - TOL


def test_consensus_global_keeps_connectivity_and_distance():
    spec, r = run("consensus_global")
    assert spec.params.d_min == 1.5 and spec.x0.shape == (9, 2)
    assert r.lambda2.min() >= EPS - TOL
    d = np.linalg.norm(r.x[:, :, None, :] - r.x[:, None, :, :], axis=-1)  # every pair, every step
    d[:, np.arange(9), np.arange(9)] = np.inf
    assert d.min() >= 1.5 - TOL
    assert d.min() <= 1.5 + 1e-6  # the collision distance binds
    assert d[np.isfinite(d)].max() <= 16.0  # the paper's distance axis
    assert r.n_steps == 2001 and not r.stopped


def test_disgregative_4_enters_C_then_stays():
    _, r = run("disgregative_4")
    assert 0 < r.lambda2[0] < EPS
    entered = np.flatnonzero(r.lambda2 >= EPS - TOL)
    assert entered.size
    assert np.all(r.lambda2[entered[0] :] >= EPS - TOL)
    assert np.all(np.diff(r.lambda2[: entered[0] + 1]) > -1e-9)  # the CLF of Theorem 2: λ2 rises
    assert r.lambda2.min() >= -0.05 and r.lambda2.max() <= 0.35  # the paper's axis


def test_disgregative_40_stays_in_C():
    _, r = run("disgregative_40")
    assert r.x.shape[1] == 40 and r.lambda2[0] > EPS
    assert r.lambda2.min() >= EPS - TOL
    assert 2.0 <= r.lambda2.max() <= 4.5  # uses the paper's axis [-0.5, 4.5] (R = 2.5 peaked at 0.42)


def test_coverage_global_beats_local():
    _, g = run("coverage_global")
    _, loc = run("coverage_local")
    assert g.lambda2.min() >= EPS - TOL
    assert np.all(loc.edge_kept)  # h_local keeps every initial edge within R
    assert g.locational_cost[-1] < loc.locational_cost[-1]
    assert g.locational_cost[-1] < g.locational_cost[0]
    # Sec. VI-C: h_local "keeps the group connected, but with a lower value of lambda2"
    assert 0 < loc.lambda2[-1] < g.lambda2[-1] and loc.lambda2.min() > 0.01
    for r in (g, loc):  # on the paper's axes: lambda2 [-0.5, 3.5], H [0, 9]
        assert r.lambda2.min() >= -0.5 and r.lambda2.max() <= 3.5
        assert r.locational_cost.min() >= 0 and r.locational_cost.max() <= 9


def test_consensus_lambda2_with_h_leaves_the_papers_axis():
    """Documented shortfall (search_consensus.py): the jammed 9-robot cluster at R = 7 ends far above the
    paper's lambda2 axis (1.05); the report keeps the axis and says so."""
    _, r = run("consensus_global")
    assert r.lambda2.max() > 1.05
