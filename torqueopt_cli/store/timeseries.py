"""Time series: one file per run (``timeseries/<scenario>__<method>.parquet`` or ``.csv``),
its columns, its bytes in either format, and its schema-checked reader.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.store.atomic import _csv_text, atomic_write_bytes
from torqueopt_cli.store.checks import _numbers, _row_error
from torqueopt_cli.store.paths import inside, reading, safe_component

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
