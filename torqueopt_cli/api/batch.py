"""Config files run and checked as ``torqueopt run`` and ``torqueopt validate`` do them.

`plan_runs` validates every config, chooses each one's workers, checks memory and results
folders before anything runs, and returns a `RunBatch` whose runs the command then starts
one by one (its progress bars and tables in between); `validated` checks config files
(plain or sweep) without running them. Errors name the command's options.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from torqueopt_cli.api import args
from torqueopt_cli.core.loading import load_config, parse_config, read_toml
from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.runner.execute import auto_jobs, run_plan
from torqueopt_cli.runner.memory import check_memory, check_plan_memory
from torqueopt_cli.runner.plan import Plan, make_plan
from torqueopt_cli.store.outdir import check_target
from torqueopt_cli.sweep.plan import plan_sweep


@dataclass(frozen=True)
class PlannedRun:
    """One config's run, checked: its plan, its results folder and its worker count."""

    plan: Plan
    target: Path
    jobs: int


@dataclass(frozen=True)
class RunBatch:
    """The runs of ``torqueopt run``, every one checked before the first starts.

    Attributes:
        runs: One `PlannedRun` per config, in the order given.
        force: Replace each results folder if torqueopt wrote it.
        timeseries: False: no time series (``--no-timeseries``); None: each scenario's.
        timeseries_format: ``parquet``, ``csv`` or None (the config's).
        max_memory: Memory limit in [GB], or None (half the RAM).
    """

    runs: list[PlannedRun]
    force: bool
    timeseries: bool | None
    timeseries_format: str | None
    max_memory: float | None

    @property
    def targets(self) -> list[Path]:
        """The results folders, in the order of the runs."""
        return [r.target for r in self.runs]

    @property
    def plots(self) -> bool:
        """Whether any run writes time series (figures can be drawn from them)."""
        return self.timeseries is not False and any(
            sc.simulation.timeseries for r in self.runs for sc in r.plan.loaded.scenarios
        )

    def run(
        self,
        item: PlannedRun,
        on_case: Callable | None = None,
        on_step: Callable | None = None,
    ) -> pd.DataFrame:
        """Run one of `runs` into its results folder; its summary.

        Args:
            item: The run.
            on_case: Called with each finished case (`runner.CaseResult`).
            on_step: Called with (scenario, method, step, steps) within a run (one job).
        """
        summary, _ = run_plan(
            item.plan,
            item.target,
            force=self.force,
            on_case=on_case,
            timeseries=self.timeseries,
            jobs=item.jobs,
            max_memory=self.max_memory,
            timeseries_format=self.timeseries_format,
            on_step=on_step,
        )
        return summary


def plan_runs(
    configs: list[Path],
    out_dir: Path | None,
    *,
    force: bool,
    timeseries: bool | None,
    timeseries_format: str | None,
    jobs: int | None,
    max_memory: float | None,
) -> RunBatch:
    """Every config validated, its workers chosen and its memory and results folder
    checked, before anything runs (``torqueopt run``).

    Args:
        configs: TOML config files.
        out_dir: The results folder (several configs: one sub-folder each by config
            name); None: ``results/<config name>``.
        force: Replace a results folder if torqueopt wrote it (``--force``).
        timeseries: False for none (``--no-timeseries``); None: each scenario's choice.
        timeseries_format: ``parquet``, ``csv`` (``--timeseries``) or None.
        jobs: Worker processes (``-j``); None: `runner.auto_jobs` for each config.
        max_memory: Memory limit in [GB] (``--max-memory``), or None.

    Raises:
        ConfigError: An invalid config, a format with ``--no-timeseries``, runs that
            would not fit in memory.
        ResultsError: A folder that may not be written, or two configs writing one.
    """
    args.timeseries_format(timeseries, timeseries_format, cli=True)
    plans = [make_plan(load_config(c)) for c in configs]  # validate all before running any
    for plan in plans:
        args.timeseries_written(plan.loaded, timeseries, timeseries_format, cli=True)
    fmt = timeseries_format
    workers = [
        jobs if jobs is not None else auto_jobs(p, timeseries, max_memory, fmt) for p in plans
    ]
    for plan, n_jobs in zip(plans, workers, strict=True):  # before anything runs
        check_plan_memory(plan, n_jobs, timeseries, max_memory, fmt)
    targets = []
    for plan in plans:
        if out_dir is None:
            target = Path("results") / plan.loaded.name
        elif len(plans) == 1:
            target = out_dir
        else:
            target = out_dir / plan.loaded.name
        check_target(target, force)  # every target before anything runs
        targets.append(target)
    seen: dict[Path, str] = {}
    for plan, target in zip(plans, targets, strict=True):
        key = target.resolve()
        if key in seen:
            raise ResultsError(str(target), f"{seen[key]} and {plan.loaded.where} would both "
                               f"write this results directory (both named '{plan.loaded.name}'); "
                               "give them distinct names, or run them one at a time")  # fmt: skip
        seen[key] = plan.loaded.where
    runs = [PlannedRun(*item) for item in zip(plans, targets, workers, strict=True)]
    return RunBatch(runs, force, timeseries, timeseries_format, max_memory)


def validated(configs: list[Path], max_memory: float | None) -> Iterator[str]:
    """Check config files without running them (``torqueopt validate``): one line for each
    config that passes, given as it passes.

    Args:
        configs: TOML config files (plain or with a ``[sweep]`` table).
        max_memory: Memory limit in [GB] for one run (``--max-memory``), or None.

    Raises:
        ConfigError: An invalid config, or a run too large for memory.
    """
    for c in configs:
        raw = read_toml(c)
        if "sweep" in raw:
            sweep = plan_sweep(raw, str(c), Path(c))
            check_memory(sweep.case_bytes(False), str(c), 1, max_memory)
            yield (
                f"{c}: ok (sweep: {sweep.grid_points} grid points, {len(sweep.cases)} cases "
                f"on {sweep.robot})"
            )
            continue
        plan = make_plan(parse_config(raw, str(c), Path(c)))
        check_plan_memory(plan, 1, None, max_memory)
        yield (
            f"{c}: ok ({len(plan.loaded.scenarios)} scenarios × {len(plan.methods)} methods "
            f"= {len(plan.cases)} runs on {plan.robot.name})"
        )


__all__ = ["PlannedRun", "RunBatch", "plan_runs", "validated"]
