"""The passage study's report on a tiny real sweep (2 gaps × 2 controllers × 2 seeds): the passage
metrics read from the runs, recomputed from robots.parquet, and the rates with their Wilson counts."""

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

BASE = ["+studies=passage", "robots.n=4", "sim.T=6.0"]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("results") / "sweep-p"
    d.mkdir()
    (d / "sweep.json").write_text(json.dumps({"overrides": [*BASE, "world.gap=0.35,1.2", "controller=global,none",
                                                             "seed=1,2"]}))
    for g in ("0.35", "1.2"):
        for c in ("global", "none"):
            for s in (1, 2):
                o = [*BASE, f"world.gap={g}", f"controller={c}", f"seed={s}"]
                run = f"world.gap={g}/controller={c}/seed={s}"
                m = execute(compose(o), d / run, f"sweep-p/{run}", o)
                assert m["status"] == "completed", m.get("error")
    return d


def _through_by_hand(run: Path) -> tuple[float, float | None]:
    """Fraction of robots past the wall at the end and the first t with all past, from the stored
    positions and the config (the wall 1 m beyond the start's rightmost robot, its half thickness
    and the body radius d_min / 2)."""
    m = json.loads((run / "manifest.json").read_text())
    cfg = m["config"]
    rb = pq.read_table(run / "robots.parquet").sort_by([("step", "ascending"), ("robot", "ascending")])
    t, x = (rb.column(c).to_numpy() for c in ("t", "x"))
    N = int(cfg["robots"]["n"])
    X = x.reshape(-1, N)
    T = t.reshape(-1, N)[:, 0]
    wall = X[0].max() + 1.0 + cfg["world"]["thickness"] / 2 + cfg["filter"]["d_min"] / 2
    past = wall < X
    all_k = np.flatnonzero(past.all(axis=1))
    return float(past[-1].mean()), (float(T[all_k[0]]) if all_k.size else None)


def test_passage_metrics_in_the_manifests_match_the_positions(sweep):
    runs = [m.parent for m in sweep.rglob("manifest.json")]
    assert len(runs) == 8
    wide = []
    for run in runs:
        s = json.loads((run / "manifest.json").read_text())["summary"]
        frac, t_all = _through_by_hand(run)
        assert s["through_fraction"] == pytest.approx(frac)
        assert s["time_all_through"] == (pytest.approx(t_all) if t_all is not None else None)
        assert s["min_clearance"] >= -1e-9  # every filter kind but off holds the obstacle rows
        if "world.gap=1.2" in str(run):
            wide.append(frac)
    assert max(wide) == 1.0  # the wide gap lets the team through within 6 s


def test_study_report_rates_and_metrics(sweep, tmp_path):
    res = build_report([sweep], tmp_path / "rep", pdf=False, png=False)
    assert res.study is not None
    rates = list(csv.DictReader((tmp_path / "rep" / "rates.csv").open()))
    through = [r for r in rates if r["event"] == "all_through"]
    assert len(through) == 4 and all(int(r["n"]) == 2 for r in through)
    for r in through:  # k recounted from the manifests of the group
        runs = [m.parent for m in sweep.glob(f"world.gap={r['world.gap']}/controller={r['controller']}/*/manifest.json")]
        k = sum(json.loads((d / "manifest.json").read_text())["summary"]["through_fraction"] >= 1.0 for d in runs)
        assert int(r["k"]) == k
    table = list(csv.DictReader((tmp_path / "rep" / "summary.csv").open()))
    assert {"through_fraction", "time_all_through", "min_clearance"} <= {r["metric"] for r in table}
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert "all_through" in md and "through_fraction" in md
