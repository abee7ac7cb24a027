"""Output paths (`store/paths.py`): outputs that cannot be written, and never over the inputs."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import (
    LIMITED,
    ODD_NAMES,
    _tiny_config,
    _write,
    copy_of,
    invoke,
    needs_non_root,
    one_error_line,
    runner,
    tiny,
)
from hypothesis import given
from hypothesis import strategies as st

from torqueopt_cli.cli import app


def test_speed_accuracy_never_writes_over_the_results_it_reads(tmp_path):
    """-o onto the results' config.toml is refused, as compare refuses it (it was
    overwritten by the table: export-qps and the figures' colours read it)."""
    cfg = _write(
        tmp_path, {**LIMITED, "methods": [{"name": "qp:daqp", "accuracy": "low_accuracy"}]}
    )
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(cfg), "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    before = (out / "config.toml").read_bytes()
    for name in ("config.toml", "summary.csv", "metadata.json"):
        result = runner.invoke(app, ["speed-accuracy", str(out), "-o", str(out / name)])
        one_error_line(result, name, "results being read")
    assert (out / "config.toml").read_bytes() == before


def test_bench_never_writes_over_its_config(tmp_path):
    path = _write(tmp_path, tiny())
    before = path.read_text()
    line = one_error_line(
        runner.invoke(app, ["bench", str(path), "--steps", "5", "--csv", str(path)])
    )
    assert "config being benchmarked" in line and path.read_text() == before
    out = tmp_path / "x.out"
    args = ["bench", str(path), "--steps", "5", "--csv", str(out), "--json", str(out)]
    assert "same file" in one_error_line(runner.invoke(app, args)) and not out.exists()


#: Scenario names the config accepts and that a CSV reader would guess to be NaN or numbers.


#: chmod does not stop root from writing or reading.


def _unwritable_cases(tmp_path: Path, results: Path):
    """(arguments, fragments of the error) for outputs that hold for root too."""
    file = tmp_path / "file.txt"
    file.write_text("x")
    folder = tmp_path / "folder.png"
    folder.mkdir()
    report = results  # a finished results directory reads as a sweep summary too
    return [
        (["compare", results, "-o", file / "out.md"], ["file.txt is not a folder"]),
        (["compare", results, "-o", folder], ["folder.png", "is a folder"]),
        (["compare", results, "--plot", file / "x.png"], ["file.txt is not a folder"]),
        (["compare", results, "--plot", folder], ["folder.png", "is a folder"]),
        (["plot", results, "--out", file], ["file.txt", "not a folder"]),
        (["plot", results, "--out", file / "sub"], ["file.txt", "not a folder"]),
        (["bench", "--smoke", "--csv", file / "b.csv"], ["file.txt is not a folder"]),
        (["bench", "--smoke", "--json", folder], ["folder.png", "is a folder"]),
        (["sweep-report", report, "--csv", folder], ["folder.png", "is a folder"]),
    ]


def test_safe_component_keeps_ordinary_names_and_changes_the_rest():
    from torqueopt_cli.store.paths import MAX_COMPONENT, safe_component

    for name in ["line", "qp-proxqp", "daqp_fast", "line.v2", *ODD_NAMES]:
        assert safe_component(name) == name
    changed = ["../../x", "/tmp/abs", "a/b", "a\\b", "..", ".", ".hidden", "-rf", "", "a\0b",
               "a\nb", "é", "a:b", "a_b+0", "x" * (MAX_COMPONENT + 1)]  # fmt: skip
    out = [safe_component(name) for name in changed]
    assert len(set(out)) == len(out)  # distinct texts, distinct names
    for name, safe in zip(changed, out, strict=True):
        assert safe != name and "+" in safe and len(safe) <= MAX_COMPONENT, (name, safe)
        assert safe not in (".", "..") and not safe.startswith((".", "-"))
        assert not set(safe) & {"/", "\\", "\0", "\n", ":"}
    assert safe_component("a/b") != safe_component("a_b")  # "a_b" itself is unchanged


@given(st.text(max_size=200))
def test_safe_component_is_always_one_name(text):
    from torqueopt_cli.store.paths import MAX_COMPONENT, safe_component

    safe = safe_component(text)
    assert 0 < len(safe) <= MAX_COMPONENT
    assert safe.isascii() and safe.isprintable() and not safe.startswith((".", "-"))
    assert "/" not in safe and "\\" not in safe
    assert (safe == text) == ("+" not in safe)


def test_inside_refuses_names_and_links_that_leave_the_folder(tmp_path):
    from torqueopt_cli.exceptions import ResultsError
    from torqueopt_cli.store.paths import inside

    folder = tmp_path / "figures"
    assert inside(folder, "line_path.png") == folder / "line_path.png"
    for name in ["../x", "a/b", "..", ".", "", "a\0b", str(tmp_path / "abs")]:
        with pytest.raises(ResultsError):
            inside(folder, name)
    folder.mkdir()
    (folder / "link.png").symlink_to(tmp_path / "elsewhere.png")
    with pytest.raises(ResultsError, match="outside"):
        inside(folder, "link.png")


def test_unwritable_outputs_are_one_line_errors(results, tmp_path):
    for args, fragments in _unwritable_cases(tmp_path, results):
        one_error_line(invoke(*args), *fragments)


@needs_non_root
def test_read_only_outputs_are_one_line_errors(results, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for args in (["compare", results, "-o", ro / "t.md"], ["plot", results, "--out", ro / "f"],
                     ["bench", "--smoke", "--csv", ro / "b.csv"]):  # fmt: skip
            one_error_line(invoke(*args), str(ro), "Permission denied")
    finally:
        ro.chmod(0o755)


def test_compare_never_overwrites_the_results_it_reads(results, tmp_path):
    res = copy_of(results, tmp_path)
    before = (res / "summary.csv").read_bytes()
    result = invoke("compare", res, "-f", "csv", "-o", res / "summary.csv")
    one_error_line(result, "summary.csv", "results being compared")
    assert (res / "summary.csv").read_bytes() == before


@pytest.mark.parametrize(
    "target",
    ["timeseries/line__pseudoinverse.parquet", ".torqueopt-results", "events.csv", "new.md"],
)
def test_output_files_are_never_written_inside_a_results_folder(tmp_path, target):
    cfg = _tiny_config(tmp_path)
    out = tmp_path / "r"
    other = tmp_path / "other"
    for folder in (out, other):
        assert runner.invoke(app, ["run", str(cfg), "-o", str(folder), "-q"]).exit_code == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    for args in (["compare", str(out), "-o", str(out / target)],
                 ["compare", str(other), "-o", str(out / target)],
                 ["compare", str(other), "--plot", str(out / "x.png")]):  # fmt: skip
        result = runner.invoke(app, args)
        one_error_line(result, f"is inside the torqueopt results folder {out}")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
