"""The loop's data, prepared once per run: the desired path, limit edges, scalars, reach."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from torqueopt_cli.core.config import FeedbackConfig, JointLimitsConfig
from torqueopt_cli.core.criteria import Criterion
from torqueopt_cli.core.limits import PhysicalLimits, critical_boundaries, viability_law
from torqueopt_cli.core.robots import Robot
from torqueopt_cli.core.trajectories import Trajectory
from torqueopt_cli.simulation.formulas import (
    BOUNDED,
    BRAKE,
    DT,
    EDGES,
    KAPPA,
    KD,
    KP,
    LAW,
    MU,
    Q_MAX,
    Q_MIN,
    RCOND2,
    SCALARS,
)

#: A desired point farther than `Robot.reach` + this [m] is 'unreachable'.
REACH_TOLERANCE = 1e-3


@dataclass
class LoopData:
    """What every stepper of one run reads (nothing here changes during the run).

    Attributes:
        n, m: Joints and task dimension.
        steps: Control steps; the records have N = steps + 1 rows.
        dt: Control period in [s].
        t: Step times in [s], (N,); `t_list` the same as floats.
        euler: The ZOH update, θ̈ held over dt (``integrator = "euler"``; else classical RK4).
        pos_d, vel_d, acc_d: Desired task position, velocity, acceleration (N, m)
            (zero rotation rows for a pose task: orientation held at `rot0`).
        path: The three stacked, (N, 3, m); `mid`/`mid_path` the same at the half
            steps (rk4 only).
        use_limits: The joint-limit bounds (8) (or the viability law's, when
            `physical.viability` is set) are computed; `bounded`: the bounds of every
            enforced family are handed to the method (it honours them).
        lo_edge, hi_edge: Critical-area edges e± in [rad]; `mu` the intensity μ.
        physical: The run's velocity, acceleration and torque limits.
        rows: The torque limits are handed to the method as rows (it honours rows).
        edges: The constant parts of the bounds (`formulas.EDGES` rows), (EDGES, n).
        scalars: kp, kd, μ, rcond², dt, bounded, κ, law (see `formulas`).
        use_feedback: Cartesian feedback on (kp or kd non-zero).
        threshold: Singularity threshold on σ_min/σ_max (0: off); rcond2 its square.
        distance: Distance of each desired point from the base in [m].
        k_unreachable: First step whose desired point is beyond the reach (−1: none).
        reach: The robot's reach in [m] (computed only when needed, else NaN).
        rot0: Initial tip orientation (held by a pose task), (3, 3).
        criterion: The criterion whose cost the method's QP gets (`criteria`), or None:
            the paper's (the step problem as it is), also for a method that does not
            follow criteria.
    """

    n: int
    m: int
    steps: int
    dt: float
    t: np.ndarray
    t_list: list[float]
    euler: bool
    pos_d: np.ndarray
    vel_d: np.ndarray
    acc_d: np.ndarray
    path: np.ndarray
    mid: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    mid_path: np.ndarray | None
    use_limits: bool
    bounded: bool
    lo_edge: np.ndarray | None
    hi_edge: np.ndarray | None
    mu: float
    physical: PhysicalLimits
    rows: bool
    edges: np.ndarray
    scalars: np.ndarray
    use_feedback: bool
    threshold: float
    rcond2: float
    distance: np.ndarray
    k_unreachable: int
    reach: float
    rot0: np.ndarray
    criterion: Criterion | None = None

    @property
    def N(self) -> int:
        return self.steps + 1


def _padded(values, pose: bool):
    """(position, velocity, acceleration) of the path, with zero rotation rows for a pose task."""
    if not pose:
        return values
    return tuple(np.hstack([x, np.zeros((len(x), 3))]) for x in values)


def prepare_loop(
    robot: Robot,
    trajectory: Trajectory,
    *,
    uses_bounds: bool,
    uses_rows: bool = False,
    dt: float,
    duration: float,
    q0: np.ndarray,
    limits: JointLimitsConfig,
    feedback: FeedbackConfig,
    integrator: str,
    singularity_threshold: float,
    physical: PhysicalLimits | None = None,
    criterion: Criterion | None = None,
) -> LoopData:
    """The run's `LoopData` (arguments as `simulate`'s; `uses_bounds`, `uses_rows`: whether
    the method honours bounds and general rows; `criterion`: None for a method that does not
    follow criteria)."""
    n, m = robot.n, robot.m
    if physical is None:  # measured against the robot's own limits, none enforced
        physical = PhysicalLimits(np.array(robot.velocity_max), np.full(n, np.inf),
                                  np.array(robot.effort_max))  # fmt: skip
    steps = int(round(duration / dt))
    t = np.arange(steps + 1) * dt
    pose = m == 6
    pos_d, vel_d, acc_d = _padded(trajectory.evaluate(t), pose)
    euler = integrator == "euler"
    mid = mid_path = None
    if not euler:
        mid = _padded(trajectory.evaluate(t[:-1] + 0.5 * dt), pose)
        mid_path = np.stack(mid, axis=1) if steps else np.zeros((1, 3, m))
    use_limits = limits.enabled
    physical = _with_law(robot, limits, physical, dt)
    bounded = uses_bounds and (use_limits or physical.enforced)
    lo_edge = hi_edge = None
    if use_limits:
        lo_edge, hi_edge = critical_boundaries(robot.lower, robot.upper, limits)
    edges, scalars = _bound_data(n, bounded, limits, lo_edge, hi_edge, physical, dt)
    rcond2 = singularity_threshold**2  # compared with λ_min/λ_max of J Jᵀ
    scalars[KP], scalars[KD], scalars[RCOND2], scalars[DT] = feedback.kp, feedback.kd, rcond2, dt
    # The desired path leaving the reach sphere is 'unreachable' at its first such step.
    distance = np.linalg.norm(pos_d[:, :3] - robot.base_point, axis=1)
    k_unreachable, reach = -1, float("nan")
    if distance.max() > robot.sampled_reach():  # only then is the exact reach needed
        reach = robot.reach
        outside = np.flatnonzero(distance > reach + REACH_TOLERANCE)
        k_unreachable = int(outside[0]) if outside.size else -1
    return LoopData(
        n=n, m=m, steps=steps, dt=dt, t=t, t_list=t.tolist(), euler=euler, pos_d=pos_d,
        vel_d=vel_d, acc_d=acc_d, path=np.stack([pos_d, vel_d, acc_d], axis=1), mid=mid,
        mid_path=mid_path, use_limits=use_limits, bounded=bounded, lo_edge=lo_edge,
        hi_edge=hi_edge, mu=limits.mu, physical=physical, rows=uses_rows and physical.torque_on,
        edges=edges, scalars=scalars,
        use_feedback=bool(feedback.kp or feedback.kd), threshold=singularity_threshold,
        rcond2=rcond2, distance=distance, k_unreachable=k_unreachable, reach=reach,
        rot0=robot.tip_rotation(q0),
        criterion=None if criterion is None or criterion.is_paper else criterion,
    )  # fmt: skip


def _with_law(robot: Robot, limits: JointLimitsConfig, physical: PhysicalLimits, dt: float):
    """`physical` with the viability law when ``joint_limits`` is on with law 'viability'
    (built here for a caller that passed limits without it), else without one."""
    if limits.enabled and limits.law == "viability":
        if physical.viability is None:
            return replace(physical, viability=viability_law(robot, physical.acceleration, dt))
        return physical
    return replace(physical, viability=None)


def _bound_data(n, bounded, limits, lo_edge, hi_edge, physical: PhysicalLimits, dt: float):
    """The `edges` and `scalars` of the bounds (`formulas`; kp, kd, rcond² and dt: the
    caller's)."""
    edges = np.empty((EDGES, n))
    edges[0::2], edges[1::2] = -np.inf, np.inf  # every family off
    scalars = np.zeros(SCALARS)
    if not bounded:
        return edges, scalars
    scalars[BOUNDED] = 1.0
    viab = physical.viability
    if viab is not None:  # Del Prete's bounds from θ±, θ̈max (`formulas.joint_viability`)
        edges[Q_MIN], edges[Q_MAX], edges[BRAKE] = viab.lower, viab.upper, viab.brake
        scalars[LAW] = 1.0
    elif lo_edge is not None:  # ξ± = μ(e± − θ) = μe± − μθ: the constant part once
        edges[0], edges[1] = limits.mu * lo_edge, limits.mu * hi_edge
        scalars[MU] = limits.mu
    if physical.velocity_on and viab is not None:  # ξ± = (±θ̇max − θ̇)/dt
        edges[2], edges[3] = -physical.velocity, physical.velocity
        scalars[KAPPA] = 1.0 / dt  # on (the same as κ = 1/dt up to rounding)
    elif physical.velocity_on:  # ξ± = κ(±θ̇max − θ̇)
        edges[2], edges[3] = -physical.kappa * physical.velocity, physical.kappa * physical.velocity
        scalars[KAPPA] = physical.kappa
    if physical.acceleration_on:
        edges[4], edges[5] = -physical.acceleration, physical.acceleration
    return edges, scalars
