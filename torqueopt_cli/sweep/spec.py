"""Parameter sweeps: a ``[sweep]`` table expands one config into many cases.

A config with a ``[sweep]`` table is an ordinary config (robot, defaults,
scenarios, methods) plus

* ``grid``: dotted paths → lists of values; their cross product gives the grid
  points. Paths are ``<section>.<field>`` (``robot``, ``simulation``,
  ``joint_limits``, ``feedback``, ``criterion``), ``scenarios.<name>.trajectory.<field>``,
  ``scenarios.<name>.<section>.<field>`` (``<name>`` may be ``*``: every scenario
  that has the field) and ``methods.<name or label>.<setting>`` (every
  ``[[methods]]`` entry with that name or label).
* ``random``: random reachable tasks (lines and circles from random start
  configurations), each one a scenario; see `random_tasks`.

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
import difflib
import hashlib
import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, BeforeValidator, Field, ValidationError

from torqueopt_cli.core.config import (
    LIMIT_FAMILIES,
    CircleConfig,
    CriterionConfig,
    FeedbackConfig,
    JointLimitsConfig,
    LineConfig,
    PlantConfig,
    RobotConfig,
    SimulationConfig,
    Strict,
    parse_config,
    read_toml,
    validation_to_config_error,
    without_presentation,
)
from torqueopt_cli.core.limits import critical_boundaries
from torqueopt_cli.core.robots import BUILTIN_ROBOTS, Robot, input_hashes, load_robot
from torqueopt_cli.core.trajectories import TIMING_LAWS, Circle, Line
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.methods import METHODS
from torqueopt_cli.runner.plan import make_plan, run_size
from torqueopt_cli.simulation import RunSize

#: Hex digits of the case digest used as the case id.
CASE_ID_LENGTH = 12
#: ``name`` given to every case config (kept out of the case id's variation).
CASE_NAME = "sweep-case"
#: Columns describing a random task, added to the summary after the grid columns.
TASK_COLUMNS = ("task_kind", "task_size_m", "task_duration_s")

_SECTIONS: dict[str, type[BaseModel]] = {
    "robot": RobotConfig,
    "simulation": SimulationConfig,
    "joint_limits": JointLimitsConfig,
    "feedback": FeedbackConfig,
    "plant": PlantConfig,
    "criterion": CriterionConfig,
    **LIMIT_FAMILIES,
}
_SCENARIO_SECTIONS = ("simulation", "joint_limits", "feedback", "plant", "criterion",
                      *LIMIT_FAMILIES)  # fmt: skip
_TRAJECTORIES: dict[str, type[BaseModel]] = {"line": LineConfig, "circle": CircleConfig}


# --------------------------------------------------------------------------- the [sweep] table


def _as_pair(value: Any) -> Any:
    """A single number ``x`` stands for the range ``[x, x]``."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return (value, value)
    return value


def _ordered(pair: tuple[float, float]) -> tuple[float, float]:
    if pair[0] > pair[1]:
        raise ValueError("range [low, high] needs low ≤ high")
    return pair


_PositiveFinite = Annotated[float, Field(gt=0, allow_inf_nan=False, strict=True)]
_Finite = Annotated[float, Field(allow_inf_nan=False, strict=True)]
# strict=False on the pair only: a TOML array is a range (its numbers stay strict).
PositiveRange = Annotated[
    tuple[_PositiveFinite, _PositiveFinite],
    Field(strict=False),
    BeforeValidator(_as_pair),
    AfterValidator(_ordered),
]
FiniteRange = Annotated[
    tuple[_Finite, _Finite],
    Field(strict=False),
    BeforeValidator(_as_pair),
    AfterValidator(_ordered),
]


class RandomTasks(Strict):
    """``[sweep.random]``: random tasks, each one a scenario named ``task<i>``.

    Ranges are ``[low, high]`` (uniform) or one number (fixed).
    """

    count: Annotated[int, Field(ge=1, le=1_000_000, description="Number of tasks.")]
    seed: Annotated[int, Field(ge=0, description="Seed of numpy's default_rng.")] = 0
    kinds: Annotated[list[Literal["line", "circle"]], Field(min_length=1)] = ["line", "circle"]
    margin: Annotated[
        float,
        Field(
            ge=0,
            lt=0.5,
            description="q0 keeps this fraction of [ηθ⁻, ηθ⁺]'s width from each critical area",
        ),
    ] = 0.2
    duration: PositiveRange = Field((4.0, 10.0), description="Motion time [s].")
    length: PositiveRange = Field((0.05, 0.30), description="Line length [m].")
    radius: PositiveRange = Field((0.03, 0.15), description="Circle radius [m].")
    tilt: FiniteRange = Field((-math.pi, math.pi), description="Circle plane tilt about x [rad].")
    timing: Literal[TIMING_LAWS] = "sin2"  # type: ignore[valid-type]
    reach: Annotated[
        float,
        Field(gt=0, le=1, description="Fraction of the robot's sampled reach the path stays in."),
    ] = 0.9
    samples: Annotated[int, Field(ge=2, le=100_000, description="Path points checked.")] = 129
    max_tries: Annotated[int, Field(ge=1, le=1_000_000, description="Draws per task.")] = 1000


#: Default of ``[sweep] max_cases``.
MAX_CASES = 100_000


class SweepSpec(Strict):
    """The ``[sweep]`` table."""

    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(default_factory=dict)
    random: RandomTasks | None = None
    max_cases: Annotated[
        int,
        Field(
            ge=1,
            description="Most cases (grid points × scenarios × method rows) the sweep may have; "
            "each is planned, validated and kept in memory before the first runs.",
        ),
    ] = MAX_CASES


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables (TOML ``a.b = [..]``) and quoted keys (``"a.b" = [..]``) alike → flat."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            items = _flatten(value, path + ".")
        else:
            items = {path: value}
        for k, v in items.items():
            if k in flat:
                raise ConfigError(f"sweep.grid.{k}", "given twice (as a dotted key and a table)")
            flat[k] = v
    return flat


def _sweep_error(exc: ValidationError, source: str) -> ConfigError:
    """The first pydantic error of the ``[sweep]`` table as a one-line `ConfigError`."""
    err = exc.errors()[0]
    loc = tuple(err["loc"])
    if loc[:1] == ("grid",) and len(loc) >= 2:
        where = "sweep.grid." + str(loc[1]) + "".join(f"[{p}]" for p in loc[2:])
    else:
        where = "sweep" + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc)
    where = f"{source}: {where}"
    if err["type"] == "extra_forbidden":
        model = RandomTasks if loc[:1] == ("random",) else SweepSpec
        close = difflib.get_close_matches(str(loc[-1]), list(model.model_fields), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        return ConfigError(where, "unknown field" + hint)
    if err["type"] == "missing":
        return ConfigError(where, "required field is missing")
    msg = err["msg"]
    value = err.get("input")
    if isinstance(value, dict | list) and len(repr(value)) > 60:
        value = None
    return ConfigError(where, msg[0].lower() + msg[1:], value)


def parse_sweep(table: Any, source: str) -> SweepSpec:
    """Validate a ``[sweep]`` table.

    Args:
        table: The table as parsed from TOML (None: no sweep table).
        source: Name used in error messages (the config path).

    Raises:
        ConfigError: Naming ``sweep.<field>``.
    """
    if table is None:
        return SweepSpec()
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: sweep", "must be a table")
    data = dict(table)
    if isinstance(data.get("grid"), dict):
        try:
            data["grid"] = _flatten(data["grid"])
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc.where}", exc.reason) from None
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise _sweep_error(exc, source) from None


# --------------------------------------------------------------------------- grid parameters


@dataclass(frozen=True)
class GridParam:
    """One ``sweep.grid`` entry, resolved against the config.

    Attributes:
        path: The dotted path as written (also the summary column name).
        kind: ``top`` (a top-level section), ``scenario`` or ``method``.
        target: Scenario name (or ``*``) or method name/label; None for ``top``.
        keys: Field path inside the target, e.g. ``("joint_limits", "mu")``,
            ``("trajectory", "length")`` or ``("c",)``.
        values: The values to sweep.
    """

    path: str
    kind: Literal["top", "scenario", "method"]
    target: str | None
    keys: tuple[str, ...]
    values: tuple[Any, ...]

    @property
    def label_key(self) -> str:
        """Key shown in row labels: the whole path for top-level ones, else the field path."""
        return self.path if self.kind == "top" else ".".join(self.keys)


def format_value(value: Any) -> str:
    """A grid value as shown in row labels (shortest round-trip form for floats)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float | str):
        return str(value) if not isinstance(value, float) else repr(value)
    return json.dumps(value, separators=(",", ":"), sort_keys=True)


def _column_value(value: Any) -> Any:
    """A grid value as stored in a summary column (lists and tables as compact JSON)."""
    if isinstance(value, bool | int | float | str):
        return value
    return json.dumps(value, separators=(",", ":"), sort_keys=True)


def _trajectory_fields(kind: str | None) -> list[str]:
    model = _TRAJECTORIES.get(str(kind))
    return [f for f in model.model_fields if f != "kind"] if model else []


def _method_fields(name: str) -> list[str]:
    if name == "qp:*":
        names = [n for n in METHODS if n.startswith("qp:")]
    else:
        names = [name]
    fields: list[str] = []
    for n in names:
        cls = METHODS.get(n)
        if cls is not None:
            fields += [f for f in cls.Settings.model_fields if f not in fields]
    return fields


def _grid_candidates(raw: dict[str, Any]) -> dict[str, tuple[str, str | None, tuple[str, ...]]]:
    """Every valid grid path of a config → (kind, target, keys)."""
    out: dict[str, tuple[str, str | None, tuple[str, ...]]] = {}
    for sec, model in _SECTIONS.items():
        for f in model.model_fields:
            out[f"{sec}.{f}"] = ("top", None, (sec, f))
    scenarios = [s for s in raw.get("scenarios", []) if isinstance(s, dict)]
    any_fields = []
    for sc in scenarios:
        kind = (sc.get("trajectory") or {}).get("kind")
        fields = _trajectory_fields(kind)
        any_fields += [f for f in fields if f not in any_fields]
        name = str(sc.get("name"))
        for f in fields:
            out[f"scenarios.{name}.trajectory.{f}"] = ("scenario", name, ("trajectory", f))
        for sec in _SCENARIO_SECTIONS:
            for f in _SECTIONS[sec].model_fields:
                out[f"scenarios.{name}.{sec}.{f}"] = ("scenario", name, (sec, f))
    if scenarios:
        for f in any_fields:
            out[f"scenarios.*.trajectory.{f}"] = ("scenario", "*", ("trajectory", f))
        for sec in _SCENARIO_SECTIONS:
            for f in _SECTIONS[sec].model_fields:
                out[f"scenarios.*.{sec}.{f}"] = ("scenario", "*", (sec, f))
    for entry in raw.get("methods", []):
        if not isinstance(entry, dict):
            continue
        fields = _method_fields(str(entry.get("name")))
        for key in (entry.get("name"), entry.get("label")):
            if key:
                for f in fields:
                    out[f"methods.{key}.{f}"] = ("method", str(key), (f,))
    return out


def resolve_grid(
    grid: dict[str, list[Any]], raw: dict[str, Any], source: str, table: str = "sweep.grid"
) -> list[GridParam]:
    """Check every grid path against the config.

    Args:
        table: Where the paths are written, for messages (`api_config` reuses these paths).

    Raises:
        ConfigError: ``<table>.<path>``: unknown path, with a did-you-mean.
    """
    candidates = _grid_candidates(raw)
    params = []
    for path, values in grid.items():
        if path not in candidates:
            close = difflib.get_close_matches(path, list(candidates), n=1, cutoff=0.6)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise ConfigError(
                f"{source}: {table}.{path}",
                "unknown parameter (use <section>.<field>, scenarios.<name>.<section>.<field>, "
                f"scenarios.<name>.trajectory.<field> or methods.<name>.<setting>){hint}",
            )
        kind, target, keys = candidates[path]
        params.append(GridParam(path, kind, target, keys, tuple(values)))  # type: ignore[arg-type]
    return params


def _scenario_has(sc: dict[str, Any], keys: tuple[str, ...]) -> bool:
    if keys[0] == "trajectory":
        return keys[1] in _trajectory_fields((sc.get("trajectory") or {}).get("kind"))
    return True


def _method_matches(entry: dict[str, Any], target: str | None) -> bool:
    return target is not None and target in (entry.get("name"), entry.get("label"))


def apply_param(raw: dict[str, Any], param: GridParam, value: Any) -> None:
    """Set one grid value in a raw config (in place)."""
    value = copy.deepcopy(value)
    if param.kind == "top":
        sec, f = param.keys
        section = raw.setdefault(sec, {})
        section[f] = value
    elif param.kind == "scenario":
        for sc in raw["scenarios"]:
            if (param.target == "*" and _scenario_has(sc, param.keys)) or sc[
                "name"
            ] == param.target:
                sec, f = param.keys
                sc.setdefault(sec, {})[f] = value
    else:
        for entry in raw["methods"]:
            if _method_matches(entry, param.target):
                entry[param.keys[0]] = value


def _applies(param: GridParam, sc: dict[str, Any], entry: dict[str, Any]) -> bool:
    """Whether a grid value reaches the case (scenario overrides hide top-level defaults)."""
    if param.kind == "top":
        sec, f = param.keys
        return sec not in _SCENARIO_SECTIONS or f not in (sc.get(sec) or {})
    if param.kind == "scenario":
        return (param.target == "*" and _scenario_has(sc, param.keys)) or sc["name"] == param.target
    return _method_matches(entry, param.target)


# --------------------------------------------------------------------------- random tasks


def task_bounds(
    robot: Robot, limits: JointLimitsConfig, margin: float
) -> tuple[np.ndarray, np.ndarray]:
    """The box random start configurations are drawn from [rad].

    With e⁻, e⁺ the inner edges of the critical areas (ηθ⁻, ηθ⁺, or their
    midpoint form, as `limits.critical_boundaries`) and w = e⁺ − e⁻, q0 is
    uniform in [e⁻ + margin·w, e⁺ − margin·w].
    """
    lo, hi = critical_boundaries(robot.lower, robot.upper, limits)
    width = hi - lo
    return lo + margin * width, hi - margin * width


def reach_bound(robot: Robot, fraction: float) -> float:
    """Distance from `Robot.base_point` a random task must stay within [m].

    ``fraction`` × `Robot.sampled_reach` (the farthest tip distance over 256
    seeded random configurations within the limits, itself a lower bound of
    the true reach), so an accepted path is never flagged ``unreachable``.
    """
    return fraction * robot.sampled_reach()


def _draw_task(
    rng: np.random.Generator, spec: RandomTasks, robot: Robot, q_lo: np.ndarray, q_hi: np.ndarray
) -> tuple[np.ndarray, dict[str, Any], float]:
    """One candidate: start configuration, trajectory table and its size [m]."""
    q0 = rng.uniform(q_lo, q_hi)
    kind = spec.kinds[int(rng.integers(len(spec.kinds)))]
    duration = float(rng.uniform(*spec.duration))
    if kind == "line":
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        length = float(rng.uniform(*spec.length))
        traj = {
            "kind": "line",
            "length": length,
            "direction": [float(x) for x in direction],
            "duration": duration,
            "timing": spec.timing,
        }
        return q0, traj, length
    radius = float(rng.uniform(*spec.radius))
    tilt = float(rng.uniform(*spec.tilt))
    traj = {
        "kind": "circle",
        "radius": radius,
        "tilt": tilt,
        "duration": duration,
        "timing": spec.timing,
    }
    return q0, traj, radius


def task_path(robot: Robot, q0: np.ndarray, trajectory: dict[str, Any], samples: int) -> np.ndarray:
    """Tool-tip path of a task sampled at `samples` instants over its duration [m], (samples, 3)."""
    start = robot.tip_position(np.asarray(q0, dtype=float))
    t = np.linspace(0.0, trajectory["duration"], samples)
    if trajectory["kind"] == "line":
        traj = Line(
            start,
            trajectory["duration"],
            trajectory["timing"],
            trajectory["length"],
            tuple(trajectory["direction"]),
        )
    else:
        traj = Circle(
            start,
            trajectory["duration"],
            trajectory["timing"],
            trajectory["radius"],
            trajectory["tilt"],
        )
    return traj.evaluate(t)[0]


def random_tasks(
    spec: RandomTasks, robot: Robot, limits: JointLimitsConfig, source: str
) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """Draw reachable random tasks, reproducibly.

    Task i uses ``numpy.random.default_rng(SeedSequence(seed).spawn(count)[i])``,
    so it does not depend on `count`. Each draw picks q0 in `task_bounds`, a kind
    from ``kinds``, a duration, and a line (uniform random unit direction and a
    length) or a circle (radius and tilt of its plane about x; the circle goes
    through the start point, its centre at −radius along x); a draw whose
    sampled path leaves `reach_bound` is rejected and drawn again.

    Returns:
        (scenario table, task columns) per task.

    Raises:
        ConfigError: Empty start box, or a task that stays unreachable after
            ``max_tries`` draws.
    """
    q_lo, q_hi = task_bounds(robot, limits, spec.margin)
    if not (np.all(np.isfinite(q_lo)) and np.all(np.isfinite(q_hi))):
        raise ConfigError(f"{source}: sweep.random", "needs finite joint limits on every joint")
    if np.any(q_hi < q_lo):
        raise ConfigError(
            f"{source}: sweep.random.margin",
            "leaves no room for q0 between the critical areas (or joint_limits.reference "
            "'zero' on a joint range that does not straddle 0)",
            spec.margin,
        )
    bound = reach_bound(robot, spec.reach)
    base = robot.base_point
    tasks = []
    for i, child in enumerate(np.random.SeedSequence(spec.seed).spawn(spec.count)):
        rng = np.random.default_rng(child)
        for _ in range(spec.max_tries):
            q0, traj, size = _draw_task(rng, spec, robot, q_lo, q_hi)
            path = task_path(robot, q0, traj, spec.samples)
            if float(np.max(np.linalg.norm(path - base, axis=1))) <= bound:
                break
        else:
            raise ConfigError(
                f"{source}: sweep.random",
                f"task {i}: no path within the reach bound {bound:.3f} m in {spec.max_tries} "
                "draws; lower length/radius or raise reach",
            )
        scenario = {
            "name": f"task{i:04d}",
            "trajectory": traj,
            "simulation": {"q0": [float(x) for x in q0]},
        }
        columns = {
            "task_kind": traj["kind"],
            "task_size_m": size,
            "task_duration_s": traj["duration"],
        }
        tasks.append((scenario, columns))
    return tasks


# --------------------------------------------------------------------------- the sweep plan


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
        param_columns: Sweep columns of the summary, after `schema.SUMMARY_COLUMNS`.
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
        """(case, estimated peak memory of its records in [B]) per case (`runner.check_memory`).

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
