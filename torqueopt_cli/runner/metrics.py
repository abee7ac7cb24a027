"""Metrics of one run: the summary row and the critical-area events.

Integrals use the trapezoidal rule over the recorded control instants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torqueopt_cli.core.config import JointLimitsConfig
from torqueopt_cli.core.limits import PhysicalLimits, critical_boundaries
from torqueopt_cli.simulation import RunRecord


def _finite_max(x: np.ndarray) -> float:
    return float(np.max(x)) if x.size else float("nan")


def _integral(y: np.ndarray, dt: float) -> float:
    if y.size < 2:
        return 0.0
    value = float(dt * (y.sum() - 0.5 * (y[0] + y[-1])))
    if math.isnan(value) and not np.isnan(y).any():  # inf − inf: the integral is inf
        value = float(dt * (y[1:-1].sum() + 0.5 * (y[0] + y[-1])))
    return value


#: A value beyond its limit by more than this fraction of the limit is a violation (the QP
#: backends meet bounds to their own tolerances, ~1e-9 relative).
VIOLATION_RTOL = 1e-6


def _over_limit(values: np.ndarray, limit: np.ndarray):
    """|values| against per-joint limits, over the joints with one: (known joints (n,) bool,
    |values| (L, k), their excess |value| − limit (L, k), and whether each is beyond the
    limit by more than `VIOLATION_RTOL` of it (L, k))."""
    known = np.isfinite(limit)
    mag, lim = np.abs(values[:, known]), limit[known]
    excess = mag - lim
    return known, mag, excess, excess > VIOLATION_RTOL * lim


def limit_usage(values: np.ndarray, limit: np.ndarray, t: np.ndarray) -> dict[str, float]:
    """How a run's |values| use per-joint limits (∞: none known for that joint).

    Args:
        values: Per step and joint, (L, n), e.g. θ̇ in [rad/s] or τ in [N·m].
        limit: The limits, (n,).
        t: Step times in [s], (L,).

    Returns:
        ``ratio`` (max |value|/limit, NaN without any finite limit), ``violation`` (largest
        |value| − limit beyond `VIOLATION_RTOL`, 0 if none) and ``first`` (the first time of
        a violation in [s], NaN if none).
    """
    if not np.isfinite(limit).any() or not len(values):
        return {"ratio": float("nan"), "violation": float("nan"), "first": float("nan")}
    known, mag, excess, beyond = _over_limit(values, limit)
    rows = np.flatnonzero(beyond.any(axis=1))
    return {
        "ratio": float(np.max(mag / limit[known])),
        "violation": float(np.max(np.where(beyond, excess, 0.0))),
        "first": float(t[rows[0]]) if rows.size else float("nan"),
    }


#: The desired path is closed when it ends within this of where it starts [m].
CLOSED_PATH_TOLERANCE = 1e-9


def self_motion_speed(qd: np.ndarray, jacobian: np.ndarray | None) -> float:
    """max over steps of ‖(I − J⁺J)θ̇‖ in [rad/s]: the joint motion the task does not see.

    The self-motion a local redundancy resolution lets grow (Euclidean projector on the
    null space of the task Jacobian). NaN without Jacobians or steps.
    """
    if jacobian is None or not len(qd):
        return float("nan")
    best = 0.0
    for a in range(0, len(qd), _CHUNK):  # in chunks: the temporaries stay small
        J, v = jacobian[a : a + _CHUNK], qd[a : a + _CHUNK]
        seen = np.einsum("kij,kj->ki", np.linalg.pinv(J), np.einsum("kij,kj->ki", J, v))
        best = max(best, float(np.max(np.linalg.norm(v - seen, axis=1))))  # ‖θ̇ − J⁺Jθ̇‖
    return best


#: Rows per chunk of `self_motion_speed`.
_CHUNK = 512


def joint_drift(rec: RunRecord) -> float:
    """‖θ(T) − θ(0)‖ in [rad] when the desired path is closed (else NaN): a repetitive task's
    joint drift, the known weakness of local redundancy resolution."""
    if rec.status != "ok" or len(rec.t) < 2:
        return float("nan")
    start, end = rec.desired[0, :3], rec.desired[-1, :3]
    if np.linalg.norm(end - start) > CLOSED_PATH_TOLERANCE:
        return float("nan")
    return float(np.linalg.norm(rec.q[-1] - rec.q[0]))


def applied_rows(rec: RunRecord) -> int:
    """How many of the recorded rows were applied over a control period: every row of a run
    that stopped (each led to the next state), all but the last of one that completed (the
    last row is the state at t = T, whose command acts on nothing)."""
    L = len(rec.t)
    return max(L - 1, 0) if rec.status == "ok" else L


def saturation_time(rec: RunRecord) -> float:
    """Time in [s] the plant spent in torque saturation: dt × the applied control steps whose
    applied torque differs from the command at some joint (NaN without a plant)."""
    if rec.tau_applied is None:
        return float("nan")
    k = applied_rows(rec)
    clipped = np.any(rec.tau_applied[:k] != rec.tau[:k], axis=1)
    return float(rec.dt * np.count_nonzero(clipped))


#: A joint position beyond θ± by more than this [rad] breaks an enabled position limit (the
#: velocity, acceleration and torque limits use `VIOLATION_RTOL` of the limit): far above
#: round-off (~1e-15 rad), far below what a robot's joint resolves (~1e-5 rad).
POSITION_ATOL = 1e-6

#: The limit families a scenario can enable, in the order verdicts name them.
FAMILIES = ("position", "velocity", "acceleration", "torque")


@dataclass(frozen=True)
class Violation:
    """How a run broke one limit family.

    Attributes:
        family: ``position``, ``velocity``, ``acceleration`` or ``torque``.
        amount: Largest excess beyond the limit, in the family's unit ([rad], [rad/s],
            [rad/s²], [N·m]).
        ratio: Largest |value|/limit (NaN for positions, whose limits are not magnitudes).
        joint: The joint of the largest excess, 1-based.
        first: First instant beyond the limit in [s].
        duration: dt × the applied control steps whose instant is beyond the limit, in [s]
            (`applied_rows`: the state at t = T of a completed run is judged, not timed).
    """

    family: str
    amount: float
    ratio: float
    joint: int
    first: float
    duration: float

    @property
    def text(self) -> str:
        """E.g. 'velocity limit: 685× θ̇max (joint 2) from t = 0.012 s for 1.9 s'."""
        if self.family == "position":
            how = f"{self.amount:.3g} rad past θ±"
        else:
            sym = {"velocity": "θ̇max", "acceleration": "θ̈max", "torque": "τmax"}[self.family]
            # Just past the limit (a network's lag): the excess, not a ratio that reads 1.
            factor = f"{self.ratio:.4g}" if self.ratio >= 1.001 else f"(1 + {self.ratio - 1:.2g})"
            how = f"{factor}× {sym}"
        return (f"{self.family} limit: {how} (joint {self.joint}) from t = {self.first:.4g} s "
                f"for {self.duration:.3g} s")  # fmt: skip


def _broken_families(rec: RunRecord, lower, upper, physical: PhysicalLimits | None,
                     position_on: bool):  # fmt: skip
    """Each limit family the scenario enables, as it stands in the records: (family, excess
    (L, k), beyond (L, k), ratio, joints (k,): the columns' joint indices). Positions: beyond
    θ± by more than `POSITION_ATOL`; the others: `_over_limit` (joints with a limit only)."""
    if position_on:
        excess = np.maximum(lower - rec.q, rec.q - upper)
        yield "position", excess, excess > POSITION_ATOL, float("nan"), np.arange(rec.q.shape[1])
    if physical is None:
        return
    for family, values, limit, on in (
        ("velocity", rec.qd, physical.velocity, physical.velocity_on),
        ("acceleration", rec.qdd, physical.acceleration, physical.acceleration_on),
        ("torque", rec.tau, physical.torque, physical.torque_on),
    ):
        if on and np.isfinite(limit).any():
            known, mag, excess, beyond = _over_limit(values, limit)
            yield family, excess, beyond, float(np.max(mag / limit[known])), np.flatnonzero(known)


def limit_violations(
    rec: RunRecord,
    lower: np.ndarray,
    upper: np.ndarray,
    physical: PhysicalLimits | None,
    position_on: bool,
) -> list[Violation]:
    """The limits a run broke among those its scenario enables, in `FAMILIES` order.

    A position beyond [θ⁻, θ⁺] by more than `POSITION_ATOL`, a |θ̇ᵢ|, |θ̈ᵢ| or |τᵢ| beyond
    its limit by more than `VIOLATION_RTOL` of it, at any recorded instant. θ̈ is the
    motion's (with a plant: the plant's); τ the command.

    Args:
        rec: The run's records.
        lower, upper: θ⁻ and θ⁺ in [rad].
        physical: The run's velocity, acceleration and torque limits and which are enabled.
        position_on: Whether the scenario enables the position limits (`joint_limits`).
    """
    out: list[Violation] = []
    if not len(rec.t):
        return out
    # Each applied row stands for the control period after it; the last row of a completed
    # run (the state at t = T) for none (`applied_rows`).
    applied = applied_rows(rec)
    with np.errstate(invalid="ignore", over="ignore"):
        for family, excess, beyond, ratio, joints in _broken_families(
            rec, lower, upper, physical, position_on
        ):
            rows = np.flatnonzero(beyond.any(axis=1))
            if not rows.size:
                continue
            masked = np.where(beyond, excess, -np.inf)
            k, j = np.unravel_index(int(np.argmax(masked)), masked.shape)
            periods = int(np.count_nonzero(rows < applied))
            out.append(Violation(family, float(masked[k, j]), ratio, int(joints[j]) + 1,
                                 float(rec.t[rows[0]]), float(rec.dt * periods)))  # fmt: skip
    return out


def limit_verdict(violations: list[Violation]) -> str:
    """The message of a `violated` run: each broken family, by how much, from when."""
    return "; ".join(v.text for v in violations)


def violation_duration(
    rec: RunRecord, lower, upper, physical: PhysicalLimits | None, position_on: bool
) -> float:
    """Time in [s] some enabled limit was broken: dt × the applied control steps (`applied_rows`)
    whose instant is beyond one (NaN: no limit enabled)."""
    if not (position_on or (physical is not None and (physical.velocity_on or
            physical.acceleration_on or physical.torque_on))):  # fmt: skip
        return float("nan")
    L = len(rec.t)
    if not L:
        return 0.0
    beyond = np.zeros(L, dtype=bool)
    with np.errstate(invalid="ignore", over="ignore"):
        for _family, _excess, over, _ratio, _joints in _broken_families(
            rec, lower, upper, physical, position_on
        ):
            beyond |= over.any(axis=1)
    return float(rec.dt * np.count_nonzero(beyond[: applied_rows(rec)]))


def _rms(x: np.ndarray) -> float:
    """√mean(x²); scaled by max|x| where x² overflows (finite values have a finite RMS)."""
    if not x.size:
        return float("nan")
    plain = float(np.sqrt(np.mean(x**2)))
    scale = float(np.max(np.abs(x)))
    if math.isfinite(plain) or not math.isfinite(scale):
        return plain
    return scale * float(np.sqrt(np.mean((x / scale) ** 2)))


def _overflowed_cost(cost: np.ndarray, tau: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """½τᵀH⁻¹τ where it overflowed to NaN (±inf terms of a finite τ): +inf, its true sign
    (H is positive definite), from the scaled form ½s²(τ/s)ᵀH⁻¹(τ/s)."""
    bad = ~np.isfinite(cost) & np.isfinite(tau).all(axis=1)
    if not bad.any():
        return cost
    s = np.abs(tau[bad]).max(axis=1)
    u = tau[bad] / np.where(s > 0, s, 1.0)[:, None]
    form = np.einsum("ki,ki->k", u, np.linalg.solve(inertia[bad], u[..., None])[..., 0])
    out = cost.copy()
    out[bad] = 0.5 * form * s * s
    return out


def summarize(
    rec: RunRecord,
    lower: np.ndarray,
    upper: np.ndarray,
    warmup: int = 10,
    physical: PhysicalLimits | None = None,
    position_on: bool = False,
    deadline: float | None = None,
    violations: list[Violation] | None = None,
) -> dict[str, float | int | str]:
    """The metrics of one run (the columns of `schema.SUMMARY_COLUMNS` after the keys).

    Args:
        rec: Per-step records.
        lower: Joint lower limits θ⁻ in [rad].
        upper: Joint upper limits θ⁺ in [rad].
        warmup: Steps left out of the solve-time statistics (caches, allocations).
        physical: Velocity, acceleration and torque limits the run is measured against,
            and which its scenario enables (None: none).
        position_on: Whether the scenario enables the position limits θ± (for
            ``violated_limits`` and ``violation_duration_s``).
        deadline: Per-step deadline in [s] for ``deadline_misses`` (None: the control
            period `rec.dt`).
        violations: `limit_violations` of these arguments, when the caller has them already
            (None: computed here).
    """
    pos = np.linalg.norm(rec.position_error[:, :3], axis=1)
    acc = np.linalg.norm(rec.acceleration_error[:, :3], axis=1)
    tau = rec.tau
    # ½τᵀH⁻¹τ per step, from one batched solve.
    if len(tau):
        hinv_tau = np.linalg.solve(rec.inertia, tau[..., None])[..., 0]
        cost = 0.5 * np.einsum("ki,ki->k", tau, hinv_tau)
        cost = _overflowed_cost(cost, tau, rec.inertia)
        kin = 0.5 * np.einsum("ki,kij,kj->k", rec.qd, rec.inertia, rec.qd)
        excess = np.maximum(np.maximum(lower - rec.q, rec.q - upper), 0.0)
        margin = np.minimum(rec.q - lower, upper - rec.q)
    else:
        cost = kin = excess = margin = np.zeros(0)
    solve = rec.solve_time_ns[warmup:] if len(rec.solve_time_ns) > warmup else rec.solve_time_ns
    n = rec.q.shape[1]
    none = np.full(n, np.inf)
    speed = limit_usage(rec.qd, none if physical is None else physical.velocity, rec.t)
    effort = limit_usage(tau, none if physical is None else physical.torque, rec.t)
    accel = limit_usage(rec.qdd, none if physical is None else physical.acceleration, rec.t)
    if violations is None:
        violations = limit_violations(rec, lower, upper, physical, position_on)
    # As the verdict: beyond by more than POSITION_ATOL (limit_violation_rad is the excess).
    beyond = (
        np.flatnonzero((excess > POSITION_ATOL).any(axis=1)) if excess.size else np.zeros(0, int)
    )
    return {
        "status": rec.status,
        "failure_time_s": rec.failure_time,
        "message": rec.message,
        "steps": rec.steps,
        "dt_s": rec.dt,
        "max_position_error_m": _finite_max(pos),
        "rms_position_error_m": _rms(pos),
        "final_position_error_m": float(pos[-1]) if pos.size else float("nan"),
        "max_acceleration_error_m_s2": _finite_max(acc),
        "peak_torque_Nm": _finite_max(np.abs(tau)),
        "rms_torque_Nm": _rms(tau),
        "torque_cost": _integral(cost, rec.dt),
        "kinetic_energy_integral": _integral(kin, rec.dt),
        "max_joint_speed_rad_s": _finite_max(np.abs(rec.qd)),
        "limit_violation_rad": _finite_max(excess),
        "limit_violation_time_s": float(rec.t[beyond[0]]) if beyond.size else float("nan"),
        "min_limit_margin_rad": float(np.min(margin)) if margin.size else float("nan"),
        "velocity_ratio": speed["ratio"],
        "velocity_violation_rad_s": speed["violation"],
        "velocity_violation_time_s": speed["first"],
        "torque_ratio": effort["ratio"],
        "torque_violation_Nm": effort["violation"],
        "torque_violation_time_s": effort["first"],
        "acceleration_ratio": accel["ratio"],
        "acceleration_violation_rad_s2": accel["violation"],
        "acceleration_violation_time_s": accel["first"],
        "violated_limits": ", ".join(v.family for v in violations),
        "violation_duration_s": violation_duration(rec, lower, upper, physical, position_on),
        "self_motion_speed_rad_s": self_motion_speed(rec.qd, rec.jacobian),
        "joint_drift_rad": joint_drift(rec),
        "saturation_time_s": saturation_time(rec),
        "loop": rec.loop,
        "solve_time_median_us": float(np.median(solve) / 1e3) if solve.size else float("nan"),
        "solve_time_p99_us": float(np.percentile(solve, 99) / 1e3) if solve.size else float("nan"),
        **tail_latency(solve, rec.dt if deadline is None else deadline),
        "wall_time_s": rec.wall_time,
    }


def tail_latency(
    times_ns: np.ndarray, deadline: float, name: str = "solve_time"
) -> dict[str, float | int]:
    """The worst steps' times and the steps over a deadline (a controller's view).

    Args:
        times_ns: Per-step times in [ns], after warm-up (the summary: the span of its
            solve-time columns; `torqueopt bench`: the full step).
        deadline: The per-step deadline in [s].
        name: The keys' prefix.

    Returns:
        ``<name>_p999_us`` (99.9th percentile), ``<name>_max_us`` [µs], ``deadline_s`` and
        ``deadline_misses`` (steps whose time exceeds it).
    """
    if not times_ns.size:
        nan = float("nan")
        return {f"{name}_p999_us": nan, f"{name}_max_us": nan, "deadline_s": deadline,
                "deadline_misses": 0}  # fmt: skip
    return {
        f"{name}_p999_us": float(np.percentile(times_ns, 99.9) / 1e3),
        f"{name}_max_us": float(np.max(times_ns) / 1e3),
        "deadline_s": float(deadline),
        "deadline_misses": int(np.count_nonzero(times_ns > deadline * 1e9)),
    }


def _crossing(t0: float, t1: float, y0: float, y1: float) -> float:
    """Linear interpolation of the instant y crosses 0 between two samples."""
    if y1 == y0:
        return t1
    return t0 + (t1 - t0) * (y0 / (y0 - y1))


def critical_events(
    rec: RunRecord, lower: np.ndarray, upper: np.ndarray, limits: JointLimitsConfig
) -> list[dict[str, float | int | str]]:
    """Critical-area episodes: enter, velocity reversal, leave, deepest point.

    A joint is in its critical area when θᵢ ≤ ηθᵢ⁻ or θᵢ ≥ ηθᵢ⁺ (the
    critical areas of Zhang & Wang's (8)).
    Instants are interpolated linearly between control steps. Episodes are
    detected whether or not the bounds were enforced in the run.

    Returns:
        One dict per episode: ``joint`` (1-based), ``side`` (lower/upper),
        ``enter_s``, ``reverse_s`` (first sign change of θ̇ᵢ inside; NaN if
        none), ``leave_s`` (NaN if still inside at the end), ``deepest_rad``
        (the extreme θᵢ reached inside) and ``margin_rad`` (its distance to the
        physical limit; negative beyond it).
    """
    events = []
    if len(rec.t) < 2:
        return events
    lo_edge, hi_edge = critical_boundaries(lower, upper, limits)
    t = rec.t
    for j in range(rec.q.shape[1]):
        for side, depth in (
            ("lower", lo_edge[j] - rec.q[:, j]),  # > 0 inside the lower area
            ("upper", rec.q[:, j] - hi_edge[j]),
        ):
            inside = depth >= 0
            if not inside.any():
                continue
            edges = np.flatnonzero(np.diff(inside.astype(np.int8)))
            starts = [0] if inside[0] else []
            starts += [int(e) + 1 for e in edges if not inside[e]]
            for s in starts:
                rest = np.flatnonzero(~inside[s:])
                e = s + int(rest[0]) if rest.size else len(t)  # first index outside
                enter = t[0] if s == 0 else _crossing(t[s - 1], t[s], depth[s - 1], depth[s])
                leave = _crossing(t[e - 1], t[e], depth[e - 1], depth[e]) if e < len(t) else np.nan
                v = rec.qd[s:e, j]
                flips = np.flatnonzero(np.sign(v[1:]) != np.sign(v[:-1]))
                flips = [f for f in flips if v[f] != 0 or f > 0]
                if flips:
                    f = s + int(flips[0])
                    reverse = _crossing(t[f], t[f + 1], rec.qd[f, j], rec.qd[f + 1, j])
                else:
                    reverse = np.nan
                seg = rec.q[s:e, j]
                deepest = float(seg.min() if side == "lower" else seg.max())
                margin = deepest - lower[j] if side == "lower" else upper[j] - deepest
                events.append(
                    {
                        "joint": j + 1,
                        "side": side,
                        "enter_s": float(enter),
                        "reverse_s": float(reverse),
                        "leave_s": float(leave),
                        "deepest_rad": deepest,
                        "margin_rad": float(margin),
                    }
                )
    return events
