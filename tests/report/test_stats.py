"""conncbf.report.stats on fabricated data whose answer is known independently: coverage of the
bootstrap CI over repetitions, Wilson against the closed form, Wilcoxon against a hand count."""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
import pytest

from conncbf.report.stats import bootstrap_ci, describe, paired, wilson


@pytest.mark.parametrize("method", ["BCa", "percentile"])
def test_bootstrap_ci_covers_a_known_mean_at_about_the_stated_rate(method):
    # 200 seeded repetitions of n = 25 draws from N(5, 2^2): a 95 % CI should cover 5 about 95 % of
    # the time; bootstrap intervals under-cover slightly at small n, so accept 0.88..0.99
    # (binomial sd at p = 0.95, 200 trials: 0.015).
    rng = np.random.default_rng(12345)
    hits = 0
    for rep in range(200):
        x = rng.normal(5.0, 2.0, 25)
        lo, hi, used = bootstrap_ci(x, method=method, n_resamples=999, seed=rep)
        assert used == method and lo < hi
        hits += lo <= 5.0 <= hi
    assert 0.88 <= hits / 200 <= 0.99, hits


def test_bootstrap_ci_width_is_close_to_the_normal_theory_interval():
    x = np.random.default_rng(7).normal(0.0, 1.0, 400)
    lo, hi, _ = bootstrap_ci(x)
    half = 1.96 * x.std(ddof=1) / math.sqrt(x.size)  # textbook z-interval half width
    assert abs((hi - lo) / 2 - half) / half < 0.1
    assert abs((hi + lo) / 2 - x.mean()) < 0.2 * half


def test_bootstrap_ci_is_seeded_and_handles_degenerate_samples():
    x = [1.0, 2.0, 4.0, 8.0, 3.0]
    assert bootstrap_ci(x, seed=3) == bootstrap_ci(x, seed=3)
    assert bootstrap_ci([2.5]) == (2.5, 2.5, "n=1")
    assert bootstrap_ci([2.0, 2.0, 2.0]) == (2.0, 2.0, "exact")
    lo, hi, used = bootstrap_ci([1.0, 2.0, 1.0, 2.0])  # two distinct values: BCa undefined
    assert used == "percentile" and 1.0 <= lo <= hi <= 2.0
    lo, hi, used = bootstrap_ci([None, math.nan])
    assert used == "n=0" and math.isnan(lo) and math.isnan(hi)


def test_describe_matches_numpy():
    x = [3.0, 1.0, None, 4.0, 1.0, 5.0, 9.0]
    d = describe(x)
    v = np.array([3.0, 1.0, 4.0, 1.0, 5.0, 9.0])
    assert d["n"] == 6 and d["mean"] == pytest.approx(v.mean()) and d["median"] == 3.5
    assert (d["min"], d["max"]) == (1.0, 9.0) and d["ci_low"] <= d["mean"] <= d["ci_high"]


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (17, 40), (1, 1)])
def test_wilson_matches_the_closed_form(k, n):
    z = 1.959963984540054  # Phi^-1(0.975)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    w = wilson(k, n)
    assert w["rate"] == p
    assert w["low"] == pytest.approx(max(0.0, centre - half), abs=1e-12)
    assert w["high"] == pytest.approx(min(1.0, centre + half), abs=1e-12)


def test_wilson_of_nothing_is_nan():
    assert math.isnan(wilson(0, 0)["rate"])


def test_wilcoxon_against_a_hand_count():
    # a = b + d with d = (1, 2, -3, 4, 5, 6, 7, 8): ranks of |d| are 1..8, W- = 3 (the one negative),
    # W+ = 33. Exact two-sided p = 2 * #{subsets of {1..8} with rank sum <= 3} / 2^8; counted below.
    d = np.array([1, 2, -3, 4, 5, 6, 7, 8], dtype=float)
    b = np.linspace(10.0, 17.0, 8)
    a = b + d
    n_small = sum(1 for r in range(9) for s in combinations(range(1, 9), r) if sum(s) <= 3)
    assert n_small == 5  # {}, {1}, {2}, {3}, {1, 2}
    res = paired(a, b, lower_is_better=True)
    assert res["wilcoxon_stat"] == 3.0
    assert res["wilcoxon_p"] == pytest.approx(2 * n_small / 2**8)
    assert res["n"] == 8 and res["mean_diff"] == pytest.approx(d.mean())
    assert res["win_rate"] == pytest.approx(1 / 8)  # a < b only where d < 0
    assert paired(a, b, lower_is_better=False)["win_rate"] == pytest.approx(7 / 8)
    assert res["diff_low"] <= d.mean() <= res["diff_high"]


def test_paired_drops_incomplete_pairs_and_counts_ties_half():
    res = paired([1.0, 2.0, None, 5.0], [1.0, 3.0, 4.0, math.nan])
    assert res["n"] == 2 and res["win_rate"] == pytest.approx(0.75)  # one tie, one win
    assert math.isnan(res["wilcoxon_p"])  # one non-zero difference: no test
    with pytest.raises(ValueError):
        paired([1.0], [1.0, 2.0])
