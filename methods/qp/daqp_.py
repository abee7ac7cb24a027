"""qp:daqp's native path: `daqp.solve` with preallocated bound and sense arrays."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.base import DualLayout, StepProblem, StepSolution
from torqueopt_cli.methods.qp.rows import row_bounds


class _DaqpNative:
    """daqp.solve with preallocated bound and sense arrays.

    The simple bounds come first, then the constraint rows: J's (equalities), then the
    general rows (two-sided inequalities; daqp takes ±∞ for a free side).
    """

    def __init__(self, n: int, m: int, options: dict[str, Any]):
        import daqp

        self._solve = daqp.solve
        self.n, self.m = n, m
        self.options = options
        self.upper = np.empty(n + m)
        self.lower = np.empty(n + m)
        self.sense_bounded = np.zeros(n + m, dtype=np.intc)
        self.sense_bounded[n:] = 5  # equality rows
        self.sense_eq = np.full(m, 5, dtype=np.intc)
        self.rows_key = None  # (box, p) of the arrays below
        self.layouts: dict[tuple[bool, int], DualLayout] = {}  # by (box, p)
        self.layout_box, self.layout_eq = self.layout(True, 0), self.layout(False, 0)

    def layout(self, box: bool, p: int) -> DualLayout:
        """Where λ ([the box,] J's rows, the general rows) holds the multipliers."""
        found = self.layouts.get((box, p))
        if found is None:
            n, m = self.n, self.m
            nb = n if box else 0
            found = self.layouts[(box, p)] = DualLayout(
                n, m, p, nb + m + p, nb, box_plus=0 if box else None,
                rows_plus=nb + m if p else None,
            )  # fmt: skip
        return found

    def _with_rows(self, p: StepProblem):
        """(A, upper, lower, sense) for a step with rows, in arrays kept while (box, p) holds."""
        n, m, k = self.n, self.m, p.rows.shape[0]
        box = p.lower is not None
        if self.rows_key != (box, k):
            nb = n if box else 0
            self.r_A = np.empty((m + k, n))
            self.r_upper, self.r_lower = np.empty(nb + m + k), np.empty(nb + m + k)
            self.r_sense = np.zeros(nb + m + k, dtype=np.intc)
            self.r_sense[nb : nb + m] = 5  # J's rows are equalities, the rest inequalities
            self.rows_key = (box, k)
        A, up, lo = self.r_A, self.r_upper, self.r_lower
        nb = n if box else 0
        A[:m], A[m:] = p.jacobian, p.rows
        if box:
            up[:n], lo[:n] = p.upper, p.lower
        up[nb : nb + m] = lo[nb : nb + m] = p.rdd
        lo[nb + m :], up[nb + m :] = row_bounds(p)
        return A, up, lo, self.r_sense

    def solve(self, p: StepProblem) -> StepSolution:
        n = self.n
        A = p.jacobian
        if p.has_rows:
            A, up, lo, sense = self._with_rows(p)
            layout = self.layout(p.lower is not None, p.rows.shape[0])
        elif p.lower is not None:
            up, lo, sense = self.upper, self.lower, self.sense_bounded
            up[:n], lo[:n] = p.upper, p.lower
            up[n:], lo[n:] = p.rdd, p.rdd
            layout = self.layout_box
        else:
            up = lo = np.ascontiguousarray(p.rdd, dtype=float)
            sense = self.sense_eq
            layout = self.layout_eq
        start = time.perf_counter_ns()
        x, _, exitflag, info = self._solve(p.W, p.c, A, up, lo, sense, **self.options)
        elapsed = time.perf_counter_ns() - start
        if exitflag < 1:
            status = Status.INFEASIBLE if exitflag in (-1, -2) else Status.ERROR
            raise StepFailure(status, f"daqp exit flag {exitflag}")
        # λ in daqp's order: the box (when there is one), J's rows, the general rows; with
        # a box that is the multipliers' order (`StepSolution`). Recorded as it comes.
        return StepSolution(x, elapsed, iterations=int(info["iterations"]),
                            multipliers=(layout, info["lam"]))  # fmt: skip
