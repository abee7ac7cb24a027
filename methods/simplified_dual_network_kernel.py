"""The simplified dual network's settled step, as numba-compatible plain Python.

The network is the dual network's flow with other data (`simplified_dual_network`), so
this module only writes the data — X = [MEᵀ | −s], A = EMEᵀ, q_E = −Es from one Cholesky
factorisation of W and one of JW⁻¹Jᵀ (`network_data`) — and composes them with the dual
network's own formulas (`dual_network_kernel`: `box`, `initial_mode`, `settled_piece`,
`output`; the same source) into `settled_step`, plus the closed-form proof for a pattern
with no saturated component (`free_piece`, as `DualNeuralNetwork._final_if_free`).
`compiled` compiles these functions; `SimplifiedDualNetwork.solve` calls the compiled
`settled_step` and the simulation's compiled loop `compiled.simplified_dual_network_step`;
a step it cannot prove final returns `FALLBACK` and runs on the Python path.
Conventions as in `dual_network_kernel` (N = n + p rows of E = [I; R]).
"""

from __future__ import annotations

import math

import numpy as np

from torqueopt_cli.methods.arrays import copy_into
from torqueopt_cli.methods.closed_form import RCOND_SINGULAR
from torqueopt_cli.methods.dual_network_kernel import (  # noqa: F401 - used by the compiled copies
    EQ,
    FALLBACK,
    FREE,
    HIGH,
    KIND_EQ,
    KIND_FREE,
    KIND_SWITCH,
    LOW,
    NONFINITE,
    OK,
    SINGULAR_H,
    bands_hold,
    box,
    cholesky_solve,
    initial_mode,
    output,
    phi,
    psi,
    reclassify,
    saturated_split,
    settled_piece,
    switching_state,
)

#: The functions `compiled` compiles (each calls only earlier ones).
COMPILED = ("phi", "psi", "cholesky_solve", "box", "switching_state", "reclassify",
            "initial_mode", "saturated_split", "bands_hold", "settled_piece", "output",
            "network_data", "free_piece", "settled_step")  # fmt: skip


def network_data(W, q, J, R, rdd, X, A, qE):
    """X = [MEᵀ | −s] (n, N + 1), A = EMEᵀ (N, N) and q_E = −Es (N,), E = [I; R].

    Returns:
        (code, trace of A): `OK`, `SINGULAR_H` (W not positive definite, or JW⁻¹Jᵀ with an
        rcond estimate below `RCOND_SINGULAR`) or `FALLBACK` (data not finite).
    """
    m, n = J.shape
    p = R.shape[0]
    N = n + p
    Y = np.empty((n, m + N + 1))  # W⁻¹[Jᵀ | Eᵀ | q]
    for i in range(n):
        for c in range(m):
            Y[i, c] = J[c, i]
        for c in range(n):
            Y[i, m + c] = 1.0 if c == i else 0.0
        for c in range(p):
            Y[i, m + n + c] = R[c, i]
        Y[i, m + N] = q[i]
    code = cholesky_solve(W, Y)
    if code != OK:
        return (SINGULAR_H if code == SINGULAR_H else FALLBACK), 0.0
    WJt = Y[:, :m].copy()
    S = J @ WJt
    Z = np.empty((m, N + 2))  # (JW⁻¹Jᵀ)⁻¹[JW⁻¹Eᵀ | JW⁻¹q | d]
    JY = J @ Y[:, m:].copy()
    for i in range(m):
        for c in range(N + 1):
            Z[i, c] = JY[i, c]
        Z[i, N + 1] = rdd[i]
    Ssym = 0.5 * (S + S.T)
    # the rcond estimate of the Python path: min/max of the Cholesky factor's diagonal²
    L = np.zeros((m, m))
    lo_d, hi_d = math.inf, 0.0
    for j in range(m):
        s = Ssym[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return SINGULAR_H, 0.0
        lo_d, hi_d = min(lo_d, s), max(hi_d, s)
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, m):
            s = Ssym[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    if not lo_d >= RCOND_SINGULAR * hi_d:
        return SINGULAR_H, 0.0
    code = cholesky_solve(Ssym, Z)
    if code != OK:
        return SINGULAR_H, 0.0
    # contiguous copies: numba's @ is slow on strided views
    MEt = Y[:, m : m + N].copy() - WJt @ Z[:, :N].copy()
    s_vec = -(Y[:, m + N].copy() - WJt @ Z[:, N].copy()) + WJt @ Z[:, N + 1].copy()
    for i in range(n):
        for c in range(N):
            X[i, c] = MEt[i, c]
        X[i, N] = -s_vec[i]
    Afull = np.empty((N, N))
    for r in range(N):
        for c in range(N):
            if r < n:
                Afull[r, c] = MEt[r, c]
            else:
                acc = 0.0
                for k in range(n):
                    acc += R[r - n, k] * MEt[k, c]
                Afull[r, c] = acc
        if r < n:
            qE[r] = -s_vec[r]
        else:
            acc = 0.0
            for k in range(n):
                acc += R[r - n, k] * s_vec[k]
            qE[r] = -acc
    trA = 0.0
    chk = 0.0
    for r in range(N):
        for c in range(N):
            A[r, c] = 0.5 * (Afull[r, c] + Afull[c, r])
        trA += A[r, r]
        chk += qE[r]
    for i in range(n):
        chk += X[i, N]
    if not (math.isfinite(trA) and math.isfinite(chk)):
        return FALLBACK, trA
    return OK, trA


def free_piece(A, q, lo, hi, u, z, T, delta, u_out):
    """No saturated component: u(T) = u e^{−T} when z stays in the free band (monotone path
    from z(0) to z(T) = e^{−T}(z(0) + q) − q); False when it may not."""
    e = math.exp(-T)
    for i in range(u.shape[0]):
        zT = e * (z[i] + q[i]) - q[i]
        lo_i, hi_i = lo[i] - delta, hi[i] + delta
        if not (lo_i <= z[i] <= hi_i and lo_i <= zT <= hi_i):
            return False
    for i in range(u.shape[0]):
        u_out[i] = u[i] * e
    return True


def settled_step(W, q, J, R, lower, upper, bounded, rlo, rhi, rdd, u, hint, has_hint, T, tol,
                 null_rtol, u_out, mode, qdd):  # fmt: skip
    """One call of the network when its pattern is proven final on [0, T], else `FALLBACK`.

    Args:
        T: Elapsed time in units of ε (τ = dt/ε), finite ≥ 0.
        u_out, mode, qdd: Outputs: u(T) (N,), the pattern (N,) int64, θ̈ (n,).

    Returns:
        (code, residual, pieces).
    """
    m, n = J.shape
    N = n + R.shape[0]
    X = np.empty((n, N + 1))
    A = np.empty((N, N))
    qE = np.empty(N)
    code, trA = network_data(W, q, J, R, rdd, X, A, qE)
    if code != OK:
        return code, 0.0, 0
    lo = np.empty(N)
    hi = np.empty(N)
    kind = np.empty(N, dtype=np.int64)
    bad, rfin = box(np.empty(0), lower, upper, bounded, rlo, rhi, lo, hi, kind)
    if bad >= 0:
        return FALLBACK, 0.0, 0
    z = np.empty(N)
    big = switching_state(A, qE, u, z)
    if not math.isfinite(big):
        return FALLBACK, 0.0, 0
    delta = tol * (1.0 + max(big, rfin))
    initial_mode(z, lo, hi, kind, hint, has_hint, delta, mode)
    pieces = 0
    if T > 0.0:
        saturated = False
        for i in range(N):
            if mode[i] != FREE:
                saturated = True
        if saturated:
            proven = settled_piece(A, qE, lo, hi, kind, u, mode, T, delta, null_rtol, trA, u_out)
        else:
            proven = free_piece(A, qE, lo, hi, u, z, T, delta, u_out)
        if not proven:
            return FALLBACK, 0.0, 0
        pieces = 1
    else:
        copy_into(u_out, u)
    return OK, output(X, A, qE, lo, hi, u_out, qdd), pieces
