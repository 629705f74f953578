"""Reports from stored runs (never re-simulates): the paper's figures and claims, or a study.

``build_report(runs, out)`` reads completed run directories (``manifest.json`` + ``steps.parquet``
+ ``distances.parquet`` + ``robots.parquet``, checksums verified) and writes one report into
``out``. A paper report: ``data/*.csv`` in the paper's pgfplots layouts, ``fig_*.tex`` (tikzpicture
only, to ``\\input`` into the paper), ``figures.tex`` (standalone document), ``fig_*.png``
previews, ``summary.md`` / ``summary.csv`` (one row per claim of :data:`conncbf.paper.claims.CLAIMS`)
and optionally ``figures.pdf``. A study report: grouped seed statistics, paired comparisons, verdicts
and figures over time. Which one is decided in one place, :func:`conncbf.report.build.route`.

Shared by both (one implementation each):

* :mod:`.build`    -- :func:`build_report`: the report folder, reading the runs, routing
* :mod:`.result`   -- :class:`Report`, the one result type
* :mod:`.loading`  -- stored runs -> :class:`RunData` / :class:`RunSet` (discovery:
  ``conncbf.pipeline.catalog.find_runs``; status: ``conncbf.pipeline.manifest.run_status``)
* :mod:`.series`   -- thinning, decimation and resampling onto a common t grid
* :mod:`.files`    -- atomic writes, the CSV writers, the report folder's record
* :mod:`.pgfplots`, :mod:`.mpl`, :mod:`.latex`, :mod:`.summary`, :mod:`.style` -- the pgfplots,
  matplotlib, LaTeX and markdown writers and the palette
* :mod:`.stats`    -- seed statistics

and the two reports: :mod:`.paper` and :mod:`.study`.

Importing this package loads neither Hydra, the QP solver, Polars nor matplotlib: names are
resolved from their modules on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "build_report": "build",
    "Report": "result",
    "RunData": "loading",
    "RunSet": "loading",
    "load_runs": "loading",
    "MAX_POINTS": "series",
    "align_on_t": "series",
    "decimate_indices": "series",
    "thin_indices": "series",
    "AXIS_POINT_BUDGET": "paper.specs",
    "FIGURES": "paper.specs",
    "claims_from_runs": "paper.summary",
    "compile_latex": "latex",
    "latex_toolchain": "latex",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'conncbf.report' has no attribute {name!r}")
    return getattr(importlib.import_module(f"conncbf.report.{mod}"), name)


def __dir__() -> list[str]:
    return sorted([*globals(), *_WHERE])
