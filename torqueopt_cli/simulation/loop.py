"""`simulate`: the closed loop of robot, trajectory and method at a fixed control period.

At each control instant t_k the robot terms are computed once, the step's QP (the
paper's (9) with the bounds (8)) is assembled and handed to the method, and the state
is integrated to t_{k+1}, by the fastest stepper that applies (`steppers`), with the Python
stepper as the reference and the fallback. A run with a torque-level plant
(`torqueopt_cli.core.plant`) steps on `plant_step.CompiledPlantStepper` for a method with a built-in
kernel (Euler, a position task), else on `plant_step.PlantStepper`. A `StepFailure` (or a non-finite
value) ends the run with a status and the time it happened; what was computed
up to then is kept.

The steppers: for a position task, a method with a kernel (`Method.compiled_step`) runs
each step as the Pinocchio pass from Python plus one kernel call (with rk4, one per
stage: `CompiledStepper`); any other method with euler gets compiled assembly and update
around its `solve` (`HybridStepper`); everything else runs on `PythonStepper`. Every
stepper records the same solve-time span (`steppers.SOLVE_SPAN`).
"""

from __future__ import annotations

import numbers
import time
from collections.abc import Callable

import numpy as np

from torqueopt_cli.core.config import FeedbackConfig, JointLimitsConfig
from torqueopt_cli.core.criteria import Criterion
from torqueopt_cli.core.limits import PhysicalLimits
from torqueopt_cli.core.plant import Plant
from torqueopt_cli.core.robots import Robot
from torqueopt_cli.core.trajectories import Trajectory
from torqueopt_cli.exceptions import ConfigError, Status, StepFailure
from torqueopt_cli.methods import Method
from torqueopt_cli.simulation import formulas
from torqueopt_cli.simulation.gate import kernel_is_its_own
from torqueopt_cli.simulation.plant_step import CompiledPlantStepper, PlantStepper
from torqueopt_cli.simulation.records import Recorder, RunRecord, failed_record
from torqueopt_cli.simulation.setup import LoopData, prepare_loop
from torqueopt_cli.simulation.size import dual_width, multiplier_count
from torqueopt_cli.simulation.steppers import (
    CompiledStepper,
    HybridStepper,
    PythonStepper,
    Stop,
    compiled_loop_off,
)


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
    physical: PhysicalLimits | None = None,
    plant: Plant | None = None,
    criterion: Criterion | None = None,
    on_step: Callable[[int, int], None] | None = None,
) -> RunRecord:
    """Run one method on one trajectory.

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
        profile: Optional int64 array (steps + 1, 5) of perf_counter_ns stamps per step:
            start, after the robot terms, assembly, solve and integration (for `bench`).
        use_compiled: Use a compiled stepper where one applies (see the module
            docstring); False: every step on the Python stepper (the tests compare them).
        label: The method's row label, naming it in failure messages (default: its name).
        physical: Velocity, acceleration and torque limits (default: the robot's, measured).
        plant: The robot the torques act on (a fresh `plant.Plant`; None: θ̈ integrated).
        criterion: The cost of every step's QP (`criteria`; default: the paper's), for a
            method that follows criteria (another than the paper's: no compiled kernel).
        on_step: Called with (steps done, steps in all) about 200 times in a run (progress
            bars); not called from inside a compiled kernel, so it costs nothing there.

    Returns:
        The per-step records. Whatever the method does (raises, returns something that
        is not a valid `StepSolution`: see `gate.checked_solution`) ends this run only,
        with status ``error`` and a message naming the method.
    """
    data = prepare_loop(
        robot, trajectory, uses_bounds=method.uses_bounds, uses_rows="rows" in method.constraints,
        dt=dt, duration=duration, q0=q0, limits=limits, feedback=feedback, integrator=integrator,
        singularity_threshold=singularity_threshold, physical=physical,
        criterion=criterion if method.follows_criterion else None,
    )  # fmt: skip
    who = f"method {label or method.name!r}"
    try:
        k_state = _set_up(method, robot.n, robot.m)
    except StepFailure as exc:  # the method could not be set up: its row says why
        failure = StepFailure(exc.status, f"{who}: {exc.message}")
        return failed_record(robot.n, robot.m, dt, failure.status, failure.message)
    records = bool(getattr(method, "records_multipliers", False))
    k_mult = multiplier_count(records, data.n, data.m, data.rows, plant is not None)
    k_raw = dual_width(k_mult, data.n, data.m, data.rows)
    rec = Recorder(robot.n, robot.m, data.N, k_state, k_mult, k_raw)
    rec.X[0, : robot.n], rec.X[0, robot.n :] = q0, qd0
    python, fast = _steppers(robot, method, data, rec, profile, who, use_compiled, plant)
    wall0 = time.perf_counter()
    last, outcome = _steps(data, fast or python, python, on_step)
    return _finish(rec, data, fast, last, outcome, time.perf_counter() - wall0)


def _steps(data: LoopData, stepper, python, on_step=None) -> tuple[int, dict]:
    """Run every step (on `stepper`, or `python` where it declines); (last step, outcome).
    `on_step` (see `simulate`) is called every ~1/200 of the run."""
    outcome = {"status": Status.OK, "message": "", "failure_time": float("nan")}
    last = -1
    N = data.N
    stride = max(1, N // 200)
    # A diverging run overflows on its way to the explicit finiteness checks.
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(N):
            if on_step is not None and not k % stride:
                on_step(k, N)
            try:
                if not stepper.step(k):
                    python.step(k)
                if stepper is not python and stepper.off:  # its kernel failed: Python from now
                    stepper = python
            except Stop as stop:
                outcome = {"status": stop.status, "message": stop.message,
                           "failure_time": stop.time}  # fmt: skip
                last = stop.last
                break
            last = k
    return last, outcome


def _finish(rec: Recorder, data: LoopData, fast, last: int, outcome: dict, wall: float):
    """The `RunRecord`: the method's state handed back, the loop that ran, the records."""
    compiled_steps = 0
    if isinstance(fast, CompiledStepper):
        if fast.pending:
            try:
                fast.hand_back(last + 1)
            except Stop as stop:  # a plug-in's store failed at the end: its row says so
                outcome = {"status": stop.status, "message": stop.message,
                           "failure_time": stop.time}  # fmt: skip
        compiled_steps = fast.steps
    # The loop that ran the steps ("compiled" also when its kernel failed part-way: the
    # steps before ran compiled; `compiled_steps` says how many).
    loop = "python" if fast is None or not fast.steps else fast.loop
    return rec.finish(data, last, wall_time=wall, compiled_steps=compiled_steps, loop=loop,
                      **outcome)  # fmt: skip


def _steppers(robot, method, data, rec, profile, who, use_compiled: bool, plant):
    """(the Python stepper, the fast one or None) of a run; with a plant, `PlantStepper` and,
    for a method with a built-in kernel (Euler, a position task), `CompiledPlantStepper`."""
    f = _formulas(use_compiled)
    if plant is not None:
        python = PlantStepper(robot, method, data, rec.with_plant(), profile, who, f, plant)
        fast = _plant_stepper(robot, method, data, rec, profile, who, plant) if use_compiled \
            else None  # fmt: skip
        return python, fast
    python = PythonStepper(robot, method, data, rec, profile, who, f)
    fast = _fast_stepper(robot, method, data, rec, profile, who) if use_compiled else None
    return python, fast


def _formulas(use_compiled: bool):
    """The loop's formulas for the Python stepper: compiled (`kernels`) when the run may use
    numba and it imports, else the same functions as Python (`formulas`)."""
    if use_compiled:
        try:
            # Here, not at the top: numba is imported (and its cache set up) only when a
            # run compiles, not at the start-up of every command or `import torqueopt_cli.api`.
            from torqueopt_cli.simulation import kernels

            return kernels
        except ImportError:  # numba missing or broken: the Python path alone
            pass
    return formulas


def _set_up(method: Method, n: int, m: int) -> int:
    """`method.reset` and its recorded state size; a plug-in's failure as a `StepFailure`.

    Raises:
        ConfigError: Settings that do not fit the robot (a config problem, not a row's).
        StepFailure: The method failed to set up (its own status, or ``error``).
    """
    try:
        method.reset(n, m)
        k_state = method.state_size(n, m)
        if isinstance(k_state, bool) or not isinstance(k_state, numbers.Integral) or k_state < 0:
            raise TypeError(f"state_size returned {k_state!r}, not a non-negative integer")
        return int(k_state)
    except (ConfigError, StepFailure):
        raise
    except Exception as exc:  # a plug-in's bug ends its own run only
        raise StepFailure(Status.ERROR, f"setup raised {type(exc).__name__}: {exc}") from exc


def _plant_stepper(robot, method, data: LoopData, rec: Recorder, profile, who, plant):
    """`CompiledPlantStepper` for a method whose kernel is a built-in id, else None."""
    if data.m != 3 or not data.euler:
        return None
    compiled = _compiled_step(method, data, who)
    if compiled is None or not isinstance(compiled.kernel, int | np.integer):
        return None
    try:
        from torqueopt_cli.simulation import kernels  # numba only when compiling: start-up
    except ImportError as exc:  # numba missing or broken: the Python path alone
        compiled_loop_off(exc)
        return None
    try:
        return CompiledPlantStepper(robot, data, rec, profile, compiled, kernels, who, plant)
    except Exception as exc:  # a plug-in's malformed CompiledStep: its Python path
        compiled_loop_off(exc, who)
        return None


def _compiled_step(method: Method, data: LoopData, who):
    """The method's `CompiledStep` for this run's steps (with the torque rows: one that takes
    them), or None: no kernel, another criterion than the paper's, or a kernel that cannot
    be had."""
    compiled = None
    # With torque rows, the kernel that takes them (`compiled_rows_step`, one row per joint).
    hook = "compiled_rows_step" if data.rows else "compiled_step"
    if kernel_is_its_own(method, hook):  # else its parent's kernel would stand in for its solve
        try:
            compiled = method.compiled_rows_step(data.n) if data.rows else method.compiled_step()
        except Exception as exc:  # a plug-in's kernel that cannot be had: its Python path
            compiled_loop_off(exc, who)
    if data.rows and not _takes_rows(compiled, data):  # the method solves from Python
        compiled = None
    if data.criterion is not None:  # the kernels solve the paper's criterion only
        compiled = None
    return compiled


def _fast_stepper(robot: Robot, method: Method, data: LoopData, rec: Recorder, profile, who):
    """The compiled stepper of a method with a kernel, the hybrid one otherwise (position
    task; hybrid with euler only), or None (numba missing: the Python stepper alone)."""
    if data.m != 3:
        return None
    compiled = _compiled_step(method, data, who)
    if compiled is None and not data.euler:
        return None
    try:
        from torqueopt_cli.simulation import kernels  # numba only when compiling: start-up
    except ImportError as exc:  # numba missing or broken: the Python path alone
        compiled_loop_off(exc)
        return None
    if compiled is not None:
        try:
            return CompiledStepper(robot, data, rec, profile, compiled, kernels, who)
        except Exception as exc:  # a plug-in's malformed CompiledStep: its Python path
            compiled_loop_off(exc, who)
            return None
    return HybridStepper(robot, method, data, rec, profile, kernels, who)


def _takes_rows(compiled, data: LoopData) -> bool:
    """Whether a `CompiledStep` runs the steps with torque rows on the compiled loop: a
    built-in kernel (an id of `methods.compiled.STEPS`) that says it takes rows, with Euler."""
    return (compiled is not None and compiled.rows is True and data.euler
            and isinstance(compiled.kernel, int | np.integer))  # fmt: skip
