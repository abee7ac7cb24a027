"""`torqueopt speed-accuracy`: the speed–accuracy table and figure from results."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from torqueopt_cli.cli.common import app, guarded
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.exceptions import CompareError

_PLOT_FORMATS = ("png", "pdf", "svg")


@app.command("speed-accuracy", cls=HelpCommand)
@guarded
def speed_accuracy(
    results: Annotated[
        list[Path],
        typer.Argument(metavar="RESULTS", help="Results directories or summary.csv files."),
    ],
    output: Annotated[
        Path | None,
        typer.Option(
            "--output", "-o", metavar="FILE", help="Write the table to FILE (atomically)."
        ),
    ] = None,
    plot: Annotated[
        Path | None,
        typer.Option(
            "--plot",
            metavar="FILE",
            help="Write the figure (.png, .pdf, .svg): median solve time vs max primal "
            "residual, a line per method through its profiles.",
        ),
    ] = None,
) -> None:
    """Per method and accuracy profile: median solve time beside the max primal and dual
    residuals, duality gap and cost error (docs/accuracy.md); rows without a profile (the
    closed forms) are left out."""
    from torqueopt_cli.figures.scatter import figure_bytes
    from torqueopt_cli.figures.speed_accuracy import figure, table
    from torqueopt_cli.report.gather import combine
    from torqueopt_cli.store.atomic import atomic_write_bytes, atomic_write_text
    from torqueopt_cli.store.folder import expand_results
    from torqueopt_cli.store.outdir import check_output_file
    from torqueopt_cli.store.readers import read_summary

    if plot is not None and plot.suffix.lower().lstrip(".") not in _PLOT_FORMATS:
        raise CompareError(
            f"--plot: {plot}: unsupported file type '{plot.suffix}' "
            f"(use {', '.join('.' + f for f in _PLOT_FORMATS)})"
        )
    paths = expand_results(results)
    avoid = {}
    for p in paths:
        folder = p if p.is_dir() else p.parent
        for f in (folder / "summary.csv", folder / "metadata.json", folder / "config.toml", p):
            avoid[f] = "a file of the results being read"
    for target in (output, plot):
        if target is not None:
            check_output_file(target, avoid)
    frame = combine([(str(p), read_summary(p)[0]) for p in paths])
    if "accuracy" not in frame or not (frame["accuracy"].fillna("").astype(str) != "").any():
        raise CompareError(
            "no run with an accuracy profile in the results (written by an earlier version, "
            "or only closed forms)"
        )
    text = table(frame)
    if output is not None:
        atomic_write_text(output, text)
    else:
        typer.echo(text, nl=False)
    if plot is not None:
        fig = figure(frame)
        atomic_write_bytes(plot, figure_bytes(fig, plot.suffix.lower().lstrip("."), 150))
