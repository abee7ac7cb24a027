"""Run a config: every scenario × method, then metrics and files."""

from __future__ import annotations

import json
import math
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import tomli_w

from torqueopt_cli.core.config import LoadedConfig, Scenario, parse_config
from torqueopt_cli.core.criteria import Criterion, resolve
from torqueopt_cli.core.limits import PhysicalLimits, physical_limits
from torqueopt_cli.core.plant import build_plant
from torqueopt_cli.core.robots import Robot, input_hashes
from torqueopt_cli.exceptions import COMPLETED, ConfigError, Status, failed_count, inaccurate_count
from torqueopt_cli.methods import StepProblem
from torqueopt_cli.methods.accuracy import PROFILES
from torqueopt_cli.runner.build import (
    MethodSpec,
    build_methods,
    build_robot,
    build_robot_name,
    build_trajectory,
    check_limit_reference,
    initial_state,
)
from torqueopt_cli.runner.metrics import critical_events, summarize
from torqueopt_cli.runner.optimality import (
    condition_summary,
    judged,
    own_multipliers,
    run_conditions,
    split_multipliers,
)
from torqueopt_cli.runtime.interrupts import stop_pool, worker_init, workers_starting
from torqueopt_cli.simulation import RunRecord, RunSize, failed_record, simulate
from torqueopt_cli.simulation.size import multiplier_count
from torqueopt_cli.store.atomic import atomic_write_text, write_csv
from torqueopt_cli.store.outdir import staging_dir
from torqueopt_cli.store.provenance import metadata
from torqueopt_cli.store.schema import EVENT_COLUMNS, SUMMARY_COLUMNS
from torqueopt_cli.store.timeseries import (
    DEFAULT_TIMESERIES_FORMAT,
    timeseries_frame,
    timeseries_name,
    write_timeseries,
)


@dataclass
class Plan:
    """A validated config turned into runnable pieces (nothing simulated yet)."""

    loaded: LoadedConfig
    robot: Robot
    methods: list[MethodSpec]
    initial: dict[str, tuple[np.ndarray, np.ndarray]]
    #: Per scenario: its velocity, acceleration and torque limits (`limits.physical_limits`).
    physical: dict[str, PhysicalLimits] = field(default_factory=dict)

    def limits_of(self, sc: Scenario) -> PhysicalLimits:
        """The scenario's `PhysicalLimits` (computed here for a plan built without them)."""
        if sc.name not in self.physical:
            self.physical[sc.name] = physical_limits(self.robot, sc, self.loaded.where)
        return self.physical[sc.name]

    def criterion_of(self, sc: Scenario, where: str | None = None) -> Criterion:
        """The scenario's resolved criterion (`criteria.resolve`: θ(0), the torque ranges)."""
        return resolve(sc.criterion, self.initial[sc.name][0], self.limits_of(sc).torque,
                       where or f"{self.loaded.where}: {sc.name}")  # fmt: skip

    @property
    def cases(self) -> list[tuple[str, MethodSpec]]:
        return [(s.name, m) for s in self.loaded.scenarios for m in self.methods]


def make_plan(loaded: LoadedConfig) -> Plan:
    """Check everything that can be checked without simulating.

    Raises:
        ConfigError: Robot, methods, initial states or limit conversion invalid.
    """
    source = loaded.where
    robot = build_robot(loaded)
    methods = build_methods(loaded)
    initial, physical = {}, {}
    for i, sc in enumerate(loaded.scenarios):
        initial[sc.name] = initial_state(robot, sc, source)
        physical[sc.name] = physical_limits(robot, sc, f"{source}: scenarios[{i}]")
        if sc.plant.enabled:  # its settings against the robot, before anything runs
            build_plant(robot, sc.plant, physical[sc.name].torque,
                        f"{source}: scenarios[{i}].plant")  # fmt: skip
        # Checked even with limits off: the critical-area events use the same edges.
        check_limit_reference(robot, sc, source)
    for spec in methods:
        try:
            method = spec.instantiate()
            method.reset(robot.n, robot.m)  # settings whose length depends on n, m
        except ConfigError as exc:  # 'methods.<name>.u0' → the config's file and entry
            own = f"methods.{spec.name}."
            field = exc.where[len(own) :] if exc.where.startswith(own) else None
            where = (f"{source}: methods ({spec.label}).{field}" if field
                     else f"{source}: {exc.where}")  # fmt: skip
            raise ConfigError(where, exc.reason, exc.value) from None
        except Exception:  # a plug-in's bug: its run's row says what (simulate)
            pass
        check_solver_options(spec, robot.n, robot.m, source)
    check_file_names(loaded, methods, source)
    plan = Plan(loaded, robot, methods, initial, physical)
    for i, sc in enumerate(loaded.scenarios):  # a criterion that cannot be had: before running
        plan.criterion_of(sc, f"{source}: scenarios[{i}]")
    return plan


def check_solver_options(spec: MethodSpec, n: int, m: int, source: str) -> None:
    """Try a QP backend's `solver_options` on a trivial problem before anything runs.

    A misspelt or invalid option would otherwise fail every run of the method at its first
    step (or, for a backend that ignores unknown options, change nothing silently).

    Raises:
        ConfigError: The backend refused the options (naming the method and the reason).
    """
    options = getattr(spec.settings, "solver_options", None)
    if not options:
        return
    method = spec.instantiate()
    method.reset(n, m)
    problem = StepProblem(np.eye(n), np.zeros(n), np.eye(m, n), np.ones(m), -10.0 * np.ones(n),
                          10.0 * np.ones(n))  # fmt: skip
    try:
        method.solve(problem, True)
    except Exception as exc:  # StepFailure included: this problem is trivially feasible
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(
            f"{source}: methods ({spec.label}).solver_options",
            f"the backend refused them on a trivial QP: {type(exc).__name__}: {reason}",
            options,
        ) from None


def check_file_names(loaded: LoadedConfig, methods: list[MethodSpec], source: str) -> None:
    """Refuse two runs whose time series would have the same file name.

    ``timeseries_name`` maps ``:`` to ``-`` and joins scenario and method with
    ``__``, so e.g. the label ``qp-daqp`` beside the method ``qp:daqp`` would share
    a file.

    Raises:
        ConfigError: Two (scenario, method) pairs give the same file name.
    """
    seen: dict[str, str] = {}
    for sc in loaded.scenarios:
        for spec in methods:
            name = timeseries_name(sc.name, spec.label)
            run = f"{sc.name} / {spec.label}"
            if name in seen:
                raise ConfigError(
                    f"{source}: methods",
                    f"runs {seen[name]} and {run} would write the same time series file "
                    f"{name}; give one of them another label or name",
                )
            seen[name] = run


@dataclass
class CaseResult:
    """One finished (scenario, method) run: its summary row, events and optionally records.

    Attributes:
        record: The run's records (None once freed by `run_plan`).
        timeseries: Its time series, when the caller keeps it in memory (`execute_plan`).
    """

    scenario: str
    method: str
    record: RunRecord
    row: dict
    events: list[dict] = field(default_factory=list)
    timeseries: pd.DataFrame | None = None


def simulate_scenario(
    plan: Plan,
    sc: Scenario,
    spec: MethodSpec,
    duration: float | None = None,
    profile: np.ndarray | None = None,
    on_step: Callable[[int, int], None] | None = None,
) -> RunRecord:
    """`simulation.simulate` of one method on one scenario, with the scenario's settings.

    Args:
        duration: Simulated time in [s] (default: the scenario's).
        profile: Per-step timing stamps (see `simulate`).
        on_step: Progress within the run (see `simulate`).
    """
    robot = plan.robot
    q0, qd0 = plan.initial[sc.name]
    try:
        method = spec.instantiate()
    except Exception as exc:  # a plug-in's bug ends its own run only
        message = f"method {spec.label!r}: setup raised {type(exc).__name__}: {exc}"
        return failed_record(robot.n, robot.m, sc.simulation.dt, "error", message)
    return simulate(
        robot,
        build_trajectory(sc, robot.tip_position(q0)),
        method,
        dt=sc.simulation.dt,
        duration=duration or sc.duration,
        q0=q0,
        qd0=qd0,
        limits=sc.joint_limits,
        feedback=sc.feedback,
        integrator=sc.simulation.integrator,
        singularity_threshold=sc.simulation.singularity_threshold,
        profile=profile,
        use_compiled=sc.simulation.compiled,
        label=spec.label,
        physical=plan.limits_of(sc),
        plant=build_plant(robot, sc.plant, plan.limits_of(sc).torque) if sc.plant.enabled else None,
        criterion=plan.criterion_of(sc),
        on_step=on_step,
    )


def run_case(
    plan: Plan,
    scenario_name: str,
    spec: MethodSpec,
    on_step: Callable[[int, int], None] | None = None,
) -> CaseResult:
    """Simulate one (scenario, method) and compute its metrics (`on_step`: see `simulate`)."""
    sc = next(s for s in plan.loaded.scenarios if s.name == scenario_name)
    robot = plan.robot
    rec = simulate_scenario(plan, sc, spec, on_step=on_step)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged run's huge values
        metrics = summarize(rec, robot.lower, robot.upper, physical=plan.limits_of(sc))
        metrics.update(accuracy_metrics(plan, sc, spec, rec, metrics["status"]))
    row = {"scenario": sc.name, "method": spec.label, **metrics}
    events = [
        {"scenario": sc.name, "method": spec.label, **e}
        for e in critical_events(rec, robot.lower, robot.upper, sc.joint_limits)
    ]
    return CaseResult(sc.name, spec.label, rec, row, events)


def conditions_of(plan: Plan, sc: Scenario, spec: MethodSpec, rec: RunRecord):
    """The run's per-step optimality conditions (`optimality.run_conditions`, with the
    method's own multipliers where it has them), or None (off, or nothing to measure)."""
    if not sc.simulation.optimality:
        return None
    n, m = plan.robot.n, plan.robot.m
    own = None
    if rec.multipliers is not None and len(rec.t):  # the method's own, as it solved
        own = split_multipliers(rec.multipliers, n, m)
    elif rec.state is not None and len(rec.t):
        physical = plan.limits_of(sc)
        try:
            own = spec.cls.state_multipliers(rec.state, n, m)
        except Exception:  # a plug-in's bug: its multipliers are recovered instead
            own = None
        p = n if physical.torque_on else 0
        own = own_multipliers(own, len(rec.qdd), n, m, p) if own is not None else None
    return run_conditions(rec, plan.limits_of(sc), plan.criterion_of(sc), own)


def accuracy_metrics(
    plan: Plan, sc: Scenario, spec: MethodSpec, rec: RunRecord, status: str
) -> dict[str, object]:
    """The run's accuracy columns: its profile, the max and median of its steps' optimality
    conditions (`optimality`), and status ``inaccurate`` (with the reason as its message)
    when a run that ended ``ok`` exceeds its profile's tolerances."""
    profile = getattr(spec.settings, "accuracy", None)
    if not isinstance(profile, str) or profile not in PROFILES:
        profile = None  # a plug-in's own setting named 'accuracy': not one of the profiles
    try:
        cond = conditions_of(plan, sc, spec, rec)
    except Exception as exc:  # records a method left unmeasurable cost its own row only
        out = {"accuracy": profile or "", **condition_summary(None)}
        if status in COMPLETED:
            out["status"] = Status.ERROR
            out["message"] = (f"{spec.label}: its optimality conditions could not be measured "
                              f"({type(exc).__name__}: {exc})")  # fmt: skip
        return out
    out: dict[str, object] = {"accuracy": profile or "", **condition_summary(cond)}
    reason = judged(out, profile) if status == "ok" and cond is not None else None
    if reason:
        out["status"] = Status.INACCURATE
        out["message"] = f"{profile}: {reason}"
    return out


def summary_frame(results: list[CaseResult]) -> pd.DataFrame:
    frame = pd.DataFrame([r.row for r in results], columns=list(SUMMARY_COLUMNS))
    return frame


def events_frame(results: list[CaseResult]) -> pd.DataFrame:
    rows = [e for r in results for e in r.events]
    return pd.DataFrame(rows, columns=list(EVENT_COLUMNS))


def state_names(spec: MethodSpec, n: int, m: int) -> list[str] | None:
    """Time-series column names of the method's state (None: no state recorded).

    A method's own ``state_names(n, m)`` when it gives `state_size` distinct strings,
    else ``u1, u2, …``.
    """
    try:
        method = spec.instantiate()
        k = method.state_size(n, m)
    except Exception:  # a plug-in's bug: its run recorded no state either (simulate)
        return None
    if not isinstance(k, int) or isinstance(k, bool) or k <= 0:
        return None
    names = getattr(method, "state_names", None)
    try:
        given = list(names(n, m)) if callable(names) else None
    except Exception:  # a plug-in's bug costs its column names only
        given = None
    if given is None or len(given) != k or not all(isinstance(x, str) for x in given):
        return [f"u{i + 1}" for i in range(k)]
    return given if len(set(given)) == k else [f"u{i + 1}" for i in range(k)]


def case_timeseries(plan: Plan, res: CaseResult, spec: MethodSpec) -> pd.DataFrame:
    """The time series of a finished case (its records still held), as written to CSV."""
    n, m = plan.robot.n, plan.robot.m
    return timeseries_frame(res.record, plan.robot.joint_names, state_names(spec, n, m))


def timeseries_format_of(sc: Scenario, fmt: str | None = None) -> str:
    """The format a scenario's time series is written in: `fmt` (``--timeseries``), else
    the scenario's ``simulation.timeseries_format``, else the default (Parquet)."""
    return fmt or sc.simulation.timeseries_format or DEFAULT_TIMESERIES_FORMAT


def _finish_case(
    plan: Plan,
    index: int,
    stage: Path | None,
    timeseries: bool | None,
    in_memory: bool = False,
    fmt: str | None = None,
    on_step: Callable[[str, str, int, int], None] | None = None,
) -> CaseResult:
    """Run case `index` of the plan; write its time series into `stage` (in format `fmt`,
    see `timeseries_format_of`) and/or keep it in the result (`in_memory`), if the
    scenario (or `timeseries`) keeps one. `on_step` gets (scenario, method, steps done,
    steps in all) as the run goes."""
    scenario, spec = plan.cases[index]
    step = None if on_step is None else lambda k, n: on_step(scenario, spec.label, k, n)
    res = run_case(plan, scenario, spec, step)
    sc = next(s for s in plan.loaded.scenarios if s.name == scenario)
    keep = sc.simulation.timeseries if timeseries is None else timeseries
    if keep and (stage is not None or in_memory):
        frame = case_timeseries(plan, res, spec)
        if stage is not None:
            name = timeseries_name(scenario, spec.label, timeseries_format_of(sc, fmt))
            write_timeseries(stage / "timeseries" / name, frame)
        if in_memory:
            res.timeseries = frame
    res.record = None  # type: ignore[assignment]  # free the arrays early
    return res


_WORKER_PLANS: dict[str, Plan] = {}


def _case_in_worker(
    raw: dict, source: str, path: Path | None, index: int, stage: Path | None,
    timeseries: bool | None, in_memory: bool = False, fmt: str | None = None,
) -> CaseResult:  # fmt: skip
    """One case in a worker process, re-planned there (Pinocchio models do not pickle)."""
    key = json.dumps([raw, str(path)], sort_keys=True, default=str)
    plan = _WORKER_PLANS.get(key)
    if plan is None:
        plan = _WORKER_PLANS[key] = make_plan(parse_config(raw, source, path))
    return _finish_case(plan, index, stage, timeseries, in_memory, fmt)


def check_workers_can_run(plan: Plan) -> None:
    """Refuse worker processes for a plan with a method registered at runtime.

    A worker re-plans the config in a fresh interpreter, where only the built-in and
    entry-point methods exist (`methods.register_method` registers in this process only).

    Raises:
        ConfigError: Naming the method and what to do instead.
    """
    from torqueopt_cli.methods import RUNTIME_METHODS

    for spec in plan.methods:
        if spec.cls in RUNTIME_METHODS.values():
            raise ConfigError(
                f"{plan.loaded.where}: methods ({spec.label})",
                "registered at runtime (register_method), so worker processes cannot load it; "
                "run with one job, or install it as a plug-in with an entry point",
            )


def uses_runtime_methods(plan: Plan) -> bool:
    """Whether any method of the plan was registered at runtime (`check_workers_can_run`)."""
    from torqueopt_cli.methods import RUNTIME_METHODS

    return any(spec.cls in RUNTIME_METHODS.values() for spec in plan.methods)


#: Below this many control steps in all, worker processes cost more than they save.
PARALLEL_MIN_STEPS = 50_000


def total_steps(plan: Plan) -> int:
    """Control steps of every case of the plan (rk4 counted four times)."""
    total = 0
    for sc in plan.loaded.scenarios:
        stages = 4 if sc.simulation.integrator == "rk4" else 1
        total += stages * sc.steps * len(plan.methods)
    return total


def auto_jobs(
    plan: Plan,
    timeseries: bool | None = None,
    max_memory: float | None = None,
    fmt: str | None = None,
) -> int:
    """The CPU count for a plan of `PARALLEL_MIN_STEPS` steps or more in all, else 1.

    Fewer when that many runs at once would need more memory than the limit (see
    `check_memory`; `timeseries`, `max_memory` [GB] and `fmt` as there).
    """
    if len(plan.cases) < 2 or total_steps(plan) < PARALLEL_MIN_STEPS:
        return 1
    if uses_runtime_methods(plan):  # workers cannot load such a method
        return 1
    jobs = min(os.cpu_count() or 1, len(plan.cases))
    sizes = sorted((b for _, b in case_bytes(plan, timeseries, fmt)), reverse=True)
    limit, _ = memory_limit(max_memory)
    while jobs > 1 and sum(sizes[:jobs]) > limit:
        jobs -= 1
    return jobs


# --------------------------------------------------------------------------- memory

#: The memory limit when the machine's RAM cannot be read, in [B].
FALLBACK_MEMORY_LIMIT = 8e9


#: Memory limits of this process's control group (cgroup v2, then v1), read where present.
CGROUP_LIMITS = ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes")


def physical_memory() -> int | None:
    """The memory this process may use in [B]: the RAM, or a smaller cgroup limit.

    A container or a batch job (SLURM, Kubernetes) is often limited below the machine's
    RAM. None where the OS does not say (no ``os.sysconf`` and no cgroup limit).
    """
    sizes = []
    try:
        sizes.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        pass
    for path in CGROUP_LIMITS:
        try:
            sizes.append(int(Path(path).read_text().strip()))  # "max" (no limit): ValueError
        except (OSError, ValueError):
            continue
    sizes = [x for x in sizes if x > 0]
    return min(sizes) if sizes else None


def memory_limit(max_memory: float | None = None) -> tuple[float, str]:
    """The memory the records of the runs in flight may take, in [B], and where it comes from.

    Args:
        max_memory: The limit in [GB] (``--max-memory``); default: half the memory this
            process may use (`physical_memory`; `FALLBACK_MEMORY_LIMIT` where unknown).
    """
    if max_memory is not None:
        # Checked here too (every caller's path): a NaN limit would refuse nothing.
        if not (isinstance(max_memory, int | float) and math.isfinite(max_memory)
                and max_memory > 0):  # fmt: skip
            raise ConfigError("--max-memory", "expected a finite number of GB above 0",
                              max_memory)  # fmt: skip
        return max_memory * 1e9, "--max-memory"
    ram = physical_memory()
    if ram is None:
        return FALLBACK_MEMORY_LIMIT, "the default"
    return ram / 2, f"the default: half of the {ram / 1e9:.3g} GB of memory"


def run_size(plan: Plan, sc: Scenario, spec: MethodSpec) -> RunSize:
    """What sets the memory of one case of the plan (`simulation.RunSize`)."""
    n, m = plan.robot.n, plan.robot.m
    try:
        k_state = spec.instantiate().state_size(n, m)
        k_state = k_state if isinstance(k_state, int) and k_state > 0 else 0
    except Exception:  # a plug-in's bug: its run records no state (simulate)
        k_state = 0
    rk4 = sc.simulation.integrator == "rk4"
    rows = "rows" in spec.cls.constraints and plan.limits_of(sc).torque_on
    records = bool(getattr(spec.cls, "records_multipliers", False))
    k_mult = multiplier_count(records, n, m, rows, sc.plant.enabled)
    return RunSize(n, m, k_state, sc.steps, rk4, sc.joint_limits.enabled, sc.plant.enabled, k_mult)


def case_bytes(
    plan: Plan, timeseries: bool | None = None, fmt: str | None = None
) -> list[tuple[str, int]]:
    """(case name, estimated peak memory of its records in [B]) for every case of the plan.

    Args:
        timeseries: The time series are written (default: each scenario's setting).
        fmt: Their format (default: each scenario's, `timeseries_format_of`).
    """
    out = []
    by_name = {s.name: s for s in plan.loaded.scenarios}
    for name, spec in plan.cases:
        sc = by_name[name]
        keep = sc.simulation.timeseries if timeseries is None else timeseries
        size = run_size(plan, sc, spec).bytes(keep, timeseries_format_of(sc, fmt))
        out.append((f"scenarios.{name} × {spec.label}", size))
    return out


def check_plan_memory(
    plan: Plan,
    jobs: int = 1,
    timeseries: bool | None = None,
    max_memory: float | None = None,
    fmt: str | None = None,
) -> None:
    """`check_memory` of a plan's cases (`timeseries` and `fmt` as in `case_bytes`)."""
    writes = any(s.simulation.timeseries for s in plan.loaded.scenarios)
    writes = writes if timeseries is None else timeseries
    drop = "--no-timeseries or simulation.timeseries = false" if writes else ""
    check_memory(case_bytes(plan, timeseries, fmt), plan.loaded.where, jobs, max_memory, drop=drop)


def check_memory(
    cases: list[tuple[str, int]],
    where: str,
    jobs: int = 1,
    max_memory: float | None = None,
    *,
    drop: str = "",
) -> None:
    """Refuse, before anything runs, runs whose records would not fit in memory.

    The records of a run are held in memory until its metrics and time series are
    written (`simulation.RunSize.bytes` estimates their peak); with `jobs` runs at once,
    the `jobs` largest count together.

    Args:
        cases: (name, bytes) per case (`case_bytes`).
        where: The config, for the message.
        jobs: Runs at once.
        max_memory: The limit in [GB] (default: see `memory_limit`).
        drop: How to drop the time series, when some case keeps it (e.g. ``--no-timeseries``).

    Raises:
        ConfigError: One line with the estimate, the limit and how to raise it.
    """
    if not cases:
        return
    limit, origin = memory_limit(max_memory)
    ranked = sorted(cases, key=lambda c: c[1], reverse=True)
    name, largest = ranked[0]
    fix = "raise the limit with --max-memory GB, or shorten the run (simulation.duration), "
    fix += "raise simulation.dt" + (f" or drop the time series ({drop})" if drop else "")
    if largest > limit:
        raise ConfigError(
            f"{where}: {name}",
            f"its records need ~{largest / 1e9:.3g} GB, above the memory limit of "
            f"{limit / 1e9:.3g} GB ({origin}); {fix}",
        )
    jobs = min(jobs, len(ranked))
    together = sum(b for _, b in ranked[:jobs])
    if jobs > 1 and together > limit:
        fits = 1
        while sum(b for _, b in ranked[: fits + 1]) <= limit:
            fits += 1
        raise ConfigError(
            where,
            f"{jobs} runs at once (--jobs {jobs}) need ~{together / 1e9:.3g} GB of records, "
            f"above the memory limit of {limit / 1e9:.3g} GB ({origin}); run at most {fits} "
            f"at once (--jobs {fits}) or raise the limit with --max-memory GB",
        )


@dataclass
class PlanOutput:
    """What `execute_plan` returns.

    Attributes:
        summary: One row per case (`SUMMARY_COLUMNS`), in the plan's case order.
        events: The critical-area episodes (`EVENT_COLUMNS`).
        timeseries: Each kept run's time series by (scenario, method label), when kept in
            memory (``in_memory=True``); else empty.
        metadata: What ``metadata.json`` holds (written there when there is a folder).
    """

    summary: pd.DataFrame
    events: pd.DataFrame
    timeseries: dict[tuple[str, str], pd.DataFrame]
    metadata: dict


def run_plan(
    plan: Plan,
    out: Path | None,
    force: bool = False,
    on_case: Callable[[CaseResult], None] | None = None,
    timeseries: bool | None = None,
    jobs: int = 1,
    max_memory: float | None = None,
    timeseries_format: str | None = None,
    on_step: Callable[[str, str, int, int], None] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Run every case; write the results directory when `out` is given.

    The summary and events frames of `execute_plan` (arguments as there; without `out`
    no time series is made).
    """
    done = execute_plan(
        plan, out, force, on_case, timeseries, jobs, max_memory,
        timeseries_format=timeseries_format, on_step=on_step,
    )  # fmt: skip
    return done.summary, done.events


def execute_plan(
    plan: Plan,
    out: Path | None,
    force: bool = False,
    on_case: Callable[[CaseResult], None] | None = None,
    timeseries: bool | None = None,
    jobs: int = 1,
    max_memory: float | None = None,
    in_memory: bool = False,
    timeseries_format: str | None = None,
    on_step: Callable[[str, str, int, int], None] | None = None,
) -> PlanOutput:
    """Run every case; write the results directory when `out` is given.

    Args:
        plan: From `make_plan`.
        out: Results directory, or None to keep results in memory only.
        force: Replace `out` if it is a torqueopt results directory (`outdir.check_target`).
        on_case: Called after each case (progress).
        timeseries: Make per-run time series (default: the scenario's setting): written
            to `out`, and kept in memory with `in_memory`.
        jobs: Worker processes; above 1 the cases run in parallel (each worker re-plans
            the config and writes its cases' time series), with the same results.
        max_memory: Memory limit of the records of the runs in flight in [GB] (default:
            half the RAM; see `check_memory`), and of the time series kept in memory.
        in_memory: Keep every run's time series in `PlanOutput.timeseries`.
        timeseries_format: ``"parquet"`` or ``"csv"`` for every written time series
            (default: each scenario's ``simulation.timeseries_format``, else Parquet).
        on_step: Progress within each run: (scenario, method, steps done, steps in all),
            ~200 calls a run; with one job only (worker processes report whole cases).

    Returns:
        Summary, events, the time series kept in memory and the metadata.

    Raises:
        ResultsError: `out` may not be written (`outdir.check_target`), or another
            torqueopt process is writing it.
        ConfigError: The runs would need more memory than the limit (nothing is run), or
            worker processes for a method registered at runtime.
    """
    made = out is not None or in_memory
    keep = timeseries if made else False  # nowhere to put a time series: none made
    # Writing a CSV takes more than the frame (`RunSize.bytes`); the frames kept: below.
    check_plan_memory(plan, jobs, keep if out is not None else False, max_memory, timeseries_format)
    if in_memory:
        check_kept_memory(plan, timeseries, max_memory)
    if jobs > 1 and len(plan.cases) > 1:
        check_workers_can_run(plan)
    inputs = input_hashes(build_robot_name(plan.loaded))  # the files read, before the runs

    def execute(stage: Path | None) -> list[CaseResult]:
        count = len(plan.cases)
        if jobs <= 1 or count <= 1:
            results = []
            for index in range(count):
                results.append(
                    _finish_case(plan, index, stage, keep, in_memory, timeseries_format, on_step)
                )
                if on_case:
                    on_case(results[-1])
            return results
        loaded = plan.loaded
        source = loaded.where
        done: dict[int, CaseResult] = {}
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=min(jobs, count),
            mp_context=context,
            initializer=worker_init,
            initargs=(os.getpid(),),
        ) as pool:
            try:
                with workers_starting():
                    futures = {
                        pool.submit(
                            _case_in_worker, loaded.raw, source, loaded.path, index, stage,
                            keep, in_memory, timeseries_format,
                        ): index
                        for index in range(count)
                    }  # fmt: skip
                for future in as_completed(futures):
                    res = done[futures[future]] = future.result()
                    if on_case:
                        on_case(res)
            except BaseException:  # an interrupt, a failed case: end the others now
                stop_pool(pool)
                raise
        return [done[i] for i in range(count)]

    def finish(results: list[CaseResult]) -> PlanOutput:
        summary = summary_frame(results)
        kept = {(r.scenario, r.method): r.timeseries for r in results if r.timeseries is not None}
        return PlanOutput(summary, events_frame(results), kept, run_metadata(plan, inputs, summary))

    if out is None:
        return finish(execute(None))
    with staging_dir(out, force) as stage:
        done = finish(execute(stage))
        write_csv(stage / "events.csv", done.events)
        atomic_write_text(stage / "config.toml", tomli_w.dumps(resolved_config(plan)))
        atomic_write_text(stage / "metadata.json", json.dumps(done.metadata, indent=2) + "\n")
        # Last: a folder without its summary is never read as results.
        write_csv(stage / "summary.csv", done.summary)
    return done


def resolved_config(plan: Plan) -> dict:
    """The config a run writes (``config.toml``): `LoadedConfig.resolved` with each method
    row as run, every setting and default spelt out (`MethodSpec.resolved`; ``qp:*``
    expanded), so that a rerun from it is the same run."""
    data = plan.loaded.resolved()
    # A URDF path relative to the config's folder, absolute: config.toml lies elsewhere.
    data["robot"]["name"] = build_robot_name(plan.loaded)
    data["methods"] = [spec.resolved() for spec in plan.methods]
    return data


def run_metadata(plan: Plan, inputs: dict[str, str], summary: pd.DataFrame) -> dict:
    """``metadata.json`` of a run of `plan` (`provenance.metadata` and the run's own fields)."""
    return metadata(
        plan.loaded.digest(),
        {
            "config_name": plan.loaded.name,
            "config_path": str(plan.loaded.path.resolve()) if plan.loaded.path else None,
            "robot": plan.robot.name,
            "inputs": inputs,
            "cases": len(summary),
            "failed": failed_count(summary["status"]),
            "inaccurate": inaccurate_count(summary["status"]),
        },
    )


def check_kept_memory(
    plan: Plan,
    timeseries: bool | None = None,
    max_memory: float | None = None,
    *,
    what: str | None = None,
    drop: str = "timeseries=False, or write them to a folder",
) -> None:
    """Refuse a run whose time series, all kept in memory at once, would not fit.

    Each kept frame takes 8 B per value (`simulation.RunSize.timeseries_columns` per row);
    the largest run's records are held beside them while it runs. `what` names them in
    the message, `drop` says how to leave the time series out ("": no such way).

    Raises:
        ConfigError: As `check_memory`, for the frames kept and the largest run together.
    """
    by_name = {s.name: s for s in plan.loaded.scenarios}
    frames, peak = 0, 0
    for name, spec in plan.cases:
        sc = by_name[name]
        size = run_size(plan, sc, spec)
        peak = max(peak, size.bytes(False))
        if sc.simulation.timeseries if timeseries is None else timeseries:
            frames += 8 * size.timeseries_columns() * (size.steps + 1)
    what = what or f"the time series of {len(plan.cases)} runs kept in memory"
    check_memory([(what, frames + peak)], plan.loaded.where, 1, max_memory, drop=drop)
