"""`torqueopt compare`: tables (Markdown, LaTeX, tidy CSV) and a scatter plot from results."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from torqueopt_cli.cli.common import app, err, guarded
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.exceptions import CompareError
from torqueopt_cli.figures.options import (
    PLOT_FORMATS,
    color_option,
    figure_settings,
    method_label_option,
    style_option,
)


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


def _read_files(results: Path) -> list[Path]:
    """The files `compare` reads of one results directory (or summary file)."""
    folder = results if results.is_dir() else results.parent
    return [folder / "summary.csv", folder / "metadata.json", folder / "config.toml", results]


def _setup(results: Path, frame, meta: dict) -> dict[str, list[str]]:
    """Robot, control periods and integrators of one input (`reports.setup_of`); a missing
    or unreadable config.toml only leaves the integrators out: it is not needed for the
    tables."""
    from torqueopt_cli.report.reports import read_config_toml, setup_of

    folder = results if results.is_dir() else results.parent
    return setup_of(frame, meta, read_config_toml(folder))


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
    from torqueopt_cli.report.method_looks import read_configured, with_defaults
    from torqueopt_cli.report.reports import (
        combine,
        figure_bytes,
        report,
        scatter_figure,
        select_scenarios,
        setup_warning,
        version_warning,
    )
    from torqueopt_cli.store.atomic import atomic_write_bytes, atomic_write_text
    from torqueopt_cli.store.folder import expand_results
    from torqueopt_cli.store.outdir import check_output_file
    from torqueopt_cli.store.provenance import machine_warning, of_metadata, report_lines
    from torqueopt_cli.store.readers import read_summary

    style, colours, labels = figure_settings(style, color, method_label)
    if fmt is not Format.latex:
        for flag, given in (("--siunitx", siunitx), ("--tabular-only", tabular_only)):
            if given:
                raise CompareError(f"{flag}: only for --format latex")
    plot_format = None
    if plot is not None:
        plot_format = plot.suffix.lower().lstrip(".")
        if plot_format not in PLOT_FORMATS:
            raise CompareError(
                f"--plot: {plot}: unsupported file type '{plot.suffix}' "
                f"(use {', '.join('.' + f for f in PLOT_FORMATS)})"
            )
    paths = expand_results(results)
    # Before reading anything (a bad path fails at once), never over a file it reads.
    avoid = {f: "a file of the results being compared" for p in paths for f in _read_files(p)}
    for target in (output, plot):
        if target is not None:
            check_output_file(target, avoid)
    summaries, metas, setups = [], [], []
    for path in paths:
        frame, meta = read_summary(path)
        summaries.append((str(path), frame))
        metas.append((str(path), meta))
        setups.append((str(path), _setup(path, frame, meta)))
    frame = combine(summaries)
    machines = [(src, of_metadata(meta, f)) for (src, meta), (_, f) in zip(metas, summaries,
                                                                        strict=True)]  # fmt: skip
    # The configs' colours and display labels, under the command line's.
    colours, labels = with_defaults(frame["method"], read_configured(paths), colours, labels)
    for warning in (machine_warning(machines), version_warning(metas), setup_warning(setups)):
        if warning:
            err.print(f"warning: {warning}", markup=False, highlight=False, soft_wrap=True)
    text = report(
        frame,
        fmt=fmt.value,
        by=by.value,
        metrics=_split(metrics),
        scenarios=_split(scenario),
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
        from torqueopt_cli.figures.style import look as make_look

        # Colours from every method of the inputs, as `plot` assigns them to the same results.
        look = make_look(frame["method"], style, colours, labels)
        shown = select_scenarios(frame, _split(scenario))
        with look.style.context():
            fig = scatter_figure(shown, look)
            figure = figure_bytes(fig, plot_format or "png", look.style.dpi)
    if output is not None:
        atomic_write_text(output, text)
    else:
        typer.echo(text, nl=False)
    if figure is not None:
        atomic_write_bytes(plot, figure)  # type: ignore[arg-type]
