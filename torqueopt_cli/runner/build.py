"""From a validated config to the objects a run needs: robot, trajectories, methods."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from pydantic import ValidationError

from torqueopt_cli.core.config import (
    PRESENTATION_FIELDS,
    LoadedConfig,
    Scenario,
    validation_to_config_error,
)
from torqueopt_cli.core.robots import BUILTIN_ROBOTS, Robot, load_robot
from torqueopt_cli.core.trajectories import Circle, Line, Trajectory
from torqueopt_cli.exceptions import ConfigError, RobotError
from torqueopt_cli.methods import METHODS, Method, get_method_class


@dataclass(frozen=True)
class MethodSpec:
    """One configured method: its row label, class and validated settings."""

    label: str
    cls: type[Method]
    settings: Any
    #: The registered method name (``qp:proxqp``; "" when unknown: the label is used).
    name: str = ""
    #: The row's colour in figures (a matplotlib colour; None: the palette's).
    color: str | None = None
    #: The text shown for the row in figures and tables (None: the label).
    display_label: str | None = None

    def instantiate(self) -> Method:
        return self.cls(self.settings)

    def resolved(self) -> dict[str, Any]:
        """The method's entry of a resolved config: name, label and every setting with its
        default (`Method.resolved_settings`), so that a rerun from it is the same run."""
        name = self.name or self.label
        entry: dict[str, Any] = {"name": name}
        if self.label != name:
            entry["label"] = self.label
        for key in PRESENTATION_FIELDS:
            if getattr(self, key) is not None:
                entry[key] = getattr(self, key)
        return {**entry, **self.cls.resolved_settings(self.settings)}


def build_robot_name(loaded: LoadedConfig) -> str:
    """The configured robot's name, a URDF path made absolute against the config's folder."""
    name = loaded.config.robot.name
    if name not in BUILTIN_ROBOTS and not Path(name).is_absolute():
        name = str((loaded.base_dir / name).resolve())
    return name


def build_robot(loaded: LoadedConfig) -> Robot:
    """Load the configured robot (URDF paths are relative to the config file)."""
    rc = loaded.config.robot
    name = build_robot_name(loaded)
    try:
        return load_robot(
            name, tip_frame=rc.tip_frame, task=rc.task, rotor_inertia=rc.rotor_inertia
        )
    except RobotError as exc:  # name the config file too
        raise RobotError(f"{loaded.where}: {exc.where}", exc.reason, exc.value) from None


def _nan_at(value: Any, key: str = "") -> str | None:
    """The key of the first NaN in plain data (TOML writes ``nan``; a config refuses it)."""
    if isinstance(value, float) and math.isnan(value):
        return key
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(
        value, list | tuple) else ()  # fmt: skip
    for k, v in items:
        found = _nan_at(v, f"{key}.{k}" if key else str(k))
        if found is not None:
            return found
    return None


def check_resolved(spec: MethodSpec, where: str) -> None:
    """The method's resolved entry (`MethodSpec.resolved`) can be written to config.toml
    and read back: a plug-in's ``resolved_settings`` that raises or returns None, an array
    or NaN is said at validation, before anything runs.

    Raises:
        ConfigError: Naming the entry, the method's class and the value.
    """
    owner = f"{spec.cls.__name__}.resolved_settings"
    try:
        entry = spec.resolved()
        tomli_w.dumps({"methods": [entry]})
    except Exception as exc:  # a plug-in's bug, said before the run
        raise ConfigError(where, f"{owner} gave settings config.toml cannot hold "
                          f"({type(exc).__name__}: {exc})") from None  # fmt: skip
    found = _nan_at(entry)
    if found is not None:
        raise ConfigError(where, f"{owner} gave {found} = nan, which a config cannot hold")


def build_methods(loaded: LoadedConfig) -> list[MethodSpec]:
    """Validate every method entry; ``qp:*`` expands to every installed backend (rows
    ``qp:<backend>``, or ``qp:<backend>-<profile>`` under an accuracy profile other than
    ``default``, so that one config runs every backend under several profiles).

    Raises:
        ConfigError: Unknown method, missing backend, invalid or duplicate settings.
    """
    specs: list[MethodSpec] = []
    entry_of: list[int] = []  # the entry each row comes from (qp:* gives many)
    source = loaded.where
    for i, entry in enumerate(loaded.config.methods):
        where = f"{source}: methods[{i}]"
        names = [entry.name]
        if entry.name == "qp:*":
            names = [n for n in METHODS if n.startswith("qp:")]
            for key in ("label", "display_label", "color"):  # one value for many rows
                if getattr(entry, key):
                    raise ConfigError(
                        f"{where}.{key}", f"cannot set a {key} on 'qp:*' (it expands to many "
                        "rows); give each backend an entry of its own"
                    )  # fmt: skip
        if entry.label and entry.label != entry.name and entry.label in METHODS:
            # A row labelled as another method would be read (and compared) as that method.
            raise ConfigError(
                f"{where}.label",
                f"is the name of another method ('{entry.label}'); choose a label of its own",
                entry.label,
            )
        for name in names:
            cls = get_method_class(name, f"{where}.name")
            try:
                settings = cls.Settings.model_validate(entry.settings)
            except ValidationError as exc:
                raise validation_to_config_error(
                    exc, source, ("methods", i), cls.Settings
                ) from None
            label = entry.label or name
            profile = getattr(settings, "accuracy", "default")
            if entry.name == "qp:*" and profile != "default":
                label = f"{name}-{profile}"  # qp:* under several profiles: one row each
            spec = MethodSpec(label, cls, settings, name, entry.color, entry.display_label)
            check_resolved(spec, where)
            specs.append(spec)
            entry_of.append(i)
    labels = [s.label for s in specs]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise ConfigError(
            f"{source}: methods", f"method rows must be unique; give a 'label' to repeats of {dup}"
        )
    shown: dict[str, int] = {}
    for i, spec in enumerate(specs):  # the text figures and tables show for each row
        text = spec.display_label or spec.label
        if text in shown:
            raise ConfigError(
                f"{source}: methods[{entry_of[i]}].display_label",
                f"'{text}' would show rows '{specs[shown[text]].label}' and '{spec.label}' alike",
            )
        shown[text] = i
    return specs


def initial_state(robot: Robot, scenario: Scenario, source: str) -> tuple[np.ndarray, np.ndarray]:
    """θ(0) and θ̇(0) of a scenario, checked against the robot."""
    sim = scenario.simulation
    where = f"{source}: scenarios.{scenario.name}.simulation"
    if sim.q0 is None:
        # θ = 0 (the paper's start) where it is inside the range, else the range's midpoint.
        inside = (robot.lower <= 0) & (robot.upper >= 0)
        q0 = np.where(inside, 0.0, 0.5 * (robot.lower + robot.upper))
    else:
        q0 = np.asarray(sim.q0, dtype=float)
    qd0 = np.zeros(robot.n) if sim.qd0 is None else np.asarray(sim.qd0, dtype=float)
    if q0.shape != (robot.n,):
        raise ConfigError(f"{where}.q0", f"needs {robot.n} values for {robot.name}", sim.q0)
    if qd0.shape != (robot.n,):
        raise ConfigError(f"{where}.qd0", f"needs {robot.n} values for {robot.name}", sim.qd0)
    outside = np.flatnonzero((q0 < robot.lower) | (q0 > robot.upper))
    if outside.size:
        j = int(outside[0])
        raise ConfigError(
            f"{where}.q0[{j}]",
            f"outside the joint range [{robot.lower[j]:.4g}, {robot.upper[j]:.4g}] rad",
            float(q0[j]),
        )
    return q0, qd0


def check_limit_reference(robot: Robot, scenario: Scenario, source: str) -> None:
    """The paper's bound conversion needs θ⁻ < 0 < θ⁺ for every joint."""
    lim = scenario.joint_limits
    if lim.reference != "zero":
        return
    bad = np.flatnonzero(~((robot.lower < 0) & (robot.upper > 0)))
    if bad.size:
        j = int(bad[0])
        raise ConfigError(
            f"{source}: scenarios.{scenario.name}.joint_limits.reference",
            f"joint {j + 1} range [{robot.lower[j]:.4g}, {robot.upper[j]:.4g}] does not straddle 0,"
            " so ξ = μ(ηθ± − θ) is meaningless; set reference = 'midpoint'",
            "zero",
        )


def build_trajectory(scenario: Scenario, start: np.ndarray) -> Trajectory:
    """The scenario's trajectory starting at the tool-tip position `start` [m]."""
    tc = scenario.trajectory
    if tc.kind == "line":
        return Line(start, tc.duration, tc.timing, tc.length, tuple(tc.direction))
    return Circle(start, tc.duration, tc.timing, tc.radius, tc.tilt, tc.turns)
