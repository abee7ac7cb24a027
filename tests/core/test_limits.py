"""Velocity, acceleration and torque limits (`core/limits.py`): config, the bounds a run
records, which methods keep them."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FAST_PANDA, _plan, _rows, make_method, tiny

from torqueopt_cli.core.config import JointLimitsConfig
from torqueopt_cli.core.limits import physical_limits, run_bounds
from torqueopt_cli.core.robots import load_robot
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.runner.metrics import VIOLATION_RTOL

# A fast line for the Panda from its ready pose: without limits the joints exceed the URDF's
# θ̇max (the local torque optimum's self-motion grows), with them the QP keeps every θ̇ inside.


@pytest.mark.parametrize(
    ("table", "value", "field", "reason"),
    [
        ("velocity_limits", {"enabled": True}, "scenarios[0].velocity_limits.max",
         "gives no limit for joint(s) [1, 2, 3, 4, 5, 6]"),
        ("acceleration_limits", {"enabled": True}, "scenarios[0].acceleration_limits.max",
         "gives no limit"),
        ("velocity_limits", {"max": [1.0, 2.0]}, "scenarios[0].velocity_limits.max",
         "needs 6 values"),
        ("torque_limits", {"max": [1.0, -2.0]}, "torque_limits.max[1]", "greater than 0"),
        ("velocity_limits", {"kappa": 0.0}, "velocity_limits.kappa", "greater than 0"),
    ],
)  # fmt: skip
def test_bad_limits_are_one_line_errors_naming_the_field(table, value, field, reason):
    with pytest.raises(ConfigError) as err:
        _plan(tiny(**{table: value}))
    text = str(err.value)
    assert field in text and reason in text and "\n" not in text


def test_limits_are_per_scenario():
    data = tiny(velocity_limits={"max": [1.0] * 6})
    data["scenarios"].append({"name": "slow", "trajectory": {"kind": "line", "length": 0.01},
                              "velocity_limits": {"enabled": True, "max": [0.5] * 6}})  # fmt: skip
    plan = _plan(data)
    a, b = (plan.physical[s.name] for s in plan.loaded.scenarios)
    assert not a.velocity_on and b.velocity_on
    np.testing.assert_array_equal(a.velocity, 1.0)
    np.testing.assert_array_equal(b.velocity, 0.5)


def test_velocity_limits_are_kept_by_the_qp_and_not_by_the_pseudoinverse():
    """Without limits the line needs more than θ̇max; with them every QP stays inside."""
    free = _rows(_plan(FAST_PANDA))
    assert all(r.row["velocity_ratio"] > 1.2 for r in free.values())
    limited = _rows(_plan({**FAST_PANDA, "velocity_limits": {"enabled": True, "kappa": 200.0}}))
    pinv = limited["pseudoinverse"].row
    assert pinv["velocity_violation_rad_s"] > 0.1 and pinv["velocity_violation_time_s"] > 0
    for name in ("qp:proxqp", "qp:daqp"):
        row = limited[name].row
        assert row["status"] == "ok", row["message"]
        assert row["velocity_ratio"] <= 1 + VIOLATION_RTOL and row["velocity_violation_rad_s"] == 0
        assert np.isnan(row["velocity_violation_time_s"])


def test_run_bounds_with_every_family_off_is_none():
    robot = load_robot("puma560")
    plan = _plan(tiny())
    phys = physical_limits(robot, plan.loaded.scenarios[0])
    q = np.zeros((3, 6))
    assert run_bounds(q, q, None, 20.0, phys) is None


def test_every_constrained_method_keeps_the_torque_rows_and_stops_where_they_cannot_be_met():
    """The paper's line with tight torque limits (between the start's gravity torques and the
    free run's peaks): the QP and the network keep |τ| ≤ τmax while the step QP has a
    solution and stop 'infeasible' at the step where it has none (found by the QP; the
    network's θ̈ leaves the rows there and an LP confirms); the pseudoinverse exceeds them."""
    from torqueopt_cli.core.config import load_config

    loaded = load_config("configs/paper/line_limits.toml")
    raw = dict(loaded.raw)
    tmax = [1.386, 38.42136, 2.745, 0.3411, 0.32436, 0.2]  # 0.9 × the free peaks, ≥ 1.02 g(θ0)
    raw["torque_limits"] = {"enabled": True, "max": tmax}
    raw["methods"] = [{"name": "dual_network", "warm_start": True}, {"name": "qp:daqp"},
                      {"name": "pseudoinverse"}]  # fmt: skip
    rows = _rows(_plan(raw))
    qp, net, pinv = (rows[k].row for k in ("qp:daqp", "dual_network", "pseudoinverse"))
    assert qp["status"] == "infeasible" and 7.0 < qp["failure_time_s"] < 8.0, qp["message"]
    assert "the joint-acceleration bounds and the torque limits together" in qp["message"]
    assert net["status"] == "infeasible"
    assert abs(net["failure_time_s"] - qp["failure_time_s"]) <= 2e-3  # within two steps
    assert qp["torque_ratio"] <= 1 + 1e-6 and qp["torque_violation_Nm"] == 0
    assert net["torque_ratio"] <= 1.01  # a network lags its constraints a little
    assert pinv["status"] == "ok" and pinv["torque_ratio"] > 1.2


def test_simulation_bounds_are_the_formula_of_the_spec(puma):
    """The ξ± recorded by a run equal μ(ηθ± − θ) evaluated on its own θ (the paper's (8))."""
    from torqueopt_cli.core.config import FeedbackConfig
    from torqueopt_cli.core.trajectories import Line
    from torqueopt_cli.simulation import simulate

    limits = JointLimitsConfig(mu=20.0, eta=0.9)
    rec = simulate(
        puma, Line(puma.tip_position(np.zeros(6)), 0.5, "sin2", 0.05), make_method("qp:daqp"),
        dt=0.01, duration=0.5, q0=np.zeros(6), qd0=np.zeros(6), limits=limits,
        feedback=FeedbackConfig(),
    )  # fmt: skip
    np.testing.assert_allclose(rec.lower, 20.0 * (0.9 * puma.lower - rec.q), rtol=1e-15)
    np.testing.assert_allclose(rec.upper, 20.0 * (0.9 * puma.upper - rec.q), rtol=1e-15)
    assert np.all(rec.qdd >= rec.lower - 1e-9) and np.all(rec.qdd <= rec.upper + 1e-9)


def _task(lo, hi):
    """θ̈₁ + θ̈₂ = 3 with the box [lo, hi]: a step problem of two joints and one task row."""
    from torqueopt_cli.methods import StepProblem

    return StepProblem(np.eye(2), np.zeros(2), np.ones((1, 2)), np.array([3.0]),
                       np.array(lo, dtype=float), np.array(hi, dtype=float))  # fmt: skip


def test_box_cause_names_the_family_the_task_cannot_meet():
    from torqueopt_cli.core.limits import box_cause

    wide = (np.full(2, -10.0), np.full(2, 10.0))
    tight = (np.full(2, -1.0), np.full(2, 1.0))  # θ̈₁ + θ̈₂ ≤ 2 < 3
    assert box_cause(_task(*tight), {"position law (8)": wide, "acceleration limit": tight}) == (
        "the task and the acceleration limit alone already admit no θ̈"
    )
    one = (np.array([-10.0, -10.0]), np.array([1.0, 10.0]))  # θ̈₁ ≤ 1
    two = (np.array([-10.0, -10.0]), np.array([10.0, 1.0]))  # θ̈₂ ≤ 1: only both bind
    cause = box_cause(_task([-10, -10], [1, 1]), {"position law (8)": one, "velocity limit": two})
    assert cause == "the position law (8) and the velocity limit together admit no θ̈ for the task"
    assert box_cause(_task(*wide), {"position law (8)": wide}) == ""  # feasible: nothing to say


#: The PUMA at joint 5 near its upper edge (ξ⁺ = μ(ηθ⁺ − θ) < 0) with |θ̈| ≤ 5 rad/s², and a
#: 1 cm line in 50 ms: the box is not empty but the first step's task is beyond it.
INFEASIBLE_AT_0 = tiny(
    simulation={"dt": 0.01, "duration": 0.05, "q0": [0, 0, 0, 0, 1.7, 0], "compiled": False,
                "timeseries": False},
    joint_limits={"enabled": True},
    acceleration_limits={"enabled": True, "max": [5.0] * 6},
    scenarios=[{"name": "line", "trajectory": {"kind": "line", "length": 0.01,
                                               "duration": 0.05}}],
    methods=[{"name": "qp:daqp"}, {"name": "qp:osqp"}, {"name": "dual_network",
                                                      "warm_start": True}],
)  # fmt: skip


def test_a_step_infeasible_at_t0_says_which_family_binds():
    """It said 'daqp exit flag -1', 'osqp: primal infeasible' and, for the network, 'state
    grows without bound': now, as the torque rows' message does, which family."""
    rows = _rows(_plan(INFEASIBLE_AT_0))
    for label, res in rows.items():
        row = res.row
        assert row["status"] in ("infeasible", "no_equilibrium") and row["steps"] == 0, label
        assert row["message"].endswith(
            ": the task and the acceleration limit alone already admit no θ̈"
        ), row["message"]
