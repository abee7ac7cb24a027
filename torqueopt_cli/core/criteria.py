"""Step criteria: the cost ½θ̈ᵀWθ̈ + cᵀθ̈ that every QP-type method solves at each step.

The run's criterion (`config.CriterionConfig`, a scenario setting) is turned into (W, c)
here, once per step and in this one place (`Criterion.cost`), from the step's dynamics
H, b (τ = Hθ̈ + b) and state θ, θ̇. Up to a constant in θ̈:

* ``paper``: ½θ̈ᵀHθ̈ + bᵀθ̈ = ½τᵀH⁻¹τ (Zhang & Wang's (9)): W = H, c = b;
* ``torque``: ½τᵀWττ, Wτ = diag(1/range²) (Hollerbach–Suh's criterion, as a QP with
  limits): W = HWτH, c = HWτb (Wτ scaled by range_min², which keeps the minimiser);
* ``acceleration``: ½‖θ̈‖²: W = I, c = 0;
* ``repetitive``: ½‖θ̈ + (λ₁ + λ₂)θ̇ + λ₁λ₂(θ − θ(0))‖², the drift-free criterion obtained
  by imposing ë + (λ₁ + λ₂)ė + λ₁λ₂e = 0 on e = θ − θ(0): W = I,
  c = (λ₁ + λ₂)θ̇ + λ₁λ₂(θ − θ(0));
* ``damped``: ½(θ̈ + kθ̇)ᵀH(θ̈ + kθ̇) + bᵀθ̈, the paper's criterion with the self-motion
  damped: W = H, c = b + kHθ̇.

The paper's criterion leaves the step problem as it is (W, c read as H, b: bit for bit
the path without criteria). A method that does not solve the QP (`Method.follows_criterion`
false: the closed forms) ignores the criterion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torqueopt_cli.core.config import CriterionConfig
from torqueopt_cli.exceptions import ConfigError

#: Each criterion's formula and settings, as `torqueopt list` shows them.
CRITERIA_TEXT: dict[str, tuple[str, str]] = {
    "paper": ("½θ̈ᵀHθ̈ + bᵀθ̈ = ½τᵀH⁻¹τ + const (the default)", "—"),
    "torque": ("½τᵀWττ, Wτ = diag(1/range²)", "torque_ranges [N·m] (default: τmax)"),
    "acceleration": ("½‖θ̈‖²", "—"),
    "repetitive": ("½‖θ̈ + (λ₁ + λ₂)θ̇ + λ₁λ₂(θ − θ(0))‖²", "lambda1, lambda2 [1/s] (1, 1)"),
    "damped": ("½(θ̈ + kθ̇)ᵀH(θ̈ + kθ̇) + bᵀθ̈", "k [1/s] (1)"),
}


@dataclass(frozen=True)
class Criterion:
    """A run's criterion, resolved for its robot and start.

    Attributes:
        name: One of `config.CRITERIA`.
        lambda1, lambda2: λ₁, λ₂ of ``repetitive`` in [1/s].
        k: Damping of ``damped`` in [1/s].
        weights: Wτ's diagonal range_min²/range² (``torque``; 1/range² up to the factor
            range_min², which leaves the minimiser as it is), else None.
        q0: θ(0) in [rad] (``repetitive``), else None.
    """

    name: str = "paper"
    lambda1: float = 1.0
    lambda2: float = 1.0
    k: float = 1.0
    weights: np.ndarray | None = None
    q0: np.ndarray | None = None

    @property
    def is_paper(self) -> bool:
        return self.name == "paper"

    def cost(
        self, H: np.ndarray, b: np.ndarray, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(W, c) of the step with inertia H (n, n), bias b [N·m] (n,), θ [rad], θ̇ [rad/s].

        Fresh arrays (a method may keep its problem's arrays); the paper's: H and b.
        """
        name = self.name
        if name == "paper":
            return H, b
        if name == "torque":
            WH = self.weights[:, None] * H  # Wτ H
            return H @ WH, H @ (self.weights * b)
        n = H.shape[0]
        if name == "acceleration":
            return np.eye(n), np.zeros(n)
        if name == "repetitive":
            l1, l2 = self.lambda1, self.lambda2
            return np.eye(n), (l1 + l2) * qd + (l1 * l2) * (q - self.q0)
        if name == "damped":
            return H, b + self.k * (H @ qd)
        raise ValueError(f"unknown criterion {name!r}")  # the config refuses it first

    def apply(self, problem):
        """`problem` (a `StepProblem` with θ, θ̇) with this criterion's cost fields set."""
        if self.name != "paper":
            problem.cost_matrix, problem.cost_vector = self.cost(
                problem.inertia, problem.bias, problem.q, problem.qd
            )
        return problem


PAPER = Criterion()


def resolve(
    config: CriterionConfig, q0: np.ndarray, torque_max: np.ndarray, where: str = ""
) -> Criterion:
    """The run's `Criterion` from its config.

    Args:
        config: The scenario's criterion table.
        q0: Initial joint positions θ(0) in [rad], shape (n,).
        torque_max: The run's τmax per joint in [N·m] (the default torque ranges).
        where: The scenario in error messages, e.g. ``cfg.toml: scenarios[0]``.

    Raises:
        ConfigError: ``torque`` with ranges not one per joint, or none known for a joint.
    """
    n = len(q0)
    weights = None
    if config.name == "torque":
        field = f"{where}.criterion.torque_ranges" if where else "criterion.torque_ranges"
        ranges = config.torque_ranges
        if ranges is not None and len(ranges) != n:
            raise ConfigError(field, f"needs {n} values, one per joint", ranges)
        r = np.asarray(torque_max if ranges is None else ranges, dtype=float)
        if not (np.isfinite(r).all() and (r > 0).all()):
            missing = [int(j) + 1 for j in np.flatnonzero(~(np.isfinite(r) & (r > 0)))]
            raise ConfigError(
                field, f"the robot gives no torque range for joint(s) {missing}; set {n} values"
            )
        # Wτ = diag(1/range²) times range_min² (a positive factor: the same minimiser), so
        # that the QP's numbers keep the paper's magnitude for the backends' absolute
        # tolerances and the network's time scale (1/range² ~ 1e-4 would shrink W as much).
        weights = (r.min() / r) ** 2
    return Criterion(
        name=config.name, lambda1=config.lambda1, lambda2=config.lambda2, k=config.k,
        weights=weights, q0=np.array(q0, dtype=float) if config.name == "repetitive" else None,
    )  # fmt: skip
