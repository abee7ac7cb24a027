"""Inertia-weighted pseudoinverse (Nedungadi & Kazerounian 1989), SPEC §2 item 2.

Minimises τᵀH⁻¹τ subject to Jθ̈ = r̈_d only; joint limits are ignored.

    θ̈ = H⁻¹Jᵀ(JH⁻¹Jᵀ)⁻¹(r̈_d + JH⁻¹b) − H⁻¹b
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla

from .base import Method, StepProblem, StepSolution
from .closed_form import check_conditioning, cholesky


class InertiaWeightedPseudoinverse(Method):
    name = "pseudoinverse"
    uses_bounds = False
    description = "inertia-weighted pseudoinverse (Nedungadi-Kazerounian), ignores joint limits"

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        start = time.perf_counter_ns()
        H, b, J, rdd = problem.inertia, problem.bias, problem.jacobian, problem.rdd
        L = cholesky(H)
        # H⁻¹Jᵀ and H⁻¹b from one Cholesky factorisation.
        Hinv_JT = sla.cho_solve((L, True), J.T)
        Hinv_b = sla.cho_solve((L, True), b)
        A = J @ Hinv_JT
        check_conditioning(A, "J H⁻¹ Jᵀ")
        lam = np.linalg.solve(A, rdd + J @ Hinv_b)
        qdd = Hinv_JT @ lam - Hinv_b
        return StepSolution(qdd, time.perf_counter_ns() - start)
