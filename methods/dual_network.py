"""Zhang–Wang dual neural network (the paper's eq. 12) and its Euler iteration.

With J_E = [J; I_n; R], Ω = [r⁻, r⁺] the stacked task, bound and row box (R the step's
general rows l ≤ Rθ̈ ≤ u, none when it has none) and P the clip onto Ω,

    c·u̇ = P(y − u) − y,     y = A u − q,  A = J_E H⁻¹ J_Eᵀ,  q = J_E H⁻¹ b,
    θ̈  = H⁻¹(J_Eᵀ u − b),

whose equilibria are the KKT points of the step's QP (9). `DualNeuralNetwork` simulates the
continuous-time system exactly, piece by piece (the right-hand side is piecewise linear:
each piece in closed form through an eigendecomposition, switching times located with a
rigorous enclosure, a backward error of relative ``tol`` on P and no time-discretisation
error); `dual_network_discrete.DiscreteDualNetwork` is the explicit Euler iteration of the
same flow run to convergence at each step (a different, discrete-time method). What the
networks share is in `network_common`.

The model, the units of u and y, the state and time conventions, the integration scheme
with its error statement, and the failures (``no_equilibrium`` of the flow; ``error`` or
``infeasible`` of the discrete iteration at its cap) are derived in `docs/dual_network.md`.
"""

from __future__ import annotations

import math
import time

import numpy as np
from pydantic import Field
from scipy.linalg import lapack

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods import dual_network_kernel as formulas
from torqueopt_cli.methods.accuracy import NetworkAccuracySettings
from torqueopt_cli.methods.base import DUAL_NETWORK, CompiledStep, Method, StepProblem, StepSolution
from torqueopt_cli.methods.dual_network_kernel import FREE as _FREE
from torqueopt_cli.methods.dual_network_kernel import HIGH as _HIGH
from torqueopt_cli.methods.dual_network_kernel import LOW as _LOW
from torqueopt_cli.methods.network_common import (
    _compiled_kernels,
    _prepare,
    _quad_root,
    _rows,
    _StepData,
    initial_state,
    row_count,
    sized_state,
)

_INF = math.inf


# --------------------------------------------------------------------------- settings


class DualNetworkSettings(NetworkAccuracySettings):
    c: float = Field(
        1e-6, gt=0, allow_inf_nan=False, description="Capacitance c in [s] (paper: 1e-6)."
    )
    u0: list[float] | None = Field(
        None,
        description="Initial state u(0), m+n values ([N] task rows, [N·m] joint rows; the "
        "neurons of general rows start at 0); default zeros. With warm_start: where the "
        "flow to the first equilibrium starts.",
    )
    tol: float = Field(
        1e-12,
        gt=0,
        lt=1e-3,
        allow_inf_nan=False,
        description="Relative tolerance of event location / hysteresis (dimensionless, "
        "δ = tol·step scale).",
    )
    warm_start: bool = Field(
        True,
        description="Start the run at the equilibrium of its first problem (the flow from "
        "u0 to t = ∞ before the first step: settled before the motion starts, as the "
        "paper's configs assume). False: the cold start from u0, whose first control "
        "periods apply an unconverged θ̈ (u0 = 0: a free fall, a task error of millimetres).",
    )
    null_rtol: float = Field(
        1e-10,
        gt=0,
        lt=1e-3,
        allow_inf_nan=False,
        description="Eigenvalues of A_SS below null_rtol·trace(A) are exact null modes "
        "(dimensionless).",
    )
    max_pieces: int = Field(
        10000, ge=1, description="Safety cap on linear pieces per call (exceeded: error)."
    )
    compiled: bool = Field(
        True,
        description="Run the formulas compiled by numba, and steps whose pattern is proven "
        "final as one kernel on the compiled loop (the same source; other steps run the "
        "Python path). False: plain Python only (slower; a reference).",
    )


# --------------------------------------------------------------------------- step data


_phi, _psi = formulas.phi, formulas.psi


# --------------------------------------------------------------------------- one linear piece


class _Piece:
    """The closed-form flow of (12) for one fixed saturation pattern (τ = t/c from its start).

    Mode k of A_SS evolves as w_k(τ) = e^{−λτ}w_k(0) + φ(λ, τ) g_k − ψ(λ, τ) h_k with
    ẇ_k(τ) = e^{−λτ}κ_k + ψ(λ, τ) h_k, κ = g − λw(0) − h; ẇ_k changes sign at most once
    (at `tcrit`, where κ + h φ(1 − λ, τ) = 0), so the exact range of w_k over any interval
    is known. The switching components are z_sw(τ) = C·[w(τ); e^{−τ}] − q_sw.
    """

    def __init__(self, d: _StepData, u: np.ndarray, mode: list[int], S, F,
                 delta: float, null_rtol: float):  # fmt: skip
        S_idx, F_idx = S, F
        s = S_idx.size
        self.s, self.S, self.F, self.N = s, S_idx, F_idx, d.N
        A_S = d.A[S_idx]
        if s:
            lam_a, V, info = lapack.dsyev(A_S[:, S_idx])
            if info != 0:
                raise StepFailure(Status.ERROR, f"eigendecomposition failed (info {info})")
        else:
            lam_a, V = np.zeros(0), np.zeros((0, 0))
        lo_l, hi_l, q_l = d.lo_l, d.hi_l, d.q_l
        S_l = S_idx.tolist()
        rS = np.array([(hi_l[i] if mode[i] == _HIGH else lo_l[i]) + q_l[i] for i in S_l])
        uS = u[S_idx]
        uF = u[F_idx]
        VT = V.T
        w0_l = (VT @ uS).tolist()
        g_l = (VT @ rS).tolist()
        h_l = (VT @ (A_S[:, F_idx] @ uF)).tolist() if F_idx.size else [0.0] * s
        lam_l = lam_a.tolist()
        thr_null = null_rtol * d.trA
        gtol = 0.0
        if s and lam_l[0] <= thr_null:  # eigenvalues ascend
            gtol = null_rtol * (1.0 + float(np.abs(rS).max()) + d.trA * float(np.abs(uS).max()))
        modes = []  # (λ, w0, g, h, κ, rate of φ, min(λ,1), |1 − λ|)
        crit = []  # (k, τ_crit, w_k(τ_crit))
        wdd_a = []  # for sup |ẅ|: (λ, |κ|, |h|, ψ*)
        w_inf = []
        live = []
        for k in range(s):
            lam, w0, g, h = lam_l[k], w0_l[k], g_l[k], h_l[k]
            if lam <= thr_null:
                lam = 0.0
                if abs(g) <= gtol:
                    g = 0.0
                    rate_phi = 1.0  # dead null mode: g = 0, any rate
                    w_inf.append(w0 - h)
                else:
                    rate_phi = 0.0
                    live.append(k)
                    w_inf.append(math.copysign(_INF, g))
            else:
                rate_phi = lam
                w_inf.append(g / lam)
            kap = g - lam * w0 - h
            mode_k = (lam, w0, g, h, kap, rate_phi, min(lam, 1.0), abs(1.0 - lam))
            modes.append(mode_k)
            if h != 0.0:
                v = -kap / h
                x = 1.0 - lam
                if v > 0.0 and x * v < 1.0:
                    tc = v if x == 0.0 else -math.log1p(-x * v) / x
                    if tc > 0.0 and tc < _INF:
                        crit.append((k, tc, self._w1(mode_k, tc)))
            if lam > 0.0:
                tpk = 1.0 if abs(lam - 1.0) < 1e-8 else math.log(lam) / (lam - 1.0)
                psi_star = _psi(lam, tpk)
            else:
                psi_star = 1.0
            wdd_a.append((lam, abs(kap), abs(h), psi_star))
        self.V, self.uF, self.modes, self.crit, self.wdd_a = V, uF, modes, crit, wdd_a
        self.w0 = w0_l
        self.kappa = [md[4] for md in modes]
        self.w_inf = w_inf
        self.live = live
        self.has_drift = bool(live)
        # Switching components.
        self.nsw = nsw = len(d.sw)
        if nsw:
            C = np.empty((nsw, s + 1))
            C[:, :s] = d.AmI_sw[:, S_idx] @ V
            C[:, s] = d.AmI_sw[:, F_idx] @ uF
            self.C = C
            self.absC = np.abs(C)
            self.qsw = [q_l[i] for i in d.sw]
            lo_thr, hi_thr = [], []
            for i in d.sw:
                mi = mode[i]
                if mi == _FREE:
                    lo_thr.append(lo_l[i] - delta)
                    hi_thr.append(hi_l[i] + delta)
                elif mi == _LOW:
                    lo_thr.append(-_INF)
                    hi_thr.append(lo_l[i] + delta)
                else:
                    lo_thr.append(hi_l[i] - delta)
                    hi_thr.append(_INF)
            self.lo_thr, self.hi_thr = lo_thr, hi_thr
            if live:
                rate = (C[:, live] @ np.array([modes[k][2] for k in live])).tolist()
                thr = 1e-9 * max(max(abs(x) for x in rate), 1e-300)
                self.drift_up = [x > thr for x in rate]
                self.drift_dn = [x < -thr for x in rate]

    # -- closed forms ------------------------------------------------------------------------

    @staticmethod
    def _w1(md, t: float) -> float:
        lam, w0, g, h, _, rp, lmin, d1 = md
        return math.exp(-lam * t) * w0 + _phi(rp, t) * g - math.exp(-lmin * t) * _phi(d1, t) * h

    def eval(self, t: float):
        """(w(τ), ẇ(τ)) as lists, finite τ ≥ 0."""
        w, wd = [], []
        exp, phi = math.exp, _phi
        for lam, w0, g, h, kap, rp, lmin, d1 in self.modes:
            E = exp(-lam * t)
            ph = phi(rp, t)
            ps = exp(-lmin * t) * phi(d1, t)  # ψ(λ, t)
            w.append(E * w0 + ph * g - ps * h)
            wd.append(E * kap + ps * h)
        return w, wd

    def u_of(self, w: list[float], e1: float) -> np.ndarray:
        u = np.empty(self.N)
        if self.s:
            u[self.S] = self.V @ w
        u[self.F] = self.uF * e1
        return u

    def z_of(self, w: list[float], e1: float) -> list[float]:
        zc = (self.C @ (w + [e1])).tolist()
        return [a - b for a, b in zip(zc, self.qsw, strict=True)]

    def viol_max(self, z: list[float]) -> float:
        """max over switching components of the signed distance past the threshold."""
        return max(
            max(zi - hi, lo - zi) for zi, lo, hi in zip(z, self.lo_thr, self.hi_thr, strict=True)
        )

    def viol(self, z: list[float]) -> list[float]:
        return [
            max(zi - hi, lo - zi) for zi, lo, hi in zip(z, self.lo_thr, self.hi_thr, strict=True)
        ]

    # -- rigorous bounds ---------------------------------------------------------------------

    def range_excess(self, a: float, wa, za, b: float, wb) -> float:
        """Upper bound of max viol(z(τ)) over [a, b], from the exact range of every mode."""
        tot = []  # up + down
        dif = []  # up − down
        for x, y in zip(wa, wb, strict=True):
            if y >= x:
                tot.append(y - x)
                dif.append(y - x)
            else:
                tot.append(x - y)
                dif.append(y - x)
        for k, tc, wc in self.crit:
            if a < tc < b:
                x, y = wa[k], wb[k]
                hi_w = max(x, y, wc)
                lo_w = min(x, y, wc)
                tot[k] = (hi_w - x) + (x - lo_w)
                dif[k] = (hi_w - x) - (x - lo_w)
        drift = b == _INF and self.has_drift
        if drift:
            for k in self.live:
                tot[k] = 0.0
                dif[k] = 0.0
        de = math.exp(-a) - (0.0 if b == _INF else math.exp(-b))
        tot.append(de)
        dif.append(-de)
        A1 = (self.absC @ tot).tolist()
        A2 = (self.C @ dif).tolist()
        worst = -_INF
        for i in range(self.nsw):
            P = 0.5 * (A1[i] + A2[i])
            Nv = 0.5 * (A1[i] - A2[i])
            if drift:
                if self.drift_up[i]:
                    P = _INF
                if self.drift_dn[i]:
                    Nv = _INF
            z = za[i]
            e = max(z + P - self.hi_thr[i], self.lo_thr[i] - z + Nv)
            if e > worst:
                worst = e
        return worst

    def newton_step(self, a: float, wda, za) -> float:
        """Longest L with no threshold crossing on [a, a + L], from z(a), ż(a), sup |z''|."""
        ea = math.exp(-a)
        zd = (self.C @ (wda + [-ea])).tolist()
        wdd = [
            lam * (math.exp(-lam * a) * ak + ah * ps) + ah * ea for lam, ak, ah, ps in self.wdd_a
        ]
        wdd.append(ea)
        Z2 = (self.absC @ wdd).tolist()
        L = _INF
        for i in range(self.nsw):
            z, r, Z = za[i], zd[i], Z2[i]
            L = min(L, _quad_root(self.hi_thr[i] - z, r, Z), _quad_root(z - self.lo_thr[i], -r, Z))
        return L


# --------------------------------------------------------------------------- the network


class DualNeuralNetwork(Method):
    """Continuous-time dual neural network (12), integrated exactly piece by piece."""

    name = "dual_network"
    iterations_are = "pieces"  # linear pieces of the exact flow per step
    compile_seconds = 16.0  # measured, see `Method.compile_seconds`
    Settings = DualNetworkSettings
    stateful = True
    constraints = frozenset({"bounds", "rows"})
    follows_criterion = True
    description = "Zhang-Wang dual neural network (12), continuous time, exact integration"

    def __init__(self, settings: DualNetworkSettings | None = None):
        super().__init__(settings if settings is not None else DualNetworkSettings())
        self._u: np.ndarray | None = None
        self._mode: np.ndarray | None = None  # the last pattern (int64), a hint for the next
        self._first = True
        self._index_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        #: How the final piece of each call was evaluated (diagnostics for the benchmark).
        self.path_counts = {"settled": 0, "eigen": 0}
        #: Calls answered by the compiled fast path (diagnostics and tests).
        self.compiled_steps = 0
        self._kernels = None
        self._f = formulas
        self._no_bounds = np.zeros(0)
        self._nm = (0, 0)

    def state_size(self, n: int, m: int) -> int:
        """m + n: the recorded state is u's task and joint entries (not the rows' neurons)."""
        return self._neurons(n, m)

    @classmethod
    def state_multipliers(cls, state: np.ndarray, n: int, m: int):
        """y = −u_task, z_box = −u_joint: the network's equilibrium has Wθ̈ + c = Jᵀu_task +
        u_joint, u_joint ≥ 0 at a lower bound and ≤ 0 at an upper (docs/dual_network.md)."""
        if state is None or state.shape[1] != m + n:
            return None
        return -state[:, :m], -state[:, m : m + n]

    # -- hooks of a network of the same form with other problem data (`simplified_dual_network`)

    #: How the length of `u0` is named in its error.
    _u0_size = "m+n"
    #: How the network is named in failure messages.
    _label = "dual network"

    def _neurons(self, n: int, m: int) -> int:
        """Neurons without general rows (the recorded state): the task and joint rows."""
        return n + m

    def _data(self, problem: StepProblem) -> _StepData:
        """The problem's A, q, box and output map X (`_prepare`)."""
        return _prepare(problem, self._f)

    def _time_constant(self) -> float:
        """The network's time constant in [s] (τ = t / it): the capacitance c."""
        return self.settings.c

    def reset(self, n: int, m: int) -> None:
        where = f"methods.{self.name}.u0"
        self._u = initial_state(self.settings.u0, self._neurons(n, m), where, self._u0_size)
        self._nm = (n, m)
        self._mode = None
        self._first = True
        st = self.settings
        self._kernels = _compiled_kernels() if st.compiled else None
        self._f = formulas if self._kernels is None else self._kernels.network
        # the parameters of compiled.dual_network_step
        self._params = np.array([self._time_constant(), st.tol, st.null_rtol])
        self._no_bounds = np.zeros(n)

    # -- the flow ----------------------------------------------------------------------------

    def _indices(self, mode: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = mode.tobytes()
        got = self._index_cache.get(key)
        if got is None:
            S = np.flatnonzero(mode != _FREE)
            F = np.flatnonzero(mode == _FREE)
            got = (S, F)
            if len(self._index_cache) < 4096:
                self._index_cache[key] = got
        return got

    def _flow(self, d: _StepData, u: np.ndarray, z: np.ndarray, hint, T: float, delta: float):
        """Evolve u for τ = T (may be ∞) from the pattern `hint` (None: none).

        Returns:
            (u, mode, pieces).
        """
        st = self.settings
        f = self._f
        mode = np.empty(d.N, dtype=np.int64)
        has_hint = hint is not None and len(hint) == d.N
        f.initial_mode(z, d.lo, d.hi, d.kind, hint if has_hint else mode, has_hint, delta, mode)
        if T == 0.0:
            return u, mode, 0
        t = 0.0
        pieces = 0
        budget = 100 * st.max_pieces
        sw = d.sw
        while True:
            pieces += 1
            if pieces > st.max_pieces:
                raise StepFailure(
                    Status.ERROR,
                    f"{self._label}: more than {st.max_pieces} linear pieces in one step",
                )
            Trem = T - t if T != _INF else _INF
            S, F = self._indices(mode)
            fast = (self._final_if_settled(d, u, mode, Trem, delta) if S.size
                    else self._final_if_free(d, u, z, Trem, delta))  # fmt: skip
            if fast is not None:
                self.path_counts["settled"] += 1
                return fast, mode, pieces
            P = _Piece(d, u, mode.tolist(), S, F, delta, st.null_rtol)
            z_l = z.tolist()
            kind, tau, w, e1, used = self._march(P, [z_l[i] for i in sw], Trem, delta, budget)
            budget -= used
            if kind == "end":
                self.path_counts["eigen"] += 1
                if P.has_drift:
                    self._check_divergence(P, tau, w, e1)
                return P.u_of(w, e1), mode, pieces
            u = P.u_of(w, e1)
            t += tau
            z = np.empty(d.N)
            f.switching_state(d.A, d.q, u, z)
            mode = mode.copy()
            f.reclassify(z, d.lo, d.hi, d.kind, mode, delta)
            if T != _INF and t >= T:  # rounding: the switch landed on the end
                return u, mode, pieces

    def _final_if_settled(self, d: _StepData, u, mode, T: float, delta: float):
        """u(T) when the piece of `mode` is proven final (`formulas.settled_piece`), else None."""
        out = np.empty(d.N)
        if self._f.settled_piece(d.A, d.q, d.lo, d.hi, d.kind, u, mode, T, delta,
                                 self.settings.null_rtol, d.trA, out):  # fmt: skip
            return out
        return None

    @staticmethod
    def _final_if_free(d: _StepData, u, z, T: float, delta: float):
        """u(T) = u e^{−T} when no component is saturated and none switches, else None.

        With every component free, c·u̇ = −u: z(τ) = e^{−τ}(z(0) + q) − q moves monotonically
        from z(0) to z(T), so both ends inside the free band prove the piece final. (The dual
        network always has saturated task rows; the simplified network often has none.)
        """
        e = math.exp(-T) if T != _INF else 0.0
        zT = e * (z + d.q) - d.q
        lo, hi = d.lo - delta, d.hi + delta
        if bool(np.all((z >= lo) & (z <= hi) & (zT >= lo) & (zT <= hi))):
            return u * e
        return None

    def _check_divergence(self, P: _Piece, tau: float, w, e1: float) -> None:
        """A drifting final piece whose bounds stay clear forever: no equilibrium."""
        safe = True
        if tau != _INF and P.nsw:
            z = P.z_of(w, e1)
            safe = P.range_excess(tau, w, z, _INF, P.w_inf) <= 0.0
        if safe:
            raise StepFailure(
                Status.NO_EQUILIBRIUM,
                f"{self._label} state grows without bound: the saturated constraints are "
                "inconsistent (the QP (9) is infeasible)",
            )

    def _march(self, P: _Piece, za: list[float], T: float, delta: float, budget: int):
        """Find where the piece ends: ('end', T, w(T), e^{−T}, n) or ('switch', τ, w, e^{−τ}, n).

        Only intervals proven crossing-free are accepted, so a switch happens at a point
        where the switching component is within δ/8 inside its threshold.
        """
        wa, wda = P.w0, P.kappa  # w(0), ẇ(0)
        if P.nsw == 0:
            if T == _INF:
                return "end", T, P.w_inf, 0.0, 0
            return "end", T, P.eval(T)[0], math.exp(-T), 0
        near_thr = -0.125 * delta
        a = 0.0
        h = T  # first trial: the whole remaining interval
        it = 0
        while True:
            it += 1
            if it > budget:
                raise StepFailure(
                    Status.ERROR, f"{self._label}: event location exceeded its iteration budget"
                )
            if T == _INF:
                if P.range_excess(a, wa, za, _INF, P.w_inf) <= 0.0:
                    return "end", T, P.w_inf, 0.0, it
                b = a + (h if h != _INF else 1.0)
            else:
                b = min(a + h, T)
            wb, wdb = P.eval(b)
            if P.range_excess(a, wa, za, b, wb) <= 0.0:
                if b == T:
                    return "end", T, wb, math.exp(-b), it
                h = 2.0 * (b - a)
                a, wa, wda = b, wb, wdb
            else:
                # Rigorous second-order step from a (Newton-like near a crossing).
                L = P.newton_step(a, wda, za)
                if not L > 0.0:
                    raise StepFailure(Status.ERROR, f"{self._label}: event location stalled")
                h = max(2.0 * L, min(0.5 * (b - a), 16.0 * L))
                a2 = a + L
                if a2 <= a:
                    raise StepFailure(Status.ERROR, f"{self._label}: event location stalled")
                if a2 >= T:
                    a2 = T
                a = a2
                wa, wda = P.eval(a)
            za = P.z_of(wa, math.exp(-a))
            if a >= T:
                return "end", T, wa, math.exp(-a), it
            if P.viol_max(za) > near_thr:
                return "switch", a, wa, math.exp(-a), it

    # -- the method --------------------------------------------------------------------------

    def _start(self, d: _StepData, u: np.ndarray) -> tuple[np.ndarray, float]:
        """z = y − u at u and the step scale s = 1 + max(|q|, |u|, |z|, |finite bounds|)."""
        z = np.empty(d.N)
        big = self._f.switching_state(d.A, d.q, u, z)
        if not math.isfinite(big):
            raise StepFailure(Status.DIVERGED, f"{self._label} state became non-finite")
        return z, 1.0 + max(big, d.rfin)

    def _output(self, d: _StepData, u: np.ndarray) -> tuple[np.ndarray, float]:
        """θ̈ = H⁻¹(J_Eᵀu − b) and the residual ‖P(y − u) − y‖∞ = ‖c·u̇‖∞ (units of y)."""
        qdd = np.empty(d.X.shape[0])
        return qdd, self._f.output(d.X, d.A, d.q, d.lo, d.hi, u, qdd)

    def equilibrium(self, problem: StepProblem, u: np.ndarray | None = None) -> np.ndarray:
        """The network's equilibrium for `problem` (flow to t = ∞ from u, default zeros).

        All m + n + p neurons (task, joint, then general rows: the multipliers of J_E θ̈).
        """
        d = self._data(problem)
        u = np.zeros(d.N) if u is None else np.ascontiguousarray(u, dtype=float)
        z, scale = self._start(d, u)
        return self._flow(d, u, z, None, _INF, self.settings.tol * scale)[0]

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        start = time.perf_counter_ns()
        st = self.settings
        self._size_state(problem)
        dt = float(problem.dt)
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise StepFailure(Status.ERROR, f"{self._label}: invalid elapsed time dt = {dt!r}")
        if self._kernels is not None and not (self._first and st.warm_start):
            out = self._compiled_step(problem, dt, commit, start)
            if out is not None:
                return out
        d = self._data(problem)
        u = self._u
        mode = self._mode
        pieces = 0
        z, scale = self._start(d, u)
        if self._first and st.warm_start:
            u, mode, pieces = self._flow(d, u, z, None, _INF, st.tol * scale)
            z, scale = self._start(d, u)
        u, mode, p = self._flow(d, u, z, mode, dt / self._time_constant(), st.tol * scale)
        pieces += p
        qdd, residual = self._output(d, u)
        return self._finish(u, mode, qdd, residual, pieces, commit, start)

    def _size_state(self, problem: StepProblem) -> None:
        """Reset for new dimensions; give u one neuron per component (m + n + p).

        A change of the row count p keeps the task and joint neurons and starts new row
        neurons at 0 (`sized_state`); the pattern hint is dropped then.
        """
        n, m = problem.n, problem.m
        k = self._neurons(n, m)
        if self._u is None or self._nm != (n, m) or self._u.size < k:
            self.reset(n, m)
        N = k + row_count(problem)
        if self._u.size != N:
            self._u = sized_state(self._u, N)
            self._mode = None

    def _finish(self, u, mode, qdd, residual: float, pieces: int, commit: bool, start: int):
        """Check the output, commit the state if asked and package the step's solution.

        The solution's state is u's first m + n entries (`state_size`); with rows, the row
        neurons stay in the committed state only.
        """
        if not math.isfinite(residual):
            raise StepFailure(Status.DIVERGED, f"{self._label} state became non-finite")
        if commit:
            self._u = u
            self._mode = mode
            self._first = False
        return StepSolution(
            qdd=qdd,
            solve_time_ns=time.perf_counter_ns() - start,
            iterations=pieces,
            residual=residual,
            state=u[: self._neurons(*self._nm)].copy(),
        )

    def _pattern_into(self, istate: np.ndarray) -> None:
        """istate = [1, pattern] when the committed pattern is a valid hint, else [0, …]."""
        N = istate.size - 1
        mode = self._mode
        has = mode is not None and len(mode) == N and not (self._first and self.settings.warm_start)
        istate[0] = 1 if has else 0
        if has:
            istate[1:] = mode

    #: The network's kernel id in `compiled` (`CompiledStep.kernel`).
    _kernel_id = DUAL_NETWORK

    def compiled_step(self) -> CompiledStep | None:
        """The settled step for the simulation's compiled loop (state = u, istate = [has, mode])."""
        return self._compiled(0)

    def compiled_rows_step(self, p: int) -> CompiledStep | None:
        """The settled step with p general rows (J_E = [J; I; R], the closed forms unchanged):
        u has a neuron per row too; `compiled.dual_network_rows_step` runs it."""
        return self._compiled(p)

    def _compiled(self, p: int) -> CompiledStep | None:
        """The `CompiledStep` of problems with p general rows (state = u, istate = [has, mode])."""
        if self._kernels is None or self._u is None:
            return None
        N = self._neurons(*self._nm) + p
        state = np.empty(N)
        istate = np.zeros(N + 1, dtype=np.int64)

        def load() -> None:
            if self._u.size != N:  # as `_size_state`: new row neurons start at 0
                self._u, self._mode = sized_state(self._u, N), None
            state[:] = self._u
            self._pattern_into(istate)

        def store(steps: int) -> None:
            if not steps:
                return
            self._u = state.copy()
            self._mode = istate[1:].copy()
            self._first = False
            self.compiled_steps += steps
            self.path_counts["settled"] += steps  # a compiled step is one settled piece

        return CompiledStep(self._kernel_id, self._params, state, istate, load, store, rows=p > 0)

    def _compiled_step(self, problem: StepProblem, dt: float, commit: bool, start: int):
        """`solve` on the compiled kernel of the loop, or None when it needs the Python path."""
        kernels = self._kernels
        n = problem.n
        R, rlo, rhi = _rows(problem, n)
        N = self._u.size  # n + m + p (`_size_state`)
        istate = np.empty(N + 1, dtype=np.int64)
        self._pattern_into(istate)
        qdd, u, pattern = np.empty(n), np.empty(N), np.empty(N + 1, dtype=np.int64)
        bounded = problem.lower is not None
        c_arr = np.ascontiguousarray
        code, pieces, residual = kernels.dual_network_rows_step(
            c_arr(problem.W, dtype=float),
            c_arr(problem.c, dtype=float),
            c_arr(problem.jacobian, dtype=float),
            R,
            c_arr(problem.rdd, dtype=float),
            c_arr(problem.lower, dtype=float) if bounded else self._no_bounds,
            c_arr(problem.upper, dtype=float) if bounded else self._no_bounds,
            bounded, rlo, rhi, dt, self._params, self._u, istate, qdd, u, pattern,
        )  # fmt: skip
        if code != kernels.OK:  # singular H, a transient, a non-finite state: the Python path
            return None  # redoes the step and says which
        self.compiled_steps += 1
        if pieces:
            self.path_counts["settled"] += 1
        return self._finish(u, pattern[1:], qdd, residual, pieces, commit, start)


__all__ = [
    "DualNetworkSettings",
    "DualNeuralNetwork",
]
