"""Random reachable tasks of a sweep (``[sweep.random]``): lines and circles from random
start configurations, drawn reproducibly, each one a scenario."""

from __future__ import annotations

from typing import Any

import numpy as np

from torqueopt_cli.core.config import JointLimitsConfig
from torqueopt_cli.core.limits import critical_boundaries
from torqueopt_cli.core.robots import Robot
from torqueopt_cli.core.trajectories import Circle, Line
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.sweep.spec import RandomTasks

#: Columns describing a random task, added to the summary after the grid columns.
TASK_COLUMNS = ("task_kind", "task_size_m", "task_duration_s")


def task_bounds(
    robot: Robot, limits: JointLimitsConfig, margin: float
) -> tuple[np.ndarray, np.ndarray]:
    """The box random start configurations are drawn from [rad].

    With e⁻, e⁺ the inner edges of the critical areas (ηθ⁻, ηθ⁺, or their
    midpoint form, as `limits.critical_boundaries`) and w = e⁺ − e⁻, q0 is
    uniform in [e⁻ + margin·w, e⁺ − margin·w].
    """
    lo, hi = critical_boundaries(robot.lower, robot.upper, limits)
    width = hi - lo
    return lo + margin * width, hi - margin * width


def reach_bound(robot: Robot, fraction: float) -> float:
    """Distance from `Robot.base_point` a random task must stay within [m].

    ``fraction`` × `Robot.sampled_reach` (the farthest tip distance over 256
    seeded random configurations within the limits, itself a lower bound of
    the true reach), so an accepted path is never flagged ``unreachable``.
    """
    return fraction * robot.sampled_reach()


def _draw_task(
    rng: np.random.Generator, spec: RandomTasks, robot: Robot, q_lo: np.ndarray, q_hi: np.ndarray
) -> tuple[np.ndarray, dict[str, Any], float]:
    """One candidate: start configuration, trajectory table and its size [m]."""
    q0 = rng.uniform(q_lo, q_hi)
    kind = spec.kinds[int(rng.integers(len(spec.kinds)))]
    duration = float(rng.uniform(*spec.duration))
    if kind == "line":
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        length = float(rng.uniform(*spec.length))
        traj = {
            "kind": "line",
            "length": length,
            "direction": [float(x) for x in direction],
            "duration": duration,
            "timing": spec.timing,
        }
        return q0, traj, length
    radius = float(rng.uniform(*spec.radius))
    tilt = float(rng.uniform(*spec.tilt))
    traj = {
        "kind": "circle",
        "radius": radius,
        "tilt": tilt,
        "duration": duration,
        "timing": spec.timing,
    }
    return q0, traj, radius


def task_path(robot: Robot, q0: np.ndarray, trajectory: dict[str, Any], samples: int) -> np.ndarray:
    """Tool-tip path of a task sampled at `samples` instants over its duration [m], (samples, 3)."""
    start = robot.tip_position(np.asarray(q0, dtype=float))
    t = np.linspace(0.0, trajectory["duration"], samples)
    if trajectory["kind"] == "line":
        traj = Line(
            start,
            trajectory["duration"],
            trajectory["timing"],
            trajectory["length"],
            tuple(trajectory["direction"]),
        )
    else:
        traj = Circle(
            start,
            trajectory["duration"],
            trajectory["timing"],
            trajectory["radius"],
            trajectory["tilt"],
        )
    return traj.evaluate(t)[0]


def random_tasks(
    spec: RandomTasks, robot: Robot, limits: JointLimitsConfig, source: str
) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """Draw reachable random tasks, reproducibly.

    Task i uses ``numpy.random.default_rng(SeedSequence(seed).spawn(count)[i])``,
    so it does not depend on `count`. Each draw picks q0 in `task_bounds`, a kind
    from ``kinds``, a duration, and a line (uniform random unit direction and a
    length) or a circle (radius and tilt of its plane about x; the circle goes
    through the start point, its centre at −radius along x); a draw whose
    sampled path leaves `reach_bound` is rejected and drawn again.

    Returns:
        (scenario table, task columns) per task.

    Raises:
        ConfigError: Empty start box, or a task that stays unreachable after
            ``max_tries`` draws.
    """
    q_lo, q_hi = task_bounds(robot, limits, spec.margin)
    if not (np.all(np.isfinite(q_lo)) and np.all(np.isfinite(q_hi))):
        raise ConfigError(f"{source}: sweep.random", "needs finite joint limits on every joint")
    if np.any(q_hi < q_lo):
        raise ConfigError(
            f"{source}: sweep.random.margin",
            "leaves no room for q0 between the critical areas (or joint_limits.reference "
            "'zero' on a joint range that does not straddle 0)",
            spec.margin,
        )
    bound = reach_bound(robot, spec.reach)
    base = robot.base_point
    tasks = []
    for i, child in enumerate(np.random.SeedSequence(spec.seed).spawn(spec.count)):
        rng = np.random.default_rng(child)
        for _ in range(spec.max_tries):
            q0, traj, size = _draw_task(rng, spec, robot, q_lo, q_hi)
            path = task_path(robot, q0, traj, spec.samples)
            if float(np.max(np.linalg.norm(path - base, axis=1))) <= bound:
                break
        else:
            raise ConfigError(
                f"{source}: sweep.random",
                f"task {i}: no path within the reach bound {bound:.3f} m in {spec.max_tries} "
                "draws; lower length/radius or raise reach",
            )
        scenario = {
            "name": f"task{i:04d}",
            "trajectory": traj,
            "simulation": {"q0": [float(x) for x in q0]},
        }
        columns = {
            "task_kind": traj["kind"],
            "task_size_m": size,
            "task_duration_s": traj["duration"],
        }
        tasks.append((scenario, columns))
    return tasks
