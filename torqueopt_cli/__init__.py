"""torqueopt: benchmark joint-torque optimization methods for redundant manipulators.

The Python API (`torqueopt_cli.api`, docs/api.md) is importable from here too:
``torqueopt_cli.run``, ``load_config``, ``simulate_one``, … are loaded on first use, so
that ``import torqueopt_cli`` (and the CLI's start) stays cheap.
"""

from __future__ import annotations

import functools
import os
import stat
import sys
import tempfile

__version__ = "0.1.0"


def _writable_dir(path: str) -> bool:
    """Whether `path` is (or can be made) a folder this process can write files into."""
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):  # what numba checks before using a folder
            pass
    except OSError:
        return False
    return True


def _private_dir(path: str) -> bool:
    """Whether `path` is a real folder (no symlink) of this user's that no one else can write."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    return (
        stat.S_ISDIR(st.st_mode)
        and st.st_uid == os.getuid()
        and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)
        and os.access(path, os.W_OK | os.X_OK)
    )


def _numba_cache_dir() -> str:
    """A per-user folder for numba's compiled kernels, never inside the installed package.

    A cache written into the package folder outlives an uninstall and turns it into a
    namespace package that shadows the next install. ``NUMBA_CACHE_DIR`` overrides.

    When the user cache folder cannot be made (a read-only or missing home), the
    fallback is ``$TMPDIR/torqueopt-numba-<uid>`` if it is a real folder of this user's
    that no one else can write, else a fresh private one: numba's cache files are
    pickles, so whoever can write the folder can run code in this process.
    """
    import platformdirs

    path = os.path.join(platformdirs.user_cache_dir("torqueopt"), "numba", sources_key())
    if _writable_dir(path):
        return path
    if not hasattr(os, "getuid"):  # no owners to check (Windows): a fresh folder each time
        return _fresh_private_dir()
    path = os.path.join(tempfile.gettempdir(), f"torqueopt-numba-{os.getuid()}")
    try:
        os.mkdir(path, 0o700)
    except OSError:
        pass  # there already (checked below), or the temp folder refuses
    return path if _private_dir(path) else _fresh_private_dir()


@functools.cache
def kernel_folders() -> tuple[str, ...]:
    """The folders of the numba-compiled kernels' sources (the simulation's and the methods')."""
    import importlib.util

    here = os.path.dirname(os.path.abspath(__file__))
    folders = [os.path.join(here, "simulation")]
    spec = importlib.util.find_spec("torqueopt_cli.methods")
    if spec is not None and spec.submodule_search_locations:
        folders += [os.path.abspath(f) for f in spec.submodule_search_locations]
    return tuple(folders)


@functools.cache
def sources_key() -> str:
    """A digest of the compiled kernels' sources, naming the cache folder.

    numba checks a cached function against its own file only: a kernel that calls
    functions of another module (the loop's fused step calls `simulation.formulas` and
    the methods' kernels) would keep running their old code after they change. A folder
    per version of these sources makes every edit or upgrade compile afresh. The digest
    depends on the sources only, not on where they are installed (`kernel_cache`).
    """
    import hashlib

    digest = hashlib.sha256()
    for folder in kernel_folders():
        try:
            names = sorted(n for n in os.listdir(folder) if n.endswith(".py"))
        except OSError:
            continue
        for name in names:
            try:
                with open(os.path.join(folder, name), "rb") as fh:
                    digest.update(name.encode() + b"\0" + fh.read())
            except OSError:
                continue
    return f"kernels-{digest.hexdigest()[:16]}"


def _fresh_private_dir() -> str:
    try:
        return tempfile.mkdtemp(prefix="torqueopt-numba-")  # mode 0700
    except OSError:
        return ""


def _set_numba_cache_dir() -> None:
    """Point ``NUMBA_CACHE_DIR`` at `_numba_cache_dir` unless the user's own is usable.

    An unusable one (a path under a file, a read-only folder) would make numba fall back
    to caching next to the sources, inside the package: it is replaced, with a warning.
    """
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user and _writable_dir(user):
        return
    cache = _numba_cache_dir()
    if not cache:
        return
    if user and sys.stderr is not None:
        print(
            f"warning: NUMBA_CACHE_DIR={user}: not a writable folder; numba's cache goes to "
            f"{cache} instead",
            file=sys.stderr,
        )
    os.environ["NUMBA_CACHE_DIR"] = cache
    if "numba" in sys.modules:  # imported before torqueopt: its config read the old value
        sys.modules["numba"].core.config.reload_config()


_set_numba_cache_dir()

from .simd import portable_proxsuite  # noqa: E402 (before anything imports proxsuite)

portable_proxsuite()

#: The names of `torqueopt_cli.api` importable from the package itself (`__getattr__`).
_API_NAMES = (
    "Config", "Results", "Run", "compare", "compare_figure", "load_config", "load_results",
    "plot", "register_method", "run", "simulate_one", "unregister_method",
)  # fmt: skip


def __getattr__(name: str):
    """`torqueopt_cli.api` and its names, imported on first use (PEP 562)."""
    if name == "api" or name in _API_NAMES:
        import importlib

        api = importlib.import_module(".api", __name__)
        return api if name == "api" else getattr(api, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), "api", *_API_NAMES})
