"""Results for the Python API: one object for a run in memory and for a results folder.

`Results` holds the summary and events as DataFrames, each run's time series (a mapping
keyed by ``(scenario, method)``), the metadata and the resolved config. A run made by
`api.run` in memory and the folder `torqueopt run` (or `api.run(out=…)`) writes give the
same object: `load_results` reads a folder through the schema-checked readers of
`store` (`read_summary`, `read_events`, `read_timeseries`, `read_results_config`), and an
in-memory run's frames are typed as those readers type them.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from torqueopt_cli.api import args, figures, tables
from torqueopt_cli.api.held import ResultsData
from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.store.folder import read_results_config
from torqueopt_cli.store.paths import reading
from torqueopt_cli.store.readers import read_events, read_summary
from torqueopt_cli.store.schema import (
    EVENT_COLUMNS,
    EVENT_TEXT_COLUMNS,
    INTEGER_COLUMNS,
    SUMMARY_COLUMNS,
    TEXT_COLUMNS,
)
from torqueopt_cli.store.timeseries import read_timeseries, timeseries_file, timeseries_header

#: A joint-angle column of a time series (``q1_rad``): counts the robot's joints.
_JOINT_COLUMN = re.compile(r"^q(\d+)_rad$")


class FolderTimeseries(Mapping[tuple[str, str], pd.DataFrame]):
    """The time series of a results folder, read (and checked) when looked up, not kept.

    Keys are the ``(scenario, method)`` runs of the summary whose ``timeseries/`` file
    exists (none for a run made with ``--no-timeseries``), in summary order.
    """

    def __init__(self, folder: Path, runs: list[tuple[str, str]]):
        self._folder = folder / "timeseries"
        self._files: dict[tuple[str, str], Path] = {}
        for run in runs:
            path = timeseries_file(self._folder, *run)  # .parquet or .csv
            if path is not None:
                self._files[run] = path

    def __getitem__(self, run: tuple[str, str]) -> pd.DataFrame:
        path = self._files[tuple(run)]
        return read_timeseries(path, _joints(path))

    def __iter__(self) -> Iterator[tuple[str, str]]:
        return iter(self._files)

    def __len__(self) -> int:
        return len(self._files)

    def __repr__(self) -> str:
        return f"FolderTimeseries({str(self._folder)!r}: {len(self)} runs)"


def _joints(path: Path) -> int:
    """The number of joints of a time series, from its header (``q1_rad`` … ``qn_rad``).

    Raises:
        ResultsError: The file cannot be read or has no joint column.
    """
    joints = [int(m[1]) for c in timeseries_header(path) if (m := _JOINT_COLUMN.match(c))]
    if not joints:
        raise ResultsError(str(path), "missing column 'q1_rad' (not a torqueopt time series)")
    return max(joints)


@dataclass(frozen=True, eq=False, repr=False)  # ResultsData's fields and repr
class Results(ResultsData):
    """The results of a config: a run in memory (`api.run`) or a folder (`load_results`).

    Attributes:
        summary: One row per scenario × method (the columns of ``summary.csv``; units in
            the column names: ``_m``, ``_s``, ``_Nm`` …, see docs/results.md).
        events: Critical-area episodes (``events.csv``).
        timeseries: Each run's time series by ``(scenario, method)`` (t, θ, θ̇, θ̈, τ,
            errors, ξ±, solve time, method state; a folder's are read on lookup).
        metadata: Versions, platform, git commit, config hash (``metadata.json``).
        config: The resolved config (``config.toml``).
        path: The results folder, or None for a run kept in memory.
    """

    def compare(self, *others: ResultsData | str | Path, **options: Any) -> str:
        """`api.compare` of these results and `others` (same options)."""
        return tables.compare(self, *others, **options)

    def plot(self, out: str | Path | None = None, **options: Any) -> list[Path]:
        """`api.plot` of these results (same options): the files written."""
        return figures.plot(self, out, **options)


def load_results(path: str | Path) -> Results:
    """Read a results folder written by ``torqueopt run`` (or `api.run` with `out`).

    Args:
        path: The results folder.

    Returns:
        Its `Results`; time series are read when looked up.

    Raises:
        ResultsError: Not a results folder, or a malformed file (one line naming the
            file and the column and row or field, as ``torqueopt compare`` says it).
    """
    folder = args.path(path, "path")
    with reading(folder):
        if not folder.is_dir():
            raise ResultsError(str(folder), "not a folder (give a results folder)")
        has_events = (folder / "events.csv").is_file()
        has_config = (folder / "config.toml").is_file()
    summary, meta = read_summary(folder)
    events = read_events(folder / "events.csv") if has_events else typed_events(pd.DataFrame())
    config = read_results_config(folder) if has_config else {}
    runs = list(zip(summary["scenario"], summary["method"], strict=True))
    return Results(summary, events, FolderTimeseries(folder, runs), meta, config, folder)


def typed_summary(frame: pd.DataFrame) -> pd.DataFrame:
    """A summary made in memory, typed as `readers.read_summary` types the written one.

    Text columns are strings ('' where missing), integer columns int64, the rest floats.
    """
    frame = frame.copy()
    for col in SUMMARY_COLUMNS:
        if col in TEXT_COLUMNS:
            frame[col] = _text(frame[col])
        elif col in INTEGER_COLUMNS and frame[col].notna().all():
            frame[col] = frame[col].astype(np.int64)
        else:
            frame[col] = frame[col].astype(float)
    return frame


def typed_events(frame: pd.DataFrame) -> pd.DataFrame:
    """Events made in memory (or none), typed as `readers.read_events` types them."""
    frame = frame.reindex(columns=list(EVENT_COLUMNS)).copy()
    for col in EVENT_COLUMNS:
        if col in EVENT_TEXT_COLUMNS:
            frame[col] = _text(frame[col])
        elif col == "joint" and frame[col].notna().all():
            frame[col] = frame[col].astype(np.int64)
        else:
            frame[col] = frame[col].astype(float)
    return frame


def _text(column: pd.Series) -> pd.Series:
    """A text column as plain ``str`` values ('' where missing; a `Status` as its value)."""
    values = ["" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v) for v in column]
    # An empty column typed as read_csv(dtype=str) types it (a folder's empty events.csv).
    return pd.Series(values, index=column.index, dtype=column.dtype if len(column) else str)
