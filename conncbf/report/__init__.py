"""Paper figures and claim checks from stored runs (never re-simulates).

``build_report(runs, out)`` reads completed run directories (``manifest.json`` + ``steps.parquet``
+ ``distances.parquet`` + ``robots.parquet``) and writes, under ``out``: ``data/*.csv`` in the
paper's pgfplots layouts, ``fig_*.tex`` (tikzpicture only, to ``\\input`` into the paper),
``figures.tex`` (standalone document), ``fig_*.png`` previews, ``summary.md`` / ``summary.csv``
(one row per claim of :data:`conncbf.paper.claims.CLAIMS`) and optionally ``figures.pdf``.

Modules (one job each):

* :mod:`.loading`  -- stored runs -> :class:`RunData` / :class:`RunSet` (discovery:
  ``conncbf.pipeline.catalog.find_runs``)
* :mod:`.series`   -- thinning and resampling onto a common t grid
* :mod:`.specs`    -- the paper's figures as data (panels, data files, experiments, axes, labels)
* :mod:`.tables`   -- specs + runs -> the CSV numbers and resolved panels
* :mod:`.pgfplots` -- panels -> tikzpicture source; :mod:`.latex` -- figures.tex and latexmk
* :mod:`.mpl`      -- PNG previews (matplotlib object API only)
* :mod:`.summary`  -- the claims on stored runs, summary.md / summary.csv
* :mod:`.build`    -- :func:`build_report`, the composition

Importing this package loads neither Hydra, the QP solver, Polars nor matplotlib: names are
resolved from their modules on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "build_report": "build",
    "ReportResult": "build",
    "RunData": "loading",
    "RunSet": "loading",
    "load_runs": "loading",
    "MAX_POINTS": "series",
    "align_on_t": "series",
    "thin_indices": "series",
    "AXIS_POINT_BUDGET": "specs",
    "FIGURES": "specs",
    "claims_from_runs": "summary",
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
