"""Series for plotting: thinning, decimation and resampling onto a common t grid (numpy only).

Thinning (:func:`thin_indices`): evenly spaced indices, always keeping the first and the last row,
to at most ``max_points`` rows.

Decimation (:func:`decimate_indices`, what the figure CSVs get): the rows a figure can show. Always
the first and last rows and every column's minimum and maximum (the numbers a claim reads); up to
half the row budget more: every column's smallest and largest value in each of B equal buckets of
rows (B as large as that half allows), so every excursion wider than a bucket is kept; the rest of
the budget evenly spaced rows. The drawn curve is the full one at the figure's resolution.

Alignment: two runs written into one CSV are joined on t. If their t columns are identical they are
used as they are; otherwise every series is *linearly interpolated* onto a common uniform grid
spanning [earliest start, latest end] with the finest step size among the runs, then decimated
like identical ones, and is NaN (written ``nan``, which pgfplots discards) outside its own run's
time span: no extrapolation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: rows of a figure CSV (one curve each column): a 4.6 cm pgfplots axis is ~130 pt wide, so 1200
#: rows (600 evenly spaced + every column's min and max over up to 300 buckets) are below what it
#: can show, and pgfplots' cost is linear in the points it draws
MAX_POINTS = 1200
#: the common grid of runs with different t is at most this fine before decimation
GRID_CAP = 1_000_000


def finite(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return a[np.isfinite(a)]


def thin_indices(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """Evenly spaced row indices, at most ``max_points``, always including 0 and n-1."""
    if n <= 0:
        return np.zeros(0, dtype=int)
    max_points = max(2, int(max_points))
    if n <= max_points:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, max_points)).astype(int))


def _bucket_extrema(y: np.ndarray, buckets: int) -> np.ndarray:
    """Row indices of the smallest and the largest finite value of ``y`` in each of ``buckets``
    equal runs of rows (empty for an all-NaN column)."""
    y = np.asarray(y, dtype=float)
    n = y.size
    edges = np.unique(np.linspace(0, n, buckets + 1).astype(int))
    starts = edges[:-1]
    seg = np.repeat(np.arange(starts.size), np.diff(edges))
    ok = np.isfinite(y)
    if not ok.any():
        return np.zeros(0, dtype=int)
    out = []
    for sign in (1.0, -1.0):
        v = np.where(ok, sign * y, np.inf)
        best = np.minimum.reduceat(v, starts)
        hit = np.flatnonzero((v == best[seg]) & np.isfinite(best[seg]))
        _, first = np.unique(seg[hit], return_index=True)
        out.append(hit[first])
    return np.concatenate(out)


def decimate_indices(columns: Sequence[np.ndarray], max_points: int = MAX_POINTS) -> np.ndarray:
    """Sorted row indices to keep of the equally long ``columns`` (see the module docstring): at
    most ``max_points`` rows, unless the first and last rows and every column's own min and max alone
    exceed it; always those."""
    n = len(columns[0]) if len(columns) else 0
    if n <= max(2, int(max_points)):
        return np.arange(n)
    max_points = int(max_points)
    must = np.union1d([0, n - 1], np.concatenate([_bucket_extrema(c, 1) for c in columns]))
    ext = must
    b = max(1, max_points // (4 * len(columns)))
    while b > 1:  # the bucket extrema get at most half the budget
        ext = np.union1d(must, np.concatenate([_bucket_extrema(c, b) for c in columns]))
        if ext.size <= max_points // 2:
            break
        ext, b = must, b // 2
    return np.union1d(ext, thin_indices(n, max(2, max_points - ext.size)))


def step_size(t: np.ndarray) -> float:
    """Median positive step of ``t`` (NaN when there is none)."""
    d = np.diff(np.asarray(t, dtype=float))
    d = d[np.isfinite(d) & (d > 0)]
    return float(np.median(d)) if d.size else math.nan


def align_on_t(
    series: Sequence[tuple[np.ndarray, Sequence[np.ndarray]]], max_points: int = MAX_POINTS
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Join runs on t. ``series`` is ``[(t, [y, ...]), ...]`` one entry per run; returns the common
    grid and every y on it, in order (see the module docstring). Identical t columns are decimated
    to at most ``max_points`` rows (:func:`decimate_indices`); the first and last t are kept."""
    ts = [np.asarray(t, dtype=float) for t, _ in series]
    if not ts:
        return np.zeros(0), []
    same = all(t.shape == ts[0].shape and np.allclose(t, ts[0], rtol=0, atol=1e-12) for t in ts[1:])
    out: list[np.ndarray] = []
    if same:
        ys_all = [np.asarray(y, dtype=float) for _, ys in series for y in ys]
        idx = decimate_indices(ys_all, max_points) if ys_all else thin_indices(ts[0].size, max_points)
        return ts[0][idx], [y[idx] for y in ys_all]
    t0 = min(float(t[0]) for t in ts if t.size)
    t1 = max(float(t[-1]) for t in ts if t.size)
    steps = [s for s in (step_size(t) for t in ts) if math.isfinite(s)]
    dt = min(steps) if steps else (t1 - t0)
    n = math.floor((t1 - t0) / dt + 0.5) + 1 if dt > 0 else 1
    grid = np.linspace(t0, t1, max(1, min(n, GRID_CAP)))
    for t, ys in series:
        for y in ys:
            y = np.asarray(y, dtype=float)
            if t.size == 0:
                out.append(np.full(grid.size, np.nan))
            else:
                out.append(np.interp(grid, t, y, left=np.nan, right=np.nan))
    idx = decimate_indices(out, max_points) if out else thin_indices(grid.size, max_points)
    return grid[idx], [y[idx] for y in out]


def align_present(
    series: Sequence[tuple[np.ndarray, Sequence[np.ndarray]] | None], max_points: int = MAX_POINTS,
    width: Sequence[int] | None = None,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """:func:`align_on_t` over the runs present; a missing run (``None``) contributes ``width[k]``
    all-NaN columns (default 1)."""
    present = [s for s in series if s is not None]
    t, ys = align_on_t(present, max_points)
    it = iter(ys)
    cols: list[np.ndarray] = []
    for k, s in enumerate(series):
        if s is None:
            cols += [np.full(t.size, np.nan) for _ in range(width[k] if width else 1)]
        else:
            cols += [next(it) for _ in s[1]]
    return t, cols
