"""The sparse backends' shared path (osqp, clarabel): CSC patterns set up once, values
updated in place.
"""

from __future__ import annotations

import time
from functools import partial
from typing import Any

import numpy as np

from torqueopt_cli.methods.base import DualLayout, StepProblem, StepSolution


class _SparseNative:
    """Base of the sparse backends: fixed CSC patterns set up once, data updated in place.

    P is H's upper triangle; the constraint rows are [J; D; I] (or [J; D; I; −I] for a
    one-sided cone form), D the general rows in the backend's form (dense, k rows, none
    without rows), so only the values change from step to step; a change of the box, of
    its sides that enter (`_box_sides`) or of k makes the solver again.
    """

    #: Rows stacked under J and D in the constraint matrix, each scaling the identity.
    identity_blocks: tuple[float, ...] = (1.0,)

    def __init__(self, n: int, m: int, options: dict[str, Any]):
        import scipy.sparse as sp

        self.n, self.m, self.options = n, m, options
        rows, cols = np.triu_indices(n)
        order = np.lexsort((rows, cols))  # CSC order: by column, then row
        self.p_rows, self.p_cols = rows[order], cols[order]
        self.P = sp.csc_matrix(np.triu(np.ones((n, n))))
        self.solver, self.key = None, None
        self._sp = sp
        self.layout: DualLayout | None = None  # that of `key`'s duals (None: `_kkt` per step)
        every = np.ones(n, dtype=bool)
        #: Every joint's row in each identity block (one tuple: `solve` knows it by identity).
        self.every = tuple(every for _ in self.identity_blocks)
        self._every_key = tuple(side.tobytes() for side in self.every)
        self.values = None  # A's values as (m + k + blocks, n), F-ordered, with every side

    def _box_sides(self, p: StepProblem) -> tuple[np.ndarray, ...]:
        """Which joints' rows each identity block has (all, `every`: the backend takes ±∞
        sides)."""
        return self.every

    def _constraints(self, k: int, sides: tuple[np.ndarray, ...]):
        """The constraint matrix's CSC pattern, its dense values (J and D left to fill) and
        the mask that reads its CSC data off them (column by column, rows in order)."""
        n, m = self.n, self.m
        blocks = [np.ones((m + k, n))]  # ones: a dense pattern (csc drops zeros)
        # sides: one mask per identity block, or none without a box
        blocks += [
            s * np.eye(n)[mask] for s, mask in zip(self.identity_blocks, sides, strict=False)
        ]
        dense = np.vstack(blocks)
        # With every side (or no box), column j's CSC data is [J; D][:, j] and one value per
        # identity block: the columns of `values`, whose transpose is then A's data as it is.
        values = None
        if sides is self.every or not sides:
            values = np.empty((m + k + len(sides), n), order="F")
            values[m + k :] = np.asarray(self.identity_blocks[: len(sides)])[:, None]
        self.values = values
        return self._sp.csc_matrix(dense), dense, (dense != 0.0).T

    def _p_values(self, p: StepProblem) -> np.ndarray:
        return p.W[self.p_rows, self.p_cols]

    def _rows(self, p: StepProblem) -> tuple | None:
        """The step's rows in the backend's form, D first (None without rows)."""
        return None

    def solve(self, p: StepProblem) -> StepSolution:
        box = p.lower is not None
        rows = self._rows(p) if p.has_rows else None
        k = 0 if rows is None else rows[0].shape[0]
        m = self.m
        start = time.perf_counter_ns()
        sides = self._box_sides(p) if box else ()
        side_key = self._every_key if sides is self.every else tuple(s.tobytes() for s in sides)
        key = (k, side_key, box)
        fresh = self.solver is None or key != self.key
        if fresh:
            self.A, self.dense, self.pattern = self._constraints(k, sides)
        values = self.values
        if values is not None:  # A's data without the mask (`_constraints`)
            values[:m] = p.jacobian
            if k:
                values[m : m + k] = rows[0]
            a_values = values.T.ravel()
        else:
            self.dense[:m] = p.jacobian
            if k:
                self.dense[m : m + k] = rows[0]
            a_values = self.dense.T[self.pattern]
        if fresh:
            self.A.data[:] = a_values
            self.P.data[:] = self._p_values(p)
            self._setup(p, sides, rows)
            self.key = key
            self.layout = self._layout(p, k, sides)
        else:
            self._update(p, a_values, sides, rows)
        x, iterations, duals = self._run()
        elapsed = time.perf_counter_ns() - start
        layout = self.layout  # the duals recorded as they come, else converted now
        if layout is not None and layout.p != (0 if rows is None else p.rows.shape[0]):
            layout = None  # the same pattern for other rows (k sides of another p)
        mult = (layout, duals) if layout is not None else partial(self._kkt, p, duals, k, sides)
        return StepSolution(x, elapsed, iterations=iterations, multipliers=mult)

    def _layout(self, p: StepProblem, k: int, sides) -> DualLayout | None:
        """Where the duals of the rows [J; D; box] hold the multipliers, for the solver's
        pattern (k rows of D, the box's sides), or None (`_kkt` converts them each step)."""
        return None

    def _kkt(self, p: StepProblem, duals: np.ndarray, k: int, sides) -> np.ndarray:
        """`StepSolution.multipliers` from the backend's duals of the rows [J; D; box]."""
        raise NotImplementedError
