"""Shared linear algebra of the closed-form methods."""

from __future__ import annotations

import numpy as np

from torqueopt_cli.exceptions import StepFailure

#: A task matrix whose reciprocal condition number falls below this is treated
#: as singular: the methods then stop with status ``singular`` rather than
#: return accelerations amplified by ~1/rcond.
RCOND_SINGULAR = 1e-10


def check_conditioning(matrix: np.ndarray, what: str) -> None:
    """Raise `StepFailure("singular")` when `matrix` is numerically singular."""
    s = np.linalg.svd(matrix, compute_uv=False)
    if not np.all(np.isfinite(s)) or s[-1] <= RCOND_SINGULAR * max(s[0], 1e-300):
        raise StepFailure("singular", f"{what} is singular (rcond {s[-1] / max(s[0], 1e-300):.1e})")


def cholesky(inertia: np.ndarray) -> np.ndarray:
    """Cholesky factor L of H (H = L Lᵀ); `singular` when H is not SPD."""
    try:
        return np.linalg.cholesky(inertia)
    except np.linalg.LinAlgError as exc:
        raise StepFailure("singular", "inertia matrix is not positive definite") from exc
