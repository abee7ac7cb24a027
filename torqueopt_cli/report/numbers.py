"""How numbers are written in reports: significant figures and ×10ⁿ exponents.

`format_number` is the table formatter of `compare` (Markdown and LaTeX, unit-aware
exponents); `format_sig` the plain one of the terminal and Markdown summaries.
"""

from __future__ import annotations

import math
from typing import Any, Literal

#: Significant figures of every number shown in a Markdown or LaTeX table.
SIGNIFICANT = 3


def round_sig(value: float, sig: int = SIGNIFICANT) -> float:
    """`value` rounded to `sig` significant figures (non-finite and 0 unchanged)."""
    if not math.isfinite(value) or value == 0:
        return value
    return float(f"{value:.{sig - 1}e}")


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def format_sig(value: Any, scale: float = 1.0, digits: int = 3) -> str:
    """`value`·`scale` to `digits` significant digits; an em dash when missing or not finite.

    The plain formatter of the terminal and Markdown summaries (`format_number`
    is the table formatter of `compare`, with unit-aware exponents).
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "—"
    return f"{v * scale:.{digits}g}" if math.isfinite(v) else "—"


def format_number(value: float, style: Literal["markdown", "latex"], sig: int = SIGNIFICANT) -> str:
    """A number with `sig` significant figures, plain between 1e-3 and 1e5, else ×10ⁿ.

    Args:
        value: The (already display-scaled) number.
        style: ``"markdown"`` (Unicode ×10⁻⁴) or ``"latex"`` (math-mode body, no ``$``).
        sig: Significant figures.

    Returns:
        The text; ``—`` (``---`` in LaTeX) for NaN or infinite values.
    """
    if not math.isfinite(value):
        return "---" if style == "latex" else "—"
    if value == 0:
        return "0"
    mantissa, exp_text = f"{value:.{sig - 1}e}".split("e")
    exponent = int(exp_text)
    if -3 <= exponent < 5:
        decimals = max(0, sig - 1 - exponent)
        return f"{float(f'{value:.{sig - 1}e}'):.{decimals}f}"
    if style == "latex":
        return f"{mantissa}\\times 10^{{{exponent}}}"
    return f"{mantissa}×10{str(exponent).translate(_SUPERSCRIPT)}"
