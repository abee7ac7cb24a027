"""qpsolvers' generic path: a step's QP through `qpsolvers.solve_problem`.

Every backend without a native fast path (`torqueopt_cli.methods.qp.NATIVE`) goes this way,
and every one with ``api = "qpsolvers"``; its failures are classified by an LP
(`rows.lp_failure`), its duals turned into the step's multipliers (`_generic_multipliers`).
"""

from __future__ import annotations

import time
import warnings
from functools import partial
from typing import Any

import numpy as np
import qpsolvers

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.base import StepProblem, StepSolution
from torqueopt_cli.methods.qp.rows import kkt_multipliers, lp_failure, row_sides, rows_from_sides


def generic_solve(
    backend: str,
    problem: StepProblem,
    x0: np.ndarray | None,
    options: dict[str, Any],
    row_options: dict[str, Any],
) -> tuple[StepSolution, np.ndarray]:
    """One step on qpsolvers' generic path, warm-started from `x0` (None: cold).

    Args:
        backend: qpsolvers' name of the backend.
        problem: The step's problem.
        x0: The last committed θ̈ in [rad/s²], shape (n,), or None.
        options: The backend's options for a step without general rows.
        row_options: Its options for a step with rows.

    Returns:
        The step's solution and its θ̈ as the backend gave it (the next step's `x0`).

    Raises:
        StepFailure: The backend raised or found no solution (classified by an LP).
    """
    G, h = row_sides(problem)
    if G is not None and G.shape[0] == 0:
        G = h = None  # every side free
    qp = qpsolvers.Problem(
        P=problem.W,
        q=problem.c,
        G=G,
        h=h,
        A=problem.jacobian,
        b=problem.rdd,
        lb=problem.lower,
        ub=problem.upper,
    )
    options = options if G is None else row_options
    start = time.perf_counter_ns()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = qpsolvers.solve_problem(qp, solver=backend, initvals=x0, **options)
            if x0 is not None and not _found(sol):
                # As on the native paths: a failure counts only once a cold start
                # confirms it (proxqp warm-started with rows called feasible steps
                # infeasible).
                sol = qpsolvers.solve_problem(qp, solver=backend, **options)
    except Exception as exc:  # backends raise their own types
        raise StepFailure(Status.ERROR, f"{backend}: {type(exc).__name__}: {exc}") from exc
    elapsed = time.perf_counter_ns() - start
    if not _found(sol):
        # qpsolvers does not classify a backend's failure: tell an infeasible problem
        # from a backend failure by checking the constraints alone, and keep the
        # backend's own status (where qpsolvers passes it on) in the message.
        own = _backend_status(sol)
        said = f"{backend}: {own}" if own else f"{backend}: no solution"
        raise lp_failure(said, problem)
    solution = StepSolution(
        np.asarray(sol.x, dtype=float),
        elapsed,
        multipliers=partial(_generic_multipliers, problem, sol),
    )
    return solution, sol.x


def _generic_multipliers(problem: StepProblem, sol: qpsolvers.Solution) -> np.ndarray | None:
    """qpsolvers' duals of a step as `StepSolution.multipliers` (None where it gave none, or
    not all: a backend wrapper that leaves z_box or z unset gets its multipliers recovered,
    not zeros taken for its own)."""
    if sol.y is None or len(sol.y) != problem.m:
        return None
    z_box = None
    if problem.lower is not None:
        if sol.z_box is None or len(sol.z_box) != problem.n:
            return None
        z_box = sol.z_box
    z_rows = None
    if problem.has_rows:
        G, _ = row_sides(problem)
        if sol.z is None or len(sol.z) != G.shape[0]:
            return None
        z_rows = rows_from_sides(problem, np.asarray(sol.z, dtype=float))
    return kkt_multipliers(problem, sol.y, z_box, z_rows)


def _found(sol: qpsolvers.Solution) -> bool:
    """Whether qpsolvers' solution holds a finite θ̈."""
    return bool(sol.found) and sol.x is not None and bool(np.all(np.isfinite(sol.x)))


def _backend_status(sol: qpsolvers.Solution) -> str | None:
    """The backend's own status in qpsolvers' extras (clarabel's ``status``, the ``info.status``
    of osqp, piqp and proxqp), as text; None where qpsolvers keeps none (daqp, highs, quadprog)."""
    extras = getattr(sol, "extras", None) or {}
    status = extras.get("status")
    if status is None and "info" in extras:
        status = getattr(extras["info"], "status", None)
    if status is None:
        return None
    return str(getattr(status, "name", status))
