"""Series for plotting: thinning and resampling onto a common t grid (numpy only).

Thinning: a series is subsampled by evenly spaced indices, always keeping the first and the last
row, to at most ``max_points`` rows.

Alignment: two runs written into one CSV are joined on t. If their t columns are identical they are
used as they are; otherwise every series is *linearly interpolated* onto a common uniform grid
spanning [earliest start, latest end] with the finest step size among the runs (capped at
``max_points`` points), and is NaN (written ``nan``, which pgfplots discards) outside its own run's
time span: no extrapolation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: rows per series in a figure CSV
MAX_POINTS = 5000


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


def step_size(t: np.ndarray) -> float:
    """Median positive step of ``t`` (NaN when there is none)."""
    d = np.diff(np.asarray(t, dtype=float))
    d = d[np.isfinite(d) & (d > 0)]
    return float(np.median(d)) if d.size else math.nan


def align_on_t(
    series: Sequence[tuple[np.ndarray, Sequence[np.ndarray]]], max_points: int = MAX_POINTS
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Join runs on t. ``series`` is ``[(t, [y, ...]), ...]`` one entry per run; returns the common
    grid and every y on it, in order (see the module docstring). At most ``max_points`` rows; the
    first and last t are kept."""
    ts = [np.asarray(t, dtype=float) for t, _ in series]
    if not ts:
        return np.zeros(0), []
    same = all(t.shape == ts[0].shape and np.allclose(t, ts[0], rtol=0, atol=1e-12) for t in ts[1:])
    out: list[np.ndarray] = []
    if same:
        idx = thin_indices(ts[0].size, max_points)
        for _, ys in series:
            out.extend(np.asarray(y, dtype=float)[idx] for y in ys)
        return ts[0][idx], out
    t0 = min(float(t[0]) for t in ts if t.size)
    t1 = max(float(t[-1]) for t in ts if t.size)
    steps = [s for s in (step_size(t) for t in ts) if math.isfinite(s)]
    dt = min(steps) if steps else (t1 - t0)
    n = math.floor((t1 - t0) / dt + 0.5) + 1 if dt > 0 else 1
    grid = np.linspace(t0, t1, max(1, min(n, max(2, int(max_points)))))
    for t, ys in series:
        for y in ys:
            y = np.asarray(y, dtype=float)
            if t.size == 0:
                out.append(np.full(grid.size, np.nan))
            else:
                out.append(np.interp(grid, t, y, left=np.nan, right=np.nan))
    return grid, out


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
