"""qp:quadprog's native path: `quadprog.solve_qp` called directly, its constraint blocks kept."""

from __future__ import annotations

import time
from functools import partial
from typing import Any

import numpy as np

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.base import DualLayout, StepProblem, StepSolution
from torqueopt_cli.methods.qp.rows import (
    all_finite,
    kkt_multipliers,
    row_bounds,
    row_sides,
    rows_from_sides,
)


class _QuadprogNative:
    """quadprog.solve_qp called directly: C = [Jᵀ | I | −I] with its identity blocks kept.

    The general rows add one column per finite side, −Gᵀ for Gθ̈ ≤ h (`row_sides`; two-sided
    rows R straight from R, without forming G), in arrays kept while the box and the number
    of finite sides hold.
    """

    #: quadprog has no options: with `solver_options` the generic path handles them.
    accepts_options = False

    def __init__(self, n: int, m: int, options: dict[str, Any]):
        import quadprog

        self._solve = quadprog.solve_qp
        self.n, self.m = n, m
        self.C_box = np.zeros((n, m + 2 * n))
        self.C_box[:, m : m + n] = np.eye(n)
        self.C_box[:, m + n :] = -np.eye(n)
        self.b_box = np.empty(m + 2 * n)
        self.C_eq = np.zeros((n, m))
        self.rows_key = None  # (box, k) of CT_rows, b_rows
        self.layouts: dict[tuple[bool, int], DualLayout] = {}  # by (box, two-sided rows)
        self.layout_box, self.layout_eq = self.layout(True, 0), self.layout(False, 0)

    def layout(self, box: bool, q: int) -> DualLayout:
        """Where λ holds the multipliers (see `_kkt`), with the box or not and q two-sided
        rows (columns −R, then R)."""
        key = (box, q)
        found = self.layouts.get(key)
        if found is None:
            n, m = self.n, self.m
            nb = 2 * n if box else 0
            box_parts = {"box_plus": m + n, "box_minus": m} if box else {}
            rows_parts = {"rows_plus": m + nb, "rows_minus": m + nb + q} if q else {}
            found = self.layouts[key] = DualLayout(
                n, m, q, m + nb + 2 * q, 0, negate_y=True, **box_parts, **rows_parts
            )
        return found

    def _with_rows(self, p: StepProblem):
        n, m = self.n, self.m
        lower, upper = row_bounds(p)
        two_sided = all_finite(lower, upper)  # C's row columns straight from R (no G, h)
        G, h = (None, None) if two_sided else row_sides(p)
        box, k = p.lower is not None, 2 * lower.shape[0] if two_sided else G.shape[0]
        if self.rows_key != (box, k):
            nb = 2 * n if box else 0
            # Kept as Cᵀ (one constraint a row): the blocks below are contiguous writes;
            # quadprog takes the F-ordered C = (Cᵀ)ᵀ as fast as a C-ordered one.
            self.CT_rows = np.zeros((m + nb + k, n))
            if box:
                self.CT_rows[m : m + n] = np.eye(n)
                self.CT_rows[m + n : m + nb] = -np.eye(n)
            self.b_rows = np.empty(m + nb + k)
            self.rows_key = (box, k)
        CT, bvec = self.CT_rows, self.b_rows
        bvec[:m] = p.rdd
        if box:
            bvec[m : m + n] = p.lower
            np.negative(p.upper, out=bvec[m + n : m + 2 * n])
        c0 = CT.shape[0] - k
        if two_sided:  # G = [R; −R], h = [u; −l] (`row_sides`): −Rθ̈ ≥ −u, Rθ̈ ≥ l
            q = k // 2
            np.negative(p.rows, out=CT[c0 : c0 + q])
            CT[c0 + q :] = p.rows
            np.negative(upper, out=bvec[c0 : c0 + q])
            bvec[c0 + q :] = lower
        else:
            np.negative(G, out=CT[c0:])  # −Gθ̈ ≥ −h
            np.negative(h, out=bvec[c0:])
        CT[:m] = p.jacobian
        return CT.T, bvec

    def solve(self, p: StepProblem) -> StepSolution:
        n, m = self.n, self.m
        layout = None  # λ recorded as it comes where it has a layout, else converted now
        if p.has_rows:
            C, bvec = self._with_rows(p)  # J's columns written
            q = p.rows.shape[0]
            if C.shape[1] == m + (2 * n if p.lower is not None else 0) + 2 * q:  # two-sided
                layout = self.layout(p.lower is not None, q)
        else:
            if p.lower is not None:
                layout = self.layout_box
                C, bvec = self.C_box, self.b_box
                bvec[:m] = p.rdd
                bvec[m : m + n] = p.lower
                np.negative(p.upper, out=bvec[m + n :])
            else:
                layout = self.layout_eq
                C, bvec = self.C_eq, np.asarray(p.rdd, dtype=float)
            C[:, :m] = p.jacobian.T
        start = time.perf_counter_ns()
        try:  # min ½xᵀGx − aᵀx s.t. Cᵀx ≥ b, the first m rows equalities
            x, _, _, iterations, lam, _ = self._solve(p.W, -p.c, C, bvec, m)
        except ValueError as exc:
            status = Status.INFEASIBLE if "inconsistent" in str(exc) else Status.ERROR
            raise StepFailure(status, f"quadprog: {exc}") from exc
        elapsed = time.perf_counter_ns() - start
        mult = (layout, lam) if layout is not None else partial(self._kkt, p, lam)
        return StepSolution(x, elapsed, iterations=int(iterations[0]), multipliers=mult)

    def _kkt(self, p: StepProblem, lam: np.ndarray) -> np.ndarray:
        """Multipliers from quadprog's λ (Wθ̈ + c = Cλ, λ ≥ 0 on the inequalities): y = −λ
        on J's columns; the box's columns I (θ̈ ≥ ξ⁻) and −I (−θ̈ ≥ −ξ⁺) give
        z_box = λ₋ᵢ − λᵢ; the rows' columns −G (−Gθ̈ ≥ −h) give z ≥ 0 on their sides."""
        n, m = self.n, self.m
        nb = 2 * n if p.lower is not None else 0
        z_box = lam[m + n : m + nb] - lam[m : m + n] if nb else None
        z_rows = None
        if p.has_rows:
            sides = lam[m + nb :]
            lower, upper = row_bounds(p)
            if all_finite(lower, upper):  # columns −R (upper sides), then R (lower sides)
                q = sides.shape[0] // 2
                z_rows = sides[:q] - sides[q:]
            else:
                z_rows = rows_from_sides(p, sides)
        return kkt_multipliers(p, -lam[:m], z_box, z_rows)
