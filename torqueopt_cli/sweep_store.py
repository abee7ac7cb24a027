"""A sweep's results directory, written case by case, and its per-method report.

Layout of ``OUT``:

* ``config.toml``: the config as given, ``[sweep]`` table included (written first);
* ``cases/<case_id>.json``: one file per finished case (row, events, the case's
  resolved config, the SHA-256 of the files it read), each written atomically as soon
  as the case ends;
* ``timeseries/<case_id>.csv``: with ``--timeseries`` only, written before the case file;
* ``summary.csv``, ``events.csv``, ``metadata.json``: gathered from the case files
  at the end of the sweep (``torqueopt compare`` reads them).

A sweep stopped at any moment loses only the cases in flight; ``--resume``
runs the cases that have no file.
"""

from __future__ import annotations

import contextlib
import difflib
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import tomli_w

from .exceptions import ConfigError, ResultsError
from .results import (
    EVENT_COLUMNS,
    SUMMARY_COLUMNS,
    atomic_write_text,
    metadata,
    read_summary,
    write_csv,
)
from .sweep import Case, SweepPlan

#: Files whose presence marks a directory that ``--force`` may replace.
_MARKERS = ("cases", "metadata.json", "summary.csv", "config.toml")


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
    def prepare(cls, out: Path, resume: bool = False, force: bool = False) -> SweepStore:
        """Check `out` against the flags and create it.

        Args:
            out: Results directory.
            resume: Keep an existing sweep's case files (run only the missing cases).
            force: Delete an existing results directory first.

        Raises:
            ResultsError: `out` exists without --resume/--force, is not a results
                directory, or is a file.
        """
        out = Path(out)
        if resume and force:
            raise ResultsError(str(out), "--resume and --force exclude each other")
        if out.exists() and not out.is_dir():
            raise ResultsError(str(out), "exists and is not a directory")
        if out.exists():
            if not resume and not force:
                raise ResultsError(
                    str(out),
                    "results directory exists; use --resume to complete it "
                    "or --force to replace it",
                )
            empty = not any(out.iterdir())
            if resume and not empty and not (out / "cases").is_dir():
                raise ResultsError(
                    str(out), "not a sweep results directory (no cases/); cannot resume"
                )
            if force and not empty and not any((out / m).exists() for m in _MARKERS):
                raise ResultsError(
                    str(out), "not a torqueopt results directory; refusing to replace it"
                )
            if force:
                shutil.rmtree(out)
        store = cls(out)
        store.cases_dir.mkdir(parents=True, exist_ok=True)
        return store

    def case_path(self, case_id: str) -> Path:
        return self.cases_dir / f"{case_id}.json"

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
            atomic_write_text(self.timeseries_dir / f"{case.case_id}.csv", result["timeseries"])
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
        path = self.case_path(case_id)
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ResultsError(str(path), f"unreadable case file ({exc})") from None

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
                "failed": int((summary["status"] != "ok").sum()),
                **extra,
            },
        )
        atomic_write_text(self.out / "metadata.json", json.dumps(meta, indent=2) + "\n")

    def stale(self, plan: SweepPlan) -> int:
        """Number of case files that belong to no case of `plan` (ignored)."""
        planned = {c.case_id for c in plan.cases}
        return sum(1 for p in self.cases_dir.glob("*.json") if p.stem not in planned)


# --------------------------------------------------------------------------- report


REPORT_COLUMNS: dict[str, tuple[str, str]] = {
    "runs": ("", "cases"),
    "ok": ("", "cases with status ok"),
    "success_rate": ("", "ok / runs"),
    "max_position_error_median_m": ("m", "median over ok cases of max_position_error_m"),
    "max_position_error_worst_m": ("m", "largest max_position_error_m over ok cases"),
    "solve_time_median_us": ("µs", "median over ok cases of solve_time_median_us"),
    "solve_time_p90_us": ("µs", "90th percentile over ok cases of solve_time_median_us"),
    "failures": ("", "count of each failure status"),
}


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
        cases (a failed run's values stop at its failure); percentiles
        interpolate linearly (numpy's default).
    """
    keys = ["method", *(by or [])]
    rows = []
    for group, frame in summary.groupby(keys, sort=False, dropna=False):
        group = group if isinstance(group, tuple) else (group,)
        ok = frame[frame["status"] == "ok"]
        err = pd.to_numeric(ok["max_position_error_m"], errors="coerce").dropna().to_numpy()
        solve = pd.to_numeric(ok["solve_time_median_us"], errors="coerce").dropna().to_numpy()
        failed = frame.loc[frame["status"] != "ok", "status"].value_counts()
        rows.append(
            {
                **dict(zip(keys, group, strict=True)),
                "runs": len(frame),
                "ok": len(ok),
                "success_rate": len(ok) / len(frame),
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
    if out.is_dir() and not (out / "summary.csv").exists() and (out / "cases").is_dir():
        raise ResultsError(
            str(out), "the sweep has not finished (no summary.csv); complete it with --resume"
        )
    frame, _ = read_summary(out)
    return frame
