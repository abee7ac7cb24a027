"""Shared linear algebra of the closed-form methods: one equality-constrained QP.

Both closed-form methods solve

    min ½ xᵀQx + cᵀx   s.t.   J x = r,

whose optimum is the solution of the KKT system [[Q, Jᵀ], [J, 0]] [x; λ] = [−c; r]
(Q symmetric positive definite, J of full row rank). For the sizes here (n + m ≤ 13)
one LAPACK ``dgesv`` on a preallocated KKT matrix is the cheapest exact route from
Python: each further numpy or LAPACK call costs about as much as the factorisation.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from ..exceptions import Status, StepFailure

#: A KKT matrix whose LU factor has min |u_ii| / max |u_ii| below this is treated as
#: singular (an estimate of its reciprocal condition number): the methods then stop
#: with status ``singular`` rather than return accelerations amplified by ~1/rcond.
RCOND_SINGULAR = 1e-10

_gesv = lapack.dgesv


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
