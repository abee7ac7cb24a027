"""Direct QP of (9): one method variant per installed `qpsolvers` backend.

The variant for backend ``X`` is registered as ``qp:X``. A backend listed in `NATIVE` is
called through its own API by default (set up once, updated in place or warm-started);
any other backend, and every one with ``api = "qpsolvers"``, goes through qpsolvers'
generic path. Each backend gets high-accuracy defaults so that the benchmark compares
methods, not tolerances; `solver_options` overrides them.
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from functools import partial
from typing import Any, ClassVar, Literal

import numpy as np
import qpsolvers
from pydantic import Field, field_validator

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.accuracy import PROFILES, Profile, qp_options
from torqueopt_cli.methods.base import Method, MethodSettings, StepProblem, StepSolution

#: Backends that torqueopt knows, with the pip extra or package that brings each.
KNOWN_BACKENDS: dict[str, str] = {
    "proxqp": "proxsuite (a core dependency)",
    "clarabel": "clarabel (a core dependency)",
    "daqp": "pip install 'torqueopt[solvers]'",
    "osqp": "pip install 'torqueopt[solvers]'",
    "quadprog": "pip install 'torqueopt[solvers]'",
    "piqp": "pip install 'torqueopt[solvers]'",
    "highs": "pip install 'torqueopt[solvers]'",
    "cvxopt": "pip install cvxopt",
    "ecos": "pip install ecos",
    "scs": "pip install scs",
    "qpalm": "pip install qpalm",
    "hpipm": "pip install hpipm_python",
    "qpoases": "pip install qpoases",
    "gurobi": "pip install gurobipy (commercial licence)",
    "mosek": "pip install mosek (commercial licence)",
}

#: Accuracy defaults per backend (their own option names).
DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 200000},
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9},
    "ecos": {"abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10},
    "highs": {"output_flag": False, "log_to_console": False},
}

#: Further defaults for steps with general rows (box-only steps keep `DEFAULT_OPTIONS`
#: alone: their results and timings unchanged). With rows and a box, proxqp stops once
#: its primal and dual residuals are small and can leave θ̈ ~1e-5 inside a bound whose
#: multiplier is nonzero; its duality-gap test catches that. On rows no θ̈ in the box
#: meets, proxqp need not detect infeasibility and ran its 10000 outer iterations (~50 s
#: per attempt) where a feasible step takes ≤ 15: 1000 make that a quick failure (then
#: 'infeasible' by the LP). HiGHS's QP solver can cycle on degenerate rows (a nearly
#: closed torque interval): a limit makes that an error rather than a hang.
ROW_OPTIONS: dict[str, dict[str, Any]] = {
    "proxqp": {
        "check_duality_gap": True,
        "eps_duality_gap_abs": 1e-10,
        "eps_duality_gap_rel": 0.0,
        "max_iter": 1000,
    },
    "highs": {"qp_iteration_limit": 10000},
}


def row_bounds(problem: StepProblem) -> tuple[np.ndarray, np.ndarray]:
    """The rows' bounds (l, u) as float arrays, a missing side as −∞/+∞ (shape (p,) each)."""
    p = problem.rows.shape[0]
    lower = np.full(p, -np.inf) if problem.rows_lower is None else problem.rows_lower
    upper = np.full(p, np.inf) if problem.rows_upper is None else problem.rows_upper
    return np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)


def row_sides(problem: StepProblem) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    """The rows' finite sides as one-sided rows Gθ̈ ≤ h, G = [A_u; −A_l], h = [u_u; −l_l].

    A_u holds the rows with a finite upper bound, A_l those with a finite lower bound
    (a two-sided row gives one of each, a free side none). (None, None) without rows.

    Returns:
        G, shape (k, n), and h, shape (k,), k ≤ 2p (h in the rows' units).
    """
    if not problem.has_rows:
        return None, None
    lower, upper = row_bounds(problem)
    R = problem.rows
    if all_finite(lower, upper):  # every row two-sided (the torque rows): G = [R; −R]
        p = R.shape[0]
        G, h = np.empty((2 * p, R.shape[1])), np.empty(2 * p)
        G[:p], h[:p] = R, upper
        np.negative(R, out=G[p:])
        np.negative(lower, out=h[p:])
        return G, h
    up, lo = np.isfinite(upper), np.isfinite(lower)
    G = np.vstack([R[up], -R[lo]])
    return G, np.concatenate([upper[up], -lower[lo]])


def all_finite(lower: np.ndarray, upper: np.ndarray) -> bool:
    """Whether every bound is finite (one sum: an infinite or NaN entry makes it non-finite;
    a finite sum that overflows says False, which only costs the general path; as lists:
    numpy's reductions cost microseconds on six values)."""
    return math.isfinite(sum(lower.tolist()) + sum(upper.tolist()))


def rows_from_sides(problem: StepProblem, z_sides: np.ndarray) -> np.ndarray:
    """The rows' multipliers z_rows (p,) from those of their finite sides in `row_sides`'
    order (z ≥ 0 on Gθ̈ ≤ h): + at an upper side, − at a lower one (qpsolvers' signs)."""
    lower, upper = row_bounds(problem)
    p = lower.shape[0]
    if all_finite(lower, upper):  # G = [R; −R]
        return z_sides[:p] - z_sides[p:]
    up, lo = np.isfinite(upper), np.isfinite(lower)
    z = np.zeros(p)
    z[up] = z_sides[: int(up.sum())]
    z[lo] -= z_sides[int(up.sum()) :]
    return z


def kkt_multipliers(problem: StepProblem, y, z_box=None, z_rows=None) -> np.ndarray:
    """`StepSolution.multipliers` [z_box, y, z_rows] of one step (z_box zeros without a
    box, z_rows only on a step with rows), in qpsolvers' signs. One array filled by slices
    (it runs at every step of the backends whose duals come in another order)."""
    m, n = problem.jacobian.shape
    p = problem.rows.shape[0] if problem.has_rows else 0
    out = np.empty(n + m + p)
    out[n : n + m] = y
    if z_box is None:
        out[:n] = 0.0
    else:
        out[:n] = z_box
    if p:
        if z_rows is None:
            out[n + m :] = 0.0
        else:
            out[n + m :] = z_rows
    return out


def constraints_feasible(problem: StepProblem) -> bool:
    """Whether {θ̈ : Jθ̈ = r̈_d, ξ⁻ ≤ θ̈ ≤ ξ⁺, l ≤ Aθ̈ ≤ u} is non-empty, as far as an LP
    tells (`lp_verdict`; undecided counts as not shown feasible)."""
    return lp_verdict(problem) is True


#: What a step's failure message adds for each `lp_verdict`.
LP_SAYS = {
    True: "although the QP is feasible (checked by an LP)",
    False: "the QP's constraints are infeasible (checked by an LP)",
    None: "an LP could not decide whether the QP's constraints are feasible",
}


def lp_failure(said: str, problem: StepProblem) -> StepFailure:
    """The failure of a solver that stopped without a solution (`said`): ``infeasible``
    where an LP shows the constraints are, else ``error`` (feasible, or undecided)."""
    verdict = lp_verdict(problem)
    if verdict is False:
        return StepFailure(Status.INFEASIBLE, f"{said}: {LP_SAYS[False]}")
    sep = " " if verdict else ": "
    return StepFailure(Status.ERROR, f"{said}{sep}{LP_SAYS[verdict]}")


def lp_verdict(problem: StepProblem) -> bool | None:
    """Whether {θ̈ : Jθ̈ = r̈_d, ξ⁻ ≤ θ̈ ≤ ξ⁺, l ≤ Aθ̈ ≤ u} is non-empty: True (a feasible
    point found), False (HiGHS proved it empty), None (HiGHS stopped undecided: an
    iteration limit, numerical trouble).

    An LP solved by scipy's HiGHS; the rows enter through their finite sides.
    """
    from scipy.optimize import linprog

    n = problem.n
    bounds = (
        [(None, None)] * n
        if problem.lower is None
        else list(zip(problem.lower, problem.upper, strict=True))
    )
    G, h = row_sides(problem)
    if G is not None and G.shape[0] == 0:
        G = h = None  # every side free
    res = linprog(
        np.zeros(n),
        A_ub=G,
        b_ub=h,
        A_eq=problem.jacobian,
        b_eq=problem.rdd,
        bounds=bounds,
        method="highs",
    )
    return {0: True, 2: False}.get(res.status)  # linprog: 0 solved, 2 infeasible


def installed_backends() -> list[str]:
    """qpsolvers backends importable on this machine, sorted."""
    return sorted(qpsolvers.available_solvers)


def default_api(backend: str) -> str:
    """How ``qp:<backend>`` reaches its backend by default: "native" or "qpsolvers".

    "native" where torqueopt has a fast path for it (`NATIVE`); a backend that takes no
    options there (quadprog) goes through qpsolvers when `solver_options` are given.
    """
    return "native" if backend in NATIVE else "qpsolvers"


class QPSettings(MethodSettings):
    accuracy: Profile = Field(
        "default",
        description="Accuracy profile (" + ", ".join(PROFILES) + "): the backend's tolerances "
        "as qpbenchmark sets them, and the residuals a run must meet (docs/accuracy.md); "
        "'default': torqueopt's own settings.",
    )
    solver_options: dict[str, Any] = Field(
        default_factory=dict, description="Backend options (override the defaults)."
    )

    @field_validator("solver_options")
    @classmethod
    def _finite_options(cls, value: dict[str, Any]) -> dict[str, Any]:
        # A NaN tolerance validated, ran every step and then broke the resolved config.
        for key, option in value.items():
            items = option if isinstance(option, list | tuple) else [option]
            if any(isinstance(v, float) and not math.isfinite(v) for v in items):
                raise ValueError(f"{key}: should be a finite number")
        return value

    api: Literal["native", "qpsolvers"] = Field(
        "native",
        description="'native': the backend's own API where torqueopt has a fast path for it "
        "(set up once, updated in place or warm-started; `torqueopt list` says which); "
        "'qpsolvers': qpsolvers' generic path.",
    )


class DirectQP(Method):
    """Solve (9) at every step with one qpsolvers backend, bounds and rows included."""

    Settings = QPSettings
    backend: ClassVar[str] = ""
    name = "qp"
    description = "direct QP of (9)"
    constraints = frozenset({"bounds", "rows"})
    follows_criterion = True
    records_multipliers = True

    @classmethod
    def resolved_settings(cls, settings: MethodSettings) -> dict[str, Any]:
        """The settings with `solver_options` holding the backend's default tolerances too
        (`DEFAULT_OPTIONS`, the given options winning), as `reset` merges them."""
        data = super().resolved_settings(settings)
        options, _ = qp_options(cls.backend, settings.accuracy, DEFAULT_OPTIONS, ROW_OPTIONS)
        data["solver_options"] = {**options, **data["solver_options"]}
        return data

    def reset(self, n: int, m: int) -> None:
        options, row_options = qp_options(
            self.backend, self.settings.accuracy, DEFAULT_OPTIONS, ROW_OPTIONS
        )
        # The user's options win over the profile's, and over the row defaults too.
        self._options = {**options, **self.settings.solver_options}
        self._row_options = {**row_options, **self.settings.solver_options}
        self._x0: np.ndarray | None = None
        self._native = None
        if self.backend == "highs":  # either path: keep HiGHS's banner off stdout
            import highspy

            _swallow_highs_banner(highspy)
        native = NATIVE.get(self.backend) if self.settings.api == "native" else None
        if native is not None and (getattr(native, "accepts_options", True) or not self._options):
            self._native = native(n, m, self._options)
            self._native.row_options = self._row_options  # for steps with rows

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        if self._native is not None:
            try:
                return self._native.solve(problem)
            except StepFailure as exc:
                # A backend's own verdict is checked: 'infeasible' only if it is (an LP says),
                # and a failure on infeasible constraints (proxqp can stop at its iteration
                # limit there) is 'infeasible', as on the generic path.
                if exc.status not in (Status.INFEASIBLE, Status.ERROR):
                    raise
                verdict = lp_verdict(problem)
                if exc.status == Status.INFEASIBLE and verdict is not False:
                    why = ("although the QP's constraints are feasible (checked by an LP)"
                           if verdict else f"but {LP_SAYS[None]}")  # fmt: skip
                    message = f"{exc.message}: reported infeasible {why}"
                    raise StepFailure(Status.ERROR, message) from None
                if exc.status == Status.ERROR and verdict is False:
                    message = f"{exc.message}: {LP_SAYS[False]}"
                    raise StepFailure(Status.INFEASIBLE, message) from None
                raise
        G, h = row_sides(problem)
        if G is not None and G.shape[0] == 0:
            G = h = None  # every side free
        qp = qpsolvers.Problem(
            P=problem.W,
            q=problem.c,
            G=G,
            h=h,
            A=problem.jacobian,
            b=problem.rdd,
            lb=problem.lower,
            ub=problem.upper,
        )
        options = self._options if G is None else self._row_options
        start = time.perf_counter_ns()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = qpsolvers.solve_problem(qp, solver=self.backend, initvals=self._x0, **options)
                if self._x0 is not None and not _found(sol):
                    # As on the native paths: a failure counts only once a cold start
                    # confirms it (proxqp warm-started with rows called feasible steps
                    # infeasible).
                    sol = qpsolvers.solve_problem(qp, solver=self.backend, **options)
        except Exception as exc:  # backends raise their own types
            raise StepFailure(Status.ERROR, f"{self.backend}: {type(exc).__name__}: {exc}") from exc
        elapsed = time.perf_counter_ns() - start
        if not _found(sol):
            # qpsolvers does not classify a backend's failure: tell an infeasible problem
            # from a backend failure by checking the constraints alone, and keep the
            # backend's own status (where qpsolvers passes it on) in the message.
            own = _backend_status(sol)
            said = f"{self.backend}: {own}" if own else f"{self.backend}: no solution"
            raise lp_failure(said, problem)
        if commit:
            self._x0 = sol.x
        return StepSolution(
            np.asarray(sol.x, dtype=float),
            elapsed,
            multipliers=partial(_generic_multipliers, problem, sol),
        )


def _generic_multipliers(problem: StepProblem, sol: qpsolvers.Solution) -> np.ndarray | None:
    """qpsolvers' duals of a step as `StepSolution.multipliers` (None where it gave none, or
    not all: a backend wrapper that leaves z_box or z unset gets its multipliers recovered,
    not zeros taken for its own)."""
    if sol.y is None or len(sol.y) != problem.m:
        return None
    z_box = None
    if problem.lower is not None:
        if sol.z_box is None or len(sol.z_box) != problem.n:
            return None
        z_box = sol.z_box
    z_rows = None
    if problem.has_rows:
        G, _ = row_sides(problem)
        if sol.z is None or len(sol.z) != G.shape[0]:
            return None
        z_rows = rows_from_sides(problem, np.asarray(sol.z, dtype=float))
    return kkt_multipliers(problem, sol.y, z_box, z_rows)


def _daqp_no_box(p: StepProblem, lam: np.ndarray, m: int) -> np.ndarray:
    """daqp's λ of a step without a box ([J's rows, the general rows]) as multipliers."""
    return kkt_multipliers(p, lam[:m], None, lam[m:])


def _proxqp_multipliers(p: StepProblem, res, k: int, box: bool) -> np.ndarray:
    """proxqp's y and z (the general rows' k multipliers, then the box's) as multipliers."""
    return kkt_multipliers(p, res.y, res.z[k:] if box else None, res.z[:k])


def _piqp_multipliers(p: StepProblem, res, box: bool, rows: bool) -> np.ndarray:
    """piqp's y and its lower/upper z of the box and the rows as multipliers."""
    z_box = res.z_bu - res.z_bl if box else None
    return kkt_multipliers(p, res.y, z_box, res.z_u - res.z_l if rows else None)


def _highs_multipliers(p: StepProblem, solution, m: int, box: bool) -> np.ndarray:
    """HiGHS's row and column duals as multipliers: the opposite sign (qpsolvers negates
    them too)."""
    row_dual = np.array(solution.row_dual)
    z_box = -np.array(solution.col_dual) if box else None
    return kkt_multipliers(p, -row_dual[:m], z_box, -row_dual[m:])


def _found(sol: qpsolvers.Solution) -> bool:
    """Whether qpsolvers' solution holds a finite θ̈."""
    return bool(sol.found) and sol.x is not None and bool(np.all(np.isfinite(sol.x)))


def _backend_status(sol: qpsolvers.Solution) -> str | None:
    """The backend's own status in qpsolvers' extras (clarabel's ``status``, the ``info.status``
    of osqp, piqp and proxqp), as text; None where qpsolvers keeps none (daqp, highs, quadprog)."""
    extras = getattr(sol, "extras", None) or {}
    status = extras.get("status")
    if status is None and "info" in extras:
        status = getattr(extras["info"], "status", None)
    if status is None:
        return None
    return str(getattr(status, "name", status))


#: The `make_variant` classes by backend: one class per backend in a process.
_VARIANTS: dict[str, type[DirectQP]] = {}


def make_variant(backend: str) -> type[DirectQP]:
    """A `DirectQP` subclass bound to one backend, registered as ``qp:<backend>``.

    Named ``DirectQP_<backend>`` in this module, so that it pickles (a config or a method
    sent to another process) and unpickles there (`__getattr__` makes it on demand).
    """
    if backend in _VARIANTS:
        return _VARIANTS[backend]
    cls = type(
        f"DirectQP_{backend}",
        (DirectQP,),
        {
            "backend": backend,
            "name": f"qp:{backend}",
            "description": f"direct QP of (9) with {backend} "
            + ("on its native API" if default_api(backend) == "native" else "through qpsolvers"),
            "__module__": __name__,
        },
    )
    _VARIANTS[backend] = cls
    return cls


def __getattr__(name: str):
    """``DirectQP_<backend>``: the backend's `make_variant` class (made on first use)."""
    if name.startswith("DirectQP_") and name[len("DirectQP_") :]:
        return make_variant(name[len("DirectQP_") :])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
        elif p.lower is not None:
            up, lo, sense = self.upper, self.lower, self.sense_bounded
            up[:n], lo[:n] = p.upper, p.lower
            up[n:], lo[n:] = p.rdd, p.rdd
        else:
            up = lo = np.ascontiguousarray(p.rdd, dtype=float)
            sense = self.sense_eq
        start = time.perf_counter_ns()
        x, _, exitflag, info = self._solve(p.W, p.c, A, up, lo, sense, **self.options)
        elapsed = time.perf_counter_ns() - start
        if exitflag < 1:
            status = Status.INFEASIBLE if exitflag in (-1, -2) else Status.ERROR
            raise StepFailure(status, f"daqp exit flag {exitflag}")
        # λ in daqp's order: the box (when there is one), J's rows, the general rows; with
        # a box that is the multipliers' order (`StepSolution`), recorded as it comes.
        lam = info["lam"]
        mult = lam if p.lower is not None else partial(_daqp_no_box, p, lam, self.m)
        return StepSolution(x, elapsed, iterations=int(info["iterations"]), multipliers=mult)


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
        # z: the general rows' multipliers, then the box's (proxsuite's order).
        mult = partial(_proxqp_multipliers, p, res, key[1], box)
        return StepSolution(res.x.copy(), elapsed, iterations=int(info.iter), multipliers=mult)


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

    def _box_sides(self, p: StepProblem) -> tuple[np.ndarray, ...]:
        """Which joints' rows each identity block has (all: the backend takes ±∞ sides)."""
        every = np.ones(self.n, dtype=bool)
        return tuple(every for _ in self.identity_blocks)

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
        key = (k, tuple(side.tobytes() for side in sides), box)
        fresh = self.solver is None or key != self.key
        if fresh:
            self.A, self.dense, self.pattern = self._constraints(k, sides)
        self.dense[:m] = p.jacobian
        if k:
            self.dense[m : m + k] = rows[0]
        a_values = self.dense.T[self.pattern]
        if fresh:
            self.A.data[:] = a_values
            self.P.data[:] = self._p_values(p)
            self._setup(p, sides, rows)
            self.key = key
        else:
            self._update(p, a_values, sides, rows)
        x, iterations, duals = self._run()
        elapsed = time.perf_counter_ns() - start
        mult = partial(self._kkt, p, duals, k, sides)
        return StepSolution(x, elapsed, iterations=iterations, multipliers=mult)

    def _kkt(self, p: StepProblem, duals: np.ndarray, k: int, sides) -> np.ndarray:
        """`StepSolution.multipliers` from the backend's duals of the rows [J; D; box]."""
        raise NotImplementedError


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
            return np.concatenate([p.rdd, p.lower]), np.concatenate([p.rdd, p.upper])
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

    def _kkt(self, p: StepProblem, duals: np.ndarray, k: int, sides) -> np.ndarray:
        m = self.m  # y of [J; rows; I], + at an upper side (qpsolvers' signs)
        z_box = duals[m + k :] if p.lower is not None else None
        return kkt_multipliers(p, duals[:m], z_box, duals[m : m + k])


class _ClarabelNative(_SparseNative):
    """Clarabel set up once (presolve off, so data updates are allowed), updated in place.

    The general rows enter as their finite sides Gθ̈ ≤ h (`row_sides`, D = G): with the
    box's rows, one nonnegative cone s = h − Gθ̈ ≥ 0 after the task's zero cone. k is the
    number of finite sides. The box enters by its finite sides too (a continuous joint's
    ±∞ would make the cone's data infinite: clarabel then stops "DualInfeasible").
    """

    identity_blocks = (1.0, -1.0)  # ξ⁻ ≤ θ̈ ≤ ξ⁺ as θ̈ ≤ ξ⁺ and −θ̈ ≤ −ξ⁻

    def _box_sides(self, p: StepProblem) -> tuple[np.ndarray, ...]:
        return np.isfinite(p.upper), np.isfinite(p.lower)

    def _rows(self, p: StepProblem) -> tuple:
        return row_sides(p)

    def _rhs(self, p: StepProblem, sides, rows) -> np.ndarray:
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
        if p.has_rows:
            C, bvec = self._with_rows(p)  # J's columns written
        else:
            if p.lower is not None:
                C, bvec = self.C_box, self.b_box
                bvec[:m] = p.rdd
                bvec[m : m + n] = p.lower
                np.negative(p.upper, out=bvec[m + n :])
            else:
                C, bvec = self.C_eq, np.asarray(p.rdd, dtype=float)
            C[:, :m] = p.jacobian.T
        start = time.perf_counter_ns()
        try:  # min ½xᵀGx − aᵀx s.t. Cᵀx ≥ b, the first m rows equalities
            x, _, _, iterations, lam, _ = self._solve(p.W, -p.c, C, bvec, m)
        except ValueError as exc:
            status = Status.INFEASIBLE if "inconsistent" in str(exc) else Status.ERROR
            raise StepFailure(status, f"quadprog: {exc}") from exc
        elapsed = time.perf_counter_ns() - start
        return StepSolution(x, elapsed, iterations=int(iterations[0]),
                            multipliers=partial(self._kkt, p, lam))  # fmt: skip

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
        mult = partial(_piqp_multipliers, p, res, box, rows[0] is not None)
        return StepSolution(res.x.copy(), elapsed, iterations=int(res.info.iter), multipliers=mult)


_highs_banner_done = False


def _swallow_highs_banner(highspy) -> None:
    """Make the process's first Highs object with stdout closed.

    HiGHS prints its copyright banner on stdout once per process, when the first
    Highs object is made, before any option can be set; it would end up in the
    middle of torqueopt's own output.
    """
    global _highs_banner_done
    if _highs_banner_done:
        return
    _highs_banner_done = True
    sys.stdout.flush()
    saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


#: How far a hot start of HiGHS may be off the new step's constraints (absolute, in the
#: units of θ̈ and of the rows); anything further goes the cold way.
HOT_START_TOL = 1e-10


def highs_hot_start(
    p: StepProblem,
    x: np.ndarray,
    col_active: np.ndarray,
    row_active: np.ndarray,
    tol: float = HOT_START_TOL,
) -> np.ndarray | None:
    """The previous step's θ̈ moved onto this step's constraints, for a hot start of HiGHS.

    The components the previous basis holds at a bound are set to this step's bound; the
    others (the free components F) get the least-norm correction that makes the task and
    the general rows active in the basis hold again, E_F δ = e − E θ̈ with E = [J; A_act].
    HiGHS's QP solver takes the start with the basis as it is, so the start must be
    feasible and on its active constraints: None when it leaves a bound or a row by more
    than `tol` (then HiGHS starts cold).

    Args:
        p: This step's problem.
        x: The previous step's θ̈ in [rad/s²], shape (n,).
        col_active: Per joint −1 (at its lower bound), +1 (upper) or 0 in the previous
            basis, shape (n,).
        row_active: The same for each general row, shape (p,) (empty without rows).
        tol: Feasibility required of the start, absolute.

    Returns:
        The start in [rad/s²], shape (n,), or None.
    """
    x = np.array(x, dtype=float)
    free = None  # every component
    if p.lower is not None:
        low, up = col_active < 0, col_active > 0
        x[low], x[up] = p.lower[low], p.upper[up]
        if low.any() or up.any():
            free = ~(low | up)
    elif col_active.any():
        return None  # a bound active in a basis of a box that is gone
    E, e = p.jacobian, np.asarray(p.rdd, dtype=float)
    if p.has_rows:
        lower, upper = row_bounds(p)
        act = row_active != 0
        if act.any():
            E = np.vstack([E, p.rows[act]])
            e = np.concatenate([e, np.where(row_active[act] < 0, lower[act], upper[act])])
            if not np.isfinite(e).all():
                return None  # a side active in the basis is free now
    EF = E if free is None else E[:, free]
    if EF.shape[1]:
        x[slice(None) if free is None else free] += _least_norm(EF, e - E @ x)
    if not np.isfinite(x).all() or np.abs(p.jacobian @ x - p.rdd).max() > tol:
        return None
    if p.lower is not None and ((x < p.lower - tol).any() or (x > p.upper + tol).any()):
        return None
    if p.has_rows:
        a = p.rows @ x
        if (a < lower - tol).any() or (a > upper + tol).any():
            return None
    return x


def _least_norm(E: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The least-norm δ with Eδ = r: Eᵀ(EEᵀ)⁻¹r when E has no more rows than columns and
    that solve succeeds (a fifth of `lstsq`'s cost on the PUMA), else `lstsq`'s answer.

    The caller checks the start against `HOT_START_TOL`, so a Gram matrix too ill-conditioned
    for its solve costs a cold start, never a wrong one.
    """
    if E.shape[0] <= E.shape[1]:
        try:
            return E.T @ np.linalg.solve(E @ E.T, r)
        except np.linalg.LinAlgError:
            pass
    return np.linalg.lstsq(E, r, rcond=None)[0]


class _HighsNative:
    """A highspy solver made once (options set once); each step's model passed in one call
    (`_pass`) and hot-started from the previous step's solution and basis.

    The model's rows are J's (equalities) and then the general rows (row bounds l, u;
    HiGHS's infinity is ∞); a fresh solver is made when the box or the number of rows
    changes.

    Without a start, HiGHS's QP solver finds a feasible vertex by an LP and then sets
    every component and row activity with |·| ≤ 1e-4 to exactly 0 (`computeStartingPointHighs`
    in HiGHS's qpsolver/feasibility_highs.hpp, ``zero_activity_tolerance``): the zeroed
    components leave the equality rows violated and the solver never repairs it, so it ends
    "Solve error" on feasible steps (docs/paper.md). A start feasible to `HOT_START_TOL`
    (`highs_hot_start`) with its basis and ``qp_allow_hot_start`` skips that phase. A step
    with no such start runs cold, as before; a run that does not end optimal is redone cold
    from a fresh model.

    Attributes:
        hot_steps, cold_steps: Steps solved from a hot start and cold (counts).
    """

    def __init__(self, n: int, m: int, options: dict[str, Any]):
        import highspy

        _swallow_highs_banner(highspy)
        self._hs = highspy
        self.n, self.m, self.options = n, m, options
        self.cols = np.arange(n, dtype=np.int32)
        self.rows = np.arange(m, dtype=np.int32)
        rows, cols = np.tril_indices(n)
        order = np.lexsort((rows, cols))  # column-wise lower triangle
        self.h_rows, self.h_cols = rows[order], cols[order]
        self.h_start = np.searchsorted(self.h_cols, np.arange(n + 1)).astype(np.int32)
        self.h_index = self.h_rows.astype(np.int32)
        self.row_options = options
        self.solver, self.key = None, None
        self.warm = None  # (θ̈, basis) of the last step solved, for the next hot start
        self.hot_steps = self.cold_steps = 0
        status = highspy.HighsBasisStatus
        self._side = {status.kLower: -1, status.kUpper: 1}

    @staticmethod
    def _row_data(p: StepProblem):
        """(coefficients, lower, upper) of the model's rows: J's, then the general rows'."""
        if not p.has_rows:
            rdd = np.asarray(p.rdd, dtype=float)
            return p.jacobian, rdd, rdd
        lower, upper = row_bounds(p)
        return (
            np.vstack([p.jacobian, p.rows]),
            np.concatenate([p.rdd, lower]),
            np.concatenate([p.rdd, upper]),
        )

    def _setup(self, p: StepProblem, key: tuple[bool, int]) -> None:
        hs = self._hs
        box, k = key
        rows = self.m + k
        h = hs.Highs()
        options = self.row_options if k else self.options
        for name, value in {"output_flag": False, **options}.items():
            if h.setOptionValue(name, value) != hs.HighsStatus.kOk:  # else silently ignored
                raise ValueError(f"HiGHS does not accept the option {name} = {value!r}")
        self.solver, self.key = h, key
        self.all_rows = np.arange(rows, dtype=np.int32)
        # the dense column-wise layout of the rows' matrix, and no integer columns
        self.a_start = np.arange(0, rows * self.n + 1, rows, dtype=np.int32)
        self.a_index = np.tile(np.arange(rows, dtype=np.int32), self.n)
        self.integrality = np.zeros(self.n, dtype=np.int32)
        self.no_box = np.full(self.n, hs.kHighsInf)
        self._pass(p)
        # Set per step (`_allow_hot_start`), whatever `solver_options` say: on exactly
        # when this step hands HiGHS a start.
        h.setOptionValue("qp_allow_hot_start", False)
        self.hot = False

    def _pass(self, p: StepProblem) -> None:
        """Pass the step's whole model in one call (arrays): costs, bounds, the rows' values
        and the Hessian's lower triangle; a third of the cost of changing them one by one
        (18 `changeCoeff` calls for the PUMA's J). HiGHS keeps its options and drops the
        basis, which `_start` sets again."""
        hs = self._hs
        coeffs, row_lower, row_upper = self._row_data(p)
        rows = coeffs.shape[0]
        box = self.key[0]
        status = self.solver.passModel(
            self.n, rows, rows * self.n, self.h_rows.size, int(hs.MatrixFormat.kColwise),
            int(hs.HessianFormat.kTriangular), int(hs.ObjSense.kMinimize), 0.0,
            np.asarray(p.c, dtype=float), p.lower if box else -self.no_box,
            p.upper if box else self.no_box, row_lower, row_upper, self.a_start, self.a_index,
            np.ascontiguousarray(coeffs.T).ravel(), self.h_start, self.h_index,
            p.W[self.h_rows, self.h_cols], self.integrality,
        )  # fmt: skip
        if status == hs.HighsStatus.kError:  # a warning: entries below 1e-9 dropped
            raise StepFailure(Status.ERROR, "highs: the step's model was refused")

    def _allow_hot_start(self, on: bool) -> None:
        if self.hot != on:
            self.solver.setOptionValue("qp_allow_hot_start", on)
            self.hot = on

    def _start(self, p: StepProblem) -> bool:
        """Hand HiGHS a hot start from the last step (`highs_hot_start`); False if none."""
        if self.warm is None:
            return False
        x, basis = self.warm
        side = self._side
        col_active = np.array([side.get(s, 0) for s in basis.col_status])
        row_active = np.array([side.get(s, 0) for s in basis.row_status[self.m :]], dtype=int)
        start = highs_hot_start(p, x, col_active, row_active)
        if start is None:
            return False
        hs, h = self._hs, self.solver
        solution = hs.HighsSolution()
        solution.col_value = start
        # setSolution drops the basis: set it after. HiGHS computes the row activities.
        error = hs.HighsStatus.kError
        return h.setSolution(solution) != error and h.setBasis(basis) != error

    def solve(self, p: StepProblem) -> StepSolution:
        box = p.lower is not None
        key = (box, p.rows.shape[0] if p.has_rows else 0)
        start = time.perf_counter_ns()
        if self.solver is None or key != self.key:
            self._setup(p, key)
            self.warm = None  # a basis of another model
        else:
            self._pass(p)
        hs = self._hs
        hot = self._start(p)
        self._allow_hot_start(hot)
        h = self.solver
        h.run()
        status = h.getModelStatus()
        if status != hs.HighsModelStatus.kOptimal:
            # A failure counts only once a cold start from a fresh model confirms it.
            hot = False
            self._setup(p, key)
            h = self.solver
            h.run()
            status = h.getModelStatus()
        elapsed = time.perf_counter_ns() - start
        if status != hs.HighsModelStatus.kOptimal:
            self.solver, self.warm = None, None  # the next step starts from a fresh model
            kind = Status.INFEASIBLE if status == hs.HighsModelStatus.kInfeasible else Status.ERROR
            raise StepFailure(kind, f"highs: {h.modelStatusToString(status)}")
        if hot:
            self.hot_steps += 1
        else:
            self.cold_steps += 1
        solution = h.getSolution()
        x = np.array(solution.col_value)
        self.warm = (x, h.getBasis())
        mult = partial(_highs_multipliers, p, solution, self.m, box)
        # one value, not the whole HighsInfo copied (~25 µs)
        iterations = int(h.getInfoValue("qp_iteration_count")[1])
        return StepSolution(x, elapsed, iterations=iterations, multipliers=mult)


#: Backends with a native fast path.
NATIVE: dict[str, type] = {
    "daqp": _DaqpNative,
    "proxqp": _ProxqpNative,
    "osqp": _OsqpNative,
    "clarabel": _ClarabelNative,
    "quadprog": _QuadprogNative,
    "piqp": _PiqpNative,
    "highs": _HighsNative,
}
