"""qp:highs' native path: a highspy solver made once, each step's model passed in one call
and hot-started from the previous step's solution and basis (`highs_hot_start`).
"""

from __future__ import annotations

import os
import sys
import time
from functools import partial
from typing import Any

import numpy as np

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.base import StepProblem, StepSolution
from torqueopt_cli.methods.qp.rows import kkt_multipliers, row_bounds

_highs_banner_done = False


def _swallow_highs_banner(highspy) -> None:
    """Make the process's first Highs object with stdout closed.

    HiGHS prints its copyright banner on stdout once per process, when the first
    Highs object is made, before any option can be set; it would end up in the
    middle of torqueopt's own output.
    """
    global _highs_banner_done
    if _highs_banner_done:
        return
    _highs_banner_done = True
    sys.stdout.flush()
    saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


#: How far a hot start of HiGHS may be off the new step's constraints (absolute, in the
#: units of θ̈ and of the rows); anything further goes the cold way.
HOT_START_TOL = 1e-10


def highs_hot_start(
    p: StepProblem,
    x: np.ndarray,
    col_active: np.ndarray,
    row_active: np.ndarray,
    tol: float = HOT_START_TOL,
) -> np.ndarray | None:
    """The previous step's θ̈ moved onto this step's constraints, for a hot start of HiGHS.

    The components the previous basis holds at a bound are set to this step's bound; the
    others (the free components F) get the least-norm correction that makes the task and
    the general rows active in the basis hold again, E_F δ = e − E θ̈ with E = [J; A_act].
    HiGHS's QP solver takes the start with the basis as it is, so the start must be
    feasible and on its active constraints: None when it leaves a bound or a row by more
    than `tol` (then HiGHS starts cold).

    Args:
        p: This step's problem.
        x: The previous step's θ̈ in [rad/s²], shape (n,).
        col_active: Per joint −1 (at its lower bound), +1 (upper) or 0 in the previous
            basis, shape (n,).
        row_active: The same for each general row, shape (p,) (empty without rows).
        tol: Feasibility required of the start, absolute.

    Returns:
        The start in [rad/s²], shape (n,), or None.
    """
    x = np.array(x, dtype=float)
    free = None  # every component
    if p.lower is not None:
        low, up = col_active < 0, col_active > 0
        x[low], x[up] = p.lower[low], p.upper[up]
        if low.any() or up.any():
            free = ~(low | up)
    elif col_active.any():
        return None  # a bound active in a basis of a box that is gone
    E, e = p.jacobian, np.asarray(p.rdd, dtype=float)
    if p.has_rows:
        lower, upper = row_bounds(p)
        act = row_active != 0
        if act.any():
            E = np.vstack([E, p.rows[act]])
            e = np.concatenate([e, np.where(row_active[act] < 0, lower[act], upper[act])])
            if not np.isfinite(e).all():
                return None  # a side active in the basis is free now
    EF = E if free is None else E[:, free]
    if EF.shape[1]:
        x[slice(None) if free is None else free] += _least_norm(EF, e - E @ x)
    if not np.isfinite(x).all() or np.abs(p.jacobian @ x - p.rdd).max() > tol:
        return None
    if p.lower is not None and ((x < p.lower - tol).any() or (x > p.upper + tol).any()):
        return None
    if p.has_rows:
        a = p.rows @ x
        if (a < lower - tol).any() or (a > upper + tol).any():
            return None
    return x


def _least_norm(E: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The least-norm δ with Eδ = r: Eᵀ(EEᵀ)⁻¹r when E has no more rows than columns and
    that solve succeeds (a fifth of `lstsq`'s cost on the PUMA), else `lstsq`'s answer.

    The caller checks the start against `HOT_START_TOL`, so a Gram matrix too ill-conditioned
    for its solve costs a cold start, never a wrong one.
    """
    if E.shape[0] <= E.shape[1]:
        try:
            return E.T @ np.linalg.solve(E @ E.T, r)
        except np.linalg.LinAlgError:
            pass
    return np.linalg.lstsq(E, r, rcond=None)[0]


class _HighsNative:
    """A highspy solver made once (options set once); each step's model passed in one call
    (`_pass`) and hot-started from the previous step's solution and basis.

    The model's rows are J's (equalities) and then the general rows (row bounds l, u;
    HiGHS's infinity is ∞); a fresh solver is made when the box or the number of rows
    changes.

    Without a start, HiGHS's QP solver finds a feasible vertex by an LP and then sets
    every component and row activity with |·| ≤ 1e-4 to exactly 0 (`computeStartingPointHighs`
    in HiGHS's qpsolver/feasibility_highs.hpp, ``zero_activity_tolerance``): the zeroed
    components leave the equality rows violated and the solver never repairs it, so it ends
    "Solve error" on feasible steps (docs/paper.md). A start feasible to `HOT_START_TOL`
    (`highs_hot_start`) with its basis and ``qp_allow_hot_start`` skips that phase. A step
    with no such start runs cold, as before; a run that does not end optimal is redone cold
    from a fresh model.

    Attributes:
        hot_steps, cold_steps: Steps solved from a hot start and cold (counts).
    """

    def __init__(self, n: int, m: int, options: dict[str, Any]):
        import highspy

        _swallow_highs_banner(highspy)
        self._hs = highspy
        self.n, self.m, self.options = n, m, options
        self.cols = np.arange(n, dtype=np.int32)
        self.rows = np.arange(m, dtype=np.int32)
        rows, cols = np.tril_indices(n)
        order = np.lexsort((rows, cols))  # column-wise lower triangle
        self.h_rows, self.h_cols = rows[order], cols[order]
        self.h_start = np.searchsorted(self.h_cols, np.arange(n + 1)).astype(np.int32)
        self.h_index = self.h_rows.astype(np.int32)
        self.row_options = options
        self.solver, self.key = None, None
        self.warm = None  # (θ̈, basis) of the last step solved, for the next hot start
        self.hot_steps = self.cold_steps = 0
        status = highspy.HighsBasisStatus
        self._side = {status.kLower: -1, status.kUpper: 1}

    @staticmethod
    def _row_data(p: StepProblem):
        """(coefficients, lower, upper) of the model's rows: J's, then the general rows'."""
        if not p.has_rows:
            rdd = np.asarray(p.rdd, dtype=float)
            return p.jacobian, rdd, rdd
        lower, upper = row_bounds(p)
        return (
            np.vstack([p.jacobian, p.rows]),
            np.concatenate([p.rdd, lower]),
            np.concatenate([p.rdd, upper]),
        )

    def _setup(self, p: StepProblem, key: tuple[bool, int]) -> None:
        hs = self._hs
        box, k = key
        rows = self.m + k
        h = hs.Highs()
        options = self.row_options if k else self.options
        for name, value in {"output_flag": False, **options}.items():
            if h.setOptionValue(name, value) != hs.HighsStatus.kOk:  # else silently ignored
                raise ValueError(f"HiGHS does not accept the option {name} = {value!r}")
        self.solver, self.key = h, key
        self.all_rows = np.arange(rows, dtype=np.int32)
        # the dense column-wise layout of the rows' matrix, and no integer columns
        self.a_start = np.arange(0, rows * self.n + 1, rows, dtype=np.int32)
        self.a_index = np.tile(np.arange(rows, dtype=np.int32), self.n)
        self.integrality = np.zeros(self.n, dtype=np.int32)
        self.no_box = np.full(self.n, hs.kHighsInf)
        self._pass(p)
        # Set per step (`_allow_hot_start`), whatever `solver_options` say: on exactly
        # when this step hands HiGHS a start.
        h.setOptionValue("qp_allow_hot_start", False)
        self.hot = False

    def _pass(self, p: StepProblem) -> None:
        """Pass the step's whole model in one call (arrays): costs, bounds, the rows' values
        and the Hessian's lower triangle; a third of the cost of changing them one by one
        (18 `changeCoeff` calls for the PUMA's J). HiGHS keeps its options and drops the
        basis, which `_start` sets again."""
        hs = self._hs
        coeffs, row_lower, row_upper = self._row_data(p)
        rows = coeffs.shape[0]
        box = self.key[0]
        status = self.solver.passModel(
            self.n, rows, rows * self.n, self.h_rows.size, int(hs.MatrixFormat.kColwise),
            int(hs.HessianFormat.kTriangular), int(hs.ObjSense.kMinimize), 0.0,
            np.asarray(p.c, dtype=float), p.lower if box else -self.no_box,
            p.upper if box else self.no_box, row_lower, row_upper, self.a_start, self.a_index,
            np.ascontiguousarray(coeffs.T).ravel(), self.h_start, self.h_index,
            p.W[self.h_rows, self.h_cols], self.integrality,
        )  # fmt: skip
        if status == hs.HighsStatus.kError:  # a warning: entries below 1e-9 dropped
            raise StepFailure(Status.ERROR, "highs: the step's model was refused")

    def _allow_hot_start(self, on: bool) -> None:
        if self.hot != on:
            self.solver.setOptionValue("qp_allow_hot_start", on)
            self.hot = on

    def _start(self, p: StepProblem) -> bool:
        """Hand HiGHS a hot start from the last step (`highs_hot_start`); False if none."""
        if self.warm is None:
            return False
        x, basis = self.warm
        side = self._side
        col_active = np.array([side.get(s, 0) for s in basis.col_status])
        row_active = np.array([side.get(s, 0) for s in basis.row_status[self.m :]], dtype=int)
        start = highs_hot_start(p, x, col_active, row_active)
        if start is None:
            return False
        hs, h = self._hs, self.solver
        solution = hs.HighsSolution()
        solution.col_value = start
        # setSolution drops the basis: set it after. HiGHS computes the row activities.
        error = hs.HighsStatus.kError
        return h.setSolution(solution) != error and h.setBasis(basis) != error

    def solve(self, p: StepProblem) -> StepSolution:
        box = p.lower is not None
        key = (box, p.rows.shape[0] if p.has_rows else 0)
        start = time.perf_counter_ns()
        if self.solver is None or key != self.key:
            self._setup(p, key)
            self.warm = None  # a basis of another model
        else:
            self._pass(p)
        hs = self._hs
        hot = self._start(p)
        self._allow_hot_start(hot)
        h = self.solver
        h.run()
        status = h.getModelStatus()
        if status != hs.HighsModelStatus.kOptimal:
            # A failure counts only once a cold start from a fresh model confirms it.
            hot = False
            self._setup(p, key)
            h = self.solver
            h.run()
            status = h.getModelStatus()
        elapsed = time.perf_counter_ns() - start
        if status != hs.HighsModelStatus.kOptimal:
            self.solver, self.warm = None, None  # the next step starts from a fresh model
            kind = Status.INFEASIBLE if status == hs.HighsModelStatus.kInfeasible else Status.ERROR
            raise StepFailure(kind, f"highs: {h.modelStatusToString(status)}")
        if hot:
            self.hot_steps += 1
        else:
            self.cold_steps += 1
        solution = h.getSolution()
        x = np.array(solution.col_value)
        self.warm = (x, h.getBasis())
        mult = partial(_highs_multipliers, p, solution, self.m, box)
        # one value, not the whole HighsInfo copied (~25 µs)
        iterations = int(h.getInfoValue("qp_iteration_count")[1])
        return StepSolution(x, elapsed, iterations=iterations, multipliers=mult)


def _highs_multipliers(p: StepProblem, solution, m: int, box: bool) -> np.ndarray:
    """HiGHS's row and column duals as multipliers: the opposite sign (qpsolvers negates
    them too)."""
    row_dual = np.array(solution.row_dual)
    z_box = -np.array(solution.col_dual) if box else None
    return kkt_multipliers(p, -row_dual[:m], z_box, -row_dual[m:])
