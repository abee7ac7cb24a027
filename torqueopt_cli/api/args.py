"""Checks of the Python API's arguments, each failing with one error naming the argument.

The CLI's options are typed by Typer; the API's are plain Python values, so a wrong type
(a path given as a number, one name where a list is expected, a table that is not a dict)
is refused here with the error the rest of the call raises (`ConfigError` for runs,
`CompareError` for tables, `ResultsError` for folders and figures), never a bare
`TypeError` from deep inside.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from torqueopt_cli.exceptions import CompareError, ConfigError, PaletteError, ResultsError
from torqueopt_cli.figures.layout import FORMATS
from torqueopt_cli.figures.options import PLOT_FORMATS
from torqueopt_cli.figures.palette import parse_pairs
from torqueopt_cli.store.timeseries import check_timeseries_format


def _kind(value: object) -> str:
    return type(value).__name__


def table(value: object, arg: str) -> dict[str, Any]:
    """A TOML-shaped table given as a dict (None: empty)."""
    if value is None:
        return {}
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise ConfigError(arg, "expected a table (a dict with str keys)", _kind(value))
    return dict(value)


def names(value: object, arg: str, error: type[Exception] = CompareError) -> list[str] | None:
    """A list of names; one name alone is a list of one (None: None)."""
    if value is None:
        return None
    if isinstance(value, str):
        return [value]
    if isinstance(value, Iterable) and not isinstance(value, Mapping | bytes):
        items = list(value)
        if all(isinstance(v, str) for v in items):
            return items
    reason = f"expected a name or a list of names, got {_kind(value)}"
    raise error(arg, reason)


def path(value: object, arg: str) -> Path:
    """A file or folder path (str or os.PathLike)."""
    if isinstance(value, str | os.PathLike) and not isinstance(value, bytes):
        return Path(value)
    raise ResultsError(arg, f"expected a path (str or Path), got {_kind(value)}")


def jobs(value: object) -> int | None:
    """Worker processes: an int ≥ 1, or None (the CLI's choice)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError("jobs", "expected a whole number ≥ 1 or None", value)
    return value


def max_memory(value: object) -> float | None:
    """A memory limit in [GB]: a finite number ≥ 0.001 (the CLI's bound), or None."""
    if value is None:
        return None
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or value < 1e-3:
        raise ConfigError("max_memory", "expected a finite number of GB ≥ 0.001 or None", value)
    return float(value)


def number(value: object, arg: str, error: type[Exception] = CompareError) -> float:
    """A finite real number."""
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not ok or not math.isfinite(value):
        raise error(arg, f"expected a finite number, got {value!r}")
    return float(value)


def text(value: object, arg: str, error: type[Exception] = CompareError) -> str | None:
    """A string, or None."""
    if value is None or isinstance(value, str):
        return value
    raise error(arg, f"expected a string, got {_kind(value)}")


def pairs(value: object, arg: str, option: str) -> dict[str, str]:
    """Colours or labels by method, checked as the CLI's ``--color``/``--method-label``."""
    if value is None:
        return {}
    if not isinstance(value, Mapping) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in value.items()
    ):
        raise PaletteError(arg, f"expected a dict of method name → str, got {_kind(value)}")
    try:
        return parse_pairs([f"{k}={v}" for k, v in value.items()], option)
    except PaletteError as exc:
        raise PaletteError(exc.where.replace(option, arg, 1), exc.reason) from None


def formats(value: object) -> tuple[str, ...]:
    """Figure file formats: ``png`` and/or ``pdf`` (one alone may be a str)."""
    given = names(value, "formats", ResultsError)
    for fmt in given or []:
        if fmt not in FORMATS:
            raise ResultsError("formats", f"unsupported format {fmt!r}; choose from "
                               + ", ".join(FORMATS))  # fmt: skip
    if not given:
        raise ResultsError("formats", "give at least one of " + ", ".join(FORMATS))
    return tuple(dict.fromkeys(given))


def figure_kind(path: Path, arg: str) -> str:
    """The file type of a figure file (``png``, ``pdf``, ``svg``: `options.PLOT_FORMATS`).

    Raises:
        CompareError: Another type, naming `arg` (``--plot``, ``path``) and the file.
    """
    kind = path.suffix.lower().lstrip(".")
    if kind not in PLOT_FORMATS:
        raise CompareError(arg, f"{path}: unsupported file type '{path.suffix}' (use "
                           f"{', '.join('.' + f for f in PLOT_FORMATS)})")  # fmt: skip
    return kind


#: How errors name the time-series arguments: the API's, and ``torqueopt run``'s options.
_TIMESERIES_NAMES = {
    False: ("timeseries_format", "timeseries=False"),
    True: ("--timeseries", "--no-timeseries"),
}


def timeseries_format(timeseries: bool | None, fmt: str | None, cli: bool = False) -> None:
    """The time-series format (None: the config's) checked with the time-series choice: a
    known format, and none given with time series off (`timeseries` False).

    Args:
        timeseries: Make each run's time series (None: each scenario's choice).
        fmt: ``"parquet"``, ``"csv"`` or None.
        cli: Name ``torqueopt run``'s options (``--timeseries``, ``--no-timeseries``) in
            the errors, not the API's arguments.

    Raises:
        ResultsError: An unknown format.
        ConfigError: A format with time series off.
    """
    if fmt is None:
        return
    where, off = _TIMESERIES_NAMES[cli]
    check_timeseries_format(fmt, where)
    if timeseries is False:
        raise ConfigError(where, f"{off} writes no time series to give a format; give one "
                          "of the two")  # fmt: skip


def timeseries_written(loaded, timeseries: bool | None, fmt: str | None,
                       cli: bool = False) -> None:  # fmt: skip
    """Refuse a time-series format for a config none of whose runs writes time series.

    With `timeseries` None each scenario's ``simulation.timeseries`` decides; when every
    scenario says false, a format (``--timeseries csv``) would be a silent no-op.

    Args:
        loaded: The config (`core.config.LoadedConfig`).
        timeseries: Make each run's time series (None: each scenario's choice).
        fmt: ``"parquet"``, ``"csv"`` or None.
        cli: Name ``torqueopt run``'s options in the error, not the API's arguments.

    Raises:
        ConfigError: Naming the ``simulation.timeseries`` that turns them off.
    """
    if fmt is None or timeseries is not None:
        return
    if any(sc.simulation.timeseries for sc in loaded.scenarios):
        return
    field = "simulation.timeseries"  # the top-level table's, unless a scenario sets it
    for i, sc in enumerate(loaded.config.scenarios):
        if "timeseries" in sc.simulation:
            field = f"scenarios[{i}].{field}"
            break
    given, on = ("--timeseries", "") if cli else ("timeseries_format", "timeseries=True, ")
    raise ConfigError(
        f"{loaded.where}: {field}",
        f"false in every scenario: no run writes time series, so {given} {fmt} would do "
        f"nothing; leave out {given}, or {on}set simulation.timeseries = true",
    )


__all__ = [
    "figure_kind",
    "formats",
    "jobs",
    "max_memory",
    "names",
    "number",
    "pairs",
    "path",
    "table",
    "text",
    "timeseries_format",
    "timeseries_written",
]
