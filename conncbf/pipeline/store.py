"""Run tables as Parquet files, written atomically.

:func:`write_run_tables` turns a :class:`~conncbf.core.sim.SimResult` into three long-format tables
(``steps``, ``robots``, ``distances``), built with vectorised NumPy and written with pyarrow
(zstd). Every file carries Parquet key-value metadata: ``conncbf.schema_version``,
``conncbf.table``, ``conncbf.columns`` (JSON ``{column: {"unit", "description"}}``, from
:data:`COLUMNS`) and the caller's keys (run id, config hash, ...).

Each file is written to a dot-named temporary file in the same directory, fsynced and
``os.replace``-d into place (:func:`atomic_path`), so a glob such as ``runs/*/steps.parquet`` never
sees a truncated file (Polars' ``scan_parquet`` over a glob fails entirely on one bad file).
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from conncbf.core.sim import SimResult

SCHEMA_VERSION = "1"
TABLES = ("steps", "robots", "distances")
#: Keys this module writes itself; caller metadata may not override them.
RESERVED_KEYS = ("conncbf.schema_version", "conncbf.table", "conncbf.columns", "conncbf.R")
COMPRESSION = "zstd"

_AXES = ("x", "y", "z")

#: The data dictionary: table -> {column: (unit, description)}. ``""`` = no unit (index, count,
#: flag, label); ``"1"`` = dimensionless. Columns marked "3-D only" exist when ``dim == 3``.
COLUMNS: dict[str, dict[str, tuple[str, str]]] = {
    "steps": {
        "step": ("", "step index k = 0..K (k = 0 is the initial state)"),
        "t": ("s", "time t_k = k*dt"),
        "lambda2": ("1", "algebraic connectivity (Fiedler value) of the weighted graph at t_k"),
        "h": ("1", "connectivity CBF h = lambda2 - eps"),
        "min_distance": ("m", "smallest pairwise robot distance"),
        "locational_cost": ("m^2", "coverage cost H(x) (density-weighted); NaN unless the task is coverage"),
        "n_constraints": ("", "CBF rows in the QP (0 without a filter)"),
        "n_active": ("", "active QP rows at the solution"),
        "qp_status": ("", "solved | closed_form | relaxed | infeasible | failed | off"),
        "qp_iterations": ("", "solver iterations"),
        "qp_solve_s": ("s", "QP solve time (wall clock)"),
        "slack": ("row units", "largest slack of the relaxed connectivity/local rows (0 unless relaxed)"),
        "edges_kept": ("", "initial edges still within R"),
        "degenerate": ("", "lambda2 (nearly) repeated: its gradient is not unique"),
    },
    "robots": {
        "step": ("", "step index k"),
        "t": ("s", "time t_k"),
        "robot": ("", "robot index i = 0..N-1"),
        "x": ("m", "position, x component"),
        "y": ("m", "position, y component"),
        "z": ("m", "position, z component (3-D only)"),
        "ux": ("m/s", "applied (filtered) input, x component"),
        "uy": ("m/s", "applied (filtered) input, y component"),
        "uz": ("m/s", "applied (filtered) input, z component (3-D only)"),
        "ux_des": ("m/s", "desired (task) input, x component"),
        "uy_des": ("m/s", "desired (task) input, y component"),
        "uz_des": ("m/s", "desired (task) input, z component (3-D only)"),
    },
    "distances": {
        "step": ("", "step index k"),
        "t": ("s", "time t_k"),
        "i": ("", "first robot of the unordered pair (i < j)"),
        "j": ("", "second robot of the unordered pair"),
        "distance": ("m", "Euclidean distance ||x_i - x_j||"),
        "within_range": ("", "communication edge: distance <= R (tested as d^2 <= R^2, like the simulator)"),
    },
}


# --------------------------------------------------------------------------- atomic writes


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success fsync it and ``os.replace`` it onto ``path``.

    The temporary name starts with ``.`` (``.<name>.tmp-<hex>``) so globs skip it. If the body
    raises, the temporary file is deleted and ``path`` is left untouched. The body must create
    the file.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{secrets.token_hex(6)}")
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)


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


def steps_table(result: SimResult) -> dict[str, pa.Array]:
    K = result.n_steps
    return {
        "step": pa.array(np.arange(K, dtype=np.int32)),
        "t": pa.array(np.asarray(result.t, dtype=np.float64)),
        "lambda2": pa.array(np.asarray(result.lambda2, dtype=np.float64)),
        "h": pa.array(np.asarray(result.h, dtype=np.float64)),
        "min_distance": pa.array(np.asarray(result.min_distance, dtype=np.float64)),
        "locational_cost": pa.array(np.asarray(result.locational_cost, dtype=np.float64)),
        "n_constraints": pa.array(np.asarray(result.n_constraints, dtype=np.int32)),
        "n_active": pa.array(np.asarray(result.n_active, dtype=np.int32)),
        "qp_status": pa.array([str(s) for s in result.qp_status], type=pa.string()),
        "qp_iterations": pa.array(np.asarray(result.qp_iterations, dtype=np.int32)),
        "qp_solve_s": pa.array(np.asarray(result.qp_solve_s, dtype=np.float64)),
        "slack": pa.array(np.asarray(result.slack, dtype=np.float64)),
        "edges_kept": pa.array(np.asarray(result.edges_kept, dtype=np.int32).reshape(K)),
        "degenerate": pa.array(np.asarray(result.degenerate, dtype=bool)),
    }


def robots_table(result: SimResult) -> dict[str, pa.Array]:
    x = np.asarray(result.x, dtype=np.float64)
    K, N, n = x.shape
    cols: dict[str, pa.Array] = {
        "step": pa.array(np.repeat(np.arange(K, dtype=np.int32), N)),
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
    return cols


def distances_table(result: SimResult, R: float) -> dict[str, pa.Array]:
    x = np.asarray(result.x, dtype=np.float64)
    K, N, _ = x.shape
    i, j = np.triu_indices(N, k=1)
    P = i.size
    d2 = np.zeros((K, i.size))
    for d in range(x.shape[2]):  # per component: ~4x faster than one (K, P, n) difference array
        xd = np.ascontiguousarray(x[:, :, d])
        diff = xd[:, i] - xd[:, j]
        d2 += diff * diff
    d2 = d2.reshape(-1)
    return {
        "step": pa.array(np.repeat(np.arange(K, dtype=np.int32), P)),
        "t": pa.array(np.repeat(np.asarray(result.t, dtype=np.float64), P)),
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
) -> dict[str, Path]:
    """Write ``steps.parquet``, ``robots.parquet`` and ``distances.parquet`` into ``run_dir``.

    Returns ``{table: path}``. ``metadata`` (e.g. ``run_id``, ``config_hash``) is copied into the
    Parquet key-value metadata of each file. ``R`` is taken from ``result.params["R"]``.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    metadata = dict(metadata or {})
    try:
        R = float(result.params["R"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError("result.params['R'] (the communication range) is required") from exc
    builders = {
        "steps": (steps_table(result), {}),
        "robots": (robots_table(result), {}),
    }
    if distances:  # optional: N(N-1)/2 rows per step dominate the I/O at large N
        builders["distances"] = (distances_table(result, R), {"conncbf.R": repr(R)})
    out: dict[str, Path] = {}
    for name, (cols, extra) in builders.items():
        path = run_dir / f"{name}.parquet"
        _write_parquet(path, cols, name, metadata, extra)
        out[name] = path
    return out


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


__all__ = [
    "COLUMNS",
    "SCHEMA_VERSION",
    "TABLES",
    "atomic_path",
    "atomic_write_bytes",
    "axis_names",
    "read_table",
    "table_metadata",
    "table_path",
    "write_run_tables",
]
