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
    from torqueopt_cli.core.loading import load_config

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
    # It ignores the rows by design: it runs through past τmax, judged like the others.
    assert pinv["status"] == "violated" and pinv["torque_ratio"] > 1.2
    assert "torque" in pinv["violated_limits"].split(", ")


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


# The viability law (Del Prete, RA-L 2018; TSID's TaskJointPosVelAccBounds), per joint.


def _viability(q, dq, qmin=-1.0, qmax=1.0, amax=10.0, dt=1e-3):
    from torqueopt_cli.simulation.formulas import joint_viability

    return joint_viability(q, dq, qmin, qmax, amax, dt)


def test_viability_at_rest_on_the_limit_allows_no_motion_towards_it():
    """θ = θ⁺, θ̇ = 0: TSID's pos⁺ = 2/dt²·(θ⁺ − θ − dtθ̇) = 0 and via⁺ = (−b + √b²)/2a = 0."""
    lb_pos, ub_pos, lb_via, ub_via = _viability(1.0, 0.0)
    assert ub_pos == 0.0 and ub_via == 0.0
    assert lb_pos == pytest.approx(2e6 * (-2.0)) and lb_via < -100  # free to move away


def test_viability_hand_cases_of_each_branch():
    """TSID's branches by hand (θ⁺ = 1, θ̈max = 10, dt = 1 ms)."""
    # Moving up, too close to stop within the step: pos⁺ = min(−θ̇²/2(θ⁺ − θ), −θ̇/dt).
    _, ub_pos, _, _ = _viability(1.0 - 1e-4, 1.0)
    assert ub_pos == pytest.approx(-1.0 / (2 * 1e-4))  # −5000 < −θ̇/dt = −1000
    # The same on the limit: TSID's 0 ('you are going to violate the position bound').
    assert _viability(1.0, 1.0)[1] == 0.0
    # Far enough to stop within the step: pos⁺ = 2/dt²·(θ⁺ − θ − dtθ̇).
    assert _viability(0.5, 1.0)[1] == pytest.approx(2e6 * (0.5 - 1e-3))
    # Not viable (δ < 0: no θ̈ lets the next state brake in time): via⁺ = −θ̇/dt.
    assert _viability(1.0 - 5e-3, 20.0)[3] == -20.0 / 1e-3
    # Mirror image at θ⁻ (moving down): pos⁻ = max(θ̇²/2(θ − θ⁻), −θ̇/dt).
    assert _viability(-1.0 + 1e-4, -1.0)[0] == pytest.approx(1.0 / (2 * 1e-4))


@pytest.mark.parametrize("dq", [-1.5, -0.3, 0.0, 0.4, 1.2])
def test_viability_upper_bound_puts_the_next_state_on_the_braking_border(dq):
    """via⁺ is the largest θ̈ whose next state (θ + dtθ̇ + ½dt²θ̈, θ̇ + dtθ̈) keeps
    θ̇'² ≤ 2θ̈max(θ⁺ − θ'): the root of Del Prete's quadratic (when it exceeds −θ̇/dt)."""
    q, amax, dt = 0.7, 10.0, 1e-2
    ub_via = _viability(q, dq, amax=amax, dt=dt)[3]
    qn, dqn = q + dt * dq + 0.5 * dt * dt * ub_via, dq + dt * ub_via
    if ub_via > -dq / dt:
        assert dqn**2 == pytest.approx(2 * amax * (1.0 - qn), rel=1e-9)
    else:
        assert dqn == pytest.approx(0.0, abs=1e-12)


def _law_limits(n, qmin, qmax, vmax, amax, dt):
    from torqueopt_cli.core.limits import PhysicalLimits, ViabilityLaw

    law = ViabilityLaw(np.full(n, qmin), np.full(n, qmax), np.full(n, amax), dt)
    return PhysicalLimits(np.full(n, vmax), np.full(n, amax), np.full(n, np.inf),
                          velocity_on=True, acceleration_on=True, viability=law)  # fmt: skip


try:
    from hypothesis import given, settings
    from hypothesis import strategies as st
except ImportError:  # pragma: no cover
    given = None

if given is not None:

    @settings(max_examples=400, deadline=None)
    @given(
        span=st.tuples(st.floats(0.05, 3.0), st.floats(0.05, 3.0)),
        # Not on a limit itself: a joint resting at θ± with |θ̇| ~ 1e-7 rad/s puts rounding of
        # θ − θ⁻ ~ 1e-11 into θ̇²/2(θ − θ⁻), which then crosses θ̈max by up to 0.3 % (found
        # here; docs/limits.md: such a run stops 'infeasible', where TSID lets position win).
        frac=st.floats(1e-6, 1.0 - 1e-6),
        speed=st.floats(0.0, 1.0),
        amax=st.floats(1.0, 40.0),
        vmax=st.floats(0.2, 3.0),
        log_dt=st.floats(-4.0, -2.0),
        pick=st.floats(0.0, 1.0),
    )
    def test_every_acceleration_within_the_viability_bounds_keeps_the_state_viable(
        span, frac, speed, amax, vmax, log_dt, pick
    ):
        """From a viable state (θ in [θ⁻, θ⁺], |θ̇| ≤ θ̇max, |θ̇| ≤ √(2θ̈max·distance) to the
        limit it moves to), every θ̈ in [ξ⁻, ξ⁺] gives, by the loop's update, a state within
        the position and velocity limits whose bounds are again non-empty (Del Prete's
        theorem; assumes θ̈max·dt ≤ θ̇max: no single step crosses the velocity range)."""
        from torqueopt_cli.core.limits import VIABILITY_RTOL
        from torqueopt_cli.simulation.formulas import euler_advance

        dt = 10.0**log_dt
        if amax * dt > vmax:
            return
        qmin, qmax = -span[0], span[1]
        # Within the limits (qmin + 1·(qmax − qmin) may round one ulp past qmax, where the
        # square roots below would be NaN and the state not viable).
        q = min(max(qmin + frac * (qmax - qmin), qmin), qmax)
        hi = min(vmax, np.sqrt(2 * amax * max(qmax - q, 0.0)))
        lo = max(-vmax, -np.sqrt(2 * amax * max(q - qmin, 0.0)))
        dq = lo + speed * (hi - lo)
        phys = _law_limits(1, qmin, qmax, vmax, amax, dt)
        xi = run_bounds(np.array([[q]]), np.array([[dq]]), None, 0.0, phys)
        a, b = xi[0][0, 0], xi[1][0, 0]
        assert a <= b
        X = np.zeros((2, 2))
        X[0] = q, dq
        assert euler_advance(0, X, np.array([a + pick * (b - a)]), dt) == 0
        qn, dqn = X[1]
        assert qmin - 1e-12 <= qn <= qmax + 1e-12 and abs(dqn) <= vmax * (1 + 1e-12)
        xn = run_bounds(X[1:, :1], X[1:, 1:], None, 0.0, phys)
        assert xn[0][0, 0] <= xn[1][0, 0] + VIABILITY_RTOL * (1 + abs(xn[1][0, 0]))


def test_bulk_viability_bounds_equal_the_loops_assembly_bit_for_bit():
    """`run_bounds` (numpy, in bulk) and `formulas.assemble` (the loop's, per step) under the
    viability law, on random states in and out of the viable set."""
    from torqueopt_cli.simulation import formulas
    from torqueopt_cli.simulation.formulas import BRAKE, DT, EDGES, KAPPA, LAW, Q_MAX, Q_MIN

    rng = np.random.default_rng(5)
    n, dt = 7, 1e-3
    qmin, qmax = -rng.uniform(0.5, 3, n), rng.uniform(0.5, 3, n)
    vmax, amax = rng.uniform(1, 3, n), rng.uniform(5, 20, n)
    from torqueopt_cli.core.limits import PhysicalLimits, ViabilityLaw

    phys = PhysicalLimits(vmax, amax, np.full(n, np.inf), velocity_on=True, acceleration_on=True,
                          viability=ViabilityLaw(qmin, qmax, amax, dt))  # fmt: skip
    q = rng.uniform(qmin - 0.01, qmax + 0.01, (400, n))
    q[:20] = qmax  # on the limit
    qd = rng.normal(0, 1.5, (400, n))
    lo, hi = run_bounds(q, qd, None, 0.0, phys)
    edges = np.empty((EDGES, n))
    edges[0::2], edges[1::2] = -np.inf, np.inf
    edges[2], edges[3], edges[4], edges[5] = -vmax, vmax, -amax, amax
    edges[Q_MIN], edges[Q_MAX], edges[BRAKE] = qmin, qmax, amax
    s = np.zeros(formulas.SCALARS)
    s[DT], s[formulas.BOUNDED], s[KAPPA], s[LAW] = dt, 1.0, 1.0 / dt, 1.0
    for k in range(len(q)):
        a, b = np.empty(n), np.empty(n)
        ok = formulas.assemble(np.concatenate([q[k], qd[k]]), np.zeros((3, n)), np.zeros(3),
                               np.zeros(3), np.zeros(3), np.zeros(3), edges, s, np.empty(3),
                               a, b)  # fmt: skip
        np.testing.assert_array_equal(a, lo[k])
        np.testing.assert_array_equal(b, hi[k])
        assert ok == bool((a <= b).all())


@pytest.mark.parametrize(
    ("tables", "field", "reason"),
    [
        ({"joint_limits": {"law": "viability"}}, "acceleration_limits.max", "needs θ̈max"),
        ({"joint_limits": {"law": "tsid"}}, "joint_limits.law", "viability"),
    ],
)
def test_viability_law_config_errors_name_the_key(tables, field, reason):
    with pytest.raises(ConfigError) as err:
        _plan(tiny(**tables))
    text = str(err.value)
    assert field in text and reason in text and "\n" not in text, text


def test_the_paper_law_stays_the_default():
    assert JointLimitsConfig().law == "paper"
    phys = physical_limits(load_robot("puma560"), _plan(tiny()).loaded.scenarios[0])
    assert phys.viability is None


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
