"""The command line's own text (`cli/help.py`): --help of every command, usage lines, flags,
--version."""

from __future__ import annotations

import importlib.metadata
import re

import pytest
from conftest import one_error_line, runner
from typer.main import get_command

from torqueopt_cli.cli import app

COMMANDS = sorted(get_command(app).commands)  # type: ignore[attr-defined]


def _help(*command: str) -> str:
    result = runner.invoke(app, [*command, "--help"], prog_name="torqueopt", env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    return result.stdout


@pytest.mark.parametrize("command", [[], *([c] for c in COMMANDS)], ids=["root", *COMMANDS])
def test_help_names_values_as_a_cli_does(command):
    text = _help(*command)
    # No Python type label (typer's own: <bool>, <list[Path]>, <int range>, {configs}, …).
    for leak in (
        "<bool",
        "list[",
        "{",
        "<int",
        "<float",
        "<str",
        "<path",
        "<Path",
        "range>",
        "<enum",
    ):
        assert leak not in text, (leak, text)
    flags = re.findall(r"(--[a-z0-9-]+)\s+(\S+)", text)
    assert ("--help", "Show") in flags  # a flag: its help follows its name


def test_flags_have_no_metavar_and_values_have_readable_ones():
    text = _help("run")
    assert re.search(r"--force\s+Replace OUT", text), text
    assert re.search(r"--no-timeseries\s+Do not write", text), text
    assert re.search(r"--jobs\s+-j\s+N\b", text) and re.search(r"--out\s+-o\s+DIR\b", text)
    assert re.search(r"Usage: torqueopt run \[OPTIONS\] CONFIG\.\.\.", text), text
    assert "CONFIG..." in text.split("Usage:")[1].split("Options")[0]
    assert re.search(r"Usage: torqueopt bench \[OPTIONS\] \[CONFIG\]", _help("bench"))
    assert re.search(r"Usage: torqueopt compare \[OPTIONS\] RESULTS\.\.\.", _help("compare"))
    assert "[markdown|latex|csv]" in _help("compare")


def test_a_dynamic_default_is_said_once_without_a_static_value():
    text = _help("reproduce")
    jobs = text[text.index("--jobs") :].split("--help")[0]
    assert "the CPU count" in jobs and "[default:" not in jobs, jobs
    assert "[default: results/paper]" in text  # a static default is still shown, once
    assert text.count("[default:") == 1


def test_a_flag_is_given_bare_and_a_value_for_it_is_a_usage_error(tmp_path):
    missing = str(tmp_path / "none.toml")
    result = runner.invoke(app, ["run", "--force", "-q", "-o", str(tmp_path / "o"), missing])
    one_error_line(result, "does not exist")  # --force parsed; the config is what is wrong
    result = runner.invoke(app, ["run", "--force=true", missing])
    assert result.exit_code == 2
    assert "'--force' does not take a value" in result.output
    result = runner.invoke(app, ["run"])
    assert result.exit_code == 2 and "Missing argument 'CONFIG...'" in result.output


def test_version_is_the_installed_distributions():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0, result.output
    assert result.stdout == f"torqueopt {importlib.metadata.version('torqueopt')}\n"
    assert "--version" in _help()
