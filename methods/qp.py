"""Direct QP of (9) through `qpsolvers`: one method variant per installed backend.

The variant for backend ``X`` is registered as ``qp:X``. Each backend gets
high-accuracy defaults so that the benchmark compares methods, not
tolerances; `solver_options` overrides them.
"""

from __future__ import annotations

import time
import warnings
from typing import Any, ClassVar

import numpy as np
import qpsolvers
from pydantic import Field

from torqueopt_cli.exceptions import StepFailure

from .base import Method, MethodSettings, StepProblem, StepSolution

#: Backends that torqueopt knows, with the pip extra or package that brings each.
KNOWN_BACKENDS: dict[str, str] = {
    "proxqp": "proxsuite (a core dependency)",
    "clarabel": "clarabel (a core dependency)",
    "daqp": "pip install 'torqueopt[solvers]'",
    "osqp": "pip install 'torqueopt[solvers]'",
    "quadprog": "pip install 'torqueopt[solvers]'",
    "piqp": "pip install 'torqueopt[solvers]'",
    "highs": "pip install 'torqueopt[solvers]'",
    "cvxopt": "pip install cvxopt",
    "ecos": "pip install ecos",
    "scs": "pip install scs",
    "qpalm": "pip install qpalm",
    "hpipm": "pip install hpipm_python",
    "qpoases": "pip install qpoases",
    "gurobi": "pip install gurobipy (commercial licence)",
    "mosek": "pip install mosek (commercial licence)",
}

#: Accuracy defaults per backend (their own option names).
DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 200000},
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9},
    "ecos": {"abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10},
}


def installed_backends() -> list[str]:
    """qpsolvers backends importable on this machine, sorted."""
    return sorted(qpsolvers.available_solvers)


class QPSettings(MethodSettings):
    solver_options: dict[str, Any] = Field(
        default_factory=dict, description="Backend options passed to qpsolvers (override defaults)."
    )


class DirectQP(Method):
    """Solve (9) at every step with one qpsolvers backend."""

    Settings = QPSettings
    backend: ClassVar[str] = ""
    name = "qp"
    description = "direct QP of (9)"

    def reset(self, n: int, m: int) -> None:
        self._options = {**DEFAULT_OPTIONS.get(self.backend, {}), **self.settings.solver_options}
        self._x0: np.ndarray | None = None

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        qp = qpsolvers.Problem(
            P=problem.inertia,
            q=problem.bias,
            A=problem.jacobian,
            b=problem.rdd,
            lb=problem.lower,
            ub=problem.upper,
        )
        start = time.perf_counter_ns()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = qpsolvers.solve_problem(
                    qp, solver=self.backend, initvals=self._x0, **self._options
                )
        except Exception as exc:  # backends raise their own types
            raise StepFailure("error", f"{self.backend}: {type(exc).__name__}: {exc}") from exc
        elapsed = time.perf_counter_ns() - start
        if not sol.found or sol.x is None or not np.all(np.isfinite(sol.x)):
            raise StepFailure("infeasible", f"{self.backend} found no solution of the QP")
        if commit:
            self._x0 = sol.x
        state = None if sol.y is None else np.asarray(sol.y, dtype=float)
        return StepSolution(np.asarray(sol.x, dtype=float), elapsed, state=state)


def make_variant(backend: str) -> type[DirectQP]:
    """A `DirectQP` subclass bound to one backend, registered as ``qp:<backend>``."""
    return type(
        f"DirectQP_{backend}",
        (DirectQP,),
        {
            "backend": backend,
            "name": f"qp:{backend}",
            "description": f"direct QP of (9) with {backend} (through qpsolvers)",
        },
    )
