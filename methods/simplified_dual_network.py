"""Liu & Wang's simplified dual neural network (IEEE Trans. Neural Networks 17(6), 2006).

For the step QP min ½xᵀWx + qᵀx s.t. Jx = d, l ≤ Ex ≤ h with E = [I; R] (the joint bounds
and the general rows: the equality is eliminated in closed form, only the inequality rows
get neurons),

    ε u̇ = −Ex + g(Ex − u),   x = M Eᵀu + s,
    M = W⁻¹ − W⁻¹Jᵀ(JW⁻¹Jᵀ)⁻¹JW⁻¹,   s = −Mq + W⁻¹Jᵀ(JW⁻¹Jᵀ)⁻¹d,

g the clip onto [l, h]. With y = Ex = A u − q_E, A = E M Eᵀ (symmetric PSD) and q_E = −E s
this is ε u̇ = P(y − u) − y: the dual network's form (`dual_network`) with other problem
data. So the network is integrated by the dual network's exact piecewise scheme (closed
form per piece, rigorous switching times, the settled-piece proof), unchanged; only the
data (`_data`) and the neuron count (n + p instead of m + n + p) differ. Derivation,
equations and error statement: `docs/networks.md`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from pydantic import Field
from scipy.linalg import lapack

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods import dual_network_kernel as formulas
from torqueopt_cli.methods.accuracy import NetworkAccuracySettings
from torqueopt_cli.methods.base import (
    SIMPLIFIED_DUAL_NETWORK,
    CompiledStep,
    StepProblem,
    StepSolution,
)
from torqueopt_cli.methods.closed_form import RCOND_SINGULAR
from torqueopt_cli.methods.criterion import criterion
from torqueopt_cli.methods.dual_network import DualNeuralNetwork
from torqueopt_cli.methods.dual_network_kernel import KIND_SWITCH
from torqueopt_cli.methods.network_common import Scaling, _rows, _StepData, jacobi_scaled

_INF = math.inf


class SimplifiedDualNetworkSettings(NetworkAccuracySettings):
    epsilon: float = Field(
        1e-6, gt=0, allow_inf_nan=False,
        description="Time constant ε in [s] (the dual network's c; default 1e-6).",
    )  # fmt: skip
    u0: list[float] | None = Field(
        None,
        description="Initial state u(0), n values (the joint-bound neurons, [N·m]; those of "
        "general rows start at 0); default zeros. With warm_start: where the flow to the "
        "first equilibrium starts.",
    )
    tol: float = Field(
        1e-12, gt=0, lt=1e-3, allow_inf_nan=False,
        description="Relative tolerance of event location / hysteresis (dimensionless).",
    )  # fmt: skip
    warm_start: bool = Field(
        True,
        description="Start the run at the equilibrium of its first problem (the flow from "
        "u0 to t = ∞ before the first step: settled before the motion starts, as the "
        "paper's configs assume). False: the cold start from u0, whose first control "
        "periods apply an unconverged θ̈ (u0 = 0: a free fall, a task error of millimetres).",
    )
    null_rtol: float = Field(
        1e-10, gt=0, lt=1e-3, allow_inf_nan=False,
        description="Eigenvalues of A_SS below null_rtol·trace(A) are exact null modes "
        "(dimensionless; A = EMEᵀ has the m-dimensional null space Eᵀv ∈ range Jᵀ).",
    )  # fmt: skip
    max_pieces: int = Field(
        10000, ge=1, description="Safety cap on linear pieces per call (exceeded: error)."
    )
    scaling: Scaling = Field(
        "auto",
        description="Solve the step QP in Jacobi-scaled variables x/s, s = diag(W)^(-1/2) "
        "(the same optimum; `network_common.jacobi_scaled`): 'auto' under a criterion other "
        "than the paper's (whose runs stay as published), 'jacobi' always, 'none' never.",
    )
    compiled: bool = Field(
        True,
        description="Run steps whose pattern is proven final as one numba kernel (also on "
        "the compiled loop) and the formulas compiled; False: plain Python only.",
    )


def _chol_solve(W: np.ndarray, rhs: np.ndarray, what: str) -> np.ndarray:
    """W⁻¹·rhs by LAPACK's Cholesky (dposv).

    Raises:
        StepFailure: ``singular`` when W is not positive definite, or so ill-conditioned
            (min/max of the factor's squared diagonal below `RCOND_SINGULAR`, the equality
            solve's threshold) that the elimination would amplify rounding by ~1/rcond.
    """
    L, X, info = lapack.dposv(W, rhs, lower=1)
    diag = np.abs(np.diagonal(L)) ** 2
    if info != 0 or not diag.min() >= RCOND_SINGULAR * diag.max():  # also catches NaN
        raise StepFailure(Status.SINGULAR, f"{what} is not positive definite")
    return X


def network_data(problem: StepProblem, f=formulas) -> _StepData:
    """A = EMEᵀ, q_E = −Es, the box [l, h] of E and X = [MEᵀ | −s] (x = X[:, :N]u − X[:, N]).

    Args:
        problem: The step's problem.
        f: Where the dual network's formulas come from (compiled or Python).

    Raises:
        StepFailure: ``singular`` (W or JW⁻¹Jᵀ not positive definite), ``error`` (data not
            finite, rows of the wrong shape), ``no_equilibrium`` (an empty box).
    """
    W, q = criterion(problem)
    J = np.ascontiguousarray(problem.jacobian, dtype=float)
    d_task = np.ascontiguousarray(problem.rdd, dtype=float)
    m, n = J.shape
    R, rlo, rhi = _rows(problem, n)
    p = R.shape[0]
    N = n + p
    E = np.vstack([np.eye(n), R])
    if not (np.isfinite(W).all() and np.isfinite(q).all() and np.isfinite(J).all()
            and np.isfinite(d_task).all() and np.isfinite(R).all()):  # fmt: skip
        raise StepFailure(Status.ERROR, "problem data are not finite")
    # W⁻¹[Jᵀ | Eᵀ | q] in one factorisation.
    Y = _chol_solve(W, np.hstack([J.T, E.T, q[:, None]]), "inertia matrix")
    WJt, WEt, Wq = Y[:, :m], Y[:, m : m + N], Y[:, m + N]
    # (JW⁻¹Jᵀ)⁻¹ J W⁻¹ [Eᵀ | q], and (JW⁻¹Jᵀ)⁻¹ d
    S = J @ WJt
    Z = _chol_solve(0.5 * (S + S.T), np.hstack([J @ WEt, (J @ Wq)[:, None], d_task[:, None]]),
                    "J W⁻¹ Jᵀ (Jacobian rank loss)")  # fmt: skip
    MEt = WEt - WJt @ Z[:, :N]
    s = -(Wq - WJt @ Z[:, N]) + WJt @ Z[:, N + 1]
    d = _StepData()
    d.N = N
    d.X = np.ascontiguousarray(np.hstack([MEt, -s[:, None]]))
    A = E @ MEt
    d.A = np.ascontiguousarray(0.5 * (A + A.T))  # symmetric in exact arithmetic
    d.q = np.ascontiguousarray(-(E @ s))
    d.trA = float(np.trace(d.A))
    if not (math.isfinite(d.trA) and np.isfinite(d.q).all() and np.isfinite(d.X).all()):
        raise StepFailure(Status.ERROR, "problem data are not finite")
    lower = np.full(n, -_INF) if problem.lower is None else problem.lower
    upper = np.full(n, _INF) if problem.upper is None else problem.upper
    d.lo, d.hi, d.kind = np.empty(N), np.empty(N), np.empty(N, dtype=np.int64)
    bad, d.rfin = f.box(
        np.empty(0), np.ascontiguousarray(lower, dtype=float),
        np.ascontiguousarray(upper, dtype=float), True, rlo, rhi, d.lo, d.hi, d.kind,
    )  # fmt: skip
    if bad >= 0:
        if math.isnan(d.lo[bad]) or math.isnan(d.hi[bad]):
            raise StepFailure(Status.ERROR, f"bounds of component {bad} are NaN")
        raise StepFailure(Status.NO_EQUILIBRIUM, f"empty box: l > h in component {bad}")
    sw = np.flatnonzero(d.kind == KIND_SWITCH)
    d.sw = sw.tolist()
    d.AmI_sw = d.A[sw] - np.eye(N)[sw] if d.sw else None
    d.lo_l, d.hi_l, d.q_l = d.lo.tolist(), d.hi.tolist(), d.q.tolist()
    return d


class SimplifiedDualNetwork(DualNeuralNetwork):
    """Liu–Wang simplified dual network: n + p neurons, equality eliminated in closed form."""

    name = "simplified_dual_network"
    compile_seconds = 10.0  # measured, see `Method.compile_seconds`
    Settings = SimplifiedDualNetworkSettings
    description = (
        "Liu-Wang simplified dual neural network (2006): neurons only for the bound and row "
        "constraints, continuous time, exact integration"
    )
    _u0_size = "n"
    _label = "simplified dual network"

    def __init__(self, settings: SimplifiedDualNetworkSettings | None = None):
        super().__init__(settings if settings is not None else SimplifiedDualNetworkSettings())

    def _neurons(self, n: int, m: int) -> int:
        """n: one neuron per joint bound (the general rows' neurons are not recorded)."""
        return n

    def _data(self, problem: StepProblem) -> _StepData:
        return network_data(problem, self._f)

    def _time_constant(self) -> float:
        return self.settings.epsilon

    def _pattern_into(self, istate: np.ndarray) -> None:
        """As the dual network's, and [2, …] before the first call of a warm start (the
        kernel hands that call, the flow to equilibrium, to `solve`)."""
        super()._pattern_into(istate)
        if self._first and self.settings.warm_start:
            istate[0] = 2

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        """The dual network's `solve` on the Jacobi-scaled problem when `scaling` says so.

        The state is kept in the original variables between calls: the joint-bound neurons
        are the box multipliers, s times theirs in the scaled problem (`jacobi_scaled`).
        """
        work, s = jacobi_scaled(problem, self.settings.scaling)
        if s is None:
            return super().solve(problem, commit)
        n = problem.n
        self._size_state(problem)
        kept = self._u
        self._u = kept.copy()
        self._u[:n] *= s
        try:
            sol = super().solve(work, commit)
        except BaseException:
            self._u = kept
            raise
        if commit:  # `_finish` committed the scaled state
            self._u = self._u.copy()
            self._u[:n] /= s
        else:
            self._u = kept
        state = None if sol.state is None else sol.state / s
        sol = replace(sol, qdd=sol.qdd * s, state=state)
        return sol

    def compiled_step(self) -> CompiledStep | None:
        """None with ``scaling = "jacobi"`` (the loop's kernel solves the unscaled problem)."""
        return None if self.settings.scaling == "jacobi" else super().compiled_step()

    def compiled_rows_step(self, p: int) -> CompiledStep | None:
        """None with ``scaling = "jacobi"`` (as `compiled_step`)."""
        return None if self.settings.scaling == "jacobi" else super().compiled_rows_step(p)

    #: The settled step (`simplified_dual_network_kernel`) for the compiled loop, with or
    #: without rows (`DualNeuralNetwork.compiled_step`, `compiled_rows_step`).
    _kernel_id = SIMPLIFIED_DUAL_NETWORK

    def _compiled_step(self, problem: StepProblem, dt: float, commit: bool, start: int):
        """`solve` on the compiled settled step, or None when it needs the Python path."""
        kernels = self._kernels
        W, q = criterion(problem)
        n = problem.n
        R, rlo, rhi = _rows(problem, n)
        N = self._u.size  # n + p (`_size_state`)
        istate = np.empty(N + 1, dtype=np.int64)
        super()._pattern_into(istate)
        qdd, u, pattern = np.empty(n), np.empty(N), np.empty(N, dtype=np.int64)
        bounded = problem.lower is not None
        c_arr = np.ascontiguousarray
        code, residual, pieces = kernels.simplified.settled_step(
            W, q, c_arr(problem.jacobian, dtype=float), R,
            c_arr(problem.lower, dtype=float) if bounded else self._no_bounds,
            c_arr(problem.upper, dtype=float) if bounded else self._no_bounds,
            bounded, rlo, rhi, c_arr(problem.rdd, dtype=float), self._u, istate[1:],
            istate[0] != 0, dt / self.settings.epsilon, self.settings.tol,
            self.settings.null_rtol, u, pattern, qdd,
        )  # fmt: skip
        if code != formulas.OK or not math.isfinite(residual):
            return None  # the Python path redoes the step and says what is wrong
        self.compiled_steps += 1
        if pieces:
            self.path_counts["settled"] += 1
        return self._finish(u, pattern, qdd, residual, pieces, commit, start)


__all__ = ["SimplifiedDualNetwork", "SimplifiedDualNetworkSettings", "network_data"]
