"""The closed loop: robot + trajectory + method, stepped at a fixed control period.

At each control instant t_k the robot terms are computed once, the step's QP
(SPEC §1) is assembled and handed to the method, and the state is integrated
to t_{k+1}. A `StepFailure` (or a non-finite value) ends the run with a
status and the time it happened; what was computed up to then is kept.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from methods import Method, StepProblem

from .config import FeedbackConfig, JointLimitsConfig
from .exceptions import StepFailure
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
    extra: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """Number of completed control steps."""
        return max(len(self.t) - 1, 0)


def acceleration_bounds(
    q: np.ndarray, lower: np.ndarray, upper: np.ndarray, limits: JointLimitsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Joint-acceleration bounds (8): ξ⁻ = μ(ηθ⁻ − θ), ξ⁺ = μ(ηθ⁺ − θ).

    With ``reference = "midpoint"`` the same law is measured from the middle
    of each range: ηθ± becomes c + η(θ± − c), c = (θ⁻ + θ⁺)/2.
    """
    lo, hi = critical_boundaries(lower, upper, limits)
    return limits.mu * (lo - q), limits.mu * (hi - q)


def critical_boundaries(
    lower: np.ndarray, upper: np.ndarray, limits: JointLimitsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Inner edges of the critical areas, ηθ⁻ and ηθ⁺ (or their midpoint form) in [rad]."""
    if limits.reference == "midpoint":
        mid = 0.5 * (lower + upper)
        return mid + limits.eta * (lower - mid), mid + limits.eta * (upper - mid)
    return limits.eta * lower, limits.eta * upper


class _Task:
    """Task-space error and required acceleration for one robot task."""

    def __init__(self, robot: Robot, rot0: np.ndarray):
        self.pose = robot.m == 6
        self.rot0 = rot0

    def error(self, desired: np.ndarray, terms) -> np.ndarray:
        if not self.pose:
            return desired - terms.position
        e_rot = pin.log3(self.rot0 @ terms.rotation.T)  # world-frame orientation error
        return np.concatenate([desired[:3] - terms.position[:3], e_rot])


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

    Returns:
        The per-step records.
    """
    n, m = robot.n, robot.m
    steps = int(round(duration / dt))
    t = np.arange(steps + 1) * dt
    pos_d, vel_d, acc_d = trajectory.evaluate(t)
    if m == 6:  # pose task: orientation held at its initial value
        zeros = np.zeros((steps + 1, 3))
        pos_d = np.hstack([pos_d, zeros])
        vel_d = np.hstack([vel_d, zeros])
        acc_d = np.hstack([acc_d, zeros])
    method.reset(n, m)
    k_state = method.state_size(n, m)
    N = steps + 1
    rec = {
        "q": np.full((N, n), np.nan),
        "qd": np.full((N, n), np.nan),
        "qdd": np.full((N, n), np.nan),
        "tau": np.full((N, n), np.nan),
        "inertia": np.full((N, n, n), np.nan),
        "perr": np.full((N, m), np.nan),
        "aerr": np.full((N, m), np.nan),
        "lower": np.full((N, n), np.nan),
        "upper": np.full((N, n), np.nan),
        "solve": np.zeros(N, dtype=np.int64),
        "iters": np.zeros(N, dtype=np.int64),
        "resid": np.zeros(N),
    }
    state = np.full((N, k_state), np.nan) if k_state else None
    task = _Task(robot, robot.tip_rotation(q0))
    kp, kd = feedback.kp, feedback.kd
    bounded = limits.enabled and method.uses_bounds
    use_limits = limits.enabled
    lo_lim, hi_lim = robot.lower, robot.upper

    def problem_at(q, qd, k_time, terms, elapsed, pd, vd, ad):
        rdd = ad - terms.jdot_qd
        if kp or kd:
            rdd = rdd + kp * task.error(pd, terms) + kd * (vd - terms.jacobian @ qd)
        lo = hi = None
        if use_limits:
            lo, hi = acceleration_bounds(q, lo_lim, hi_lim, limits)
        return (
            StepProblem(
                terms.inertia,
                terms.bias,
                terms.jacobian,
                rdd,
                lo if bounded else None,
                hi if bounded else None,
                k_time,
                elapsed,
            ),
            lo,
            hi,
        )

    q, qd = np.array(q0, dtype=float), np.array(qd0, dtype=float)
    status, message, failure_time = "ok", "", float("nan")
    last = -1
    wall0 = time.perf_counter()
    for k in range(N):
        try:
            terms = robot.terms(q, qd)
            prob, lo, hi = problem_at(
                q, qd, t[k], terms, 0.0 if k == 0 else dt, pos_d[k], vel_d[k], acc_d[k]
            )
            sol = method.solve(prob, commit=True)
            qdd = sol.qdd
            if not np.all(np.isfinite(qdd)):
                raise StepFailure("diverged", "method returned non-finite accelerations")
        except StepFailure as exc:
            status, message, failure_time = exc.status, exc.message, float(t[k])
            break
        except Exception as exc:  # a plug-in's bug ends its own run only
            status, message = "error", f"{type(exc).__name__}: {exc}"
            failure_time = float(t[k])
            break
        rec["q"][k], rec["qd"][k], rec["qdd"][k] = q, qd, qdd
        rec["tau"][k] = terms.inertia @ qdd + terms.bias
        rec["inertia"][k] = terms.inertia
        rec["perr"][k] = task.error(pos_d[k], terms)
        rec["aerr"][k] = acc_d[k] - (terms.jacobian @ qdd + terms.jdot_qd)
        if lo is not None:
            rec["lower"][k], rec["upper"][k] = lo, hi
        rec["solve"][k], rec["iters"][k], rec["resid"][k] = (
            sol.solve_time_ns,
            sol.iterations,
            sol.residual,
        )
        if state is not None and sol.state is not None:
            state[k, : len(sol.state)] = sol.state
        last = k
        if k == steps:
            break
        if integrator == "euler":
            q = q + dt * qd + 0.5 * dt * dt * qdd
            qd = qd + dt * qdd
        else:
            try:
                q, qd = _rk4_step(robot, method, problem_at, q, qd, qdd, t[k], dt, trajectory, m)
            except StepFailure as exc:
                status, message, failure_time = exc.status, exc.message, float(t[k])
                break
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            status, message, failure_time = "diverged", "joint state became non-finite", t[k + 1]
            break
    wall = time.perf_counter() - wall0
    keep = slice(0, last + 1)
    return RunRecord(
        t=t[keep],
        q=rec["q"][keep],
        qd=rec["qd"][keep],
        qdd=rec["qdd"][keep],
        tau=rec["tau"][keep],
        inertia=rec["inertia"][keep],
        desired=pos_d[keep],
        position_error=rec["perr"][keep],
        acceleration_error=rec["aerr"][keep],
        lower=rec["lower"][keep],
        upper=rec["upper"][keep],
        solve_time_ns=rec["solve"][keep],
        iterations=rec["iters"][keep],
        residual=rec["resid"][keep],
        state=None if state is None else state[keep],
        dt=dt,
        status=status,
        failure_time=failure_time,
        message=message,
        wall_time=wall,
    )


def _rk4_step(robot, method, problem_at, q, qd, qdd1, t0, dt, trajectory, m):
    """Classical RK4 on (θ, θ̇); stages 2–4 evaluate the method without committing."""

    def accel(qs, qds, ts, elapsed):
        pd, vd, ad = (x[0] for x in trajectory.evaluate(np.array([ts])))
        if m == 6:
            pd, vd, ad = (np.concatenate([x, np.zeros(3)]) for x in (pd, vd, ad))
        terms = robot.terms(qs, qds)
        prob, _, _ = problem_at(qs, qds, ts, terms, elapsed, pd, vd, ad)
        out = method.solve(prob, commit=False).qdd
        if not np.all(np.isfinite(out)):
            raise StepFailure("diverged", "method returned non-finite accelerations")
        return out

    h = dt
    k1q, k1v = qd, qdd1
    k2q = qd + 0.5 * h * k1v
    k2v = accel(q + 0.5 * h * k1q, qd + 0.5 * h * k1v, t0 + 0.5 * h, 0.5 * h)
    k3q = qd + 0.5 * h * k2v
    k3v = accel(q + 0.5 * h * k2q, qd + 0.5 * h * k2v, t0 + 0.5 * h, 0.5 * h)
    k4q = qd + h * k3v
    k4v = accel(q + h * k3q, qd + h * k3v, t0 + h, h)
    q_new = q + h / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
    qd_new = qd + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return q_new, qd_new
