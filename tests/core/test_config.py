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
from torqueopt_cli.core.loading import load_config, parse_config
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

    from torqueopt_cli.core.loading import load_config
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


def _with_scenario(data: dict, **tables) -> dict:
    """`data` with its first scenario given `tables` (e.g. ``plant={...}``)."""
    data = copy.deepcopy(data)
    data["scenarios"][0].update(tables)
    return data


@pytest.mark.parametrize(
    ("top", "scenario", "at"),
    [
        (None, {"payload_mass": 2.0}, "scenarios[0].plant.payload_mass"),
        ({"friction": 0.5}, None, "plant.friction"),
        ({"noise_q": 1e-4}, {"seed": 3}, "scenarios[0].plant.seed"),
        # a top-level `enabled = false` says nothing of the scenario's own payload
        ({"enabled": False}, {"payload_mass": 2.0}, "scenarios[0].plant.payload_mass"),
    ],
)
def test_a_plant_setting_without_enabled_is_refused(tmp_path, top, scenario, at):
    """docs/limits.md showed ``plant = { payload_mass = 2.0 }``: accepted, and the run had no
    plant (bit for bit the run without one). Now a one-line error naming the key."""
    data = tiny(plant=top)
    if scenario is not None:
        data = _with_scenario(data, plant=scenario)
    result = runner.invoke(app, ["validate", str(_write(tmp_path, data))])
    one_error_line(result, at, "without `enabled = true`", "add `enabled = true`")


@pytest.mark.parametrize(
    ("top", "scenario"),
    [
        ({"enabled": True}, {"payload_mass": 2.0}),  # enabled at the top, set per scenario
        (None, {"enabled": True, "payload_mass": 2.0}),
        ({"payload_mass": 2.0}, {"enabled": True}),
        ({"enabled": True, "payload_mass": 2.0}, {"enabled": False}),  # off on purpose
        ({"enabled": False, "payload_mass": 2.0}, None),
    ],
)
def test_a_plant_setting_with_enabled_written_is_accepted(top, scenario):
    data = tiny(plant=top)
    if scenario is not None:
        data = _with_scenario(data, plant=scenario)
    (sc,) = parse_config(data, "t").scenarios
    assert sc.plant.payload_mass == 2.0
    assert sc.plant.enabled == {**(top or {}), **(scenario or {})}["enabled"]


@pytest.mark.parametrize(
    ("top", "scenario", "fragments"),
    [
        ({"name": "torque", "lambda1": 2.0}, None,
         ("criterion.lambda1", "criterion 'torque' does not use lambda1", "'repetitive'")),
        (None, {"torque_ranges": [1.0] * 6},
         ("scenarios[0].criterion.torque_ranges", "criterion 'paper' does not use")),
        ({"name": "repetitive", "lambda1": 2.0}, {"k": 3.0},
         ("scenarios[0].criterion.k", "criterion 'repetitive' does not use k", "'damped'")),
        ({"k": 2.0}, {"name": "damped"}, ("scenarios[0].criterion.k",)),  # override's name
    ],
)  # fmt: skip
def test_a_criterion_key_the_criterion_does_not_use_is_refused(tmp_path, top, scenario,
                                                               fragments):  # fmt: skip
    data = tiny(criterion=top)
    if scenario is not None:
        data = _with_scenario(data, criterion=scenario)
    if fragments == ("scenarios[0].criterion.k",):  # k in the top table, used by the override
        (sc,) = parse_config(data, "t").scenarios
        assert (sc.criterion.name, sc.criterion.k) == ("damped", 2.0)
        data["criterion"] = {"name": "paper", "k": 2.0}  # read by nothing: refused
        data["scenarios"][0].pop("criterion")
        fragments = ("criterion.k", "criterion 'paper' does not use k")
    result = runner.invoke(app, ["validate", str(_write(tmp_path, data))])
    one_error_line(result, *fragments)


def test_criterion_keys_at_their_defaults_and_resolved_configs_are_accepted():
    """A key at its default is accepted: the resolved config (config.toml, a sweep's cases)
    spells every key out, and must load again; a scenario naming another criterion leaves
    the top-level keys to the scenarios that keep the top-level one."""
    data = tiny(criterion={"name": "repetitive", "lambda1": 2.0})
    data["scenarios"].append({**copy.deepcopy(data["scenarios"][0]), "name": "other",
                              "criterion": {"name": "torque"}})  # fmt: skip
    loaded = parse_config(data, "t")
    assert [s.criterion.name for s in loaded.scenarios] == ["repetitive", "torque"]
    assert loaded.scenarios[1].criterion.lambda1 == 1.0  # not inherited: torque's are its own
    again = parse_config(loaded.resolved(), "config.toml")
    assert [s.criterion for s in again.scenarios] == [s.criterion for s in loaded.scenarios]
    parse_config(tiny(criterion={"name": "torque", "lambda1": 1.0, "k": 1.0}), "t")


@pytest.mark.parametrize(
    ("inertia", "ok"),
    [([0.0, 0.0, 0.0], True), ([0.2, 0.1, 0.1], True), ([0.1, 0.2, 0.3], True),
     ([1.0, 0.1, 0.1], False), ([0.1, 0.1, 0.3], False), ([0.0, 0.0, 1e-3], False)],
)  # fmt: skip
def test_a_payload_inertia_must_meet_the_triangle_inequality(tmp_path, inertia, ok):
    data = tiny(plant={"enabled": True, "payload_mass": 1.0, "payload_inertia": inertia})
    result = runner.invoke(app, ["validate", str(_write(tmp_path, data))])
    if ok:
        assert result.exit_code == 0, result.output
    else:
        one_error_line(result, "plant.payload_inertia", "exceeds the sum of the other two")
    # the same per scenario
    data = _with_scenario(tiny(plant={"enabled": True}), plant={"payload_inertia": inertia})
    result = runner.invoke(app, ["validate", str(_write(tmp_path, data))])
    assert (result.exit_code == 0) == ok, result.output


def test_velocity_gain_times_dt_above_one_is_refused(tmp_path):
    """κ·dt > 1 breaks the velocity law's exactness (docs/limits.md): refused when enforced."""
    vel = {"enabled": True, "max": [1.0] * 6, "kappa": 30.0}  # TINY's dt = 0.05 s: κ·dt = 1.5
    result = runner.invoke(app, ["validate", str(_write(tmp_path, tiny(velocity_limits=vel)))])
    one_error_line(result, "scenarios[0].velocity_limits.kappa", "κ·dt", "= 1.5 > 1", "20 1/s")
    parse_config(tiny(velocity_limits={**vel, "kappa": 20.0}), "t")  # κ·dt = 1: exact
    # the viability law does not use κ (its velocity bound is (±θ̇max − θ̇)/dt): not refused
    viable = tiny(velocity_limits=vel, joint_limits={"law": "viability"},
                  acceleration_limits={"max": [10.0] * 6})  # fmt: skip
    assert parse_config(viable, "t").scenarios[0].velocity_limits.kappa == 30.0
    parse_config(tiny(velocity_limits={**vel, "enabled": False}), "t")  # not enforced
    # the scenario's dt counts
    data = _with_scenario(tiny(velocity_limits=vel), simulation={"dt": 0.01})
    parse_config(data, "t")
