"""The paper set against its metrics of record (experiments/paper/metrics.csv).

The stored numbers come from `conncbf regress --update`, i.e. from a previous run of this same
code; this test guards against *unintended* change. The science itself is checked independently
in tests/test_scenarios.py (claims of the paper) and the unit tests (maths vs references).
"""

from __future__ import annotations

import polars as pl
import pytest

from conncbf import paper
from tests.helpers import paper_run

pytestmark = pytest.mark.slow


def test_stored_table_covers_the_paper_set():
    t = paper.stored()
    assert set(t["experiment"]) == set(paper.EXPERIMENTS)
    assert set(t["metric"]) == set(paper.METRICS)
    assert t.height == len(paper.EXPERIMENTS) * len(paper.METRICS)


@pytest.mark.parametrize("name", paper.EXPERIMENTS)
def test_metrics_match_stored(name):
    cmp = paper.compare([paper.measured_of(name, *paper_run(name))])
    assert cmp.height == len(paper.METRICS)
    assert cmp["hash_matches"].all(), "config changed: rerun `conncbf regress --update` if deliberate"
    bad = cmp.filter(~pl.col("pass"))
    assert bad.height == 0, bad.to_dicts()


def test_compare_flags_a_drift():
    m = paper.Measured("disgregative_4", "x", {k: 0.0 for k in paper.METRICS})
    cmp = paper.compare([m])
    assert not cmp["pass"].all() and not cmp["hash_matches"].any()
