"""Zhang–Wang dual neural network (paper eq. 12), SPEC §2 item 1, and its Euler iteration.

The network
===========

With J_E = [J; I_n] ((m+n)×n), r⁻ = [r̈_d; ξ⁻], r⁺ = [r̈_d; ξ⁺] and P the
componentwise clip onto Ω = [r⁻, r⁺] (10), the paper's network (12) is

    c·u̇ = P(y − u) − y,     y = A u − q,  A = J_E H⁻¹ J_Eᵀ,  q = J_E H⁻¹ b,
    θ̈  = H⁻¹(J_Eᵀ u − b).

Note the argument of P: it is y − u (paper eq. 11/12 and SPEC §2.1), not y.
With P(y) − y every u with J_E θ̈(u) ∈ Ω would be an equilibrium; with
P(y − u) − y the equilibria are exactly the KKT points of (9): y = J_E θ̈ ∈ Ω
and u is the multiplier vector (u_i ≥ 0 at a lower bound, ≤ 0 at an upper,
0 where the bound is inactive), Hθ̈ + b = J_Eᵀu.

Units: u is the dual of J_E θ̈, so its first m entries are forces [N] (the
task rows of a position task) and its last n entries torques [N·m]; y is in
[m/s²] and [rad/s²]. The network adds y and u as the paper does; the
tolerances below are therefore stated relative to a step's scale.

State and time
==============

The state u ∈ R^(m+n) always has m+n neurons (`state_size` = m+n). Without
joint limits (``problem.lower is None``) the joint rows get infinite bounds,
P is then the identity on them and those neurons obey c·u̇ᵢ = −uᵢ: they decay
to 0 and the network reduces to the equality-only one, whose equilibrium is
the inertia-weighted pseudoinverse (SPEC §2.2).

`solve(problem, commit)` evolves the committed state for exactly
``problem.dt`` seconds with the step's problem data held constant over that
interval (the data given at the end of the interval: a zero-order hold), and
returns θ̈ from the evolved u. ``commit=False`` (rk4 stages) leaves the
committed state alone. The first call of a run has dt = 0: θ̈(0) is computed
from u0 (zeros by default), i.e. θ̈(0) = −H⁻¹b + H⁻¹J_Eᵀu0 — the network has
had no time to converge, which is what the continuous-time system does (with
u0 = 0 the first step is a gravity free fall and violates the task equality).
``warm_start=True`` instead starts the run from the network's equilibrium for
the first problem (the limit t → ∞ of the flow from u0).

Scheme (exact piecewise-linear integration)
===========================================

The right-hand side is piecewise linear. Each component i is in one mode:
free (z = y − u inside [r⁻, r⁺]), saturated low, saturated high, or an
equality row (r⁻ = r⁺: always saturated). In a piece of fixed modes, with S the
saturated and F the free components and τ = t/c,

    u_F(τ) = u_F(0) e^{−τ},
    d u_S/dτ = (r_S + q_S) − A_SS u_S − A_SF u_F(τ),

and with A_SS = V Λ Vᵀ (symmetric PSD, `dsyev`), w = Vᵀu_S evolves mode by mode
in closed form,

    w_k(τ) = e^{−λ_k τ} w_k(0) + φ(λ_k, τ) g_k − ψ(λ_k, τ) h_k,
    φ(λ, τ) = (1 − e^{−λτ})/λ  (→ τ as λ → 0),
    ψ(λ, τ) = (e^{−τ} − e^{−λτ})/(λ − 1)  (→ τ e^{−τ} as λ → 1),

g = Vᵀ(r_S + q_S), h = Vᵀ A_SF u_F(0), evaluated with expm1 so that no
formula cancels (λ = 0, a null mode, gives linear drift g_k τ). Every
z_i(τ) is thus Σ_j C_ij f_j(τ) with basis functions f_j that are monotone
(e^{−λτ}, φ, e^{−τ}) or unimodal (ψ, peak at ln λ/(λ − 1)); over [a, b] the
exact rise and fall of each f_j bound z_i(τ) − z_i(a) from above and below.
The piece is marched: an interval on which these rigorous bounds keep every
component inside its mode's band is accepted (and the next one doubled); an
interval that is not is shortened (secant on the crossing component,
alternated with bisection) until the crossing is located, the modes of the
crossing components are switched there and a new piece starts. When the
bounds clear the whole remaining interval (in the steady case at once, over
[0, dt/c]) the piece is final and u is its closed form at the end.

Hysteresis and error
--------------------

A free component switches to saturated only when z passes δ beyond the
bound, a saturated one becomes free only when z is δ back inside, and a
switch is accepted when z is within (−δ/8, +δ] of its threshold; δ =
``tol``·s with the step scale s = 1 + max(‖q‖∞, ‖r‖∞ (finite entries),
‖u‖∞, ‖z‖∞) at the start of the call. A switch needs z to travel ≥ 15δ/8,
so there is no Zeno chattering at exact bound contact. The result is, up to
floating-point rounding of the closed forms (a few ulps of the coefficients),
the EXACT flow of c·u̇ = P̃(y − u) − y where each component of P̃ differs from P
by at most 2δ: a backward error of 2δ (relative ``2·tol``) on the right-hand
side, with no time-discretisation error. An equilibrium reached this way has
‖P(y − u) − y‖∞ ≤ 2δ. Modes with λ ≤ ``null_rtol``·trace(A) are integrated as
exact null modes (λ = 0); their drift g_k is taken as zero when
|g_k| ≤ ``null_rtol``·(1 + ‖r_S + q_S‖∞ + trace(A)·‖u_S‖∞).

Failures
--------

* A final piece with a nonzero drift whose rigorous bounds stay clear up to
  t = ∞ proves that u grows without bound for this problem (the saturated
  constraints are inconsistent: the QP (9) is infeasible):
  ``StepFailure("no_equilibrium")``. A drifting piece that is not final (a
  crossing lies ahead) is an ordinary transient.
* An empty box (r⁻ > r⁺): ``StepFailure("no_equilibrium")``.
* More than ``max_pieces`` pieces, or 100·``max_pieces`` march intervals in
  one call: ``StepFailure("error")`` — never a silent truncation.

Discrete-time variant
=====================

`DiscreteDualNetwork` ("dual_network_discrete") is a different method: the
explicit Euler iteration of (12) in τ, u ← u + h·(P(y − u) − y), iterated at
every control step until ‖P(y − u) − y‖∞ ≤ tol·s, with
h = ``step_factor``/max(1, λ_max(A)), step_factor ∈ (0, 2): inside every
piece the iteration matrix has eigenvalues 1 − hλ, λ ∈ eig(A_SS) ∪ {1} ⊂
[0, λ_max(A)] ∪ {1}, so each linear piece is stable. It ignores dt (it is an
instantaneous solver) and is warm-started from the previous step's converged
u (``warm_start=True``, the default; False restarts from u0 at every step).
"""

from __future__ import annotations

import math
import time

import numpy as np
from pydantic import Field
from scipy.linalg import lapack

from torqueopt_cli.exceptions import ConfigError, StepFailure

from .base import Method, MethodSettings, StepProblem, StepSolution

_FREE, _LOW, _HIGH, _EQ = 0, 1, 2, 3
_INF = math.inf


# --------------------------------------------------------------------------- settings


class DualNetworkSettings(MethodSettings):
    c: float = Field(
        1e-6, gt=0, allow_inf_nan=False, description="Capacitance c in [s] (paper: 1e-6)."
    )
    u0: list[float] | None = Field(
        None, description="Initial state u(0), m+n values ([N] task rows, [N·m] joint rows); "
        "default zeros.",
    )
    tol: float = Field(
        1e-12, gt=0, lt=1e-3, allow_inf_nan=False,
        description="Relative tolerance of event location / hysteresis (dimensionless, "
        "δ = tol·step scale).",
    )
    warm_start: bool = Field(
        False, description="Start the run from the equilibrium of the first problem, not u0."
    )
    null_rtol: float = Field(
        1e-10, gt=0, lt=1e-3, allow_inf_nan=False,
        description="Eigenvalues of A_SS below null_rtol·trace(A) are exact null modes "
        "(dimensionless).",
    )
    max_pieces: int = Field(
        10000, ge=1, description="Safety cap on linear pieces per call (exceeded: error)."
    )


class DiscreteDualNetworkSettings(MethodSettings):
    step_factor: float = Field(
        1.0, gt=0, lt=2, description="Euler step h = step_factor / max(1, λ_max(A)), in τ units."
    )
    tol: float = Field(
        1e-10, gt=0, lt=1e-2, allow_inf_nan=False,
        description="Stop when ‖P(y − u) − y‖∞ ≤ tol·step scale (dimensionless).",
    )
    max_iter: int = Field(100000, ge=1, description="Iterations per step before failing.")
    warm_start: bool = Field(
        True, description="Start each step from the previous step's converged u (else from u0)."
    )
    u0: list[float] | None = Field(None, description="Initial state, m+n values; default zeros.")


# --------------------------------------------------------------------------- step data


class _StepData:
    """Everything about one problem that the flow needs (computed once per call)."""

    __slots__ = (
        "A", "AmI", "q", "lo", "hi", "HJEt", "Hb", "N", "eq", "sw", "trA",
        "lo_sw", "hi_sw", "rfin",
    )  # fmt: skip


def _prepare(problem: StepProblem) -> _StepData:
    H = np.asarray(problem.inertia, dtype=float)
    b = np.asarray(problem.bias, dtype=float)
    J = np.asarray(problem.jacobian, dtype=float)
    m, n = J.shape
    N = m + n
    rhs = np.empty((n, N + 1))
    rhs[:, :m] = J.T
    rhs[:, m:N] = np.eye(n)
    rhs[:, N] = b
    _, x, info = lapack.dposv(H, rhs)
    if info != 0:
        raise StepFailure("singular", "inertia matrix is not positive definite")
    d = _StepData()
    d.N = N
    d.HJEt = x[:, :N]  # H⁻¹J_Eᵀ = [H⁻¹Jᵀ, H⁻¹]
    d.Hb = x[:, N]
    A = np.empty((N, N))
    A[:m] = J @ d.HJEt
    A[m:] = d.HJEt
    A = 0.5 * (A + A.T)
    d.A = A
    d.AmI = A - np.eye(N)
    q = np.empty(N)
    q[:m] = J @ d.Hb
    q[m:] = d.Hb
    d.q = q
    lo = np.empty(N)
    hi = np.empty(N)
    lo[:m] = problem.rdd
    hi[:m] = problem.rdd
    lo[m:] = -_INF if problem.lower is None else problem.lower
    hi[m:] = _INF if problem.upper is None else problem.upper
    if np.isnan(lo).any() or np.isnan(hi).any() or not np.isfinite(A).all():
        raise StepFailure("error", "problem data are not finite")
    if (lo > hi).any():
        i = int(np.flatnonzero(lo > hi)[0])
        raise StepFailure("no_equilibrium", f"empty box: r⁻ > r⁺ in component {i}")
    d.lo, d.hi = lo, hi
    d.eq = lo == hi
    d.sw = np.flatnonzero(~d.eq & (np.isfinite(lo) | np.isfinite(hi)))
    d.lo_sw, d.hi_sw = lo[d.sw], hi[d.sw]
    d.trA = float(np.trace(A))
    fin = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)]])
    d.rfin = float(np.abs(fin).max()) if fin.size else 0.0
    return d


def _classify(z: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.where(z < lo, _LOW, np.where(z > hi, _HIGH, _FREE))


# --------------------------------------------------------------------------- one linear piece


class _Piece:
    """The closed-form flow of (12) for one fixed saturation pattern."""

    def __init__(self, d: _StepData, u: np.ndarray, mode: np.ndarray, delta: float,
                 null_rtol: float):  # fmt: skip
        N = d.N
        S = np.flatnonzero(mode != _FREE)
        F = np.flatnonzero(mode == _FREE)
        s = S.size
        self.s = s
        A_S = d.A[S]
        if s:
            lam, V, info = lapack.dsyev(A_S[:, S])
            if info != 0:
                raise StepFailure("error", f"eigendecomposition failed (info {info})")
        else:
            lam, V = np.zeros(0), np.zeros((0, 0))
        null = lam <= null_rtol * d.trA
        lam = np.where(null, 0.0, lam)
        rS = np.where(mode[S] == _HIGH, d.hi[S], d.lo[S]) + d.q[S]
        uS = u[S]
        uF = u[F]
        w0 = V.T @ uS
        g = V.T @ rS
        h = V.T @ (A_S[:, F] @ uF) if F.size else np.zeros(s)
        live = np.zeros(s, dtype=bool)
        if null.any():
            gtol = null_rtol * (1.0 + np.abs(rS).max() + d.trA * (np.abs(uS).max() if s else 0.0))
            small = null & (np.abs(g) <= gtol)
            g = np.where(small, 0.0, g)
            live = null & ~small
        self.null = null
        self.live = live
        self.has_drift = bool(live.any())
        K = 3 * s + 1
        U = np.zeros((N, K))
        U[S, :s] = V * w0
        U[S, s : 2 * s] = V * g
        U[S, 2 * s : 3 * s] = -V * h
        U[F, 3 * s] = uF
        self.U = U
        self.K = K
        # Rates: φ uses λ (1 for dead null modes, whose coefficient is 0); ψ = e^{−min(λ,1)τ}·φ(|1−λ|, τ).
        lam_phi = np.where(null & ~live, 1.0, lam)
        self.lam = lam
        self.R = np.concatenate([lam, np.minimum(lam, 1.0), [1.0]])  # exponential rates
        Q = np.concatenate([lam_phi, np.abs(1.0 - lam)])  # rates of φ-type functions
        self.Qzero = Q <= 0.0
        self.anyQzero = bool(self.Qzero.any())
        self.Qsafe = np.where(self.Qzero, 1.0, Q)
        with np.errstate(divide="ignore"):
            ln = np.log(np.where(lam > 0, lam, 1.0))
            near1 = np.abs(lam - 1.0) < 1e-8
            tstar = np.where(near1, 1.0 - 0.5 * (lam - 1.0), ln / np.where(near1, 1.0, lam - 1.0))
        self.tstar = np.where(lam > 0, tstar, _INF)
        self.psi_inf = null.astype(float)
        # Switching components: coefficients of z = (A − I)u − q, thresholds of their modes.
        sw = d.sw
        self.nsw = sw.size
        if self.nsw:
            C = d.AmI[sw] @ U
            self.C = C
            self.Cpn = np.hstack([np.maximum(C, 0.0), np.maximum(-C, 0.0)])
            self.qsw = d.q[sw]
            ms = mode[sw]
            self.mode_sw = ms
            lo, hi = d.lo_sw, d.hi_sw
            self.lo_thr = np.where(ms == _FREE, lo - delta, np.where(ms == _HIGH, hi - delta, -_INF))
            self.hi_thr = np.where(ms == _FREE, hi + delta, np.where(ms == _LOW, lo + delta, _INF))
            if self.has_drift:
                rate = C[:, s : 2 * s][:, live].sum(axis=1)
                thr = 1e-9 * max(np.abs(rate).max(), 1e-300)
                self.drift_up = np.where(rate > thr, _INF, 0.0)
                self.drift_dn = np.where(rate < -thr, _INF, 0.0)

    # -- basis functions -------------------------------------------------------------------

    def _phiQ(self, tau):
        """φ(Q_j, τ) for every φ-type rate Q_j, τ ≥ 0 finite (scalar or matching array)."""
        out = -np.expm1(-self.Qsafe * tau) / self.Qsafe
        if self.anyQzero:
            out = np.where(self.Qzero, tau, out)
        return out

    def basis(self, tau: float) -> np.ndarray:
        """f(τ) = [e^{−λτ}, φ(λ,τ), ψ(λ,τ), e^{−τ}] for finite τ ≥ 0, or τ = ∞."""
        s = self.s
        if tau == _INF:
            E = self.psi_inf  # e^{−λ·∞}: 1 for null modes, else 0
            with np.errstate(divide="ignore"):
                phi = np.where(self.live, _INF, 1.0 / self.Qsafe[:s])
            return np.concatenate([E, phi, self.psi_inf, [0.0]])
        ex = np.exp(-self.R * tau)
        ph = self._phiQ(tau)
        return np.concatenate([ex[:s], ph[:s], ex[s : 2 * s] * ph[s:], ex[2 * s :]])

    def _psi(self, tau):
        """ψ(λ, τ) for a (.., s) array of finite τ."""
        s = self.s
        lmin = self.R[s : 2 * s]
        d1 = self.Qsafe[s:]
        out = np.exp(-lmin * tau) * (-np.expm1(-d1 * tau) / d1)
        if self.anyQzero:
            out = np.where(self.Qzero[s:], tau * np.exp(-lmin * tau), out)
        return out

    # -- state and bounds --------------------------------------------------------------------

    def u_at(self, tau: float) -> np.ndarray:
        return self.U @ self.basis(tau)

    def z_at(self, tau: float) -> np.ndarray:
        """z = y − u of the switching components."""
        return self.C @ self.basis(tau) - self.qsw

    def viol(self, z: np.ndarray) -> np.ndarray:
        """Signed distance past the mode's threshold (> 0: beyond it)."""
        return np.maximum(z - self.hi_thr, self.lo_thr - z)

    def excess(self, a: float, za: np.ndarray, b: float) -> np.ndarray:
        """Upper bound of viol(z(τ)) over τ ∈ [a, b] (rigorous up to rounding)."""
        s = self.s
        lam = self.lam
        if b == _INF:
            Ea = np.exp(-self.R * a)
            with np.errstate(divide="ignore", invalid="ignore"):
                up_phi = np.where(self.live, 0.0, Ea[:s] / self.Qsafe[:s])
            down_E = np.where(self.null, 0.0, Ea[:s])
            ta = np.full(s, a)
            tm = np.maximum(self.tstar, a)
            psi_a = self._psi(ta)
            psi_m = np.where(np.isinf(tm), 1.0, self._psi(np.where(np.isinf(tm), 0.0, tm)))
            up_psi = psi_m - psi_a
            down_psi = psi_m - self.psi_inf
            down_e = Ea[2 * s]
        else:
            dt = b - a
            if a == 0.0:
                G = -np.expm1(-self.R * dt)  # 1 − e^{−R d}
                down_E = G[:s]
                ph = self._phiQ(dt)
                up_phi = ph[:s]
                tb = np.full(s, b)
                tm = np.minimum(self.tstar, b)
                ps = self._psi(np.stack([tb, tm]))
                up_psi = ps[1]
                down_psi = ps[1] - ps[0]
                down_e = G[2 * s]
            else:
                Ea = np.exp(-self.R * a)
                G = -np.expm1(-self.R * dt)
                down_E = Ea[:s] * G[:s]
                up_phi = Ea[:s] * self._phiQ(dt)[:s]  # φ(b) − φ(a) = e^{−λa} φ(λ, b − a)
                ta = np.full(s, a)
                tb = np.full(s, b)
                tm = np.clip(self.tstar, a, b)
                ps = self._psi(np.stack([ta, tb, tm]))
                up_psi = ps[2] - ps[0]
                down_psi = ps[2] - ps[1]
                down_e = Ea[2 * s] * G[2 * s]
            _ = lam
        K = self.K
        M = np.zeros((2 * K, 2))
        # Ub = [0, up_phi, up_psi, 0], Db = [down_E, 0, down_psi, down_e]
        M[s : 2 * s, 0] = up_phi
        M[2 * s : 3 * s, 0] = np.maximum(up_psi, 0.0)
        M[K : K + s, 0] = down_E
        M[K + 2 * s : K + 3 * s, 0] = np.maximum(down_psi, 0.0)
        M[K + 3 * s, 0] = down_e
        M[:K, 1] = M[K:, 0]
        M[K:, 1] = M[:K, 0]
        PN = self.Cpn @ M
        Pv, Nv = PN[:, 0], PN[:, 1]
        if b == _INF and self.has_drift:
            Pv = Pv + self.drift_up
            Nv = Nv + self.drift_dn
        return np.maximum(za + Pv - self.hi_thr, self.lo_thr - za + Nv)


# --------------------------------------------------------------------------- the network


class DualNeuralNetwork(Method):
    """Continuous-time dual neural network (12), integrated exactly piece by piece."""

    name = "dual_network"
    Settings = DualNetworkSettings
    stateful = True
    uses_bounds = True
    description = "Zhang-Wang dual neural network (12), continuous time, exact integration"

    def __init__(self, settings: DualNetworkSettings | None = None):
        super().__init__(settings if settings is not None else DualNetworkSettings())
        self._u: np.ndarray | None = None
        self._mode: np.ndarray | None = None
        self._first = True

    def state_size(self, n: int, m: int) -> int:
        return n + m

    def reset(self, n: int, m: int) -> None:
        N = n + m
        u0 = self.settings.u0
        if u0 is None:
            self._u = np.zeros(N)
        else:
            if len(u0) != N or not all(math.isfinite(x) for x in u0):
                raise ConfigError(
                    "methods.dual_network.u0", f"needs m+n = {N} finite values", list(u0)
                )
            self._u = np.array(u0, dtype=float)
        self._mode = None
        self._first = True

    # -- the flow ----------------------------------------------------------------------------

    def _initial_mode(self, d: _StepData, z: np.ndarray, hint, delta: float) -> np.ndarray:
        mode = np.full(d.N, _FREE)
        mode[d.eq] = _EQ
        sw = d.sw
        if not sw.size:
            return mode
        zs = z[sw]
        if hint is None:
            ms = _classify(zs, d.lo_sw, d.hi_sw)
        else:
            ms = hint[sw].copy()
            bad = ms == _EQ
            if bad.any():
                ms[bad] = _classify(zs[bad], d.lo_sw[bad], d.hi_sw[bad])
        lo, hi = d.lo_sw, d.hi_sw
        lo_thr = np.where(ms == _FREE, lo - delta, np.where(ms == _HIGH, hi - delta, -_INF))
        hi_thr = np.where(ms == _FREE, hi + delta, np.where(ms == _LOW, lo + delta, _INF))
        flip = np.maximum(zs - hi_thr, lo_thr - zs) > -0.125 * delta
        if flip.any():
            ms[flip] = _classify(zs[flip], lo[flip], hi[flip])
        mode[sw] = ms
        return mode

    def _flow(self, d: _StepData, u: np.ndarray, hint, T: float, delta: float):
        """Evolve u for τ = T (may be ∞). Returns (u, mode, pieces)."""
        st = self.settings
        z = d.AmI @ u - d.q
        mode = self._initial_mode(d, z, hint, delta)
        if T == 0.0:
            return u, mode, 0
        t = 0.0
        pieces = 0
        budget = 100 * st.max_pieces
        while True:
            pieces += 1
            if pieces > st.max_pieces:
                raise StepFailure(
                    "error", f"dual network: more than {st.max_pieces} linear pieces in one step"
                )
            P = _Piece(d, u, mode, delta, st.null_rtol)
            Trem = T - t if T != _INF else _INF
            kind, tau, used = self._march(P, z[d.sw], Trem, delta, budget)
            budget -= used
            if kind == "end":
                if P.has_drift:
                    self._check_divergence(P, tau, delta)
                return P.u_at(tau), mode, pieces
            # switch at tau
            u = P.u_at(tau)
            t += tau
            z = d.AmI @ u - d.q
            zs = z[d.sw]
            ms = mode[d.sw]
            flip = P.viol(zs) > -0.125 * delta
            ms[flip] = _classify(zs[flip], d.lo_sw[flip], d.hi_sw[flip])
            mode = mode.copy()
            mode[d.sw] = ms
            if T != _INF and t >= T:  # rounding: the switch landed on the end
                return u, mode, pieces

    @staticmethod
    def _check_divergence(P: _Piece, tau: float, delta: float) -> None:
        """A drifting final piece whose bounds stay clear forever: no equilibrium."""
        if tau == _INF:
            safe = True
        elif P.nsw == 0:
            safe = True
        else:
            zt = P.z_at(tau)
            safe = bool(P.excess(tau, zt, _INF).max() <= 0.0)
        if safe:
            raise StepFailure(
                "no_equilibrium",
                "dual network state grows without bound: the saturated constraints are "
                "inconsistent (the QP (9) is infeasible)",
            )

    def _march(self, P: _Piece, za: np.ndarray, T: float, delta: float, budget: int):
        """Find the end of the piece: ('end', T, n) or ('switch', τ, n)."""
        if P.nsw == 0:
            return "end", T, 0
        near_thr = -0.125 * delta
        a = 0.0
        b = T  # first try: is the piece final?
        b_hi = None  # smallest known point where some component is near/past its threshold
        h = 1.0  # next finite trial step [τ]
        toggle = False
        it = 0
        while True:
            it += 1
            if it > budget:
                raise StepFailure(
                    "error", "dual network: event location exceeded its iteration budget"
                )
            ex = P.excess(a, za, b)
            exmax = ex.max()
            if exmax <= 0.0:  # no component can leave its band on [a, b]
                if b == T:
                    return "end", T, it
                h = 2.0 * (b - a)
                a = b
                za = P.z_at(a)
                if P.viol(za).max() > near_thr:
                    return "switch", a, it
                if b_hi is not None:
                    b = b_hi
                elif T == _INF:
                    b = _INF
                else:
                    b = min(a + h, T)
                continue
            if b == _INF:
                b = a + h
                continue
            zb = P.z_at(b)
            vb = P.viol(zb)
            near = vb > near_thr
            if near.any():
                if exmax <= delta:
                    return "switch", b, it
                b_hi = b
                toggle = not toggle
                p = 0.5 * (a + b)
                if toggle:
                    # secant towards v = δ/4 on every near component; the earliest wins
                    va = P.viol(za)[near]
                    frac = float(((0.25 * delta - va) / (vb[near] - va)).min())
                    if 0.0 < frac < 1.0:
                        p = a + (b - a) * frac
                b = p
            else:
                b = a + 0.5 * (b - a)
            if b <= a:  # below the resolution of τ: accept the switch at the next float
                if b_hi is None:
                    raise StepFailure("error", "dual network: event location stalled")
                return "switch", b_hi, it

    # -- the method --------------------------------------------------------------------------

    def _scale(self, d: _StepData, u: np.ndarray) -> float:
        z = d.AmI @ u - d.q
        return 1.0 + max(float(np.abs(d.q).max()), d.rfin, float(np.abs(u).max()),
                         float(np.abs(z).max()))  # fmt: skip

    def equilibrium(self, problem: StepProblem, u: np.ndarray | None = None) -> np.ndarray:
        """The network's equilibrium for `problem` (flow to t = ∞ from u, default zeros)."""
        d = _prepare(problem)
        u = np.zeros(d.N) if u is None else np.asarray(u, dtype=float)
        delta = self.settings.tol * self._scale(d, u)
        return self._flow(d, u, None, _INF, delta)[0]

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        start = time.perf_counter_ns()
        st = self.settings
        if self._u is None or self._u.size != problem.n + problem.m:
            self.reset(problem.n, problem.m)
        dt = float(problem.dt)
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise StepFailure("error", f"dual network: invalid elapsed time dt = {dt!r}")
        d = _prepare(problem)
        u = self._u
        mode = self._mode
        pieces = 0
        delta = st.tol * self._scale(d, u)
        if self._first and st.warm_start:
            u, mode, pieces = self._flow(d, u, None, _INF, delta)
            delta = st.tol * self._scale(d, u)
        u, mode, p = self._flow(d, u, mode, dt / st.c, delta)
        pieces += p
        if not np.isfinite(u).all():
            raise StepFailure("diverged", "dual network state became non-finite")
        qdd = d.HJEt @ u - d.Hb
        y = d.A @ u - d.q
        residual = float(np.abs(np.minimum(np.maximum(y - u, d.lo), d.hi) - y).max())
        if commit:
            self._u = u
            self._mode = mode
            self._first = False
        return StepSolution(
            qdd=qdd,
            solve_time_ns=time.perf_counter_ns() - start,
            iterations=pieces,
            residual=residual,
            state=u.copy(),
        )


# --------------------------------------------------------------------------- discrete variant


class DiscreteDualNetwork(Method):
    """Euler iteration of (12), run to convergence at every control step."""

    name = "dual_network_discrete"
    Settings = DiscreteDualNetworkSettings
    stateful = True
    uses_bounds = True
    description = "discrete-time dual network: Euler iteration of (12) to convergence"

    def __init__(self, settings: DiscreteDualNetworkSettings | None = None):
        super().__init__(settings if settings is not None else DiscreteDualNetworkSettings())
        self._u: np.ndarray | None = None
        self._u0: np.ndarray | None = None

    def state_size(self, n: int, m: int) -> int:
        return n + m

    def reset(self, n: int, m: int) -> None:
        N = n + m
        u0 = self.settings.u0
        if u0 is None:
            self._u0 = np.zeros(N)
        else:
            if len(u0) != N or not all(math.isfinite(x) for x in u0):
                raise ConfigError(
                    "methods.dual_network_discrete.u0", f"needs m+n = {N} finite values", list(u0)
                )
            self._u0 = np.array(u0, dtype=float)
        self._u = self._u0.copy()

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        start = time.perf_counter_ns()
        st = self.settings
        if self._u is None or self._u.size != problem.n + problem.m:
            self.reset(problem.n, problem.m)
        d = _prepare(problem)
        A, q, lo, hi = d.A, d.q, d.lo, d.hi
        lam_max = float(lapack.dsyevd(A, compute_v=0)[0][-1])
        h = st.step_factor / max(1.0, lam_max)
        u = (self._u if st.warm_start else self._u0).copy()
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
                        "diverged", f"discrete dual network diverged after {it} iterations"
                    )
            if it >= st.max_iter:
                raise StepFailure(
                    "no_equilibrium",
                    f"discrete dual network not converged after {it} iterations "
                    f"(residual {res:.3e} > {tol:.3e})",
                )
            w *= h
            u += w
            it += 1
        if commit:
            self._u = u
        qdd = d.HJEt @ u - d.Hb
        return StepSolution(
            qdd=qdd,
            solve_time_ns=time.perf_counter_ns() - start,
            iterations=it,
            residual=res,
            state=u.copy(),
        )


DISCRETE_METHODS: list[type[Method]] = [DiscreteDualNetwork]

__all__ = [
    "DISCRETE_METHODS",
    "DiscreteDualNetwork",
    "DiscreteDualNetworkSettings",
    "DualNetworkSettings",
    "DualNeuralNetwork",
]
