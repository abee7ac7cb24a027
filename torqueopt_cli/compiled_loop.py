"""The simulation's compiled step: everything of one Euler step but the Pinocchio pass.

For a method with a `torqueopt_cli.methods.base.CompiledStep`, `simulation.simulate` runs each
step as the Pinocchio calls (from Python) plus one call of `fused_step`: rank
check, assembly of the step's QP (SPEC §1 with the bounds (8)), the method's
kernel, the finiteness checks, the records and the Euler update, the same
formulas as the Python step. Any step it does not accept (code 1: singular
Jacobian, the method's fallback, a non-finite value) is redone by the Python
step, which raises the precise failure; nothing of it is committed here.

For any other method (the QP backends) the step is `prepare` (rank check and
assembly), the method's `solve` from Python, and `commit` (checks, records and
the Euler update).

numba is imported with this module, i.e. only when a run uses the compiled loop.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .methods.compiled import method_step
from .simulation import NONFINITE_QDD, NONFINITE_STATE

#: Layout of the `scalars` argument.
KP, KD, MU, RCOND2, DT, BOUNDED = range(6)


@numba.njit(cache=True, nogil=True)
def _rank_ok(J, rcond2):
    """σ_min/σ_max of J (3 rows) at least √rcond2, as `simulation.check_rank`."""
    g = J @ J.T
    tr = g[0, 0] + g[1, 1] + g[2, 2]
    det = (
        g[0, 0] * (g[1, 1] * g[2, 2] - g[1, 2] * g[1, 2])
        - g[0, 1] * (g[0, 1] * g[2, 2] - g[1, 2] * g[0, 2])
        + g[0, 2] * (g[0, 1] * g[1, 2] - g[1, 1] * g[0, 2])
    )
    if det >= rcond2 * tr * tr * tr and tr > 0.0:
        return True
    w = np.linalg.eigvalsh(g)
    return w[0] >= rcond2 * w[-1] and w[-1] > 0.0


@numba.njit(cache=True, nogil=True)
def _assemble(k, xk, J, jd, pos, path, edges, scalars, rdd, lo, hi):
    """r̈_d = r̈_desired − J̇θ̇ (+ feedback) and ξ± = μe± − μθ, as `simulation.simulate`."""
    n = lo.shape[0]
    m = rdd.shape[0]
    kp, kd = scalars[KP], scalars[KD]
    for i in range(m):
        rdd[i] = path[k, 2, i] - jd[i]
    if kp != 0.0 or kd != 0.0:
        v = J @ xk[n:]
        for i in range(m):
            rdd[i] = (rdd[i] + kp * (path[k, 0, i] - pos[i])) + kd * (path[k, 1, i] - v[i])
    if scalars[BOUNDED] != 0.0:
        mu = scalars[MU]
        for i in range(n):
            mq = mu * xk[i]
            lo[i] = edges[0, i] - mq
            hi[i] = edges[1, i] - mq


@numba.njit(cache=True, nogil=True)
def _finite(v):
    """Whether every entry of a vector is finite (its sum of squares is)."""
    total = 0.0
    for i in range(v.shape[0]):
        total += v[i] * v[i]
    return math.isfinite(total)


@numba.njit(cache=True, nogil=True)
def _commit_state(k, state, istate, s_out, i_out, STATE):
    """The method's state after step k becomes its committed state, and its record."""
    state[:] = s_out
    istate[:] = i_out
    if STATE.shape[1]:
        STATE[k, : state.size] = state


@numba.njit(cache=True, nogil=True)
def _advance(k, X, qdd, dt):
    """0 and X[k + 1] from Euler; `NONFINITE_QDD` or `NONFINITE_STATE` when not finite."""
    n = qdd.shape[0]
    if not _finite(qdd):
        return NONFINITE_QDD
    if k == X.shape[0] - 1:
        return 0
    xk = X[k]
    xn = np.empty(2 * n)
    half = 0.5 * dt * dt
    total = 0.0
    for i in range(n):
        xn[i] = xk[i] + dt * xk[n + i] + half * qdd[i]
        xn[n + i] = xk[n + i] + dt * qdd[i]
        total += xn[i] * xn[i] + xn[n + i] * xn[n + i]
    X[k + 1] = xn
    return 0 if math.isfinite(total) else NONFINITE_STATE


@numba.njit(cache=True, nogil=True)
def _record(k, HT, nle, J, jd, pos, qdd, QDD, HH, BB, JJ, JD, POS):
    QDD[k] = qdd
    HH[k] = HT
    BB[k] = nle
    JJ[k] = J
    JD[k] = jd
    POS[k] = pos


@numba.njit(cache=True, nogil=True)
def fused_step(kernel, k, X, HT, nle, J6, jd, pos, path, edges, scalars, params, state, istate,
               QDD, HH, BB, JJ, JD, POS, STATE, ITERS, RESID):  # fmt: skip
    """Step k from X[k] with the Pinocchio terms at X[k]; returns 0 (committed) or 1.

    Args:
        kernel: The method's kernel id (`torqueopt_cli.methods.compiled.method_step`).
        k: Step index.
        X: States [θ; θ̇] (N, 2n); X[k + 1] is written.
        HT: Transpose view of H (H is symmetric), (n, n).
        nle: Bias torques b, (n,).
        J6: Frame Jacobian (6, n); its first m = 3 rows are the task's.
        jd: Drift J̇θ̇, (3,).
        pos: Tool-tip position, (3,).
        path: Desired position, velocity, acceleration per step, (N, 3, 3).
        edges: μe⁻ and μe⁺ (critical-area edges times μ), (2, n).
        scalars: kp, kd, μ, rcond², dt, bounded (see the module constants).
        params, state, istate: The method's `CompiledStep` arrays.
        QDD, HH, BB, JJ, JD, POS, STATE, ITERS, RESID: Records, row k written.
    """
    n = HT.shape[0]
    m = jd.shape[0]
    J = J6[:m]
    rcond2 = scalars[RCOND2]
    if rcond2 > 0.0 and not _rank_ok(J, rcond2):
        return 1
    rdd = np.empty(m)
    lo = np.empty(n)
    hi = np.empty(n)
    _assemble(k, X[k], J, jd, pos, path, edges, scalars, rdd, lo, hi)
    dt = scalars[DT]
    qdd = np.empty(n)
    s_out = np.empty(state.size)
    i_out = np.empty(istate.size, dtype=np.int64)
    code, iterations, residual = method_step(
        kernel, HT, nle, J, rdd, lo, hi, scalars[BOUNDED] != 0.0, 0.0 if k == 0 else dt, params,
        state, istate, qdd, s_out, i_out,
    )  # fmt: skip
    if code != 0:
        return 1
    if _advance(k, X, qdd, dt) != 0:  # the Python step redoes it (and rewrites X[k + 1])
        return 1
    _record(k, HT, nle, J, jd, pos, qdd, QDD, HH, BB, JJ, JD, POS)
    _commit_state(k, state, istate, s_out, i_out, STATE)
    ITERS[k] = iterations
    RESID[k] = residual
    return 0


@numba.njit(cache=True, nogil=True)
def prepare(k, X, J6, jd, pos, path, edges, scalars, rdd, lo, hi):
    """Rank check and assembly of step k into r̈_d, ξ⁻, ξ⁺; False: singular Jacobian."""
    J = J6[: jd.shape[0]]
    rcond2 = scalars[RCOND2]
    if rcond2 > 0.0 and not _rank_ok(J, rcond2):
        return False
    _assemble(k, X[k], J, jd, pos, path, edges, scalars, rdd, lo, hi)
    return True


@numba.njit(cache=True, nogil=True)
def commit(k, X, HT, nle, J6, jd, pos, qdd, dt, QDD, HH, BB, JJ, JD, POS):
    """Records and Euler update of step k with the method's θ̈: the code of `_advance`."""
    J = J6[: jd.shape[0]]
    code = _advance(k, X, qdd, dt)
    if code != NONFINITE_QDD:
        _record(k, HT, nle, J, jd, pos, qdd, QDD, HH, BB, JJ, JD, POS)
    return code


@numba.njit(cache=True, nogil=True)
def rk4_stage(kernel, s, k, X, XS, HT, nle, J6, jd, pos, path, mid, edges, scalars, params,
              state, istate, ACC, CS, CI, QDD, HH, BB, JJ, JD, POS, STATE, ITERS,
              RESID):  # fmt: skip
    """Stage s (0–3) of the classical RK4 step k, as `simulation._rk4_step`; 0 or 1.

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
        Others: as `fused_step`.
    """
    n = HT.shape[0]
    m = jd.shape[0]
    J = J6[:m]
    dt = scalars[DT]
    h = dt
    if s == 0:
        XS[0] = X[k]
        rcond2 = scalars[RCOND2]
        if rcond2 > 0.0 and not _rank_ok(J, rcond2):
            return 1
    xs = XS[s]
    row = k if s == 0 else (k + 1 if s == 3 else k)
    src = path if s == 0 or s == 3 else mid
    rdd = np.empty(m)
    lo = np.empty(n)
    hi = np.empty(n)
    _assemble(row, xs, J, jd, pos, src, edges, scalars, rdd, lo, hi)
    qdd = ACC[s]
    if s == 0:
        T = 0.0 if k == 0 else dt
        st, ist = state, istate
        s_out, i_out = CS, CI
    else:
        T = 0.5 * h if s < 3 else h
        st, ist = CS, CI
        s_out = np.empty(CS.size)
        i_out = np.empty(CI.size, dtype=np.int64)
    code, iterations, residual = method_step(
        kernel, HT, nle, J, rdd, lo, hi, scalars[BOUNDED] != 0.0, T, params, st, ist, qdd,
        s_out, i_out,
    )  # fmt: skip
    if code != 0 or not _finite(qdd):
        return 1
    last = k == X.shape[0] - 1
    if s == 0:
        _record(k, HT, nle, J, jd, pos, qdd, QDD, HH, BB, JJ, JD, POS)
        ITERS[k] = iterations
        RESID[k] = residual
        if not last:
            x0 = XS[0]
            xn = XS[1]
            for i in range(n):
                xn[i] = x0[i] + 0.5 * h * x0[n + i]
                xn[n + i] = x0[n + i] + 0.5 * h * qdd[i]
            return 0
    elif s < 3:
        x0 = XS[0]
        prev = XS[s]  # its velocity is k_{s+1}q
        xn = XS[s + 1]
        f = 0.5 * h if s == 1 else h
        for i in range(n):
            xn[i] = x0[i] + f * prev[n + i]
            xn[n + i] = x0[n + i] + f * qdd[i]
        return 0
    else:
        x0 = XS[0]
        out = np.empty(2 * n)
        total = 0.0
        for i in range(n):
            k1q = x0[n + i]
            k2q = XS[1, n + i]
            k3q = XS[2, n + i]
            k4q = XS[3, n + i]
            out[i] = x0[i] + h / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
            out[n + i] = x0[n + i] + h / 6.0 * (
                ACC[0, i] + 2 * ACC[1, i] + 2 * ACC[2, i] + ACC[3, i]
            )
            total += out[i] * out[i] + out[n + i] * out[n + i]
        if not math.isfinite(total):
            return 1
        X[k + 1] = out
    _commit_state(k, state, istate, CS, CI, STATE)  # the method's state after stage 0
    return 0
