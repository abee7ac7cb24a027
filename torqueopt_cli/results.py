"""Results on disk: columns declared once, atomic writes, schema-checked reads.

A results directory holds ``summary.csv`` (one row per scenario × method),
``events.csv``, ``timeseries/<scenario>__<method>.csv``, ``config.toml`` (the
resolved config), ``metadata.json`` and the marker ``.torqueopt-results``. It is
assembled in a hidden sibling directory and renamed into place at the end, so a
killed run never leaves a directory that looks complete (`outdir.staging_dir`);
each file is itself written to a temporary name and renamed.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import platform
import subprocess
import sys
import tempfile
from datetime import UTC, datetime
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .exceptions import ResultsError

SCHEMA_VERSION = 1

#: Summary columns, their unit and meaning (the README's table is generated from this).
SUMMARY_COLUMNS: dict[str, tuple[str, str]] = {
    "scenario": ("", "scenario name"),
    "method": ("", "method row label"),
    "status": (
        "",
        "ok, or why the run stopped: infeasible, singular, unreachable, no_equilibrium, "
        "diverged, error",
    ),
    "failure_time_s": ("s", "simulated time of the failing step (empty when ok)"),
    "message": ("", "detail of the failure"),
    "steps": ("", "control steps completed"),
    "dt_s": ("s", "control period"),
    "max_position_error_m": ("m", "max over time of ‖r_desired − r‖"),
    "rms_position_error_m": ("m", "root mean square of ‖r_desired − r‖"),
    "final_position_error_m": ("m", "‖r_desired − r‖ at the last step"),
    "max_acceleration_error_m_s2": ("m/s²", "max of ‖r̈_desired − (Jθ̈ + J̇θ̇)‖"),
    "peak_torque_Nm": ("N·m", "max |τᵢ| over joints and time"),
    "rms_torque_Nm": ("N·m", "root mean square of τ over joints and time"),
    "torque_cost": ("J·s", "∫ ½ τᵀH⁻¹τ dt"),
    "kinetic_energy_integral": ("J·s", "∫ ½ θ̇ᵀHθ̇ dt"),
    "max_joint_speed_rad_s": ("rad/s", "max |θ̇ᵢ|"),
    "limit_violation_rad": ("rad", "largest excursion beyond [θ⁻, θ⁺] (0 if none)"),
    "min_limit_margin_rad": ("rad", "smallest distance to a joint limit (negative: violated)"),
    "loop": (
        "",
        "the simulation loop: 'compiled' (the method's kernel; its solve time is the kernel "
        "call's, assembly and update included), 'hybrid' (compiled assembly and update around "
        "the backend's call) or 'python'",
    ),
    "solve_time_median_us": (
        "µs",
        "median per-step solve time (perf_counter_ns around the solve, after warm-up)",
    ),
    "solve_time_p99_us": ("µs", "99th percentile of the per-step solve time"),
    "wall_time_s": ("s", "wall-clock time of the whole run"),
}
EVENT_COLUMNS: dict[str, tuple[str, str]] = {
    "scenario": ("", "scenario name"),
    "method": ("", "method row label"),
    "joint": ("", "joint number, 1-based"),
    "side": ("", "lower or upper critical area"),
    "enter_s": ("s", "instant θᵢ enters [θᵢ⁻, ηθᵢ⁻] or [ηθᵢ⁺, θᵢ⁺]"),
    "reverse_s": ("s", "first sign change of θ̇ᵢ inside the area (empty if none)"),
    "leave_s": ("s", "instant θᵢ leaves the area (empty if it never does)"),
    "deepest_rad": ("rad", "extreme θᵢ reached inside the area"),
    "margin_rad": ("rad", "distance from the deepest point to the physical limit"),
}
TIMING_COLUMNS = ("solve_time_median_us", "solve_time_p99_us", "wall_time_s")
#: Summary columns that hold text.
TEXT_COLUMNS = ("scenario", "method", "status", "message", "loop")
#: Columns that results written by earlier versions may lack.
OPTIONAL_COLUMNS = ("loop",)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write a file by writing a temporary sibling and renaming it over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """`atomic_write_bytes` of UTF-8 text (newlines written as given)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    """Write a DataFrame atomically as CSV with full float precision.

    Floats are written as Python's shortest round-trip repr (read back bit for
    bit), NaN as an empty field. An all-numeric frame (the time series) takes a
    path that is several times faster than pandas' writer, same text.
    """
    if all(dtype.kind in "fiu" for dtype in frame.dtypes) and len(frame.columns):
        atomic_write_text(path, _numeric_csv(frame))
    else:
        atomic_write_text(path, frame.to_csv(index=False, float_format=_repr_float))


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


def package_versions() -> dict[str, str]:
    """Versions of torqueopt and of the packages its numbers depend on."""
    names = [
        "torqueopt", "numpy", "scipy", "pin", "qpsolvers", "proxsuite", "clarabel", "daqp",
        "osqp", "quadprog", "piqp", "highspy", "pandas", "pydantic", "typer",
    ]  # fmt: skip
    out = {}
    for name in names:
        with contextlib.suppress(importlib_metadata.PackageNotFoundError):
            out[name] = importlib_metadata.version(name)
    return out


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
        "packages": package_versions(),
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


def timeseries_name(scenario: str, method: str) -> str:
    """File name of one run's time series (':' is not portable in file names)."""
    return f"{scenario}__{method.replace(':', '-')}.csv"


def expand_results(paths: list[Path]) -> list[Path]:
    """Each path as given, or, for a directory without ``summary.csv``, its sub-directories
    that have one (e.g. ``results/paper`` → one results directory per experiment)."""
    out: list[Path] = []
    for path in map(Path, paths):
        children = []
        if path.is_dir() and not (path / "summary.csv").exists():
            children = sorted(p.parent for p in path.glob("*/summary.csv"))
        out.extend(children or [path])
    return out


def read_summary(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read a results directory or a summary CSV and check its schema.

    Returns:
        The summary frame and the metadata (empty when there is none).

    Raises:
        ResultsError: Missing file, not a CSV, missing columns, wrong types or
            an incompatible schema version.
    """
    path = Path(path)
    meta: dict[str, Any] = {}
    if path.is_dir():
        summary = path / "summary.csv"
        meta_path = path / "metadata.json"
    else:
        summary = path
        meta_path = path.parent / "metadata.json"
    if not summary.is_file():
        raise ResultsError(str(summary), "no summary.csv here (not a torqueopt results directory)")
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ResultsError(str(meta_path), "metadata.json is not valid JSON") from None
        version = meta.get("schema_version")
        if version != SCHEMA_VERSION:
            raise ResultsError(
                str(meta_path),
                f"results schema version {version!r} is not supported (expected {SCHEMA_VERSION})",
            )
    try:
        frame = pd.read_csv(summary, keep_default_na=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ResultsError(
            str(summary), f"not a readable CSV ({str(exc).splitlines()[0]})"
        ) from None
    missing = [c for c in SUMMARY_COLUMNS if c not in frame.columns and c not in OPTIONAL_COLUMNS]
    if missing:
        raise ResultsError(str(summary), f"missing column '{missing[0]}' (not a torqueopt summary)")
    numeric = [c for c in SUMMARY_COLUMNS if c not in TEXT_COLUMNS]
    for col in numeric:
        converted = pd.to_numeric(frame[col], errors="coerce")
        bad = converted.isna() & frame[col].notna()
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            raise ResultsError(
                str(summary),
                f"column '{col}' row {row + 1}: not a number ({frame[col].iloc[row]!r})",
            )
        frame[col] = converted
    frame["scenario"] = frame["scenario"].astype(str)
    frame["method"] = frame["method"].astype(str)
    frame["status"] = frame["status"].astype(str)
    frame["message"] = frame["message"].fillna("").astype(str)
    return frame, meta
