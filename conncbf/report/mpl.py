"""PNG previews with matplotlib's object API only (``Figure`` + ``FigureCanvasAgg``): no pyplot, no
global backend switch, one style (:data:`STYLE`) passed explicitly to every artist."""

from __future__ import annotations

from pathlib import Path

from conncbf.report.pgfplots import limits
from conncbf.report.specs import COLORS, CYCLE
from conncbf.report.tables import Panel, Snapshot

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


def _figure(width: float, height: float):  # -> matplotlib.figure.Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=STYLE["dpi"], layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_png(path: Path, panels: list[Panel], title: str) -> Path:
    """One paper figure's panels side by side."""
    w, h = STYLE["panel_size"]
    fig = _figure(w * len(panels), h)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, p in zip(axes, panels, strict=True):
        (x0, x1), (y0, y1), outside = limits(p)
        if p.ref is not None:
            ax.plot([x0, x1], [p.ref[0], p.ref[0]], color=STYLE["ref_color"], lw=STYLE["ref_width"],
                    label=p.ref[2], zorder=3)
        if p.n_pairs is not None:
            for k, y in enumerate(p.ys):
                ax.plot(p.t, y, color=COLORS[CYCLE[k % len(CYCLE)]], lw=STYLE["pair_width"])
        else:
            lines = [ln for ln, ok in zip(p.spec.lines, p.present, strict=True) if ok]
            for ln, y in zip(lines, p.ys, strict=True):
                ax.plot(p.t, y, color=COLORS[ln.color], lw=ln.width, label=ln.label)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        if p.spec.yticks is not None:
            ax.set_yticks(list(p.spec.yticks))
        ax.set_xlabel("t [s]")
        ax.set_ylabel(p.spec.ylabel_mpl)
        title = p.title or p.spec.name
        if outside is not None:
            title += f"\n(data span [{outside[0]:.3g}, {outside[1]:.3g}]: outside the paper's axis)"
        ax.set_title(title, fontsize=STYLE["title_size"])
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=STYLE["legend_size"], loc="upper left" if p.spec.legend_pos == "north west" else "best")
    fig.suptitle(title, fontsize=STYLE["suptitle_size"])
    fig.savefig(path, format="png")
    return path


def snapshots_png(path: Path, snaps: list[Snapshot]) -> Path:
    """Robot positions, trails and communication edges at given times (the paper's snapshots)."""
    from matplotlib.patches import Rectangle

    w, h = STYLE["snapshot_size"]
    fig = _figure(w * len(snaps), h)
    axes = fig.subplots(1, len(snaps), squeeze=False)[0]
    for ax, s in zip(axes, snaps, strict=True):
        for i, j in s.edges:
            ax.plot(s.xy[[i, j], 0], s.xy[[i, j], 1], color=STYLE["edge_color"], lw=0.8, zorder=1)
        for tr in s.trails:
            ax.plot(tr[:, 0], tr[:, 1], lw=0.5, color=STYLE["robot_color"], alpha=0.4)
        ax.scatter(s.xy[:, 0], s.xy[:, 1], s=25, color=STYLE["robot_color"], zorder=2)
        if s.domain is not None:
            x0, x1, y0, y1 = s.domain
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=0.8))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{s.caption}\n(t = {s.t:.2f} s, R = {s.R:g})", fontsize=STYLE["title_size"] - 1)
        ax.tick_params(labelsize=STYLE["tick_size"])
    fig.savefig(path, format="png")
    return path


__all__ = ["STYLE", "figure_png", "snapshots_png"]
