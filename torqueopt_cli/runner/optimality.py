"""Optimality conditions of every step, measured by the framework from the step QP and θ̈.

Each step's QP (`methods.base.StepProblem`) is written as qpbenchmark writes a QP,

    min ½xᵀWx + cᵀx   s.t.  Jx = r̈_d,   Gx ≤ h,

with G, h the box ξ⁻ ≤ x ≤ ξ⁺ (rows −I and I) and the torque rows τ⁻ ≤ Hx + b ≤ τ⁺
(rows −H and H) where the run has them, and the method's θ̈ as x. Then, as in
qpbenchmark (`solver_settings.set_eps_abs`) and qpsolvers' `Solution`:

* primal residual r_p = max(‖Jx − r̈_d‖∞, max [Gx − h]⁺) (in each row's units);
* dual residual r_d = ‖Wx + c + Jᵀy + Gᵀz‖∞ ([N·m] for the paper's criterion);
* duality gap r_g = |xᵀWx + cᵀx + r̈_dᵀy + hᵀz| (the cost's units);
* cost error |f(x) − f(x*)|, f the step's cost, x* a reference solution.

The multipliers (y, z ≥ 0) are the best ones for the method's θ̈, recovered by a small
non-negative least-squares problem on the constraints near their bounds (slack s below
`ACTIVE_RTOL`·(1 + |h|)): min ‖Wx + c + Jᵀy + G_Aᵀz‖₂² + ‖diag(s_A)z‖₂² over y free,
z ≥ 0 — stationarity and complementarity together, so that a bound the method holds
slightly inside gets its multiplier and shows its z·s in the gap, as in a solver's own
test — with y eliminated through an orthonormal basis of J's null space
(`scipy.optimize.nnls`); so the numbers mean the same for every method, QP backend or
network or closed form.

A method with its own multipliers is measured with them instead: the QP backends' duals,
recorded at every step (`Method.records_multipliers`, torque rows included), and the dual
network's u from its recorded state (`Method.state_multipliers`, runs without torque rows).

The reference x* is the exact closed form of the equality-constrained QP on every step
where it meets the bounds and rows (it is then the QP's solution), and else a QP solved
at high accuracy (daqp, or proxqp when daqp is not installed) on every such step, so that
``max_cost_error`` is the max over every step of the run (`reference_steps` can cap the QP
references at a sample of every K-th step; the runs never do).

All of it runs after the loop, on the run's records, outside the timed span.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from torqueopt_cli.methods.accuracy import TOLERANCES, eps_options
from torqueopt_cli.simulation.size import CONDITIONS_CHUNK

#: A constraint with slack ≤ ACTIVE_RTOL·(1 + |h|) may get a multiplier (others get z = 0);
#: its slack s weighs its z in the least squares (the complementarity product z·s), so a
#: constraint that is not active gets none unless stationarity needs it, and then shows in
#: the duality gap.
ACTIVE_RTOL = 0.1
#: The steps per run with a bound or row active at the closed form that get a QP reference
#: for the cost error: None, every one of them (an int caps them at every K-th).
REFERENCE_STEPS: int | None = None


@dataclass
class StepConditions:
    """Per-step optimality conditions of one run (arrays of length steps + 1).

    Attributes:
        primal, dual, gap: Primal residual, dual residual and duality gap per step.
        cost_error: |f(θ̈) − f(θ̈*)| per step (NaN on steps without a reference).
    """

    primal: np.ndarray
    dual: np.ndarray
    gap: np.ndarray
    cost_error: np.ndarray


def inequalities(
    x: np.ndarray,
    lower: np.ndarray | None,
    upper: np.ndarray | None,
    rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray]:
    """G, h of Gx ≤ h for one step: the box (−I; I) and the rows (−A; A), finite sides only.

    Args:
        x: θ̈, shape (n,) (for its size).
        lower, upper: ξ⁻, ξ⁺ in [rad/s²] (n,), or None.
        rows: (A, l, u) of l ≤ Ax ≤ u, or None.
    """
    n = x.shape[0]
    G, h = [np.zeros((0, n))], [np.zeros(0)]
    eye = np.eye(n)
    if lower is not None:
        G += [-eye, eye]
        h += [-np.asarray(lower, float), np.asarray(upper, float)]
    if rows is not None:
        A, lo, up = rows
        G += [-A, A]
        h += [-np.asarray(lo, float), np.asarray(up, float)]
    G, h = np.vstack(G), np.concatenate(h)
    keep = np.isfinite(h)
    return G[keep], h[keep]


def _nnls_z(Q2: np.ndarray, g: np.ndarray, GA: np.ndarray, sA: np.ndarray) -> np.ndarray:
    """z_A ≥ 0 minimising ‖Q₂ᵀ(g + G_Aᵀz)‖² + ‖diag(s_A) z‖² (see `recovered_multipliers`)."""
    A = np.vstack([Q2.T @ GA.T, np.diag(np.maximum(sA, 0.0))])
    rhs = np.concatenate([-(Q2.T @ g), np.zeros(sA.size)])
    if not (np.isfinite(A).all() and np.isfinite(rhs).all()):  # overflowed (θ̈ ~ 1e200)
        return np.full(sA.size, np.nan)  # no multipliers: the step's conditions are NaN
    return nnls(A, rhs)[0]


def recovered_multipliers(
    g: np.ndarray, J: np.ndarray, G: np.ndarray, active: np.ndarray, slack: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The best multipliers for a θ̈ whose cost gradient is g = Wθ̈ + c.

    min ‖g + Jᵀy + G_Aᵀz_A‖₂² + ‖diag(s_A) z_A‖₂² over y free and z_A ≥ 0 (z = 0 off the
    candidate set A; s the slacks h − Gθ̈, their products with z the complementarity
    conditions): with Jᵀ = [Q₁ Q₂][R; 0], the part of the residual in range(Jᵀ) is
    cancelled by y, and z_A solves a non-negative least-squares problem
    (`scipy.optimize.nnls`) in the rest, Q₂ᵀ(g + G_Aᵀz).

    Args:
        g: Wθ̈ + c, shape (n,).
        J: Task Jacobian, shape (m, n), full row rank.
        G: Inequality rows, shape (k, n).
        active: Which of G's rows may get a multiplier, bool (k,).
        slack: h − Gθ̈, shape (k,) (None: zeros, every candidate active).

    Returns:
        y (m,) and z (k,), z ≥ 0.
    """
    m = J.shape[0]
    Q, R = np.linalg.qr(J.T, mode="complete")
    Q1, Q2, R1 = Q[:, :m], Q[:, m:], R[:m]
    z = np.zeros(G.shape[0])
    if active.any():
        GA = G[active]
        sA = np.zeros(GA.shape[0]) if slack is None else slack[active]
        z[active] = _nnls_z(Q2, g, GA, sA)
        g = g + GA.T @ z[active]
    y = -np.linalg.solve(R1, Q1.T @ g)
    return y, z


def conditions(
    x: np.ndarray,
    W: np.ndarray,
    c: np.ndarray,
    J: np.ndarray,
    rdd: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    y: np.ndarray | None = None,
    z: np.ndarray | None = None,
) -> tuple[float, float, float]:
    """(primal residual, dual residual, duality gap) of x for one step (module docstring).

    Without multipliers the best ones are recovered (`recovered_multipliers`).
    """
    eq = float(np.abs(J @ x - rdd).max()) if rdd.size else 0.0
    slack = h - G @ x
    primal = max(eq, float(np.max(-slack, initial=0.0)))
    g = W @ x + c
    if y is None:
        active = slack <= ACTIVE_RTOL * (1.0 + np.abs(h))
        y, z = recovered_multipliers(g, J, G, active, slack)
    dual = float(np.abs(g + J.T @ y + G.T @ z).max())
    gap = abs(float(x @ (W @ x) + c @ x + rdd @ y + h @ z))
    return primal, dual, gap


def _reference_solver():
    """solve(W, c, J, rdd, G, h) → x* at high accuracy: daqp if installed, else proxqp."""
    import qpsolvers

    backend = "daqp" if "daqp" in qpsolvers.available_solvers else "proxqp"
    options = eps_options(backend, 1e-12 if backend == "daqp" else 1e-10)

    def solve(W, c, J, rdd, G, h):
        sol = qpsolvers.solve_qp(
            W, c, G if G.size else None, h if h.size else None, J, rdd, solver=backend, **options
        )
        return sol

    return solve


def batch_inequalities(
    n: int,
    lower: np.ndarray | None,
    upper: np.ndarray | None,
    rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    N: int,
) -> tuple[np.ndarray, np.ndarray]:
    """`inequalities` of N steps at once: G (N, k, n) and h (N, k), a free side as a zero
    row with h = +∞ (never active nor violated)."""
    G, h = [np.zeros((N, 0, n))], [np.zeros((N, 0))]
    if lower is not None:
        eye = np.broadcast_to(np.eye(n), (N, n, n))
        G += [-eye, eye]
        h += [-lower, upper]
    if rows is not None:
        A, lo, up = rows
        G += [-A, A]
        h += [-lo, up]
    G, h = np.concatenate(G, axis=1), np.concatenate(h, axis=1)
    free = ~np.isfinite(h)
    if free.any():
        G = np.where(free[..., None], 0.0, G)
        h = np.where(free, np.inf, h)
    return G, h


def step_conditions(
    qdd: np.ndarray,
    H: np.ndarray,
    b: np.ndarray,
    J: np.ndarray,
    rdd: np.ndarray,
    lower: np.ndarray | None,
    upper: np.ndarray | None,
    torque_rows=None,
    cost=None,
    q: np.ndarray | None = None,
    qd: np.ndarray | None = None,
    reference_steps: int | None = REFERENCE_STEPS,
    active_rtol: float = ACTIVE_RTOL,
    multipliers: tuple | None = None,
) -> StepConditions:
    """The optimality conditions of every step of a run, in bulk (NNLS per step only where
    a constraint is active; see the module).

    Args:
        qdd: The method's θ̈ per step in [rad/s²], (N, n).
        H, b: Inertia (N, n, n) and bias [N·m] (N, n) per step.
        J, rdd: Task Jacobian (N, m, n) and r̈_d (N, m) per step.
        lower, upper: ξ± per step in [rad/s²] (N, n), or None (no box).
        torque_rows: `PhysicalLimits.torque_rows` (H, b) → (A, l, u) (in bulk: (N, n, n)
            and (N, n) arrays), or None (no rows).
        cost: The criterion's (H, b, θ, θ̇) → (W, c) of one step, or None: the paper's
            (W, c) = (H, b).
        q, qd: θ [rad] and θ̇ [rad/s] per step (N, n) (for `cost`).
        reference_steps: At most this many QP references per run (see the module).
        active_rtol: A constraint with slack ≤ active_rtol·(1 + |h|) may get a multiplier.
        multipliers: The method's own (y (N, m), z_box (N, n), z_rows (N, p) or None)
            (`split_multipliers`, `Method.state_multipliers`), used on the steps where
            they are finite (and, with torque rows, only with z_rows); None: the best
            multipliers are recovered on every step.
    """
    N = qdd.shape[0]
    if multipliers is not None and len(multipliers) == 2:  # (y, z_box): no rows' multipliers
        multipliers = (*multipliers, None)
    primal, dual, gap, f = np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N)
    err = np.full(N, np.nan)
    ok = np.zeros(N, dtype=bool)

    def problem(sl: slice):
        """(W, c, G, h) of the steps `sl`."""
        Hs, bs = H[sl], b[sl]
        if cost is None:
            W, c = Hs, bs
        else:
            k0 = sl.start
            pairs = [cost(Hs[i], bs[i], q[k0 + i], qd[k0 + i]) for i in range(len(Hs))]
            W = np.array([w for w, _ in pairs]).reshape(Hs.shape)
            c = np.array([v for _, v in pairs]).reshape(bs.shape)
        rows = None if torque_rows is None else torque_rows(Hs, bs)
        lo = None if lower is None else lower[sl]
        up = None if upper is None else upper[sl]
        G, h = batch_inequalities(Hs.shape[1], lo, up, rows, len(Hs))
        return W, c, G, h

    # In chunks of CHUNK steps: the batched arrays (G alone is 4n² values a step) stay small.
    for start in range(0, N, CHUNK):
        sl = slice(start, min(start + CHUNK, N))
        W, c, G, h = problem(sl)
        own = None
        if multipliers is not None and (torque_rows is None or multipliers[2] is not None):
            zr = None if torque_rows is None else multipliers[2][sl]
            own = (multipliers[0][sl], multipliers[1][sl], zr)
        box = lower is not None
        p, d, g, fk, e, o = _chunk(qdd[sl], W, c, J[sl], rdd[sl], G, h, active_rtol, own, box)
        primal[sl], dual[sl], gap[sl], f[sl], err[sl], ok[sl] = p, d, g, fk, e, o
    # Cost error where the closed form leaves a bound or row: a QP reference (every K-th).
    constrained = np.flatnonzero(~ok)
    if constrained.size:
        solve = _reference_solver()
        every = (
            1 if reference_steps is None else max(1, math.ceil(constrained.size / reference_steps))
        )
        for k in constrained[::every]:
            W, c, G, h = (v[0] for v in problem(slice(k, k + 1)))
            keep = np.isfinite(h)
            sol = solve(W, c, J[k], rdd[k], G[keep], h[keep])
            if sol is not None:
                err[k] = abs(f[k] - (0.5 * sol @ (W @ sol) + c @ sol))
    return StepConditions(primal, dual, gap, err)


#: Steps per batch of `step_conditions` (its workspace: `simulation.RunSize`).
CHUNK = CONDITIONS_CHUNK


def _chunk(x, W, c, J, rdd, G, h, active_rtol, own=None, box=True):
    """The conditions of a batch of steps: (primal, dual, gap, f(θ̈), cost error against the
    closed form (NaN where it is not feasible), whether it is feasible), each (K,); `own`:
    the method's (y, z_box, z_rows or None) for these steps, or None; `box`: G's first 2n
    rows are the box's (`batch_inequalities`), the rest the torque rows'."""
    m = J.shape[1]
    mine = np.zeros(x.shape[0], dtype=bool)
    if own is not None:
        mine = np.all([np.isfinite(v).all(axis=1) for v in own if v is not None], axis=0)
    eq = np.abs(np.einsum("kij,kj->ki", J, x) - rdd).max(axis=1, initial=0.0)
    slack = h - np.einsum("kij,kj->ki", G, x)
    primal = np.maximum(eq, np.max(-slack, axis=1, initial=0.0)) + 0.0  # no −0
    Wx = np.einsum("kij,kj->ki", W, x)
    g = Wx + c
    # Multipliers: y from Jᵀ's QR where nothing is near a bound, NNLS elsewhere.
    Q, R = np.linalg.qr(np.swapaxes(J, 1, 2), mode="complete")
    Q1, Q2, R1 = Q[:, :, :m], Q[:, :, m:], R[:, :m]
    finite_h = np.isfinite(h)
    h0 = np.where(finite_h, h, 0.0)
    active = finite_h & (slack <= active_rtol * (1.0 + np.abs(h0)))
    z = np.zeros_like(h)
    for k in np.flatnonzero(active.any(axis=1) & ~mine):
        GA = G[k][active[k]]
        z[k, active[k]] = _nnls_z(Q2[k], g[k], GA, slack[k][active[k]])
    if mine.any():  # z_box > 0 at an upper bound: G = [−I; I] gives z = ([−z_box]⁺, [z_box]⁺)
        parts = [own[1][mine]] if box else []
        parts += [] if own[2] is None else [own[2][mine]]  # the rows' (−A; A) likewise
        z[mine] = np.concatenate(
            [side for v in parts for side in (np.maximum(-v, 0.0), np.maximum(v, 0.0))]
            or [np.zeros((int(mine.sum()), 0))],
            axis=1,
        )
        z[mine] = np.where(np.isfinite(h[mine]), z[mine], 0.0)  # a free side has none
    gz = g + np.einsum("kji,kj->ki", G, z)
    if mine.any() and not box:  # no box: the joint multipliers should vanish
        gz[mine] += own[1][mine]
    y = -np.linalg.solve(R1, np.einsum("kji,kj->ki", Q1, gz)[..., None])[..., 0]
    if mine.any():
        y[mine] = own[0][mine]
    dual = np.abs(gz + np.einsum("kji,kj->ki", J, y)).max(axis=1)
    hz = np.where(z > 0.0, h0 * z, 0.0).sum(axis=1)  # h0: a free side (∞) has z = 0
    cx = np.einsum("ki,ki->k", c, x)
    f = 0.5 * np.einsum("ki,ki->k", x, Wx) + cx
    gap = np.abs(2.0 * f - cx + np.einsum("ki,ki->k", rdd, y) + hz)
    # The closed form where it is feasible is the QP's solution.
    x_eq = _closed_form(W, c, J, rdd)
    ok = np.all(np.einsum("kij,kj->ki", G, x_eq) <= h + 1e-12 * (1.0 + np.abs(h0)), axis=1)
    f_eq = 0.5 * np.einsum("ki,kij,kj->k", x_eq, W, x_eq) + np.einsum("ki,ki->k", c, x_eq)
    err = np.where(ok, np.abs(f - f_eq), np.nan)
    return primal, dual, gap, f, err, ok


def _closed_form(W, c, J, rdd) -> np.ndarray:
    """The solutions of min ½xᵀWx + cᵀx s.t. Jx = r̈_d of N steps (their KKT systems):
    W (N, n, n), c (N, n), J (N, m, n), r̈_d (N, m) → x (N, n)."""
    N, m, n = J.shape
    K = np.zeros((N, n + m, n + m))
    K[:, :n, :n], K[:, :n, n:], K[:, n:, :n] = W, np.swapaxes(J, 1, 2), J
    rhs = np.concatenate([-c, rdd], axis=1)[..., None]
    return np.linalg.solve(K, rhs)[:, :n, 0]


def split_multipliers(
    M: np.ndarray, n: int, m: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The recorded multipliers (`RunRecord.multipliers`, rows [z_box, y, z_rows]) as
    (y (N, m), z_box (N, n), z_rows (N, p) or None without rows)."""
    zb, y, zr = M[:, :n], M[:, n : n + m], M[:, m + n :]
    return y, zb, zr if zr.shape[1] else None


def own_multipliers(given, steps: int, n: int, m: int, p: int = 0):
    """A method's own multipliers (`Method.state_multipliers`: (y, z_box[, z_rows])) as
    float arrays of shapes (steps, m), (steps, n) and (steps, p) or None, or None when they
    are not of that form (a plug-in's mistake: the best multipliers are recovered instead).

    Args:
        given: What the method returned.
        steps: Recorded steps.
        n, m: Joints and task coordinates.
        p: General rows of the run (the torque rows), 0 without.
    """
    if not isinstance(given, tuple | list) or len(given) not in (2, 3):
        return None
    zr = given[2] if len(given) == 3 else None
    shapes = ((given[0], (steps, m)), (given[1], (steps, n)))
    if p:
        if zr is None:
            return None  # used only with z_rows (`run_conditions`)
        shapes += ((zr, (steps, p)),)
    out = []
    for v, shape in shapes:
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            return None
        if a.shape != shape:
            return None
        out.append(a)
    return out[0], out[1], out[2] if p else None


def condition_summary(cond: StepConditions | None) -> dict[str, float]:
    """Max and median of each condition over a run (the summary's columns; NaN without)."""
    out = {}
    for name, key in (
        ("primal_residual", "primal"),
        ("dual_residual", "dual"),
        ("duality_gap", "gap"),
        ("cost_error", "cost_error"),
    ):
        v = np.zeros(0) if cond is None else getattr(cond, key)
        if key == "cost_error":
            v = v[np.isfinite(v)]  # NaN: a step without a reference
        else:  # a residual that overflowed (inf, or NaN from inf − inf) is the max, not dropped
            v = np.where(np.isnan(v), np.inf, v)
        out[f"max_{name}"] = float(v.max()) if v.size else float("nan")
        out[f"median_{name}"] = float(np.median(v)) if v.size else float("nan")
    return out


def run_conditions(rec, physical, criterion, multipliers=None) -> StepConditions | None:
    """The conditions of every step of a run from its records (None: nothing to measure,
    or a run with a plant, whose records hold the plant's θ̈ and not the method's).

    Args:
        rec: The run's `simulation.RunRecord`.
        physical: The run's `limits.PhysicalLimits` (its torque rows where they are on).
        criterion: The run's `criteria.Criterion`.
        multipliers: The method's own (y, z_box[, z_rows]) per step (`split_multipliers`,
            `Method.state_multipliers`), or None; with torque rows used only with z_rows.
    """
    if rec.rdd is None or rec.bias is None or rec.jacobian is None or len(rec.t) == 0:
        return None
    # A joint without limits (a continuous joint: ±∞) leaves the other joints' bounds in:
    # its sides are free rows (`batch_inequalities`).
    bounded = bool(np.isfinite(rec.lower).any() or np.isfinite(rec.upper).any())
    return step_conditions(
        rec.qdd,
        rec.inertia,
        rec.bias,
        rec.jacobian,
        rec.rdd,
        rec.lower if bounded else None,
        rec.upper if bounded else None,
        torque_rows=physical.torque_rows if physical.torque_on else None,
        cost=None if criterion.is_paper else criterion.cost,
        q=rec.q,
        qd=rec.qd,
        multipliers=multipliers,
    )


def judged(summary: dict[str, float], profile: str | None) -> str | None:
    """Why a run is `inaccurate` under its profile ('max primal residual 3e-04 > 1e-06'…),
    or None when its steps meet the profile's tolerances (or it has no profile)."""
    if profile not in TOLERANCES:  # none, or a plug-in's own setting of that name
        return None
    tol = TOLERANCES[profile]
    over = [
        f"max {label} {summary[key]:.1e} > {bound:g}"
        for key, label, bound in (
            ("max_primal_residual", "primal residual", tol.primal),
            ("max_dual_residual", "dual residual", tol.dual),
            ("max_duality_gap", "duality gap", tol.gap),
        )
        if summary[key] > bound
    ]
    return "; ".join(over) if over else None
