"""The tables of ``torqueopt compare``: `compare` for the Python API, `compare_files` for
the command (its results folders, its output file and scatter, its option names)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Literal

from torqueopt_cli.api import args
from torqueopt_cli.api.held import ResultsData
from torqueopt_cli.api.inputs import check_outputs, gather, mixed_warnings, warn_mixed
from torqueopt_cli.exceptions import CompareError
from torqueopt_cli.figures.scatter import figure_bytes, scatter_figure
from torqueopt_cli.figures.style import look as make_look
from torqueopt_cli.report.compare import report
from torqueopt_cli.report.method_looks import with_defaults
from torqueopt_cli.report.selection import select_scenarios
from torqueopt_cli.store.atomic import atomic_write_bytes, atomic_write_text
from torqueopt_cli.store.folder import expand_results
from torqueopt_cli.store.provenance import report_lines


def compare(
    *results: ResultsData | str | Path,
    fmt: Literal["markdown", "latex", "csv"] = "markdown",
    by: Literal["scenario", "method"] = "scenario",
    metrics: list[str] | None = None,
    scenarios: list[str] | None = None,
    baseline: str | None = None,
    caption: str | None = None,
    label: str | None = None,
    labels: dict[str, str] | None = None,
    siunitx: bool = False,
    tabular_only: bool = False,
    tie_rtol: float = 0.01,
) -> str:
    """The tables of ``torqueopt compare`` from results objects and/or results folders.

    Args:
        *results: `Results` (in memory or loaded), or results folders (a folder of
            results folders, such as ``results/paper``, stands for each of them).
        fmt: ``markdown``, ``latex`` (booktabs) or ``csv`` (tidy, full precision).
        by: ``scenario`` (rows = scenarios, one metric) or ``method`` (rows = methods,
            columns = metrics, one scenario).
        metrics: Summary columns to show (default as ``--metrics``, docs/compare.md).
        scenarios: Only these scenarios (``--scenario``).
        baseline: Add columns relative to this method (``--baseline``).
        caption: LaTeX caption or Markdown title line.
        label: LaTeX ``\\label`` key.
        labels: Text shown for some methods (``--method-label``), over the configs'
            ``display_label``.
        siunitx: LaTeX: decimal-aligned siunitx ``S`` columns (``--siunitx``).
        tabular_only: LaTeX: only the tabulars, for ``\\input`` (``--tabular-only``).
        tie_rtol: Values within this relative tolerance of the best are bold too
            (``--tie-rtol``).

    Returns:
        The text ``torqueopt compare`` prints. Results from different machines (CPU
        model or core count), or that mix package versions or git commits, give a
        `UserWarning` each (the CLI's ``warning:`` lines).

    Raises:
        CompareError: Nothing to compare, an unknown format, layout, metric, scenario
            or baseline (messages name the CLI options: ``--metrics`` is `metrics` …).
        ResultsError: A malformed results folder, or a run present twice.
    """
    metrics, scenarios = args.names(metrics, "metrics"), args.names(scenarios, "scenarios")
    for arg, value in (("baseline", baseline), ("caption", caption), ("label", label)):
        args.text(value, arg)
    tie_rtol = args.number(tie_rtol, "tie_rtol")
    labels = args.pairs(labels, "labels", "--method-label")
    if not results:
        raise CompareError("compare", "give at least one Results or results folder")
    if fmt not in ("markdown", "latex", "csv"):
        raise CompareError("fmt", f"unknown format {fmt!r} (use 'markdown', 'latex' or 'csv')")
    if by not in ("scenario", "method"):
        raise CompareError("by", f"unknown layout {by!r} (use 'scenario' or 'method')")
    frame, metas, configured, summaries, setups = gather(results)
    machines = warn_mixed(metas, summaries, setups)
    _, labels = with_defaults(frame["method"], configured, None, labels)
    if fmt != "latex" and (siunitx or tabular_only):
        raise CompareError("siunitx, tabular_only", "only for fmt='latex'")
    return report(frame, fmt, by, metrics, scenarios, baseline, caption, label, labels=labels,
                  siunitx=siunitx, tabular_only=tabular_only, tie_rtol=tie_rtol,
                  machines=report_lines(machines))  # fmt: skip


def compare_files(
    results: list[Path],
    *,
    fmt: str,
    by: str,
    metrics: list[str] | None,
    scenarios: list[str] | None,
    baseline: str | None,
    output: Path | None,
    caption: str | None,
    label: str | None,
    siunitx: bool,
    tabular_only: bool,
    tie_rtol: float,
    plot: Path | None,
    style: str,
    colours: dict[str, str],
    labels: dict[str, str],
    warn: Callable[[str], None],
    echo: Callable[[str], None],
) -> None:
    """``torqueopt compare``: the table of results folders written to `output` (else given
    to `echo`), and with `plot` the scatter of solve time vs max position error.

    Args:
        results: Results directories or summary.csv files (a folder of results folders
            stands for each of them).
        fmt, by, metrics, scenarios, baseline, caption, label, siunitx, tabular_only,
            tie_rtol: As for `compare` (``--format``, ``--by``, …).
        output: The file to write the table to (atomically), or None.
        plot: The scatter's file (``.png``, ``.pdf``, ``.svg``), or None.
        style: The figure style (checked: `options.figure_settings`).
        colours: ``--color`` values, over the configs' ``color``.
        labels: ``--method-label`` values, over the configs' ``display_label``.
        warn: Given each thing the inputs mix (machines, versions, robots, dt, …).
        echo: Given the table when there is no `output`.

    Raises:
        CompareError: An option only for LaTeX, an unsupported plot type, an unknown
            metric, scenario or baseline (messages name the command's options).
        ResultsError: A malformed results folder, an output over a file it reads.
    """
    if fmt != "latex":
        for flag, given in (("--siunitx", siunitx), ("--tabular-only", tabular_only)):
            if given:
                raise CompareError(flag, "only for --format latex")
    plot_format = None if plot is None else args.figure_kind(plot, "--plot")
    paths = expand_results(results)
    # Before reading anything (a bad path fails at once), never over a file it reads.
    check_outputs(paths, (output, plot), "a file of the results being compared")
    frame, metas, configured, summaries, setups = gather(tuple(paths))
    machines, mixed = mixed_warnings(metas, summaries, setups)
    # The configs' colours and display labels, under the command line's.
    colours, labels = with_defaults(frame["method"], configured, colours, labels)
    for warning in mixed:
        warn(warning)
    text = report(
        frame,
        fmt=fmt,
        by=by,
        metrics=metrics,
        scenarios=scenarios,
        baseline=baseline,
        caption=caption,
        label=label,
        siunitx=siunitx,
        tabular_only=tabular_only,
        tie_rtol=tie_rtol,
        labels=labels,
        machines=report_lines(machines),
    )
    figure = None
    if plot is not None:
        # Colours from every method of the inputs, as `plot` assigns them to the same results.
        look = make_look(frame["method"], style, colours, labels)
        shown = select_scenarios(frame, scenarios)
        with look.style.context():
            fig = scatter_figure(shown, look)
            figure = figure_bytes(fig, plot_format or "png", look.style.dpi)
    if output is not None:
        atomic_write_text(output, text)
    else:
        echo(text)
    if figure is not None:
        atomic_write_bytes(plot, figure)  # type: ignore[arg-type]


__all__ = ["compare", "compare_files"]
