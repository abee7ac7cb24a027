"""A sweep's results directory, written case by case, and its per-method report.

Layout of ``OUT``:

* ``.torqueopt-results``: the marker of a torqueopt results directory (written first);
* ``config.toml``: the config as given, ``[sweep]`` table included;
* ``cases/<case_id>.json``: one file per finished case (row, events, the case's
  resolved config, the SHA-256 of the files it read), each written atomically as soon
  as the case ends;
* ``timeseries/<case_id>.parquet``: with ``--timeseries`` only, written before the case file;
* ``summary.csv``, ``events.csv``, ``metadata.json``: gathered from the case files
  at the end of the sweep (``torqueopt compare`` reads them).

A sweep stopped at any moment loses only the cases in flight; ``--resume``
runs the cases that have no file.
"""

from __future__ import annotations

import contextlib
import difflib
import json
import os
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import tomli_w

from torqueopt_cli.exceptions import (
    COMPLETED,
    ConfigError,
    ResultsError,
    failed_count,
    inaccurate_count,
    violated_count,
)
from torqueopt_cli.report.aggregates import violation_aggregates
from torqueopt_cli.store import columns
from torqueopt_cli.store.atomic import atomic_write_bytes, atomic_write_text, write_csv
from torqueopt_cli.store.checks import row_problem
from torqueopt_cli.store.outdir import (
    MARKER,
    check_target,
    discard,
    read_marker,
    refuse_forbidden,
    write_marker,
)
from torqueopt_cli.store.paths import inside, reading, safe_component
from torqueopt_cli.store.provenance import metadata
from torqueopt_cli.store.readers import read_json_object, read_summary
from torqueopt_cli.store.schema import (
    EVENT_COLUMNS,
    OPTIONAL_COLUMNS,
    SUMMARY_COLUMNS,
    SUMMARY_RULES,
    TEXT_COLUMNS,
)
from torqueopt_cli.sweep.plan import Case, SweepPlan


class SweepStore:
    """The files of one sweep under `out`.

    Args:
        out: The results directory.
    """

    def __init__(self, out: Path):
        self.out = Path(out)
        self.cases_dir = self.out / "cases"
        self.timeseries_dir = self.out / "timeseries"

    @classmethod
    def prepare(
        cls, out: Path, resume: bool = False, force: bool = False, name: str | None = None
    ) -> SweepStore:
        """Check `out` against the flags and create it, its marker first.

        The caller holds `out`'s writer lock (`outdir.writer_lock`) until the
        sweep is finished.

        Args:
            out: Results directory.
            resume: Keep an existing sweep's case files (run only the missing cases).
            force: Delete `out` first if it is a torqueopt results directory (or empty).
            name: The new sweep's config name; --resume refuses a sweep of another name.

        Raises:
            ResultsError: Both flags; `out` exists without either; `out` is not a
                sweep (--resume: `_check_resumable`) or not a torqueopt results
                directory (--force);
                `out` is a file, a symbolic link, the working directory, a parent
                of it or the home directory; or it cannot be created.
        """
        out = Path(out)
        if resume and force:
            raise ResultsError(str(out), "--resume and --force exclude each other")
        if resume and out.is_dir() and not out.is_symlink():
            refuse_forbidden(out)
            with reading(out):
                if any(out.iterdir()):
                    _check_resumable(out, name)
        elif check_target(out, force, hint="use --resume to complete it or --force to replace it"):
            discard(out)
        store = cls(out)
        try:
            out.mkdir(parents=True, exist_ok=True)
            if read_marker(out) is None:  # an empty directory, or a sweep written before it
                write_marker(out, "sweep")
            store.cases_dir.mkdir(exist_ok=True)
        except OSError as exc:
            raise ResultsError(str(out), f"cannot write here ({exc.strerror or exc})") from None
        return store

    def case_path(self, case_id: str) -> Path:
        """``cases/<case_id>.json`` (the id as one safe file name, `paths.safe_component`)."""
        return inside(self.cases_dir, f"{safe_component(case_id)}.json")

    def timeseries_path(self, case_id: str) -> Path:
        """``timeseries/<case_id>.parquet`` (the id as one safe file name)."""
        return inside(self.timeseries_dir, f"{safe_component(case_id)}.parquet")

    def done(self) -> set[str]:
        """Ids of the cases that have a readable file."""
        ids = set()
        for path in self.cases_dir.glob("*.json"):
            with contextlib.suppress(OSError, json.JSONDecodeError, UnicodeDecodeError):
                data = json.loads(path.read_text(encoding="utf-8"))
                if isinstance(data, dict) and data.get("case_id") == path.stem:
                    ids.add(path.stem)
        return ids

    def write_description(self, plan: SweepPlan) -> None:
        """``config.toml``: the config as given, written before any case runs."""
        atomic_write_text(self.out / "config.toml", tomli_w.dumps(plan.raw))

    def write_case(self, case: Case, result: dict[str, Any]) -> None:
        """Save one finished case (its time series first, so a case file implies it)."""
        if result.get("timeseries") is not None:
            atomic_write_bytes(self.timeseries_path(case.case_id), result["timeseries"])
        data = {
            "case_id": case.case_id,
            "scenario": case.scenario,
            "method": case.method,
            "params": case.params,
            "row": result["row"],
            "events": result["events"],
            "config": case.config,
            "inputs": case.inputs,
        }
        atomic_write_text(self.case_path(case.case_id), json.dumps(data, indent=1) + "\n")

    def read_case(self, case_id: str) -> dict[str, Any]:
        """A case file, checked: an object with its id, a ``row`` and its ``events``.

        Raises:
            ResultsError: Unreadable, not a JSON object, or a field missing or of the
                wrong type (the field named).
        """
        path = self.case_path(case_id)
        data = read_json_object(path, "case file")
        problem = _case_problem(data, case_id)
        if problem:
            raise ResultsError(
                str(path), f"{problem}; delete the file and run the sweep with --resume to redo it"
            )
        return data

    def gather(self, plan: SweepPlan) -> tuple[pd.DataFrame, pd.DataFrame]:
        """Summary and events frames of the plan's cases, in plan order.

        Rows are relabelled from the plan (``scenario``/``method`` labels, sweep
        columns), so a case file written by an earlier, smaller sweep fits in.

        Raises:
            ResultsError: A case of the plan has no readable file.
        """
        rows, events = [], []
        for case in plan.cases:
            data = self.read_case(case.case_id)
            labels = {"scenario": case.scenario_label, "method": case.method_label}
            extra = {**case.params, "case_id": case.case_id}
            rows.append({**data["row"], **labels, **extra})
            events += [{**e, **labels, "case_id": case.case_id} for e in data["events"]]
        columns = [*SUMMARY_COLUMNS, *plan.param_columns, "case_id"]
        summary = pd.DataFrame(rows, columns=columns)
        events_frame = pd.DataFrame(events, columns=[*EVENT_COLUMNS, "case_id"])
        return summary, events_frame

    def finish(
        self, plan: SweepPlan, summary: pd.DataFrame, events: pd.DataFrame, extra: dict[str, Any]
    ) -> None:
        """Write ``summary.csv``, ``events.csv`` and ``metadata.json``."""
        write_csv(self.out / "summary.csv", summary)
        write_csv(self.out / "events.csv", events)
        meta = metadata(
            plan.digest(),
            {
                "config_name": plan.name,
                "config_path": plan.source,
                "robot": plan.robot,
                "sweep": {
                    "grid": {p.path: list(p.values) for p in plan.params},
                    "random": plan.spec.random.model_dump(mode="json")
                    if plan.spec.random
                    else None,
                    "grid_points": plan.grid_points,
                    "duplicate_cases": plan.duplicates,
                    "param_columns": plan.param_columns,
                },
                "cases": len(summary),
                "failed": failed_count(summary["status"]),
                "inaccurate": inaccurate_count(summary["status"]),
                "violated": violated_count(summary["status"]),
                **extra,
            },
        )
        atomic_write_text(self.out / "metadata.json", json.dumps(meta, indent=2) + "\n")

    def stale(self, plan: SweepPlan) -> int:
        """Number of case files that belong to no case of `plan` (ignored)."""
        planned = {c.case_id for c in plan.cases}
        return sum(1 for p in self.cases_dir.glob("*.json") if p.stem not in planned)


#: What a sweep writes in OUT (besides its marker and hidden temporaries).
SWEEP_FILES = ("config.toml", "summary.csv", "events.csv", "metadata.json")
SWEEP_DIRS = {"cases": (".json",), "timeseries": (".parquet", ".csv")}  # CSV: older sweeps
#: A temporary of `atomic.atomic_write_bytes` (``.<name>.<16 hex>.tmp``).
_TEMPORARY = re.compile(r"\..+\.[0-9a-f]{16}\.tmp")


def _is_file(path: Path) -> bool:
    return path.is_file() and not path.is_symlink()


def _check_resumable(out: Path, name: str | None) -> None:
    """Raise unless the non-empty directory `out` is a sweep that --resume may complete.

    ``cases/`` (and ``timeseries/``, if any) must be real directories in `out`. A
    directory without the marker must hold only what a sweep writes: `SWEEP_FILES`,
    `SWEEP_DIRS` of case files, hidden temporaries, a ``config.toml`` with a
    ``[sweep]`` table. The sweep's config name (``config.toml``, else ``metadata.json``)
    must be `name`.

    Raises:
        ResultsError: One line naming what does not fit.
    """
    root = out.resolve()
    for sub in SWEEP_DIRS:
        path = out / sub
        if path.is_symlink() or (os.path.lexists(path) and not path.is_dir()):
            raise ResultsError(
                str(path), "is a symbolic link or not a directory; refusing to write sweep results"
            )
        if path.exists() and path.resolve().parent != root:
            raise ResultsError(str(path), f"resolves outside {out}; refusing to write there")
    if not (out / "cases").is_dir():
        raise ResultsError(str(out), "not a sweep results directory (no cases/); cannot resume")
    config = out / "config.toml"
    if read_marker(out) is None:  # adopted only if it is a sweep written before the marker

        def foreign(what: str) -> ResultsError:
            return ResultsError(
                str(out),
                f"has no {MARKER} file and {what}; not resuming in it: choose another --out",
            )

        for entry in sorted(out.iterdir()):
            inner = sorted(entry.iterdir()) if entry.name in SWEEP_DIRS and entry.is_dir() else []
            for item in [entry, *inner]:
                if not _a_sweeps_file(item, out):
                    raise foreign(f"{item.relative_to(out)} is not a sweep's file")
        raw = _read_toml(config)
        if not isinstance(raw, dict) or not isinstance(raw.get("sweep"), dict):
            raise foreign("its config.toml is no sweep config")
    elif config.exists():
        raw = _read_toml(config)
        if raw is None:
            raise ResultsError(
                str(out), "its config.toml is not readable TOML; cannot tell which sweep it holds"
            )
    else:  # stopped before its config was written: no name to compare
        return
    old = raw.get("name")
    if not isinstance(old, str):  # the name came from the config's file name
        with contextlib.suppress(OSError, UnicodeDecodeError, ValueError, AttributeError):
            old = json.loads((out / "metadata.json").read_text(encoding="utf-8")).get("config_name")
    if name is not None and isinstance(old, str) and old != name:
        raise ResultsError(
            str(out),
            f"holds the sweep of config '{old}', not '{name}'; resuming would replace its "
            "config and summary: choose another --out",
        )


def _a_sweeps_file(path: Path, out: Path) -> bool:
    """Whether `path` (in `out` or in its `SWEEP_DIRS`) is a name and kind a sweep writes.

    A case file must be a JSON object with a ``case_id``.
    """
    if path.parent == out and path.name in SWEEP_DIRS:
        return path.is_dir()  # not a link: checked before
    if not _is_file(path):
        return False
    if _TEMPORARY.fullmatch(path.name):
        return True
    if path.parent == out:
        return path.name in (*SWEEP_FILES, MARKER)
    if path.suffix not in SWEEP_DIRS[path.parent.name]:
        return False
    if path.suffix == ".json":
        with contextlib.suppress(OSError, UnicodeDecodeError, ValueError):
            data = json.loads(path.read_text(encoding="utf-8"))
            return isinstance(data, dict) and isinstance(data.get("case_id"), str)
        return False
    return True


def _read_toml(path: Path) -> dict[str, Any] | None:
    """`path` parsed as TOML, or None (missing, unreadable or malformed)."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8")) if _is_file(path) else None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None


def _case_problem(data: dict[str, Any], case_id: str) -> str | None:
    """What is wrong with a case file's contents (the field named), or None."""
    if data.get("case_id") != case_id:
        return f"field 'case_id' must be {case_id!r}"
    row = data.get("row")
    if not isinstance(row, dict):
        return "field 'row' missing or not an object"
    for col in SUMMARY_COLUMNS:
        if col not in row:
            if col in OPTIONAL_COLUMNS:
                continue
            return f"field 'row.{col}' missing"
        value = row[col]
        if col in TEXT_COLUMNS:
            if not isinstance(value, str):
                return f"field 'row.{col}' must be a string"
        elif isinstance(value, bool) or not isinstance(value, int | float | type(None)):
            return f"field 'row.{col}' must be a number or null"
    # The values summary.csv is held to when read (`schema.SUMMARY_RULES`): a case file
    # edited by hand was gathered into a summary that compare then refused.
    problem = row_problem(row, SUMMARY_RULES)
    if problem is not None:
        return problem
    events = data.get("events")
    if not isinstance(events, list) or not all(isinstance(e, dict) for e in events):
        return "field 'events' missing or not an array of objects"
    return None


# --------------------------------------------------------------------------- report


REPORT_COLUMNS: dict[str, tuple[str, str]] = columns.units(columns.REPORT)


def sweep_columns(summary: pd.DataFrame) -> list[str]:
    """The sweep's own columns of a summary (after the standard ones)."""
    return [c for c in summary.columns if c not in SUMMARY_COLUMNS and c != "source"]


def check_by(summary: pd.DataFrame, by: list[str]) -> list[str]:
    """Validate ``--by`` column names.

    Raises:
        ConfigError: An unknown column, with a did-you-mean.
    """
    allowed = ["scenario", *sweep_columns(summary)]
    for col in by:
        if col not in allowed:
            close = difflib.get_close_matches(col, allowed, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise ConfigError("--by", f"no such column; available: {', '.join(allowed)}{hint}", col)
    return by


def _quantile(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if values.size else float("nan")


def report_frame(summary: pd.DataFrame, by: list[str] | None = None) -> pd.DataFrame:
    """Per-method aggregates of a sweep summary.

    Args:
        summary: From `read_summary` (or `SweepStore.gather`).
        by: Further columns to split the methods by (e.g. a grid path).

    Returns:
        One row per method (× `by` values), in order of first appearance, with
        the `REPORT_COLUMNS`. Error and solve-time statistics are over the ok
        cases (a failed run's values stop at its failure; a violated or inaccurate one is
        not a success: counted apart, with the worst limit ratio and the longest time
        beyond a limit of the violated ones); percentiles
        interpolate linearly (numpy's default).
    """
    keys = ["method", *(by or [])]
    rows = []
    for group, frame in summary.groupby(keys, sort=False, dropna=False):
        group = group if isinstance(group, tuple) else (group,)
        ok = frame[frame["status"] == "ok"]
        err = pd.to_numeric(ok["max_position_error_m"], errors="coerce").dropna().to_numpy()
        solve = pd.to_numeric(ok["solve_time_median_us"], errors="coerce").dropna().to_numpy()
        failed = frame.loc[~frame["status"].isin(COMPLETED), "status"].value_counts()
        broken = violation_aggregates(frame)
        rows.append(
            {
                **dict(zip(keys, group, strict=True)),
                "runs": len(frame),
                "ok": len(ok),
                "success_rate": len(ok) / len(frame),
                "violated": broken["violated"],
                "inaccurate": inaccurate_count(frame["status"]),
                "worst_limit_ratio": broken["worst_limit_ratio"],
                "longest_violation_s": broken["longest_violation_s"],
                "max_position_error_median_m": _quantile(err, 50),
                "max_position_error_worst_m": float(err.max()) if err.size else float("nan"),
                "solve_time_median_us": _quantile(solve, 50),
                "solve_time_p90_us": _quantile(solve, 90),
                "failures": ", ".join(f"{s}×{n}" for s, n in failed.items()),
            }
        )
    return pd.DataFrame(rows, columns=[*keys, *REPORT_COLUMNS])


def read_sweep_summary(out: Path) -> pd.DataFrame:
    """A sweep's summary, schema-checked.

    Raises:
        ResultsError: Not a results directory (or an unfinished sweep: run it with --resume).
    """
    out = Path(out)
    with reading(out):
        unfinished = out.is_dir() and not (out / "summary.csv").exists()
        unfinished = unfinished and (out / "cases").is_dir()
    if unfinished:
        raise ResultsError(
            str(out), "the sweep has not finished (no summary.csv); complete it with --resume"
        )
    frame, _ = read_summary(out)
    return frame
