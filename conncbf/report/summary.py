"""Markdown pieces shared by the paper's and the study's ``summary.md``: numbers in cells, tables and
the notes section (a multi-line note -- e.g. a LaTeX log excerpt -- as a code block)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any


def num(v: Any, digits: int = 6, missing: str = "nan") -> str:
    """A cell: floats to ``digits`` significant digits, None / non-finite as ``missing``."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return missing
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """A markdown table."""
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(r) + " |" for r in rows)]


def notes(lines: Sequence[str]) -> list[str]:
    """``## Notes``: one bullet per note, the rest of a multi-line note in a code block."""
    md = ["", "## Notes", ""]
    for n in lines:
        first, *rest = n.splitlines() or [""]
        md.append(f"- {first}")
        if rest:
            md += ["", "```", *rest, "```", ""]
    if not lines:
        md.append("- none")
    return md


__all__ = ["notes", "num", "table"]
