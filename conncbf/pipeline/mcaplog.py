"""MCAP log of a run, viewable in Foxglove / Lichtblick, that survives a killed writer.

:class:`McapLogger` is an ``on_step`` callback for :func:`conncbf.simulate`. Topics:

* ``/scene``   -- ``foxglove.SceneUpdate`` (protobuf, schema = the ``FileDescriptorSet`` of the
  maintained ``foxglove-schemas-protobuf`` package): one entity ``"swarm"`` in frame ``"world"``
  with the robots as ``spheres`` and the communication edges (pairs with ``d_ij <= R``, from
  :func:`conncbf.core.graph.edges`) as one ``LINE_LIST`` line primitive whose ``points`` are the
  robot positions and whose ``indices`` are the pairs ``[i0, j0, i1, j1, ...]``; unicycles
  (records with a heading) add one ``arrows`` primitive per robot at its centre, yawed to θ.
* ``/metrics`` -- ``conncbf.Metrics`` (JSON, schema encoding ``jsonschema``): ``step``, every
  field of :data:`conncbf.core.record.STEP_FIELDS` and ``n_edges``. The JSON Schema is generated
  from ``STEP_FIELDS`` (:func:`metrics_schema`); non-finite values of nullable fields are ``null``.
* ``/inputs``  -- ``conncbf.Inputs`` (JSON): ``u`` and ``u_des`` as one list per robot.

The two project messages stay JSON: they are flat records that Foxglove plots directly and any
JSON tool reads without generated code, and they cost a few microseconds per step.

Log time (and publish time, and the entity timestamp) is ``start_ns + round(t * 1e9)``: the
wall-clock epoch time of the run's start plus the simulated time, so a viewer shows the date of
the run. ``start_ns`` is stored in the ``conncbf`` metadata record.

Crash safety: the file is written as ``<path>.partial`` with small chunks and a
``writer.flush()`` every ``flush_every`` steps; ``close(ok=True)`` finishes it (summary + footer)
and renames it to ``<path>``. A process killed before ``finish()`` leaves a file without a
footer; :func:`read_mcap` then falls back to :class:`mcap.reader.NonSeekingReader`, which
recovers every complete chunk.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import struct
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Schema
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from conncbf.core.graph import edges
from conncbf.core.record import STEP_FIELDS, StepRecord

TOPICS = ("/scene", "/metrics", "/inputs")

ROBOT_COLOR = (0.12, 0.47, 0.71, 1.0)  # r, g, b, a
EDGE_COLOR = (0.2, 0.63, 0.17, 0.8)
ROBOT_SIZE = 0.3  # sphere diameter (m)
EDGE_THICKNESS = 0.04  # m
OBSTACLE_COLOR = (0.45, 0.45, 0.45, 0.9)
OBSTACLE_HEIGHT = 0.3  # m: the extrusion of 2-D obstacles
HEADING_COLOR = (0.85, 0.33, 0.1, 1.0)
HEADING_LENGTH = 0.3  # m: a unicycle's heading arrow (shaft + head)

# --------------------------------------------------------------------------- JSON schemas

_JSON_TYPE = {"float64": "number", "int32": "integer", "int64": "integer", "bool": "boolean", "str": "string"}


def metrics_schema() -> dict[str, Any]:
    """The ``/metrics`` JSON Schema, generated from :data:`STEP_FIELDS`.

    dtype -> JSON type (``float64`` number, ``int*`` integer, ``bool`` boolean, ``str`` string),
    ``description [unit]`` -> description, ``nullable`` -> ``[type, "null"]``. Two fields are
    added: ``step`` (the row index k) and ``n_edges`` (current pairs within R).
    """
    props: dict[str, Any] = {"step": {"type": "integer", "description": "step index k"}}
    for f in STEP_FIELDS:
        if f.dtype not in _JSON_TYPE:
            raise ValueError(f"STEP_FIELDS {f.name}: no JSON type for dtype {f.dtype!r}")
        jtype = _JSON_TYPE[f.dtype]
        unit = f" [{f.unit}]" if f.unit else ""
        props[f.name] = {"type": [jtype, "null"] if f.nullable else jtype, "description": f.description + unit}
    props["n_edges"] = {"type": "integer", "description": "current edges (pairs with d_ij <= R)"}
    return {
        "title": "conncbf.Metrics",
        "description": "Per-step scalars of the connectivity filter (conncbf.core.record.STEP_FIELDS)",
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": False,
    }


_VEC_LIST = {"type": "array", "items": {"type": "array", "items": {"type": ["number", "null"]}}}

INPUTS_SCHEMA: dict[str, Any] = {
    "title": "conncbf.Inputs",
    "description": "Applied and desired inputs, one list per robot [m/s]; null where non-finite",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "time t_k [s]"},
        "step": {"type": "integer", "description": "step index k"},
        "u": {**_VEC_LIST, "description": "applied (filtered) input per robot"},
        "u_des": {**_VEC_LIST, "description": "desired (task) input per robot"},
    },
    "required": ["t", "step", "u", "u_des"],
    "additionalProperties": False,
}


# --------------------------------------------------------------------------- JSON values


def _float_or_none(v: Any) -> float | None:
    f = float(v)
    return f if math.isfinite(f) else None


def _converter(name: str, dtype: str, nullable: bool) -> Callable[[Any], Any]:
    if dtype == "float64":
        if nullable:
            return _float_or_none

        def strict(v: Any) -> float:
            f = float(v)
            if not math.isfinite(f):
                raise ValueError(f"/metrics: {name} = {f} but STEP_FIELDS says it is not nullable")
            return f

        return strict
    return {"int32": int, "int64": int, "bool": bool, "str": str}[dtype]


_METRIC_CONVERTERS = tuple((f.name, _converter(f.name, f.dtype, f.nullable)) for f in STEP_FIELDS)


def _rows(a: np.ndarray) -> list:
    """``a.tolist()`` with non-finite entries replaced by ``None``."""
    a = np.asarray(a, dtype=float)
    if np.isfinite(a).all():
        return a.tolist()
    return np.where(np.isfinite(a), a, np.array(None, dtype=object)).tolist()


def _dumps(obj: Any) -> bytes:
    # allow_nan=False: a NaN that slipped through raises instead of writing invalid JSON
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


# --------------------------------------------------------------------------- foxglove.SceneUpdate


def _xyz(x: np.ndarray) -> np.ndarray:
    """(N, n) -> (N, 3): pad with zeros (2-D -> z = 0); keep the first 3 components above 3-D."""
    x = np.asarray(x, dtype=float)
    out = np.zeros((x.shape[0], 3))
    m = min(3, x.shape[1])
    out[:, :m] = x[:, :m]
    return out


def _obstacle_entity(ent: Any, obstacles: Any) -> None:
    """The static obstacles (:class:`~conncbf.core.obstacles.Obstacles`, capsules) as primitives of
    ``ent``: a disc is a cylinder of diameter 2r (2-D) or a sphere (3-D); a segment a cube of its
    length and width 2r rotated onto it (2-D) or a cylinder along it (3-D), with rounded ends
    (cylinders or spheres of diameter 2r at both ends). 2-D obstacles are extruded to
    :data:`OBSTACLE_HEIGHT`."""
    two_d = obstacles.dim == 2
    for a, b, r in zip(_xyz(obstacles.a), _xyz(obstacles.b), obstacles.r.tolist()):
        ends = [a] if np.allclose(a, b) else [a, b]
        for p in ends:
            prim = ent.cylinders.add() if two_d else ent.spheres.add()
            prim.pose.position.x, prim.pose.position.y, prim.pose.position.z = p.tolist()
            prim.pose.orientation.w = 1.0
            prim.size.x = prim.size.y = 2.0 * r
            prim.size.z = OBSTACLE_HEIGHT if two_d else 2.0 * r
            prim.color.r, prim.color.g, prim.color.b, prim.color.a = OBSTACLE_COLOR
        if len(ends) == 1:
            continue
        d = b - a
        L = float(np.linalg.norm(d))
        prim = ent.cubes.add() if two_d else ent.cylinders.add()
        prim.pose.position.x, prim.pose.position.y, prim.pose.position.z = (0.5 * (a + b)).tolist()
        if two_d:  # yaw onto the segment: the cube's x axis along it
            yaw = math.atan2(d[1], d[0])
            prim.pose.orientation.z, prim.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            prim.size.x, prim.size.y, prim.size.z = L, 2.0 * r, OBSTACLE_HEIGHT
        else:  # the cylinder's z axis onto the segment: rotate z about z × d by the angle between
            z = np.array([0.0, 0.0, 1.0])
            axis = np.cross(z, d / L)
            s, c = float(np.linalg.norm(axis)), float(d[2] / L)
            ang = math.atan2(s, c)
            axis = axis / s if s > 1e-12 else np.array([1.0, 0.0, 0.0])
            q = prim.pose.orientation
            q.x, q.y, q.z = (math.sin(ang / 2) * axis).tolist()
            q.w = math.cos(ang / 2)
            prim.size.x = prim.size.y = 2.0 * r
            prim.size.z = L
        prim.color.r, prim.color.g, prim.color.b, prim.color.a = OBSTACLE_COLOR


class _Scene:
    """One reusable ``SceneUpdate`` for N robots: each step only the positions, the edge indices
    and the timestamp change, so they are written into the same message objects (building the
    ~2N nested messages afresh costs ~6x more). The obstacles (if any) are a second entity,
    ``obstacles``, in every message, so a viewer that seeks shows them at any time."""

    def __init__(self, n_robots: int, R: float, obstacles: Any = None, oriented: bool = False) -> None:
        self.n = n_robots
        self.oriented = oriented
        self.msg = SceneUpdate()
        self._stamps = []
        if obstacles is not None and obstacles.m:
            obs = self.msg.entities.add(frame_id="world", id="obstacles")
            _obstacle_entity(obs, obstacles)
            self._stamps.append(obs.timestamp)
        ent = self.msg.entities.add(frame_id="world", id="swarm")
        ent.metadata.add(key="R", value=repr(float(R)))
        self._n_edges = ent.metadata.add(key="n_edges")
        self._stamp = ent.timestamp
        for _ in range(n_robots):
            s = ent.spheres.add()
            s.pose.orientation.w = 1.0
            s.size.x = s.size.y = s.size.z = ROBOT_SIZE
            s.color.r, s.color.g, s.color.b, s.color.a = ROBOT_COLOR
        line = ent.lines.add(type=LinePrimitive.LINE_LIST, thickness=EDGE_THICKNESS)
        line.pose.orientation.w = 1.0
        line.color.r, line.color.g, line.color.b, line.color.a = EDGE_COLOR
        for _ in range(n_robots):
            line.points.add()
        self._line = line
        self._pos = [(s.pose.position, p) for s, p in zip(ent.spheres, line.points)]
        self._arrows = []
        if oriented:  # unicycles: an arrow along each heading, at the robot's centre
            for _ in range(n_robots):
                a = ent.arrows.add(shaft_length=0.7 * HEADING_LENGTH, head_length=0.3 * HEADING_LENGTH,
                                   shaft_diameter=0.04, head_diameter=0.1)
                a.color.r, a.color.g, a.color.b, a.color.a = HEADING_COLOR
                self._arrows.append(a.pose)

    def fill(self, x: np.ndarray, E: np.ndarray, t_ns: int, theta: np.ndarray | None = None) -> SceneUpdate:
        """Write the positions ``x``, edges ``E``, time and (oriented scenes) headings ``theta``."""
        p = _xyz(x)
        if not np.isfinite(p).all():
            raise ValueError("/scene: non-finite robot position")
        for (a, b), (px, py, pz) in zip(self._pos, p.tolist()):
            a.x = b.x = px
            a.y = b.y = py
            a.z = b.z = pz
        del self._line.indices[:]
        self._line.indices.extend(np.asarray(E, dtype=np.int64).reshape(-1).tolist())
        if self._arrows:
            if theta is None or not np.isfinite(theta).all():
                raise ValueError("/scene: an oriented scene needs finite headings")
            for pose, (px, py, pz), th in zip(self._arrows, p.tolist(), np.asarray(theta, dtype=float).tolist()):
                pose.position.x, pose.position.y, pose.position.z = px, py, pz
                pose.orientation.z, pose.orientation.w = math.sin(0.5 * th), math.cos(0.5 * th)
        self._n_edges.value = str(len(E))
        self._stamp.FromNanoseconds(t_ns)
        for s in self._stamps:
            s.FromNanoseconds(t_ns)
        return self.msg


def scene_update(x: np.ndarray, R: float, t_ns: int, obstacles: Any = None) -> SceneUpdate:
    """The ``foxglove.SceneUpdate`` of positions ``x`` (N, n) at time ``t_ns`` (a new message),
    with the static ``obstacles`` (:class:`~conncbf.core.obstacles.Obstacles`, optional)."""
    x = np.asarray(x, dtype=float)
    return _Scene(x.shape[0], R, obstacles).fill(x, edges(x, R), t_ns)


# --------------------------------------------------------------------------- writer


def ns_from_iso(stamp: str) -> int:
    """Epoch nanoseconds of an ISO-8601 time with offset (e.g. a manifest's ``started``)."""
    d = _dt.datetime.fromisoformat(stamp)
    if d.tzinfo is None:
        raise ValueError(f"time without a UTC offset: {stamp!r}")
    return (d - _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC)) // _dt.timedelta(microseconds=1) * 1000


class McapLogger:
    """Stream a run to MCAP; use as ``simulate(..., on_step=logger.on_step)`` then ``close(ok)``.

    Also a context manager: ``with McapLogger(p, R, dim) as log: ...`` closes with
    ``ok = (no exception)``. ``start_ns`` (default: now) anchors log times to the wall clock.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        R: float,
        dim: int,
        flush_every: int = 50,
        *,
        chunk_size: int = 64 * 1024,
        metadata: dict[str, str] | None = None,
        hz: float = 0.0,
        start_ns: int | None = None,
        obstacles: Any = None,
    ) -> None:
        if flush_every < 1:
            raise ValueError("flush_every must be >= 1")
        if not hz >= 0:
            raise ValueError("hz must be >= 0 (0: every step)")
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        if self.start_ns < 0:
            raise ValueError("start_ns must be >= 0 (epoch nanoseconds)")
        # Steps are logged at most hz times per simulated second (0: every step), the last step
        # always; the Parquet tables hold every step in full either way.
        self.period = 1.0 / hz if hz > 0 else 0.0
        self._next_t = -math.inf
        self._pending: tuple[int, StepRecord] | None = None
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".partial")
        self.R = float(R)
        self.dim = int(dim)
        self.flush_every = int(flush_every)
        self.n_steps = 0
        self.closed = False
        self._ok = False
        self._scene: _Scene | None = None
        self.obstacles = obstacles
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.partial_path, "wb")  # noqa: SIM115 - kept open across steps, closed in close()
        try:
            w = self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
            w.start(profile="", library="conncbf")
            info = {"R": repr(self.R), "dim": str(self.dim), "hz": repr(float(hz)), "start_ns": str(self.start_ns)}
            info.update({str(k): str(v) for k, v in (metadata or {}).items()})
            w.add_metadata("conncbf", info)
            fds = build_file_descriptor_set(SceneUpdate).SerializeToString()
            s_scene = w.register_schema(SceneUpdate.DESCRIPTOR.full_name, "protobuf", fds)
            s_metrics = w.register_schema("conncbf.Metrics", "jsonschema", _dumps(metrics_schema()))
            s_inputs = w.register_schema("conncbf.Inputs", "jsonschema", _dumps(INPUTS_SCHEMA))
            self._ch = {
                "/scene": w.register_channel("/scene", "protobuf", s_scene),
                "/metrics": w.register_channel("/metrics", "json", s_metrics),
                "/inputs": w.register_channel("/inputs", "json", s_inputs),
            }
            w.flush()  # header, schemas and channels on disk before the first step
        except BaseException:
            self._file.close()
            raise

    def on_step(self, k: int, rec: StepRecord) -> None:
        """Log step ``k`` if it is due at ``output.mcap_hz`` (else keep it: the last step is
        always written); flush the chunk every ``flush_every`` steps."""
        if self.closed:
            raise RuntimeError("McapLogger is closed")
        t = float(rec.t)
        if t >= self._next_t - 1e-9 * max(1.0, abs(t)):
            self._log(k, rec)
            self._next_t = t + self.period if self._next_t == -math.inf else self._next_t + self.period
            self._pending = None
        else:
            self._pending = (k, rec)  # written at close if it turns out to be the last step
        self.n_steps += 1
        if self.n_steps % self.flush_every == 0:
            self._writer.flush()

    def _log(self, k: int, rec: StepRecord) -> None:
        """The three messages of step ``k``."""
        t = float(rec.t)
        t_ns = self.start_ns + round(t * 1e9)
        x = np.asarray(rec.x, dtype=float)
        E = edges(x, self.R)
        robot = getattr(rec, "robot", None)
        theta = None if robot is None else np.asarray(robot)[:, 0]  # ROBOT_FIELDS[0]: the heading
        if self._scene is None or self._scene.n != x.shape[0] or self._scene.oriented != (theta is not None):
            self._scene = _Scene(x.shape[0], self.R, self.obstacles, oriented=theta is not None)
        scene = self._scene.fill(x, E, t_ns, theta).SerializeToString()
        metrics: dict[str, Any] = {"step": int(k)}
        for name, conv in _METRIC_CONVERTERS:
            metrics[name] = conv(getattr(rec, name))
        metrics["n_edges"] = len(E)
        inputs = {"t": t, "step": int(k), "u": _rows(rec.u), "u_des": _rows(rec.u_des)}
        add = self._writer.add_message
        ch = self._ch
        add(ch["/scene"], log_time=t_ns, data=scene, publish_time=t_ns, sequence=k)
        add(ch["/metrics"], log_time=t_ns, data=_dumps(metrics), publish_time=t_ns, sequence=k)
        add(ch["/inputs"], log_time=t_ns, data=_dumps(inputs), publish_time=t_ns, sequence=k)

    def close(self, ok: bool = True) -> Path:
        """Finish the file (summary, footer), fsync, and rename it to ``path`` if ``ok``.

        Returns the final path (``path`` if ok, else ``<path>.partial``). Idempotent.
        """
        if self.closed:
            return self.path if self._ok else self.partial_path
        self.closed, self._ok = True, bool(ok)
        try:
            if self._pending is not None:  # the last step is always written
                self._log(*self._pending)
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
        if ok:
            os.replace(self.partial_path, self.path)
            return self.path
        return self.partial_path

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close(ok=exc_type is None)


# --------------------------------------------------------------------------- reader


class JsonDecoderFactory(DecoderFactory):
    """``json`` message encoding -> ``json.loads`` (mcap ships no JSON decoder)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        return json.loads if message_encoding == "json" else None


def decoder_factories() -> list[DecoderFactory]:
    """Decoders for every channel this logger writes (protobuf ``/scene``, JSON the rest)."""
    return [ProtobufDecoderFactory(), JsonDecoderFactory()]


_READ_ERRORS = (McapError, EOFError, ValueError, KeyError, struct.error)


def _collect(it: Iterable, out: list) -> None:
    for item in it:
        out.append((item.message.log_time, item.message.sequence, item.channel.topic, item.decoded_message))


def read_mcap(path: str | os.PathLike) -> dict[str, list[Any]]:
    """Decode every message: ``{topic: [message, ...]}`` in log-time order (``/scene``:
    ``foxglove.SceneUpdate`` objects, ``/metrics`` and ``/inputs``: dicts).

    A file without summary/footer (a killed writer, ``*.partial``) is read linearly with
    :class:`mcap.reader.NonSeekingReader`; the scan stops at the first incomplete record, so the
    result is the prefix of complete chunks.
    """
    raw: list = []
    with open(path, "rb") as f:
        try:
            reader = make_reader(f, decoder_factories=decoder_factories())
            if reader.get_summary() is None:
                raise McapError("no summary section")
            _collect(reader.iter_decoded_messages(log_time_order=True), raw)
        except _READ_ERRORS:
            raw.clear()
            f.seek(0)
            try:
                scan = NonSeekingReader(f, decoder_factories=decoder_factories())
                _collect(scan.iter_decoded_messages(log_time_order=False), raw)
            except _READ_ERRORS:
                pass  # truncated tail (a record cut short): keep the complete prefix
    raw.sort(key=lambda r: (r[0], r[1]))  # stable: file order within equal log times
    out: dict[str, list[Any]] = {}
    for _t, _seq, topic, msg in raw:
        out.setdefault(topic, []).append(msg)
    return out


__all__ = [
    "INPUTS_SCHEMA",
    "TOPICS",
    "JsonDecoderFactory",
    "McapLogger",
    "decoder_factories",
    "metrics_schema",
    "ns_from_iso",
    "read_mcap",
    "scene_update",
]
