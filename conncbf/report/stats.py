"""Seed statistics of a study: per-group summaries, paired comparisons, rates (numpy/scipy only).

* :func:`bootstrap_ci` -- 95 % confidence interval of a mean by ``scipy.stats.bootstrap``, seeded
  (BCa by default; the percentile method when BCa is undefined -- fewer than 3 distinct values --
  and the method actually used is returned so tables can say which).
* :func:`describe`     -- n, mean, median, CI, min, max of one group's per-run values.
* :func:`paired`       -- runs matched by seed: mean difference with its CI, win rate and the
  Wilcoxon signed-rank test (``scipy.stats.wilcoxon``).
* :func:`wilson`       -- a rate k/n with its Wilson score interval (``scipy.stats.binomtest``).

Nothing here knows about runs, files or Polars: inputs are plain sequences of numbers.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

LEVEL = 0.95
N_RESAMPLES = 9999
SEED = 0


def _clean(x: Sequence[float | None] | np.ndarray) -> np.ndarray:
    a = np.asarray([math.nan if v is None else v for v in x], dtype=float)
    return a[np.isfinite(a)]


def bootstrap_ci(
    x: Sequence[float | None] | np.ndarray,
    level: float = LEVEL,
    method: str = "BCa",
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
) -> tuple[float, float, str]:
    """``(low, high, method_used)``: bootstrap CI of the mean of the finite values of ``x``.

    ``method`` is ``"BCa"`` or ``"percentile"``. With one value the interval is that value
    (``"n=1"``); with no value ``(nan, nan, "n=0")``. BCa needs at least 3 distinct values; when it
    is undefined (or scipy returns NaN) the percentile interval is used and ``method_used`` says so.
    The resampling is seeded (``numpy.random.default_rng(seed)``): same data, same interval.
    """
    a = _clean(x)
    if a.size == 0:
        return math.nan, math.nan, "n=0"
    if a.size == 1 or np.all(a == a[0]):
        return float(a[0]), float(a[0]), "exact" if a.size > 1 else "n=1"
    use = method
    if method == "BCa" and np.unique(a).size < 3:
        use = "percentile"

    def run(m: str) -> tuple[float, float]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = stats.bootstrap((a,), np.mean, confidence_level=level, n_resamples=n_resamples,
                                method=m, vectorized=True, axis=-1, rng=np.random.default_rng(seed))
        return float(r.confidence_interval.low), float(r.confidence_interval.high)

    lo, hi = run(use)
    if not (math.isfinite(lo) and math.isfinite(hi)) and use == "BCa":
        use = "percentile"
        lo, hi = run(use)
    return lo, hi, use


def describe(x: Sequence[float | None] | np.ndarray, seed: int = SEED, method: str = "BCa") -> dict[str, Any]:
    """``n, mean, median, ci_low, ci_high, ci_method, min, max`` of the finite values of ``x``."""
    a = _clean(x)
    lo, hi, used = bootstrap_ci(a, seed=seed, method=method)
    nan = math.nan
    return {
        "n": int(a.size),
        "mean": float(a.mean()) if a.size else nan,
        "median": float(np.median(a)) if a.size else nan,
        "ci_low": lo,
        "ci_high": hi,
        "ci_method": used,
        "min": float(a.min()) if a.size else nan,
        "max": float(a.max()) if a.size else nan,
    }


def paired(
    a: Sequence[float | None] | np.ndarray,
    b: Sequence[float | None] | np.ndarray,
    lower_is_better: bool = True,
    seed: int = SEED,
) -> dict[str, Any]:
    """Paired comparison of ``a`` and ``b`` (same length, element k of each from the same seed).

    Pairs with a missing value on either side are dropped. Returns ``n``, ``mean_diff`` (mean of
    a - b) with its bootstrap CI (``diff_low``, ``diff_high``, ``ci_method``), ``win_rate`` (share
    of pairs where a is better: a < b when ``lower_is_better``, ties count half) and the
    two-sided Wilcoxon signed-rank ``wilcoxon_stat`` / ``wilcoxon_p`` (NaN with fewer than 2
    non-zero differences).
    """
    x = np.asarray([math.nan if v is None else v for v in a], dtype=float)
    y = np.asarray([math.nan if v is None else v for v in b], dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"paired: {x.size} values against {y.size}")
    ok = np.isfinite(x) & np.isfinite(y)
    d = x[ok] - y[ok]
    lo, hi, used = bootstrap_ci(d, seed=seed)
    if d.size:
        better = d < 0 if lower_is_better else d > 0
        win = float((np.sum(better) + 0.5 * np.sum(d == 0)) / d.size)
    else:
        win = math.nan
    stat = p = math.nan
    if np.count_nonzero(d) >= 2:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            w = stats.wilcoxon(d)
        stat, p = float(w.statistic), float(w.pvalue)
    return {
        "n": int(d.size),
        "mean_diff": float(d.mean()) if d.size else math.nan,
        "diff_low": lo,
        "diff_high": hi,
        "ci_method": used,
        "win_rate": win,
        "wilcoxon_stat": stat,
        "wilcoxon_p": p,
    }


def wilson(k: int, n: int, level: float = LEVEL) -> dict[str, Any]:
    """The rate ``k/n`` with its Wilson score interval (``binomtest(k, n).proportion_ci``)."""
    if n <= 0:
        return {"k": int(k), "n": int(n), "rate": math.nan, "low": math.nan, "high": math.nan}
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return {"k": int(k), "n": int(n), "rate": k / n, "low": float(ci.low), "high": float(ci.high)}


__all__ = ["LEVEL", "N_RESAMPLES", "bootstrap_ci", "describe", "paired", "wilson"]
