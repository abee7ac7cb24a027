"""Null-space torque minimisation (Hollerbach & Suh 1987), an alternative to the dual
network on the same task (docs/paper.md).

Minimises ‖W τ‖² subject to Jθ̈ = r̈_d only (W = I, or diag(1/range) when
torque ranges are given); joint limits are ignored. Hollerbach and Suh's form

    θ̈ = J⁺r̈_d + N z,  N = I − J⁺J,  z = −(W H N)⁺ W (H J⁺r̈_d + b)

has the closed form (Kazerounian & Nedungadi 1988), with G = H⁻¹W⁻²H⁻¹,

    θ̈ = G Jᵀ(J G Jᵀ)⁻¹(r̈_d + JH⁻¹b) − H⁻¹b,

the minimiser of ½θ̈ᵀ(HW²H)θ̈ + (HW²b)ᵀθ̈ (= ½‖Wτ‖² up to a constant) subject
to Jθ̈ = r̈_d; ``formula = "closed_form"`` computes it from that QP's KKT system
(`closed_form.EqualityQP`, one LU instead of two SVDs). `formula = "projection"`
runs the projection form literally (slower; the tests check that both agree).

Its own law: the run's criterion does not apply. `null_space_damping` = k_d [1/s] adds
−k_d(I − J⁺J)θ̇ to θ̈ (the classical cure of its self-motion instability, docs/criteria.md).
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from torqueopt_cli.exceptions import ConfigError, Status, StepFailure
from torqueopt_cli.methods.base import NULL_SPACE, CompiledStep, Method, StepProblem, StepSolution
from torqueopt_cli.methods.closed_form import (
    RCOND_SINGULAR,
    EqualityQP,
    NullSpaceDampingSettings,
    damp_null_space,
)


class NullSpaceSettings(NullSpaceDampingSettings):
    torque_ranges: list[float] | None = Field(
        default=None,
        description="Per-joint torque range in [N·m]; weights τ by 1/range (None: unweighted).",
    )
    formula: Literal["closed_form", "projection"] = "closed_form"

    @field_validator("torque_ranges")
    @classmethod
    def _positive(cls, v):
        if v is not None and any(not (x > 0 and np.isfinite(x)) for x in v):
            raise ValueError("every torque range must be a finite positive number")
        return v


class NullSpace(Method):
    name = "null_space"
    compile_seconds = 4.0  # measured, see `Method.compile_seconds`
    Settings = NullSpaceSettings
    uses_bounds = False
    description = "null-space torque minimisation (Hollerbach-Suh), ignores joint limits"

    def reset(self, n: int, m: int) -> None:
        ranges = self.settings.torque_ranges
        if ranges is not None and len(ranges) != n:
            raise ConfigError(
                "methods.null_space.torque_ranges", f"needs {n} values, one per joint", ranges
            )
        self._w = None if ranges is None else 1.0 / np.asarray(ranges, dtype=float)
        self._kkt = EqualityQP(n, m)
        self._n = n

    def compiled_step(self) -> CompiledStep | None:
        if self.settings.formula != "closed_form" or self.settings.null_space_damping:
            return None
        w = np.ones(self._n) if self._w is None else self._w  # W = I: exact ones
        return CompiledStep(NULL_SPACE, w.copy())

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        start = time.perf_counter_ns()
        if self.settings.formula == "projection":
            qdd = self._projection(problem)
        else:
            qdd = self._closed_form(problem)
        qdd = damp_null_space(qdd, problem, self.settings.null_space_damping)
        return StepSolution(qdd, time.perf_counter_ns() - start)

    def _closed_form(self, p: StepProblem) -> np.ndarray:
        H, b = p.inertia, p.bias
        kkt = getattr(self, "_kkt", None)
        if kkt is None or kkt.n != p.n or kkt.m != p.m:
            self.reset(p.n, p.m)
            kkt = self._kkt
        if self._w is None:
            Q, c = H @ H, H @ b  # H W²H and H W²b with W = I (H is symmetric)
        else:
            WH = self._w[:, None] * H
            Q, c = WH.T @ WH, WH.T @ (self._w * b)
        return kkt.solve(Q, c, p.jacobian, p.rdd)

    def _projection(self, p: StepProblem) -> np.ndarray:
        H, b, J, rdd = p.inertia, p.bias, p.jacobian, p.rdd
        # J Jᵀ must be safely invertible for J⁺ (the same test as the closed form's).
        w = np.linalg.eigvalsh(J @ J.T)
        if not w[0] >= RCOND_SINGULAR * w[-1] or not w[-1] > 0.0:
            raise StepFailure(Status.SINGULAR, "J Jᵀ is singular (Jacobian rank loss)")
        J_pinv = np.linalg.pinv(J, rcond=RCOND_SINGULAR)
        N = np.eye(p.n) - J_pinv @ J
        WH = H if self._w is None else self._w[:, None] * H
        Wb = b if self._w is None else self._w * b
        qdd_p = J_pinv @ rdd
        # (WHN) has rank n − m: its pseudoinverse drops the m null directions.
        z = -np.linalg.pinv(WH @ N, rcond=1e-8) @ (WH @ qdd_p + Wb)
        return qdd_p + N @ z
