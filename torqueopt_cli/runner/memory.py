"""The memory budget: the estimated peak of the records of the runs in flight (and of the
time series kept in memory) against the limit, refused before anything runs."""

from __future__ import annotations

import math
import os
from pathlib import Path

from torqueopt_cli.core.config import Scenario
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.runner.build import MethodSpec
from torqueopt_cli.runner.case import timeseries_format_of
from torqueopt_cli.runner.plan import Plan
from torqueopt_cli.simulation import RunSize
from torqueopt_cli.simulation.size import dual_width, multiplier_count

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
    duals = dual_width(k_mult, n, m, rows)
    return RunSize(n, m, k_state, sc.steps, rk4, sc.joint_limits.enabled, sc.plant.enabled, k_mult,
                   duals)  # fmt: skip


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
