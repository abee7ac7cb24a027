"""Null-space torque minimisation (Hollerbach & Suh 1987), SPEC §2 item 3.

Minimises ‖W τ‖² subject to Jθ̈ = r̈_d only (W = I, or diag(1/range) when
torque ranges are given); joint limits are ignored.

    θ̈ = J⁺r̈_d + N z,  N = I − J⁺J,  z = −(W H N)⁺ W (H J⁺r̈_d + b)
"""

from __future__ import annotations

import time

import numpy as np
from pydantic import Field, field_validator

from .base import Method, MethodSettings, StepProblem, StepSolution
from .closed_form import RCOND_SINGULAR, check_conditioning


class NullSpaceSettings(MethodSettings):
    torque_ranges: list[float] | None = Field(
        default=None,
        description="Per-joint torque range in [N·m]; weights τ by 1/range (None: unweighted).",
    )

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
            from torqueopt_cli.exceptions import ConfigError

            raise ConfigError(
                "methods.null_space.torque_ranges", f"needs {n} values, one per joint", ranges
            )
        self._w = None if ranges is None else 1.0 / np.asarray(ranges, dtype=float)

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        start = time.perf_counter_ns()
        H, b, J, rdd = problem.inertia, problem.bias, problem.jacobian, problem.rdd
        check_conditioning(J @ J.T, "J Jᵀ")
        J_pinv = np.linalg.pinv(J, rcond=RCOND_SINGULAR)
        N = np.eye(problem.n) - J_pinv @ J
        WH = H if self._w is None else self._w[:, None] * H
        Wb = b if self._w is None else self._w * b
        qdd_p = J_pinv @ rdd
        # N z ranges over the null space; (WHN)⁺ picks the least-norm z, and
        # N(WHN)⁺ = (WHN)⁺ because the row space of WHN lies in range(N).
        rcond = 1e-8
        z = -np.linalg.pinv(WH @ N, rcond=rcond) @ (WH @ qdd_p + Wb)
        qdd = qdd_p + N @ z
        return StepSolution(qdd, time.perf_counter_ns() - start)
