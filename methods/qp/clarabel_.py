"""qp:clarabel's native path: Clarabel set up once (presolve off), updated in place."""

from __future__ import annotations

import numpy as np

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.base import DualLayout, StepProblem
from torqueopt_cli.methods.qp.rows import all_finite, kkt_multipliers, row_sides, rows_from_sides
from torqueopt_cli.methods.qp.sparse import _SparseNative


class _ClarabelNative(_SparseNative):
    """Clarabel set up once (presolve off, so data updates are allowed), updated in place.

    The general rows enter as their finite sides Gθ̈ ≤ h (`row_sides`, D = G): with the
    box's rows, one nonnegative cone s = h − Gθ̈ ≥ 0 after the task's zero cone. k is the
    number of finite sides. The box enters by its finite sides too (a continuous joint's
    ±∞ would make the cone's data infinite: clarabel then stops "DualInfeasible").
    """

    identity_blocks = (1.0, -1.0)  # ξ⁻ ≤ θ̈ ≤ ξ⁺ as θ̈ ≤ ξ⁺ and −θ̈ ≤ −ξ⁻

    def _box_sides(self, p: StepProblem) -> tuple[np.ndarray, ...]:
        if all_finite(p.lower, p.upper):  # both sides of every joint (`every`)
            return self.every
        return np.isfinite(p.upper), np.isfinite(p.lower)

    def _rows(self, p: StepProblem) -> tuple:
        return row_sides(p)

    def _rhs(self, p: StepProblem, sides, rows) -> np.ndarray:
        if sides is self.every:  # [r̈_d; h; ξ⁺; −ξ⁻] written into one array
            m, n = self.m, self.n
            k = 0 if rows is None else rows[1].shape[0]
            b = np.empty(m + k + 2 * n)
            b[:m] = p.rdd
            if k:
                b[m : m + k] = rows[1]
            b[m + k : m + k + n] = p.upper
            np.negative(p.lower, out=b[m + k + n :])
            return b
        parts = [p.rdd] + ([] if rows is None else [rows[1]])
        if sides:
            parts += [p.upper[sides[0]], -p.lower[sides[1]]]
        return np.asarray(parts[0], dtype=float) if len(parts) == 1 else np.concatenate(parts)

    def _setup(self, p: StepProblem, sides, rows) -> None:
        import clarabel

        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False
        for key, value in self.options.items():
            setattr(settings, key, value)
        cones = [clarabel.ZeroConeT(self.m)]
        inequalities = (0 if rows is None else rows[0].shape[0]) + sum(
            int(side.sum()) for side in sides
        )
        if inequalities:
            cones.append(clarabel.NonnegativeConeT(inequalities))
        self.solver = clarabel.DefaultSolver(
            self.P, p.c, self.A, self._rhs(p, sides, rows), cones, settings
        )

    def _update(self, p: StepProblem, a_values: np.ndarray, sides, rows) -> None:
        self.solver.update(P=self._p_values(p), q=p.c, A=a_values, b=self._rhs(p, sides, rows))

    def _run(self):
        sol = self.solver.solve()
        status = str(sol.status)
        if status != "Solved":
            self.solver = None
            kind = Status.INFEASIBLE if "PrimalInfeasible" in status else Status.ERROR
            raise StepFailure(kind, f"clarabel: {status}")
        return np.array(sol.x), int(sol.iterations), sol.z

    def _layout(self, p: StepProblem, k: int, sides) -> DualLayout | None:
        # As `_kkt` reads z, where every row has both sides (k = 2p: D = [R; −R]) and every
        # joint both sides of its box; else None (`_kkt` at each step).
        n, m = self.n, self.m
        rows = p.rows.shape[0] if p.has_rows else 0
        if k != 2 * rows or not all(side.all() for side in sides):
            return None
        nb = 2 * n if sides else 0
        box = {"box_plus": m + k, "box_minus": m + k + n} if sides else {}
        both = {"rows_plus": m, "rows_minus": m + rows} if rows else {}
        return DualLayout(n, m, rows, m + k + nb, 0, **box, **both)

    def _kkt(self, p: StepProblem, duals: np.ndarray, k: int, sides) -> np.ndarray:
        # Px + q + Aᵀz = 0 with z ≥ 0 on the cone s = h − Gθ̈: the zero cone's z is y,
        # the sides' and the box's (θ̈ ≤ ξ⁺, −θ̈ ≤ −ξ⁻) are + at an upper side; a free
        # side has none.
        m = self.m
        duals = np.asarray(duals)
        z_rows = rows_from_sides(p, duals[m : m + k]) if p.has_rows else None
        z_box = None
        if p.lower is not None:
            upper, lower = sides
            box = duals[m + k :]
            z_box = np.zeros(self.n)
            z_box[upper] = box[: int(upper.sum())]
            z_box[lower] -= box[int(upper.sum()) :]
        return kkt_multipliers(p, duals[:m], z_box, z_rows)
