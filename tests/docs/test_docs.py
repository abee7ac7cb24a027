"""The README and the docs against the code: the README's commands table lists every command
with exactly its options, docs/performance.md's bench table has the columns `bench` prints,
the docs' usage lines name exactly each command's options, the generated blocks (compare's
output in the README and docs/paper.md, the qpbenchmark tables of docs/export.md) are the
ones their generators give on the committed results, the README stays a front page
(≤ 200 lines), and every relative link of the README and the docs resolves (the columns
table, the criteria table and the documented schema are checked here too; the Python blocks
are run by `test_doc_examples`)."""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path
from urllib.parse import unquote

import pytest
from typer.main import get_command
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.docgen import criteria as criteria_table
from torqueopt_cli.docgen import qpbench
from torqueopt_cli.docgen import schema as schema_doc
from torqueopt_cli.runner.bench import TABLE_COLUMNS

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text(encoding="utf-8")
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
GROUP = get_command(app)
COMMANDS = sorted(GROUP.commands)  # type: ignore[attr-defined]
#: The most lines the README may have: a front page, the rest in docs/.
README_LINES = 200


def cells(row: str) -> list[str]:
    """The cells of a Markdown table row (``\\|`` is a pipe inside a cell)."""
    return [c.strip() for c in re.split(r"(?<!\\)\|", row.strip())[1:-1]]


def section(title: str, text: str = README) -> str:
    return text.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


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
    page = (ROOT / "docs" / "performance.md").read_text(encoding="utf-8")
    perf = section("Cost per step: `torqueopt bench`", page)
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


def test_the_readme_is_a_front_page():
    lines = README.count("\n")
    assert lines <= README_LINES, f"README.md has {lines} lines (at most {README_LINES})"


def test_only_the_tested_pages_have_python_blocks():
    """The pages whose Python blocks `test_doc_examples` runs are the only ones that have any."""
    having = {p.relative_to(ROOT).as_posix() for p in PAGES
              if re.search(r"^```python\n", p.read_text(encoding="utf-8"), re.M)}  # fmt: skip
    assert having <= {"README.md", "docs/api.md", "docs/plugins.md"}, having


def anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces → -."""
    text = re.sub(r"[`*_]", lambda m: "_" if m[0] == "_" else "", heading.strip().lower())
    kept = "".join(c for c in text if c in " -_" or unicodedata.category(c)[0] in "LN")
    return kept.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", page.read_text(encoding="utf-8"), flags=re.S | re.M)
    return {anchor(h) for h in re.findall(r"^#{1,6} (.+)$", text, re.M)}


def relative_links(page: Path) -> list[str]:
    """The relative targets of a page's Markdown links and images (code left out)."""
    text = re.sub(r"^```.*?^```", "", page.read_text(encoding="utf-8"), flags=re.S | re.M)
    text = re.sub(r"`[^`\n]*`", "", text)
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    return [t for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:", t)]


def test_anchor_is_githubs():
    assert anchor("HiGHS's starting point (an upstream defect)") == (
        "highss-starting-point-an-upstream-defect"
    )
    assert anchor("Cost per step: `torqueopt bench`") == "cost-per-step-torqueopt-bench"
    assert anchor("summary.csv") == "summarycsv"


@pytest.mark.parametrize("page", PAGES, ids=[p.relative_to(ROOT).as_posix() for p in PAGES])
def test_every_relative_link_resolves(page):
    """Each relative link names an existing file or folder, and a #fragment into a
    Markdown page one of its headings."""
    broken = []
    for target in relative_links(page):
        path, _, fragment = unquote(target).partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            broken.append(target)
        elif fragment and file.suffix == ".md" and fragment not in anchors(file):
            broken.append(target)
    assert not broken, f"{page.name}: {broken}"


def generated(page: Path, marker: str) -> str:
    """The text between the two `marker` lines of a page."""
    parts = page.read_text(encoding="utf-8").split(f"{marker}\n")
    assert len(parts) == 3, f"{page.name}: not one pair of {marker} lines"
    return parts[1]


@pytest.fixture(scope="module")
def paper_comparison() -> str:
    """`torqueopt compare results/paper --metrics torque_cost` on the committed results."""
    args = ["compare", str(ROOT / "results" / "paper"), "--metrics", "torque_cost"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return result.stdout


def test_the_readmes_example_is_compares_output(paper_comparison):
    shown = generated(ROOT / "README.md", "<!-- compare-example -->").strip("\n")
    assert shown.startswith("*Aggregates per method") and shown.count("\n| ") >= 12
    assert shown in paper_comparison


def test_the_paper_pages_comparison_is_compares_output(paper_comparison):
    shown = generated(ROOT / "docs" / "paper.md", "<!-- compare-paper -->")
    assert shown.strip("\n") == paper_comparison.strip("\n")


def test_the_export_pages_tables_are_the_generated_ones(tmp_path):
    """docs/export.md's qpbenchmark block is what `docgen.qpbench` makes of the committed
    export, qpbenchmark results and paper results, and ``--into`` writes it there."""
    pytest.importorskip("qpbenchmark")
    page = ROOT / "docs" / "export.md"
    inputs = [str(ROOT / "results" / p) for p in ("qpbench/steps", "qpbench/results.csv", "paper")]
    block = qpbench.tables(*map(Path, inputs[:2]), [Path(inputs[2])])
    shown = generated(page, qpbench.MARKER)
    assert shown == block  # regenerate: the command quoted on docs/export.md
    copy = tmp_path / "export.md"
    copy.write_text(page.read_text(encoding="utf-8").replace(shown, "stale\n"), encoding="utf-8")
    qpbench.main([*inputs, "--into", str(copy)])
    assert copy.read_text(encoding="utf-8") == page.read_text(encoding="utf-8")


def test_the_docs_criteria_table_is_the_one_generated_from_the_committed_results(tmp_path):
    results = [ROOT / "results" / "criteria" / t for t in ("circle_10cm", "circle_20cm")]
    docs = (ROOT / "docs" / "criteria.md").read_text(encoding="utf-8")
    shown = docs.split(criteria_table.MARKER)[1].strip("\n")
    assert shown == criteria_table.table(results).strip("\n")
    copy = tmp_path / "criteria.md"
    copy.write_text(docs.replace(shown, "stale"), encoding="utf-8")
    criteria_table.main([*map(str, results), "--into", str(copy)])
    assert copy.read_text(encoding="utf-8") == docs
    assert criteria_table.MARKER not in (ROOT / "README.md").read_text(encoding="utf-8")


def test_the_documented_schema_is_the_declared_one():
    text = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
    assert schema_doc.check(text) == [], (
        "run: python -m torqueopt_cli.docgen.schema docs/results.md"
    )
    assert schema_doc.rewrite(text) == text


def test_results_doc_columns_table_is_the_declared_one():
    from pathlib import Path

    from torqueopt_cli.store.columns import columns_markdown

    page = Path(__file__).resolve().parents[2] / "docs" / "results.md"
    doc = page.read_text(encoding="utf-8")
    assert columns_markdown() in doc  # regenerate: python -m torqueopt_cli.docgen.schema
