"""numba's cache of torqueopt's kernels, found by their sources, not by where they are installed.

numba files a cached function under a digest of its source folder's absolute path, so the
same kernels installed twice (``pip install .`` then ``pip install -e .``, two venvs, a
moved checkout) compile twice: ~2.5 CPU-minutes each on a 2-core machine. `SourcesLocator`
files torqueopt's kernels under the digest of all their sources instead
(`torqueopt_cli.sources_key`), which is also their freshness stamp: any edit of any kernel
source (a kernel may call another module's) makes them all compile afresh. Other packages'
numba functions keep numba's own locators.
"""

from __future__ import annotations

import os

from numba.core import caching, config

from . import kernel_folders, sources_key

# Public names since numba 0.61, underscored before.
_BASE = getattr(caching, "UserProvidedCacheLocator", None) or caching._UserProvidedCacheLocator
_IMPL = getattr(caching, "CacheImpl", None) or caching._CacheImpl


class SourcesLocator(_BASE):
    """numba cache locator for the kernels' files, under ``NUMBA_CACHE_DIR``.

    The folder is ``<NUMBA_CACHE_DIR>/<source folder name>`` when ``NUMBA_CACHE_DIR`` is
    already the per-sources folder torqueopt chose (`torqueopt_cli._numba_cache_dir`), else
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
