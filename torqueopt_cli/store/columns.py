"""Every column of torqueopt's tables, declared once.

A `Column` holds what is known of it — unit, meaning, short label, the unit and
scale it is shown in, which way is better, how `--baseline` compares it, its
kind, whether it may be negative or absent — and everything else derives from
these declarations: the CSV schemas and their checks on reading (`schema`, `readers`), the
docs/results.md's columns table (`columns_markdown`), the run summary (`cli`), `compare`'s
tables (`report`) and the sweep report (`cli.sweep`, `sweep.store`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from torqueopt_cli.exceptions import Status

Better = Literal["lower", "higher"] | None
Relative = Literal["ratio", "difference"]

#: SI unit → (unit shown in tables, factor applied to the value).
DISPLAY_UNITS: dict[str, tuple[str, float]] = {"m": ("mm", 1e3), "m/s²": ("mm/s²", 1e3)}


@dataclass(frozen=True)
class Column:
    """One column.

    Attributes:
        unit: SI unit of the values as written ("" for none).
        meaning: What it holds (one line; docs/results.md's table).
        label: Short header in tables (None: not a metric a table reports).
        better: ``"lower"`` or ``"higher"`` is better, or None (not ranked).
        relative: How `--baseline` compares a value with the baseline's: ``"ratio"``
            (value / baseline) or ``"difference"`` (value − baseline).
        kind: ``"text"``, ``"float"`` or ``"int"``.
        signed: Values may be negative (else a negative value is a malformed file).
        optional: Results written by earlier versions may lack it.
        floor: Absolute value in `unit` below which values are rounding or solver-tolerance
            noise: `compare` counts two values below it as equal (ties in bold, ratio 1).
    """

    unit: str
    meaning: str
    label: str | None = None
    better: Better = None
    relative: Relative = "ratio"
    kind: Literal["text", "float", "int"] = "float"
    signed: bool = False
    optional: bool = False
    floor: float = 0.0

    @property
    def display(self) -> tuple[str, float]:
        """(unit shown in tables, factor from the SI value)."""
        return DISPLAY_UNITS.get(self.unit, (self.unit, 1.0))

    def header(self, name: str = "") -> str:
        """`label [display unit]` (the label defaults to the column name)."""
        unit = self.display[0]
        label = self.label or name
        return f"{label} [{unit}]" if unit else label


def _text(meaning: str, optional: bool = False) -> Column:
    return Column("", meaning, kind="text", optional=optional)


_COMPLETED_NOT_OK = (Status.INACCURATE, Status.VIOLATED)
_FAILURES = ", ".join(s for s in Status if s is not Status.OK and s not in _COMPLETED_NOT_OK)

#: The summary: one row per scenario × method.
SUMMARY: dict[str, Column] = {
    "scenario": _text("scenario name"),
    "method": _text("method row label"),
    "status": _text(
        "ok (the whole task ran, within every limit its scenario enables, accurate under its "
        "profile); violated (ran through, but broke an enabled limit: the message says "
        "which, by how much, from when); inaccurate (ran through, past its profile's "
        f"tolerances); or why the run stopped: {_FAILURES}"
    ),
    "failure_time_s": Column(
        "s",
        "simulated time of the failing step (empty when ok)",
        "failure time",
        relative="difference",
    ),  # fmt: skip
    "message": _text("detail of the failure"),
    "steps": Column("", "control steps completed", "steps", relative="difference", kind="int"),
    "dt_s": Column("s", "control period", "control period"),
    # Floors: 1 pm is far below what a simulated tool tip resolves; 1e-9 m/s² is below the
    # QP backends' solver tolerances, where their differences are noise (paper: ~1e-11).
    "max_position_error_m": Column(
        "m", "max over time of ‖r_desired − r‖", "max pos. err.", "lower", floor=1e-12
    ),  # fmt: skip
    "rms_position_error_m": Column(
        "m", "root mean square of ‖r_desired − r‖", "RMS pos. err.", "lower", floor=1e-12
    ),  # fmt: skip
    "final_position_error_m": Column(
        "m", "‖r_desired − r‖ at the last step", "final pos. err.", "lower", floor=1e-12
    ),  # fmt: skip
    "max_acceleration_error_m_s2": Column(
        "m/s²", "max of ‖r̈_desired − (Jθ̈ + J̇θ̇)‖", "max acc. err.", "lower", floor=1e-9
    ),  # fmt: skip
    "peak_torque_Nm": Column("N·m", "max |τᵢ| over joints and time", "peak torque", "lower"),
    "rms_torque_Nm": Column(
        "N·m", "root mean square of τ over joints and time", "RMS torque", "lower"
    ),  # fmt: skip
    "torque_cost": Column("J·s", "∫ ½ τᵀH⁻¹τ dt", "torque cost", "lower", "difference"),
    "kinetic_energy_integral": Column(
        "J·s", "∫ ½ θ̇ᵀHθ̇ dt", "kinetic energy integral", "lower", "difference"
    ),  # fmt: skip
    "max_joint_speed_rad_s": Column("rad/s", "max |θ̇ᵢ|", "max joint speed", "lower"),
    "limit_violation_rad": Column(
        "rad",
        "largest excursion beyond [θ⁻, θ⁺] (0 if none)",
        "limit violation",
        "lower",
        "difference",
        floor=1e-12,
    ),  # fmt: skip
    "limit_violation_time_s": Column(
        "s",
        "first instant beyond [θ⁻, θ⁺] by more than 1e-6 rad (empty if none)",
        "first limit violation",
        relative="difference",
        optional=True,
    ),
    "min_limit_margin_rad": Column(
        "rad",
        "smallest distance to a joint limit (negative: violated)",
        "min limit margin",
        "higher",
        "difference",
        signed=True,
    ),  # fmt: skip
    "velocity_ratio": Column(
        "",
        "max over joints and time of |θ̇ᵢ|/θ̇ᵢmax (empty: no velocity limits known)",
        "max θ̇/θ̇max",
        "lower",
        optional=True,
    ),
    "velocity_violation_rad_s": Column(
        "rad/s",
        "largest |θ̇ᵢ| − θ̇ᵢmax beyond 1e-6·θ̇ᵢmax (0 if none)",
        "velocity violation",
        "lower",
        "difference",
        optional=True,
    ),
    "velocity_violation_time_s": Column(
        "s",
        "first instant of a velocity violation (empty if none)",
        "first velocity violation",
        relative="difference",
        optional=True,
    ),
    "torque_ratio": Column(
        "",
        "max over joints and time of |τᵢ|/τᵢmax (empty: no torque limits known)",
        "max τ/τmax",
        "lower",
        optional=True,
    ),
    "torque_violation_Nm": Column(
        "N·m",
        "largest |τᵢ| − τᵢmax beyond 1e-6·τᵢmax (0 if none)",
        "torque violation",
        "lower",
        "difference",
        optional=True,
    ),
    "torque_violation_time_s": Column(
        "s",
        "first instant of a torque violation (empty if none)",
        "first torque violation",
        relative="difference",
        optional=True,
    ),
    "acceleration_ratio": Column(
        "",
        "max over joints and time of |θ̈ᵢ|/θ̈ᵢmax (empty: no acceleration limits given)",
        "max θ̈/θ̈max",
        "lower",
        optional=True,
    ),
    "acceleration_violation_rad_s2": Column(
        "rad/s²",
        "largest |θ̈ᵢ| − θ̈ᵢmax beyond 1e-6·θ̈ᵢmax (0 if none)",
        "acceleration violation",
        "lower",
        "difference",
        optional=True,
    ),
    "acceleration_violation_time_s": Column(
        "s",
        "first instant of an acceleration violation (empty if none)",
        "first acceleration violation",
        relative="difference",
        optional=True,
    ),
    "violated_limits": _text(
        "the enabled limit families the run broke: position (beyond θ± by more than "
        "1e-6 rad), velocity, acceleration, torque (beyond 1e-6 of the limit), comma-separated "
        "(empty: none)",
        optional=True,
    ),
    "violation_duration_s": Column(
        "s",
        "time some enabled limit was broken: dt × the applied control steps whose instant is "
        "beyond it (empty: the scenario enables no limit)",
        "time in violation",
        "lower",
        "difference",
        optional=True,
    ),
    "honours": _text(
        "the constraint kinds the method honours: bounds (ξ⁻ ≤ θ̈ ≤ ξ⁺), rows (the torque "
        "rows); empty: it ignores limits by design (the closed forms), and solves no step QP",
        optional=True,
    ),
    "self_motion_speed_rad_s": Column(
        "rad/s",
        "max ‖(I − J⁺J)θ̇‖: the joint motion the task does not see",
        "self-motion speed",
        "lower",
        optional=True,
    ),
    "joint_drift_rad": Column(
        "rad",
        "‖θ(T) − θ(0)‖ on a closed path (empty: the path is not closed or the run failed)",
        "joint drift",
        "lower",
        "difference",
        optional=True,
    ),
    "saturation_time_s": Column(
        "s",
        "time the plant's applied torque was clipped at ±τmax at some joint (empty: no [plant])",
        "saturation time",
        "lower",
        "difference",
        optional=True,
    ),
    "loop": _text(
        "the simulation loop: 'compiled' (the method's kernel inside one fused step kernel), "
        "'hybrid' (compiled assembly and update around the method's Python solve; also a "
        "method with a kernel under another criterion than the paper's) or 'python' "
        "(a run with a [plant] but no kernel, a pose task, rk4 without a kernel)",
        optional=True,
    ),
    "accuracy": _text(
        "the accuracy profile the method ran with (default, low_accuracy, mid_accuracy, "
        "high_accuracy; empty: a method without one, a closed form)",
        optional=True,
    ),
    **{
        f"{stat}_{name}": Column(
            "",
            f"{word} over the steps of the {meaning}, measured by torqueopt from the step "
            "QP and θ̈ (docs/accuracy.md)",
            f"{stat} {label}",
            "lower",
            optional=True,
        )
        for name, label, meaning in (
            (
                "primal_residual",
                "primal res.",
                "primal residual max(‖Jθ̈ − r̈_d‖∞, bound and row violations) "
                "(each row's units: m/s², rad/s², N·m)",
            ),
            (
                "dual_residual",
                "dual res.",
                "dual residual ‖Wθ̈ + c + Jᵀy + Gᵀz‖∞ with the best multipliers for θ̈ "
                "(the cost gradient's units: N·m for the paper's criterion)",
            ),
            (
                "duality_gap",
                "duality gap",
                "duality gap |θ̈ᵀWθ̈ + cᵀθ̈ + r̈_dᵀy + hᵀz| (the cost's units)",
            ),
            (
                "cost_error",
                "cost error",
                "cost error |f(θ̈) − f(θ̈*)| against a high-accuracy reference θ̈* "
                "on every step (the closed form where it meets the constraints, else a QP)",
            ),
        )
        for stat, word in (("max", "max"), ("median", "median"))
    },
    "solve_time_median_us": Column(
        "µs",
        "median per-step solve time, measured by the loop over the same span for every "
        "method: from the robot terms to θ̈ (rank check, assembly, solve), after warm-up",
        "solve time (median)",
        "lower",
    ),  # fmt: skip
    "solve_time_p99_us": Column(
        "µs", "99th percentile of the per-step solve time", "solve time (p99)", "lower"
    ),  # fmt: skip
    "solve_time_p999_us": Column(
        "µs",
        "99.9th percentile of the per-step solve time (a 1 kHz controller's worst step "
        "in a second)",
        "solve time (p99.9)",
        "lower",
        optional=True,
    ),
    "solve_time_max_us": Column(
        "µs",
        "largest per-step solve time after warm-up",
        "solve time (max)",
        "lower",
        optional=True,
    ),
    "deadline_s": Column(
        "s",
        "the per-step deadline deadline_misses counts against (simulation.deadline, "
        "default the control period dt)",
        "deadline",
        relative="difference",
        optional=True,
    ),
    "deadline_misses": Column(
        "",
        "steps after warm-up whose solve time exceeds deadline_s",
        "deadline misses",
        "lower",
        "difference",
        kind="int",
        optional=True,
    ),
    "wall_time_s": Column("s", "wall-clock time of the whole run", "wall time", "lower"),
}

#: The critical-area episodes: one row per (scenario, method, joint, side) episode.
EVENTS: dict[str, Column] = {
    "scenario": _text("scenario name"),
    "method": _text("method row label"),
    "joint": Column("", "joint number, 1-based", kind="int"),
    "side": _text("lower or upper critical area"),
    "enter_s": Column("s", "instant θᵢ enters [θᵢ⁻, ηθᵢ⁻] or [ηθᵢ⁺, θᵢ⁺]"),
    "reverse_s": Column("s", "first sign change of θ̇ᵢ inside the area (empty if none)"),
    "leave_s": Column("s", "instant θᵢ leaves the area (empty if it never does)"),
    "deepest_rad": Column("rad", "extreme θᵢ reached inside the area", signed=True),
    "margin_rad": Column(
        "rad", "distance from the deepest point to the physical limit", signed=True
    ),  # fmt: skip
}

#: A run's time series (``timeseries/<scenario>__<method>.parquet`` or ``.csv``), one row per
#: step from t = 0: the columns by pattern, ``<i>`` a joint (1 … n), ``<a>`` a task axis
#: (x, y, z; with a pose task also rx, ry, rz, whose values are in rad). Every column a run
#: writes matches one pattern (tests/store/test_store.py checks them against
#: `timeseries.timeseries_frame`); the optional ones only some runs have.
TIMESERIES: dict[str, Column] = {
    "t_s": Column("s", "simulated time of the step"),
    "q<i>_rad": Column("rad", "joint angle θᵢ", signed=True),
    "qd<i>_rad_s": Column("rad/s", "joint velocity θ̇ᵢ", signed=True),
    "qdd<i>_rad_s2": Column("rad/s²", "joint acceleration θ̈ᵢ the method chose", signed=True),
    "tau<i>_Nm": Column("N·m", "joint torque τᵢ = Hθ̈ + b (with a plant: the command)", signed=True),
    "tau_applied<i>_Nm": Column(
        "N·m", "torque the plant applied (only with a [plant])", signed=True, optional=True
    ),
    "r_desired_<a>_m": Column("m", "desired tool-tip position r_desired", signed=True),
    "e_<a>_m": Column("m", "position error r_desired − r", signed=True),
    "edd_<a>_m_s2": Column(
        "m/s²", "acceleration error r̈_desired − (Jθ̈ + J̇θ̇)", signed=True
    ),  # fmt: skip
    "xi_lower<i>_rad_s2": Column(
        "rad/s²", "lower bound ξ⁻ᵢ of θ̈ᵢ (only with finite bounds)", signed=True, optional=True
    ),  # fmt: skip
    "xi_upper<i>_rad_s2": Column(
        "rad/s²", "upper bound ξ⁺ᵢ of θ̈ᵢ (only with finite bounds)", signed=True, optional=True
    ),  # fmt: skip
    "solve_time_ns": Column("ns", "the step's solve time (as solve_time_median_us)", kind="int"),
    "iterations": Column("", "the method's iterations in the step (0: direct)", kind="int"),
    "residual": Column("", "the method's own residual of the step (NaN: none)"),
    "<state>": Column(
        "",
        "the method's state, one column per name its state_names gives (u1, u2, … "
        "otherwise; the dual network's dual variables)",
        signed=True,
        optional=True,
    ),
}

#: The name patterns of `TIMESERIES` as regular expressions.
TIMESERIES_PATTERNS: dict[str, re.Pattern] = {
    name: re.compile(
        "^"
        + re.escape(name).replace("<i>", r"[1-9][0-9]*").replace("<a>", "(x|y|z|rx|ry|rz)")
        + "$"
    )
    for name in TIMESERIES
    if name != "<state>"
}


def timeseries_column(name: str) -> str:
    """The `TIMESERIES` pattern of a time-series column (``"<state>"`` for any other name)."""
    return next((k for k, rx in TIMESERIES_PATTERNS.items() if rx.match(name)), "<state>")


#: A sweep's per-method report (`sweep.store.report_frame`).
REPORT: dict[str, Column] = {
    "runs": Column("", "cases", "runs", kind="int"),
    "ok": Column("", "cases with status ok", "ok", kind="int"),
    "success_rate": Column("", "ok / runs", "success", "higher"),
    "violated": Column(
        "",
        "cases that ran through beyond an enabled limit (not successes)",
        "violated",
        kind="int",
    ),
    "inaccurate": Column(
        "",
        "cases that ran through past their accuracy profile (not successes)",
        "inaccurate",
        kind="int",
    ),
    "worst_limit_ratio": Column(
        "",
        "largest |value|/limit of the violated cases' broken velocity, acceleration and "
        "torque limits",
        "worst limit ratio",
        "lower",
    ),
    "longest_violation_s": Column(
        "s", "longest time one case spent beyond an enabled limit", "longest violation", "lower"
    ),
    "max_position_error_median_m": Column(
        "m", "median over ok cases of max_position_error_m", "max pos err median", "lower"
    ),  # fmt: skip
    "max_position_error_worst_m": Column(
        "m", "largest max_position_error_m over ok cases", "max pos err worst", "lower"
    ),  # fmt: skip
    "solve_time_median_us": Column(
        "µs", "median over ok cases of solve_time_median_us", "solve med: median", "lower"
    ),  # fmt: skip
    "solve_time_p90_us": Column(
        "µs", "90th percentile over ok cases of solve_time_median_us", "solve med: p90", "lower"
    ),  # fmt: skip
    "failures": _text("count of each failure status (the runs that stopped)"),
}

#: The columns of `torqueopt run`'s end-of-run table, after scenario, method and status.
RUN_TABLE = (
    "max_position_error_m", "max_acceleration_error_m_s2", "peak_torque_Nm", "torque_cost",
    "limit_violation_rad", "min_limit_margin_rad", "solve_time_median_us",
)  # fmt: skip


def units(columns: dict[str, Column]) -> dict[str, tuple[str, str]]:
    """name → (unit, meaning), the plain schema of a table."""
    return {name: (c.unit, c.meaning) for name, c in columns.items()}


def of_kind(columns: dict[str, Column], kind: str) -> tuple[str, ...]:
    """Names of the columns of one kind ("text", "float", "int")."""
    return tuple(name for name, c in columns.items() if c.kind == kind)


def columns_markdown(columns: dict[str, Column] | None = None) -> str:
    """docs/results.md's table of the summary columns (or of `columns`)."""
    rows = ["| column | unit | meaning |", "| --- | --- | --- |"]
    for name, c in (SUMMARY if columns is None else columns).items():
        shown = re.sub(r"'([^'\s]+)'", r"`\1`", c.meaning)  # 'compiled' → `compiled`
        shown = shown.replace("|", "\\|")  # |x| inside a cell would end it
        rows.append(f"| `{name}` | {c.unit} | {shown} |")
    return "\n".join(rows) + "\n"
