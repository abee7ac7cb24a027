"""What every figure shares around its curves, and writing it to files.

Grids of panels, axis ranges fitted to the data (and to the joint limits it comes near),
limit lines and critical-area bands, the legend under the figure, the tool's titles, the
layout, and the PNG and PDF files (drawn with matplotlib's Agg backend, each file written
atomically).

Every figure takes a `figures.style.Look`: the screen style (tool titles, 100 dpi) or
the print style ``paper`` (3.5 or 7.2 in wide, ≥ 8 pt text, no tool titles,
300 dpi PNG and vector PDF, two methods' pairs of panels per row).
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from torqueopt_cli.figures.curves import BAND_COLOUR, LIMIT_COLOUR, method_style
from torqueopt_cli.figures.runs import Run
from torqueopt_cli.figures.scatter import plain_text
from torqueopt_cli.figures.style import Look
from torqueopt_cli.store.atomic import atomic_write_bytes
from torqueopt_cli.store.paths import inside, make_dir, safe_component

FORMATS = ("png", "pdf")
#: Joint-angle views extend at most this fraction of the joint's range beyond its limits.
JOINT_VIEW_MARGIN = 0.5


def pyplot():
    """matplotlib's pyplot on the Agg backend (files, no screen), imported when a figure is
    first drawn: not at import, which would slow every command's and the API's start-up and
    switch a notebook's backend before it draws anything of torqueopt's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _stem(run: Run, kind: str) -> str:
    """File stem of a per-scenario figure: the scenario as one safe name, then the kind."""
    return f"{safe_component(run.scenario)}_{kind}"


def _save(fig, out_dir: Path, stem: str, formats: Iterable[str], dpi: int = 100) -> list[Path]:
    """Write `fig` as ``out_dir/<stem>.<format>`` for each format, each file atomically.

    Args:
        dpi: Resolution of raster formats [dots per inch] (PDF is vector).

    Raises:
        ResultsError: The folder or a file cannot be written, or a name would leave
            `out_dir`.
    """
    plt = pyplot()
    try:
        make_dir(out_dir)
        paths = []
        for fmt in formats:
            path = inside(out_dir, f"{stem}.{fmt}")
            buf = io.BytesIO()
            fig.savefig(
                buf, dpi=dpi, format=fmt, metadata={"CreationDate": None} if fmt == "pdf" else None
            )
            atomic_write_bytes(path, buf.getvalue())
            paths.append(path)
    finally:
        plt.close(fig)
    return paths


def _fit_ylim(
    ax,
    series: list[tuple[str, np.ndarray]],
    extra: Iterable[float] = (),
    clip: tuple[float, float] | None = None,
    look: Look | None = None,
) -> None:
    """Fit the y axis to every method's data and the `extra` values.

    With `clip` = (lo, hi), the view never extends beyond it; methods whose
    data leave it are named in a note on the axes (e.g. a joint driven far
    beyond its physical range by a method that ignores the limits).
    """
    finite = [(m, y[np.isfinite(y)]) for m, y in series]
    finite = [(m, y) for m, y in finite if y.size]
    if not finite:
        return
    lo = min(float(y.min()) for _, y in finite)
    hi = max(float(y.max()) for _, y in finite)
    for v in extra:
        lo, hi = min(lo, v), max(hi, v)
    clipped = []
    if clip is not None:
        clipped = [m for m, y in finite if y.min() < clip[0] or y.max() > clip[1]]
        lo, hi = max(lo, clip[0]), min(hi, clip[1])
    pad = 0.06 * (hi - lo) if hi > lo else max(abs(hi), 1e-12) * 0.1 + 1e-15
    ax.set_ylim(lo - pad, hi + pad)
    if clipped:
        names = [look.palette.label(m) if look else m for m in dict.fromkeys(clipped)]
        size = look.style.note_pt if look else 6
        ax.text(0.01, 0.98, plain_text("off scale: " + ", ".join(names)),
                transform=ax.transAxes, ha="left", va="top", fontsize=size,
                color="#555555")  # fmt: skip


def _legend(fig, runs: list[Run], look: Look, extra: list[tuple[str, dict]] = ()) -> int:
    """One legend under the figure: the `extra` entries, then each method; its row count."""
    plt = pyplot()
    handles, labels = [], []
    for label, style in extra:
        handles.append(plt.Line2D([], [], **style))
        labels.append(label)
    for method in dict.fromkeys(r.method for r in runs):
        st = method_style(method, look)
        st.pop("zorder", None)
        handles.append(plt.Line2D([], [], **st))
        labels.append(plain_text(look.palette.label(method)))
    ncol = min(len(labels), 6)
    fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=look.style.legend_pt,
               frameon=False)  # fmt: skip
    return math.ceil(len(labels) / ncol)


def _title(fig, run: Run, what: str, look: Look) -> None:
    """The tool's title (scenario, what is drawn, the limit settings); none in print."""
    if look.style.titles:
        fig.suptitle(f"{plain_text(run.scenario)}: {what}  [{run.limits_label()}]", fontsize=10)


def _layout(fig, look: Look, legend_rows: int = 0) -> None:
    """Tight layout leaving room for the title (if drawn) and `legend_rows` of legend."""
    height = fig.get_size_inches()[1]
    bottom = (legend_rows * 1.6 * look.style.legend_pt / 72 + 0.12) / height if legend_rows else 0
    top = 1 - 0.4 / height if look.style.titles else 1
    fig.tight_layout(rect=(0, min(bottom, 0.3), 1, top))
    # tight_layout leaves a placeholder layout engine, and with any engine set savefig
    # draws the whole figure once more before drawing it (a quarter of a figure's cost).
    fig.set_layout_engine(None)


def _near_limits(y: np.ndarray, lo: float, hi: float, e_lo: float, e_hi: float) -> list[float]:
    """Limit values to bring into view: those the data comes close to."""
    if not np.isfinite(y).any():
        return []
    ymin, ymax = float(np.nanmin(y)), float(np.nanmax(y))
    span = max(ymax - ymin, 0.05)
    out = []
    if ymin <= e_lo + 0.5 * span:
        out += [lo, e_lo]
    if ymax >= e_hi - 0.5 * span:
        out += [hi, e_hi]
    return out


def _draw_limits(ax, lo: float, hi: float, e_lo: float, e_hi: float) -> None:
    """Limit lines and critical-area bands (drawn beyond the view harmlessly)."""
    ax.axhspan(lo, e_lo, color=BAND_COLOUR, alpha=0.25, lw=0, zorder=0)
    ax.axhspan(e_hi, hi, color=BAND_COLOUR, alpha=0.25, lw=0, zorder=0)
    ax.axhline(lo, color=LIMIT_COLOUR, lw=0.9, zorder=1)
    ax.axhline(hi, color=LIMIT_COLOUR, lw=0.9, zorder=1)


def _pair_grid(
    count: int, look: Look, screen_row_in: float, print_row_in: float, per_row: int | None = None
):
    """`count` pairs of panels (e.g. position and acceleration error of each method).

    The screen style gives each pair a row; the print style puts `Style.per_row`
    pairs side by side (six methods: three rows of four panels, not six of two).
    The lowest panel of each column carries the time axis.

    Returns:
        The figure and a list of `count` (left, right) axes pairs.
    """
    plt = pyplot()
    per = min(look.style.per_row if per_row is None else per_row, count)
    rows, cols = math.ceil(count / per), 2 * per
    size = look.style.size((10, screen_row_in * rows + 1.2), print_row_in * rows + 0.9)
    fig, axes = plt.subplots(rows, cols, figsize=size, sharex=True, squeeze=False)
    pairs = [(axes[i // per, 2 * (i % per)], axes[i // per, 2 * (i % per) + 1])
             for i in range(count)]  # fmt: skip
    used = {id(ax) for pair in pairs for ax in pair}
    for c in range(cols):
        column = [axes[r, c] for r in range(rows) if id(axes[r, c]) in used]
        for ax in axes[:, c]:
            ax.set_visible(id(ax) in used)
        column[-1].xaxis.set_tick_params(labelbottom=True)
        column[-1].set_xlabel("t [s]")
    return fig, pairs


__all__ = [
    "FORMATS",
    "JOINT_VIEW_MARGIN",
]
