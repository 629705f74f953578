"""The paper's figures as data: one :class:`FigureSpec` per paper figure (Capelli & Sabattini,
ICRA 2020, Sec. VI), each with its panels, the data files they read and the experiments behind them.

The data files have exactly the column layout read by the paper's
``\\addplot table [x index=..., y index=...]`` lines (t is always the last column):

- ``consensus_lambda_2_all.csv``: lambda2 with h, lambda2 without h, t
- ``consensus_distance.csv``: the N(N-1) ordered-pair distances d_ij (i != j, row-major over i then
  j; d_ij = d_ji from the unordered i<j table) of ``consensus_global``, then t
- ``disgregative_4_lambda_2.csv`` / ``disgregative_40_lambda_2.csv``: lambda2, t
- ``coverage_all.csv``: lambda2 with h, H with h, lambda2 with h_local, H with h_local, t

Nothing here computes: :mod:`conncbf.report.paper.tables` fills the files,
:mod:`conncbf.report.paper.figures` draws the panels.
"""

from __future__ import annotations

from dataclasses import dataclass

#: pdflatex's main memory holds only ~20k coordinates per axis, and pgfplots' time is linear in the
#: coordinates (the distance panel re-reads its N(N-1) + 1 columns per series): the distance file is
#: decimated to AXIS_POINT_BUDGET // (N(N-1)) rows (138 for N = 9), each pair's extrema kept
AXIS_POINT_BUDGET = 10000

@dataclass(frozen=True)
class Column:
    """One y column of a data file: ``field`` of the steps table of ``experiment``'s run."""

    header: str
    experiment: str
    field: str


@dataclass(frozen=True)
class DataFile:
    """``data/<name>``: ``columns`` then t, or (``pairs_of``) every ordered-pair distance then t."""

    name: str
    columns: tuple[Column, ...] = ()
    pairs_of: str | None = None

    @property
    def experiments(self) -> tuple[str, ...]:
        if self.pairs_of:
            return (self.pairs_of,)
        return tuple(dict.fromkeys(c.experiment for c in self.columns))


@dataclass(frozen=True)
class Line:
    """One plotted series: column ``y_index`` of the panel's data file."""

    y_index: int
    label: str  # description (matplotlib legend)
    color: str
    width: float  # pt


@dataclass(frozen=True)
class PanelSpec:
    """One sub-figure (``fig_<name>.tex`` / a panel of ``fig_<figure>.png``)."""

    name: str
    data: DataFile
    subcaption: str
    label: str
    ylabel_tex: str
    ylabel_mpl: str
    ylim: tuple[float, float]
    yticks: tuple[float, ...] | None
    lines: tuple[Line, ...] = ()  # empty for the pairs panel (every column, cycle list)
    ref: str | None = None  # horizontal red line at "eps" or "d_min" of the panel's runs
    legend_pos: str | None = None
    title_mpl: str = ""  # PNG panel title; {n} = number of robots
    xlim: tuple[float, float] = (0.0, 20.0)

    def experiment_of(self, line: Line) -> str:
        return self.data.columns[line.y_index].experiment

    @property
    def experiments(self) -> tuple[str, ...]:
        if self.data.pairs_of:
            return (self.data.pairs_of,)
        return tuple(dict.fromkeys(self.experiment_of(ln) for ln in self.lines))


@dataclass(frozen=True)
class FigureSpec:
    """One paper figure: its panels side by side."""

    name: str  # fig_<name>.tex / .png
    caption: str
    label: str
    title_png: str
    panels: tuple[PanelSpec, ...]


LAMBDA2_TEX, LAMBDA2_MPL = r"$\conn$", r"$\lambda_2$"

CONSENSUS_LAMBDA2 = DataFile("consensus_lambda_2_all.csv", (
    Column("lambda2_h", "consensus_global", "lambda2"),
    Column("lambda2_no_h", "consensus_none", "lambda2"),
))
CONSENSUS_DISTANCE = DataFile("consensus_distance.csv", pairs_of="consensus_global")
COVERAGE = DataFile("coverage_all.csv", (
    Column("lambda2_h", "coverage_global", "lambda2"),
    Column("H_h", "coverage_global", "locational_cost"),
    Column("lambda2_h_local", "coverage_local", "lambda2"),
    Column("H_h_local", "coverage_local", "locational_cost"),
))


def _disgregative(n: int, ylim: tuple[float, float], yticks: tuple[float, ...], sub: str,
                  label: str) -> PanelSpec:
    e = f"disgregative_{n}"
    return PanelSpec(
        f"{e}_lambda_2", DataFile(f"{e}_lambda_2.csv", (Column("lambda2", e, "lambda2"),)), sub, label,
        LAMBDA2_TEX, LAMBDA2_MPL, ylim, yticks, (Line(0, e, "color1", 1.4),), ref="eps",
        title_mpl="lambda2, N = {n}",
    )


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        "consensus", r"Graphs of the consensus simulation.", "fig:consensus", "Consensus (fig:consensus)",
        (
            PanelSpec(
                "consensus_lambda_2", CONSENSUS_LAMBDA2,
                r"Value of $\conn$ for: \color{color1}\ding{110} \color{black}$h(x)$ \\ enabled, "
                r"\color{color6}\ding{110} \color{black}$h(x)$ disabled.",
                "fig:consensus_lambda_2", r"$\conn$ ", LAMBDA2_MPL, (-0.1, 1.05), (0, 0.5, 1),
                (Line(0, "h(x) enabled", "color1", 1.4), Line(1, "h(x) disabled", "color6", 1.4)),
                ref="eps", legend_pos="north west", title_mpl="lambda2: h(x) enabled (blue), disabled (green)",
            ),
            PanelSpec(
                "consensus_distance", CONSENSUS_DISTANCE, "Distance between the neighboring robots.",
                "fig:consensus_distance", r"$d_{i,j}$ [\si{\m}]", r"$d_{i,j}$ [m]", (0, 16), (0, 5, 10, 15),
                ref="d_min", title_mpl="distances d_ij, h(x) enabled",
            ),
        ),
    ),
    FigureSpec(
        "disgregative", r"Value of $\conn$ in simulations with disconnecting $u_{des}$.", "fig:disgregative",
        "Disconnecting u_des (fig:disgregative)",
        (
            _disgregative(4, (-0.05, 0.35), (0, 0.1, 0.2, 0.3), r"$N = 4$, $\conn(x(0)) < \epsilon$. ",
                          "fig:disgregative_4_lambda_2"),
            _disgregative(40, (-0.5, 4.5), (0, 2, 4), r"$N = 40$, $\conn(x(0)) > \epsilon$.",
                          "fig:disgregative_40"),
        ),
    ),
    FigureSpec(
        "coverage",
        r"Coverage simulation with comparison between: \color{color1}\ding{110} \color{black}$h(x)$ "
        r"and \color{color6}\ding{110} \color{black}$h_{local}$.",
        "fig:coverage", "Coverage (fig:coverage)",
        (
            PanelSpec(
                "coverage_lambda_2", COVERAGE, r"Value of $\conn$.", "fig:coverage_lambda_2", LAMBDA2_TEX,
                LAMBDA2_MPL, (-0.5, 3.5), (0, 1, 2, 3),
                (Line(0, "h(x)", "color1", 1.4), Line(2, "h_local", "color6", 1.4)), ref="eps",
                title_mpl="lambda2: h(x) (blue), h_local (green)",
            ),
            PanelSpec(
                "coverage_HC", COVERAGE, r"Value of $H(x)$.", "fig:coverage_HC", r"$H(x)$ [\si{\m\squared}]", "H(x) [m²]", (0, 9), None,
                (Line(1, "h(x)", "color1", 0.8), Line(3, "h_local", "color6", 0.8)),
                title_mpl="locational cost H: h(x) (blue), h_local (green)",
            ),
        ),
    ),
)

#: Not a paper figure: the paper's QP as written (lambda2's row only, Eq. 12, ``filter.crossing=none``,
#: no sampled-data check) against the defaults (the eigenspace condition
#: ``V^T Ldot(u) V + alpha(Lambda_V - eps I) >= 0`` over the eigenvalues near lambda2,
#: ``filter.crossing=lmi``, and the sampled-data check), on the paper's two global scenarios
#: (Sec. VI-B/C); on the paper's axes. Compared in summary.md (:mod:`conncbf.report.paper.variants`).
#: The data file keeps both scenarios; the figure draws N = 40 only: on the coverage domain (10 x 5)
#: lambda2 and lambda3 separate right after t = 0, so both QPs give the same run -- a panel of two
#: identical curves (summary.md's table gives their numbers).
L2ONLY = DataFile("l2only_lambda_2.csv", (
    Column("lambda2_coverage", "coverage_global", "lambda2"),
    Column("lambda2_coverage_l2only", "coverage_global_l2only", "lambda2"),
    Column("lambda2_n40", "disgregative_40", "lambda2"),
    Column("lambda2_n40_l2only", "disgregative_40_l2only", "lambda2"),
))
L2ONLY_FIGURE = FigureSpec(
    "l2only",
    r"Finding (not in the paper): $\conn$ at $N = 40$ with the QP of the paper as written "
    r"(\color{color2}\ding{110}\color{black} the $\conn$ row only) and with the defaults "
    r"(\color{color1}\ding{110}\color{black} the eigenspace condition "
    r"$V^\top \dot L(u) V + \alpha(\Lambda_V - \epsilon I) \succeq 0$ and the sampled-data check). "
    r"Coverage is not drawn: there $\conn$ and $\lambda_3$ separate right after $t = 0$ and both QPs "
    r"give the same run (summary.md).",
    "fig:l2only", "lambda2 row only vs the eigenspace condition, N = 40 (finding)",
    (
        PanelSpec(
            "l2only_disgregative_40", L2ONLY, r"$N = 40$, disconnecting $u_{des}$.", "fig:l2only_n40",
            LAMBDA2_TEX, LAMBDA2_MPL, (-0.5, 4.5), (0, 2, 4),
            (Line(2, "eigenspace condition (default)", "color1", 1.4), Line(3, "lambda2 row only", "color2", 1.0)),
            ref="eps", title_mpl="N = 40: eigenspace condition (blue), lambda2 row only (orange)",
        ),
    ),
)
FIGURES = (*FIGURES, L2ONLY_FIGURE)

#: the paper's snapshot figure (fig:consensus_snapshots, in figures.tex and the PNG):
#: (experiment, t [s], subcaption as in the paper)
CONSENSUS_SNAPSHOTS: tuple[tuple[str, float, str], ...] = (
    ("consensus_global", 0.0, r"$t = 0 \si{\second}$."),
    ("consensus_none", 0.5, r"$t = 0.5 \si{\second}$, $h(x)$ disabled."),
    ("consensus_global", 20.0, r"$t = 20 \si{\second}$, $h(x)$ enabled."),
)
SNAPSHOT_CAPTION = "Some snapshots of the consensus simulation."

#: robot snapshots (PNG): (experiment, t [s] or -1 for the first disconnection, caption)
SNAPSHOTS: tuple[tuple[str, float, str], ...] = (
    ("consensus_global", 0.0, "consensus, t = 0 s"),
    ("consensus_none", 0.5, "t = 0.5 s, h(x) disabled"),
    ("consensus_global", 20.0, "t = 20 s, h(x) enabled"),
    ("consensus_none", -1.0, "h(x) disabled: first disconnection"),
    ("coverage_global", 20.0, "coverage, h(x), t = 20 s"),
    ("coverage_local", 20.0, "coverage, h_local, t = 20 s"),
)


def data_files() -> tuple[DataFile, ...]:
    """Every data file of :data:`FIGURES`, once each, in figure order."""
    return tuple(dict.fromkeys(p.data for f in FIGURES for p in f.panels))

