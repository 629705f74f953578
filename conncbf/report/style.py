"""The report's one palette: the paper preamble's colours (MATLAB palette), the distance plot's
cycle list and one colour per controller, the same in every figure (pgfplots names, RGB for
matplotlib; :data:`conncbf.report.latex.PREAMBLE` defines the names from :data:`COLORS`)."""

from __future__ import annotations

COLORS: dict[str, tuple[float, float, float]] = {
    "color1": (0.0, 0.4470, 0.7410),
    "color2": (0.8500, 0.3250, 0.0980),
    "color3": (0.9290, 0.6940, 0.1250),
    "color4": (0.4940, 0.1840, 0.5560),
    "color5": (0.4660, 0.6740, 0.1880),
    "color6": (19 / 255, 122 / 255, 16 / 255),
}
#: the paper's ``MyCyclelist`` (the consensus distance plot)
CYCLE = ("color1", "color3", "color4", "color5", "color4")
#: one colour per controller (study figures); others get :data:`OTHER`
CONTROLLER_COLORS = {"global": "color1", "local": "color2", "none": "color4", "off": "color5"}
OTHER = "color3"


def controller_color(name: str) -> str:
    return CONTROLLER_COLORS.get(name, OTHER)


__all__ = ["COLORS", "CONTROLLER_COLORS", "CYCLE", "OTHER", "controller_color"]
