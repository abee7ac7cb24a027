"""The whole comparison as text in one format (`report`): the request checked, the tables
built and rendered as Markdown, LaTeX or tidy CSV. What ``torqueopt compare`` prints.
"""

from __future__ import annotations

import math
from typing import Literal

import pandas as pd

from torqueopt_cli.core.oneline import control_character
from torqueopt_cli.exceptions import CompareError
from torqueopt_cli.report.aggregates import aggregates
from torqueopt_cli.report.latex import latex_escape, render_latex
from torqueopt_cli.report.markdown import markdown_escape, render_markdown
from torqueopt_cli.report.method_looks import check_looks
from torqueopt_cli.report.metrics import (
    DEFAULT_METHOD_METRICS,
    DEFAULT_SCENARIO_METRIC,
    METRICS,
    TEXT_METRICS,
    TIE_RTOL,
)
from torqueopt_cli.report.selection import check_baseline, check_metrics, select_scenarios
from torqueopt_cli.report.tables import aggregate_table, method_table, scenario_table
from torqueopt_cli.report.tidy import render_csv, tidy_frame
from torqueopt_cli.store.schema import SUMMARY_COLUMNS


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
        machines: Where the figures were measured (`store.provenance.report_lines`): a closing
            line in Markdown, ``%`` comment lines in LaTeX (not in the tidy CSV, whose
            every line is data).

    Raises:
        CompareError: Unknown metric, scenario or baseline, a layout that does not fit
            the selection, a text column in CSV, or a negative `tie_rtol`.
        PaletteError: Labels of methods not in the results, or one label for two methods.
    """
    if caption is not None and (found := control_character(caption)):
        raise CompareError("--caption", "must be one line of text, without control characters "
                           f"(holds {found})")  # fmt: skip
    if not (tie_rtol >= 0 and math.isfinite(tie_rtol)):
        raise CompareError("--tie-rtol", f"must be a finite number ≥ 0, got {tie_rtol:g}")
    frame = select_scenarios(frame, scenarios)
    check_baseline(frame, baseline)
    if metrics:
        metrics = check_metrics(metrics)
    if fmt == "csv" and metrics and any(m in TEXT_METRICS for m in metrics):
        text = next(m for m in metrics if m in TEXT_METRICS)
        raise CompareError(
            "--metrics",
            f"'{text}' is a text column; the tidy CSV holds numbers "
            "(it is in summary.csv, and in the Markdown and LaTeX tables)",
        )
    if labels and fmt != "csv":
        check_looks(frame["method"], labels=labels)  # checks: known methods, distinct labels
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
                "",
                f"--by scenario shows one metric, got {len(metrics)} "
                "(give one --metrics, or use --by method for several)",
            )
        main = scenario_table(frame, (metrics or [DEFAULT_SCENARIO_METRIC])[0], baseline, tie_rtol)
    else:
        if len(selected) != 1:
            raise CompareError(
                "",
                f"--by method shows one scenario; the selection has {len(selected)} "
                f"({', '.join(selected)}): choose one with --scenario",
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
