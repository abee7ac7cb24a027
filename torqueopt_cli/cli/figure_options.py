"""The figure options of `plot`, `compare` and `sweep-report` on the command line:
``--style``, ``--color``, ``--method-label``.

Declared once so that the commands spell and document them alike; their values are
checked by `torqueopt_cli.figures.options.figure_settings`. Typer alone is imported here
(the commands' modules import this at their top: CLI start-up time).
"""

from __future__ import annotations

import typer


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
