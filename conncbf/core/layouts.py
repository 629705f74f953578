"""Initial layouts ``x(0)`` (shape (N, n)): generators and the paper's named starts.

Every parameter of a named start is data with a one-line reason (``PAPER_LAYOUTS``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from conncbf.errors import ParameterError, check_positive

#: 9-robot consensus start (Sec. VI-A), the first hit of the seeded search
#:     python conncbf/experiments/paper/search_consensus.py --seed 0
#: (R = 7, weighted consensus u = −5 L x, collision gain 10; see that script for why): λ2(0) = 0.1583,
#: "h(x) disabled" disconnects at t = 0.22 s, "h(x) enabled" keeps λ2 ≥ 0.1467 with min d = d_min.
#: tests/test_search_scripts.py reruns the command and compares bit for bit.
CONSENSUS_9 = np.array(
    [
        [5.543, 6.098],
        [12.036, 4.116],
        [7.276, 13.512],
        [0.137, 13.119],
        [8.013, 7.387],
        [3.91, 9.709],
        [11.237, 5.894],
        [10.451, 7.927],
        [9.017, 9.831],
    ]
)


def circle(n: int, radius: float, dim: int = 2) -> np.ndarray:
    """Robot i (1-based) at angle 2πi/(N+1): the direction eq. (disgregative) pushes it."""
    check_positive("robots.radius", radius)
    ang = 2.0 * np.pi * np.arange(1, n + 1) / (n + 1)
    x = np.zeros((n, dim))
    x[:, 0], x[:, 1] = radius * np.cos(ang), radius * np.sin(ang)
    return x


def grid(n: int, spacing: float, dim: int = 2, jitter: float = 0.0, seed: int = 0) -> np.ndarray:
    """``n`` robots on a near-square grid (row-major), centred, optional uniform jitter."""
    check_positive("robots.spacing", spacing)
    cols = int(np.ceil(np.sqrt(n)))
    idx = np.arange(n)
    x = np.zeros((n, dim))
    x[:, 0], x[:, 1] = (idx % cols) * spacing, (idx // cols) * spacing
    x -= x.mean(axis=0)
    if jitter > 0:
        x += np.random.default_rng(seed).uniform(-jitter, jitter, size=x.shape)
    return x


#: draws of :func:`random_connected` before it gives up, and the draws per automatic box size
DRAWS, SHRINK_EVERY = 10_000, 200


def random_connected(
    n: int,
    R: float,
    dim: int = 2,
    box: float | None = None,
    d_min: float = 0.0,
    seed: int = 0,
    min_lambda2: float = 1e-6,
) -> np.ndarray:
    """Random layout in a box, redrawn (seeded) until λ2(x) > ``min_lambda2`` (connected for the
    default 1e-6; ``min_lambda2 = ε`` draws starts inside C, Eq. 7) with all distances > d_min.

    ``box=None``: a side of ``R·max(1, 0.6·N^(1/dim))``, shrunk by 10 % after every
    ``SHRINK_EVERY`` draws without a layout (a denser team has a larger λ2), but not below the side
    where a draw expects 10 pairs within d_min; a given box is kept.
    """
    from conncbf.core.graph import fiedler, min_pairwise_distance

    if not min_lambda2 > 0:
        raise ParameterError("robots.min_lambda2", min_lambda2, "must be > 0 (λ2 > 0 iff the graph is connected)")
    if box is not None:
        check_positive("robots.box", box)
    rng = np.random.default_rng(seed)
    side = box if box is not None else R * max(1.0, (n ** (1.0 / dim)) * 0.6)
    # below this side a uniform draw expects 10 of its N(N-1)/2 pairs within d_min (a d_min-ball's
    # volume over the box's; no close pair: probability ~e^-10): a smaller box finds no layout
    floor = d_min * (n * (n - 1) / 20 * (np.pi if dim == 2 else 4 * np.pi / 3)) ** (1.0 / dim)
    spaced = 0  # draws with every distance > d_min
    for k in range(1, DRAWS + 1):
        x = rng.uniform(0.0, side, size=(n, dim))
        if min_pairwise_distance(x) > d_min:
            spaced += 1
            if fiedler(x, R).lambda2 > min_lambda2:
                return x
        if box is None and k % SHRINK_EVERY == 0:
            side = max(0.9 * side, min(side, floor))
    if not spaced:
        # a large team: uniform draws of all N at once almost never keep every pair apart (the
        # expected number of close pairs grows as N²); place the robots one at a time instead
        placed = _sequential(n, R, dim, side, d_min, seed, min_lambda2, resize=box is None)
        if placed is not None:
            return placed
        raise ParameterError("filter.d_min", d_min, f"no random layout of {n} robots with every distance above it "
                             f"in a box of {side:g} ({DRAWS} draws): a larger robots.box or a smaller filter.d_min")
    raise ParameterError("robots.min_lambda2", min_lambda2, f"no random layout with λ2 above it found ({DRAWS} "
                         f"draws, last box {side:g}): a smaller robots.min_lambda2, or robots.box")


#: layouts :func:`_sequential` tries, and the candidate points per robot
SEQUENTIAL_LAYOUTS, SEQUENTIAL_TRIES = 50, 1000


def _sequential(n: int, R: float, dim: int, side: float, d_min: float, seed: int,
                min_lambda2: float, resize: bool = True) -> np.ndarray | None:
    """Random sequential placement in a box: each robot uniform among the points farther than
    d_min from those placed before it (rejection, :data:`SEQUENTIAL_TRIES` candidates), the layout
    kept when λ2 > ``min_lambda2``; with ``resize`` (no ``robots.box`` given) the box shrinks by
    5 % after a layout with too small a λ2 (a denser team has a larger λ2) and grows by 10 % after
    one that could not place every robot.
    Its own seeded stream (``seed`` spawns it), so the uniform draws of :func:`random_connected`
    keep their seeds. None when no layout is found."""
    from conncbf.core.graph import fiedler

    rng = np.random.default_rng([seed, 1])
    for _ in range(SEQUENTIAL_LAYOUTS):
        x = np.empty((n, dim))
        k = 0
        for _ in range(n * SEQUENTIAL_TRIES):
            p = rng.uniform(0.0, side, size=dim)
            if k == 0 or ((x[:k] - p) ** 2).sum(axis=1).min() > d_min * d_min:
                x[k] = p
                k += 1
                if k == n:
                    break
        if k == n and fiedler(x, R).lambda2 > min_lambda2:
            return x
        if resize:
            side *= 1.1 if k < n else 0.95
    return None


@dataclass(frozen=True)
class NamedLayout:
    make: Callable[[], np.ndarray]
    reason: str


PAPER_LAYOUTS: dict[str, NamedLayout] = {
    "consensus_9": NamedLayout(
        lambda: CONSENSUS_9.copy(),
        "search_consensus.py --seed 0 (R=7, d_min=1.5): consensus disconnects without h(x) by 0.5 s",
    ),
    "disgregative_4": NamedLayout(
        lambda: circle(4, 2.7),
        "radius 2.7 with R=4 gives λ2(0)=0.058 in (0, ε): the paper's x(0) ∈ D \\ C",
    ),
    "disgregative_40": NamedLayout(
        lambda: grid(40, 1.0),
        "7-column grid, spacing 1 with R=4.5 gives λ2(0)=2.934 > ε: x(0) ∈ C, on the paper's axis (to 4.5)",
    ),
    "coverage_4": NamedLayout(
        lambda: np.array([[3.5, 2.0], [4.5, 2.0], [3.5, 3.0], [4.5, 3.0]]),
        "unit square left of the centre of the 10x5 domain: complete initial graph (R=3), λ2(0)=2.5, H(0)=8.1",
    ),
}


def named(name: str) -> np.ndarray:
    try:
        return PAPER_LAYOUTS[name].make()
    except KeyError:
        raise ParameterError("robots.layout", name, "must be one of " + "|".join(PAPER_LAYOUTS)) from None
