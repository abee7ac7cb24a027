"""Shared linear algebra of the closed-form methods.

LAPACK is called directly (`scipy.linalg.lapack`): for 6×6 matrices the
wrappers of `numpy.linalg` cost ten times the factorisation itself.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from torqueopt_cli.exceptions import StepFailure

#: A task matrix whose reciprocal condition number (estimated from its
#: Cholesky factor's diagonal, squared) falls below this is treated as
#: singular: the methods then stop with status ``singular`` rather than return
#: accelerations amplified by ~1/rcond.
RCOND_SINGULAR = 1e-10

_potrf = lapack.dpotrf
_potrs = lapack.dpotrs


def cholesky(matrix: np.ndarray, what: str = "inertia matrix") -> np.ndarray:
    """Lower Cholesky factor of an SPD matrix; `StepFailure("singular")` otherwise."""
    L, info = _potrf(matrix, lower=1, clean=0)
    if info != 0:
        raise StepFailure("singular", f"{what} is not positive definite")
    # Python floats: for a 3×3 or 6×6 factor this beats numpy's reductions.
    d = L.diagonal().tolist()
    lo, hi = min(d), max(d)
    if not (lo > 0.0 and (lo / hi) ** 2 >= RCOND_SINGULAR):  # also catches NaN
        raise StepFailure("singular", f"{what} is singular (rcond ~{(lo / hi) ** 2:.1e})")
    return L


def cho_solve(L: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve (L Lᵀ) x = rhs."""
    x, info = _potrs(L, rhs, lower=1)
    if info != 0:  # pragma: no cover - only on malformed input
        raise StepFailure("error", f"dpotrs failed (info {info})")
    return x


def weighted_task_solution(
    H_factor: np.ndarray, G_jt: np.ndarray, J: np.ndarray, rdd: np.ndarray, hinv_b: np.ndarray
) -> np.ndarray:
    """θ̈ = G Jᵀ (J G Jᵀ)⁻¹ (r̈_d + J H⁻¹b) − H⁻¹b, given G Jᵀ and H⁻¹b.

    The inertia-weighted pseudoinverse (G = H⁻¹) and the torque-norm optimum
    (G = H⁻¹W⁻²H⁻¹) share this form.
    """
    A = J @ G_jt
    L = cholesky(A, "the task matrix J G Jᵀ (Jacobian rank loss)")
    lam = cho_solve(L, rdd + J @ hinv_b)
    return G_jt @ lam - hinv_b
