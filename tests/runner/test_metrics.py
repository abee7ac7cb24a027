"""The metrics of a run (`runner/metrics.py`): limit usage, self-motion speed, joint drift."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import _plan, _rows, tiny

from torqueopt_cli.methods.base import Method, StepSolution
from torqueopt_cli.runner.metrics import VIOLATION_RTOL, limit_usage


def rng_problem_jacobians(k):
    return np.random.default_rng(5).normal(size=(k, 3, 6))


def test_limit_usage_on_a_case_built_to_violate():
    t = np.arange(5) * 0.1
    values = np.array([[0.5, -1.0], [1.0, -1.5], [2.5, 0.0], [0.0, 1.0], [1.0, 3.0]])
    out = limit_usage(values, np.array([2.0, np.inf]), t)
    assert out == {"ratio": 1.25, "violation": 0.5, "first": pytest.approx(0.2)}
    at_limit = limit_usage(np.array([[2.0 * (1 + VIOLATION_RTOL / 2)]]), np.array([2.0]), t[:1])
    assert at_limit["violation"] == 0.0 and np.isnan(at_limit["first"])  # within tolerance
    none = limit_usage(values, np.full(2, np.inf), t)
    assert all(np.isnan(v) for v in none.values())


def test_self_motion_speed_is_the_null_space_part_of_the_joint_velocity():
    from torqueopt_cli.runner.metrics import self_motion_speed

    J = rng_problem_jacobians(5)
    null = np.array([np.linalg.svd(j)[2][-1] for j in J])  # unit vectors with Jv = 0
    seen = np.array([j.T @ np.array([1.0, -2.0, 0.5]) for j in J])  # in the row space
    assert self_motion_speed(seen, J) < 1e-12
    assert self_motion_speed(3.0 * null + seen, J) == pytest.approx(3.0, rel=1e-12)
    assert np.isnan(self_motion_speed(seen, None))


def test_joint_drift_is_measured_on_closed_paths_only():
    closed = tiny(simulation={"dt": 0.01},
                  scenarios=[{"name": "circle", "trajectory": {"kind": "circle", "radius": 0.05,
                                                               "duration": 1.0}}])  # fmt: skip
    rows = _rows(_plan(closed))
    drift = rows["pseudoinverse"].row["joint_drift_rad"]
    rec = rows["pseudoinverse"].record
    assert drift == pytest.approx(float(np.linalg.norm(rec.q[-1] - rec.q[0])))
    assert np.isnan(_rows(_plan(tiny()))["pseudoinverse"].row["joint_drift_rad"])  # a line


class _Huge(Method):
    """A plug-in returning a finite but absurd θ̈ (it ignores its problem)."""

    name = "huge_qdd_test"
    description = "returns θ̈ = value on every joint"
    uses_bounds = False
    value = 1e200

    def reset(self, n, m):
        pass

    def solve(self, problem, commit=True):
        return StepSolution(np.full(problem.n, self.value), 0)


@pytest.mark.parametrize(
    ("value", "status"), [(1e200, "diverged"), (1e140, "violated")], ids=["overflows", "huge"]
)
def test_a_finite_but_absurd_acceleration_is_measured_or_stops_as_diverged(value, status):
    # θ̈ = 1e200 gave status ok with NaN torques (a ValueError traceback from the optimality
    # conditions' NNLS for a longer run); θ̈ = 1e140: an infinite RMS torque of finite torques.
    from torqueopt_cli import api

    cls = type("Huge", (_Huge,), {"value": value})
    api.register_method(cls, replace=True)
    try:
        data = tiny(simulation={"dt": 0.05, "duration": 0.3}, methods=[{"name": cls.name}])
        row = api.run(data).summary.iloc[0]
    finally:
        api.unregister_method(cls.name)
    assert row["status"] == status, row["message"]
    if status == "diverged":
        assert "torques τ = Hθ̈ + b overflowed at t = 0.05 s" in row["message"]
        assert row["failure_time_s"] == 0.05
    for col in ("rms_torque_Nm", "peak_torque_Nm", "max_joint_speed_rad_s"):
        assert np.isfinite(row[col]), (col, row[col])
    assert row["rms_torque_Nm"] <= row["peak_torque_Nm"]
    if status == "violated":  # ran through, far beyond the (default) position limits
        assert (
            row["message"].startswith("position limit: ") and row["violated_limits"] == "position"
        )
        assert row["torque_cost"] == np.inf  # ½τᵀH⁻¹τ ~ 1e558: beyond float, not NaN


# --------------------------------------------------------------------------- verdicts


def test_limit_violations_against_a_hand_built_record():
    from types import SimpleNamespace

    from torqueopt_cli.core.limits import PhysicalLimits
    from torqueopt_cli.runner.metrics import POSITION_ATOL, limit_verdict, limit_violations

    t = np.arange(5) * 0.1
    q = np.array([[0.0, 0.0], [0.5, 0.0], [1.2, 0.0], [1.0 + POSITION_ATOL / 2, 0.0], [0.0, -1.3]])
    qd = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 0.0], [0.0, -2.5], [0.0, 0.0]])
    rec = SimpleNamespace(
        t=t, q=q, qd=qd, qdd=np.zeros((5, 2)), tau=np.zeros((5, 2)), dt=0.1, status="ok"
    )  # completed: 4 applied steps, the last row t = T
    lower, upper = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    physical = PhysicalLimits(velocity=np.array([np.inf, 2.0]), acceleration=np.full(2, np.inf),
                              torque=np.full(2, np.inf), velocity_on=True)  # fmt: skip
    pos, vel = limit_violations(rec, lower, upper, physical, position_on=True)
    # θ₁ = 1.2 at t = 0.2 (0.2 past θ⁺; t = 0.3 is within the tolerance), θ₂ = −1.3 at 0.4
    # beyond at t = 0.2 and at t = T = 0.4: one applied step (the state at T is judged, not timed)
    assert (pos.family, pos.first, pos.duration) == ("position", 0.2, 0.1)
    assert (pos.joint, pos.amount) == (2, pytest.approx(0.3))  # the larger: θ₂ 0.3 below θ⁻
    # |θ̇₂| = 2.5 > 2.0 once (joint 1 has no limit: its 3.0 is not judged)
    assert (vel.family, vel.joint, vel.first, vel.duration) == ("velocity", 2, t[3], 0.1)
    assert vel.amount == pytest.approx(0.5) and vel.ratio == pytest.approx(1.25)
    assert limit_verdict([vel]) == "velocity limit: 1.25× θ̇max (joint 2) from t = 0.3 s for 0.1 s"
    # Not enabled, not judged (the columns still measure them).
    assert limit_violations(rec, lower, upper, PhysicalLimits(**{**physical.__dict__,
                            "velocity_on": False}), position_on=False) == []  # fmt: skip


PANDA_Q0 = [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966,
            0.7853981633974483]  # fmt: skip
PANDA_ACC = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]  # Franka's datasheet [rad/s²]


def _fast_panda_line(**scenario) -> dict:
    """The Panda on a 30 cm line in 0.8 s (configs/limits/panda_line_velocity.toml's task):
    at that speed the position law (8) alone cannot brake joint 6 before its limit."""
    line = {"kind": "line", "length": 0.30, "direction": [0.0, 1.0, 0.0], "duration": 0.8,
            "timing": "sin2"}  # fmt: skip
    return {
        "name": "fast",
        "robot": {"name": "panda"},
        "simulation": {"dt": 2e-3, "q0": PANDA_Q0, "compiled": False},
        "joint_limits": {"reference": "midpoint"},
        # Given, not enabled: measured (acceleration_ratio), never judged.
        "acceleration_limits": {"enabled": False, "max": PANDA_ACC},
        "scenarios": [{"name": "fast", "trajectory": line, **scenario}],
        "methods": [{"name": "qp:daqp"}],
    }


def test_a_run_past_an_enabled_limit_is_violated_and_the_same_run_without_it_is_ok():
    judged = _rows(_plan(_fast_panda_line()))["qp:daqp"]
    free = _rows(_plan(_fast_panda_line(joint_limits={"enabled": False})))["qp:daqp"]
    row, rec = judged.row, judged.record
    robot_lo, robot_hi = (
        _plan(_fast_panda_line()).robot.lower,
        _plan(_fast_panda_line()).robot.upper,
    )
    excess = np.maximum(robot_lo - rec.q, rec.q - robot_hi)
    beyond = (excess > 1e-6).any(axis=1)
    assert beyond.any()  # the task breaks a position limit at this speed (checked by hand)
    assert row["status"] == "violated" and row["violated_limits"] == "position"
    k, j = np.unravel_index(np.argmax(excess), excess.shape)
    assert row["message"].startswith(
        f"position limit: {excess[k, j]:.3g} rad past θ± (joint {j + 1}) from "
        f"t = {rec.t[np.argmax(beyond)]:.4g} s for {rec.dt * beyond[:-1].sum():.3g} s"
    )
    assert row["limit_violation_rad"] == pytest.approx(excess.max())
    assert row["limit_violation_time_s"] == rec.t[np.argmax(beyond)]
    # the applied steps only: the last row (the state at t = T) is judged, not timed
    assert row["violation_duration_s"] == pytest.approx(rec.dt * beyond[:-1].sum())
    # With the position limits off (neither enforced by (8) nor judged) the run that passes
    # them further is a success: measured, not judged.
    assert free.row["status"] == "ok" and free.row["violated_limits"] == ""
    assert free.row["limit_violation_rad"] > row["limit_violation_rad"] > 0
    assert np.isnan(free.row["violation_duration_s"])  # no limit enabled: nothing to time
    # The acceleration columns, by hand from the records.
    ratio = np.abs(rec.qdd) / np.array(PANDA_ACC)
    assert row["acceleration_ratio"] == pytest.approx(ratio.max(), rel=1e-12)
    over = np.abs(rec.qdd) - np.array(PANDA_ACC)
    beyond_acc = (over > VIOLATION_RTOL * np.array(PANDA_ACC)).any(axis=1)
    assert row["acceleration_violation_rad_s2"] == pytest.approx(max(over.max(), 0.0))
    if beyond_acc.any():
        assert row["acceleration_violation_time_s"] == rec.t[np.argmax(beyond_acc)]
    assert "acceleration" not in row["violated_limits"]  # given, not enabled


def test_a_completed_run_past_its_profile_is_inaccurate_under_the_default_profile_too():
    # The README's example: a cold network's first control period applies an unconverged θ̈.
    line = [{"name": "line", "trajectory": {"kind": "line", "length": 0.1}}]
    methods = [{"name": "dual_network", "label": "cold", "warm_start": False},
               {"name": "dual_network", "label": "warm", "warm_start": True}]  # fmt: skip
    data = tiny(simulation={"dt": 1e-3, "duration": 0.05}, scenarios=line, methods=methods)
    rows = _rows(_plan(data))
    cold, warm = rows["cold"].row, rows["warm"].row
    assert cold["accuracy"] == warm["accuracy"] == "default"
    assert cold["max_primal_residual"] > 1.0 and cold["status"] == "inaccurate"
    assert cold["message"].startswith("default: max primal residual ")
    assert warm["max_primal_residual"] < 1e-6 and warm["status"] == "ok", warm["message"]


def test_saturation_time_counts_the_applied_steps_only():
    # τmax tiny: every command is clipped, so the saturation time is the whole run (0.3 s),
    # not 0.301 s (the last row, the state at t = T, applies nothing).
    data = tiny(simulation={"dt": 1e-3, "duration": 0.3},
                plant={"enabled": True, "saturation": True},
                torque_limits={"max": [1e-3] * 6})  # fmt: skip
    row = _rows(_plan(data))["pseudoinverse"].row
    assert row["steps"] == 300 and row["saturation_time_s"] == pytest.approx(0.3, rel=1e-12)


def test_time_in_violation_counts_control_periods_not_instants():
    # pseudoinverse ignores τmax: beyond it at every step of a 50-step run, 0.05 s, not 0.051 s
    data = tiny(simulation={"dt": 1e-3, "duration": 0.05, "compiled": False},
                torque_limits={"enabled": True, "max": [1e-3] * 6})  # fmt: skip
    row = _rows(_plan(data))["pseudoinverse"].row
    assert row["status"] == "violated" and row["steps"] == 50
    assert row["violation_duration_s"] == pytest.approx(0.05, rel=1e-12)
    assert row["message"].endswith("from t = 0 s for 0.05 s")


def test_a_residual_that_overflowed_is_the_max_not_dropped():
    from types import SimpleNamespace

    from torqueopt_cli.runner.optimality import condition_summary

    nan, inf = np.nan, np.inf
    cond = SimpleNamespace(primal=np.array([1e-12, inf]), dual=np.array([nan, 0.0]),
                           gap=np.zeros(2), cost_error=np.array([nan, 1e-9]))  # fmt: skip
    out = condition_summary(cond)
    assert out["max_primal_residual"] == np.inf and out["max_dual_residual"] == np.inf
    assert out["max_cost_error"] == 1e-9  # NaN there: a step without a reference


def test_tail_latency_and_deadline_misses_by_hand():
    from torqueopt_cli.runner.metrics import tail_latency

    ns = np.array([100_000] * 997 + [900_000, 1_200_000, 5_000_000], dtype=np.int64)  # 1000
    out = tail_latency(ns, 1e-3)
    assert out["solve_time_max_us"] == 5000.0 and out["deadline_s"] == 1e-3
    assert out["deadline_misses"] == 2  # 1.2 ms and 5 ms exceed 1 ms; 0.9 ms does not
    assert out["solve_time_p999_us"] == pytest.approx(np.percentile(ns, 99.9) / 1e3)
    assert tail_latency(ns, 1e-4)["deadline_misses"] == 3  # 0.1 ms itself is not over


def test_the_deadline_defaults_to_the_control_period_and_is_a_config_key():
    data = tiny(simulation={"dt": 0.05, "duration": 0.5, "compiled": False})
    row = _rows(_plan(data))["pseudoinverse"].row
    assert row["deadline_s"] == 0.05 and row["deadline_misses"] == 0  # µs steps, 50 ms budget
    assert row["solve_time_max_us"] >= row["solve_time_p999_us"] >= row["solve_time_p99_us"]
    tight = tiny(simulation={"dt": 0.05, "duration": 0.5, "compiled": False, "deadline": 1e-9})
    row = _rows(_plan(tight))["pseudoinverse"].row
    assert row["deadline_s"] == 1e-9
    assert row["deadline_misses"] == row["steps"] + 1 - 10  # every step after the warm-up
