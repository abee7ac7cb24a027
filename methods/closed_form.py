"""Shared linear algebra of the closed-form methods: one equality-constrained QP.

Both closed-form methods solve

    min ½ xᵀQx + cᵀx   s.t.   J x = r,

whose optimum is the solution of the KKT system [[Q, Jᵀ], [J, 0]] [x; λ] = [−c; r]
(Q symmetric positive definite, J of full row rank). For the sizes here (n + m ≤ 13)
one LAPACK ``dgesv`` on a preallocated KKT matrix is the cheapest exact route from
Python: each further numpy or LAPACK call costs about as much as the factorisation.

Both have their own law and ignore the run's criterion; instead they take the setting
`null_space_damping` (k_d [1/s]), which adds −k_d(I − J⁺J)θ̇ to θ̈ (`damp_null_space`).
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field
from scipy.linalg import lapack

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.base import MethodSettings, StepProblem

#: A KKT matrix whose LU factor has min |u_ii| / max |u_ii| below this is treated as
#: singular (an estimate of its reciprocal condition number): the methods then stop
#: with status ``singular`` rather than return accelerations amplified by ~1/rcond.
RCOND_SINGULAR = 1e-10

_gesv = lapack.dgesv


class NullSpaceDampingSettings(MethodSettings):
    null_space_damping: Annotated[float, Field(ge=0, allow_inf_nan=False, strict=True)] = Field(
        0.0,
        description="k_d in [1/s]: adds −k_d(I − J⁺J)θ̇ to θ̈, damping the self-motion the task "
        "does not see (0: off, the method's own law, on its compiled kernel)",
    )


def damp_null_space(qdd: np.ndarray, problem: StepProblem, kd: float) -> np.ndarray:
    """θ̈ − k_d(I − J⁺J)θ̇ (J⁺ the Moore–Penrose inverse; J(I − J⁺J) = 0: the task is kept).

    Args:
        qdd: The method's θ̈ in [rad/s²], shape (n,).
        problem: The step (θ̇ from `problem.qd`; None: no motion to damp).
        kd: k_d in [1/s] (0: θ̈ unchanged).
    """
    if kd == 0.0 or problem.qd is None:
        return qdd
    J, qd = problem.jacobian, problem.qd
    # (I − J⁺J)θ̇ = θ̇ − Jᵀ(JJᵀ)⁻¹Jθ̇ (J of full row rank: the loop checks its rank).
    task = J.T @ np.linalg.solve(J @ J.T, J @ qd)
    return qdd - kd * (qd - task)


class EqualityQP:
    """KKT solve of min ½xᵀQx + cᵀx s.t. Jx = r, with buffers allocated once.

    Args:
        n: Number of variables (joints).
        m: Number of equality rows (task coordinates).
    """

    def __init__(self, n: int, m: int):
        self.n, self.m = n, m
        self._kkt = np.zeros((n + m, n + m))
        self._rhs = np.zeros(n + m)

    def solve(self, Q: np.ndarray, c: np.ndarray, J: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The minimiser x, shape (n,); `StepFailure(Status.SINGULAR)` for a singular system."""
        n = self.n
        K, rhs = self._kkt, self._rhs
        K[:n, :n] = Q
        K[:n, n:] = J.T
        K[n:, :n] = J
        np.negative(c, out=rhs[:n])
        rhs[n:] = r
        lu, _, x, info = _gesv(K, rhs)
        # Python floats: for a 9×9 factor this beats numpy's reductions.
        d = [abs(v) for v in lu.diagonal().tolist()]
        lo, hi = min(d), max(d)
        if info != 0 or not lo >= RCOND_SINGULAR * hi:  # also catches NaN
            raise StepFailure(
                Status.SINGULAR,
                "the KKT matrix [[Q, Jᵀ], [J, 0]] is singular (Jacobian rank loss; "
                f"rcond ~{lo / hi if hi else 0.0:.1e})",
            )
        return x[:n]
