"""Defects found by a hostile-user hunt, each kept fixed here."""

from __future__ import annotations

import numpy as np
import pytest
import tomli_w
from conftest import one_error_line, tiny
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.core.trajectories import Line

runner = CliRunner()


def _write(tmp_path, data, filename="c.toml"):
    path = tmp_path / filename
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.parametrize("duration", [1e-4, 5e-4])
def test_a_run_of_no_step_is_refused(tmp_path, duration):
    # duration < dt/2 ran 0 steps with status ok and every error 0; so did duration = dt/2
    # (the step count rounds half to even: round(0.5) = 0).
    path = _write(tmp_path, tiny(simulation={"dt": 1e-3, "duration": duration}))
    line = one_error_line(runner.invoke(app, ["validate", str(path)]))
    assert "simulation.duration" in line and "no step would run" in line


def test_a_trajectory_shorter_than_a_step_is_refused(tmp_path):
    # 1e-200 s divided by zero in the timing law (internal error).
    data = tiny(simulation={"dt": 1e-3, "duration": 0.01})
    data["scenarios"][0]["trajectory"]["duration"] = 1e-200
    line = one_error_line(runner.invoke(app, ["validate", str(_write(tmp_path, data))]))
    assert "trajectory.duration" in line and "control period" in line


def test_a_huge_direction_is_still_a_direction():
    # The norm of [1e200, 1e200, 1e200] overflowed: the line became a point, status ok.
    start = np.zeros(3)
    big = Line(start, 10.0, length=0.3, direction=(1e200, 1e200, 1e200))
    unit = Line(start, 10.0, length=0.3, direction=(1.0, 1.0, 1.0))
    t = np.linspace(0.0, 10.0, 11)
    for a, b in zip(big.evaluate(t), unit.evaluate(t), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-15, atol=0)


def test_a_label_may_not_be_another_methods_name(tmp_path):
    data = tiny(methods=[{"name": "null_space", "label": "pseudoinverse"}])
    line = one_error_line(runner.invoke(app, ["validate", str(_write(tmp_path, data))]))
    assert "methods[0].label" in line and "another method" in line
    data = tiny(methods=[{"name": "null_space", "label": "null_space"}])  # its own: fine
    assert runner.invoke(app, ["validate", str(_write(tmp_path, data))]).exit_code == 0


def test_bench_never_writes_over_its_config(tmp_path):
    path = _write(tmp_path, tiny())
    before = path.read_text()
    line = one_error_line(
        runner.invoke(app, ["bench", str(path), "--steps", "5", "--csv", str(path)])
    )
    assert "config being benchmarked" in line and path.read_text() == before
    out = tmp_path / "x.out"
    args = ["bench", str(path), "--steps", "5", "--csv", str(out), "--json", str(out)]
    assert "same file" in one_error_line(runner.invoke(app, args)) and not out.exists()


def test_bench_refuses_a_run_that_is_all_warm_up(tmp_path):
    # A table of dashes with status 'ok': every step was in the 50-step warm-up.
    short = _write(tmp_path, tiny(simulation={"dt": 0.01, "duration": 0.3}))  # 30 steps
    line = one_error_line(runner.invoke(app, ["bench", str(short)]))
    assert "scenarios.line: 30 control steps leave none timed after the 50-step warm-up" in line
    long = _write(tmp_path, tiny(simulation={"dt": 0.01, "duration": 2.0}), "long.toml")
    line = one_error_line(runner.invoke(app, ["bench", str(long), "--steps", "50"]))
    assert line.startswith("error: --steps: 50 control steps leave none timed")
    result = runner.invoke(app, ["bench", str(long), "--steps", "51"])
    assert result.exit_code == 0, result.output
    assert "pseudoinverse" in result.stdout and " — " not in result.stdout.split("medians")[1]


@pytest.mark.parametrize("stem", ["a[b]c", "tab\there", "x[link=javascript:x]y"])
def test_a_file_stem_name_has_the_charset_of_name(tmp_path, stem):
    data = tiny(name=None)
    line = one_error_line(
        runner.invoke(app, ["validate", str(_write(tmp_path, data, f"{stem}.toml"))])
    )
    assert "set `name`" in line


def test_paths_are_printed_as_written_not_as_markup(tmp_path):
    # 'res[old]' was printed as 'res' (rich markup), a different directory.
    path = _write(tmp_path, tiny())
    out = tmp_path / "res[old]"
    result = runner.invoke(app, ["run", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"results written to {out}" in result.stderr
    assert out.is_dir()


QP_BACKENDS = [
    n for n in __import__("torqueopt_cli.methods").methods.METHODS if n.startswith("qp:")
]


@pytest.mark.parametrize("name", QP_BACKENDS)
def test_a_misspelt_solver_option_is_a_configone_error_line(tmp_path, name):
    # validate said ok; each run then failed at its first step (HiGHS: silently ignored).
    data = tiny(methods=[{"name": name, "solver_options": {"eps_absolute_typo": 1e-3}}])
    line = one_error_line(runner.invoke(app, ["validate", str(_write(tmp_path, data))]))
    assert f"methods ({name}).solver_options" in line and "eps_absolute_typo" in line


@pytest.mark.parametrize("value", [float("nan"), float("inf"), [1.0, float("-inf")]])
def test_a_solver_option_that_is_not_finite_is_refused(tmp_path, value):
    # A NaN tolerance validated, ran every step and then broke the resolved config.toml.
    data = tiny(methods=[{"name": "qp:proxqp", "solver_options": {"eps_abs": value}}])
    line = one_error_line(runner.invoke(app, ["validate", str(_write(tmp_path, data))]))
    assert "solver_options" in line and "eps_abs: should be a finite number" in line


def test_valid_solver_options_still_pass(tmp_path):
    data = tiny(methods=[{"name": "qp:proxqp", "solver_options": {"eps_abs": 1e-9}}])
    assert runner.invoke(app, ["validate", str(_write(tmp_path, data))]).exit_code == 0


def test_reproduce_with_edited_configs_says_it_is_not_the_papers_setup(tmp_path):
    # claims.md said "PUMA 560, T = 10 s" and "reproduced" for a 0.5 s run with μ = 200.
    import shutil

    from torqueopt_cli.paper.experiments import CONFIG_DIR

    cfg = tmp_path / "cfg"
    shutil.copytree(CONFIG_DIR, cfg)
    path = cfg / "line_limits.toml"
    path.write_text(path.read_text().replace("duration = 10.0", "duration = 0.5", 1))
    args = ["reproduce", "--quick", "-e", "line_limits", "--no-figures", "-q"]
    result = runner.invoke(app, [*args, "--configs", str(cfg), "--out", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    claims = (tmp_path / "a" / "claims.md").read_text()
    assert "T = 0.5 s" in claims and "Not the paper's setup" in claims and "line_limits" in claims
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "b")])
    claims = (tmp_path / "b" / "claims.md").read_text()
    assert "T = 10 s" in claims and "Not the paper's setup" not in claims
