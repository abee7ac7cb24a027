"""numba kernels of the methods' compiled steps (imported only when a run uses them).

Each step kernel has the signature

    kernel(H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, state_out, istate_out)
        -> (code, iterations, residual)

and an id (`base.CompiledStep.kernel` holds it); `STEPS` maps each id to its step
(and its step with general rows), and the simulation's compiled loop has entries of its
own per id with that step bound in (`simulation.kernels.loop_entries`), so that a run
compiles only the kernels of the methods it uses. `method_step(id, ...)` calls one from
Python.

It writes θ̈ into `qdd` and the state after the step into `state_out`/`istate_out`
(never into `state`/`istate`, so that a step the caller rejects leaves the method
as it was). ``code`` is `OK` or `FALLBACK`: the step must be redone on the
method's Python path, which also raises the precise `StepFailure`.

The dual network's `solve` calls `dual_network_rows_step` (the same step with the general
rows R, rlo, rhi after J and `bounded`); `dual_network_step`, the loop's kernel, is it
with no rows (p = 0). With rows (the torque limits) the compiled loop calls the rows step
(H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, T, …) instead, for a method whose
`CompiledStep.rows` says its kernel takes them (the two dual networks).

The formulas are those of the Python paths: `closed_form.EqualityQP` (the same KKT
system), and the dual network's, which are written once (`dual_network_kernel`) and
compiled here by `compile_module`; the tests compare the two paths.
"""

from __future__ import annotations

import math
import types as _pytypes

import numba
import numpy as np
from numba.extending import overload

from torqueopt_cli.methods import (
    dual_network_kernel,
    lvi_pdnn_kernel,
    simplified_dual_network_kernel,
)
from torqueopt_cli.methods.arrays import copy_into
from torqueopt_cli.methods.base import (  # the kernel ids of `method_step`
    DUAL_NETWORK,
    LVI_PDNN,
    NULL_SPACE,
    PSEUDOINVERSE,
    SIMPLIFIED_DUAL_NETWORK,
)
from torqueopt_cli.methods.closed_form import RCOND_SINGULAR
from torqueopt_cli.runtime import kernel_cache

kernel_cache.prepare()  # before the first kernel: its cache folder, found by its sources


@overload(copy_into, jit_options={"cache": True, "nogil": True})
def _copy_into(dst, src):
    """`arrays.copy_into` compiled: a loop over equal shapes, a plain error otherwise."""
    if dst.ndim == 1 and src.ndim == 1:

        def copy_1d(dst, src):
            if dst.shape[0] != src.shape[0]:
                raise ValueError("copy_into: the arrays' shapes differ")
            for i in range(dst.shape[0]):
                dst[i] = src[i]

        return copy_1d
    if dst.ndim == 2 and src.ndim == 2:

        def copy_2d(dst, src):
            if dst.shape[0] != src.shape[0] or dst.shape[1] != src.shape[1]:
                raise ValueError("copy_into: the arrays' shapes differ")
            for i in range(dst.shape[0]):
                for j in range(dst.shape[1]):
                    dst[i, j] = src[i, j]

        return copy_2d
    return None


OK, FALLBACK = 0, 1

_jit = numba.njit(cache=True, nogil=True)
#: For the thin steps (a call of the settled step and a check): numba inlines them into their
#: caller's IR, so that they add no library of their own to compile (numba links and optimizes
#: a callee's whole tree again into every caller's library: each layer costs the tree again).
_thin = numba.njit(cache=True, nogil=True, inline="always")


def compile_module(module, names, inline=(), reuse=None) -> _pytypes.SimpleNamespace:
    """njit-compiled copies of `module`'s functions `names` that call each other's copies.

    Each copy is the function's own code object with a shared globals dict in which the
    names are the compiled copies, so one source runs both as Python and compiled. The
    names in `inline` are inlined into their compiled callers (numba's
    ``inline="always"``): for a function with one caller and no Python one, so that it is
    compiled once, in its caller, and not as a library of its own whose whole tree numba
    optimizes again in the caller's. A name whose function is one of `reuse`'s (an earlier
    `compile_module`'s namespace, of the module it was imported from) takes that compiled
    copy instead of compiling its own: one library, one cache file.
    """
    scope = dict(vars(module))
    for name in names:
        fn = getattr(module, name)
        shared = getattr(reuse, name, None)
        if shared is not None and shared.py_func.__code__ is fn.__code__:
            scope[name] = shared
            continue
        clone = _pytypes.FunctionType(fn.__code__, scope, name, fn.__defaults__, fn.__closure__)
        clone.__qualname__, clone.__doc__ = fn.__qualname__, fn.__doc__
        clone.__module__ = module.__name__
        scope[name] = (_thin if name in inline else _jit)(clone)
    return _pytypes.SimpleNamespace(**{name: scope[name] for name in names})


#: The dual network's formulas (`dual_network_kernel`), compiled.
network = compile_module(dual_network_kernel, dual_network_kernel.COMPILED)
_settled_step = network.settled_step  # a global numba can resolve
_NET_OK = dual_network_kernel.OK
#: The LVI-PDNN's settled step (`lvi_pdnn_kernel`), compiled.
lvi = compile_module(lvi_pdnn_kernel, lvi_pdnn_kernel.COMPILED, lvi_pdnn_kernel.INLINED)
_lvi_settled = lvi.settled_step
_LVI_OK = lvi_pdnn_kernel.OK
#: The simplified dual network's settled step (`simplified_dual_network_kernel`), compiled.
simplified = compile_module(
    simplified_dual_network_kernel, simplified_dual_network_kernel.COMPILED, reuse=network
)
_sdnn_settled = simplified.settled_step


@_jit
def kkt_solve(Q, c, J, r, x_out) -> bool:
    """min ½xᵀQx + cᵀx s.t. Jx = r by LU with partial pivoting of the KKT matrix.

    The same system, pivoting and singularity estimate (min |u_ii| / max |u_ii| against
    `RCOND_SINGULAR`) as LAPACK ``dgesv`` in `closed_form.EqualityQP`. False: singular.
    """
    n = Q.shape[0]
    m = J.shape[0]
    s = n + m
    K = np.zeros((s, s))
    x = np.empty(s)
    for i in range(n):
        for j in range(n):
            K[i, j] = Q[i, j]
        for j in range(m):
            K[i, n + j] = J[j, i]
            K[n + j, i] = J[j, i]
        x[i] = -c[i]
    for j in range(m):
        x[n + j] = r[j]
    for col in range(s):
        piv = col
        best = abs(K[col, col])
        for i in range(col + 1, s):
            if abs(K[i, col]) > best:
                best = abs(K[i, col])
                piv = i
        if not best > 0.0:  # also NaN
            return False
        if piv != col:
            for j in range(s):
                K[col, j], K[piv, j] = K[piv, j], K[col, j]
            x[col], x[piv] = x[piv], x[col]
        inv = 1.0 / K[col, col]
        for i in range(col + 1, s):
            f = K[i, col] * inv
            if f != 0.0:
                for j in range(col + 1, s):
                    K[i, j] -= f * K[col, j]
                x[i] -= f * x[col]
    lo = math.inf
    hi = 0.0
    for i in range(s):
        d = abs(K[i, i])
        lo = min(lo, d)
        hi = max(hi, d)
    if not lo >= RCOND_SINGULAR * hi:
        return False
    for i in range(s - 1, -1, -1):
        acc = x[i]
        for j in range(i + 1, s):
            acc -= K[i, j] * x[j]
        x[i] = acc / K[i, i]
    for i in range(n):
        x_out[i] = x[i]
    return True


@_thin
def pseudoinverse_step(H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out, i_out):
    """Inertia-weighted pseudoinverse: min ½θ̈ᵀHθ̈ + bᵀθ̈ s.t. Jθ̈ = r̈_d."""
    return (OK if kkt_solve(H, b, J, rdd, qdd) else FALLBACK), 0, 0.0


@_jit
def null_space_step(H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out, i_out):
    """Torque-norm optimum: min ½‖W(Hθ̈ + b)‖² s.t. Jθ̈ = r̈_d, W = diag(params)."""
    n = H.shape[0]
    WH = np.empty((n, n))
    Wb = np.empty(n)
    for i in range(n):
        for j in range(n):
            WH[i, j] = params[i] * H[i, j]
        Wb[i] = params[i] * b[i]
    Q = WH.T @ WH
    c = WH.T @ Wb
    return (OK if kkt_solve(Q, c, J, rdd, qdd) else FALLBACK), 0, 0.0


@_thin
def dual_network_rows_step(H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, T, params, state, istate,
                           qdd, s_out, i_out):  # fmt: skip
    """The dual network's settled step with general rows rlo ≤ Rθ̈ ≤ rhi (R (p, n), p ≥ 0).

    params = (c, tol, null_rtol); T is dt in [s]; istate = [has a pattern, pattern];
    state, s_out (m + n + p,), istate, i_out (m + n + p + 1,).
    """
    code, residual, pieces = _settled_step(
        H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, state, istate[1:], istate[0] != 0,
        T / params[0], params[1], params[2], s_out, i_out[1:], qdd,
    )  # fmt: skip
    if code != _NET_OK or not math.isfinite(residual):
        return FALLBACK, 0, 0.0
    i_out[0] = 1
    return OK, pieces, residual


@_thin
def dual_network_step(H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out, i_out):
    """The dual network's settled step without general rows (the loop's kernel signature).

    `dual_network_rows_step` with p = 0; state (m + n,), istate (m + n + 1,).
    """
    n = H.shape[0]
    no_rows = np.empty((0, n))
    no_bounds = np.empty(0)
    return dual_network_rows_step(
        H, b, J, no_rows, rdd, lo, hi, bounded, no_bounds, no_bounds, T, params, state, istate,
        qdd, s_out, i_out,
    )  # fmt: skip


@_thin
def lvi_pdnn_step(H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out, i_out):
    """The LVI-PDNN's settled step without general rows (the loop's kernel signature).

    W = H, q = b; params = (γ, tol, ϖ); T is dt in [s]; state = u = [x; λ] (n + m,),
    istate = [has a pattern (2: the first call of a warm start), pattern] (n + m + 1,).
    """
    n = H.shape[0]
    if istate[0] == 2:  # the first call of a warm start: the flow to equilibrium is Python's
        return FALLBACK, 0, 0.0
    code, residual, pieces = _lvi_settled(
        H, b, J, np.empty((0, n)), np.empty(0), rdd, lo, hi, bounded, params[2], state,
        istate[1:], istate[0] != 0, T * params[0], params[1], s_out, i_out[1:], qdd,
    )  # fmt: skip
    if code != _LVI_OK:
        return FALLBACK, 0, 0.0
    i_out[0] = 1
    return OK, pieces, residual


@_thin
def simplified_dual_network_rows_step(H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, T, params,
                                      state, istate, qdd, s_out, i_out):  # fmt: skip
    """The simplified dual network's settled step with general rows rlo ≤ Rθ̈ ≤ rhi (p ≥ 0).

    W = H, q = b; params = (ε, tol, null_rtol); T is dt in [s]; state = u (n + p,), istate =
    [has a pattern (2: the first call of a warm start), pattern] (n + p + 1,).
    """
    if istate[0] == 2:  # the first call of a warm start: the flow to equilibrium is Python's
        return FALLBACK, 0, 0.0
    code, residual, pieces = _sdnn_settled(
        H, b, J, R, lo, hi, bounded, rlo, rhi, rdd, state, istate[1:], istate[0] != 0,
        T / params[0], params[1], params[2], s_out, i_out[1:], qdd,
    )  # fmt: skip
    if code != _NET_OK or not math.isfinite(residual):
        return FALLBACK, 0, 0.0
    i_out[0] = 1
    return OK, pieces, residual


@_thin
def simplified_dual_network_step(H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd,
                                 s_out, i_out):  # fmt: skip
    """The simplified dual network's settled step without general rows (the loop's kernel):
    `simplified_dual_network_rows_step` with p = 0; state (n,), istate (n + 1,)."""
    n = H.shape[0]
    no_bounds = np.empty(0)
    return simplified_dual_network_rows_step(
        H, b, J, np.empty((0, n)), rdd, lo, hi, bounded, no_bounds, no_bounds, T, params, state,
        istate, qdd, s_out, i_out,
    )  # fmt: skip


#: The built-in kernels' names (in the names of their loop entries and cache files).
KERNEL_NAMES = {
    PSEUDOINVERSE: "pseudoinverse",
    NULL_SPACE: "null_space",
    DUAL_NETWORK: "dual_network",
    LVI_PDNN: "lvi_pdnn",
    SIMPLIFIED_DUAL_NETWORK: "simplified_dual_network",
}

#: The built-in step kernels by id: (the step, the step with general rows or None). The
#: compiled loop has an entry of its own per id (`simulation.kernels.loop_entries`), compiled
#: only for the methods a run uses.
STEPS = {
    PSEUDOINVERSE: (pseudoinverse_step, None),
    NULL_SPACE: (null_space_step, None),
    DUAL_NETWORK: (dual_network_step, dual_network_rows_step),
    LVI_PDNN: (lvi_pdnn_step, None),
    SIMPLIFIED_DUAL_NETWORK: (simplified_dual_network_step, simplified_dual_network_rows_step),
}


def method_step(kind, H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out, i_out):
    """The step kernel with id `kind`, called from Python (`FALLBACK` for an unknown id)."""
    step = STEPS.get(int(kind), (None, None))[0]
    if step is None:
        return FALLBACK, 0, 0.0
    return step(H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out, i_out)


def method_rows_step(kind, H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, T, params, state, istate,
                     qdd, s_out, i_out):  # fmt: skip
    """The step kernel with id `kind` for a problem with general rows rlo ≤ Rθ̈ ≤ rhi, called
    from Python; `FALLBACK` for a kernel that takes no rows (`CompiledStep.rows`)."""
    rows = STEPS.get(int(kind), (None, None))[1]
    if rows is None:
        return FALLBACK, 0, 0.0
    return rows(H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, T, params, state, istate, qdd, s_out,
                i_out)  # fmt: skip
