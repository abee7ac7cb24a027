"""A sweep expanded into cases: every grid point's config planned, each (grid point,
scenario, method) one case with its id.

A *case* is one (grid point, scenario, method) and gives one summary row. It
is described by a stand-alone config holding exactly that robot, scenario
(with its simulation, joint-limit and feedback settings merged in) and method
entry; its id is the first `CASE_ID_LENGTH` hex digits of `case_identity`: the
SHA-256 of that config's canonical JSON (`LoadedConfig.digest`) when the case
reads no file, else of that config with the content (SHA-256) of every file the
case reads (a URDF) in place of its path, so that a changed file changes the id
and a moved one does not. Names and descriptions of the sweep are not part of
it, so renaming a sweep keeps its case ids; cases with equal ids (e.g. a method
that a ``methods.<other>.*`` path does not touch) are run once. Relative URDF
paths, in the config or on the grid, are relative to the config's folder.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from torqueopt_cli.core.config import (
    LIMIT_FAMILIES,
    JointLimitsConfig,
    RobotConfig,
    validation_to_config_error,
    without_presentation,
)
from torqueopt_cli.core.loading import parse_config, read_toml
from torqueopt_cli.core.robots import BUILTIN_ROBOTS, Robot, input_hashes, load_robot
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.methods import METHODS
from torqueopt_cli.runner.memory import run_size
from torqueopt_cli.runner.plan import make_plan
from torqueopt_cli.simulation import RunSize
from torqueopt_cli.sweep.spec import (
    GridParam,
    SweepSpec,
    _applies,
    apply_param,
    format_value,
    parse_sweep,
    resolve_grid,
)
from torqueopt_cli.sweep.tasks import TASK_COLUMNS, random_tasks

#: Hex digits of the case digest used as the case id.
CASE_ID_LENGTH = 12
#: ``name`` given to every case config (kept out of the case id's variation).
CASE_NAME = "sweep-case"


@dataclass(frozen=True)
class Case:
    """One run of a sweep.

    Attributes:
        case_id: First `CASE_ID_LENGTH` hex digits of the case config's digest.
        scenario: Scenario name in the config (``task<i>`` for random tasks).
        method: Method row label in the config.
        scenario_label: Summary ``scenario`` value: the name, plus the grid
            values that reach the scenario, e.g. ``line[joint_limits.mu=2]``.
        method_label: Summary ``method`` value: the label, plus the method's
            grid values, e.g. ``dual_network[c=1e-06]``.
        params: Sweep columns of the row (grid paths, task columns).
        config: The resolved stand-alone config of the case (what the id hashes).
        size: What sets the memory of its run (`simulation.RunSize`).
        inputs: The files the case reads (absolute paths) → SHA-256 of their content.
    """

    case_id: str
    scenario: str
    method: str
    scenario_label: str
    method_label: str
    params: dict[str, Any]
    config: dict[str, Any]
    size: RunSize | None = None
    inputs: dict[str, str] = field(default_factory=dict)


@dataclass
class SweepPlan:
    """A sweep expanded into cases (nothing run yet).

    Attributes:
        name: The config's name.
        source: Where the config came from (for messages).
        raw: The config as given, ``[sweep]`` table included.
        spec: The validated ``[sweep]`` table.
        params: The grid parameters.
        cases: Unique cases in run order (grid point, scenario, method).
        param_columns: Sweep columns of the summary, after `store.schema.SUMMARY_COLUMNS`.
        grid_points: Number of grid points.
        duplicates: Cases dropped because an earlier one has the same id.
        robot: Robot name.
    """

    name: str
    source: str
    raw: dict[str, Any]
    spec: SweepSpec
    params: list[GridParam]
    cases: list[Case]
    param_columns: list[str]
    grid_points: int
    duplicates: int
    robot: str

    def case_bytes(self, timeseries: bool) -> list[tuple[str, int]]:
        """(case, estimated peak memory of its records in [B]) per case
        (`runner.memory.check_memory`).

        Args:
            timeseries: The time series are kept (``--timeseries``).
        """
        return [
            (f"case {c.case_id} ({c.scenario_label} × {c.method_label})", c.size.bytes(timeseries))
            for c in self.cases
            if c.size is not None
        ]

    def digest(self) -> str:
        """SHA-256 of the config as given (canonical JSON), ``[sweep]`` table included."""
        blob = json.dumps(self.raw, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()


def _column_value(value: Any) -> Any:
    """A grid value as stored in a summary column (lists and tables as compact JSON)."""
    if isinstance(value, bool | int | float | str):
        return value
    return json.dumps(value, separators=(",", ":"), sort_keys=True)


def _label(base: str, items: list[tuple[str, Any]]) -> str:
    if not items:
        return base
    return base + "[" + ",".join(f"{k}={format_value(v)}" for k, v in items) + "]"


def _method_entries(resolved: dict[str, Any]) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """(entry as written, entry of one row) pairs, ``qp:*`` expanded as `build_methods` does."""
    pairs = []
    for entry in resolved["methods"]:
        if entry["name"] == "qp:*":
            for name in (n for n in METHODS if n.startswith("qp:")):
                pairs.append((entry, {**entry, "name": name}))
        else:
            pairs.append((entry, entry))
    return pairs


def _case_config(
    resolved: dict[str, Any], sc: dict[str, Any], entry: dict[str, Any]
) -> dict[str, Any]:
    """The stand-alone config of one case: one robot, scenario (settings merged in), method.

    A plant enters only when enabled, a limit family only when it differs from its defaults
    (a case without them keeps the id it had before they existed).
    """
    case = {
        "name": CASE_NAME,
        "robot": resolved["robot"],
        "simulation": sc["simulation"],
        "joint_limits": sc["joint_limits"],
        "feedback": sc["feedback"],
        "scenarios": [{"name": sc["name"], "trajectory": sc["trajectory"]}],
        "methods": [entry],
    }
    if "plant" in sc:  # `LoadedConfig.resolved` keeps it only when enabled
        case["plant"] = sc["plant"]
    for family, model in LIMIT_FAMILIES.items():  # velocity, acceleration, torque limits
        # Kept when on, and when off but set (τmax still bounds a plant's saturation, weighs
        # the torque criterion and scales the metrics); a default family is left out.
        table = sc.get(family)
        if table and table != model().model_dump(mode="json", exclude_none=True):
            case[family] = table
    if "criterion" in sc:  # another than the paper's (the resolved config leaves that out,
        case["criterion"] = sc["criterion"]  # so the cases of earlier sweeps keep their ids)
    return case


def case_identity(loaded, inputs: dict[str, str]) -> str:
    """The SHA-256 that identifies a case (its id is the first `CASE_ID_LENGTH` digits).

    Args:
        loaded: The case's stand-alone config (`LoadedConfig`).
        inputs: The files the case reads → SHA-256 of their content (`robots.input_hashes`).

    Returns:
        `LoadedConfig.digest` when the case reads no file (the PUMA 560); else the SHA-256
        of the resolved config with each input file's path replaced by its content hash,
        together with those hashes.
    """
    if not inputs:
        return loaded.digest()
    config = without_presentation(loaded.resolved())
    name = config["robot"]["name"]
    if name in inputs:
        config["robot"]["name"] = f"sha256:{inputs[name]}"
    blob = json.dumps({"config": config, "inputs": sorted(inputs.values())}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _absolute_robot(raw: dict[str, Any], base_dir: Path) -> None:
    """A relative URDF path in ``robot.name`` made absolute against the config's folder."""
    robot_sec = raw.get("robot")
    if isinstance(robot_sec, dict) and isinstance(robot_sec.get("name"), str):
        name = robot_sec["name"]
        if name not in BUILTIN_ROBOTS and not Path(name).is_absolute():
            robot_sec["name"] = str((base_dir / name).resolve())


def _load_robot_section(raw: dict[str, Any], source: str) -> Robot:
    try:
        rc = RobotConfig.model_validate(raw.get("robot", {}))
    except ValidationError as exc:
        raise validation_to_config_error(exc, f"{source}: robot") from None
    return load_robot(rc.name, tip_frame=rc.tip_frame, task=rc.task, rotor_inertia=rc.rotor_inertia)


def count_cases(spec: SweepSpec, base: dict[str, Any]) -> tuple[int, int, int, int]:
    """Cases of a sweep before any is made: (cases, grid points, scenarios, method rows).

    An upper bound: cases with equal ids are run once (`plan_sweep`).
    """
    points = math.prod(len(values) for values in spec.grid.values())
    written = base.get("scenarios")
    scenarios = (
        spec.random.count if spec.random else len(written) if isinstance(written, list) else 1
    )
    rows = 0
    entries = base.get("methods")
    for entry in entries if isinstance(entries, list) else []:
        if isinstance(entry, dict) and entry.get("name") == "qp:*":
            rows += sum(1 for n in METHODS if n.startswith("qp:"))
        else:
            rows += 1
    return points * scenarios * max(rows, 1), points, scenarios, max(rows, 1)


def plan_sweep(
    raw: dict[str, Any],
    source: str,
    path: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SweepPlan:
    """Validate a config with a ``[sweep]`` table and expand it into cases.

    Every grid point's config goes through `parse_config` and `make_plan`, so
    grid values are validated like values written in the config. The cases are
    counted first (`count_cases`): more than ``[sweep] max_cases`` is refused
    before any is made.

    Args:
        raw: The parsed TOML, ``[sweep]`` included.
        source: Name used in error messages.
        path: The config file (relative URDF paths are resolved against it).
        progress: Called with (grid points planned, grid points) as the planning goes.

    Raises:
        ConfigError: The first problem found.
    """
    given = copy.deepcopy(raw)
    base = copy.deepcopy(raw)
    spec = parse_sweep(base.pop("sweep", None), source)
    count, n_points, n_scenarios, n_rows = count_cases(spec, base)
    if count > spec.max_cases:
        raise ConfigError(
            f"{source}: sweep",
            f"{count} cases ({n_points} grid points × {n_scenarios} scenarios × {n_rows} method "
            f"rows), above max_cases = {spec.max_cases}; shrink the grid, or raise [sweep] "
            "max_cases (every case is planned and kept in memory before the first runs)",
        )
    base_dir = path.parent if path else Path.cwd()
    _absolute_robot(base, base_dir)
    hashes: dict[str, str] = {}  # file → SHA-256, read once per sweep
    task_columns: dict[str, dict[str, Any]] = {}
    if spec.random is not None:
        if base.get("scenarios"):
            raise ConfigError(
                f"{source}: sweep.random",
                "the random tasks are the scenarios: remove the [[scenarios]] entries",
            )
        robot = _load_robot_section(base, source)
        try:
            limits = JointLimitsConfig.model_validate(base.get("joint_limits", {}))
        except ValidationError as exc:
            raise validation_to_config_error(exc, f"{source}: joint_limits") from None
        tasks = random_tasks(spec.random, robot, limits, source)
        base["scenarios"] = [sc for sc, _ in tasks]
        task_columns = {sc["name"]: cols for sc, cols in tasks}
    loaded = parse_config(base, source, path)
    make_plan(loaded)  # the config without the grid must be valid on its own
    params = resolve_grid(spec.grid, base, source)

    cases: list[Case] = []
    seen: set[str] = set()
    labels: dict[tuple[str, str], str] = {}
    duplicates = 0
    points = list(itertools.product(*(p.values for p in params)))
    for done, values in enumerate(points):
        if progress is not None:
            progress(done, len(points))
        point = copy.deepcopy(base)
        for param, value in zip(params, values, strict=True):
            apply_param(point, param, value)
        _absolute_robot(point, base_dir)  # a grid of URDF paths: relative to the config too
        shown = ", ".join(
            f"{p.path}={format_value(v)}" for p, v in zip(params, values, strict=True)
        )
        where = f"{source} (sweep: {shown})" if params else source
        point_loaded = parse_config(point, where, path)
        point_plan = make_plan(point_loaded)
        resolved = point_loaded.resolved()
        inputs = input_hashes(resolved["robot"]["name"], hashes)
        raw_scenarios = {sc["name"]: sc for sc in point["scenarios"]}
        entries = _method_entries(resolved)  # in the order of `build_methods`' rows
        for sc, scenario in zip(resolved["scenarios"], point_loaded.scenarios, strict=True):
            raw_sc = raw_scenarios[sc["name"]]
            for (written, entry), method in zip(entries, point_plan.methods, strict=True):
                case_loaded = parse_config(_case_config(resolved, sc, entry), where)
                case_id = case_identity(case_loaded, inputs)[:CASE_ID_LENGTH]
                if case_id in seen:
                    duplicates += 1
                    continue
                seen.add(case_id)
                reach = [
                    (p, v)
                    for p, v in zip(params, values, strict=True)
                    if _applies(p, raw_sc, written)
                ]
                scenario_items = [(p.label_key, v) for p, v in reach if p.kind != "method"]
                method_items = [(p.label_key, v) for p, v in reach if p.kind == "method"]
                label = entry.get("label") or entry["name"]
                case = Case(
                    case_id=case_id,
                    scenario=sc["name"],
                    method=label,
                    scenario_label=_label(sc["name"], scenario_items),
                    method_label=_label(label, method_items),
                    params={
                        **{p.path: _column_value(v) for p, v in reach},
                        **task_columns.get(sc["name"], {}),
                    },
                    config=case_loaded.resolved(),
                    size=run_size(point_plan, scenario, method),
                    inputs=inputs,
                )
                key = (case.scenario_label, case.method_label)
                if key in labels:  # cannot happen: equal labels imply equal settings
                    raise ConfigError(
                        f"{source}: sweep",
                        f"cases {labels[key]} and {case_id} share the row {key[0]} / {key[1]}",
                    )
                labels[key] = case_id
                cases.append(case)
    columns = [p.path for p in params] + (list(TASK_COLUMNS) if spec.random else [])
    return SweepPlan(
        name=loaded.name,
        source=source,
        raw=given,
        spec=spec,
        params=params,
        cases=cases,
        param_columns=columns,
        grid_points=len(points),
        duplicates=duplicates,
        robot=str(loaded.config.robot.name),
    )


def load_sweep(path: str | Path, progress: Callable[[int, int], None] | None = None) -> SweepPlan:
    """Read a TOML config with a ``[sweep]`` table and expand it (`progress`: see `plan_sweep`).

    Raises:
        ConfigError: Missing file, malformed TOML or an invalid field.
    """
    path = Path(path)
    raw = read_toml(path)
    return plan_sweep(raw, str(path), path, progress)
