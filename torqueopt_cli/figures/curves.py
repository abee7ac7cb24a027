"""How a method's curve is drawn: its colour and line style, and the samples kept of it.

Every method is drawn in the colour and with the label its `palette.Palette` gives it, the
same in every figure of a command and in `compare --plot`. Curves are thinned to about
`MAX_POINTS` samples, keeping each stretch's extremes, to keep the files small.
"""

from __future__ import annotations

import math

import numpy as np

from torqueopt_cli.figures.palette import BUILTIN_COLOURS, palette
from torqueopt_cli.figures.runs import Run
from torqueopt_cli.figures.style import Look
from torqueopt_cli.figures.style import look as make_look

#: Fixed colour of each built-in method, the same in every figure (`palette`).
METHOD_COLOURS = BUILTIN_COLOURS
DESIRED_STYLE = {"color": "black", "linestyle": (0, (3, 3)), "linewidth": 0.9, "zorder": 5}
LIMIT_COLOUR = "black"
BAND_COLOUR = "#999999"
#: Most samples drawn per curve.
MAX_POINTS = 1500


def method_colour(method: str) -> str:
    """The colour of a method drawn alone (`palette.Palette.colour`)."""
    return palette([method]).colour(method)


def method_style(method: str, look: Look | None = None) -> dict:
    """Line style of a method.

    The paper's scheme is drawn thick above the other solid curves, the QP
    backends dashed and on top, so that a QP solution that coincides with
    the dual network's (they solve the same problem) shows as dashes over it.
    """
    colour = look.palette.colour(method) if look is not None else method_colour(method)
    style = {"color": colour, "linewidth": 1.2, "zorder": 2}
    if method == "dual_network":
        style.update(linewidth=1.6, zorder=4)
    elif method.startswith("qp:"):
        style.update(linestyle=(0, (4, 3)), linewidth=1.0, zorder=5)
    return style


def default_look(runs: list[Run]) -> Look:
    """The screen style and the built-in colours, for figures drawn without a `Look`."""
    return make_look([r.method for r in runs])


def _thin(n: int) -> np.ndarray:
    """Indices of at most MAX_POINTS samples (first and last kept)."""
    if n <= MAX_POINTS:
        return np.arange(n)
    idx = np.linspace(0, n - 1, MAX_POINTS).round().astype(int)
    return np.unique(idx)


def _keep(y: np.ndarray) -> np.ndarray:
    """Indices of at most ~MAX_POINTS samples of `y` that keep its extremes.

    The series is cut into MAX_POINTS/2 buckets and each bucket's minimum and
    maximum are kept (in time order), so a one-step spike (e.g. an
    acceleration error when a QP turns infeasible) is never thinned away.
    """
    n = len(y)
    if n <= MAX_POINTS or not np.isfinite(y).all():
        return _thin(n)
    k = math.ceil(n / (MAX_POINTS // 2))
    m = (n // k) * k
    blocks = y[:m].reshape(-1, k)
    base = np.arange(blocks.shape[0]) * k
    idx = np.concatenate(
        [base + blocks.argmin(axis=1), base + blocks.argmax(axis=1), np.arange(m, n), [0, n - 1]]
    )
    return np.unique(idx)


__all__ = [
    "BAND_COLOUR",
    "DESIRED_STYLE",
    "LIMIT_COLOUR",
    "MAX_POINTS",
    "METHOD_COLOURS",
    "default_look",
    "method_colour",
    "method_style",
]
