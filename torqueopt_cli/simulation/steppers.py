"""Steppers: one control step k of the loop, on the Python path or compiled.

Each stepper's ``step(k)`` commits step k (records, method state, X[k + 1]) and
returns True, returns False when this step must be run by the Python stepper
(nothing committed), or raises `Stop` when the run ends at this step.

* `PythonStepper`: the reference, for every method, task and integrator: the
  robot terms from Pinocchio, the step problem from `formulas`, the method's
  `solve`, the records and the update.
* `HybridStepper`: the same step with the compiled formulas (rank check and
  assembly, records and Euler update) around the method's Python `solve`.
* `CompiledStepper`: the Pinocchio pass from Python and one kernel call
  (`kernels.loop_entries(id).fused`; with rk4, its ``rk4`` per stage) running the
  method's compiled kernel; it owns the hand-over of the method's state.

Every stepper measures a step's solve time over the same span, `SOLVE_SPAN`: from
the robot terms at the step's state (the Pinocchio pass done) to the method's θ̈
(rank check, assembly of the step's QP and the method's solve, with whatever call
overhead the loop has between them); the records and the state update are outside it.
A method's own `StepSolution.solve_time_ns` is not used.
"""

from __future__ import annotations

import functools
import time
import warnings

import numpy as np

from torqueopt_cli.core.limits import (
    ROW_CHECK_RTOL,
    VIABILITY_POSITION,
    clash_message,
    resolve_viability,
)
from torqueopt_cli.core.robots import Robot
from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods import Method, StepProblem
from torqueopt_cli.methods.base import CompiledStep
from torqueopt_cli.simulation import formulas
from torqueopt_cli.simulation.formulas import NONFINITE_QDD, NONFINITE_STATE, OUTSIDE
from torqueopt_cli.simulation.gate import Gate, nonfinite_failure
from torqueopt_cli.simulation.records import Recorder, orientation_error
from torqueopt_cli.simulation.setup import LoopData

_clock = time.perf_counter_ns
#: What a step's solve time measures (the summary's solve-time columns, `bench`'s
#: assembly + solve parts).
SOLVE_SPAN = "robot terms ready → θ̈ returned (rank check, assembly, method)"


class Stop(Exception):  # noqa: N818 - a control-flow signal of the loop, not an error
    """The run ends at this step.

    Attributes:
        status, message: As `StepFailure`'s.
        time: Simulated time of the failure in [s].
        last: Index of the last step whose records are results (−1: none).
    """

    def __init__(self, status: str, message: str, time: float, last: int):
        super().__init__(f"{status}: {message}")
        self.status, self.message, self.time, self.last = status, message, time, last


def stop_of(exc: Exception, time: float, last: int) -> Stop:
    """The `Stop` of a step that raised: a `StepFailure` keeps its status; anything else is
    the loop's own ``error`` (a method's exceptions reach here as StepFailure, see `gate`)."""
    if isinstance(exc, StepFailure):
        return Stop(exc.status, exc.message, time, last)
    return Stop(Status.ERROR, f"{type(exc).__name__}: {exc}", time, last)


def diverged(code: int, k: int, data: LoopData) -> Stop:
    """The `Stop` of step k whose θ̈ (`NONFINITE_QDD`) or next state is not finite."""
    if code == NONFINITE_QDD:
        return Stop(
            Status.DIVERGED, "method returned non-finite accelerations", data.t_list[k], k - 1
        )
    return Stop(Status.DIVERGED, "joint state became non-finite", data.t_list[k + 1], k)


def check_rank(jacobian: np.ndarray, rcond2: float, threshold: float, f=formulas) -> None:
    """`StepFailure(Status.SINGULAR)` when σ_min/σ_max of J is below `threshold` (= √rcond2).

    Args:
        f: Where the formulas come from: `formulas` (Python) or `kernels` (compiled).
    """
    ok, ratio = f.rank_ratio(jacobian, rcond2)
    if not ok:
        raise StepFailure(
            Status.SINGULAR, f"Jacobian σ_min/σ_max = {ratio:.2e} below the threshold {threshold:g}"
        )


def with_rows(problem: StepProblem, data: LoopData) -> StepProblem:
    """`problem` with the run's torque rows τ⁻ ≤ Hθ̈ + b ≤ τ⁺ when the method is given them,
    and the cost of the run's criterion when the method follows another than the paper's."""
    if data.criterion is not None:
        data.criterion.apply(problem)
    if data.rows:
        problem.rows, problem.rows_lower, problem.rows_upper = data.physical.torque_rows(
            problem.inertia, problem.bias
        )
    return problem


def box_families(q: np.ndarray, qd: np.ndarray, data: LoopData) -> dict[str, tuple]:
    """Each enforced family's (ξ⁻, ξ⁺) in [rad/s²] at the state (θ, θ̇): the position law (8)
    (or the viability law's families) and the physical limits, as `formulas.assemble` unifies
    them."""
    e = data.edges
    families: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if data.physical.viability is not None:
        families.update(data.physical.viability.rows(q, qd))
    elif data.use_limits:
        families["position law (8)"] = (e[0] - data.mu * q, e[1] - data.mu * q)
    families.update(data.physical.bound_rows(q, qd))
    return families


def bounds_clash(x: np.ndarray, data: LoopData) -> StepFailure:
    """`StepFailure(Status.INFEASIBLE)` naming the families whose bounds contradict at x.

    Called when the assembly found ξ⁻ > ξ⁺ for some joint (`formulas.assemble`).
    """
    families = box_families(x[: data.n], x[data.n :], data)
    lo = np.max([v[0] for v in families.values()], axis=0)
    hi = np.min([v[1] for v in families.values()], axis=0)
    if data.physical.viability is not None:  # as `formulas.assemble`: rounding is no clash
        lo, hi = resolve_viability(lo, hi, families[VIABILITY_POSITION][1])
    j = int(np.flatnonzero(lo > hi)[0])
    return StepFailure(
        Status.INFEASIBLE,
        clash_message(j, {k: float(v[0][j]) for k, v in families.items()},
                      {k: float(v[1][j]) for k, v in families.items()}),
    )  # fmt: skip


def unreachable(k: int, data: LoopData) -> StepFailure:
    """The failure of step k whose desired point is beyond the robot's reach."""
    return StepFailure(
        Status.UNREACHABLE,
        f"desired point is {data.distance[k]:.4f} m from the base, beyond the reach "
        f"{data.reach:.4f} m",
    )


def compiled_loop_off(exc: Exception, who: str = "") -> None:
    """Say (once per process and reason) that a run goes on without the compiled loop.

    Args:
        exc: Why.
        who: The method whose kernel could not be had (empty: the loop's own kernels).
    """
    key = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    if key not in COMPILED_OFF:
        COMPILED_OFF.add(key)
        for_who = f" for {who}" if who else ""
        warnings.warn(
            f"compiled loop unavailable{for_who} ({key}); the steps run on the Python path",
            RuntimeWarning,
            stacklevel=4,
        )


COMPILED_OFF: set[str] = set()


class PythonStepper:
    """The reference step (any method, task and integrator).

    Args:
        robot: The robot.
        method: The method (reset).
        data: The run's loop data.
        rec: The run's records.
        profile: Optional (N, 5) int64 stamps (see `simulate`).
    """

    loop = "python"

    def __init__(self, robot: Robot, method: Method, data: LoopData, rec: Recorder, profile,
                 who: str = "method", f=formulas):  # fmt: skip
        # The loop's formulas: run as Python (`formulas`) or, when numba is there and the
        # run may use it, compiled from the same source (`kernels`): tiny numpy operations
        # from Python cost several µs each.
        self.f = f
        self.robot_terms = robot.terms
        # The method's solve through the gate: a checked (θ̈, ns, iterations, residual, state).
        self.solve = Gate(method, data.n, rec.k_state, who, f, rec.k_mult)
        if data.bounded:  # an infeasible box-only step then says which families bind
            self.solve.families = functools.partial(box_families, data=data)
        self.data, self.rec, self.profile = data, rec, profile
        n, m = data.n, data.m
        self._no_err = np.zeros(m)
        self._scratch = np.empty(n)  # ξ± of an unbounded problem: never written
        if not data.euler:
            self.XS, self.ACC = np.empty((4, 2 * n)), np.empty((4, n))

    def problem(self, x, terms, ts, elapsed, pd, vd, ad) -> StepProblem:
        """The QP of state x = [θ; θ̇] from its robot terms (fresh arrays: a method may keep
        them; θ and θ̇ are views of x, which must not change afterwards)."""
        d = self.data
        if d.use_feedback:
            if d.m == 6:
                err = np.concatenate([pd[:3] - terms.position[:3],
                                      orientation_error(d.rot0, terms.rotation)])  # fmt: skip
            else:
                err = pd - terms.position
        else:
            err = self._no_err
        rdd = np.empty(d.m)
        if d.bounded:
            lo, hi = np.empty(d.n), np.empty(d.n)
            if not self.f.assemble(x, terms.jacobian, terms.jdot_qd, err, vd, ad, d.edges,
                                   d.scalars, rdd, lo, hi):  # fmt: skip
                raise bounds_clash(x, d)
        else:
            lo = hi = None
            s = self._scratch
            self.f.assemble(x, terms.jacobian, terms.jdot_qd, err, vd, ad, d.edges, d.scalars,
                            rdd, s, s)  # fmt: skip
        return with_rows(
            StepProblem(terms.inertia, terms.bias, terms.jacobian, rdd, lo, hi, ts, elapsed,
                        x[: d.n], x[d.n :]), d,
        )  # fmt: skip

    def _solve_timed(self, k: int, prob: StepProblem, t0: int):
        """The checked solution of step k and the clock when `solve` returned (profile
        stamps: `t0` after the robot terms, then after assembly, after the solve)."""
        prof = self.profile
        if prof is not None:
            prof[k, 2] = _clock()
        sol = self.solve(prob, True)
        t1 = self.solve.t_solved  # when solve returned (the gate's checks not timed)
        if prof is not None:
            prof[k, 1], prof[k, 3] = t0, t1
        return sol, t1

    def _solved(self, k: int, x: np.ndarray):
        """Step k's robot terms at the state x, its rank check and problem, and the method's
        checked solution: (terms, solution, t0, t1) with the clock after the terms and when
        `solve` returned; any failure ends the run (`Stop`)."""
        d, n = self.data, self.data.n
        try:
            if k == d.k_unreachable:
                raise unreachable(k, d)
            terms = self.robot_terms(x[:n], x[n:], False)
            t0 = _clock()
            if d.rcond2:
                check_rank(terms.jacobian, d.rcond2, d.threshold, self.f)
            prob = self.problem(x, terms, d.t_list[k], 0.0 if k == 0 else d.dt, d.pos_d[k],
                                d.vel_d[k], d.acc_d[k])  # fmt: skip
            sol, t1 = self._solve_timed(k, prob, t0)
        except Exception as exc:  # ends this run only
            raise stop_of(exc, d.t_list[k], k - 1) from None
        return terms, sol, t0, t1

    def step(self, k: int) -> bool:
        d, rec, prof = self.data, self.rec, self.profile
        if prof is not None:
            prof[k, 0] = _clock()
        xk = rec.X[k]
        # Views of the Pinocchio data, stored below before the next call.
        terms, sol, t0, t1 = self._solved(k, xk)
        qdd = sol[0]
        rec.store(k, terms, qdd)
        rec.diagnostics(k, sol, t1 - t0)
        if self.solve.multipliers is not None:  # only when the run records them
            rec.multipliers_row(k, self.solve.multipliers)
        if d.euler or k == d.steps:
            code = self.f.euler_advance(k, rec.X, qdd, d.dt)  # at the last step: θ̈ checked
        elif not self.f.finite(qdd):
            code = NONFINITE_QDD
        else:
            code = self._rk4(k, xk, qdd)
        if prof is not None:
            prof[k, 4] = _clock()
        if code:
            raise diverged(code, k, d)
        return True

    def _rk4(self, k: int, xk: np.ndarray, qdd: np.ndarray) -> int:
        """Classical RK4 from step k; stages 2–4 evaluate the method without committing."""
        d = self.data
        XS, ACC, h, n = self.XS, self.ACC, d.dt, d.n
        XS[0], ACC[0] = xk, qdd
        t_mid = d.t_list[k] + 0.5 * h
        for s in (1, 2, 3):
            self.f.rk4_stage_state(s - 1, XS, ACC, h)
            row, half, frac = formulas.rk4_stage_row(s, k)
            pos, vel, acc = d.mid if half else (d.pos_d, d.vel_d, d.acc_d)
            xs = XS[s]
            try:
                terms = self.robot_terms(xs[:n], xs[n:], False)
                prob = self.problem(xs.copy(), terms, t_mid if half else d.t_list[k + 1], frac * h,
                                    pos[row], vel[row], acc[row])  # fmt: skip
                out = self.solve(prob, False)[0]  # checked: finite θ̈ of the right shape
            except Exception as exc:  # step k's records stand; the run ends here
                raise stop_of(exc, d.t_list[k], k) from None
            ACC[s] = out
        return 0 if self.f.rk4_combine(XS, ACC, h, self.rec.X[k + 1]) else NONFINITE_STATE


class HybridStepper(PythonStepper):
    """Compiled rank check, assembly, records and ZOH update around the method's `solve`.

    For a position task with the ZOH update (``integrator = "euler"``: θ̈ held over dt). A
    kernel that fails to run turns the stepper off (`off`): the run goes on with the Python
    stepper.
    """

    loop = "hybrid"

    def __init__(self, robot, method, data, rec, profile, kernels, who: str = "method"):
        super().__init__(robot, method, data, rec, profile, who, kernels)
        self.k = kernels
        self.off = False
        self.steps = 0  # steps it committed with its kernels
        # The torque rows' τmax (none: empty, and `commit` checks no rows).
        self.tmax = np.ascontiguousarray(data.physical.torque if data.rows else (), dtype=float)
        self._none = np.empty(0)
        #: A built-in method's solve, called without the gate's layer (the gate's built-in
        #: branch inline: `gate.Gate.__call__`); None: a plug-in, through the gate.
        self._trusted = None if self.solve.guard else self.solve.solve
        self._k_state, self._k_mult = rec.k_state, rec.k_mult

    def step(self, k: int) -> bool:
        d, rec, prof = self.data, self.rec, self.profile
        if prof is not None:
            prof[k, 0] = _clock()
        X, n = rec.X, d.n
        xk = X[k]
        q, qd = xk[:n], xk[n:]
        gate = self.solve
        try:
            if k == d.k_unreachable:
                raise unreachable(k, d)
            terms = self.robot_terms(q, qd, False)
            t0 = _clock()
            assembled = self._assembled(k, terms, q, qd)
            if assembled is None:  # its kernel failed: the Python stepper from now
                return False
            prob, rlo, rhi, box_lo, box_hi = assembled
            if prof is not None:
                prof[k, 1], prof[k, 2] = t0, _clock()
            # θ̈'s finiteness and the rows are checked by the update kernel (below), not twice.
            trusted = self._trusted
            if trusted is not None:  # a built-in method: its solution is not checked
                try:
                    sol = trusted(prob, True)
                except Exception as exc:
                    raise gate.failure(exc, prob) from None
                t1 = _clock()  # when solve returned
                qdd, iterations, residual = sol.qdd, sol.iterations, sol.residual
                state = sol.state if self._k_state else None
                mult = sol.multipliers if self._k_mult else None
                if mult is not None and type(mult) is not tuple:  # not a backend's raw duals
                    mult = gate.checked_multipliers(sol)
            else:
                qdd, _, iterations, residual, state = gate(prob, True, False, False)
                t1 = gate.t_solved  # when solve returned (the gate's checks not timed)
                mult = gate.multipliers
        except Exception as exc:  # ends this run only
            raise stop_of(exc, d.t_list[k], k - 1) from None
        if prof is not None:
            prof[k, 3] = t1
        try:
            code = self._commit(k, terms, qdd, rlo, rhi, box_lo, box_hi, t1 - t0, iterations,
                                residual)  # fmt: skip
            if code == OUTSIDE:  # θ̈ leaves the rows: an infeasible step (an LP says), or not
                failure = gate.row_failure(prob, qdd)
                if failure is not None:
                    raise stop_of(failure, d.t_list[k], k - 1)
                code = self._commit(k, terms, qdd, self._none, self._none, box_lo, box_hi,
                                    t1 - t0, iterations, residual)  # fmt: skip
        except Stop:
            raise
        except Exception as exc:  # the method has committed: this step's update in Python
            compiled_loop_off(exc)
            self.off = True
            failure = gate.row_failure(prob, qdd) if prob.has_rows else None
            if failure is not None:
                raise stop_of(failure, d.t_list[k], k - 1) from None
            code = formulas.euler_advance(k, X, qdd, d.dt)
            if code != NONFINITE_QDD:
                rec.store(k, terms, qdd)
                rec.diagnostics(k, (qdd, 0, iterations, residual, None), t1 - t0)
        if code == NONFINITE_QDD:  # the gate's failure: the method's fault or a divergence
            raise stop_of(nonfinite_failure(qdd, prob, gate.who), d.t_list[k], k - 1) from None
        if state is not None and rec.state is not None:
            rec.state[k, : len(state)] = state
        if mult is not None:  # only when the run records them
            rec.multipliers_row(k, mult)
        if prof is not None:
            prof[k, 4] = _clock()
        self.steps += not self.off
        if code:
            raise diverged(code, k, d)
        return True

    def _assembled(self, k: int, terms, q: np.ndarray, qd: np.ndarray):
        """Step k's problem by the compiled assembly (with the torque rows' bounds τ± − b in
        the same call), and the loop's own rows' bounds and box for the update's check:
        (problem, rlo, rhi, box_lo, box_hi); None when the kernel fails (the stepper is off).
        q, qd: views of X[k] (the problem's θ, θ̇).

        Raises:
            StepFailure: A singular Jacobian or contradicting bounds.
        """
        d, kern, X, n = self.data, self.k, self.rec.X, self.data.n
        J = terms.jacobian
        # Fresh arrays each step: a method may keep its problem's arrays.
        rdd, lo, hi = np.empty(d.m), np.empty(n), np.empty(n)
        try:
            if d.rows:
                rlo, rhi = np.empty(n), np.empty(n)
                ok = kern.prepare_rows(k, X, J, terms.jdot_qd, terms.position, d.path, d.edges,
                                       d.scalars, self.tmax, terms.bias, rdd, lo, hi, rlo,
                                       rhi)  # fmt: skip
            else:
                rlo = rhi = self._none
                ok = kern.prepare(k, X, J, terms.jdot_qd, terms.position, d.path, d.edges,
                                  d.scalars, rdd, lo, hi)  # fmt: skip
        except Exception as exc:  # a kernel that fails to compile or run
            compiled_loop_off(exc)
            self.off = True
            return None
        if not ok:  # a singular Jacobian (raised with its ratio), else the bounds clash
            if d.rcond2:
                check_rank(J, d.rcond2, d.threshold)
            raise bounds_clash(X[k], d)
        if d.bounded:
            box_lo, box_hi = lo, hi
        else:
            box_lo = box_hi = self._none
            lo = hi = None
        prob = StepProblem(terms.inertia, terms.bias, J, rdd, lo, hi, d.t_list[k],
                           0.0 if k == 0 else d.dt, q, qd)  # fmt: skip
        if d.rows:  # rows = H (`with_rows`), their bounds computed above
            prob.rows, prob.rows_lower, prob.rows_upper = terms.inertia, rlo, rhi
        if d.criterion is not None:
            d.criterion.apply(prob)
        return prob, rlo, rhi, box_lo, box_hi

    def _commit(self, k, terms, qdd, rlo, rhi, box_lo, box_hi, solve_ns, iterations, residual):
        """`kernels.commit` of step k, with rows after the check of θ̈ against the rows rlo ≤
        Hθ̈ ≤ rhi and the box (`kernels.commit_rows`; rlo empty: no rows, no check)."""
        rec, d, kern = self.rec, self.data, self.k
        if rlo.shape[0]:
            return kern.commit_rows(k, rec.X, terms.inertia.T, terms.bias, terms.jacobian,
                                    terms.jdot_qd, terms.position, qdd, d.dt, rlo, rhi, box_lo,
                                    box_hi, ROW_CHECK_RTOL, rec.QDD, rec.HH, rec.BB, rec.JJ,
                                    rec.JD, rec.POS, solve_ns, iterations, residual, rec.SOLVE,
                                    rec.ITERS, rec.RESID)  # fmt: skip
        return kern.commit(k, rec.X, terms.inertia.T, terms.bias, terms.jacobian, terms.jdot_qd,
                           terms.position, qdd, d.dt, rec.QDD, rec.HH, rec.BB, rec.JJ, rec.JD,
                           rec.POS, solve_ns, iterations, residual, rec.SOLVE, rec.ITERS,
                           rec.RESID)  # fmt: skip


class CompiledStepper:
    """The Pinocchio pass from Python, then the rest of the step in one kernel call.

    Steps the kernel does not accept (the first step, an unreachable point, a singular
    Jacobian, the method's own fallback, a non-finite value) return False: the method
    gets its state back (`CompiledStep.store`) and the Python stepper runs the step.

    Args:
        robot, data, rec, profile: As `PythonStepper`'s.
        compiled: The method's `CompiledStep`.
        kernels: The `kernels` module.
    """

    loop = "compiled"

    def __init__(self, robot: Robot, data: LoopData, rec: Recorder, profile,
                 compiled: CompiledStep, kernels, who: str = "method"):  # fmt: skip
        self.data, self.rec, self.profile, self.c, self.who = data, rec, profile, compiled, who
        self.robot_data, self.pinocchio_pass = robot.data, robot.pinocchio_pass
        by_id = isinstance(compiled.kernel, int | np.integer)
        entries = kernels.loop_entries(int(compiled.kernel)) if by_id else None
        self.fused = entries.fused if by_id else kernels.fused_step_any
        self.stage = entries.rk4 if by_id else kernels.rk4_stage_any
        self.kernel = int(compiled.kernel) if by_id else compiled.kernel
        if not data.euler:
            n = data.n
            self.XS, self.ACC = np.empty((4, 2 * n)), np.empty((4, n))
            self.CS, self.CI = np.empty_like(compiled.state), np.empty_like(compiled.istate)
        # τmax of the torque rows for a kernel that takes them (`CompiledStep.rows`), else none.
        rows = compiled.rows and data.rows
        self.tmax = np.ascontiguousarray(data.physical.torque if rows else (), dtype=float)
        self.stamps = np.zeros(2, dtype=np.int64)  # the kernel's: after assembly, after method
        self.shared_clock = kernels.SHARED_CLOCK
        self.pending = 0  # compiled steps not yet handed back to the method
        self.loaded = False
        self.off = False
        self.steps = 0  # compiled steps handed back

    def hand_back(self, k: int = -1) -> None:
        """Give the method its state after the compiled steps since the last `load`.

        Raises:
            Stop: The plug-in's `store` raised (its run ends; step k's time).
        """
        try:
            self.c.store(self.pending)
        except Exception as exc:  # a plug-in's bug costs its own row
            t = self.data.t_list[min(max(k, 0), self.data.steps)]
            raise Stop(Status.ERROR, f"{self.who}: CompiledStep.store raised "
                       f"{type(exc).__name__}: {exc}", t, k - 1) from None  # fmt: skip
        self.steps += self.pending
        self.pending, self.loaded = 0, False

    def step(self, k: int) -> bool:
        d, rec, prof, c = self.data, self.rec, self.profile, self.c
        if not k or k == d.k_unreachable:
            if self.loaded:
                self.hand_back(k)
            return False
        if prof is not None:
            prof[k, 0] = _clock()
        if not self.loaded:
            try:
                c.load()
            except Exception as exc:  # a plug-in's bug costs its own row
                why = f"{self.who}: CompiledStep.load raised {type(exc).__name__}: {exc}"
                raise Stop(Status.ERROR, why, d.t_list[k], k - 1) from None
            self.loaded = True
        n, X = d.n, rec.X
        xk = X[k]
        oMf, jac, acc = self.pinocchio_pass(xk[:n], xk[n:])
        H, nle = self.robot_data.M.T, self.robot_data.nle
        t0 = _clock()
        try:
            if d.euler:
                code = self.fused(
                    self.kernel, k, X, H, nle, jac, acc.linear, oMf.translation, d.path, d.edges,
                    d.scalars, self.tmax, c.params, c.state, c.istate, rec.QDD, rec.HH, rec.BB,
                    rec.JJ, rec.JD, rec.POS, rec.STATE, rec.ITERS, rec.RESID, self.stamps,
                )  # fmt: skip
                t1 = _clock()
            else:
                code, t1 = self._rk4(k, X, H, nle, jac, acc, oMf, t0)
        except Exception as exc:  # a kernel that fails to compile or run
            compiled_loop_off(exc)
            code, t1 = 1, _clock()
            self.off = True
        if code:
            self.hand_back(k)
            return False
        if self.shared_clock:  # θ̈ ready inside the kernel
            assembled, solved = int(self.stamps[0]), int(self.stamps[1])
        else:  # the whole kernel call, timed from here
            assembled = solved = t1
        rec.SOLVE[k] = solved - t0
        if prof is not None:
            prof[k, 1], prof[k, 2], prof[k, 3], prof[k, 4] = t0, assembled, solved, t1
        self.pending += 1
        return True

    def _rk4(self, k, X, H, nle, jac, acc, oMf, t0):
        """The four stages of step k (one at the last step), each a Pinocchio pass and a call."""
        d, rec, c, n = self.data, self.rec, self.c, self.data.n
        t1 = t0
        code = 0
        for s in range(4 if k < d.steps else 1):
            if s:
                xs = self.XS[s]
                oMf, jac, acc = self.pinocchio_pass(xs[:n], xs[n:])
            code = self.stage(
                self.kernel, s, k, X, self.XS, H, nle, jac, acc.linear, oMf.translation, d.path,
                d.mid_path, d.edges, d.scalars, c.params, c.state, c.istate, self.ACC, self.CS,
                self.CI, rec.QDD, rec.HH, rec.BB, rec.JJ, rec.JD, rec.POS, rec.STATE, rec.ITERS,
                rec.RESID, self.stamps,
            )  # fmt: skip
            if not s:
                t1 = _clock()  # the committed evaluation: the step's solve time
            if code:
                break
        return code, t1
