"""The steppers (`simulation/steppers.py`, `plant_step.py`; `simulation.kernels`,
`methods.compiled`): compiled and hybrid vs the Python one, the loop's statuses."""

from __future__ import annotations

import types

import numba
import numpy as np
import pytest
from conftest import (
    _complete,
    _line_run,
    _plan,
    _plant_config,
    _rows,
    _RowsReference,
    _runs,
    _valid_plan,
    config,
    tiny,
)

import torqueopt_cli as to
from torqueopt_cli.core.config import FeedbackConfig
from torqueopt_cli.core.loading import load_config, parse_config
from torqueopt_cli.methods import METHODS, Method, StepSolution
from torqueopt_cli.methods.base import CompiledStep
from torqueopt_cli.methods.compiled import kkt_solve
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from torqueopt_cli.runner.build import build_trajectory
from torqueopt_cli.runner.case import run_case
from torqueopt_cli.runner.execute import run_plan
from torqueopt_cli.runner.metrics import limit_usage
from torqueopt_cli.runner.plan import make_plan
from torqueopt_cli.simulation import simulate

CASES = [
    ("pseudoinverse", {}),
    ("null_space", {}),
    ("null_space", {"torque_ranges": [97.6, 186.4, 89.4, 24.2, 20.1, 21.3]}),
    ("dual_network", {"warm_start": True}),
]


@pytest.fixture(scope="module")
def line_limits():
    plan = make_plan(load_config("configs/paper/line_mu200.toml"))
    return plan, plan.loaded.scenarios[0]


def run(plan, sc, method, settings, compiled, *, duration=10.0, feedback=None, **kw):
    cls = METHODS[method]
    q0, qd0 = plan.initial[sc.name]
    traj = build_trajectory(sc, plan.robot.tip_position(q0))
    return simulate(
        plan.robot, traj, cls(cls.Settings(**settings)), dt=2e-3, duration=duration, q0=q0,
        qd0=qd0, limits=sc.joint_limits, feedback=feedback or sc.feedback,
        use_compiled=compiled, **kw,
    )  # fmt: skip


@pytest.mark.parametrize(("method", "settings"), CASES)
@pytest.mark.parametrize("feedback", [None, FeedbackConfig(kp=400.0, kd=40.0)])
def test_compiled_loop_equals_python_loop(line_limits, method, settings, feedback):
    """Same states, accelerations, torques, records and statuses on both paths."""
    plan, sc = line_limits
    a = run(plan, sc, method, settings, True, feedback=feedback)
    b = run(plan, sc, method, settings, False, feedback=feedback)
    assert a.status == b.status == "ok"
    assert a.compiled_steps > 0.95 * a.steps and b.compiled_steps == 0
    assert (a.loop, b.loop) == ("compiled", "python")
    for name in ("q", "qd", "qdd", "tau", "position_error", "lower", "upper", "inertia"):
        x, y = getattr(a, name), getattr(b, name)
        scale = 1.0 + np.nanmax(np.abs(y))
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * scale, equal_nan=True, err_msg=name)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    if b.state is not None:
        np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-7)
        np.testing.assert_allclose(a.residual, b.residual, rtol=0, atol=1e-9)
    # The limit episode happens in this run: the bounds really enter the compiled steps.
    if method == "dual_network":
        assert (a.q[:, 3] < 0.9 * plan.robot.lower[3]).any()


@pytest.mark.parametrize("method", ["pseudoinverse", "dual_network"])
def test_failures_are_the_python_paths(method):
    """A path out of the reach sphere: the same status, time and message on both paths."""
    plan = make_plan(parse_config(
        {
            "robot": {"name": "puma560"},
            "simulation": {"dt": 1e-3, "duration": 1.0},
            "joint_limits": {"enabled": False},
            "scenarios": [{"name": "far", "trajectory": {"kind": "line", "length": 1.5,
                           "direction": [1, 0, 0.3], "duration": 1.0}}],
            "methods": [{"name": method}],
        },
        "test",
    ))  # fmt: skip
    sc = plan.loaded.scenarios[0]
    a = run(plan, sc, method, {}, True, duration=1.0)
    b = run(plan, sc, method, {}, False, duration=1.0)
    assert a.status == b.status and a.status in ("singular", "unreachable")
    assert a.failure_time == b.failure_time and a.message == b.message
    assert a.compiled_steps > 0
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-9)


@pytest.mark.parametrize("method", ["qp:daqp", "qp:proxqp"])
def test_hybrid_loop_equals_python_loop(line_limits, method):
    """A QP backend: compiled assembly and update around its solve change nothing."""
    plan, sc = line_limits
    a = run(plan, sc, method, {}, True, feedback=FeedbackConfig(kp=400.0, kd=40.0))
    b = run(plan, sc, method, {}, False, feedback=FeedbackConfig(kp=400.0, kd=40.0))
    assert (a.loop, b.loop) == ("hybrid", "python") and a.status == b.status == "ok"
    for name in ("q", "qd", "qdd", "tau", "position_error", "lower", "upper", "inertia"):
        x, y = getattr(a, name), getattr(b, name)
        scale = 1.0 + np.nanmax(np.abs(y))
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * scale, equal_nan=True, err_msg=name)


@pytest.mark.parametrize(("method", "settings"), [CASES[0], CASES[3]])
def test_compiled_rk4_equals_python_rk4(line_limits, method, settings):
    """rk4 on the compiled loop: one kernel call per stage, the Python step's numbers."""
    plan, sc = line_limits
    a = run(plan, sc, method, settings, True, duration=10.0, integrator="rk4",
            feedback=FeedbackConfig(kp=400.0, kd=40.0))  # fmt: skip
    b = run(plan, sc, method, settings, False, duration=10.0, integrator="rk4",
            feedback=FeedbackConfig(kp=400.0, kd=40.0))  # fmt: skip
    assert a.status == b.status == "ok" and (a.loop, b.loop) == ("compiled", "python")
    assert a.compiled_steps > 0.95 * a.steps
    for name in ("q", "qd", "qdd", "tau", "position_error"):
        x, y = getattr(a, name), getattr(b, name)
        scale = 1.0 + np.nanmax(np.abs(y))
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * scale, err_msg=name)
    if b.state is not None:
        np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-7)
        np.testing.assert_array_equal(a.iterations, b.iterations)


@pytest.mark.parametrize("method", ["pseudoinverse", "qp:daqp"])
def test_a_failing_kernel_leaves_the_run_to_python(line_limits, method, monkeypatch):
    """A kernel that cannot run (here: raises) costs speed, not the run: same numbers."""
    from torqueopt_cli.simulation import kernels, steppers

    monkeypatch.setattr(steppers, "COMPILED_OFF", set())  # warned once per process

    def broken(*args):
        raise RuntimeError("no kernel here")

    entries = types.SimpleNamespace(fused=broken, rk4=broken, plant=broken)
    monkeypatch.setattr(kernels, "loop_entries", lambda kind: entries)
    for name in ("prepare", "commit"):
        monkeypatch.setattr(kernels, name, broken)
    plan, sc = line_limits
    with pytest.warns(RuntimeWarning, match="compiled loop unavailable"):
        a = run(plan, sc, method, {}, True, duration=2.0)
    b = run(plan, sc, method, {}, False, duration=2.0)
    assert a.status == b.status == "ok" and a.loop == "python" and a.compiled_steps == 0
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", ["torque", "repetitive", "damped"])
def test_the_hybrid_loop_applies_the_criterion_as_the_python_step_does(name):
    """Compiled assembly around solve (hybrid) = the Python stepper, under each criterion;
    rk4 (Python stepper, the criterion at every stage) runs and agrees with Euler's task."""
    methods = [{"name": "qp:daqp"}, {"name": "dual_network", "warm_start": True}]
    raw = config(0.10, {"c": {"name": name}}, methods, dt=1e-2)
    raw["simulation"]["duration"] = 2.0
    hybrid = to.run(raw)
    python = to.run({**raw, "simulation": {**raw["simulation"], "compiled": False}})
    rk4 = to.run({**raw, "simulation": {**raw["simulation"], "integrator": "rk4"}})
    for method in ("qp:daqp", "dual_network"):
        assert hybrid.summary.set_index("method").loc[method, "loop"] == "hybrid"
        a, b = hybrid.timeseries["c", method], python.timeseries["c", method]
        cols = [c for c in a if c.startswith(("q", "tau"))]  # θ, θ̇, θ̈, τ
        assert cols
        np.testing.assert_allclose(a[cols].to_numpy(), b[cols].to_numpy(), rtol=1e-9, atol=1e-9)
        row = rk4.summary.set_index("method").loc[method]
        assert row["status"] == "ok" and row["max_position_error_m"] < 1e-3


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


@pytest.mark.parametrize("name", ["dual_network", "simplified_dual_network"])
def test_the_networks_keep_the_torque_rows_on_the_compiled_loop(name):
    """The paper's line with torque limits that bind (0.9 × the free run's peaks; feasible
    for the first 3 s): the network runs on the compiled loop (`compiled_rows_step`, J_E =
    [J; I; H]) and gives the Python stepper's θ̈ (the same kernel: to rounding), its own
    Python formulas' (LAPACK, not the kernel's Cholesky) and proxqp's on the same states
    (at c = 1e-6 s the network has settled within each 1 ms step: its θ̈ is the KKT point)."""
    from torqueopt_cli.core.loading import load_config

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


#: The paper's 30 cm line on the PUMA 560, cut short (1 ms steps).


#: 0.9 × the peak torques of the paper's line without limits [N·m] (`test_limits`).
TIGHT = [1.386, 38.42136, 2.745, 0.3411, 0.32436, 0.2]


@pytest.mark.parametrize(("method", "scale"), [({"name": "pseudoinverse"}, 1.0),
                                               ({"name": "dual_network", "warm_start": True},
                                                1.5)])  # fmt: skip
def test_the_compiled_plant_step_is_the_python_plant_step(method, scale):
    """A method with a kernel steps on `CompiledPlantStepper` (its kernel, the plant's ABA
    from Python) and gives the Python plant step's run: payload, friction, saturation at
    scale × `TIGHT` (the network with those torque rows: 1.0 leaves it no θ̈ with the
    payload's sag), seeded noise and feedback, with steps handed to Python on the way (the
    first, and whatever the kernel declines) seeing the same noise sample."""
    plant = {"enabled": True, "payload_mass": 2.0, "friction": 0.5, "saturation": True,
             "noise_q": 1e-5, "noise_qd": 1e-4, "seed": 3}  # fmt: skip
    recs = {}
    for compiled in (True, False):
        data = _plant_config(plant=plant, feedback={"kp": 400.0, "kd": 40.0},
                       torque_limits={"enabled": True, "max": [scale * t for t in TIGHT]},
                       simulation={"dt": 1e-3, "duration": 0.4, "compiled": compiled})  # fmt: skip
        data["methods"] = [method]
        recs[compiled] = _runs(data)[method["name"]]
    fast, ref = recs[True].record, recs[False].record
    assert fast.status == ref.status == "ok", (fast.message, ref.message)
    assert fast.loop == "compiled" and ref.loop == "python"
    assert fast.compiled_steps >= 0.85 * len(fast.t)
    saturated = recs[True].row["saturation_time_s"]
    assert saturated == recs[False].row["saturation_time_s"]
    # the pseudoinverse ignores the limits: its commands saturate; the network's rows hold
    assert saturated > 0.05 if method["name"] == "pseudoinverse" else saturated == 0.0
    np.testing.assert_allclose(fast.q, ref.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.tau, ref.tau, rtol=0, atol=1e-7)
    np.testing.assert_allclose(fast.tau_applied, ref.tau_applied, rtol=0, atol=1e-7)
    np.testing.assert_allclose(fast.position_error, ref.position_error, rtol=0, atol=1e-10)


def test_unreachable_line():
    plan = _valid_plan([{"name": "far", "trajectory": {"kind": "line", "length": 1.5,
                                                 "direction": [1, 0, 0.3], "duration": 1.0}}],
                 joint_limits={"enabled": False})  # fmt: skip
    summary, _ = run_plan(plan, None)
    rows = {(r["scenario"], r["method"]): r for r in summary.to_dict("records")}
    for method in ("pseudoinverse", "qp:daqp"):
        row = rows[("far", method)]
        # Either the path leaves the reach sphere, or the arm stretches to a singularity first.
        assert row["status"] in ("unreachable", "singular"), row
        assert 0 < row["failure_time_s"] < 1.0
        _complete(rows[("line", method)])
    # Reported as unreachable before any singular step when the path jumps out of reach.
    plan = _valid_plan(
        [{"name": "jump", "trajectory": {"kind": "line", "length": 3.0, "direction": [1, 0, 0],
                                          "duration": 1.0, "timing": "linear"}}],
        joint_limits={"enabled": False},
    )  # fmt: skip
    summary, _ = run_plan(plan, None)
    row = summary[summary["scenario"] == "jump"].iloc[0]
    assert row["status"] == "unreachable" and "reach" in row["message"]
    robot = plan.robot
    # The failure time is the first step whose desired point is beyond the reach.
    r0 = robot.tip_position(np.zeros(6))
    t = row["failure_time_s"]
    d_at = np.linalg.norm(r0 + np.array([3.0 * t, 0, 0]) - robot.base_point)
    d_before = np.linalg.norm(r0 + np.array([3.0 * (t - 0.01), 0, 0]) - robot.base_point)
    assert d_before <= robot.reach + 1e-3 < d_at


def test_wrist_singularity_pose_task():
    # θ5 = 0 aligns the PUMA's wrist axes 4 and 6: the 6×6 pose Jacobian loses rank.
    plan = _valid_plan(robot={"name": "puma560", "task": "pose"}, joint_limits={"enabled": False})
    summary, _ = run_plan(plan, None)
    assert set(summary["status"]) == {"singular"}
    assert (summary["failure_time_s"] == 0.0).all()
    assert summary["message"].str.contains("σ_min/σ_max").all()


# A plug-in from outside `methods/` with a kernel of its own (the inertia-weighted
# pseudoinverse written again): it runs on the compiled stepper.
@numba.njit(nogil=True)
def _plugin_kernel(H, b, J, rdd, lo, hi, bounded, T, params, state, istate, qdd, s_out, i_out):
    return (0 if kkt_solve(H, b, J, rdd, qdd) else 1), 7, 0.0


class _PluginPseudoinverse(Method):
    name = "plugin_pinv"
    uses_bounds = False
    description = "test plug-in with its own jitted kernel"

    def compiled_step(self):
        return CompiledStep(_plugin_kernel, np.zeros(0))

    def solve(self, problem, commit=True):
        return METHODS["pseudoinverse"]().solve(problem, commit)


class _BrokenLoad(_PluginPseudoinverse):
    """A plug-in whose kernel cannot be handed its state."""

    name = "broken_load"

    def compiled_step(self):
        def load():
            raise RuntimeError("load bug")

        return CompiledStep(_plugin_kernel, np.zeros(0), load=load)


def test_a_plugin_kernel_runs_on_the_compiled_stepper():
    plan = make_plan(load_config("configs/paper/line_limits.toml"))
    sc = plan.loaded.scenarios[0]
    q0, qd0 = plan.initial[sc.name]
    traj = build_trajectory(sc, plan.robot.tip_position(q0))
    runs = {}
    for name, method in [("plugin", _PluginPseudoinverse()),
                         ("builtin", METHODS["pseudoinverse"]())]:  # fmt: skip
        runs[name] = simulate(
            plan.robot, traj, method, dt=2e-3, duration=2.0, q0=q0, qd0=qd0,
            limits=sc.joint_limits, feedback=sc.feedback,
        )  # fmt: skip
    a, b = runs["plugin"], runs["builtin"]
    assert a.status == b.status == "ok" and a.loop == b.loop == "compiled"
    assert a.compiled_steps == b.compiled_steps == a.steps  # every step but the first
    assert (a.iterations[1:] == 7).all()  # the plug-in's own kernel ran
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau, b.tau)


def test_a_plugin_whose_compiled_step_breaks_costs_its_row():
    plan = make_plan(load_config("configs/paper/line_limits.toml"))
    sc = plan.loaded.scenarios[0]
    q0, qd0 = plan.initial[sc.name]
    traj = build_trajectory(sc, plan.robot.tip_position(q0))
    rec = simulate(plan.robot, traj, _BrokenLoad(), dt=1e-2, duration=0.5, q0=q0, qd0=qd0,
                   limits=sc.joint_limits, feedback=sc.feedback, label="bl")  # fmt: skip
    assert rec.status == "error" and "method 'bl'" in rec.message and "load bug" in rec.message
    assert rec.steps == 0 and rec.failure_time == pytest.approx(0.01)  # step 0 ran in Python
