"""The Python blocks of README.md, docs/api.md and docs/plugins.md run, and the plug-in
tutorial's package registers and runs."""

from __future__ import annotations

import contextlib
import importlib.metadata
import io
import re
import shutil
import tomllib
from pathlib import Path

import pandas as pd
import pytest
from conftest import cli, one_error_line

from torqueopt_cli import methods as registry
from torqueopt_cli.cli import app

pytestmark = pytest.mark.usefixtures("clean_registry")


ROOT = Path(__file__).resolve().parents[2]


def code_blocks(path: Path, lang: str) -> list[str]:
    """The fenced ```lang blocks of a Markdown file, in order."""
    text = path.read_text(encoding="utf-8")
    return re.findall(rf"^```{lang}\n(.*?)^```", text, re.S | re.M)


def printed_outputs(path: Path) -> dict[str, str]:
    """Python block → the ```text block right after it (what the page says it prints)."""
    text = path.read_text(encoding="utf-8")
    # A block's body never holds a fence: a python block without output must not swallow
    # the next one (whose output then went unchecked).
    body = r"((?:(?!^```).)*?)"
    return dict(re.findall(rf"^```python\n{body}^```\n\n```text\n(.*?)^```", text, re.S | re.M))


def lines(text: str) -> list[str]:
    # The machine line compare ends with ("Measured on CPU: …") differs per machine: the
    # page's outputs leave it out.
    kept = [line.rstrip() for line in text.strip().splitlines()]
    return "\n".join(k for k in kept if not k.startswith("Measured on ")).strip().splitlines()


def run_blocks(doc: str, tmp_path: Path, monkeypatch) -> dict:
    """Every Python block of `doc`, in order in one namespace, in a fresh folder with a
    copy of ``configs/``; a block followed by a ```text block must print that text (so
    the page's outputs cannot go stale either). Returns the namespace."""
    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "docs"}
    shown = printed_outputs(ROOT / doc)
    for i, block in enumerate(code_blocks(ROOT / doc, "python")):
        buffer = io.StringIO()
        with contextlib.redirect_stdout(buffer):
            exec(compile(block, f"{doc}, python block {i + 1}", "exec"), namespace)
        if block in shown:
            assert lines(buffer.getvalue()) == lines(shown[block]), f"{doc}, python block {i + 1}"
    return namespace


def test_printed_outputs_pairs_each_block_with_its_own_output(tmp_path):
    """A python block without a text block, then one with: the second's output is found
    (it was keyed by both blocks and the fences between, so docs/api.md's ConfigError
    block was never compared with what it prints)."""
    page = tmp_path / "page.md"
    page.write_text("```python\na = 1\n```\n\nText.\n\n```python\nprint(a)\n```\n\n"
                    "```text\n1\n```\n")  # fmt: skip
    assert printed_outputs(page) == {"print(a)\n": "1\n"}
    blocks = code_blocks(ROOT / "docs/api.md", "python")
    shown = printed_outputs(ROOT / "docs/api.md")
    assert all(key in blocks for key in shown)


def test_every_python_block_of_docs_api_runs(tmp_path, monkeypatch):
    namespace = run_blocks("docs/api.md", tmp_path, monkeypatch)
    assert (tmp_path / "results" / "circle_short" / "summary.csv").is_file()
    assert namespace["mine"].ok and "min_acceleration" in namespace["table"]


def test_the_readmes_python_example_runs(tmp_path, monkeypatch):
    namespace = run_blocks("README.md", tmp_path, monkeypatch)
    assert namespace["results"].ok and namespace["one"].status == "ok"


def test_the_plugin_tutorial_package_registers_and_runs_through_the_cli(tmp_path, monkeypatch):
    """docs/plugins.md: its files written, its entry point loaded, its config run by the CLI."""
    doc = ROOT / "docs" / "plugins.md"
    files = {}
    for block in code_blocks(doc, "toml") + code_blocks(doc, "python"):
        first, _, body = block.partition("\n")
        if re.fullmatch(r"# [\w./-]+\.(toml|py)", first):
            files[first[2:]] = body
    assert set(files) == {"torqueopt-minacc/pyproject.toml", "minacc.toml",
                          "torqueopt-minacc/src/torqueopt_minacc/__init__.py"}  # fmt: skip
    for name, body in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(body)
    project = tomllib.loads(files["torqueopt-minacc/pyproject.toml"])
    declared = project["project"]["entry-points"]["torqueopt.methods"]
    # What `pip install` would do: the package importable, its entry point installed.
    monkeypatch.syspath_prepend(str(tmp_path / "torqueopt-minacc" / "src"))
    eps = [importlib.metadata.EntryPoint(n, v, "torqueopt.methods") for n, v in declared.items()]
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group=None: eps if group else [])
    registry._load_entry_points()
    assert registry.PLUGIN_NOTES == [] and "min_acceleration" in registry.METHODS
    monkeypatch.chdir(tmp_path)
    listed = cli.invoke(app, ["list"])
    assert listed.exit_code == 0, listed.output
    row = next(line for line in listed.stdout.splitlines() if "min_acceleration" in line)
    assert "plug-in (entry point 'min_acceleration':" in row  # the table wraps the rest
    origin = "plug-in (entry point 'min_acceleration': torqueopt_minacc:MinimumAcceleration)"
    assert registry.method_origin("min_acceleration") == origin
    result = cli.invoke(app, ["run", "minacc.toml", "--out", "results/minacc", "-q"])
    assert result.exit_code == 0, result.output
    summary = pd.read_csv(tmp_path / "results" / "minacc" / "summary.csv")
    assert list(summary["method"]) == ["pseudoinverse", "min_acceleration"]
    assert set(summary["status"]) == {"ok"}
    assert (summary["max_position_error_m"] < 1e-4).all()  # it does the task
    # The error the page quotes for a bad setting.
    bad = files["minacc.toml"].replace("damping = 0.0", "damping = -1")
    (tmp_path / "minacc.toml").write_text(bad)
    refused = cli.invoke(app, ["validate", "minacc.toml"])
    one_error_line(refused, "minacc.toml: methods[1].damping: input should be greater than or "
                   "equal to 0 (got -1)")  # fmt: skip
    assert "methods[1].damping: input should be greater than or equal" in doc.read_text()
