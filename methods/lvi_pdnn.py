"""LVI-based primal–dual neural network (LVI-PDNN) of Zhang et al., continuous time.

For the step QP min ½xᵀWx + qᵀx s.t. Jx = d, ξ⁻ ≤ x ≤ ξ⁺, Ax ≤ b (A, b: the finite sides
of the general rows, l ≤ Rx ≤ h as Rx ≤ h and −Rx ≤ −l), with state u = [x; λ; μ],

    M = [[W, −Jᵀ, Aᵀ], [J, 0, 0], [−A, 0, 0]],   p = [q; −d; b],
    Ω = [ξ⁻, ξ⁺] × [−ϖ, ϖ]^m × [0, ϖ]^k,
    u̇ = γ (I + Mᵀ) { P_Ω(u − (Mu + p)) − u },

whose equilibria are the solutions of the LVI (u − u*)ᵀ(Mu* + p) ≥ 0 ∀u ∈ Ω, i.e. the KKT
points of the QP (x* the optimum, λ*, μ* its multipliers while |λ*|, μ* < ϖ).

Integration (τ = γt): the right-hand side is piecewise affine in u. In a piece of fixed
saturation pattern of v = u − (Mu + p) it is u' = Bu + e, integrated exactly by the matrix
exponential of [[B, e], [0, 0]]. A piece is proven final by the norm bound
‖u(τ) − u*‖₂ ≤ ‖u(0) − u*‖₂ (log-norm μ₂(B) ≤ 0, else e^{μ₂(B)T}) when every component of v
then stays in its band; otherwise the piece is marched with rigorous enclosures of v
(interpolation between exact end values plus a bound on |v̈|) and its switching times
located by safeguarded Newton steps, as the dual network does. Hysteresis δ = tol·scale.
Equations, the error statement and failures: `docs/networks.md`.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
from pydantic import Field

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods import dual_network_kernel as formulas
from torqueopt_cli.methods.accuracy import NetworkAccuracySettings
from torqueopt_cli.methods.base import LVI_PDNN, CompiledStep, Method, StepProblem, StepSolution
from torqueopt_cli.methods.criterion import criterion
from torqueopt_cli.methods.dual_network_kernel import EQ, FREE, HIGH, KIND_SWITCH, LOW
from torqueopt_cli.methods.lvi_pdnn_kernel import OK as _KERNEL_OK
from torqueopt_cli.methods.network_common import (
    Scaling,
    _compiled_kernels,
    _quad_root,
    _rows,
    initial_state,
    jacobi_scaled,
    sized_state,
)
from torqueopt_cli.methods.qp.rows import LP_SAYS, lp_verdict

_INF = math.inf


class LviPdnnSettings(NetworkAccuracySettings):
    gamma: float = Field(
        1e6, gt=0, allow_inf_nan=False,
        description="Design parameter γ in [1/s] (convergence rate; default 1e6).",
    )  # fmt: skip
    varpi: float = Field(
        1e10, gt=0, allow_inf_nan=False,
        description="ϖ ≫ 1: bound of the dual variables λ ∈ [−ϖ, ϖ], μ ∈ [0, ϖ] "
        "(in their units: [N] for a position task).",
    )  # fmt: skip
    u0: list[float] | None = Field(
        None,
        description="Initial state u(0) = [x; λ], n+m values ([rad/s²], [N]; the rows' μ "
        "start at 0); default zeros. With warm_start: where the flow to the first "
        "equilibrium starts.",
    )
    tol: float = Field(
        1e-12, gt=0, lt=1e-3, allow_inf_nan=False,
        description="Relative tolerance of event location / hysteresis (dimensionless, "
        "δ = tol·step scale).",
    )  # fmt: skip
    warm_start: bool = Field(
        True,
        description="Start the run at the equilibrium of its first problem (the flow from "
        "u0 to t = ∞ before the first step: settled before the motion starts, as the "
        "paper's configs assume). False: the cold start from u0, whose first control "
        "periods apply an unconverged θ̈ (u0 = 0: a free fall, a task error of millimetres).",
    )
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
        "the compiled loop); other steps run the Python march. False: Python only.",
    )


#: A θ̈ this far outside the task or its bounds (relative to 1 + |bound|) makes `solve` ask
#: an LP whether the step has a solution at all (the loop's ROW_CHECK_RTOL for the rows).
FEASIBLE_RTOL = 1e-3


def constraint_excess(problem: StepProblem, x: np.ndarray) -> float:
    """The largest relative excess of x over Jx = d, ξ⁻ ≤ x ≤ ξ⁺ and l ≤ Rx ≤ h: each
    constraint's violation over 1 + |its bound| (dimensionless; 0 when x meets them all)."""
    d = np.asarray(problem.rdd, dtype=float)
    worst = float((np.abs(problem.jacobian @ x - d) / (1.0 + np.abs(d))).max())
    sides = []
    if problem.lower is not None:
        sides.append((x, problem.lower, problem.upper))
    if problem.has_rows:
        sides.append((problem.rows @ x, problem.rows_lower, problem.rows_upper))
    for v, lo, hi in sides:
        with np.errstate(invalid="ignore"):  # ±∞ sides: no excess
            if lo is not None:
                lo = np.asarray(lo, dtype=float)
                ex = np.where(np.isfinite(lo), (lo - v) / (1.0 + np.abs(lo)), -np.inf)
                worst = max(worst, float(ex.max()))
            if hi is not None:
                hi = np.asarray(hi, dtype=float)
                ex = np.where(np.isfinite(hi), (v - hi) / (1.0 + np.abs(hi)), -np.inf)
                worst = max(worst, float(ex.max()))
    return worst


#: Coefficients of the [6/6] Padé approximant of e^X (Golub & Van Loan, Alg. 11.3.1).
_PADE6 = (1.0, 1 / 2, 5 / 44, 1 / 66, 1 / 792, 1 / 15840, 1 / 665280)


def expm(X: np.ndarray) -> np.ndarray:
    """e^X by scaling and squaring with the [6/6] Padé approximant (small dense X).

    X is scaled by 2^−s to ‖X‖∞ ≤ ½, where the approximant's relative backward error is
    below 3.4·10⁻¹⁶ (Moler & Van Loan, "Nineteen dubious ways…", 2003, §3), then squared
    s times. Written out with numpy's small matrix products: scipy's `expm` spends ~20 ms
    on a 10 × 10 matrix when BLAS threads compete for the cores.
    """
    norm = float(np.abs(X).sum(axis=1).max())
    if not math.isfinite(norm):
        return np.full_like(X, math.nan)
    s = max(0, math.frexp(norm)[1] + 1) if norm > 0.5 else 0
    A = X * (0.5**s) if s else X
    eye = np.eye(X.shape[0])
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    c = _PADE6
    even = c[0] * eye + c[2] * A2 + c[4] * A4 + c[6] * A6
    odd = A @ (c[1] * eye + c[3] * A2 + c[5] * A4)
    F = np.linalg.solve(even - odd, even + odd)
    for _ in range(s):
        F = F @ F
    return F


class _Data:
    """One problem's network: I − M, G = I + Mᵀ, p, the box Ω and its kinds."""

    __slots__ = ("G", "ImM", "N", "hi", "k", "kind", "lo", "n", "p", "rfin", "sw")


def inequalities(problem: StepProblem, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The general rows l ≤ Rx ≤ h as Ax ≤ b: the finite upper sides, then the lower ones.

    Returns:
        A (k, n) and b (k,), contiguous ((0, n), (0,) without rows).

    Raises:
        StepFailure: ``error`` when the rows or their bounds have the wrong shape.
    """
    R, rlo, rhi = _rows(problem, n)
    up, dn = np.isfinite(rhi), np.isfinite(rlo)
    A = np.ascontiguousarray(np.vstack([R[up], -R[dn]]))
    return A, np.ascontiguousarray(np.concatenate([rhi[up], -rlo[dn]]))


def network_data(problem: StepProblem, varpi: float) -> _Data:
    """M, p and Ω of the problem (the module docstring), as the flow needs them.

    Raises:
        StepFailure: ``error`` (data not finite, rows of the wrong shape), ``no_equilibrium``
            (an empty box ξ⁻ > ξ⁺).
    """
    W, q = criterion(problem)
    J = np.ascontiguousarray(problem.jacobian, dtype=float)
    dvec = np.ascontiguousarray(problem.rdd, dtype=float)
    m, n = J.shape
    A, b = inequalities(problem, n)
    k = A.shape[0]
    N = n + m + k
    if not all(np.isfinite(a).all() for a in (W, q, J, dvec, A, b)):
        raise StepFailure(Status.ERROR, "problem data are not finite")
    M = np.zeros((N, N))
    M[:n, :n] = W
    M[:n, n : n + m] = -J.T
    M[:n, n + m :] = A.T
    M[n : n + m, :n] = J
    M[n + m :, :n] = -A
    d = _Data()
    d.n, d.k, d.N = n, k, N
    d.p = np.concatenate([q, -dvec, b])
    d.ImM = np.eye(N) - M
    d.G = np.eye(N) + M.T
    lower = np.full(n, -_INF) if problem.lower is None else np.asarray(problem.lower, float)
    upper = np.full(n, _INF) if problem.upper is None else np.asarray(problem.upper, float)
    d.lo = np.concatenate([lower, np.full(m, -varpi), np.zeros(k)])
    d.hi = np.concatenate([upper, np.full(m, varpi), np.full(k, varpi)])
    bad = np.flatnonzero(~(d.lo <= d.hi))
    if bad.size:
        i = int(bad[0])
        if math.isnan(d.lo[i]) or math.isnan(d.hi[i]):
            raise StepFailure(Status.ERROR, f"bounds of component {i} are NaN")
        raise StepFailure(Status.NO_EQUILIBRIUM, f"empty box: ξ⁻ > ξ⁺ in component {i}")
    d.kind = np.where(
        d.lo == d.hi, formulas.KIND_EQ,
        np.where(np.isfinite(d.lo) | np.isfinite(d.hi), KIND_SWITCH, formulas.KIND_FREE),
    ).astype(np.int64)  # fmt: skip
    d.sw = np.flatnonzero(d.kind == KIND_SWITCH)
    # the step scale leaves out ϖ: a bound that only stands in for ±∞
    fin = np.concatenate([lower[np.isfinite(lower)], upper[np.isfinite(upper)], b])
    d.rfin = float(np.abs(fin).max()) if fin.size else 0.0
    return d


def switching_state(d: _Data, u: np.ndarray) -> np.ndarray:
    """v = u − (Mu + p) = (I − M)u − p."""
    return d.ImM @ u - d.p


class _Piece:
    """The affine flow u' = Bu + e of one saturation pattern (τ = γt from its start).

    P̃(v) = Dv + (I − D)c (D: the free components, c: the saturated ones' bounds), so
    B = G(D(I − M) − I) and e = G(−Dp + (I − D)c), G = I + Mᵀ.
    """

    def __init__(self, d: _Data, mode: np.ndarray, delta: float):
        N = d.N
        free = mode == FREE
        c = np.where(mode == HIGH, d.hi, np.where((mode == LOW) | (mode == EQ), d.lo, 0.0))
        K = np.where(free[:, None], d.ImM, 0.0) - np.eye(N)
        self.B = B = d.G @ K
        self.e = e = d.G @ np.where(free, -d.p, c)
        self.aug = np.zeros((N + 1, N + 1))
        self.aug[:N, :N] = B
        self.aug[:N, N] = e
        # log-norm μ₂(B) = λ_max((B + Bᵀ)/2): ‖e^{Bτ}‖₂ ≤ e^{μ₂τ}
        self.mu = float(np.linalg.eigvalsh(0.5 * (B + B.T))[-1])
        try:
            self.ustar = np.linalg.solve(B, -e)
            if not np.isfinite(self.ustar).all():
                self.ustar = None
        except np.linalg.LinAlgError:
            self.ustar = None
        sw = d.sw
        self.sw = sw
        self.Csw = d.ImM[sw]  # v_sw = C u − p_sw
        self.psw = d.p[sw]
        self.rho = np.linalg.norm(self.Csw, axis=1)  # |C_i x| ≤ ρ_i ‖x‖₂
        self.rho2 = np.linalg.norm(self.Csw @ B, axis=1)  # |v̈_i| ≤ ρ2_i ‖u'‖₂
        lo, hi = d.lo[sw], d.hi[sw]
        msw = mode[sw]
        self.lo_thr = np.where(msw == FREE, lo - delta, np.where(msw == LOW, -_INF, hi - delta))
        self.hi_thr = np.where(msw == FREE, hi + delta, np.where(msw == LOW, lo + delta, _INF))

    def at(self, u: np.ndarray, s: float) -> np.ndarray:
        """u after τ = s (finite) in this piece, by the matrix exponential."""
        if s == 0.0:
            return u
        E = expm(self.aug * s)
        return E[:-1, :-1] @ u + E[:-1, -1]

    def final_at(self, u: np.ndarray, T: float) -> np.ndarray | None:
        """u(T) when the piece is proven to hold on [0, T] (T may be ∞), else None.

        ‖u(τ) − u*‖₂ ≤ e^{max(μ₂, 0)T}‖u(0) − u*‖₂ = r on [0, T], so |v_i(τ) − v_i*| ≤ ρ_i r;
        all those intervals inside their bands: no switch on [0, T].
        """
        if self.ustar is None or (T == _INF and self.mu > 0.0):
            return None
        r = float(np.linalg.norm(u - self.ustar))
        if self.mu > 0.0:
            r *= math.exp(self.mu * T) if self.mu * T < 700.0 else _INF
        if self.sw.size:
            vstar = self.Csw @ self.ustar - self.psw
            ext = self.rho * r
            if not (np.all(vstar + ext < self.hi_thr) and np.all(vstar - ext > self.lo_thr)):
                return None
        if T == _INF:
            return self.ustar.copy()
        return self.ustar + expm(self.B * T) @ (u - self.ustar)

    def v_sw(self, u: np.ndarray) -> np.ndarray:
        return self.Csw @ u - self.psw

    def excess(self, v: np.ndarray) -> np.ndarray:
        """Signed distance of each switching component past its threshold (≤ 0: inside)."""
        return np.maximum(v - self.hi_thr, self.lo_thr - v)


class LviPdnn(Method):
    """LVI-based primal–dual neural network, continuous time, exact piecewise integration."""

    name = "lvi_pdnn"
    iterations_are = "pieces"  # linear pieces of the exact flow per step
    compile_seconds = 23.0  # measured, see `Method.compile_seconds`
    follows_criterion = True
    Settings = LviPdnnSettings
    stateful = True
    constraints = frozenset({"bounds", "rows"})
    description = (
        "Zhang et al. LVI-based primal-dual neural network, continuous time, exact "
        "piecewise integration (matrix exponential)"
    )

    def __init__(self, settings: LviPdnnSettings | None = None):
        super().__init__(settings if settings is not None else LviPdnnSettings())
        self._u: np.ndarray | None = None
        self._mode: np.ndarray | None = None
        self._first = True
        self._nm = (0, 0)
        #: How the final piece of each call was found (diagnostics for the benchmark).
        self.path_counts = {"settled": 0, "march": 0}
        #: Calls answered by the compiled settled step (diagnostics and tests).
        self.compiled_steps = 0
        #: Flows the compiled march answered (`_compiled_flow`; diagnostics and tests).
        self.compiled_marches = 0
        self._kernels = None
        self._params = np.zeros(3)

    def state_size(self, n: int, m: int) -> int:
        """n + m: x and λ are recorded (not the rows' μ)."""
        return n + m

    def reset(self, n: int, m: int) -> None:
        st = self.settings
        self._u = initial_state(st.u0, n + m, f"methods.{self.name}.u0", "n+m")
        self._nm = (n, m)
        self._mode = None
        self._first = True
        self._kernels = _compiled_kernels() if st.compiled else None
        self._params = np.array([st.gamma, st.tol, st.varpi])  # of compiled.lvi_pdnn_step
        self.compiled_steps = self.compiled_marches = 0

    def _pattern_into(self, istate: np.ndarray) -> None:
        """istate = [1, pattern] when the committed pattern is a valid hint, else [0, …];
        [2, …] before the first call of a warm start (the kernel hands it to `solve`)."""
        if self._first and self.settings.warm_start:
            istate[0] = 2
            return
        mode = self._mode
        has = mode is not None and len(mode) == istate.size - 1
        istate[0] = 1 if has else 0
        if has:
            istate[1:] = mode

    def compiled_step(self) -> CompiledStep | None:
        """The settled step for the simulation's compiled loop (state = u, istate = [has, mode]).

        None with ``compiled = false`` or ``scaling = "jacobi"``. The first call of a warm
        start (the flow to equilibrium) is handed to `solve` (`_pattern_into`).
        """
        if self._kernels is None or self._u is None or self.settings.scaling == "jacobi":
            return None  # the loop's kernel solves the unscaled problem
        N = self._u.size
        state, istate = np.empty(N), np.zeros(N + 1, dtype=np.int64)

        def load() -> None:
            state[:] = self._u
            self._pattern_into(istate)

        def store(steps: int) -> None:
            if steps:
                self._u, self._mode, self._first = state.copy(), istate[1:].copy(), False
                self.compiled_steps += steps
                self.path_counts["settled"] += steps

        return CompiledStep(LVI_PDNN, self._params, state, istate, load, store)

    def _compiled_solve(self, problem: StepProblem, u: np.ndarray, mode, T: float):
        """(u(T), pattern, pieces, residual) from the compiled settled step, or None."""
        W, q = criterion(problem)
        n = problem.n
        A, b = inequalities(problem, n)
        bounded = problem.lower is not None
        N = u.size
        hint = np.zeros(N, dtype=np.int64)
        has = mode is not None and len(mode) == N
        if has:
            hint[:] = mode
        u_out, mode_out, qdd = np.empty(N), np.empty(N, dtype=np.int64), np.empty(n)
        lo = np.ascontiguousarray(problem.lower, dtype=float) if bounded else np.zeros(n)
        hi = np.ascontiguousarray(problem.upper, dtype=float) if bounded else np.zeros(n)
        code, residual, pieces = self._kernels.lvi.settled_step(
            W, q, np.ascontiguousarray(problem.jacobian, dtype=float), A, b,
            np.ascontiguousarray(problem.rdd, dtype=float), lo, hi, bounded,
            self.settings.varpi, np.ascontiguousarray(u, dtype=float), hint, has, T,
            self.settings.tol, u_out, mode_out, qdd,
        )  # fmt: skip
        if code != _KERNEL_OK:
            return None
        self.compiled_steps += 1
        return u_out, mode_out, pieces, residual

    # -- the flow ----------------------------------------------------------------------------

    def _flow(self, d: _Data, u: np.ndarray, hint, T: float, delta: float):
        """Evolve u for τ = T (may be ∞) from the pattern `hint` (None: none).

        Returns:
            (u, mode, pieces).
        """
        st = self.settings
        v = switching_state(d, u)
        mode = np.empty(d.N, dtype=np.int64)
        has = hint is not None and len(hint) == d.N
        formulas.initial_mode(v, d.lo, d.hi, d.kind, hint if has else mode, has, delta, mode)
        if T == 0.0:
            return u, mode, 0
        if T != _INF and self._kernels is not None:
            marched = self._compiled_flow(d, u, mode, T, delta)
            if marched is not None:
                return marched
        t = 0.0
        pieces = 0
        budget = 100 * st.max_pieces
        while True:
            pieces += 1
            if pieces > st.max_pieces:
                raise StepFailure(
                    Status.ERROR, f"lvi_pdnn: more than {st.max_pieces} linear pieces in one step"
                )
            P = _Piece(d, mode, delta)
            Trem = T - t if T != _INF else _INF
            kind, tau, u, used = self._march(P, u, Trem, delta, budget)
            budget -= used
            if kind == "end":
                return u, mode, pieces
            t += tau
            v = switching_state(d, u)
            mode = mode.copy()
            formulas.reclassify(v, d.lo, d.hi, d.kind, mode, delta)
            if T != _INF and t >= T:
                return u, mode, pieces

    def _compiled_flow(self, d: _Data, u: np.ndarray, mode: np.ndarray, T: float, delta: float):
        """`_flow` for a finite T as one numba call (`lvi_pdnn_kernel.flow`), or None.

        The same pieces, enclosures and steps as the Python march below, ~10× cheaper per
        enclosure step (the matrix exponentials above all); None when the kernel stops where
        the Python march raises (the caller then redoes the call in Python, which says why).
        """
        mode_out = mode.copy()
        u_out = np.empty(d.N)
        code, pieces, settled, marched = self._kernels.lvi.flow(
            d.ImM, d.G, d.p, d.lo, d.hi, d.kind, np.ascontiguousarray(u, dtype=float),
            mode_out, T, delta, self.settings.max_pieces, u_out,
        )  # fmt: skip
        if code != _KERNEL_OK:
            return None
        self.path_counts["settled"] += settled
        self.path_counts["march"] += marched
        self.compiled_marches += 1
        return u_out, mode_out, pieces

    def _march(self, P: _Piece, u: np.ndarray, T: float, delta: float, budget: int):
        """Where the piece ends: ('end', T, u(T), n) or ('switch', τ, u(τ), n).

        An interval [a, b] is accepted when the enclosure of every switching v_i on it —
        the chord between the exact v(a), v(b) widened by sup|v̈_i|·(b − a)²/8, sup|v̈_i| ≤
        ρ2_i‖u'(a)‖₂e^{max(μ₂,0)(b−a)} — stays inside its thresholds; else a second-order
        step L with v_i(a) + v̇_i(a)L + ½ sup|v̈_i| L² inside them is taken (Newton-like near
        a crossing). A component within δ/8 of its threshold switches there.
        """
        near = -0.125 * delta
        fin = P.final_at(u, T)
        if fin is not None:
            self.path_counts["settled"] += 1
            return "end", T, fin, 0
        a = 0.0
        ua = u
        va = P.v_sw(ua)
        h = T if T != _INF else 1.0
        it = 0
        grow = max(P.mu, 0.0)
        while True:
            it += 1
            if it > budget:
                raise StepFailure(
                    Status.ERROR, "lvi_pdnn: event location exceeded its iteration budget"
                )
            b = a + h if T == _INF else min(a + h, T)
            L = b - a
            ub = P.at(ua, L)
            if not np.isfinite(ub).all():
                raise StepFailure(Status.DIVERGED, "lvi_pdnn state became non-finite")
            vb = P.v_sw(ub)
            du = P.B @ ua + P.e
            wide = P.rho2 * (float(np.linalg.norm(du)) * math.exp(min(grow * L, 700.0)))
            top = np.maximum(va, vb) + wide * L * L / 8.0
            bot = np.minimum(va, vb) - wide * L * L / 8.0
            if np.all(top <= P.hi_thr) and np.all(bot >= P.lo_thr):
                a, ua, va = b, ub, vb
                if T != _INF and a >= T:
                    self.path_counts["march"] += 1
                    return "end", T, ua, it
                fin = P.final_at(ua, T - a if T != _INF else _INF)
                if fin is not None:
                    self.path_counts["settled"] += 1
                    return "end", T, fin, it
                h = 2.0 * L
                continue
            vd = P.Csw @ du
            step = _INF
            for i in range(va.size):
                step = min(step, _quad_root(P.hi_thr[i] - va[i], vd[i], wide[i]),
                           _quad_root(va[i] - P.lo_thr[i], -vd[i], wide[i]))  # fmt: skip
            step = min(step, L)  # the bound on |v̈| holds on [a, b] only
            if not step > 0.0 or a + step <= a:
                raise StepFailure(Status.ERROR, "lvi_pdnn: event location stalled")
            h = max(2.0 * step, min(0.5 * L, 16.0 * step))
            a += step
            ua = P.at(ua, step)
            va = P.v_sw(ua)
            if T != _INF and a >= T:
                self.path_counts["march"] += 1
                return "end", T, ua, it
            if float(P.excess(va).max()) > near:
                return "switch", a, ua, it

    # -- the method --------------------------------------------------------------------------

    def _scale(self, d: _Data, u: np.ndarray) -> float:
        """Step scale s = 1 + max(|p|, |u|, |v|, finite |ξ±|, |b|) (ϖ left out)."""
        v = switching_state(d, u)
        big = max(float(np.abs(d.p).max()), float(np.abs(u).max()), float(np.abs(v).max()))
        if not math.isfinite(big):
            raise StepFailure(Status.DIVERGED, "lvi_pdnn state became non-finite")
        return 1.0 + max(big, d.rfin)

    def _residual(self, d: _Data, u: np.ndarray) -> float:
        """‖P_Ω(u − (Mu + p)) − u‖∞ (0 at an equilibrium)."""
        return float(np.abs(np.clip(switching_state(d, u), d.lo, d.hi) - u).max())

    @staticmethod
    def _check_duals(d: _Data, mode: np.ndarray) -> None:
        """A dual variable held at ϖ: the state is no KKT point (an infeasible QP, or ϖ small).

        Raises:
            StepFailure: ``no_equilibrium``.
        """
        n = d.n
        m = d.N - n - d.k
        at_bound = (mode[n : n + m] != FREE).any() or (mode[n + m :] == HIGH).any()
        if at_bound:
            raise StepFailure(
                Status.NO_EQUILIBRIUM,
                "lvi_pdnn: a dual variable reached ϖ (the QP is infeasible, or varpi is too "
                "small for its multipliers)",
            )

    def equilibrium(self, problem: StepProblem, u: np.ndarray | None = None) -> np.ndarray:
        """The network's equilibrium for `problem` (flow to t = ∞ from u, default zeros).

        Raises:
            StepFailure: ``no_equilibrium`` when a dual variable ends at ϖ (`_check_duals`).
        """
        d = network_data(problem, self.settings.varpi)
        u = np.zeros(d.N) if u is None else np.asarray(u, dtype=float)
        u, mode, _ = self._flow(d, u, None, _INF, self.settings.tol * self._scale(d, u))
        self._check_duals(d, mode)
        return u

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        """Evolve the state for `problem.dt` (the flow to equilibrium first on a warm start).

        Raises:
            StepFailure: ``infeasible`` where the step's constraints admit no θ̈ (an LP says
                so): before the flow of a warm start's first call, or when the flow leaves
                θ̈ beyond `FEASIBLE_RTOL` of them (its duals drift towards ϖ instead of
                settling, a step that could take minutes); ``no_equilibrium``, ``error``,
                ``diverged`` as `_flow` and `_check_duals` say.
        """
        start = time.perf_counter_ns()
        st = self.settings
        n, m = problem.n, problem.m
        if self._u is None or self._nm != (n, m):
            self.reset(n, m)
        dt = float(problem.dt)
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise StepFailure(Status.ERROR, f"lvi_pdnn: invalid elapsed time dt = {dt!r}")
        u = self._u
        mode = self._mode
        N = n + m + inequalities(problem, n)[0].shape[0]
        if u.size != N:  # rows appeared or went: the rows' μ start at 0
            u = sized_state(u, N)
            mode = None
        warm = self._first and st.warm_start
        if warm and lp_verdict(problem) is False:  # the flow to t = ∞ would drift to ϖ
            raise StepFailure(Status.INFEASIBLE, f"lvi_pdnn: first step: {LP_SAYS[False]}")
        work, s = jacobi_scaled(problem, st.scaling)
        if s is not None:  # the state in the scaled variables: x' = x / s, λ' = rλ
            # task rows of unit norm too: JS alone has columns ~1/√W_ii (fast, stiff modes)
            r = np.linalg.norm(work.jacobian, axis=1)
            r[~(r > 0.0)] = 1.0  # a zero row: left as it is
            work = replace(work, jacobian=work.jacobian / r[:, None], rdd=work.rdd / r)
            u = u.copy()
            u[:n] /= s
            u[n : n + m] *= r
        fast = None
        if self._kernels is not None and not warm:
            fast = self._compiled_solve(work, u, mode, dt * st.gamma)
        if fast is not None:
            u, mode, pieces, residual = fast
            if pieces:
                self.path_counts["settled"] += 1
        else:
            d = network_data(work, st.varpi)
            pieces = 0
            if warm:
                u, mode, pieces = self._flow(d, u, None, _INF, st.tol * self._scale(d, u))
            u, mode, p = self._flow(d, u, mode, dt * st.gamma, st.tol * self._scale(d, u))
            pieces += p
            self._check_duals(d, mode)
            residual = self._residual(d, u)
        if not (math.isfinite(residual) and np.isfinite(u).all()):
            raise StepFailure(Status.DIVERGED, "lvi_pdnn state became non-finite")
        if s is not None:
            u = u.copy()
            u[:n] *= s
            u[n : n + m] /= r
        self._check_settled(problem, u[:n])
        if commit:
            self._u, self._mode, self._first = u, mode, False
        return StepSolution(
            qdd=u[:n].copy(),
            solve_time_ns=time.perf_counter_ns() - start,
            iterations=pieces,
            residual=residual,
            state=u[: n + m].copy(),
        )

    @staticmethod
    def _check_settled(problem: StepProblem, x: np.ndarray) -> None:
        """θ̈ far outside its constraints (`constraint_excess` > `FEASIBLE_RTOL`): an LP
        tells a transient (the QP is feasible: carry on, as the network's lag) from a step
        with no solution.

        Raises:
            StepFailure: ``infeasible`` where the LP proves the constraints inconsistent.
        """
        excess = constraint_excess(problem, x)
        if excess > FEASIBLE_RTOL and lp_verdict(problem) is False:
            raise StepFailure(
                Status.INFEASIBLE,
                f"lvi_pdnn: θ̈ leaves the step's constraints by {excess:.3g} (relative) and "
                f"does not settle: {LP_SAYS[False]}",
            )


__all__ = ["LviPdnn", "LviPdnnSettings", "network_data"]
