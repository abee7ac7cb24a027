"""Per-step cost of each method, split into its parts, beside the kernels' floor.

The parts come from perf_counter_ns stamps taken by the simulation's steppers
(`simulate(profile=...)`): robot terms (Pinocchio), problem assembly (with the rank
check), method solve, integration + records. On the compiled stepper the step after
the Pinocchio pass is one kernel call whose assembly and solve are stamped inside it
(on the same clock). Assembly + solve is the span of the summary's solve-time columns
(`simulation.steppers.SOLVE_SPAN`). The floor is the bare Pinocchio pass
(`computeAllTerms` + frame Jacobian and drift, timed here on the run's own states)
plus that span: the step/floor ratio is what the loop adds (records, update, calls).
"""

from __future__ import annotations

import time

import numpy as np

from torqueopt_cli.core.plant import build_plant
from torqueopt_cli.runner.case import conditions_of, simulate_scenario
from torqueopt_cli.runner.metrics import tail_latency
from torqueopt_cli.runner.plan import Plan

PARTS = ("terms", "assembly", "solve", "integration")
#: The columns of the table `torqueopt bench` prints (docs/performance.md's table has them too).
TABLE_COLUMNS = ("method", "path", *PARTS, "full step", "floor", "step/floor", "real-time ×")


def _floor_terms_ns(robot, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """The bare Pinocchio pass (`Robot.pinocchio_pass`) for the same states, one timing each."""
    out = np.empty(len(q), dtype=np.int64)
    clock = time.perf_counter_ns
    pinocchio_pass = robot.pinocchio_pass
    for k in range(len(q)):
        a, b = q[k], qd[k]
        t0 = clock()
        pinocchio_pass(a, b)
        out[k] = clock() - t0
    return out


def _plant_ns(plant, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The plant's forward dynamics (`Plant.acceleration`: saturation, friction, ABA) for the
    run's states and commanded torques, one timing each."""
    out = np.empty(len(q), dtype=np.int64)
    clock = time.perf_counter_ns
    x = np.hstack([q, qd])
    acceleration = plant.acceleration
    for k in range(len(q)):
        a, b = x[k], tau[k]
        t0 = clock()
        acceleration(a, b)
        out[k] = clock() - t0
    return out


def step_tail(step_ns: np.ndarray, deadline: float) -> dict[str, float | int]:
    """The worst full steps (what a controller at the control rate sees) and those over the
    deadline: ``step_p99_us``, with `metrics.tail_latency`'s ``step_p999_us``,
    ``step_max_us`` [µs], ``deadline_s`` and ``deadline_misses`` (full steps longer than
    `deadline` [s]); `step_ns` in [ns]."""
    return {"step_p99_us": float(np.percentile(step_ns, 99) / 1e3),
            **tail_latency(step_ns, deadline, "step")}  # fmt: skip


def settling_split(solve_us: np.ndarray, pieces: np.ndarray) -> dict[str, float | int]:
    """A network's solve time split into its settling work.

    A step whose exact flow stays on one linear piece (or none: the first, warm-started
    step) costs one closed-form piece; one that crosses switching thresholds (more than one
    piece: the network settling into a new pattern) marches piece by piece, which is where
    its tail comes from.

    Args:
        solve_us: Per-step solve times (assembly + solve) in [µs].
        pieces: The network's linear pieces per step (`StepSolution.iterations`).

    Returns:
        ``settling_steps`` (steps of more than one piece), ``settling_share`` (their part of
        the solve time, 0–1), ``settled_median_us`` and ``settling_median_us`` (the median
        solve time of each kind; NaN when there is none), ``max_pieces``.
    """
    settling = pieces > 1
    total = float(solve_us.sum())
    nan = float("nan")
    return {
        "settling_steps": int(np.count_nonzero(settling)),
        "settling_share": float(solve_us[settling].sum() / total) if total > 0 else nan,
        "settled_median_us": float(np.median(solve_us[~settling])) if (~settling).any() else nan,
        "settling_median_us": float(np.median(solve_us[settling])) if settling.any() else nan,
        "max_pieces": int(pieces.max()) if pieces.size else 0,
    }


#: Steps left out at the start of each timed repetition (caches, branch predictors).
WARMUP_STEPS = 50


def bench_plan(
    plan: Plan, steps: int | None, repeat: int, warmup: int = WARMUP_STEPS
) -> list[dict]:
    """Time every method of the plan's first scenario.

    Args:
        plan: A validated plan (its first scenario is the task).
        steps: Control steps per repetition (None: the whole scenario).
        repeat: Repetitions; the per-step figures pool all of them.
        warmup: Steps left out at the start of each repetition.

    Returns:
        One dict per method: medians and p90s in [µs], floor, ratio, real-time factor, the
        full step's tail and deadline misses (`step_tail`), for a network the split of its
        solve time into settling work (`settling_split`); with
        a ``[plant]``, the plant's forward dynamics (``plant_median_us``) and its cost over
        the bare Pinocchio pass's (``plant_over_pass``), on the same states; the optimality
        conditions computed after the loop (``conditions_us``, per step, min over the
        repetitions; `optimality.run_conditions`).
    """
    sc = plan.loaded.scenarios[0]
    robot = plan.robot
    dt = sc.simulation.dt
    deadline = dt if sc.simulation.deadline is None else sc.simulation.deadline
    full = sc.duration
    duration = full if steps is None else min(full, steps * dt)
    rows = []
    for spec in plan.methods:
        # Untimed warm-up run: loads compiled kernels and the backend's code before timing.
        simulate_scenario(plan, sc, spec, duration=min(duration, 20 * dt))
        parts = {p: [] for p in PARTS}
        solves, pieces = [], []
        full_step, floor, walls, simulated, status = [], [], [], 0.0, "ok"
        passes, plants, conds = [], [], []
        loop = "python"
        for _ in range(repeat):
            n_steps = int(round(duration / dt))
            prof = np.zeros((n_steps + 1, 5), dtype=np.int64)
            t0 = time.perf_counter()
            rec = simulate_scenario(plan, sc, spec, duration=duration, profile=prof)
            walls.append(time.perf_counter() - t0)
            # The optimality conditions run after the loop, on its records (not in the span).
            t0 = time.perf_counter()
            if conditions_of(plan, sc, spec, rec) is not None:
                conds.append((time.perf_counter() - t0) / max(len(rec.t), 1) * 1e6)
            simulated += rec.steps * dt
            status = rec.status
            loop = rec.loop
            k = min(rec.steps, n_steps)
            if k <= warmup:
                continue
            p = prof[warmup:k]
            d = np.diff(p, axis=1)
            for i, name in enumerate(PARTS):
                parts[name].append(d[:, i])
            full_step.append(p[:, 4] - p[:, 0])
            solves.append(p[:, 3] - p[:, 1])  # assembly + solve: the summary's span
            pieces.append(rec.iterations[warmup:k])
            bare = _floor_terms_ns(robot, rec.q[warmup:k], rec.qd[warmup:k])
            floor.append(bare + rec.solve_time_ns[warmup:k])
            if sc.plant.enabled:
                plant = build_plant(robot, sc.plant, plan.limits_of(sc).torque)
                passes.append(bare)
                plants.append(_plant_ns(plant, rec.q[warmup:k], rec.qd[warmup:k],
                                        rec.tau[warmup:k]))  # fmt: skip
        row = {"method": spec.label, "path": loop, "status": status}
        if full_step:
            fs = np.concatenate(full_step) / 1e3
            fl = np.concatenate(floor) / 1e3
            for name in PARTS:
                v = np.concatenate(parts[name]) / 1e3
                row[f"{name}_median_us"] = float(np.median(v))
                row[f"{name}_p90_us"] = float(np.percentile(v, 90))
            row["step_median_us"] = float(np.median(fs))
            row["step_p90_us"] = float(np.percentile(fs, 90))
            row.update(step_tail(np.concatenate(full_step), deadline))
            if getattr(spec.cls, "iterations_are", "") == "pieces":
                row.update(settling_split(np.concatenate(solves) / 1e3, np.concatenate(pieces)))
            row["floor_median_us"] = float(np.median(fl))
            row["step_over_floor"] = row["step_median_us"] / row["floor_median_us"]
        if conds:
            row["conditions_us"] = float(min(conds))  # per step, min over the repetitions
        if plants:
            row["plant_median_us"] = float(np.median(np.concatenate(plants)) / 1e3)
            row["pass_median_us"] = float(np.median(np.concatenate(passes)) / 1e3)
            row["plant_over_pass"] = row["plant_median_us"] / row["pass_median_us"]
        row["real_time_factor"] = simulated / sum(walls) if sum(walls) else float("nan")
        rows.append(row)
    return rows
