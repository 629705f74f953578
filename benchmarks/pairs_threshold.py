"""Dense vs kd-tree "pairs within r" crossover (chooses ``graph.PAIRS_DENSE_MAX_N``).

    .venv/bin/python benchmarks/pairs_threshold.py

Grid of spacing 1 (jitter 0.1), radius 2.5 (graph edges) and 0.9 (collision candidates); both
sides return sorted pairs with squared distances, as ``graph.pairs_within`` does.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from conncbf.core.graph import upper_pairs


def dense(x, r):
    i, j = upper_pairs(x.shape[0])
    d = x[i] - x[j]
    d2 = np.einsum("pk,pk->p", d, d)
    k = d2 <= r * r
    return i[k], j[k], d2[k]
def kd(x, r):
    ij = cKDTree(x).query_pairs(r, output_type="ndarray")
    ij = ij[np.lexsort((ij[:, 1], ij[:, 0]))]
    d = x[ij[:, 0]] - x[ij[:, 1]]
    return ij, np.einsum("pk,pk->p", d, d)
def t(f, *a):
    f(*a)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < 0.3:
        f(*a)
        n += 1
    return (time.perf_counter() - t0) / n * 1e6
for N in (20, 40, 60, 80, 100, 120, 150, 200, 300, 400):
    c = int(np.ceil(np.sqrt(N)))
    k = np.arange(N)
    x = np.stack([k % c, k // c], 1) * 1.0 + np.random.default_rng(0).uniform(-0.1, 0.1, (N, 2))
    for r in (2.5, 0.9):
        print(N, r, f"dense {t(dense, x, r):8.1f}us  kd {t(kd, x, r):8.1f}us")
