"""The compiled and hybrid steppers (`simulation.kernels`, `methods.compiled`) vs the Python one."""

from __future__ import annotations

import numpy as np
import pytest

from torqueopt_cli.core.config import FeedbackConfig, load_config, parse_config
from torqueopt_cli.methods import METHODS
from torqueopt_cli.runner.build import build_trajectory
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


def test_singular_kkt_goes_to_the_python_path():
    """A singular KKT matrix is not solved by the kernel: the Python path raises 'singular'."""
    from torqueopt_cli.methods.base import PSEUDOINVERSE
    from torqueopt_cli.methods.compiled import method_step

    H, b = np.eye(6), np.ones(6)
    qdd = np.zeros(6)
    empty, iempty = np.zeros(0), np.zeros(0, dtype=np.int64)
    args = (np.zeros(6), np.zeros(6), False, 1e-3, empty, empty, iempty, qdd, empty, iempty)
    ok = method_step(PSEUDOINVERSE, H, b, np.eye(3, 6), np.ones(3), *args)
    assert ok[0] == 0 and np.allclose(qdd[:3], 1.0)
    singular = method_step(PSEUDOINVERSE, H, b, np.zeros((3, 6)), np.ones(3), *args)
    assert singular[0] == 1  # FALLBACK: the Python path raises 'singular'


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

    for name in ("fused_step", "prepare", "commit"):
        monkeypatch.setattr(kernels, name, broken)
    plan, sc = line_limits
    with pytest.warns(RuntimeWarning, match="compiled loop unavailable"):
        a = run(plan, sc, method, {}, True, duration=2.0)
    b = run(plan, sc, method, {}, False, duration=2.0)
    assert a.status == b.status == "ok" and a.loop == "python" and a.compiled_steps == 0
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-9)
