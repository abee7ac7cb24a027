"""The scatter of ``compare --plot``: median per-step solve time vs max position error,
one marker per run, on log axes; and the helpers other figures share with it (text shown
literally, the ticks of a short log axis, a figure's bytes).
"""

from __future__ import annotations

import io
import math
import textwrap

import pandas as pd

from torqueopt_cli.exceptions import COMPLETED
from torqueopt_cli.figures.style import look as make_look
from torqueopt_cli.report.status import status_text

_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">", "h", "p")


def plain_text(text: object) -> str:
    """`text` as matplotlib shows it literally: ``$`` escaped, so that names from results
    (``a$\\frac{$b``) are never parsed as mathtext (a parse error would end the command)."""
    return str(text).replace("$", r"\$")


def log_ticks(axis) -> None:
    """Ticks of a log axis spanning under two decades, all labelled and with no minor
    labels: at 1, 2 and 5 × 10ⁿ under a decade, at 1 and 3 × 10ⁿ up to two (matplotlib
    labels the minor ticks of such an axis, and at one column's width 3×10¹ and 4×10¹ run
    into each other). A view narrower than two 1-2-5 ticks (values all alike) is widened
    to the decade around its middle, where matplotlib would print one long label per tick
    (1.46989×10⁻⁴, …) over the others."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    lo, hi = sorted(axis.get_view_interval())
    if not (lo > 0 and hi / lo < 100):
        return
    decades = range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1)
    inside = [k * 10.0**n for n in decades for k in (1, 2, 5) if lo <= k * 10.0**n <= hi]
    if len(inside) < 2:
        middle = math.sqrt(lo * hi)
        limits = getattr(axis.axes, f"set_{axis.axis_name}lim")  # also ends autoscaling
        limits(middle / math.sqrt(10), middle * math.sqrt(10))
        lo, hi = middle / math.sqrt(10), middle * math.sqrt(10)
    subs = (1.0, 2.0, 5.0) if hi / lo < 10 else (1.0, 3.0)
    axis.set_major_locator(LogLocator(subs=subs))
    axis.set_major_formatter(FuncFormatter(_power_of_ten))
    axis.set_minor_formatter(NullFormatter())


def _power_of_ten(value: float, _pos=None) -> str:
    """A 1-2-5 tick as mathtext: ``10^{-4}``, ``2×10^{-4}`` (every one labelled)."""
    if not value > 0:
        return ""
    exponent = math.floor(math.log10(value) + 1e-9)
    mantissa = round(value / 10.0**exponent, 6)
    power = f"10^{{{exponent}}}"
    return f"${power}$" if mantissa == 1 else f"${mantissa:g}\\times{power}$"


def scatter_figure(frame: pd.DataFrame, look=None):
    """Median per-step solve time [µs] (x) vs max position error [mm] (y), log axes.

    One marker per (scenario, method): colour per method (the `palette` colours, as
    in `plot`), shape per scenario; hollow for a run that ran through but is not a success
    (violated, inaccurate). Failed runs and non-positive values (not drawable on log axes)
    are left out and listed in a note wrapped to the figure's width, so
    that it stays inside the figure.

    Args:
        frame: Combined summary frame.
        look: A `figures.style.Look` (default: the screen style, the methods' own colours).
            The print style draws it one column wide (3.5 in), legends above and below.

    Returns:
        A `matplotlib.figure.Figure` (Agg canvas; no pyplot state involved).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    methods = list(dict.fromkeys(frame["method"]))
    scenarios = list(dict.fromkeys(frame["scenario"]))
    look = look or make_look(methods)
    style = look.style
    if style.narrow_in is None:
        width, height = 7.0, 4.8
    else:  # one column: the legends go above and below the axes, two columns each
        rows = math.ceil(len(methods) / 2) + math.ceil(len(scenarios) / 2)
        width, height = style.narrow_in, 2.6 + 0.19 * rows + 0.5
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    colors = {m: look.palette.colour(m) for m in methods}
    markers = {s: _MARKERS[i % len(_MARKERS)] for i, s in enumerate(scenarios)}
    left_out = []
    drawn = hollow = 0
    for r in frame.to_dict("records"):
        x = float(r["solve_time_median_us"])
        y = float(r["max_position_error_m"]) * 1e3
        drawable = x > 0 and y > 0 and math.isfinite(x) and math.isfinite(y)
        if str(r["status"]) not in COMPLETED or not drawable:
            name = look.palette.label(r["method"])
            left_out.append(f"{r['scenario']} / {name} ({status_text(r)})")
            continue
        # A run that ran through but is not a success (violated, inaccurate): hollow.
        success = r["status"] == "ok"
        hollow += not success
        ax.scatter(
            x,
            y,
            color=colors[r["method"]] if success else "white",
            marker=markers[r["scenario"]],
            s=48 if style.narrow_in is None else 22,
            edgecolors="black" if success else colors[r["method"]],
            linewidths=0.5 if success else 1.2,
            alpha=0.8,
            zorder=3,
        )
        drawn += 1
    if drawn:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.autoscale_view()
        for axis in (ax.xaxis, ax.yaxis):
            log_ticks(axis)
    ax.set_xlabel("median per-step solve time [µs]")
    ax.set_ylabel("max position error [mm]")
    ax.grid(True, which="both", alpha=0.3)
    marker = {"linestyle": "", "markeredgecolor": "black"}
    method_handles = [
        Line2D([], [], marker="o", color=colors[m], label=plain_text(look.palette.label(m)),
               **marker)
        for m in methods
    ]  # fmt: skip
    scenario_handles = [
        Line2D([], [], marker=markers[s], color="0.6", label=plain_text(s), **marker)
        for s in scenarios
    ]
    if style.narrow_in is None:
        where, size = ("outside right upper", "outside right lower"), "small"
        ncol = 1
    else:
        where, size, ncol = ("outside upper center", "outside lower center"), style.legend_pt, 2
    fig.legend(handles=method_handles, title="method", loc=where[0], fontsize=size, ncol=ncol)
    fig.legend(handles=scenario_handles, title="scenario", loc=where[1], fontsize=size, ncol=ncol)
    notes = []
    if hollow:
        notes.append("hollow: ran through but violated a limit or inaccurate (not a success)")
    if left_out:
        shown = "; ".join(left_out[:4]) + (
            f"; … ({len(left_out)} in all)" if len(left_out) > 4 else ""
        )
        notes.append(f"not shown: {shown}")
    if notes:
        note_pt = 7 if style.narrow_in is None else style.note_pt
        # Wrapped to the axes' width (≈ 62 % of the figure beside the legends; ≈ 0.5 em per
        # character), never running under a legend or off the figure.
        chars = max(20, int(0.62 * width * 72 / (0.5 * note_pt)))
        text = "\n".join(textwrap.fill(n, chars) for n in notes)
        ax.set_title(plain_text(text), fontsize=note_pt, loc="left")
    return fig


def figure_bytes(fig, fmt: str, dpi: int = 150) -> bytes:
    """The figure encoded as `fmt` (``png``, ``pdf``, ``svg``…), `dpi` for rasters."""
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi)
    return buf.getvalue()
