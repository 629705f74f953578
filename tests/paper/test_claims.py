"""conncbf.paper.claims: the one claims table, evaluated on hand-made per-run metrics."""

from __future__ import annotations

import math

import pytest

from conncbf.paper import EXPERIMENTS
from conncbf.paper.claims import (
    ALL_WITH_D_MIN,
    CLAIMS,
    RECORD_TOLERANCES,
    ClaimRun,
    evaluate,
    headline,
    tally,
    within,
)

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
        out.append(ClaimRun(e, e, 0.1, D_MIN[e], {**m, **changes.get(e, {})}))
    return out


def by(verdicts):
    return {(v["claim"], v["experiment"]): v for v in verdicts}


def test_table_names_only_paper_experiments():
    for c in CLAIMS:
        assert set(c.experiments) - {ALL_WITH_D_MIN} <= set(EXPERIMENTS), c.name
        assert c.op in {">=", "<", "exists", "holds"}
        assert c.statement
        assert c.compared or c.op in {">=", "<"}, c.name  # every row can state its test and tolerance
        assert c.threshold != "zero" or c.tol == 1e-9, c.name  # the tolerance shown is the one applied
    assert set(RECORD_TOLERANCES) == {"min_lambda2", "min_distance", "final_H", "time_to_enter_C",
                                      "disconnect_time", "steps", "time_to_eps_1e-3", "time_to_eps_1e-6"}


def test_all_pass_with_thresholds_as_stated():
    v = evaluate(runs())
    assert all(x["pass"] for x in v), [x for x in v if not x["pass"]]
    assert len(v) == 9 + 6  # nine single claims + min distance on each of the six runs
    b = by(v)
    # "≥ eps" means ≥ eps − 1e-9 (docs/design.md#claims-and-tolerances: no hidden 1e-3)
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
    assert v["verdict"] == "not binding" and v["pass"] is False and v["detail"].startswith("not binding")
    v = by(evaluate(runs(coverage_global={"collision_binding_steps": 1, "collision_rows_steps": 4})))[key]
    assert v["verdict"] == "PASS" and "binding at 1" in v["detail"]
    v = by(evaluate(runs(coverage_global={"collision_binding_steps": 3, "min_distance": 0.4})))[key]
    assert v["verdict"] == "FAIL" and not v["pass"]
    v = by(evaluate(runs()))[key]  # an older stored run without the column: an ordinary verdict
    assert v["verdict"] == "PASS" and "nan" in v["detail"]


def test_not_binding_claim_below_its_threshold_is_still_a_fail():
    """'not binding' replaces PASS only: a distance below d_min - 1e-9 fails even if no row bound."""
    key = ("min inter-robot distance stays >= d_min", "coverage_global")
    v = by(evaluate(runs(coverage_global={"collision_binding_steps": 0, "min_distance": 0.4})))[key]
    assert v["verdict"] == "FAIL" and v["pass"] is False and "never binding" in v["detail"]


NB = {"collision_binding_steps": 0, "collision_rows_steps": 0}
MIN_D = "min inter-robot distance stays >= d_min"


def test_headline_counts_only_tested_claims():
    """15 verdicts, 2 of them not binding: 13 tested, all pass; the not-binding ones are named and
    are not in the count (counted by hand here, not by tally)."""
    v = evaluate(runs(coverage_global=NB, coverage_local=NB))
    assert len(v) == 15 and sum(x["verdict"] == "not binding" for x in v) == 2
    assert sum(x["pass"] for x in v) == 13  # pass is True for PASS only
    t = tally(v)
    assert (t.passed, t.tested, t.n_failed, t.n_not_binding, t.all_passed) == (13, 13, 0, 2, True)
    line = headline(v, bold=True)
    assert line.startswith("**13/13 tested claims pass**; 2 not binding (the constraint never shaped u")
    assert line.endswith(f"{MIN_D} (coverage_global, coverage_local).")
    assert "15/15" not in line and "FAIL" not in line


def test_headline_shows_a_fail_as_failing():
    v = evaluate(runs(coverage_global=NB, disgregative_40={"min_lambda2": 0.05}))
    line = headline(v)
    assert line.startswith("13/14 tested claims pass, 1 FAIL: min lambda2 (N=40, starts in C) stays >= eps "
                           "(disgregative_40); 1 not binding")
    assert not tally(v).all_passed
    nothing = [x for x in evaluate(runs(**{e: NB for e in GOOD})) if x["claim"] == MIN_D]
    assert len(nothing) == 6 and headline(nothing).startswith("0/0 tested claims pass; 6 not binding")
    assert not tally(nothing).all_passed and not tally([]).all_passed  # nothing tested is not "all passed"


def test_each_row_states_its_tolerance():
    """The compared threshold is eps - 1e-9 / d_min - 1e-9, and the row's text says so."""
    b = by(evaluate(runs()))
    c = b[("min lambda2 with h(x) stays >= eps", "consensus_global")]
    assert c["compared"] == "≥ eps − 1e-9 = 0.1 − 1e-9" and c["tolerance"] == 1e-9
    assert c["margin"] == pytest.approx(0.1069 - (0.1 - 1e-9), abs=1e-15)
    d = b[(MIN_D, "disgregative_40")]
    assert d["compared"] == "≥ d_min − 1e-9 = 0.5 − 1e-9" and d["tolerance"] == 1e-9
    assert b[("N=4 starting below eps approaches eps", "disgregative_4")]["compared"].startswith(
        "holds: lambda2 reaches eps − 0.001 = 0.1 − 0.001")
    assert b[("lambda2 reaches 0 without h(x) (disconnection)", "consensus_none")]["compared"] == (
        "exists: a t with lambda2 ≤ 0 + 1e-9")
    assert b[("coverage with h_local stays connected", "coverage_local")]["compared"] == "≥ 0 + 1e-9"
    h = b[("final locational cost H: h(x) < h_local", "coverage_global vs coverage_local")]
    assert h["compared"].startswith("< final_H@coverage_local = 652.8 (strict") and h["tolerance"] == 0.0
    assert h["margin"] == pytest.approx(652.8 - 540.5)
    for x in b.values():
        assert x["compared"], x["claim"]


def test_pass_through_the_tolerance_is_visible():
    """consensus_global as recorded: min distance 1.4999999999999967 = d_min - 3.3e-15 passes only
    by the 1e-9 tolerance; the detail says so and the margin is below the tolerance."""
    key = (MIN_D, "consensus_global")
    v = by(evaluate(runs(consensus_global={"min_distance": 1.4999999999999967})))[key]
    assert v["verdict"] == "PASS" and 0 <= v["margin"] < v["tolerance"] == 1e-9
    assert "within tolerance: value − d_min = -3.3e-15 (passes only by the 1e-9 tolerance)" in v["detail"]
    v = by(evaluate(runs()))[key]  # exactly d_min: not below it, no tolerance needed
    assert v["verdict"] == "PASS" and "within tolerance" not in v["detail"] and v["margin"] == pytest.approx(1e-9)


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
