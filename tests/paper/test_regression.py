"""The paper set against its metrics of record (conncbf/experiments/paper/metrics.csv).

The stored numbers come from `conncbf regress --update`, i.e. from a previous run of this same
code; this test guards against *unintended* change. The science itself is checked independently
in tests/test_scenarios.py (claims of the paper) and the unit tests (maths vs references).
"""

from __future__ import annotations

import polars as pl
import pytest

from conncbf.paper import EXPERIMENTS, record
from conncbf.paper.claims import RECORD_METRICS, SENSITIVE_TOLERANCES, record_tolerance
from tests.helpers import paper_run

pytestmark = pytest.mark.slow


def test_stored_table_covers_the_paper_set():
    t = record.stored()
    assert set(t["experiment"]) == set(EXPERIMENTS)
    assert set(t["metric"]) == set(RECORD_METRICS)
    assert t.height == len(EXPERIMENTS) * len(RECORD_METRICS)
    for row in t.iter_rows(named=True):  # the tolerances stored beside each number are the table's
        assert (row["abs_tol"], row["rel_tol"]) == record_tolerance(row["experiment"], row["metric"])


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_metrics_match_stored(name):
    cmp = record.compare([record.measured_of(name, *paper_run(name))])
    assert cmp.height == len(RECORD_METRICS)
    assert cmp["hash_matches"].all(), "config changed: rerun `conncbf regress --update` if deliberate"
    bad = cmp.filter(~pl.col("pass"))
    assert bad.height == 0, bad.to_dicts()


@pytest.mark.parametrize("experiment,metric", sorted(SENSITIVE_TOLERANCES))
def test_sensitive_tolerance_covers_round_off(experiment, metric):
    """A widened tolerance covers what it claims: the metric of the stored start and of two starts
    perturbed by 1e-12 m (seeds 0, 1) stays within it of the stored value
    (``conncbf.experiments.paper.sensitivity``, the command of the tolerance's comment)."""
    from conncbf.experiments.paper.sensitivity import sensitivity

    (row,) = [r for r in sensitivity(experiment, 2, 1e-12) if r["metric"] == metric]
    assert row["covered"], row


def test_compare_flags_a_drift():
    m = record.Measured("disgregative_4", "x", {k: 0.0 for k in RECORD_METRICS})
    cmp = record.compare([m])
    assert not cmp["pass"].all() and not cmp["hash_matches"].any()
    by = {r["metric"]: r["pass"] for r in cmp.iter_rows(named=True)}
    assert by["disconnect_time"] is False  # stored: never disconnects (empty); measured 0.0
    assert by["min_lambda2"] is False and by["steps"] is False


def test_compare_within_tolerance():
    t = record.stored()
    row = t.filter((pl.col("experiment") == "disgregative_4") & (pl.col("metric") == "time_to_enter_C"))
    v = row["value"].item()
    vals = {r["metric"]: r["value"] for r in t.filter(pl.col("experiment") == "disgregative_4").iter_rows(named=True)}
    ok = record.compare([record.Measured("disgregative_4", "x", {**vals, "time_to_enter_C": v + 0.02})])
    off = record.compare([record.Measured("disgregative_4", "x", {**vals, "time_to_enter_C": v + 0.03})])
    pick = pl.col("metric") == "time_to_enter_C"
    assert ok.filter(pick)["pass"].item() and not off.filter(pick)["pass"].item()  # atol 0.021 s
