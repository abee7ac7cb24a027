"""The tables `torqueopt run` prints (`cli/summary.py`)."""

from __future__ import annotations

import tomli_w
from conftest import LABEL, run, runner

from torqueopt_cli.cli import app
from torqueopt_cli.core.loading import read_toml


def whole_labels(lines: list[str]) -> int:
    """How many times `LABEL` is spelt by the first cells of consecutive lines."""
    firsts = [line.split()[0] if line.strip() else "" for line in lines]
    found = 0
    for i, first in enumerate(firsts):
        name = first
        j = i + 1
        while LABEL.startswith(name) and name != LABEL and j < len(firsts):
            name += firsts[j]
            j += 1
        found += name == LABEL and (i == 0 or not LABEL.startswith(firsts[i - 1] + first))
    return found


def test_summary_fits_100_columns_and_names_every_method_whole(tmp_path):
    result, out = run(tmp_path)
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert max(len(line) for line in lines) <= 100, result.stdout
    assert "torqueopt summary: line_with_a_long_name" in result.stdout
    assert "torqueopt summary: tight" in result.stdout
    # Each method's row starts with its name, once per scenario (a long label folded onto
    # a second line, never cut).
    for method in ("qp:daqp", "null_space"):
        rows = [line for line in lines if line.split()[:1] == [method]]
        assert len(rows) == 2, (method, result.stdout)
    assert whole_labels(lines) == 2, result.stdout
    assert any("infeasible" in line for line in lines)  # the tight limits: the QP stops
    wide, _ = run(tmp_path / "wide", columns="200")
    assert "compiled" in wide.stdout and "loop" in wide.stdout  # room for the loop column


def test_the_longest_built_in_name_stays_whole_at_100_columns(tmp_path):
    """The paper's line config's methods (simplified_dual_network is the longest name) at
    100 columns: every name on one line, the status column kept."""
    raw = read_toml("configs/paper/line_limits.toml")
    raw["simulation"]["duration"] = 0.02
    names = [m.get("label") or m["name"] for m in raw["methods"]]
    cfg = tmp_path / "line.toml"
    cfg.write_text(tomli_w.dumps(raw))
    result = runner.invoke(app, ["run", str(cfg), "-o", str(tmp_path / "r")],
                           env={"COLUMNS": "100"})  # fmt: skip
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert max(len(line) for line in lines) <= 100, result.stdout
    firsts = [line.split()[:2] for line in lines if line.strip()]
    for name in [n for n in names if n != "qp:*"]:
        assert [name, "ok"] in firsts, (name, result.stdout)


def test_labels_fold_after_separators():
    from torqueopt_cli.cli.summary import fold_label

    assert fold_label("simplified_dual_network", 21) == ["simplified_dual_", "network"]
    assert fold_label("qp:proxqp", 12) == ["qp:proxqp"]
    assert fold_label("dual_network[c=1e-06,tol=1e-12]", 14) == [
        "dual_",
        "network[c=1e-",
        "06,tol=1e-12]",
    ]
    assert fold_label("a" * 30, 12) == ["a" * 12, "a" * 12, "a" * 6]
    for label, width in [("x_" * 20, 7), ("qp:daqp[api=qpsolvers]", 9)]:
        parts = fold_label(label, width)
        assert "".join(parts) == label and max(map(len, parts)) <= width


def test_at_80_columns_metrics_give_way_not_the_status(tmp_path):
    result, _ = run(tmp_path, columns="80")
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert max(len(line) for line in lines) <= 80, result.stdout
    assert any("infeasible" in line for line in lines), result.stdout  # the status is kept
    assert sum(line.split()[:1] == ["null_space"] for line in lines) == 2
    caption = " ".join(line.strip() for line in lines)
    assert "columns loop, solve time (median) [µs] are left out" in caption, result.stdout
