"""Shared test helpers (import as ``from tests.helpers import ...``); fixtures stay in conftest.py."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from conncbf.core.graph import fiedler

#: the checkout's root (tests/helpers/__init__.py is two folders below it)
REPO = Path(__file__).resolve().parents[2]


def connected_layout(rng: np.random.Generator, n: int, dim: int, R: float) -> np.ndarray:
    """Random connected layout: each robot placed within 0.8 R of an earlier one."""
    x = np.zeros((n, dim))
    for k in range(1, n):
        while True:
            p = x[rng.integers(k)] + rng.uniform(-0.8 * R, 0.8 * R, size=dim) / np.sqrt(dim)
            if np.min(np.linalg.norm(x[:k] - p, axis=1)) > 0.2 * R:
                x[k] = p
                break
    assert fiedler(x, R).lambda2 > 0
    return x


def disk_graph_connected(x: np.ndarray, R: float) -> bool:
    """The disk graph (edge iff d_ij <= R) is connected, by networkx."""
    import itertools

    import networkx as nx

    G = nx.Graph()
    G.add_nodes_from(range(len(x)))
    G.add_edges_from((i, j) for i, j in itertools.combinations(range(len(x)), 2) if np.linalg.norm(x[i] - x[j]) <= R)
    return nx.is_connected(G)


@functools.cache
def paper_run(name: str):
    """(cfg, spec, SimResult) of a named paper experiment, simulated once per test process."""
    from conncbf.paper import run_experiment

    return run_experiment(name)


def disgregative4_positions(dim: int) -> np.ndarray:
    """The N = 4 circle start (radius 2.7, robot i at 2πi/5); off-plane offsets in 3-D."""
    i = np.arange(1, 5)
    x = np.zeros((4, dim))
    x[:, 0] = 2.7 * np.cos(2 * np.pi * i / 5)
    x[:, 1] = 2.7 * np.sin(2 * np.pi * i / 5)
    if dim == 3:
        x[:, 2] = [0.3, -0.2, 0.1, -0.4]
    return x


def laplacian(x: np.ndarray, R: float) -> np.ndarray:
    """Dense weighted Laplacian of eq. (weight), written out: a = exp((R² − d²)²/σ) − 1 for d ≤ R,
    σ = R⁴/ln 2 (a = 1 at d = 0)."""
    sigma = R**4 / math.log(2.0)
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
    A = np.where(d2 <= R * R, np.exp((R * R - d2) ** 2 / sigma) - 1.0, 0.0)
    np.fill_diagonal(A, 0.0)
    return np.diag(A.sum(1)) - A


def fd_coefficients(x: np.ndarray, V: np.ndarray, Rr: float, h: float = 1e-6) -> np.ndarray:
    """``Vᵀ ∂L/∂x_{i,c} V`` by central differences of :func:`laplacian`, shape (m, m, N·n)."""
    N, n = x.shape
    out = np.zeros((V.shape[1], V.shape[1], N * n))
    for i in range(N):
        for c in range(n):
            e = np.zeros_like(x)
            e[i, c] = h
            dL = (laplacian(x + e, Rr) - laplacian(x - e, Rr)) / (2 * h)
            out[:, :, i * n + c] = V.T @ dL @ V
    return out


def dense_gradient(x: np.ndarray, R: float, v: np.ndarray) -> np.ndarray:
    """eq. (der_conn) with the vector ``v``, written out: ``∂λ2/∂x_i = Σ_j ∂a_ij/∂x_i (v_i − v_j)²``
    with ``∂a_ij/∂x_i = −(4/σ)(R² − d²) exp((R² − d²)²/σ)(x_i − x_j)`` over the pairs within R
    (σ = R⁴/ln 2), shape (N, n)."""
    N, n = x.shape
    sig = R**4 / np.log(2.0)
    g = np.zeros((N, n))
    for i in range(N):
        for j in range(N):
            d2 = float(np.sum((x[i] - x[j]) ** 2))
            if j != i and d2 <= R * R:
                s = R * R - d2
                g[i] += -(4.0 / sig) * s * np.exp(s * s / sig) * (x[i] - x[j]) * (v[i] - v[j]) ** 2
    return g


def dense_fiedler(x: np.ndarray, R: float) -> tuple[float, np.ndarray, np.ndarray]:
    """λ2, a unit Fiedler vector (dense ``numpy.linalg.eigh`` of :func:`laplacian`) and
    ``∂λ2/∂x`` (N, n) by :func:`dense_gradient`."""
    vals, vecs = np.linalg.eigh(laplacian(x, R))
    v = vecs[:, 1]
    return float(vals[1]), v, dense_gradient(x, R, v)


__all__ = ["connected_layout", "dense_fiedler", "dense_gradient", "disgregative4_positions", "fd_coefficients", "laplacian", "paper_run"]

#: a short run (N = 4 disgregative, 7 steps) for CLI tests
FAST = ["task=disgregative", "robots.layout=disgregative_4", "sim.T=0.3", "sim.dt=0.05"]


def dense_block(G: np.ndarray, b: np.ndarray, kind: str = "collision"):
    """Rows ``G u >= b`` of a dense matrix as a :class:`~conncbf.core.cbf.Constraints` block."""
    from conncbf.core.cbf import Constraints

    r, c = np.nonzero(G)
    return Constraints(kind, r, c, G[r, c], b, b.copy(), G.shape[1])


def random_feasible(rng: np.random.Generator, N: int = 5, n: int = 2, m: int = 8):
    """``m`` random rows ``G u >= b`` that a random ``u0`` meets strictly, and a desired input
    (N, n): ``(G, b, u_des)``."""
    u0 = rng.normal(size=N * n)
    G = rng.normal(size=(m, N * n))
    b = G @ u0 - rng.uniform(0, 1, size=m)
    return G, b, rng.normal(scale=3.0, size=(N, n))

