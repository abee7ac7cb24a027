"""The step problem's criterion ½θ̈ᵀWθ̈ + qᵀθ̈ as the neural solvers of `lvi_pdnn` and
`simplified_dual_network` read it (`StepProblem.W`, `StepProblem.c`: the run's criterion,
docs/criteria.md).
"""

from __future__ import annotations

import numpy as np

from torqueopt_cli.methods.base import StepProblem


def criterion(problem: StepProblem) -> tuple[np.ndarray, np.ndarray]:
    """(W, q) of the step's QP: the criterion's cost (W = H and q = b, the bias in [N·m], for the
    paper's), shapes (n, n) and (n,).

    Returns:
        W and q as contiguous float arrays.
    """
    return (np.ascontiguousarray(problem.W, dtype=float),
            np.ascontiguousarray(problem.c, dtype=float))  # fmt: skip
