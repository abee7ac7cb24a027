"""The paper's kinds of figures drawn from results folders, as ``torqueopt plot`` draws
them (`plot_folder`; the Python API's `api.figures.plot` draws from results objects too)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from torqueopt_cli.figures.layout import FORMATS
from torqueopt_cli.figures.plots import plot_tree


@dataclass(frozen=True)
class Drawn:
    """The figures `plot_folder` wrote.

    Attributes:
        files: The files written.
        folder: The folder they are in (``--out``, else ``RESULTS_DIR/figures``).
    """

    files: list[Path]
    folder: Path


def plot_folder(
    results_dir: Path,
    out_dir: Path | None,
    methods: list[str] | None,
    joint4_comparison: bool | None,
    formats: Iterable[str],
    kinds: list[str] | None,
    style: str,
    colours: dict[str, str],
    labels: dict[str, str],
) -> Drawn:
    """The figures of a results folder, or of every results folder under it
    (``torqueopt plot``: `figures.plots.plot_tree`).

    Args:
        results_dir: A results folder, or a folder of them (``results/paper``).
        out_dir: The figure folder (``--out``); None: ``results_dir/figures``.
        methods: Only these methods (``--method``), or None for all.
        joint4_comparison: Draw θ4 of runs of one task that differ in μ/η (paper Fig 9);
            None: when `results_dir` holds several results folders.
        formats: File formats, among `FORMATS` (``--format``).
        kinds: Figure kinds (``--kind``), or None for all.
        style: The figure style (checked: `options.figure_settings`).
        colours: ``--color`` values, over the configs' ``color``.
        labels: ``--method-label`` values, over the configs' ``display_label``.

    Raises:
        ResultsError: No results or time series, an unknown kind or method.
        PaletteError: Colours or labels of methods not drawn, one label for two methods.
    """
    written = plot_tree(results_dir, out_dir, methods, joint4_comparison, formats, kinds=kinds,
                        style=style, colours=colours, labels=labels)  # fmt: skip
    return Drawn(written, out_dir if out_dir is not None else results_dir / "figures")


#: `FORMATS` (`figures.layout`): the file formats ``torqueopt plot`` writes (its --format).
__all__ = ["FORMATS", "Drawn", "plot_folder"]
