"""The figure of a sweep (`torqueopt sweep-report OUT --plot FILE`).

Each method in the colour and with the label of its `palette.Palette` (the same as in
`plot` and `compare --plot`), in the screen style or the print style (``--style paper``:
two columns wide, text ≥ 8 pt, no tool title). Two panels:

* without ``--by``: each method's success rate [%] (bars), and the max position error
  [mm] of each of its ok cases (dots, log axis) with their median (a bar);
* with ``--by COLUMN`` (the first one given): the success rate and the median max
  position error of the ok cases against that column, one line per method (a column
  of numbers is drawn to scale, on a log axis when positive and spanning `LOG_SPAN` or
  more; any other column as categories in order of appearance).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from torqueopt_cli.figures.scatter import log_ticks, plain_text
from torqueopt_cli.sweep.store import report_frame

#: Screen size [in] of the figure (the print style sets its own width).
SCREEN_WIDTH_IN = 10.0
#: A positive `by` column spanning this factor or more is drawn on a log axis.
LOG_SPAN = 50.0


def _height(methods: int, by: str | None, printed: bool) -> float:
    """Figure height [in]: room for one row per method (no `by`) or for the legend."""
    if by is None:
        return (1.0 if printed else 1.4) + (0.16 if printed else 0.28) * methods
    return (2.2 if printed else 3.6) + (0.16 if printed else 0.25) * math.ceil(methods / 3)


def _as_axis(values: pd.Series) -> tuple[np.ndarray, list[str] | None]:
    """Positions of `by` values on an axis, and the tick texts of a categorical one."""
    numbers = pd.to_numeric(values, errors="coerce")
    if numbers.notna().all():
        return numbers.to_numpy(dtype=float), None
    order = list(dict.fromkeys(str(v) for v in values))
    return np.array([order.index(str(v)) for v in values], dtype=float), order


def sweep_figure(summary: pd.DataFrame, by: str | None, look):
    """The sweep's success rates and errors per method.

    Args:
        summary: A sweep's summary (`sweep.store.read_sweep_summary`).
        by: A column to draw the methods against (a grid path, ``task_kind``, …), or None.
        look: A `figures.style.Look` of the summary's methods.

    Returns:
        A `matplotlib.figure.Figure` (Agg canvas; no pyplot state involved).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    style = look.style
    methods = list(dict.fromkeys(summary["method"]))
    printed = style.wide_in is not None
    width = style.wide_in or SCREEN_WIDTH_IN
    height = _height(len(methods), by, printed)
    if by is not None:  # room for slanted category names (≈ 0.035 in per character)
        _, ticks = _as_axis(summary[by])
        height += 0.035 * max((len(t) for t in ticks or ()), default=0)
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    rate_ax, error_ax = fig.subplots(1, 2)
    names = {m: plain_text(look.palette.label(m)) for m in methods}
    if by is None:
        _per_method(summary, methods, names, look, rate_ax, error_ax)
    else:
        _against(summary, by, methods, names, look, rate_ax, error_ax)
    rate_ax.grid(True, alpha=0.3)
    error_ax.grid(True, which="both", alpha=0.3)
    if style.titles:
        runs = len(summary)
        fig.suptitle(f"sweep: {runs} runs, {len(methods)} methods", fontsize=style.title_pt + 1)
    return fig


def _per_method(summary, methods, names, look, rate_ax, error_ax) -> None:
    """Bars of the success rates, dots of the ok cases' errors (one row per method)."""
    frame = report_frame(summary)
    rows = np.arange(len(methods))[::-1]  # the first method on top
    rates = frame.set_index("method")["success_rate"]
    colours = [look.palette.colour(m) for m in methods]
    rate_ax.barh(rows, [100 * rates[m] for m in methods], color=colours, height=0.7)
    rate_ax.set_xlim(0, 100)
    rate_ax.set_xlabel("success rate [%]")
    rng = np.random.default_rng(0)  # the dots' vertical jitter, the same in every figure
    drawn = False
    for row, m in zip(rows, methods, strict=True):
        ok = summary[(summary["method"] == m) & (summary["status"] == "ok")]
        err = pd.to_numeric(ok["max_position_error_m"], errors="coerce").to_numpy() * 1e3
        err = err[np.isfinite(err) & (err > 0)]  # log axis: zero errors are not drawable
        if not err.size:
            continue
        jitter = rng.uniform(-0.25, 0.25, err.size)
        error_ax.scatter(err, row + jitter, color=look.palette.colour(m), s=6, alpha=0.6,
                         linewidths=0, zorder=3)  # fmt: skip
        error_ax.plot([np.median(err)] * 2, [row - 0.35, row + 0.35], color="black", lw=1.2,
                      zorder=4)  # fmt: skip
        drawn = True
    if drawn:
        error_ax.set_xscale("log")
        error_ax.autoscale_view()
        log_ticks(error_ax.xaxis)
    error_ax.set_xlabel("max position error [mm] (ok cases; bar: median)")
    for ax in (rate_ax, error_ax):
        ax.set_yticks(rows, [names[m] for m in methods])
        ax.set_ylim(-0.6, len(methods) - 0.4)
    error_ax.tick_params(labelleft=False)


def _against(summary, by, methods, names, look, rate_ax, error_ax) -> None:
    """Success rate and median error against the `by` column, one line per method."""
    frame = report_frame(summary, [by])
    x, ticks = _as_axis(frame[by])
    frame = frame.assign(_x=x)
    drawn = False
    for m in methods:
        sel = frame[frame["method"] == m].sort_values("_x")
        style = {"color": look.palette.colour(m), "marker": "o", "markersize": 3, "lw": 1.0}
        rate_ax.plot(sel["_x"], 100 * sel["success_rate"], label=names[m], **style)
        err = sel["max_position_error_median_m"].to_numpy(dtype=float) * 1e3
        keep = np.isfinite(err) & (err > 0)
        error_ax.plot(sel["_x"].to_numpy()[keep], err[keep], **style)
        drawn = drawn or bool(keep.any())
    if drawn:
        error_ax.set_yscale("log")
        error_ax.autoscale_view()
        log_ticks(error_ax.yaxis)
    rate_ax.set_ylim(-3, 103)
    rate_ax.set_ylabel("success rate [%]")
    error_ax.set_ylabel("median max error [mm]")  # ≤ the axes' height in print
    positive = x[np.isfinite(x)]
    spread = ticks is None and positive.size and positive.min() > 0
    for ax in (rate_ax, error_ax):
        ax.set_xlabel(plain_text(by))
        if ticks is not None:
            # Slanted: category names (scenario labels with grid values) are long.
            ax.set_xticks(range(len(ticks)), [plain_text(t) for t in ticks], rotation=30,
                          ha="right", rotation_mode="anchor")  # fmt: skip
        elif spread and positive.max() >= LOG_SPAN * positive.min():  # e.g. μ = 2, 20, 200
            ax.set_xscale("log")
    fig = rate_ax.figure
    fig.legend(loc="outside lower center", ncol=min(3, len(methods)),
               fontsize=look.style.legend_pt)  # fmt: skip


__all__ = ["sweep_figure"]
