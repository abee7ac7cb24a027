"""The tables of a comparison, independent of the format they are rendered in.

`Cell` and `Table` are what every format shares (`markdown`, `latex`); `scenario_table`
(rows = scenarios, one metric), `method_table` (rows = methods, one scenario) and
`aggregate_table` build them from a combined summary frame. The best value is set in
bold, ties included; a run whose status is not ``ok`` is shown as its status and
failure time, never as numbers, and never competes for best.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from torqueopt_cli.exceptions import COMPLETED
from torqueopt_cli.report.aggregates import RESIDUALS, Aggregates, aggregate_note
from torqueopt_cli.report.metrics import METRICS, TEXT_METRICS, TIE_RTOL, display_unit
from torqueopt_cli.report.numbers import format_number
from torqueopt_cli.report.ranking import _best_flags, _relative
from torqueopt_cli.report.status import failure_note, status_text
from torqueopt_cli.store.columns import SUMMARY


@dataclass
class Cell:
    """One table cell: text, or a display-scaled number rendered per format.

    Attributes:
        text: Literal text (labels, statuses); used when `value` is None.
        value: Number already scaled to the displayed unit.
        bold: Best in its column or row.
        span: Columns covered (a failed run's status across its metric columns).
        note: Said after the number: the status of a run that completed but is not a
            success (``violated``, ``inaccurate``), whose figures are measured but never
            the best.
    """

    text: str | None = None
    value: float | None = None
    bold: bool = False
    span: int = 1
    note: str = ""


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
    return text + (
        "; failed runs show their status and the simulated time of the failure; violated and "
        "inaccurate runs (ran through, not successes) show their figure with their status, "
        "never bold."
    )


def _floor_text(metric: str) -> str:
    unit, scale = display_unit(metric)
    return f"{format_number(METRICS[metric].floor * scale, 'markdown', sig=1)} {unit}".strip()


def _text_value(row: dict[str, Any], metric: str) -> str:
    """A text column's cell (e.g. ``loop``): its value, — when absent (older results)."""
    value = row.get(metric)
    return "—" if value is None or str(value) in ("", "nan") else str(value)


def _number_cell(metric: str, value: float, bold: bool) -> Cell:
    """A run's figure: a count (an ``int`` column: steps, deadline misses) as a whole number,
    any other value to the tables' significant figures."""
    if SUMMARY[metric].kind == "int" and math.isfinite(value) and float(value).is_integer():
        return Cell(text=str(int(value)), bold=bold)
    return Cell(value=value, bold=bold)


def _completed(r: dict) -> bool:
    """Whether the run ran the whole task (ok, violated, inaccurate): its figures are measured."""
    return str(r["status"]) in COMPLETED


def _unsuccessful_cell(r: dict, metric: str, scale: float, span: int = 1) -> Cell:
    """The cell of a run that is not a success: its figure and status when it completed
    (violated, inaccurate: measured, never the best), else its status and failure time."""
    if str(r["status"]) in COMPLETED:
        value = float(r[metric]) * scale if str(r.get(metric, "")) not in ("", "nan") else None
        if value is not None and math.isfinite(value):
            return Cell(value=value, note=str(r["status"]))
        return Cell(text=f"— ({r['status']})")
    return Cell(text=status_text(r), span=span)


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
                cells.append(_unsuccessful_cell(r, metric, scale))
            else:
                cells.append(_number_cell(metric, v, bold))
        base = runs.get((sc, baseline)) if baseline else None
        for m in others:
            r = runs.get((sc, m))
            # Completed runs (ok, violated, inaccurate) have measured figures to compare.
            if r is None or base is None or not _completed(r) or not _completed(base):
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
        if str(r["status"]) not in COMPLETED:
            cells.append(Cell(text=status_text(r), span=len(header) - 1))
            rows.append(cells)
            continue
        for metric in metrics:
            if metric in TEXT_METRICS:
                cells.append(Cell(text=_text_value(r, metric)))
                continue
            scale = display_unit(metric)[1]
            if r["status"] != "ok":  # completed, not a success: measured, never the best
                cells.append(_unsuccessful_cell(r, metric, scale))
                continue
            cells.append(_number_cell(metric, float(r[metric]) * scale, flags[metric][i]))
        if baseline:
            for metric in ranked:
                spec = METRICS[metric]
                if base is None or not _completed(base):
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
                Cell(text=str(r.get("violated", 0))),
                *(
                    Cell(value=float(r[k]))
                    if math.isfinite(float(r.get(k, math.nan)))
                    else Cell(text="—")
                    for k in (
                        "worst_limit_ratio",
                        "worst_position_violation_rad",
                        "longest_violation_s",
                    )
                ),  # fmt: skip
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
            "violated",
            "worst\nlimit ratio",
            "worst pos.\nviolation\n[rad]",
            "longest\nviolation\n[s]",
            "accuracy",
            "inaccurate",
            "max primal res.\n(shifted geom.\nmean)",
            "max dual res.\n(shifted geom.\nmean)",
            "max duality gap\n(shifted geom.\nmean)",
        ],
        rows=rows,
        align="llrrrrrrrrlrrrr",
        notes=[aggregate_note(agg)],
    )
