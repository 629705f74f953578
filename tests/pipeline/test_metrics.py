"""conncbf.pipeline.metrics on hand-made series (expected values worked out by hand)."""

from __future__ import annotations

import numpy as np
import pytest

from conncbf.pipeline.metrics import IN_C_TOL, ZERO_TOL, approach_metrics, filter_metrics, step_metrics

EPS = 0.1


def test_entry_and_stay_in_C():
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    lam = np.array([0.03, 0.07, 0.0995, 0.12, 0.2])  # 0.0995 < eps - 1e-9: enters at t = 1.5
    m = step_metrics(t, lam, np.array([3.0, 2.0, 2.5, 1.2, 4.0]), np.full(5, np.nan), None, EPS)
    assert IN_C_TOL == 1e-9
    assert m["time_to_enter_C"] == 1.5 and m["stays_in_C_after_entry"] is True
    assert m["min_lambda2"] == 0.03 and m["lambda2_initial"] == 0.03
    assert m["min_distance"] == 1.2 and m["steps"] == 5
    assert m["final_H"] is None and m["disconnect_time"] is None
    assert m["edges_kept_min"] is None and m["edges_kept_changes"] is None


def test_leaving_C_again_and_disconnection():
    t = np.arange(6) * 0.25
    lam = np.array([0.2, 0.15, 0.05, ZERO_TOL / 2, 0.0, 0.3])
    m = step_metrics(t, lam, np.ones(6), np.array([9.0, 8.0, 7.0, 6.0, 5.0, 4.5]), None, EPS)
    assert m["time_to_enter_C"] == 0.0 and m["stays_in_C_after_entry"] is False
    assert m["disconnect_time"] == 0.75  # first lambda2 <= 1e-9
    assert m["final_H"] == 4.5


def test_tolerance_boundary_is_inclusive():
    lam = np.array([EPS - IN_C_TOL, EPS - IN_C_TOL - 1e-6])
    m = step_metrics(np.array([0.0, 1.0]), lam, np.ones(2), np.ones(2), None, EPS)
    assert m["time_to_enter_C"] == 0.0 and m["stays_in_C_after_entry"] is False


def test_edges_kept():
    ek = np.array([6, 6, 5, 6, 4])
    m = step_metrics(np.arange(5.0), np.ones(5), np.ones(5), np.ones(5), ek, EPS)
    assert (m["edges_kept_min"], m["edges_kept_initial"], m["edges_kept_changes"]) == (4.0, 6.0, 2)


def test_never_enters_C():
    m = step_metrics(np.arange(3.0), np.array([0.01, 0.02, 0.05]), np.ones(3), np.ones(3), None, EPS)
    assert m["time_to_enter_C"] is None and m["stays_in_C_after_entry"] is False


@pytest.mark.slow
def test_summary_metrics_keys_and_values_of_a_real_run():
    from conncbf.pipeline.metrics import result_metrics, summary_metrics
    from tests.helpers import paper_run

    _, spec, r = paper_run("disgregative_4")
    s = summary_metrics(r, spec.params.eps, spec.params.d_min)
    assert set(s) == {  # the manifest summary's keys (catalog columns read them)
        "steps", "min_lambda2", "final_lambda2", "min_distance", "final_H", "max_slack", "n_relaxed",
        "n_scaled", "n_held", "n_degenerate", "stopped", "message", "disconnect_time", "time_to_enter_C",
        "stays_in_C_after_entry", "min_distance_margin", "edges_kept_min", "initial_edges",
        "qp_solve_s_median", "sim_wall_s",
    }
    m = result_metrics(r, spec.params.eps)
    for k in ("steps", "min_lambda2", "min_distance", "final_H", "disconnect_time", "time_to_enter_C",
              "stays_in_C_after_entry"):
        assert s[k] == m[k], k
    lam = np.asarray(r.lambda2)  # independently: first index with lambda2 >= eps - 1e-9
    k0 = int(np.argmax(lam >= spec.params.eps - 1e-9))
    assert m["time_to_enter_C"] == pytest.approx(float(r.t[k0]), abs=0)
    for delta, key in ((1e-3, "time_to_eps_1e-3"), (1e-6, "time_to_eps_1e-6")):
        assert m[key] == float(r.t[int(np.argmax(lam >= spec.params.eps - delta))])
    assert m["approaches_eps"] and m["max_h"] < 0  # h = h0 e^(-t): eps itself is never reached
    assert s["min_distance_margin"] == pytest.approx(float(np.min(r.min_distance)) - spec.params.d_min)
    status = list(r.qp_status)
    assert (s["n_scaled"], s["n_held"]) == (status.count("scaled"), status.count("held"))


def test_approach_to_eps_of_an_exponential():
    """h = h0·e^(−t) with h0 = −0.04, dt = 0.01: λ2 ≥ ε − δ from t = ln(0.04/δ) on (3.69 s for
    1e-3, 10.60 s for 1e-6, rounded up to the grid); ε itself never."""
    t = np.arange(0, 2001) * 0.01
    lam = EPS - 0.04 * np.exp(-t)
    m = approach_metrics(t, lam, EPS)
    assert m["time_to_eps_1e-3"] == pytest.approx(np.ceil(100 * np.log(40.0)) / 100)
    assert m["time_to_eps_1e-6"] == pytest.approx(np.ceil(100 * np.log(4e4)) / 100)
    assert m["approaches_eps"] is True and m["max_h"] < 0
    lam[-5] = EPS - 0.5  # leaves the band again
    assert approach_metrics(t, lam, EPS)["approaches_eps"] is False
    assert approach_metrics(t, np.full(t.size, 0.2), EPS)["approaches_eps"] is False  # starts in C


def test_filter_metrics_count_steps():
    m = filter_metrics(np.array([0, 2, 3, 0]), np.array([0, 0, 1, 0]), np.array([0, 1, 2, 0]),
                       np.array([np.nan, 1e-3, -2e-13, 5.0]))
    assert m == {"collision_rows_steps": 2, "collision_binding_steps": 1, "discrete_retries": 3,
                 "discrete_margin_min": -2e-13}
    assert filter_metrics(None, None)["collision_binding_steps"] is None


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
    from conncbf.pipeline.metrics import c_violations

    assert c_violations(np.array(lam), EPS) == expected
    m = step_metrics(np.arange(len(lam)) * 0.1, np.array(lam), np.ones(len(lam)), np.ones(len(lam)), None, EPS)
    assert m["c_violations"] == expected and m["starts_in_C"] == (lam[0] >= EPS - IN_C_TOL)


def test_approach_from_below_is_not_a_violation():
    # linear alpha with the lambda2 row active: h = h0 e^(-t) never reaches 0 (field notes), yet the
    # guarantee held at every step; the verdict must say so (it said "left C" before)
    from conncbf.pipeline.metrics import safety_verdict, study_metrics

    t = np.arange(601) * 0.01
    lam = EPS - 0.09 * np.exp(-t)
    m = study_metrics(t, lam, np.full(601, 2.0), np.full(601, np.nan), None, np.array(["solved"] * 601),
                      np.zeros(601), np.zeros(601), eps=EPS, d_min=1.0)
    v = safety_verdict(m, d_min=1.0)
    assert m["time_to_enter_C"] is None and m["c_violations"] == 0
    assert v["h_held"] and not v["starts_in_C"] and v["ok"]


# ---------------------------------------------------------------- the guarantee of a run's controller
def _study(lam, dist, status=None, edges=None, fallback=None, d_min=1.0):
    from conncbf.pipeline.metrics import study_metrics

    n = len(lam)
    st = np.array(status if status is not None else ["solved"] * n)
    return study_metrics(np.arange(n) * 0.1, np.array(lam, float), np.array(dist, float), np.full(n, np.nan),
                         None if edges is None else np.array(edges), st, np.zeros(n), np.zeros(n), EPS, d_min,
                         fallback=fallback)


def _guarantee(m, controller, d_min=1.0):
    from conncbf.pipeline.metrics import guarantee, safety_verdict

    return guarantee(m, safety_verdict(m, d_min), controller, d_min)


def test_guarantee_counts_steps_below_eps_collisions_and_relaxed_steps_by_hand():
    # in C at 0; steps 2, 3 below eps - 1e-9 (step 4 at eps - 1e-9 exactly is in C); step 3 at d < d_min
    lam = [0.2, 0.15, 0.05, EPS - 2e-9, EPS - IN_C_TOL, 0.3]
    dist = [2.0, 1.5, 1.0, 1.0 - 2e-9, 1.0 - 1e-9, 3.0]
    m = _study(lam, dist, status=["solved", "relaxed", "solved", "relaxed", "solved", "solved"])
    assert (m["steps_below_eps"], m["collision_steps"], m["fallback"]) == (2, 1, {})
    g = _guarantee(m, "global")
    assert g["claims"] == ["connectivity", "collision"] and g["lost"] and g["starts_in_C"]
    assert (g["steps_below_eps"], g["collision_steps"], g["relaxed_steps"], g["edge_loss_steps"]) == (2, 1, 2, None)
    none = _guarantee(m, "none")  # collision rows only: the lambda2 steps are not its guarantee
    assert none["claims"] == ["collision"] and none["steps_below_eps"] is None and none["lost"]
    assert _guarantee(m, "off") == {**_guarantee(m, "off"), "claims": [], "lost": False}


def test_guarantee_held_and_what_each_controller_claims():
    m = _study([0.2, 0.15, 0.12], [2.0, 1.5, 1.0], edges=[3, 3, 3])
    for controller, claims in (("global", ["connectivity", "collision"]), ("local", ["edges", "collision"]),
                               ("none", ["collision"]), ("off", [])):
        g = _guarantee(m, controller)
        assert g["claims"] == claims and not g["lost"]
    assert _guarantee(m, "global", d_min=0.0)["claims"] == ["connectivity"]  # d_min = 0: no collision rows
    lost_edge = _guarantee(_study([0.2, 0.15, 0.12], [2.0, 1.5, 1.0], edges=[3, 2, 2]), "local")
    assert lost_edge["lost"] and lost_edge["edge_loss_steps"] == 2
    assert not _guarantee(_study([0.2, 0.15, 0.12], [2.0, 1.5, 1.0], edges=[3, 2, 2]), "global")["lost"]


def test_guarantee_from_below_eps_is_the_no_fall_back_condition():
    # starts outside C and rises: every step is below eps, yet the guarantee (approach C) held
    up = _study([0.02, 0.05, 0.08, 0.09], [2.0] * 4)
    g = _guarantee(up, "global")
    assert not g["starts_in_C"] and not g["lost"] and g["steps_below_eps"] == 4 and g["c_violations"] == 0
    back = _guarantee(_study([0.02, 0.05, 0.03, 0.09], [2.0] * 4), "global")
    assert back["lost"] and back["c_violations"] == 1


def test_fallback_column_is_counted_when_present_and_loses_nothing_alone():
    from conncbf.pipeline.metrics import fallback_counts

    assert fallback_counts(None, 3) is None
    assert fallback_counts(np.array(["", "scaled", "held", "scaled"]), 4) == {"held": 1, "scaled": 2}
    assert fallback_counts(np.array(["", "", ""]), 3) == {}
    assert fallback_counts(np.array(["", None, "held"], dtype=object), 3) == {"held": 1}  # a null is no fallback
    assert fallback_counts(np.array(["held"]), 3) is None  # not one value per step
    m = _study([0.2, 0.15, 0.12], [2.0, 1.5, 1.0], status=["solved", "held", "scaled"])
    g = _guarantee(m, "global")
    assert g["fallback"] == {"held": 1, "scaled": 1} and not g["lost"]
