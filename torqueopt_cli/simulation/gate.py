"""The gate between a method and the loop: what `solve` returns, checked once for every loop.

A broken method (a plug-in that raises, or returns a wrong type, shape, dtype or non-finite
θ̈) ends its own run with status ``error`` and a message naming it, never the run of the
others nor the loop's arrays and kernels.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import time

import numpy as np

from torqueopt_cli.core.limits import ROW_CHECK_RTOL, box_cause, infeasibility_cause
from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods import Method, StepProblem, StepSolution
from torqueopt_cli.simulation import formulas

_clock = time.perf_counter_ns

_F64 = np.dtype(np.float64)
#: What a step's method gives the loop: θ̈, solve time [ns], iterations, residual, state.
Checked = tuple[np.ndarray, int, int, float, "np.ndarray | None"]


def checked_solution(
    sol: object, problem: StepProblem, n: int, k_state: int, who: str, finite: bool = True
) -> Checked:
    """What a method's `solve` returned, checked and in the loop's types.

    The one gate between a method and every loop (Python, hybrid, the compiled loop's
    fallback steps and the rk4 stages), so that a broken method ends its own run with a
    message naming it instead of breaking the loop's arrays or kernels.

    Args:
        sol: The return value of `Method.solve`.
        problem: The step's problem (to tell a method's fault from a diverged state).
        n: Number of joints.
        k_state: Length of the method state the time series records (0: none).
        who: The method as named in messages, e.g. ``method 'broken'``.
        finite: Check that θ̈ is finite. False only for a caller whose compiled update
            checks it and then raises `nonfinite_failure` (the hybrid stepper).

    Returns:
        θ̈ in [rad/s²] (float64, shape (n,), contiguous), the solve time in [ns] and the
        iterations (non-negative integers), the residual (a float) and the state (float64,
        1-D, at most `k_state` values; None when not recorded).

    Raises:
        StepFailure: ``error`` when `sol` is not a `StepSolution`, θ̈ is not n real
            numbers, is not finite although the step's problem data is (the method's
            fault), or a diagnostic is not a number of its kind; ``diverged`` when θ̈ is
            not finite and neither is the problem data (the simulated state blew up).
    """
    if not isinstance(sol, StepSolution):
        raise StepFailure(Status.ERROR, f"{who}: solve returned {_kind(sol)}, not a StepSolution")
    qdd = sol.qdd
    if not (
        type(qdd) is np.ndarray
        and qdd.dtype is _F64
        and qdd.shape == (n,)
        and qdd.flags.c_contiguous
    ):
        qdd = _vector(qdd, (n,), who, "θ̈")
    if finite:
        check_finite(qdd, problem, who)
    # The method's own solve time is not used (the loop times every step): not checked.
    ns, iterations, residual = 0, sol.iterations, sol.residual
    if type(iterations) is not int or not 0 <= iterations < 2**63:
        iterations = _count(iterations, who, "iterations")
    if type(residual) is not float:
        if isinstance(residual, bool) or not isinstance(residual, numbers.Real):
            raise StepFailure(Status.ERROR, f"{who}: solve returned residual {_kind(residual)}")
        residual = float(residual)
    state = sol.state
    if state is not None and k_state:
        if not (
            type(state) is np.ndarray
            and state.dtype == _F64
            and state.ndim == 1
            and state.shape[0] <= k_state
        ):
            state = _vector(state, None, who, "state", k_state)
    else:
        state = None
    return qdd, ns, iterations, residual, state


def _kind(value: object) -> str:
    """A value as a message shows it: its type, and short values themselves."""
    text = repr(value)
    return f"{type(value).__name__} {text}" if len(text) <= 40 else type(value).__name__


def _vector(
    value: object, shape: tuple[int] | None, who: str, what: str, longest: int = 0
) -> np.ndarray:
    """`value` as a contiguous float64 vector of `shape` (None: 1-D of at most `longest`)."""
    try:
        arr = np.asarray(value)
    except Exception:  # ragged lists and the like
        raise StepFailure(Status.ERROR, f"{who}: solve returned {what} {_kind(value)}") from None
    if arr.dtype.kind not in "fiu":  # bool, complex, object, text: not real numbers
        raise StepFailure(
            Status.ERROR,
            f"{who}: solve returned {what} of dtype {arr.dtype} ({type(value).__name__}), "
            "expected float64",
        )
    if shape is not None and arr.shape != shape:
        raise StepFailure(
            Status.ERROR, f"{who}: solve returned {what} of shape {arr.shape}, expected {shape}"
        )
    if shape is None and (arr.ndim != 1 or arr.shape[0] > longest):
        raise StepFailure(
            Status.ERROR,
            f"{who}: solve returned {what} of shape {arr.shape}, expected at most "
            f"({longest},) (its state_size)",
        )
    return np.ascontiguousarray(arr, dtype=np.float64)


def _count(value: object, who: str, what: str) -> int:
    """A non-negative integer diagnostic (an integral float such as 1200.0 is accepted)."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if ok and isinstance(value, numbers.Integral):
        number = int(value)
    elif ok and math.isfinite(value) and float(value).is_integer():
        number = int(value)
    else:
        number = -1
    if not 0 <= number < 2**63:
        raise StepFailure(
            Status.ERROR, f"{who}: solve returned {what} {_kind(value)}, not a non-negative integer"
        )
    return number


def check_finite(qdd: np.ndarray, problem: StepProblem, who: str) -> None:
    """Raise `nonfinite_failure` unless every entry of θ̈ (a float64 vector) is finite.

    The sum of the entries is finite if they are (a plain sum is the cheapest test here); a
    finite sum that overflows is told apart entry by entry.
    """
    values = qdd.tolist()
    if not math.isfinite(sum(values)) and not all(map(math.isfinite, values)):
        raise nonfinite_failure(qdd, problem, who)


def nonfinite_failure(qdd: np.ndarray, problem: StepProblem, who: str) -> StepFailure:
    """`error` for non-finite θ̈ from finite problem data (the method's), else `diverged`."""
    data = [problem.inertia, problem.bias, problem.W, problem.c, problem.jacobian, problem.rdd]
    if problem.lower is not None:
        data += [problem.lower, problem.upper]
    if all(np.isfinite(np.asarray(x, dtype=float)).all() for x in data):
        j = int(np.flatnonzero(~np.isfinite(qdd))[0])
        return StepFailure(
            Status.ERROR,
            f"{who}: solve returned non-finite θ̈ ({qdd[j]} for joint {j + 1}) from finite "
            "problem data",
        )
    return StepFailure(
        Status.DIVERGED,
        "method returned non-finite accelerations (the step's problem data is not finite)",
    )


def kernel_is_its_own(method: Method, hook: str = "compiled_step") -> bool:
    """Whether the method's `compiled_step` (or another kernel `hook`, such as
    `compiled_rows_step`) is that of its `solve`.

    A subclass that overrides `solve` but inherits `compiled_step` (a plug-in derived
    from the pseudoinverse, say) would have its steps run by its parent's kernel, its own
    `solve` never called: such a method runs without its inherited kernel.
    """
    mro = type(method).__mro__

    def owner(name: str) -> int:
        return next(i for i, cls in enumerate(mro) if name in vars(cls))

    return owner(hook) <= owner("solve")


#: The module prefix of the built-in methods, which are trusted not to change their
#: problem (and are not slowed by copying it).
_BUILT_IN = "torqueopt_cli.methods."
#: StepProblem's fields in order (`problem_copy`).
_FIELDS = tuple(f.name for f in dataclasses.fields(StepProblem))


def problem_copy(problem: StepProblem) -> StepProblem:
    """A copy of the problem and its arrays, for a plug-in: what it writes into them, or
    puts in their place, cannot change the arrays the loop records, integrates and checks
    θ̈ against (views of its own). Copies rather than read-only views: a solver's Cython
    wrapper (quadprog's, daqp's) refuses read-only buffers."""
    return StepProblem(*[
        v.copy() if isinstance(v, np.ndarray) else v
        for v in map(problem.__getattribute__, _FIELDS)
    ])  # fmt: skip


class Gate:
    """`method.solve` through `checked_solution`; a method's exception becomes an ``error``.

    Calling it returns the checked solution (`Checked`); `t_solved` is the clock
    (``time.perf_counter_ns``) when `solve` returned, before the checks, so that the
    loop's solve time is the method's and not the gate's.

    Args:
        method: The method.
        n: Joints.
        k_state: Length of the recorded method state.
        who: The method as named in messages, e.g. ``method 'broken'``.
        f: The loop's formulas (`formulas` or `kernels`) for the check of a θ̈ against
            the step's rows (default: `formulas`, as Python).
    """

    __slots__ = ("f", "families", "guard", "k_mult", "k_state", "multipliers", "n", "solve",
                 "t_solved", "who")  # fmt: skip

    def __init__(self, method: Method, n: int, k_state: int, who: str, f=None, k_mult: int = 0):
        self.solve, self.n, self.k_state, self.who = method.solve, n, k_state, who
        #: A plug-in gets a copy of its problem (`problem_copy`).
        self.guard = not type(method).__module__.startswith(_BUILT_IN)
        self.f = f  # the loop's formulas, for the row check (None: Python)
        self.t_solved = 0
        #: The last solution's multipliers (`StepSolution.multipliers`) when the run records
        #: k_mult of them, else None; ones of another size or type are not recorded (the
        #: optimality conditions then recover the best multipliers for that step). A built-in
        #: backend's raw duals stay a (`DualLayout`, raw) pair, for the records to copy.
        self.k_mult, self.multipliers = k_mult, None
        #: (θ, θ̇) → each enforced family's (ξ⁻, ξ⁺) (`steppers.box_families`), for the
        #: cause of an infeasible step without rows; None: not known (no box).
        self.families = None

    def __call__(self, problem: StepProblem, commit: bool, finite: bool = True,
                 rows: bool = True) -> Checked:  # fmt: skip
        """The checked solution of `method.solve(problem, commit)` (see `checked_solution`,
        whose `finite` this passes on; `rows`: False for a caller that checks θ̈ against the
        rows itself, compiled, and calls `row_failure` when it leaves them)."""
        try:
            sol = self.solve(problem_copy(problem) if self.guard else problem, commit)
        except Exception as exc:
            failure = self.failure(exc, problem)
            if failure is exc:
                raise
            raise failure from None if isinstance(exc, StepFailure) else exc
        self.t_solved = _clock()
        if self.guard:
            checked = checked_solution(sol, problem, self.n, self.k_state, self.who, finite)
            if self.k_mult:
                self.multipliers = self.checked_multipliers(sol)
        else:
            # A built-in method's solution is well-formed (a StepSolution with θ̈ a contiguous
            # float64 (n,), int iterations, a float residual: `test_gate` holds every built-in
            # to it): the checks would cost every step and cannot fail. θ̈'s finiteness is
            # still checked where the caller asks (`check_finite`, as in `checked_solution`).
            qdd = sol.qdd
            if finite:
                check_finite(qdd, problem, self.who)
            checked = (qdd, 0, sol.iterations, sol.residual, sol.state if self.k_state else None)
            if self.k_mult:
                mult = sol.multipliers
                # A backend's raw duals (DualLayout, raw): recorded as they come, converted
                # after the run (`records.Recorder.multipliers_row`); else converted now.
                self.multipliers = mult if type(mult) is tuple else self.checked_multipliers(sol)
        if rows and problem.has_rows:  # a θ̈ outside the constraints of an infeasible step
            failure = self.row_failure(problem, checked[0])
            if failure is not None:
                raise failure
        return checked

    def failure(self, exc: Exception, problem: StepProblem) -> Exception:
        """The failure a `solve` that raised `exc` ends its run with: a `StepFailure` as it
        is, or naming the families an infeasible step cannot meet; anything else (a
        plug-in's bug, which ends its own run only) an ``error`` naming the method."""
        if not isinstance(exc, StepFailure):
            return StepFailure(Status.ERROR, f"{self.who} raised {type(exc).__name__}: {exc}")
        if exc.status == Status.INFEASIBLE and problem.has_rows:  # say which families
            cause = infeasibility_cause(problem)
            if cause:
                return StepFailure(exc.status, f"{exc.message}: {cause}")
        elif (exc.status in (Status.INFEASIBLE, Status.NO_EQUILIBRIUM)
              and self.families is not None and problem.q is not None):  # fmt: skip
            # A box-only step: which of the box's families the task cannot meet.
            cause = box_cause(problem, self.families(problem.q, problem.qd))
            if cause:
                return StepFailure(exc.status, f"{exc.message}: {cause}")
        return exc

    def checked_multipliers(self, sol: StepSolution) -> np.ndarray | None:
        """The solution's multipliers as an array of the run's k_mult (converted now, after the
        clock: a conversion of the backend's duals is not its solve), or None."""
        try:
            mult = sol.multiplier_values()
        except Exception:  # a plug-in's converter failed: its multipliers are recovered
            return None
        ok = type(mult) is np.ndarray and mult.dtype == _F64 and mult.shape == (self.k_mult,)
        return mult if ok else None

    def row_failure(self, problem: StepProblem, qdd: np.ndarray) -> StepFailure | None:
        """The failure of a θ̈ that leaves the step's rows or bounds when the step has no
        solution (an LP says why; None: θ̈ meets them, or the step is feasible)."""
        try:
            cause = unmet_infeasible_step(problem, qdd, self.f)
        except ValueError as exc:  # the method changed its problem's rows
            return StepFailure(Status.ERROR, f"{self.who}: {exc}")
        if cause:
            return StepFailure(
                Status.INFEASIBLE, f"{self.who}: the step's QP has no solution: {cause}"
            )
        return None


def _floats(values) -> np.ndarray:
    """`values` as a C-contiguous float64 array (the one type the compiled check takes)."""
    return np.ascontiguousarray(values, dtype=float)


_EMPTY = np.empty(0)


def unmet_infeasible_step(problem, qdd: np.ndarray, f=None) -> str:
    """Why a step with rows has no solution, when the method's θ̈ leaves its constraints.

    A method that cannot report infeasibility itself (a network flowing towards an
    equilibrium that does not exist) still returns some θ̈; when that θ̈ leaves the rows or
    bounds, LP checks tell a transient (the QP is feasible: "") from an infeasible step.

    Args:
        problem: The step's problem (with rows).
        qdd: The method's θ̈ [rad/s²].
        f: The loop's formulas (`simulation.formulas` or its compiled `kernels`: a check
            costs ~2 µs compiled; as numpy calls it cost ~30 µs per step); default: Python.

    Returns:
        The cause (`infeasibility_cause`), or "" when θ̈ meets the constraints or the QP is
        feasible.
    """
    if f is None:
        f = formulas
    p = problem.rows.shape[0]
    lower = np.full(p, -np.inf) if problem.rows_lower is None else _floats(problem.rows_lower)
    upper = np.full(p, np.inf) if problem.rows_upper is None else _floats(problem.rows_upper)
    box = problem.lower is not None
    rows, qdd = _floats(problem.rows), _floats(qdd)
    box_lo = _floats(problem.lower) if box else _EMPTY
    box_hi = _floats(problem.upper) if box else _EMPTY
    n = qdd.shape[0]
    # The compiled check reads without bounds checks: shapes first (a method may have
    # changed its problem's arrays).
    if (rows.ndim != 2 or rows.shape[1] != n or lower.shape != (p,) or upper.shape != (p,)
            or (box and (box_lo.shape != (n,) or box_hi.shape != (n,)))):  # fmt: skip
        raise ValueError(
            f"the step's rows {rows.shape}, their bounds {lower.shape} and {upper.shape} and "
            f"the box {box_lo.shape} do not fit θ̈ of {n} joints"
        )
    out = f.outside(rows, qdd, lower, upper, box_lo, box_hi, ROW_CHECK_RTOL)
    return infeasibility_cause(problem) if out else ""
