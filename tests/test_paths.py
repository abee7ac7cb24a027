"""Files from data: safe names, outputs that cannot be written, malformed results, umask.

Results directories are data anyone can edit: names in them never become paths
outside the intended folder, and every malformed file or unwritable output is a
one-line ``error:`` with exit 2, never an internal error.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import stat
from pathlib import Path

import pandas as pd
import pytest
from conftest import one_error_line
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


def files_under(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file() or p.is_symlink()}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A small results directory with CSV time series (never modified: copy it first)."""
    root = tmp_path_factory.mktemp("paths")
    cfg = root / "small.toml"
    cfg.write_text(SMALL, encoding="utf-8")
    out = root / "res"
    res = invoke("run", cfg, "--out", out, "-q", "--timeseries", "csv")  # text to edit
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


def _old_timeseries_name(scenario: str, method: str) -> str:
    return f"{scenario}__{method.replace(':', '-')}.csv"


def test_plot_writes_only_inside_its_figures_folder(results, tmp_path):
    """Crafted scenario and method values (``../../x``, an absolute path, ``a/b``, ``..``)
    in summary.csv: every figure is written inside RESULTS/figures under a safe name."""
    from torqueopt_cli.store.timeseries import timeseries_name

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
        for ts in (
            timeseries_name(name, row["method"], "csv"),
            _old_timeseries_name(name, row["method"]),
        ):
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


def test_plot_refuses_a_figures_link_that_leads_out_of_the_results(results, tmp_path):
    res = copy_of(results, tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (res / "figures").symlink_to(elsewhere, target_is_directory=True)
    one_error_line(invoke("plot", res), "figures", "resolves outside")
    assert not list(elsewhere.iterdir())
    (res / "figures").unlink()
    (res / "figures").mkdir()
    (res / "figures" / "line_path.png").symlink_to(elsewhere / "line_path.png")
    one_error_line(invoke("plot", res, "--format", "png"), "line_path.png", "outside")
    assert not list(elsewhere.iterdir())


def test_timeseries_names_of_two_runs_never_collide(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL + '[[methods]]\nname = "pseudoinverse"\nlabel = "qp-daqp"\n')
    res = invoke("run", cfg, "--out", tmp_path / "r", "-q")
    one_error_line(res, "qp:daqp", "qp-daqp", "same time series file")
    assert not (tmp_path / "r").exists()


def test_sweep_case_files_stay_in_their_folders(tmp_path):
    from torqueopt_cli.sweep.store import SweepStore

    store = SweepStore(tmp_path / "sweep")
    for case_id in ["0123456789ab", "../../x", "/etc/passwd", ".."]:
        assert store.case_path(case_id).parent == store.cases_dir
        assert store.timeseries_path(case_id).parent == store.timeseries_dir
    assert store.case_path("0123456789ab").name == "0123456789ab.json"


def test_names_with_dollars_are_drawn_as_text(results, tmp_path):
    """Matplotlib would parse ``$…$`` in a name as mathtext and fail on bad TeX."""
    from torqueopt_cli.store.timeseries import timeseries_name

    res = copy_of(results, tmp_path)
    edit_summary(res, 0, "method", "a$\\frac{$b")
    edit_summary(res, 1, "scenario", "$\\nosuchmacro$")
    ts = res / "timeseries"
    shutil.copy(ts / "line__pseudoinverse.csv", ts / timeseries_name("line", "a$\\frac{$b", "csv"))
    shutil.copy(ts / "line__qp-daqp.csv", ts / timeseries_name("$\\nosuchmacro$", "qp:daqp", "csv"))
    result = invoke("plot", res, "--format", "png", "--kind", "joints")
    assert result.exit_code == 0, (result.output, result.exception)
    result = invoke("compare", res, "--plot", tmp_path / "scatter.png")
    assert result.exit_code == 0, (result.output, result.exception)


# --------------------------------------------------------------------------- writing


def test_atomic_write_errors_name_the_path_and_the_reason(tmp_path):
    from torqueopt_cli.exceptions import ResultsError
    from torqueopt_cli.store.atomic import atomic_write_text

    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(ResultsError, match="file.txt is not a folder"):
        atomic_write_text(tmp_path / "file.txt" / "out.csv", "a\n")
    with pytest.raises(ResultsError, match="is a folder"):
        atomic_write_text(tmp_path, "a\n")
    atomic_write_text(tmp_path / "new" / "sub" / "out.csv", "a\n")
    assert (tmp_path / "new" / "sub" / "out.csv").read_text() == "a\n"
    assert [p.name for p in (tmp_path / "new" / "sub").iterdir()] == ["out.csv"]


def test_a_named_pipe_or_device_is_written_in_place_not_replaced(tmp_path):
    """``compare -o /dev/null`` (or a pipe) writes into it: a rename over it would have
    replaced the device node by a regular file (as root, /dev/null itself)."""
    import threading

    from torqueopt_cli.store.atomic import atomic_write_text

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()), daemon=True)
    reader.start()
    atomic_write_text(fifo, "a,b\n")
    reader.join(timeout=60)
    assert got == ["a,b\n"] and stat.S_ISFIFO(fifo.stat().st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]  # no temporary left
    if AS_ROOT:  # a null device of our own (mknod needs root), never the system's
        null = tmp_path / "null"
        os.mknod(null, stat.S_IFCHR | 0o666, os.makedev(1, 3))
        atomic_write_text(null, "nothing\n")
        assert stat.S_ISCHR(null.stat().st_mode)


@needs_non_root
def test_atomic_write_into_a_read_only_folder(tmp_path):
    from torqueopt_cli.exceptions import ResultsError
    from torqueopt_cli.store.atomic import atomic_write_text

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


# --------------------------------------------------------------------------- reading


def test_odd_scenario_names_round_trip(tmp_path):
    """Scenarios named null, NA, None, nan, 007, 1e3 come back verbatim from the files:
    in read_summary, compare (Markdown and CSV), events and plot's file names."""
    from torqueopt_cli.store.readers import read_summary

    text = 'name = "odd"\n[simulation]\ndt = 0.05\nduration = 0.2\n'
    for name in ODD_NAMES:
        text += (f'[[scenarios]]\nname = "{name}"\n'
                 'trajectory = { kind = "line", length = 0.05, duration = 0.2 }\n')  # fmt: skip
    text += '[[methods]]\nname = "pseudoinverse"\n[[methods]]\nname = "qp:daqp"\nlabel = "NaN"\n'
    cfg = tmp_path / "odd.toml"
    cfg.write_text(text)
    out = tmp_path / "odd"
    assert invoke("run", cfg, "--out", out, "-q").exit_code == 0
    summary, _ = read_summary(out)
    assert list(dict.fromkeys(summary["scenario"])) == ODD_NAMES
    assert list(dict.fromkeys(summary["method"])) == ["pseudoinverse", "NaN"]
    markdown = invoke("compare", out)
    assert markdown.exit_code == 0, markdown.output
    table = [[c.strip() for c in line.split("|")[1:-1]]
             for line in markdown.stdout.splitlines() if line.startswith("|")]  # fmt: skip
    assert table[0][1:] == ["pseudoinverse", "NaN"]
    assert [row[0] for row in table[2 : 2 + len(ODD_NAMES)]] == ODD_NAMES
    tidy = invoke("compare", out, "-f", "csv", "-o", tmp_path / "tidy.csv")
    assert tidy.exit_code == 0, tidy.output
    frame = pd.read_csv(tmp_path / "tidy.csv", dtype=str, keep_default_na=False)
    assert set(ODD_NAMES) <= set(frame["scenario"]) and set(frame["method"]) >= {"NaN"}
    # Events: the same names in a crafted events file come back as text too.
    from torqueopt_cli.store.readers import read_events
    from torqueopt_cli.store.schema import EVENT_COLUMNS

    events = pd.DataFrame([{c: "1" for c in EVENT_COLUMNS} | {"scenario": n, "method": "nan",
                           "side": "lower"} for n in ODD_NAMES])  # fmt: skip
    events.to_csv(tmp_path / "events.csv", index=False)
    back = read_events(tmp_path / "events.csv")
    assert list(back["scenario"]) == ODD_NAMES and set(back["method"]) == {"nan"}
    plotted = invoke("plot", out, "--format", "png", "--kind", "joints")
    assert plotted.exit_code == 0, plotted.output
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(
        f"{n}_joints.png" for n in ODD_NAMES
    )
    assert {p.name for p in (out / "timeseries").iterdir()} == {
        f"{n}__{m}.parquet" for n in ODD_NAMES for m in ("pseudoinverse", "NaN")
    }


def test_sweep_text_columns_come_back_as_written(results, tmp_path):
    from torqueopt_cli.store.readers import read_summary

    res = copy_of(results, tmp_path)
    frame = pd.read_csv(res / "summary.csv", dtype=str, keep_default_na=False)
    frame["case_id"] = ["000123456789", "123456789012"]
    frame["odd"] = ["007", "1e3"]
    frame["mu"] = ["20", "200"]
    frame["c"] = ["1e-06", "0.5"]
    frame.to_csv(res / "summary.csv", index=False)
    back, _ = read_summary(res)
    assert list(back["case_id"]) == ["000123456789", "123456789012"]
    assert list(back["odd"]) == ["007", "1e3"]
    assert list(back["mu"]) == [20, 200] and list(back["c"]) == [1e-06, 0.5]


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        ("[1, 2]", ["must hold a JSON object, not an array"]),
        ('"x"', ["must hold a JSON object, not a string"]),
        ("{nope", ["not valid JSON"]),
        ("[" * 100_000, ["not valid JSON"]),
        ('{"schema_version": "1"}', ["field 'schema_version' must be a number"]),
        ('{"schema_version": true}', ["field 'schema_version' must be a number"]),
        ('{"schema_version": 1, "packages": []}', ["field 'packages' must be an object"]),
        ('{"schema_version": 1, "packages": {"numpy": 2}}', ["'packages.numpy'"]),
        ('{"schema_version": 1, "config_path": 5}', ["field 'config_path'"]),
        ('{"schema_version": 1, "git_commit": null}', ["field 'git_commit'"]),
    ],
)
def test_malformed_metadata_is_a_one_line_error(results, tmp_path, text, fragments):
    res = copy_of(results, tmp_path)
    (res / "metadata.json").write_text(text)
    for command in ("compare", "plot", "sweep-report"):
        one_error_line(invoke(command, res), "metadata.json", *fragments)


@pytest.mark.parametrize(
    ("column", "value", "fragment"),
    [
        ("torque_cost", "-1", "cannot be negative"),
        ("max_position_error_m", "-1e-3", "cannot be negative"),
        ("peak_torque_Nm", "-inf", "cannot be negative"),
        ("solve_time_median_us", "-5", "cannot be negative"),
        ("failure_time_s", "-0.5", "cannot be negative"),
        ("limit_violation_rad", "-0.1", "cannot be negative"),
        ("steps", "-3", "cannot be negative"),
        ("steps", "2.5", "not a whole number"),
        ("steps", "1e300", "out of range"),
        ("status", "weird", "unknown value ('weird')"),
        ("status", "", "unknown value"),
        ("loop", "gpu", "unknown value ('gpu')"),
        ("dt_s", "fast", "not a number"),
        ("dt_s", "0", "should be a finite time step above 0"),
        ("dt_s", "inf", "should be a finite time step above 0"),
        # An ok row without its errors was read as a failure (the worst method, no word).
        ("max_position_error_m", "", "missing on a run that ended ok"),
        ("peak_torque_Nm", "nan", "missing on a run that ended ok"),
    ],
)
def test_impossible_summary_values_are_one_line_errors(results, tmp_path, column, value, fragment):
    res = copy_of(results, tmp_path)
    edit_summary(res, 1, column, value)
    for command in ("compare", "plot", "sweep-report"):
        one_error_line(invoke(command, res), "summary.csv", f"'{column}' row 2", fragment)


def test_a_row_cut_short_is_a_one_line_error(results, tmp_path):
    # Its missing fields were read as empty: an ok row with no torque cost and no loop.
    res = copy_of(results, tmp_path)
    lines = (res / "summary.csv").read_text(encoding="utf-8").splitlines()
    width = len(lines[0].split(","))
    lines[2] = ",".join(lines[2].split(",")[:9])
    (res / "summary.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    for command in ("compare", "plot", "sweep-report"):
        one_error_line(invoke(command, res), "summary.csv", f"row 2 has 9 of {width} fields")


def test_an_infinite_limit_margin_is_a_value(results, tmp_path):
    # A continuous joint's limits are ±inf: its margin is inf on a completed run.
    res = copy_of(results, tmp_path)
    edit_summary(res, 1, "min_limit_margin_rad", "inf")
    result = invoke("compare", res, "-m", "min_limit_margin_rad", "--format", "csv")
    assert result.exit_code == 0, result.output
    assert "inf" in result.stdout


def test_a_negative_limit_margin_is_a_value(results, tmp_path):
    res = copy_of(results, tmp_path)
    edit_summary(res, 0, "min_limit_margin_rad", "-0.25")
    result = invoke("compare", res, "-m", "min_limit_margin_rad")
    assert result.exit_code == 0, result.output
    assert "-0.25" in result.stdout


def _header_only(text: str) -> str:
    return text.splitlines()[0] + "\n"


def _drop_q1(text: str) -> str:
    lines = [line.split(",") for line in text.splitlines()]
    col = lines[0].index("q1_rad")
    return "\n".join(",".join(c for i, c in enumerate(row) if i != col) for row in lines) + "\n"


def _not_a_number(text: str) -> str:
    lines = text.splitlines()
    cells = lines[3].split(",")
    cells[lines[0].split(",").index("tau2_Nm")] = "abc"
    lines[3] = ",".join(cells)
    return "\n".join(lines) + "\n"


def _extra_joint(text: str) -> str:
    lines = text.splitlines()
    return "\n".join([lines[0] + ",q7_rad", *(line + ",0.0" for line in lines[1:])]) + "\n"


def _bad_time(text: str) -> str:
    lines = text.splitlines()
    lines[2] = "inf" + lines[2][lines[2].index(",") :]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda text: "", "empty time series"),
        (_header_only, "empty time series (no rows)"),
        (_drop_q1, "missing column 'q1_rad'"),
        (_not_a_number, "column 'tau2_Nm' row 3: not a number ('abc')"),
        (_extra_joint, "column 'q7_rad': the robot has 6 joints"),
        (_bad_time, "column 't_s' row 2: not a finite time"),
        (lambda text: 'a,b\n"open\n', "not a readable CSV"),
    ],
)
def test_malformed_time_series_are_one_line_errors(results, tmp_path, edit, fragment):
    res = copy_of(results, tmp_path)
    path = res / "timeseries" / "line__qp-daqp.csv"
    path.write_text(edit(path.read_text()))
    one_error_line(invoke("plot", res), "line__qp-daqp.csv", fragment)


def test_binary_time_series_is_a_one_line_error(results, tmp_path):
    res = copy_of(results, tmp_path)
    (res / "timeseries" / "line__qp-daqp.csv").write_bytes(b"\xff\xfe\x00\x81garbage")
    one_error_line(invoke("plot", res), "line__qp-daqp.csv", "not a readable CSV")


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("robot = 3\n", "'robot' must be a table"),
        ("scenarios = 3\n", "'scenarios' must be an array of tables"),
        ('[[scenarios]]\nname = "line"\njoint_limits = { mu = -1 }\n',
         "scenario 'line': joint_limits.mu: input should be greater than 0"),
    ],
)  # fmt: skip
def test_malformed_config_toml_in_results_is_a_one_line_error(results, tmp_path, text, fragment):
    res = copy_of(results, tmp_path)
    (res / "config.toml").write_text(text)
    one_error_line(invoke("plot", res), "config.toml", fragment)


@needs_non_root
def test_unreadable_results_are_one_line_errors(results, tmp_path):
    res = copy_of(results, tmp_path)
    locked = tmp_path / "locked"
    locked.mkdir()
    shutil.move(res, locked / "res")
    locked.chmod(0o000)
    try:
        for command in ("compare", "plot", "sweep-report"):
            one_error_line(invoke(command, locked / "res"), "Permission denied")
    finally:
        locked.chmod(0o755)


SWEEP = SMALL + '\n[sweep.grid]\n"joint_limits.mu" = [20, 200]\n'


@pytest.fixture(scope="module")
def finished_sweep(tmp_path_factory):
    """A finished sweep's results directory and config (never modified: copy it first)."""
    root = tmp_path_factory.mktemp("sweep")
    cfg = root / "sweep.toml"
    cfg.write_text(SWEEP)
    out = root / "sweep"
    res = invoke("sweep", cfg, "--out", out, "-q", "-j", "1")
    assert res.exit_code == 0, res.output
    return cfg, out


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda d: d.pop("row"), "field 'row' missing"),
        (lambda d: d.update(row=[1]), "field 'row' missing or not an object"),
        (lambda d: d["row"].pop("status"), "field 'row.status' missing"),
        (lambda d: d["row"].update(status=3), "field 'row.status' must be a string"),
        (lambda d: d["row"].update(steps="many"), "field 'row.steps' must be a number"),
        (lambda d: d.update(events={}), "field 'events'"),
        # Values summary.csv is held to: resume gathered them, then compare refused them.
        (lambda d: d["row"].update(status="bogus"), "field 'row.status': unknown value"),
        (lambda d: d["row"].update(max_position_error_m=-5), "cannot be negative (-5)"),
        (lambda d: d["row"].update(dt_s=0), "field 'row.dt_s' should be a finite time step"),
        (lambda d: d["row"].update(loop="gpu"), "field 'row.loop': unknown value 'gpu'"),
        (lambda d: d["row"].update(peak_torque_Nm=None), "missing on a run that ended ok"),
    ],
)
def test_sweep_case_file_without_its_row_is_a_one_line_error(
    finished_sweep, tmp_path, edit, fragment
):
    cfg, done = finished_sweep
    out = copy_of(done, tmp_path, "sweep")
    case = sorted((out / "cases").glob("*.json"))[0]
    data = json.loads(case.read_text())
    edit(data)
    case.write_text(json.dumps(data))
    result = invoke("sweep", cfg, "--out", out, "-q", "-j", "1", "--resume")
    one_error_line(result, case.name, fragment, "--resume")
