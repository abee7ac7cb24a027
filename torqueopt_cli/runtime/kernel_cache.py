"""numba's cache of torqueopt's kernels, found by their sources, not by where they are installed.

numba files a cached function under a digest of its source folder's absolute path, so the
same kernels installed twice (``pip install .`` then ``pip install -e .``, two venvs, a
moved checkout) compile twice: ~2.5 CPU-minutes each on a 2-core machine. `SourcesLocator`
files torqueopt's kernels under the digest of all their sources instead
(`sources_key`), which is also their freshness stamp: any edit of any kernel
source (a kernel may call another module's) makes them all compile afresh. Other packages'
numba functions keep numba's own locators.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import stat
import sys
import tempfile

import platformdirs
from numba.core import caching, config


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
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the package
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


def set_numba_cache_dir() -> None:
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


# Public names since numba 0.61, underscored before.
_BASE = getattr(caching, "UserProvidedCacheLocator", None) or caching._UserProvidedCacheLocator
_IMPL = getattr(caching, "CacheImpl", None) or caching._CacheImpl


class SourcesLocator(_BASE):
    """numba cache locator for the kernels' files, under ``NUMBA_CACHE_DIR``.

    The folder is ``<NUMBA_CACHE_DIR>/<source folder name>`` when ``NUMBA_CACHE_DIR`` is
    already the per-sources folder torqueopt chose (`_numba_cache_dir`), else
    ``<NUMBA_CACHE_DIR>/<source folder name>-<sources key>`` (a user's own folder).
    """

    def __init__(self, py_func, py_file):
        super().__init__(py_func, py_file)
        key = sources_key()
        folder = os.path.basename(os.path.dirname(os.path.abspath(py_file)))
        base = config.CACHE_DIR
        sub = folder if os.path.basename(os.path.normpath(base)) == key else f"{folder}-{key}"
        self._cache_path = os.path.join(base, sub)

    def get_source_stamp(self):
        return sources_key()

    @classmethod
    def from_function(cls, py_func, py_file):
        folder = os.path.dirname(os.path.abspath(py_file))
        if folder not in kernel_folders():
            return None  # not torqueopt's: numba's next locator
        return super().from_function(py_func, py_file)


def install() -> None:
    """Put `SourcesLocator` first among numba's locators (before any kernel is decorated)."""
    classes = _IMPL._locator_classes
    if SourcesLocator not in classes:
        classes.insert(0, SourcesLocator)


@functools.cache
def prepare() -> None:
    """Set numba's cache folder and locator, once, before the first kernel is decorated.

    Called by the modules that define kernels (`torqueopt_cli.methods.compiled`,
    `torqueopt_cli.simulation.kernels`) at their top, so that nothing is done when
    ``torqueopt_cli`` is imported and numba is set up only for a run that compiles.
    """
    set_numba_cache_dir()
    install()
