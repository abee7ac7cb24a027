"""Figures for the Python API: ``torqueopt plot`` and ``compare --plot`` from results
objects (in memory or loaded) as well as from folders, with the CLI's styles, colours and
labels (`palette`, `method_looks`)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from torqueopt_cli.api import args
from torqueopt_cli.api.held import ResultsData
from torqueopt_cli.api.inputs import gather, warn_mixed
from torqueopt_cli.exceptions import CompareError, ResultsError
from torqueopt_cli.figures.options import figure_settings
from torqueopt_cli.figures.plots import draw_runs, plot_results
from torqueopt_cli.figures.runs import make_runs
from torqueopt_cli.figures.scatter import figure_bytes, scatter_figure
from torqueopt_cli.figures.scenario import figures_of
from torqueopt_cli.figures.style import look as make_look
from torqueopt_cli.report.method_looks import configured, with_defaults
from torqueopt_cli.report.selection import select_scenarios
from torqueopt_cli.store.atomic import atomic_write_bytes


def plot(
    results: ResultsData | str | Path,
    out: str | Path | None = None,
    *,
    kinds: list[str] | None = None,
    methods: list[str] | None = None,
    formats: tuple[str, ...] = ("png", "pdf"),
    style: Literal["default", "paper"] = "default",
    colours: dict[str, str] | None = None,
    labels: dict[str, str] | None = None,
) -> list[Path]:
    """The figures of ``torqueopt plot`` from a `Results` (in memory or loaded) or a folder.

    Args:
        results: Results with time series, or a results folder.
        out: Folder to write (default: the results folder's ``figures/``; needed for
            results kept in memory).
        kinds: Figure kinds (``--kind``: path, errors, joints, rates, torques, dual;
            default all; one kind alone may be a str).
        methods: Only these methods, in this drawing order (default all).
        formats: File formats (``png`` and/or ``pdf``).
        style: ``default`` (screen) or ``paper`` (``--style paper``: print sizes).
        colours: Colour of some methods (``--color``), over the config's ``color``.
        labels: Text shown for some methods (``--method-label``), over the config's
            ``display_label``.

    Returns:
        The files written.

    Raises:
        ResultsError: No time series, an unknown kind, or no `out` for results in memory.
        PaletteError: Colours or labels of methods not drawn, one label for two methods.
    """
    figure_settings(style, None, None)  # an unknown style: the CLI's message
    kinds = args.names(kinds, "kinds", ResultsError)
    methods = args.names(methods, "methods", ResultsError)
    formats = args.formats(formats)
    colours = args.pairs(colours, "colours", "--color")
    labels = args.pairs(labels, "labels", "--method-label")
    out = None if out is None else args.path(out, "out")
    if not isinstance(results, ResultsData) or results.path is not None:
        folder = results.path if isinstance(results, ResultsData) else args.path(results, "results")
        return plot_results(folder, out, methods, formats, kinds, style, colours, labels)
    if out is None:
        raise ResultsError("out", "results kept in memory need a folder to write figures to")
    figures = figures_of(kinds)
    if methods:
        known = list(dict.fromkeys(results.summary["method"]))
        unknown = [m for m in methods if m not in known]
        if unknown:
            raise ResultsError("methods", f"no method {unknown[0]!r} in the results; choose "
                               "from " + ", ".join(known))  # fmt: skip
    runs = make_runs(Path(results.name), results.summary, results.config, results.metadata,
                     results.timeseries, methods)  # fmt: skip
    if not runs:
        raise ResultsError(results.source, "no time series to plot (run with timeseries=True)")
    look = configured(results.config)
    return draw_runs(runs, Path(out), figures, formats, style, look, colours, labels)


def compare_figure(
    *results: ResultsData | str | Path,
    path: str | Path | None = None,
    scenarios: list[str] | None = None,
    style: Literal["default", "paper"] = "default",
    colours: dict[str, str] | None = None,
    labels: dict[str, str] | None = None,
):
    """The scatter of ``torqueopt compare --plot`` (solve time vs max position error).

    Args:
        *results: `Results` and/or results folders, as for `compare`.
        path: Also write it here (``.png``, ``.pdf``, ``.svg``; PNG at the style's dpi).
        scenarios: Only these scenarios (``--scenario``).
        style: ``default`` or ``paper`` (one column, 3.5 in wide).
        colours: Colour of some methods (``--color``), over the configs' ``color``.
        labels: Text shown for some methods, over the configs' ``display_label``.

    Returns:
        The `matplotlib.figure.Figure` (drawn on its own canvas; no pyplot state). Inputs
        that mix machines, versions, robots, dt or integrators give a `UserWarning` each,
        as for `compare`.

    Raises:
        CompareError: Nothing to compare, an unknown scenario or file type.
        ResultsError: A malformed results folder, or `path` cannot be written.
        PaletteError: An unknown style, colours or labels of methods not in the results.
    """
    figure_settings(style, None, None)
    scenarios = args.names(scenarios, "scenarios")
    colours = args.pairs(colours, "colours", "--color")
    labels = args.pairs(labels, "labels", "--method-label")
    kind = None
    if path is not None:
        path = args.path(path, "path")
        kind = args.figure_kind(path, "path")
    if not results:
        raise CompareError("compare_figure", "give at least one Results or results folder")
    frame, metas, configured, summaries, setups = gather(results)
    warn_mixed(metas, summaries, setups)
    colours, labels = with_defaults(frame["method"], configured, colours, labels)
    look = make_look(frame["method"], style, colours, labels)
    with look.style.context():
        fig = scatter_figure(select_scenarios(frame, scenarios), look)
        if path is not None:
            atomic_write_bytes(path, figure_bytes(fig, kind or "png", look.style.dpi))
    return fig


__all__ = ["compare_figure", "plot"]
