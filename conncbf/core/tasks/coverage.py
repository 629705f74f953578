"""Lloyd / Voronoi coverage (Sec. VI-C).

Desired input ``u_des^i = −k (x_i − c_i)`` with ``c_i`` the centre of mass of the Voronoi cell
``V_i = {q ∈ Υ : ‖q − x_i‖ ≤ ‖q − x_j‖ ∀j}`` under the density φ, and the locational cost of
eq. (locational_cost) ``H(x) = Σ_i ∫_{V_i} ‖q − x_i‖² φ(q) dq``.

Υ is a rectangle. The integrals use a midpoint raster of ``resolution`` cells along the longer
side (cells assigned to their nearest robot with scipy's kd-tree, i.e. the Voronoi partition
bounded by the domain). The midpoint rule's error is O(h²) in the cell size h inside a cell; raster
cells cut by a Voronoi edge are given whole to one robot, an O(h) error on centroids (measured:
≈ 0.13 h at resolution 50 and 0.05 h at 400 on a Gaussian density, H within 2e-4 relative at 50).
Both are tested against closed forms and finer rasters.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from conncbf.errors import ParameterError, check_positive


@dataclass(frozen=True)
class GaussianBump:
    """``weight · exp(−‖q − mean‖² / (2 std²))``."""

    mean: tuple[float, float]
    std: float
    weight: float = 1.0


@dataclass
class Density:
    """``φ(q) = base + Σ_k bump_k(q)``; ``base`` alone is the uniform density."""

    base: float = 1.0
    bumps: list[GaussianBump] = field(default_factory=list)

    def __post_init__(self) -> None:
        check_positive("task.density.base", self.base, strict=False)
        for b in self.bumps:
            check_positive("task.density.bumps.std", b.std)
            check_positive("task.density.bumps.weight", b.weight, strict=False)
        if self.base == 0 and not self.bumps:
            raise ParameterError("task.density", "zero", "density must be positive somewhere")

    def __call__(self, q: np.ndarray) -> np.ndarray:
        phi = np.full(q.shape[0], float(self.base))
        for b in self.bumps:
            d = q - np.asarray(b.mean, dtype=float)
            phi += b.weight * np.exp(-np.einsum("pk,pk->p", d, d) / (2.0 * b.std**2))
        return phi


@dataclass
class Raster:
    """Midpoint sample points of the domain with their weights ``φ(q) dA``.

    ``axes = (gx, gy)`` (set by :func:`make_raster`) says the points are the grid
    ``meshgrid(gx, gy, indexing="xy")`` in row-major order; :func:`voronoi_integrals` then uses the
    fused grid path."""

    points: np.ndarray
    weights: np.ndarray
    cell_area: float
    axes: tuple[np.ndarray, np.ndarray] | None = None
    moments: np.ndarray = field(init=False, repr=False)  # (3, M): w, w·q_x, w·q_y
    #: (M, 4) point-major: the moments, and a column for w·d² written per call
    #: (:func:`grid_voronoi_integrals`)
    point_major: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        w = self.weights
        self.moments = np.stack([w, w * self.points[:, 0], w * self.points[:, 1]]) if self.points.shape[1] == 2 else w[None]
        self.point_major = np.zeros((w.shape[0], 4))
        if self.moments.shape[0] == 3:
            self.point_major[:, :3] = self.moments.T


def make_raster(domain: tuple[float, float, float, float], density: Density, resolution: int) -> Raster:
    x0, x1, y0, y1 = domain
    if not (x1 > x0 and y1 > y0):
        raise ParameterError("task.domain", domain, "must be [xmin, xmax, ymin, ymax] with xmax > xmin, ymax > ymin")
    if int(resolution) < 2:
        raise ParameterError("task.resolution", resolution, "must be an integer >= 2")
    w, h = x1 - x0, y1 - y0
    cell = max(w, h) / int(resolution)
    nx, ny = max(1, round(w / cell)), max(1, round(h / cell))
    dx, dy = w / nx, h / ny
    gx = x0 + dx * (np.arange(nx) + 0.5)
    gy = y0 + dy * (np.arange(ny) + 0.5)
    X, Y = np.meshgrid(gx, gy, indexing="xy")
    pts = np.stack([X.ravel(), Y.ravel()], axis=1)
    return Raster(pts, density(pts) * dx * dy, dx * dy, axes=(gx, gy))


@dataclass
class CellIntegrals:
    mass: np.ndarray  # ∫_{V_i} φ
    centroid: np.ndarray  # c_i (x_i where the cell has no mass)
    cost: np.ndarray  # ∫_{V_i} ‖q − x_i‖² φ


#: Up to this many robots the cells are found by a dense nearest-robot search (above: kd-tree).
DENSE_MAX_N = 32


def voronoi_integrals(x: np.ndarray, raster: Raster) -> CellIntegrals:
    """Mass, centre of mass and locational cost of every robot's domain-bounded Voronoi cell.

    On a grid raster with at most :data:`DENSE_MAX_N` robots, :func:`grid_voronoi_integrals`
    (bit-identical to :func:`voronoi_integrals_reference`, tested); else the reference."""
    if raster.axes is not None and x.shape[0] <= DENSE_MAX_N and raster.moments.shape[0] == 3:
        return grid_voronoi_integrals(x, raster)
    return voronoi_integrals_reference(x, raster)


def grid_voronoi_integrals(x: np.ndarray, raster: Raster) -> CellIntegrals:
    """:func:`voronoi_integrals_reference` on a grid raster, fused.

    The squared distance from grid point (a, b) to robot i is ``(g_x,a − x_i)² + (g_y,b − y_i)²``,
    the same two rounded squares and one addition as the reference; a running minimum with strict
    ``<`` keeps the first robot of a tie (``argmin``'s rule). The moments ``w, w·q`` are
    precomputed and every cell sum is one ``bincount`` over disjoint bin blocks, summing each
    cell's points in point order as the reference does: the result is the same bit for bit. The
    four sums (mass, two first moments, H) are interleaved point by point, so consecutive
    additions go to different bins (cells are contiguous: in raster order one bin's additions
    would form one long dependency chain).
    """
    assert raster.axes is not None
    gx, gy = raster.axes
    N = x.shape[0]
    best = (np.square(gx - x[0, 0])[None, :] + np.square(gy - x[0, 1])[:, None]).reshape(-1)
    M = best.shape[0]
    owner = np.zeros(M, dtype=np.intp)
    for i in range(1, N):
        d2 = (np.square(gx - x[i, 0])[None, :] + np.square(gy - x[i, 1])[:, None]).reshape(-1)
        closer = d2 < best
        np.copyto(owner, i, where=closer)
        np.minimum(best, d2, out=best)
    d = np.sqrt(best)
    W = raster.point_major
    np.multiply(raster.weights * d, d, out=W[:, 3])  # w·d·d, as the reference's weights
    idx = np.empty((M, 4), dtype=np.intp)
    idx[:, 0] = owner
    for k in range(1, 4):
        np.add(owner, k * N, out=idx[:, k])
    mom = np.bincount(idx.reshape(4 * M), weights=W.reshape(4 * M), minlength=4 * N).reshape(4, N)
    mass = mom[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        c = mom[1:3].T / mass[:, None]
    c = np.where(mass[:, None] > 0, c, x)
    return CellIntegrals(mass, c, mom[3].copy())


def voronoi_integrals_reference(x: np.ndarray, raster: Raster) -> CellIntegrals:
    """Mass, centre of mass and locational cost of every robot's domain-bounded Voronoi cell
    (the reference implementation: any raster, dense argmin or kd-tree)."""
    N = x.shape[0]
    if N <= DENSE_MAX_N:  # a few robots: a dense (M, N) argmin beats building and querying a kd-tree
        q = raster.points
        d2 = (q[:, None, 0] - x[None, :, 0]) ** 2 + (q[:, None, 1] - x[None, :, 1]) ** 2
        owner = np.argmin(d2, axis=1)
        d = np.sqrt(d2[np.arange(len(q)), owner])
    else:
        d, owner = cKDTree(x).query(raster.points, k=1)
    w = raster.weights
    mass = np.bincount(owner, weights=w, minlength=N)
    first = np.stack(
        [np.bincount(owner, weights=w * raster.points[:, k], minlength=N) for k in range(2)], axis=1
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        c = first / mass[:, None]
    c = np.where(mass[:, None] > 0, c, x)
    cost = np.bincount(owner, weights=w * d * d, minlength=N)
    return CellIntegrals(mass, c, cost)


@dataclass
class Coverage:
    """Lloyd coverage over ``domain = (xmin, xmax, ymin, ymax)`` with density φ.

    ``obstacles`` (:class:`~conncbf.core.obstacles.Obstacles`, optional): the raster keeps only
    the points of the free space (the domain minus the obstacles), so masses, centroids and H are
    integrals over the free part of each cell. A centroid of a cell that the obstacles make
    non-convex may lie inside an obstacle; the filter's obstacle rows keep the robot out of it."""

    domain: tuple[float, float, float, float] = (0.0, 10.0, 0.0, 10.0)
    gain: float = 1.0
    density: Density = field(default_factory=Density)
    resolution: int = 100
    name: str = "coverage"
    obstacles: Any = None

    def __post_init__(self) -> None:
        check_positive("task.gain", self.gain)
        self.domain = tuple(float(v) for v in self.domain)  # type: ignore[assignment]
        if len(self.domain) != 4:
            raise ParameterError("task.domain", self.domain, "must be [xmin, xmax, ymin, ymax]")
        self.raster = make_raster(self.domain, self.density, self.resolution)
        if self.obstacles is not None and self.obstacles.m:
            r = self.raster
            free = self.obstacles.clearance(r.points, 0.0).min(axis=1) > 0.0
            self.raster = Raster(r.points, np.where(free, r.weights, 0.0), r.cell_area, r.axes)
        self._cache: tuple[bytes, CellIntegrals] | None = None

    def cells(self, x: np.ndarray) -> CellIntegrals:
        """Voronoi integrals at ``x`` (cached: u_des and H of one step share them)."""
        self._check(x)
        key = x.tobytes()
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, voronoi_integrals(x, self.raster))
        return self._cache[1]

    def _check(self, x: np.ndarray) -> None:
        if x.shape[1] != 2:
            raise ParameterError("robots.dim", x.shape[1], "coverage needs dim = 2")

    def desired(self, x: np.ndarray, t: float) -> np.ndarray:
        return -self.gain * (x - self.cells(x).centroid)

    def locational_cost(self, x: np.ndarray) -> float:
        return float(self.cells(x).cost.sum())
