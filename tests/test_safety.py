"""Results are never lost, and nothing is deleted that torqueopt did not write.

Every destructive case runs inside the test's tmp_path (the working directory and
$HOME are moved there where the case needs them).
"""

from __future__ import annotations

import copy

import pytest
import tomli_w
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.config import parse_config
from torqueopt_cli.exceptions import ConfigError

runner = CliRunner()

TINY = {
    "name": "tiny",
    "simulation": {"dt": 0.05, "duration": 0.1},
    "scenarios": [{"name": "line", "trajectory": {"kind": "line", "length": 0.01}}],
    "methods": [{"name": "pseudoinverse"}],
}


def _config(tmp_path, filename="tiny.toml", **changes):
    data = copy.deepcopy(TINY)
    data.update(changes)
    data = {k: v for k, v in data.items() if v is not None}
    path = tmp_path / filename
    path.write_text(tomli_w.dumps(data))
    return path


def _one_error_line(result) -> str:
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert "Traceback" not in result.output
    return lines[0]


# --------------------------------------------------------------------------- names


UNSAFE = [".", "..", ".hidden", "a/b", "a\\b", "a\0b", ""]


@pytest.mark.parametrize("value", UNSAFE)
@pytest.mark.parametrize("field", ["name", "scenario", "label"])
def test_names_must_be_one_safe_path_component(field, value):
    data = copy.deepcopy(TINY)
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
    path = _config(tmp_path, filename, name=None)
    result = runner.invoke(app, ["run", str(path), "-q"])
    assert result.exit_code == 2
    assert f"{path}: name: no `name` given" in _one_error_line(result)


def test_dot_dot_name_with_force_wipes_nothing(tmp_path, monkeypatch):
    # name = ".." made results/<name> the working directory itself.
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results" / "other").mkdir(parents=True)
    (tmp_path / "results" / "other" / "summary.csv").write_text("keep")
    for name in (".", ".."):
        path = _config(tmp_path, name=name)
        result = runner.invoke(app, ["run", str(path), "--force", "-q"])
        assert result.exit_code == 2
        assert "name: must be a file or folder name" in _one_error_line(result)
    assert (tmp_path / "results" / "other" / "summary.csv").read_text() == "keep"
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == ["other"]


def test_safe_names_still_accepted():
    data = copy.deepcopy(TINY)
    data["name"] = "a.b-c_1"
    data["scenarios"][0]["name"] = "line.v2"
    data["methods"][0]["label"] = "pinv:fast.1"
    assert parse_config(data, "c.toml").name == "a.b-c_1"
