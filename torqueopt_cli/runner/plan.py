"""A config turned into a plan: its robot, methods, initial states and limits, every one
checked before anything is simulated; and the config a run of it writes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from torqueopt_cli.core.config import LoadedConfig, Scenario
from torqueopt_cli.core.criteria import Criterion, resolve
from torqueopt_cli.core.limits import PhysicalLimits, physical_limits
from torqueopt_cli.core.plant import build_plant
from torqueopt_cli.core.robots import Robot
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.methods import StepProblem
from torqueopt_cli.methods.qp.options import option_problem, refusal
from torqueopt_cli.runner.build import (
    MethodSpec,
    build_methods,
    build_robot,
    build_robot_name,
    check_limit_reference,
    initial_state,
)
from torqueopt_cli.store.timeseries import timeseries_name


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
    """Check a QP backend's `solver_options` before anything runs: each by name and type
    against the backend's settings (`qp.options.option_problem`), then all together on a
    trivial problem, and each alone when that fails (the one to name).

    A misspelt or invalid option would otherwise fail every run of the method at its first
    step with the backend's raw message (or, for a backend that ignores unknown options,
    change nothing silently).

    Raises:
        ConfigError: ``<config>: methods (<label>).solver_options.<option>``: the backend
            and why (no such option, with a did-you-mean; a value of the wrong type; what
            the backend said).
    """
    options = getattr(spec.settings, "solver_options", None)
    if not options:
        return
    backend = getattr(spec.cls, "backend", "") or spec.label
    where = f"{source}: methods ({spec.label}).solver_options"
    for key, value in options.items():
        reason = option_problem(backend, key, value)
        if reason is not None:
            raise ConfigError(f"{where}.{key}", reason, value)
    failure = _trivial_solve(spec, options, n, m)
    if failure is None:
        return
    for key, value in options.items():  # the one the backend refuses
        alone = _trivial_solve(spec, {key: value}, n, m)
        if alone is not None:
            raise ConfigError(f"{where}.{key}", refusal(backend, key, alone), value) from None
    raise ConfigError(where, refusal(backend, "", failure) + " (these options together)",
                      options)  # fmt: skip


def _trivial_solve(spec: MethodSpec, options: dict, n: int, m: int) -> Exception | None:
    """The exception of the method with these `solver_options` on a trivially feasible QP
    (None: it solved it)."""
    settings = spec.settings.model_copy(update={"solver_options": options})
    method = spec.cls(settings)
    problem = StepProblem(np.eye(n), np.zeros(n), np.eye(m, n), np.ones(m), -10.0 * np.ones(n),
                          10.0 * np.ones(n))  # fmt: skip
    try:
        method.reset(n, m)
        method.solve(problem, True)
    except Exception as exc:  # StepFailure included: this problem is trivially feasible
        return exc
    return None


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


def resolved_config(plan: Plan) -> dict:
    """The config a run writes (``config.toml``): `LoadedConfig.resolved` with each method
    row as run, every setting and default spelt out (`MethodSpec.resolved`; ``qp:*``
    expanded), so that a rerun from it is the same run."""
    data = plan.loaded.resolved()
    # A URDF path relative to the config's folder, absolute: config.toml lies elsewhere.
    data["robot"]["name"] = build_robot_name(plan.loaded)
    data["methods"] = [spec.resolved() for spec in plan.methods]
    return data
