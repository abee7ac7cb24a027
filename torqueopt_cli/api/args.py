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

from torqueopt_cli.exceptions import CompareError, ConfigError, ResultsError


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
    raise error(f"{arg}: {reason}") if issubclass(error, CompareError) else error(arg, reason)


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
        raise error(f"{arg}: expected a finite number, got {value!r}")
    return float(value)


def text(value: object, arg: str, error: type[Exception] = CompareError) -> str | None:
    """A string, or None."""
    if value is None or isinstance(value, str):
        return value
    raise error(f"{arg}: expected a string, got {_kind(value)}")


def pairs(value: object, arg: str, option: str) -> dict[str, str]:
    """Colours or labels by method, checked as the CLI's ``--color``/``--method-label``."""
    from torqueopt_cli.exceptions import PaletteError
    from torqueopt_cli.figures.palette import parse_pairs

    if value is None:
        return {}
    if not isinstance(value, Mapping) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in value.items()
    ):
        raise PaletteError(f"{arg}: expected a dict of method name → str, got {_kind(value)}")
    try:
        return parse_pairs([f"{k}={v}" for k, v in value.items()], option)
    except PaletteError as exc:
        raise PaletteError(str(exc).replace(option, arg, 1)) from None


def formats(value: object) -> tuple[str, ...]:
    """Figure file formats: ``png`` and/or ``pdf`` (one alone may be a str)."""
    from torqueopt_cli.figures.plots import FORMATS

    given = names(value, "formats", ResultsError)
    for fmt in given or []:
        if fmt not in FORMATS:
            raise ResultsError("formats", f"unsupported format {fmt!r}; choose from "
                               + ", ".join(FORMATS))  # fmt: skip
    if not given:
        raise ResultsError("formats", "give at least one of " + ", ".join(FORMATS))
    return tuple(dict.fromkeys(given))


__all__ = [
    "formats",
    "jobs",
    "max_memory",
    "names",
    "number",
    "pairs",
    "path",
    "table",
    "text",
]
