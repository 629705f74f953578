"""The world group: obstacles built from the config (the passage's wall placed from the start), the
passage task's targets, and one-line refusals of bad worlds."""

from __future__ import annotations

import numpy as np
import pytest

from conncbf.errors import ConnCBFError
from conncbf.pipeline.build import GOAL_BEYOND, PASSAGE_STANDOFF, VIA_BEYOND, build
from conncbf.pipeline.config import compose_many

PASSAGE = ["world=passage", "task=passage", "robots.n=5", "filter.d_min=0.3", "seed=2"]


def _spec(overrides):
    (cfg,) = compose_many([overrides])
    return build(cfg)


def test_the_passage_wall_is_placed_from_the_start_and_leaves_the_gap_free():
    spec = _spec([*PASSAGE, "world.gap=0.8", "world.thickness=0.2"])
    obs = spec.obstacles
    assert obs is not None and obs.m == 2
    wx = spec.x0[:, 0].max() + PASSAGE_STANDOFF
    gy = spec.x0[:, 1].mean()
    assert np.allclose(obs.a[:, 0], wx) and np.allclose(obs.b[:, 0], wx)
    # the free width between the two capsules' surfaces is the gap
    inner = sorted(obs.a[:, 1])
    assert inner[1] - inner[0] - 2 * 0.1 == pytest.approx(0.8)
    assert np.mean(inner) == pytest.approx(gy)
    assert spec.robot_radius == pytest.approx(0.15)  # d_min / 2: bodies that keep d_min apart
    # the task aims through the gap, then goes to a grid beyond the wall
    assert spec.task.via == pytest.approx([wx + VIA_BEYOND, gy])
    assert spec.task.goal == pytest.approx([wx + GOAL_BEYOND, gy])
    u = spec.task.desired(spec.x0, 0.0)
    to_mouth = np.array([wx + VIA_BEYOND, gy]) - spec.x0
    cos = np.einsum("ik,ik->i", u, to_mouth) / np.linalg.norm(u, axis=1) / np.linalg.norm(to_mouth, axis=1)
    assert np.allclose(cos, 1.0)  # every robot starts on the near side: aims through the gap
    assert np.linalg.norm(u, axis=1).max() <= spec.task.v_max + 1e-12


def test_a_deep_passage_is_a_channel_of_the_gap_width_and_the_targets_are_beyond_its_exit():
    depth = 2.5
    spec = _spec([*PASSAGE, "world.gap=0.5", "world.thickness=0.1", f"world.depth={depth}"])
    obs = spec.obstacles
    assert obs is not None and obs.m == 4
    wx = spec.x0[:, 0].max() + PASSAGE_STANDOFF
    gy = spec.x0[:, 1].mean()
    # inside the channel the free width is the gap all along: a body of radius r centred on the
    # axis has clearance gap/2 - r to the nearest wall surface, at every depth (sampled densely)
    r = 0.05
    for s in np.linspace(0.0, depth, 11):
        c = obs.clearance(np.array([[wx + s, gy]]), r)
        assert c.min() == pytest.approx(0.25 - r, abs=1e-12)
        # and a body a little off the axis, towards a wall, has less
        assert obs.clearance(np.array([[wx + s, gy + 0.1]]), r).min() == pytest.approx(0.15 - r, abs=1e-12)
    assert spec.task.via == pytest.approx([wx + depth + VIA_BEYOND, gy])
    assert spec.task.goal == pytest.approx([wx + depth + GOAL_BEYOND, gy])
    assert spec.crossing == pytest.approx(wx + depth + 0.05 + spec.robot_radius)


def test_the_filter_of_the_spec_holds_the_obstacles():
    spec = _spec(PASSAGE)
    flt = spec.filter()
    assert flt.obstacles is spec.obstacles and flt.robot_radius == spec.robot_radius


def test_open_world_has_no_obstacles_and_explicit_discs_are_kept():
    assert _spec(["robots.n=4"]).obstacles is None
    spec = _spec(["robots.n=4", "world.discs=[[50.0, 50.0, 1.0]]", "world.robot_radius=0.2"])
    assert spec.obstacles is not None and spec.obstacles.m == 1 and spec.robot_radius == 0.2


@pytest.mark.parametrize("overrides,says", [
    (["task=passage"], "task=passage needs world=passage"),
    (["world=passage", "robots.dim=3"], "world='passage' is invalid: needs robots.dim = 2"),
    (["world=passage", "world.gap=0"], "world.gap"),
    (["world=passage", "world.depth=-1"], "world.depth"),
    (["world=passage", "world.gap=0.3"], "world.gap=0.3 is invalid: must be wider than one body"),  # bodies 0.3 m across
    ([*PASSAGE, "task.goal=[10,0]", "task.via=[5,0]", "world.discs=[[10.0,0.0,1.0]]"], "puts a body"),
    ([*PASSAGE, "task.goal=[10,0]", "task.via=[5,0]", "world.discs=[[5.0,0.2,0.3]]"], "task.via"),
    (["world.robot_radius=-1"], "world.robot_radius"),
    (["world.discs=[[1.0, 2.0]]"], "world.discs[0]"),
    (["robots.layout=explicit", "robots.n=2", "robots.positions=[[0,0],[1,0]]", "world.discs=[[0.0, 0.1, 0.5]]"],
     "a body starts inside an obstacle"),
])
def test_bad_worlds_are_one_line(overrides, says):
    with pytest.raises(ConnCBFError) as e:
        _spec(overrides)
    assert says in str(e.value) and "\n" not in str(e.value)
