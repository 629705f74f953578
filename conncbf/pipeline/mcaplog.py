"""MCAP log of a run, viewable in Foxglove / Lichtblick, that survives a killed writer.

:class:`McapLogger` is an ``on_step`` callback for :func:`conncbf.simulate`. Topics (JSON
messages, ``message_encoding="json"``, schemas with encoding ``jsonschema``):

* ``/scene``   -- ``foxglove.SceneUpdate``: one entity ``"swarm"`` in frame ``"world"`` with the
  robots as ``spheres`` and the communication edges (pairs with ``d_ij <= R``) as one
  ``LINE_LIST`` line primitive whose ``points`` are the robot positions and whose ``indices`` are
  the pairs ``[i0, j0, i1, j1, ...]`` (Foxglove's indexed form; it keeps messages O(N + E)).
* ``/metrics`` -- t, step, lambda2, h, min_distance, locational_cost, qp_status, slack, ...
* ``/inputs``  -- ``u`` and ``u_des`` as one list per robot.

Log time is ``t`` in integer nanoseconds. Non-finite floats are written as ``null`` (never NaN).

Crash safety: the file is written as ``<path>.partial`` with small chunks and a
``writer.flush()`` every ``flush_every`` steps; ``close(ok=True)`` finishes it (summary + footer)
and renames it to ``<path>``. A process killed before ``finish()`` leaves a file without a
footer; :func:`read_mcap` then falls back to a linear scan that recovers every complete chunk.

The ``foxglove.SceneUpdate`` JSON Schema below reproduces ``schemas/jsonschema/SceneUpdate.json``
of https://github.com/foxglove/schemas (MIT License, Copyright (c) Foxglove Technologies Inc.):
same titles, descriptions, types and nesting, with the repeated sub-schemas (``time``,
``foxglove.Pose``, ``foxglove.Color``, ...) built by small functions and expanded into the same
fully inlined document.
"""

from __future__ import annotations

import json
import math
import os
import string
import struct
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from conncbf.core.record import StepRecord

# --------------------------------------------------------------------------- foxglove.SceneUpdate

Schema = dict[str, Any]


def _num(description: str) -> Schema:
    return {"type": "number", "description": description}


def _time(description: str) -> Schema:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "description": description,
    }


def _duration(description: str) -> Schema:
    return {
        "type": "object",
        "title": "duration",
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "description": description,
    }


def _vector3(description: str) -> Schema:
    return {
        "title": "foxglove.Vector3",
        "description": description,
        "type": "object",
        "properties": {
            "x": _num("x coordinate length"),
            "y": _num("y coordinate length"),
            "z": _num("z coordinate length"),
        },
    }


def _quaternion() -> Schema:
    return {
        "title": "foxglove.Quaternion",
        "description": "Quaternion denoting orientation in 3D space",
        "type": "object",
        "properties": {
            "x": _num("x value"),
            "y": _num("y value"),
            "z": _num("z value"),
            "w": _num("w value"),
        },
    }


def _pose(description: str) -> Schema:
    return {
        "title": "foxglove.Pose",
        "description": description,
        "type": "object",
        "properties": {
            "position": _vector3("Point denoting position in 3D space"),
            "orientation": _quaternion(),
        },
    }


def _color(description: str) -> Schema:
    return {
        "title": "foxglove.Color",
        "description": description,
        "type": "object",
        "properties": {
            "r": _num("Red value between 0 and 1"),
            "g": _num("Green value between 0 and 1"),
            "b": _num("Blue value between 0 and 1"),
            "a": _num("Alpha value between 0 and 1"),
        },
    }


def _point3() -> Schema:
    return {
        "title": "foxglove.Point3",
        "description": "A point representing a position in 3D space",
        "type": "object",
        "properties": {
            "x": _num("x coordinate position"),
            "y": _num("y coordinate position"),
            "z": _num("z coordinate position"),
        },
    }


def _array(items: Schema, description: str) -> Schema:
    return {"type": "array", "items": items, "description": description}


def _primitive(title: str, description: str, properties: Schema) -> Schema:
    return {"title": title, "description": description, "type": "object", "properties": properties}


_INDICES = _array(
    {"type": "integer", "minimum": 0},
    "Indices into the `points` and `colors` attribute arrays, which can be used to avoid duplicating "
    "attribute data.\n\nIf omitted or empty, indexing will not be used. This default behavior is "
    "equivalent to specifying [0, 1, ..., N-1] for the indices (where N is the number of `points` "
    "provided).",
)


def _arrow() -> Schema:
    return _primitive(
        "foxglove.ArrowPrimitive",
        "A primitive representing an arrow",
        {
            "pose": _pose(
                "Position of the arrow's tail and orientation of the arrow. Identity orientation "
                "means the arrow points in the +x direction."
            ),
            "shaft_length": _num("Length of the arrow shaft"),
            "shaft_diameter": _num("Diameter of the arrow shaft"),
            "head_length": _num("Length of the arrow head"),
            "head_diameter": _num("Diameter of the arrow head"),
            "color": _color("Color of the arrow"),
        },
    )


def _cube() -> Schema:
    return _primitive(
        "foxglove.CubePrimitive",
        "A primitive representing a cube or rectangular prism",
        {
            "pose": _pose("Position of the center of the cube and orientation of the cube"),
            "size": _vector3("Size of the cube along each axis"),
            "color": _color("Color of the cube"),
        },
    )


def _sphere() -> Schema:
    return _primitive(
        "foxglove.SpherePrimitive",
        "A primitive representing a sphere or ellipsoid",
        {
            "pose": _pose("Position of the center of the sphere and orientation of the sphere"),
            "size": _vector3("Size (diameter) of the sphere along each axis"),
            "color": _color("Color of the sphere"),
        },
    )


def _cylinder() -> Schema:
    return _primitive(
        "foxglove.CylinderPrimitive",
        "A primitive representing a cylinder, elliptic cylinder, or truncated cone",
        {
            "pose": _pose(
                "Position of the center of the cylinder and orientation of the cylinder. The flat "
                "face(s) are perpendicular to the z-axis."
            ),
            "size": _vector3("Size of the cylinder's bounding box"),
            "bottom_scale": _num(
                "0-1, ratio of the diameter of the cylinder's bottom face (min z) to the bottom of the bounding box"
            ),
            "top_scale": _num(
                "0-1, ratio of the diameter of the cylinder's top face (max z) to the top of the bounding box"
            ),
            "color": _color("Color of the cylinder"),
        },
    )


def _line() -> Schema:
    return _primitive(
        "foxglove.LinePrimitive",
        "A primitive representing a series of points connected by lines",
        {
            "type": {
                "title": "foxglove.LineType",
                "description": "Drawing primitive to use for lines",
                "oneOf": [
                    {"title": "LINE_STRIP", "const": 0, "description": "Connected line segments: 0-1, 1-2, ..., (n-1)-n"},
                    {"title": "LINE_LOOP", "const": 1, "description": "Closed polygon: 0-1, 1-2, ..., (n-1)-n, n-0"},
                    {"title": "LINE_LIST", "const": 2, "description": "Individual line segments: 0-1, 2-3, 4-5, ..."},
                ],
            },
            "pose": _pose("Origin of lines relative to reference frame"),
            "thickness": _num("Line thickness"),
            "scale_invariant": {
                "type": "boolean",
                "description": "Indicates whether `thickness` is a fixed size in screen pixels (true), or "
                "specified in world coordinates and scales with distance from the camera (false)",
            },
            "points": _array(_point3(), "Points along the line"),
            "color": _color("Solid color to use for the whole line. One of `color` or `colors` must be provided."),
            "colors": _array(
                _color("A color in RGBA format"),
                "Per-point colors (if specified, must have the same length as `points`). One of `color` "
                "or `colors` must be provided.",
            ),
            "indices": _INDICES,
        },
    )


def _triangles() -> Schema:
    return _primitive(
        "foxglove.TriangleListPrimitive",
        "A primitive representing a set of triangles or a surface tiled by triangles",
        {
            "pose": _pose("Origin of triangles relative to reference frame"),
            "points": _array(
                _point3(), "Vertices to use for triangles, interpreted as a list of triples (0-1-2, 3-4-5, ...)"
            ),
            "color": _color("Solid color to use for the whole shape. One of `color` or `colors` must be provided."),
            "colors": _array(
                _color("A color in RGBA format"),
                "Per-vertex colors (if specified, must have the same length as `points`). One of `color` "
                "or `colors` must be provided.",
            ),
            "indices": _INDICES,
        },
    )


def _text() -> Schema:
    return _primitive(
        "foxglove.TextPrimitive",
        "A primitive representing a text label",
        {
            "pose": _pose(
                "Position of the center of the text box and orientation of the text. Identity "
                "orientation means the text is oriented in the xy-plane and flows from -x to +x."
            ),
            "billboard": {
                "type": "boolean",
                "description": "Whether the text should respect `pose.orientation` (false) or always face the camera (true)",
            },
            "font_size": _num("Font size (height of one line of text)"),
            "scale_invariant": {
                "type": "boolean",
                "description": "Indicates whether `font_size` is a fixed size in screen pixels (true), or "
                "specified in world coordinates and scales with distance from the camera (false)",
            },
            "color": _color("Color of the text"),
            "text": {"type": "string", "description": "Text"},
        },
    )


def _model() -> Schema:
    return _primitive(
        "foxglove.ModelPrimitive",
        "A primitive representing a 3D model file loaded from an external URL or embedded data",
        {
            "pose": _pose("Origin of model relative to reference frame"),
            "scale": _vector3("Scale factor to apply to the model along each axis"),
            "color": _color("Solid color to use for the whole model if `override_color` is true."),
            "override_color": {
                "type": "boolean",
                "description": "Whether to use the color specified in `color` instead of any materials "
                "embedded in the original model.",
            },
            "url": {
                "type": "string",
                "description": "URL pointing to model file. One of `url` or `data` should be provided.",
            },
            "media_type": {
                "type": "string",
                "description": "[Media type](https://developer.mozilla.org/en-US/docs/Web/HTTP/Basics_of_HTTP/MIME_types) "
                "of embedded model (e.g. `model/gltf-binary`). Required if `data` is provided instead of "
                "`url`. Overrides the inferred media type if `url` is provided.",
            },
            "data": {
                "type": "string",
                "contentEncoding": "base64",
                "description": "Embedded model. One of `url` or `data` should be provided. If `data` is "
                "provided, `media_type` must be set to indicate the type of the data.",
            },
        },
    )


def _deletion() -> Schema:
    return _primitive(
        "foxglove.SceneEntityDeletion",
        "Command to remove previously published entities",
        {
            "timestamp": _time(
                "Timestamp of the deletion. Only matching entities earlier than this timestamp will be deleted."
            ),
            "type": {
                "title": "foxglove.SceneEntityDeletionType",
                "description": "Type of deletion action to perform",
                "oneOf": [
                    {
                        "title": "MATCHING_ID",
                        "const": 0,
                        "description": "Delete the existing entity on the same topic that has the provided `id`",
                    },
                    {"title": "ALL", "const": 1, "description": "Delete all existing entities on the same topic"},
                ],
            },
            "id": {"type": "string", "description": "Identifier which must match if `type` is `MATCHING_ID`."},
        },
    )


def _entity() -> Schema:
    return _primitive(
        "foxglove.SceneEntity",
        "A visual element in a 3D scene. An entity may be composed of multiple primitives which all "
        "share the same frame of reference.",
        {
            "timestamp": _time("Timestamp of the entity"),
            "frame_id": {"type": "string", "description": "Frame of reference"},
            "id": {
                "type": "string",
                "description": "Identifier for the entity. A entity will replace any prior entity on the "
                "same topic with the same `id`.",
            },
            "lifetime": _duration(
                "Length of time (relative to `timestamp`) after which the entity should be automatically "
                "removed. Zero value indicates the entity should remain visible until it is replaced or deleted."
            ),
            "frame_locked": {
                "type": "boolean",
                "description": "Whether the entity should keep its location in the fixed frame (false) or "
                "follow the frame specified in `frame_id` as it moves relative to the fixed frame (true)",
            },
            "metadata": _array(
                _primitive(
                    "foxglove.KeyValuePair",
                    "A key with its associated value",
                    {
                        "key": {"type": "string", "description": "Key"},
                        "value": {"type": "string", "description": "Value"},
                    },
                ),
                "Additional user-provided metadata associated with the entity. Keys must be unique.",
            ),
            "arrows": _array(_arrow(), "Arrow primitives"),
            "cubes": _array(_cube(), "Cube primitives"),
            "spheres": _array(_sphere(), "Sphere primitives"),
            "cylinders": _array(_cylinder(), "Cylinder primitives"),
            "lines": _array(_line(), "Line primitives"),
            "triangles": _array(_triangles(), "Triangle list primitives"),
            "texts": _array(_text(), "Text primitives"),
            "models": _array(_model(), "Model primitives"),
        },
    )


def scene_update_schema() -> Schema:
    """A fresh copy of the ``foxglove.SceneUpdate`` JSON Schema."""
    return {
        "title": "foxglove.SceneUpdate",
        "description": "An update to the entities displayed in a 3D scene",
        "$comment": "Generated by https://github.com/foxglove/schemas",
        "type": "object",
        "properties": {
            "deletions": _array(_deletion(), "Scene entities to delete"),
            "entities": _array(_entity(), "Scene entities to add or replace"),
        },
    }


SCENE_UPDATE_SCHEMA: Schema = scene_update_schema()
SCENE_UPDATE_SCHEMA_BYTES: bytes = json.dumps(SCENE_UPDATE_SCHEMA).encode()


# --------------------------------------------------------------------------- small schemas

_NUM_OR_NULL = {"type": ["number", "null"]}

METRICS_SCHEMA: Schema = {
    "title": "conncbf.Metrics",
    "description": "Per-step figures of the connectivity filter",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "time (s)"},
        "step": {"type": "integer", "description": "step index k"},
        "lambda2": {**_NUM_OR_NULL, "description": "algebraic connectivity"},
        "h": {**_NUM_OR_NULL, "description": "connectivity CBF lambda2 - eps"},
        "min_distance": {**_NUM_OR_NULL, "description": "smallest pairwise distance (m)"},
        "locational_cost": {**_NUM_OR_NULL, "description": "coverage cost H; null unless coverage"},
        "qp_status": {"type": "string", "description": "QP outcome"},
        "slack": {**_NUM_OR_NULL, "description": "largest slack of relaxed rows"},
        "n_constraints": {"type": "integer", "description": "CBF rows in the QP"},
        "n_active": {"type": "integer", "description": "active rows at the solution"},
        "qp_iterations": {"type": "integer", "description": "solver iterations"},
        "qp_solve_s": {**_NUM_OR_NULL, "description": "QP solve time (s)"},
        "edges_kept": {"type": "integer", "description": "initial edges still within R"},
        "degenerate": {"type": "boolean", "description": "lambda2 (nearly) repeated"},
        "n_edges": {"type": "integer", "description": "current edges (pairs within R)"},
    },
    "required": ["t", "step", "lambda2", "h", "min_distance", "locational_cost", "qp_status", "slack"],
}

_VEC_LIST = {"type": "array", "items": {"type": "array", "items": _NUM_OR_NULL}}

INPUTS_SCHEMA: Schema = {
    "title": "conncbf.Inputs",
    "description": "Applied and desired inputs, one list per robot (m/s)",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "time (s)"},
        "step": {"type": "integer", "description": "step index k"},
        "u": {**_VEC_LIST, "description": "applied (filtered) input per robot"},
        "u_des": {**_VEC_LIST, "description": "desired (task) input per robot"},
    },
    "required": ["t", "u", "u_des"],
}

TOPICS = ("/scene", "/metrics", "/inputs")

ROBOT_COLOR = {"r": 0.12, "g": 0.47, "b": 0.71, "a": 1.0}
EDGE_COLOR = {"r": 0.2, "g": 0.63, "b": 0.17, "a": 0.8}
ROBOT_SIZE = 0.3
EDGE_THICKNESS = 0.04
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


# --------------------------------------------------------------------------- helpers


def _jnum(v: Any) -> float | None:
    """A JSON-safe float: ``None`` for NaN/inf/None."""
    if v is None:
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def _rows(a: np.ndarray) -> list:
    """``a.tolist()`` with non-finite entries replaced by ``None``."""
    a = np.asarray(a, dtype=float)
    if np.all(np.isfinite(a)):
        return a.tolist()
    return np.where(np.isfinite(a), a, None).tolist()


def _xyz(x: np.ndarray) -> np.ndarray:
    """(N, n) -> (N, 3): pad with zeros (2-D -> z = 0); keep the first 3 components above 3-D."""
    x = np.asarray(x, dtype=float)
    out = np.zeros((x.shape[0], 3))
    m = min(3, x.shape[1])
    out[:, :m] = x[:, :m]
    return out


def edges_within(x: np.ndarray, R: float) -> np.ndarray:
    """Unordered pairs ``(i, j)``, ``i < j``, with ``||x_i - x_j||² <= R²``, as an (E, 2) array."""
    x = np.asarray(x, dtype=float)
    N = x.shape[0]
    if N <= 400:
        diff = x[:, None, :] - x[None, :, :]
        near = np.einsum("ijk,ijk->ij", diff, diff) <= R * R
        return np.argwhere(np.triu(near, 1))  # row-major: sorted (i, j), i < j
    from scipy.spatial import cKDTree

    pairs = cKDTree(x).query_pairs(R, output_type="ndarray")
    if pairs.size:
        pairs = np.sort(pairs, axis=1)
        d = x[pairs[:, 0]] - x[pairs[:, 1]]
        pairs = pairs[np.einsum("pk,pk->p", d, d) <= R * R]
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    return pairs.reshape(-1, 2)


def _template(obj: dict, slots: dict[str, str]) -> str:
    """``json.dumps(obj)`` with each string value ``"@NAME@"`` replaced by ``slots[NAME]``."""
    text = json.dumps(obj, separators=(",", ":"))
    for name, repl in slots.items():
        text = text.replace(f'"@{name}@"', repl)
    return text


_POS = {"x": "@X@", "y": "@Y@", "z": "@Z@"}
_XYZ_SLOTS = {"X": "%s", "Y": "%s", "Z": "%s"}  # filled with repr(float)
_SPHERE_TPL = _template(
    {
        "pose": {"position": _POS, "orientation": _IDENTITY},
        "size": {"x": ROBOT_SIZE, "y": ROBOT_SIZE, "z": ROBOT_SIZE},
        "color": ROBOT_COLOR,
    },
    _XYZ_SLOTS,
)
_POINT_TPL = _template(_POS, _XYZ_SLOTS)
_SCENE_SKELETON = {
    "deletions": [],
    "entities": [
        {
            "timestamp": {"sec": "@SEC@", "nsec": "@NSEC@"},
            "frame_id": "world",
            "id": "swarm",
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False,
            "metadata": [{"key": "R", "value": "@RVAL@"}, {"key": "n_edges", "value": "@NEDGES@"}],
            "arrows": [],
            "cubes": [],
            "spheres": "@SPHERES@",
            "cylinders": [],
            "lines": [
                {
                    "type": 2,  # LINE_LIST: segments indices[0]-indices[1], indices[2]-indices[3], ...
                    "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY},
                    "thickness": EDGE_THICKNESS,
                    "scale_invariant": False,
                    "points": "@POINTS@",
                    "color": EDGE_COLOR,
                    "colors": [],
                    "indices": "@INDICES@",
                }
            ],
            "triangles": [],
            "texts": [],
            "models": [],
        }
    ],
}

_SCENE_TPL = string.Template(
    _template(
        _SCENE_SKELETON,
        {k: "$" + k.lower() for k in ("SEC", "NSEC", "SPHERES", "POINTS", "INDICES")}
        | {"RVAL": '"$rval"', "NEDGES": '"$nedges"'},
    )
)


def scene_update_json(x: np.ndarray, R: float, t_ns: int, edges: np.ndarray | None = None) -> bytes:
    """The ``foxglove.SceneUpdate`` message for positions ``x`` (N, n) at log time ``t_ns``, as JSON.

    Filled into a pre-serialised template (the generic ``json.dumps`` of the nested dicts costs
    ~5x more). ``edges`` defaults to :func:`edges_within` ``(x, R)``.
    """
    p = _xyz(x)
    if not np.all(np.isfinite(p)):
        raise ValueError("non-finite robot position: cannot be written as JSON")
    E = edges_within(x, R) if edges is None else np.asarray(edges, dtype=int).reshape(-1, 2)
    pts = [(repr(a), repr(b), repr(c)) for a, b, c in p.tolist()]  # repr(float) is JSON's float text
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    text = _SCENE_TPL.substitute(
        sec=sec,
        nsec=nsec,
        rval=repr(float(R)),
        nedges=len(E),
        spheres="[" + ",".join([_SPHERE_TPL % q for q in pts]) + "]",
        points="[" + ",".join([_POINT_TPL % q for q in pts]) + "]",
        indices="[" + ",".join(map(str, E.reshape(-1).tolist())) + "]",
    )
    return text.encode()


def scene_update(x: np.ndarray, R: float, t_ns: int) -> dict:
    """:func:`scene_update_json` decoded: the message as a dict."""
    return json.loads(scene_update_json(x, R, t_ns))


def scene_edges(msg: dict) -> np.ndarray:
    """The (E, 2) edge list of a ``/scene`` message written by :class:`McapLogger`."""
    idx = msg["entities"][0]["lines"][0]["indices"]
    return np.asarray(idx, dtype=int).reshape(-1, 2)


def scene_positions(msg: dict) -> np.ndarray:
    """The (N, 3) sphere centres of a ``/scene`` message."""
    sph = msg["entities"][0]["spheres"]
    return np.array([[s["pose"]["position"][k] for k in "xyz"] for s in sph], dtype=float).reshape(-1, 3)


def _dumps(obj: Any) -> bytes:
    # allow_nan=False: a NaN that slipped through raises instead of writing invalid JSON
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


# --------------------------------------------------------------------------- writer


class McapLogger:
    """Stream a run to MCAP; use as ``simulate(..., on_step=logger.on_step)`` then ``close(ok)``.

    Also a context manager: ``with McapLogger(p, R, dim) as log: ...`` closes with
    ``ok = (no exception)``.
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
    ) -> None:
        if flush_every < 1:
            raise ValueError("flush_every must be >= 1")
        if not hz >= 0:
            raise ValueError("hz must be >= 0 (0: every step)")
        # Steps are logged at most hz times per simulated second (0: every step), the last step
        # always; the Parquet tables hold every step in full either way.
        self.period = 1.0 / hz if hz > 0 else 0.0
        self._next_t = -math.inf
        self._pending: tuple[int, dict] | None = None
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".partial")
        self.R = float(R)
        self.dim = int(dim)
        self.flush_every = int(flush_every)
        self.n_steps = 0
        self.closed = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.partial_path, "wb")
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
            self._writer.start(profile="", library="conncbf")
            info = {"R": repr(self.R), "dim": str(self.dim), "hz": repr(float(hz))}
            info.update({str(k): str(v) for k, v in (metadata or {}).items()})
            self._writer.add_metadata("conncbf", info)
            enc = "jsonschema"
            s_scene = self._writer.register_schema("foxglove.SceneUpdate", enc, SCENE_UPDATE_SCHEMA_BYTES)
            s_metrics = self._writer.register_schema("conncbf.Metrics", enc, json.dumps(METRICS_SCHEMA).encode())
            s_inputs = self._writer.register_schema("conncbf.Inputs", enc, json.dumps(INPUTS_SCHEMA).encode())
            self._ch = {
                "/scene": self._writer.register_channel("/scene", "json", s_scene),
                "/metrics": self._writer.register_channel("/metrics", "json", s_metrics),
                "/inputs": self._writer.register_channel("/inputs", "json", s_inputs),
            }
            self._writer.flush()  # header, schemas and channels on disk before the first step
        except BaseException:
            self._file.close()
            raise

    def _add(self, topic: str, t_ns: int, obj: dict, seq: int) -> None:
        self._writer.add_message(self._ch[topic], log_time=t_ns, data=_dumps(obj), publish_time=t_ns, sequence=seq)

    def on_step(self, k: int, rec: StepRecord | dict) -> None:
        if self.closed:
            raise RuntimeError("McapLogger is closed")
        row = rec if isinstance(rec, dict) else {**rec.scalars(), "x": rec.x, "u": rec.u, "u_des": rec.u_des}
        t = float(row["t"])
        if t >= self._next_t - 1e-9 * max(1.0, abs(t)):
            self._log(k, row)
            self._next_t = t + self.period if self._next_t == -math.inf else self._next_t + self.period
            self._pending = None
        else:
            self._pending = (k, row)  # written at close if it turns out to be the last step
        self.n_steps += 1
        if self.n_steps % self.flush_every == 0:
            self._writer.flush()

    def _log(self, k: int, row: dict) -> None:
        """The three messages of step ``k``."""
        t = float(row["t"])
        t_ns = int(round(t * 1e9))
        x = np.asarray(row["x"], dtype=float)
        E = edges_within(x, self.R)
        metrics = {
            "t": t,
            "step": int(k),
            "lambda2": _jnum(row.get("lambda2")),
            "h": _jnum(row.get("h")),
            "min_distance": _jnum(row.get("min_distance")),
            "locational_cost": _jnum(row.get("locational_cost")),
            "qp_status": str(row.get("qp_status", "")),
            "slack": _jnum(row.get("slack")),
            "n_edges": len(E),
        }
        for key in ("n_constraints", "n_active", "qp_iterations", "edges_kept"):
            if key in row:
                metrics[key] = int(row[key])
        if "qp_solve_s" in row:
            metrics["qp_solve_s"] = _jnum(row["qp_solve_s"])
        if "degenerate" in row:
            metrics["degenerate"] = bool(row["degenerate"])
        inputs = {"t": t, "step": int(k), "u": _rows(row["u"]), "u_des": _rows(row["u_des"])}
        scene = scene_update_json(x, self.R, t_ns, E)
        self._writer.add_message(self._ch["/scene"], log_time=t_ns, data=scene, publish_time=t_ns, sequence=k)
        self._add("/metrics", t_ns, metrics, k)
        self._add("/inputs", t_ns, inputs, k)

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

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)


# --------------------------------------------------------------------------- reader


def _collect(it, out: list) -> None:
    for _schema, channel, message in it:
        if channel.message_encoding == "json":
            out.append((message.log_time, message.sequence, channel.topic, message.data))


def read_mcap(path: str | os.PathLike) -> dict[str, list[dict]]:
    """Decode every JSON message: ``{topic: [message, ...]}`` in log-time order.

    A file without summary/footer (a killed writer, ``*.partial``) is read linearly with
    :class:`mcap.reader.NonSeekingReader`; the scan stops at the first incomplete record, so the
    result is the prefix of complete chunks.
    """
    raw: list = []
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            if reader.get_summary() is None:
                raise McapError("no summary section")
            _collect(reader.iter_messages(log_time_order=True), raw)
        except (McapError, EOFError, ValueError, KeyError, struct.error):
            raw.clear()
            f.seek(0)
            try:
                _collect(NonSeekingReader(f).iter_messages(log_time_order=False), raw)
            except (McapError, EOFError, ValueError, KeyError, struct.error):
                pass  # truncated tail (a record cut short): keep the complete prefix
    raw.sort(key=lambda r: (r[0], r[1]))  # stable: file order within equal log times
    out: dict[str, list[dict]] = {}
    for _t, _seq, topic, data in raw:
        out.setdefault(topic, []).append(json.loads(data))
    return out


__all__ = [
    "INPUTS_SCHEMA",
    "METRICS_SCHEMA",
    "SCENE_UPDATE_SCHEMA",
    "SCENE_UPDATE_SCHEMA_BYTES",
    "TOPICS",
    "McapLogger",
    "edges_within",
    "read_mcap",
    "scene_edges",
    "scene_positions",
    "scene_update",
    "scene_update_json",
    "scene_update_schema",
]
