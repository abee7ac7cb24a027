"""Configuration files: TOML validated by pydantic, errors turned into one line.

A config names the robot, one or more scenarios (a trajectory plus simulation
settings) and one or more methods; a run is their cross product. Top-level
`simulation`, `joint_limits`, `velocity_limits`, `acceleration_limits`,
`torque_limits`, `feedback`, `plant` and `criterion` tables are defaults that each scenario
may override field by field.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from torqueopt_cli.core.oneline import check_one_line
from torqueopt_cli.core.trajectories import TIMING_LAWS
from torqueopt_cli.exceptions import ConfigError


def check_path_component(value: str) -> str:
    """Check that a name can be one file or folder name of its own.

    Config, scenario and method names become parts of paths (``results/<name>/``,
    ``timeseries/<scenario>__<method>.csv``), so each must stay inside the folder
    it is written in and must not be hidden there.

    Args:
        value: The name.

    Returns:
        `value`, unchanged.

    Raises:
        ValueError: Empty, ``.`` or ``..``, starting with ``.`` (a hidden name),
            or holding a path separator (``/``, ``\\``) or NUL.
    """
    if value in ("", ".", ".."):
        raise ValueError("must be a file or folder name, not '', '.' or '..'")
    if any(c in value for c in ("/", "\\", "\0")):
        raise ValueError("must be a single path component (no '/', '\\' or NUL)")
    if value.startswith("."):
        raise ValueError("must not start with '.' (a hidden file or folder name)")
    return value


#: A name that becomes (part of) a file or folder name: the allowed characters, one component.
SafeName = Annotated[
    str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$"), AfterValidator(check_path_component)
]
SafeLabel = Annotated[
    str, Field(min_length=1, pattern=r"^[A-Za-z0-9_:.\-]+$"), AfterValidator(check_path_component)
]

# strict: a TOML boolean or string is not a number (pydantic would coerce true to 1.0).
Finite = Annotated[float, Field(allow_inf_nan=False, strict=True)]
PositiveFinite = Annotated[float, Field(gt=0, allow_inf_nan=False, strict=True)]

#: The strictness of every config table and of method settings (`methods.base.MethodSettings`):
#: unknown fields are errors and values are not coerced (a TOML boolean or string is not a
#: number, a number or string is not a boolean, a float is not an integer; an integer is a
#: float). A tuple field takes a TOML array with ``Field(strict=False)`` (its items stay strict).
STRICT = ConfigDict(extra="forbid", frozen=True, strict=True)


#: Most control steps of one run (the memory a run may take is checked too: `runner.memory`).
MAX_STEPS = 50_000_000


class Strict(BaseModel):
    """A config table: unknown fields are errors, values are not coerced (see `STRICT`)."""

    model_config = STRICT


class RobotConfig(Strict):
    name: str = Field(
        "puma560", description="'puma560', 'panda' or a URDF path (relative to the config)"
    )
    tip_frame: str | None = None
    task: Literal["position", "pose"] = "position"
    rotor_inertia: bool = True


class SimulationConfig(Strict):
    dt: PositiveFinite = 1e-3
    duration: PositiveFinite | None = Field(None, description="[s]; default: trajectory duration")
    integrator: Literal["euler", "rk4"] = Field(
        "euler",
        description="'euler': θ̈ held over each control period and integrated exactly, "
        "θ += dt·θ̇ + ½dt²θ̈, θ̇ += dt·θ̈ (a zero-order hold on θ̈; named 'euler' since the "
        "first results, not the explicit Euler θ += dt·θ̇); 'rk4': classical RK4, the method "
        "evaluated at each stage",
    )
    q0: list[Finite] | None = Field(None, description="Initial joint positions [rad]; default 0")
    qd0: list[Finite] | None = Field(
        None, description="Initial joint velocities [rad/s]; default 0"
    )
    timeseries: bool = True
    timeseries_format: Literal["parquet", "csv"] | None = Field(
        None, description="Format of the time series written: 'parquet' (default) or 'csv'"
    )
    singularity_threshold: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False, strict=True)] = (
        Field(
            1e-3,
            description="A step whose Jacobian has σ_min/σ_max below this ends the run with "
            "status 'singular' (0 disables the check)",
        )
    )

    compiled: bool = Field(
        True,
        description="Run the compiled loop where it applies (position tasks: methods with a "
        "numba kernel, and compiled assembly/update around the QP backends with euler); "
        "false: every step on the Python path",
    )
    deadline: PositiveFinite | None = Field(
        None,
        description="Per-step deadline in [s] that `deadline_misses` counts against: the steps "
        "whose solve time (the summary's solve-time span) exceeds it; default: the control "
        "period dt",
    )
    optimality: bool = Field(
        True,
        description="Measure every step's optimality conditions after the run (primal and "
        "dual residual, duality gap, cost error; ~10 µs a step, outside the timed span; "
        "docs/accuracy.md); false: those columns empty and no run judged 'inaccurate'",
    )


class JointLimitsConfig(Strict):
    enabled: bool = True
    mu: PositiveFinite = 20.0
    eta: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False, strict=True)] = 0.9
    reference: Literal["zero", "midpoint"] = Field(
        "zero",
        description="'zero': the paper's ξ = μ(ηθ± − θ), needs θ⁻ < 0 < θ⁺; "
        "'midpoint': the same measured from the middle of each joint's range",
    )
    law: Literal["paper", "viability"] = Field(
        "paper",
        description="'paper': the position law (8), ξ± = μ(ηθ± − θ) (mu, eta, reference); "
        "'viability': Del Prete's discrete-time bounds (RA-L 2018, TSID's "
        "TaskJointPosVelAccBounds) that keep θ within the robot's θ± and θ̇, θ̈ within their "
        "limits at every step; needs acceleration_limits.max",
    )


LimitValues = Annotated[list[PositiveFinite], Field(min_length=1)]


class VelocityLimitsConfig(Strict):
    enabled: bool = Field(
        False,
        description="Turn |θ̇ᵢ| ≤ θ̇ᵢmax into the acceleration bounds κ(∓θ̇max − θ̇) of every step",
    )
    max: LimitValues | None = Field(
        None,
        description="θ̇max per joint in [rad/s]; default: the robot's (the URDF's `velocity`)",
    )
    kappa: PositiveFinite = Field(
        20.0,
        description="Gain κ in [1/s] of ξ = κ(θ̇± − θ̇): θ̇ approaches its limit with time "
        "constant 1/κ (κ·dt ≤ 1 keeps θ̇ₖ₊₁ = θ̇ₖ + dt·θ̈ₖ inside it; κ·dt > 1 is refused)",
    )


class AccelerationLimitsConfig(Strict):
    enabled: bool = Field(False, description="Bound |θ̈ᵢ| ≤ θ̈ᵢmax at every step")
    max: LimitValues | None = Field(
        None, description="θ̈max per joint in [rad/s²] (required when enabled)"
    )


class TorqueLimitsConfig(Strict):
    enabled: bool = Field(
        False,
        description="Add τ⁻ ≤ Hθ̈ + b ≤ τ⁺ (τ± = ±τmax) as general rows of every step's QP",
    )
    max: LimitValues | None = Field(
        None,
        description="τmax per joint in [N·m], measured in every run; default: the robot's "
        "(the URDF's `effort`; the PUMA 560: the torque ranges of the literature)",
    )


#: The step criteria every QP-type method solves (`criteria`; the default: the paper's).
CRITERIA = ("paper", "torque", "acceleration", "repetitive", "damped")

#: The `CriterionConfig` keys each criterion reads (beside `name`); any other key given a
#: value is an error (`check_criterion_keys`).
CRITERION_KEYS: dict[str, tuple[str, ...]] = {
    "paper": (),
    "torque": ("torque_ranges",),
    "acceleration": (),
    "repetitive": ("lambda1", "lambda2"),
    "damped": ("k",),
}


class CriterionConfig(Strict):
    name: Literal[CRITERIA] = Field(  # type: ignore[valid-type]
        "paper",
        description="The cost ½θ̈ᵀWθ̈ + cᵀθ̈ of every step's QP: 'paper' (½θ̈ᵀHθ̈ + bᵀθ̈), "
        "'torque' (½τᵀWττ), 'acceleration' (½‖θ̈‖²), 'repetitive' (½‖θ̈ + (λ₁ + λ₂)θ̇ + "
        "λ₁λ₂(θ − θ(0))‖²) or 'damped' (½(θ̈ + kθ̇)ᵀH(θ̈ + kθ̇) + bᵀθ̈); docs/criteria.md",
    )
    lambda1: PositiveFinite = Field(1.0, description="λ₁ of 'repetitive' in [1/s]")
    lambda2: PositiveFinite = Field(1.0, description="λ₂ of 'repetitive' in [1/s]")
    k: PositiveFinite = Field(1.0, description="Self-motion damping k of 'damped' in [1/s]")
    torque_ranges: list[PositiveFinite] | None = Field(
        None,
        description="Per-joint torque range in [N·m] of 'torque' (Wτ = diag(1/range²)); "
        "default: the run's τmax (torque_limits.max, else the robot's)",
    )


class FeedbackConfig(Strict):
    kp: Annotated[float, Field(ge=0, allow_inf_nan=False, strict=True)] = 0.0
    kd: Annotated[float, Field(ge=0, allow_inf_nan=False, strict=True)] = 0.0


NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False, strict=True)]
Vector3 = Annotated[tuple[Finite, Finite, Finite], Field(strict=False)]
NonNegative3 = Annotated[tuple[NonNegative, NonNegative, NonNegative], Field(strict=False)]


class PlantConfig(Strict):
    """The robot the commanded torques act on (`plant.Plant`); off: θ̈ is integrated directly."""

    enabled: bool = Field(
        False,
        description="Apply τ = Ĥθ̈ + b̂ to a plant model through its forward dynamics (ABA); "
        "false: the method's θ̈ is integrated directly (the paper's runs)",
    )
    payload_mass: NonNegative = Field(
        0.0, description="Mass [kg] at the tip, unknown to the controller"
    )
    payload_com: Vector3 = Field(
        (0.0, 0.0, 0.0), description="Centre of mass of the payload in the tip frame [m]"
    )
    payload_inertia: NonNegative3 = Field(
        (0.0, 0.0, 0.0),
        description="Principal moments of inertia of the payload about its centre of mass, "
        "tip-frame axes [kg·m²] (0: a point mass; each at most the sum of the other two)",
    )
    mass_scale: PositiveFinite = Field(
        1.0, description="Factor on every link's mass and rotational inertia"
    )
    rotor_inertia: bool | None = Field(
        None,
        description="Reflected rotor inertia in the plant (default: as the controller's model)",
    )
    friction: NonNegative | Annotated[list[NonNegative], Field(min_length=1)] = Field(
        0.0,
        description="Viscous friction D [N·m·s/rad], one value or one per joint: −Dθ̇ is added "
        "to the applied torque",
    )
    saturation: bool = Field(
        False,
        description="Clip the commanded torque at ±τmax (the scenario's torque limits, "
        "`torque_limits.max` or the robot's)",
    )
    noise_q: NonNegative = Field(
        0.0, description="Standard deviation of the measurement noise on θ [rad]"
    )
    noise_qd: NonNegative = Field(
        0.0, description="Standard deviation of the measurement noise on θ̇ [rad/s]"
    )
    seed: Annotated[int, Field(ge=0, strict=True)] = Field(
        0, description="Seed of the measurement noise (numpy default_rng)"
    )

    @field_validator("payload_inertia")
    @classmethod
    def _triangle(cls, v):
        # Principal moments of a rigid body: each at most the sum of the other two (a body
        # with I₁ > I₂ + I₃ would need negative mass somewhere); Pinocchio accepts it.
        total = sum(v)
        for axis, moment in enumerate(v):
            if moment > total - moment + 1e-12 * total:
                others = " + ".join(f"{v[j]:g}" for j in range(3) if j != axis)
                raise ValueError(
                    f"principal moment {axis + 1} ({moment:g} kg·m²) exceeds the sum of the "
                    f"other two ({others}): no rigid body has these moments (each must be "
                    "at most the sum of the other two)"
                )
        return v

    @property
    def noisy(self) -> bool:
        """Whether the controller sees a noisy measurement of the state."""
        return self.noise_q > 0.0 or self.noise_qd > 0.0


class LineConfig(Strict):
    kind: Literal["line"]
    length: PositiveFinite = 0.30
    direction: Annotated[tuple[Finite, Finite, Finite], Field(strict=False)] = (1.0, 1.0, 1.0)
    duration: PositiveFinite = 10.0
    timing: Literal[TIMING_LAWS] = "sin2"  # type: ignore[valid-type]

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, v):
        if math.hypot(*v) < 1e-12:
            raise ValueError("direction must be a non-zero vector")
        return v


class CircleConfig(Strict):
    kind: Literal["circle"]
    radius: PositiveFinite = 0.10
    tilt: Finite = math.pi / 6
    turns: PositiveFinite = 1.0
    duration: PositiveFinite = 10.0
    timing: Literal[TIMING_LAWS] = "sin2"  # type: ignore[valid-type]


TrajectoryConfig = Annotated[LineConfig | CircleConfig, Field(discriminator="kind")]


class ScenarioConfig(Strict):
    name: SafeName
    trajectory: TrajectoryConfig
    simulation: dict[str, Any] = Field(default_factory=dict)
    joint_limits: dict[str, Any] = Field(default_factory=dict)
    velocity_limits: dict[str, Any] = Field(default_factory=dict)
    acceleration_limits: dict[str, Any] = Field(default_factory=dict)
    torque_limits: dict[str, Any] = Field(default_factory=dict)
    feedback: dict[str, Any] = Field(default_factory=dict)
    plant: dict[str, Any] = Field(default_factory=dict)
    criterion: dict[str, Any] = Field(default_factory=dict)


def colour_ok(value: str) -> bool:
    """Whether `value` is a colour matplotlib draws visibly (not ``none``: no colour)."""
    from matplotlib.colors import is_color_like  # only when a colour is given

    return is_color_like(value) and value.strip().lower() != "none"


def check_colour(value: str) -> str:
    """Check that a method's ``color`` is a colour matplotlib draws.

    Raises:
        ValueError: Not a matplotlib colour (a name, ``#rrggbb``, ``tab:blue``, ``C0``, …),
            or ``none`` (the method's lines and markers would not be drawn).
    """
    if not colour_ok(value):
        raise ValueError("not a matplotlib colour; use e.g. '#1b9e77' or 'tab:blue'")
    return value


#: The fields of a method entry that set how its row is shown, not how it runs: they are
#: written in the resolved config but left out of its digest (a case id, `config_sha256`).
PRESENTATION_FIELDS = ("color", "display_label")


class MethodConfig(BaseModel):
    """A method entry: `name`, optional `label`, `color` and `display_label`, the rest are
    the method's settings.

    Attributes:
        name: The registered method (``dual_network``, ``qp:daqp``, ``qp:*``, a plug-in).
        label: The row label in the results (a file-name-safe name; default: `name`).
        color: The method's colour in every figure (a matplotlib colour; default: its
            built-in colour or a free one, `palette`); ``--color`` overrides it.
        display_label: The text shown for the row in figures and `compare` tables (any
            text, e.g. ``"DNN (12)"``; default: the row label); ``--method-label``
            overrides it.
    """

    model_config = ConfigDict(extra="allow", frozen=True, strict=True)
    name: Annotated[str, Field(min_length=1)]
    label: SafeLabel | None = None
    color: Annotated[str, AfterValidator(check_colour)] | None = None
    display_label: Annotated[str, Field(min_length=1), AfterValidator(check_one_line)] | None = None

    @property
    def settings(self) -> dict[str, Any]:
        return dict(self.model_extra or {})


class BenchmarkConfig(Strict):
    name: SafeName | None = None
    description: str = ""
    robot: RobotConfig = RobotConfig()
    simulation: SimulationConfig = SimulationConfig()
    joint_limits: JointLimitsConfig = JointLimitsConfig()
    velocity_limits: VelocityLimitsConfig = VelocityLimitsConfig()
    acceleration_limits: AccelerationLimitsConfig = AccelerationLimitsConfig()
    torque_limits: TorqueLimitsConfig = TorqueLimitsConfig()
    feedback: FeedbackConfig = FeedbackConfig()
    plant: PlantConfig = PlantConfig()
    criterion: CriterionConfig = CriterionConfig()
    scenarios: Annotated[list[ScenarioConfig], Field(min_length=1)]
    methods: Annotated[list[MethodConfig], Field(min_length=1)]

    @model_validator(mode="after")
    def _unique(self):
        names = [s.name for s in self.scenarios]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"scenario names must be unique; repeated: {sorted(dup)}")
        return self


#: The physical limit families beside the position law (8): table name → model.
LIMIT_FAMILIES: dict[str, type[Strict]] = {
    "velocity_limits": VelocityLimitsConfig,
    "acceleration_limits": AccelerationLimitsConfig,
    "torque_limits": TorqueLimitsConfig,
}


class Scenario(BaseModel):
    """A scenario with its overrides merged into the defaults."""

    model_config = ConfigDict(frozen=True)
    name: str
    trajectory: LineConfig | CircleConfig
    simulation: SimulationConfig
    joint_limits: JointLimitsConfig
    velocity_limits: VelocityLimitsConfig = VelocityLimitsConfig()
    acceleration_limits: AccelerationLimitsConfig = AccelerationLimitsConfig()
    torque_limits: TorqueLimitsConfig = TorqueLimitsConfig()
    feedback: FeedbackConfig
    plant: PlantConfig = PlantConfig()
    criterion: CriterionConfig = CriterionConfig()

    @property
    def duration(self) -> float:
        """Simulated time in [s]: ``simulation.duration``, else the trajectory's."""
        return self.simulation.duration or self.trajectory.duration

    @property
    def steps(self) -> int:
        """Control steps of the run (its records have one more row)."""
        return int(round(self.duration / self.simulation.dt))


def _format_loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("line", "circle") and out.endswith("trajectory"):
            continue  # the discriminator tag pydantic inserts
        else:
            out += ("." if out else "") + str(part)
    return out


def _did_you_mean(field: str, model: type[BaseModel] | None) -> str:
    if model is None:
        return ""
    close = difflib.get_close_matches(field, list(model.model_fields), n=1)
    return f"; did you mean '{close[0]}'?" if close else ""


_SECTION_MODELS: dict[str, type[BaseModel]] = {
    "robot": RobotConfig,
    "simulation": SimulationConfig,
    "joint_limits": JointLimitsConfig,
    "velocity_limits": VelocityLimitsConfig,
    "acceleration_limits": AccelerationLimitsConfig,
    "torque_limits": TorqueLimitsConfig,
    "feedback": FeedbackConfig,
    "plant": PlantConfig,
    "criterion": CriterionConfig,
    "scenarios": ScenarioConfig,
    "line": LineConfig,
    "circle": CircleConfig,
    "trajectory": LineConfig,
}


def _model_for(loc: tuple) -> type[BaseModel] | None:
    parent = [p for p in loc[:-1] if isinstance(p, str)]
    if not parent:
        return BenchmarkConfig
    if parent[-1] == "trajectory":
        return LineConfig
    return _SECTION_MODELS.get(parent[-1])


def validation_to_config_error(
    exc: ValidationError,
    source: str,
    prefix: tuple = (),
    model: type[BaseModel] | None = None,
) -> ConfigError:
    """The first pydantic error as a one-line `ConfigError`.

    Args:
        exc: The pydantic error.
        source: Where the data comes from (usually the file path).
        prefix: Location of the validated data inside the config, e.g. ``("methods", 0)``
            for a method's settings (shown as ``methods[0].<field>``).
        model: The model validated (for a did-you-mean on an unknown field of `prefix`);
            default: found from the location.
    """
    err = exc.errors()[0]
    loc = tuple(prefix) + tuple(err["loc"])
    where = f"{source}: {_format_loc(loc) or '(top level)'}"
    kind = err["type"]
    if kind == "extra_forbidden":
        field = str(loc[-1])
        owner = model if model is not None and len(err["loc"]) == 1 else _model_for(loc)
        return ConfigError(where, "unknown field" + _did_you_mean(field, owner))
    msg = err["msg"]
    if kind == "value_error" and "error" in err.get("ctx", {}):
        msg = str(err["ctx"]["error"])  # without pydantic's "Value error, " prefix
    if kind == "missing":
        return ConfigError(where, "required field is missing")
    value = err.get("input")
    if isinstance(value, dict | list) and len(repr(value)) > 60:
        value = None
    return ConfigError(where, msg[0].lower() + msg[1:], value)


def _merge(section: type[Strict], base: Strict, override: dict[str, Any], where: str) -> Strict:
    try:
        return section.model_validate({**base.model_dump(), **override})
    except ValidationError as exc:
        err = validation_to_config_error(exc, where, model=section)
        raise err from None


class LoadedConfig(BaseModel):
    """A validated config with its scenarios resolved and where it came from."""

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)
    name: str
    path: Path | None
    raw: dict[str, Any]
    config: BenchmarkConfig
    scenarios: list[Scenario]
    source: str | None = None

    @property
    def where(self) -> str:
        """The name of the config in error messages (as given to `parse_config`)."""
        return self.source or (str(self.path) if self.path else self.name)

    @property
    def base_dir(self) -> Path:
        return self.path.parent if self.path else Path.cwd()

    def resolved(self) -> dict[str, Any]:
        """The resolved config as plain data (written next to the results)."""
        data = self.config.model_dump(mode="json", exclude_none=True)
        data["name"] = self.name
        data["scenarios"] = [s.model_dump(mode="json", exclude_none=True) for s in self.scenarios]
        # A config without a plant resolves as before the plant existed (same digests).
        for table in (data, *data["scenarios"]):
            if not table.get("plant", {}).get("enabled"):
                table.pop("plant", None)
        # The paper's criterion (the default) is left out: configs written before criteria
        # existed keep their resolved form and digest.
        default = CriterionConfig().model_dump(mode="json", exclude_none=True)
        for part in (data, *data["scenarios"]):
            if part.get("criterion") == default:
                del part["criterion"]
        return data

    def digest(self) -> str:
        """SHA-256 of the resolved config (stable across runs; a method's colour and
        display label, `PRESENTATION_FIELDS`, are not part of it)."""
        blob = json.dumps(without_presentation(self.resolved()), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()


def without_presentation(data: dict[str, Any]) -> dict[str, Any]:
    """A resolved config without its methods' `PRESENTATION_FIELDS` (what a digest hashes)."""
    methods = [
        {k: v for k, v in m.items() if k not in PRESENTATION_FIELDS} for m in data["methods"]
    ]
    return {**data, "methods": methods}
