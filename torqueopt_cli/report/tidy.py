"""A comparison as tidy CSV: one row per (scenario, method, metric), SI units, full
precision (17 significant digits), with the aggregates as rows of scenario ``*``.
"""

from __future__ import annotations

import io

import pandas as pd

from torqueopt_cli.exceptions import COMPLETED
from torqueopt_cli.report.aggregates import RESIDUALS, Aggregates
from torqueopt_cli.report.metrics import METRICS
from torqueopt_cli.report.ranking import _relative
from torqueopt_cli.store.schema import SUMMARY_COLUMNS

#: Scenario name of the aggregate rows in the tidy CSV (cannot be a scenario name).
AGGREGATE_SCENARIO = "*"

CSV_COLUMNS = ("scenario", "method", "metric", "value", "unit", "status")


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
                # Completed runs (ok, violated, inaccurate) have figures to compare.
                ok = b is not None and b["status"] in COMPLETED and r["status"] in COMPLETED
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
            "violated": "",
            "worst_limit_ratio": "",
            "worst_position_violation_rad": "rad",
            "longest_violation_s": "s",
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
