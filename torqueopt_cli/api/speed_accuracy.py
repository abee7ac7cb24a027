"""The speed–accuracy table and figure of results, as ``torqueopt speed-accuracy`` writes
them: per method and accuracy profile, median solve time beside the max residuals, duality
gap and cost error (docs/accuracy.md)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from torqueopt_cli.api import args
from torqueopt_cli.api.inputs import check_outputs
from torqueopt_cli.exceptions import CompareError
from torqueopt_cli.figures.scatter import figure_bytes
from torqueopt_cli.figures.speed_accuracy import figure, table
from torqueopt_cli.report.gather import combine
from torqueopt_cli.store.atomic import atomic_write_bytes, atomic_write_text
from torqueopt_cli.store.folder import expand_results
from torqueopt_cli.store.readers import read_summary


def speed_accuracy_files(
    results: list[Path],
    output: Path | None,
    plot: Path | None,
    echo: Callable[[str], None],
) -> None:
    """``torqueopt speed-accuracy``: the table of results folders written to `output` (else
    given to `echo`), and with `plot` the figure (median solve time vs max primal
    residual, a line per method through its profiles).

    Args:
        results: Results directories or summary.csv files (a folder of results folders
            stands for each of them).
        output: The file to write the table to (atomically), or None.
        plot: The figure's file (``.png``, ``.pdf``, ``.svg``), or None.
        echo: Given the table when there is no `output`.

    Raises:
        CompareError: An unsupported plot type, or no run with an accuracy profile.
        ResultsError: A malformed results folder, an output over a file it reads.
    """
    kind = None if plot is None else args.figure_kind(plot, "--plot")
    paths = expand_results(results)
    check_outputs(paths, (output, plot), "a file of the results being read")
    frame = combine([(str(p), read_summary(p)[0]) for p in paths])
    if "accuracy" not in frame or not (frame["accuracy"].fillna("").astype(str) != "").any():
        raise CompareError(
            "",
            "no run with an accuracy profile in the results (written by an earlier version, "
            "or only closed forms)",
        )
    text = table(frame)
    if output is not None:
        atomic_write_text(output, text)
    else:
        echo(text)
    if plot is not None:
        fig = figure(frame)
        atomic_write_bytes(plot, figure_bytes(fig, kind, 150))  # type: ignore[arg-type]


__all__ = ["speed_accuracy_files"]
