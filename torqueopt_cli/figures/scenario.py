"""The figures of one scenario: every method drawn over the same axes.

Each is written as ``<scenario>_<kind>`` (`FIGURES`, ``plot --kind``):

* ``<scenario>_path``: 3-D tool-tip path with the desired path, and its xy,
  yz and xz projections (paper Figs 4, 5, 12b).
* ``<scenario>_errors``: position and acceleration error components over
  time, one pair of panels per method (Figs 6, 11).
* ``<scenario>_joints``: joint angles with the limits and the critical areas
  drawn as bands (Figs 7, 9).
* ``<scenario>_joint_rates``: joint velocities and accelerations (Fig 10).
* ``<scenario>_torques``: joint torques (Fig 8).
* ``<scenario>_dual``: the dual variables u of each stateful method (Figs 8, 12a).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.figures.curves import (
    BAND_COLOUR,
    DESIRED_STYLE,
    LIMIT_COLOUR,
    _keep,
    _thin,
    default_look,
    method_style,
)
from torqueopt_cli.figures.layout import (
    FORMATS,
    JOINT_VIEW_MARGIN,
    _draw_limits,
    _fit_ylim,
    _layout,
    _legend,
    _near_limits,
    _pair_grid,
    _save,
    _stem,
    _title,
    pyplot,
)
from torqueopt_cli.figures.runs import Run
from torqueopt_cli.figures.scatter import plain_text
from torqueopt_cli.figures.style import Look

AXES = ("x", "y", "z")


def plot_path(runs: list[Run], out_dir: Path, formats=FORMATS, look=None) -> list[Path]:
    """3-D tool-tip path and its xy, yz, xz projections, with the desired path."""
    plt = pyplot()
    look = look or default_look(runs)
    st_ = look.style
    ref = runs[0]
    fig = plt.figure(figsize=st_.size((10, 8.5), 6.6))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    proj = [fig.add_subplot(2, 2, k) for k in (2, 3, 4)]
    pairs = [(0, 1), (1, 2), (0, 2)]
    idx = _thin(len(ref.frame))
    desired = np.stack([ref.col(f"r_desired_{a}_m")[idx] for a in AXES], axis=1)
    ax3.plot(*desired.T, **DESIRED_STYLE)
    for (i, j), ax in zip(pairs, proj, strict=True):
        ax.plot(desired[:, i], desired[:, j], **DESIRED_STYLE)
    for r in runs:
        k = _thin(len(r.frame))
        des = np.stack([r.col(f"r_desired_{a}_m")[k] for a in AXES], axis=1)
        err = np.stack([r.col(f"e_{a}_m")[k] for a in AXES], axis=1)
        tip = des - err
        st = method_style(r.method, look)
        ax3.plot(*tip.T, color=st["color"], lw=st["linewidth"], ls=st.get("linestyle", "-"))
        for (i, j), ax in zip(pairs, proj, strict=True):
            ax.plot(tip[:, i], tip[:, j], **st)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("tool-tip path", fontsize=st_.title_pt)
    for (i, j), ax in zip(pairs, proj, strict=True):
        ax.set_xlabel(f"{AXES[i]} [m]")
        ax.set_ylabel(f"{AXES[j]} [m]")
        ax.set_title(f"{AXES[i]}{AXES[j]} projection", fontsize=st_.title_pt)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    _title(fig, ref, "tool-tip path", look)
    rows = _legend(fig, runs, look, [("desired", DESIRED_STYLE)])
    _layout(fig, look, rows)
    return _save(fig, out_dir, _stem(ref, "path"), formats, st_.dpi)


def plot_errors(runs: list[Run], out_dir: Path, formats=FORMATS, look=None) -> list[Path]:
    """Position [mm] and acceleration [mm/s²] error components, a pair of panels per method."""
    plt = pyplot()
    look = look or default_look(runs)
    st = look.style
    ref = runs[0]
    fig, pairs = _pair_grid(len(runs), look, 1.9, 1.35)
    dashes = {"x": "-", "y": "--", "z": ":"}
    for r, (ax_p, ax_a) in zip(runs, pairs, strict=True):
        t = r.t
        colour = look.palette.colour(r.method)
        for a in AXES:
            e, edd = 1e3 * r.col(f"e_{a}_m"), 1e3 * r.col(f"edd_{a}_m_s2")
            k, kk = _keep(e), _keep(edd)
            ax_p.plot(t[k], e[k], color=colour, ls=dashes[a], lw=1.0, label=f"$e_{a}$")
            ax_a.plot(t[kk], edd[kk], color=colour, ls=dashes[a], lw=1.0,
                      label=rf"$\ddot e_{a}$")  # fmt: skip
        name = plain_text(look.palette.label(r.method))
        if st.titles:
            ax_p.set_ylabel(f"{name}\ne [mm]", fontsize=st.label_pt)
        else:  # the method names its pair of panels
            ax_p.set_title(name, fontsize=st.title_pt, loc="left")
            ax_p.set_ylabel("e [mm]", fontsize=st.label_pt)
        ax_a.set_ylabel("ë [mm/s²]", fontsize=st.label_pt)
        for ax in (ax_p, ax_a):
            ax.grid(alpha=0.3)
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
            if st.titles:
                ax.legend(fontsize=st.note_pt, ncol=3, loc="upper left", frameon=False)
    rows = 0
    if st.titles:
        pairs[0][0].set_title("position error components", fontsize=st.title_pt)
        pairs[0][1].set_title("acceleration error components", fontsize=st.title_pt)
    else:  # print: the components' line styles once, under the figure (narrow panels)
        handles = [plt.Line2D([], [], color="black", ls=dashes[a], lw=1.0) for a in AXES]
        fig.legend(handles, [f"{a} component" for a in AXES], loc="lower center", ncol=3,
                   fontsize=st.legend_pt, frameon=False)  # fmt: skip
        rows = 1
    _title(fig, ref, "tracking errors (desired − actual)", look)
    _layout(fig, look, rows)
    return _save(fig, out_dir, _stem(ref, "errors"), formats, st.dpi)


def _joint_grid(n: int, look: Look, figsize=(11, 6.5)):
    plt = pyplot()
    cols = 3 if n > 4 else 2
    rows = math.ceil(n / cols)
    size = look.style.size(figsize, 1.55 * rows + 0.9)
    fig, axes = plt.subplots(rows, cols, figsize=size, sharex=True, squeeze=False)
    flat = axes.ravel()
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def plot_joints(runs: list[Run], out_dir: Path, formats=FORMATS, look=None) -> list[Path]:
    """Joint angles [rad] with the limits (lines) and critical areas (bands)."""
    look = look or default_look(runs)
    st = look.style
    ref = runs[0]
    n = ref.n
    fig, axes = _joint_grid(n, look)
    e_lo, e_hi = ref.edges
    for i, ax in enumerate(axes):
        series = []
        for r in runs:
            y = r.col(f"q{i + 1}_rad")
            k = _keep(y)
            ax.plot(r.t[k], y[k], **method_style(r.method, look))
            series.append((r.method, y))
        lo, hi = float(ref.lower[i]), float(ref.upper[i])
        _draw_limits(ax, lo, hi, float(e_lo[i]), float(e_hi[i]))
        kept = np.concatenate([y for _, y in series])
        near = _near_limits(kept, lo, hi, float(e_lo[i]), float(e_hi[i]))
        margin = JOINT_VIEW_MARGIN * (hi - lo)
        _fit_ylim(ax, series, near, clip=(lo - margin, hi + margin), look=look)
        ax.set_title(f"joint {i + 1}", fontsize=st.title_pt)
        ax.set_ylabel(f"θ{i + 1} [rad]")
        ax.grid(alpha=0.3)
    for ax in axes[-min(3, n) :]:
        ax.set_xlabel("t [s]")
    _title(fig, ref, "joint angles", look)
    band = {"color": BAND_COLOUR, "alpha": 0.4, "linewidth": 6}
    rows = _legend(fig, runs, look, [("limit θ±", {"color": LIMIT_COLOUR, "linewidth": 0.9}),
                                     ("critical area", band)])  # fmt: skip
    _layout(fig, look, rows)
    return _save(fig, out_dir, _stem(ref, "joints"), formats, st.dpi)


def plot_joint_rates(runs: list[Run], out_dir: Path, formats=FORMATS, look=None) -> list[Path]:
    """Joint velocities [rad/s] and accelerations [rad/s²], a pair of panels per joint."""
    look = look or default_look(runs)
    st = look.style
    ref = runs[0]
    n = ref.n
    fig, pairs = _pair_grid(n, look, 1.45, 1.2)
    for i, pair in enumerate(pairs):
        for ax, (name, unit, sym) in zip(
            pair,
            [(f"qd{i + 1}_rad_s", "rad/s", "θ̇"), (f"qdd{i + 1}_rad_s2", "rad/s²", "θ̈")],
            strict=True,
        ):
            series = []
            for r in runs:
                y = r.col(name)
                k = _keep(y)
                ax.plot(r.t[k], y[k], **method_style(r.method, look))
                series.append((r.method, y))
            _fit_ylim(ax, series, look=look)
            ax.set_ylabel(f"{sym}{i + 1} [{unit}]", fontsize=st.label_pt)
            ax.grid(alpha=0.3)
    if st.titles:
        pairs[0][0].set_title("joint velocities", fontsize=st.title_pt)
        pairs[0][1].set_title("joint accelerations", fontsize=st.title_pt)
    _title(fig, ref, "joint velocities and accelerations", look)
    rows = _legend(fig, runs, look)
    _layout(fig, look, rows)
    return _save(fig, out_dir, _stem(ref, "joint_rates"), formats, st.dpi)


def plot_torques(runs: list[Run], out_dir: Path, formats=FORMATS, look=None) -> list[Path]:
    """Joint torques τ = Hθ̈ + b [N·m], one panel per joint."""
    look = look or default_look(runs)
    st = look.style
    ref = runs[0]
    fig, axes = _joint_grid(ref.n, look)
    for i, ax in enumerate(axes):
        series = []
        for r in runs:
            y = r.col(f"tau{i + 1}_Nm")
            k = _keep(y)
            ax.plot(r.t[k], y[k], **method_style(r.method, look))
            series.append((r.method, y))
        _fit_ylim(ax, series, look=look)
        ax.set_title(f"joint {i + 1}", fontsize=st.title_pt)
        ax.set_ylabel(f"τ{i + 1} [N·m]")
        ax.grid(alpha=0.3)
    for ax in axes[-min(3, len(axes)) :]:
        ax.set_xlabel("t [s]")
    _title(fig, ref, "joint torques", look)
    rows = _legend(fig, runs, look)
    _layout(fig, look, rows)
    return _save(fig, out_dir, _stem(ref, "torques"), formats, st.dpi)


def plot_dual(runs: list[Run], out_dir: Path, formats=FORMATS, look=None) -> list[Path]:
    """Dual variables u(t) of each stateful method (task rows [N], joint rows [N·m])."""
    plt = pyplot()
    stateful = [r for r in runs if r.state_columns]
    if not stateful:
        return []
    look = look or default_look(runs)
    st = look.style
    ref = stateful[0]
    m = sum(1 for a in AXES if f"e_{a}_m" in ref.frame.columns)
    # One method per row even in print: stateful methods are few, their legends wide.
    fig, pairs = _pair_grid(len(stateful), look, 2.6, 1.6, per_row=1)
    cmap = plt.get_cmap("tab10")
    for r, (ax_t, ax_j) in zip(stateful, pairs, strict=True):
        cols = r.state_columns
        for c_i, c in enumerate(cols):
            ax = ax_t if c_i < m else ax_j
            y = r.col(c)
            k = _keep(y)
            ax.plot(r.t[k], y[k], color=cmap(c_i % 10), lw=1.0, label=c)
        name = plain_text(look.palette.label(r.method))
        if st.titles:
            ax_t.set_ylabel(f"{name}\nu1…u{m} [N]", fontsize=st.label_pt)
        else:
            ax_t.set_title(name, fontsize=st.title_pt, loc="left")
            ax_t.set_ylabel(f"u1…u{m} [N]", fontsize=st.label_pt)
        ax_j.set_ylabel(f"u{m + 1}…u{len(cols)} [N·m]", fontsize=st.label_pt)
        for ax in (ax_t, ax_j):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=st.note_pt, ncol=3, loc="best", frameon=False)
    if st.titles:
        pairs[0][0].set_title("task-row dual variables (equality constraints)",
                              fontsize=st.title_pt)  # fmt: skip
        pairs[0][1].set_title("joint-row dual variables (acceleration bounds)",
                              fontsize=st.title_pt)  # fmt: skip
    _title(fig, ref, "dual decision variables u", look)
    _layout(fig, look)
    return _save(fig, out_dir, _stem(ref, "dual"), formats, st.dpi)


#: The per-scenario figures by kind (`plot --kind`), in drawing order.
FIGURES = {
    "path": plot_path,
    "errors": plot_errors,
    "joints": plot_joints,
    "rates": plot_joint_rates,
    "torques": plot_torques,
    "dual": plot_dual,
}


def figures_of(kinds: Iterable[str] | None) -> list:
    """The drawing functions of figure `kinds` (keys of `FIGURES`; None: all).

    Raises:
        ResultsError: An unknown kind (named as ``--kind``).
    """
    if kinds is None:
        return list(FIGURES.values())
    kinds = list(kinds)
    bad = [k for k in kinds if k not in FIGURES]
    if bad:
        raise ResultsError(
            "--kind", f"unknown figure kind '{bad[0]}'; choose from {', '.join(FIGURES)}"
        )
    return [FIGURES[k] for k in FIGURES if k in kinds]


__all__ = [
    "AXES",
    "FIGURES",
    "figures_of",
    "plot_dual",
    "plot_errors",
    "plot_joint_rates",
    "plot_joints",
    "plot_path",
    "plot_torques",
]
