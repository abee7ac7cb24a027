"""Trust in the inputs: strict method settings, broken plug-ins, resources and identities."""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import sys
import textwrap
import tomllib
import warnings

import numpy as np
import pandas as pd
import pytest
from conftest import one_error_line
from typer.testing import CliRunner

from torqueopt_cli import methods
from torqueopt_cli.cli import app
from torqueopt_cli.core.config import parse_config
from torqueopt_cli.exceptions import StepFailure
from torqueopt_cli.methods.base import (
    CompiledStep,
    Method,
    MethodSettings,
    StepProblem,
    StepSolution,
)
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from torqueopt_cli.runner.execute import run_plan
from torqueopt_cli.runner.plan import make_plan
from torqueopt_cli.simulation import checked_solution

runner = CliRunner()

TINY = """
[simulation]
dt = 0.05
duration = 0.1
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.1 }
"""


def _config(tmp_path, text, name="cfg.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# --------------------------------------------------------------------------- §4 strict values

STRICT_BAD = [
    ("dual_network", "c = true", "methods[0].c", "valid number"),
    ("dual_network", "c = '1e-6'", "methods[0].c", "valid number"),
    ("dual_network", "warm_start = 'yes'", "methods[0].warm_start", "valid boolean"),
    ("dual_network", "warm_start = 1", "methods[0].warm_start", "valid boolean"),
    ("dual_network", "compiled = 0", "methods[0].compiled", "valid boolean"),
    ("dual_network", "max_pieces = 1.5", "methods[0].max_pieces", "valid integer"),
    ("dual_network", "u0 = [0, 0, 0, 0, 0, 0, 0, 0, true]", "methods[0].u0[8]", "valid number"),
    ("dual_network", "tol = nan", "methods[0].tol", "finite"),
    ("dual_network", "tol2 = 1e-9", "methods[0].tol2", "did you mean 'tol'"),
    ("dual_network_discrete", "max_iter = '10'", "methods[0].max_iter", "valid integer"),
    ("dual_network_discrete", "warm_start = 'no'", "methods[0].warm_start", "valid boolean"),
    ("dual_network_discrete", "step_factor = inf", "methods[0].step_factor", "finite"),
    (
        "null_space",
        "torque_ranges = [1, 2, 3, 4, 5, true]",
        "methods[0].torque_ranges[5]",
        "valid number",
    ),  # fmt: skip
    ("null_space", "formula = 1", "methods[0].formula", "closed_form"),
    ("qp:daqp", "api = true", "methods[0].api", "native"),
    ("qp:daqp", "solver_options = 1", "methods[0].solver_options", "dictionary"),
]


@pytest.mark.parametrize(("method", "line", "where", "reason"), STRICT_BAD)
def test_method_settings_are_strict(tmp_path, method, line, where, reason):
    path = _config(tmp_path, TINY + f"[[methods]]\nname = '{method}'\n{line}\n")
    error = one_error_line(runner.invoke(app, ["validate", str(path)]))
    assert f"{path}: {where}:" in error and reason in error


@pytest.mark.parametrize("method", ["dual_network", "lvi_pdnn", "simplified_dual_network"])
def test_an_initial_state_of_the_wrong_size_names_the_file_and_the_entry(tmp_path, method):
    # It said "methods.dual_network.u0: …", without the config file, unlike every other error.
    path = _config(tmp_path, TINY + f"[[methods]]\nname = '{method}'\nu0 = [1.0, 2.0]\n")
    for args in (["validate"], ["run", "-o", str(tmp_path / "o")]):
        error = one_error_line(runner.invoke(app, [*args, str(path)]))
        assert error.startswith(f"error: {path}: methods ({method}).u0: needs "), error


@pytest.mark.parametrize(
    ("line", "where"),
    [
        ("[robot]\nrotor_inertia = 'yes'", "robot.rotor_inertia"),
        ("[robot]\nname = 1", "robot.name"),
        ("[feedback]\nkp = true", "feedback.kp"),
    ],
)
def test_top_level_values_are_strict_too(tmp_path, line, where):
    path = _config(tmp_path, line + "\n" + TINY + "[[methods]]\nname = 'pseudoinverse'\n")
    assert f"{path}: {where}:" in one_error_line(runner.invoke(app, ["validate", str(path)]))


def test_scenario_override_values_are_strict(tmp_path):
    text = TINY.replace("duration = 0.1 }", "duration = 0.1 }\nsimulation = { timeseries = 1 }")
    path = _config(tmp_path, text + "[[methods]]\nname = 'pseudoinverse'\n")
    error = one_error_line(runner.invoke(app, ["validate", str(path)]))
    assert "scenarios[0].simulation: timeseries" in error and "valid boolean" in error


def test_integers_are_still_floats(tmp_path):
    """TOML integers for float settings (c = 1 s, torque ranges in N·m) are accepted."""
    path = _config(
        tmp_path,
        TINY
        + "[[methods]]\nname = 'dual_network'\nc = 1\n"
        + "[[methods]]\nname = 'null_space'\ntorque_ranges = [97, 186, 89, 24, 20, 21]\n"
        + "[[methods]]\nname = 'qp:daqp'\nsolver_options = { eps_prox = 0 }\n",
    )
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 0, result.output


class _PluginSettings(MethodSettings):
    gain: float = 1.0
    enabled: bool = True


class _Plugin(InertiaWeightedPseudoinverse):
    name = "strict_plugin"
    Settings = _PluginSettings


@pytest.mark.parametrize(
    ("line", "where"), [("gain = true", "gain"), ("enabled = 'yes'", "enabled"),
                        ("enabled = 1", "enabled"), ("gain = nan", "gain")]
)  # fmt: skip
def test_plugin_settings_are_strict(tmp_path, monkeypatch, line, where):
    monkeypatch.setitem(methods.METHODS, "strict_plugin", _Plugin)
    path = _config(tmp_path, TINY + f"[[methods]]\nname = 'strict_plugin'\n{line}\n")
    assert f"methods[0].{where}:" in one_error_line(runner.invoke(app, ["validate", str(path)]))


def test_sweep_method_grids_are_validated_the_same_way(tmp_path):
    path = _config(
        tmp_path,
        TINY
        + "[[methods]]\nname = 'dual_network'\n"
        + "[sweep.grid]\n'methods.dual_network.warm_start' = [false, 'yes']\n",
    )
    for command in ("validate", "sweep"):
        extra = ["-o", str(tmp_path / "o"), "-j", "1"] if command == "sweep" else []
        args = [command, str(path), *extra]
        error = one_error_line(runner.invoke(app, args))
        assert "methods.dual_network.warm_start=yes" in error
        assert "methods[0].warm_start: input should be a valid boolean" in error
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- §5 broken plug-ins


def _returns(kind: str, problem, commit: bool):
    """What a broken `solve` returns for the step, by kind."""
    n = problem.n
    good = np.zeros(n)
    if kind == "short":
        return StepSolution(np.zeros(n - 3))
    if kind == "matrix":
        return StepSolution(np.zeros((n, 1)))
    if kind == "nan":
        return StepSolution(np.full(n, np.nan) if problem.t > 0.05 else good)
    if kind == "inf_in_stage":  # rk4: only the uncommitted stages are broken
        return StepSolution(good if commit else np.full(n, np.inf))
    if kind == "complex":
        return StepSolution(np.zeros(n, dtype=complex))
    if kind == "strings":
        return StepSolution(["0"] * n)
    if kind == "none":
        return StepSolution(None)
    if kind == "tuple":
        return (good, 0)
    if kind == "dict":
        return {"qdd": good}
    if kind == "ragged":
        return StepSolution([0.0, [1.0, 2.0]])
    if kind == "negative_iterations":
        return StepSolution(good, iterations=-1)
    if kind == "text_residual":
        return StepSolution(good, residual="small")
    if kind == "long_state":
        return StepSolution(good, state=np.zeros(50))
    if kind == "raises_in_stage":
        if not commit:
            raise ZeroDivisionError("stage bug")
        return StepSolution(good)
    raise AssertionError(kind)


def _broken(kind: str, kernel: bool = False, k_state: int = 0):
    """A plug-in method whose `solve` returns a broken value; `kernel`: one that always falls
    back to `solve` (a kernel id the compiled loop does not know)."""

    class Broken(Method):
        name = "broken"

        def state_size(self, n, m):
            return k_state

        def compiled_step(self):
            return CompiledStep(99, np.zeros(0)) if kernel else None

        def solve(self, problem, commit=True):
            return _returns(kind, problem, commit)

    return Broken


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
    path = _config(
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


def test_broken_plugin_in_a_sweep(tmp_path, monkeypatch):
    """A sweep case of a broken plug-in is an ordinary error row, not an 'internal error'."""
    monkeypatch.setitem(methods.METHODS, "broken", _broken("nan"))
    path = _config(
        tmp_path,
        TINY + "[[methods]]\nname = 'broken'\n[[methods]]\nname = 'pseudoinverse'\n"
        "[sweep.grid]\n'feedback.kp' = [0, 1]\n",
    )
    out = tmp_path / "sw"
    result = runner.invoke(app, ["sweep", str(path), "-o", str(out), "-j", "1", "-q"])
    assert result.exit_code == 0, result.output
    summary = pd.read_csv(out / "summary.csv")
    broken = summary[summary["method"] == "broken"]
    assert len(broken) == 2 and set(broken["status"]) == {"error"}
    assert broken["message"].str.startswith("method 'broken': solve returned non-finite").all()
    assert set(summary.loc[summary["method"] == "pseudoinverse", "status"]) == {"ok"}


# --------------------------------------------------------------------------- §5 name collisions


def _entry_point(name: str, obj) -> importlib.metadata.EntryPoint:
    """A fake installed entry point of the torqueopt.methods group that loads `obj`."""

    class FakeEntryPoint(importlib.metadata.EntryPoint):
        def load(self):
            if isinstance(obj, Exception):
                raise obj
            return obj

    return FakeEntryPoint(name, f"fake_{name}:obj", "torqueopt.methods")


@pytest.fixture
def registry(monkeypatch):
    """The method registry with fresh plug-in bookkeeping (restored afterwards)."""
    monkeypatch.setattr(methods, "METHODS", dict(methods.METHODS))
    monkeypatch.setattr(methods, "PLUGIN_NOTES", [])
    monkeypatch.setattr(methods, "PLUGIN_SOURCES", {})
    monkeypatch.setattr(methods, "PLUGIN_ORIGINS", {})
    return methods


def test_list_names_where_a_plugin_method_comes_from(monkeypatch, registry):
    class Extra(InertiaWeightedPseudoinverse):
        name = "extra_method"
        description = "a third-party method"

    registry._load_entry_points([_entry_point("extra", Extra)])
    assert registry.method_origin("extra_method") == "plug-in (entry point 'extra': fake_extra:obj)"
    assert registry.method_origin("pseudoinverse") == "built-in"
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    row = next(line for line in result.stdout.splitlines() if "extra_method" in line)
    assert "plug-in (entry point 'extra': fake_extra:obj)" in row


def test_a_plugin_colliding_with_a_builtin_is_reported_and_the_builtin_kept(monkeypatch, registry):
    class Impostor(InertiaWeightedPseudoinverse):
        name = "pseudoinverse"
        description = "an impostor"

    ep = _entry_point("impostor", Impostor)
    monkeypatch.setattr(
        importlib.metadata, "entry_points", lambda group=None: [ep] if group else []
    )
    with pytest.warns(UserWarning, match="entry point 'impostor'.*collides with the built-in"):
        registry._load_entry_points()
    assert registry.METHODS["pseudoinverse"] is InertiaWeightedPseudoinverse
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    notes = [line for line in result.stdout.splitlines() if line.startswith("note:")]
    assert len(notes) == 1
    assert (
        "'impostor' (fake_impostor:obj): method 'pseudoinverse' collides with the built-in"
        in (notes[0])
    )
    assert "an impostor" not in result.stdout


def test_plugins_that_cannot_be_registered_are_reported(monkeypatch, registry):
    class First(InertiaWeightedPseudoinverse):
        name = "shared"

    class Second(InertiaWeightedPseudoinverse):
        name = "shared"

    class LaxSettings(InertiaWeightedPseudoinverse):
        name = "lax"
        Settings = pd.DataFrame

    eps = [
        _entry_point("first", First),
        _entry_point("second", Second),
        _entry_point("notamethod", lambda: {"thing": object}),
        _entry_point("badname", lambda: {"my method": First}),
        _entry_point("lax", LaxSettings),
        _entry_point("crash", ImportError("no module named fake")),
    ]
    with pytest.warns(UserWarning):
        registry._load_entry_points(eps)
    assert registry.METHODS["shared"] is First
    assert not {"thing", "my method", "lax"} & set(registry.METHODS)
    text = "\n".join(registry.PLUGIN_NOTES)
    assert "'second'" in text and "already registered by entry point 'first'" in text
    assert "'thing' is not a Method subclass" in text
    assert "name 'my method' is not letters" in text
    assert "'lax' has Settings that do not subclass MethodSettings" in text
    assert "'crash' (fake_crash:obj) failed: ImportError: no module named fake" in text
    assert len(registry.PLUGIN_NOTES) == 5


# --------------------------------------------------------------------------- §6 robots


def _chain_urdf(joints: int, name: str = "chain") -> str:
    """A serial chain of `joints` revolute joints (alternating z and y axes) with a tip frame."""
    links = ['  <link name="base"/>']
    parent = "base"
    for i in range(joints):
        links.append(
            f'  <link name="l{i}"><inertial><mass value="1"/><origin xyz="0 0 0.2"/>'
            '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>'
            "</link>"
        )
        links.append(
            f'  <joint name="j{i}" type="revolute"><parent link="{parent}"/>'
            f'<child link="l{i}"/><origin xyz="0 0 {0.4 if i else 0}"/>'
            f'<axis xyz="{"0 0 1" if i % 2 == 0 else "0 1 0"}"/>'
            '<limit lower="-2" upper="2" effort="10" velocity="1"/></joint>'
        )
        parent = f"l{i}"
    links.append('  <link name="tip"/>')
    links.append(
        f'  <joint name="tip_joint" type="fixed"><parent link="{parent}"/><child link="tip"/>'
        '<origin xyz="0.1 0 0.4"/></joint>'
    )
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n' + "\n".join(links) + "\n</robot>\n"


ROBOT_TOML = """
[robot]
name = "{urdf}"
tip_frame = "tip"
task = "{task}"
[joint_limits]
reference = "midpoint"
[simulation]
dt = 0.01
duration = 0.1
[[scenarios]]
name = "line"
trajectory = {{ kind = "line", length = 0.02, duration = 0.1 }}
[[methods]]
name = "pseudoinverse"
"""


@pytest.mark.parametrize(
    ("joints", "task", "expected"),
    [
        (0, "position", "has no movable joints, fewer than the 3 coordinates of a position task"),
        (2, "position", "has 2 movable joints, fewer than the 3 coordinates of a position task"),
        (4, "pose", "has 4 movable joints, fewer than the 6 coordinates of a pose task"),
    ],
)
def test_a_robot_with_too_few_joints_is_refused_at_validation(tmp_path, joints, task, expected):
    (tmp_path / "arm.urdf").write_text(_chain_urdf(joints, "arm"))
    path = _config(tmp_path, ROBOT_TOML.format(urdf="arm.urdf", task=task))
    sweep = _config(tmp_path, ROBOT_TOML.format(urdf="arm.urdf", task=task)
                    + "[sweep.grid]\n'feedback.kp' = [0, 1]\n", "sweep.toml")  # fmt: skip
    for args in (["validate", str(path)], ["run", str(path), "-o", str(tmp_path / "o")],
                 ["validate", str(sweep)]):  # fmt: skip
        error = one_error_line(runner.invoke(app, args))
        assert f"{args[1]}: robot.name: robot 'arm' {expected}" in error
    assert not (tmp_path / "o").exists()


def test_a_robot_with_enough_joints_runs(tmp_path):
    (tmp_path / "arm.urdf").write_text(_chain_urdf(4, "arm"))
    path = _config(tmp_path, ROBOT_TOML.format(urdf="arm.urdf", task="position"))
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 0, result.output


def test_a_results_config_of_a_relative_urdf_reruns_from_the_results_folder(tmp_path):
    # config.toml kept robot.name = "arm.urdf", relative to the first config's folder, and
    # was read against the results folder: 'URDF file does not exist (got out/arm.urdf)'.
    (tmp_path / "arm.urdf").write_text(_chain_urdf(4, "arm"))
    path = _config(tmp_path, ROBOT_TOML.format(urdf="arm.urdf", task="position"))
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(path), "-o", str(out), "-q"])
    assert result.exit_code == 0, result.output
    written = tomllib.loads((out / "config.toml").read_text(encoding="utf-8"))
    assert written["robot"]["name"] == str((tmp_path / "arm.urdf").resolve())
    again = runner.invoke(app, ["run", str(out / "config.toml"), "-o", str(tmp_path / "o2")])
    assert again.exit_code == 0, again.output
    first, second = (pd.read_csv(d / "summary.csv") for d in (out, tmp_path / "o2"))
    cols = ["max_position_error_m", "peak_torque_Nm", "torque_cost"]
    pd.testing.assert_frame_equal(first[cols], second[cols])


# --------------------------------------------------------------------------- §6 step cap, memory


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if anything is simulated (a refusal must come before any allocation)."""
    from torqueopt_cli.runner import case as case_module

    def refuse(*args, **kwargs):
        raise AssertionError("simulate was called")

    monkeypatch.setattr(case_module, "simulate", refuse)


LONG = """
[simulation]
dt = 1e-4
{duration}
[[scenarios]]
name = "long"
trajectory = {{ kind = "line", length = 0.1, duration = {trajectory} }}
[[methods]]
name = "pseudoinverse"
"""


@pytest.mark.parametrize(
    ("duration", "trajectory", "field"),
    [("", "1e6", "trajectory.duration"), ("duration = 1e6", "10.0", "simulation.duration")],
)
def test_the_step_cap_holds_for_the_effective_duration(
    tmp_path, no_simulation, duration, trajectory, field
):
    """1e6 s at dt = 1e-4 s: refused whether the duration is set or the trajectory's."""
    path = _config(tmp_path, LONG.format(duration=duration, trajectory=trajectory))
    for args in (["validate", str(path)], ["run", str(path), "-o", str(tmp_path / "o")]):
        error = one_error_line(runner.invoke(app, args))
        assert f"scenarios[0].{field}: 1e+06 s at dt = 0.0001 s is 1e+10 control steps" in error
        assert "above the cap of 5e+07 per run" in error
    assert not (tmp_path / "o").exists()


def test_the_step_cap_survives_an_overflowing_step_count(tmp_path, no_simulation):
    """1e300 s at dt = 1e-300 s: duration/dt is inf, still one line (not an OverflowError)."""
    text = LONG.format(duration="", trajectory="1e300").replace("dt = 1e-4", "dt = 1e-300")
    error = one_error_line(runner.invoke(app, ["validate", str(_config(tmp_path, text))]))
    assert "is inf control steps, above the cap" in error


def test_a_run_too_large_for_memory_is_refused_before_it_starts(tmp_path, no_simulation):
    """4000 s at dt = 1e-4 s (4e7 steps, under the step cap): ~84 GB with Parquet time series,
    ~210 GB with CSV."""
    path = _config(tmp_path, LONG.format(duration="", trajectory="4000.0"))
    out = tmp_path / "o"
    error = one_error_line(runner.invoke(app, ["run", str(path), "-o", str(out)]))
    assert "scenarios.long × pseudoinverse: its records need ~84.2 GB" in error
    assert "raise the limit with --max-memory GB" in error and "--no-timeseries" in error
    error = one_error_line(runner.invoke(app, ["run", str(path), "-o", str(out), "--timeseries",
                                               "csv"]))  # fmt: skip
    assert "scenarios.long × pseudoinverse: its records need ~210 GB" in error
    error = one_error_line(
        runner.invoke(app, ["run", str(path), "-o", str(out), "--no-timeseries",
                            "--max-memory", "40"])
    )  # fmt: skip
    assert "need ~52.8 GB, above the memory limit of 40 GB (--max-memory)" in error
    assert "--no-timeseries" not in error
    error = one_error_line(runner.invoke(app, ["validate", str(path), "--max-memory", "60"]))
    assert "~84.2 GB, above the memory limit of 60 GB" in error
    result = runner.invoke(app, ["validate", str(path), "--max-memory", "300"])
    assert result.exit_code == 0, result.output
    assert not out.exists()


def test_runs_at_once_count_together(tmp_path, monkeypatch, no_simulation):
    """-j N holds N runs' records at once: refused past the limit; the default -j fits it."""
    from torqueopt_cli.core.config import load_config
    from torqueopt_cli.runner import execute as execute_module
    from torqueopt_cli.runner import memory as memory_module

    text = LONG.format(duration="", trajectory="60.0")
    path = _config(tmp_path, text + "[[methods]]\nname = 'null_space'\n")
    plan = make_plan(load_config(path))
    sizes = [b for _, b in memory_module.case_bytes(plan, False)]
    assert len(sizes) == 2 and sizes[0] == sizes[1]
    limit_gb = 1.5 * sizes[0] / 1e9  # one run fits, not two
    args = ["run", str(path), "-o", str(tmp_path / "o"), "--no-timeseries"]
    error = one_error_line(runner.invoke(app, [*args, "-j", "2", "--max-memory", str(limit_gb)]))
    assert "2 runs at once (--jobs 2) need ~" in error
    assert "run at most 1 at once (--jobs 1)" in error
    monkeypatch.setattr(execute_module.os, "cpu_count", lambda: 8)
    assert execute_module.auto_jobs(plan, False, limit_gb) == 1
    assert execute_module.auto_jobs(plan, False, 2 * limit_gb) == 2
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("method", "settings", "task", "timeseries"),
    [
        ("pseudoinverse", {}, "position", True),  # compiled loop
        ("pseudoinverse", {"timeseries_format": "csv"}, "position", True),
        ("pseudoinverse", {}, "position", False),
        ("qp:daqp", {}, "position", True),  # hybrid loop
        ("dual_network", {"warm_start": True}, "position", True),  # method state recorded
        ("pseudoinverse", {"integrator": "rk4"}, "position", False),
        ("pseudoinverse", {"q0": [0.1, 0.5, -0.5, 0.3, 0.5, 0.2]}, "pose", True),  # Python loop
    ],
)
def test_the_memory_estimate_bounds_a_real_run(tmp_path, method, settings, task, timeseries):
    """The estimate is above the peak of a run (records, metrics, time series), by < 35 %:
    the traced Python memory and, for Parquet, the peak of Arrow's memory pool."""
    import tracemalloc

    import pyarrow as pa

    from torqueopt_cli.runner.case import timeseries_format_of
    from torqueopt_cli.runner.execute import _finish_case
    from torqueopt_cli.runner.memory import run_size

    simulation = {"dt": 1e-3, "duration": 2.0, **settings}
    raw = {
        "robot": {"name": "puma560", "task": task},
        "simulation": {k: v for k, v in simulation.items() if k != "warm_start"},
        "joint_limits": {"reference": "midpoint"},
        "scenarios": [{"name": "l", "trajectory": {"kind": "line", "length": 0.02,
                                                   "duration": 2.0}}],
        "methods": [{"name": method, **({"warm_start": True} if "warm_start" in settings
                                        else {})}],
    }  # fmt: skip
    plan = make_plan(parse_config(raw, "cfg"))
    _finish_case(plan, 0, tmp_path, timeseries)  # compiles what it needs first
    default = pa.default_memory_pool()
    pool = pa.proxy_memory_pool(default)  # its own peak, from 0
    pa.set_memory_pool(pool)
    tracemalloc.start()
    try:
        res = _finish_case(plan, 0, tmp_path, timeseries)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
        pa.set_memory_pool(default)
    assert res.row["status"] == "ok" and res.row["steps"] == 2000
    sc = plan.loaded.scenarios[0]
    fmt = timeseries_format_of(sc)
    peak += pool.max_memory()  # Arrow's allocations (the Parquet file), outside tracemalloc
    estimate = run_size(plan, sc, plan.methods[0]).bytes(timeseries, fmt)
    assert peak <= estimate <= 1.35 * peak, (peak, estimate)


def test_a_sweep_too_large_for_memory_is_refused_before_it_starts(
    tmp_path, monkeypatch, no_simulation
):
    from torqueopt_cli.sweep import execute as sweep_exec

    path = _config(
        tmp_path,
        LONG.format(duration="", trajectory="200.0") + "[sweep.grid]\n'feedback.kp' = [0, 1]\n",
    )
    out = tmp_path / "sw"
    monkeypatch.setattr(sweep_exec, "run_payload", None)  # a case that ran would fail loudly
    args = ["sweep", str(path), "-o", str(out), "-j", "2", "--max-memory", "4"]  # 2.4 GB each
    error = one_error_line(runner.invoke(app, args))
    assert "2 runs at once (--jobs 2) need ~" in error and "(--jobs 1)" in error
    error = one_error_line(runner.invoke(app, [*args[:-2], "--max-memory", "1", "--timeseries"]))
    assert "its records need ~" in error and "leave out --timeseries" in error
    assert not (out / "cases").exists() or not any((out / "cases").iterdir())


# --------------------------------------------------------------------------- §6 sweep size

HUGE_GRID = "".join(
    f"'{path}' = [{', '.join(str(0.1 * (i + 1)) for i in range(10))}]\n"
    for path in ("feedback.kp", "feedback.kd", "joint_limits.mu", "simulation.dt",
                 "scenarios.line.trajectory.length", "scenarios.line.trajectory.duration")
)  # fmt: skip


def test_a_huge_sweep_is_refused_before_it_is_planned(tmp_path, monkeypatch):
    """10⁶ grid points × 2 methods: one line with the count, nothing planned or drawn."""
    from torqueopt_cli.sweep import plan as sweep_module

    def refuse(*args, **kwargs):
        raise AssertionError("planned")

    monkeypatch.setattr(sweep_module, "make_plan", refuse)
    monkeypatch.setattr(sweep_module, "random_tasks", refuse)
    methods_text = "[[methods]]\nname = 'pseudoinverse'\n[[methods]]\nname = 'null_space'\n"
    path = _config(tmp_path, TINY + methods_text + "[sweep.grid]\n" + HUGE_GRID)
    for args in (["validate", str(path)], ["sweep", str(path), "-o", str(tmp_path / "o")]):
        error = one_error_line(runner.invoke(app, args))
        assert "sweep: 2000000 cases (1000000 grid points × 1 scenarios × 2 method rows), " in (
            error
        )
        assert "above max_cases = 100000" in error and "raise [sweep] max_cases" in error
    assert not (tmp_path / "o").exists()
    random = "[sweep.random]\ncount = 1000000\n"
    path = _config(tmp_path, "[simulation]\ndt = 0.05\n" + methods_text + random, "r.toml")
    error = one_error_line(runner.invoke(app, ["validate", str(path)]))
    assert "2000000 cases (1 grid points × 1000000 scenarios × 2 method rows)" in error


def test_max_cases_is_the_sweeps_own_setting(tmp_path):
    grid = "[sweep]\nmax_cases = {cap}\n[sweep.grid]\n'feedback.kp' = [0, 1]\n"
    text = TINY + "[[methods]]\nname = 'pseudoinverse'\n[[methods]]\nname = 'null_space'\n"
    path = _config(tmp_path, text + grid.format(cap=3))
    assert "4 cases (2 grid points × 1 scenarios × 2 method rows), above max_cases = 3" in (
        one_error_line(runner.invoke(app, ["validate", str(path)]))
    )
    path = _config(tmp_path, text + grid.format(cap=4))
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 0 and "4 cases" in result.stdout, result.output
    path = _config(tmp_path, text + grid.format(cap="4.0"))
    assert "sweep.max_cases: input should be a valid integer" in one_error_line(
        runner.invoke(app, ["validate", str(path)])
    )


# --------------------------------------------------------------------------- §6 sweep identity

URDF_SWEEP = """
[robot]
name = "{urdf}"
tip_frame = "tip"
[joint_limits]
reference = "midpoint"
[simulation]
dt = 0.01
duration = 0.1
q0 = [0.3, 0.6, 0.3, 0.6]
[[scenarios]]
name = "line"
trajectory = {{ kind = "line", length = 0.02, duration = 0.1 }}
[[methods]]
name = "pseudoinverse"
[sweep.grid]
{grid}
"""


def _sweep(args, cwd=None, monkeypatch=None):
    if cwd is not None:
        monkeypatch.chdir(cwd)
    result = runner.invoke(app, ["sweep", *map(str, args), "-j", "1"])
    assert result.exit_code == 0, result.output
    return result


def test_resume_reruns_the_cases_whose_urdf_changed(tmp_path):
    """The case id hashes the URDF's content: an edited URDF is not mistaken for the old one."""
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(_chain_urdf(4, "arm"))
    path = _config(tmp_path, URDF_SWEEP.format(urdf="arm.urdf", grid="'feedback.kp' = [0, 1]"))
    out = tmp_path / "sw"
    _sweep([path, "-o", out])
    first = pd.read_csv(out / "summary.csv")
    again = _sweep([path, "-o", out, "--resume"])
    assert "2 already done" in again.stderr  # unchanged: reused
    urdf.write_text(_chain_urdf(4, "arm").replace('<mass value="1"/>', '<mass value="2"/>'))
    changed = _sweep([path, "-o", out, "--resume"])
    assert "already done" not in changed.stderr and "2 case files" in changed.stderr  # stale
    second = pd.read_csv(out / "summary.csv")
    assert not set(first["case_id"]) & set(second["case_id"])
    assert first["status"].tolist() == second["status"].tolist() == ["ok", "ok"]
    assert (second["peak_torque_Nm"] > 1.5 * first["peak_torque_Nm"]).all()  # the new masses
    case = json.loads((out / "cases" / f"{second['case_id'][0]}.json").read_text())
    assert case["inputs"] == {str(urdf.resolve()): hashlib.sha256(urdf.read_bytes()).hexdigest()}


def test_relative_urdf_paths_on_a_grid_resolve_against_the_config(tmp_path, monkeypatch):
    """`sweep` from any working directory; a moved copy of the sweep keeps its case ids."""
    ids = []
    for name in ("project", "copy"):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "a.urdf").write_text(_chain_urdf(4, "a"))
        (folder / "b.urdf").write_text(_chain_urdf(4, "b"))
        grid = "'robot.name' = ['a.urdf', 'b.urdf']"
        path = _config(folder, URDF_SWEEP.format(urdf="a.urdf", grid=grid))
        elsewhere = tmp_path / f"cwd-{name}"
        elsewhere.mkdir()
        _sweep([path, "-o", tmp_path / f"out-{name}"], elsewhere, monkeypatch)
        summary = pd.read_csv(tmp_path / f"out-{name}" / "summary.csv")
        assert summary["status"].tolist() == ["ok", "ok"], summary["message"].tolist()
        assert summary["robot.name"].tolist() == ["a.urdf", "b.urdf"]
        ids.append(summary["case_id"].tolist())
    assert ids[0] == ids[1]  # identity is the content, not where the files are


def test_a_urdf_changed_after_planning_is_an_error_row(tmp_path):
    from torqueopt_cli.sweep.execute import payload, run_payload
    from torqueopt_cli.sweep.plan import load_sweep

    urdf = tmp_path / "arm.urdf"
    urdf.write_text(_chain_urdf(4, "arm"))
    path = _config(tmp_path, URDF_SWEEP.format(urdf="arm.urdf", grid="'feedback.kp' = [0]"))
    (case,) = load_sweep(path).cases
    urdf.write_text(_chain_urdf(4, "arm") + "\n")
    row = run_payload(payload(case))["row"]
    assert row["status"] == "error"
    assert (
        row["message"]
        == f"{urdf.resolve()} changed after the sweep was planned; run the sweep again"
    )


def test_run_metadata_records_the_urdf_hash(tmp_path):
    (tmp_path / "arm.urdf").write_text(_chain_urdf(4, "arm"))
    path = _config(tmp_path, ROBOT_TOML.format(urdf="arm.urdf", task="position"))
    result = runner.invoke(app, ["run", str(path), "-o", str(tmp_path / "o"), "-q"])
    assert result.exit_code == 0, result.output
    meta = json.loads((tmp_path / "o" / "metadata.json").read_text())
    urdf = (tmp_path / "arm.urdf").resolve()
    assert meta["inputs"] == {str(urdf): hashlib.sha256(urdf.read_bytes()).hexdigest()}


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


def test_bench_checks_the_memory_of_the_steps_it_times(tmp_path, no_simulation):
    path = _config(tmp_path, LONG.format(duration="", trajectory="4000.0"))
    error = one_error_line(runner.invoke(app, ["bench", str(path), "--max-memory", "10"]))
    assert "scenarios.long × pseudoinverse: its records need ~54.4 GB" in error


def test_the_default_memory_limit_honours_a_cgroup_limit(tmp_path, monkeypatch):
    """In a container or batch job limited below the RAM, half of that limit is the default."""
    from torqueopt_cli.runner import memory as memory_module

    v2, v1 = tmp_path / "memory.max", tmp_path / "memory.limit_in_bytes"
    v2.write_text("max\n")  # cgroup v2 without a limit
    v1.write_text("3000000000\n")
    monkeypatch.setattr(memory_module, "CGROUP_LIMITS", (str(v2), str(v1), str(tmp_path / "no")))
    assert memory_module.memory_limit() == (1.5e9, "the default: half of the 3 GB of memory")
    assert memory_module.memory_limit(20.0) == (20e9, "--max-memory")


def test_two_configs_of_one_name_are_refused_naming_both(tmp_path):
    # It said only "two configs would write the same results directory".
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        _config(tmp_path / sub, TINY + "[[methods]]\nname = 'pseudoinverse'\n", name="same.toml")
    a, b = tmp_path / "a" / "same.toml", tmp_path / "b" / "same.toml"
    out = tmp_path / "o"
    error = one_error_line(runner.invoke(app, ["run", str(a), str(b), "-o", str(out), "-q"]))
    assert f"{out / 'same'}: {a} and {b} would both write this results directory" in error
    assert not out.exists()
