"""`torqueopt speed-accuracy`: the speed–accuracy table and figure from results (the work
is `api.speed_accuracy`'s)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from torqueopt_cli.cli.common import app, guarded
from torqueopt_cli.cli.help import HelpCommand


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
    from torqueopt_cli.api import speed_accuracy  # here, not at the top: CLI start-up time

    speed_accuracy.speed_accuracy_files(
        results, output, plot, echo=lambda text: typer.echo(text, nl=False)
    )
