"""Figure styles: the tool's screen style and the print style (``--style paper``).

A `Style` holds what the figure code needs to know of a style — font sizes of the
texts it sizes itself, widths, raster resolution, whether it draws the tool's titles
(scenario and settings over each figure) and how many methods share a row of panels —
and, for ``paper``, the matplotlib style file shipped with the package
(``styles/paper.mplstyle``: 8 pt text, thin lines, 300 dpi, TrueType text in PDF).
A `Look` is a style and a `palette.Palette`: all a figure needs besides its data.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from importlib import resources

from torqueopt_cli.exceptions import PaletteError
from torqueopt_cli.figures.palette import Palette, palette

#: Figure widths [in] of a one- and two-column journal layout.
ONE_COLUMN_IN = 3.5
TWO_COLUMNS_IN = 7.2
#: Smallest font size [pt] of a print figure at its printed size.
MIN_PRINT_PT = 8.0


@dataclass(frozen=True)
class Style:
    """How figures are sized and labelled.

    Attributes:
        name: ``default`` or ``paper``.
        titles: Draw the tool's titles (scenario, settings, long panel titles).
        dpi: Resolution of raster files [dots per inch].
        note_pt: Size of notes inside axes (off-scale methods, legends of components) [pt].
        legend_pt: Size of figure legends [pt].
        label_pt: Size of axis labels the figure code sets itself [pt].
        title_pt: Size of panel titles [pt].
        wide_in: Width of a full figure [in] (None: each figure's own screen width).
        narrow_in: Width of the scatter plot [in] (None: its screen width).
        per_row: Methods (or joints) whose pair of panels share one row.
        mplstyle: Matplotlib style file applied while drawing (None: matplotlib's defaults).
    """

    name: str
    titles: bool
    dpi: int
    note_pt: float
    legend_pt: float
    label_pt: float
    title_pt: float
    wide_in: float | None = None
    narrow_in: float | None = None
    per_row: int = 1
    mplstyle: str | None = None

    def size(self, screen: tuple[float, float], print_height: float) -> tuple[float, float]:
        """Figure size [in]: `screen` for the screen style, else full width × `print_height`."""
        if self.wide_in is None:
            return screen
        return (self.wide_in, print_height)

    @contextlib.contextmanager
    def context(self):
        """Matplotlib's rc settings of this style, while drawing and saving."""
        if self.mplstyle is None:
            yield
            return
        import matplotlib.pyplot as plt

        path = resources.files("torqueopt_cli") / "styles" / self.mplstyle
        with resources.as_file(path) as file, plt.style.context(str(file)):
            yield


STYLES: dict[str, Style] = {
    "default": Style("default", titles=True, dpi=100, note_pt=6, legend_pt=7, label_pt=8,
                     title_pt=9),
    "paper": Style("paper", titles=False, dpi=300, note_pt=MIN_PRINT_PT, legend_pt=MIN_PRINT_PT,
                   label_pt=MIN_PRINT_PT, title_pt=MIN_PRINT_PT, wide_in=TWO_COLUMNS_IN,
                   narrow_in=ONE_COLUMN_IN, per_row=2, mplstyle="paper.mplstyle"),
}  # fmt: skip


@dataclass(frozen=True)
class Look:
    """Everything a figure needs besides its data: a style and the methods' colours."""

    style: Style
    palette: Palette


def look(
    methods,
    style: str = "default",
    colours: dict[str, str] | None = None,
    labels: dict[str, str] | None = None,
) -> Look:
    """The `Look` of figures of `methods` (see `palette.palette`).

    Raises:
        PaletteError: A style that does not exist, or bad colours or labels.
    """
    if style not in STYLES:
        raise PaletteError("--style", f"unknown style '{style}'; choose from {', '.join(STYLES)}")
    return Look(STYLES[style], palette(methods, colours, labels))


__all__ = ["MIN_PRINT_PT", "ONE_COLUMN_IN", "STYLES", "TWO_COLUMNS_IN", "Look", "Style", "look"]
