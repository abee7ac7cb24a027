"""Files from data: safe names, outputs that cannot be written, malformed results, umask.

Results directories are data anyone can edit: names in them never become paths
outside the intended folder, and every malformed file or unwritable output is a
one-line ``error:`` with exit 2, never an internal error.
"""

from __future__ import annotations

import os
import pickle
import shutil
import stat
from pathlib import Path

import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from torqueopt_cli.cli import app

runner = CliRunner()

SMALL = """
name = "small"
[simulation]
dt = 0.02
duration = 0.2
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.2 }
[[methods]]
name = "pseudoinverse"
[[methods]]
name = "qp:daqp"
"""
#: Scenario names the config accepts and that a CSV reader would guess to be NaN or numbers.
ODD_NAMES = ["null", "NA", "None", "nan", "007", "1e3"]
#: Crafted scenario and method values of a results directory ("ABS" is made absolute).
CRAFTED = ["../../x", "ABS", "a/b", "..", ".", ".hidden", "-rf", "a\nb"]
AS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
#: chmod does not stop root from writing or reading.
needs_non_root = pytest.mark.skipif(AS_ROOT, reason="root ignores file permissions")


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_one_line_error(res, *fragments):
    assert res.exit_code == 2, (res.exit_code, res.output, res.exception)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ") and "internal error" not in lines[0], lines[0]
    assert "Traceback" not in res.output
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


def files_under(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file() or p.is_symlink()}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A small results directory with time series (never modified: copy it first)."""
    root = tmp_path_factory.mktemp("paths")
    cfg = root / "small.toml"
    cfg.write_text(SMALL, encoding="utf-8")
    out = root / "res"
    res = invoke("run", cfg, "--out", out, "-q")
    assert res.exit_code == 0, res.output
    return out


def copy_of(results, tmp_path, name="copy") -> Path:
    target = tmp_path / name
    shutil.copytree(results, target)
    return target


def edit_summary(folder: Path, row: int, column: str, value: str) -> None:
    frame = pd.read_csv(folder / "summary.csv", dtype=str, keep_default_na=False)
    frame.loc[row, column] = value
    frame.to_csv(folder / "summary.csv", index=False)


# --------------------------------------------------------------------------- safe names


def test_safe_component_keeps_ordinary_names_and_changes_the_rest():
    from torqueopt_cli.paths import MAX_COMPONENT, safe_component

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
    from torqueopt_cli.paths import MAX_COMPONENT, safe_component

    safe = safe_component(text)
    assert 0 < len(safe) <= MAX_COMPONENT
    assert safe.isascii() and safe.isprintable() and not safe.startswith((".", "-"))
    assert "/" not in safe and "\\" not in safe
    assert (safe == text) == ("+" not in safe)


def test_inside_refuses_names_and_links_that_leave_the_folder(tmp_path):
    from torqueopt_cli.exceptions import ResultsError
    from torqueopt_cli.paths import inside

    folder = tmp_path / "figures"
    assert inside(folder, "line_path.png") == folder / "line_path.png"
    for name in ["../x", "a/b", "..", ".", "", "a\0b", str(tmp_path / "abs")]:
        with pytest.raises(ResultsError):
            inside(folder, name)
    folder.mkdir()
    (folder / "link.png").symlink_to(tmp_path / "elsewhere.png")
    with pytest.raises(ResultsError, match="outside"):
        inside(folder, "link.png")


def _old_timeseries_name(scenario: str, method: str) -> str:
    return f"{scenario}__{method.replace(':', '-')}.csv"


def test_plot_writes_only_inside_its_figures_folder(results, tmp_path):
    """Crafted scenario and method values (``../../x``, an absolute path, ``a/b``, ``..``)
    in summary.csv: every figure is written inside RESULTS/figures under a safe name."""
    from torqueopt_cli.results import timeseries_name

    res = copy_of(results, tmp_path / "deep" / "er", "res")
    source = res / "timeseries" / "line__pseudoinverse.csv"
    names = [str(tmp_path / "abs") if n == "ABS" else n for n in CRAFTED]
    frame = pd.read_csv(res / "summary.csv", dtype=str, keep_default_na=False)
    rows = []
    for i, name in enumerate(names):
        row = frame.iloc[0].copy()
        row["scenario"], row["method"] = name, names[-1 - i]
        rows.append(row)
        # The time series where the reader looks for it, and where it used to look.
        for ts in (timeseries_name(name, row["method"]), _old_timeseries_name(name, row["method"])):
            target = Path(os.path.normpath(res / "timeseries" / ts))
            if target.is_relative_to(tmp_path) and not target.exists():
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(source, target)
    pd.DataFrame(rows).to_csv(res / "summary.csv", index=False)
    before = files_under(tmp_path)
    result = invoke("plot", res, "--format", "png", "--kind", "joints")
    assert result.exit_code == 0, (result.output, result.exception)
    new = files_under(tmp_path) - before
    figures = res / "figures"
    assert new and all(p.parent == figures for p in new), sorted(map(str, new))
    assert len(new) == len(names)  # one figure per crafted scenario, none lost to a collision
    for p in new:
        assert not p.name.startswith((".", "-")) and "\n" not in p.name


def test_timeseries_names_of_two_runs_never_collide(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL + '[[methods]]\nname = "pseudoinverse"\nlabel = "qp-daqp"\n')
    res = invoke("run", cfg, "--out", tmp_path / "r", "-q")
    assert_one_line_error(res, "qp:daqp", "qp-daqp", "same time series file")
    assert not (tmp_path / "r").exists()


def test_sweep_case_files_stay_in_their_folders(tmp_path):
    from torqueopt_cli.sweep_store import SweepStore

    store = SweepStore(tmp_path / "sweep")
    for case_id in ["0123456789ab", "../../x", "/etc/passwd", ".."]:
        assert store.case_path(case_id).parent == store.cases_dir
        assert store.timeseries_path(case_id).parent == store.timeseries_dir
    assert store.case_path("0123456789ab").name == "0123456789ab.json"


def test_names_with_dollars_are_drawn_as_text(results, tmp_path):
    """Matplotlib would parse ``$…$`` in a name as mathtext and fail on bad TeX."""
    from torqueopt_cli.results import timeseries_name

    res = copy_of(results, tmp_path)
    edit_summary(res, 0, "method", "a$\\frac{$b")
    edit_summary(res, 1, "scenario", "$\\nosuchmacro$")
    ts = res / "timeseries"
    shutil.copy(ts / "line__pseudoinverse.csv", ts / timeseries_name("line", "a$\\frac{$b"))
    shutil.copy(ts / "line__qp-daqp.csv", ts / timeseries_name("$\\nosuchmacro$", "qp:daqp"))
    result = invoke("plot", res, "--format", "png", "--kind", "joints")
    assert result.exit_code == 0, (result.output, result.exception)
    result = invoke("compare", res, "--plot", tmp_path / "scatter.png")
    assert result.exit_code == 0, (result.output, result.exception)


# --------------------------------------------------------------------------- writing


def test_atomic_write_errors_name_the_path_and_the_reason(tmp_path):
    from torqueopt_cli.exceptions import ResultsError
    from torqueopt_cli.results import atomic_write_text

    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(ResultsError, match="file.txt is not a folder"):
        atomic_write_text(tmp_path / "file.txt" / "out.csv", "a\n")
    with pytest.raises(ResultsError, match="is a folder"):
        atomic_write_text(tmp_path, "a\n")
    atomic_write_text(tmp_path / "new" / "sub" / "out.csv", "a\n")
    assert (tmp_path / "new" / "sub" / "out.csv").read_text() == "a\n"
    assert [p.name for p in (tmp_path / "new" / "sub").iterdir()] == ["out.csv"]


@needs_non_root
def test_atomic_write_into_a_read_only_folder(tmp_path):
    from torqueopt_cli.exceptions import ResultsError
    from torqueopt_cli.results import atomic_write_text

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(ResultsError, match="cannot write: Permission denied"):
            atomic_write_text(ro / "out.csv", "a\n")
        assert not list(ro.iterdir())
    finally:
        ro.chmod(0o755)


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


def test_unwritable_outputs_are_one_line_errors(results, tmp_path):
    for args, fragments in _unwritable_cases(tmp_path, results):
        assert_one_line_error(invoke(*args), *fragments)


@needs_non_root
def test_read_only_outputs_are_one_line_errors(results, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for args in (["compare", results, "-o", ro / "t.md"], ["plot", results, "--out", ro / "f"],
                     ["bench", "--smoke", "--csv", ro / "b.csv"]):  # fmt: skip
            assert_one_line_error(invoke(*args), str(ro), "Permission denied")
    finally:
        ro.chmod(0o755)


def test_compare_never_overwrites_the_results_it_reads(results, tmp_path):
    res = copy_of(results, tmp_path)
    before = (res / "summary.csv").read_bytes()
    result = invoke("compare", res, "-f", "csv", "-o", res / "summary.csv")
    assert_one_line_error(result, "summary.csv", "results being compared")
    assert (res / "summary.csv").read_bytes() == before


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_files_and_folders_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        cfg = tmp_path / "small.toml"
        cfg.write_text(SMALL)
        out = tmp_path / "res"
        assert invoke("run", cfg, "--out", out, "-q").exit_code == 0
        assert invoke("plot", out, "--format", "png", "--kind", "joints").exit_code == 0
        assert invoke("compare", out, "-o", tmp_path / "new" / "t.md").exit_code == 0
    finally:
        os.umask(old)
    files = [out / "summary.csv", out / "events.csv", out / "metadata.json", out / "config.toml",
             *(out / "timeseries").iterdir(), *(out / "figures").iterdir(),
             tmp_path / "new" / "t.md"]  # fmt: skip
    folders = [out / "timeseries", out / "figures", tmp_path / "new"]
    for path in files:
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask, path
    for path in folders:
        assert stat.S_IMODE(path.stat().st_mode) == 0o777 & ~umask, path


def test_errors_cross_process_boundaries():
    """A worker's error reaches the command intact (pickled as its fields)."""
    from torqueopt_cli.exceptions import ConfigError, ResultsError, StepFailure

    errors = [ResultsError("a/b.csv", "cannot write: Permission denied"),
              ConfigError("cfg.toml: x", "bad", 3), StepFailure("singular", "σ small")]  # fmt: skip
    for exc in errors:
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is type(exc) and str(back) == str(exc)
