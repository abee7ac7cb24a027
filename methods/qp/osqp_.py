"""qp:osqp's native path: OSQP set up once, updated in place at every step."""

from __future__ import annotations

import numpy as np

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.base import DualLayout, StepProblem
from torqueopt_cli.methods.qp.rows import kkt_multipliers, row_bounds
from torqueopt_cli.methods.qp.sparse import _SparseNative


class _OsqpNative(_SparseNative):
    """OSQP set up once; `update` of P, A values and q, l, u at every step.

    The general rows are its two-sided rows l ≤ Ax ≤ u as they come (D = the rows).
    """

    def _rows(self, p: StepProblem) -> tuple:
        return (p.rows, *row_bounds(p))

    def _bounds(self, p: StepProblem, rows):
        if rows is None:
            if p.lower is None:
                return p.rdd, p.rdd
            m, n = self.m, self.n  # [r̈_d; ξ⁻], [r̈_d; ξ⁺] written into fresh arrays
            lo, up = np.empty(m + n), np.empty(m + n)
            lo[:m] = up[:m] = p.rdd
            lo[m:], up[m:] = p.lower, p.upper
            return lo, up
        _, lower, upper = rows
        box_lo, box_up = ((p.lower,), (p.upper,)) if p.lower is not None else ((), ())
        return np.concatenate([p.rdd, lower, *box_lo]), np.concatenate([p.rdd, upper, *box_up])

    def _setup(self, p: StepProblem, sides, rows) -> None:
        import osqp

        self._status = osqp.SolverStatus
        lo, up = self._bounds(p, rows)
        self.solver = osqp.OSQP()
        self.solver.setup(P=self.P, q=p.c, A=self.A, l=lo, u=up, verbose=False, **self.options)

    def _update(self, p: StepProblem, a_values: np.ndarray, sides, rows) -> None:
        lo, up = self._bounds(p, rows)
        self.solver.update(q=p.c, l=lo, u=up, Px=self._p_values(p), Ax=a_values)

    def _run(self):
        res = self.solver.solve(raise_error=False)
        status = res.info.status_val
        if status != self._status.OSQP_SOLVED:
            infeasible = status in (
                self._status.OSQP_PRIMAL_INFEASIBLE,
                self._status.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
            )
            self.solver = None  # start the next step from a fresh setup
            raise StepFailure(
                Status.INFEASIBLE if infeasible else Status.ERROR, f"osqp: {res.info.status}"
            )
        return np.array(res.x), int(res.info.iter), res.y

    def _layout(self, p: StepProblem, k: int, sides) -> DualLayout:
        # y of [J; rows; I], as `_kkt` reads it
        n, m, box = self.n, self.m, p.lower is not None
        return DualLayout(n, m, k, m + k + (n if box else 0), 0,
                          box_plus=m + k if box else None, rows_plus=m if k else None)  # fmt: skip

    def _kkt(self, p: StepProblem, duals: np.ndarray, k: int, sides) -> np.ndarray:
        m = self.m  # y of [J; rows; I], + at an upper side (qpsolvers' signs)
        z_box = duals[m + k :] if p.lower is not None else None
        return kkt_multipliers(p, duals[:m], z_box, duals[m : m + k])
