"""The joint comparison (paper Fig 9): runs of one task that differ only in their joint limits.

For runs of one task that differ only in their joint-limit settings (μ, η, on/off),
``joint4_comparison``: θ4 of each run with its critical area, and all runs overlaid.
`comparison_groups` finds such runs among those of several results directories.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from torqueopt_cli.figures.curves import LIMIT_COLOUR, _keep, default_look, method_style
from torqueopt_cli.figures.layout import (
    FORMATS,
    JOINT_VIEW_MARGIN,
    _draw_limits,
    _fit_ylim,
    _layout,
    _near_limits,
    _save,
    pyplot,
)
from torqueopt_cli.figures.runs import Run
from torqueopt_cli.figures.scatter import plain_text
from torqueopt_cli.figures.style import Look


def plot_joint_comparison(
    runs: list[Run],
    out_dir: Path,
    joint: int = 4,
    formats: Iterable[str] = FORMATS,
    stem: str = "joint4_comparison",
    look: Look | None = None,
) -> list[Path]:
    """θ_joint of runs of one task that differ in μ/η (paper Fig 9).

    One panel per run with its critical area, then all runs overlaid.
    """
    plt = pyplot()
    look = look or default_look(runs)
    st = look.style
    j = joint - 1
    k_runs = len(runs)
    cols = 2 if k_runs > 1 else 1
    rows = math.ceil(k_runs / cols)
    fig = plt.figure(figsize=st.size((10, 2.6 * (rows + 1) + 0.6), 1.8 * (rows + 1) + 0.3))
    grid = fig.add_gridspec(rows + 1, cols)
    cmap = plt.get_cmap("viridis")
    colours = [cmap(i / max(k_runs - 1, 1) * 0.85) for i in range(k_runs)]
    overlay = fig.add_subplot(grid[rows, :])
    lo, hi = float(runs[0].lower[j]), float(runs[0].upper[j])
    all_y = []
    for idx, r in enumerate(runs):
        ax = fig.add_subplot(grid[idx // cols, idx % cols])
        y = r.col(f"q{joint}_rad")
        k = _keep(y)
        all_y.append(y)
        e_lo, e_hi = (float(v[j]) for v in r.edges)
        _draw_limits(ax, lo, hi, e_lo, e_hi)
        ax.plot(r.t[k], y[k], **method_style(r.method, look))
        margin = JOINT_VIEW_MARGIN * (hi - lo)
        _fit_ylim(ax, [(r.method, y)], _near_limits(y, lo, hi, e_lo, e_hi),
                  clip=(lo - margin, hi + margin), look=look)  # fmt: skip
        where = (
            r.scenario if r.results_dir.name == r.scenario else f"{r.results_dir.name}/{r.scenario}"
        )
        ax.set_title(f"{plain_text(where)}: {r.limits_label()}", fontsize=st.title_pt)
        ax.set_ylabel(f"θ{joint} [rad]")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        overlay.plot(r.t[k], y[k], color=colours[idx], lw=1.3, label=r.limits_label())
        overlay.axhline(e_lo, color=colours[idx], lw=0.7, ls=":")
    overlay.axhline(lo, color=LIMIT_COLOUR, lw=0.9, label=f"θ{joint}⁻ = {lo:.3f} rad")
    start = _parting_time(runs, joint)
    t_end = max(float(r.t[-1]) for r in runs)
    left = 0.0 if start is None else start
    ys = np.concatenate([y[r.t >= left] for r, y in zip(runs, all_y, strict=True)])
    e_min = min(float(r.edges[0][j]) for r in runs)
    top = float(np.nanmax(ys))
    bottom = min(float(np.nanmin(ys)), lo, e_min)
    pad = 0.06 * (top - bottom)
    overlay.set_ylim(bottom - pad, top + pad)
    overlay.set_xlim(left, t_end)
    span = f" from t = {start:g} s, shortly before they part" if start is not None else ""
    overlay.set_xlabel("t [s]")
    overlay.set_ylabel(f"θ{joint} [rad]")
    if st.titles:
        overlay.set_title(
            f"all runs{span} (dotted: each run's critical-area edge ηθ{joint}⁻)",
            fontsize=st.title_pt,
        )
        fig.suptitle(f"joint {joint}: effect of the joint-limit settings "
                     f"({plain_text(look.palette.label(runs[0].method))})",
                     fontsize=10)  # fmt: skip
    else:
        overlay.set_title(f"all runs{span}", fontsize=st.title_pt)
    overlay.grid(alpha=0.3)
    overlay.legend(fontsize=st.legend_pt, loc="upper left", ncol=3, frameon=False)
    _layout(fig, look)
    return _save(fig, out_dir, stem, tuple(formats), st.dpi)


def _parting_time(runs: list[Run], joint: int, tol: float = 1e-3) -> float | None:
    """Whole second 1 s before the runs' θ_joint first differ by more than `tol` [rad].

    None when they part within the first second (or never): the overlay then shows it all.
    """
    ts = [r.t for r in runs]
    n = min(len(t) for t in ts)
    if n < 2 or not all(np.allclose(t[:n], ts[0][:n]) for t in ts):
        return None
    ys = np.stack([r.col(f"q{joint}_rad")[:n] for r in runs])
    apart = np.flatnonzero(np.ptp(ys, axis=0) > tol)
    if not apart.size:
        return None
    start = math.floor(float(ts[0][apart[0]]) - 1.0)
    return float(start) if start >= 1.0 else None


def comparison_groups(runs: list[Run], method: str | None = None) -> list[list[Run]]:
    """Groups of runs of the same trajectory that differ in their joint-limit settings.

    Within a group one method is used: `method` if given, else ``dual_network``
    when every run has it, else the first method every run has.
    """
    by_task: dict[str, list[Run]] = {}
    for r in runs:
        by_task.setdefault(json.dumps(r.trajectory, sort_keys=True), []).append(r)
    groups = []
    for task_runs in by_task.values():
        keys = {}
        for r in task_runs:
            keys.setdefault((str(r.results_dir), r.scenario), []).append(r)
        if len(keys) < 2:
            continue
        common = set.intersection(*({r.method for r in rs} for rs in keys.values()))
        if method is not None:
            chosen = method if method in common else None
        elif "dual_network" in common:
            chosen = "dual_network"
        else:
            order = [r.method for r in task_runs]
            chosen = next((m for m in order if m in common), None)
        if chosen is None:
            continue
        group = [next(r for r in rs if r.method == chosen) for rs in keys.values()]
        settings = {r.limits.model_dump_json() for r in group}
        if len(settings) > 1:
            groups.append(group)
    return groups


__all__ = [
    "comparison_groups",
    "plot_joint_comparison",
]
