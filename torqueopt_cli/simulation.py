"""The closed loop: robot + trajectory + method, stepped at a fixed control period.

At each control instant t_k the robot terms are computed once, the step's QP
(SPEC §1) is assembled and handed to the method, and the state is integrated
to t_{k+1}. A `StepFailure` (or a non-finite value) ends the run with a
status and the time it happened; what was computed up to then is kept.
"""

from __future__ import annotations

import math
import numbers
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from .config import FeedbackConfig, JointLimitsConfig
from .exceptions import ConfigError, StepFailure
from .methods import Method, StepProblem, StepSolution
from .robots import Robot
from .trajectories import Trajectory


@dataclass
class RunRecord:
    """Per-step records of one run (arrays of length `steps + 1`, truncated on failure).

    Attributes:
        t: Times in [s].
        q, qd, qdd: Joint positions [rad], velocities [rad/s], accelerations [rad/s²].
        tau: Joint torques τ = Hθ̈ + b in [N·m].
        inertia: H at each step, (len, n, n).
        desired: Desired task position [m], (len, m).
        position_error: Desired minus actual task position [m] (and [rad]), (len, m).
        acceleration_error: Desired minus actual task acceleration [m/s²], (len, m).
        lower, upper: ξ± at each step [rad/s²] (NaN when limits are off).
        solve_time_ns, iterations, residual: The method's per-step diagnostics.
        state: Method state (e.g. dual variables u), (len, k), or None.
        status: ``ok`` or the failure status; `failure_time`, `message` describe it.
        wall_time: Wall-clock time of the whole loop in [s].
        compiled_steps: Steps run by the compiled loop (`compiled_loop`); the rest
            ran on the Python path.
        loop: ``"compiled"`` (method kernel + `compiled_loop.fused_step`), ``"hybrid"``
            (compiled assembly and update around the method's Python `solve`) or
            ``"python"``.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    inertia: np.ndarray
    desired: np.ndarray
    position_error: np.ndarray
    acceleration_error: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    solve_time_ns: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    state: np.ndarray | None
    dt: float
    status: str = "ok"
    failure_time: float = float("nan")
    message: str = ""
    wall_time: float = 0.0
    compiled_steps: int = 0
    loop: str = "python"

    @property
    def steps(self) -> int:
        """Number of completed control steps."""
        return max(len(self.t) - 1, 0)


#: Bytes per time-series value while it is written (`results.write_csv`): the frame's float
#: (8 B), the value as a Python float in the writer's column lists (32 B) and its text (up to
#: 24 characters, ~18 on average) in the CSV text and its copies; measured 65–70 B.
TIMESERIES_BYTES_PER_VALUE = 80


@dataclass(frozen=True)
class RunSize:
    """What sets the memory one run takes (see `bytes`).

    Attributes:
        n: Joints.
        m: Task coordinates.
        state: Recorded method state per step (`Method.state_size`).
        steps: Control steps (the records have ``steps + 1`` rows).
        rk4: The rk4 integrator (the path at the half steps is kept too).
        limits: Joint limits on (ξ± columns in the time series).
    """

    n: int
    m: int
    state: int
    steps: int
    rk4: bool = False
    limits: bool = True

    def floats_per_step(self) -> int:
        """8-byte values per record row that `simulate` and the metrics hold at their peak.

        Counted from `simulate`: every array of length steps + 1 it allocates, live until
        the metrics are computed (the records are views of them).
        """
        n, m, pose = self.n, self.m, self.m == 6
        loop = (
            1  # t
            + 4  # t as a Python list: a float object and its slot (32 B)
            + 3 * m  # desired position, velocity, acceleration
            + (9 if pose else 0)  # a pose task: their 3-column form, while padded to 6
            + 3 * n  # the state X = [θ; θ̇] and θ̈
            + n * n
            + n  # H, b
            + m * n
            + 2 * m  # J, J̇θ̇, task position
            + 9  # pose: the tip rotations; position: the path stacked for the compiled loop
            + 3  # solve time, iterations, residual
            + self.state
            + 1  # distance of the desired point from the base
        )
        if self.rk4:
            loop += 3 * m + 9  # the path at the half steps (and its other form)
        # Derived in bulk: τ, Jθ̈ + J̇θ̇, position and acceleration errors, ξ± (and one
        # temporary), then the metrics' temporaries (limit excess and margin, error norms).
        derived = 3 * n + 3 * m + 2 * n + 2
        return loop + derived

    def timeseries_columns(self) -> int:
        """Columns of the run's time series (`results.timeseries_frame`)."""
        limits = 2 * self.n if self.limits else 0
        return 1 + 4 * self.n + 3 * self.m + limits + 3 + self.state

    def bytes(self, timeseries: bool = False) -> int:
        """Estimated peak memory of the run's records in [B] (an upper estimate, ~10 % over).

        Args:
            timeseries: The time series is written as CSV (`TIMESERIES_BYTES_PER_VALUE`).
        """
        rows = self.steps + 1
        total = 8 * self.floats_per_step() * rows
        if timeseries:
            total += TIMESERIES_BYTES_PER_VALUE * self.timeseries_columns() * rows
        return total


def failed_record(n: int, m: int, dt: float, status: str, message: str) -> RunRecord:
    """The record of a run that failed before its first step (n joints, m task rows)."""

    def empty(*shape):
        return np.zeros((0, *shape))

    return RunRecord(
        t=empty(), q=empty(n), qd=empty(n), qdd=empty(n), tau=empty(n), inertia=empty(n, n),
        desired=empty(m), position_error=empty(m), acceleration_error=empty(m), lower=empty(n),
        upper=empty(n), solve_time_ns=np.zeros(0, dtype=np.int64),
        iterations=np.zeros(0, dtype=np.int64), residual=empty(), state=None, dt=dt,
        status=status, failure_time=0.0, message=message,
    )  # fmt: skip


def acceleration_bounds(
    q: np.ndarray, lower: np.ndarray, upper: np.ndarray, limits: JointLimitsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Joint-acceleration bounds (8): ξ⁻ = μ(ηθ⁻ − θ), ξ⁺ = μ(ηθ⁺ − θ).

    With ``reference = "midpoint"`` the same law is measured from the middle
    of each range: ηθ± becomes c + η(θ± − c), c = (θ⁻ + θ⁺)/2.
    """
    lo, hi = critical_boundaries(lower, upper, limits)
    return bounds_from_edges(q, lo, hi, limits.mu)


def bounds_from_edges(
    q: np.ndarray, lo_edge: np.ndarray, hi_edge: np.ndarray, mu: float
) -> tuple[np.ndarray, np.ndarray]:
    """ξ⁻ = μ(e⁻ − θ), ξ⁺ = μ(e⁺ − θ) from precomputed critical-area edges e± (any shape of θ)."""
    return mu * (lo_edge - q), mu * (hi_edge - q)


def critical_boundaries(
    lower: np.ndarray, upper: np.ndarray, limits: JointLimitsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Inner edges of the critical areas, ηθ⁻ and ηθ⁺ (or their midpoint form) in [rad]."""
    if limits.reference == "midpoint":
        mid = 0.5 * (lower + upper)
        return mid + limits.eta * (lower - mid), mid + limits.eta * (upper - mid)
    return limits.eta * lower, limits.eta * upper


_syevd = lapack.dsyevd
#: A desired point farther than `Robot.reach` + this [m] is 'unreachable'.
REACH_TOLERANCE = 1e-3


def sym3_extreme_eigenvalues(a: list[list[float]]) -> tuple[float, float]:
    """Smallest and largest eigenvalue of a symmetric 3×3 matrix (Smith's closed form).

    Plain floats: a third of the cost of a LAPACK call from Python for a 3×3 problem.
    Absolute accuracy ~1e-10·λ_max (acos loses digits near ±1), far finer than the
    λ_min/λ_max ≥ 1e-6 that `check_rank` tests.
    """
    a00, a01, a02 = a[0]
    a11, a12, a22 = a[1][1], a[1][2], a[2][2]
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    if p2 <= 0.0:  # a multiple of the identity
        return q, q
    p = math.sqrt(p2 / 6.0)
    b00, b11, b22 = (a00 - q) / p, (a11 - q) / p, (a22 - q) / p
    b01, b02, b12 = a01 / p, a02 / p, a12 / p
    det = (
        b00 * (b11 * b22 - b12 * b12)
        - b01 * (b01 * b22 - b12 * b02)
        + b02 * (b01 * b12 - b11 * b02)
    )
    phi = math.acos(min(1.0, max(-1.0, det / 2.0))) / 3.0
    return q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0), q + 2.0 * p * math.cos(phi)


def check_rank(jacobian: np.ndarray, rcond2: float, threshold: float) -> None:
    """`StepFailure("singular")` when σ_min/σ_max of J is below `threshold` (= √rcond2)."""
    gram = jacobian @ jacobian.T
    if gram.shape[0] == 3:
        a = gram.tolist()
        (a00, a01, a02), (_, a11, a12), (_, _, a22) = a
        tr = a00 + a11 + a22
        det = (
            a00 * (a11 * a22 - a12 * a12)
            - a01 * (a01 * a22 - a12 * a02)
            + a02 * (a01 * a12 - a11 * a02)
        )
        # Sufficient test first: λ_max ≤ tr and det ≤ λ_min λ_max² give
        # λ_min/λ_max ≥ det/tr³ (rounding in det is ~1e-16·tr³, far below rcond2·tr³).
        if det >= rcond2 * tr * tr * tr and tr > 0.0:  # NaN fails
            return
        lo, hi = sym3_extreme_eigenvalues(a)
        info = 0
    else:
        w, _, info = _syevd(gram, compute_v=0)
        lo, hi = float(w[0]), float(w[-1])
    if info != 0 or not (lo >= rcond2 * hi) or not hi > 0.0:
        ratio = math.sqrt(max(lo, 0.0) / hi) if hi > 0 else 0.0
        raise StepFailure(
            "singular", f"Jacobian σ_min/σ_max = {ratio:.2e} below the threshold {threshold:g}"
        )


def orientation_error(desired: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """World-frame orientation error log3(R_desired R_actualᵀ) in [rad], shape (3,)."""
    return pin.log3(desired @ actual.T)


class _Task:
    """Task-space error for one robot task (orientation held at `rot0` for a pose task)."""

    def __init__(self, robot: Robot, rot0: np.ndarray):
        self.pose = robot.m == 6
        self.rot0 = rot0

    def error(self, desired: np.ndarray, terms) -> np.ndarray:
        if not self.pose:
            return desired - terms.position
        e_rot = orientation_error(self.rot0, terms.rotation)
        return np.concatenate([desired[:3] - terms.position[:3], e_rot])


_F64 = np.dtype(np.float64)
#: What a step's method gives the loop: θ̈, solve time [ns], iterations, residual, state.
Checked = tuple[np.ndarray, int, int, float, "np.ndarray | None"]


def checked_solution(sol: object, problem: StepProblem, n: int, k_state: int, who: str) -> Checked:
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
        raise StepFailure("error", f"{who}: solve returned {_kind(sol)}, not a StepSolution")
    qdd = sol.qdd
    if not (
        type(qdd) is np.ndarray
        and qdd.dtype == _F64
        and qdd.shape == (n,)
        and qdd.flags.c_contiguous
    ):
        qdd = _vector(qdd, (n,), who, "θ̈")
    # The sum of the entries is finite if they are (a plain sum is the cheapest test here);
    # a finite sum that overflows is told apart entry by entry.
    values = qdd.tolist()
    if not math.isfinite(sum(values)) and not all(map(math.isfinite, values)):
        raise _nonfinite(qdd, problem, who)
    ns, iterations, residual = sol.solve_time_ns, sol.iterations, sol.residual
    if type(ns) is not int or not 0 <= ns < 2**63:
        ns = _count(ns, who, "solve_time_ns")
    if type(iterations) is not int or not 0 <= iterations < 2**63:
        iterations = _count(iterations, who, "iterations")
    if type(residual) is not float:
        if isinstance(residual, bool) or not isinstance(residual, numbers.Real):
            raise StepFailure("error", f"{who}: solve returned residual {_kind(residual)}")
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
        raise StepFailure("error", f"{who}: solve returned {what} {_kind(value)}") from None
    if arr.dtype.kind not in "fiu":  # bool, complex, object, text: not real numbers
        raise StepFailure(
            "error",
            f"{who}: solve returned {what} of dtype {arr.dtype} ({type(value).__name__}), "
            "expected float64",
        )
    if shape is not None and arr.shape != shape:
        raise StepFailure(
            "error", f"{who}: solve returned {what} of shape {arr.shape}, expected {shape}"
        )
    if shape is None and (arr.ndim != 1 or arr.shape[0] > longest):
        raise StepFailure(
            "error",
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
            "error", f"{who}: solve returned {what} {_kind(value)}, not a non-negative integer"
        )
    return number


def _nonfinite(qdd: np.ndarray, problem: StepProblem, who: str) -> StepFailure:
    """`error` for non-finite θ̈ from finite problem data (the method's), else `diverged`."""
    data = [problem.inertia, problem.bias, problem.jacobian, problem.rdd]
    if problem.lower is not None:
        data += [problem.lower, problem.upper]
    if all(np.isfinite(np.asarray(x, dtype=float)).all() for x in data):
        j = int(np.flatnonzero(~np.isfinite(qdd))[0])
        return StepFailure(
            "error",
            f"{who}: solve returned non-finite θ̈ ({qdd[j]} for joint {j + 1}) from finite "
            "problem data",
        )
    return StepFailure(
        "diverged",
        "method returned non-finite accelerations (the step's problem data is not finite)",
    )


def kernel_is_its_own(method: Method) -> bool:
    """Whether the method's `compiled_step` is that of its `solve`.

    A subclass that overrides `solve` but inherits `compiled_step` (a plug-in derived
    from the pseudoinverse, say) would have its steps run by its parent's kernel, its own
    `solve` never called: such a method runs without its inherited kernel.
    """
    mro = type(method).__mro__

    def owner(name: str) -> int:
        return next(i for i, cls in enumerate(mro) if name in vars(cls))

    return owner("compiled_step") <= owner("solve")


def _gate(method: Method, n: int, k_state: int, who: str) -> Callable[[StepProblem, bool], Checked]:
    """`method.solve` through `checked_solution`; a method's exception becomes an ``error``."""
    solve = method.solve

    def checked(problem: StepProblem, commit: bool) -> Checked:
        try:
            sol = solve(problem, commit)
        except StepFailure:
            raise
        except Exception as exc:  # a plug-in's bug ends its own run only
            raise StepFailure("error", f"{who} raised {type(exc).__name__}: {exc}") from exc
        return checked_solution(sol, problem, n, k_state, who)

    return checked


def simulate(
    robot: Robot,
    trajectory: Trajectory,
    method: Method,
    *,
    dt: float,
    duration: float,
    q0: np.ndarray,
    qd0: np.ndarray,
    limits: JointLimitsConfig,
    feedback: FeedbackConfig,
    integrator: str = "euler",
    singularity_threshold: float = 1e-3,
    profile: np.ndarray | None = None,
    use_compiled: bool = True,
    label: str | None = None,
) -> RunRecord:
    """Run one method on one trajectory.

    The loop stores only what cannot be recomputed (θ, θ̇, θ̈, H, b, J, J̇θ̇,
    task position); torques, errors and bounds are derived in bulk afterwards.

    Args:
        robot: The robot.
        trajectory: Desired tool-tip path, starting at the tip position of q0.
        method: A fresh method instance (reset here).
        dt: Control period in [s].
        duration: Simulated time in [s].
        q0: Initial joint positions [rad].
        qd0: Initial joint velocities [rad/s].
        limits: Joint-limit bounds of (8), used when `limits.enabled`.
        feedback: Cartesian feedback gains Kp [1/s²], Kd [1/s] (0: off).
        integrator: ``"euler"`` or ``"rk4"`` (the method evaluated at each stage).
        singularity_threshold: σ_min/σ_max of J below which a step fails with
            status ``singular`` (0: no check). Checked for every method, so a QP
            backend is never handed a numerically rank-deficient equality.
        profile: Optional int64 array (steps + 1, 5) filled with perf_counter_ns
            at the start of each step, after the robot terms, after assembly,
            after the solve and after integration (for ``torqueopt bench``; a
            compiled step has one stamp for assembly, solve and integration).
        use_compiled: Run the compiled loop for a position task: when the method
            has a kernel (`Method.compiled_step`), each step is the Pinocchio pass
            from Python plus one kernel call (`compiled_loop`; with rk4, one per
            stage), and its ``solve_time_ns`` is that call's (stage 1's); other
            methods with euler get compiled assembly and update around their
            `solve` ("hybrid"). False: every step on the Python path (the tests
            compare the two).
        label: The method's row label, naming it in failure messages (default: its name).

    Returns:
        The per-step records. Whatever the method does (raises, returns something that
        is not a valid `StepSolution`: see `checked_solution`) ends this run only, with
        status ``error`` and a message naming the method.
    """
    n, m = robot.n, robot.m
    steps = int(round(duration / dt))
    t = np.arange(steps + 1) * dt
    pose = m == 6  # pose task: orientation held at its initial value
    pos_d, vel_d, acc_d = _padded(trajectory.evaluate(t), pose)
    who = f"method {label or method.name!r}"
    setup_failure: tuple[str, str] | None = None
    try:
        method.reset(n, m)
        k_state = method.state_size(n, m)
        if isinstance(k_state, bool) or not isinstance(k_state, numbers.Integral) or k_state < 0:
            raise TypeError(f"state_size returned {k_state!r}, not a non-negative integer")
        k_state = int(k_state)
    except ConfigError:  # settings that do not fit the robot: a config problem
        raise
    except StepFailure as exc:
        setup_failure, k_state = (exc.status, f"{who}: {exc.message}"), 0
    except Exception as exc:  # a plug-in's bug ends its own run only
        setup_failure, k_state = ("error", f"{who}: setup raised {type(exc).__name__}: {exc}"), 0
    N = steps + 1
    # State X[k] = [θ; θ̇] at t_k; the loop works on views of its rows.
    X = np.empty((N, 2 * n))
    X[0, :n], X[0, n:] = q0, qd0
    QDD = np.empty((N, n))
    HH, BB = np.empty((N, n, n)), np.empty((N, n))
    JJ, JD, POS = np.empty((N, m, n)), np.empty((N, m)), np.empty((N, m))
    ROT = np.empty((N, 3, 3)) if pose else None
    SOLVE = np.zeros(N, dtype=np.int64)
    ITERS = np.zeros(N, dtype=np.int64)
    RESID = np.zeros(N)
    state = np.full((N, k_state), np.nan) if k_state else None
    task = _Task(robot, robot.tip_rotation(q0))
    kp, kd = feedback.kp, feedback.kd
    use_feedback = bool(kp or kd)
    use_limits = limits.enabled
    bounded = use_limits and method.uses_bounds
    if use_limits:
        lo_edge, hi_edge = critical_boundaries(robot.lower, robot.upper, limits)
        mu = limits.mu
        # ξ± = μ(e± − θ) = μe± − μθ: the constant part once.
        mu_lo, mu_hi = mu * lo_edge, mu * hi_edge
    clock = time.perf_counter_ns
    solve = _gate(method, n, k_state, who)
    # The desired path leaving the reach sphere is 'unreachable' at its first such step.
    distance = np.linalg.norm(pos_d[:, :3] - robot.base_point, axis=1)
    k_unreachable = -1
    if distance.max() > robot.sampled_reach():  # only then is the exact reach needed
        outside = np.flatnonzero(distance > robot.reach + REACH_TOLERANCE)
        k_unreachable = int(outside[0]) if outside.size else -1
    rcond2 = singularity_threshold**2  # compared with λ_min/λ_max of J Jᵀ
    euler = integrator == "euler"
    if euler:
        # X[k+1] = Φ X[k] + Γ θ̈: θ ← θ + dt θ̇ + ½dt² θ̈, θ̇ ← θ̇ + dt θ̈ (two matvecs).
        eye, zero = np.eye(n), np.zeros((n, n))
        PHI = np.block([[eye, dt * eye], [zero, eye]])
        GAM = np.vstack([(0.5 * dt * dt) * eye, dt * eye])
    else:
        mid = _padded(trajectory.evaluate(t[:-1] + 0.5 * dt), pose)
        stage_data = (mid, (pos_d, vel_d, acc_d))

    def assemble(q, qd, ts, terms, elapsed, pd, vd, ad):
        """The step's QP from the robot terms (also used by the rk4 stages)."""
        rdd = ad - terms.jdot_qd
        if use_feedback:
            rdd = rdd + kp * task.error(pd, terms) + kd * (vd - terms.jacobian @ qd)
        if bounded:
            mq = mu * q
            return StepProblem(
                terms.inertia, terms.bias, terms.jacobian, rdd, mu_lo - mq, mu_hi - mq, ts, elapsed
            )
        return StepProblem(terms.inertia, terms.bias, terms.jacobian, rdd, None, None, ts, elapsed)

    robot_terms = robot.terms
    t_list = t.tolist()
    # The compiled loop: Pinocchio from here, the rest of the step in one kernel call.
    compiled = None
    if m == 3 and use_compiled and setup_failure is None and kernel_is_its_own(method):
        try:
            compiled = method.compiled_step()
        except Exception as exc:  # a plug-in's kernel that cannot be had: its Python path
            _compiled_loop_off(exc, who)
    # Any other method: compiled assembly and update around its Python `solve`.
    hybrid = compiled is None and euler and m == 3 and use_compiled and setup_failure is None
    if compiled is not None or hybrid:
        try:
            from . import compiled_loop as cl
        except ImportError as exc:  # numba missing or broken: the Python path alone
            _compiled_loop_off(exc)
            compiled, hybrid = None, False
    if compiled is not None or hybrid:
        path = np.stack([pos_d, vel_d, acc_d], axis=1)  # (N, 3, 3)
        edges = np.zeros((2, n))
        scalars = np.zeros(6)
        scalars[cl.KP], scalars[cl.KD], scalars[cl.RCOND2], scalars[cl.DT] = kp, kd, rcond2, dt
        if bounded:
            edges[0], edges[1] = mu_lo, mu_hi
            scalars[cl.MU], scalars[cl.BOUNDED] = mu, 1.0
    if compiled is not None:
        kernel = compiled.kernel
        if not euler:  # rk4: stage states and accelerations, the path at the half steps
            mid_path = np.stack(mid, axis=1) if N > 1 else np.zeros((1, 3, 3))
            XS, ACC = np.empty((4, 2 * n)), np.empty((4, n))
            CS, CI = np.empty_like(compiled.state), np.empty_like(compiled.istate)
        STATE = state if state is not None else np.zeros((N, 0))
        params, cstate, cistate = compiled.params, compiled.state, compiled.istate
        data, pinocchio_pass = robot.data, robot.pinocchio_pass
    pending = 0  # compiled steps not yet handed back to the method (`CompiledStep.store`)
    loaded = off = False
    loop = "compiled" if compiled is not None else ("hybrid" if hybrid else "python")
    compiled_steps = 0
    status, message, failure_time = "ok", "", float("nan")
    if setup_failure is not None:
        (status, message), failure_time = setup_failure, float(t[0])
    last = -1
    wall0 = time.perf_counter()
    # A diverging run overflows on its way to the explicit finiteness checks below.
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(N if setup_failure is None else 0):  # no step after a failed setup
            if profile is not None:
                profile[k, 0] = clock()
            xk = X[k]
            q, qd = xk[:n], xk[n:]
            if compiled is not None and k and k != k_unreachable:
                if not loaded:
                    compiled.load()
                    loaded = True
                oMf, jac, acc = pinocchio_pass(q, qd)
                lin = acc.linear
                if profile is not None:
                    profile[k, 1] = profile[k, 2] = clock()
                t0 = clock()
                try:
                    if euler:
                        code = cl.fused_step(
                            kernel, k, X, data.M.T, data.nle, jac, lin, oMf.translation, path,
                            edges, scalars, params, cstate, cistate, QDD, HH, BB, JJ, JD, POS,
                            STATE, ITERS, RESID,
                        )  # fmt: skip
                        t1 = clock()
                    else:  # four stages, each a Pinocchio pass and a kernel call
                        for s in range(4 if k < steps else 1):
                            if s:
                                xs = XS[s]
                                oMf, jac, acc = pinocchio_pass(xs[:n], xs[n:])
                                lin = acc.linear
                            code = cl.rk4_stage(
                                kernel, s, k, X, XS, data.M.T, data.nle, jac, lin,
                                oMf.translation, path, mid_path, edges, scalars, params, cstate,
                                cistate, ACC, CS, CI, QDD, HH, BB, JJ, JD, POS, STATE, ITERS,
                                RESID,
                            )  # fmt: skip
                            if not s:
                                t1 = clock()  # the committed evaluation: the step's solve time
                            if code:
                                break
                except Exception as exc:  # a kernel that fails to compile or run
                    _compiled_loop_off(exc)
                    code, t1 = 1, clock()
                    off = True
                if code == 0:
                    SOLVE[k] = t1 - t0
                    if profile is not None:
                        profile[k, 3] = profile[k, 4] = t1
                    pending += 1
                    last = k
                    if k == steps:
                        break
                    continue
                # This step on the Python path: the method gets its state back first.
                compiled.store(pending)
                compiled_steps += pending
                pending, loaded = 0, False
                if off:  # the rest of the run on the Python path
                    compiled = None
            try:
                if k == k_unreachable:
                    raise StepFailure(
                        "unreachable",
                        f"desired point is {distance[k]:.4f} m from the base, beyond the reach "
                        f"{robot.reach:.4f} m",
                    )
                # Views of the Pinocchio data, stored below before the next call.
                terms = robot_terms(q, qd, False)
                if hybrid:
                    if profile is not None:
                        profile[k, 1] = clock()
                    J = terms.jacobian
                    # Fresh arrays each step: a method may keep its problem's arrays.
                    rdd, lo, hi = np.empty(m), np.empty(n), np.empty(n)
                    try:
                        ok = cl.prepare(
                            k, X, J, terms.jdot_qd, terms.position, path, edges, scalars, rdd,
                            lo, hi,
                        )  # fmt: skip
                    except Exception as exc:  # a kernel that fails to compile or run
                        _compiled_loop_off(exc)
                        hybrid, loop = False, "python"
                if hybrid:
                    if not ok:  # raises 'singular' with the measured ratio
                        check_rank(J, rcond2, singularity_threshold)
                    if not bounded:
                        lo = hi = None
                    prob = StepProblem(terms.inertia, terms.bias, J, rdd, lo, hi, t_list[k],
                                       0.0 if k == 0 else dt)  # fmt: skip
                    if profile is not None:
                        profile[k, 2] = clock()
                else:
                    if rcond2:
                        check_rank(terms.jacobian, rcond2, singularity_threshold)
                    if profile is not None:
                        profile[k, 1] = clock()
                    prob = assemble(
                        q, qd, t_list[k], terms, 0.0 if k == 0 else dt, pos_d[k], vel_d[k],
                        acc_d[k],
                    )  # fmt: skip
                    if profile is not None:
                        profile[k, 2] = clock()
                # Checked (type, shape, dtype, finite): nothing below can break on it.
                qdd, solve_ns, iterations, residual, sol_state = solve(prob, True)
                if profile is not None:
                    profile[k, 3] = clock()
            except StepFailure as exc:
                status, message, failure_time = exc.status, exc.message, t_list[k]
                break
            except Exception as exc:  # the loop's own failure (the method's are StepFailure)
                status, message = "error", f"{type(exc).__name__}: {exc}"
                failure_time = t_list[k]
                break
            if hybrid:
                try:
                    code = cl.commit(
                        k, X, terms.inertia.T, terms.bias, terms.jacobian, terms.jdot_qd,
                        terms.position, qdd, dt, QDD, HH, BB, JJ, JD, POS,
                    )  # fmt: skip
                except Exception as exc:  # a kernel that fails to compile or run
                    _compiled_loop_off(exc)
                    hybrid, loop = False, "python"  # this step's update below, in Python
            if hybrid:
                SOLVE[k], ITERS[k], RESID[k] = solve_ns, iterations, residual
                if sol_state is not None:
                    state[k, : len(sol_state)] = sol_state
                last = k
                if profile is not None:
                    profile[k, 4] = clock()
                if code:
                    status, message, failure_time = _diverged(code, k, t_list)
                    if code == NONFINITE_QDD:
                        last = k - 1  # the step's θ̈ is not a result
                    break
                if k == steps:
                    break
                continue
            QDD[k] = qdd
            HH[k], BB[k], JJ[k], JD[k], POS[k] = (
                terms.inertia, terms.bias, terms.jacobian, terms.jdot_qd, terms.position,
            )  # fmt: skip
            if pose:
                ROT[k] = terms.rotation
            SOLVE[k], ITERS[k], RESID[k] = solve_ns, iterations, residual
            if sol_state is not None:
                state[k, : len(sol_state)] = sol_state
            last = k
            if k == steps:
                break
            xn = X[k + 1]
            if euler:
                np.dot(PHI, xk, out=xn)
                xn += GAM @ qdd
            else:
                try:
                    xn[:n], xn[n:] = _rk4_step(
                        robot_terms, solve, assemble, q, qd, qdd, k, t_list, dt, stage_data
                    )
                except StepFailure as exc:
                    status, message, failure_time = exc.status, exc.message, t_list[k]
                    break
            if profile is not None:
                profile[k, 4] = clock()
            if not math.isfinite(xn @ xn):
                code = NONFINITE_STATE if math.isfinite(qdd @ qdd) else NONFINITE_QDD
                status, message, failure_time = _diverged(code, k, t_list)
                if code == NONFINITE_QDD:
                    last = k - 1  # the step's θ̈ is not a result
                break
    if compiled is not None:
        compiled.store(pending)
        compiled_steps += pending
    wall = time.perf_counter() - wall0
    L = last + 1
    Q, QD = X[:L, :n], X[:L, n:]
    QDD, HH, BB, JJ, JD = QDD[:L], HH[:L], BB[:L], JJ[:L], JD[:L]
    # Everything below is derived in bulk from the stored states.
    tau = np.einsum("kij,kj->ki", HH, QDD) + BB
    acc_actual = np.einsum("kij,kj->ki", JJ, QDD) + JD
    perr = pos_d[:L] - POS[:L]
    if pose and L:
        rot0 = task.rot0
        perr[:, 3:] = [orientation_error(rot0, R) for R in ROT[:L]]
    if use_limits:
        lower, upper = bounds_from_edges(Q, lo_edge, hi_edge, mu)
    else:
        lower = upper = np.full((L, n), np.nan)
    return RunRecord(
        t=t[:L],
        q=Q,
        qd=QD,
        qdd=QDD,
        tau=tau,
        inertia=HH,
        desired=pos_d[:L],
        position_error=perr,
        acceleration_error=acc_d[:L] - acc_actual,
        lower=lower,
        upper=upper,
        solve_time_ns=SOLVE[:L],
        iterations=ITERS[:L],
        residual=RESID[:L],
        state=None if state is None else state[:L],
        dt=dt,
        status=status,
        failure_time=failure_time,
        message=message,
        wall_time=wall,
        compiled_steps=compiled_steps,
        loop=loop if loop != "compiled" or compiled_steps else "python",
    )


#: Codes of a step that diverged (also those of `compiled_loop.commit`).
NONFINITE_QDD, NONFINITE_STATE = 2, 3


def _diverged(code: int, k: int, t_list: list[float]) -> tuple[str, str, float]:
    """Status, message and time of step k when its θ̈ or the state after it is not finite."""
    if code == NONFINITE_QDD:
        return "diverged", "method returned non-finite accelerations", t_list[k]
    return "diverged", "joint state became non-finite", t_list[k + 1]


def _compiled_loop_off(exc: Exception, who: str = "") -> None:
    """Say (once per process and reason) that a run goes on without the compiled loop.

    Args:
        exc: Why.
        who: The method whose kernel could not be had (empty: the loop's own kernels).
    """
    key = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    if key not in _COMPILED_OFF:
        _COMPILED_OFF.add(key)
        for_who = f" for {who}" if who else ""
        warnings.warn(
            f"compiled loop unavailable{for_who} ({key}); the steps run on the Python path",
            RuntimeWarning,
            stacklevel=3,
        )


_COMPILED_OFF: set[str] = set()


def _padded(values, pose: bool):
    """(position, velocity, acceleration) of the path, with zero rotation rows for a pose task."""
    if not pose:
        return values
    return tuple(np.hstack([x, np.zeros((len(x), 3))]) for x in values)


def _rk4_step(robot_terms, solve, assemble, q, qd, qdd1, k, t_list, dt, stage_data):
    """Classical RK4 on (θ, θ̇) from step k; stages 2–4 evaluate the method without committing.

    `solve` is the method's checked solve (`_gate`); `stage_data` holds the desired path at
    the half steps and at the steps, evaluated in bulk.
    """
    (pm, vm, am), (pn, vn, an) = stage_data
    h = dt
    t_mid = t_list[k] + 0.5 * h

    def accel(qs, qds, ts, elapsed, pd, vd, ad):
        terms = robot_terms(qs, qds, False)
        prob = assemble(qs, qds, ts, terms, elapsed, pd, vd, ad)
        return solve(prob, False)[0]  # checked: finite θ̈ of the right shape

    k1q, k1v = qd, qdd1
    k2q = qd + 0.5 * h * k1v
    k2v = accel(q + 0.5 * h * k1q, k2q, t_mid, 0.5 * h, pm[k], vm[k], am[k])
    k3q = qd + 0.5 * h * k2v
    k3v = accel(q + 0.5 * h * k2q, k3q, t_mid, 0.5 * h, pm[k], vm[k], am[k])
    k4q = qd + h * k3v
    k4v = accel(q + h * k3q, k4q, t_list[k + 1], h, pn[k + 1], vn[k + 1], an[k + 1])
    q_new = q + h / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
    qd_new = qd + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return q_new, qd_new
