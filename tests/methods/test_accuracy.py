"""The accuracy profiles (`methods/accuracy.py`): their solver options and tolerances."""

from __future__ import annotations

import pytest
import tomli_w
from conftest import QP_METHODS, one_error_line, runner, tiny

from torqueopt_cli.cli import app
from torqueopt_cli.methods import METHODS
from torqueopt_cli.methods.accuracy import PROFILES, TOLERANCES, eps_options
from torqueopt_cli.methods.qp import DEFAULT_OPTIONS, ROW_OPTIONS, QPSettings


def _write(tmp_path, data):
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.parametrize("name", QP_METHODS)
def test_profiles_map_to_qpbenchmarks_options(name):
    backend = name.split(":", 1)[1]
    cls = METHODS[name]
    default = cls.resolved_settings(QPSettings())["solver_options"]
    assert default == DEFAULT_OPTIONS.get(backend, {})  # default: today's options
    for profile in ("low_accuracy", "mid_accuracy", "high_accuracy"):
        options = cls.resolved_settings(QPSettings(accuracy=profile))["solver_options"]
        eps = TOLERANCES[profile].eps
        for key, value in eps_options(backend, eps).items():
            assert options[key] == value, (backend, profile, key)
        method = cls(QPSettings(accuracy=profile))
        method.reset(6, 3)
        for key in ("max_iter", "qp_iteration_limit"):
            if key in ROW_OPTIONS.get(backend, {}):  # the row steps' limits stay
                assert method._row_options[key] == ROW_OPTIONS[backend][key]
    if backend == "proxqp":
        high = cls.resolved_settings(QPSettings(accuracy="high_accuracy"))["solver_options"]
        assert high["eps_abs"] == 1e-9 and high["eps_rel"] == 0.0 and high["check_duality_gap"]
    given = cls.resolved_settings(QPSettings(accuracy="low_accuracy", solver_options={"x": 1}))
    assert given["solver_options"]["x"] == 1  # the user's options win


def test_network_tol_follows_the_profile_unless_given():
    from torqueopt_cli.methods.dual_network_discrete import DiscreteDualNetworkSettings

    Settings = METHODS["dual_network"].Settings
    assert Settings().tol == Settings(accuracy="default").tol == 1e-12
    assert Settings(accuracy="low_accuracy").tol == 1e-6
    assert Settings(accuracy="low_accuracy", tol=1e-4).tol == 1e-4
    assert DiscreteDualNetworkSettings(accuracy="mid_accuracy").tol == 1e-6


def test_unknown_profile_is_one_line_naming_the_field_and_choices(tmp_path):
    cfg = _write(tmp_path, tiny(methods=[{"name": "qp:*", "accuracy": "ultra"}]))
    result = runner.invoke(app, ["validate", str(cfg)])
    one_error_line(result, "methods[0].accuracy", *PROFILES)
