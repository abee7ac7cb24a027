"""Comparison reports: summary frames in, Markdown, LaTeX or tidy CSV tables out.

Everything here is a pure function of the summary frame(s) read by
`readers.read_summary`; the command line glue lives in `cli_compare`.

Conventions (stated once, used by every format):

* Metric units come from `schema.SUMMARY_COLUMNS`; tables show them scaled by
  `DISPLAY_UNITS` (m → mm, m/s² → mm/s²; µs, N·m, J·s, rad kept) with
  `SIGNIFICANT` significant figures. The tidy CSV keeps SI units and full
  precision.
* Which way is better is declared once per metric in `METRICS`; the best value
  (lower, or higher for ``min_limit_margin_rad``) is set in bold. Values equal
  to the best at the displayed precision are all bold (ties).
* A run whose status is not ``ok`` is shown as its status and failure time,
  e.g. ``infeasible @ 3.26 s``, never as numbers, and never competes for best.
* Aggregates per method across scenarios follow qpbenchmark: success rate and
  shifted geometric means normalised to the best method (see `aggregates`).
"""

from __future__ import annotations

import io
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from torqueopt_cli.core.oneline import control_character, one_line
from torqueopt_cli.exceptions import CompareError, ResultsError
from torqueopt_cli.store import columns
from torqueopt_cli.store.folder import read_results_config
from torqueopt_cli.store.schema import SUMMARY_COLUMNS

Better = columns.Better
Relative = columns.Relative


@dataclass(frozen=True)
class MetricSpec:
    """How a summary column is shown and compared.

    Attributes:
        label: Short column header (unit appended from `SUMMARY_COLUMNS`).
        better: ``"lower"`` or ``"higher"`` is better, or None (not ranked).
        relative: How `--baseline` compares a value with the baseline's:
            ``"ratio"`` (value / baseline) or ``"difference"`` (value − baseline).
        floor: Noise floor in the SI unit: two values below it count as equal.
    """

    label: str
    better: Better
    relative: Relative
    floor: float = 0.0


#: Every numeric summary column that can be reported (declared in `columns.SUMMARY`).
METRICS: dict[str, MetricSpec] = {
    name: MetricSpec(c.label, c.better, c.relative, c.floor)
    for name, c in columns.SUMMARY.items()
    if c.label is not None and c.kind != "text"
}
#: Text columns a table may show (never ranked, not in the tidy CSV, which holds numbers).
TEXT_METRICS = ("loop",)

#: Default relative tolerance of ties: values within 1 % of the best are bold too.
TIE_RTOL = 0.01

#: SI unit of `SUMMARY_COLUMNS` → (unit shown in tables, factor applied to the value).
DISPLAY_UNITS = columns.DISPLAY_UNITS

#: Significant figures of every number shown in a Markdown or LaTeX table.
SIGNIFICANT = 3

DEFAULT_SCENARIO_METRIC = "max_position_error_m"
DEFAULT_METHOD_METRICS = (
    "max_position_error_m",
    "max_acceleration_error_m_s2",
    "torque_cost",
    "limit_violation_rad",
    "min_limit_margin_rad",
    "solve_time_median_us",
)

#: Shifts of the shifted geometric means (in the column's SI unit) and their wording.
TIME_SHIFT_US = 10.0
ERROR_SHIFT_M = 1e-6
#: Shift of the residuals' shifted geometric means: the floor of double-precision noise on
#: the PUMA 560's step QPs (qpbenchmark's 10 suits its scaled test problems, but would
#: make every residual here read 0).
RESIDUAL_SHIFT = 1e-12
#: The residuals `aggregates` averages (summary column → its name in the aggregates).
RESIDUALS = {
    "max_primal_residual": "sgm_max_primal_residual",
    "max_dual_residual": "sgm_max_dual_residual",
    "max_duality_gap": "sgm_max_duality_gap",
}
#: A failed run counts as this max position error (or its own value if larger): task lost.
FAILED_POSITION_ERROR_M = 1.0
#: Scenario name of the aggregate rows in the tidy CSV (cannot be a scenario name).
AGGREGATE_SCENARIO = "*"

CSV_COLUMNS = ("scenario", "method", "metric", "value", "unit", "status")


# --------------------------------------------------------------------------- inputs


def combine(summaries: list[tuple[str, pd.DataFrame]]) -> pd.DataFrame:
    """Concatenate summary frames, refusing a (scenario, method) run given twice.

    Args:
        summaries: (source path as given, frame from `read_summary`) pairs.

    Returns:
        One frame, rows in input order, with a ``source`` column added.

    Raises:
        ResultsError: Empty summary, or a run present twice (naming both files).
    """
    seen: dict[tuple[str, str], str] = {}
    frames = []
    for source, frame in summaries:
        if frame.empty:
            raise ResultsError(source, "summary has no runs")
        dup = frame.duplicated(["scenario", "method"])
        if dup.any():
            row = frame[dup].iloc[0]
            raise ResultsError(
                source, f"run '{row['scenario']} / {row['method']}' appears twice in this summary"
            )
        for key in zip(frame["scenario"], frame["method"], strict=True):
            if key in seen:
                raise ResultsError(
                    source,
                    f"run '{key[0]} / {key[1]}' is also in {seen[key]}; "
                    "each scenario × method may appear once",
                )
        seen.update(dict.fromkeys(zip(frame["scenario"], frame["method"], strict=True), source))
        frames.append(frame.assign(source=source))
    return pd.concat(frames, ignore_index=True)


def _short_commit(commit: str) -> str:
    dirty = commit.endswith("-dirty")
    base = commit.removesuffix("-dirty")
    return base[:12] + ("-dirty" if dirty else "")


def version_warning(metas: list[tuple[str, dict[str, Any]]]) -> str | None:
    """One line describing mixed package versions or git commits, or None.

    Args:
        metas: (source, metadata.json contents) pairs; empty metadata is skipped.
    """
    known = [(s, m) for s, m in metas if m]
    if len(known) < 2:
        return None
    parts = []
    versions: dict[str, list[str]] = {}
    for _, meta in known:
        packages = meta.get("packages")
        if not isinstance(packages, dict):
            continue
        for name, version in packages.items():
            seen = versions.setdefault(str(name), [])
            if str(version) not in seen:
                seen.append(str(version))
    mixed = [f"{name} {' vs '.join(v)}" for name, v in versions.items() if len(v) > 1]
    if mixed:
        parts.append("package versions (" + ", ".join(mixed) + ")")
    commits: list[str] = []
    for _, meta in known:
        commit = str(meta.get("git_commit", "unknown"))
        if commit not in commits:
            commits.append(commit)
    if len(commits) > 1:
        parts.append("git commits (" + " vs ".join(_short_commit(c) for c in commits) + ")")
    if not parts:
        return None
    return "results mix " + " and ".join(parts) + "; numbers may not be comparable"


#: What a comparison should not mix, as `setup_warning` names it.
SETUP_FIELDS = {"robot": "robots", "dt_s": "control periods dt", "integrator": "integrators"}


def read_config_toml(folder: Path) -> dict:
    """A results folder's config.toml as a dict ({} when missing or unreadable)."""
    try:
        return read_results_config(folder)
    except ResultsError:  # only the integrators come from it: a comparison leaves them out
        return {}


def setup_of(frame: pd.DataFrame, meta: dict, cfg: dict) -> dict[str, list[str]]:
    """Robot, control periods and integrators of one input (`setup_warning`).

    dt comes from the summary (per run); the robot from the metadata or the config; the
    integrators from the config (`cfg`: config.toml's data), scenario overrides included.
    """
    setup: dict[str, list[str]] = {
        "dt_s": [f"{float(v):g} s" for v in dict.fromkeys(frame["dt_s"]) if v == v]
    }
    robot = meta.get("robot") or (cfg.get("robot") or {}).get("name")
    if robot:
        setup["robot"] = [str(robot)]
    sim = cfg.get("simulation") if isinstance(cfg.get("simulation"), dict) else None
    if sim is not None:
        default = str(sim.get("integrator", "euler"))
        integrators = [default]
        for sc in cfg.get("scenarios", []):
            own = sc.get("simulation", {}) if isinstance(sc, dict) else {}
            if isinstance(own, dict):
                integrators.append(str(own.get("integrator", default)))
        setup["integrator"] = list(dict.fromkeys(integrators))
    return setup


def setup_warning(setups: list[tuple[str, dict[str, list[str]]]]) -> str | None:
    """One line naming the robots, control periods or integrators the inputs mix, or None.

    Args:
        setups: (source, {field of `SETUP_FIELDS`: values in that source}) pairs; a field
            a source does not know (no config.toml) is left out of the comparison.
    """
    parts = []
    for key, words in SETUP_FIELDS.items():
        seen: list[str] = []
        for _, setup in setups:
            for value in setup.get(key, []):
                if value not in seen:
                    seen.append(value)
        if len(seen) > 1:
            parts.append(f"{words} ({' vs '.join(seen)})")
    if not parts:
        return None
    return "results mix " + ", ".join(parts) + "; their numbers are not like for like"


def _suggest(name: str, choices: list[str]) -> str:
    import difflib

    close = difflib.get_close_matches(name, choices, n=1)
    hint = f"did you mean '{close[0]}'? " if close else ""
    return f"{hint}choose from: {', '.join(choices)}"


def select_scenarios(frame: pd.DataFrame, scenarios: list[str] | None) -> pd.DataFrame:
    """Keep the rows of the given scenarios (all when None or empty).

    Raises:
        CompareError: A scenario is not in the results.
    """
    if not scenarios:
        return frame
    available = list(dict.fromkeys(frame["scenario"]))
    for name in scenarios:
        if name not in available:
            raise CompareError(
                f"--scenario: no scenario '{name}' in the results; " + _suggest(name, available)
            )
    return frame[frame["scenario"].isin(scenarios)].reset_index(drop=True)


def check_metrics(metrics: list[str]) -> list[str]:
    """Check metric names against `METRICS`.

    Raises:
        CompareError: Unknown or non-numeric column.
    """
    for name in metrics:
        if name not in METRICS and name not in TEXT_METRICS:
            raise CompareError(
                f"--metrics: '{name}' is not a numeric summary column or "
                f"{', '.join(TEXT_METRICS)}; " + _suggest(name, [*METRICS, *TEXT_METRICS])
            )
    return list(dict.fromkeys(metrics))


def check_baseline(frame: pd.DataFrame, baseline: str | None) -> None:
    """Raises `CompareError` when `baseline` is given and is not a method of `frame`."""
    methods = list(dict.fromkeys(frame["method"]))
    if baseline is not None and baseline not in methods:
        raise CompareError(
            f"--baseline: no method '{baseline}' in the results; " + _suggest(baseline, methods)
        )


# --------------------------------------------------------------------------- numbers


def display_unit(metric: str) -> tuple[str, float]:
    """Unit shown for `metric` and the factor from its SI value, e.g. ``("mm", 1e3)``."""
    unit = SUMMARY_COLUMNS[metric][0]
    return DISPLAY_UNITS.get(unit, (unit, 1.0))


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


def status_text(row: dict[str, Any] | pd.Series) -> str:
    """``ok``, or the failure status with its simulated time, e.g. ``infeasible @ 3.26 s``."""
    status = str(row["status"])
    if status == "ok":
        return status
    t = row.get("failure_time_s", float("nan"))
    if t is None or not math.isfinite(float(t)):
        return status
    return f"{status} @ {float(t):.4g} s"


def failure_note(frame: pd.DataFrame) -> str | None:
    """Why the failed runs of `frame` failed: each one's status, time and message; the
    inaccurate runs apart (they ran the whole task), each with why.

    The message is the one recorded in the run's row (a QP backend's own status, e.g.
    ``highs: Infeasible``, and the LP's verdict on the step's constraints). None when
    every run is ok.
    """
    failed, inaccurate = [], []
    for r in frame.to_dict("records"):
        if str(r["status"]) == "ok":
            continue
        message = r.get("message")
        detail = f": {message}" if isinstance(message, str) and message.strip() else ""
        if str(r["status"]) == "inaccurate":  # ran through: not a failure (README, Status)
            inaccurate.append(f"{r['scenario']} × {r['method']}{detail}")
        else:
            failed.append(f"{r['scenario']} × {r['method']}, {status_text(r)}{detail}")
    parts = []
    if failed:
        parts.append("Failed runs: " + "; ".join(failed) + ".")
    if inaccurate:
        parts.append("Inaccurate runs (the whole task ran, past the accuracy profile's "
                     "tolerances): " + "; ".join(inaccurate) + ".")  # fmt: skip
    return " ".join(parts) or None


# --------------------------------------------------------------------------- aggregates


def shifted_geometric_mean(values: np.ndarray, shift: float) -> float:
    """exp(mean(ln(x + shift))) − shift, the shifted geometric mean of qpbenchmark.

    Args:
        values: Non-negative values, in the unit of `shift`.
        shift: Shift in the same unit (dampens the weight of tiny values).
    """
    values = np.asarray(values, dtype=float)
    return float(np.exp(np.mean(np.log(values + shift))) - shift)


def _penalised(frame: pd.DataFrame, column: str, floor: np.ndarray | float) -> np.ndarray:
    """`column` where the run is ok and finite; else max(value, floor) with NaN → floor."""
    value = frame[column].to_numpy(dtype=float)
    floor_arr = np.broadcast_to(np.asarray(floor, dtype=float), value.shape)
    failed = (frame["status"] != "ok").to_numpy() | ~np.isfinite(value)
    return np.where(failed, np.fmax(np.nan_to_num(value, nan=-np.inf), floor_arr), value)


@dataclass
class Aggregates:
    """Per-method aggregates across scenarios (see `aggregates`).

    Attributes:
        table: One row per method: ``runs``, ``ok``, ``success_rate`` (fraction),
            ``sgm_solve_time_median_us`` [µs], ``sgm_solve_time_median_us_rel``,
            ``sgm_max_position_error_m`` [m], ``sgm_max_position_error_m_rel``.
        scenarios: Scenarios aggregated over (run by every method).
        left_out: Scenarios left out because some method did not run them.
    """

    table: pd.DataFrame
    scenarios: list[str]
    left_out: list[str] = field(default_factory=list)


def aggregates(frame: pd.DataFrame) -> Aggregates:
    """Success rate and normalised shifted geometric means per method, qpbenchmark style.

    Only scenarios that every method ran are aggregated. For each method:

    * ``success_rate``: fraction of its runs with status ``ok``;
    * ``sgm_solve_time_median_us``: shifted geometric mean (shift `TIME_SHIFT_US`)
      of the per-step median solve time; a failed run counts as its control
      period dt (the real-time budget of a step), or its measured time if larger;
    * ``sgm_max_position_error_m``: same with shift `ERROR_SHIFT_M` of the max
      position error; a failed run counts as `FAILED_POSITION_ERROR_M` (1 m,
      the task is lost), or its measured error if larger;
    * ``*_rel``: the mean divided by the smallest mean over methods (best = 1.0);
    * ``inaccurate``: its runs that ran through but exceeded their accuracy profile's
      tolerances (status ``inaccurate``: not successes, and not failures either, as in
      qpbenchmark); ``accuracy``: the profiles its runs ran with;
    * ``sgm_max_primal_residual``, ``sgm_max_dual_residual``, ``sgm_max_duality_gap``:
      shifted geometric means (shift `RESIDUAL_SHIFT`) of the runs' max residuals
      (`optimality`), over the runs that measured them (NaN: none did).
    * ``loop``: the simulation loop(s) its runs ran on (the summary's ``loop``), so that a
      solve time is read with the loop that measured it.

    Args:
        frame: Combined summary frame.
    """
    methods = list(dict.fromkeys(frame["method"]))
    scenarios = list(dict.fromkeys(frame["scenario"]))
    per = frame.groupby("scenario")["method"].nunique()
    common = [s for s in scenarios if per[s] == len(methods)]
    left_out = [s for s in scenarios if s not in common]
    sub = frame[frame["scenario"].isin(common)]
    rows = []
    for method in methods:
        m = sub[sub["method"] == method]
        times = _penalised(m, "solve_time_median_us", m["dt_s"].to_numpy(dtype=float) * 1e6)
        errors = _penalised(m, "max_position_error_m", FAILED_POSITION_ERROR_M)
        ok = int((m["status"] == "ok").sum())
        loops = m["loop"] if "loop" in m else pd.Series([], dtype=str)
        profiles = m["accuracy"] if "accuracy" in m else pd.Series([], dtype=str)
        residuals = {}
        for column, name in RESIDUALS.items():
            v = m[column].to_numpy(dtype=float) if column in m else np.zeros(0)
            v = v[np.isfinite(v)]  # measured runs only (failed runs are counted apart)
            residuals[name] = shifted_geometric_mean(v, RESIDUAL_SHIFT) if v.size else np.nan
        rows.append(
            {
                "method": method,
                "loop": ", ".join(sorted({str(v) for v in loops if str(v) not in ("", "nan")})),
                "accuracy": ", ".join(
                    sorted({str(v) for v in profiles if str(v) not in ("", "nan")})
                ),
                "runs": len(m),
                "ok": ok,
                "inaccurate": int((m["status"] == "inaccurate").sum()),
                **residuals,
                "success_rate": ok / len(m) if len(m) else float("nan"),
                "sgm_solve_time_median_us": shifted_geometric_mean(times, TIME_SHIFT_US)
                if len(m)
                else float("nan"),
                "sgm_max_position_error_m": shifted_geometric_mean(errors, ERROR_SHIFT_M)
                if len(m)
                else float("nan"),
            }
        )
    table = pd.DataFrame(rows)
    for col in ("sgm_solve_time_median_us", "sgm_max_position_error_m"):
        best = table[col].min()
        table[f"{col}_rel"] = table[col] / best if best > 0 else float("nan")
    return Aggregates(table, common, left_out)


def aggregate_note(agg: Aggregates) -> str:
    """The sentence that states how the aggregates were computed (shown under the table)."""
    t = agg.table
    best_time = t.loc[t["sgm_solve_time_median_us"].idxmin()] if len(t) else None
    best_err = t.loc[t["sgm_max_position_error_m"].idxmin()] if len(t) else None
    text = (
        f"Aggregates over the {len(agg.scenarios)} scenarios run by every method "
        f"({', '.join(agg.scenarios)}): shifted geometric mean exp(mean ln(x + s)) − s, "
        f"normalised so that the best method is 1.00; s = {TIME_SHIFT_US:g} µs for the median "
        f"per-step solve time, s = {ERROR_SHIFT_M * 1e6:g} µm for the max position error. "
        f"A failed run counts as its control period dt for solve time and as "
        f"{FAILED_POSITION_ERROR_M:g} m for position error (or its measured value if larger). "
        f"Runs 'inaccurate' (past their accuracy profile's tolerances) are neither successes "
        f"nor failures; the residuals' means (s = {RESIDUAL_SHIFT:g}, not normalised) are over "
        f"the runs that measured them."
    )
    if best_time is not None and best_err is not None:
        text += (
            f" Best: {format_number(best_time['sgm_solve_time_median_us'], 'markdown')} µs "
            f"({best_time['method']}), "
            f"{format_number(best_err['sgm_max_position_error_m'] * 1e3, 'markdown')} mm "
            f"({best_err['method']})."
        )
    if agg.left_out:
        text += f" Left out (not run by every method): {', '.join(agg.left_out)}."
    return text


# --------------------------------------------------------------------------- table model


@dataclass
class Cell:
    """One table cell: text, or a display-scaled number rendered per format.

    Attributes:
        text: Literal text (labels, statuses); used when `value` is None.
        value: Number already scaled to the displayed unit.
        bold: Best in its column or row.
        span: Columns covered (a failed run's status across its metric columns).
    """

    text: str | None = None
    value: float | None = None
    bold: bool = False
    span: int = 1


@dataclass
class Table:
    """A rendered-format-independent table.

    Attributes:
        title: One-line description (Markdown line above the table, LaTeX caption).
        header: Column headers (units included).
        rows: Body rows; a row's spans add up to ``len(header)``.
        align: One of ``l``/``r`` per column.
        groups: Optional LaTeX spanner row: (text, columns) pairs.
        corner: Markdown replacement of the first header cell when `groups` is set.
        notes: Sentences printed under the table.
    """

    title: str
    header: list[str]
    rows: list[list[Cell]]
    align: str
    groups: list[tuple[str, int]] | None = None
    corner: str | None = None
    notes: list[str] = field(default_factory=list)


def _tied(v: float, best: float, rtol: float, floor: float) -> bool:
    """Whether `v` ties with `best`: equal as shown, within `rtol` of it, or both below `floor`."""
    if round_sig(v) == round_sig(best):
        return True
    if abs(v) <= floor and abs(best) <= floor:
        return True
    return abs(v - best) <= rtol * abs(best)


def _best_flags(
    values: list[float | None], better: Better, rtol: float = TIE_RTOL, floor: float = 0.0
) -> list[bool]:
    """Which values tie with the best (`_tied`; None: failed or missing).

    Args:
        values: The values, in the unit shown.
        better: Which way is better (None: not ranked, nothing bold).
        rtol: Relative tolerance of a tie.
        floor: Noise floor in the unit shown (values below it are all equal).
    """
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if better is None or not finite:
        return [False] * len(values)
    best = min(finite) if better == "lower" else max(finite)
    return [v is not None and math.isfinite(v) and _tied(v, best, rtol, floor) for v in values]


def _relative(
    value: float, base: float, kind: Relative, displayed: bool = False, floor: float = 0.0
) -> float:
    """value / base or value − base (NaN when undefined).

    With `displayed`, a difference below half the last shown digit of the
    larger operand (at `SIGNIFICANT` figures) is returned as 0: it is noise
    at the precision the table shows the values with. Two values below the
    column's noise `floor` are equal (ratio 1, difference 0); a ratio to a
    baseline below the floor is noise over noise, NaN (shown as —).
    """
    if not (math.isfinite(value) and math.isfinite(base)):
        return float("nan")
    if displayed and abs(base) <= floor:
        if abs(value) <= floor:
            return 0.0 if kind == "difference" else 1.0
        if kind == "ratio":
            return float("nan")
    if kind == "difference":
        diff = value - base
        ref = max(abs(value), abs(base))
        if displayed and ref > 0:
            quantum = 10.0 ** (math.floor(math.log10(ref)) - (SIGNIFICANT - 1))
            if abs(diff) < 0.5 * quantum:
                return 0.0
        return diff
    if base == 0:
        return 1.0 if value == 0 else float("nan")
    return value / base


def _header(metric: str) -> str:
    unit, _ = display_unit(metric)
    label = METRICS[metric].label
    return f"{label}\n[{unit}]" if unit else label


def _relative_header(prefix: str, metric: str, baseline: str) -> str:
    spec = METRICS[metric]
    if spec.relative == "ratio":
        return f"{prefix}\n÷ {baseline}"
    unit, _ = display_unit(metric)
    return f"{prefix}\n− {baseline}" + (f"\n[{unit}]" if unit else "")


def _direction_note(metrics: list[str], per: str, rtol: float = TIE_RTOL) -> str:
    ranked = [m for m in metrics if m in METRICS]
    higher = [METRICS[m].label for m in ranked if METRICS[m].better == "higher"]
    text = f"Best {per} in bold (lower is better"
    text += f"; higher is better for {', '.join(higher)})" if higher else ")"
    floors = [f"{METRICS[m].label} {_floor_text(m)}" for m in ranked if METRICS[m].floor > 0]
    ties = f"within {rtol * 100:.3g} % of the best" if rtol > 0 else "equal as shown"
    text += f"; values {ties}"
    if floors:
        text += f", or both below the noise floor ({', '.join(floors)}),"
    text += " are ties, all bold"
    return text + "; failed runs show their status and the simulated time of the failure."


def _floor_text(metric: str) -> str:
    unit, scale = display_unit(metric)
    return f"{format_number(METRICS[metric].floor * scale, 'markdown', sig=1)} {unit}".strip()


def _text_value(row: dict[str, Any], metric: str) -> str:
    """A text column's cell (e.g. ``loop``): its value, — when absent (older results)."""
    value = row.get(metric)
    return "—" if value is None or str(value) in ("", "nan") else str(value)


def scenario_table(
    frame: pd.DataFrame, metric: str, baseline: str | None = None, rtol: float = TIE_RTOL
) -> Table:
    """Rows = scenarios, columns = methods, for one metric; best per row in bold.

    Args:
        frame: Combined summary frame.
        metric: A key of `METRICS` or `TEXT_METRICS`.
        baseline: Method whose value the other methods are compared with (extra columns).
        rtol: Relative tolerance of ties with the best value.
    """
    if metric in TEXT_METRICS:
        return _scenario_text_table(frame, metric)
    spec = METRICS[metric]
    unit, scale = display_unit(metric)
    methods = list(dict.fromkeys(frame["method"]))
    scenarios = list(dict.fromkeys(frame["scenario"]))
    others = [m for m in methods if m != baseline] if baseline else []
    runs = {(r["scenario"], r["method"]): r for r in frame.to_dict("records")}
    header = ["scenario", *methods]
    header += [_relative_header(m, metric, baseline) for m in others]
    rows = []
    for sc in scenarios:
        cells = [Cell(text=sc)]
        values: list[float | None] = []
        for m in methods:
            r = runs.get((sc, m))
            values.append(None if r is None or r["status"] != "ok" else float(r[metric]) * scale)
        flags = _best_flags(values, spec.better, rtol, spec.floor * scale)
        for m, v, bold in zip(methods, values, flags, strict=True):
            r = runs.get((sc, m))
            if r is None:
                cells.append(Cell(text="—"))
            elif v is None:
                cells.append(Cell(text=status_text(r)))
            else:
                cells.append(Cell(value=v, bold=bold))
        base = runs.get((sc, baseline)) if baseline else None
        for m in others:
            r = runs.get((sc, m))
            if r is None or base is None or r["status"] != "ok" or base["status"] != "ok":
                cells.append(Cell(text="—"))
                continue
            rel = _relative(float(r[metric]), float(base[metric]), spec.relative, True, spec.floor)
            cells.append(Cell(value=rel * (scale if spec.relative == "difference" else 1.0)))
        rows.append(cells)
    label = f"{spec.label} [{unit}]" if unit else spec.label
    groups = [("", 1), (label, len(methods))]
    if others:
        groups.append((f"relative to {baseline}", len(others)))
    notes = [_direction_note([metric], "per scenario", rtol)]
    if others:
        notes.append(
            f"Relative columns: method {'÷' if spec.relative == 'ratio' else '−'} {baseline}, "
            f"— where either run failed"
            + (" or the baseline's value is below the noise floor." if spec.floor else ".")
        )
    why = failure_note(frame[frame["scenario"].isin(scenarios)])
    if why:
        notes.append(why)
    return Table(
        title=f"{label} per scenario (rows) and method (columns).",
        header=header,
        rows=rows,
        align="l" + "r" * (len(header) - 1),
        groups=groups,
        corner=label,
        notes=notes,
    )


def _scenario_text_table(frame: pd.DataFrame, metric: str) -> Table:
    """A text column (e.g. ``loop``) per scenario (rows) and method (columns); nothing bold."""
    methods = list(dict.fromkeys(frame["method"]))
    runs = {(r["scenario"], r["method"]): r for r in frame.to_dict("records")}
    rows = []
    for sc in dict.fromkeys(frame["scenario"]):
        cells = [Cell(text=sc)]
        for m in methods:
            r = runs.get((sc, m))
            cells.append(Cell(text="—" if r is None else _text_value(r, metric)))
        rows.append(cells)
    return Table(
        title=f"{metric} per scenario (rows) and method (columns).",
        header=["scenario", *methods],
        rows=rows,
        align="l" * (len(methods) + 1),
        groups=[("", 1), (metric, len(methods))],
        corner=metric,
    )


def method_table(
    frame: pd.DataFrame,
    scenario: str,
    metrics: list[str],
    baseline: str | None = None,
    rtol: float = TIE_RTOL,
) -> Table:
    """Rows = methods, columns = metrics, for one scenario; best per column in bold.

    Args:
        frame: Combined summary frame.
        scenario: The scenario shown.
        metrics: Keys of `METRICS` or `TEXT_METRICS`, in column order (text columns
            are shown as they are, never ranked, and get no relative column).
        baseline: Method the others are compared with (extra columns, one per metric).
        rtol: Relative tolerance of ties with the best value.
    """
    sub = frame[frame["scenario"] == scenario]
    rows_by_method = {r["method"]: r for r in sub.to_dict("records")}
    ranked = [m for m in metrics if m in METRICS]
    header = ["method", *(m if m in TEXT_METRICS else _header(m) for m in metrics)]
    if baseline:
        header += [_relative_header(METRICS[m].label, m, baseline) for m in ranked]
    flags: dict[str, list[bool]] = {}
    for metric in ranked:
        scale = display_unit(metric)[1]
        values = [
            float(r[metric]) * scale if r["status"] == "ok" else None
            for r in rows_by_method.values()
        ]
        flags[metric] = _best_flags(values, METRICS[metric].better, rtol,
                                    METRICS[metric].floor * scale)  # fmt: skip
    base = rows_by_method.get(baseline) if baseline else None
    rows = []
    for i, (method, r) in enumerate(rows_by_method.items()):
        cells = [Cell(text=method)]
        if r["status"] != "ok":
            cells.append(Cell(text=status_text(r), span=len(header) - 1))
            rows.append(cells)
            continue
        for metric in metrics:
            if metric in TEXT_METRICS:
                cells.append(Cell(text=_text_value(r, metric)))
                continue
            scale = display_unit(metric)[1]
            cells.append(Cell(value=float(r[metric]) * scale, bold=flags[metric][i]))
        if baseline:
            for metric in ranked:
                spec = METRICS[metric]
                if base is None or base["status"] != "ok":
                    cells.append(Cell(text="—"))
                    continue
                rel = _relative(
                    float(r[metric]), float(base[metric]), spec.relative, True, spec.floor
                )
                if spec.relative == "difference":
                    rel *= display_unit(metric)[1]
                cells.append(Cell(value=rel))
        rows.append(cells)
    notes = [_direction_note(metrics, "per column", rtol)]
    if baseline:
        notes.append(
            f"Relative columns compare each method with {baseline} (÷: ratio, −: difference; "
            "—: a ratio to a value below the noise floor)."
        )
    why = failure_note(frame[frame["scenario"] == scenario])
    if why:
        notes.append(why)
    align = "l" + "".join("l" if m in TEXT_METRICS else "r" for m in metrics)
    return Table(
        title=f"Scenario {scenario}: metrics (columns) per method (rows).",
        header=header,
        rows=rows,
        align=align + "r" * (len(header) - len(align)),
        notes=notes,
    )


def aggregate_table(agg: Aggregates, rtol: float = TIE_RTOL) -> Table:
    """The aggregates as a table (success rate and normalised shifted geometric means)."""
    t = agg.table
    rate = [float(v) * 100 for v in t["success_rate"]]
    time_rel = [float(v) for v in t["sgm_solve_time_median_us_rel"]]
    err_rel = [float(v) for v in t["sgm_max_position_error_m_rel"]]
    best_rate = _best_flags(rate, "higher", rtol)
    best_time = _best_flags(time_rel, "lower", rtol)
    best_err = _best_flags(err_rel, "lower", rtol)
    residuals = {
        name: [float(v) for v in t[name]] if name in t else [float("nan")] * len(t)
        for name in RESIDUALS.values()
    }
    best_res = {name: _best_flags(v, "lower", rtol) for name, v in residuals.items()}
    rows = []
    for i, r in enumerate(t.to_dict("records")):
        rows.append(
            [
                Cell(text=r["method"]),
                Cell(text=r["loop"] or "—"),
                Cell(text=f"{r['ok']}/{r['runs']}"),
                Cell(value=rate[i], bold=best_rate[i]),
                Cell(value=time_rel[i], bold=best_time[i]),
                Cell(value=err_rel[i], bold=best_err[i]),
                Cell(text=r.get("accuracy") or "—"),
                Cell(text=str(r.get("inaccurate", 0))),
                *(
                    Cell(value=v[i], bold=best_res[name][i])
                    if math.isfinite(v[i])
                    else Cell(text="—")
                    for name, v in residuals.items()
                ),
            ]
        )
    return Table(
        title="Aggregates per method across scenarios.",
        header=[
            "method",
            "loop",
            "runs ok",
            "success rate\n[%]",
            "solve time\n(shifted geom.\nmean, rel.)",
            "max pos. err.\n(shifted geom.\nmean, rel.)",
            "accuracy",
            "inaccurate",
            "max primal res.\n(shifted geom.\nmean)",
            "max dual res.\n(shifted geom.\nmean)",
            "max duality gap\n(shifted geom.\nmean)",
        ],
        rows=rows,
        align="llrrrrlrrrr",
        notes=[aggregate_note(agg)],
    )


# --------------------------------------------------------------------------- Markdown

_MD_SPECIAL = re.compile(r"([\\`*|<>])")
_MD_UNDERSCORE = re.compile(r"(?<![A-Za-z0-9])_|_(?![A-Za-z0-9])")


def markdown_escape(text: str) -> str:
    """Escape what would break a GitHub Markdown table cell or start emphasis (and make
    it one line)."""
    text = _MD_SPECIAL.sub(r"\\\1", one_line(text))
    return _MD_UNDERSCORE.sub(r"\\_", text)


def _md_cell(cell: Cell) -> str:
    text = (
        format_number(cell.value, "markdown")
        if cell.value is not None
        else markdown_escape(cell.text or "")
    )
    return f"**{text}**" if cell.bold and text else text


def render_markdown(table: Table, caption: str | None = None) -> str:
    """GitHub-flavoured Markdown: a title line, the table, then its notes."""
    header = list(table.header)
    if table.groups and table.corner:
        header[0] = table.corner
    lines = [f"*{markdown_escape(caption or table.title)}*", ""]
    lines.append("| " + " | ".join(markdown_escape(h.replace("\n", " ")) for h in header) + " |")
    lines.append("|" + "|".join(":---" if a == "l" else "---:" for a in table.align) + "|")
    for row in table.rows:
        cells = []
        for cell in row:  # no column spans in Markdown: the text, then dashes
            cells += [_md_cell(cell)] + ["—"] * (cell.span - 1)
        lines.append("| " + " | ".join(cells) + " |")
    if table.notes:
        lines.append("")
        lines.append(" ".join(markdown_escape(n) for n in table.notes))
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- LaTeX

_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    # Printed as — ¡ ¿ in the default OT1 font encoding.
    "|": r"\textbar{}",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    # Unicode that pdflatex's default inputenc does not know, in the textcomp forms.
    "µ": r"\textmu{}",
    "²": r"\textsuperscript{2}",
    "·": r"\textperiodcentered{}",
    "÷": r"\textdiv{}",
    "−": r"\textminus{}",
    "×": r"\texttimes{}",
    "—": "---",
    "–": "--",
    "∫": r"$\int$",
    "τ": r"$\tau$",
}
_SUPERSCRIPT_RUN = "[⁻⁰¹²³⁴⁵⁶⁷⁸⁹]+"
_LATEX_RE = re.compile("|".join([_SUPERSCRIPT_RUN, *(re.escape(k) for k in _LATEX_SPECIAL)]))
_FROM_SUPERSCRIPT = str.maketrans("⁻⁰¹²³⁴⁵⁶⁷⁸⁹", "-0123456789")


def _latex_sub(match: re.Match[str]) -> str:
    text = match.group(0)
    if text in _LATEX_SPECIAL:
        return _LATEX_SPECIAL[text]
    ascii_text = text.translate(_FROM_SUPERSCRIPT).replace("-", r"\textminus{}")
    return f"\\textsuperscript{{{ascii_text}}}"


def latex_escape(text: str) -> str:
    r"""Escape LaTeX specials (\ & % $ # _ { } ~ ^ | < >), map the Unicode used in units,
    and make the text one line (a blank line would end a paragraph: ``\caption`` refuses it)."""
    return _LATEX_RE.sub(_latex_sub, one_line(text))


def _si_number(value: float) -> str:
    """A number as siunitx parses it in an ``S`` column: ``0.00790``, ``4.95e-11``."""
    text = format_number(value, "markdown")
    if "×10" in text:
        mantissa, exponent = text.split("×10")
        text = f"{mantissa}e{exponent.translate(_FROM_SUPERSCRIPT)}"
    return text


def _table_format(texts: list[str]) -> str:
    """siunitx ``table-format`` reserving room for every number of a column, e.g. ``-1.3e-2``."""
    ints = decimals = exp_digits = 0
    sign = exp_sign = False
    for text in texts:
        sign |= text.startswith("-")
        mantissa, _, exponent = text.lstrip("-").partition("e")
        whole, _, frac = mantissa.partition(".")
        ints, decimals = max(ints, len(whole)), max(decimals, len(frac))
        if exponent:
            exp_sign |= exponent.startswith("-")
            exp_digits = max(exp_digits, len(exponent.lstrip("-")))
    fmt = ("-" if sign else "") + f"{max(ints, 1)}.{decimals}"
    if exp_digits:
        fmt += "e" + ("-" if exp_sign else "") + str(exp_digits)
    return fmt


def _latex_cell(cell: Cell, s_column: bool = False) -> str:
    """A body cell; in a siunitx ``S`` column numbers are bare and text is braced."""
    if cell.value is not None and s_column and math.isfinite(cell.value):
        number = _si_number(cell.value)
        return f"\\bfseries {number}" if cell.bold else number  # \bfseries: robust since 2020
    if cell.value is not None:
        body = format_number(cell.value, "latex")
        if body == "---":
            text = body
        else:
            text = f"$\\mathbf{{{body}}}$" if cell.bold else f"${body}$"
    else:
        text = latex_escape(cell.text or "")
        if cell.bold:
            text = f"\\textbf{{{text}}}"
    if cell.span > 1:
        return f"\\multicolumn{{{cell.span}}}{{c}}{{{text}}}"
    return f"{{{text}}}" if s_column else text  # braced: siunitx leaves it as text


def _latex_header(text: str) -> str:
    """A header cell; lines split at ``\\n`` are stacked in a nested tabular."""
    lines = [latex_escape(line) for line in text.split("\n")]
    if len(lines) == 1:
        return lines[0]
    body = r" \\ ".join("{" + line + "}" for line in lines)  # braces: a line may start with [
    return f"\\begin{{tabular}}[b]{{@{{}}c@{{}}}}{body}\\end{{tabular}}"


def _s_columns(table: Table) -> list[str | None]:
    """Per column: its siunitx ``table-format`` if it holds numbers, else None."""
    formats: list[str | None] = []
    for c in range(len(table.header)):
        texts, col_of = [], {}
        for row in table.rows:
            col = 0
            for cell in row:
                col_of[id(cell)] = col
                col += cell.span
            texts += [
                _si_number(cell.value)
                for cell in row
                if col_of[id(cell)] == c and cell.span == 1
                and cell.value is not None and math.isfinite(cell.value)
            ]  # fmt: skip
        formats.append(_table_format(texts) if texts and c > 0 else None)
    return formats


def _latex_tabular(table: Table, siunitx: bool = False) -> list[str]:
    s_formats = _s_columns(table) if siunitx else [None] * len(table.header)
    align = "".join(
        f"S[table-format={f}]" if f is not None else a
        for a, f in zip(table.align, s_formats, strict=True)
    )
    lines = [f"  \\begin{{tabular}}{{{align}}}", "    \\toprule"]
    if table.groups:
        parts, rules, col = [], [], 1
        for text, width in table.groups:
            if text:
                parts.append(f"\\multicolumn{{{width}}}{{c}}{{{latex_escape(text)}}}")
                rules.append(f"\\cmidrule(lr){{{col}-{col + width - 1}}}")
            else:
                parts += [""] * width
            col += width
        lines.append("    " + " & ".join(parts) + r" \\")
        lines.append("    " + " ".join(rules))
    heads = [
        f"{{{_latex_header(h)}}}" if f is not None else _latex_header(h)
        for h, f in zip(table.header, s_formats, strict=True)
    ]
    lines.append("    " + " & ".join(heads) + r" \\")
    lines.append("    \\midrule")
    for row in table.rows:
        cells, col = [], 0
        for c in row:
            cells.append(_latex_cell(c, c.span == 1 and s_formats[col] is not None))
            col += c.span
        lines.append("    " + " & ".join(cells) + r" \\")
    lines.append("    \\bottomrule")
    lines.append("  \\end{tabular}")
    return lines


_LABEL_RE = re.compile(r"^[A-Za-z0-9:._\-/+]+$")


def render_latex(
    tables: list[Table],
    caption: str | None = None,
    label: str | None = None,
    siunitx: bool = False,
    tabular_only: bool = False,
) -> str:
    r"""A ``table`` float (booktabs) with every tabular of `tables`, notes in small print.

    Args:
        tables: The main table first; its title is the default caption.
        caption: Caption text (escaped here).
        label: ``\label`` key (letters, digits and ``:._-/+``).
        siunitx: Numeric columns as siunitx ``S`` columns, aligned on the decimal marker
            (``table-format`` sized from the column's numbers; bold best values as
            ``\bfseries`` before the number).
        tabular_only: Only the tabulars (for ``\input`` inside the document's own float):
            no ``table`` environment, caption or label; the notes as ``%`` comments.

    Raises:
        CompareError: A label with characters LaTeX would misread, or a caption or
            label with `tabular_only`.
    """
    if label is not None and not _LABEL_RE.match(label):
        raise CompareError(f"--label: {label!r} may only use letters, digits and :._-/+")
    if tabular_only and (caption is not None or label is not None):
        which = "--caption" if caption is not None else "--label"
        raise CompareError(f"{which}: a tabular-only table has none (the document's float does)")
    needs = "booktabs" + (", siunitx" if siunitx else "")
    head = [f"% torqueopt compare; needs \\usepackage{{{needs}}}"]
    if siunitx:
        head.append(
            "% bold in S columns: \\sisetup{detect-weight} (siunitx 2) or "
            "\\sisetup{text-series-to-math, propagate-math-font} (siunitx 3)"
        )
    notes: list[str] = []
    body: list[str] = []
    for i, table in enumerate(tables):
        if i:
            body += ["", r"  \par\medskip" if tabular_only else r"  \medskip"]
        body += _latex_tabular(table, siunitx)
        notes += table.notes
    if tabular_only:
        lines = head + [line[2:] for line in body]  # no float: no indent
        lines += [f"% {one_line(n)}" for n in notes]  # a comment: one line, no escapes
        return "\n".join(lines) + "\n"
    lines = head + [
        r"\begin{table}[htbp]",
        r"  \centering",
        f"  \\caption{{{latex_escape(caption or tables[0].title)}}}",
    ]
    if label:
        lines.append(f"  \\label{{{label}}}")
    lines += body
    if notes:
        lines += ["", r"  \smallskip", r"  \begin{minipage}{\linewidth}\footnotesize"]
        lines += [f"  {latex_escape(n)}" for n in notes]
        lines.append(r"  \end{minipage}")
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- CSV


def tidy_frame(
    frame: pd.DataFrame,
    metrics: list[str],
    baseline: str | None = None,
    agg: Aggregates | None = None,
) -> pd.DataFrame:
    """One row per (scenario, method, metric), SI units, full precision.

    Rows carry the run's ``status`` (``ok`` or e.g. ``infeasible``); the value
    of a failed run is what was measured up to the failure, so filter on
    ``status``. With `baseline`, rows ``"<metric> / <baseline>"`` (ratio,
    unit empty) or ``"<metric> - <baseline>"`` (difference, SI unit) follow;
    with `agg`, rows of scenario `AGGREGATE_SCENARIO` and status ``aggregate``.
    """
    records = []
    runs = frame.to_dict("records")
    base = {r["scenario"]: r for r in runs if r["method"] == baseline} if baseline else {}
    for r in runs:
        for metric in metrics:
            records.append(
                (
                    r["scenario"],
                    r["method"],
                    metric,
                    float(r[metric]),
                    SUMMARY_COLUMNS[metric][0],
                    r["status"],
                )
            )
        if baseline:
            b = base.get(r["scenario"])
            for metric in metrics:
                spec = METRICS[metric]
                ok = b is not None and b["status"] == "ok" and r["status"] == "ok"
                value = (
                    _relative(float(r[metric]), float(b[metric]), spec.relative)  # type: ignore[index]
                    if ok
                    else float("nan")
                )
                if spec.relative == "ratio":
                    name, unit = f"{metric} / {baseline}", ""
                else:
                    name, unit = f"{metric} - {baseline}", SUMMARY_COLUMNS[metric][0]
                records.append((r["scenario"], r["method"], name, value, unit, r["status"]))
    if agg is not None:
        units = {
            "runs": "",
            "ok": "",
            "success_rate": "",
            "sgm_solve_time_median_us": "µs",
            "sgm_solve_time_median_us_rel": "",
            "sgm_max_position_error_m": "m",
            "sgm_max_position_error_m_rel": "",
            "inaccurate": "",
            **dict.fromkeys(RESIDUALS.values(), ""),
        }
        for r in agg.table.to_dict("records"):
            for name, unit in units.items():
                records.append(
                    (AGGREGATE_SCENARIO, r["method"], name, float(r[name]), unit, "aggregate")
                )
    return pd.DataFrame.from_records(records, columns=list(CSV_COLUMNS))


def render_csv(tidy: pd.DataFrame) -> str:
    """The tidy frame as CSV text with 17 significant digits (round-trips float64)."""
    buf = io.StringIO()
    tidy.to_csv(buf, index=False, float_format="%.17g", lineterminator="\n")
    return buf.getvalue()


# --------------------------------------------------------------------------- report


def report(
    frame: pd.DataFrame,
    fmt: Literal["markdown", "latex", "csv"] = "markdown",
    by: Literal["scenario", "method"] = "scenario",
    metrics: list[str] | None = None,
    scenarios: list[str] | None = None,
    baseline: str | None = None,
    caption: str | None = None,
    label: str | None = None,
    *,
    siunitx: bool = False,
    tabular_only: bool = False,
    tie_rtol: float = TIE_RTOL,
    labels: dict[str, str] | None = None,
    machines: list[str] | None = None,
) -> str:
    """The whole comparison as text in one format.

    Aggregates (`aggregates`) are added when the selection spans two or more
    scenarios: a second table under the main one (Markdown, LaTeX) or rows of
    scenario ``*`` (CSV).

    Args:
        frame: Combined summary frame (`combine`).
        fmt: Output format.
        by: ``scenario``: rows = scenarios, columns = methods, one metric
            (default ``max_position_error_m``); ``method``: rows = methods,
            columns = metrics, one scenario. Ignored for CSV (tidy).
        metrics: Metric columns (default per layout; CSV: every numeric column).
        scenarios: Restrict to these scenarios (``--by method`` needs exactly one
            when the results hold several).
        baseline: Method the others are compared with.
        caption: Title line (Markdown) or caption (LaTeX).
        label: LaTeX ``\\label``.
        siunitx: LaTeX: numeric columns as siunitx ``S`` columns (`render_latex`).
        tabular_only: LaTeX: only the tabulars, for ``\\input`` (`render_latex`).
        tie_rtol: Relative tolerance of ties with the best value (all bold).
        labels: Names shown for methods in Markdown and LaTeX (CSV keeps the row labels).
        machines: Where the figures were measured (`machine.report_lines`): a closing
            line in Markdown, ``%`` comment lines in LaTeX (not in the tidy CSV, whose
            every line is data).

    Raises:
        CompareError: Unknown metric, scenario or baseline, a layout that does not fit
            the selection, a text column in CSV, or a negative `tie_rtol`.
        PaletteError: Labels of methods not in the results, or one label for two methods.
    """
    if caption is not None and (found := control_character(caption)):
        raise CompareError(f"--caption: must be one line of text, without control characters "
                           f"(holds {found})")  # fmt: skip
    if not (tie_rtol >= 0 and math.isfinite(tie_rtol)):
        raise CompareError(f"--tie-rtol: must be a finite number ≥ 0, got {tie_rtol:g}")
    frame = select_scenarios(frame, scenarios)
    check_baseline(frame, baseline)
    if metrics:
        metrics = check_metrics(metrics)
    if fmt == "csv" and metrics and any(m in TEXT_METRICS for m in metrics):
        text = next(m for m in metrics if m in TEXT_METRICS)
        raise CompareError(
            f"--metrics: '{text}' is a text column; the tidy CSV holds numbers "
            "(it is in summary.csv, and in the Markdown and LaTeX tables)"
        )
    if labels and fmt != "csv":
        from torqueopt_cli.figures.palette import palette

        palette(frame["method"], labels=labels)  # checks: known methods, distinct labels
        frame = frame.assign(method=frame["method"].map(lambda m: labels.get(m, m)))
        baseline = labels.get(baseline, baseline) if baseline else baseline
    selected = list(dict.fromkeys(frame["scenario"]))
    agg = aggregates(frame) if len(selected) >= 2 else None
    if agg is not None and not agg.scenarios:
        agg = None  # no scenario was run by every method: nothing comparable to aggregate
    if fmt == "csv":
        every = [c for c in SUMMARY_COLUMNS if c in METRICS]
        return render_csv(tidy_frame(frame, metrics or every, baseline, agg))
    if by == "scenario":
        if metrics and len(metrics) > 1:
            raise CompareError(
                f"--by scenario shows one metric, got {len(metrics)} "
                "(give one --metrics, or use --by method for several)"
            )
        main = scenario_table(frame, (metrics or [DEFAULT_SCENARIO_METRIC])[0], baseline, tie_rtol)
    else:
        if len(selected) != 1:
            raise CompareError(
                f"--by method shows one scenario; the selection has {len(selected)} "
                f"({', '.join(selected)}): choose one with --scenario"
            )
        main = method_table(
            frame, selected[0], metrics or list(DEFAULT_METHOD_METRICS), baseline, tie_rtol
        )
    tables = [main] if agg is None else [main, aggregate_table(agg, tie_rtol)]
    if fmt == "latex":
        text = render_latex(tables, caption, label, siunitx, tabular_only)
        return text + "".join(f"% measured on {latex_escape(m)}\n" for m in machines or [])
    parts = [render_markdown(main, caption)]
    parts += [render_markdown(t) for t in tables[1:]]
    parts += [f"Measured on {markdown_escape(m)}.\n" for m in machines or []]
    return "\n".join(parts)


# --------------------------------------------------------------------------- plot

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
    in `plot`), shape per scenario. Failed runs and non-positive values (not drawable
    on log axes) are left out and listed in a note wrapped to the figure's width, so
    that it stays inside the figure.

    Args:
        frame: Combined summary frame.
        look: A `figstyle.Look` (default: the screen style, the methods' own colours).
            The print style draws it one column wide (3.5 in), legends above and below.

    Returns:
        A `matplotlib.figure.Figure` (Agg canvas; no pyplot state involved).
    """
    import textwrap

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from torqueopt_cli.figures.style import look as make_look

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
    drawn = 0
    for r in frame.to_dict("records"):
        x = float(r["solve_time_median_us"])
        y = float(r["max_position_error_m"]) * 1e3
        if r["status"] != "ok" or not (x > 0 and y > 0 and math.isfinite(x) and math.isfinite(y)):
            name = look.palette.label(r["method"])
            left_out.append(f"{r['scenario']} / {name} ({status_text(r)})")
            continue
        ax.scatter(
            x,
            y,
            color=colors[r["method"]],
            marker=markers[r["scenario"]],
            s=48 if style.narrow_in is None else 22,
            edgecolors="black",
            linewidths=0.5,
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
    if left_out:
        shown = "; ".join(left_out[:4]) + (
            f"; … ({len(left_out)} in all)" if len(left_out) > 4 else ""
        )
        note_pt = 7 if style.narrow_in is None else style.note_pt
        # Wrapped to the axes' width (≈ 0.5 em per character), never running off the figure.
        chars = max(20, int(0.8 * width * 72 / (0.5 * note_pt)))
        text = textwrap.fill(f"not shown: {shown}", chars)
        ax.set_title(plain_text(text), fontsize=note_pt, loc="left")
    return fig


def figure_bytes(fig, fmt: str, dpi: int = 150) -> bytes:
    """The figure encoded as `fmt` (``png``, ``pdf``, ``svg``…), `dpi` for rasters."""
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi)
    return buf.getvalue()
