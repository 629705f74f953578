"""Everything a report writes goes through here: atomic writes (:mod:`conncbf.pipeline.atomic`: a
reader never sees half a file), the two CSV writers and the
report folder's record of its own outputs.

A report folder holds one report. :func:`record` writes ``.conncbf-report.json`` listing every file
the report wrote (paths relative to the folder); the next report into that folder first removes
exactly those files (:func:`clear_previous`) -- never a file it did not write, so a user's own
files beside the report stay. A folder holding stored runs is refused (:func:`check_output_dir`).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from conncbf.errors import ConnCBFError
from conncbf.pipeline.atomic import atomic_write_bytes

RECORD = ".conncbf-report.json"


def _atomic(path: Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)
    return path


def write_text(path: Path, text: str) -> Path:
    return _atomic(path, text.encode())


def write_columns(path: Path, header: Sequence[str], columns: Sequence[np.ndarray]) -> Path:
    """Numeric columns as CSV with a header row (``%.10g``; NaN written ``nan``, which pgfplots skips)."""
    arr = np.column_stack([np.asarray(c, dtype=float) for c in columns]) if columns else np.zeros((0, 0))
    buf = io.StringIO()
    np.savetxt(buf, arr, fmt="%.10g", delimiter=",", header=",".join(header), comments="")
    return write_text(path, buf.getvalue())


def write_rows(path: Path, rows: Iterable[dict[str, Any]], columns: Sequence[str] | None = None) -> Path:
    """Dict rows as CSV: ``columns`` (default: every key, in first-seen order); None written empty,
    NaN as ``NaN`` (what Polars reads as a float), numbers at full precision."""
    rows = list(rows)
    cols = list(columns or [])
    if columns is None:
        for r in rows:
            cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _cell(r.get(k)) for k in cols})
    return write_text(path, buf.getvalue())


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        if math.isnan(v):
            return "NaN"
        mant, e, exp = repr(v).partition("e")
        return f"{mant}e{int(exp)}" if e else mant  # 1e-9, as Polars writes it (repr: 1e-09)
    return v


def save_figure(fig: Any, path: Path) -> Path:
    """A matplotlib ``Figure`` as PNG, atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return _atomic(path, buf.getvalue())


def check_output_dir(out: Path) -> None:
    """Refuse (one line) an output folder that is a file or holds stored runs."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConnCBFError(f"{out}: the report output is a file, not a folder")
    marks = ("manifest.json", "sweep.json", "*/manifest.json", "*/sweep.json")  # a run, a sweep, a results root
    if out.is_dir() and any(any(out.glob(m)) for m in marks):
        raise ConnCBFError(f"{out}: holds stored runs (manifest.json); write the report to another folder (-o)")


def clear_previous(out: Path) -> list[str]:
    """Remove the files the previous report in ``out`` wrote (as listed in its record) and the
    folders they leave empty; returns notes (one per listed entry that could not be removed)."""
    out = Path(out)
    rec = out / RECORD
    if not rec.is_file():
        return []
    try:
        listed = json.loads(rec.read_text()).get("files", [])
        if not isinstance(listed, list):
            raise ValueError("'files' is not a list")
    except (OSError, ValueError, AttributeError) as exc:
        return [f"{rec}: unreadable record of the previous report ({exc}); its files were left in place"]
    notes = []
    root = out.resolve()
    dirs: set[Path] = set()
    for rel in listed:
        p = (out / str(rel)).resolve()
        if root not in p.parents or not p.is_file():  # only files inside the folder, never beyond it
            continue
        try:
            p.unlink()
            dirs.update(d for d in p.parents if root in d.parents)
        except OSError as exc:
            notes.append(f"{p}: previous report file not removed ({exc.strerror or exc})")
    for d in sorted(dirs, key=lambda d: -len(d.parts)):
        if d.is_dir() and not any(d.iterdir()):
            d.rmdir()
    rec.unlink(missing_ok=True)
    return notes


def present(out: Path) -> set[Path]:
    """Every file now in ``out`` (recursively, the record itself excluded)."""
    return {p for p in Path(out).rglob("*") if p.is_file() and p.name != RECORD}


def record(out: Path, files: Iterable[Path]) -> Path:
    """Write ``out``'s record: every file of ``files`` inside ``out``, relative to it."""
    out = Path(out)
    root = out.resolve()
    rel = sorted({str(Path(f).resolve().relative_to(root)) for f in files
                  if Path(f).is_file() and root in Path(f).resolve().parents})
    return write_text(out / RECORD, json.dumps({"written_by": "conncbf report", "files": rel}, indent=1) + "\n")


__all__ = ["RECORD", "check_output_dir", "clear_previous", "present", "record", "save_figure", "write_columns",
           "write_rows", "write_text"]
