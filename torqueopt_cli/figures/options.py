"""The figure options' values, checked once for `plot`, `compare`, `sweep-report` and the
API: ``--style``, ``--color``, ``--method-label`` (their command-line spelling:
`torqueopt_cli.cli.figure_options`).
"""

from __future__ import annotations

from torqueopt_cli.exceptions import PaletteError
from torqueopt_cli.figures.palette import parse_pairs

#: Styles offered on the command line (the keys of `figures.style.STYLES`).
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
