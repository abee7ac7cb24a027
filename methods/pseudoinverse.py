"""Inertia-weighted pseudoinverse (Nedungadi & Kazerounian 1989), an alternative to
the dual network on the same QP (9) without its bounds (docs/paper.md).

Minimises τᵀH⁻¹τ subject to Jθ̈ = r̈_d only; joint limits are ignored.

    θ̈ = H⁻¹Jᵀ(JH⁻¹Jᵀ)⁻¹(r̈_d + JH⁻¹b) − H⁻¹b

This is the minimiser of ½θ̈ᵀHθ̈ + bᵀθ̈ (= ½τᵀH⁻¹τ up to a constant) subject to
Jθ̈ = r̈_d, computed from its KKT system (`closed_form.EqualityQP`). Its own law: the
run's criterion does not apply; `null_space_damping` = k_d [1/s] adds −k_d(I − J⁺J)θ̇.
"""

from __future__ import annotations

import time

import numpy as np

from torqueopt_cli.methods.base import (
    PSEUDOINVERSE,
    CompiledStep,
    Method,
    StepProblem,
    StepSolution,
)
from torqueopt_cli.methods.closed_form import EqualityQP, NullSpaceDampingSettings, damp_null_space


class InertiaWeightedPseudoinverse(Method):
    name = "pseudoinverse"
    compile_seconds = 3.0  # measured, see `Method.compile_seconds`
    Settings = NullSpaceDampingSettings
    uses_bounds = False
    description = "inertia-weighted pseudoinverse (Nedungadi-Kazerounian), ignores joint limits"

    def reset(self, n: int, m: int) -> None:
        self._kkt = EqualityQP(n, m)

    def compiled_step(self) -> CompiledStep | None:
        if self.settings.null_space_damping:  # the kernel is the undamped law
            return None
        return CompiledStep(PSEUDOINVERSE, np.zeros(0))

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        start = time.perf_counter_ns()
        kkt = getattr(self, "_kkt", None)
        if kkt is None or kkt.n != problem.n or kkt.m != problem.m:
            self.reset(problem.n, problem.m)
            kkt = self._kkt
        qdd = kkt.solve(problem.inertia, problem.bias, problem.jacobian, problem.rdd)
        qdd = damp_null_space(qdd, problem, self.settings.null_space_damping)
        return StepSolution(qdd, time.perf_counter_ns() - start)
