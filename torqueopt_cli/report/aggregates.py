"""Aggregates per method across scenarios, as qpbenchmark computes them: success rate and
shifted geometric means normalised to the best method, and the note that says how.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from torqueopt_cli.report.numbers import format_number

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
    * ``violated``: its runs that ran through but broke a limit their scenario enables
      (status ``violated``: not successes, not failures); ``worst_limit_ratio``: the
      largest |value|/limit over those runs' broken velocity, acceleration and torque
      limits (NaN: none); ``worst_position_violation_rad``: the largest excursion beyond
      θ± of those that broke the position limits; ``longest_violation_s``: the longest
      time one of its runs spent beyond an enabled limit;
    * ``sgm_max_primal_residual``, ``sgm_max_dual_residual``, ``sgm_max_duality_gap``:
      shifted geometric means (shift `RESIDUAL_SHIFT`) of the runs' max residuals
      (`optimality`), over the runs that measured them and that solve the step QP (NaN:
      none did; a method that honours no constraint, a closed form, solves no step QP:
      its conditions are in the summary, measured, but averaging them would compare it
      on a problem it does not solve).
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
        solves = solves_step_qp(m)
        for column, name in RESIDUALS.items():
            v = m[column].to_numpy(dtype=float)[solves] if column in m else np.zeros(0)
            v = v[np.isfinite(v)]  # measured runs only (failed runs are counted apart)
            residuals[name] = shifted_geometric_mean(v, RESIDUAL_SHIFT) if v.size else np.nan
        rows.append(
            {
                "method": method,
                "solves_qp": bool(solves.any()) if len(m) else True,
                "loop": ", ".join(sorted({str(v) for v in loops if str(v) not in ("", "nan")})),
                "accuracy": ", ".join(
                    sorted({str(v) for v in profiles if str(v) not in ("", "nan")})
                ),
                "runs": len(m),
                "ok": ok,
                "inaccurate": int((m["status"] == "inaccurate").sum()),
                **violation_aggregates(m),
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


#: The ratio column of each limit family a run can break (`violated_limits`).
RATIO_COLUMNS = {
    "velocity": "velocity_ratio",
    "acceleration": "acceleration_ratio",
    "torque": "torque_ratio",
}


def solves_step_qp(frame: pd.DataFrame) -> np.ndarray:
    """Per row, whether its method solves the step QP: it honours some constraint kind
    (the summary's ``honours``; results written before that column: every row)."""
    if "honours" not in frame:
        return np.ones(len(frame), dtype=bool)
    return np.array([isinstance(v, str) and bool(v.strip()) for v in frame["honours"]], dtype=bool)


def violation_aggregates(frame: pd.DataFrame) -> dict[str, float | int]:
    """One method's ``violated`` count, worst limit ratio, worst position excursion and
    longest time in violation over its rows (see `aggregates`)."""
    bad = frame[frame["status"] == "violated"]
    ratio, position, longest = float("nan"), float("nan"), float("nan")
    for r in bad.to_dict("records"):
        families = str(r.get("violated_limits") or "").split(", ")
        for family, column in RATIO_COLUMNS.items():
            if family in families and column in r:
                ratio = float(np.fmax(ratio, float(r[column])))
        if "position" in families:
            position = float(np.fmax(position, float(r["limit_violation_rad"])))
        longest = float(np.fmax(longest, float(r.get("violation_duration_s", float("nan")))))
    return {
        "violated": len(bad),
        "worst_limit_ratio": ratio,
        "worst_position_violation_rad": position,
        "longest_violation_s": longest,
    }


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
        f"A run that is not a success (failed, violated or inaccurate) counts as its control "
        f"period dt for solve time and as "
        f"{FAILED_POSITION_ERROR_M:g} m for position error (or its measured value if larger). "
        f"A success is a run that completed within every limit its scenario enables and "
        f"within its accuracy profile's tolerances: runs 'violated' (an enabled limit broken) "
        f"and 'inaccurate' (past their profile's tolerances) are neither successes nor "
        f"failures; the residuals' means (s = {RESIDUAL_SHIFT:g}, not normalised) are over the "
        f"runs that measured them."
    )
    closed = [str(r["method"]) for r in t.to_dict("records")
              if r.get("solves_qp") is False]  # fmt: skip
    if closed:
        text += (
            f" Residuals n/a: {', '.join(closed)} honour no constraint and solve no step QP "
            "(the closed forms); their measured optimality conditions are in the summary."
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
