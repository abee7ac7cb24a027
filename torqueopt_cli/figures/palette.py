"""One colour and one label per method, the same in every figure.

`plot`, `compare --plot` and the reproduction's figures all ask a `Palette` for a
method's colour and label. The built-in methods have fixed colours (Okabe–Ito's
colour-blind-safe set first, then dark, well-separated tones for the remaining QP
backends); any other method (a plug-in, a relabelled run) takes the first colour of
`EXTRA` that is not within `MIN_DELTA_E` (CIE76 ΔE in CIELAB) of a colour already in
use, the built-ins' included, in sorted name order — so a given set of methods always
gets the same colours, and a plug-in never nearly copies a built-in. The user may set
any method's colour and label (`--color METHOD=COLOUR`, `--method-label METHOD=TEXT`).
"""

from __future__ import annotations

import colorsys
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from torqueopt_cli.core.oneline import control_character
from torqueopt_cli.exceptions import PaletteError
from torqueopt_cli.report.method_looks import check_looks

#: Fixed colour of each built-in method (every figure, every command).
BUILTIN_COLOURS: dict[str, str] = {
    "dual_network": "#0072B2",  # Okabe–Ito blue
    "dual_network_discrete": "#56B4E9",  # sky blue
    "pseudoinverse": "#D55E00",  # vermillion
    "null_space": "#009E73",  # bluish green
    "qp:proxqp": "#E69F00",  # orange
    "qp:clarabel": "#CC79A7",  # reddish purple
    "qp:daqp": "#882255",  # Tol's wine
    "qp:osqp": "#332288",  # Tol's indigo
    "qp:quadprog": "#999933",  # Tol's olive
    "qp:piqp": "#661100",  # dark brown
    "qp:highs": "#777777",  # grey
    "lvi_pdnn": "#1A85FF",  # bright blue (IBM's)
    "simplified_dual_network": "#D41159",  # crimson
}
#: Colours offered to other methods, in order (each taken only if far from all in use).
EXTRA = (
    "#44AA99", "#117733", "#88CCEE", "#DDCC77", "#AA4499", "#CC6677", "#4B0092",
    "#1A85FF", "#994F00", "#E66100", "#40B0A6", "#D41159", "#5D3A9B", "#1B9E77",
)  # fmt: skip
#: Smallest CIELAB distance (CIE76 ΔE) between a method's colour and any other in use.
MIN_DELTA_E = 20.0


def _lab(colour: str) -> np.ndarray:
    """CIELAB (D65) coordinates of an sRGB colour."""
    from matplotlib.colors import to_rgb  # here: matplotlib only to draw

    rgb = np.asarray(to_rgb(colour))
    lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = m @ lin / np.array([0.95047, 1.0, 1.08883])
    eps = (6 / 29) ** 3
    f = np.where(xyz > eps, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def delta_e(a: str, b: str) -> float:
    """CIE76 colour difference of two colours (≈ 2.3: just noticeable)."""
    return float(np.linalg.norm(_lab(a) - _lab(b)))


def _fallback_candidates() -> list[str]:
    """Evenly spread hues at two lightnesses, for when `EXTRA` is used up."""
    from matplotlib.colors import to_hex  # here: matplotlib only to draw

    out = []
    for value in (0.75, 0.5):
        for k in range(24):
            out.append(to_hex(colorsys.hsv_to_rgb(k / 24, 0.75, value)))
    return out


def _next_colour(used: list[str]) -> str:
    """The first `EXTRA` colour far from all `used`, else the farthest fallback colour."""
    for c in EXTRA:
        if all(delta_e(c, u) >= MIN_DELTA_E for u in used):
            return c
    # Many plug-ins: no colour is far enough any more; take the one farthest from the rest.
    return max(_fallback_candidates(), key=lambda c: min(delta_e(c, u) for u in used))


@dataclass(frozen=True)
class Palette:
    """Colour and label of each method of a figure.

    Attributes:
        colours: Method row label → hex colour.
        labels: Method row label → text shown (legends, tables); absent: the row label.
    """

    colours: dict[str, str]
    labels: dict[str, str] = field(default_factory=dict)

    def colour(self, method: str) -> str:
        """The method's colour (a method not assigned gets its built-in or first free one)."""
        if method in self.colours:
            return self.colours[method]
        return BUILTIN_COLOURS.get(method) or _next_colour([*BUILTIN_COLOURS.values(),
                                                            *self.colours.values()])  # fmt: skip

    def label(self, method: str) -> str:
        """The text shown for the method."""
        return self.labels.get(method, method)


def palette(
    methods: Iterable[str],
    colours: dict[str, str] | None = None,
    labels: dict[str, str] | None = None,
) -> Palette:
    """The colours and labels of `methods`.

    Args:
        methods: Method row labels drawn together (their order does not matter).
        colours: User colours by method (any matplotlib colour), checked by `parse_pairs`.
        labels: User labels by method.

    Raises:
        PaletteError: A colour or label names a method not in `methods`, or two
            methods would get the same label.
    """
    from matplotlib.colors import to_hex  # here: matplotlib only to draw

    methods = list(dict.fromkeys(methods))
    colours, labels = dict(colours or {}), dict(labels or {})
    check_looks(methods, colours, labels)
    assigned = {m: to_hex(c) for m, c in colours.items()}
    for m in methods:
        if m not in assigned and m in BUILTIN_COLOURS:
            assigned[m] = BUILTIN_COLOURS[m]
    used = [*BUILTIN_COLOURS.values(), *assigned.values()]
    for m in sorted(m for m in methods if m not in assigned):
        assigned[m] = _next_colour(used)
        used.append(assigned[m])
    return Palette({m: assigned[m] for m in methods}, labels)


def parse_pairs(values: Iterable[str] | None, option: str) -> dict[str, str]:
    """``METHOD=VALUE`` options into a dict (the last one given wins).

    Args:
        values: The option's values as given.
        option: ``--color`` (values must be matplotlib colours) or ``--method-label``.

    Raises:
        PaletteError: No ``=``, an empty method or value, or (``--color``) not a colour.
    """
    from matplotlib.colors import is_color_like  # here: matplotlib only to draw

    out: dict[str, str] = {}
    for raw in values or ():
        method, sep, value = raw.partition("=")
        method, value = method.strip(), value.strip()
        if not sep or not method or not value:
            raise PaletteError(option, f"expected METHOD=VALUE, got {raw!r}")
        if option == "--method-label" and (found := control_character(value)):
            raise PaletteError(option, f"the text for {method} must be one line, without "
                               f"control characters (holds {found})")  # fmt: skip
        if option == "--color" and not is_color_like(value):
            raise PaletteError(
                option,
                f"{value!r} (for {method}) is not a colour; use e.g. #1b9e77 or tab:blue",
            )
        out[method] = value
    return out


__all__ = [
    "BUILTIN_COLOURS",
    "EXTRA",
    "MIN_DELTA_E",
    "Palette",
    "delta_e",
    "palette",
    "parse_pairs",
]
