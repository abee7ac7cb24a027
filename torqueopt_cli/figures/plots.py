"""The paper's kinds of figures from any results directory (PNG and PDF).

`plot_results` draws the figures of one scenario (`scenario.FIGURES`: every method drawn
over the same axes, each method in the colour and with the label its `palette.Palette`
gives it, the same in every figure of a command and in `compare --plot`) for each scenario
of a results directory; `draw_runs` does it for runs already loaded (`api.Results`).
`plot_tree` does it for a results directory or every one under a folder, and draws the
joint comparison (`comparison`, Fig 9) of runs of one task that differ only in their
joint-limit settings.

The runs are read by `runs`, drawn by `scenario` and `comparison` with `curves` and
`layout`; every figure takes a `figures.style.Look` (`style`).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.figures.comparison import comparison_groups, plot_joint_comparison
from torqueopt_cli.figures.layout import FORMATS
from torqueopt_cli.figures.runs import Run, _results_dirs, load_runs
from torqueopt_cli.figures.scenario import figures_of
from torqueopt_cli.figures.style import look as make_look
from torqueopt_cli.report.method_looks import read_configured, with_defaults
from torqueopt_cli.store.paths import inside, safe_component


def plot_results(
    results_dir: str | Path,
    out_dir: str | Path | None = None,
    methods: Iterable[str] | None = None,
    formats: Iterable[str] = FORMATS,
    kinds: Iterable[str] | None = None,
    style: str = "default",
    colours: dict[str, str] | None = None,
    labels: dict[str, str] | None = None,
) -> list[Path]:
    """Every per-scenario figure of one results directory.

    Args:
        results_dir: A results directory with time series.
        out_dir: Where to write (default ``<results_dir>/figures``).
        methods: Method labels to draw, in drawing order (default all).
        formats: File formats (``png``, ``pdf``).
        kinds: Figure kinds (keys of `FIGURES`; default all).
        style: A key of `figures.style.STYLES` (``default`` or ``paper``).
        colours: Colour of some methods (see `palette.palette`); over the ``color`` of
            the results' config.toml (`method_looks`).
        labels: Legend text of some methods; over the config's ``display_label``.

    Returns:
        The files written.

    Raises:
        ResultsError: Not a results directory, or no time series.
        PaletteError: Unknown style, or colours or labels of methods not drawn.
    """
    results_dir = Path(results_dir)
    out = Path(out_dir) if out_dir is not None else inside(results_dir, "figures")
    figures = figures_of(kinds)
    runs = load_runs(results_dir, methods)
    configured = read_configured([results_dir])
    return draw_runs(runs, out, figures, formats, style, configured, colours, labels)


def draw_runs(
    runs: list[Run],
    out: Path,
    figures: list,
    formats: Iterable[str],
    style: str,
    configured: tuple[dict[str, str], dict[str, str]],
    colours: dict[str, str] | None,
    labels: dict[str, str] | None,
) -> list[Path]:
    """Each figure of `figures` for each scenario of `runs` (see `plot_results`).

    Args:
        configured: The configs' colours and display labels (`method_looks`), under
            `colours` and `labels`.
    """
    drawn = [r.method for r in runs]
    colours, labels = with_defaults(drawn, configured, colours, labels)
    look = make_look(drawn, style, colours, labels)
    formats = tuple(formats)
    written = []
    with look.style.context():
        for scenario in dict.fromkeys(r.scenario for r in runs):
            sel = [r for r in runs if r.scenario == scenario]
            for fig in figures:
                written += fig(sel, out, formats, look)
    return written


def plot_tree(
    root: str | Path,
    out_dir: str | Path | None = None,
    methods: Iterable[str] | None = None,
    comparison: bool | None = None,
    formats: Iterable[str] = FORMATS,
    joint: int = 4,
    kinds: Iterable[str] | None = None,
    style: str = "default",
    colours: dict[str, str] | None = None,
    labels: dict[str, str] | None = None,
) -> list[Path]:
    """Figures of a results directory, or of every results directory under `root`.

    For a tree (e.g. ``results/paper``), each sub-directory's figures go to
    ``<out>/<name>/``. The joint comparison (Fig 9) is drawn for every group
    of runs of one task that differ in μ/η: automatically for a tree, always
    when `comparison` is True (an error if there is no such group), never when
    it is False.

    Args:
        root: Results directory or a directory of them.
        out_dir: Output directory (default ``<root>/figures``).
        methods: Method labels to draw (default all; missing ones are skipped).
        comparison: Draw the joint comparison (None: automatic for a tree).
        formats: File formats.
        joint: Joint of the comparison, 1-based.
        kinds: Per-scenario figure kinds (keys of `FIGURES`; default all, none: ``[]``).
        style: A key of `figures.style.STYLES` (``default`` or ``paper``).
        colours: Colour of some methods (see `palette.palette`; over the ``color`` of the
            results' config.toml, `method_looks`; the others get theirs from the set of
            methods of the whole tree, the same in every figure).
        labels: Legend text of some methods; over the configs' ``display_label``.

    Raises:
        ResultsError: Nothing to plot.
        PaletteError: Unknown style, or colours or labels of methods not drawn.
    """
    figures = figures_of(kinds)
    root = Path(root)
    # The default folder is part of the results: refused if it is a link that leads out.
    out = Path(out_dir) if out_dir is not None else inside(root, "figures")
    dirs = _results_dirs(root)
    tree = dirs != [root]
    wanted = None if methods is None else list(dict.fromkeys(methods))
    loaded: list[tuple[Path, list[Run]]] = []
    errors = []
    for d in dirs:
        try:
            loaded.append((d, load_runs(d, wanted)))
        except ResultsError as exc:
            if not tree:
                raise
            errors.append(str(exc))
    all_runs = [r for _, runs in loaded for r in runs]
    if not all_runs:
        raise ResultsError(str(root), "no time series to plot: " + "; ".join(errors))
    drawn = [r.method for r in all_runs]
    configured = read_configured(d for d, _ in loaded)
    colours, labels = with_defaults(drawn, configured, colours, labels)
    look = make_look(drawn, style, colours, labels)
    groups: list[list[Run]] = []
    if tree if comparison is None else comparison:
        preferred = None
        if wanted and "dual_network" not in wanted:
            preferred = wanted[0]
        groups = comparison_groups(all_runs, preferred)
        if not groups and comparison:  # checked before drawing anything
            raise ResultsError(
                str(root),
                "no runs of one task that differ in their joint-limit settings (μ, η) to compare",
            )
    written: list[Path] = []
    with look.style.context():
        for d, runs in loaded:
            target = inside(out, safe_component(d.name)) if tree else out
            for scenario in dict.fromkeys(r.scenario for r in runs):
                sel = [r for r in runs if r.scenario == scenario]
                for fig in figures:
                    written += fig(sel, target, tuple(formats), look)
        for g_i, group in enumerate(groups):
            stem = f"joint{joint}_comparison" + (f"_{g_i + 1}" if len(groups) > 1 else "")
            written += plot_joint_comparison(group, out, joint, formats, stem, look)
    return written


__all__ = [
    "draw_runs",
    "plot_results",
    "plot_tree",
]
