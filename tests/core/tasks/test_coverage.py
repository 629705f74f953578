"""Coverage geometry against closed forms and finer rasters."""

from __future__ import annotations

import numpy as np
import pytest

from conncbf.core.tasks import Coverage, Density, GaussianBump, make_task
from conncbf.core.tasks.coverage import make_raster, voronoi_integrals
from conncbf.errors import ParameterError


@pytest.mark.parametrize("res", [50, 200])
def test_one_robot_uniform_rectangle(res):
    w, h = 4.0, 2.0
    cov = Coverage(domain=(1.0, 1.0 + w, -1.0, -1.0 + h), resolution=res)
    x = np.array([[0.3, 0.2], [50.0, 50.0]])  # second robot far away: owns nothing
    cells = cov.cells(x)
    assert np.allclose(cells.centroid[0], [3.0, 0.0], atol=1e-12)
    assert cells.mass[0] == pytest.approx(w * h)
    assert cells.mass[1] == 0 and np.allclose(cells.centroid[1], x[1])  # empty cell: c_i = x_i
    # H about the centroid = area (w² + h²)/12; about x: + area ‖x − c‖² (parallel axes)
    exact = w * h * (w**2 + h**2) / 12 + w * h * np.sum((x[0] - [3.0, 0.0]) ** 2)
    cell = max(w, h) / res
    assert cells.cost[0] == pytest.approx(exact, rel=0.5 * cell**2)  # midpoint error O(h²)


def test_two_robots_split_the_square():
    # robots at (1,1) and (3,1) in [0,4]x[0,2]: the cells are the two unit-width halves
    cov = Coverage(domain=(0, 4, 0, 2), resolution=400)
    x = np.array([[1.0, 1.0], [3.0, 1.0]])
    c = cov.cells(x)
    assert np.allclose(c.centroid, x, atol=1e-9)
    exact = 2 * (2.0 * 2.0) * (2.0**2 + 2.0**2) / 12
    assert cov.locational_cost(x) == pytest.approx(exact, rel=1e-4)
    assert np.allclose(cov.desired(x, 0.0), 0.0, atol=1e-9)  # at the centroids: Lloyd is at rest


def test_gaussian_density_converges_with_resolution():
    dens = Density(base=0.1, bumps=[GaussianBump((7.0, 3.0), 1.5, 2.0)])
    x = np.array([[2.0, 2.0], [6.0, 8.0], [8.0, 2.0], [4.5, 5.0]])
    ref = voronoi_integrals(x, make_raster((0, 10, 0, 10), dens, 1600))
    errs = []
    for res in (50, 100, 200):
        c = voronoi_integrals(x, make_raster((0, 10, 0, 10), dens, res))
        errs.append(abs(c.cost.sum() - ref.cost.sum()) / ref.cost.sum())
        assert np.allclose(c.centroid, ref.centroid, atol=0.2 * 10 / res)  # boundary cells: O(h)
    assert errs[-1] < 1e-3
    assert errs[0] > errs[2]  # refines


def test_lloyd_input_points_to_centroid():
    cov = make_task("coverage", R=4.0, gain=2.0, domain=(0, 10, 0, 10))
    x = np.array([[1.0, 1.0], [2.0, 1.0], [1.0, 2.0]])
    u = cov.desired(x, 0.0)
    assert np.allclose(u, -2.0 * (x - cov.cells(x).centroid))


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"domain": (0, -1, 0, 1)}, "task.domain"),
        ({"resolution": 1}, "task.resolution"),
        ({"gain": -1.0}, "task.gain"),
    ],
)
def test_bad_coverage_parameters(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        Coverage(**kwargs)


def test_coverage_needs_2d():
    with pytest.raises(ParameterError, match=r"robots\.dim"):
        Coverage().desired(np.zeros((3, 3)), 0.0)


def test_coverage_with_obstacles_integrates_over_the_free_space():
    """Uniform density on [0, 10]² minus a disc of radius 2 at (7, 5): one robot's cell is the
    whole free space; its mass is 100 − 4π and its centroid (100·c_sq − 4π·c_disc)/(100 − 4π)."""
    from conncbf.core.obstacles import Obstacles

    obs = Obstacles.of(discs=[[7.0, 5.0, 2.0]])
    cov = Coverage(domain=(0.0, 10.0, 0.0, 10.0), resolution=400, obstacles=obs)
    cells = voronoi_integrals(np.array([[1.0, 1.0]]), cov.raster)
    free = 100.0 - 4.0 * np.pi
    assert cells.mass[0] == pytest.approx(free, rel=2e-3)
    want = (100.0 * np.array([5.0, 5.0]) - 4.0 * np.pi * np.array([7.0, 5.0])) / free
    assert np.allclose(cells.centroid[0], want, atol=5e-3)
    assert np.isclose(Coverage(domain=(0.0, 10.0, 0.0, 10.0), resolution=400).cells(np.array([[1.0, 1.0]])).mass[0], 100.0)


def test_coverage_run_with_an_obstacle_keeps_every_body_clear():
    from conncbf.pipeline.build import build
    from conncbf.pipeline.config import compose_many

    (cfg,) = compose_many([["task=coverage", "robots.n=6", "seed=2", "sim.T=3.0", "sim.dt=0.05", "filter.d_min=0.4",
                            "world.discs=[[6.0, 6.0, 1.5]]", "task.resolution=60"]])
    spec = build(cfg)
    assert spec.task.obstacles is spec.obstacles
    from conncbf.core.sim import simulate

    r = simulate(spec.x0, spec.task, spec.filter(), spec.dt, spec.T)
    assert np.nanmin(r.min_clearance) >= -1e-9
