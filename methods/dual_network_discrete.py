"""The discrete-time dual network: the explicit Euler iteration of the dual network's flow
(the paper's eq. 12), run to convergence at each control step.

A different, discrete-time method from `dual_network.DualNeuralNetwork` (which integrates
the flow exactly); its failures (``error`` or ``infeasible`` at its cap, by an LP) are in
`docs/dual_network.md`.
"""

from __future__ import annotations

import math
import time
from typing import ClassVar

import numpy as np
from pydantic import Field
from scipy.linalg import lapack

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods import dual_network_kernel as formulas
from torqueopt_cli.methods.accuracy import NetworkAccuracySettings
from torqueopt_cli.methods.base import Method, StepProblem, StepSolution
from torqueopt_cli.methods.network_common import (
    _compiled_kernels,
    _prepare,
    initial_state,
    sized_state,
)
from torqueopt_cli.methods.qp.rows import lp_failure

_INF = math.inf


class DiscreteDualNetworkSettings(NetworkAccuracySettings):
    tol_kind: ClassVar[str] = "discrete"
    step_factor: float = Field(
        1.8, gt=0, lt=2, description="Euler step h = step_factor / max(1, λ_max(A)), in τ units."
    )
    tol: float = Field(
        1e-12,
        gt=0,
        lt=1e-2,
        allow_inf_nan=False,
        description="Stop when ‖P(y − u) − y‖∞ ≤ tol·step scale (dimensionless).",
    )
    max_iter: int = Field(500000, ge=1, description="Iterations per step before failing.")
    warm_start: bool = Field(
        True, description="Start each step from the previous step's converged u (else from u0)."
    )
    u0: list[float] | None = Field(
        None, description="Initial state, m+n values (general rows' neurons: 0); default zeros."
    )


def _formulas(compiled: bool):
    """The dual network's formulas: compiled (`compiled.network`) or as Python."""
    kernels = _compiled_kernels() if compiled else None
    return formulas if kernels is None else kernels.network


class DiscreteDualNetwork(Method):
    """Euler iteration of (12), run to convergence at every control step."""

    name = "dual_network_discrete"
    Settings = DiscreteDualNetworkSettings
    stateful = True
    constraints = frozenset({"bounds", "rows"})
    follows_criterion = True
    description = "discrete-time dual network: Euler iteration of (12) to convergence"

    def __init__(self, settings: DiscreteDualNetworkSettings | None = None):
        super().__init__(settings if settings is not None else DiscreteDualNetworkSettings())
        self._u: np.ndarray | None = None
        self._u0: np.ndarray | None = None

    def state_size(self, n: int, m: int) -> int:
        return n + m

    @classmethod
    def state_multipliers(cls, state: np.ndarray, n: int, m: int):
        """y = −u_task, z_box = −u_joint: the network's equilibrium has Wθ̈ + c = Jᵀu_task +
        u_joint, u_joint ≥ 0 at a lower bound and ≤ 0 at an upper (docs/dual_network.md)."""
        if state is None or state.shape[1] != m + n:
            return None
        return -state[:, :m], -state[:, m : m + n]

    def reset(self, n: int, m: int) -> None:
        self._u0 = initial_state(self.settings.u0, n + m, f"methods.{self.name}.u0")
        self._u = self._u0.copy()

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        start = time.perf_counter_ns()
        st = self.settings
        k = problem.n + problem.m
        if self._u is None or self._u0.size != k:
            self.reset(problem.n, problem.m)
        d = _prepare(problem, _formulas(True))
        A, q, lo, hi = d.A, d.q, d.lo, d.hi
        lam_max = float(lapack.dsyevd(A, compute_v=0)[0][-1])
        h = st.step_factor / max(1.0, lam_max)
        # one neuron per component (m + n + p): new row neurons start at 0 (`sized_state`)
        u = sized_state(self._u if st.warm_start else self._u0, d.N).copy()
        scale = 1.0 + max(float(np.abs(q).max()), d.rfin, float(np.abs(u).max()))
        tol = st.tol * scale
        blow = 1e12 * scale
        y = np.empty_like(u)
        w = np.empty_like(u)
        it = 0
        res = _INF
        check = 8
        while True:
            np.dot(A, u, out=y)
            y -= q
            np.subtract(y, u, out=w)
            np.maximum(w, lo, out=w)
            np.minimum(w, hi, out=w)
            w -= y  # w = P(y − u) − y
            if it % check == 0:
                res = float(np.abs(w).max())
                if res <= tol:
                    break
                if not res < _INF or not float(np.abs(u).max()) < blow:
                    raise StepFailure(
                        Status.DIVERGED, f"discrete dual network diverged after {it} iterations"
                    )
            if it >= st.max_iter:
                # Not settling is no proof of inconsistent constraints (it converges
                # linearly): an LP tells, as for a QP backend stopped at its limit.
                raise lp_failure(
                    f"discrete dual network not converged after {it} iterations "
                    f"(residual {res:.3e} > {tol:.3e})",
                    problem,
                )
            w *= h
            u += w
            it += 1
        if commit:
            self._u = u
        qdd = d.X[:, : d.N] @ u - d.X[:, d.N]
        return StepSolution(
            qdd=qdd,
            solve_time_ns=time.perf_counter_ns() - start,
            iterations=it,
            residual=res,
            state=u[:k].copy(),
        )


DISCRETE_METHODS: list[type[Method]] = [DiscreteDualNetwork]
__all__ = [
    "DISCRETE_METHODS",
    "DiscreteDualNetwork",
    "DiscreteDualNetworkSettings",
]
