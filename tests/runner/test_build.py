"""Building a config's methods (`runner/build.py`): what a row's settings and looks may be."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import LOOKS_BASE, _write, invoke, one_error_line, runner, tiny

from torqueopt_cli import api
from torqueopt_cli.cli import app
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse

pytestmark = pytest.mark.usefixtures("clean_registry")


@pytest.mark.parametrize(("settings", "fragment"), [
    ({"x": None}, "(TypeError: Object of type 'NoneType' is not TOML serializable)"),
    ({"x": np.arange(3)}, "(TypeError: Object of type 'ndarray' is not TOML serializable)"),
    ({"x": {"y": [1.0, float("nan")]}}, "x.y.1 = nan, which a config cannot hold"),
])  # fmt: skip
def test_settings_config_toml_cannot_hold_are_said_at_validation(settings, fragment):
    # They failed when config.toml was written: an internal error (CLI), a raw TypeError
    # (API); a NaN was written as `nan`, which a rerun from config.toml refused.
    cls = type("Unwritable", (InertiaWeightedPseudoinverse,), {
        "name": "unwritable", "resolved_settings": classmethod(lambda c, s: settings)})  # fmt: skip
    api.register_method(cls)
    with pytest.raises(ConfigError) as info:
        _ = api.load_config(tiny(methods=[{"name": "unwritable"}])).plan
    assert str(info.value) == "<dict>: methods[0]: Unwritable.resolved_settings gave " + (
        fragment if "nan" in fragment else f"settings config.toml cannot hold {fragment}"
    )


def test_a_label_may_not_be_another_methods_name(tmp_path):
    data = tiny(methods=[{"name": "null_space", "label": "pseudoinverse"}])
    line = one_error_line(runner.invoke(app, ["validate", str(_write(tmp_path, data))]))
    assert "methods[0].label" in line and "another method" in line
    data = tiny(methods=[{"name": "null_space", "label": "null_space"}])  # its own: fine
    assert runner.invoke(app, ["validate", str(_write(tmp_path, data))]).exit_code == 0


@pytest.mark.parametrize(
    ("methods", "fragments"),
    [
        ('[[methods]]\nname = "qp:*"\ncolor = "red"\n', ["methods[0].color", "qp:*"]),
        (
            '[[methods]]\nname = "pseudoinverse"\ndisplay_label = "X"\n'
            '[[methods]]\nname = "null_space"\ndisplay_label = "X"\n',
            ["methods[1].display_label", "'X'", "pseudoinverse", "null_space"],
        ),
    ],
)
def test_colours_and_labels_that_cannot_tell_rows_apart_are_refused(tmp_path, methods,
                                                                    fragments):  # fmt: skip
    path = tmp_path / "bad.toml"
    path.write_text(LOOKS_BASE + methods, encoding="utf-8")
    one_error_line(invoke("validate", path), "bad.toml", *fragments)
