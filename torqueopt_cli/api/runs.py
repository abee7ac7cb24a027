"""Runs for the Python API: `run` (every scenario × method of a config, in memory or into
a results folder) and `simulate_one` (one method on one trajectory, as a `Run`).

Everything goes through the code ``torqueopt run`` and ``torqueopt compare`` use: the same
validation and errors (`ConfigError`, `ResultsError`, `CompareError`, all
`TorqueoptError`), the same simulation, and for a folder the same writer with the same
safety rules (marker, lock, ``force``, atomic rename: `outdir`).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from torqueopt_cli.api import args
from torqueopt_cli.api.config import Config, load_config
from torqueopt_cli.api.results import Results, load_results, typed_events, typed_summary
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.runner.case import case_timeseries, run_case
from torqueopt_cli.runner.execute import auto_jobs, execute_plan
from torqueopt_cli.runner.memory import check_kept_memory
from torqueopt_cli.runner.plan import resolved_config
from torqueopt_cli.simulation.records import RunRecord
from torqueopt_cli.store.outdir import check_target
from torqueopt_cli.store.schema import SUMMARY_COLUMNS

__all__ = ["Run", "run", "simulate_one"]


def run(
    config: Config | str | Path | Mapping[str, Any],
    out: str | Path | None = None,
    *,
    force: bool = False,
    timeseries: bool | None = None,
    jobs: int | None = 1,
    max_memory: float | None = None,
    progress: Callable[[str, str], None] | None = None,
    timeseries_format: str | None = None,
) -> Results:
    """Run every scenario × method of a config, in memory or into a results folder.

    Args:
        config: A `Config`, or what `load_config` takes (a TOML path or a dict).
        out: A results folder to write, exactly as ``torqueopt run --out`` writes it (the
            same files; an existing folder only with `force`, and only one torqueopt
            wrote; never the working or home directory). None: keep everything in memory.
        force: Replace `out` if it is a torqueopt results directory (``--force``).
        timeseries: Make each run's time series (default: each scenario's
            ``simulation.timeseries``, true by default). In memory they are all kept,
            ~8 B per value (checked against the memory limit before anything runs).
        jobs: Worker processes (``-j``); None: as the CLI chooses (every core for
            50 000 steps or more in all). A method from `register_method` runs with
            one job only.
        max_memory: Memory limit in [GB] (``--max-memory``; default half the RAM).
        progress: Called with (scenario, method) after each run.
        timeseries_format: ``"parquet"`` or ``"csv"``, the files written to `out`
            (``--timeseries``; default: the config's ``simulation.timeseries_format``,
            else Parquet). Either reads back bit for bit.

    Returns:
        The results: for `out`, those read back from the folder (`load_results`).

    Raises:
        ConfigError: An invalid config, or runs that would not fit in memory.
        ResultsError: `out` may not be written, or another process is writing it.
    """
    jobs, max_memory = args.jobs(jobs), args.max_memory(max_memory)
    if timeseries is not None and not isinstance(timeseries, bool):
        raise ConfigError("timeseries", "expected True, False or None", timeseries)
    if progress is not None and not callable(progress):
        raise ConfigError("progress", "expected a function of (scenario, method) or None",
                          type(progress).__name__)  # fmt: skip
    args.timeseries_format(timeseries, timeseries_format)
    out = None if out is None else args.path(out, "out")
    config = load_config(config)
    plan = config.plan
    config.check_registered()
    if out is not None:  # in memory no file is written: a format changes nothing there anyway
        args.timeseries_written(config.loaded, timeseries, timeseries_format)
    if jobs is None:
        jobs = auto_jobs(
            plan, timeseries if out is not None else False, max_memory, timeseries_format
        )
    on_case = (lambda res: progress(res.scenario, res.method)) if progress else None
    if out is not None:
        check_target(out, force)  # before anything runs, as `torqueopt run`
        with config.running():
            execute_plan(
                plan, out, force, on_case, timeseries, jobs, max_memory,
                timeseries_format=timeseries_format,
            )  # fmt: skip
        return load_results(out)
    with config.running():
        done = execute_plan(plan, None, False, on_case, timeseries, jobs, max_memory,
                            in_memory=True)  # fmt: skip
    return Results(
        typed_summary(done.summary),
        typed_events(done.events),
        done.timeseries,
        done.metadata,
        resolved_config(plan),
    )


@dataclass(frozen=True, eq=False)  # DataFrames have no single truth value
class Run:
    """One method on one trajectory (`simulate_one`).

    Attributes:
        summary: Its summary row (status, errors in [m], torques in [N·m], times …).
        events: Its critical-area episodes.
        timeseries: Its time series (columns as in ``timeseries/*.csv``).
        record: The raw per-step arrays (`simulation.RunRecord`: H, b, J … included).
        config: The config it ran, for `run` or the CLI to repeat it.
    """

    summary: pd.Series
    events: pd.DataFrame
    timeseries: pd.DataFrame
    record: RunRecord
    config: Config

    @property
    def status(self) -> str:
        """``ok``, or why the run stopped (``infeasible``, ``singular``, …)."""
        return str(self.summary["status"])

    def __repr__(self) -> str:
        s = self.summary
        return (f"Run({s['method']!r} on {s['scenario']!r}: {self.status}, {s['steps']} steps, "
                f"max position error {s['max_position_error_m']:.3g} m)")  # fmt: skip


#: `simulate_one`'s control period when none is given [s].
DEFAULT_DT = 1e-3

#: How `simulate_one` names its arguments in errors: config locations → argument names.
_ARGUMENT_NAMES = ((r": scenarios(\[0\]|\.[^.]+)\.", ": "), (r": methods(\[0\])?", ": method"))


def simulate_one(
    robot: str | Mapping[str, Any] = "puma560",
    trajectory: Mapping[str, Any] | None = None,
    method: str | Mapping[str, Any] = "pseudoinverse",
    *,
    settings: Mapping[str, Any] | None = None,
    duration: float | None = None,
    dt: float | None = None,
    simulation: Mapping[str, Any] | None = None,
    joint_limits: bool | Mapping[str, Any] = True,
    feedback: Mapping[str, Any] | None = None,
    plant: Mapping[str, Any] | None = None,
    criterion: str | Mapping[str, Any] | None = None,
    max_memory: float | None = None,
) -> Run:
    """Run one method on one trajectory and return its records and metrics.

    The same run as a config with one scenario and one method (`Run.config`).

    Args:
        robot: ``puma560``, ``panda``, a URDF path, or a ``[robot]`` table as a dict
            (``{"name": "panda", "task": "pose"}``, with ``joint_limits={"reference":
            "midpoint"}``: the Panda's joint 4 range does not straddle 0).
        trajectory: A scenario's ``trajectory`` table, e.g. ``{"kind": "circle",
            "radius": 0.1}`` (default: the paper's 0.3 m line over 10 s).
        method: A method name (``torqueopt list``), or a ``[[methods]]`` entry as a dict.
        settings: The method's settings (e.g. ``{"c": 1e-6}``).
        duration: Simulated time in [s] (default: the trajectory's; or in `simulation`, not
            both).
        dt: Control period in [s] (default 1e-3; or ``simulation={"dt": …}``, not both).
        simulation: Further ``[simulation]`` fields (``integrator``, ``q0`` …).
        joint_limits: False to turn the bounds off, or a ``[joint_limits]`` table.
        feedback: A ``[feedback]`` table (``{"kp": …, "kd": …}``).
        plant: A ``[plant]`` table (``{"payload_mass": 2.0}``; enabled unless it says
            ``"enabled": False``); default: none, the method's θ̈ integrated directly.
        criterion: The step criterion's name (``"repetitive"``) or a ``[criterion]``
            table (``{"name": "damped", "k": 2.0}``); default: the paper's (docs/criteria.md).
        max_memory: Memory limit in [GB] for the run's records and time series (as `run`'s;
            default half the RAM): a longer run is refused before its first step.

    Returns:
        The run: summary row, events, time series, records and its config.

    Raises:
        ConfigError: An invalid argument, one line naming it as
            ``simulate_one: trajectory.radius: input should be greater than 0 (got -1.0)``.
    """
    where = "simulate_one"
    max_memory = args.max_memory(max_memory)
    trajectory = args.table(trajectory, f"{where}: trajectory") or {"kind": "line"}
    name = trajectory.get("kind") if trajectory.get("kind") in ("line", "circle") else "run"
    entry = {"name": method} if isinstance(method, str) else args.table(method, f"{where}: method")
    given = args.table(settings, f"{where}: settings")
    for key in ("name", "label"):
        if key in given:
            raise ConfigError(f"{where}: settings.{key}", f"give the method's {key} as `method`")
    limits = (
        {"enabled": joint_limits}
        if isinstance(joint_limits, bool)
        else args.table(joint_limits, f"{where}: joint_limits")
    )
    if isinstance(robot, str | Path):
        robot_table = {"name": str(robot)}
    else:
        robot_table = args.table(robot, f"{where}: robot")
    sim = args.table(simulation, f"{where}: simulation")
    for key, value in (("dt", dt), ("duration", duration)):
        if key in sim and value is not None:
            raise ConfigError(f"{where}: {key}",
                              f"given twice, as `{key}` and as simulation.{key}")  # fmt: skip
    if dt is None and "dt" not in sim:
        dt = DEFAULT_DT
    if isinstance(criterion, str):
        crit = {"name": criterion}
    else:
        crit = args.table(criterion, f"{where}: criterion")
    raw = {
        "name": "simulate_one",
        "robot": robot_table,
        "simulation": {**sim, **({} if dt is None else {"dt": dt})},
        "joint_limits": limits,
        "feedback": args.table(feedback, f"{where}: feedback"),
        "scenarios": [{"name": name, "trajectory": trajectory}],
        "criterion": crit,
        "methods": [{**entry, **given}],
    }
    if plant is not None:
        raw["plant"] = {"enabled": True, **args.table(plant, f"{where}: plant")}
    if duration is not None:
        raw["simulation"]["duration"] = duration
    try:
        config = load_config(raw, name="simulate_one")
    except ConfigError as exc:
        raise _named_as_arguments(exc) from None
    plan = config.plan
    scenario, spec = plan.cases[0]
    # Refused before its first step, as by `run`: its records and time series, held at once.
    check_kept_memory(plan, True, max_memory, what="the run and its time series", drop="")
    with config.running():
        res = run_case(plan, scenario, spec)
    summary = typed_summary(pd.DataFrame([res.row]).reindex(columns=list(SUMMARY_COLUMNS))).iloc[0]
    events = typed_events(pd.DataFrame(res.events))
    return Run(summary, events, case_timeseries(plan, res, spec), res.record, config)


def _named_as_arguments(exc: ConfigError) -> ConfigError:
    """`exc` with the config's locations named as `simulate_one`'s arguments."""
    where = exc.where
    for pattern, name in _ARGUMENT_NAMES:
        where = re.sub(pattern, name, where, count=1)
    return type(exc)(where, exc.reason, exc.value)
