"""Results on disk: columns declared once, atomic writes, schema-checked reads.

A results directory holds ``summary.csv`` (one row per scenario × method),
``events.csv``, ``timeseries/<scenario>__<method>.parquet`` (or ``.csv``, see
`TIMESERIES_FORMATS`), ``config.toml`` (the resolved config), ``metadata.json``
and the marker ``.torqueopt-results`` (docs/results.md describes them). It is
assembled in a hidden sibling directory and renamed into place at the end, so a
killed run never leaves a directory that looks complete (`outdir.staging_dir`);
each file is itself written to a temporary name and renamed.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import functools
import json
import math
import os
import platform
import re
import secrets
import stat
import subprocess
import sys
from datetime import UTC, datetime
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from torqueopt_cli.exceptions import COMPLETED, ResultsError, Status
from torqueopt_cli.runtime.proxsuite import proxsuite_build
from torqueopt_cli.store import columns
from torqueopt_cli.store.paths import inside, make_dir, reading, safe_component
from torqueopt_cli.store.provenance import cpu_model

#: The version of the results schema this torqueopt writes (``metadata.json``'s
#: ``schema_version``; docs/results.md): 2 writes time series as Parquet by default.
SCHEMA_VERSION = 2
#: Versions it reads: 1 (CSV time series only; also results without ``schema_version``,
#: written before it existed) and 2. A newer version is refused (`check_schema_version`).
READABLE_SCHEMA_VERSIONS = (1, 2)

#: Summary and event columns, their unit and meaning (declared in `columns`).
SUMMARY_COLUMNS: dict[str, tuple[str, str]] = columns.units(columns.SUMMARY)
EVENT_COLUMNS: dict[str, tuple[str, str]] = columns.units(columns.EVENTS)
TIMING_COLUMNS = ("solve_time_median_us", "solve_time_p99_us", "wall_time_s")
#: Summary columns that hold text.
TEXT_COLUMNS = columns.of_kind(columns.SUMMARY, "text")
#: Columns that results written by earlier versions may lack.
OPTIONAL_COLUMNS = tuple(name for name, c in columns.SUMMARY.items() if c.optional)
#: Values of the summary's ``status`` column (the README's "Statuses").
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
    "failed": ((int,), "runs that failed: status neither ok nor inaccurate (before "
               "2026-12-21 inaccurate runs were counted here too)"),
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


#: Attempts at a fresh temporary name before giving up (each is 64 random bits).
_TMP_ATTEMPTS = 16


def columns_markdown() -> str:
    """The README's table of the summary columns (`columns.columns_markdown`)."""
    return columns.columns_markdown()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write a file by writing a temporary sibling and renaming it over `path`.

    The temporary file is created with mode 0o666 less the process umask (as
    `open` would create it), written, flushed to disk and renamed over `path`,
    so that a reader sees either the old file or the whole new one. Missing
    parent folders are created (their modes follow the umask too).

    An existing target that is not a regular file (``/dev/null``, a named pipe,
    ``/dev/stdout``) is written in place: renaming over it would replace the
    device or pipe itself by a regular file.

    Raises:
        ResultsError: `path` is a folder, a part of it is a file, or the file
            cannot be written; the message names the path and the reason
            (e.g. "cannot write: Permission denied", "No space left on device").
    """
    path = Path(path)
    if path.is_dir():
        raise ResultsError(str(path), "is a folder; give a file name")
    if _is_special_file(path):
        try:
            with open(path, "wb") as fh:
                fh.write(data)
        except OSError as exc:
            raise ResultsError(str(path), f"cannot write: {exc.strerror or exc}") from None
        return
    make_dir(path.parent)
    try:
        fd, tmp = _create_temporary(path)
    except OSError as exc:
        raise ResultsError(str(path), f"cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise ResultsError(str(path), f"cannot write: {exc.strerror or exc}") from None
        raise


def _is_special_file(path: Path) -> bool:
    """Whether `path` exists (links followed) and is neither a regular file nor a folder."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


def _create_temporary(path: Path) -> tuple[int, str]:
    """A new hidden file beside `path` (``O_EXCL``: never an existing one), opened for writing.

    Unlike `tempfile.mkstemp` (always 0o600), the mode is 0o666 less the umask,
    applied by the kernel, so results are as readable as any file the user makes.
    """
    prefix = f".{path.name[:100]}."
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(_TMP_ATTEMPTS):
        tmp = str(path.parent / f"{prefix}{secrets.token_hex(8)}.tmp")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no free temporary file name", str(path.parent))


def atomic_write_text(path: Path, text: str) -> None:
    """`atomic_write_bytes` of UTF-8 text (newlines written as given).

    Raises:
        ResultsError: As `atomic_write_bytes`.
    """
    atomic_write_bytes(path, text.encode("utf-8"))


#: Formats of the time series, the default first: Parquet (float64 columns, bit-exact, about
#: a third of the CSV's size and several times faster to write) and CSV (repr floats, also
#: bit-exact, for tools without a Parquet reader). Readers take either.
TIMESERIES_FORMATS = ("parquet", "csv")
DEFAULT_TIMESERIES_FORMAT = TIMESERIES_FORMATS[0]
#: Parquet compression of the time series (zstd: smaller than snappy or lz4, as fast).
PARQUET_COMPRESSION = "zstd"


def check_timeseries_format(fmt: str, where: str = "--timeseries") -> str:
    """`fmt` if it is one of `TIMESERIES_FORMATS`.

    Raises:
        ResultsError: Another format (naming `where` and the choices).
    """
    if fmt not in TIMESERIES_FORMATS:
        raise ResultsError(
            where, f"unknown time-series format {fmt!r}; choose {' or '.join(TIMESERIES_FORMATS)}"
        )
    return fmt


def timeseries_bytes(frame: pd.DataFrame, fmt: str = DEFAULT_TIMESERIES_FORMAT) -> bytes:
    """A time series as the bytes of a file of format `fmt` (`TIMESERIES_FORMATS`).

    Parquet keeps every column's dtype (float64, int64) and every bit of its values (a NaN's
    too); CSV writes floats as their shortest round-trip repr, NaN as an empty field
    (`write_csv`).
    """
    check_timeseries_format(fmt, "format")
    if fmt == "csv":
        return _csv_text(frame).encode("utf-8")
    import pyarrow as pa  # here: its import takes ~0.2 s, which `torqueopt list` need not pay
    import pyarrow.parquet as pq

    # NaN stays a float value (from_pandas would make it a null), its bits kept.
    names = [str(c) for c in frame.columns]
    table = pa.table([pa.array(frame[c].to_numpy()) for c in frame.columns], names=names)
    floats = [str(c) for c in frame.columns if frame[c].dtype.kind == "f"]
    sink = pa.BufferOutputStream()
    # Byte-stream split (each float's bytes grouped by position) lets zstd find the repeated
    # sign, exponent and leading mantissa bytes of a smooth signal: 2.7 MB instead of 4.3
    # for a 10 s run; a dictionary of float values only costs time.
    pq.write_table(
        table, sink, compression=PARQUET_COMPRESSION, use_dictionary=False,
        use_byte_stream_split=floats or False,
    )  # fmt: skip
    return sink.getvalue().to_pybytes()


def write_timeseries(path: Path, frame: pd.DataFrame) -> None:
    """Write a time series atomically, in the format its suffix names (``.parquet``, ``.csv``).

    Raises:
        ResultsError: As `atomic_write_bytes`.
    """
    path = Path(path)
    atomic_write_bytes(path, timeseries_bytes(frame, path.suffix.lstrip(".")))


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    """Write a DataFrame atomically as CSV with full float precision.

    Floats are written as Python's shortest round-trip repr (read back bit for
    bit), NaN as an empty field. An all-numeric frame (the time series) takes a
    path that is several times faster than pandas' writer, same text.

    Raises:
        ResultsError: As `atomic_write_bytes`.
    """
    atomic_write_text(path, _csv_text(frame))


def _csv_text(frame: pd.DataFrame) -> str:
    """`write_csv`'s text of a frame."""
    if all(dtype.kind in "fiu" for dtype in frame.dtypes) and len(frame.columns):
        return _numeric_csv(frame)
    return frame.to_csv(index=False, float_format=_repr_float)


class _ReprFloat(str):
    """A float_format for pandas that is repr (shortest round-trip), as a %-format."""

    def __mod__(self, value):
        return repr(float(value))


_repr_float = _ReprFloat("%r")


def _numeric_csv(frame: pd.DataFrame) -> str:
    """CSV text of an all-numeric frame, as pandas writes it with repr floats."""
    columns = [frame[c].tolist() for c in frame.columns]
    # 'nan' only occurs as a value here (column names are in the header line).
    body = "\n".join([",".join(map(repr, row)) for row in zip(*columns, strict=True)])
    header = ",".join(map(str, frame.columns))
    return f"{header}\n{body.replace('nan', '')}\n" if len(frame) else f"{header}\n"


@functools.cache
def git_commit(start: Path | None = None) -> str:
    """The git commit of the source tree (with ``-dirty``), or ``unknown``.

    Read once per process, so every file of one command names the same commit
    even if the tree changes while it runs.
    """
    where = start or Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=40"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


#: Extras of torqueopt whose requirements are tools, not part of what computes results.
_TOOL_EXTRAS = frozenset({"test"})
#: Distributions of qpsolvers backends whose name is not the backend's.
BACKEND_DISTRIBUTIONS = {"proxqp": "proxsuite", "highs": "highspy", "gurobi": "gurobipy",
                         "hpipm": "hpipm_python"}  # fmt: skip
#: The entry-point group of method plug-ins (`methods.registry`).
PLUGIN_GROUP = "torqueopt.methods"


def _canonical(name: str) -> str:
    """A distribution name in its normalised form (PEP 503: ``tomli_w`` → ``tomli-w``)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirements(dist: str, extras: frozenset[str] | None = None) -> list[str]:
    """Names of the requirements of installed distribution `dist` that apply here.

    Args:
        dist: The distribution.
        extras: Extras whose requirements count too (None: every extra but `_TOOL_EXTRAS`;
            pass an empty set for none).
    """
    from packaging.requirements import InvalidRequirement, Requirement

    try:
        lines = importlib_metadata.requires(dist) or []
    except importlib_metadata.PackageNotFoundError:
        return []
    envs = [{"extra": e} for e in ["", *(_extras_of(dist) if extras is None else extras)]]
    names = []
    for line in lines:
        try:
            req = Requirement(line)
        except InvalidRequirement:
            continue
        if req.marker is None or any(req.marker.evaluate(env) for env in envs):
            names.append(req.name)
    return names


def _extras_of(dist: str) -> list[str]:
    """The extras `dist` declares, less `_TOOL_EXTRAS`."""
    try:
        meta = importlib_metadata.metadata(dist)
    except importlib_metadata.PackageNotFoundError:
        return []
    return [e for e in (meta.get_all("Provides-Extra") or []) if e not in _TOOL_EXTRAS]


def _plugin_distributions() -> list[str]:
    """Distributions that provide a `PLUGIN_GROUP` entry point (method plug-ins)."""
    names = []
    for ep in importlib_metadata.entry_points(group=PLUGIN_GROUP):
        dist = getattr(ep, "dist", None)
        if dist is not None and dist.metadata["Name"]:
            names.append(dist.metadata["Name"])
    return names


def _backend_distributions() -> list[str]:
    """Distributions of every installed qpsolvers backend."""
    try:
        import qpsolvers
    except ImportError:  # pragma: no cover - a core dependency
        return []
    return [BACKEND_DISTRIBUTIONS.get(b, b) for b in sorted(qpsolvers.available_solvers)]


@functools.cache
def package_versions() -> dict[str, str]:
    """Versions of the installed distributions the results depend on, by normalised name.

    Read once per process (~0.4 s of metadata parsing; what is installed does not change
    while a command runs).

    torqueopt; its requirements (those of its extras too, but the test tools') and theirs,
    one level down; every installed qpsolvers backend; numba and example-robot-data; every
    distribution providing a method plug-in (`PLUGIN_GROUP` entry point). torqueopt first,
    then sorted by name; what is not installed is left out.
    """
    names = ["torqueopt", *_requirements("torqueopt")]
    for name in list(names[1:]):
        names += _requirements(name, frozenset())  # one level down, no extras
    names += [*_backend_distributions(), "numba", "example-robot-data", *_plugin_distributions()]
    found: dict[str, str] = {}
    for name in names:
        key = _canonical(name)
        if key in found:
            continue
        with contextlib.suppress(importlib_metadata.PackageNotFoundError):
            found[key] = importlib_metadata.version(name)
    first = {k: found.pop(k) for k in ["torqueopt"] if k in found}
    return {**first, **dict(sorted(found.items()))}


def metadata(config_digest: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """What travels with every result: versions, platform, commit, time, config hash."""
    return {
        "schema_version": SCHEMA_VERSION,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "config_sha256": config_digest,
        "git_commit": git_commit(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpu_model": cpu_model(),
        "packages": dict(package_versions()),
        **({"proxsuite_build": build} if (build := proxsuite_build()) else {}),
        **(extra or {}),
    }


def timeseries_frame(rec, joint_names: list[str], state_names: list[str] | None) -> pd.DataFrame:
    """One run's time series as a DataFrame (t, θ, θ̇, θ̈, τ, errors, bounds, method state)."""
    n = rec.q.shape[1]
    cols: dict[str, np.ndarray] = {"t_s": rec.t}
    for i in range(n):
        cols[f"q{i + 1}_rad"] = rec.q[:, i]
    for i in range(n):
        cols[f"qd{i + 1}_rad_s"] = rec.qd[:, i]
    for i in range(n):
        cols[f"qdd{i + 1}_rad_s2"] = rec.qdd[:, i]
    for i in range(n):
        cols[f"tau{i + 1}_Nm"] = rec.tau[:, i]
    if getattr(rec, "tau_applied", None) is not None:  # with a plant: τ as the plant applied it
        for i in range(n):
            cols[f"tau_applied{i + 1}_Nm"] = rec.tau_applied[:, i]
    axes = ["x", "y", "z", "rx", "ry", "rz"]
    for i in range(rec.desired.shape[1]):
        cols[f"r_desired_{axes[i]}_m"] = rec.desired[:, i]
    for i in range(rec.position_error.shape[1]):
        cols[f"e_{axes[i]}_m"] = rec.position_error[:, i]
    for i in range(rec.acceleration_error.shape[1]):
        cols[f"edd_{axes[i]}_m_s2"] = rec.acceleration_error[:, i]
    if np.isfinite(rec.lower).any():
        for i in range(n):
            cols[f"xi_lower{i + 1}_rad_s2"] = rec.lower[:, i]
        for i in range(n):
            cols[f"xi_upper{i + 1}_rad_s2"] = rec.upper[:, i]
    cols["solve_time_ns"] = rec.solve_time_ns
    cols["iterations"] = rec.iterations
    cols["residual"] = rec.residual
    if rec.state is not None:
        names = state_names or [f"state{i + 1}" for i in range(rec.state.shape[1])]
        for i, name in enumerate(names):
            cols[name] = rec.state[:, i]
    return pd.DataFrame(cols)


def timeseries_name(scenario: str, method: str, fmt: str = DEFAULT_TIMESERIES_FORMAT) -> str:
    """File name of one run's time series, one safe component (`paths.safe_component`).

    ``:`` (not portable in file names) becomes ``-`` in the method, so ordinary
    names keep their form: ``line__qp-proxqp.parquet`` (``.csv`` with `fmt` ``"csv"``).
    """
    stem = f"{safe_component(scenario)}__{safe_component(str(method).replace(':', '-'))}"
    return f"{stem}.{fmt}"


def timeseries_file(folder: Path, scenario: str, method: str) -> Path | None:
    """The time-series file of a run in `folder` (``timeseries/``), in any format, or None.

    Raises:
        ResultsError: The file name would leave `folder` (`paths.inside`), or it cannot be
            looked at (`paths.reading`).
    """
    for fmt in TIMESERIES_FORMATS:
        path = inside(Path(folder), timeseries_name(scenario, method, fmt))
        with reading(path):
            if path.is_file():
                return path
    return None


def timeseries_header(path: Path) -> list[str]:
    """The column names of a time-series file (Parquet schema or CSV header line).

    Raises:
        ResultsError: The file cannot be read, or is not a Parquet file (``.parquet``).
    """
    path = Path(path)
    if path.suffix == ".parquet":
        return list(_parquet_schema(path).names)
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.readline().strip().split(",")
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultsError(str(path), f"cannot read the time series ({exc})") from None


def _parquet_schema(path: Path):
    """The Arrow schema of a Parquet file (`ResultsError` when it is none)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_schema(path)
    except OSError as exc:
        if isinstance(exc, FileNotFoundError | PermissionError | IsADirectoryError):
            raise ResultsError(
                str(path), f"cannot read the time series: {exc.strerror or exc}"
            ) from None
        raise ResultsError(str(path), f"not a readable Parquet file ({_first_line(exc)})") from None
    except (pa.ArrowException, ValueError) as exc:
        raise ResultsError(str(path), f"not a readable Parquet file ({_first_line(exc)})") from None


def _first_line(exc: BaseException) -> str:
    return (str(exc).splitlines() or [type(exc).__name__])[0]


def _read_parquet(path: Path) -> pd.DataFrame:
    """A Parquet time series as a frame (its dtypes as written).

    Raises:
        ResultsError: Unreadable, not Parquet, or a column that is not numeric.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    _parquet_schema(path)  # a missing or foreign file: its own message
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException, ValueError) as exc:
        raise ResultsError(str(path), f"not a readable Parquet file ({_first_line(exc)})") from None
    for name, typ in zip(table.schema.names, table.schema.types, strict=True):
        if not (pa.types.is_floating(typ) or pa.types.is_integer(typ)):
            raise ResultsError(str(path), f"column '{name}': {typ} values, not numbers")
    return table.to_pandas()


def timeseries_columns(joints: int) -> list[str]:
    """The time-series columns every position-task run has, for a robot of `joints` joints."""
    cols = ["t_s"]
    for prefix, unit in (("q", "rad"), ("qd", "rad_s"), ("qdd", "rad_s2"), ("tau", "Nm")):
        cols += [f"{prefix}{i + 1}_{unit}" for i in range(joints)]
    for prefix, unit in (("r_desired", "m"), ("e", "m"), ("edd", "m_s2")):
        cols += [f"{prefix}_{a}_{unit}" for a in ("x", "y", "z")]
    return cols


def read_timeseries(path: str | Path, joints: int) -> pd.DataFrame:
    """Read one run's time series and check it.

    Args:
        path: A ``timeseries/*.parquet`` or ``timeseries/*.csv`` file (the suffix says
            which; the values read back are the ones written, bit for bit, either way).
        joints: The robot's number of joints.

    Returns:
        The frame, every column numeric (NaN for an empty field).

    Raises:
        ResultsError: Unreadable, no rows, a missing column (`timeseries_columns`),
            a joint more than the robot has, a field that is not a number, or a
            time ``t_s`` that is not finite.
    """
    path = Path(path)
    frame = _read_parquet(path) if path.suffix == ".parquet" else _read_timeseries_csv(path)
    if frame.empty:
        raise ResultsError(str(path), "empty time series (no rows)")
    missing = [c for c in timeseries_columns(joints) if c not in frame.columns]
    if missing:
        raise ResultsError(
            str(path), f"missing column '{missing[0]}' (not a torqueopt time series)"
        )
    if f"q{joints + 1}_rad" in frame.columns:
        raise ResultsError(str(path), f"column 'q{joints + 1}_rad': the robot has {joints} joints")
    for col in frame.columns:
        if frame[col].dtype.kind not in "fiu":
            frame[col] = _numbers(frame.astype({col: str}), col, path)
    if not np.isfinite(frame["t_s"].to_numpy(dtype=float)).all():
        bad = ~np.isfinite(frame["t_s"])
        raise _row_error(path, "t_s", bad, frame, "not a finite time")
    return frame


def _read_timeseries_csv(path: Path) -> pd.DataFrame:
    """A CSV time series as pandas reads it (`read_timeseries` checks the rest)."""
    try:
        return pd.read_csv(path)
    except OSError as exc:
        raise ResultsError(
            str(path), f"cannot read the time series: {exc.strerror or exc}"
        ) from None
    except pd.errors.EmptyDataError:
        raise ResultsError(str(path), "empty time series (no header, no rows)") from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise ResultsError(str(path), f"not a readable CSV ({str(exc).splitlines()[0]})") from None


def expand_results(paths: list[Path]) -> list[Path]:
    """Each path as given, or, for a directory without ``summary.csv``, its sub-directories
    that have one (e.g. ``results/paper`` → one results directory per experiment)."""
    out: list[Path] = []
    for path in map(Path, paths):
        children = []
        with reading(path):
            if path.is_dir() and not (path / "summary.csv").exists():
                # Not a hidden folder: a run's partial or replaced tree (`outdir`).
                children = sorted(p.parent for p in path.glob("*/summary.csv")
                                  if not p.parent.name.startswith("."))  # fmt: skip
        out.extend(children or [path])
    return out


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


#: Columns every run that completed its task (ok, inaccurate) has a value in.
COMPLETED_REQUIRED = (
    "steps", "dt_s", "max_position_error_m", "max_acceleration_error_m_s2", "peak_torque_Nm",
)  # fmt: skip


def _check_completed(frame: pd.DataFrame, path: Path) -> None:
    """A completed run's row has its errors and torques (NaN there read as a failure)."""
    done = frame["status"].isin(tuple(str(s) for s in COMPLETED))
    for col in COMPLETED_REQUIRED:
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


def _check_time_step(frame: pd.DataFrame, path: Path) -> None:
    """The time step is a finite number above 0 on every row (a missing value is accepted)."""
    dt = frame["dt_s"]
    bad = dt.notna() & ~(np.isfinite(dt) & (dt > 0))
    if bad.any():
        raise _row_error(path, "dt_s", bad, frame, "should be a finite time step above 0")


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


def read_summary(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read a results directory or a summary CSV and check its schema.

    Text columns (`TEXT_COLUMNS`, a sweep's `SWEEP_TEXT_COLUMNS`) come back
    exactly as written: a scenario named ``null``, ``NA``, ``nan``, ``007`` or
    ``1e3`` stays that string. Numeric columns are numbers (NaN for an empty
    field); `NON_NEGATIVE_COLUMNS` are not negative, `INTEGER_COLUMNS` whole,
    ``status`` one of `STATUSES` and ``loop`` one of `LOOPS`. Columns outside the
    schema (a sweep's grid columns) are numbers when every field is a number as
    torqueopt writes it, else text.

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
    _check_non_negative(frame, NON_NEGATIVE_COLUMNS, summary)
    _check_integers(frame, INTEGER_COLUMNS, summary)
    _check_choice(frame, "status", STATUSES, summary)
    _check_time_step(frame, summary)
    _check_completed(frame, summary)
    if "loop" in frame.columns:
        _check_choice(frame, "loop", ("", *LOOPS), summary)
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
    _check_non_negative(frame, ("joint", "enter_s", "reverse_s", "leave_s"), path)
    _check_integers(frame, ("joint",), path)
    _check_choice(frame, "side", EVENT_SIDES, path)
    for col in frame.columns:
        if col not in EVENT_COLUMNS:
            frame[col] = _extra_column(frame, col)
    return frame
