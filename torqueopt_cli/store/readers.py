"""Schema-checked readers of a results directory's tables: ``summary.csv``, ``events.csv``
and ``metadata.json``.

Text columns come back exactly as written; numbers are numbers and every row is held to
the value rules of `schema` (`checks.check_rows`). A malformed file is a one-line
`ResultsError` naming the file, and the column and row or the field.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pandas as pd

from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.store.checks import _extra_column, _numbers, check_rows
from torqueopt_cli.store.paths import reading
from torqueopt_cli.store.schema import (
    EVENT_COLUMNS,
    EVENT_RULES,
    EVENT_TEXT_COLUMNS,
    METADATA_TYPES,
    OPTIONAL_COLUMNS,
    READABLE_SCHEMA_VERSIONS,
    SCHEMA_VERSION,
    SUMMARY_COLUMNS,
    SUMMARY_RULES,
    TEXT_COLUMNS,
)


def read_json_object(path: Path, what: str) -> dict[str, Any]:
    """A JSON file that must hold an object.

    Args:
        path: The file.
        what: What it is, for messages (e.g. ``"metadata.json"``).

    Raises:
        ResultsError: Unreadable, not JSON, or not a JSON object.
    """
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ResultsError(str(path), f"cannot read {what}: {exc.strerror or exc}") from None
    except (ValueError, RecursionError, UnicodeDecodeError):  # JSONDecodeError is a ValueError
        raise ResultsError(str(path), f"{what} is not valid JSON") from None
    if not isinstance(data, dict):
        raise ResultsError(str(path), f"{what} must hold a JSON object, not {_json_type(data)}")
    return data


def _json_type(value: Any) -> str:
    """The JSON name of a decoded value's type."""
    if isinstance(value, bool):
        return "a boolean"
    names = {dict: "an object", list: "an array", str: "a string", int: "a number",
             float: "a number", type(None): "null"}  # fmt: skip
    return names.get(type(value), type(value).__name__)


def read_metadata(path: Path) -> dict[str, Any]:
    """``metadata.json`` of a results directory, type-checked, its schema version supported.

    Raises:
        ResultsError: Not a JSON object, a field of the wrong type (the field named),
            or a schema version it cannot read (`check_schema_version`).
    """
    meta = read_json_object(path, "metadata.json")
    for name, types in METADATA_TYPES.items():
        if name not in meta:
            continue
        value = meta[name]
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            wanted = " or ".join(_json_type(t()) if t is not type(None) else "null" for t in types)
            raise ResultsError(
                str(path), f"field '{name}' must be {wanted}, not {_json_type(value)}"
            )
    bad = [k for k, v in meta.get("packages", {}).items() if not isinstance(v, str)]
    if bad:
        raise ResultsError(str(path), f"field 'packages.{bad[0]}' must be a string (a version)")
    check_schema_version(meta.get("schema_version"), path)
    return meta


def check_schema_version(version: int | None, path: Path) -> None:
    """Refuse results of a schema version this torqueopt cannot read.

    Args:
        version: ``metadata.json``'s ``schema_version`` (None: absent, read as version 1).
        path: The file, for the message.

    Raises:
        ResultsError: A version newer than `SCHEMA_VERSION` ("written by a newer
            torqueopt"), or one that never existed; naming the file and the versions.
    """
    if version is None or version in READABLE_SCHEMA_VERSIONS:
        return
    readable = f"{READABLE_SCHEMA_VERSIONS[0]}–{READABLE_SCHEMA_VERSIONS[-1]}"
    if version > SCHEMA_VERSION:
        raise ResultsError(
            str(path),
            f"results schema version {version} is newer than this torqueopt reads "
            f"(versions {readable}); upgrade torqueopt to read it",
        )
    raise ResultsError(
        str(path), f"results schema version {version} is not one torqueopt wrote ({readable})"
    )


def _read_text_csv(path: Path, what: str) -> pd.DataFrame:
    """A CSV file with every field as text, exactly as written (no NA guessing).

    Raises:
        ResultsError: Unreadable, not a CSV, or a row with fewer fields than the header
            (a file cut short or edited by hand: pandas would fill it with NaN).
    """
    try:
        frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    except OSError as exc:
        raise ResultsError(str(path), f"cannot read {what}: {exc.strerror or exc}") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ResultsError(str(path), f"not a readable CSV ({str(exc).splitlines()[0]})") from None
    # pandas reads the missing fields of a short row as empty ones: count them.
    with open(path, newline="", encoding="utf-8") as fh:
        rows = (r for r in csv.reader(fh) if r)  # blank lines are skipped, as by pandas
        next(rows, None)  # the header
        for i, fields in enumerate(rows, 1):
            if len(fields) < frame.shape[1]:
                raise ResultsError(str(path), f"row {i} has {len(fields)} of {frame.shape[1]} "
                                   "fields (a file cut short or edited by hand)")  # fmt: skip
    return frame


def read_summary(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read a results directory or a summary CSV and check its schema.

    Text columns (`TEXT_COLUMNS`, a sweep's `SWEEP_TEXT_COLUMNS`) come back
    exactly as written: a scenario named ``null``, ``NA``, ``nan``, ``007`` or
    ``1e3`` stays that string. Numeric columns are numbers (NaN for an empty
    field); `NON_NEGATIVE_COLUMNS` are not negative, `INTEGER_COLUMNS` whole,
    ``status`` one of `STATUSES` and ``loop`` one of `LOOPS` (`SUMMARY_RULES`).
    Columns outside the schema (a sweep's grid columns) are numbers when every field
    is a number as torqueopt writes it, else text.

    Returns:
        The summary frame and the metadata (empty when there is none).

    Raises:
        ResultsError: Missing file, not a CSV, missing columns, wrong types or
            values, malformed ``metadata.json`` or an incompatible schema
            version; the message names the file, and the column and row or the
            field.
    """
    path = Path(path)
    meta: dict[str, Any] = {}
    with reading(path):
        if path.is_dir():
            summary = path / "summary.csv"
            meta_path = path / "metadata.json"
        else:
            summary = path
            meta_path = path.parent / "metadata.json"
        if not summary.is_file():
            raise ResultsError(
                str(summary), "no summary.csv here (not a torqueopt results directory)"
            )
        has_meta = meta_path.is_file()
    if has_meta:
        meta = read_metadata(meta_path)
    frame = _read_text_csv(summary, "summary.csv")
    missing = [c for c in SUMMARY_COLUMNS if c not in frame.columns and c not in OPTIONAL_COLUMNS]
    if missing:
        raise ResultsError(str(summary), f"missing column '{missing[0]}' (not a torqueopt summary)")
    numeric = [c for c in SUMMARY_COLUMNS if c not in TEXT_COLUMNS]
    for col in numeric:  # an optional column older results lack reads as empty
        frame[col] = _numbers(frame, col, summary) if col in frame.columns else float("nan")
    check_rows(frame, SUMMARY_RULES, summary)
    for col in frame.columns:
        if col not in SUMMARY_COLUMNS:
            frame[col] = _extra_column(frame, col)
    return frame, meta


def read_events(path: str | Path) -> pd.DataFrame:
    """Read an ``events.csv`` and check it (text columns exactly as written).

    Raises:
        ResultsError: Not a CSV, a missing column, a field that is not a number,
            a negative time or joint number, or an unknown ``side``.
    """
    path = Path(path)
    frame = _read_text_csv(path, "events.csv")
    missing = [c for c in EVENT_COLUMNS if c not in frame.columns]
    if missing:
        raise ResultsError(
            str(path), f"missing column '{missing[0]}' (not a torqueopt events file)"
        )
    for col in EVENT_COLUMNS:
        if col not in EVENT_TEXT_COLUMNS:
            frame[col] = _numbers(frame, col, path)
    check_rows(frame, EVENT_RULES, path)
    for col in frame.columns:
        if col not in EVENT_COLUMNS:
            frame[col] = _extra_column(frame, col)
    return frame
