"""Value checks of the tables read from disk: fields as numbers, and the value rules of
their rows (`schema.SUMMARY_RULES`, `schema.EVENT_RULES`) over a whole frame
(`check_rows`, naming the column and row) or over one row (`row_problem`, a sweep's
case file).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from torqueopt_cli.exceptions import COMPLETED, ResultsError
from torqueopt_cli.store.schema import NA_TEXTS, SWEEP_TEXT_COLUMNS, RowRule


def _check_completed(frame: pd.DataFrame, cols, path: Path) -> None:
    """A completed run's row has its errors and torques (NaN there read as a failure)."""
    done = frame["status"].isin(tuple(str(s) for s in COMPLETED))
    for col in cols:
        missing = done & frame[col].isna()
        if missing.any():
            status = frame["status"][missing].iloc[0]
            raise _row_error(path, col, missing, frame, f"missing on a run that ended {status}")


def _numbers(frame: pd.DataFrame, col: str, path: Path) -> pd.Series:
    """Column `col` as numbers (NaN for an empty field).

    Raises:
        ResultsError: A field is not a number (the column and row named).
    """
    text = frame[col].str.strip()
    missing = text.isin(NA_TEXTS)
    converted = pd.to_numeric(text.where(~missing), errors="coerce")
    bad = converted.isna() & ~missing
    if bad.any():
        raise _row_error(path, col, bad, frame, "not a number")
    return converted.astype(float)


def _row_error(
    path: Path, col: str, mask: pd.Series, frame: pd.DataFrame, what: str, after: str = ""
) -> ResultsError:
    """The error for the first row of `mask` in column `col` (data rows counted from 1)."""
    row = int(np.flatnonzero(mask.to_numpy())[0])
    value = frame[col].iloc[row]
    if isinstance(value, np.generic):
        value = value.item()
    return ResultsError(str(path), f"column '{col}' row {row + 1}: {what} ({value!r}){after}")


def _check_non_negative(frame: pd.DataFrame, cols, path: Path) -> None:
    """Columns that cannot be negative (a missing value is accepted)."""
    for col in cols:
        negative = frame[col] < 0
        if negative.any():
            raise _row_error(path, col, negative, frame, "cannot be negative")


def _check_time_step(frame: pd.DataFrame, col: str, path: Path) -> None:
    """The time step is a finite number above 0 on every row (a missing value is accepted)."""
    dt = frame[col]
    bad = dt.notna() & ~(np.isfinite(dt) & (dt > 0))
    if bad.any():
        raise _row_error(path, col, bad, frame, "should be a finite time step above 0")


def _check_integers(frame: pd.DataFrame, cols, path: Path) -> None:
    """Columns of whole numbers: int64 when none is missing."""
    for col in cols:
        values = frame[col]
        fractional = values.notna() & (~np.isfinite(values) | (values % 1 != 0))
        if fractional.any():
            raise _row_error(path, col, fractional, frame, "not a whole number")
        huge = values.abs() > 2**53  # beyond exact integers in a float (and near int64's end)
        if huge.any():
            raise _row_error(path, col, huge, frame, "out of range")
        if values.notna().all():
            frame[col] = values.astype(np.int64)


def _check_choice(frame: pd.DataFrame, col: str, allowed, path: Path) -> None:
    """A text column whose values must be among `allowed`."""
    unknown = ~frame[col].isin(allowed)
    if unknown.any():
        shown = ", ".join(repr(a) for a in allowed)
        raise _row_error(path, col, unknown, frame, "unknown value", f"; expected one of {shown}")


def _written_number(text: str) -> bool:
    """Whether `text` is a number as torqueopt writes one (``str`` of an int, float repr)."""
    try:
        return str(int(text)) == text
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        return False
    return not math.isnan(value) and repr(value) == text


def _extra_column(frame: pd.DataFrame, col: str) -> pd.Series:
    """A column outside the schema (a sweep's grid column): numbers if every non-empty
    field is a number as torqueopt writes it, else text exactly as written."""
    text = frame[col]
    if col in SWEEP_TEXT_COLUMNS:
        return text
    present = text[text != ""]
    if all(_written_number(v) for v in present):
        return pd.to_numeric(text.where(text != ""), errors="coerce")
    return text


def check_rows(frame: pd.DataFrame, rules: tuple[RowRule, ...], path: Path) -> None:
    """Hold every row of `frame` to `rules`, in their order (whole-number columns become
    int64 when none is missing).

    Raises:
        ResultsError: The first rule broken, naming the column and row.
    """
    for rule in rules:
        cols = [c for c in rule.columns if not rule.optional or c in frame.columns]
        if rule.kind == "non_negative":
            _check_non_negative(frame, cols, path)
        elif rule.kind == "whole":
            _check_integers(frame, cols, path)
        elif rule.kind == "time_step":
            for col in cols:
                _check_time_step(frame, col, path)
        elif rule.kind == "completed":
            _check_completed(frame, cols, path)
        else:
            for col in cols:
                _check_choice(frame, col, rule.allowed, path)


def row_problem(
    row: Mapping[str, Any], rules: tuple[RowRule, ...], field: str = "row"
) -> str | None:
    """What one row (a sweep's case file's ``row``: JSON numbers, strings and null) breaks
    of the `rules` case files are held to, naming the field, or None.

    A missing value is None; a completed run's errors and torques may not be NaN either.
    """
    status = row.get("status")
    for rule in rules:
        if not rule.case_files:
            continue
        for col in rule.columns:
            if rule.optional and col not in row:
                continue
            value = row.get(col)
            name = f"field '{field}.{col}'"
            if rule.kind == "non_negative":
                if value is not None and value < 0:
                    return f"{name} cannot be negative ({value!r})"
            elif rule.kind == "time_step":
                if value is not None and not (math.isfinite(value) and value > 0):
                    return f"{name} should be a finite time step above 0 ({value!r})"
            elif rule.kind == "completed":
                if status in tuple(str(s) for s in COMPLETED) and (
                    value is None or (isinstance(value, float) and math.isnan(value))
                ):
                    return f"{name} missing on a run that ended {status}"
            elif rule.kind == "choice" and value not in rule.allowed:
                return f"{name}: unknown value {value!r}"
    return None
