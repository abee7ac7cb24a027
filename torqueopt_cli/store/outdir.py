"""Results directories that torqueopt owns: a marker, a lock, and what ``--force`` may replace.

Every results directory torqueopt writes (``run``; ``reproduce``, its top
directory and each experiment's; ``sweep``) holds a marker file,
`MARKER` (``.torqueopt-results``, JSON: schema version, kind, creation time),
written before anything else. ``--force`` replaces (a sweep: deletes) only a
directory that has the marker, or an empty one; it never touches a file, a
symbolic link, any other directory, the working directory, a parent of it or
the home directory, and says why in one line. Nor is a file the user names (``compare -o``,
``--csv``, ``--plot``) written inside one: `check_output_file` refuses it, before any
work, as it refuses an unwritable place (`results_folder_of` finds the directory).

A writer holds an exclusive, non-blocking `fcntl.flock` on
``<parent>/.<name>.lock`` from its check of the target to its final rename,
so of two processes writing one results directory the second fails at once
with a one-line error and removes nothing. The lock file is deleted on
release (while still locked, and a new holder checks that the file it locked
is the one on disk, so deleting it cannot let two holders in); one left by a
killed process is harmless: the kernel released its lock, and the next writer
reuses it.

Results are assembled in a hidden sibling ``.<name>.partial-<hex>`` and renamed
into place when complete, so a killed run never leaves a directory that looks
complete. Directories are created with mode ``0o777 & ~umask``.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import functools
import json
import os
import re
import secrets
import shutil
import sys
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.runtime import interrupts
from torqueopt_cli.store.atomic import atomic_write_text
from torqueopt_cli.store.paths import _first_existing

#: The marker file of a results directory written by torqueopt.
MARKER = ".torqueopt-results"
MARKER_SCHEMA_VERSION = 1
#: What wrote the directory.
KINDS = ("run", "reproduce", "sweep", "export")
#: The usual advice when a results directory exists.
FORCE_HINT = "use --force to replace it"


# --------------------------------------------------------------------------- marker


def write_marker(directory: Path, kind: str, files: list[str] | None = None) -> None:
    """Mark `directory` as a results directory of `kind` (one of `KINDS`).

    Args:
        files: The files torqueopt wrote in it (paths relative to it, '/'-separated), when
            complete: what ``--force`` may replace (`foreign_files`).
    """
    if kind not in KINDS:
        raise ValueError(f"unknown results kind {kind!r}")
    data: dict[str, Any] = {
        "schema_version": MARKER_SCHEMA_VERSION,
        "kind": kind,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    if files is not None:
        before = read_marker(directory)
        if before is not None and isinstance(before.get("created"), str):
            data["created"] = before["created"]  # when it was started
        data["files"] = files
    atomic_write_text(Path(directory) / MARKER, json.dumps(data) + "\n")


def tree_files(directory: Path) -> list[str]:
    """Every file and symbolic link under `directory` but its marker, relative, sorted."""
    directory = Path(directory)
    out = []
    for root, dirs, files in os.walk(directory):
        here = Path(root)
        names = files + [d for d in dirs if (here / d).is_symlink()]  # os.walk does not enter
        out += [(here / n).relative_to(directory).as_posix() for n in names]
    return sorted(p for p in out if p != MARKER)


#: The stems' endings of the figures ``torqueopt plot`` writes (``<scenario>_<kind>``, and
#: the joint-4 comparison), in PNG and PDF (`scenario.FIGURES`, `layout.FORMATS`).
_FIGURE = (
    r"(?:[^/]+_(?:path|errors|joints|joint_rates|torques|dual)|joint4_comparison)\.(?:png|pdf)"
)


def _added_later(kind: str) -> re.Pattern[str]:
    """Files added to a results directory of `kind` after it was written that are replaced
    with it: ``torqueopt plot``'s figures in its default folder ``figures/`` (of a run; of a
    reproduce folder or of one of its experiments, one folder deeper per experiment),
    Python's byte code of an export's module (qpbenchmark imports it) and the desktops'
    folder metadata."""
    up = r"(?:[^/]+/)?" if kind == "reproduce" else ""
    return re.compile(
        rf"^{up}figures/(?:[^/]+/)?(?:{_FIGURE})$"
        r"|^(?:.*/)?__pycache__/[^/]+\.pyc$"
        r"|^(?:.*/)?(?:\.DS_Store|Thumbs\.db|desktop\.ini)$"
    )


def foreign_files(directory: Path, marker: dict[str, Any]) -> list[str]:
    """The files under a results directory that torqueopt did not write (its marker's
    ``files``, and `torqueopt plot`'s figures); none for a marker without a file list
    (written before the list was kept, or a sweep's: written as it goes)."""
    listed = marker.get("files")
    if not isinstance(listed, list):
        return []
    known = set(map(str, listed))
    added = _added_later(str(marker.get("kind")))
    return [p for p in tree_files(directory) if p not in known and not added.match(p)]


def read_marker(directory: Path) -> dict[str, Any] | None:
    """The marker of `directory`, or None when it has none (or not one torqueopt wrote)."""
    path = Path(directory) / MARKER
    if path.is_symlink() or not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict) or data.get("kind") not in KINDS:
        return None
    return data


# --------------------------------------------------------------------------- checks


def results_folder_of(path: str | Path) -> Path | None:
    """The torqueopt results folder (`MARKER` in it) that holds `path`, or None."""
    here = Path(os.path.abspath(path))
    for folder in (here, *here.parents) if here.name == MARKER else here.parents:
        try:
            if (folder / MARKER).is_file():
                return folder
        except OSError:
            continue
    return None


def check_output_file(path: str | Path, avoid: dict[Path, str] | None = None) -> Path:
    """Check, before any work, that a file can be written at a user-given `path`.

    Args:
        path: Where the user asked for a file (``compare -o``, ``--plot``, ``--csv``…).
        avoid: Files the command reads or writes otherwise, each with what it is (e.g.
            ``"the config being benchmarked"``): `path` may be none of them.

    Raises:
        ResultsError: `path` is a folder, one of `avoid`, inside a torqueopt results
            folder, a part of it is a file, or its nearest existing folder is not writable.
    """
    path = Path(path)
    if path.is_dir():
        raise ResultsError(str(path), "is a folder; give a file name")
    for other, what in (avoid or {}).items():
        if path.resolve() == Path(other).resolve():
            raise ResultsError(str(path), f"is {what}; choose another")
    results = results_folder_of(path)
    if results is not None:  # its time series, events, marker, cases: never a table over them
        raise ResultsError(
            str(path), f"is inside the torqueopt results folder {results}; write it elsewhere"
        )
    existing = _first_existing(path.parent)
    if not existing.is_dir():
        raise ResultsError(str(path), f"cannot write: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ResultsError(str(path), f"cannot write: {existing}: Permission denied")
    return path


def _forbidden(out: Path) -> str | None:
    """Why torqueopt must never write or replace `out`, or None.

    The working directory, any parent of it (``/`` included) and the home
    directory, however they are spelled (``.``, ``..``, a symbolic link).
    """
    try:
        real = out.resolve()
        cwd = Path.cwd().resolve()
    except (OSError, RuntimeError):
        return None
    if real == cwd:
        return "is the working directory"
    if real in cwd.parents:
        return "is a parent of the working directory"
    with contextlib.suppress(OSError, RuntimeError, KeyError):
        if real == Path.home().resolve():
            return "is the home directory"
    return None


def refuse_forbidden(out: Path) -> None:
    """Raise unless `out` is a place results may be written at all (`_forbidden`).

    Raises:
        ResultsError: `out` is the working directory, a parent of it or the home directory.
    """
    why = _forbidden(Path(out))
    if why:
        raise ResultsError(str(out), f"{why}; torqueopt never writes results there")


def _check_creatable(out: Path) -> None:
    """Raise unless `out` could be created: its nearest existing ancestor is a writable dir."""
    ancestor = out.parent
    while not os.path.lexists(ancestor) and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ResultsError(str(out), f"cannot be created: {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ResultsError(str(out), f"cannot be created: {ancestor} is not writable")


def check_target(out: Path, force: bool, hint: str = FORCE_HINT) -> bool:
    """Check that results may be written to `out`, before anything runs.

    Args:
        out: The results directory.
        force: Replace `out` if it is a torqueopt results directory (or empty).
        hint: What to tell the user when `out` exists and `force` is False.

    Returns:
        True when `out` exists (and `force` allows replacing it), False when it
        does not exist yet.

    Raises:
        ResultsError: `out` is the working directory, a parent of it or the
            home directory; a symbolic link; a file; a directory that is not
            a torqueopt results directory (with or without `force`); a
            results directory and `force` is False; or it cannot be created.
    """
    out = Path(out)
    refuse_forbidden(out)
    if os.path.basename(os.path.normpath(str(out))) != out.name or out.name in ("", ".", ".."):
        # 'x/..' names x by its child: its lock and partial siblings would go inside x.
        raise ResultsError(str(out), "give the results folder by its own name (no trailing "
                           "'.' or '..')")  # fmt: skip
    if out.is_symlink():
        raise ResultsError(str(out), "is a symbolic link; refusing to replace it")
    if not out.exists():
        _check_creatable(out)
        return False
    if not out.is_dir():
        raise ResultsError(str(out), "exists and is not a directory; refusing to replace it")
    try:
        empty = not any(out.iterdir())
    except OSError as exc:
        raise ResultsError(str(out), f"cannot be read ({exc.strerror or exc})") from None
    if not empty and read_marker(out) is None:
        raise ResultsError(
            str(out),
            f"exists and is not a torqueopt results directory (no {MARKER} file); --force "
            "replaces only those: remove it yourself or choose another --out",
        )
    if not force:
        what = "directory" if empty else "results directory"
        raise ResultsError(str(out), f"{what} exists; {hint}")
    marker = read_marker(out) if not empty else None
    foreign = foreign_files(out, marker) if marker else []
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3
                                          else "")  # fmt: skip
        raise ResultsError(
            str(out),
            f"holds files torqueopt did not write ({shown}); --force replaces only what "
            "torqueopt wrote: move them out first",
        )
    return True


def _ensure_parent(out: Path) -> None:
    if not out.parent.is_dir():
        _check_creatable(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        reason = exc.strerror or exc
        raise ResultsError(str(out), f"cannot create its directory ({reason})") from None


# --------------------------------------------------------------------------- lock


def lock_path(out: Path) -> Path:
    """The lock file of results directory `out`: ``<parent>/.<name>.lock``."""
    out = Path(out)
    return out.parent / f".{out.name}.lock"


@contextlib.contextmanager
def writer_lock(out: Path) -> Iterator[None]:
    """Hold the exclusive writer lock of `out` (its parent is created if needed).

    Raises:
        ResultsError: Another process holds it ("another torqueopt process is
            writing `out`"), `out` is a place torqueopt never writes, or the
            lock file cannot be created.
    """
    out = Path(out)
    refuse_forbidden(out)
    _ensure_parent(out)
    path = lock_path(out)
    for _ in range(100):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except OSError as exc:
            raise ResultsError(str(out), f"cannot write here ({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ResultsError(
                str(out), "another torqueopt process is writing this results directory"
            ) from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # locked a file its previous holder had just deleted: lock the new one
    else:  # pragma: no cover - 100 holders in a row deleting the file under us
        raise ResultsError(str(out), "could not take the writer lock")
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)  # still locked: whoever opened it before retries on the new file
        os.close(fd)


# --------------------------------------------------------------------------- writing


def _sibling(out: Path, tag: str) -> Path:
    return out.parent / f".{out.name}.{tag}-{secrets.token_hex(4)}"


def _new_stage(out: Path) -> Path:
    """A new hidden, empty sibling of `out` (mode 0o777 & ~umask)."""
    for _ in range(100):
        stage = _sibling(out, "partial")
        try:
            os.mkdir(stage, 0o777)
            return stage
        except FileExistsError:
            continue
        except OSError as exc:
            raise ResultsError(str(out), f"cannot write here ({exc.strerror or exc})") from None
    raise ResultsError(str(out), "cannot create a staging directory")  # pragma: no cover


def discard(out: Path) -> None:
    """Delete results directory `out`: renamed out of the way first, then removed.

    The caller holds `out`'s writer lock and has checked it with `check_target`.
    """
    out = Path(out)
    old = _sibling(out, "old")
    try:
        os.rename(out, old)
    except OSError as exc:  # a mount point: nothing was moved
        raise ResultsError(str(out), f"cannot be replaced ({exc.strerror or exc})") from None
    shutil.rmtree(old, ignore_errors=True)


@functools.cache
def _renameat2():
    """libc's ``renameat2`` (Linux, glibc ≥ 2.28), or None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap the names of `a` and `b` in one step (``renameat2(RENAME_EXCHANGE)``); False,
    with nothing changed, where it fails (the system or the file system cannot, or `b` is
    a mount point): the caller then renames twice."""
    fn = _renameat2()
    if fn is None:
        return False
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    if ctypes.get_errno() == errno.ENOENT and os.path.lexists(a) and not os.path.lexists(b):
        os.rename(a, b)  # `b` was removed meanwhile: nothing to replace
        return True
    # Not supported here (EINVAL, ENOSYS; EPERM in a seccomp sandbox) or another failure:
    # the two renames, which report a real one.
    return False


def _commit(stage: Path, out: Path, replace: bool) -> None:
    """Rename `stage` to `out`, replacing `out` only when `replace` (checked under the lock)."""
    if not replace:
        try:
            os.rename(stage, out)  # fails if something non-empty appeared at `out` meanwhile
        except OSError as exc:
            raise ResultsError(
                str(out), f"appeared while results were being written; not replaced ({exc})"
            ) from None
        return
    if _exchange(stage, out):  # one atomic step: `out` is never missing, even on SIGKILL
        old = _sibling(out, "old")  # the old tree, at the stage's name: named as old first
        with contextlib.suppress(OSError):
            os.rename(stage, old)
            stage = old
        shutil.rmtree(stage, ignore_errors=True)
        return
    old = _sibling(out, "old")
    try:
        os.rename(out, old)
    except OSError as exc:  # a mount point, a name such as 'x/..': nothing was moved
        raise ResultsError(str(out), f"cannot be replaced ({exc.strerror or exc})") from None
    try:
        os.rename(stage, out)
    except BaseException:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def staging_dir(out: Path, force: bool, kind: str = "run") -> Iterator[Path]:
    """A hidden directory beside `out` that becomes `out` only on success.

    The writer lock of `out` is held throughout; the stage gets the marker of
    `kind` first. On any exception (an interrupt included) the stage is
    removed and `out` is left as it was; a SIGINT/SIGTERM during the final
    renames takes effect once they are done (`interrupts.deferred`).

    Args:
        out: The results directory.
        force: Replace `out` if it is a torqueopt results directory (`check_target`).
        kind: What writes it (`KINDS`).

    Raises:
        ResultsError: `check_target` refuses `out`, or another process is writing it.
    """
    out = Path(out)
    check_target(out, force)  # before creating anything
    with writer_lock(out):
        existed = check_target(out, force)  # again: only now can no other writer change it
        stage = _new_stage(out)
        committed = False
        try:
            write_marker(stage, kind)
            yield stage
            write_marker(stage, kind, tree_files(stage))  # complete: what it holds
            with interrupts.deferred():  # the renames are not stopped half-way
                _commit(stage, out, existed)
                committed = True
        except BaseException as exc:
            if not committed:
                shutil.rmtree(stage, ignore_errors=True)
            if isinstance(exc, KeyboardInterrupt):
                done = "written" if committed else "not replaced" if existed else "not written"
                interrupts.note(f"{out} {done}")
            raise
