"""The simulation package (formulas, kernels, loop, records): each loop formula once, run as
Python and compiled, and what a run records."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import CLI_SMALL, FAST_PANDA, _plan, runner

from torqueopt_cli.cli import app
from torqueopt_cli.core.loading import load_config
from torqueopt_cli.methods import METHODS
from torqueopt_cli.methods.base import Method, StepSolution
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from torqueopt_cli.runner.build import build_trajectory
from torqueopt_cli.runner.plan import make_plan
from torqueopt_cli.simulation import formulas, kernels, simulate
from torqueopt_cli.simulation.formulas import (
    BOUNDED,
    DT,
    EDGES,
    KAPPA,
    KD,
    KP,
    MU,
    RCOND2,
    SCALARS,
)

rng = np.random.default_rng(13)


def _scalars(kp=0.0, kd=0.0, mu=0.0, rcond2=1e-6, dt=1e-3, bounded=False, kappa=0.0):
    s = np.zeros(SCALARS)
    s[KP], s[KD], s[MU], s[RCOND2], s[DT] = kp, kd, mu, rcond2, dt
    s[BOUNDED], s[KAPPA] = float(bounded), kappa
    return s


@pytest.mark.parametrize("feedback", [False, True])
@pytest.mark.parametrize("families", ["none", "position", "velocity", "all"])
def test_assembly_is_one_formula_in_both_executions(feedback, families):
    """r̈_d and the unified bounds ξ⁻ = max{μe⁻ − μθ, −κθ̇max − κθ̇, −θ̈max}, ξ⁺ = min{…}."""
    n, m = 6, 3
    bounded = families != "none"
    position = families in ("position", "all")
    velocity = families in ("velocity", "all")
    accel = families == "all"
    for _ in range(20):
        x, J = rng.normal(size=2 * n), rng.normal(size=(m, n))
        jd, err, vel, acc = (rng.normal(size=m) for _ in range(4))
        e_lo, e_hi = -rng.uniform(1, 2, n), rng.uniform(1, 2, n)  # edges around θ = 0
        vmax, amax, mu, kappa = rng.uniform(0.5, 2, n), rng.uniform(20, 60, n), 20.0, 15.0
        edges = np.empty((EDGES, n))
        edges[0::2], edges[1::2] = -np.inf, np.inf
        if position:
            edges[0], edges[1] = mu * e_lo, mu * e_hi
        if velocity:
            edges[2], edges[3] = -kappa * vmax, kappa * vmax
        if accel:
            edges[4], edges[5] = -amax, amax
        sc = _scalars(400.0 * feedback, 40.0 * feedback, mu * position, bounded=bounded,
                      kappa=kappa * velocity)  # fmt: skip
        outs = []
        for assemble in (formulas.assemble, kernels.assemble):
            rdd, lo, hi = np.zeros(m), np.zeros(n), np.zeros(n)
            ok = assemble(x, J, jd, err, vel, acc, edges, sc, rdd, lo, hi)
            outs.append((rdd, lo, hi, ok))
        for a, b in zip(*outs, strict=True):
            np.testing.assert_array_equal(a, b)
        rdd, lo, hi, ok = outs[0]
        expected = acc - jd + (400.0 * err + 40.0 * (vel - J @ x[n:]) if feedback else 0.0)
        np.testing.assert_allclose(rdd, expected, rtol=1e-14, atol=1e-12)
        if not bounded:
            assert ok and not lo.any() and not hi.any()  # untouched
            continue
        lows, highs = [], []  # the hand computation, family by family
        if position:
            lows.append(mu * (e_lo - x[:n]))
            highs.append(mu * (e_hi - x[:n]))
        if velocity:
            lows.append(kappa * (-vmax - x[n:]))
            highs.append(kappa * (vmax - x[n:]))
        if accel:
            lows.append(-amax)
            highs.append(amax)
        want_lo, want_hi = np.max(lows, axis=0), np.min(highs, axis=0)
        np.testing.assert_allclose(lo, want_lo, rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(hi, want_hi, rtol=1e-14, atol=1e-12)
        assert ok == bool((want_lo <= want_hi).all())


def test_rank_ratio_is_the_singular_value_ratio():
    for scale in [1.0, 1e-2, 1e-3, 1e-4]:
        for _ in range(20):
            J = rng.normal(size=(3, 6)) * np.array([[1.0], [1.0], [scale]])
            s = np.linalg.svd(J, compute_uv=False)
            for rank_ratio in (formulas.rank_ratio, kernels.rank_ratio):
                ok, ratio = rank_ratio(J, 1e-6)  # threshold 1e-3
                assert ok == (s[-1] / s[0] >= 1e-3)
                if not ok:
                    assert ratio == pytest.approx(s[-1] / s[0], rel=1e-6)
    assert formulas.rank_ratio(np.zeros((3, 6)), 1e-6) == (False, 0.0)
    assert not formulas.rank_ratio(np.full((3, 6), np.nan), 1e-6)[0]


def test_integration_formulas_agree_and_flag_non_finite_values():
    n, dt = 6, 1e-3
    X = rng.normal(size=(4, 2 * n))
    qdd = rng.normal(size=n)
    for advance in (formulas.euler_advance, kernels.euler_advance):
        Y = X.copy()
        assert advance(0, Y, qdd, dt) == 0
        np.testing.assert_allclose(Y[1, :n], X[0, :n] + dt * X[0, n:] + 0.5 * dt * dt * qdd)
        np.testing.assert_allclose(Y[1, n:], X[0, n:] + dt * qdd)
        assert advance(3, Y, qdd, dt) == 0  # the last step: nothing to write
        assert advance(0, Y, np.full(n, np.nan), dt) == formulas.NONFINITE_QDD
        Y[0, 0] = np.inf
        assert advance(0, Y, qdd, dt) == formulas.NONFINITE_STATE
    # Both executions from the same slopes.
    XS, ACC = np.zeros((4, 2 * n)), np.random.default_rng(5).normal(size=(4, n))
    outs = []
    for f in (formulas, kernels):
        Z = XS.copy()
        Z[0] = X[0]
        for s in range(3):
            f.rk4_stage_state(s, Z, ACC, dt)
        out = np.empty(2 * n)
        f.rk4_combine(Z, ACC, dt, out)
        outs.append(out)
    np.testing.assert_array_equal(outs[0], outs[1])
    # The classical RK4 weights: for a constant acceleration a, θ̇ += h a exactly.
    Z = np.zeros((4, 2 * n))
    Z[0] = X[0]
    A = np.tile(qdd, (4, 1))
    for s in range(3):
        formulas.rk4_stage_state(s, Z, A, dt)
    out = np.empty(2 * n)
    formulas.rk4_combine(Z, A, dt, out)
    np.testing.assert_allclose(out[n:], X[0, n:] + dt * qdd, rtol=1e-14)
    np.testing.assert_allclose(out[:n], X[0, :n] + dt * X[0, n:] + 0.5 * dt * dt * qdd,
                               rtol=1e-12)  # fmt: skip


def test_a_method_solution_is_recorded_as_given():
    """StepSolution diagnostics reach the records on the Python stepper; time is the loop's."""

    class Counting(Method):
        name = "counting"
        uses_bounds = False

        def solve(self, problem, commit=True):
            sol = METHODS["pseudoinverse"]().solve(problem, commit)
            return StepSolution(sol.qdd, solve_time_ns=123, iterations=4, residual=0.5)

    plan = make_plan(load_config("configs/paper/line_limits.toml"))
    sc = plan.loaded.scenarios[0]
    q0, qd0 = plan.initial[sc.name]
    rec = simulate(plan.robot, build_trajectory(sc, plan.robot.tip_position(q0)), Counting(),
                   dt=1e-2, duration=0.5, q0=q0, qd0=qd0, limits=sc.joint_limits,
                   feedback=sc.feedback, integrator="rk4")  # fmt: skip
    assert rec.status == "ok" and rec.loop == "python" and rec.steps == 50
    # The framework times every step itself (the method's own 123 ns is not used).
    assert (rec.solve_time_ns > 0).all() and (rec.solve_time_ns != 123).any()
    assert (rec.iterations == 4).all()
    assert (rec.residual == 0.5).all()


def test_step_problem_carries_its_state_and_no_rows():
    seen = []

    class Spy(Method):
        name = "spy"
        constraints = frozenset({"bounds"})

        def reset(self, n, m):
            cls = METHODS["qp:proxqp"]
            self.inner = cls(cls.Settings())
            self.inner.reset(n, m)

        def solve(self, problem, commit=True):
            seen.append((problem.t, problem.q.copy(), problem.qd.copy(), problem.has_rows))
            return self.inner.solve(problem, commit)

    plan = make_plan(load_config("configs/paper/line_limits.toml"))
    sc = plan.loaded.scenarios[0]
    q0, qd0 = plan.initial[sc.name]
    traj = build_trajectory(sc, plan.robot.tip_position(q0))
    for compiled in (True, False):  # the hybrid and the Python stepper
        seen.clear()
        rec = simulate(
            plan.robot,
            traj,
            Spy(),
            dt=1e-2,
            duration=0.3,
            q0=q0,
            qd0=qd0,
            limits=sc.joint_limits,
            feedback=sc.feedback,
            use_compiled=compiled,
        )
        assert rec.status == "ok" and rec.loop == ("hybrid" if compiled else "python")
        for k, (t, q, qd, rows) in enumerate(seen):
            assert t == pytest.approx(rec.t[k]) and not rows
            np.testing.assert_array_equal(q, rec.q[k])
            np.testing.assert_array_equal(qd, rec.qd[k])
    assert Spy.uses_bounds and not METHODS["pseudoinverse"].uses_bounds
    assert METHODS["pseudoinverse"].constraints == frozenset()
    assert METHODS["dual_network"].constraints == frozenset({"bounds", "rows"})


def test_the_loop_stays_small():
    """No function of the simulation package runs over 80 lines (docstring included), and
    no compiled formula of the loop or of the dual network has a Python twin: the Python
    paths call the formulas themselves (their modules define none of the same names)."""
    import ast
    import pathlib

    from torqueopt_cli.methods import dual_network, dual_network_kernel

    package = pathlib.Path(formulas.__file__).parent
    long = []
    for path in sorted(package.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                if node.end_lineno - node.lineno + 1 > 80:
                    long.append(f"{path.name}:{node.name}")
    assert not long
    for python, shared in ((dual_network, dual_network_kernel), (kernels, formulas)):
        tree = ast.parse(pathlib.Path(python.__file__).read_text(encoding="utf-8"))
        twins = []
        for fn in ast.walk(tree):
            if isinstance(fn, ast.FunctionDef) and fn.name.lstrip("_") in shared.COMPILED:
                name = fn.name.lstrip("_")
                calls = [c.func for c in ast.walk(fn) if isinstance(c, ast.Call)]
                calls = {c.attr for c in calls if isinstance(c, ast.Attribute)}
                if name not in calls:  # not a wrapper of the shared formula: a second copy
                    twins.append(fn.name)
        assert not twins, f"{python.__name__} redefines {twins}"


def test_rk4_is_more_accurate_than_euler(tmp_path):
    errors = {}
    for integrator in ("euler", "rk4"):
        text = CLI_SMALL.replace("dt = 0.01", f'dt = 0.01\nintegrator = "{integrator}"')
        path = tmp_path / f"{integrator}.toml"
        path.write_text(text)
        out = tmp_path / integrator
        assert runner.invoke(app, ["run", str(path), "--out", str(out), "-q"]).exit_code == 0
        summary = pd.read_csv(out / "summary.csv").set_index(["scenario", "method"])
        errors[integrator] = summary["max_position_error_m"]
    # Euler's local error is O(dt³·θ⃛); RK4's is O(dt⁵): orders of magnitude apart at dt = 10 ms.
    assert (errors["rk4"] < 1e-2 * errors["euler"]).all(), errors


def test_cartesian_feedback_removes_euler_drift(tmp_path):
    # r̈_d = r̈ − J̇θ̇ + Kp·e + Kd·ė (off by default; not in the paper): the closed loop corrects drift.
    errors = {}
    for name, feedback in (("open", ""), ("closed", "[feedback]\nkp = 400.0\nkd = 40.0\n")):
        path = tmp_path / f"{name}.toml"
        path.write_text(CLI_SMALL + feedback)
        out = tmp_path / name
        assert runner.invoke(app, ["run", str(path), "--out", str(out), "-q"]).exit_code == 0
        summary = pd.read_csv(out / "summary.csv").set_index(["scenario", "method"])
        errors[name] = summary["final_position_error_m"]
    assert (errors["closed"] < 0.5 * errors["open"]).all(), errors


# A fast line for the Panda from its ready pose: without limits the joints exceed the URDF's
# θ̇max (the local torque optimum's self-motion grows), with them the QP keeps every θ̇ inside.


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
