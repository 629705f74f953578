"""MCAP log: topics, Foxglove SceneUpdate content, JSON hygiene, crash recovery (real SIGKILL)."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from conncbf import FilterParams, SafetyFilter, make_task, simulate
from conncbf.core.sim import SimResult
from conncbf.pipeline.mcaplog import (
    INPUTS_SCHEMA,
    METRICS_SCHEMA,
    SCENE_UPDATE_SCHEMA,
    TOPICS,
    McapLogger,
    read_mcap,
    scene_edges,
    scene_positions,
    scene_update,
)
from tests.conftest import disgregative4_positions as initial_positions

R = 4.0
REPO = Path(__file__).resolve().parents[1]


def logged_run(path: Path, dim: int, flush_every: int = 5) -> SimResult:
    logger = McapLogger(path, R=R, dim=dim, flush_every=flush_every)
    task = make_task("disgregative", R=R)
    result = simulate(
        initial_positions(dim), task, SafetyFilter("global", R, FilterParams(d_min=1.0)), dt=0.05, T=1.0, on_step=logger.on_step
    )
    assert logger.close(ok=True) == path
    return result


@pytest.fixture(scope="module", params=[2, 3], ids=["2d", "3d"])
def run(request, tmp_path_factory) -> tuple[SimResult, Path, dict]:
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    result = logged_run(path, request.param)
    return result, path, read_mcap(path)


def pairs_within(x: np.ndarray) -> list[tuple[int, int]]:
    return [(i, j) for i, j in itertools.combinations(range(len(x)), 2) if np.linalg.norm(x[i] - x[j]) <= R]


def pad3(x: np.ndarray) -> np.ndarray:
    out = np.zeros((x.shape[0], 3))
    out[:, : x.shape[1]] = x
    return out


_TYPES = {
    "object": dict,
    "array": list,
    "string": str,
    "boolean": bool,
    "integer": int,
    "number": (int, float),
    "null": type(None),
}


def conforms(obj, schema: dict, where: str = "$") -> None:
    """A small JSON-Schema check (type, properties, items, required, oneOf const, min/max)."""
    if "oneOf" in schema:
        assert obj in [c["const"] for c in schema["oneOf"]], where
        return
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        ok = any(
            isinstance(obj, _TYPES[t]) and not (t in ("integer", "number") and isinstance(obj, bool)) for t in types
        )
        assert ok, f"{where}: {obj!r} is not {types}"
    if isinstance(obj, (int, float)) and not isinstance(obj, bool):
        assert obj >= schema.get("minimum", -np.inf) and obj <= schema.get("maximum", np.inf), where
    if isinstance(obj, dict):
        props = schema.get("properties", {})
        for key in schema.get("required", []):
            assert key in obj, f"{where}: missing {key}"
        for key, val in obj.items():
            assert key in props, f"{where}: unknown field {key}"
            conforms(val, props[key], f"{where}.{key}")
    if isinstance(obj, list) and "items" in schema:
        for n, item in enumerate(obj):
            conforms(item, schema["items"], f"{where}[{n}]")


def test_final_name_and_counts(run):
    result, path, msgs = run
    assert path.exists() and not path.with_name(path.name + ".partial").exists()
    assert set(msgs) == set(TOPICS)
    for topic in TOPICS:
        assert len(msgs[topic]) == result.n_steps, topic


def test_channels_schemas_and_log_times(run):
    result, path, _ = run
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 3 * result.n_steps
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == set(TOPICS)
        for c in by_topic.values():
            assert c.message_encoding == "json"
            assert summary.schemas[c.schema_id].encoding == "jsonschema"
        scene_schema = summary.schemas[by_topic["/scene"].schema_id]
        assert scene_schema.name == "foxglove.SceneUpdate"
        assert json.loads(scene_schema.data) == SCENE_UPDATE_SCHEMA
        times = [m.log_time for _, c, m in reader.iter_messages(topics=["/metrics"])]
    assert times == [int(round(t * 1e9)) for t in result.t]


def test_scene_positions_and_edges(run):
    result, _, msgs = run
    for k, msg in enumerate(msgs["/scene"]):
        ent = msg["entities"][0]
        assert ent["frame_id"] == "world"
        ns = int(round(result.t[k] * 1e9))
        assert ent["timestamp"] == {"sec": ns // 10**9, "nsec": ns % 10**9}
        np.testing.assert_array_equal(scene_positions(msg), pad3(result.x[k]))
        for s in ent["spheres"]:
            assert s["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
            assert s["size"]["x"] == pytest.approx(0.3)
        (line,) = ent["lines"]
        assert line["type"] == 2  # LINE_LIST
        assert [tuple(e) for e in scene_edges(msg).tolist()] == pairs_within(result.x[k])
        # the indexed points are the robot positions: each segment joins two robots
        np.testing.assert_array_equal(
            np.array([[p[a] for a in "xyz"] for p in line["points"]]), pad3(result.x[k])
        )


def test_messages_conform_to_schemas(run):
    _, _, msgs = run
    for topic, schema in (("/scene", SCENE_UPDATE_SCHEMA), ("/metrics", METRICS_SCHEMA), ("/inputs", INPUTS_SCHEMA)):
        for msg in msgs[topic][:3]:
            conforms(msg, schema)


def test_metrics_and_inputs_values(run):
    result, _, msgs = run
    for k, (m, inp) in enumerate(zip(msgs["/metrics"], msgs["/inputs"])):
        assert m["step"] == k and m["t"] == result.t[k]
        assert m["lambda2"] == result.lambda2[k] and m["h"] == result.h[k]
        assert m["min_distance"] == result.min_distance[k]
        assert m["qp_status"] == result.qp_status[k] and m["slack"] == result.slack[k]
        assert m["locational_cost"] is None  # NaN for this task -> null
        assert m["n_edges"] == len(pairs_within(result.x[k]))
        np.testing.assert_array_equal(np.array(inp["u"]), result.u[k])
        np.testing.assert_array_equal(np.array(inp["u_des"]), result.u_des[k])


def fake_row(k: int, N: int = 5, dim: int = 2, nan: bool = False) -> dict:
    rng = np.random.default_rng(k)
    x = rng.uniform(0, 6, (N, dim))
    u = rng.normal(size=(N, dim))
    if nan:
        u[0, 0] = np.nan
    return {
        "t": 0.01 * k, "x": x, "u": u, "u_des": u + 0.1, "lambda2": np.nan if nan else 0.5, "h": 0.4,
        "min_distance": 1.0, "locational_cost": float("nan"), "qp_status": "relaxed", "slack": float("inf") if nan else 0.0,
        "n_constraints": 3, "n_active": 1, "qp_iterations": 7, "qp_solve_s": 1e-4, "edges_kept": 2, "degenerate": False,
    }  # fmt: skip


def test_never_nan_in_json(tmp_path):
    path = tmp_path / "nan.mcap"
    with McapLogger(path, R=R, dim=2) as log:
        log.on_step(0, fake_row(0, nan=True))
    msgs = read_mcap(path)
    m = msgs["/metrics"][0]
    assert m["lambda2"] is None and m["slack"] is None and m["locational_cost"] is None
    assert msgs["/inputs"][0]["u"][0][0] is None
    raw = [msg.data for _, _, msg in make_reader(open(path, "rb")).iter_messages()]
    assert all(b"NaN" not in d and b"Infinity" not in d for d in raw)


def test_scene_update_edges_match_radius():
    x = np.array([[0.0, 0.0], [R, 0.0], [R + 1e-9, 3.0], [20.0, 20.0]])
    msg = scene_update(x, R, 1_500_000_000)
    assert [tuple(e) for e in scene_edges(msg).tolist()] == pairs_within(x) == [(0, 1), (1, 2)]
    assert msg["entities"][0]["timestamp"] == {"sec": 1, "nsec": 500_000_000}


def test_edges_follow_positions(tmp_path):
    """Random layouts (varying edge sets): every logged edge list equals the pairs within R."""
    path = tmp_path / "edges.mcap"
    rows = [fake_row(k, N=7) for k in range(12)]
    with McapLogger(path, R=R, dim=2, flush_every=3) as log:
        for k, row in enumerate(rows):
            log.on_step(k, row)
    scenes = read_mcap(path)["/scene"]
    expected = [pairs_within(row["x"]) for row in rows]
    assert len({len(e) for e in expected}) > 1  # the edge set does change
    assert [[tuple(e) for e in scene_edges(m).tolist()] for m in scenes] == expected


@pytest.mark.parametrize("how", ["close_false", "exception"])
def test_failed_run_keeps_partial_name(tmp_path, how):
    path = tmp_path / "run.mcap"
    partial = tmp_path / "run.mcap.partial"
    if how == "close_false":
        log = McapLogger(path, R=R, dim=2)
        for k in range(3):
            log.on_step(k, fake_row(k))
        assert log.close(ok=False) == partial
    else:
        with pytest.raises(RuntimeError), McapLogger(path, R=R, dim=2) as log:
            for k in range(3):
                log.on_step(k, fake_row(k))
            raise RuntimeError("simulation failed")
    assert partial.exists() and not path.exists()
    with open(partial, "rb") as f:
        assert make_reader(f).get_summary() is not None  # finished properly, only not renamed
    assert [m["step"] for m in read_mcap(partial)["/metrics"]] == [0, 1, 2]


def test_flushed_prefix_readable_while_running(tmp_path):
    path = tmp_path / "live.mcap"
    log = McapLogger(path, R=R, dim=2, flush_every=4)
    for k in range(10):
        log.on_step(k, fake_row(k))
    # not finished: no footer yet, but 8 steps are flushed to the OS
    msgs = read_mcap(log.partial_path)
    n = len(msgs["/metrics"])
    assert 8 <= n <= 10
    assert [m["step"] for m in msgs["/metrics"]] == list(range(n))
    log.close(ok=True)
    assert len(read_mcap(path)["/metrics"]) == 10


@pytest.mark.parametrize("frac", [0.0, 0.01, 0.3, 0.6, 0.9, 0.999])
def test_truncated_file_gives_prefix(run, tmp_path, frac):
    result, path, full = run
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * frac)])
    msgs = read_mcap(cut)
    for topic in TOPICS:
        got = msgs.get(topic, [])
        assert got == full[topic][: len(got)], topic  # an exact prefix of the complete log


CHILD = r"""
import sys, time
import numpy as np
from conncbf.pipeline.mcaplog import McapLogger
path, n_steps = sys.argv[1], int(sys.argv[2])
log = McapLogger(path, R=4.0, dim=2, flush_every=5)
for k in range(n_steps):
    x = np.array([[0.0, 0.0], [1.0, 0.1 * k], [2.0, 0.0]])
    u = np.ones((3, 2))
    log.on_step(k, {"t": 0.1 * k, "x": x, "u": u, "u_des": u, "lambda2": 1.0, "h": 0.9,
                    "min_distance": 1.0, "locational_cost": float("nan"), "qp_status": "solved", "slack": 0.0})
print("ready", flush=True)
time.sleep(60)
"""


def test_sigkill_leaves_readable_prefix(tmp_path):
    path = tmp_path / "killed.mcap"
    partial = tmp_path / "killed.mcap.partial"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), "23"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env
    )
    watchdog = threading.Timer(30, proc.kill)
    watchdog.start()
    try:
        line = proc.stdout.readline()
        assert line.strip() == b"ready", proc.stderr.read().decode()
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        watchdog.cancel()
        proc.kill()
        proc.stdout.close()
        proc.stderr.close()
    assert partial.exists() and not path.exists()
    with open(partial, "rb") as f:  # no footer: the indexed reader cannot open it
        with pytest.raises(Exception):
            make_reader(f).get_summary()
    msgs = read_mcap(partial)
    metrics = msgs["/metrics"]
    # 20 steps were flushed (every 5); the 3 after the last flush may or may not have reached disk
    assert 20 <= len(metrics) <= 23
    assert [m["step"] for m in metrics] == list(range(len(metrics)))
    assert [m["t"] for m in metrics] == [0.1 * k for k in range(len(metrics))]
    for topic in TOPICS:
        assert abs(len(msgs[topic]) - len(metrics)) <= 1
    first = msgs["/scene"][0]
    np.testing.assert_array_equal(scene_positions(first)[:, :2], [[0, 0], [1, 0], [2, 0]])
    assert [tuple(e) for e in scene_edges(first).tolist()] == [(0, 1), (0, 2), (1, 2)]


def test_edges_within_kdtree_branch_matches_dense():
    from conncbf.pipeline.mcaplog import edges_within

    rng = np.random.default_rng(3)
    x = rng.uniform(0, 40, (450, 2))  # > 400 robots: kd-tree path
    i, j = np.triu_indices(450, 1)
    keep = np.sum((x[i] - x[j]) ** 2, axis=1) <= R * R
    np.testing.assert_array_equal(edges_within(x, R), np.stack([i[keep], j[keep]], axis=1))


@pytest.mark.parametrize("K", [23, 25])
def test_decimation_keeps_every_fifth_step_and_the_last(tmp_path, K):
    """hz=20 with dt = 0.01: every topic at steps 0, 5, 10, ... plus the last one, each message
    with its own step's data."""
    path = tmp_path / "dec.mcap"
    rows = [fake_row(k) for k in range(K)]
    with McapLogger(path, R=R, dim=2, hz=20.0) as log:
        for k, row in enumerate(rows):
            log.on_step(k, row)
    msgs = read_mcap(path)
    want = sorted(set(range(0, K, 5)) | {K - 1})
    assert [m["step"] for m in msgs["/metrics"]] == want
    assert [m["step"] for m in msgs["/inputs"]] == want
    assert len(msgs["/scene"]) == len(want)
    for msg, k in zip(msgs["/scene"], want):
        np.testing.assert_allclose(scene_positions(msg)[:, :2], rows[k]["x"])
        assert msg["entities"][0]["timestamp"]["nsec"] == int(round(rows[k]["t"] * 1e9)) % 1_000_000_000
    for msg, k in zip(msgs["/inputs"], want):
        np.testing.assert_allclose(msg["u"], rows[k]["u"])
    with pytest.raises(ValueError, match="hz"):
        McapLogger(tmp_path / "bad.mcap", R=R, dim=2, hz=-1.0)
