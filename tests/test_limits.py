"""Velocity, acceleration and torque limits: config, bounds in the loop, metrics, failures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import tiny

from torqueopt_cli.core.config import parse_config
from torqueopt_cli.core.limits import physical_limits, run_bounds
from torqueopt_cli.core.robots import load_robot
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.methods import Method, StepSolution
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from torqueopt_cli.runner.case import run_case
from torqueopt_cli.runner.metrics import VIOLATION_RTOL, limit_usage
from torqueopt_cli.runner.plan import make_plan

# A fast line for the Panda from its ready pose: without limits the joints exceed the URDF's
# θ̇max (the local torque optimum's self-motion grows), with them the QP keeps every θ̇ inside.
READY = [0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4]
FAST_PANDA = {
    "name": "fast",
    "robot": {"name": "panda"},
    "simulation": {"dt": 1e-3, "q0": READY},
    "joint_limits": {"enabled": False, "reference": "midpoint"},
    "scenarios": [
        {
            "name": "line",
            "trajectory": {
                "kind": "line",
                "length": 0.3,
                "duration": 0.5,
                "direction": [0.0, 1.0, 0.0],
            },
        }
    ],  # fmt: skip
    "methods": [{"name": "pseudoinverse"}, {"name": "qp:proxqp"}, {"name": "qp:daqp"}],
}


def _plan(data):
    return make_plan(parse_config(data, "cfg.toml"))


def _rows(plan):
    return {spec.label: run_case(plan, sc.name, spec) for sc in plan.loaded.scenarios
            for spec in plan.methods}  # fmt: skip


def test_robot_limits_are_the_defaults():
    panda = load_robot("panda")
    np.testing.assert_array_equal(panda.velocity_max, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_array_equal(panda.effort_max, [87.0] * 4 + [12.0] * 3)
    puma = load_robot("puma560")
    np.testing.assert_array_equal(puma.effort_max, [97.6, 186.4, 89.4, 24.2, 20.1, 21.3])
    assert not np.isfinite(puma.velocity_max).any()  # none given for the PUMA 560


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


def test_limit_usage_on_a_case_built_to_violate():
    t = np.arange(5) * 0.1
    values = np.array([[0.5, -1.0], [1.0, -1.5], [2.5, 0.0], [0.0, 1.0], [1.0, 3.0]])
    out = limit_usage(values, np.array([2.0, np.inf]), t)
    assert out == {"ratio": 1.25, "violation": 0.5, "first": pytest.approx(0.2)}
    at_limit = limit_usage(np.array([[2.0 * (1 + VIOLATION_RTOL / 2)]]), np.array([2.0]), t[:1])
    assert at_limit["violation"] == 0.0 and np.isnan(at_limit["first"])  # within tolerance
    none = limit_usage(values, np.full(2, np.inf), t)
    assert all(np.isnan(v) for v in none.values())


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


class _Recorder(Method):
    """The pseudoinverse's θ̈, keeping every problem's bounds (the loop's own ξ±)."""

    name = "bounds_recorder"
    uses_bounds = True

    def reset(self, n, m):
        self.seen = []
        self._inner = InertiaWeightedPseudoinverse()
        self._inner.reset(n, m)

    def solve(self, problem, commit=True):
        self.seen.append((problem.lower.copy(), problem.upper.copy()))
        return StepSolution(self._inner.solve(problem).qdd)


def test_recorded_bounds_are_the_loops():
    """The records' ξ± (derived in bulk) equal the bounds the loop handed the method."""
    from torqueopt_cli.runner.build import build_trajectory
    from torqueopt_cli.simulation import simulate

    data = {**FAST_PANDA, "joint_limits": {"enabled": True, "reference": "midpoint"},
            "velocity_limits": {"enabled": True},
            "acceleration_limits": {"enabled": True, "max": [15.0] * 7}}  # fmt: skip
    plan = _plan(data)
    sc = plan.loaded.scenarios[0]
    q0, qd0 = plan.initial[sc.name]
    for compiled in (True, False):
        method = _Recorder()
        rec = simulate(plan.robot, build_trajectory(sc, plan.robot.tip_position(q0)), method,
                       dt=1e-3, duration=0.05, q0=q0, qd0=qd0, limits=sc.joint_limits,
                       feedback=sc.feedback, physical=plan.limits_of(sc),
                       use_compiled=compiled)  # fmt: skip
        assert rec.status == "ok"
        lo = np.array([s[0] for s in method.seen])
        hi = np.array([s[1] for s in method.seen])
        np.testing.assert_allclose(rec.lower, lo, rtol=1e-15, atol=1e-12)
        np.testing.assert_allclose(rec.upper, hi, rtol=1e-15, atol=1e-12)
        assert (lo >= -15.0).all() and (hi <= 15.0).all() and (lo == -15.0).any()


def test_contradicting_bounds_are_infeasible_naming_the_families():
    """A joint past its critical edge with a tiny acceleration limit: ξ⁻ > ξ⁺."""
    data = tiny(
        simulation={"dt": 0.01, "duration": 0.05, "q0": [0.0, 0.0, 0.0, -1.85, 0.0, 0.0]},
        acceleration_limits={"enabled": True, "max": [0.5] * 6},
        methods=[{"name": "qp:proxqp"}, {"name": "dual_network"}, {"name": "pseudoinverse"}],
    )
    rows = _rows(_plan(data))
    for name in ("qp:proxqp", "dual_network"):
        row = rows[name].row
        assert row["status"] == "infeasible" and row["failure_time_s"] == 0.0
        assert "joint 4" in row["message"] and "position law (8)" in row["message"]
        assert "acceleration limit" in row["message"]
    assert rows["pseudoinverse"].row["status"] == "ok"  # it ignores the limits


def test_run_bounds_with_every_family_off_is_none():
    robot = load_robot("puma560")
    plan = _plan(tiny())
    phys = physical_limits(robot, plan.loaded.scenarios[0])
    q = np.zeros((3, 6))
    assert run_bounds(q, q, None, 20.0, phys) is None


class _RowsReference(Method):
    """proxqp through qpsolvers with the rows as G, h; keeps every problem it saw."""

    name = "rows_reference"
    constraints = frozenset({"bounds", "rows"})

    def reset(self, n, m):
        self.seen = []

    def solve(self, problem, commit=True):
        import qpsolvers

        from torqueopt_cli.exceptions import Status, StepFailure

        p = problem
        self.seen.append((p.inertia.copy(), p.bias.copy(), p.rows.copy(), p.rows_lower.copy(),
                          p.rows_upper.copy()))  # fmt: skip
        G = np.vstack([p.rows, -p.rows])
        h = np.concatenate([p.rows_upper, -p.rows_lower])
        x = qpsolvers.solve_qp(p.inertia, p.bias, G, h, p.jacobian, p.rdd, p.lower, p.upper,
                               solver="proxqp", eps_abs=1e-10, eps_rel=0)  # fmt: skip
        if x is None:
            raise StepFailure(Status.INFEASIBLE, "rows_reference: no solution")
        return StepSolution(np.ascontiguousarray(x))


def _line_run(method, torque_max, duration=0.3, compiled=True):
    from torqueopt_cli.runner.build import build_trajectory
    from torqueopt_cli.simulation import simulate

    data = tiny(torque_limits={"enabled": True, "max": list(torque_max)},
                simulation={"dt": 1e-3, "duration": duration})  # fmt: skip
    plan = _plan(data)
    sc = plan.loaded.scenarios[0]
    q0, qd0 = plan.initial[sc.name]
    rec = simulate(plan.robot, build_trajectory(sc, plan.robot.tip_position(q0)), method, dt=1e-3,
                   duration=duration, q0=q0, qd0=qd0, limits=sc.joint_limits,
                   feedback=sc.feedback, physical=plan.limits_of(sc),
                   use_compiled=compiled)  # fmt: skip
    return rec, plan


def test_torque_rows_are_handed_to_a_method_that_honours_rows():
    """rows = H, rows_lower = −τmax − b, rows_upper = τmax − b, on every stepper."""
    tmax = np.array([97.6, 186.4, 89.4, 24.2, 20.1, 21.3])
    recs = []
    for compiled in (True, False):
        method = _RowsReference()
        rec, _ = _line_run(method, tmax, compiled=compiled)
        assert rec.status == "ok" and len(method.seen) == len(rec.t)
        for H, b, R, lo, hi in method.seen:
            np.testing.assert_array_equal(R, H)
            np.testing.assert_array_equal(lo, -tmax - b)
            np.testing.assert_array_equal(hi, tmax - b)
        recs.append(rec)
    assert recs[0].loop.startswith("hybrid") and recs[1].loop.startswith("python")
    np.testing.assert_allclose(recs[0].q, recs[1].q, atol=1e-12)


def test_a_method_without_rows_keeps_its_kernel_and_is_measured():
    """The pseudoinverse keeps its compiled loop (it ignores limits); a method that
    honours bounds only gets no rows; its torque use is measured all the same."""
    tmax = np.full(6, 1e-3)  # far below gravity: violated at once
    rec, _ = _line_run(InertiaWeightedPseudoinverse(), tmax)
    assert rec.status == "ok" and rec.loop.startswith("compiled")
    usage = limit_usage(rec.tau, tmax, rec.t)
    assert usage["ratio"] > 10 and usage["first"] == 0.0


def test_torque_limits_below_gravity_are_infeasible_naming_the_family():
    tmax = np.full(6, 1e-3)
    rec, _ = _line_run(_RowsReference(), tmax)
    assert rec.status == "infeasible" and rec.failure_time == 0.0
    assert "the task and the torque limits alone already admit no θ̈" in rec.message


def test_self_motion_speed_is_the_null_space_part_of_the_joint_velocity():
    from torqueopt_cli.runner.metrics import self_motion_speed

    J = rng_problem_jacobians(5)
    null = np.array([np.linalg.svd(j)[2][-1] for j in J])  # unit vectors with Jv = 0
    seen = np.array([j.T @ np.array([1.0, -2.0, 0.5]) for j in J])  # in the row space
    assert self_motion_speed(seen, J) < 1e-12
    assert self_motion_speed(3.0 * null + seen, J) == pytest.approx(3.0, rel=1e-12)
    assert np.isnan(self_motion_speed(seen, None))


def rng_problem_jacobians(k):
    return np.random.default_rng(5).normal(size=(k, 3, 6))


def test_joint_drift_is_measured_on_closed_paths_only():
    closed = tiny(simulation={"dt": 0.01},
                  scenarios=[{"name": "circle", "trajectory": {"kind": "circle", "radius": 0.05,
                                                               "duration": 1.0}}])  # fmt: skip
    rows = _rows(_plan(closed))
    drift = rows["pseudoinverse"].row["joint_drift_rad"]
    rec = rows["pseudoinverse"].record
    assert drift == pytest.approx(float(np.linalg.norm(rec.q[-1] - rec.q[0])))
    assert np.isnan(_rows(_plan(tiny()))["pseudoinverse"].row["joint_drift_rad"])  # a line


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


def test_the_row_check_is_one_formula_python_and_compiled():
    """`formulas.outside` (the gate's check of a θ̈ against the rows and bounds) as Python
    and compiled, on hand-built cases: inside, a row side, a box side, within the relative
    tolerance, and infinite sides that never bind."""
    from torqueopt_cli.core.limits import ROW_CHECK_RTOL
    from torqueopt_cli.simulation import formulas, kernels

    A = np.array([[1.0, 2.0], [0.0, 1.0]])
    lo, hi = np.array([-1.0, -np.inf]), np.array([1.0, np.inf])
    box_lo, box_hi, none = np.array([-5.0, -5.0]), np.array([5.0, 5.0]), np.empty(0)
    cases = [
        (np.array([0.2, 0.3]), box_lo, box_hi, False),  # Aθ̈ = [0.8, 0.3]: inside
        (np.array([0.6, 0.3]), none, none, True),  # row 1 at 1.2 > 1
        (np.array([1.0 + 1.5 * ROW_CHECK_RTOL, 0.0]), none, none, False),  # within 2·rtol
        (np.array([-1.0 - 3 * ROW_CHECK_RTOL, 0.0]), none, none, True),  # lower side
        (np.array([-4.0, 2.0]), box_lo, box_hi, False),  # row 2 free above and below
        (np.array([-6.0, 3.0]), box_lo, box_hi, True),  # rows met, θ̈1 below its bound
    ]
    for qdd, blo, bhi, expected in cases:
        for f in (formulas, kernels):
            assert f.outside(A, qdd, lo, hi, blo, bhi, ROW_CHECK_RTOL) is expected, (qdd, f)


def test_a_plug_in_that_changes_its_problem_changes_only_its_own_copy():
    """A plug-in gets a copy of its problem (`gate.problem_copy`): rows it shortens (the
    gate's compiled row check reads without bounds checks) and arrays it overwrites never
    reach the problem the loop records and checks its θ̈ against."""
    from torqueopt_cli.methods import Method, StepProblem, StepSolution
    from torqueopt_cli.simulation import kernels
    from torqueopt_cli.simulation.gate import Gate

    class Scribbles(Method):
        name = "scribbles"
        constraints = frozenset({"bounds", "rows"})

        def solve(self, problem, commit=True):
            problem.rows_lower = problem.rows_lower[:2]
            problem.jacobian[:] = 0.0
            problem.inertia[0, 0] = -1.0
            problem.upper *= 0.0
            return StepSolution(np.zeros(problem.n), 0, 1, 0.0, None)

    n = 6
    p = StepProblem(np.eye(n), np.zeros(n), np.ones((3, n)), np.zeros(3), -np.ones(n),
                    np.ones(n), 0.0, 1e-3, np.zeros(n), np.zeros(n))  # fmt: skip
    p.rows, p.rows_lower, p.rows_upper = np.eye(n), -np.ones(n), np.ones(n)
    gate = Gate(Scribbles(Scribbles.Settings()), n, 0, "method 'scribbles'", kernels)
    qdd = gate(p, True)[0]
    np.testing.assert_array_equal(qdd, np.zeros(n))
    assert p.rows_lower.shape == (n,) and (p.jacobian == 1.0).all()
    assert p.inertia[0, 0] == 1.0 and (p.upper == 1.0).all()


@pytest.mark.parametrize("name", ["dual_network", "simplified_dual_network"])
def test_the_networks_keep_the_torque_rows_on_the_compiled_loop(name):
    """The paper's line with torque limits that bind (0.9 × the free run's peaks; feasible
    for the first 3 s): the network runs on the compiled loop (`compiled_rows_step`, J_E =
    [J; I; H]) and gives the Python stepper's θ̈ (the same kernel: to rounding), its own
    Python formulas' (LAPACK, not the kernel's Cholesky) and proxqp's on the same states
    (at c = 1e-6 s the network has settled within each 1 ms step: its θ̈ is the KKT point)."""
    from torqueopt_cli.core.config import load_config

    raw = dict(load_config("configs/paper/line_limits.toml").raw)
    tmax = np.array([1.386, 38.42136, 2.745, 0.3411, 0.32436, 0.2])
    raw["torque_limits"] = {"enabled": True, "max": tmax.tolist()}
    runs = {}
    for key, compiled, settings in [("compiled", True, {}), ("python", False, {}),
                                    ("formulas", False, {"compiled": False})]:  # fmt: skip
        raw["simulation"] = {**raw["simulation"], "duration": 3.0, "compiled": compiled}
        raw["methods"] = [{"name": name, "warm_start": True, **settings}]
        plan = _plan(raw)
        runs[key] = run_case(plan, plan.loaded.scenarios[0].name, plan.methods[0]).record
    rec = runs["compiled"]
    assert rec.status == "ok" and rec.loop == "compiled", rec.message
    assert runs["python"].loop == "python" and rec.compiled_steps >= 0.9 * len(rec.t)
    np.testing.assert_allclose(rec.qdd, runs["python"].qdd, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.qdd, runs["formulas"].qdd, rtol=0, atol=1e-9)
    ratio = np.max(np.abs(rec.tau) / tmax, axis=1)
    assert ratio.max() == pytest.approx(1.0, abs=1e-6)  # the rows bind, and hold
    binding = np.flatnonzero(ratio > 1 - 1e-6)
    assert binding.size > 100
    import qpsolvers

    for k in binding[:: max(1, binding.size // 20)]:  # proxqp's optimum of the step's QP
        H, J, qdd = rec.inertia[k], rec.jacobian[k], rec.qdd[k]
        b = rec.tau[k] - H @ qdd
        rdd = J @ qdd  # the task equality the step met (Jθ̈ = r̈_d)
        G, h = np.vstack([H, -H]), np.concatenate([tmax - b, tmax + b])
        x = qpsolvers.solve_qp(H, b, G, h, J, rdd, rec.lower[k], rec.upper[k], solver="proxqp",
                               eps_abs=1e-11, eps_rel=0)  # fmt: skip
        np.testing.assert_allclose(qdd, x, rtol=0, atol=1e-5 * (1 + np.abs(x).max()))


class _IgnoresRows(Method):
    """Says it honours rows and returns proxqp's θ̈ of the box-only problem, plus `offset` at
    its first call."""

    name = "ignores_rows"
    constraints = frozenset({"bounds", "rows"})

    def __init__(self, offset):
        super().__init__()
        self.offset, self.calls = offset, 0

    def solve(self, problem, commit=True):
        import qpsolvers

        p = problem
        self.calls += 1
        x = qpsolvers.solve_qp(p.inertia, p.bias, None, None, p.jacobian, p.rdd, p.lower,
                               p.upper, solver="proxqp", eps_abs=1e-10, eps_rel=0)  # fmt: skip
        return StepSolution(np.ascontiguousarray(x) + (self.offset if self.calls == 1 else 0.0))


def test_the_hybrid_loop_checks_the_rows_in_its_update_kernel():
    """The hybrid stepper checks θ̈ against the rows in its compiled update (`commit_rows`):
    a θ̈ outside the rows of a feasible step is committed as returned (the LP finds the step
    feasible), one outside the rows of an infeasible step ends the run naming the family."""
    tmax = np.array([97.6, 186.4, 89.4, 24.2, 20.1, 21.3])
    rec, _ = _line_run(_IgnoresRows(5.0), tmax / 1e3, duration=0.01)
    assert rec.status == "infeasible" and rec.failure_time == 0.0, rec.message
    assert rec.message.startswith("method 'ignores_rows': the step's QP has no solution")
    assert "the task and the torque limits alone already admit no θ̈" in rec.message
    # 1000 rad/s² on every joint at the first step: |Hθ̈| far beyond τmax (and Jθ̈ ≠ r̈_d)
    rec, _ = _line_run(_IgnoresRows(1e3), tmax, duration=0.01)
    assert rec.status == "ok" and rec.loop == "hybrid", rec.message
    assert np.max(np.abs(rec.tau[0]) / tmax) > 1.5 and np.all(rec.qdd[0] > 900)
    assert np.max(np.abs(rec.tau[1:]) / tmax) < 1  # then inside again
