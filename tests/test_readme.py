"""The README's reference tables against the code's declarations: the commands table lists
every command with exactly its options, and the bench table has the columns `bench` prints
(the columns table: `test_simulation.test_readme_columns_table_is_the_declared_one`)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.main import get_command

from torqueopt_cli.cli import app
from torqueopt_cli.runner.bench import TABLE_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
GROUP = get_command(app)
COMMANDS = sorted(GROUP.commands)  # type: ignore[attr-defined]


def cells(row: str) -> list[str]:
    """The cells of a Markdown table row (``\\|`` is a pipe inside a cell)."""
    return [c.strip() for c in re.split(r"(?<!\\)\|", row.strip())[1:-1]]


def section(title: str) -> str:
    return README.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def command_rows() -> dict[str, str]:
    """Command name → the first cell of its row in the README's Commands table."""
    rows = {}
    for line in section("Commands").splitlines():
        if line.startswith("| `torqueopt "):
            first = cells(line)[0]
            name = first.strip("`").split()[1]
            assert name not in rows, f"two README rows for {name}"
            rows[name] = first
    return rows


def named_options(cell: str) -> set[str]:
    """The ``--long`` and ``-s`` options a README cell names."""
    return set(re.findall(r"(?<![\w-])(--[a-z][\w-]*|-[a-zA-Z])(?![\w-])", cell))


def test_every_command_has_a_row_and_every_row_a_command():
    rows = command_rows()
    assert set(rows) == {*COMMANDS, "--version"}
    assert "--version" in {o for p in GROUP.params for o in p.opts}


@pytest.mark.parametrize("name", COMMANDS)
def test_a_commands_row_names_exactly_its_options(name):
    command = GROUP.commands[name]  # type: ignore[attr-defined]
    options = [p for p in command.params if p.param_type_name == "option" and p.name != "help"]
    shown = named_options(command_rows()[name])
    missing = [p.opts[0] for p in options if not shown & {*p.opts, *p.secondary_opts}]
    assert not missing, f"README row of {name} lacks {missing}"
    known = {o for p in options for o in (*p.opts, *p.secondary_opts)}
    assert shown <= known, f"README row of {name} names {sorted(shown - known)}, not options"


def test_the_bench_table_has_the_columns_bench_prints():
    perf = section("Performance")
    header = next(line for line in perf.splitlines() if line.startswith("| method |"))
    assert tuple(cells(header)) == TABLE_COLUMNS


def usage_blocks() -> list[tuple[str, str, str]]:
    """(page, command, its usage text) of the docs' ```text usage blocks."""
    found = []
    for page in sorted((ROOT / "docs").glob("*.md")):
        text = page.read_text(encoding="utf-8")
        for block in re.findall(r"^```text\n(.*?)^```", text, re.S | re.M):
            # A usage is a line "torqueopt NAME …" and the indented lines that continue it.
            for usage in re.findall(r"^torqueopt [a-z-]+ .*(?:\n +.*)*", block, re.M):
                found.append((page.name, usage.split()[1], usage))
    return found


@pytest.mark.parametrize(("page", "name", "usage"), usage_blocks(),
                         ids=[f"{p}:{n}" for p, n, _ in usage_blocks()])  # fmt: skip
def test_the_docs_usage_lines_name_exactly_the_options(page, name, usage):
    command = GROUP.commands[name]  # type: ignore[attr-defined]
    options = [p for p in command.params if p.param_type_name == "option" and p.name != "help"]
    shown = named_options(usage)
    missing = [p.opts[0] for p in options if not shown & {*p.opts, *p.secondary_opts}]
    assert not missing, f"{page}: the usage of {name} lacks {missing}"
    known = {o for p in options for o in (*p.opts, *p.secondary_opts)}
    assert shown <= known, f"{page}: the usage of {name} names {sorted(shown - known)}"
