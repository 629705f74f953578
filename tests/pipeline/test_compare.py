"""Comparisons of stored runs: groups are compared task by task with counted means, never pooled
across tasks; only outcomes are compared; bad manifests give one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conncbf.cli.app import app
from conncbf.errors import ConnCBFError
from conncbf.pipeline.compare import GROUP_METRICS, compare_groups, compare_runs, delta_ratio


def fake_run(d: Path, **m) -> Path:
    d.mkdir(parents=True)
    (d / "manifest.json").write_text(json.dumps({"status": "completed", **m}))
    return d


#: (task, controller, seed) -> (final_H, disconnect_time or None)
RUNS = {
    ("consensus", "global", 1): (4.0, None), ("consensus", "global", 2): (4.4, None),
    ("consensus", "local", 1): (4.2, 1.5), ("consensus", "local", 2): (4.6, None),
    ("coverage", "global", 1): (540.0, None), ("coverage", "local", 1): (560.0, 2.5),
    ("coverage", "local", 2): (520.0, 3.5), ("disgregative", "global", 1): (1.0, None),
}


@pytest.fixture
def mixed(tmp_path) -> Path:
    root = tmp_path / "results"
    for (task, ctrl, seed), (H, td) in RUNS.items():
        fake_run(root / "sw" / f"task={task},controller={ctrl},seed={seed}",
                 config={"seed": seed, "task": {"name": task}, "controller": {"name": ctrl},
                         "filter": {"eps": 0.1}, "robots": {"n": 4, "R": 5.0}},
                 summary={"final_H": H, "disconnect_time": td, "min_lambda2": 0.2 + seed / 100})
    return root


def _mean(task: str, ctrl: str, i: int) -> tuple[float | None, int]:
    vals = [v[i] for (t, c, _), v in RUNS.items() if t == task and c == ctrl and v[i] is not None]
    return (float(np.mean(vals)) if vals else None), len(vals)


def test_groups_are_compared_task_by_task_with_counted_means(mixed):
    g = compare_groups(mixed, ["controller=global"], ["controller=local"])
    assert [t.task for t in g.tasks] == ["consensus", "coverage"]
    assert g.only_a == {"disgregative": 1} and g.only_b == {}
    for tc in g.tasks:
        rows = {m.metric: m for m in tc.metrics}
        for i, metric in ((0, "final_H"), (1, "disconnect_time")):
            a, na = _mean(tc.task, "global", i)
            b, nb = _mean(tc.task, "local", i)
            if a is None and b is None:
                assert metric not in rows
                continue
            m = rows[metric]
            assert (m.n_a, m.n_b) == (na, nb)
            assert m.a == pytest.approx(a) if a is not None else m.a is None
            assert m.b == pytest.approx(b)
    cov = {m.metric: m for m in g.tasks[1].metrics}
    assert cov["final_H"].delta == pytest.approx(540.0 - 540.0) and cov["final_H"].ratio == pytest.approx(1.0)
    # consensus: H ≈ 4 is never averaged with coverage's H ≈ 540
    cons = {m.metric: m for m in g.tasks[0].metrics}
    assert cons["final_H"].a == pytest.approx(4.2) and cons["final_H"].b == pytest.approx(4.4)


def test_only_outcomes_are_compared(mixed):
    g = compare_groups(mixed, ["controller=global"], ["controller=local"])
    names = {m.metric.split(" ")[0] for t in g.tasks for m in t.metrics}
    assert names <= set(GROUP_METRICS)
    assert not names & {"n", "seed", "dim", "R", "eps", "d_min", "gain", "dt", "T"}


def test_groups_that_share_no_task_are_refused(mixed):
    with pytest.raises(ConnCBFError, match="share no task") as e:
        compare_groups(mixed, ["task=disgregative"], ["task=coverage"])
    assert "\n" not in str(e.value)


def test_cli_groups_print_counts_and_the_unmatched_task(mixed, monkeypatch):
    monkeypatch.chdir(mixed.parent)
    r = CliRunner().invoke(app, ["runs", "compare", "--a", "controller=global", "--b", "controller=local"])
    assert r.exit_code == 0, r.output
    assert "task consensus" in r.output and "task coverage" in r.output
    row = next(ln for ln in r.output.splitlines() if "disconnect_time" in ln and "1.5" in ln)
    assert "(1 of 2)" in row  # consensus/local: one of its two runs disconnected
    assert "disgregative in group A only" in r.output


def test_compare_runs_config_differences_and_metrics(mixed):
    c = compare_runs(["sw/task=coverage,controller=local,seed=1", "sw/task=coverage,controller=local,seed=2"], mixed)
    assert c.names == ("A", "B")
    assert dict(c.config_diff) == {"seed": (1, 2)}
    rows = dict(c.metrics)
    assert rows["final_H"] == (560.0, 520.0) and rows["disconnect_time"] == (2.5, 3.5)
    assert delta_ratio(*rows["final_H"]) == (pytest.approx(-40.0), pytest.approx(520 / 560))


def test_delta_ratio_edges():
    assert delta_ratio(0.0, 2.0) == (2.0, None)
    assert delta_ratio(None, 2.0) == (None, None)
    assert delta_ratio(True, 2.0) == (None, None)


@pytest.mark.parametrize("config", [[1, 2], "text"])
def test_a_manifest_whose_config_is_not_a_mapping_is_one_line(tmp_path, monkeypatch, config):
    fake_run(tmp_path / "results" / "a", config=config)
    fake_run(tmp_path / "results" / "b", config={"seed": 1})
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["runs", "compare", "a", "b"])
    assert r.exit_code == 2 and "not a mapping" in r.output and "Traceback" not in r.output
    assert len([ln for ln in r.output.splitlines() if ln.strip()]) == 1
