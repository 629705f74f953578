"""The run catalog: every run under a results root, read from its files with Polars.

* :func:`find_runs` -- run directories (those holding a ``manifest.json``), skipping dot-dirs:
  the one run discovery of the package (CLI, catalog, report).
* :func:`catalog`   -- one row per run: task, controller, N, seed, status, metrics, wall time.
* :func:`load`      -- a LazyFrame of every completed run's steps with its parameters as columns;
  the step columns and their types are :data:`STEPS_SCHEMA` (from
  :data:`conncbf.core.record.STEP_FIELDS`).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import polars as pl

from conncbf.errors import ConnCBFError
from conncbf.pipeline.manifest import MANIFEST, read_manifest, run_status
from conncbf.pipeline.schema import STEPS_COLUMNS

#: Field.dtype -> Polars type
POLARS_TYPES: dict[str, Any] = {"float64": pl.Float64, "int32": pl.Int32, "bool": pl.Boolean, "str": pl.String}
#: The per-step columns :func:`load` returns (besides ``run`` and :data:`PARAMS`), in file order.
STEPS_SCHEMA: dict[str, Any] = {f.name: POLARS_TYPES[f.dtype] for f in STEPS_COLUMNS}
#: Default results root: where a bare sweep or run id is looked up.
RESULTS = Path("results")

#: catalog column -> path in the manifest
COLUMNS: dict[str, tuple[str, ...]] = {
    "experiment": ("config", "experiment"),
    "task": ("config", "task", "name"),
    "controller": ("config", "controller", "name"),
    "n": ("config", "robots", "n"),
    "dim": ("config", "robots", "dim"),
    "R": ("config", "robots", "R"),
    "dynamics": ("config", "robots", "dynamics"),
    "seed": ("config", "seed"),
    "eps": ("config", "filter", "eps"),
    "d_min": ("config", "filter", "d_min"),
    "alpha": ("config", "filter", "alpha"),
    "gain": ("config", "filter", "gain"),
    "dt": ("config", "sim", "dt"),
    "T": ("config", "sim", "T"),
    "steps": ("steps",),
    "min_lambda2": ("summary", "min_lambda2"),
    "min_distance": ("summary", "min_distance"),
    "final_H": ("summary", "final_H"),
    "min_lambda2_centres": ("summary", "min_lambda2_centres"),
    "limit_violations": ("summary", "limit_violations"),
    "disconnect_time": ("summary", "disconnect_time"),
    "time_to_enter_C": ("summary", "time_to_enter_C"),
    "max_slack": ("summary", "max_slack"),
    "deadlock_time": ("summary", "deadlock_time"),
    "verdict_ok": ("summary", "verdict", "ok"),
    "h_held": ("summary", "verdict", "h_held"),
    "starts_in_C": ("summary", "verdict", "starts_in_C"),
    "d_min_held": ("summary", "verdict", "d_min_held"),
    "relaxed_steps": ("summary", "verdict", "relaxed_steps"),
    "solver_failures": ("summary", "verdict", "solver_failures"),
    "guarantee_lost": ("summary", "guarantee", "lost"),  # RunMetrics.guarantee (None before it existed)
    "wall_s": ("wall_s",),
    "config_hash": ("config_hash",),
    "error": ("error",),
}
SCHEMA: dict[str, Any] = {
    "run": pl.String,
    "status": pl.String,
    "experiment": pl.String,
    "task": pl.String,
    "controller": pl.String,
    "n": pl.Int64,
    "dim": pl.Int64,
    "R": pl.Float64,
    "dynamics": pl.String,
    "seed": pl.Int64,
    "eps": pl.Float64,
    "d_min": pl.Float64,
    "alpha": pl.String,
    "gain": pl.Float64,
    "dt": pl.Float64,
    "T": pl.Float64,
    "steps": pl.Int64,
    "min_lambda2": pl.Float64,
    "min_distance": pl.Float64,
    "final_H": pl.Float64,
    "min_lambda2_centres": pl.Float64,
    "limit_violations": pl.Int64,
    "disconnect_time": pl.Float64,
    "time_to_enter_C": pl.Float64,
    "max_slack": pl.Float64,
    "deadlock_time": pl.Float64,
    "verdict_ok": pl.Boolean,
    "h_held": pl.Boolean,
    "starts_in_C": pl.Boolean,
    "d_min_held": pl.Boolean,
    "relaxed_steps": pl.Int64,
    "solver_failures": pl.Int64,
    "guarantee_lost": pl.Boolean,
    "wall_s": pl.Float64,
    "config_hash": pl.String,
    "error": pl.String,
    "path": pl.String,
}
#: parameters attached to every step row by :func:`load`
PARAMS = ("experiment", "task", "controller", "n", "dim", "R", "dynamics", "seed", "eps", "d_min", "alpha", "gain", "dt", "T")


def _get(d: Any, path: tuple[str, ...]) -> Any:
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def resolve_root(path: Path | str, results: Path | str = RESULTS) -> Path:
    """``path`` itself if it exists, else ``results / path`` (a bare sweep or run id, as the CLI
    accepts them); raises :class:`ConnCBFError` naming both places when neither exists."""
    p = Path(path)
    if p.exists():
        return p
    alt = Path(results) / p
    if not p.is_absolute() and alt.exists():
        return alt
    raise ConnCBFError(f"{p}: no such run, sweep or results directory (also looked in {Path(results)})")


def find_runs(path: Path | str, results: Path | str = RESULTS) -> list[Path]:
    """The run directories (holding a ``manifest.json``) at or below ``path``, sorted.

    ``path`` is a results root, a sweep folder, a run folder (then ``[path]``) or a bare sweep /
    run id looked up under ``results`` (default ``results``). Folders whose name starts with ``.``
    (temporary or hidden) are skipped. A missing path raises :class:`ConnCBFError`; a path with
    no run gives ``[]``. The returned paths are ``path``-relative as given (not resolved).
    """
    root = resolve_root(path, results)
    if (root / MANIFEST).is_file():
        return [root]
    out = []
    for p in root.rglob(MANIFEST):
        rel = p.relative_to(root).parts
        if any(part.startswith(".") for part in rel[:-1]) or not p.is_file():
            continue
        out.append(p.parent)
    return sorted(out)


def run_row(run_dir: Path, root: Path) -> dict[str, Any]:
    try:
        m = read_manifest(run_dir)
    except ConnCBFError as e:
        return {"run": str(run_dir.relative_to(root)), "status": "corrupt", "error": str(e), "path": str(run_dir)}
    assert m is not None
    row: dict[str, Any] = {"run": str(run_dir.relative_to(root)) if run_dir != root else run_dir.name}
    row["status"], problem = run_status(m, run_dir)
    for col, path in COLUMNS.items():
        row[col] = _get(m, path)
    if problem:
        row["error"] = problem
    row["path"] = str(run_dir)
    return row


def catalog(root: Path | str, where: Iterable[str] = (), results: Path | str = RESULTS) -> pl.DataFrame:
    """One row per run under ``root`` (a results root, sweep folder, run folder, or a bare sweep /
    run id under ``results``).

    ``where`` filters ``KEY OP VALUE`` with OP one of ``= == != > < >= <=`` (``==`` is ``=``) and KEY a catalog column
    (:data:`SCHEMA`) or a dotted config key (``robots.n``; a group such as ``controller`` compares
    its ``name``). Numbers compare as numbers; ``> < >= <=`` need a number. A KEY that is neither a
    column nor a config key of any run raises :class:`ConnCBFError` naming it (never a silent
    empty result); a run without the value matches nothing but ``KEY=null``.
    """
    root = resolve_root(root, results)
    filters = [_parse_where(w) for w in where]
    rows = []
    configs = []
    for d in find_runs(root):
        row = run_row(d, root)
        try:
            cfg = (read_manifest(d) or {}).get("config") or {}
        except ConnCBFError:  # a corrupt manifest has no config: it matches no config key
            cfg = {}
        if not isinstance(cfg, dict):  # nor has a config that is not a mapping
            cfg = {}
        configs.append(cfg)
        rows.append(row)
    if filters:
        known = set(SCHEMA) | set().union(*(_config_keys(c) for c in configs)) if configs else set(SCHEMA)
        for k, _, _ in filters:
            if k not in known:
                raise ConnCBFError(
                    f"--where {k}: unknown key (not a catalog column nor a config key of any run here; "
                    f"columns: {', '.join(c for c in SCHEMA if c != 'path')})"
                )
        rows = [r for r, c in zip(rows, configs) if all(_match(r, c, k, op, v) for k, op, v in filters)]
    data = {c: [r.get(c) for r in rows] for c in SCHEMA}
    return pl.DataFrame(data, schema=SCHEMA, strict=False)


#: the comparison operators of ``--where``, longest first (so ``>=`` is not read as ``>``);
#: ``==`` is ``=`` (what Python and Polars users type)
OPERATORS = ("==", ">=", "<=", "!=", "=", ">", "<")


def _parse_where(w: str) -> tuple[str, str, str]:
    """``KEY OP VALUE`` -> (key, op, value); the first operator in the string splits it."""
    best: tuple[int, str] | None = None
    for op in OPERATORS:
        i = w.find(op)
        if i > 0 and (best is None or i < best[0] or (i == best[0] and len(op) > len(best[1]))):
            best = (i, op)
    if best is None:
        raise ConnCBFError(
            f"--where {w!r}: expected KEY OP VALUE with OP one of {' '.join(OPERATORS)}, "
            "e.g. controller=global, robots.n>=8 or min_lambda2<0.1"
        )
    i, op = best
    k, v = w[:i].strip(), w[i + len(op):].strip()
    if not k:
        raise ConnCBFError(f"--where {w!r}: missing KEY before {op}")
    if v[:1] in ("=", "<", ">", "!"):  # `n=>8`, `n=<8`, `n<>8`: an operator that is not one
        bad = op + v[:1]
        meant = {"=>": ">=", "=<": "<=", "<>": "!=", "><": "!="}.get(bad)
        hint = f"; did you mean {k}{meant}{v[1:]}?" if meant else ""
        raise ConnCBFError(f"--where {w!r}: {bad} is not an operator (OP is one of {' '.join(OPERATORS)}){hint}")
    return k, "=" if op == "==" else op, v


def _config_keys(cfg: dict, prefix: str = "") -> set[str]:
    out: set[str] = set()
    for k, v in cfg.items():
        if prefix == "" and k == "output":
            continue
        out.add(prefix + k)
        if isinstance(v, dict):
            out |= _config_keys(v, f"{prefix}{k}.")
    return out


def _norm(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def _match(row: dict, cfg: dict, key: str, op: str, value: str) -> bool:
    if key in row and key in SCHEMA:
        got = row[key]
    else:
        got = _get(cfg, tuple(key.split(".")))
        if isinstance(got, dict) and "name" in got:
            got = got["name"]
    if value in ("null", "None") and op in ("=", "!="):
        return (got is None) == (op == "=")
    if got is None:  # the run has no such value: it matches no comparison
        return False
    a, b = _num(got), _num(value)
    if op in ("=", "!="):
        eq = (a == b) if a is not None and b is not None else _norm(got) == value or str(got) == value
        return eq if op == "=" else not eq
    if a is None or b is None:
        raise ConnCBFError(f"--where {key}{op}{value}: {op} needs numbers ({key} is {got!r})")
    return {">": a > b, "<": a < b, ">=": a >= b, "<=": a <= b}[op]


def resolve_run(ref: str, root: Path | str) -> Path:
    """A run given as a path, or as its id/path relative to ``root``."""
    for cand in (Path(ref), Path(root) / ref):
        if (cand / MANIFEST).exists():
            return cand
    raise ConnCBFError(f"{ref}: no run there (looked for {MANIFEST} in {ref} and {Path(root) / ref})")


def load(root: Path | str = "results", where: Iterable[str] = ()) -> pl.LazyFrame:
    """Every completed run's ``steps.parquet`` under ``root``, with the run's parameters as columns.

    >>> import conncbf
    >>> df = conncbf.load("results").filter(pl.col("controller") == "global").collect()
    """
    cat = catalog(root, where)
    for bad in cat.filter(pl.col("status") == "corrupt").iter_rows(named=True):
        warnings.warn(f"skipping corrupt run {bad['run']}: {bad['error']}", stacklevel=2)
    cat = cat.filter(pl.col("status") == "completed")
    frames = []
    for row in cat.iter_rows(named=True):
        p = Path(row["path"]) / "steps.parquet"
        if not p.exists():
            continue
        lits = [pl.lit(row["run"], dtype=pl.String).alias("run")]
        lits += [pl.lit(row[c], dtype=SCHEMA[c]).alias(c) for c in PARAMS]
        present = pl.read_parquet_schema(p)
        typed = {c: t for c, t in STEPS_SCHEMA.items() if c in present and present[c] != t}
        frames.append(pl.scan_parquet(p).cast(pl.Schema(typed)).with_columns(lits))
    if not frames:
        raise ConnCBFError(f"{root}: no completed run")
    return pl.concat(frames, how="diagonal_relaxed")
