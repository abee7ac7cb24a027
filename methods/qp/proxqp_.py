"""qp:proxqp's native path: proxsuite's dense QP object, updated in place and warm-started."""

from __future__ import annotations

import time
from typing import Any

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.base import DualLayout, StepProblem, StepSolution
from torqueopt_cli.methods.qp.rows import row_bounds


class _ProxqpNative:
    """proxsuite's dense QP object, set up once, updated in place and warm-started.

    The general rows are its two-sided inequalities C, l, u (±∞ for a free side); the
    object is made again when the box or the number of rows changes.
    """

    def __init__(self, n: int, m: int, options: dict[str, Any]):
        from proxsuite import proxqp

        self._proxqp = proxqp
        self.n, self.m = n, m
        self.options = options
        self.row_options = options
        self.qp = None
        self.key = None
        self.layouts: dict[tuple[bool, int], DualLayout] = {}  # by (box, k)
        #: The results object and its (y, z): views of the solver's vectors, written in place
        #: by each solve (read once per object: a view costs a microsecond to make).
        self._results, self._duals = None, ()

    def layout(self, key: tuple[bool, int]) -> DualLayout:
        """Where (y, z) hold the multipliers: z has the general rows' k, then the box's n."""
        found = self.layouts.get(key)
        if found is None:
            box, k = key
            n, m = self.n, self.m
            nb = n if box else 0
            found = self.layouts[key] = DualLayout(
                n, m, k, m + k + nb, 0, box_plus=m + k if box else None,
                rows_plus=m if k else None, pieces=(m, k + nb),
            )  # fmt: skip
        return found

    def _setup(self, key: tuple[bool, int]):
        proxqp = self._proxqp
        box, k = key
        qp = proxqp.dense.QP(self.n, self.m, k, box)
        for key_, value in (self.row_options if k else self.options).items():
            setattr(qp.settings, key_, value)
        qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self.qp, self.key, self.ready = qp, key, False

    def solve(self, p: StepProblem) -> StepSolution:
        box = p.lower is not None
        if p.has_rows:
            key = (box, p.rows.shape[0])
            args = (p.W, p.c, p.jacobian, p.rdd, p.rows, *row_bounds(p))
        else:
            key = (box, 0)
            args = (p.W, p.c, p.jacobian, p.rdd, None, None, None)
        if self.qp is None or key != self.key:
            self._setup(key)
        qp = self.qp
        if box:
            args += (p.lower, p.upper)
        start = time.perf_counter_ns()
        if self.ready:
            qp.update(*args)
        else:
            qp.init(*args)
            self.ready = True
        qp.solve()
        info = qp.results.info
        if info.status != self._proxqp.QPSolverOutput.PROXQP_SOLVED:
            # A warm start far from the new optimum can trip the infeasibility
            # test; a failure counts only once a cold start confirms it.
            self._setup(key)
            qp = self.qp
            qp.init(*args)
            self.ready = True
            qp.solve()
            info = qp.results.info
        elapsed = time.perf_counter_ns() - start
        if info.status != self._proxqp.QPSolverOutput.PROXQP_SOLVED:
            status = (
                Status.INFEASIBLE
                if info.status
                in (
                    self._proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE,
                    self._proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE,
                )
                else Status.ERROR
            )
            self.ready = False  # the next step starts from a fresh setup
            raise StepFailure(status, f"proxqp: {info.status.name}")
        res = qp.results
        # z: the general rows' multipliers, then the box's (proxsuite's order). Views of the
        # solver's vectors, which the loop copies before the next solve.
        if res is not self._results:
            self._results, self._duals = res, (res.y, res.z)
        mult = (self.layouts.get(key) or self.layout(key), self._duals)
        return StepSolution(res.x.copy(), elapsed, iterations=int(info.iter), multipliers=mult)
