"""The speed–accuracy picture: per method and accuracy profile, time vs max primal residual.

From any results (configs/accuracy/line_limits_profiles.toml runs every QP backend under
every profile): one table (`table`) and one figure (`figure`), log axes, one colour per
method (the row's label without its ``-<profile>`` suffix) and one marker per profile.
"""

from __future__ import annotations

import math

import pandas as pd

from torqueopt_cli.figures.style import look as make_look
from torqueopt_cli.methods.accuracy import PROFILES

#: The table's columns: summary column → header.
COLUMNS = {
    "method": "method",
    "accuracy": "profile",
    "status": "status",
    "solve_time_median_us": "solve time (median) [µs]",
    "max_primal_residual": "max primal res.",
    "max_dual_residual": "max dual res.",
    "max_duality_gap": "max duality gap",
    "max_cost_error": "max cost error",
}
_MARKERS = {"default": "o", "low_accuracy": "v", "mid_accuracy": "s", "high_accuracy": "^"}


def base_method(label: str, profile: str) -> str:
    """The method a row ran (its label without the ``-<profile>`` suffix of `qp:*` rows)."""
    suffix = f"-{profile}"
    return label[: -len(suffix)] if profile and label.endswith(suffix) else label


def rows(frame: pd.DataFrame) -> pd.DataFrame:
    """The rows with a profile, sorted by method then profile (`PROFILES` order)."""
    if "accuracy" not in frame:
        return frame.iloc[0:0]
    sub = frame[frame["accuracy"].fillna("").astype(str) != ""].copy()
    sub["base"] = [base_method(m, p) for m, p in zip(sub["method"], sub["accuracy"], strict=True)]
    order = {p: i for i, p in enumerate(PROFILES)}
    sub["_order"] = sub["accuracy"].map(order)
    return sub.sort_values(["scenario", "base", "_order"]).drop(columns="_order")


def table(frame: pd.DataFrame) -> str:
    """The picture's table in Markdown (one row per run with a profile)."""
    sub = rows(frame)
    scenarios = list(dict.fromkeys(sub["scenario"]))
    out = []
    for sc in scenarios:
        part = sub[sub["scenario"] == sc]
        out.append(f"Scenario {sc}: speed and accuracy per method and profile.\n")
        out.append("| " + " | ".join(COLUMNS.values()) + " |")
        out.append(
            "| " + " | ".join("---" if i < 3 else "---:" for i in range(len(COLUMNS))) + " |"
        )
        for r in part.to_dict("records"):
            cells = [str(r["base"]), str(r["accuracy"]), str(r["status"])]
            for key in list(COLUMNS)[3:]:
                v = float(r[key]) if key in r else float("nan")
                cells.append(_number(v, 3 if key == "solve_time_median_us" else 1))
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out) if out else "No run with an accuracy profile.\n"


def _number(v: float, digits: int) -> str:
    if not math.isfinite(v):
        return "—"
    if digits == 3:
        return f"{v:.3g}"
    return f"{v:.1e}"


def figure(frame: pd.DataFrame, look=None):
    """Median solve time [µs] (y) vs max primal residual (x), log axes; one line per method
    through its profiles, the `palette` colour of the method, a marker per profile (hollow:
    status ``inaccurate``).
    A residual of exactly 0 is drawn at 1e-17 (below double precision); failed runs are
    left out (the table lists them).

    Returns:
        A `matplotlib.figure.Figure` (Agg canvas).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    sub = rows(frame)
    methods = list(dict.fromkeys(sub["base"]))
    look = look or make_look(methods)
    fig = Figure(figsize=(7.0, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for method in methods:
        part = sub[(sub["base"] == method) & sub["status"].isin(["ok", "inaccurate"])]
        x = [max(float(v), 1e-17) for v in part["max_primal_residual"]]
        y = [float(v) for v in part["solve_time_median_us"]]
        colour = look.palette.colour(method)
        ax.plot(x, y, color=colour, linewidth=0.8, alpha=0.6, zorder=2)
        for xi, yi, p, st in zip(x, y, part["accuracy"], part["status"], strict=True):
            # An inaccurate run (past its profile's tolerances) is drawn hollow.
            face = "white" if st == "inaccurate" else colour
            edge = colour if st == "inaccurate" else "black"
            ax.scatter(xi, yi, facecolors=face, marker=_MARKERS.get(p, "o"), s=40,
                       edgecolors=edge, linewidths=1.0 if st == "inaccurate" else 0.5,
                       zorder=3)  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("max primal residual over the run's steps")
    ax.set_ylabel("median per-step solve time [µs]")
    ax.grid(True, which="both", alpha=0.3)
    style = {"linestyle": "", "markeredgecolor": "black"}
    handles = [
        Line2D([], [], marker="o", color=look.palette.colour(m), label=m, **style) for m in methods
    ]
    profiles = [Line2D([], [], marker=_MARKERS[p], color="0.6", label=p, **style) for p in PROFILES]
    fig.legend(handles=handles, title="method", loc="outside right upper", fontsize="small")
    fig.legend(handles=profiles, title="profile", loc="outside right lower", fontsize="small")
    return fig
