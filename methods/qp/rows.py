"""The rows of a step's QP and the LP checks of its constraints, for every backend.

The general rows l ≤ Aθ̈ ≤ u as bounds (`row_bounds`) or as their finite sides Gθ̈ ≤ h
(`row_sides`), the rows' multipliers from their sides' (`rows_from_sides`), a step's
multipliers in `StepSolution`'s order (`kkt_multipliers`), and whether the constraints
are feasible as an LP tells (`lp_verdict`, `constraints_feasible`, `lp_failure`): the
check a backend's failure is held to.
"""

from __future__ import annotations

import math

import numpy as np

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.base import StepProblem


def row_bounds(problem: StepProblem) -> tuple[np.ndarray, np.ndarray]:
    """The rows' bounds (l, u) as float arrays, a missing side as −∞/+∞ (shape (p,) each)."""
    p = problem.rows.shape[0]
    lower = np.full(p, -np.inf) if problem.rows_lower is None else problem.rows_lower
    upper = np.full(p, np.inf) if problem.rows_upper is None else problem.rows_upper
    return np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)


def row_sides(problem: StepProblem) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    """The rows' finite sides as one-sided rows Gθ̈ ≤ h, G = [A_u; −A_l], h = [u_u; −l_l].

    A_u holds the rows with a finite upper bound, A_l those with a finite lower bound
    (a two-sided row gives one of each, a free side none). (None, None) without rows.

    Returns:
        G, shape (k, n), and h, shape (k,), k ≤ 2p (h in the rows' units).
    """
    if not problem.has_rows:
        return None, None
    lower, upper = row_bounds(problem)
    R = problem.rows
    if all_finite(lower, upper):  # every row two-sided (the torque rows): G = [R; −R]
        p = R.shape[0]
        G, h = np.empty((2 * p, R.shape[1])), np.empty(2 * p)
        G[:p], h[:p] = R, upper
        np.negative(R, out=G[p:])
        np.negative(lower, out=h[p:])
        return G, h
    up, lo = np.isfinite(upper), np.isfinite(lower)
    G = np.vstack([R[up], -R[lo]])
    return G, np.concatenate([upper[up], -lower[lo]])


def all_finite(lower: np.ndarray, upper: np.ndarray) -> bool:
    """Whether every bound is finite (one sum: an infinite or NaN entry makes it non-finite;
    a finite sum that overflows says False, which only costs the general path; as lists:
    numpy's reductions cost microseconds on six values)."""
    return math.isfinite(sum(lower.tolist()) + sum(upper.tolist()))


def rows_from_sides(problem: StepProblem, z_sides: np.ndarray) -> np.ndarray:
    """The rows' multipliers z_rows (p,) from those of their finite sides in `row_sides`'
    order (z ≥ 0 on Gθ̈ ≤ h): + at an upper side, − at a lower one (qpsolvers' signs)."""
    lower, upper = row_bounds(problem)
    p = lower.shape[0]
    if all_finite(lower, upper):  # G = [R; −R]
        return z_sides[:p] - z_sides[p:]
    up, lo = np.isfinite(upper), np.isfinite(lower)
    z = np.zeros(p)
    z[up] = z_sides[: int(up.sum())]
    z[lo] -= z_sides[int(up.sum()) :]
    return z


def kkt_multipliers(problem: StepProblem, y, z_box=None, z_rows=None) -> np.ndarray:
    """`StepSolution.multipliers` [z_box, y, z_rows] of one step (z_box zeros without a
    box, z_rows only on a step with rows), in qpsolvers' signs. One array filled by slices
    (it runs at every step of the backends whose duals come in another order)."""
    m, n = problem.jacobian.shape
    p = problem.rows.shape[0] if problem.has_rows else 0
    out = np.empty(n + m + p)
    out[n : n + m] = y
    if z_box is None:
        out[:n] = 0.0
    else:
        out[:n] = z_box
    if p:
        if z_rows is None:
            out[n + m :] = 0.0
        else:
            out[n + m :] = z_rows
    return out


def constraints_feasible(problem: StepProblem) -> bool:
    """Whether {θ̈ : Jθ̈ = r̈_d, ξ⁻ ≤ θ̈ ≤ ξ⁺, l ≤ Aθ̈ ≤ u} is non-empty, as far as an LP
    tells (`lp_verdict`; undecided counts as not shown feasible)."""
    return lp_verdict(problem) is True


#: What a step's failure message adds for each `lp_verdict`.
LP_SAYS = {
    True: "although the QP is feasible (checked by an LP)",
    False: "the QP's constraints are infeasible (checked by an LP)",
    None: "an LP could not decide whether the QP's constraints are feasible",
}


def lp_failure(said: str, problem: StepProblem) -> StepFailure:
    """The failure of a solver that stopped without a solution (`said`): ``infeasible``
    where an LP shows the constraints are, else ``error`` (feasible, or undecided)."""
    verdict = lp_verdict(problem)
    if verdict is False:
        return StepFailure(Status.INFEASIBLE, f"{said}: {LP_SAYS[False]}")
    sep = " " if verdict else ": "
    return StepFailure(Status.ERROR, f"{said}{sep}{LP_SAYS[verdict]}")


def lp_verdict(problem: StepProblem) -> bool | None:
    """Whether {θ̈ : Jθ̈ = r̈_d, ξ⁻ ≤ θ̈ ≤ ξ⁺, l ≤ Aθ̈ ≤ u} is non-empty: True (a feasible
    point found), False (HiGHS proved it empty), None (HiGHS stopped undecided: an
    iteration limit, numerical trouble).

    An LP solved by scipy's HiGHS; the rows enter through their finite sides.
    """
    from scipy.optimize import linprog

    n = problem.n
    bounds = (
        [(None, None)] * n
        if problem.lower is None
        else list(zip(problem.lower, problem.upper, strict=True))
    )
    G, h = row_sides(problem)
    if G is not None and G.shape[0] == 0:
        G = h = None  # every side free
    res = linprog(
        np.zeros(n),
        A_ub=G,
        b_ub=h,
        A_eq=problem.jacobian,
        b_eq=problem.rdd,
        bounds=bounds,
        method="highs",
    )
    return {0: True, 2: False}.get(res.status)  # linprog: 0 solved, 2 infeasible
