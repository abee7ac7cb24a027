"""Run a plan: every scenario × method, in this process or in worker processes, then the
results' files (summary, events, time series, config and metadata)."""

from __future__ import annotations

import json
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import tomli_w

from torqueopt_cli.core.loading import parse_config
from torqueopt_cli.core.robots import input_hashes
from torqueopt_cli.exceptions import ConfigError, failed_count, inaccurate_count, violated_count
from torqueopt_cli.methods import RUNTIME_METHODS
from torqueopt_cli.runner.build import build_robot_name
from torqueopt_cli.runner.case import CaseResult, case_timeseries, run_case, timeseries_format_of
from torqueopt_cli.runner.memory import (
    case_bytes,
    check_kept_memory,
    check_plan_memory,
    memory_limit,
)
from torqueopt_cli.runner.plan import Plan, make_plan, resolved_config
from torqueopt_cli.runtime.interrupts import stop_pool, worker_init, workers_starting
from torqueopt_cli.store.atomic import atomic_write_text, write_csv
from torqueopt_cli.store.outdir import staging_dir
from torqueopt_cli.store.provenance import metadata
from torqueopt_cli.store.schema import EVENT_COLUMNS, SUMMARY_COLUMNS
from torqueopt_cli.store.timeseries import timeseries_name, write_timeseries


def summary_frame(results: list[CaseResult]) -> pd.DataFrame:
    frame = pd.DataFrame([r.row for r in results], columns=list(SUMMARY_COLUMNS))
    return frame


def events_frame(results: list[CaseResult]) -> pd.DataFrame:
    rows = [e for r in results for e in r.events]
    return pd.DataFrame(rows, columns=list(EVENT_COLUMNS))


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
    for spec in plan.methods:
        if spec.cls in RUNTIME_METHODS.values():
            raise ConfigError(
                f"{plan.loaded.where}: methods ({spec.label})",
                "registered at runtime (register_method), so worker processes cannot load it; "
                "run with one job, or install it as a plug-in with an entry point",
            )


def uses_runtime_methods(plan: Plan) -> bool:
    """Whether any method of the plan was registered at runtime (`check_workers_can_run`)."""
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


def submission_order(plan: Plan) -> list[int]:
    """The order in which worker processes take the plan's cases: the methods whose first run
    compiles the most first (`Method.compile_seconds`), ties in the plan's order.

    With an empty kernel cache the workers then compile different methods' kernels at once
    instead of the same ones side by side (the quick start's first run: the LVI-PDNN's and
    the dual network's at once, then the rest); with a warm cache the order changes nothing
    but which worker runs what."""
    cost = {spec.label: float(getattr(spec.cls, "compile_seconds", 0.0)) for spec in plan.methods}
    return sorted(range(len(plan.cases)), key=lambda i: -cost.get(plan.cases[i][1].label, 0.0))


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
                        for index in submission_order(plan)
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


def run_metadata(plan: Plan, inputs: dict[str, str], summary: pd.DataFrame) -> dict:
    """``metadata.json`` of a run of `plan`: `store.provenance.metadata` and its own fields."""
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
            "violated": violated_count(summary["status"]),
        },
    )
