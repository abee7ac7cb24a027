"""The dual network's formulas, written once as numba-compatible plain Python.

`DualNeuralNetwork` (`torqueopt_cli.methods.dual_network`) calls these functions for
its problem data, saturation patterns, settled-piece proof and output; `compiled`
compiles the same functions with numba (`compiled.compile_module`), and `settled_step`
— one call of the network when its pattern is proven final — is their composition for
the simulation's compiled loop. The Python path runs the compiled copies when the
method's ``compiled`` setting is on, and these functions themselves when it is off (one
source, two executions; the tests compare the two). Only the general path — the
piecewise march through switching events (`dual_network._Piece`) — has no compiled
copy: a step that needs it is handed back to Python. The H solve is LAPACK's ``dposv``
on the Python path and `cholesky_solve`, the same factorisation, in the kernel.

Nothing here imports numba. Conventions: N = m + n + p components, rows of J_E = [J; I; R]
(R the step's general rows (p, n) with bounds [rlo, rhi]; p = 0: empty (0, n) and (0,)
arrays, never None, so that the compiled types do not change);
`kind` of each component: `KIND_FREE` (no finite bound), `KIND_SWITCH` (a finite bound,
not an equality), `KIND_EQ` (lo = hi); patterns (`mode`) hold `FREE`, `LOW`, `HIGH`,
`EQ` per component; times are in units of c (τ = t/c).
"""

from __future__ import annotations

import math

import numpy as np

from torqueopt_cli.methods.arrays import copy_into

#: Return codes of `cholesky_solve`, `network_matrices` and `settled_step`.
OK, FALLBACK, SINGULAR_H, NONFINITE = 0, 1, 2, 3
#: Saturation of a component in a pattern.
FREE, LOW, HIGH, EQ = 0, 1, 2, 3
#: Kinds of a component's box.
KIND_FREE, KIND_SWITCH, KIND_EQ = 0, 1, 2


def phi(x, t):
    """φ(x, t) = (1 − e^{−xt})/x for x ≥ 0 (t at x = 0); t may be ∞ when x > 0."""
    if x == 0.0:
        return t
    return -math.expm1(-x * t) / x


def psi(lam, t):
    """ψ(λ, t) = (e^{−t} − e^{−λt})/(λ − 1) = e^{−min(λ,1)t} φ(|1 − λ|, t), finite t ≥ 0."""
    return math.exp(-min(lam, 1.0) * t) * phi(abs(1.0 - lam), t)


def stacked_rhs(J, R, b, X):
    """X = [J_Eᵀ | b] = [Jᵀ, I, Rᵀ, b], shape (n, N + 1): the right-hand sides of the H solve."""
    m, n = J.shape
    p = R.shape[0]
    N = m + n + p
    for i in range(n):
        for c in range(m):
            X[i, c] = J[c, i]
        for c in range(n):
            X[i, m + c] = 0.0
        X[i, m + i] = 1.0
        for c in range(p):
            X[i, m + n + c] = R[c, i]
        X[i, N] = b[i]


def cholesky_solve(H, X):
    """X ← H⁻¹X by the Cholesky factor of H (only its lower triangle is read).

    The factorisation LAPACK's ``dposv`` does, which the Python path calls instead.

    Returns:
        `OK`, `SINGULAR_H` (H not positive definite) or `NONFINITE` (a NaN pivot).
    """
    n = H.shape[0]
    L = np.zeros((n, n))  # H = L Lᵀ, L lower
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return NONFINITE if s != s else SINGULAR_H
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    for c in range(X.shape[1]):
        for i in range(n):  # forward: L y = rhs
            s = X[i, c]
            for k in range(i):
                s -= L[i, k] * X[k, c]
            X[i, c] = s / L[i, i]
        for i in range(n - 1, -1, -1):  # back: Lᵀ x = y
            s = X[i, c]
            for k in range(i + 1, n):
                s -= L[k, i] * X[k, c]
            X[i, c] = s / L[i, i]
    return OK


def network_matrices(J, R, X, A, q):
    """A = J_E H⁻¹ J_Eᵀ and q = J_E H⁻¹ b from X = H⁻¹[J_Eᵀ | b] (rows of J_E: J, I, R).

    Args:
        J: Task Jacobian (m, n).
        R: General rows (p, n) (p = 0: none).
        X: H⁻¹[J_Eᵀ | b], shape (n, N + 1); θ̈ = X[:, :N]u − X[:, N].
        A: Output (N, N).
        q: Output (N,).

    Returns:
        (code, trace of A): `OK`, or `NONFINITE` when A or q is not finite.
    """
    m, n = J.shape
    N = m + n + R.shape[0]
    trA = 0.0
    sq = 0.0
    for r in range(N):
        for c in range(N + 1):
            if r < m:
                s = 0.0
                for k in range(n):
                    s += J[r, k] * X[k, c]
            elif r < m + n:
                s = X[r - m, c]
            else:
                s = 0.0
                for k in range(n):
                    s += R[r - m - n, k] * X[k, c]
            if c < N:
                A[r, c] = s
            else:
                q[r] = s
        trA += A[r, r]
        sq += q[r]
    if not (math.isfinite(trA) and math.isfinite(sq)):
        return NONFINITE, trA
    return OK, trA


def box(rdd, lower, upper, bounded, rlo, rhi, lo, hi, kind):
    """The stacked box Ω = [lo, hi] of J_E (task rows rdd, joint rows the bounds, general
    rows their bounds), classified.

    Args:
        rdd: Required task acceleration (m,).
        lower, upper: Joint-acceleration bounds (n,) (ignored when not `bounded`).
        bounded: Whether the joint rows have the bounds (else ±∞).
        rlo, rhi: Bounds of the general rows (p,) (±∞ for a one-sided row).
        lo, hi: Outputs (N,).
        kind: Output (N,) int64: `KIND_FREE`, `KIND_SWITCH` or `KIND_EQ`.

    Returns:
        (bad, rfin): the first component whose box is empty or NaN (−1: none) and the
        largest finite |bound|.
    """
    m = rdd.shape[0]
    p = rlo.shape[0]
    N = lo.shape[0]
    n = N - m - p
    for i in range(m):
        lo[i] = rdd[i]
        hi[i] = rdd[i]
    for i in range(n):
        lo[m + i] = lower[i] if bounded else -math.inf
        hi[m + i] = upper[i] if bounded else math.inf
    for i in range(p):
        lo[m + n + i] = rlo[i]
        hi[m + n + i] = rhi[i]
    rfin = 0.0
    for i in range(N):
        if not lo[i] <= hi[i]:
            return i, rfin
        if lo[i] == hi[i]:
            kind[i] = KIND_EQ
        elif lo[i] > -math.inf or hi[i] < math.inf:
            kind[i] = KIND_SWITCH
        else:
            kind[i] = KIND_FREE
        if lo[i] > -math.inf:
            rfin = max(rfin, abs(lo[i]))
        if hi[i] < math.inf:
            rfin = max(rfin, abs(hi[i]))
    return -1, rfin


def switching_state(A, q, u, z):
    """z = y − u = (A − I)u − q into `z`; returns max(|q|, |u|, |z|) (NaN propagates)."""
    N = u.shape[0]
    big = 0.0
    for i in range(N):
        s = -u[i]
        for k in range(N):
            s += A[i, k] * u[k]
        z[i] = s - q[i]
        for v in (abs(q[i]), abs(u[i]), abs(z[i])):
            if not v <= big:
                big = v
    return big


def reclassify(z, lo, hi, kind, mode, delta):
    """Flip every switching component within δ/8 of (or past) its threshold, in place."""
    near = -0.125 * delta
    for i in range(z.shape[0]):
        if kind[i] != KIND_SWITCH:
            continue
        zi, mi = z[i], mode[i]
        if mi == FREE:
            v = max(zi - hi[i] - delta, lo[i] - delta - zi)
        elif mi == LOW:
            v = zi - lo[i] - delta
        elif mi == HIGH:
            v = hi[i] - delta - zi
        else:
            v = math.inf
        if v > near:
            mode[i] = LOW if zi < lo[i] else (HIGH if zi > hi[i] else FREE)


def initial_mode(z, lo, hi, kind, hint, has_hint, delta, mode):
    """The pattern a call starts in: the hint (or none), equalities and free rows fixed,
    then every switching component near or past its threshold reclassified."""
    for i in range(z.shape[0]):
        if kind[i] == KIND_EQ:
            mode[i] = EQ
        elif kind[i] == KIND_FREE:
            mode[i] = FREE
        elif has_hint:
            mode[i] = hint[i]
        else:
            mode[i] = EQ  # no switching mode: classified by `reclassify`
    reclassify(z, lo, hi, kind, mode, delta)


def saturated_split(mode):
    """(S, F): the indices of the saturated and of the free components of a pattern."""
    N = mode.shape[0]
    ns = 0
    for i in range(N):
        if mode[i] != FREE:
            ns += 1
    S = np.empty(ns, dtype=np.int64)
    F = np.empty(N - ns, dtype=np.int64)
    a = 0
    f = 0
    for i in range(N):
        if mode[i] != FREE:
            S[a] = i
            a += 1
        else:
            F[f] = i
            f += 1
    return S, F


def bands_hold(A, q, lo, hi, kind, mode, u, S, F, uS_star, R, moving, delta):
    """Whether every switching z_i(τ), τ ≥ 0, stays inside its mode's band.

    |z_i(τ) − z_i*| ≤ ‖(A − I)_{i,S}‖₂ R + |(A − I)_{i,F}|·|u_F(0)|, with z* from the
    equilibrium u_S* of the saturated block and R the bound on ‖u_S(τ) − u_S*‖₂.
    """
    for i in range(u.shape[0]):
        if kind[i] != KIND_SWITCH:
            continue
        zs = 0.0
        rn2 = 0.0
        for r in range(S.shape[0]):
            c = A[i, S[r]] - (1.0 if i == S[r] else 0.0)
            zs += c * uS_star[r]
            rn2 += c * c
        rho = math.sqrt(rn2) * R if R > 0.0 else 0.0
        if moving:
            for j in range(F.shape[0]):
                c = A[i, F[j]] - (1.0 if i == F[j] else 0.0)
                rho += abs(c) * abs(u[F[j]])
        zi = zs - q[i]
        mi = mode[i]
        if mi == FREE:
            ok = zi - rho >= lo[i] - delta and zi + rho <= hi[i] + delta
        elif mi == LOW:
            ok = zi + rho <= lo[i] + delta
        else:
            ok = zi - rho >= hi[i] - delta
        if not ok:
            return False
    return True


def settled_piece(A, q, lo, hi, kind, u, mode, T, delta, null_rtol, trA, u_out):
    """Prove with norm bounds that the piece of `mode` has no crossing; then u(T) into u_out.

    With A_SS = VΛVᵀ ≻ 0 (λ_min above the null threshold), ‖e^{−A_SS τ}‖₂ ≤ 1 gives
    ‖u_S(τ) − u_S*‖₂ ≤ ‖u_S(0) − u_S*‖₂ + ‖A_SF u_F(0)‖₂ for all τ ≥ 0, and
    |u_F,j(τ)| ≤ |u_F,j(0)| (`bands_hold` turns these into bounds on z). When they keep
    every band, the piece is final on [0, ∞) and u(T) is its closed form w(T) = w* +
    e^{−ΛT}(w(0) − w*) − ψ(Λ, T)h, u_F(T) = u_F(0)e^{−T} (T = ∞: the equilibrium).

    Returns:
        Whether the piece is proven final (False: no saturated component, a null mode, or
        a band the enclosure may cross; u_out is then unspecified).
    """
    S, F = saturated_split(mode)
    ns = S.shape[0]
    nf_ = F.shape[0]
    if ns == 0:
        return False
    ASS = np.empty((ns, ns))
    for r in range(ns):
        for c in range(ns):
            ASS[r, c] = A[S[r], S[c]]
    lam, V = np.linalg.eigh(ASS)  # ascending
    if not lam[0] > null_rtol * trA:
        return False
    # w* = Λ⁻¹Vᵀ(r_S + q_S), w(0) = Vᵀu_S, ‖u_S(0) − u_S*‖₂ = ‖w(0) − w*‖₂.
    ws = np.empty(ns)
    w0 = np.empty(ns)
    nd2 = 0.0
    for k in range(ns):
        sr = 0.0
        su = 0.0
        for r in range(ns):
            i = S[r]
            ri = (hi[i] if mode[i] == HIGH else lo[i]) + q[i]
            sr += V[r, k] * ri
            su += V[r, k] * u[i]
        ws[k] = sr / lam[k]
        w0[k] = su
        nd2 += (su - ws[k]) ** 2
    moving = False
    for j in range(nf_):
        if u[F[j]] != 0.0:
            moving = True
    hv = np.zeros(ns)  # h = Vᵀ A_SF u_F(0)
    nh2 = 0.0
    if moving:
        for k in range(ns):
            s = 0.0
            for r in range(ns):
                fr = 0.0
                for j in range(nf_):
                    fr += A[S[r], F[j]] * u[F[j]]
                s += V[r, k] * fr
            hv[k] = s
            nh2 += s * s
    uS_star = np.empty(ns)
    for r in range(ns):
        s = 0.0
        for k in range(ns):
            s += V[r, k] * ws[k]
        uS_star[r] = s
    if not bands_hold(A, q, lo, hi, kind, mode, u, S, F, uS_star, math.sqrt(nd2) +
                      math.sqrt(nh2), moving, delta):  # fmt: skip
        return False
    u_out[:] = 0.0
    if T == math.inf:
        for r in range(ns):
            u_out[S[r]] = uS_star[r]
        return True
    wT = np.empty(ns)
    for k in range(ns):
        wT[k] = ws[k] + math.exp(-lam[k] * T) * (w0[k] - ws[k])
        if moving:
            wT[k] -= psi(lam[k], T) * hv[k]
    for r in range(ns):
        s = 0.0
        for k in range(ns):
            s += V[r, k] * wT[k]
        u_out[S[r]] = s
    if moving:
        e1 = math.exp(-T)
        for j in range(nf_):
            u_out[F[j]] = u[F[j]] * e1
    return True


def output(X, A, q, lo, hi, u, qdd):
    """θ̈ = H⁻¹(J_Eᵀu − b) into `qdd`; returns the residual ‖P(y − u) − y‖∞ = ‖c·u̇‖∞.

    The residual is in the units of y (NaN propagates).
    """
    n = X.shape[0]
    N = u.shape[0]
    for r in range(n):
        s = 0.0
        for k in range(N):
            s += X[r, k] * u[k]
        qdd[r] = s - X[r, N]
    res = 0.0
    for i in range(N):
        s = 0.0
        for k in range(N):
            s += A[i, k] * u[k]
        yi = s - q[i]
        zi = yi - u[i]
        p = lo[i] if zi < lo[i] else (hi[i] if zi > hi[i] else zi)
        r = abs(p - yi)
        if not r <= res:
            res = r
    return res


def settled_step(H, b, J, R, rdd, lower, upper, bounded, rlo, rhi, u, hint, has_hint, T, tol,
                 null_rtol, u_out, mode, qdd):  # fmt: skip
    """One call of the network when its pattern is proven final, else `FALLBACK`.

    The composition of the functions above, as `DualNeuralNetwork.solve` composes them
    on its Python path (which also handles every case reported back here).

    Args:
        H, b, J, R, rdd, lower, upper, bounded, rlo, rhi: The step's problem (see
            `cholesky_solve`, `network_matrices`, `box`; p = 0: R (0, n), rlo and rhi (0,)).
        u: Committed state (N,).
        hint: Previous pattern (N,) int64 (used when `has_hint`).
        has_hint: Whether `hint` is a valid pattern.
        T: Elapsed time in units of c (τ = dt/c), finite ≥ 0.
        tol: Relative hysteresis tolerance.
        null_rtol: Relative null-eigenvalue threshold.
        u_out, mode, qdd: Outputs: u(T) (N,), the pattern (N,) int64, θ̈ (n,).

    Returns:
        (code, residual, pieces): code `OK`, `FALLBACK` or `SINGULAR_H`.
    """
    m, n = J.shape
    N = m + n + R.shape[0]
    X = np.empty((n, N + 1))
    A = np.empty((N, N))
    q = np.empty(N)
    stacked_rhs(J, R, b, X)
    code = cholesky_solve(H, X)
    if code != OK:
        return (SINGULAR_H if code == SINGULAR_H else FALLBACK), 0.0, 0
    code, trA = network_matrices(J, R, X, A, q)
    if code != OK:
        return FALLBACK, 0.0, 0
    srdd = 0.0
    for i in range(m):
        srdd += rdd[i]
    lo = np.empty(N)
    hi = np.empty(N)
    kind = np.empty(N, dtype=np.int64)
    bad, rfin = box(rdd, lower, upper, bounded, rlo, rhi, lo, hi, kind)
    if not math.isfinite(srdd) or bad >= 0:  # the Python path says what is wrong
        return FALLBACK, 0.0, 0
    z = np.empty(N)
    big = switching_state(A, q, u, z)
    if not math.isfinite(big):
        return FALLBACK, 0.0, 0
    delta = tol * (1.0 + max(big, rfin))
    initial_mode(z, lo, hi, kind, hint, has_hint, delta, mode)
    pieces = 0
    if T > 0.0:
        if not settled_piece(A, q, lo, hi, kind, u, mode, T, delta, null_rtol, trA, u_out):
            return FALLBACK, 0.0, 0
        pieces = 1
    else:
        copy_into(u_out, u)
    return OK, output(X, A, q, lo, hi, u_out, qdd), pieces


#: The functions `compiled` compiles (in this order: each calls only earlier ones).
COMPILED = (
    "phi",
    "psi",
    "stacked_rhs",
    "cholesky_solve",
    "network_matrices",
    "box",
    "switching_state",
    "reclassify",
    "initial_mode",
    "saturated_split",
    "bands_hold",
    "settled_piece",
    "output",
    "settled_step",
)
