"""An array helper shared by the Python formulas and their numba-compiled copies."""

from __future__ import annotations


def copy_into(dst, src) -> None:
    """dst[...] = src, for two arrays of one shape (1-D or 2-D).

    In Python, numpy's assignment. Compiled, a loop (`methods.compiled` registers it with
    numba) that raises a plain ValueError when the shapes differ: numba's own slice
    assignment formats both shapes into its message, and that string machinery costs
    ~4 CPU-s of compile in every process that compiles a kernel with one (issue #25).
    """
    dst[...] = src
