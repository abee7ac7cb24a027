"""The torque-level plant: the robot the commanded torques act on.

Without a plant the loop integrates the method's θ̈ directly (the paper's runs). With one,
the controller's model turns the method's θ̈ into the command τ = Ĥθ̈ + b̂ (at the
measured state), and the plant — a second Pinocchio model, the controller's with the
configured mismatch — applies it:

    τ_a = clip(τ, −τmax, τmax)   (with ``saturation``; else τ_a = τ)
    θ̈ = ABA_plant(θ, θ̇, τ_a − Dθ̇)

at the true state (θ, θ̇); the integrator advances the true state with this θ̈ (rk4 evaluates
the plant at each stage). The controller sees θ + n_θ, θ̇ + n_θ̇ (Gaussian, seeded).

The plant's model: the controller's, each link's mass and rotational inertia scaled by
``mass_scale``, a payload (mass, centre of mass and inertia in the tip frame) appended to
the tip frame's body, and the rotor inertia (``model.armature``) on or off on its own.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from torqueopt_cli.core.config import PlantConfig
from torqueopt_cli.core.robots.puma560 import GEAR_RATIO, MOTOR_INERTIA
from torqueopt_cli.exceptions import ConfigError


def plant_model(model: pin.Model, tip_id: int, cfg: PlantConfig, rotor: np.ndarray | None,
                where: str = "plant") -> pin.Model:  # fmt: skip
    """The plant's Pinocchio model: a copy of the controller's with the mismatch of `cfg`.

    Args:
        model: The controller's model (not changed).
        tip_id: Frame id of the tool tip (the payload's frame).
        cfg: The ``[plant]`` table.
        rotor: The robot's reflected rotor inertia Jm·G² per joint in [kg·m²] (None: the
            robot has none on record).
        where: The table in error messages.

    Raises:
        ConfigError: ``rotor_inertia = true`` for a robot without rotor data.
    """
    plant = model.copy()
    if cfg.mass_scale != 1.0:
        s = cfg.mass_scale
        for j in range(1, plant.njoints):
            y = plant.inertias[j]
            plant.inertias[j] = pin.Inertia(s * y.mass, y.lever.copy(), s * y.inertia)
    if cfg.rotor_inertia is True:
        if rotor is None:
            raise ConfigError(f"{where}.rotor_inertia", "the robot has no rotor inertia on record")
        plant.armature = np.array(rotor, dtype=float)
    elif cfg.rotor_inertia is False:
        plant.armature = np.zeros(plant.nv)
    if cfg.payload_mass > 0.0:
        frame = plant.frames[tip_id]
        payload = pin.Inertia(
            cfg.payload_mass, np.array(cfg.payload_com, dtype=float),
            np.diag(np.array(cfg.payload_inertia, dtype=float)),
        )  # fmt: skip
        plant.appendBodyToJoint(frame.parentJoint, payload, frame.placement)
    return plant


def friction_vector(cfg: PlantConfig, n: int, where: str = "plant") -> np.ndarray:
    """D per joint in [N·m·s/rad] (one value for every joint, or one per joint).

    Raises:
        ConfigError: A list whose length is not n.
    """
    if isinstance(cfg.friction, list):
        if len(cfg.friction) != n:
            raise ConfigError(
                f"{where}.friction", f"needs one value per joint ({n}), got {len(cfg.friction)}"
            )
        return np.array(cfg.friction, dtype=float)
    return np.full(n, float(cfg.friction))


class Plant:
    """The plant of one run: (θ, θ̇, τ) → θ̈, its measurement noise and true tip pose.

    A fresh instance per run (its noise generator starts at the seed).

    Args:
        model: The plant's model (`plant_model`).
        tip_id: Frame id of the tool tip.
        cfg: The ``[plant]`` table.
        friction: D per joint in [N·m·s/rad].
        torque_max: τmax per joint in [N·m] (∞: no limit), used with ``saturation``.
    """

    def __init__(self, model: pin.Model, tip_id: int, cfg: PlantConfig, friction: np.ndarray,
                 torque_max: np.ndarray):  # fmt: skip
        self.model, self.data, self.tip_id = model, model.createData(), tip_id
        n = model.nv
        self.n = n
        self.friction = friction if np.any(friction) else None
        self.tau_max = np.asarray(torque_max, dtype=float) if cfg.saturation else None
        self.noisy = cfg.noisy
        self.sigma = np.concatenate([np.full(n, cfg.noise_q), np.full(n, cfg.noise_qd)])
        self.rng = np.random.default_rng(cfg.seed)
        self.noise = np.zeros(2 * n)
        self.held = False  # `hold`
        self.applied = np.empty(n)  # τ_a of the last `acceleration` call

    def measure(self, x: np.ndarray, fresh: bool) -> np.ndarray:
        """The state the controller sees: x itself without noise, else x + n.

        Args:
            x: The true state [θ; θ̇] (2n,).
            fresh: Draw this control step's noise (False: an rk4 stage reuses its step's).
        """
        if not self.noisy:
            return x
        if fresh:
            if not self.held:
                self.noise = self.rng.standard_normal(2 * self.n) * self.sigma
            self.held = False
        return x + self.noise

    def hold(self) -> None:
        """Make the next fresh `measure` reuse this step's noise sample (a step redone on
        another stepper sees what it saw: same seed, same run on every loop)."""
        self.held = True

    def acceleration(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """θ̈ of the plant at the true state x under the command τ (applied torque in `applied`).

        Args:
            x: True state [θ; θ̇] (2n,).
            tau: Commanded torque in [N·m] (n,).

        Returns:
            The plant's θ̈ in [rad/s²] (a fresh array).
        """
        n = self.n
        qd = x[n:]
        applied = self.applied
        if self.tau_max is not None:
            np.clip(tau, -self.tau_max, self.tau_max, out=applied)
        else:
            applied[:] = tau
        net = applied if self.friction is None else applied - self.friction * qd
        return pin.aba(self.model, self.data, x[:n], qd, net).copy()

    def tip(self, q: np.ndarray) -> pin.SE3:
        """The true tip placement at θ = `q` [rad] (the plant's kinematics: the controller's)."""
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self.tip_id)


def rotor_of(robot) -> np.ndarray | None:
    """The robot's reflected rotor inertia Jm·G² per joint in [kg·m²], or None (not on record).

    The PUMA 560's from its motor data (whether or not the controller's model includes it);
    another robot's from its model's armature, where non-zero.
    """
    if robot.name == "puma560":
        return MOTOR_INERTIA * GEAR_RATIO**2
    armature = np.array(robot.model.armature, dtype=float)
    return armature if np.any(armature) else None


def build_plant(robot, cfg: PlantConfig, torque_max: np.ndarray, where: str = "plant") -> Plant:
    """The `Plant` of one run of `robot` (the controller's model) under `cfg`.

    Args:
        robot: The controller's robot.
        cfg: The ``[plant]`` table (enabled).
        torque_max: τmax per joint in [N·m] (the scenario's torque limits; ∞: none).
        where: The table in error messages, e.g. ``cfg.toml: scenarios[0].plant``.

    Raises:
        ConfigError: Friction of the wrong length, rotor inertia without data, saturation
            without any torque limit.
    """
    if cfg.saturation and not np.isfinite(torque_max).any():
        raise ConfigError(
            f"{where}.saturation",
            f"robot '{robot.name}' gives no torque limits; set torque_limits.max",
        )
    model = plant_model(robot.model, robot.tip_id, cfg, rotor_of(robot), where)
    return Plant(model, robot.tip_id, cfg, friction_vector(cfg, robot.n, where), torque_max)
