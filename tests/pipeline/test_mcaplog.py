"""MCAP log: every message decoded by the maintained packages (foxglove-schemas-protobuf,
mcap-protobuf-support, mcap's reader, jsonschema), compared with a real simulation and with
independent numpy computations; crash recovery with a real SIGKILL."""

from __future__ import annotations

import calendar
import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from conncbf import FilterParams, SafetyFilter, make_task, simulate
from conncbf.core.record import STEP_FIELDS, StepRecord
from conncbf.core.sim import SimResult
from conncbf.pipeline.mcaplog import TOPICS, McapLogger, ns_from_iso, read_mcap, scene_update
from tests.helpers import REPO

R = 4.0
START = 1_765_000_000_123_456_789  # an epoch time in December 2025 (ns)


def circle4(dim: int) -> np.ndarray:
    """N = 4 on a circle of radius 2.7 (robot i at 2*pi*i/5); off-plane offsets in 3-D."""
    a = 2 * np.pi * np.arange(1, 5) / 5
    x = np.zeros((4, dim))
    x[:, 0], x[:, 1] = 2.7 * np.cos(a), 2.7 * np.sin(a)
    if dim == 3:
        x[:, 2] = [0.3, -0.2, 0.1, -0.4]
    return x


def logged_run(path: Path, dim: int) -> SimResult:
    logger = McapLogger(path, R=R, dim=dim, flush_every=5, start_ns=START)
    x0, task = circle4(dim), make_task("disgregative", R=R)
    result = simulate(x0, task, SafetyFilter("global", R, FilterParams(d_min=1.0)), dt=0.05, T=1.0, on_step=logger.on_step)
    assert logger.close(ok=True) == path
    return result


@pytest.fixture(scope="module", params=[2, 3], ids=["2d", "3d"])
def run(request, tmp_path_factory) -> tuple[SimResult, Path]:
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    return logged_run(path, request.param), path


def raw_messages(path: Path) -> list:
    """(channel, message) in file order, read by mcap's own indexed reader."""
    with open(path, "rb") as f:
        return [(c, m) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def pairs_within(x: np.ndarray, r: float = R) -> list[tuple[int, int]]:
    """All pairs i < j with ||x_i - x_j|| <= r, by a plain all-pairs numpy distance matrix."""
    d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    n = len(x)
    return [(i, j) for i in range(n) for j in range(i + 1, n) if d[i, j] <= r]


def pad3(x: np.ndarray) -> np.ndarray:
    out = np.zeros((x.shape[0], 3))
    out[:, : x.shape[1]] = x
    return out


def sphere_xyz(msg) -> np.ndarray:
    return np.array([[s.pose.position.x, s.pose.position.y, s.pose.position.z] for s in msg.entities[0].spheres])


def line_edges(msg) -> list[tuple[int, int]]:
    idx = list(msg.entities[0].lines[0].indices)
    return list(zip(idx[0::2], idx[1::2]))


# --------------------------------------------------------------------------- real run


def test_final_name_counts_and_channels(run):
    result, path = run
    assert path.exists() and not path.with_name(path.name + ".partial").exists()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == 3 * result.n_steps
    by_topic = {c.topic: c for c in summary.channels.values()}
    assert set(by_topic) == set(TOPICS)
    scene = by_topic["/scene"]
    assert scene.message_encoding == "protobuf"
    schema = summary.schemas[scene.schema_id]
    assert (schema.name, schema.encoding) == ("foxglove.SceneUpdate", "protobuf")
    files = {fd.name for fd in FileDescriptorSet.FromString(schema.data).file}
    assert SceneUpdate.DESCRIPTOR.file.name in files and "google/protobuf/timestamp.proto" in files
    for topic, name in (("/metrics", "conncbf.Metrics"), ("/inputs", "conncbf.Inputs")):
        c = by_topic[topic]
        assert c.message_encoding == "json"
        assert (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding) == (name, "jsonschema")


def test_scene_decoded_by_foxglove_package(run):
    """Positions equal the simulated x exactly; edges equal an all-pairs distance check."""
    result, path = run
    scenes = [m for c, m in raw_messages(path) if c.topic == "/scene"]
    assert len(scenes) == result.n_steps
    for k, raw in enumerate(scenes):
        msg = SceneUpdate.FromString(raw.data)
        (ent,) = msg.entities
        assert (ent.frame_id, ent.id) == ("world", "swarm")
        assert ent.timestamp.ToNanoseconds() == raw.log_time == START + round(result.t[k] * 1e9)
        np.testing.assert_array_equal(sphere_xyz(msg), pad3(result.x[k]))
        for s in ent.spheres:
            assert (s.pose.orientation.x, s.pose.orientation.y, s.pose.orientation.z, s.pose.orientation.w) == (
                0, 0, 0, 1
            )
            assert s.size.x == s.size.y == s.size.z == pytest.approx(0.3)
        (line,) = ent.lines
        assert line.type == LinePrimitive.LINE_LIST
        np.testing.assert_array_equal([[p.x, p.y, p.z] for p in line.points], pad3(result.x[k]))
        assert line_edges(msg) == pairs_within(result.x[k])
        meta = {kv.key: kv.value for kv in ent.metadata}
        assert meta == {"R": repr(R), "n_edges": str(len(pairs_within(result.x[k])))}


def test_scene_decoded_by_mcap_protobuf_factory(run):
    """The schema stored in the file alone (no generated classes) decodes the same message."""
    result, path = run
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [d for _, _, _, d in reader.iter_decoded_messages(topics=["/scene"])]
    assert len(decoded) == result.n_steps
    for k, msg in enumerate(decoded):
        assert type(msg).DESCRIPTOR.full_name == "foxglove.SceneUpdate"
        np.testing.assert_array_equal(sphere_xyz(msg), pad3(result.x[k]))
        assert line_edges(msg) == pairs_within(result.x[k])


def test_log_times_anchored_and_monotone(run):
    result, path = run
    msgs = raw_messages(path)
    times = [m.log_time for _, m in msgs]
    assert all(b >= a for a, b in itertools.pairwise(times)) and min(times) >= START
    for topic in TOPICS:
        got = [m.log_time for c, m in msgs if c.topic == topic]
        assert got == [START + round(t * 1e9) for t in result.t], topic
        assert [m.publish_time for c, m in msgs if c.topic == topic] == got
    with open(path, "rb") as f:
        (meta,) = [m for m in make_reader(f).iter_metadata() if m.name == "conncbf"]
    assert meta.metadata["start_ns"] == str(START) and float(meta.metadata["R"]) == R


def test_metrics_schema_follows_step_fields(run):
    _, path = run
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    (c,) = [c for c in summary.channels.values() if c.topic == "/metrics"]
    schema = json.loads(summary.schemas[c.schema_id].data)
    props = schema["properties"]
    assert list(props) == ["step", *[f.name for f in STEP_FIELDS], "n_edges"]
    expected_type = {"float64": "number", "int32": "integer", "bool": "boolean", "str": "string"}
    for f in STEP_FIELDS:
        want = expected_type[f.dtype]
        assert props[f.name]["type"] == ([want, "null"] if f.nullable else want), f.name
        assert f.description in props[f.name]["description"]
        if f.unit:
            assert f"[{f.unit}]" in props[f.name]["description"]
    assert props["locational_cost"]["type"] == ["number", "null"] and props["lambda2"]["type"] == "number"
    jsonschema.Draft202012Validator.check_schema(schema)


def test_metrics_and_inputs_values(run):
    result, path = run
    with open(path, "rb") as f:
        schemas = {c.topic: json.loads(s.data) for s, c, _ in make_reader(f).iter_messages(topics=["/metrics", "/inputs"])}
    msgs = read_mcap(path)
    assert len(msgs["/metrics"]) == len(msgs["/inputs"]) == result.n_steps
    for k, (m, inp) in enumerate(zip(msgs["/metrics"], msgs["/inputs"])):
        jsonschema.validate(m, schemas["/metrics"])
        jsonschema.validate(inp, schemas["/inputs"])
        assert m["step"] == k and m["t"] == result.t[k]
        for f in STEP_FIELDS:
            v = getattr(result, f.name)[k]
            if f.nullable and np.isnan(v):
                assert m[f.name] is None, f.name  # NaN -> null
            else:
                assert m[f.name] == v, f.name
        assert m["locational_cost"] is None  # NaN for this task -> null
        assert m["n_edges"] == len(pairs_within(result.x[k]))
        np.testing.assert_array_equal(np.array(inp["u"]), result.u[k])
        np.testing.assert_array_equal(np.array(inp["u_des"]), result.u_des[k])


def test_read_mcap_decodes_scene_as_protobuf(run):
    result, path = run
    scenes = read_mcap(path)["/scene"]
    assert len(scenes) == result.n_steps
    np.testing.assert_array_equal(sphere_xyz(scenes[-1]), pad3(result.x[-1]))


# --------------------------------------------------------------------------- synthetic records


def fake_rec(k: int, N: int = 5, dim: int = 2, **change) -> StepRecord:
    rng = np.random.default_rng(k)
    x = rng.uniform(0, 6, (N, dim))
    u = rng.normal(size=(N, dim))
    fields = dict(
        x=x, u=u, u_des=u + 0.1, edge_kept=np.ones(2, bool), t=0.01 * k, lambda2=0.5, h=0.4, min_distance=1.0,
        locational_cost=float("nan"), n_constraints=3, n_active=1, qp_status="relaxed", qp_iterations=7,
        qp_solve_s=1e-4, slack=0.0, edges_kept=2, degenerate=False,
    )  # fmt: skip
    fields.update(change)
    return StepRecord(**fields)


def test_nan_handling(tmp_path):
    path = tmp_path / "nan.mcap"
    u = np.ones((5, 2))
    u[0, 0] = np.nan
    u[1, 1] = np.inf
    with McapLogger(path, R=R, dim=2) as log:
        log.on_step(0, fake_rec(0, u=u, locational_cost=float("nan")))
    msgs = read_mcap(path)
    assert msgs["/metrics"][0]["locational_cost"] is None
    assert msgs["/inputs"][0]["u"][0][0] is None and msgs["/inputs"][0]["u"][1][1] is None
    assert msgs["/inputs"][0]["u"][0][1] == 1.0
    for c, m in raw_messages(path):
        if c.message_encoding == "json":
            assert b"NaN" not in m.data and b"Infinity" not in m.data
    # a NaN where STEP_FIELDS says "not nullable", or a non-finite position: one clear error
    for bad, match in ((dict(lambda2=float("nan")), "lambda2"), (dict(x=np.full((5, 2), np.nan)), "position")):
        log = McapLogger(tmp_path / "bad.mcap", R=R, dim=2)
        with pytest.raises(ValueError, match=match):
            log.on_step(0, fake_rec(0, **bad))
        log.close(ok=False)


def test_scene_update_edges_at_the_radius():
    x = np.array([[0.0, 0.0], [R, 0.0], [R + 1e-9, 3.0], [20.0, 20.0]])
    msg = SceneUpdate.FromString(scene_update(x, R, 1_500_000_000).SerializeToString())
    assert line_edges(msg) == pairs_within(x) == [(0, 1), (1, 2)]
    assert (msg.entities[0].timestamp.seconds, msg.entities[0].timestamp.nanos) == (1, 500_000_000)


def test_edges_follow_positions(tmp_path):
    """Random layouts (varying edge sets, a team size change): every logged edge list and position
    equals the independent check; the reused message carries nothing over between steps."""
    path = tmp_path / "edges.mcap"
    recs = [fake_rec(k, N=7 if k < 8 else 4) for k in range(12)]
    at_radius = np.array([[0.0, 0.0], [R, 0.0], [R + 1e-9, 3.0], [R + 1e-9, R]])  # d_01 = d_13 = R exactly
    recs.append(fake_rec(12, N=4, x=at_radius))
    with McapLogger(path, R=R, dim=2, flush_every=3) as log:
        for k, rec in enumerate(recs):
            log.on_step(k, rec)
    scenes = read_mcap(path)["/scene"]
    expected = [pairs_within(rec.x) for rec in recs]
    assert len({len(e) for e in expected}) > 1  # the edge set does change
    assert expected[-1] == [(0, 1), (1, 2), (1, 3), (2, 3)]
    assert [line_edges(m) for m in scenes] == expected
    for m, rec in zip(scenes, recs):
        np.testing.assert_array_equal(sphere_xyz(m), pad3(rec.x))


def test_default_start_is_creation_time(tmp_path):
    before = time.time_ns()
    log = McapLogger(tmp_path / "now.mcap", R=R, dim=2)
    after = time.time_ns()
    log.on_step(0, fake_rec(0))
    log.close()
    assert before <= log.start_ns <= after
    ((_, m),) = [cm for cm in raw_messages(tmp_path / "now.mcap") if cm[0].topic == "/metrics"]
    assert m.log_time == log.start_ns  # t = 0


def test_ns_from_iso():
    want = calendar.timegm((2026, 12, 14, 2, 35, 31)) * 10**9 + 678 * 10**6
    assert ns_from_iso("2026-12-14T02:35:31.678+00:00") == want
    assert ns_from_iso("2026-12-14T03:35:31.678+01:00") == want
    with pytest.raises(ValueError, match="offset"):
        ns_from_iso("2026-12-14T02:35:31")


def test_bad_arguments(tmp_path):
    for kw, match in ((dict(hz=-1.0), "hz"), (dict(flush_every=0), "flush_every"), (dict(start_ns=-5), "start_ns")):
        with pytest.raises(ValueError, match=match):
            McapLogger(tmp_path / "bad.mcap", R=R, dim=2, **kw)


@pytest.mark.parametrize("K", [23, 25])
def test_hz_cadence_keeps_every_fifth_step_and_the_last(tmp_path, K):
    """hz=20 with dt = 0.01: every topic at steps 0, 5, 10, ... plus the last one, each message
    with its own step's data."""
    path = tmp_path / "dec.mcap"
    recs = [fake_rec(k) for k in range(K)]
    with McapLogger(path, R=R, dim=2, hz=20.0, start_ns=START) as log:
        for k, rec in enumerate(recs):
            log.on_step(k, rec)
    msgs = read_mcap(path)
    want = sorted(set(range(0, K, 5)) | {K - 1})
    assert [m["step"] for m in msgs["/metrics"]] == want
    assert [m["step"] for m in msgs["/inputs"]] == want
    assert len(msgs["/scene"]) == len(want)
    for msg, k in zip(msgs["/scene"], want):
        np.testing.assert_array_equal(sphere_xyz(msg)[:, :2], recs[k].x)
        assert msg.entities[0].timestamp.ToNanoseconds() == START + round(recs[k].t * 1e9)
    for msg, k in zip(msgs["/inputs"], want):
        np.testing.assert_array_equal(msg["u"], recs[k].u)


# --------------------------------------------------------------------------- crash safety


@pytest.mark.parametrize("how", ["close_false", "exception"])
def test_failed_run_keeps_partial_name(tmp_path, how):
    path = tmp_path / "run.mcap"
    partial = tmp_path / "run.mcap.partial"
    if how == "close_false":
        log = McapLogger(path, R=R, dim=2)
        for k in range(3):
            log.on_step(k, fake_rec(k))
        assert log.close(ok=False) == partial
    else:
        with pytest.raises(RuntimeError), McapLogger(path, R=R, dim=2) as log:
            for k in range(3):
                log.on_step(k, fake_rec(k))
            raise RuntimeError("simulation failed")
    assert partial.exists() and not path.exists()
    with open(partial, "rb") as f:
        assert make_reader(f).get_summary() is not None  # finished properly, only not renamed
    assert [m["step"] for m in read_mcap(partial)["/metrics"]] == [0, 1, 2]
    with pytest.raises(RuntimeError, match="closed"):
        log.on_step(3, fake_rec(3))


def test_flushed_prefix_readable_while_running(tmp_path):
    path = tmp_path / "live.mcap"
    log = McapLogger(path, R=R, dim=2, flush_every=4)
    for k in range(10):
        log.on_step(k, fake_rec(k))
    # not finished: no footer yet, but 8 steps are flushed to the OS
    msgs = read_mcap(log.partial_path)
    n = len(msgs["/metrics"])
    assert 8 <= n <= 10
    assert [m["step"] for m in msgs["/metrics"]] == list(range(n))
    log.close(ok=True)
    assert len(read_mcap(path)["/metrics"]) == 10


@pytest.mark.parametrize("frac", [0.0, 0.01, 0.3, 0.6, 0.9, 0.999])
def test_truncated_file_gives_prefix(run, tmp_path, frac):
    _, path = run
    full = read_mcap(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * frac)])
    msgs = read_mcap(cut)
    for topic in TOPICS:
        got, want = msgs.get(topic, []), full[topic]
        if topic == "/scene":  # decoded classes differ between reads: compare the wire bytes
            got, want = [m.SerializeToString() for m in got], [m.SerializeToString() for m in want]
        assert got == want[: len(got)], topic  # an exact prefix of the complete log
    if frac >= 0.6:
        assert len(msgs["/metrics"]) >= 5  # at least the first flushed chunk


CHILD = r"""
import sys, time
import numpy as np
from conncbf.core.record import StepRecord
from conncbf.pipeline.mcaplog import McapLogger

from tests.helpers import REPO
path, n_steps = sys.argv[1], int(sys.argv[2])
log = McapLogger(path, R=4.0, dim=2, flush_every=5, start_ns=10**18)
for k in range(n_steps):
    x = np.array([[0.0, 0.0], [1.0, 0.1 * k], [2.0, 0.0]])
    u = np.ones((3, 2))
    log.on_step(k, StepRecord(x=x, u=u, u_des=u, edge_kept=np.ones(3, bool), t=0.1 * k, lambda2=1.0, h=0.9,
        min_distance=1.0, locational_cost=float("nan"), n_constraints=0, n_active=0, qp_status="off",
        qp_iterations=0, qp_solve_s=0.0, slack=0.0, edges_kept=3, degenerate=False))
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
    watchdog = threading.Timer(60, proc.kill)
    watchdog.start()
    try:
        line = proc.stdout.readline()
        assert line.strip() == b"ready", proc.stderr.read().decode()
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        watchdog.cancel()
        proc.kill()
        proc.stdout.close()
        proc.stderr.close()
    assert partial.exists() and not path.exists()
    with open(partial, "rb") as f, pytest.raises(McapError):  # no footer: the indexed reader fails
        make_reader(f).get_summary()
    msgs = read_mcap(partial)
    metrics = msgs["/metrics"]
    # 20 steps were flushed (every 5); the 3 after the last flush may or may not have reached disk
    assert 20 <= len(metrics) <= 23
    assert [m["step"] for m in metrics] == list(range(len(metrics)))
    assert [m["t"] for m in metrics] == [0.1 * k for k in range(len(metrics))]
    for topic in TOPICS:
        assert abs(len(msgs[topic]) - len(metrics)) <= 1
    for k, scene in enumerate(msgs["/scene"]):
        x = np.array([[0.0, 0.0], [1.0, 0.1 * k], [2.0, 0.0]])
        np.testing.assert_array_equal(sphere_xyz(scene)[:, :2], x)
        assert line_edges(scene) == pairs_within(x)
        assert scene.entities[0].timestamp.ToNanoseconds() == 10**18 + round(0.1 * k * 1e9)


def _rotate(q, v: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion q (x, y, z, w): v + 2w(u × v) + 2u × (u × v)."""
    u = np.array([q.x, q.y, q.z])
    return v + 2.0 * q.w * np.cross(u, v) + 2.0 * np.cross(u, np.cross(u, v))


def test_scene_draws_the_obstacles_in_every_message():
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from conncbf.core.obstacles import Obstacles

    obs = Obstacles.of(discs=[[1.0, 2.0, 0.5]], walls=[[0.0, 0.0, 3.0, 4.0, 0.2]])
    x = np.array([[5.0, 5.0], [6.0, 5.0]])
    msg = SceneUpdate.FromString(scene_update(x, 4.0, 123, obs).SerializeToString())
    ents = {e.id: e for e in msg.entities}
    assert set(ents) == {"obstacles", "swarm"}
    o = ents["obstacles"]
    assert o.timestamp.ToNanoseconds() == 123
    assert len(o.cylinders) == 3 and len(o.cubes) == 1  # the disc, the wall's two rounded ends, its body
    disc = o.cylinders[0]
    assert (disc.pose.position.x, disc.pose.position.y, disc.size.x) == (1.0, 2.0, 1.0)
    cube = o.cubes[0]
    assert (cube.pose.position.x, cube.pose.position.y) == pytest.approx((1.5, 2.0))
    assert (cube.size.x, cube.size.y) == pytest.approx((5.0, 0.2))  # length 5, thickness 0.2
    assert _rotate(cube.pose.orientation, np.array([1.0, 0.0, 0.0])) == pytest.approx([0.6, 0.8, 0.0])
    assert len(ents["swarm"].spheres) == 2
    assert "obstacles" not in {e.id for e in scene_update(x, 4.0, 0).entities}


def test_scene_obstacles_in_3d_lie_along_their_segment():
    from conncbf.core.obstacles import Obstacles

    obs = Obstacles.of(walls=[[0.0, 0.0, 0.0, 1.0, 2.0, 2.0, 0.4]], dim=3)
    msg = scene_update(np.array([[5.0, 5.0, 5.0], [6.0, 5.0, 5.0]]), 4.0, 0, obs)
    (o,) = [e for e in msg.entities if e.id == "obstacles"]
    assert len(o.spheres) == 2 and len(o.cylinders) == 1
    cyl = o.cylinders[0]
    assert cyl.size.z == pytest.approx(3.0) and cyl.size.x == pytest.approx(0.4)
    assert _rotate(cyl.pose.orientation, np.array([0.0, 0.0, 1.0])) == pytest.approx(np.array([1.0, 2.0, 2.0]) / 3.0)


def test_unicycle_scene_has_an_arrow_along_each_heading(tmp_path):
    """Arrows at the centres, yawed to the recorded heading: the quaternion's yaw, recovered with
    atan2(2wz, 1 − 2z²), is θ; spheres stay at the centres."""
    from conncbf.core.dynamics import Unicycle

    path = tmp_path / "uni.mcap"
    logger = McapLogger(path, R=R, dim=2, flush_every=5, start_ns=START)
    dyn = Unicycle(0.05, v_max=0.5, omega_max=4.0)
    x0 = Unicycle.from_points(circle4(2), np.array([0.1, 2.0, -1.0, 3.0]), 0.05)
    flt = SafetyFilter("global", R, FilterParams(d_min=1.0), dynamics=dyn)
    result = simulate(x0, make_task("disgregative", R=R), flt, dt=0.05, T=0.5, on_step=logger.on_step)
    logger.close(ok=True)
    scenes = read_mcap(path)["/scene"]
    assert len(scenes) == result.n_steps
    for k in (0, result.n_steps - 1):
        arrows = scenes[k].entities[0].arrows
        assert len(arrows) == 4
        yaw = [np.arctan2(2 * a.pose.orientation.w * a.pose.orientation.z, 1 - 2 * a.pose.orientation.z ** 2)
               for a in arrows]
        np.testing.assert_allclose(np.angle(np.exp(1j * (np.array(yaw) - result.robot[k, :, 0]))), 0, atol=1e-12)
        pos = np.array([[a.pose.position.x, a.pose.position.y] for a in arrows])
        np.testing.assert_allclose(pos, result.x[k], atol=1e-15)
        np.testing.assert_allclose(sphere_xyz(scenes[k])[:, :2], result.x[k], atol=1e-15)
