"""The deadlock kind against the cone test of Zhang et al. (T-RO 2025, "Shaping CLF with matrix
CBFs"): at a stalled QP optimum the task is in deadlock when the desired input lies in the conic
hull of the active barrier rows' negated gradients. The rows here are the independent oracle's
(tests/oracles/filter_oracle.py, written from the equations), the cone test is
``scipy.optimize.nnls``; the run is the corridor study's (a packed team of 8, a 0.35 m channel
3 m long, R = 2 m), where the local filter stalls."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import nnls

from conncbf.core.sim import simulate
from conncbf.pipeline.build import build
from conncbf.pipeline.config import compose_many
from conncbf.pipeline.metrics import deadlock_steps
from tests.oracles.filter_oracle import build_problem

CORRIDOR = ["+studies=corridor", "robots.n=8", "world.depth=3", "seed=1", "sim.T=20"]
#: Zhang et al.'s activity threshold |gᵀu − b| < 1e-2 at the optimum
ACTIVE = 1e-2


def _cone_test(prob, u: np.ndarray) -> tuple[float, set[str]]:
    """Distance of ``−u_des`` to the cone of the active rows' gradients (``u − u_des = Σ λ_k g_k``,
    ``λ ≥ 0`` at a KKT point, so at ``u ≈ 0``: ``−u_des ∈ cone{g_k}``), and the kinds NNLS uses."""
    act = [(k, g) for k, g, b in prob.rows if abs(g @ u.ravel() - b) < ACTIVE]
    if not act:
        return float(np.linalg.norm(prob.u_des)), set()
    G = np.stack([g for _, g in act], axis=1)
    lam, res = nnls(G, -prob.u_des.ravel())
    return res, {k for (k, _), w in zip(act, lam) if w > 1e-9}


@pytest.fixture(scope="module")
def stalled_local_run():
    (cfg,) = compose_many([[*CORRIDOR, "controller=local"]])
    spec = build(cfg)
    return spec, simulate(spec.x0, spec.task, spec.filter(), spec.dt, spec.T)


@pytest.mark.slow
def test_every_stalled_step_is_a_cone_deadlock_held_by_the_recorded_kinds(stalled_local_run):
    spec, r = stalled_local_run
    stuck = np.flatnonzero(deadlock_steps(r.u, r.u_des))
    assert stuck.size > 50  # the local filter stalls at the channel (the study's finding)
    obstacles = [(o_a, o_b, o_r) for o_a, o_b, o_r in zip(spec.obstacles.a, spec.obstacles.b, spec.obstacles.r)]
    for k in stuck[:: max(1, stuck.size // 8)]:
        prob, _, _ = build_problem("local", spec.R, r.x[k], r.u_des[k], spec.params, initial_x=r.x[0],
                                   obstacles=obstacles, robot_radius=spec.robot_radius)
        res, kinds = _cone_test(prob, r.u[k])
        # u_des is in the cone up to the stalled input itself (‖u‖ < 1e-3 m/s)
        assert res <= 2e-3 * max(1.0, float(np.linalg.norm(r.u_des[k]))), (k, res)
        assert kinds and kinds <= set(str(r.holding[k]).split("+")), (k, kinds, r.holding[k])
        assert "local" in kinds  # without its initial edges the team would move on


@pytest.mark.slow
def test_the_cone_test_fails_where_the_team_moves(stalled_local_run):
    spec, r = stalled_local_run
    moving = np.flatnonzero(np.linalg.norm(r.u.reshape(len(r.t), -1), axis=1) > 0.1)
    assert moving.size
    obstacles = [(o_a, o_b, o_r) for o_a, o_b, o_r in zip(spec.obstacles.a, spec.obstacles.b, spec.obstacles.r)]
    k = int(moving[0])
    prob, _, _ = build_problem("local", spec.R, r.x[k], r.u_des[k], spec.params, initial_x=r.x[0],
                               obstacles=obstacles, robot_radius=spec.robot_radius)
    res, _ = _cone_test(prob, r.u[k])
    assert res > 0.05
