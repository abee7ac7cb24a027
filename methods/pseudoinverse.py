"""Inertia-weighted pseudoinverse (Nedungadi & Kazerounian 1989), SPEC §2 item 2.

Minimises τᵀH⁻¹τ subject to Jθ̈ = r̈_d only; joint limits are ignored.

    θ̈ = H⁻¹Jᵀ(JH⁻¹Jᵀ)⁻¹(r̈_d + JH⁻¹b) − H⁻¹b
"""

from __future__ import annotations

import time

import numpy as np

from .base import Method, StepProblem, StepSolution
from .closed_form import cho_solve, cholesky, weighted_task_solution


class InertiaWeightedPseudoinverse(Method):
    name = "pseudoinverse"
    uses_bounds = False
    description = "inertia-weighted pseudoinverse (Nedungadi-Kazerounian), ignores joint limits"

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        start = time.perf_counter_ns()
        H, b, J = problem.inertia, problem.bias, problem.jacobian
        m = J.shape[0]
        L = cholesky(H)
        # H⁻¹Jᵀ and H⁻¹b from one factorisation and one multi-RHS solve.
        rhs = np.empty((J.shape[1], m + 1))
        rhs[:, :m] = J.T
        rhs[:, m] = b
        sol = cho_solve(L, rhs)
        qdd = weighted_task_solution(L, sol[:, :m], J, problem.rdd, sol[:, m])
        return StepSolution(qdd, time.perf_counter_ns() - start)
