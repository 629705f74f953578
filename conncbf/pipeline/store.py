"""Run tables as Parquet files, written atomically.

:func:`write_run_tables` turns a :class:`~conncbf.core.sim.SimResult` into three long-format tables
(``steps``, ``robots``, ``distances``), built with vectorised NumPy and written with pyarrow
(zstd). Every file carries Parquet key-value metadata: ``conncbf.schema_version``,
``conncbf.table``, ``conncbf.columns`` (JSON ``{column: {"unit", "description"}}``, from
:data:`COLUMNS`) and the caller's keys (run id, config hash, ...).

The ``steps`` table is :data:`conncbf.core.record.STEP_FIELDS` (names, order, dtypes, units,
descriptions) after the ``step`` index column; nothing here lists its columns again.

Each file is written to a dot-named temporary file in the same directory, fsynced and
``os.replace``-d into place (:func:`~conncbf.pipeline.atomic.atomic_path`), so a glob such as
``runs/*/steps.parquet`` never sees a truncated file (Polars' ``scan_parquet`` over a glob fails
entirely on one bad file).

``python -m conncbf.pipeline.store --markdown`` prints the data dictionary as docs/data.md's tables.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from conncbf.core.record import ROBOT_FIELDS, STEP_FIELDS, Field
from conncbf.core.sim import SimResult
from conncbf.pipeline.atomic import atomic_path, atomic_write_bytes
from conncbf.pipeline.schema import COLUMNS, STEP_INDEX, STEPS_COLUMNS, TABLES, markdown_tables

SCHEMA_VERSION = "1"
#: Keys this module writes itself; caller metadata may not override them.
RESERVED_KEYS = ("conncbf.schema_version", "conncbf.table", "conncbf.columns", "conncbf.R",
                 "conncbf.distances_every")
COMPRESSION = "zstd"

_AXES = ("x", "y", "z")


#: Field.dtype -> Arrow type of the stored column
ARROW_TYPES: dict[str, pa.DataType] = {
    "float64": pa.float64(),
    "int32": pa.int32(),
    "bool": pa.bool_(),
    "str": pa.string(),
}


# --------------------------------------------------------------------------- tables


def axis_names(dim: int) -> list[str]:
    """``x, y, z`` for ``dim <= 3``, else ``x0, x1, ...`` (inputs get the same suffixes)."""
    return list(_AXES[:dim]) if dim <= 3 else [f"x{k}" for k in range(dim)]


def _input_names(dim: int, suffix: str) -> list[str]:
    if dim <= 3:
        return [f"u{a}{suffix}" for a in _AXES[:dim]]
    return [f"u{k}{suffix}" for k in range(dim)]


def _kv_metadata(table: str, columns: list[str], metadata: Mapping[str, str], extra: dict[str, str]) -> dict:
    bad = [k for k in metadata if k in RESERVED_KEYS]
    if bad:
        raise ValueError(f"metadata keys {bad} are reserved by conncbf.pipeline.store")
    spec = COLUMNS[table]
    cols = {}
    for c in columns:
        unit, desc = spec.get(c, ("", ""))
        cols[c] = {"unit": unit, "description": desc}
    kv = {str(k): str(v) for k, v in metadata.items()}
    kv.update(
        {
            "conncbf.schema_version": SCHEMA_VERSION,
            "conncbf.table": table,
            "conncbf.columns": json.dumps(cols, ensure_ascii=False),
            **extra,
        }
    )
    return {k.encode(): v.encode() for k, v in kv.items()}


def _column(f: Field, values: object, K: int) -> pa.Array:
    if f.dtype == "str":
        return pa.array([str(v) for v in np.asarray(values).reshape(K)], type=pa.string())
    return pa.array(np.asarray(values, dtype=np.dtype(f.dtype)).reshape(K), type=ARROW_TYPES[f.dtype])


def steps_table(result: SimResult | _Chunk, k0: int = 0) -> dict[str, pa.Array]:
    """The ``steps`` columns: ``step`` then one column per :data:`STEP_FIELDS` entry, read from
    the :class:`SimResult` attribute of the same name (``k0``: index of its first step)."""
    K = result.n_steps
    cols = {STEP_INDEX.name: _column(STEP_INDEX, np.arange(k0, k0 + K), K)}
    for f in STEP_FIELDS:
        cols[f.name] = _column(f, getattr(result, f.name), K)
    return cols


def robots_table(result: SimResult | _Chunk, k0: int = 0) -> dict[str, pa.Array]:
    x = np.asarray(result.x, dtype=np.float64)
    K, N, n = x.shape
    cols: dict[str, pa.Array] = {
        "step": pa.array(np.repeat(np.arange(k0, k0 + K, dtype=np.int32), N)),
        "t": pa.array(np.repeat(np.asarray(result.t, dtype=np.float64), N)),
        "robot": pa.array(np.tile(np.arange(N, dtype=np.int32), K)),
    }
    for arr, names in (
        (x, axis_names(n)),
        (np.asarray(result.u, dtype=np.float64), _input_names(n, "")),
        (np.asarray(result.u_des, dtype=np.float64), _input_names(n, "_des")),
    ):
        flat = arr.reshape(K * N, n)
        for d, name in enumerate(names):
            cols[name] = pa.array(np.ascontiguousarray(flat[:, d]))
    robot = getattr(result, "robot", None)
    if robot is not None:  # unicycles: heading, (v, ω), look-ahead point (core.record.ROBOT_FIELDS)
        flat = np.asarray(robot, dtype=np.float64).reshape(K * N, len(ROBOT_FIELDS))
        for d, (name, _unit, _desc) in enumerate(ROBOT_FIELDS):
            cols[name] = pa.array(np.ascontiguousarray(flat[:, d]))
    # each robot's estimate λ̂2,i and its error |λ̂2,i − λ2| (NaN without an estimator)
    lam_hat = np.asarray(result.lambda2_hat, dtype=np.float64).reshape(K, N)
    cols["lambda2_hat"] = pa.array(lam_hat.ravel())
    cols["lambda2_hat_error"] = pa.array(np.abs(lam_hat - np.asarray(result.lambda2, dtype=np.float64)[:, None]).ravel())
    return cols


#: default cap on ``distances.parquet`` rows (``output.distances_max_rows``; 0: every step)
DISTANCES_MAX_ROWS = 5_000_000


def distances_every(K: int, N: int, max_rows: int = DISTANCES_MAX_ROWS) -> int:
    """The step stride that keeps ``K`` steps × N(N-1)/2 pairs within ``max_rows`` (1: every step;
    ``max_rows <= 0``: no cap). The last step is always stored too."""
    P = N * (N - 1) // 2
    if max_rows <= 0 or max_rows >= K * P or P == 0:
        return 1
    return max(1, -(-K * P // max_rows))


def distances_table(result: SimResult | _Chunk, R: float, every: int = 1, k0: int = 0,
                    local: np.ndarray | None = None) -> dict[str, pa.Array]:
    """All pairwise distances at every ``every``-th step (and the last): the table is N(N-1)/2 rows
    per stored step, so at large N it is decimated in time (:func:`distances_every`). ``local``
    (indices into ``result``'s steps) overrides the selection; ``k0`` is the first step's index."""
    x_all = np.asarray(result.x, dtype=np.float64)
    ks = np.arange(x_all.shape[0])
    if local is not None:
        ks = np.asarray(local, dtype=np.int64)
        x = x_all[ks]
    elif every > 1:
        ks = np.unique(np.append(ks[::every], ks[-1]))
        x = x_all[ks]
    else:
        x = x_all
    K, N, _ = x.shape
    i, j = np.triu_indices(N, k=1)
    P = i.size
    d2: np.ndarray = np.zeros((K, i.size))
    for d in range(x.shape[2]):  # per component: ~4x faster than one (K, P, n) difference array
        xd = np.ascontiguousarray(x[:, :, d])
        diff = xd[:, i] - xd[:, j]
        d2 += diff * diff
    d2 = d2.reshape(-1)
    return {
        "step": pa.array(np.repeat((ks + k0).astype(np.int32), P)),
        "t": pa.array(np.repeat(np.asarray(result.t, dtype=np.float64)[ks], P)),
        "i": pa.array(np.tile(i.astype(np.int32), K)),
        "j": pa.array(np.tile(j.astype(np.int32), K)),
        "distance": pa.array(np.sqrt(d2)),
        "within_range": pa.array(d2 <= R * R),
    }


def _write_parquet(path: Path, cols: dict[str, pa.Array], table: str, metadata, extra=None) -> None:
    kv = _kv_metadata(table, list(cols), metadata, extra or {})
    tbl = pa.table(cols).replace_schema_metadata(kv)
    # Dictionary encoding only where values repeat (labels); on the long float tables it costs
    # time and makes the file larger (measured: distances 12.4 -> 11.9 MB, 2x faster without).
    dictionary = [c for c in cols if pa.types.is_string(tbl.schema.field(c).type)]
    with atomic_path(path) as tmp:
        pq.write_table(tbl, tmp, compression=COMPRESSION, use_dictionary=dictionary)


def write_run_tables(
    run_dir: str | os.PathLike,
    result: SimResult,
    metadata: Mapping[str, str] | None = None,
    *,
    distances: bool = True,
    distances_max_rows: int = DISTANCES_MAX_ROWS,
) -> dict[str, Path]:
    """Write ``steps.parquet``, ``robots.parquet`` and ``distances.parquet`` into ``run_dir``.

    Returns ``{table: path}``. ``metadata`` (e.g. ``run_id``, ``config_hash``) is copied into the
    Parquet key-value metadata of each file. ``R`` is taken from ``result.params["R"]``.
    ``distances.parquet`` holds every step while steps × pairs stays within ``distances_max_rows``
    (0: no cap), else every k-th step and the last (``conncbf.distances_every`` in its metadata).
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    metadata = dict(metadata or {})
    try:
        R = float(result.params["R"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError("result.params['R'] (the communication range) is required") from exc
    builders: dict[str, tuple[dict[str, pa.Array], dict[str, str]]] = {
        "steps": (steps_table(result), {}),
        "robots": (robots_table(result), {}),
    }
    if distances:  # optional: N(N-1)/2 rows per step dominate the I/O at large N
        x = np.asarray(result.x)
        every = distances_every(x.shape[0], x.shape[1], int(distances_max_rows))
        builders["distances"] = (distances_table(result, R, every),
                                 {"conncbf.R": repr(R), "conncbf.distances_every": str(every)})
    out: dict[str, Path] = {}
    for name, (cols, extra) in builders.items():
        path = run_dir / f"{name}.parquet"
        _write_parquet(path, cols, name, metadata, extra)
        out[name] = path
    return out


#: rows per row group of the final files (small stream chunks are coalesced up to this)
ROW_GROUP_ROWS = 1_000_000
#: stream chunks are at most this many rows per table (bounds the memory held for the tables)
CHUNK_ROWS = 1_000_000


class _Chunk:
    """The steps ``k0 .. k0 + n - 1`` of a run, shaped like the parts of a :class:`SimResult` the
    table builders read (``t, x, u, u_des`` and one array per STEP_FIELDS name)."""

    def __init__(self, recs: list) -> None:
        self.t = np.asarray([r.t for r in recs], dtype=np.float64)
        self.x = np.asarray([r.x for r in recs])
        self.u = np.asarray([r.u for r in recs])
        self.u_des = np.asarray([r.u_des for r in recs])
        self.robot = np.asarray([r.robot for r in recs]) if recs and recs[0].robot is not None else None
        N = self.x.shape[1] if self.x.ndim == 3 else 0
        self.lambda2_hat = np.asarray([r.lambda2_hat if r.lambda2_hat is not None else np.full(N, np.nan) for r in recs])
        for f in STEP_FIELDS:
            setattr(self, f.name, [getattr(r, f.name) for r in recs])
        self.lambda2 = [r.lambda2 for r in recs]  # (set above too; named for the robots table's error)
        self.n_steps = len(recs)


class TableStream:
    """The run tables written while the run goes: ``on_step(k, rec)`` buffers each
    :class:`~conncbf.core.record.StepRecord`; every ``chunk_steps`` steps (fewer when a chunk would
    exceed :data:`CHUNK_ROWS` rows) the chunk is written as one complete Parquet file
    ``<table>.parquet.partial/part-NNNNN.parquet``, so memory for the tables stays bounded and a
    killed run keeps a readable prefix (``pl.read_parquet("run/steps.parquet.partial/*.parquet")``).
    :meth:`close` merges the parts, in order, into ``<table>.parquet`` (atomically, row groups of up
    to :data:`ROW_GROUP_ROWS` rows) and removes them. The tables hold exactly the rows and values
    :func:`write_run_tables` writes from the finished :class:`SimResult`.
    """

    def __init__(self, run_dir: str | os.PathLike, R: float, n_robots: int, n_steps: int,
                 metadata: Mapping[str, str] | None = None, *, distances: bool = True,
                 distances_max_rows: int = DISTANCES_MAX_ROWS, chunk_steps: int = 500) -> None:
        self.run_dir = Path(run_dir)
        self.R = float(R)
        self.metadata = dict(metadata or {})
        self.tables = ["steps", "robots"] + (["distances"] if distances else [])
        self.every = distances_every(n_steps, n_robots, int(distances_max_rows)) if distances else 1
        P = n_robots * (n_robots - 1) // 2
        per_step = max(n_robots, P if distances else 1, 1)
        self.chunk_steps = max(1, min(int(chunk_steps), CHUNK_ROWS // per_step))
        self.extra = {"steps": {}, "robots": {},
                      "distances": {"conncbf.R": repr(self.R), "conncbf.distances_every": str(self.every)}}
        self._buf: list = []
        self._k0 = 0
        self._last: tuple[int, object] | None = None  # (k, rec) of the last step seen
        self._stored_last = False
        self._parts = 0
        for name in self.tables:
            d = self.partial_dir(name)
            if d.exists():
                shutil.rmtree(d)
            d.mkdir(parents=True)

    def partial_dir(self, name: str) -> Path:
        return self.run_dir / f"{name}.parquet.partial"

    def on_step(self, k: int, rec) -> None:
        self._buf.append(rec)
        self._last = (k, rec)
        if len(self._buf) >= self.chunk_steps:
            self._flush()

    def _write_part(self, name: str, cols: dict[str, pa.Array]) -> None:
        kv = _kv_metadata(name, list(cols), self.metadata, self.extra[name])
        tbl = pa.table(cols).replace_schema_metadata(kv)
        dictionary = [c for c in cols if pa.types.is_string(tbl.schema.field(c).type)]
        with atomic_path(self.partial_dir(name) / f"part-{self._parts:05d}.parquet") as tmp:
            pq.write_table(tbl, tmp, compression=COMPRESSION, use_dictionary=dictionary)

    def _flush(self, final: bool = False) -> None:
        if not self._buf:
            return
        chunk, k0 = _Chunk(self._buf), self._k0
        self._write_part("steps", steps_table(chunk, k0))
        self._write_part("robots", robots_table(chunk, k0))
        if "distances" in self.tables:
            local = [i for i in range(chunk.n_steps) if (k0 + i) % self.every == 0]
            if final and (k0 + chunk.n_steps - 1) % self.every != 0:
                local.append(chunk.n_steps - 1)  # the last step is always stored
            if local:
                self._write_part("distances", distances_table(chunk, self.R, 1, k0, np.asarray(local)))
        self._parts += 1
        self._k0 += chunk.n_steps
        self._buf = []

    def close(self) -> dict[str, Path]:
        """Write the last chunk, merge the parts into the final files; return ``{table: path}``."""
        if self._buf:
            self._flush(final=True)
        elif self._last is not None and "distances" in self.tables and self._last[0] % self.every != 0:
            self._buf = [self._last[1]]  # the last step, already in a part: only its distances
            self._k0 -= 1
            chunk, k0 = _Chunk(self._buf), self._k0
            self._write_part("distances", distances_table(chunk, self.R, 1, k0, np.asarray([0])))
            self._buf = []
        out = {}
        for name in self.tables:
            out[name] = self._merge(name)
        return out

    def _merge(self, name: str) -> Path:
        parts = sorted(self.partial_dir(name).glob("part-*.parquet"))
        path = self.run_dir / f"{name}.parquet"
        first = pq.read_schema(parts[0])
        dictionary = [f.name for f in first if pa.types.is_string(f.type)]
        with atomic_path(path) as tmp, pq.ParquetWriter(tmp, first, compression=COMPRESSION,
                                                         use_dictionary=dictionary) as w:
            pending: list[pa.Table] = []
            rows = 0
            for p in parts:
                t = pq.read_table(p, schema=first)
                pending.append(t)
                rows += t.num_rows
                if rows >= ROW_GROUP_ROWS:
                    w.write_table(pa.concat_tables(pending), row_group_size=ROW_GROUP_ROWS)
                    pending, rows = [], 0
            if pending:
                w.write_table(pa.concat_tables(pending), row_group_size=ROW_GROUP_ROWS)
        shutil.rmtree(self.partial_dir(name))
        return path


def table_path(run_dir: str | os.PathLike, name: str) -> Path:
    if name not in TABLES:
        raise ValueError(f"unknown table {name!r}; expected one of {', '.join(TABLES)}")
    return Path(run_dir) / f"{name}.parquet"


def read_table(run_dir: str | os.PathLike, name: str) -> pl.DataFrame:
    """Read one run table (``steps``, ``robots`` or ``distances``) as a Polars DataFrame."""
    return pl.read_parquet(table_path(run_dir, name))


def table_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The Parquet key-value metadata of ``path`` as ``str -> str`` (without ``ARROW:schema``).

    ``conncbf.columns`` is a JSON string: ``json.loads(md["conncbf.columns"])``.
    """
    kv = pq.read_metadata(path).metadata or {}
    return {k.decode(): v.decode() for k, v in kv.items() if k != b"ARROW:schema"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m conncbf.pipeline.store", description="The run tables' data dictionary.")
    ap.add_argument("--markdown", action="store_true", help="print the README's column tables")
    args = ap.parse_args(argv)
    if args.markdown:
        print(markdown_tables(), end="")
    else:
        print(json.dumps(COLUMNS, indent=2, ensure_ascii=False))
    return 0


__all__ = [
    "ARROW_TYPES",
    "COLUMNS",
    "SCHEMA_VERSION",
    "STEPS_COLUMNS",
    "STEP_INDEX",
    "TABLES",
    "TableStream",
    "atomic_path",
    "atomic_write_bytes",
    "axis_names",
    "markdown_tables",
    "read_table",
    "table_metadata",
    "table_path",
    "write_run_tables",
]


if __name__ == "__main__":
    raise SystemExit(main())
