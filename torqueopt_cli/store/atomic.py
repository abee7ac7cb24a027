"""Atomic writes: a file is written to a temporary sibling and renamed over its name.

A reader (another process, a run killed halfway) sees either the old file or the whole
new one, never a part. CSV tables are written with full float precision (`write_csv`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import stat
from pathlib import Path

import pandas as pd

from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.store.paths import make_dir

#: Attempts at a fresh temporary name before giving up (each is 64 random bits).
_TMP_ATTEMPTS = 16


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
