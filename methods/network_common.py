"""What the three dual networks share (`dual_network`, `lvi_pdnn`, `simplified_dual_network`,
and the discrete iteration `dual_network_discrete`).

The state helpers (`sized_state`, `initial_state`), a step's general rows as the formulas
take them (`_rows`, `row_count`), the step's data of the flow (`_StepData`, `_prepare`),
the Jacobi scaling of a criterion's QP (`jacobi_scaled`),
the root of the rigorous step bound (`_quad_root`), and the numba kernels, imported on
first use (`_compiled_kernels`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Literal

import numpy as np
from scipy.linalg import lapack

from torqueopt_cli.exceptions import ConfigError, Status, StepFailure
from torqueopt_cli.methods import dual_network_kernel as formulas
from torqueopt_cli.methods.base import StepProblem

_INF = math.inf


def sized_state(u: np.ndarray, size: int) -> np.ndarray:
    """u with `size` entries: itself, or its first entries followed by zeros.

    The state is m + n + p long for a problem with p general rows: the neurons of rows
    that appear start at 0 (as u0's do), those of rows that disappear are dropped.
    """
    if u.size == size:
        return u
    out = np.zeros(size)
    keep = min(size, u.size)
    out[:keep] = u[:keep]
    return out


def initial_state(u0: list[float] | None, size: int, where: str, what: str = "m+n") -> np.ndarray:
    """The network's initial state u(0): the configured `u0`, or zeros.

    Args:
        what: How `size` is named in the error (e.g. "m+n").

    Raises:
        ConfigError: `u0` is not `size` = m + n finite values.
    """
    if u0 is None:
        return np.zeros(size)
    if len(u0) != size or not all(math.isfinite(x) for x in u0):
        raise ConfigError(where, f"needs {what} = {size} finite values", list(u0))
    return np.array(u0, dtype=float)


class _StepData:
    """Everything about one problem that the flow needs (computed once per call).

    X = H⁻¹[J_Eᵀ | b], A, q, the box lo/hi with the kind of each component (arrays, for
    the formulas), and list copies and the switching rows of A − I for `_Piece`.
    """

    __slots__ = (
        "A", "AmI_sw", "N", "X", "hi", "hi_l", "kind", "lo", "lo_l", "q", "q_l", "rfin", "sw",
        "trA",
    )  # fmt: skip


def _rows(problem: StepProblem, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The general rows R (p, n) and their bounds (p,) as the formulas take them.

    None (no rows): empty (0, n) and (0,) arrays; a missing side of the bounds is ±∞.

    Raises:
        StepFailure: ``error`` when the rows or their bounds have the wrong shape.
    """
    if not problem.has_rows:
        return np.empty((0, n)), np.empty(0), np.empty(0)
    R = np.ascontiguousarray(problem.rows, dtype=float)
    p = R.shape[0]
    lo, hi = problem.rows_lower, problem.rows_upper
    rlo = np.full(p, -_INF) if lo is None else np.ascontiguousarray(lo, dtype=float)
    rhi = np.full(p, _INF) if hi is None else np.ascontiguousarray(hi, dtype=float)
    if R.shape != (p, n) or rlo.shape != (p,) or rhi.shape != (p,):
        raise StepFailure(
            Status.ERROR,
            f"general rows of shape {R.shape} with bounds {rlo.shape}, {rhi.shape}: need "
            f"({p}, {n}), ({p},), ({p},)",
        )
    return R, rlo, rhi


def row_count(problem: StepProblem) -> int:
    """p, the number of general rows of the problem (0: none)."""
    return problem.rows.shape[0] if problem.has_rows else 0


def _prepare(problem: StepProblem, f=formulas) -> _StepData:
    """The problem's data (`network_matrices`, `box`), its failures as `StepFailure`.

    Args:
        problem: The step's problem.
        f: Where the formulas come from (`_formulas`).
    """
    J = np.ascontiguousarray(problem.jacobian, dtype=float)
    m, n = J.shape
    R, rlo, rhi = _rows(problem, n)
    N = m + n + R.shape[0]
    d = _StepData()
    d.N = N
    rhs = np.empty((n, N + 1))
    # The criterion's cost ½θ̈ᵀWθ̈ + cᵀθ̈ (W = H, c = b: the paper's): the formulas of
    # `dual_network_kernel` hold with W in place of H and c in place of b.
    f.stacked_rhs(J, R, np.ascontiguousarray(problem.c, dtype=float), rhs)
    _, X, info = lapack.dposv(problem.W, rhs)  # `cholesky_solve`'s factorisation
    if info != 0:
        raise StepFailure(Status.SINGULAR, "the cost matrix W is not positive definite")
    d.X, d.A, d.q = np.ascontiguousarray(X), np.empty((N, N)), np.empty(N)
    code, d.trA = f.network_matrices(J, R, d.X, d.A, d.q)
    if code != formulas.OK:
        raise StepFailure(Status.ERROR, "problem data are not finite")
    rdd = np.ascontiguousarray(problem.rdd, dtype=float)
    if not math.isfinite(sum(rdd.tolist())):
        raise StepFailure(Status.ERROR, "required task acceleration is not finite")
    lower = np.full(n, -_INF) if problem.lower is None else problem.lower
    upper = np.full(n, _INF) if problem.upper is None else problem.upper
    d.lo, d.hi, d.kind = np.empty(N), np.empty(N), np.empty(N, dtype=np.int64)
    bad, d.rfin = f.box(
        rdd, np.ascontiguousarray(lower, dtype=float), np.ascontiguousarray(upper, dtype=float),
        True, rlo, rhi, d.lo, d.hi, d.kind,
    )  # fmt: skip
    if bad >= 0:
        if math.isnan(d.lo[bad]) or math.isnan(d.hi[bad]):
            raise StepFailure(Status.ERROR, f"bounds of component {bad} are NaN")
        raise StepFailure(Status.NO_EQUILIBRIUM, f"empty box: r⁻ > r⁺ in component {bad}")
    sw = np.flatnonzero(d.kind == formulas.KIND_SWITCH)
    d.sw = sw.tolist()
    d.AmI_sw = d.A[sw] - np.eye(N)[sw] if d.sw else None
    d.lo_l, d.hi_l, d.q_l = d.lo.tolist(), d.hi.tolist(), d.q.tolist()
    return d


def _quad_root(m: float, r: float, Z: float) -> float:
    """Largest L with max(0, r·L + Z·L²/2) ≤ m (m ≥ 0): the positive root of Z/2·L² + rL = m."""
    if m == _INF:
        return _INF
    if m <= 0.0:
        return 0.0
    if Z <= 0.0:
        return m / r if r > 0.0 else _INF
    disc = math.sqrt(r * r + 2.0 * Z * m)
    return 2.0 * m / (r + disc) if r > 0.0 else (disc - r) / Z


def _compiled_kernels():
    """`torqueopt_cli.methods.compiled` (the numba kernels), or None without numba."""
    try:
        # Imported on first use, not at the top: numba and its cache folder are set up only
        # for a run that compiles, not at every command's start-up (``import
        # torqueopt_cli.api`` imports no numba, sets no NUMBA_CACHE_DIR: tests/runtime/
        # test_kernel_cache.py).
        from torqueopt_cli.methods import compiled
    except ImportError:  # pragma: no cover - numba is a dependency
        return None
    return compiled


#: The `scaling` setting of `lvi_pdnn` and `simplified_dual_network` (`jacobi_scaled`).
Scaling = Literal["auto", "jacobi", "none"]


def jacobi_scaled(problem: StepProblem, scaling: str) -> tuple[StepProblem, np.ndarray | None]:
    """The step QP in the Jacobi-scaled variables x' = x / s, s_i = W_ii^(−1/2), and s.

    min ½x'ᵀ(SWS)x' + (Sq)ᵀx' s.t. (JS)x' = d, ξ±/s, l ≤ (RS)x' ≤ h (S = diag(s)) has the
    minimiser x = Sx', the same task and row multipliers and the box multipliers times s.
    The networks' rates are the spectrum of their problem matrix: under an uneven criterion
    (the torque criterion's W = HWτH with ranges [1, 100, …], eigenvalues 3·10⁻⁶…16 on the
    PUMA) the unscaled LVI-PDNN's slowest rate is 4·10⁻⁶ in τ (0.3 s at γ = 10⁶: it lags
    the optimum) and the simplified network's A has eigenvalues up to 3·10⁵ (a stiff march);
    scaled, 0.011 and 0.7…3.3, as under the paper's criterion (0.043, resp. 3.8…5.2).

    Args:
        problem: The step's problem.
        scaling: ``none`` (never), ``jacobi`` (always), ``auto``: only a problem with a
            criterion's own cost (`StepProblem.cost_matrix` set); the paper's W = H is left
            as it is, so that its runs stay as published.

    Returns:
        (the problem to solve, s in [1/√(units of W)]), or (problem, None) unscaled (also for
        a W whose diagonal is not positive and finite: the network then reports it).
    """
    if scaling == "none" or (scaling == "auto" and problem.cost_matrix is None):
        return problem, None
    W = np.asarray(problem.W, dtype=float)
    diag = np.diagonal(W)
    if not (diag.size and np.isfinite(diag).all() and (diag > 0.0).all()):
        return problem, None
    s = 1.0 / np.sqrt(diag)
    rows = problem.rows
    return replace(
        problem,
        cost_matrix=s[:, None] * W * s[None, :],
        cost_vector=s * np.asarray(problem.c, dtype=float),
        jacobian=np.asarray(problem.jacobian, dtype=float) * s[None, :],
        lower=None if problem.lower is None else np.asarray(problem.lower, float) / s,
        upper=None if problem.upper is None else np.asarray(problem.upper, float) / s,
        rows=None if rows is None else np.asarray(rows, dtype=float) * s[None, :],
    ), s
