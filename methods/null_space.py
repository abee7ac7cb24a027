"""Null-space torque minimisation (Hollerbach & Suh 1987), SPEC §2 item 3.

Minimises ‖W τ‖² subject to Jθ̈ = r̈_d only (W = I, or diag(1/range) when
torque ranges are given); joint limits are ignored. Hollerbach and Suh's form

    θ̈ = J⁺r̈_d + N z,  N = I − J⁺J,  z = −(W H N)⁺ W (H J⁺r̈_d + b)

has the closed form (Kazerounian & Nedungadi 1988), with G = H⁻¹W⁻²H⁻¹,

    θ̈ = G Jᵀ(J G Jᵀ)⁻¹(r̈_d + JH⁻¹b) − H⁻¹b,

the same optimum computed with two Cholesky factorisations instead of two
SVDs. `formula = "projection"` runs the projection form literally (slower;
the tests check that both agree).
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from torqueopt_cli.exceptions import ConfigError

from .base import Method, MethodSettings, StepProblem, StepSolution
from .closed_form import RCOND_SINGULAR, cho_solve, cholesky, weighted_task_solution


class NullSpaceSettings(MethodSettings):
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

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        start = time.perf_counter_ns()
        if self.settings.formula == "projection":
            qdd = self._projection(problem)
        else:
            qdd = self._closed_form(problem)
        return StepSolution(qdd, time.perf_counter_ns() - start)

    def _closed_form(self, p: StepProblem) -> np.ndarray:
        H, b, J = p.inertia, p.bias, p.jacobian
        m = J.shape[0]
        L = cholesky(H)
        sol = cho_solve(L, np.column_stack([J.T, b]))
        hinv_jt = sol[:, :m]
        if self._w is not None:
            hinv_jt = hinv_jt / (self._w**2)[:, None]  # W⁻²H⁻¹Jᵀ
        g_jt = cho_solve(L, hinv_jt)  # H⁻¹W⁻²H⁻¹Jᵀ
        return weighted_task_solution(L, g_jt, J, p.rdd, sol[:, m])

    def _projection(self, p: StepProblem) -> np.ndarray:
        H, b, J, rdd = p.inertia, p.bias, p.jacobian, p.rdd
        cholesky(J @ J.T, "J Jᵀ (Jacobian rank loss)")
        J_pinv = np.linalg.pinv(J, rcond=RCOND_SINGULAR)
        N = np.eye(p.n) - J_pinv @ J
        WH = H if self._w is None else self._w[:, None] * H
        Wb = b if self._w is None else self._w * b
        qdd_p = J_pinv @ rdd
        # (WHN) has rank n − m: its pseudoinverse drops the m null directions.
        z = -np.linalg.pinv(WH @ N, rcond=1e-8) @ (WH @ qdd_p + Wb)
        return qdd_p + N @ z
