"""torqueopt: benchmark joint-torque optimization methods for redundant manipulators."""

from __future__ import annotations

import os
import sys
import tempfile

__version__ = "0.1.0"


def _numba_cache_dir() -> str:
    """A per-user folder for numba's compiled kernels, never inside the installed package.

    A cache written into the package folder outlives an uninstall and turns it into a
    namespace package that shadows the next install. ``NUMBA_CACHE_DIR`` overrides.
    """
    import platformdirs

    user = os.getuid() if hasattr(os, "getuid") else "user"
    for path in (
        os.path.join(platformdirs.user_cache_dir("torqueopt"), "numba"),
        os.path.join(tempfile.gettempdir(), f"torqueopt-numba-{user}"),  # e.g. a read-only home
    ):
        try:
            os.makedirs(path, exist_ok=True)
        except OSError:
            continue
        if os.access(path, os.W_OK | os.X_OK):
            return path
    return ""


if not os.environ.get("NUMBA_CACHE_DIR"):
    _cache = _numba_cache_dir()
    if _cache:
        os.environ["NUMBA_CACHE_DIR"] = _cache
        if "numba" in sys.modules:  # imported before torqueopt: its config read the old value
            sys.modules["numba"].core.config.reload_config()
