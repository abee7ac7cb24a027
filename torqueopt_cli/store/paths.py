"""File names built from data, and the folders and files torqueopt writes.

Scenario and method names, labels and sweep case ids come from configs and from
results directories, which anyone can edit. Every file name built from them
goes through `safe_component` (one file-name component, never a path) and
`inside` (the path of that name in its folder, checked to stay there).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
from collections.abc import Iterator
from pathlib import Path

from torqueopt_cli.exceptions import ResultsError

#: Longest component `safe_component` returns, in characters (all ASCII): two of them
#: and a suffix fit in the 255 bytes a file name may have on common file systems.
MAX_COMPONENT = 96
#: Hex digits of the SHA-256 suffix added to a name that had to change.
HASH_DIGITS = 12
_SAFE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*")
_UNSAFE_CHAR = re.compile(r"[^A-Za-z0-9_.\-]")


def safe_component(text: object) -> str:
    """One safe file-name component for any text.

    A name made only of ASCII letters, digits, ``_``, ``.`` and ``-``, starting
    with a letter, digit or ``_`` and at most `MAX_COMPONENT` characters long
    comes back unchanged (``line``, ``qp-proxqp``, ``null``, ``007``, ``1e3``).
    Any other text (separators, ``..``, a leading dot or dash, control or
    non-ASCII characters, too long) has its other characters replaced by ``_``,
    its leading dots and dashes dropped, is cut to length and gets ``+`` and the
    first `HASH_DIGITS` hex digits of its SHA-256: an unchanged name never
    contains ``+``, so two different texts never give the same component (short
    of a SHA-256 prefix collision).

    Args:
        text: Any value (converted with `str`).

    Returns:
        A non-empty file name without separators, not ``.`` or ``..``.
    """
    text = str(text)
    if len(text) <= MAX_COMPONENT and _SAFE.fullmatch(text):
        return text
    digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:HASH_DIGITS]
    cleaned = _UNSAFE_CHAR.sub("_", text).lstrip(".-") or "_"
    return f"{cleaned[: MAX_COMPONENT - HASH_DIGITS - 1]}+{digest}"


def inside(folder: str | Path, name: str) -> Path:
    """The path of file `name` in `folder`, checked to stay in it.

    Args:
        folder: The intended folder (need not exist yet).
        name: One file-name component (e.g. built from `safe_component`).

    Returns:
        ``folder / name``.

    Raises:
        ResultsError: `name` is not a single component, or the path resolves
            outside `folder` (e.g. through a symbolic link).
    """
    folder = Path(folder)
    separators = {"/", os.sep, os.altsep or "/"}
    if not name or name in (".", "..") or "\0" in name or any(s in name for s in separators):
        raise ResultsError(str(folder), f"refusing a file name that is not one name: {name!r}")
    path = folder / name
    root = folder.resolve()
    if path.resolve().parent != root:
        raise ResultsError(str(path), f"resolves outside {folder}; refusing to use it")
    return path


@contextlib.contextmanager
def reading(where: str | Path) -> Iterator[None]:
    """Turn an `OSError` raised while reading (e.g. a folder one may not enter) into a
    `ResultsError` naming the file and the reason.

    Args:
        where: What is being read (named when the error does not say which file).
    """
    try:
        yield
    except OSError as exc:
        raise ResultsError(
            str(exc.filename or where), f"cannot read: {exc.strerror or exc}"
        ) from None


def _first_existing(path: Path) -> Path:
    """`path` or its nearest ancestor that exists."""
    for candidate in (path, *path.parents):
        if os.path.lexists(candidate):
            return candidate
    return Path(".")


def make_dir(folder: str | Path) -> Path:
    """Create `folder` and its parents as needed (modes follow the umask).

    Raises:
        ResultsError: A part of the path is a file, or the folder cannot be created
            (the reason given, e.g. "Permission denied").
    """
    folder = Path(folder)
    if folder.is_dir():
        return folder
    existing = _first_existing(folder)
    if not existing.is_dir():
        raise ResultsError(str(folder), f"cannot create the folder: {existing} is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ResultsError(
            str(folder), f"cannot create the folder: {exc.strerror or exc}"
        ) from None
    return folder


__all__ = ["HASH_DIGITS", "MAX_COMPONENT", "inside", "make_dir", "reading",
           "safe_component"]  # fmt: skip
