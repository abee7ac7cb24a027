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
  configurations), each one a scenario; see `sweep.tasks.random_tasks`.

Here the table is read and checked: `parse_sweep` validates it, `resolve_grid` checks each
grid path against the config; `sweep.plan` expands it into cases.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal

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
)
from torqueopt_cli.core.trajectories import TIMING_LAWS
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.methods import METHODS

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
