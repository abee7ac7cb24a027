"""The LVI-PDNN's settled step, written once as numba-compatible plain Python.

`LviPdnn` (`methods/lvi_pdnn.py`) calls `settled_step` compiled by numba
(`compiled.lvi`) for each call whose saturation pattern is proven final by the log-norm
bound (the usual case along a trajectory), and the simulation's compiled loop calls it
through `compiled.lvi_pdnn_step`; a step it cannot prove (a switch ahead, a singular
piece, a dual at ϖ, the first call of a warm start) returns `FALLBACK` and is redone by
`solve`, whose march (`flow` below, compiled; the Python march where it stops) also
raises the precise `StepFailure`. With
``compiled = false`` these functions run as Python (the tests compare the two).

The formulas are those of `lvi_pdnn` (docs/networks.md): M, p, Ω; v = (I − M)u − p; the
pattern with the dual network's hysteresis (`initial_mode`, the same source); the piece
u' = Bu + e, B = (I + Mᵀ)(D(I − M) − I), e = (I + Mᵀ)(−Dp + (I − D)c); the proof
‖u(τ) − u*‖₂ ≤ e^{max(μ₂,0)T}‖u(0) − u*‖₂ with every |v_i − v_i*| ≤ ‖(I − M)_i‖₂ r inside
its band; u(T) = u* + e^{BT}(u(0) − u*) by the same [6/6] Padé scaling and squaring.
Conventions: u = [x; λ; μ] (N = n + m + k); rows as A x ≤ b (k, n), none: (0, n), (0,).
"""

from __future__ import annotations

import math

import numpy as np

from torqueopt_cli.methods.arrays import copy_into
from torqueopt_cli.methods.dual_network_kernel import (  # noqa: F401 - used by the compiled copies
    EQ,
    FREE,
    HIGH,
    KIND_EQ,
    KIND_FREE,
    KIND_SWITCH,
    LOW,
    initial_mode,
    reclassify,
)

#: Return codes of `settled_step`.
OK, FALLBACK = 0, 1
#: Pivots below this fraction of the largest mark a matrix singular for `lu_solve`.
LU_RTOL = 1e-13
#: Return codes of `march_piece`: the call ends in the piece, or a component switches.
END, SWITCH = 0, 1
#: The functions `compiled` compiles (they call each other's compiled copies).
COMPILED = ("reclassify", "initial_mode", "lu_solve", "expm_into", "network_data",
            "settled_step", "quad_root", "v_sw", "piece_into", "final_into", "advance",
            "march_piece", "flow")  # fmt: skip
#: The ones inlined into their compiled callers (`compile_module`): each has one compiled
#: caller (final_into and advance two, in one function) and none in Python. Measured, cold:
#: the flow's compile 19.3 → 13.9 CPU-s, the settled step's ~1 s less.
INLINED = ("network_data", "piece_into", "final_into", "advance", "march_piece")

_PADE6 = (1.0, 1 / 2, 5 / 44, 1 / 66, 1 / 792, 1 / 15840, 1 / 665280)


def lu_solve(K, X):
    """X ← K⁻¹X by LU with partial pivoting (K and X are overwritten); False: singular."""
    s = K.shape[0]
    c = X.shape[1]
    big = 0.0
    for i in range(s):
        for j in range(s):
            big = max(big, abs(K[i, j]))
    if not big > 0.0:
        return False
    for col in range(s):
        piv = col
        best = abs(K[col, col])
        for i in range(col + 1, s):
            if abs(K[i, col]) > best:
                best = abs(K[i, col])
                piv = i
        if not best > LU_RTOL * big:  # also NaN
            return False
        if piv != col:
            for j in range(s):
                K[col, j], K[piv, j] = K[piv, j], K[col, j]
            for j in range(c):
                X[col, j], X[piv, j] = X[piv, j], X[col, j]
        inv = 1.0 / K[col, col]
        for i in range(col + 1, s):
            f = K[i, col] * inv
            if f != 0.0:
                for j in range(col + 1, s):
                    K[i, j] -= f * K[col, j]
                for j in range(c):
                    X[i, j] -= f * X[col, j]
    for j in range(c):
        for i in range(s - 1, -1, -1):
            acc = X[i, j]
            for k in range(i + 1, s):
                acc -= K[i, k] * X[k, j]
            X[i, j] = acc / K[i, i]
    return True


def expm_into(X, out):
    """out = e^X: [6/6] Padé after scaling ‖X‖∞ to ≤ ½, then squaring (`lvi_pdnn.expm`).

    Returns:
        False when the denominator is singular or X is not finite.
    """
    s_ = X.shape[0]
    norm = 0.0
    for i in range(s_):
        r = 0.0
        for j in range(s_):
            r += abs(X[i, j])
        if not r <= norm:
            norm = r
    if not math.isfinite(norm):
        return False
    sq = 0
    if norm > 0.5:
        sq = max(0, math.frexp(norm)[1] + 1)
    A = X * (0.5**sq)
    eye = np.eye(s_)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    c = _PADE6
    even = c[0] * eye + c[2] * A2 + c[4] * A4 + c[6] * A6
    odd = A @ (c[1] * eye + c[3] * A2 + c[5] * A4)
    num = even + odd
    den = even - odd
    if not lu_solve(den, num):
        return False
    for _ in range(sq):
        num = num @ num
    copy_into(out, num)
    return True


def network_data(W, q, J, A, b, rdd, lower, upper, bounded, varpi, ImM, G, p, lo, hi, kind):
    """I − M, G = I + Mᵀ, p and the box Ω with its kinds (`lvi_pdnn.network_data`).

    Returns:
        (code, rfin): code −1 when fine, −2 for non-finite data, else the first empty
        component; rfin the largest finite |ξ±|, |b| (ϖ left out).
    """
    m, n = J.shape
    k = A.shape[0]
    N = n + m + k
    for i in range(N):
        for j in range(N):
            ImM[i, j] = 0.0
            G[i, j] = 0.0
    for i in range(n):  # M[:n] = [W, −Jᵀ, Aᵀ], M[n:n+m, :n] = J, M[n+m:, :n] = −A
        for j in range(n):
            ImM[i, j] = -W[i, j]
            G[j, i] = W[i, j]
        for j in range(m):
            ImM[i, n + j] = J[j, i]
            G[n + j, i] = -J[j, i]
            ImM[n + j, i] = -J[j, i]
            G[i, n + j] = J[j, i]
        for j in range(k):
            ImM[i, n + m + j] = -A[j, i]
            G[n + m + j, i] = A[j, i]
            ImM[n + m + j, i] = A[j, i]
            G[i, n + m + j] = -A[j, i]
    fin = 0.0
    for i in range(N):
        ImM[i, i] += 1.0
        G[i, i] += 1.0
        for j in range(N):
            fin += ImM[i, j]
    rfin = 0.0
    for i in range(n):
        p[i] = q[i]
        fin += q[i]
        lo[i] = lower[i] if bounded else -math.inf
        hi[i] = upper[i] if bounded else math.inf
    for j in range(m):
        p[n + j] = -rdd[j]
        fin += rdd[j]
        lo[n + j] = -varpi
        hi[n + j] = varpi
    for j in range(k):
        p[n + m + j] = b[j]
        fin += b[j]
        lo[n + m + j] = 0.0
        hi[n + m + j] = varpi
        rfin = max(rfin, abs(b[j]))
    if not math.isfinite(fin):
        return -2, rfin
    for i in range(N):
        if not lo[i] <= hi[i]:
            return i, rfin
        if lo[i] == hi[i]:
            kind[i] = KIND_EQ
        elif lo[i] > -math.inf or hi[i] < math.inf:
            kind[i] = KIND_SWITCH
        else:
            kind[i] = KIND_FREE
        if i < n:
            if lo[i] > -math.inf:
                rfin = max(rfin, abs(lo[i]))
            if hi[i] < math.inf:
                rfin = max(rfin, abs(hi[i]))
    return -1, rfin


def settled_step(W, q, J, A, b, rdd, lower, upper, bounded, varpi, u, hint, has_hint, T, tol,
                 u_out, mode, qdd):  # fmt: skip
    """One call of the network when its pattern is proven final on [0, T] (τ units).

    Writes u(T) into `u_out`, the pattern into `mode` and x = u(T)[:n] into `qdd`.

    Returns:
        (code, residual, pieces): `OK`, or `FALLBACK` (the Python path redoes the call);
        residual ‖P_Ω(v) − u‖∞ at the end; pieces 1 (0 when T = 0).
    """
    m, n = J.shape
    N = u.shape[0]
    ImM = np.empty((N, N))
    G = np.empty((N, N))
    p = np.empty(N)
    lo = np.empty(N)
    hi = np.empty(N)
    kind = np.empty(N, dtype=np.int64)
    code, rfin = network_data(W, q, J, A, b, rdd, lower, upper, bounded, varpi, ImM, G, p, lo,
                              hi, kind)  # fmt: skip
    if code != -1:
        return FALLBACK, 0.0, 0
    v = ImM @ u - p
    big = rfin
    for i in range(N):
        for x in (abs(p[i]), abs(u[i]), abs(v[i])):
            if not x <= big:
                big = x
    if not math.isfinite(big):
        return FALLBACK, 0.0, 0
    delta = tol * (1.0 + big)
    initial_mode(v, lo, hi, kind, hint, has_hint, delta, mode)
    for i in range(n, N):  # a dual held at ϖ: the Python path says so
        if (i < n + m and mode[i] != FREE) or mode[i] == HIGH:
            return FALLBACK, 0.0, 0
    pieces = 0
    if T == 0.0:
        copy_into(u_out, u)
    else:
        pieces = 1
        # B = G(D(I − M) − I), e = G(−Dp + (I − D)c)
        K = np.empty((N, N))
        w = np.empty(N)
        for i in range(N):
            free = mode[i] == FREE
            for j in range(N):
                K[i, j] = ImM[i, j] if free else 0.0
            K[i, i] -= 1.0
            if free:
                w[i] = -p[i]
            elif mode[i] == HIGH:
                w[i] = hi[i]
            else:
                w[i] = lo[i]
        B = G @ K
        e = G @ w
        S = 0.5 * (B + B.T)
        mu = np.linalg.eigvalsh(S)[-1]
        if T == math.inf and mu > 0.0:
            return FALLBACK, 0.0, 0
        Bc = B.copy()
        us = np.empty((N, 1))
        for i in range(N):
            us[i, 0] = -e[i]
        if not lu_solve(Bc, us):
            return FALLBACK, 0.0, 0
        r = 0.0
        for i in range(N):
            r += (u[i] - us[i, 0]) ** 2
        r = math.sqrt(r)
        if mu > 0.0:
            r *= math.exp(min(mu * T, 700.0))
        for i in range(N):
            if kind[i] != KIND_SWITCH:
                continue
            vs = -p[i]
            rho = 0.0
            for j in range(N):
                vs += ImM[i, j] * us[j, 0]
                rho += ImM[i, j] * ImM[i, j]
            ext = math.sqrt(rho) * r
            mi = mode[i]
            if mi == FREE:
                ok = vs - ext > lo[i] - delta and vs + ext < hi[i] + delta
            elif mi == LOW:
                ok = vs + ext < lo[i] + delta
            else:
                ok = vs - ext > hi[i] - delta
            if not ok:
                return FALLBACK, 0.0, 0
        if T == math.inf:
            for i in range(N):
                u_out[i] = us[i, 0]
        else:
            E = np.empty((N, N))
            if not expm_into(B * T, E):
                return FALLBACK, 0.0, 0
            d0 = np.empty(N)
            for i in range(N):
                d0[i] = u[i] - us[i, 0]
            d1 = E @ d0
            for i in range(N):
                u_out[i] = us[i, 0] + d1[i]
    v = ImM @ u_out - p
    res = 0.0
    for i in range(N):
        c = lo[i] if v[i] < lo[i] else (hi[i] if v[i] > hi[i] else v[i])
        x = abs(c - u_out[i])
        if not x <= res:
            res = x
    for i in range(n):
        qdd[i] = u_out[i]
    if not math.isfinite(res):
        return FALLBACK, 0.0, 0
    return OK, res, pieces


# ---------------------------------------------------------------------- the march (`_flow`)
# The Python path's `_flow`, `_Piece` and `_march` (`lvi_pdnn.py`) for a finite T, written
# out for numba: the same pieces, enclosures and step rule. A march that ends the Python way
# raises (a budget spent, a stall, a non-finite state, a singular exponential) returns
# `FALLBACK`, and the Python path redoes the call and raises the precise failure.


def quad_root(m, r, Z):
    """Largest L with max(0, r·L + Z·L²/2) ≤ m (m ≥ 0) (`network_common._quad_root`)."""
    if m == math.inf:
        return math.inf
    if m <= 0.0:
        return 0.0
    if Z <= 0.0:
        return m / r if r > 0.0 else math.inf
    disc = math.sqrt(r * r + 2.0 * Z * m)
    return 2.0 * m / (r + disc) if r > 0.0 else (disc - r) / Z


def v_sw(Csw, psw, u):
    """The switching components v_sw = C u − p_sw (plain loops: C may have no rows)."""
    ns, N = Csw.shape
    out = np.empty(ns)
    for k in range(ns):
        acc = 0.0
        for j in range(N):
            acc += Csw[k, j] * u[j]
        out[k] = acc - psw[k]
    return out


def piece_into(ImM, G, p, lo, hi, mode, sw, delta, B, e, aug, us, rho2, lo_thr, hi_thr):
    """The affine piece u' = Bu + e of `mode` (`lvi_pdnn._Piece`).

    Writes B, e, aug = [[B, e], [0, 0]], u* (B u* = −e), sup-factors ρ2_i = ‖(C B)_i‖₂ of
    |v̈_i| and the switching components' thresholds.

    Returns:
        (μ₂(B), whether u* exists).
    """
    N = p.shape[0]
    K = np.empty((N, N))
    w = np.empty(N)
    for i in range(N):
        free = mode[i] == FREE
        for j in range(N):
            K[i, j] = ImM[i, j] if free else 0.0
        K[i, i] -= 1.0
        if free:
            w[i] = -p[i]
        elif mode[i] == HIGH:
            w[i] = hi[i]
        else:
            w[i] = lo[i]
    copy_into(B, G @ K)
    copy_into(e, G @ w)
    aug[:, :] = 0.0
    copy_into(aug[:N, :N], B)
    copy_into(aug[:N, N], e)
    mu = np.linalg.eigvalsh(0.5 * (B + B.T))[-1]
    Bc = B.copy()
    rhs = np.empty((N, 1))
    for i in range(N):
        rhs[i, 0] = -e[i]
    has_star = lu_solve(Bc, rhs)
    for i in range(N):
        us[i] = rhs[i, 0]
        if not math.isfinite(us[i]):
            has_star = False
    for k in range(sw.shape[0]):
        i = sw[k]
        acc = 0.0
        for j in range(N):
            cb = 0.0
            for l in range(N):
                cb += ImM[i, l] * B[l, j]
            acc += cb * cb
        rho2[k] = math.sqrt(acc)
        if mode[i] == FREE:
            lo_thr[k], hi_thr[k] = lo[i] - delta, hi[i] + delta
        elif mode[i] == LOW:
            lo_thr[k], hi_thr[k] = -math.inf, lo[i] + delta
        else:
            lo_thr[k], hi_thr[k] = hi[i] - delta, math.inf
    return mu, has_star


def final_into(B, mu, us, has_star, Csw, psw, rho, lo_thr, hi_thr, u, T, out):
    """u(T) into `out` when the piece is proven to hold on [0, T] (`_Piece.final_at`).

    Returns:
        1 (proven), 0 (not proven), −1 (the exponential failed).
    """
    if not has_star:
        return 0
    N = u.shape[0]
    d0 = u - us
    r = math.sqrt(np.sum(d0 * d0))
    if mu > 0.0:
        r *= math.exp(mu * T) if mu * T < 700.0 else math.inf
    vstar = v_sw(Csw, psw, us)
    for k in range(psw.shape[0]):
        ext = rho[k] * r
        if not (vstar[k] + ext < hi_thr[k] and vstar[k] - ext > lo_thr[k]):
            return 0
    E = np.empty((N, N))
    if not expm_into(B * T, E):
        return -1
    copy_into(out, us + E @ d0)
    return 1


def advance(aug, u, s, out):
    """u after τ = s in the piece (`_Piece.at`), into `out`; False: the exponential failed."""
    N = u.shape[0]
    if s == 0.0:
        copy_into(out, u)
        return True
    E = np.empty((N + 1, N + 1))
    if not expm_into(aug * s, E):
        return False
    for i in range(N):
        acc = E[i, N]
        for j in range(N):
            acc += E[i, j] * u[j]
        out[i] = acc
    return True


def march_piece(B, e, aug, mu, us, has_star, Csw, psw, rho, rho2, lo_thr, hi_thr, u, T, delta,
                budget, out):  # fmt: skip
    """Where the piece ends (`LviPdnn._march`, finite T), u there into `out`.

    Returns:
        (code, τ, iterations, settled): code `END` (at T), `SWITCH` (at τ) or `FALLBACK`;
        settled 1 when the end was proven by `final_into`, 0 when marched to T.
    """
    near = -0.125 * delta
    f = final_into(B, mu, us, has_star, Csw, psw, rho, lo_thr, hi_thr, u, T, out)
    if f != 0:
        return (END if f == 1 else FALLBACK), T, 0, 1
    ns = psw.shape[0]
    a = 0.0
    ua = u.copy()
    ub = np.empty_like(u)
    va = v_sw(Csw, psw, ua)
    h = T
    it = 0
    grow = max(mu, 0.0)
    while True:
        it += 1
        if it > budget:
            return FALLBACK, a, it, 0
        b = min(a + h, T)
        L = b - a
        if not advance(aug, ua, L, ub):
            return FALLBACK, a, it, 0
        for i in range(ub.shape[0]):
            if not math.isfinite(ub[i]):
                return FALLBACK, a, it, 0
        vb = v_sw(Csw, psw, ub)
        du = B @ ua + e
        g = math.sqrt(np.sum(du * du)) * math.exp(min(grow * L, 700.0))
        inside = True
        for k in range(ns):
            wide = rho2[k] * g
            top = max(va[k], vb[k]) + wide * L * L / 8.0
            bot = min(va[k], vb[k]) - wide * L * L / 8.0
            if not (top <= hi_thr[k] and bot >= lo_thr[k]):
                inside = False
                break
        if inside:
            a = b
            copy_into(ua, ub)
            va = vb
            if a >= T:
                copy_into(out, ua)
                return END, T, it, 0
            f = final_into(B, mu, us, has_star, Csw, psw, rho, lo_thr, hi_thr, ua, T - a, out)
            if f != 0:
                return (END if f == 1 else FALLBACK), T, it, 1
            h = 2.0 * L
            continue
        vd = v_sw(Csw, np.zeros(ns), du)
        step = math.inf
        for k in range(ns):
            wide = rho2[k] * g
            step = min(step, quad_root(hi_thr[k] - va[k], vd[k], wide),
                       quad_root(va[k] - lo_thr[k], -vd[k], wide))  # fmt: skip
        step = min(step, L)
        if not step > 0.0 or a + step <= a:
            return FALLBACK, a, it, 0
        h = max(2.0 * step, min(0.5 * L, 16.0 * step))
        a += step
        if not advance(aug, ua, step, ub):
            return FALLBACK, a, it, 0
        copy_into(ua, ub)
        va = v_sw(Csw, psw, ua)
        if a >= T:
            copy_into(out, ua)
            return END, T, it, 0
        worst = -math.inf
        for k in range(ns):
            worst = max(worst, va[k] - hi_thr[k], lo_thr[k] - va[k])
        if worst > near:
            copy_into(out, ua)
            return SWITCH, a, it, 0


def flow(ImM, G, p, lo, hi, kind, u, mode, T, delta, max_pieces, u_out):
    """Evolve u for a finite τ = T from the pattern `mode` (`LviPdnn._flow`), compiled.

    `mode` is the call's initial pattern and becomes the final one (in place); u(T) goes
    into `u_out`.

    Returns:
        (code, pieces, settled, marched): `OK` or `FALLBACK` (redo on the Python path);
        settled / marched: pieces ended by the proof / by marching to T (`path_counts`).
    """
    N = u.shape[0]
    ns = 0
    for i in range(N):
        if kind[i] == KIND_SWITCH:
            ns += 1
    sw = np.empty(ns, dtype=np.int64)
    ns = 0
    for i in range(N):
        if kind[i] == KIND_SWITCH:
            sw[ns] = i
            ns += 1
    Csw = np.empty((ns, N))
    psw = np.empty(ns)
    rho = np.empty(ns)
    for k in range(ns):
        copy_into(Csw[k, :], ImM[sw[k]])
        psw[k] = p[sw[k]]
        rho[k] = math.sqrt(np.sum(Csw[k] * Csw[k]))
    B = np.empty((N, N))
    e = np.empty(N)
    aug = np.empty((N + 1, N + 1))
    us = np.empty(N)
    rho2 = np.empty(ns)
    lo_thr = np.empty(ns)
    hi_thr = np.empty(ns)
    cur = u.copy()
    t = 0.0
    pieces = 0
    settled = 0
    marched = 0
    budget = 100 * max_pieces
    while True:
        pieces += 1
        if pieces > max_pieces:
            return FALLBACK, pieces, settled, marched
        mu, has_star = piece_into(ImM, G, p, lo, hi, mode, sw, delta, B, e, aug, us, rho2,
                                  lo_thr, hi_thr)  # fmt: skip
        code, tau, used, proven = march_piece(B, e, aug, mu, us, has_star, Csw, psw, rho,
                                              rho2, lo_thr, hi_thr, cur, T - t, delta,
                                              budget, u_out)  # fmt: skip
        budget -= used
        if code == FALLBACK:
            return FALLBACK, pieces, settled, marched
        if code == END:
            if proven:
                settled += 1
            else:
                marched += 1
            return OK, pieces, settled, marched
        t += tau
        copy_into(cur, u_out)
        v = ImM @ cur - p
        reclassify(v, lo, hi, kind, mode, delta)
        if t >= T:
            return OK, pieces, settled, marched
