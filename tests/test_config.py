"""Config parsing: defaults and per-scenario overrides, names, digests, one-line errors."""

from __future__ import annotations

import copy

import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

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

    root = Path(__file__).resolve().parents[1] / "configs"
    paths = sorted(p for p in root.rglob("*.toml") if "sweeps" not in p.parts)
    assert len(paths) >= 10 and any("limits" in p.parts for p in paths)
    for path in paths:
        plan = make_plan(load_config(path))
        assert plan.methods and plan.loaded.scenarios, path
