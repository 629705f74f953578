"""conncbf.pipeline.metrics: each metric of the one entry point against a short independent
computation (or a value worked out by hand) on a hand-made series."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import polars as pl
import pytest

from conncbf.pipeline.metrics import (
    IN_C_TOL,
    ZERO_TOL,
    c_violations,
    deadlock_time,
    fallback_counts,
    frame_columns,
    metrics,
)

EPS = 0.1


def cols(lam, dist=None, **kw):
    """A hand-made run: lambda2 series ``lam`` at dt = 0.1, every other column neutral unless given."""
    n = len(lam)
    base = dict(t=np.arange(n) * 0.1, lambda2=np.array(lam, float), min_distance=np.full(n, 2.0) if dist is None
                else np.array(dist, float), locational_cost=np.full(n, np.nan), qp_status=np.array(["solved"] * n),
                slack=np.zeros(n), qp_solve_s=np.full(n, 1e-4), degenerate=np.zeros(n, bool), edges_kept=None,
                n_collision_rows=None, collision_binding=None, discrete_retries=None, discrete_margin=None,
                u=None, u_des=None)
    base.update(kw)
    return SimpleNamespace(**base)


def m(lam, dist=None, d_min=1.0, **kw):
    return metrics(cols(lam, dist, **kw), EPS, d_min)


def test_lambda2_figures_by_hand():
    r = m([0.03, 0.07, 0.0995, 0.12, 0.2, 0.15])
    assert (r.steps, r.lambda2_initial, r.min_lambda2, r.final_lambda2) == (6, 0.03, 0.03, 0.15)
    assert r.max_h == pytest.approx(0.2 - EPS)
    assert r.time_to_enter_C == pytest.approx(0.3) and r.stays_in_C_after_entry  # 0.0995 < eps - 1e-9
    assert not r.starts_in_C and r.disconnect_time is None
    assert r.steps_below_eps == 3 and r.time_below_eps == pytest.approx(0.3)
    # eps - 0.1*eps = 0.09: first reached at 0.0995 (t = 0.2)
    assert r.time_to_eps_minus_delta == pytest.approx(0.2)


def test_leaving_C_again_and_disconnection():
    lam = [0.2, 0.15, 0.05, ZERO_TOL / 2, 0.0, 0.3]
    r = m(lam, locational_cost=np.array([9.0, 8.0, 7.0, 6.0, 5.0, 4.5]))
    assert r.time_to_enter_C == 0.0 and not r.stays_in_C_after_entry and r.starts_in_C
    assert r.disconnect_time == pytest.approx(0.3)  # first lambda2 <= 1e-9
    assert r.final_H == 4.5 and m(lam).final_H is None
    assert r.verdict()["h_held"] is False


def test_tolerance_boundary_is_inclusive():
    r = m([EPS - IN_C_TOL, EPS - IN_C_TOL - 1e-6])
    assert r.time_to_enter_C == 0.0 and not r.stays_in_C_after_entry and r.starts_in_C
    assert m([0.01, 0.02, 0.05]).time_to_enter_C is None


def test_distance_figures_against_numpy():
    dist = [2.0, 1.5, 1.0, 1.0 - 2e-9, 1.0 - 1e-9, 3.0]
    r = m([0.2] * 6, dist)
    assert r.min_distance == min(dist) and r.min_distance_margin == pytest.approx(min(dist) - 1.0)
    assert r.collision_steps == sum(d < 1.0 - 1e-9 for d in dist) == 1
    assert m([0.2] * 6, dist, d_min=0.0).collision_steps == 0


def test_edges_kept():
    r = m([0.2] * 5, edges_kept=np.array([6, 6, 5, 6, 4]))
    assert (r.edges_kept_initial, r.edges_kept_min, r.edges_lost, r.edges_kept_changes) == (6, 4, 2, 2)
    r0 = m([0.2] * 5)
    assert (r0.edges_kept_initial, r0.edges_kept_min, r0.edges_lost, r0.edges_kept_changes) == (None,) * 4


def test_qp_figures_by_hand():
    status = np.array(["solved", "relaxed", "scaled", "held", "infeasible", "failed", "scaled"])
    r = m([0.2] * 7, qp_status=status, slack=np.array([0, 0.3, 0, 0, 0, 0, 0.1]),
          qp_solve_s=np.array([1, 2, 3, 4, 5, 6, 7]) * 1e-4, degenerate=np.array([0, 1, 1, 0, 0, 0, 0], bool))
    assert (r.n_relaxed, r.n_infeasible, r.n_degenerate, r.max_slack) == (1, 2, 2, 0.3)
    assert r.fallback == {"held": 1, "scaled": 2}
    assert r.qp_solve_s_median == pytest.approx(4e-4)
    d = r.as_dict()
    assert (d["n_scaled"], d["n_held"], d["ms_per_step"]) == (2, 1, pytest.approx(0.4))
    assert m([0.2] * 3, qp_status=None).fallback is None and m([0.2] * 3).fallback == {}


def test_filter_figures_count_steps():
    r = m([0.2] * 4, n_collision_rows=np.array([0, 2, 3, 0]), collision_binding=np.array([0, 0, 1, 0]),
          discrete_retries=np.array([0, 1, 2, 0]), discrete_margin=np.array([np.nan, 1e-3, -2e-13, 5.0]))
    assert (r.collision_rows_steps, r.collision_binding_steps, r.discrete_retries) == (2, 1, 3)
    assert r.discrete_margin_min == -2e-13
    assert m([0.2] * 4).collision_binding_steps is None
    assert m([0.2] * 2, discrete_margin=np.array([np.nan, np.nan])).discrete_margin_min is None


def test_per_robot_figures_by_hand():
    r = m([0.2] * 4, per_robot_infeasible=np.array([0, 2, 0, 1]), robot_solve_max_s=np.array([1e-4, 3e-4, 2e-4, 5e-4]))
    assert (r.per_robot_infeasible, r.per_robot_infeasible_steps) == (3, 2)
    assert r.robot_solve_max_s_median == pytest.approx(2.5e-4)  # median of 1, 2, 3, 5 (×1e-4)
    central = m([0.2] * 3, per_robot_infeasible=np.zeros(3), robot_solve_max_s=np.full(3, np.nan))
    assert central.per_robot_infeasible is None and central.robot_solve_max_s_median is None
    assert m([0.2] * 3).per_robot_infeasible_steps is None  # a run stored without the columns


def test_approach_to_eps_of_an_exponential():
    """h = h0·e^(−t) with h0 = −0.04, dt = 0.01: λ2 ≥ ε − δ from t = ln(0.04/δ) on (3.69 s for
    1e-3, 10.60 s for 1e-6, rounded up to the grid); ε itself never."""
    t = np.arange(0, 2001) * 0.01
    lam = EPS - 0.04 * np.exp(-t)
    r = metrics(cols(lam, t=t), EPS, 1.0)
    d = r.as_dict()
    assert d["time_to_eps_1e-3"] == pytest.approx(np.ceil(100 * np.log(40.0)) / 100)
    assert d["time_to_eps_1e-6"] == pytest.approx(np.ceil(100 * np.log(4e4)) / 100)
    assert r.approaches_eps and r.max_h < 0
    lam[-5] = EPS - 0.5  # leaves the band again
    assert not metrics(cols(lam, t=t), EPS, 1.0).approaches_eps
    assert not m([0.2] * 5).approaches_eps  # starts in C


def test_deadlock_counts_stuck_steps_team_wide():
    u = np.zeros((6, 2, 2))
    u[3:, 0, 0] = 0.5  # moving from step 3
    ud = np.full((6, 2, 2), 0.2)
    ud[1] = 0.0  # step 1: nothing asked
    # stuck: steps 0, 2 (u = 0, ||u_des|| = 0.4 > 0.1); step 5 is the last sample (never applied)
    assert m([0.2] * 6, u=u, u_des=ud).deadlock_time == pytest.approx(0.2) == deadlock_time(np.arange(6) * 0.1, u, ud)
    assert m([0.2] * 6).deadlock_time is None  # no inputs (a steps table)


@pytest.mark.parametrize(
    ("lam", "expected"),
    [
        ([0.2, 0.15, 0.1, 0.1 - IN_C_TOL, 0.3], 0),  # inside C down to eps - 1e-9 (inclusive): none
        ([0.2, 0.1 - 2e-9, 0.2], 1),  # one step below eps - 1e-9
        ([0.03, 0.05, 0.07, 0.0999], 0),  # from D \ C rising towards eps, never reaching it: none
        ([0.03, 0.05, 0.049, 0.06], 1),  # falls back by 1e-3 while below eps
        ([0.03, 0.05, 0.05 - IN_C_TOL / 2, 0.06], 0),  # within the tolerance
        ([0.05, 0.12, 0.099, 0.2], 1),  # enters C, then leaves it: 0.099 < min(0.12, eps) - 1e-9
    ],
)
def test_c_violations_by_hand(lam, expected):
    assert c_violations(np.array(lam), EPS) == expected
    r = m(lam)
    assert r.c_violations == expected and r.starts_in_C == (lam[0] >= EPS - IN_C_TOL)


def test_approach_from_below_is_not_a_violation():
    # linear alpha with the lambda2 row active: h = h0 e^(-t) never reaches 0, yet the guarantee
    # held at every step; the verdict must say so
    t = np.arange(601) * 0.01
    r = metrics(cols(EPS - 0.09 * np.exp(-t), t=t), EPS, 1.0)
    v = r.verdict()
    assert r.time_to_enter_C is None and r.c_violations == 0
    assert v["h_held"] and not v["starts_in_C"] and v["ok"]


def test_verdict_on_a_fabricated_run():
    r = m([0.05, 0.12, 0.2, 0.15, 0.11], [2.0, 1.5, 1.2, 1.1, 1.3],
          qp_status=np.array(["solved", "relaxed", "solved", "solved", "infeasible"]))
    assert r.verdict() == {"h_held": True, "starts_in_C": False, "d_min_held": True, "clearance_held": True,
                           "limits_held": True, "relaxed_steps": 1, "solver_failures": 1, "ok": False}
    v2 = m([0.2, 0.15, 0.05, 0.0, 0.0], [0.9] * 5).verdict()  # leaves C, disconnects, inside d_min
    assert not v2["h_held"] and not v2["d_min_held"] and not v2["ok"]


# ---------------------------------------------------------------- the guarantee of a run's controller
def test_guarantee_counts_steps_below_eps_collisions_and_relaxed_steps_by_hand():
    # in C at 0; steps 2, 3 below eps - 1e-9 (step 4 at eps - 1e-9 exactly is in C); step 3 at d < d_min
    lam = [0.2, 0.15, 0.05, EPS - 2e-9, EPS - IN_C_TOL, 0.3]
    dist = [2.0, 1.5, 1.0, 1.0 - 2e-9, 1.0 - 1e-9, 3.0]
    r = m(lam, dist, qp_status=np.array(["solved", "relaxed", "solved", "relaxed", "solved", "solved"]))
    assert (r.steps_below_eps, r.collision_steps, r.fallback) == (2, 1, {})
    g = r.guarantee("global")
    assert g["claims"] == ["connectivity", "collision"] and g["lost"] and g["starts_in_C"]
    assert (g["steps_below_eps"], g["collision_steps"], g["relaxed_steps"], g["edge_loss_steps"]) == (2, 1, 2, None)
    none = r.guarantee("none")  # collision rows only: the lambda2 steps are not its guarantee
    assert none["claims"] == ["collision"] and none["steps_below_eps"] is None and none["lost"]
    assert r.guarantee("off")["claims"] == [] and not r.guarantee("off")["lost"]


def test_guarantee_held_and_what_each_controller_claims():
    r = m([0.2, 0.15, 0.12], [2.0, 1.5, 1.0], edges_kept=np.array([3, 3, 3]))
    for controller, claims in (("global", ["connectivity", "collision"]), ("local", ["edges", "collision"]),
                               ("none", ["collision"]), ("off", [])):
        g = r.guarantee(controller)
        assert g["claims"] == claims and not g["lost"]
    assert m([0.2, 0.15, 0.12], d_min=0.0).guarantee("global")["claims"] == ["connectivity"]
    lost_edge = m([0.2, 0.15, 0.12], [2.0, 1.5, 1.0], edges_kept=np.array([3, 2, 2]))
    assert lost_edge.guarantee("local")["lost"] and lost_edge.guarantee("local")["edge_loss_steps"] == 2
    assert not lost_edge.guarantee("global")["lost"]


def test_guarantee_from_below_eps_is_the_no_fall_back_condition():
    # starts outside C and rises: every step is below eps, yet the guarantee (approach C) held
    g = m([0.02, 0.05, 0.08, 0.09]).guarantee("global")
    assert not g["starts_in_C"] and not g["lost"] and g["steps_below_eps"] == 4 and g["c_violations"] == 0
    back = m([0.02, 0.05, 0.03, 0.09]).guarantee("global")
    assert back["lost"] and back["c_violations"] == 1


def test_fallback_counts_and_a_fallback_alone_loses_nothing():
    assert fallback_counts(None, 3) is None
    assert fallback_counts(np.array(["solved", "scaled", "held", "scaled"]), 4) == {"held": 1, "scaled": 2}
    assert fallback_counts(np.array(["solved"] * 3), 3) == {}
    assert fallback_counts(np.array(["held"]), 3) is None  # not one value per step
    g = m([0.2, 0.15, 0.12], [2.0, 1.5, 1.0], qp_status=np.array(["solved", "held", "scaled"])).guarantee("global")
    assert g["fallback"] == {"held": 1, "scaled": 1} and not g["lost"]


def test_a_stored_frame_gives_the_metrics_of_the_same_series():
    c = cols([0.05, 0.12, 0.2, 0.15, 0.11], [2.0, 1.5, 1.2, 1.1, 1.3], edges_kept=np.array([4, 4, 4, 3, 3]),
             qp_status=np.array(["solved", "relaxed", "held", "solved", "infeasible"]),
             n_collision_rows=np.array([0, 1, 1, 0, 0]), collision_binding=np.array([0, 0, 1, 0, 0]),
             discrete_retries=np.array([0, 0, 2, 0, 0]), discrete_margin=np.array([np.nan, 1e-3, 0.0, 2.0, 1.0]))
    frame = pl.DataFrame({k: v for k, v in vars(c).items() if v is not None})
    assert metrics(frame_columns(frame), EPS, 1.0) == metrics(c, EPS, 1.0)
    old = frame_columns(frame.drop("n_collision_rows", "discrete_margin", "qp_status"))  # an older run
    r = metrics(old, EPS, 1.0)
    assert r.collision_rows_steps is None and r.discrete_margin_min is None and r.fallback is None


@pytest.mark.slow
def test_manifest_summary_keys_and_values_of_a_real_run():
    from conncbf.pipeline.metrics import approach_key
    from tests.helpers import paper_run

    _, spec, r = paper_run("disgregative_4")
    got = metrics(r, spec.params.eps, spec.params.d_min)
    s = got.as_dict()
    assert set(s) >= {  # the keys the manifest summary, the catalog, claims and studies read
        "steps", "min_lambda2", "final_lambda2", "min_distance", "final_H", "max_slack", "n_relaxed",
        "n_scaled", "n_held", "n_degenerate", "disconnect_time", "time_to_enter_C", "stays_in_C_after_entry",
        "min_distance_margin", "edges_kept_min", "qp_solve_s_median", "deadlock_time", "time_below_eps",
        "c_violations", "starts_in_C", "edge_loss_steps", "fallback", "ms_per_step", "time_to_eps_1e-3",
    }
    lam = np.asarray(r.lambda2)  # independently: first index with lambda2 >= eps - 1e-9
    assert s["time_to_enter_C"] == float(r.t[int(np.argmax(lam >= spec.params.eps - 1e-9))])
    for delta in (1e-3, 1e-6):
        assert s[approach_key(delta)] == float(r.t[int(np.argmax(lam >= spec.params.eps - delta))])
    assert s["approaches_eps"] and s["max_h"] < 0  # h = h0 e^(-t): eps itself is never reached
    assert s["min_distance_margin"] == pytest.approx(float(np.min(r.min_distance)) - spec.params.d_min)
    status = list(r.qp_status)
    assert (s["n_scaled"], s["n_held"]) == (status.count("scaled"), status.count("held"))
    assert s["edges_kept_min"] == int(r.edge_kept.sum(axis=1).min())


def test_limit_violations_and_centres_lambda2_by_hand():
    """Unicycle columns: violations summed over steps, λ2 of the centres' minimum, the verdict."""
    r = m([0.2, 0.15, 0.12], limit_violations=np.array([0, 2, 1]), lambda2_centres=np.array([0.19, 0.09, 0.11]))
    assert r.limit_violations == 3 and r.min_lambda2_centres == 0.09
    assert not r.verdict()["limits_held"] and not r.verdict()["ok"]
    ok = m([0.2, 0.15, 0.12], limit_violations=np.zeros(3, int), lambda2_centres=np.array([0.19, 0.09, 0.11]))
    assert ok.verdict()["limits_held"] and ok.verdict()["ok"]  # λ2 of the centres is recorded, not claimed
    old = m([0.2, 0.15, 0.12])  # a run stored before the columns
    assert old.limit_violations is None and old.min_lambda2_centres is None and old.verdict()["limits_held"]
