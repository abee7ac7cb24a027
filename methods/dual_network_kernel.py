"""Compiled fast path of the dual network: one step whose saturation pattern is proven final.

Along a trajectory almost every control step of `dual_network` ends in the same
linear piece it starts in, and `DualNeuralNetwork._final_if_settled` proves so
with norm bounds. This module is that step — problem data, pattern, proof,
closed form at T and output — as one numba-compiled function, with the same
formulas as the Python path in `torqueopt_cli.methods.dual_network` (the tests compare the
two). Anything else (no proof, a transient that crosses a switching threshold,
malformed data, the warm start's flow to t = ∞) is reported back and handled by
the Python path, which raises the precise errors.

It is compiled by `torqueopt_cli.methods.compiled` (numba, imported only when a run uses it);
without numba (or with ``compiled = false``) the Python path runs alone.
"""

from __future__ import annotations

import math

import numpy as np

#: Return codes of `settled_step`.
OK, FALLBACK, SINGULAR_H = 0, 1, 2

_FREE, _LOW, _HIGH, _EQ = 0, 1, 2, 3


def settled_step(H, b, J, rdd, lower, upper, bounded, u, mode_in, has_mode, T, tol, null_rtol):
    """One call of the network when its pattern is proven final (else FALLBACK).

    Args:
        H: Inertia (n, n), SPD (only its lower triangle is read).
        b: Bias torques (n,).
        J: Task Jacobian (m, n).
        rdd: Required task acceleration (m,).
        lower, upper: Joint-acceleration bounds (n,) (ignored when not `bounded`).
        bounded: Whether the joint rows have the bounds (else ±∞).
        u: Committed state (m + n,).
        mode_in: Previous pattern (m + n,) int64 (used when `has_mode`).
        has_mode: Whether `mode_in` is a valid hint.
        T: Elapsed time in units of c (τ = dt/c), finite ≥ 0.
        tol: Relative hysteresis tolerance.
        null_rtol: Relative null-eigenvalue threshold.

    Returns:
        (code, u(T), mode, θ̈, residual, pieces).
    """
    m, n = J.shape
    N = m + n
    empty_f = np.zeros(0)
    empty_i = np.zeros(0, dtype=np.int64)
    # H = L Lᵀ (Cholesky; L lower).
    L = np.zeros((n, n))
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return SINGULAR_H, empty_f, empty_i, empty_f, 0.0, 0
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    # X = H⁻¹ [J_Eᵀ | b] = H⁻¹ [Jᵀ, I, b], shape (n, N + 1).
    X = np.zeros((n, N + 1))
    for i in range(n):
        for c in range(m):
            X[i, c] = J[c, i]
        X[i, m + i] = 1.0
        X[i, N] = b[i]
    for c in range(N + 1):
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
    # A = J_E H⁻¹ J_Eᵀ, q = J_E H⁻¹ b (rows of J_E: J, then I).
    A = np.empty((N, N))
    q = np.empty(N)
    for r in range(N):
        for c in range(N + 1):
            if r < m:
                s = 0.0
                for k in range(n):
                    s += J[r, k] * X[k, c]
            else:
                s = X[r - m, c]
            if c < N:
                A[r, c] = s
            else:
                q[r] = s
    trA = 0.0
    sq = 0.0
    for i in range(N):
        trA += A[i, i]
        sq += q[i]
    srdd = 0.0
    for i in range(m):
        srdd += rdd[i]
    if not (math.isfinite(trA) and math.isfinite(sq) and math.isfinite(srdd)):
        return FALLBACK, empty_f, empty_i, empty_f, 0.0, 0
    lo = np.empty(N)
    hi = np.empty(N)
    for i in range(m):
        lo[i] = rdd[i]
        hi[i] = rdd[i]
    for i in range(n):
        lo[m + i] = lower[i] if bounded else -math.inf
        hi[m + i] = upper[i] if bounded else math.inf
    # Layout: equality (lo = hi), switching (a finite bound), free (none); rfin.
    kind = np.empty(N, dtype=np.int64)  # 0 free, 1 switching, 2 equality
    rfin = 0.0
    for i in range(N):
        if not lo[i] <= hi[i]:  # empty box or NaN: the Python path says which
            return FALLBACK, empty_f, empty_i, empty_f, 0.0, 0
        if lo[i] == hi[i]:
            kind[i] = 2
        elif lo[i] > -math.inf or hi[i] < math.inf:
            kind[i] = 1
        else:
            kind[i] = 0
        if lo[i] > -math.inf:
            rfin = max(rfin, abs(lo[i]))
        if hi[i] < math.inf:
            rfin = max(rfin, abs(hi[i]))
    # z = (A − I)u − q and the step scale s.
    z = np.empty(N)
    big = rfin
    for i in range(N):
        s = -u[i]
        for k in range(N):
            s += A[i, k] * u[k]
        z[i] = s - q[i]
        big = max(big, abs(q[i]), abs(u[i]), abs(z[i]))
    if not math.isfinite(big):
        return FALLBACK, empty_f, empty_i, empty_f, 0.0, 0
    delta = tol * (1.0 + big)
    # Initial pattern (DualNeuralNetwork._initial_mode + _reclassify).
    mode = np.empty(N, dtype=np.int64)
    for i in range(N):
        if kind[i] == 2:
            mode[i] = _EQ
        elif kind[i] == 0:
            mode[i] = _FREE
        elif has_mode:
            mode[i] = mode_in[i]
        else:
            mode[i] = _EQ  # classified below
    near = -0.125 * delta
    for i in range(N):
        if kind[i] != 1:
            continue
        zi, mi = z[i], mode[i]
        if mi == _FREE:
            v = max(zi - hi[i] - delta, lo[i] - delta - zi)
        elif mi == _LOW:
            v = zi - lo[i] - delta
        elif mi == _HIGH:
            v = hi[i] - delta - zi
        else:
            v = math.inf
        if v > near:
            mode[i] = _LOW if zi < lo[i] else (_HIGH if zi > hi[i] else _FREE)
    pieces = 0
    unew = u.copy()
    if T > 0.0:
        pieces = 1
        ns = 0
        for i in range(N):
            if mode[i] != _FREE:
                ns += 1
        if ns == 0:
            return FALLBACK, empty_f, empty_i, empty_f, 0.0, 0
        S = np.empty(ns, dtype=np.int64)
        F = np.empty(N - ns, dtype=np.int64)
        a = 0
        f = 0
        for i in range(N):
            if mode[i] != _FREE:
                S[a] = i
                a += 1
            else:
                F[f] = i
                f += 1
        nf_ = N - ns
        ASS = np.empty((ns, ns))
        for r in range(ns):
            for c in range(ns):
                ASS[r, c] = A[S[r], S[c]]
        lam, V = np.linalg.eigh(ASS)  # ascending
        if not lam[0] > null_rtol * trA:
            return FALLBACK, empty_f, empty_i, empty_f, 0.0, 0
        # w* = Λ⁻¹Vᵀ(r_S + q_S), w(0) = Vᵀu_S, ‖u_S(0) − u_S*‖₂ = ‖w(0) − w*‖₂.
        ws = np.empty(ns)
        w0 = np.empty(ns)
        nd2 = 0.0
        for k in range(ns):
            sr = 0.0
            su = 0.0
            for r in range(ns):
                i = S[r]
                ri = (hi[i] if mode[i] == _HIGH else lo[i]) + q[i]
                sr += V[r, k] * ri
                su += V[r, k] * u[i]
            ws[k] = sr / lam[k]
            w0[k] = su
            nd2 += (su - ws[k]) ** 2
        nd = math.sqrt(nd2)
        moving = False
        for j in range(nf_):
            if u[F[j]] != 0.0:
                moving = True
        hv = np.zeros(ns)
        nf = 0.0
        if moving:
            nh2 = 0.0
            for k in range(ns):
                s = 0.0
                for r in range(ns):
                    fr = 0.0
                    for j in range(nf_):
                        fr += A[S[r], F[j]] * u[F[j]]
                    s += V[r, k] * fr
                hv[k] = s
                nh2 += s * s
            nf = math.sqrt(nh2)
        uS_star = np.empty(ns)
        for r in range(ns):
            s = 0.0
            for k in range(ns):
                s += V[r, k] * ws[k]
            uS_star[r] = s
        R = nd + nf
        for i in range(N):
            if kind[i] != 1:
                continue
            zs = 0.0
            rn2 = 0.0
            for r in range(ns):
                c = A[i, S[r]] - (1.0 if i == S[r] else 0.0)
                zs += c * uS_star[r]
                rn2 += c * c
            rho = math.sqrt(rn2) * R if R > 0.0 else 0.0
            if moving:
                for j in range(nf_):
                    c = A[i, F[j]] - (1.0 if i == F[j] else 0.0)
                    rho += abs(c) * abs(u[F[j]])
            zi = zs - q[i]
            mi = mode[i]
            if mi == _FREE:
                ok = zi - rho >= lo[i] - delta and zi + rho <= hi[i] + delta
            elif mi == _LOW:
                ok = zi + rho <= lo[i] + delta
            else:
                ok = zi - rho >= hi[i] - delta
            if not ok:
                return FALLBACK, empty_f, empty_i, empty_f, 0.0, 0
        # Final piece: w(T) = w* + e^{−ΛT}(w(0) − w*) − ψ(Λ, T)h, u_F(T) = u_F(0)e^{−T}.
        wT = np.empty(ns)
        for k in range(ns):
            x = lam[k]
            w = ws[k] + math.exp(-x * T) * (w0[k] - ws[k])
            if moving:
                d1 = abs(1.0 - x)
                ph = T if d1 == 0.0 else -math.expm1(-d1 * T) / d1
                w -= math.exp(-min(x, 1.0) * T) * ph * hv[k]
            wT[k] = w
        unew[:] = 0.0
        for r in range(ns):
            s = 0.0
            for k in range(ns):
                s += V[r, k] * wT[k]
            unew[S[r]] = s
        if moving:
            e1 = math.exp(-T)
            for j in range(nf_):
                unew[F[j]] = u[F[j]] * e1
    # Output: y = A u − q, θ̈ = H⁻¹(J_Eᵀu − b), residual ‖P(y − u) − y‖∞.
    qdd = np.empty(n)
    for r in range(n):
        s = 0.0
        for k in range(N):
            s += X[r, k] * unew[k]
        qdd[r] = s - X[r, N]
    res = 0.0
    for i in range(N):
        s = 0.0
        for k in range(N):
            s += A[i, k] * unew[k]
        yi = s - q[i]
        zi = yi - unew[i]
        p = lo[i] if zi < lo[i] else (hi[i] if zi > hi[i] else zi)
        r = abs(p - yi)
        if not r <= res:
            res = r  # NaN propagates
    return OK, unew, mode, qdd, res, pieces
