"""Joint-limit laws: the critical areas of the paper's (8), the acceleration bounds they give,
and the velocity, acceleration and torque limits of a run (`PhysicalLimits`).

Zhang & Wang's (8): a joint within its critical area [θ⁻, ηθ⁻] or [ηθ⁺, θ⁺] is pushed back by the
acceleration bounds ξ⁻ = μ(ηθ⁻ − θ), ξ⁺ = μ(ηθ⁺ − θ) of the step's QP (9). Used by the
simulation (bounds per step), the metrics and plots (critical-area events) and the sweeps.

``joint_limits.law = "viability"`` replaces (8) by Del Prete's discrete-time bounds
(`ViabilityLaw`), which keep the position, velocity and acceleration limits jointly
satisfiable at every step.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from torqueopt_cli.core.config import JointLimitsConfig
from torqueopt_cli.exceptions import ConfigError


def acceleration_bounds(
    q: np.ndarray, lower: np.ndarray, upper: np.ndarray, limits: JointLimitsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Joint-acceleration bounds (8): ξ⁻ = μ(ηθ⁻ − θ), ξ⁺ = μ(ηθ⁺ − θ).

    With ``reference = "midpoint"`` the same law is measured from the middle
    of each range: ηθ± becomes c + η(θ± − c), c = (θ⁻ + θ⁺)/2.
    """
    lo, hi = critical_boundaries(lower, upper, limits)
    return bounds_from_edges(q, lo, hi, limits.mu)


def bounds_from_edges(
    q: np.ndarray, lo_edge: np.ndarray, hi_edge: np.ndarray, mu: float
) -> tuple[np.ndarray, np.ndarray]:
    """ξ⁻ = μ(e⁻ − θ), ξ⁺ = μ(e⁺ − θ) from precomputed critical-area edges e± (any shape of θ)."""
    return mu * (lo_edge - q), mu * (hi_edge - q)


def critical_boundaries(
    lower: np.ndarray, upper: np.ndarray, limits: JointLimitsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Inner edges of the critical areas, ηθ⁻ and ηθ⁺ (or their midpoint form) in [rad]."""
    if limits.reference == "midpoint":
        mid = 0.5 * (lower + upper)
        return mid + limits.eta * (lower - mid), mid + limits.eta * (upper - mid)
    return limits.eta * lower, limits.eta * upper


#: Under the viability law, bounds that cross by at most this much (relative to 1 + |ξ⁺|) are
#: made equal as TSID's `computeAccLimits` does (the position family's ξ⁺ wins, else ξ⁻).
#: On the viable set's border (a joint braking at exactly θ̈max) rounding makes them cross:
#: the braking θ̇²/2(θ⁺ − θ) has the relative error ulp(θ)/(θ⁺ − θ), 4e-9 measured on the
#: Panda 5e-8 rad from its limit. Wider crossings are a clash (`clash_message`: the state
#: is not viable), which TSID would resolve silently too.
VIABILITY_RTOL = 1e-6

#: The family names of the viability law in messages (`clash_message`).
VIABILITY_POSITION = "position limit (viability law, next step)"
VIABILITY_BRAKING = "viability bound (braking at θ̈max)"


@dataclass(frozen=True)
class ViabilityLaw:
    """The viability law of a run: Del Prete's joint position bounds for discrete time.

    Andrea Del Prete, "Joint position and velocity bounds in discrete-time acceleration/torque
    control of robot manipulators", IEEE RA-L 3(1), 2018, as TSID implements it
    (``TaskJointPosVelAccBounds``, src/tasks/task-joint-posVelAcc-bounds.cpp). The bulk
    form of `simulation.formulas.joint_viability` (the same operations, so the same bits).

    Attributes:
        lower, upper: The physical position limits θ⁻, θ⁺ in [rad], (n,).
        brake: θ̈max in [rad/s²], (n,): the deceleration the bounds count on.
        dt: The control period in [s] (the update θ' = θ + dtθ̇ + ½dt²θ̈, θ̇' = θ̇ + dtθ̈).
    """

    lower: np.ndarray
    upper: np.ndarray
    brake: np.ndarray
    dt: float

    def rows(self, q: np.ndarray, qd: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Both families' (ξ⁻, ξ⁺) in [rad/s²] at θ, θ̇ (any shape (…, n))."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return self._rows(np.asarray(q, dtype=float), np.asarray(qd, dtype=float))

    def _rows(self, q, dq):
        qmin, qmax, amax, dt = self.lower, self.upper, self.brake, self.dt
        # computeAccLimitsFromPosLimits
        two_dt_sq = 2.0 / (dt * dt)
        ub_q3 = two_dt_sq * (qmax - q - dt * dq)
        lb_q3 = two_dt_sq * (qmin - q - dt * dq)
        stop = -dq / dt
        lb_q2 = np.maximum((dq * dq) / (2.0 * (q - qmin)), stop)
        ub_q2 = np.minimum(-(dq * dq) / (2.0 * (qmax - q)), stop)
        down = dq <= 0.0
        lb_pos = np.where(down & ~(lb_q3 < stop), np.where(q != qmin, lb_q2, 0.0), lb_q3)
        ub_pos = np.where(~down & ~(ub_q3 > stop), np.where(q != qmax, ub_q2, 0.0), ub_q3)
        # computeAccLimitsFromViability
        dt_square = dt * dt
        two_a = 2.0 * dt_square
        dt_dq = dt * dq
        dt_two_dq = 2.0 * dt_dq
        two_amax = 2.0 * amax
        dt_amax_dt = amax * dt_square
        dq_square = dq * dq
        q_plus_dt_dq = q + dt_dq
        b_1 = dt_two_dq + dt_amax_dt
        b_2 = dt_two_dq - dt_amax_dt
        c_1 = dq_square - two_amax * (qmax - q_plus_dt_dq)
        delta_1 = b_1 * b_1 - (2.0 * two_a) * c_1
        c_2 = dq_square - two_amax * (q_plus_dt_dq - qmin)
        delta_2 = b_2 * b_2 - (2.0 * two_a) * c_2
        ddq_1 = np.where(delta_1 >= 0.0, (-b_1 + np.sqrt(delta_1)) / two_a, stop)
        ddq_2 = np.where(delta_2 >= 0.0, (-b_2 - np.sqrt(delta_2)) / two_a, stop)
        return {
            VIABILITY_POSITION: (lb_pos, ub_pos),
            VIABILITY_BRAKING: (np.minimum(ddq_2, stop), np.maximum(ddq_1, stop)),
        }


@dataclass(frozen=True)
class PhysicalLimits:
    """The velocity, acceleration and torque limits of one run, per joint (∞: none known).

    The acceleration bounds of a step unify every enforced family with the position law
    (8) (the acceleration-level form of the later papers of Zhang's group):

        ξ⁻ = max{μ(ηθ⁻ − θ), κ(−θ̇max − θ̇), −θ̈max},  ξ⁺ = min{μ(ηθ⁺ − θ), κ(θ̇max − θ̇), θ̈max}.

    Under the viability law (`viability` set) the velocity bounds take TSID's discrete-time
    form (±θ̇max − θ̇)/dt instead of κ(±θ̇max − θ̇): the exact condition for θ̇' = θ̇ + dtθ̈ to
    stay within ±θ̇max, which Del Prete's proof of non-empty bounds assumes (a κ < 1/dt
    would also forbid part of the braking θ̈ the viability bound may demand).

    Attributes:
        velocity: θ̇max in [rad/s], shape (n,).
        acceleration: θ̈max in [rad/s²], shape (n,).
        torque: τmax in [N·m], shape (n,).
        kappa: κ in [1/s] of the velocity bounds.
        velocity_on, acceleration_on: Whether the family enters the bounds.
        torque_on: Whether τ⁻ ≤ Hθ̈ + b ≤ τ⁺ enters the step's QP as rows (`torque_rows`).
        viability: The viability law replacing (8) (None: the paper's law or none).
    """

    velocity: np.ndarray
    acceleration: np.ndarray
    torque: np.ndarray
    kappa: float = 20.0
    velocity_on: bool = False
    acceleration_on: bool = False
    torque_on: bool = False
    viability: ViabilityLaw | None = field(default=None)

    def torque_rows(self, inertia: np.ndarray, bias: np.ndarray):
        """The rows of τ⁻ ≤ Hθ̈ + b ≤ τ⁺: (H, −τmax − b, τmax − b) (fresh bound arrays)."""
        return inertia, -self.torque - bias, self.torque - bias

    @property
    def enforced(self) -> bool:
        """Whether any family enters the step's bounds."""
        return self.velocity_on or self.acceleration_on

    def bound_rows(self, q: np.ndarray, qd: np.ndarray) -> dict[str, tuple[np.ndarray, ...]]:
        """Each enforced family's (ξ⁻, ξ⁺) at θ̇ (the position law is the caller's)."""
        rows = {}
        if self.velocity_on and self.viability is not None:  # TSID's (±θ̇max − θ̇)/dt
            dt = self.viability.dt
            rows["velocity limit"] = ((-self.velocity - qd) / dt, (self.velocity - qd) / dt)
        elif self.velocity_on:  # in the loop's order of operations: κθ̇max − κθ̇
            k = self.kappa
            rows["velocity limit"] = ((-k * self.velocity) - k * qd, (k * self.velocity) - k * qd)
        if self.acceleration_on:
            shape = np.shape(qd)
            rows["acceleration limit"] = (
                np.broadcast_to(-self.acceleration, shape).copy(),
                np.broadcast_to(self.acceleration, shape).copy(),
            )
        return rows


def run_bounds(
    q: np.ndarray,
    qd: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray] | None,
    mu: float,
    physical: PhysicalLimits,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The unified bounds ξ± (see `PhysicalLimits`) of every row of a run, in bulk.

    The formula the loop assembles step by step (`simulation.formulas.assemble`), for the
    records of every method, whether or not it honours the bounds.

    Args:
        q, qd: θ and θ̇ per step, (L, n).
        edges: Critical-area edges e± of the position law (None: the law is off).
        mu: μ of the position law.
        physical: The other families (with `physical.viability`, the viability law replaces
            the position law (8), and `edges` and `mu` are not read).

    Returns:
        (ξ⁻, ξ⁺), each (L, n), or None when no family is on.
    """
    rows = list(physical.bound_rows(q, qd).values())
    if physical.viability is not None:
        rows[:0] = physical.viability.rows(q, qd).values()
    elif edges is not None:
        rows.insert(0, bounds_from_edges(q, edges[0], edges[1], mu))
    if not rows:
        return None
    lo, hi = rows[0][0].copy(), rows[0][1].copy()
    for a, b in rows[1:]:
        np.maximum(lo, a, out=lo)
        np.minimum(hi, b, out=hi)
    if physical.viability is not None:
        return resolve_viability(lo, hi, rows[0][1])
    return lo, hi


def resolve_viability(
    lo: np.ndarray, hi: np.ndarray, hi_position: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """TSID's resolution of crossed bounds, within `VIABILITY_RTOL` (in place).

    Args:
        lo, hi: The combined ξ⁻, ξ⁺ in [rad/s²].
        hi_position: ξ⁺ of the viability law's position family (it wins when it binds).
    """
    cross = (lo > hi) & (lo - hi <= VIABILITY_RTOL * (1.0 + np.abs(hi)))
    if cross.any():
        keep_hi = cross & (hi == hi_position)
        keep_lo = cross & ~keep_hi
        lo[keep_hi] = hi[keep_hi]
        hi[keep_lo] = lo[keep_lo]
    return lo, hi


def physical_limits(robot, scenario, where: str = "") -> PhysicalLimits:
    """The run's `PhysicalLimits` from the scenario's tables and the robot's own limits.

    Args:
        robot: The robot (`velocity_max`, `effort_max`).
        scenario: The scenario (`config.Scenario`).
        where: The scenario in error messages, e.g. ``cfg.toml: scenarios[0]``.

    Raises:
        ConfigError: A family's `max` does not have one value per joint, or an enabled
            family has no value for some joint (the robot gives none).
    """
    n = robot.n
    prefix = f"{where}." if where else ""

    def values(key: str, own: np.ndarray | None, enabled: bool) -> np.ndarray:
        cfg = getattr(scenario, key)
        if cfg.max is not None:
            if len(cfg.max) != n:
                raise ConfigError(f"{prefix}{key}.max", f"needs {n} values, one per joint", cfg.max)
            return np.array(cfg.max, dtype=float)
        out = np.full(n, np.inf) if own is None else np.array(own, dtype=float)
        if enabled and not np.isfinite(out).all():
            missing = [int(j) + 1 for j in np.flatnonzero(~np.isfinite(out))]
            raise ConfigError(
                f"{prefix}{key}.max",
                f"robot '{robot.name}' gives no limit for joint(s) {missing}; set {n} values",
            )
        return out

    vel, acc = scenario.velocity_limits, scenario.acceleration_limits
    tor = scenario.torque_limits
    acceleration = values("acceleration_limits", None, acc.enabled)
    viability = None
    if scenario.joint_limits.enabled and scenario.joint_limits.law == "viability":
        if acc.max is None:
            raise ConfigError(
                f"{prefix}acceleration_limits.max",
                f"joint_limits.law = 'viability' needs θ̈max, the braking it counts on; "
                f"set {n} values in [rad/s²]",
            )
        viability = viability_law(robot, acceleration, scenario.simulation.dt)
    return PhysicalLimits(
        velocity=values("velocity_limits", robot.velocity_max, vel.enabled),
        acceleration=acceleration,
        torque=values("torque_limits", robot.effort_max, tor.enabled),
        kappa=vel.kappa,
        velocity_on=vel.enabled,
        acceleration_on=acc.enabled,
        torque_on=tor.enabled,
        viability=viability,
    )


def viability_law(robot, brake: np.ndarray, dt: float) -> ViabilityLaw:
    """The viability law of `robot` (its physical θ±), θ̈max `brake` [rad/s²] and period dt [s].

    Raises:
        ConfigError: Some θ̈max is not finite and positive.
    """
    brake = np.asarray(brake, dtype=float)
    if brake.shape != (robot.n,) or not (np.isfinite(brake) & (brake > 0)).all():
        raise ConfigError(
            "acceleration_limits.max",
            f"joint_limits.law = 'viability' needs a finite θ̈max > 0 for each of the "
            f"{robot.n} joints",
            brake.tolist(),
        )
    return ViabilityLaw(np.array(robot.lower, dtype=float), np.array(robot.upper, dtype=float),
                        brake, float(dt))  # fmt: skip


def clash_message(j: int, lo: dict[str, float], hi: dict[str, float]) -> str:
    """Why joint j's bounds are empty: the binding lower and upper families.

    Args:
        j: Joint index (0-based).
        lo, hi: Each family's ξ⁻ and ξ⁺ of the joint in [rad/s²].
    """
    low = max(lo, key=lo.get)
    high = min(hi, key=hi.get)
    return (
        f"joint {j + 1}: the {low} gives ξ⁻ = {lo[low]:.6g} rad/s² above ξ⁺ = "
        f"{hi[high]:.6g} rad/s² of the {high}: no joint acceleration meets both"
    )


def _feasible(problem, bounds: bool, rows: bool) -> bool:
    """Whether some θ̈ meets the task with the problem's bounds and/or rows (an LP)."""
    from scipy.optimize import linprog

    n = problem.n
    box = [(None, None)] * n
    if bounds and problem.lower is not None:
        box = list(zip(problem.lower, problem.upper, strict=True))
    a_ub = b_ub = None
    if rows and problem.has_rows:
        hi, lo = np.isfinite(problem.rows_upper), np.isfinite(problem.rows_lower)
        a_ub = np.vstack([problem.rows[hi], -problem.rows[lo]])
        b_ub = np.concatenate([problem.rows_upper[hi], -problem.rows_lower[lo]])
    res = linprog(np.zeros(n), A_ub=a_ub, b_ub=b_ub, A_eq=problem.jacobian, b_eq=problem.rdd,
                  bounds=box, method="highs")  # fmt: skip
    return res.status == 0


def infeasibility_cause(problem) -> str:
    """Which constraint families of an infeasible step QP with rows admit no θ̈ (LP checks).

    Returns:
        A clause for the failure message ("" when the problem is feasible after all or
        has no rows).
    """
    if not problem.has_rows:
        return ""
    if _feasible(problem, True, True):
        return ""
    if problem.lower is not None and not _feasible(problem, True, False):
        return "the task and the joint-acceleration bounds alone already admit no θ̈"
    if not _feasible(problem, False, True):
        return "the task and the torque limits alone already admit no θ̈"
    return "the joint-acceleration bounds and the torque limits together admit no θ̈ for the task"


def box_cause(problem, families: dict[str, tuple[np.ndarray, np.ndarray]]) -> str:
    """Which families of an infeasible step's box admit no θ̈ for the task (LP checks), as
    `infeasibility_cause` says it for the torque rows.

    Args:
        problem: The step's problem (its box ξ± nonempty at every joint, no rows).
        families: Each enforced family's (ξ⁻, ξ⁺) at the step's state in [rad/s²]
            (``position law (8)``, ``velocity limit``, ``acceleration limit``).

    Returns:
        A clause for the failure message ("" when the task meets the box after all, or
        no family is known).
    """
    if not families or problem.lower is None or _feasible(problem, True, False):
        return ""
    for name, (lo, hi) in families.items():
        alone = replace(problem, lower=lo, upper=hi, rows=None)
        if not _feasible(alone, True, False):
            return f"the task and the {name} alone already admit no θ̈"
    return f"the {' and the '.join(families)} together admit no θ̈ for the task"


#: A θ̈ this far outside its rows or bounds (relative to 1 + |bound|) makes the loop check by LP
#: whether the step has a solution at all (a network lags its constraints by less when it is).
ROW_CHECK_RTOL = 1e-3
