"""Config parsing (`core/config.py`): defaults and per-scenario overrides, names, digests, caps,
one-line errors."""

from __future__ import annotations

import copy

import pytest
import tomli_w
from conftest import (
    LONG_TOML,
    LOOKS_BASE,
    TINY_TOML,
    _text_config,
    _tiny_config,
    _write,
    invoke,
    one_error_line,
    runner,
    tiny,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from torqueopt_cli.cli import app
from torqueopt_cli.core.config import load_config, parse_config
from torqueopt_cli.exceptions import ConfigError

BASE = {
    "name": "cfg",
    "simulation": {"dt": 2e-3, "integrator": "euler"},
    "joint_limits": {"mu": 20.0, "eta": 0.9},
    "scenarios": [
        {"name": "a", "trajectory": {"kind": "line", "length": 0.1}},
        {"name": "b", "trajectory": {"kind": "circle", "radius": 0.05},
         "simulation": {"integrator": "rk4"}, "joint_limits": {"mu": 200.0}},
    ],
    "methods": [{"name": "pseudoinverse"}],
}  # fmt: skip


def test_scenario_overrides_merge_field_by_field():
    loaded = parse_config(copy.deepcopy(BASE), "t")
    a, b = loaded.scenarios
    assert (a.simulation.integrator, b.simulation.integrator) == ("euler", "rk4")
    assert a.simulation.dt == b.simulation.dt == 2e-3  # the default table's value kept
    assert (a.joint_limits.mu, b.joint_limits.mu) == (20.0, 200.0)
    assert a.joint_limits.eta == b.joint_limits.eta == 0.9
    # The resolved config holds each scenario's merged tables.
    resolved = loaded.resolved()
    assert resolved["scenarios"][1]["simulation"]["integrator"] == "rk4"
    assert resolved["scenarios"][1]["simulation"]["dt"] == 2e-3


def test_digest_follows_the_resolved_values_only():
    a = parse_config(copy.deepcopy(BASE), "t").digest()
    reordered = dict(reversed(list(copy.deepcopy(BASE).items())))
    assert parse_config(reordered, "t").digest() == a
    # An explicit default is the same config.
    explicit = copy.deepcopy(BASE)
    explicit["feedback"] = {"kp": 0.0, "kd": 0.0}
    assert parse_config(explicit, "t").digest() == a
    changed = copy.deepcopy(BASE)
    changed["scenarios"][0]["trajectory"]["length"] = 0.2
    assert parse_config(changed, "t").digest() != a


def test_name_falls_back_to_the_file_stem(tmp_path):
    data = copy.deepcopy(BASE)
    del data["name"]
    path = tmp_path / "my_bench.toml"
    path.write_text(tomli_w.dumps(data))
    assert load_config(path).name == "my_bench"


def test_misspelled_field_names_the_field_and_suggests():
    data = copy.deepcopy(BASE)
    data["simulation"]["integrater"] = "rk4"
    with pytest.raises(ConfigError) as info:
        parse_config(data, "c.toml")
    assert "simulation.integrater" in str(info.value) and "integrator" in str(info.value)
    assert "\n" not in str(info.value)


def test_a_sweep_config_is_not_a_run_config(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps({**BASE, "sweep": {"grid": {}}}))
    with pytest.raises(ConfigError, match="torqueopt sweep"):
        load_config(path)


def test_duplicate_scenario_names_are_refused():
    data = copy.deepcopy(BASE)
    data["scenarios"][1]["name"] = "a"
    with pytest.raises(ConfigError, match="unique"):
        parse_config(data, "t")


@settings(max_examples=60, deadline=None)
@given(
    dt=st.floats(1e-5, 0.1, allow_nan=False),
    booleans=st.sampled_from([True, False]),
)
def test_numbers_are_not_booleans_and_booleans_not_numbers(dt, booleans):
    good = copy.deepcopy(BASE)
    good["simulation"]["dt"] = dt
    assert parse_config(good, "t").scenarios[0].simulation.dt == dt
    bad = copy.deepcopy(BASE)
    bad["simulation"]["dt"] = booleans  # TOML true/false is never a number
    with pytest.raises(ConfigError, match="simulation.dt"):
        parse_config(bad, "t")
    bad = copy.deepcopy(BASE)
    bad["joint_limits"]["enabled"] = dt  # nor a number a boolean
    with pytest.raises(ConfigError, match="joint_limits.enabled"):
        parse_config(bad, "t")


def test_every_shipped_config_validates():
    """The example configs and sweeps docs/configuration.md points to are valid as shipped."""
    from pathlib import Path

    from torqueopt_cli.core.config import load_config
    from torqueopt_cli.runner.plan import make_plan

    root = Path(__file__).resolve().parents[2] / "configs"
    paths = sorted(p for p in root.rglob("*.toml") if "sweeps" not in p.parts)
    assert len(paths) >= 10 and any("limits" in p.parts for p in paths)
    for path in paths:
        plan = make_plan(load_config(path))
        assert plan.methods and plan.loaded.scenarios, path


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


@pytest.mark.parametrize("stem", ["a[b]c", "tab\there", "x[link=javascript:x]y"])
def test_a_file_stem_name_has_the_charset_of_name(tmp_path, stem):
    data = tiny(name=None)
    line = one_error_line(
        runner.invoke(app, ["validate", str(_write(tmp_path, data, f"{stem}.toml"))])
    )
    assert "set `name`" in line


@pytest.mark.parametrize(
    ("line", "where"),
    [
        ("[robot]\nrotor_inertia = 'yes'", "robot.rotor_inertia"),
        ("[robot]\nname = 1", "robot.name"),
        ("[feedback]\nkp = true", "feedback.kp"),
    ],
)
def test_top_level_values_are_strict_too(tmp_path, line, where):
    path = _text_config(tmp_path, line + "\n" + TINY_TOML + "[[methods]]\nname = 'pseudoinverse'\n")
    assert f"{path}: {where}:" in one_error_line(runner.invoke(app, ["validate", str(path)]))


def test_scenario_override_values_are_strict(tmp_path):
    text = TINY_TOML.replace(
        "duration = 0.1 }", "duration = 0.1 }\nsimulation = { timeseries = 1 }"
    )
    path = _text_config(tmp_path, text + "[[methods]]\nname = 'pseudoinverse'\n")
    error = one_error_line(runner.invoke(app, ["validate", str(path)]))
    assert "scenarios[0].simulation: timeseries" in error and "valid boolean" in error


@pytest.mark.parametrize(
    ("duration", "trajectory", "field"),
    [("", "1e6", "trajectory.duration"), ("duration = 1e6", "10.0", "simulation.duration")],
)
def test_the_step_cap_holds_for_the_effective_duration(
    tmp_path, no_simulation, duration, trajectory, field
):
    """1e6 s at dt = 1e-4 s: refused whether the duration is set or the trajectory's."""
    path = _text_config(tmp_path, LONG_TOML.format(duration=duration, trajectory=trajectory))
    for args in (["validate", str(path)], ["run", str(path), "-o", str(tmp_path / "o")]):
        error = one_error_line(runner.invoke(app, args))
        assert f"scenarios[0].{field}: 1e+06 s at dt = 0.0001 s is 1e+10 control steps" in error
        assert "above the cap of 5e+07 per run" in error
    assert not (tmp_path / "o").exists()


def test_the_step_cap_survives_an_overflowing_step_count(tmp_path, no_simulation):
    """1e300 s at dt = 1e-300 s: duration/dt is inf, still one line (not an OverflowError)."""
    text = LONG_TOML.format(duration="", trajectory="1e300").replace("dt = 1e-4", "dt = 1e-300")
    error = one_error_line(runner.invoke(app, ["validate", str(_text_config(tmp_path, text))]))
    assert "is inf control steps, above the cap" in error


@pytest.mark.parametrize(
    ("entry", "fragments"),
    [
        ('color = "blu"', ["methods[0].color", "not a matplotlib colour", "'blu'"]),
        ('color = "none"', ["methods[0].color", "not a matplotlib colour", "'none'"]),
        ("color = 3", ["methods[0].color", "string"]),
        ('display_label = ""', ["methods[0].display_label"]),
        (
            'display_label = "x\\n\\\\input{y}"',
            ["methods[0].display_label", "one line", "'\\n'"],
        ),  # fmt: skip
    ],
)
def test_bad_colours_and_labels_are_one_line_naming_the_field(tmp_path, entry, fragments):
    path = tmp_path / "bad.toml"
    path.write_text(
        LOOKS_BASE + f'[[methods]]\nname = "pseudoinverse"\n{entry}\n', encoding="utf-8"
    )
    one_error_line(invoke("validate", path), "bad.toml", *fragments)


UNSAFE = [".", "..", ".hidden", "a/b", "a\\b", "a\0b", ""]


@pytest.mark.parametrize("value", UNSAFE)
@pytest.mark.parametrize("field", ["name", "scenario", "label"])
def test_names_must_be_one_safe_path_component(field, value):
    data = tiny()
    where = {"name": "name", "scenario": "scenarios[0].name", "label": "methods[0].label"}[field]
    if field == "name":
        data["name"] = value
    elif field == "scenario":
        data["scenarios"][0]["name"] = value
    else:
        data["methods"][0]["label"] = value
    with pytest.raises(ConfigError) as info:
        parse_config(data, "c.toml")
    assert str(info.value).startswith(f"c.toml: {where}: ")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("filename", ["..toml", ".hidden.toml"])
def test_file_stem_used_as_name_must_be_safe(tmp_path, monkeypatch, filename):
    monkeypatch.chdir(tmp_path)  # results/<name> is relative to the working directory
    path = _tiny_config(tmp_path, filename, name=None)
    result = runner.invoke(app, ["run", str(path), "-q"])
    assert result.exit_code == 2
    assert f"{path}: name: no `name` given" in one_error_line(result)


def test_dot_dot_name_with_force_wipes_nothing(tmp_path, monkeypatch):
    # name = ".." made results/<name> the working directory itself.
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results" / "other").mkdir(parents=True)
    (tmp_path / "results" / "other" / "summary.csv").write_text("keep")
    for name in (".", ".."):
        path = _tiny_config(tmp_path, name=name)
        result = runner.invoke(app, ["run", str(path), "--force", "-q"])
        assert result.exit_code == 2
        assert "name: must be a file or folder name" in one_error_line(result)
    assert (tmp_path / "results" / "other" / "summary.csv").read_text() == "keep"
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == ["other"]


def test_safe_names_still_accepted():
    data = tiny()
    data["name"] = "a.b-c_1"
    data["scenarios"][0]["name"] = "line.v2"
    data["methods"][0]["label"] = "pinv:fast.1"
    assert parse_config(data, "c.toml").name == "a.b-c_1"
