"""A results folder as a whole: the folders a path stands for, and its ``config.toml``.

`read_results_config` is the one reader of a results folder's ``config.toml`` (the
resolved config), with one error policy: a `ResultsError` naming the file and the
reason. A caller that can do without it (colours, a comparison's integrators) catches
that error.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.store.paths import reading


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


def read_results_config(folder: str | Path) -> dict[str, Any]:
    """A results folder's ``config.toml`` (the resolved config its runs ran with).

    Args:
        folder: The results folder.

    Raises:
        ResultsError: No ``config.toml`` there, unreadable ("cannot read config.toml:
            Permission denied"), or not TOML ("unreadable config.toml (…)"); naming the file.
    """
    path = Path(folder) / "config.toml"
    with reading(path):
        found = path.is_file()
    if not found:
        raise ResultsError(str(path), "no config.toml here (not a torqueopt results directory)")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ResultsError(str(path), f"cannot read config.toml: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ResultsError(str(path), f"unreadable config.toml ({exc})") from None
