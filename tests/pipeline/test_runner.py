"""runner.execute: one run end to end, checked against its own files read back independently."""

from __future__ import annotations

import hashlib
import itertools
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from conncbf.pipeline.config import compose
from conncbf.pipeline.runner import execute, expected_files

FAST = ["task=disgregative", "robots.layout=disgregative_4", "sim.dt=0.05", "filter.d_min=1.0"]


def run(tmp_path, overrides, name="run"):
    d = tmp_path / name
    return d, execute(compose(overrides), d, name, overrides)


def manifest(d):
    return json.loads((d / "manifest.json").read_text())


def test_completed_run_summary_matches_its_tables(tmp_path):
    d, m = run(tmp_path, [*FAST, "sim.T=0.3"])
    assert m["status"] == "completed" and m == manifest(d)
    steps = pq.read_table(d / "steps.parquet").to_pydict()
    assert m["steps"] == len(steps["t"]) == 7  # T/dt + 1
    s = m["summary"]
    assert s["min_lambda2"] == min(steps["lambda2"])
    robots = pq.read_table(d / "robots.parquet").to_pydict()
    x = np.stack([robots["x"], robots["y"]], axis=1).reshape(7, 4, 2)
    dmin = min(np.linalg.norm(x[k, i] - x[k, j]) for k in range(7) for i, j in itertools.combinations(range(4), 2))
    assert s["min_distance"] == pytest.approx(dmin, rel=1e-12)
    assert s["min_distance_margin"] == pytest.approx(dmin - 1.0, rel=1e-12)
    assert s["disconnect_time"] is None and min(steps["lambda2"]) > 0
    assert sorted(m["files"]) == sorted(["steps.parquet", "robots.parquet", "distances.parquet", "run.mcap"])
    assert all((d / f).is_file() for f in m["files"])
    assert m["ended"] and m["wall_s"] > 0 and m["error"] is None


def test_manifest_hash_is_recomputed_from_the_saved_config(tmp_path):
    d, m = run(tmp_path, [*FAST, "sim.T=0.1", "seed=4"])
    saved = manifest(d)["config"]
    science = {k: v for k, v in saved.items() if k != "output"}
    blob = json.dumps(science, sort_keys=True, separators=(",", ":")).encode()
    assert m["config_hash"] == hashlib.sha256(blob).hexdigest()[:16]
    assert saved["seed"] == 4 and saved["output"]["mcap"] is True


def test_unfiltered_disgregative_disconnects_at_the_first_zero(tmp_path):
    d, m = run(tmp_path, [*FAST, "controller=off", "sim.T=3"])
    assert m["status"] == "completed"
    tbl = pq.read_table(d / "steps.parquet").to_pydict()
    t, lam = np.array(tbl["t"]), np.array(tbl["lambda2"])
    assert lam[-1] <= 1e-9  # the team did come apart
    assert m["summary"]["disconnect_time"] == t[np.argmax(lam <= 1e-9)]
    assert set(tbl["qp_status"]) == {"off"}


def test_second_execute_is_skipped_and_a_new_config_reruns(tmp_path):
    d, m1 = run(tmp_path, [*FAST, "sim.T=0.1"])
    stamp = (d / "steps.parquet").stat().st_mtime_ns
    _, m2 = run(tmp_path, [*FAST, "sim.T=0.1"])
    assert m2["status"] == "skipped" and m2["started"] == m1["started"]
    assert (d / "steps.parquet").stat().st_mtime_ns == stamp
    (d / ".steps.parquet.tmp-abc123").write_bytes(b"junk")  # left by a write cut short
    _, m3 = run(tmp_path, [*FAST, "sim.T=0.2"])
    assert m3["status"] == "completed" and m3["config_hash"] != m1["config_hash"]
    assert pq.read_metadata(d / "steps.parquet").num_rows == 5
    assert not list(d.glob(".*.tmp-*"))


def test_optional_outputs(tmp_path):
    overrides = [*FAST, "sim.T=0.1", "output.mcap=false", "output.distances=false"]
    d, m = run(tmp_path, overrides)
    assert m["files"] == expected_files(compose(overrides)) == ["steps.parquet", "robots.parquet"]
    assert sorted(p.name for p in d.iterdir()) == ["manifest.json", "robots.parquet", "steps.parquet"]


def test_a_failing_run_is_recorded_not_raised(tmp_path):
    two = ["task=disgregative", "task.gain=5", "robots.n=2", "robots.layout=explicit",
           "robots.positions=[[0,0],[3.99,0]]", "filter.d_min=0", "filter.u_max=0.001",
           "filter.infeasible=raise", "sim.T=0.2"]  # fmt: skip
    d, m = run(tmp_path, two)
    assert m["status"] == "failed" == manifest(d)["status"]
    assert m["error"].startswith("InfeasibleError") and "Traceback" in m["traceback"]
    assert not (d / "steps.parquet").exists() and not (d / "run.mcap").exists()


def test_a_bad_parameter_inside_a_job_is_recorded(tmp_path):
    _, m = run(tmp_path, [*FAST, "filter.eps=-1"])
    assert m["status"] == "failed" and m["error"].startswith("ParameterError: filter.eps=")


@pytest.mark.parametrize("task", ["consensus", "disgregative", "coverage"])
def test_unicycle_run_records_robots_and_its_guarantees(tmp_path, task):
    """A unicycle run end to end: robots.parquet carries theta, v, omega and the look-ahead point
    with units, steps.parquet lambda2 of the points and of the centres; the manifest's metrics
    agree with the tables evaluated here (limits from v, omega, wheel speeds directly)."""
    ov = [f"task={task}", "robots.n=4", "seed=2", "sim.dt=0.05", "sim.T=0.5", "robots.dynamics=unicycle",
          "robots.v_max=0.2", "robots.omega_max=3", "robots.wheels=gritsbot"]
    d, m = run(tmp_path, ov)
    assert m["status"] == "completed"
    rob = pq.read_table(d / "robots.parquet")
    cols = json.loads(rob.schema.metadata[b"conncbf.columns"])
    assert {c: cols[c]["unit"] for c in ("theta", "v", "omega", "px", "py")} == {
        "theta": "rad", "v": "m/s", "omega": "rad/s", "px": "m", "py": "m"}
    r = rob.to_pydict()
    K = m["steps"]
    th, v, w = (np.asarray(r[c]).reshape(K, 4) for c in ("theta", "v", "omega"))
    x = np.stack([r["x"], r["y"]], axis=1).reshape(K, 4, 2)
    p = np.stack([r["px"], r["py"]], axis=1).reshape(K, 4, 2)
    np.testing.assert_allclose(p - x, 0.05 * np.stack([np.cos(th), np.sin(th)], -1), atol=1e-14)
    over = (np.abs(v) > 0.2 * (1 + 1e-6)) | (np.abs(w) > 3 * (1 + 1e-6))
    for sgn in (1, -1):
        over |= np.abs((v + sgn * 0.0525 * w) / 0.016) > 12.5 * (1 + 1e-6)
    assert not over.any() and m["summary"]["limit_violations"] == 0
    steps = pq.read_table(d / "steps.parquet").to_pydict()
    assert m["summary"]["min_lambda2_centres"] == min(steps["lambda2_centres"])
    assert m["summary"]["min_lambda2"] == min(steps["lambda2"]) >= 0.1 - 1e-9
    dmin = min(np.linalg.norm(x[k, i] - x[k, j]) for k in range(K) for i, j in itertools.combinations(range(4), 2))
    assert m["summary"]["min_distance"] == pytest.approx(dmin, rel=1e-12) and dmin >= 0.5 - 1e-9


def _lambda2_dense(x: np.ndarray, R: float = 4.0) -> float:
    """λ2 of eq. (weight)'s Laplacian by numpy ``eigvalsh``, written out here."""
    sigma = R**4 / np.log(2.0)
    d2 = ((x[:, None] - x[None]) ** 2).sum(-1)
    A = np.where(d2 <= R * R, np.expm1(np.clip(R * R - d2, 0.0, None) ** 2 / sigma), 0.0)
    np.fill_diagonal(A, 0.0)
    return float(np.linalg.eigvalsh(np.diag(A.sum(1)) - A)[1])


def test_hold_centres_keeps_lambda2_of_the_centres(tmp_path):
    """robots.hold=centres: λ2 of the centres (recomputed here from robots.parquet) ≥ ε at every
    step, on a start inside the margined set (h(0) = λ2(p) − ε − Δ(p) ≥ 0) where the default
    (hold=points) lets it fall below ε (the unicycle study's settings, seed 3, N = 4)."""
    ov = ["robots=unicycle", "task=disgregative", "robots.n=4", "seed=3", "filter.eps=0.1", "filter.d_min=0.8",
          "robots.layout=random", "robots.min_lambda2=0.1", "sim.T=6.0", "output.mcap=false"]
    lam = {}
    for hold in ("points", "centres"):
        d, m = run(tmp_path, [*ov, f"robots.hold={hold}"], name=hold)
        assert m["status"] == "completed"
        r = pq.read_table(d / "robots.parquet").sort_by([("step", "ascending"), ("robot", "ascending")]).to_pydict()
        x = np.stack([r["x"], r["y"]], axis=1).reshape(m["steps"], 4, 2)
        lam[hold] = np.array([_lambda2_dense(c) for c in x])
        steps = pq.read_table(d / "steps.parquet").to_pydict()
        np.testing.assert_allclose(steps["lambda2_centres"], lam[hold], atol=1e-10)
        if hold == "centres":
            assert steps["h"][0] >= 0.0  # the guarantee's start condition
    assert lam["points"].min() < 0.1 - 1e-4
    assert lam["centres"].min() >= 0.1 - 1e-9
