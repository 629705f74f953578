"""matplotlib primitives shared by the paper's and the study's PNG previews: the object API only
(``Figure`` + ``FigureCanvasAgg``: no pyplot, no global backend switch), one style (:data:`STYLE`)
passed explicitly to every artist, the palette of :mod:`conncbf.report.style`."""

from __future__ import annotations

import math
from typing import Any

from conncbf.report.style import COLORS

STYLE = {
    "dpi": 120,
    "panel_size": (4.2, 3.4),  # inches per panel
    "snapshot_size": (3.2, 3.4),
    "title_size": 9,
    "suptitle_size": 10,
    "legend_size": 7,
    "tick_size": 7,
    "ref_color": "red",
    "ref_width": 1.0,
    "pair_width": 0.6,
    "robot_color": COLORS["color1"],
    "edge_color": "0.6",
}


def new_figure(width: float, height: float) -> Any:  # -> matplotlib.figure.Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=STYLE["dpi"], layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def panel_grid(n: int, ncol: int, size: tuple[float, float] | None = None) -> tuple[Any, list[Any]]:
    """A figure of ``n`` panels in rows of at most ``ncol``; the unused cells hidden."""
    ncol = max(1, min(ncol, n))
    nrow = max(1, math.ceil(n / ncol))
    w, h = size or STYLE["panel_size"]
    fig = new_figure(w * ncol, h * nrow)
    axes = list(fig.subplots(nrow, ncol, squeeze=False).ravel())
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig, axes[:n]


def ref_line(ax: Any, value: float, x0: float, x1: float, label: str, dashed: bool = False) -> None:
    """The horizontal reference line (ε, d_min) in the report's red, with its legend entry."""
    ax.plot([x0, x1], [value, value], color=STYLE["ref_color"], lw=STYLE["ref_width"], label=label, zorder=3,
            ls="--" if dashed else "-")


def finish(ax: Any, xlabel: str, ylabel: str, title: str, legend_loc: str = "best") -> None:
    """Axis labels (with units), the panel title, tick size and the legend when anything has a label."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=STYLE["title_size"])
    ax.tick_params(labelsize=STYLE["tick_size"])
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=STYLE["legend_size"], loc=legend_loc)


__all__ = ["STYLE", "finish", "new_figure", "panel_grid", "ref_line"]
