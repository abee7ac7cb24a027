"""The results schema: its version, the summary's and events' columns by role, the
value rules of their rows, and the fields of ``metadata.json``.

Every column is declared once in `columns`; the groups here derive from those
declarations. `SUMMARY_RULES` and `EVENT_RULES` are the one table of what a row's values
must be (a known status, no negative magnitude, a time step above 0, a completed run's
errors and torques…): `readers.read_summary` holds every row of a ``summary.csv`` to
them, a sweep holds each case file's row to them at ``--resume`` (`checks.row_problem`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from torqueopt_cli.exceptions import Status
from torqueopt_cli.store import columns

#: The version of the results schema this torqueopt writes (``metadata.json``'s
#: ``schema_version``; docs/results.md): 2 writes time series as Parquet by default.
SCHEMA_VERSION = 2
#: Versions it reads: 1 (CSV time series only; also results without ``schema_version``,
#: written before it existed) and 2. A newer version is refused (`check_schema_version`).
READABLE_SCHEMA_VERSIONS = (1, 2)

#: Summary and event columns, their unit and meaning (declared in `columns`).
SUMMARY_COLUMNS: dict[str, tuple[str, str]] = columns.units(columns.SUMMARY)
EVENT_COLUMNS: dict[str, tuple[str, str]] = columns.units(columns.EVENTS)
TIMING_COLUMNS = (
    "solve_time_median_us", "solve_time_p99_us", "solve_time_p999_us", "solve_time_max_us",
    "deadline_misses", "wall_time_s",
)  # fmt: skip
#: Summary columns that hold text.
TEXT_COLUMNS = columns.of_kind(columns.SUMMARY, "text")
#: Columns that results written by earlier versions may lack.
OPTIONAL_COLUMNS = tuple(name for name, c in columns.SUMMARY.items() if c.optional)
#: Values of the summary's ``status`` column (docs/statuses.md).
STATUSES = tuple(s.value for s in Status)
#: Values of the summary's ``loop`` column.
LOOPS = ("compiled", "hybrid", "python")
#: Summary columns that are magnitudes, durations or counts, never negative (the limit
#: margin is signed: negative when a limit is violated).
NON_NEGATIVE_COLUMNS = tuple(
    name for name, c in columns.SUMMARY.items() if c.kind != "text" and not c.signed
)
#: Summary columns that hold whole numbers.
INTEGER_COLUMNS = columns.of_kind(columns.SUMMARY, "int")
#: Event columns that hold text, and the values of ``side``.
EVENT_TEXT_COLUMNS = columns.of_kind(columns.EVENTS, "text")
EVENT_SIDES = ("lower", "upper")
#: Columns of a sweep's summary that hold text whatever they look like (its grid columns
#: are read as numbers when every value is written as torqueopt writes a number).
SWEEP_TEXT_COLUMNS = ("case_id", "task_kind")
#: Fields of ``metadata.json`` that torqueopt writes and reads: their JSON types and
#: meaning (docs/results.md). Absent fields are accepted: results of earlier versions
#: may lack some; a sweep's has ``sweep``, a run's ``config_path`` … ``inaccurate``.
METADATA_FIELDS: dict[str, tuple[tuple[type, ...], str]] = {
    "schema_version": ((int,), "version of the results schema (`SCHEMA_VERSION`; absent: 1)"),
    "created": ((str,), "when the results were made, ISO 8601 in UTC"),
    "config_sha256": ((str,), "SHA-256 of the resolved config (scenario overrides merged)"),
    "git_commit": ((str,), "git commit of torqueopt's source tree (-dirty: changed), or unknown"),
    "python": ((str,), "Python version"),
    "platform": ((str,), "operating system and kernel"),
    "machine": ((str,), "processor architecture"),
    "cpu_count": ((int, type(None)), "logical CPUs"),
    "cpu_model": ((str,), "the CPU's model name (/proc/cpuinfo; absent in results written "
                  "before it was recorded)"),
    "packages": ((dict,), "version of each installed distribution the results depend on "
                 "(torqueopt, its requirements and theirs, the QP backends, plug-ins)"),
    "proxsuite_build": ((str,), "proxsuite's build that ran qp:proxqp: `portable` "
                        "(torqueopt's choice: results that repeat bit for bit), `avx2` or "
                        "`avx512` (TORQUEOPT_PROXSUITE_SIMD=1, or proxsuite imported before "
                        "torqueopt); absent without proxsuite, or in older results"),
    "config_name": ((str,), "the config's name"),
    "config_path": ((str, type(None)), "the config file, absolute (null: given as data)"),
    "robot": ((str,), "the robot's name"),
    "inputs": ((dict,), "SHA-256 of every file the runs read (a URDF), by path"),
    "cases": ((int,), "runs (scenario × method)"),
    "failed": ((int,), "runs that failed: status neither ok, violated nor inaccurate "
               "(before 2026-12-21 inaccurate runs, before 2026-12-24 violated ones were "
               "counted here too, as ok)"),
    "violated": ((int,), "runs whose status is violated (the whole task ran beyond an "
                 "enabled limit; absent in results written before 2026-12-24)"),
    "inaccurate": ((int,), "runs whose status is inaccurate (the whole task ran; absent "
                   "in results written before it was counted apart)"),
    "sweep": ((dict,), "a sweep's grid and seed (`torqueopt sweep` only)"),
    "export": ((dict,), "an export's step interval, method and problem count "
               "(`torqueopt export-qps` only)"),
}  # fmt: skip
METADATA_TYPES: dict[str, tuple[type, ...]] = {k: t for k, (t, _) in METADATA_FIELDS.items()}
#: Texts read as a missing number (pandas' defaults): a summary writes NaN as an empty field.
NA_TEXTS = frozenset(
    ["", "#N/A", "#N/A N/A", "#NA", "-1.#IND", "-1.#QNAN", "-NaN", "-nan", "1.#IND", "1.#QNAN",
     "<NA>", "N/A", "NA", "NULL", "NaN", "None", "n/a", "nan", "null"]
)  # fmt: skip


#: Columns every run that completed its task (ok, violated, inaccurate) has a value in.
COMPLETED_REQUIRED = (
    "steps", "dt_s", "max_position_error_m", "max_acceleration_error_m_s2", "peak_torque_Nm",
)  # fmt: skip


@dataclass(frozen=True)
class RowRule:
    """One rule the rows of a table read from disk are held to, on the given columns.

    Attributes:
        kind: ``"non_negative"`` (never below 0; a missing value is accepted),
            ``"whole"`` (whole numbers, within float's exact integers), ``"choice"``
            (one of `allowed`), ``"time_step"`` (a finite number above 0; a missing value
            is accepted) or ``"completed"`` (present on every row whose status is a
            completed one: ok, violated, inaccurate).
        columns: The columns it holds.
        allowed: The values of a ``"choice"`` column.
        optional: The column may be absent (results written before it existed): then
            the rule does not apply.
        case_files: Whether a sweep's case files (one row each, at ``--resume``) are held
            to it too.
    """

    kind: Literal["non_negative", "whole", "choice", "time_step", "completed"]
    columns: tuple[str, ...]
    allowed: tuple[str, ...] = ()
    optional: bool = False
    case_files: bool = True


#: The value rules of a summary row, in the order they are checked (the first broken one
#: is named). A case file's row is not held to whole numbers (its fields are JSON numbers).
SUMMARY_RULES = (
    RowRule("non_negative", NON_NEGATIVE_COLUMNS),
    RowRule("whole", INTEGER_COLUMNS, case_files=False),
    RowRule("choice", ("status",), STATUSES),
    RowRule("time_step", ("dt_s",)),
    RowRule("completed", COMPLETED_REQUIRED),
    RowRule("choice", ("loop",), ("", *LOOPS), optional=True),
)
#: The value rules of an events row.
EVENT_RULES = (
    RowRule("non_negative", ("joint", "enter_s", "reverse_s", "leave_s")),
    RowRule("whole", ("joint",)),
    RowRule("choice", ("side",), EVENT_SIDES),
)
