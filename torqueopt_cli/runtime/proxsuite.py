"""Which build of proxsuite runs ``qp:proxqp``: its portable one, for results that repeat.

proxsuite ships three builds of its solver (portable, AVX2, AVX-512) and loads the widest
the CPU has. Its AVX2 build rounds differently with the alignment of its work arrays, so
one problem solved twice in one process, or by ``run -j 1`` and ``-j 2``, gave answers
differing in the 11th digit (measured: 2 distinct bitwise solutions of one QP over 40
fresh solver objects; the portable build: 1). On the paper's 6-joint problems the portable
build is no slower (one update and solve: 60 µs against 72 µs, measured on this project's
2-core x86_64 machine). `portable_proxsuite` makes proxsuite load it, unless proxsuite was
imported before torqueopt or ``TORQUEOPT_PROXSUITE_SIMD=1`` asks for proxsuite's own
choice; `proxsuite_build` says which build was loaded (``metadata.json``).
"""

from __future__ import annotations

import os
import sys
import types

#: The environment variable that keeps proxsuite's own choice of build.
KEEP_SIMD = "TORQUEOPT_PROXSUITE_SIMD"


def portable_proxsuite() -> None:
    """Have proxsuite load its portable build when it is first imported.

    proxsuite picks its build by asking its ``instructionset`` module whether the CPU has
    AVX-512 and AVX2; a stand-in module answering "no" is put in its place. Nothing is
    done when proxsuite (or that module) is already imported, or `KEEP_SIMD` is set.
    """
    if os.environ.get(KEEP_SIMD):
        return
    if "proxsuite" in sys.modules or "proxsuite.instructionset" in sys.modules:
        if proxsuite_build() not in (None, "portable"):
            # Loaded before torqueopt with its own choice: the worker processes this one
            # starts (which import torqueopt first) load the same build, for the same numbers.
            os.environ[KEEP_SIMD] = "1"
        return
    shim = types.ModuleType(
        "proxsuite.instructionset", "torqueopt's stand-in: proxsuite's portable build"
    )
    shim.has_AVX512F = shim.has_AVX2 = lambda: False  # type: ignore[attr-defined]
    sys.modules["proxsuite.instructionset"] = shim


def proxsuite_build() -> str | None:
    """The build of proxsuite loaded in this process: ``portable``, ``avx2``, ``avx512``
    (the suffix of its module's name), or None when proxsuite is not installed."""
    try:
        import proxsuite
    except ImportError:
        return None
    module = getattr(getattr(proxsuite, "_submodule", None), "__name__", "")
    suffix = module.rsplit("_", 1)[-1] if module else ""
    return {"pywrap": "portable"}.get(suffix, suffix or "unknown")


__all__ = ["KEEP_SIMD", "portable_proxsuite", "proxsuite_build"]
