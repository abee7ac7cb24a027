"""The colours and display labels a config gives its methods, as figures and tables use them.

A method entry may set ``color`` and ``display_label`` (`config.MethodConfig`); a run writes
them in its resolved ``config.toml``. `plot`, `compare` (tables and ``--plot``), `reproduce`'s
figures and `sweep-report --plot` read them from there as the defaults of ``--color`` and
``--method-label``: the command line overrides a config, and a method a figure does not
draw is left out (a config may colour more methods than one figure shows).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from torqueopt_cli.core.config import colour_ok
from torqueopt_cli.core.oneline import control_character
from torqueopt_cli.exceptions import PaletteError, ResultsError
from torqueopt_cli.store.folder import read_results_config


def configured(config: Mapping[str, Any]) -> tuple[dict[str, str], dict[str, str]]:
    """(colours, display labels) by row label of a resolved config's ``[[methods]]``.

    Args:
        config: A config as data (a results' ``config.toml``, a sweep's config).

    Returns:
        Two dicts keyed by row label (the entry's ``label``, else its ``name``); an
        entry that is not a table, a value that is not text, or a colour matplotlib
        cannot draw (a hand-edited ``config.toml``: `config.check_colour` checked it when
        the config was loaded) is skipped.
    """
    colours: dict[str, str] = {}
    labels: dict[str, str] = {}
    methods = config.get("methods", [])
    for entry in methods if isinstance(methods, list) else []:
        if not isinstance(entry, dict):
            continue
        row = entry.get("label") or entry.get("name")
        if not isinstance(row, str):
            continue
        if isinstance(entry.get("color"), str) and colour_ok(entry["color"]):
            colours.setdefault(row, entry["color"])
        label = entry.get("display_label")
        if isinstance(label, str) and label and not control_character(label):  # as validated
            labels.setdefault(row, label)
    return colours, labels


def check_looks(
    methods: Iterable[str],
    colours: Mapping[str, str] | None = None,
    labels: Mapping[str, str] | None = None,
) -> None:
    """Check the colours and labels given for `methods` (`palette.palette`, `compare`'s tables).

    Args:
        methods: Method row labels shown together.
        colours: User colours by method (``--color``).
        labels: User labels by method (``--method-label``).

    Raises:
        PaletteError: A colour or label names a method not in `methods`, or two
            methods would get the same label.
    """
    methods = list(dict.fromkeys(methods))
    colours, labels = dict(colours or {}), dict(labels or {})
    for option, given in (("--color", colours), ("--method-label", labels)):
        for name in given:
            if name not in methods:
                close = difflib.get_close_matches(name, methods, n=1)
                hint = f"did you mean '{close[0]}'? " if close else ""
                raise PaletteError(
                    option,
                    f"no method '{name}' in the results; {hint}choose from: {', '.join(methods)}",
                )
    shown: dict[str, str] = {}
    for m in methods:
        text = labels.get(m, m)
        if text in shown:
            raise PaletteError(
                "--method-label", f"'{text}' would label both '{shown[text]}' and '{m}'"
            )
        shown[text] = m


def read_configured(folders: Iterable[Path]) -> tuple[dict[str, str], dict[str, str]]:
    """`configured` over the ``config.toml`` of results folders (the first folder wins).

    A folder without a readable ``config.toml`` adds nothing: colours are not needed to
    read results.
    """
    colours: dict[str, str] = {}
    labels: dict[str, str] = {}
    for folder in folders:
        folder = Path(folder)
        folder = folder if folder.is_dir() else folder.parent
        try:
            config = read_results_config(folder)
        except ResultsError:  # colours and labels are not needed to read results
            continue
        more_colours, more_labels = configured(config)
        colours = {**more_colours, **colours}
        labels = {**more_labels, **labels}
    return colours, labels


def with_defaults(
    methods: Iterable[str],
    defaults: tuple[dict[str, str], dict[str, str]],
    colours: dict[str, str] | None,
    labels: dict[str, str] | None,
) -> tuple[dict[str, str], dict[str, str]]:
    """The colours and labels of `methods`: the configured `defaults`, then the options'.

    Args:
        methods: Method row labels drawn (configured values of other methods are dropped).
        defaults: (colours, labels) from the configs (`read_configured`).
        colours: ``--color`` values (checked by `palette.palette` against `methods`).
        labels: ``--method-label`` values.
    """
    drawn = set(methods)
    base_colours, base_labels = defaults
    colours_out = {m: c for m, c in base_colours.items() if m in drawn} | (colours or {})
    labels_out = {m: t for m, t in base_labels.items() if m in drawn} | (labels or {})
    return colours_out, labels_out


__all__ = ["check_looks", "configured", "read_configured", "with_defaults"]
