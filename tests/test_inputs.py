"""Trust in the inputs: strict method settings, broken plug-ins, resources and identities."""

from __future__ import annotations

import textwrap

import pytest
from torqueopt_cli.methods.base import MethodSettings
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from typer.testing import CliRunner

from torqueopt_cli import methods
from torqueopt_cli.cli import app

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


def _one_line_error(result) -> str:
    """The single stderr line of a refused command (exit 2)."""
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output, result.stderr
    return lines[0]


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
    error = _one_line_error(runner.invoke(app, ["validate", str(path)]))
    assert f"{path}: {where}:" in error and reason in error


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
    assert f"{path}: {where}:" in _one_line_error(runner.invoke(app, ["validate", str(path)]))


def test_scenario_override_values_are_strict(tmp_path):
    text = TINY.replace("duration = 0.1 }", "duration = 0.1 }\nsimulation = { timeseries = 1 }")
    path = _config(tmp_path, text + "[[methods]]\nname = 'pseudoinverse'\n")
    error = _one_line_error(runner.invoke(app, ["validate", str(path)]))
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
    assert f"methods[0].{where}:" in _one_line_error(runner.invoke(app, ["validate", str(path)]))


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
        error = _one_line_error(runner.invoke(app, args))
        assert "methods.dual_network.warm_start=yes" in error
        assert "methods[0].warm_start: input should be a valid boolean" in error
    assert not (tmp_path / "o").exists()
