"""The gate between a method and the loop (`simulation/gate.py`): checked solutions, problem
copies, plug-in isolation, multipliers."""

from __future__ import annotations

import sys
import warnings

import numpy as np
import pandas as pd
import pytest
from conftest import (
    _broken,
    _complete,
    _line_run,
    _RowsReference,
    _text_config,
    _valid_plan,
    runner,
    step_problems,
)

from torqueopt_cli import methods
from torqueopt_cli.cli import app
from torqueopt_cli.core.loading import parse_config
from torqueopt_cli.exceptions import StepFailure
from torqueopt_cli.methods.base import Method, StepProblem, StepSolution
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from torqueopt_cli.runner.execute import run_plan
from torqueopt_cli.runner.plan import make_plan
from torqueopt_cli.simulation import checked_solution

TINY = """
[simulation]
dt = 0.05
duration = 0.1
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.1 }
"""


BROKEN = [
    ("short", "solve returned θ̈ of shape (3,), expected (6,)"),
    ("matrix", "solve returned θ̈ of shape (6, 1), expected (6,)"),
    ("nan", "solve returned non-finite θ̈ (nan for joint 1) from finite problem data"),
    ("complex", "θ̈ of dtype complex128"),
    ("strings", "θ̈ of dtype <U1"),
    ("none", "solve returned θ̈ of dtype object (NoneType)"),
    ("tuple", "solve returned tuple"),
    ("dict", "not a StepSolution"),
    ("ragged", "solve returned θ̈ list"),
    ("negative_iterations", "iterations int -1, not a non-negative integer"),
    ("text_residual", "residual str 'small'"),
]


LOOPS = {
    "python": ({"compiled": False}, False),
    "hybrid": ({}, False),
    "compiled fallback": ({}, True),
    "rk4": ({"integrator": "rk4"}, False),
}


def _two_rows(monkeypatch, cls, simulation=None, extra_methods=()):
    """A run of the plug-in 'broken' beside the pseudoinverse (the summary)."""
    monkeypatch.setitem(methods.METHODS, "broken", cls)
    raw = {
        "robot": {"name": "puma560"},
        "simulation": {"dt": 0.02, "duration": 0.2, **(simulation or {})},
        "scenarios": [{"name": "line", "trajectory": {"kind": "line", "length": 0.05,
                                                      "duration": 0.2}}],
        "methods": [{"name": "broken"}, {"name": "pseudoinverse"}, *extra_methods],
    }  # fmt: skip
    summary, _ = run_plan(make_plan(parse_config(raw, "cfg")), None)
    return summary.set_index("method")


@pytest.mark.parametrize("loop", list(LOOPS))
@pytest.mark.parametrize(("kind", "expected"), BROKEN, ids=[b[0] for b in BROKEN])
def test_a_broken_return_costs_its_row_only(monkeypatch, loop, kind, expected):
    from torqueopt_cli.simulation import steppers

    monkeypatch.setattr(steppers, "COMPILED_OFF", set())  # would warn again
    settings, kernel = LOOPS[loop]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "compiled loop unavailable" for a broken solve
        summary = _two_rows(monkeypatch, _broken(kind, kernel), settings)
    row = summary.loc["broken"]
    assert row["status"] == "error", row["message"]
    assert row["message"].startswith("method 'broken': ") and expected in row["message"]
    assert summary.loc["pseudoinverse", "status"] == "ok"
    if kind == "nan" and loop != "rk4":  # the steps before are kept (rk4: stage 4 is at 0.06)
        assert row["steps"] == 2 and row["failure_time_s"] == pytest.approx(0.06)


@pytest.mark.parametrize(
    ("kind", "expected"),
    [
        ("inf_in_stage", "solve returned non-finite θ̈ (inf for joint 1)"),
        ("raises_in_stage", "method 'broken' raised ZeroDivisionError: stage bug"),
    ],
)
def test_a_broken_rk4_stage_costs_its_row_only(monkeypatch, kind, expected):
    """Stages 2–4 (commit=False) go through the same checks; an exception there too."""
    summary = _two_rows(monkeypatch, _broken(kind), {"integrator": "rk4"})
    assert summary.loc["broken", "status"] == "error"
    assert expected in summary.loc["broken", "message"]
    assert summary.loc["pseudoinverse", "status"] == "ok"


def test_a_state_longer_than_its_state_size_is_an_error(monkeypatch):
    summary = _two_rows(monkeypatch, _broken("long_state", k_state=4))
    assert summary.loc["broken", "status"] == "error"
    assert "state of shape (50,), expected at most (4,)" in summary.loc["broken", "message"]


def test_accepted_returns_are_converted(puma):
    """Lists, integers and float32 are real numbers of the right length: accepted as float64."""
    problem = StepProblem(np.eye(6), np.zeros(6), np.eye(3, 6), np.zeros(3))
    for qdd in ([0] * 6, np.zeros(6, dtype=np.float32), np.arange(6), np.zeros(12)[::2]):
        out, ns, it, res, state = checked_solution(
            StepSolution(qdd, solve_time_ns=np.int64(5), iterations=2.0, residual=np.float32(1)),
            problem, 6, 0, "method 'm'",
        )  # fmt: skip
        assert out.dtype == np.float64 and out.shape == (6,) and out.flags.c_contiguous
        assert (it, res, state) == (2, 1.0, None)  # its own time is not used: the loop's is


def test_nonfinite_from_nonfinite_data_is_divergence():
    """θ̈ = NaN from problem data that already overflowed: the state diverged, not the method."""
    problem = StepProblem(np.eye(6), np.full(6, np.inf), np.eye(3, 6), np.zeros(3))
    with pytest.raises(StepFailure) as info:
        checked_solution(StepSolution(np.full(6, np.nan)), problem, 6, 0, "method 'm'")
    assert info.value.status == "diverged"


@pytest.mark.parametrize("where", ["init", "reset", "state_size"])
def test_a_plugin_that_fails_to_set_up_costs_its_row_only(monkeypatch, where):
    class Fragile(InertiaWeightedPseudoinverse):
        name = "broken"

        def __init__(self, settings=None):
            if where == "init" and settings is not None:
                raise RuntimeError("init bug")
            super().__init__(settings or self.Settings())

        def reset(self, n, m):
            super().reset(n, m)
            if where == "reset" and not hasattr(self, "_planned"):
                raise RuntimeError("reset bug")

        def state_size(self, n, m):
            return "many" if where == "state_size" else 0

    original = make_plan

    def plan_then_arm(loaded):  # make_plan's own reset passes; the run's fails
        Fragile._planned = True
        plan = original(loaded)
        del Fragile._planned
        return plan

    monkeypatch.setattr(sys.modules[__name__], "make_plan", plan_then_arm)
    summary = _two_rows(monkeypatch, Fragile)
    row = summary.loc["broken"]
    assert row["status"] == "error" and row["message"].startswith("method 'broken'")
    assert {"init": "init bug", "reset": "reset bug", "state_size": "'many'"}[where] in (
        row["message"]
    )
    assert row["steps"] == 0 and summary.loc["pseudoinverse", "status"] == "ok"


def test_broken_plugin_through_the_cli(tmp_path, monkeypatch):
    """`torqueopt run`: the other rows complete, the broken one says which method and why."""
    from torqueopt_cli.simulation import steppers

    monkeypatch.setattr(steppers, "COMPILED_OFF", set())
    monkeypatch.setitem(methods.METHODS, "broken", _broken("short"))
    path = _text_config(
        tmp_path, TINY + "[[methods]]\nname = 'broken'\n[[methods]]\nname = 'null_space'\n"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = runner.invoke(app, ["run", str(path), "-o", str(tmp_path / "res"), "-q"])
    assert result.exit_code == 0, result.output
    summary = pd.read_csv(tmp_path / "res" / "summary.csv").set_index("method")
    assert summary.loc["null_space", "status"] == "ok"
    assert summary.loc["broken", "status"] == "error"
    assert summary.loc["broken", "message"] == (
        "method 'broken': solve returned θ̈ of shape (3,), expected (6,)"
    )


def test_a_subclass_overriding_solve_does_not_run_its_parents_kernel(monkeypatch):
    """A plug-in derived from the pseudoinverse: its own solve runs (and is checked), not the
    inherited kernel that would report the parent's numbers as the plug-in's."""
    from torqueopt_cli.simulation import kernel_is_its_own

    class Derived(InertiaWeightedPseudoinverse):
        name = "broken"

        def solve(self, problem, commit=True):
            sol = super().solve(problem, commit)
            return StepSolution(sol.qdd * np.nan if problem.t > 0.05 else sol.qdd)

    assert not kernel_is_its_own(Derived())
    for name in ("pseudoinverse", "null_space", "dual_network"):  # the built-in kernels
        assert kernel_is_its_own(methods.METHODS[name]())
    summary = _two_rows(monkeypatch, Derived)
    assert summary.loc["broken", "status"] == "error"
    assert summary.loc["broken", "loop"] == "hybrid"
    assert summary.loc["pseudoinverse", "loop"] == "compiled"


def test_torque_limits_below_gravity_are_infeasible_naming_the_family():
    tmax = np.full(6, 1e-3)
    rec, _ = _line_run(_RowsReference(), tmax)
    assert rec.status == "infeasible" and rec.failure_time == 0.0
    assert "the task and the torque limits alone already admit no θ̈" in rec.message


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


def test_the_gate_converts_multipliers_after_the_solve_clock(puma):
    """A method may hand its multipliers as a function: the loop calls it after stamping
    the solve's end, so converting a backend's duals is not timed as its solve."""
    import time

    from torqueopt_cli.methods.qp import make_variant
    from torqueopt_cli.simulation.gate import Gate

    called = {}

    class Late(make_variant("daqp")):
        name = "late_multipliers"

        def solve(self, problem, commit=True):
            sol = super().solve(problem, commit)
            values = sol.multiplier_values()

            def late():
                called["t"] = time.perf_counter_ns()
                return values

            sol.multipliers = late
            return sol

    method = Late(Late.Settings())
    method.reset(6, 3)
    (p,) = step_problems(puma, 1, bounded=True, seed=4, tight=True)
    gate = Gate(method, 6, 0, "method 'late'", None, 9)
    gate(p, True)
    assert called["t"] >= gate.t_solved
    assert gate.multipliers is not None and gate.multipliers.shape == (9,)


class _Exploding(Method):
    name = "exploding"
    description = "test plug-in that raises after 0.3 s"

    def solve(self, problem, commit=True):
        if problem.t > 0.3:
            raise RuntimeError("plug-in bug")
        return StepSolution(np.zeros(problem.n))


def test_unexpected_exception_is_an_error_row(monkeypatch):
    monkeypatch.setitem(methods.METHODS, "exploding", _Exploding)
    plan = _valid_plan(methods_list=[{"name": "exploding"}, {"name": "pseudoinverse"}])
    summary, _ = run_plan(plan, None)
    row = summary[summary["method"] == "exploding"].iloc[0]
    assert row["status"] == "error" and "plug-in bug" in row["message"]
    assert row["failure_time_s"] == pytest.approx(0.31)
    assert row["steps"] == 30  # the steps before the failure are kept and measured
    _complete(summary[summary["method"] == "pseudoinverse"].iloc[0])


@pytest.mark.parametrize("name", sorted(methods.BUILTIN_METHODS))
def test_a_built_in_method_returns_what_the_gate_does_not_check(puma, name):
    """The gate trusts a built-in method's solution (no type checks; `Gate.__call__`): each
    returns a StepSolution with θ̈ a contiguous float64 (n,), int iterations, a float
    residual, a float64 state within its state_size, and multipliers that give an array of
    n + m (+ p) values."""
    from torqueopt_cli.methods import get_method_class

    cls = get_method_class(name)
    method = cls(cls.Settings())
    method.reset(6, 3)
    k_state = method.state_size(6, 3)
    for p in step_problems(puma, 3, bounded=True, seed=7, tight=True):
        sol = method.solve(p, True)
        assert type(sol) is StepSolution
        qdd = sol.qdd
        assert type(qdd) is np.ndarray and qdd.dtype == np.float64 and qdd.shape == (6,)
        assert qdd.flags.c_contiguous
        assert type(sol.iterations) is int and sol.iterations >= 0
        assert type(sol.residual) is float
        if sol.state is not None and k_state:
            assert sol.state.dtype == np.float64 and sol.state.ndim == 1
            assert sol.state.shape[0] <= k_state
        if cls.records_multipliers:
            mult = sol.multiplier_values()
            assert type(mult) is np.ndarray and mult.dtype == np.float64 and mult.shape == (9,)
