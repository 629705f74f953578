"""pgfplots primitives shared by the paper's and the study's figures: numbers as TeX reads them, one
``axis`` in a bare ``tikzpicture`` (to ``\\input``; :data:`conncbf.report.latex.PREAMBLE` or the paper
defines ``\\conn``, ``color1``..``color6`` and ``MyCyclelist``), a CSV series, a horizontal
reference line (ε, d_min) and a filled band between two CSV columns (``fillbetween``).
"""

from __future__ import annotations

from collections.abc import Sequence


def fmt(x: float) -> str:
    """Number as written into TeX (6 significant digits, no "-0")."""
    s = f"{x:.6g}"
    return "0" if s == "-0" else s


def axis(opts: Sequence[str], body: Sequence[str], comments: Sequence[str] = ()) -> str:
    """``comments`` (``%`` lines), then one ``axis`` with ``opts`` holding ``body`` in a tikzpicture."""
    return "\n".join([
        *(f"% {c}" for c in comments),
        r"\begin{tikzpicture}",
        r"\begin{axis}[",
        ",\n".join("\t" + o for o in opts),
        "\t]",
        *body,
        r"\end{axis}",
        r"\end{tikzpicture}",
        "",
    ])


def _col(which: str, c: str | int) -> str:
    return f"{which} index={c}" if isinstance(c, int) or c.startswith("\\") else f"{which}={c}"


def table_plot(style: str, csv: str, x: str | int, y: str | int, plus: bool = False) -> str:
    """``\\addplot`` of column ``y`` against ``x`` of ``data/<csv>`` (an int or a macro such as
    ``\\i``: the column index, as the paper's code reads them; a str: the header name). ``plus``:
    ``\\addplot+`` (the cycle list's style)."""
    head = "\\addplot+ " if plus else f"\\addplot [{style}]"
    return f"{head} table [{_col('x', x)},{_col('y', y)},col sep=comma] {{data/{csv}}};"


def hline(value: float, x0: float, x1: float, width: str = "1.0pt", color: str = "red") -> list[str]:
    """A horizontal reference line at ``value`` across [x0, x1] (the paper's ε / d_min line;
    ``color`` may carry more style, e.g. ``red, dashed``)."""
    return [f"\\addplot [line width={width}, color={color}]", "table[x = x_pos, y = y_pos]", "{",
            "\tx_pos\ty_pos", f"\t{fmt(x0)}  {fmt(value)}", f"\t{fmt(x1)}  {fmt(value)}", "};"]


def band(name: str, color: str, csv: str, x: str, lo: str, hi: str) -> list[str]:
    """A filled band between columns ``lo`` and ``hi`` of ``data/<csv>`` (not in the legend)."""
    return [f"\\addplot [name path={name}lo, draw=none, forget plot] table [x={x},y={lo},col sep=comma] {{data/{csv}}};",
            f"\\addplot [name path={name}hi, draw=none, forget plot] table [x={x},y={hi},col sep=comma] {{data/{csv}}};",
            f"\\addplot [{color}, fill opacity=0.2, forget plot] fill between[of={name}lo and {name}hi];"]


__all__ = ["axis", "band", "fmt", "hline", "table_plot"]
