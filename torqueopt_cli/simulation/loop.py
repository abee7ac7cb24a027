"""`simulate`: the closed loop of robot, trajectory and method at a fixed control period.

At each control instant t_k the robot terms are computed once, the step's QP
(SPEC §1) is assembled and handed to the method, and the state is integrated to
t_{k+1}, by the fastest stepper that applies (`steppers`), with the Python
stepper as the reference and the fallback. A `StepFailure` (or a non-finite
value) ends the run with a status and the time it happened; what was computed
up to then is kept.
"""

from __future__ import annotations

import time

import numpy as np

from ..config import FeedbackConfig, JointLimitsConfig
from ..exceptions import Status
from ..methods import Method
from ..robots import Robot
from ..trajectories import Trajectory
from .records import Recorder, RunRecord
from .setup import LoopData, prepare_loop
from .steppers import CompiledStepper, HybridStepper, PythonStepper, Stop, compiled_loop_off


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
        profile: Optional int64 array (steps + 1, 5) filled with perf_counter_ns
            at the start of each step, after the robot terms, after assembly,
            after the solve and after integration (for ``torqueopt bench``; a
            compiled step has one stamp for assembly, solve and integration).
        use_compiled: Use a compiled stepper for a position task: when the method
            has a kernel (`Method.compiled_step`), each step is the Pinocchio pass
            from Python plus one kernel call (with rk4, one per stage), and its
            ``solve_time_ns`` is that call's (stage 1's); other methods with euler
            get compiled assembly and update around their `solve` ("hybrid").
            False: every step on the Python stepper (the tests compare the two).

    Returns:
        The per-step records.
    """
    data = prepare_loop(
        robot, trajectory, uses_bounds=method.uses_bounds, dt=dt, duration=duration, q0=q0,
        limits=limits, feedback=feedback, integrator=integrator,
        singularity_threshold=singularity_threshold,
    )  # fmt: skip
    method.reset(robot.n, robot.m)
    rec = Recorder(robot.n, robot.m, data.N, method.state_size(robot.n, robot.m))
    rec.X[0, : robot.n], rec.X[0, robot.n :] = q0, qd0
    python = PythonStepper(robot, method, data, rec, profile)
    fast = _fast_stepper(robot, method, data, rec, profile) if use_compiled else None
    stepper = fast or python
    outcome = {"status": Status.OK, "message": "", "failure_time": float("nan")}
    last = -1
    wall0 = time.perf_counter()
    # A diverging run overflows on its way to the explicit finiteness checks.
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(data.N):
            try:
                if not stepper.step(k):
                    python.step(k)
                    if stepper.off:  # its kernel failed: the rest of the run in Python
                        stepper = python
            except Stop as stop:
                outcome = {"status": stop.status, "message": stop.message,
                           "failure_time": stop.time}  # fmt: skip
                last = stop.last
                break
            last = k
    return _finish(rec, data, fast, last, outcome, time.perf_counter() - wall0)


def _finish(rec: Recorder, data: LoopData, fast, last: int, outcome: dict, wall: float):
    """The `RunRecord`: the method's state handed back, the loop that ran, the records."""
    compiled_steps = 0
    if isinstance(fast, CompiledStepper):
        if fast.pending:
            fast.hand_back()
        compiled_steps = fast.steps
    loop = "python" if fast is None or fast.off else fast.loop
    if loop == "compiled" and not compiled_steps:
        loop = "python"
    return rec.finish(data, last, wall_time=wall, compiled_steps=compiled_steps, loop=loop,
                      **outcome)  # fmt: skip


def _fast_stepper(robot: Robot, method: Method, data: LoopData, rec: Recorder, profile):
    """The compiled stepper of a method with a kernel, the hybrid one otherwise (position
    task; hybrid with euler only), or None (numba missing: the Python stepper alone)."""
    if data.m != 3:
        return None
    try:
        compiled = method.compiled_step()
    except Exception as exc:  # a plug-in's kernel that cannot be had: its Python path
        compiled_loop_off(exc)
        compiled = None
    if compiled is None and not data.euler:
        return None
    try:
        from . import kernels
    except ImportError as exc:  # numba missing or broken: the Python path alone
        compiled_loop_off(exc)
        return None
    if compiled is not None:
        return CompiledStepper(robot, data, rec, profile, compiled, kernels)
    return HybridStepper(robot, method, data, rec, profile, kernels)
