"""The figure options of `plot`, `compare` and `sweep-report`: ``--style``, ``--color``,
``--method-label``.

Declared once so that both commands spell, check and document them alike.
"""

from __future__ import annotations

import typer

from torqueopt_cli.exceptions import PaletteError
from torqueopt_cli.figures.palette import parse_pairs

#: Styles offered on the command line (`figstyle.STYLES`; kept here to import nothing heavy).
STYLE_NAMES = ("default", "paper")
#: File types of a ``--plot FILE`` (`compare`, `sweep-report`).
PLOT_FORMATS = ("png", "pdf", "svg")


def figure_settings(
    style: str, color: list[str] | None, method_label: list[str] | None
) -> tuple[str, dict[str, str], dict[str, str]]:
    """The options' values checked: (style, colours by method, labels by method).

    Raises:
        PaletteError: An unknown style, or a malformed ``METHOD=VALUE`` (one line naming
            the option).
    """
    if style not in STYLE_NAMES:
        choices = ", ".join(STYLE_NAMES)
        raise PaletteError("--style", f"unknown style '{style}'; choose from {choices}")
    return style, parse_pairs(color, "--color"), parse_pairs(method_label, "--method-label")


def style_option():
    """``--style default|paper``."""
    return typer.Option(
        "--style",
        metavar="[default|paper]",
        show_default=False,  # "[default: default]" says nothing
        help="default: the screen style; paper: print figures 3.5 in (one column) or 7.2 in "
        "(two columns) wide, text ≥ 8 pt, no tool titles, 300 dpi PNG and vector PDF.",
    )


def color_option():
    """``--color METHOD=COLOUR`` (repeatable)."""
    return typer.Option(
        "--color",
        metavar="METHOD=COLOUR",
        help="Colour of a method in the figures, e.g. dual_network=#1b9e77 (repeatable; "
        "over the config's color).",
    )


def method_label_option():
    """``--method-label METHOD=TEXT`` (repeatable)."""
    return typer.Option(
        "--method-label",
        metavar="METHOD=TEXT",
        help='Name shown for a method, e.g. dual_network="DNN (12)" (repeatable; over the '
        "config's display_label).",
    )
