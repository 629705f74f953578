"""conncbf.paper.claims: the one claims table, evaluated on hand-made per-run metrics."""

from __future__ import annotations

import math

import pytest

from conncbf.paper import EXPERIMENTS
from conncbf.paper.claims import ALL_WITH_D_MIN, CLAIMS, RECORD_TOLERANCES, RunMetrics, evaluate, within

GOOD = {
    "consensus_global": dict(min_lambda2=0.1069, min_distance=1.5, lambda2_initial=0.8),
    "consensus_none": dict(min_lambda2=0.0, disconnect_time=2.32, min_distance=1.5),
    "disgregative_4": dict(time_to_enter_C=17.44, stays_in_C_after_entry=True, lambda2_initial=0.058,
                           min_distance=2.8, approaches_eps=True, max_h=-7.6e-11,
                           **{"time_to_eps_1e-3": 3.7, "time_to_eps_1e-6": 10.56}),
    "disgregative_40": dict(min_lambda2=0.1000012, min_distance=0.5),
    "coverage_global": dict(min_lambda2=0.1, min_distance=1.0, final_H=540.5),
    "coverage_local": dict(min_lambda2=0.056, min_distance=1.0, final_H=652.8, edges_kept_min=6.0,
                           edges_kept_initial=6.0, edges_kept_changes=0),
}
D_MIN = {"consensus_global": 1.5, "consensus_none": 1.5, "disgregative_4": 1.0, "disgregative_40": 0.5,
         "coverage_global": 0.5, "coverage_local": 0.5}


def runs(**changes):
    out = []
    for e, m in GOOD.items():
        out.append(RunMetrics(e, e, 0.1, D_MIN[e], {**m, **changes.get(e, {})}))
    return out


def by(verdicts):
    return {(v["claim"], v["experiment"]): v for v in verdicts}


def test_table_names_only_paper_experiments():
    for c in CLAIMS:
        assert set(c.experiments) - {ALL_WITH_D_MIN} <= set(EXPERIMENTS), c.name
        assert c.op in {">=", "<", "exists", "holds"}
        assert c.statement
    assert set(RECORD_TOLERANCES) == {"min_lambda2", "min_distance", "final_H", "time_to_enter_C",
                                      "disconnect_time", "steps", "time_to_eps_1e-3", "time_to_eps_1e-6"}


def test_all_pass_with_thresholds_as_stated():
    v = evaluate(runs())
    assert all(x["pass"] for x in v), [x for x in v if not x["pass"]]
    assert len(v) == 9 + 6  # nine single claims + min distance on each of the six runs
    b = by(v)
    # "≥ eps" means ≥ eps − 1e-9 (issue 9 §3: no hidden 1e-3)
    assert b[("min lambda2 with h(x) stays >= eps", "consensus_global")]["threshold"] == pytest.approx(0.1 - 1e-9, abs=1e-15)
    assert b[("min inter-robot distance stays >= d_min", "disgregative_4")]["threshold"] == pytest.approx(1 - 1e-9, abs=1e-15)
    n4 = b[("N=4 starting below eps approaches eps", "disgregative_4")]
    assert n4["value"] == 3.7 and "t(eps - 1e-6) = 10.56 s" in n4["detail"]
    assert all(x["verdict"] == "PASS" for x in v)
    assert b[("lambda2 reaches 0 without h(x) (disconnection)", "consensus_none")]["value"] == 2.32
    h = b[("final locational cost H: h(x) < h_local", "coverage_global vs coverage_local")]
    assert (h["value"], h["threshold"]) == (540.5, 652.8)
    assert next(x["experiment"] for x in v if x["claim"].startswith("min inter-robot")) == "consensus_global"


@pytest.mark.parametrize(("exp", "change", "claim"), [
    ("consensus_global", {"min_lambda2": 0.1 - 2e-9}, "min lambda2 with h(x) stays >= eps"),
    ("consensus_none", {"disconnect_time": None}, "lambda2 reaches 0 without h(x) (disconnection)"),
    ("disgregative_4", {"approaches_eps": False}, "N=4 starting below eps approaches eps"),
    ("disgregative_40", {"min_lambda2": 0.0999}, "min lambda2 (N=40, starts in C) stays >= eps"),
    ("coverage_local", {"edges_kept_changes": 3}, "coverage with h_local keeps every initial edge"),
    ("coverage_local", {"final_H": 540.5}, "final locational cost H: h(x) < h_local"),  # equal: not <
    ("disgregative_40", {"min_distance": 0.4989}, "min inter-robot distance stays >= d_min"),
])
def test_each_claim_can_fail(exp, change, claim):
    v = evaluate(runs(**{exp: change}))
    failed = {x["claim"] for x in v if not x["pass"]}
    assert failed == {claim}


def test_boundary_is_inclusive():
    v = by(evaluate(runs(consensus_global={"min_lambda2": 0.1 - 1e-9})))
    assert v[("min lambda2 with h(x) stays >= eps", "consensus_global")]["pass"]


def test_collision_claim_reads_not_binding_when_no_collision_row_bound():
    """A min-distance claim whose collision rows never had a positive multiplier is 'not binding'
    (not PASS, not failed); one step binding makes it an ordinary PASS/FAIL."""
    key = ("min inter-robot distance stays >= d_min", "coverage_global")
    v = by(evaluate(runs(coverage_global={"collision_binding_steps": 0, "collision_rows_steps": 0})))[key]
    assert v["verdict"] == "not binding" and v["pass"] and v["detail"].startswith("not binding")
    v = by(evaluate(runs(coverage_global={"collision_binding_steps": 1, "collision_rows_steps": 4})))[key]
    assert v["verdict"] == "PASS" and "binding at 1" in v["detail"]
    v = by(evaluate(runs(coverage_global={"collision_binding_steps": 3, "min_distance": 0.4})))[key]
    assert v["verdict"] == "FAIL" and not v["pass"]
    v = by(evaluate(runs()))[key]  # an older stored run without the column: an ordinary verdict
    assert v["verdict"] == "PASS" and "nan" in v["detail"]


def test_missing_experiment_is_a_note():
    notes: list[str] = []
    v = evaluate([r for r in runs() if r.experiment != "coverage_local"], notes)
    assert not any("coverage_local" in x["experiment"] for x in v)
    assert any("no completed run of coverage_local" in n for n in notes)
    assert sum("skipped" in n for n in notes) == 4  # edges, final-H, and the two h_local lambda2 claims


def test_within():
    assert within(1.00005, 1.0, 1e-4, 0.0) and not within(1.0002, 1.0, 1e-4, 0.0)
    assert within(101.0, 100.0, 0.0, 0.01) and not within(102.0, 100.0, 0.0, 0.01)
    assert within(None, math.nan, 0, 0) and not within(1.0, None, 1, 1) and not within(None, 1.0, 1, 1)
