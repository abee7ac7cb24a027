"""`torqueopt compare`: tables (Markdown, LaTeX, tidy CSV) and a scatter plot from results."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from torqueopt_cli.cli.common import app, guarded
from torqueopt_cli.cli.figure_options import color_option, method_label_option, style_option
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.cli.streams import err


class Format(StrEnum):
    markdown = "markdown"
    latex = "latex"
    csv = "csv"


class Layout(StrEnum):
    scenario = "scenario"
    method = "method"


def _split(values: list[str] | None) -> list[str] | None:
    """Repeated options and comma-separated lists alike: ``-m a,b -m c`` → ``[a, b, c]``."""
    if not values:
        return None
    return [part.strip() for v in values for part in v.split(",") if part.strip()]


@app.command(cls=HelpCommand)
@guarded
def compare(
    results: Annotated[
        list[Path],
        typer.Argument(metavar="RESULTS", help="Results directories or summary.csv files."),
    ],
    fmt: Annotated[
        Format,
        typer.Option("--format", "-f", metavar="[markdown|latex|csv]", help="Output format."),
    ] = Format.markdown,
    metrics: Annotated[
        list[str] | None,
        typer.Option(
            "--metrics",
            "-m",
            metavar="COLUMN",
            help="Summary columns to show (repeat or comma-separate). Default: "
            "max_position_error_m (--by scenario), six key metrics (--by method), "
            "every numeric column (csv).",
        ),
    ] = None,
    by: Annotated[
        Layout,
        typer.Option(
            "--by",
            metavar="[scenario|method]",
            help="scenario: rows = scenarios, columns = methods, one metric; "
            "method: rows = methods, columns = metrics, one scenario.",
        ),
    ] = Layout.scenario,
    scenario: Annotated[
        list[str] | None,
        typer.Option(
            "--scenario",
            "-s",
            metavar="NAME",
            help="Only these scenarios (repeat or comma-separate); --by method needs one.",
        ),
    ] = None,
    baseline: Annotated[
        str | None,
        typer.Option(
            "--baseline",
            metavar="METHOD",
            help="Add columns relative to this method (ratio for errors and times, "
            "difference for costs and limits).",
        ),
    ] = None,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output", "-o", metavar="FILE", help="Write to FILE (atomically) instead of stdout."
        ),
    ] = None,
    caption: Annotated[
        str | None,
        typer.Option("--caption", metavar="TEXT", help="Caption (LaTeX) or title line (Markdown)."),
    ] = None,
    label: Annotated[
        str | None, typer.Option("--label", metavar="KEY", help="LaTeX \\label key.")
    ] = None,
    siunitx: Annotated[
        bool,
        typer.Option(
            "--siunitx", help="LaTeX: numeric columns as siunitx S columns (decimal-aligned)."
        ),
    ] = False,
    tabular_only: Annotated[
        bool,
        typer.Option(
            "--tabular-only",
            help="LaTeX: only the tabular(s), for \\input in your own table float.",
        ),
    ] = False,
    tie_rtol: Annotated[
        float,
        typer.Option(
            "--tie-rtol",
            metavar="R",
            help="Values within R (relative) of the best are bold too; values below a "
            "column's noise floor always tie.",
        ),
    ] = 0.01,
    plot: Annotated[
        Path | None,
        typer.Option(
            "--plot",
            metavar="FILE",
            help="Also write a scatter of solve time vs max position error (.png, .pdf, .svg).",
        ),
    ] = None,
    style: Annotated[str, style_option()] = "default",
    color: Annotated[list[str] | None, color_option()] = None,
    method_label: Annotated[list[str] | None, method_label_option()] = None,
) -> None:
    """Compare methods across one or more RESULTS: tables, aggregates and a plot."""
    from torqueopt_cli.api import tables  # here, not at the top: CLI start-up time
    from torqueopt_cli.figures.options import figure_settings  # (start-up)

    style, colours, labels = figure_settings(style, color, method_label)
    tables.compare_files(
        results,
        fmt=fmt.value,
        by=by.value,
        metrics=_split(metrics),
        scenarios=_split(scenario),
        baseline=baseline,
        output=output,
        caption=caption,
        label=label,
        siunitx=siunitx,
        tabular_only=tabular_only,
        tie_rtol=tie_rtol,
        plot=plot,
        style=style,
        colours=colours,
        labels=labels,
        warn=lambda warning: err.print(
            f"warning: {warning}", markup=False, highlight=False, soft_wrap=True
        ),
        echo=lambda text: typer.echo(text, nl=False),
    )
