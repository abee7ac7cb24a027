"""The paper's kinds of figures from any results directory (PNG and PDF).

Figures of one scenario (every method drawn over the same axes, each method
in the colour and with the label its `palette.Palette` gives it, the same in
every figure of a command and in `compare --plot`):

* ``<scenario>_path``: 3-D tool-tip path with the desired path, and its xy,
  yz and xz projections (paper Figs 4, 5, 12b).
* ``<scenario>_errors``: position and acceleration error components over
  time, one pair of panels per method (Figs 6, 11).
* ``<scenario>_joints``: joint angles with the limits and the critical areas
  drawn as bands (Figs 7, 9).
* ``<scenario>_joint_rates``: joint velocities and accelerations (Fig 10).
* ``<scenario>_torques``: joint torques (Fig 8).
* ``<scenario>_dual``: the dual variables u of each stateful method (Figs 8, 12a).

And for runs of one task that differ only in their joint-limit settings
(μ, η, on/off), ``joint4_comparison``: θ4 of each run with its critical
area, and all runs overlaid (Fig 9).

Time series are read from ``timeseries/<scenario>__<method>.parquet`` (or ``.csv``), joint
limits from the robot named in the results' ``config.toml`` and η from its
scenarios' ``joint_limits``. Curves are thinned to about `MAX_POINTS`
samples, keeping each stretch's extremes, to keep the files small.

Every figure takes a `figstyle.Look`: the screen style (tool titles, 100 dpi) or
the print style ``paper`` (3.5 or 7.2 in wide, ≥ 8 pt text, no tool titles,
300 dpi PNG and vector PDF, two methods' pairs of panels per row).
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from pydantic import ValidationError  # noqa: E402

from torqueopt_cli.core.config import JointLimitsConfig  # noqa: E402
from torqueopt_cli.core.limits import critical_boundaries  # noqa: E402
from torqueopt_cli.exceptions import ResultsError, TorqueoptError  # noqa: E402
from torqueopt_cli.figures.palette import BUILTIN_COLOURS, palette  # noqa: E402
from torqueopt_cli.figures.style import Look  # noqa: E402
from torqueopt_cli.figures.style import look as make_look  # noqa: E402
from torqueopt_cli.report.method_looks import read_configured, with_defaults  # noqa: E402
from torqueopt_cli.report.reports import plain_text  # noqa: E402
from torqueopt_cli.store.atomic import atomic_write_bytes  # noqa: E402
from torqueopt_cli.store.folder import read_results_config  # noqa: E402
from torqueopt_cli.store.paths import inside, make_dir, reading, safe_component  # noqa: E402
from torqueopt_cli.store.readers import read_summary  # noqa: E402
from torqueopt_cli.store.timeseries import read_timeseries, timeseries_file  # noqa: E402

#: Fixed colour of each built-in method, the same in every figure (`palette`).
METHOD_COLOURS = BUILTIN_COLOURS
DESIRED_STYLE = {"color": "black", "linestyle": (0, (3, 3)), "linewidth": 0.9, "zorder": 5}
LIMIT_COLOUR = "black"
BAND_COLOUR = "#999999"
#: Most samples drawn per curve.
MAX_POINTS = 1500
FORMATS = ("png", "pdf")
#: Joint-angle views extend at most this fraction of the joint's range beyond its limits.
JOINT_VIEW_MARGIN = 0.5
AXES = ("x", "y", "z")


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


# --------------------------------------------------------------------------- loading


@dataclass
class Run:
    """One (scenario, method) time series with what is needed to draw it.

    Attributes:
        results_dir: The results directory it comes from.
        scenario: Scenario name.
        method: Method row label.
        frame: The time series (`timeseries.timeseries_frame` columns).
        lower: Joint lower limits θ⁻ in [rad].
        upper: Joint upper limits θ⁺ in [rad].
        limits: The scenario's joint-limit settings (μ, η, enabled).
        trajectory: The scenario's trajectory settings.
    """

    results_dir: Path
    scenario: str
    method: str
    frame: pd.DataFrame
    lower: np.ndarray
    upper: np.ndarray
    limits: JointLimitsConfig
    trajectory: dict

    @property
    def n(self) -> int:
        return sum(1 for c in self.frame.columns if c.startswith("q") and c.endswith("_rad")
                   and c[1:-4].isdigit())  # fmt: skip

    @property
    def t(self) -> np.ndarray:
        return self.frame["t_s"].to_numpy()

    def col(self, name: str) -> np.ndarray:
        return self.frame[name].to_numpy()

    @property
    def state_columns(self) -> list[str]:
        return [c for c in self.frame.columns if c.startswith("u") and c[1:].isdigit()]

    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Inner edges of the critical areas ηθ⁻, ηθ⁺ in [rad]."""
        return critical_boundaries(self.lower, self.upper, self.limits)

    def limits_label(self) -> str:
        lim = self.limits
        if not lim.enabled:
            return f"limits ignored (η = {lim.eta:g} edges shown)"
        return f"μ = {lim.mu:g}, η = {lim.eta:g}"


def _read_config(results_dir: Path) -> dict:
    """The results' ``config.toml``: its robot table and its scenarios by name.

    Raises:
        ResultsError: Missing, unreadable, or a robot or scenarios entry of the wrong type.
    """
    path = results_dir / "config.toml"
    cfg = read_results_config(results_dir)
    for key in ("robot", "joint_limits"):
        if not isinstance(cfg.get(key, {}), dict):
            raise ResultsError(str(path), f"'{key}' must be a table")
    scenarios = cfg.get("scenarios", [])
    if not isinstance(scenarios, list) or not all(
        isinstance(sc, dict) and isinstance(sc.get("name"), str) for sc in scenarios
    ):
        raise ResultsError(str(path), "'scenarios' must be an array of tables with a name")
    for sc in scenarios:
        for key in ("joint_limits", "trajectory"):
            if not isinstance(sc.get(key, {}), dict):
                raise ResultsError(str(path), f"scenario '{sc['name']}': '{key}' must be a table")
    return cfg


def _robot_limits(results_dir: Path, cfg: dict, meta: dict) -> tuple[np.ndarray, np.ndarray]:
    from torqueopt_cli.core.robots import BUILTIN_ROBOTS, load_robot

    rc = cfg.get("robot", {})
    name = str(rc.get("name", "puma560"))
    if name not in BUILTIN_ROBOTS and not Path(name).is_absolute():
        base = results_dir
        cfg_path = meta.get("config_path")
        if cfg_path:
            base = Path(cfg_path).parent
        name = str(base / name)
    robot = load_robot(
        name,
        tip_frame=rc.get("tip_frame"),
        task=rc.get("task", "position"),
        rotor_inertia=rc.get("rotor_inertia", True),
    )
    return np.asarray(robot.lower, dtype=float), np.asarray(robot.upper, dtype=float)


def _limits(path: Path, scenario: str, table: dict) -> JointLimitsConfig:
    """A scenario's joint-limit settings from the results' config.toml."""
    try:
        return JointLimitsConfig(**table)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(map(str, first["loc"]))
        raise ResultsError(
            str(path), f"scenario '{scenario}': joint_limits.{field}: {first['msg'].lower()}"
        ) from None


def load_runs(results_dir: str | Path, methods: Iterable[str] | None = None) -> list[Run]:
    """Every run of a results directory that has a time series.

    Args:
        results_dir: A directory written by ``torqueopt run`` (or one experiment of
            ``torqueopt reproduce``).
        methods: Keep only these method labels (default: all).

    Raises:
        ResultsError: Not a results directory, a malformed summary, metadata,
            config or time series, or no time series in it.
    """
    results_dir = Path(results_dir)
    summary_path = results_dir / "summary.csv"
    with reading(results_dir):
        found = summary_path.is_file()
    if not found:
        raise ResultsError(
            str(results_dir), "no summary.csv here (not a torqueopt results directory)"
        )
    methods = None if methods is None else list(methods)
    cfg = _read_config(results_dir)
    summary, meta = read_summary(results_dir)
    folder = results_dir / "timeseries"
    files = {}
    for run in summary[["scenario", "method"]].itertuples(index=False, name=None):
        path = timeseries_file(folder, *run)  # .parquet or .csv
        if path is not None:
            files[run] = path
    runs = make_runs(results_dir, summary, cfg, meta, files, methods)
    if not runs:
        present = list(dict.fromkeys(summary["method"]))
        if methods is not None and not set(methods) & set(present):
            raise ResultsError(str(results_dir), f"no method {', '.join(methods)} in its "
                               f"summary; choose from: {', '.join(present)}")  # fmt: skip
        which = "" if methods is None else f" for methods {', '.join(methods)}"
        raise ResultsError(
            str(results_dir),
            f"no time series{which} in timeseries/ (rerun without --no-timeseries)",
        )
    return runs


def make_runs(
    results_dir: Path,
    summary: pd.DataFrame,
    cfg: dict,
    meta: dict,
    series: Mapping[tuple[str, str], pd.DataFrame | Path],
    methods: Iterable[str] | None = None,
) -> list[Run]:
    """The drawable runs of results read or kept in memory (`api.Results`).

    Args:
        results_dir: The folder (a name only, for results in memory: titles, groups).
        summary: The summary (its rows set the order).
        cfg: The resolved config (robot, scenarios' joint limits and trajectories).
        meta: The metadata (``config_path``: where a relative URDF path starts).
        series: Time series by (scenario, method): frames, or files to read.
        methods: Keep only these method labels, in this order (default: all).

    Raises:
        ResultsError: The robot cannot be loaded, or a malformed time series or setting.
    """
    try:
        lower, upper = _robot_limits(results_dir, cfg, meta)
    except TorqueoptError as exc:
        raise ResultsError(
            str(results_dir / "config.toml"), f"cannot load the robot: {exc}"
        ) from None
    scenarios = {s["name"]: s for s in cfg.get("scenarios", [])}
    wanted = None if methods is None else list(methods)
    runs = []
    for run in summary[["scenario", "method"]].itertuples(index=False, name=None):
        scenario, method = run
        if (wanted is not None and method not in wanted) or run not in series:
            continue
        frame = series[run]
        if isinstance(frame, Path):
            frame = read_timeseries(frame, len(lower))
        sc = scenarios.get(scenario, {})
        limits = _limits(
            results_dir / "config.toml",
            scenario,
            sc.get("joint_limits", cfg.get("joint_limits", {})),
        )
        runs.append(
            Run(
                results_dir, scenario, method, frame, lower, upper, limits, sc.get("trajectory", {})
            )
        )
    if wanted is not None:  # keep the requested order (it sets the drawing order)
        runs.sort(key=lambda r: (r.scenario, wanted.index(r.method)))
    return runs


# --------------------------------------------------------------------------- helpers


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


# --------------------------------------------------------------------------- figures


def plot_path(runs: list[Run], out_dir: Path, formats=FORMATS, look=None) -> list[Path]:
    """3-D tool-tip path and its xy, yz, xz projections, with the desired path."""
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


def plot_results(
    results_dir: str | Path,
    out_dir: str | Path | None = None,
    methods: Iterable[str] | None = None,
    formats: Iterable[str] = FORMATS,
    kinds: Iterable[str] | None = None,
    style: str = "default",
    colours: dict[str, str] | None = None,
    labels: dict[str, str] | None = None,
) -> list[Path]:
    """Every per-scenario figure of one results directory.

    Args:
        results_dir: A results directory with time series.
        out_dir: Where to write (default ``<results_dir>/figures``).
        methods: Method labels to draw, in drawing order (default all).
        formats: File formats (``png``, ``pdf``).
        kinds: Figure kinds (keys of `FIGURES`; default all).
        style: A key of `figstyle.STYLES` (``default`` or ``paper``).
        colours: Colour of some methods (see `palette.palette`); over the ``color`` of
            the results' config.toml (`method_looks`).
        labels: Legend text of some methods; over the config's ``display_label``.

    Returns:
        The files written.

    Raises:
        ResultsError: Not a results directory, or no time series.
        PaletteError: Unknown style, or colours or labels of methods not drawn.
    """
    results_dir = Path(results_dir)
    out = Path(out_dir) if out_dir is not None else inside(results_dir, "figures")
    figures = figures_of(kinds)
    runs = load_runs(results_dir, methods)
    configured = read_configured([results_dir])
    return draw_runs(runs, out, figures, formats, style, configured, colours, labels)


def draw_runs(
    runs: list[Run],
    out: Path,
    figures: list,
    formats: Iterable[str],
    style: str,
    configured: tuple[dict[str, str], dict[str, str]],
    colours: dict[str, str] | None,
    labels: dict[str, str] | None,
) -> list[Path]:
    """Each figure of `figures` for each scenario of `runs` (see `plot_results`).

    Args:
        configured: The configs' colours and display labels (`method_looks`), under
            `colours` and `labels`.
    """
    drawn = [r.method for r in runs]
    colours, labels = with_defaults(drawn, configured, colours, labels)
    look = make_look(drawn, style, colours, labels)
    formats = tuple(formats)
    written = []
    with look.style.context():
        for scenario in dict.fromkeys(r.scenario for r in runs):
            sel = [r for r in runs if r.scenario == scenario]
            for fig in figures:
                written += fig(sel, out, formats, look)
    return written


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


def _results_dirs(root: Path) -> list[Path]:
    """`root` itself when it is a results directory, else its result sub-directories."""
    with reading(root):
        if (root / "summary.csv").is_file():
            return [root]
        if not root.is_dir():
            raise ResultsError(str(root), "no such directory")
        subs = sorted(
            p
            for p in root.iterdir()
            if p.is_dir() and not p.name.startswith(".") and (p / "summary.csv").is_file()
        )  # fmt: skip (hidden: `outdir`'s)
    if not subs:
        raise ResultsError(str(root), "no summary.csv here or in its sub-directories "
                           "(not a torqueopt results directory)")  # fmt: skip
    return subs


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


def plot_tree(
    root: str | Path,
    out_dir: str | Path | None = None,
    methods: Iterable[str] | None = None,
    comparison: bool | None = None,
    formats: Iterable[str] = FORMATS,
    joint: int = 4,
    kinds: Iterable[str] | None = None,
    style: str = "default",
    colours: dict[str, str] | None = None,
    labels: dict[str, str] | None = None,
) -> list[Path]:
    """Figures of a results directory, or of every results directory under `root`.

    For a tree (e.g. ``results/paper``), each sub-directory's figures go to
    ``<out>/<name>/``. The joint comparison (Fig 9) is drawn for every group
    of runs of one task that differ in μ/η: automatically for a tree, always
    when `comparison` is True (an error if there is no such group), never when
    it is False.

    Args:
        root: Results directory or a directory of them.
        out_dir: Output directory (default ``<root>/figures``).
        methods: Method labels to draw (default all; missing ones are skipped).
        comparison: Draw the joint comparison (None: automatic for a tree).
        formats: File formats.
        joint: Joint of the comparison, 1-based.
        kinds: Per-scenario figure kinds (keys of `FIGURES`; default all, none: ``[]``).
        style: A key of `figstyle.STYLES` (``default`` or ``paper``).
        colours: Colour of some methods (see `palette.palette`; over the ``color`` of the
            results' config.toml, `method_looks`; the others get theirs from the set of
            methods of the whole tree, the same in every figure).
        labels: Legend text of some methods; over the configs' ``display_label``.

    Raises:
        ResultsError: Nothing to plot.
        PaletteError: Unknown style, or colours or labels of methods not drawn.
    """
    figures = figures_of(kinds)
    root = Path(root)
    # The default folder is part of the results: refused if it is a link that leads out.
    out = Path(out_dir) if out_dir is not None else inside(root, "figures")
    dirs = _results_dirs(root)
    tree = dirs != [root]
    wanted = None if methods is None else list(dict.fromkeys(methods))
    loaded: list[tuple[Path, list[Run]]] = []
    errors = []
    for d in dirs:
        try:
            loaded.append((d, load_runs(d, wanted)))
        except ResultsError as exc:
            if not tree:
                raise
            errors.append(str(exc))
    all_runs = [r for _, runs in loaded for r in runs]
    if not all_runs:
        raise ResultsError(str(root), "no time series to plot: " + "; ".join(errors))
    drawn = [r.method for r in all_runs]
    configured = read_configured(d for d, _ in loaded)
    colours, labels = with_defaults(drawn, configured, colours, labels)
    look = make_look(drawn, style, colours, labels)
    groups: list[list[Run]] = []
    if tree if comparison is None else comparison:
        preferred = None
        if wanted and "dual_network" not in wanted:
            preferred = wanted[0]
        groups = comparison_groups(all_runs, preferred)
        if not groups and comparison:  # checked before drawing anything
            raise ResultsError(
                str(root),
                "no runs of one task that differ in their joint-limit settings (μ, η) to compare",
            )
    written: list[Path] = []
    with look.style.context():
        for d, runs in loaded:
            target = inside(out, safe_component(d.name)) if tree else out
            for scenario in dict.fromkeys(r.scenario for r in runs):
                sel = [r for r in runs if r.scenario == scenario]
                for fig in figures:
                    written += fig(sel, target, tuple(formats), look)
        for g_i, group in enumerate(groups):
            stem = f"joint{joint}_comparison" + (f"_{g_i + 1}" if len(groups) > 1 else "")
            written += plot_joint_comparison(group, out, joint, formats, stem, look)
    return written


__all__ = [
    "METHOD_COLOURS",
    "default_look",
    "Run",
    "comparison_groups",
    "draw_runs",
    "figures_of",
    "load_runs",
    "make_runs",
    "method_colour",
    "plot_joint_comparison",
    "plot_results",
    "plot_tree",
]
