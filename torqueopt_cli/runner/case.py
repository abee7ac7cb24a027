"""One case of a plan (a method on a scenario): its simulation, its metrics and accuracy
columns, its events and its time series."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from torqueopt_cli.core.config import Scenario
from torqueopt_cli.core.plant import build_plant
from torqueopt_cli.exceptions import COMPLETED, Status
from torqueopt_cli.methods.accuracy import PROFILES
from torqueopt_cli.runner.build import MethodSpec, build_trajectory
from torqueopt_cli.runner.metrics import (
    critical_events,
    limit_verdict,
    limit_violations,
    summarize,
)
from torqueopt_cli.runner.optimality import (
    condition_summary,
    judged,
    own_multipliers,
    run_conditions,
    split_multipliers,
)
from torqueopt_cli.runner.plan import Plan
from torqueopt_cli.simulation import RunRecord, failed_record, simulate
from torqueopt_cli.store.timeseries import DEFAULT_TIMESERIES_FORMAT, timeseries_frame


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
        physical, position_on = plan.limits_of(sc), sc.joint_limits.enabled
        broken = limit_violations(rec, robot.lower, robot.upper, physical, position_on)
        metrics = summarize(rec, robot.lower, robot.upper, physical=physical,
                            position_on=position_on, deadline=sc.simulation.deadline,
                            violations=broken)  # fmt: skip
        metrics.update(accuracy_metrics(plan, sc, spec, rec, metrics["status"]))
        if metrics["status"] in COMPLETED:
            metrics.update(violation_verdict(broken, metrics))
    metrics["honours"] = ", ".join(k for k in ("bounds", "rows") if k in spec.cls.constraints)
    row = {"scenario": sc.name, "method": spec.label, **metrics}
    events = [
        {"scenario": sc.name, "method": spec.label, **e}
        for e in critical_events(rec, robot.lower, robot.upper, sc.joint_limits)
    ]
    return CaseResult(sc.name, spec.label, rec, row, events)


def violation_verdict(broken, metrics: dict) -> dict[str, object]:
    """Status ``violated`` and its message for a completed run that broke an enabled limit
    (`metrics.limit_violations`), else nothing. A run also past its accuracy profile keeps
    that reason in the message: the limits are named first, as they come first."""
    if not broken:
        return {}
    message = limit_verdict(broken)
    if metrics["status"] == Status.INACCURATE:
        message += f"; also inaccurate ({metrics['message']})"
    return {"status": Status.VIOLATED, "message": message}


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
