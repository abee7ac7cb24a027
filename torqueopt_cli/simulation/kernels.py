"""The loop's numba kernels: `formulas` compiled, and the fused steps of the compiled stepper.

Every function of `formulas` is compiled here from its own source (`compile_module`: the
same code object with these compiled functions as its globals), so the Python
stepper and the kernels run one formula each. `_fused_step` (an Euler step, with or without
the torque rows), `_rk4_stage` (one stage of a classical RK4 step, no rows) and
`_plant_solve` (the controller's half of a plant step) add the method's kernel to them.

A method's kernel (`CompiledStep.kernel`) is either the id of a built-in kernel of
`torqueopt_cli.methods.compiled.STEPS` or a numba-jitted function of a plug-in with the
same signature. A built-in has entries of its own (`loop_entries`): copies of the three
with its step bound in, compiled on first use and cached across processes, so a run
compiles only the methods it uses and worker processes compile different methods at once.
numba's on-disk cache cannot key a specialisation on a function passed as an argument
(the key holds the dispatcher object), so a plug-in's kernel goes through
`fused_step_any`/`rk4_stage_any` (the same source, compiled once per process).

Why an entry per method rather than one entry dispatching on the id: numba links a
callee's optimized module into each caller's and optimizes and emits the whole tree
again there, so every layer between the loop and the method's settled step cost the
compile of every method's tree once more (a dispatch layer, its overload, the rows
variants: ~40 % of a cold start). The thin layers left are inlined (``inline="always"``).

numba is imported with this module, i.e. only when a run uses a compiled stepper.
"""

from __future__ import annotations

import functools
import sys
import time
import types as _pytypes

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, overload

from torqueopt_cli.core.limits import ROW_CHECK_RTOL
from torqueopt_cli.methods.arrays import copy_into
from torqueopt_cli.methods.compiled import (  # sets up numba's cache first
    KERNEL_NAMES,
    STEPS,
    compile_module,
)
from torqueopt_cli.simulation import formulas
from torqueopt_cli.simulation.formulas import BOUNDED, DT, RCOND2


@intrinsic
def _clock_gettime(typingctx, clock, buf):
    """libc ``clock_gettime(clock, buf)`` from compiled code (buf: two int64, a timespec)."""
    sig = types.int32(types.int32, buf)

    def codegen(context, builder, signature, args):
        clock_value, array = args
        data = context.make_array(signature.args[1])(context, builder, array).data
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32), ir.IntType(8).as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        return builder.call(fn, [clock_value, builder.bitcast(data, ir.IntType(8).as_pointer())])

    return sig, codegen


#: perf_counter_ns reads CLOCK_MONOTONIC on Linux: stamps taken in a kernel and in Python
#: are then differences on one clock (checked below; elsewhere the kernels' stamps are 0
#: and the steppers time the kernel call from Python).
_CLOCK = np.int32(getattr(time, "CLOCK_MONOTONIC", 1))


if sys.platform.startswith(("linux", "darwin", "freebsd")):  # libc has clock_gettime

    @numba.njit(cache=True, nogil=True)
    def now_ns():
        """CLOCK_MONOTONIC in [ns], read from compiled code (0 if the call fails)."""
        buf = np.zeros(2, dtype=np.int64)
        if _clock_gettime(_CLOCK, buf) != 0:
            return 0
        return buf[0] * 1000000000 + buf[1]

else:  # no such symbol to link (a call to it would crash the process): no stamps

    @numba.njit(cache=True, nogil=True)
    def now_ns():
        """No clock from compiled code here: 0 (the steppers time the call from Python)."""
        return 0


def _shared_clock() -> bool:
    """Whether a kernel's stamps and ``time.perf_counter_ns`` read one clock."""
    if not sys.platform.startswith("linux"):
        return False
    now_ns()  # compiled (or loaded) before timing
    a = time.perf_counter_ns()
    b = now_ns()
    c = time.perf_counter_ns()
    return a <= b <= c


_compiled = compile_module(formulas, formulas.COMPILED)
SHARED_CLOCK = _shared_clock()
finite = _compiled.finite
rank_ratio = _compiled.rank_ratio
assemble = _compiled.assemble
prepare = _compiled.prepare
prepare_rows = _compiled.prepare_rows
euler_advance = _compiled.euler_advance
rk4_stage_state = _compiled.rk4_stage_state
rk4_combine = _compiled.rk4_combine
rk4_stage_row = _compiled.rk4_stage_row
record = _compiled.record
commit = _compiled.commit
commit_rows = _compiled.commit_rows
commit_state = _compiled.commit_state
torque_rows = _compiled.torque_rows
outside = _compiled.outside


def call_kernel(kernel, H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out,
                i_out):  # fmt: skip
    """The method's step kernel: in a built-in's entry (`loop_entries`) its step, bound at
    compile time; in the plug-ins' entries (``*_any``) the jitted function `kernel`."""
    raise NotImplementedError("compiled only")  # pragma: no cover


@overload(call_kernel)
def _call_kernel(kernel, H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out,
                 i_out):  # fmt: skip
    def by_function(kernel, H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd,
                    s_out, i_out):  # fmt: skip
        return kernel(H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out, i_out)

    return by_function


def call_rows_kernel(kernel, H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, T, params, state,
                     istate, qdd, s_out, i_out):  # fmt: skip
    """The method's step kernel with general rows: in a built-in's entry its rows step (or
    `_no_rows`); a plug-in's jitted function takes no rows (code 1: the step runs on its
    `solve`)."""
    raise NotImplementedError("compiled only")  # pragma: no cover


@overload(call_rows_kernel)
def _call_rows_kernel(kernel, H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, T, params, state,
                      istate, qdd, s_out, i_out):  # fmt: skip
    return _no_rows


def _call_step(kernel, H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out,
               i_out):  # fmt: skip
    """`call_kernel` of a built-in's entry: its step `STEP` (bound per entry; the id unused)."""
    return STEP(H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out, i_out)  # noqa: F821


def _call_rows_step(kernel, H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, T, params, state,
                    istate, qdd, s_out, i_out):  # fmt: skip
    """`call_rows_kernel` of a built-in's entry: its rows step `ROWS_STEP` (bound per entry)."""
    return ROWS_STEP(H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, T, params, state, istate, qdd,  # noqa: F821
                     s_out, i_out)  # fmt: skip


def _no_rows(kernel, H, b, J, R, rdd, lo, hi, bounded, rlo, rhi, T, params, state, istate, qdd,
             s_out, i_out):  # fmt: skip
    """`call_rows_kernel` of a built-in that takes no rows: code 1 (the step runs on `solve`)."""
    return 1, 0, 0.0


def _fused_step(kernel, k, X, HT, nle, J6, jd, pos, path, edges, scalars, tmax, params, state,
                istate, QDD, HH, BB, JJ, JD, POS, STATE, ITERS, RESID, stamps):  # fmt: skip
    """Euler step k from X[k] with the Pinocchio terms at X[k]; returns 0 (committed) or 1.

    Rank check and assembly (`formulas.prepare`), with torque limits their rows
    (`formulas.torque_rows`), the method's kernel, the finiteness checks (with rows: the
    gate's check of θ̈ against the rows and bounds, `formulas.outside`), the records and
    the update. Code 1: nothing committed, the step is redone by the Python stepper (which
    raises the precise failure, or accepts a θ̈ outside the rows of a feasible step).

    Args:
        kernel: The method's kernel (`CompiledStep.kernel`).
        k: Step index.
        X: States [θ; θ̇] (N, 2n); X[k + 1] is written.
        HT: Transpose view of H (H is symmetric), (n, n).
        nle: Bias torques b, (n,).
        J6: Frame Jacobian (6, n); its first m = 3 rows are the task's.
        jd: Drift J̇θ̇, (3,).
        pos: Tool-tip position, (3,).
        path: Desired position, velocity, acceleration per step, (N, 3, 3).
        edges: The constant parts of the bounds (see `formulas`), (EDGES, n).
        scalars: See `formulas`.
        tmax: Torque limits τmax [N·m] of the rows τ⁻ ≤ Hθ̈ + b ≤ τ⁺ handed to the kernel,
            (n,); empty (0,): no rows.
        params, state, istate: The method's `CompiledStep` arrays.
        QDD, HH, BB, JJ, JD, POS, STATE, ITERS, RESID: Records, row k written.
        stamps: Clock stamps (2,) in [ns] written: after assembly, after the method.
    """
    n = HT.shape[0]
    m = jd.shape[0]
    p = tmax.shape[0]
    rdd = np.empty(m)
    lo = np.empty(n)
    hi = np.empty(n)
    if not prepare(k, X, J6, jd, pos, path, edges, scalars, rdd, lo, hi):
        return 1
    rlo = np.empty(p)
    rhi = np.empty(p)
    torque_rows(tmax, nle, rlo, rhi)
    stamps[0] = now_ns()
    dt = scalars[DT]
    bounded = scalars[BOUNDED] != 0.0
    T = 0.0 if k == 0 else dt
    qdd = np.empty(n)
    s_out = np.empty(state.size)
    i_out = np.empty(istate.size, dtype=np.int64)
    if p:  # R = H: the torque rows
        code, iterations, residual = call_rows_kernel(
            kernel, HT, nle, J6[:m], HT, rdd, lo, hi, bounded, rlo, rhi, T, params, state,
            istate, qdd, s_out, i_out,
        )  # fmt: skip
    else:
        code, iterations, residual = call_kernel(
            kernel, HT, nle, J6[:m], rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out,
            i_out,
        )  # fmt: skip
    stamps[1] = now_ns()
    if code != 0:
        return 1
    if p:  # the gate's check (a θ̈ outside the rows: the Python step tells why, or accepts it)
        nb = n if bounded else 0
        if outside(HT, qdd, rlo, rhi, lo[:nb], hi[:nb], ROW_CHECK_RTOL):
            return 1
    if euler_advance(k, X, qdd, dt) != 0:  # the Python step redoes it (and rewrites X[k + 1])
        return 1
    record(k, HT, nle, J6[:m], jd, pos, qdd, QDD, HH, BB, JJ, JD, POS)
    commit_state(k, state, istate, s_out, i_out, STATE, p)
    ITERS[k] = iterations
    RESID[k] = residual
    return 0


def _rk4_stage(kernel, s, k, X, XS, HT, nle, J6, jd, pos, path, mid, edges, scalars, params,
               state, istate, ACC, CS, CI, QDD, HH, BB, JJ, JD, POS, STATE, ITERS,
               RESID, stamps):  # fmt: skip
    """Stage s (0–3) of the classical RK4 step k, as the Python stepper's; 0 or 1.

    Stage 0 is the committed evaluation at X[k] (rank check, records; the method's
    state after it goes to CS/CI); stages 1–3 evaluate the method from that state
    without committing, at the stage states XS[1..3] with the desired path at the
    half step (`mid`) and at t_{k+1}. After stage 3, X[k + 1] and the method's state
    are committed. At the last step only stage 0 runs and commits. Code 1: the step
    is redone on the Python path (nothing has been committed).

    Args:
        XS: Stage states (4, 2n); XS[0] is X[k] (written here), XS[s + 1] is written.
        ACC: Stage accelerations (4, n).
        CS, CI: The method's state after stage 0 (float and integer).
        stamps: As `fused_step`'s, written by stage 0.
        Others: as `fused_step`.
    """
    n = HT.shape[0]
    m = jd.shape[0]
    J = J6[:m]
    h = scalars[DT]
    if s == 0:
        copy_into(XS[0], X[k])
        rcond2 = scalars[RCOND2]
        if rcond2 > 0.0 and not rank_ratio(J, rcond2)[0]:
            return 1
    row, half, frac = rk4_stage_row(s, k)
    src = mid if half else path
    rdd = np.empty(m)
    lo = np.empty(n)
    hi = np.empty(n)
    if not assemble(XS[s], J, jd, src[row, 0] - pos, src[row, 1], src[row, 2], edges, scalars,
                    rdd, lo, hi):  # fmt: skip
        return 1  # contradicting bounds: the Python stepper says which
    if s == 0:
        stamps[0] = now_ns()
    qdd = ACC[s]
    if s == 0:
        T = 0.0 if k == 0 else h
        st, ist = state, istate
        s_out, i_out = CS, CI
    else:
        T = frac * h
        st, ist = CS, CI
        s_out = np.empty(CS.size)
        i_out = np.empty(CI.size, dtype=np.int64)
    code, iterations, residual = call_kernel(
        kernel, HT, nle, J, rdd, lo, hi, scalars[BOUNDED] != 0.0, T, params, st, ist, qdd,
        s_out, i_out,
    )  # fmt: skip
    if s == 0:
        stamps[1] = now_ns()
    if code != 0 or not finite(qdd):
        return 1
    if s == 0:
        record(k, HT, nle, J, jd, pos, qdd, QDD, HH, BB, JJ, JD, POS)
        ITERS[k] = iterations
        RESID[k] = residual
        if k < X.shape[0] - 1:
            rk4_stage_state(0, XS, ACC, h)
            return 0
    elif s < 3:
        rk4_stage_state(s, XS, ACC, h)
        return 0
    else:
        out = np.empty(2 * n)
        if not rk4_combine(XS, ACC, h, out):
            return 1
        copy_into(X[k + 1], out)
    commit_state(k, state, istate, CS, CI, STATE, 0)  # the method's state after stage 0
    return 0


def _plant_solve(kernel, k, x, HT, nle, J6, jd, pos, path, edges, scalars, tmax, params, state,
                istate, qdd, tau, s_out, i_out, stamps):  # fmt: skip
    """The controller's half of a plant step k (`plant_step.CompiledPlantStepper`): rank check
    and assembly at the measured state x, the method's kernel (a built-in id; with torque
    rows as in `fused_step`), then the command τ = Ĥθ̈ + b̂ into `tau`; (code, iterations,
    residual), code 0 or 1 (nothing committed: the Python stepper redoes the step).

    Args:
        x: The measured state [θ; θ̇] (2n,) whose robot terms HT, nle, J6, jd, pos are.
        qdd, tau, s_out, i_out: Outputs: the method's θ̈, the command and its state after.
        Others: as `fused_step`'s.
    """
    n = HT.shape[0]
    m = jd.shape[0]
    p = tmax.shape[0]
    J = J6[:m]
    rcond2 = scalars[RCOND2]
    if rcond2 > 0.0 and not rank_ratio(J, rcond2)[0]:
        return 1, 0, 0.0
    rdd = np.empty(m)
    lo = np.empty(n)
    hi = np.empty(n)
    if not assemble(x, J, jd, path[k, 0] - pos, path[k, 1], path[k, 2], edges, scalars, rdd,
                    lo, hi):  # fmt: skip
        return 1, 0, 0.0
    rlo = np.empty(p)
    rhi = np.empty(p)
    torque_rows(tmax, nle, rlo, rhi)
    stamps[0] = now_ns()
    bounded = scalars[BOUNDED] != 0.0
    T = 0.0 if k == 0 else scalars[DT]
    if p:
        code, iterations, residual = call_rows_kernel(
            kernel, HT, nle, J, HT, rdd, lo, hi, bounded, rlo, rhi, T, params, state, istate,
            qdd, s_out, i_out,
        )  # fmt: skip
    else:
        code, iterations, residual = call_kernel(
            kernel, HT, nle, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out, i_out
        )
    stamps[1] = now_ns()
    if code != 0 or not finite(qdd):
        return 1, 0, 0.0
    if p:
        nb = n if bounded else 0
        if outside(HT, qdd, rlo, rhi, lo[:nb], hi[:nb], ROW_CHECK_RTOL):
            return 1, 0, 0.0
    for i in range(n):
        s = nle[i]
        for j in range(n):
            s += HT[j, i] * qdd[j]  # H symmetric: Hᵢⱼ = HTⱼᵢ
        tau[i] = s
    return 0, iterations, residual


@numba.njit(cache=True, nogil=True)
def plant_commit(k, X, HT, nle, J6, jd, pos, qdd, tau, applied, acc, dt, solve_ns, iterations,
                 residual, state, istate, s_out, i_out, unrecorded, QDD, HH, BB, JJ, JD, POS, TAU,
                 TAU_APPLIED, QDD_PLANT, SOLVE, ITERS, RESID, STATE):  # fmt: skip
    """The records and the Euler update of a plant step k with the plant's θ̈ `acc`, and the
    method's state after it committed; 0, or a code of `euler_advance` (nothing written)."""
    code = euler_advance(k, X, acc, dt)
    if code != 0:
        return code
    record(k, HT, nle, J6[: jd.shape[0]], jd, pos, qdd, QDD, HH, BB, JJ, JD, POS)
    copy_into(TAU[k], tau)
    copy_into(TAU_APPLIED[k], applied)
    copy_into(QDD_PLANT[k], acc)
    SOLVE[k] = solve_ns
    ITERS[k] = iterations
    RESID[k] = residual
    commit_state(k, state, istate, s_out, i_out, STATE, unrecorded)
    return 0


def _bind(fn, name: str, jit, **names):
    """`jit` of a copy of `fn` (its own code object) whose globals are this module's with
    `names` bound: one source, an entry per method. `name` is the copy's qualified name,
    which names its file in numba's cache (copies of one function must not share it)."""
    scope = dict(globals())
    scope.update(names)
    clone = _pytypes.FunctionType(fn.__code__, scope, name, fn.__defaults__, fn.__closure__)
    clone.__qualname__, clone.__doc__, clone.__module__ = name, fn.__doc__, __name__
    return jit(clone)


_cached = numba.njit(cache=True, nogil=True)
_inline = numba.njit(cache=True, nogil=True, inline="always")
_no_rows_inline = _inline(_no_rows)


def _unknown(kernel, H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out,
             i_out):  # fmt: skip
    """`call_kernel` for an id no built-in kernel has: code 1 (the step runs on `solve`)."""
    return 1, 0, 0.0


_unknown_inline = _inline(_unknown)


def loop_entries(kind: int) -> _pytypes.SimpleNamespace:
    """The compiled loop's entries for the built-in kernel `kind` (an id of
    `methods.compiled.STEPS`): ``fused`` (`_fused_step`), ``rk4`` (`_rk4_stage`) and ``plant``
    (`_plant_solve`), each with the method's step inlined in place of `call_kernel` (and its
    rows step, or `_no_rows`, of `call_rows_kernel`).

    An entry per method, not one for every method: a run compiles only the kernels of the
    methods it uses, and workers compile different methods' at once. Each is compiled on its
    first call and cached on disk (see `runtime.kernel_cache`). An id no built-in kernel has
    gets entries whose every step falls back to the method's `solve`.
    """
    return _entries(kind if kind in STEPS else None)


@functools.cache
def _entries(kind: int | None) -> _pytypes.SimpleNamespace:
    if kind is not None:
        (step, rows), tag = STEPS[kind], KERNEL_NAMES[kind]
        call = _bind(_call_step, f"_call_step_{tag}", _inline, STEP=step)
    else:  # an id no built-in has: every step falls back to the method's `solve`
        call, rows, tag = _unknown_inline, None, "unknown"
    bound = {
        "call_kernel": call,
        "call_rows_kernel": (
            _no_rows_inline if rows is None
            else _bind(_call_rows_step, f"_call_rows_step_{tag}", _inline, ROWS_STEP=rows)
        ),
    }  # fmt: skip
    return _pytypes.SimpleNamespace(
        fused=_bind(_fused_step, f"fused_step_{tag}", _cached, **bound),
        rk4=_bind(_rk4_stage, f"rk4_stage_{tag}", _cached, **bound),
        plant=_bind(_plant_solve, f"plant_solve_{tag}", _cached, **bound),
    )


#: For a plug-in's jitted kernel (an argument): compiled in each process (see the module
#: docstring).
fused_step_any = numba.njit(nogil=True)(_fused_step)
rk4_stage_any = numba.njit(nogil=True)(_rk4_stage)
