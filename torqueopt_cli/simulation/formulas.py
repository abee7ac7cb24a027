"""The loop's formulas, written once as numba-compatible plain Python.

The Python stepper calls these functions directly; `kernels` compiles the same
functions with numba for the hybrid and compiled steppers (one source, two
executions; the tests compare the two). Nothing here imports numba.

Array conventions: X[k] = [θ; θ̇] at t_k, shape (N, 2n); ``path[k]`` the desired task
position, velocity and acceleration at t_k, shape (N, 3, m); ``edges`` the constant parts
of the bounds (`EDGES` rows, below), shape (EDGES, n); ``scalars`` indexed by the constants
below.
"""

from __future__ import annotations

import math

import numpy as np

from torqueopt_cli.core.limits import VIABILITY_RTOL
from torqueopt_cli.methods.arrays import copy_into

#: Layout of the `scalars` argument (KAPPA: κ of the velocity bounds, 0 when off; LAW: 0 the
#: paper's position law (8), 1 the viability bounds, `joint_viability`).
KP, KD, MU, RCOND2, DT, BOUNDED, KAPPA, LAW = range(8)
SCALARS = 8
#: Rows of the `edges` argument, shape (EDGES, n): μe⁻, μe⁺ of the position law (8);
#: −κθ̇max, κθ̇max of the velocity limits (with LAW = 1: −θ̇max, θ̇max, the bound being
#: (±θ̇max − θ̇)/dt); −θ̈max, θ̈max of the acceleration limits (∓∞ for a family that is off);
#: with LAW = 1, θ⁻, θ⁺ (the physical position limits) and θ̈max (the braking capability).
EDGES = 9
#: Rows of `edges` read by the viability law.
Q_MIN, Q_MAX, BRAKE = 6, 7, 8
#: Codes of a step whose θ̈ or next state is not finite.
NONFINITE_QDD, NONFINITE_STATE = 2, 3
#: Code of `commit` for a θ̈ outside the step's rows or bounds (nothing written).
OUTSIDE = 4


def finite(v):
    """Whether every entry of a 1-D array is finite (entry by entry, as the method gate
    checks: a huge but finite value is finite)."""
    for i in range(v.shape[0]):
        if not math.isfinite(v[i]):
            return False
    return True


def rank_ratio(J, rcond2):
    """(ok, σ_min/σ_max) of J: ok when σ_min/σ_max ≥ √rcond2.

    For 3 rows a sufficient test first: λ_max ≤ tr and det ≤ λ_min λ_max² of JJᵀ give
    λ_min/λ_max ≥ det/tr³ (rounding in det is ~1e-16·tr³, far below rcond2·tr³); it
    settles almost every step without an eigenvalue problem (the ratio is then
    reported as 1, unmeasured). Otherwise the eigenvalues of JJᵀ.
    """
    g = J @ J.T
    if not math.isfinite(np.sum(g)):
        return False, 0.0
    if g.shape[0] == 3:
        tr = g[0, 0] + g[1, 1] + g[2, 2]
        det = (
            g[0, 0] * (g[1, 1] * g[2, 2] - g[1, 2] * g[1, 2])
            - g[0, 1] * (g[0, 1] * g[2, 2] - g[1, 2] * g[0, 2])
            + g[0, 2] * (g[0, 1] * g[1, 2] - g[1, 1] * g[0, 2])
        )
        if det >= rcond2 * tr * tr * tr and tr > 0.0:  # NaN fails
            return True, 1.0
    w = np.linalg.eigvalsh(g)
    lo, hi = w[0], w[-1]
    ok = lo >= rcond2 * hi and hi > 0.0
    ratio = math.sqrt(max(lo, 0.0) / hi) if hi > 0.0 else 0.0
    return ok, ratio


def joint_viability(q, dq, qmin, qmax, amax, dt):
    """One joint's θ̈ bounds from its position limits and from viability (Del Prete 2018).

    Andrea Del Prete, "Joint position and velocity bounds in discrete-time acceleration/torque
    control of robot manipulators", IEEE RA-L 3(1), 2018, as TSID implements it
    (src/tasks/task-joint-posVelAcc-bounds.cpp, `computeAccLimitsFromPosLimits` and
    `computeAccLimitsFromViability`, same operations in the same order). Both assume the
    update θ' = θ + dt θ̇ + ½dt² θ̈, θ̇' = θ̇ + dt θ̈ (`euler_advance`'s):

    * position: θ' stays in [θ⁻, θ⁺], or, when stopping within the step cannot keep it
      there, the joint brakes so that the parabola's vertex is at the limit (θ̇²/2Δθ);
    * viability: the next state keeps |θ̇'| ≤ √(2θ̈max·(distance to the limit)), so that
      braking at θ̈max from it stops the joint before the limit, now and at every step after.

    TSID's constructor predicts with 2·dt (a margin); here dt is the loop's own period.

    Args:
        q, dq: θ in [rad] and θ̇ in [rad/s] of the joint.
        qmin, qmax: Its position limits θ⁻, θ⁺ in [rad].
        amax: θ̈max in [rad/s²] (its braking capability).
        dt: The control period in [s].

    Returns:
        (ξ⁻, ξ⁺) of the position family, then (ξ⁻, ξ⁺) of the viability family, [rad/s²].
    """
    # computeAccLimitsFromPosLimits
    two_dt_sq = 2.0 / (dt * dt)
    ub_q3 = two_dt_sq * (qmax - q - dt * dq)
    lb_q3 = two_dt_sq * (qmin - q - dt * dq)
    stop = -dq / dt
    if dq <= 0.0:
        ub_pos = ub_q3
        if lb_q3 < stop:
            lb_pos = lb_q3
        elif q != qmin:
            lb_pos = (dq * dq) / (2.0 * (q - qmin))
            if stop > lb_pos:
                lb_pos = stop
        else:  # at the limit, moving towards it: it will be passed
            lb_pos = 0.0
    else:
        lb_pos = lb_q3
        if ub_q3 > stop:
            ub_pos = ub_q3
        elif q != qmax:
            ub_pos = -(dq * dq) / (2.0 * (qmax - q))
            if stop < ub_pos:
                ub_pos = stop
        else:
            ub_pos = 0.0
    # computeAccLimitsFromViability
    dt_square = dt * dt
    two_a = 2.0 * dt_square
    dt_dq = dt * dq
    dt_two_dq = 2.0 * dt_dq
    two_amax = 2.0 * amax
    dt_amax_dt = amax * dt_square
    dq_square = dq * dq
    q_plus_dt_dq = q + dt_dq
    b_1 = dt_two_dq + dt_amax_dt
    b_2 = dt_two_dq - dt_amax_dt
    c_1 = dq_square - two_amax * (qmax - q_plus_dt_dq)
    delta_1 = b_1 * b_1 - (2.0 * two_a) * c_1
    c_2 = dq_square - two_amax * (q_plus_dt_dq - qmin)
    delta_2 = b_2 * b_2 - (2.0 * two_a) * c_2
    ddq_1 = (-b_1 + math.sqrt(delta_1)) / two_a if delta_1 >= 0.0 else stop
    ddq_2 = (-b_2 - math.sqrt(delta_2)) / two_a if delta_2 >= 0.0 else stop
    ub_via = ddq_1 if ddq_1 > stop else stop
    lb_via = ddq_2 if ddq_2 < stop else stop
    return lb_pos, ub_pos, lb_via, ub_via


def assemble(x, J, jd, err, vel, acc, edges, scalars, rdd, lo, hi):
    """The step's QP data: r̈_d = r̈_desired − J̇θ̇ (+ Kp e + Kd(ṙ_desired − Jθ̇)) and the bounds

        ξ⁻ = max{μe⁻ − μθ, −κθ̇max − κθ̇, −θ̈max},  ξ⁺ = min{μe⁺ − μθ, κθ̇max − κθ̇, θ̈max}

    (the position law (8) and the velocity and acceleration limits, `limits.PhysicalLimits`);
    with LAW = 1 the viability law instead of (8) (`joint_viability`'s two families, and the
    velocity bounds (±θ̇max − θ̇)/dt, TSID's `computeAccLimits`):

        ξ⁻ = max{pos⁻, via⁻, (−θ̇max − θ̇)/dt, −θ̈max},  ξ⁺ = min{pos⁺, via⁺, (θ̇max − θ̇)/dt, θ̈max}.

    Args:
        x: State [θ; θ̇] (2n,).
        J: Task Jacobian (m, n).
        jd: Drift J̇θ̇ (m,).
        err: Task position error r_desired − r (m,) (read only with feedback).
        vel, acc: Desired task velocity and acceleration (m,).
        edges, scalars: See the module.
        rdd, lo, hi: Outputs r̈_d (m,), ξ⁻ and ξ⁺ (n,) (bounds written when bounded).

    Returns:
        False when some joint's bounds are empty (ξ⁻ > ξ⁺: the families contradict).
    """
    n = lo.shape[0]
    kp, kd = scalars[KP], scalars[KD]
    if kp != 0.0 or kd != 0.0:
        copy_into(rdd, ((acc - jd) + kp * err) + kd * (vel - J @ x[n:]))
    else:
        copy_into(rdd, acc - jd)
    if scalars[BOUNDED] == 0.0:
        return True
    mu, kappa = scalars[MU], scalars[KAPPA]
    viability, dt = scalars[LAW] != 0.0, scalars[DT]
    ok = True
    for i in range(n):
        if viability:
            a, b, c, d = joint_viability(x[i], x[n + i], edges[Q_MIN, i], edges[Q_MAX, i],
                                         edges[BRAKE, i], dt)  # fmt: skip
            ub_pos = b
            if c > a:
                a = c
            if d < b:
                b = d
            if kappa != 0.0:
                v = (edges[2, i] - x[n + i]) / dt
                if v > a:
                    a = v
                v = (edges[3, i] - x[n + i]) / dt
                if v < b:
                    b = v
        else:
            a = edges[0, i] - mu * x[i]
            b = edges[1, i] - mu * x[i]
            ub_pos = b
            if kappa != 0.0:
                v = edges[2, i] - kappa * x[n + i]
                if v > a:
                    a = v
                v = edges[3, i] - kappa * x[n + i]
                if v < b:
                    b = v
        if edges[4, i] > a:
            a = edges[4, i]
        if edges[5, i] < b:
            b = edges[5, i]
        if viability and a > b and a - b <= VIABILITY_RTOL * (1.0 + abs(b)):
            if b == ub_pos:  # TSID's choice: the position limit wins, else the lower bound
                a = b
            else:
                b = a
        lo[i] = a
        hi[i] = b
        if a > b:
            ok = False
    return ok


def prepare(k, X, J6, jd, pos, path, edges, scalars, rdd, lo, hi):
    """Rank check and assembly of step k of a position task; False: a singular Jacobian or
    contradicting bounds (the Python stepper raises the precise failure).

    `J6` may hold more rows than the task (the frame Jacobian): its first m are used.
    """
    m = jd.shape[0]
    J = J6[:m]
    rcond2 = scalars[RCOND2]
    if rcond2 > 0.0 and not rank_ratio(J, rcond2)[0]:
        return False
    err = path[k, 0] - pos
    return assemble(X[k], J, jd, err, path[k, 1], path[k, 2], edges, scalars, rdd, lo, hi)


def prepare_rows(k, X, J6, jd, pos, path, edges, scalars, tmax, b, rdd, lo, hi, rlo, rhi):
    """`prepare` and the torque rows' bounds (`torque_rows` of τmax and b into rlo, rhi) in
    one call (from Python each compiled call costs about a microsecond)."""
    torque_rows(tmax, b, rlo, rhi)
    return prepare(k, X, J6, jd, pos, path, edges, scalars, rdd, lo, hi)


def euler_advance(k, X, qdd, dt):
    """X[k + 1] = X[k] + dt [θ̇; θ̈] + ½dt² [θ̈; 0] (θ̈ held over dt and integrated
    exactly: a zero-order hold on θ̈, the ``integrator = "euler"`` update; not explicit Euler).

    The exact solution over the step for a θ̈ held constant during it: the model the
    viability bounds assume (`joint_viability`), so with ``integrator = "euler"`` and no
    plant they hold the position and velocity limits at every step (up to rounding).

    Returns:
        0, or `NONFINITE_QDD` (θ̈ not finite; nothing written) or `NONFINITE_STATE`.
        At the last step (k = N − 1) only θ̈ is checked.
    """
    n = qdd.shape[0]
    if not finite(qdd):
        return NONFINITE_QDD
    if k == X.shape[0] - 1:
        return 0
    xk = X[k]
    xn = X[k + 1]
    copy_into(xn[:n], xk[:n] + dt * xk[n:] + (0.5 * dt * dt) * qdd)
    copy_into(xn[n:], xk[n:] + dt * qdd)
    return 0 if finite(xn) else NONFINITE_STATE


def rk4_stage_state(s, XS, ACC, h):
    """XS[s + 1] from XS[0] and stage s's slope ([θ̇; θ̈] = [XS[s, n:]; ACC[s]]), s = 0, 1, 2.

    Classical RK4: the stage states are x₀ + h/2·k₁, x₀ + h/2·k₂, x₀ + h·k₃.
    """
    n = ACC.shape[1]
    f = h if s == 2 else 0.5 * h
    x0 = XS[0]
    copy_into(XS[s + 1, :n], x0[:n] + f * XS[s, n:])
    copy_into(XS[s + 1, n:], x0[n:] + f * ACC[s])


def rk4_combine(XS, ACC, h, out):
    """out = x₀ + h/6 (k₁ + 2k₂ + 2k₃ + k₄); whether it is finite."""
    n = ACC.shape[1]
    x0 = XS[0]
    copy_into(out[:n], x0[:n] + h / 6.0 * (XS[0, n:] + 2 * XS[1, n:] + 2 * XS[2, n:] + XS[3, n:]))
    copy_into(out[n:], x0[n:] + h / 6.0 * (ACC[0] + 2 * ACC[1] + 2 * ACC[2] + ACC[3]))
    return finite(out)


def rk4_stage_row(s, k):
    """(path row, uses the half-step path, elapsed fraction of dt) of rk4 stage s of step k."""
    if s == 0:
        return k, False, 1.0
    if s == 3:
        return k + 1, False, 1.0
    return k, True, 0.5


def record(k, HT, nle, J, jd, pos, qdd, QDD, HH, BB, JJ, JD, POS):
    """Row k of the per-step records (H given transposed: it is symmetric)."""
    copy_into(QDD[k], qdd)
    copy_into(HH[k], HT)
    copy_into(BB[k], nle)
    copy_into(JJ[k], J)
    copy_into(JD[k], jd)
    copy_into(POS[k], pos)


def commit(k, X, HT, nle, J6, jd, pos, qdd, dt, QDD, HH, BB, JJ, JD, POS, solve_ns, iterations,
           residual, SOLVE, ITERS, RESID):  # fmt: skip
    """Records, diagnostics and Euler update of step k with the method's θ̈.

    Returns:
        The code of `euler_advance` (`NONFINITE_QDD`: nothing recorded or updated).
    """
    J = J6[: jd.shape[0]]
    code = euler_advance(k, X, qdd, dt)
    if code != NONFINITE_QDD:
        record(k, HT, nle, J, jd, pos, qdd, QDD, HH, BB, JJ, JD, POS)
        SOLVE[k] = solve_ns
        ITERS[k] = iterations
        RESID[k] = residual
    return code


def commit_rows(k, X, HT, nle, J6, jd, pos, qdd, dt, rlo, rhi, box_lo, box_hi, rtol, QDD, HH, BB,
                JJ, JD, POS, solve_ns, iterations, residual, SOLVE, ITERS, RESID):  # fmt: skip
    """`commit` after the gate's check of θ̈ against the torque rows rlo ≤ Hθ̈ ≤ rhi and the
    box (`outside`; box_lo, box_hi empty: no box).

    Returns:
        `OUTSIDE` (θ̈ leaves the rows or the box: nothing written), or `commit`'s code.
    """
    if outside(HT, qdd, rlo, rhi, box_lo, box_hi, rtol):
        return OUTSIDE
    return commit(k, X, HT, nle, J6, jd, pos, qdd, dt, QDD, HH, BB, JJ, JD, POS, solve_ns,
                  iterations, residual, SOLVE, ITERS, RESID)  # fmt: skip


def commit_state(k, state, istate, s_out, i_out, STATE, unrecorded):
    """The method's state after step k becomes its committed state, and its record (all but
    its last `unrecorded` entries: the general rows' neurons of a network, as `solve`'s)."""
    if STATE.shape[1]:  # first: a state longer than its record raises before any commit
        w = s_out.size - unrecorded
        copy_into(STATE[k, :w], s_out[:w])
    copy_into(state, s_out)
    copy_into(istate, i_out)


def torque_rows(tmax, b, rlo, rhi):
    """The bounds of the torque rows τ⁻ ≤ Hθ̈ + b ≤ τ⁺ with τ± = ±τmax: rlo = −τmax − b,
    rhi = τmax − b (`limits.PhysicalLimits.torque_rows`, the same operations)."""
    for i in range(tmax.shape[0]):
        rlo[i] = -tmax[i] - b[i]
        rhi[i] = tmax[i] - b[i]


def outside(rows, qdd, lo, hi, box_lo, box_hi, rtol):
    """Whether θ̈ leaves l ≤ Aθ̈ ≤ u, or ξ⁻ ≤ θ̈ ≤ ξ⁺ (`box_lo`, `box_hi`: empty without a
    box), by more than rtol·(1 + |bound|) on some side (an infinite side never binds)."""
    p, n = rows.shape
    for i in range(p):
        a = 0.0
        for j in range(n):
            a += rows[i, j] * qdd[j]
        if a > hi[i] + rtol * (1.0 + abs(hi[i])) or a < lo[i] - rtol * (1.0 + abs(lo[i])):
            return True
    for j in range(box_lo.shape[0]):
        v = qdd[j]
        if v > box_hi[j] + rtol * (1.0 + abs(box_hi[j])):
            return True
        if v < box_lo[j] - rtol * (1.0 + abs(box_lo[j])):
            return True
    return False


#: The functions `kernels` compiles (in this order: callees first).
COMPILED = (
    "finite", "rank_ratio", "joint_viability", "assemble", "prepare", "torque_rows",
    "prepare_rows", "outside", "euler_advance", "rk4_stage_state", "rk4_combine",
    "rk4_stage_row", "record", "commit", "commit_rows", "commit_state",
)  # fmt: skip
