"""qp:piqp's native path: piqp's dense solver set up once and updated in place."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.base import DualLayout, StepProblem, StepSolution
from torqueopt_cli.methods.qp.rows import all_finite, row_bounds


class _PiqpNative:
    """piqp's dense solver set up once and updated in place (its warm start).

    The general rows are its two-sided inequalities h_l ≤ Gx ≤ h_u (±∞ for a free side);
    the solver is made again when the box or the number of rows changes.
    """

    def __init__(self, n: int, m: int, options: dict[str, Any]):
        import piqp

        self._piqp = piqp
        self.n, self.m, self.options = n, m, options
        self.solver, self.key = None, None
        self.layouts: dict[tuple[bool, int], DualLayout] = {}  # by (box, k)
        #: The result object, its key and its duals: views of the solver's vectors, written
        #: in place by each solve (read once per object: a view costs a microsecond to make).
        self._result, self._duals = None, ((), ())

    def layout(self, key: tuple[bool, int]) -> DualLayout:
        """Where (y, z_bl, z_bu[, z_l, z_u]) hold the multipliers: z_box = z_bu − z_bl,
        z_rows = z_u − z_l."""
        found = self.layouts.get(key)
        if found is None:
            box, k = key
            n, m = self.n, self.m
            nb = n if box else 0
            parts = {"box_plus": m + nb, "box_minus": m} if box else {}
            if k:
                parts.update(rows_plus=m + 2 * nb + k, rows_minus=m + 2 * nb)
            pieces = (m, *((n, n) if box else ()), *((k, k) if k else ()))
            width = m + 2 * nb + 2 * k
            found = self.layouts[key] = DualLayout(n, m, k, width, 0, pieces=pieces, **parts)
        return found

    @staticmethod
    def _rows(p: StepProblem):
        """(G, h_l, h_u) in piqp's form (None ×3 without rows)."""
        if not p.has_rows:
            return None, None, None
        lower, upper = row_bounds(p)
        G = np.asfortranarray(p.rows, dtype=float)
        if all_finite(lower, upper):  # no free row (the torque rows): as they come
            return G, lower, upper
        free = np.isneginf(lower) & np.isposinf(upper)
        if free.any():  # piqp prints a warning for a row free on both sides: make it 0 ≤ 1
            G, lower, upper = G.copy(order="F"), lower.copy(), upper.copy()
            G[free], lower[free], upper[free] = 0.0, -1.0, 1.0
        return G, lower, upper

    def solve(self, p: StepProblem) -> StepSolution:
        piqp = self._piqp
        box = p.lower is not None
        H = np.asfortranarray(p.W)
        J = np.asfortranarray(p.jacobian)
        bounds = (p.lower, p.upper) if box else (None, None)
        rows = self._rows(p)
        key = (box, 0 if rows[0] is None else rows[0].shape[0])
        start = time.perf_counter_ns()
        if self.solver is None or key != self.key:
            self.solver = piqp.DenseSolver()
            for name, value in self.options.items():
                setattr(self.solver.settings, name, value)
            self.solver.setup(H, p.c, J, p.rdd, *rows, *bounds)
            self.key = key
        else:
            self.solver.update(H, p.c, J, p.rdd, *rows, *bounds)
        status = self.solver.solve()
        elapsed = time.perf_counter_ns() - start
        if status != piqp.PIQP_SOLVED:
            self.solver = None  # the next step starts from a fresh setup
            kind = Status.INFEASIBLE if status == piqp.PIQP_PRIMAL_INFEASIBLE else Status.ERROR
            raise StepFailure(kind, f"piqp: {status.name}")
        res = self.solver.result
        # Views of the solver's vectors, which the loop copies before the next solve.
        if res is not self._result or self._duals[0] != key:
            duals = (res.y, *((res.z_bl, res.z_bu) if box else ()),
                     *((res.z_l, res.z_u) if key[1] else ()))  # fmt: skip
            self._result, self._duals = res, (key, duals)
        layout = self.layouts.get(key) or self.layout(key)
        return StepSolution(res.x.copy(), elapsed, iterations=int(res.info.iter),
                            multipliers=(layout, self._duals[1]))  # fmt: skip
