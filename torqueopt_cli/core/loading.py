"""Reading a config: a TOML file or a dict parsed into a `config.LoadedConfig`, each scenario
resolved (the top-level tables merged into its own) and checked as a whole, by the rules no
single table can check (plant and criterion keys that would do nothing, κ·dt, the step count).
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from torqueopt_cli.core.config import (
    CRITERION_KEYS,
    LIMIT_FAMILIES,
    MAX_STEPS,
    BenchmarkConfig,
    CriterionConfig,
    FeedbackConfig,
    JointLimitsConfig,
    LoadedConfig,
    PlantConfig,
    Scenario,
    SimulationConfig,
    _merge,
    check_path_component,
    validation_to_config_error,
)
from torqueopt_cli.exceptions import ConfigError


def parse_config(raw: dict[str, Any], source: str, path: Path | None = None) -> LoadedConfig:
    """Validate a config given as data.

    Args:
        raw: The parsed TOML.
        source: Name used in error messages (usually the file path).
        path: The file it came from, to resolve relative URDF paths.

    Raises:
        ConfigError: The first problem found, naming the field.
    """
    try:
        cfg = BenchmarkConfig.model_validate(raw)
    except ValidationError as exc:
        raise validation_to_config_error(exc, source) from None
    scenarios = []
    for i, sc in enumerate(cfg.scenarios):
        where = f"{source}: scenarios[{i}]"
        sim = _merge(SimulationConfig, cfg.simulation, sc.simulation, f"{where}.simulation")
        lim = _merge(JointLimitsConfig, cfg.joint_limits, sc.joint_limits, f"{where}.joint_limits")
        fb = _merge(FeedbackConfig, cfg.feedback, sc.feedback, f"{where}.feedback")
        plant = _merge(PlantConfig, cfg.plant, sc.plant, f"{where}.plant")
        crit = _merge(CriterionConfig, cfg.criterion, sc.criterion, f"{where}.criterion")
        check_plant_keys(cfg.plant, sc.plant, plant, source, where)
        check_criterion_keys(cfg.criterion, sc.criterion, crit, source, where)
        crit = used_keys_only(crit)
        families = {
            key: _merge(model, getattr(cfg, key), getattr(sc, key), f"{where}.{key}")
            for key, model in LIMIT_FAMILIES.items()
        }
        scenario = Scenario(
            name=sc.name, trajectory=sc.trajectory, simulation=sim, joint_limits=lim, feedback=fb,
            plant=plant, criterion=crit, **families,
        )  # fmt: skip
        _check_steps(scenario, where)
        _check_velocity_gain(scenario, where)
        scenarios.append(scenario)
    name = cfg.name or (path.stem if path else "benchmark")
    if cfg.name is None:
        try:
            check_path_component(name)
            if not re.fullmatch(r"[A-Za-z0-9_.\-]+", name):  # the charset of `name` itself
                raise ValueError("may hold only letters, digits, '_', '.' and '-'")
        except ValueError as exc:
            raise ConfigError(
                f"{source}: name",
                f"no `name` given and the file name is no safe results folder name ({exc}); "
                "set `name`",
                name,
            ) from None
    return LoadedConfig(
        name=name, path=path, raw=raw, config=cfg, scenarios=scenarios, source=source
    )


def check_plant_keys(top: PlantConfig, override: dict[str, Any], plant: PlantConfig,
                     source: str, where: str) -> None:  # fmt: skip
    """Refuse a plant setting that does nothing: given while the plant stays off and
    `enabled` was never written.

    Only the keys the user wrote count (the top-level table's `model_fields_set`, the
    scenario's own ``plant = {...}``). Writing ``enabled = false`` says the plant is off on
    purpose (a scenario beside others with a plant, a sweep over ``plant.enabled``).

    Args:
        top: The top-level ``[plant]`` table as validated.
        override: The scenario's ``plant`` table as written.
        plant: The scenario's merged plant.
        source: The config's name in messages.
        where: The scenario's location, e.g. ``cfg.toml: scenarios[0]``.

    Raises:
        ConfigError: Naming the first such key and saying to add ``enabled = true``.
    """
    if plant.enabled or "enabled" in override:
        return
    # The scenario's own keys are excused by its own `enabled` only (a top-level
    # `enabled = false` says nothing of a payload written in the scenario).
    own = [k for k in override if k != "enabled"]
    inherited = (
        []
        if "enabled" in top.model_fields_set
        else [k for k in PlantConfig.model_fields if k in top.model_fields_set]
    )
    if not own and not inherited:
        return
    key, at = (own[0], f"{where}.plant") if own else (inherited[0], f"{source}: plant")
    raise ConfigError(
        f"{at}.{key}",
        "a plant setting without `enabled = true` does nothing (the run would integrate θ̈ "
        "directly); add `enabled = true` to the plant table (or `enabled = false` to keep "
        "it off on purpose)",
    )


def check_criterion_keys(top: CriterionConfig, override: dict[str, Any],
                         crit: CriterionConfig, source: str, where: str) -> None:  # fmt: skip
    """Refuse a criterion key that the scenario's criterion does not read.

    A key of the scenario's own ``criterion = {...}`` must be one its criterion reads
    (`CRITERION_KEYS`); a key of the top-level ``[criterion]`` one that the top-level
    criterion reads, unless the scenario names another criterion (then the top-level
    keys are for the scenarios that keep the top-level one). A key at its default value is
    accepted: the resolved config (``config.toml``, a sweep's cases) spells every key out.

    Args:
        top: The top-level ``[criterion]`` table as validated.
        override: The scenario's ``criterion`` table as written.
        crit: The scenario's merged criterion.
        source: The config's name in messages.
        where: The scenario's location.

    Raises:
        ConfigError: Naming the key and the criterion.
    """
    defaults = CriterionConfig()
    checks = [(k, crit.name, f"{where}.criterion") for k in override]
    if "name" not in override:
        checks += [(k, top.name, f"{source}: criterion") for k in top.model_fields_set]
    for key, name, at in checks:
        if key == "name" or key in CRITERION_KEYS[name] or key not in CriterionConfig.model_fields:
            continue
        if getattr(crit if at.startswith(where) else top, key) == getattr(defaults, key):
            continue
        reader = next(c for c, keys in CRITERION_KEYS.items() if key in keys)
        raise ConfigError(
            f"{at}.{key}",
            f"criterion '{name}' does not use {key} (only '{reader}' does): it would change "
            f"nothing; remove it, or set name = '{reader}'",
        )


def used_keys_only(crit: CriterionConfig) -> CriterionConfig:
    """`crit` with the keys its criterion does not read at their defaults: a scenario that
    names another criterion than the top-level table does not inherit the top-level one's
    settings (its resolved config loads again and shows what the run used)."""
    defaults = CriterionConfig()
    unused = {k: getattr(defaults, k) for k in CriterionConfig.model_fields
              if k != "name" and k not in CRITERION_KEYS[crit.name]}  # fmt: skip
    if all(getattr(crit, k) == v for k, v in unused.items()):
        return crit
    return CriterionConfig.model_validate({**crit.model_dump(), **unused})


def _check_velocity_gain(scenario: Scenario, where: str) -> None:
    """κ·dt ≤ 1 for an enforced velocity limit: beyond it the step κ·dt·(θ̇max − θ̇) overshoots
    θ̇max and the limit is no longer kept at the control instants (docs/limits.md).

    Raises:
        ConfigError: Naming ``velocity_limits.kappa`` with both values.
    """
    vel, dt = scenario.velocity_limits, scenario.simulation.dt
    if scenario.joint_limits.enabled and scenario.joint_limits.law == "viability":
        return  # κ unused: the viability law bounds θ̇ by (±θ̇max − θ̇)/dt
    if vel.enabled and vel.kappa * dt > 1.0:
        raise ConfigError(
            f"{where}.velocity_limits.kappa",
            f"κ·dt = {vel.kappa:g} 1/s × {dt:g} s = {vel.kappa * dt:g} > 1: the velocity law "
            "would step θ̇ past its limit; lower kappa to at most 1/dt "
            f"= {1.0 / dt:g} 1/s (or dt)",
            vel.kappa,
        )


def _check_steps(scenario: Scenario, where: str) -> None:
    """At most `MAX_STEPS` control steps, with the effective duration (set or the trajectory's).

    Raises:
        ConfigError: Naming the duration that sets the run's length.
    """
    sim = scenario.simulation
    field = "simulation.duration" if sim.duration is not None else "trajectory.duration"
    if scenario.trajectory.duration < sim.dt:  # its timing law would divide by ~0
        raise ConfigError(
            f"{where}.trajectory.duration",
            f"shorter than one control period dt = {sim.dt:g} s",
            scenario.trajectory.duration,
        )
    steps = scenario.duration / sim.dt  # a float: 1e300 s / 1e-300 s is inf
    if steps < 1 and round(steps) == 0:  # the run's step count (half to even: 0.5 → 0)
        raise ConfigError(  # nothing would be simulated, yet every error would read 0
            f"{where}.{field}",
            f"rounds to 0 control steps at dt = {sim.dt:g} s: no step would run",
            scenario.duration,
        )
    if steps <= MAX_STEPS:
        return
    raise ConfigError(
        f"{where}.{field}",
        f"{scenario.duration:g} s at dt = {sim.dt:g} s is {steps:.3g} control steps, above "
        f"the cap of {MAX_STEPS:.3g} per run; shorten the run (simulation.duration) or raise "
        "simulation.dt",
        scenario.duration,
    )


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file.

    Raises:
        ConfigError: Missing file, not UTF-8, or malformed TOML (with its line).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(str(path), "config file does not exist")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), f"malformed TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(str(path), "not a UTF-8 text file") from None


def load_config(path: str | Path) -> LoadedConfig:
    """Read and validate a TOML config file.

    Raises:
        ConfigError: Missing file, malformed TOML (with its line) or an invalid field.
    """
    path = Path(path)
    raw = read_toml(path)
    if "sweep" in raw:
        raise ConfigError(
            f"{path}: sweep", "a config with a [sweep] table is run by `torqueopt sweep`"
        )
    return parse_config(raw, str(path), path)
