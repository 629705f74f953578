"""The decentralized study's report on a tiny real sweep (exact vs power, 2 seeds, N = 4): silent
violations recomputed from the stored steps, the silent rate over the runs with an estimator, and
the pairs taken over the estimators (exact first) when no controller is swept."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from conncbf.pipeline.config import compose
from conncbf.pipeline.runner import execute
from conncbf.report.build import build_report

BASE = ["+studies=decentralized", "task=disgregative", "filter.mode=centralized", "comm.loss=0.05", "robots.n=4",
        "sim.T=1.0"]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("results") / "sweep-d"
    d.mkdir()
    (d / "sweep.json").write_text(json.dumps({"overrides": [*BASE, "estimator.kind=exact,power", "seed=1,2"]}))
    for k in ("exact", "power"):
        for s in (1, 2):
            o = [*BASE, f"estimator.kind={k}", f"seed={s}"]
            run = f"estimator.kind={k}/seed={s}"
            m = execute(compose(o), d / run, f"sweep-d/{run}", o)
            assert m["status"] == "completed", m.get("error")
    return d


@pytest.mark.slow
def test_the_report_counts_silent_violations_and_pairs_the_estimators(sweep, tmp_path):
    for run in sweep.rglob("manifest.json"):
        m = json.loads(run.read_text())
        steps = pq.read_table(run.parent / "steps.parquet")
        lam, hat = steps.column("lambda2").to_numpy(), steps.column("lambda2_hat_min").to_numpy()
        eps, margin = m["config"]["filter"]["eps"], m["config"]["estimator"]["margin"]
        if m["config"]["estimator"]["kind"] == "exact":
            assert m["summary"]["silent_violations"] is None and np.isnan(hat).all()
        else:  # by hand: λ2 < ε while the most demanding robot's barrier min_i λ̂2,i − margin said ≥ ε
            assert m["summary"]["silent_violations"] == int(np.sum((lam < eps) & (hat - margin >= eps)))
    res = build_report(sweep, tmp_path / "rep", pdf=False, png=False, kind="study")
    assert res.study is not None and res.study.group_keys == ["estimator.kind"]
    silent = [r for r in res.study.rates if r["event"] == "silent"]
    assert [(r["estimator.kind"], r["n"]) for r in silent] == [("power", 2)]  # exact runs report none
    pairs = {(r["A"], r["B"], r["metric"]) for r in res.study.pairs}
    assert ("exact", "power", "min_lambda2") in pairs
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert "the options of estimator.kind" in md and "silent" in md and "max_estimate_error" in md
    with open(tmp_path / "rep" / "rates.csv") as f:
        assert any(row["event"] == "silent" for row in csv.DictReader(f))
