"""Results files (`store/`: schema, columns, atomic, timeseries, checks, readers, folder): the
format, safe names, malformed results, umask.

Results directories are data anyone can edit: names in them never become paths
outside the intended folder, and every malformed file or unwritable output is a
one-line ``error:`` with exit 2, never an internal error."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from conftest import (
    AS_ROOT,
    ODD_NAMES,
    PATHS_SMALL,
    SMALL,
    _plant_config,
    _runs,
    _tiny_config,
    copy_of,
    edit_summary,
    invoke,
    needs_non_root,
    one_error_line,
    runner,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from torqueopt_cli.api import load_results
from torqueopt_cli.cli import app
from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.store import atomic, columns, schema
from torqueopt_cli.store.atomic import atomic_write_text, write_csv
from torqueopt_cli.store.folder import expand_results
from torqueopt_cli.store.readers import read_summary
from torqueopt_cli.store.timeseries import (
    TIMESERIES_FORMATS,
    read_timeseries,
    timeseries_columns,
    write_timeseries,
)

#: Scenario names the config accepts and that a CSV reader would guess to be NaN or numbers.
#: chmod does not stop root from writing or reading.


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


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_files_and_folders_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        cfg = tmp_path / "small.toml"
        cfg.write_text(PATHS_SMALL)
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


#: The paper's 30 cm line on the PUMA 560, cut short (1 ms steps).


def test_timeseries_has_commanded_and_applied_torque():
    from torqueopt_cli.store.timeseries import timeseries_frame

    res = _runs(_plant_config(plant={"enabled": True}, methods=["pseudoinverse"]))["pseudoinverse"]
    names = [f"j{i}" for i in range(6)]
    frame = timeseries_frame(res.record, names, None)
    assert [c for c in frame.columns if c.startswith("tau_applied")] == [
        f"tau_applied{i}_Nm" for i in range(1, 7)
    ]
    direct = _runs(_plant_config(methods=["pseudoinverse"]))["pseudoinverse"]
    assert not any("applied" in c for c in timeseries_frame(direct.record, names, None).columns)


def test_cli_run_writes_the_plant_columns_and_compare_reads_them(tmp_path):
    import pandas as pd

    from torqueopt_cli.store.timeseries import read_timeseries

    data = _plant_config(plant={"enabled": True, "saturation": True}, methods=["pseudoinverse"],
                   torque_limits={"max": [97.6, 20.0, 89.4, 24.2, 20.1, 21.3]})  # fmt: skip
    data["simulation"]["duration"] = 0.1
    path = tmp_path / "p.toml"
    path.write_text(tomli_w.dumps(data))
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["run", str(path), "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    summary = pd.read_csv(out / "summary.csv")
    assert summary.loc[0, "loop"] == "compiled" and summary.loc[0, "saturation_time_s"] > 0
    frame = read_timeseries(out / "timeseries" / "line__pseudoinverse.parquet", 6)
    assert (frame["tau_applied2_Nm"].abs() <= 20.0 + 1e-12).all()
    assert (frame["tau2_Nm"].abs() > 20.0).any()  # the command, beyond the limit
    shown = CliRunner().invoke(app, ["compare", str(out), "--metrics", "saturation_time_s"])
    assert shown.exit_code == 0 and "saturation time [s]" in shown.output, shown.output


floats = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True, width=64)


@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.tuples(floats, floats), min_size=0, max_size=20))
def test_numeric_csv_round_trips_bit_for_bit(tmp_path_factory, values):
    path = tmp_path_factory.mktemp("csv") / "x.csv"
    frame = pd.DataFrame(values, columns=["a", "b"], dtype=float)
    write_csv(path, frame)
    back = pd.read_csv(path)
    assert list(back.columns) == ["a", "b"] and len(back) == len(frame)
    for col in "ab":
        got, want = back[col].to_numpy(dtype=float), frame[col].to_numpy(dtype=float)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        ok = ~np.isnan(want)
        assert (got[ok].view(np.int64) == want[ok].view(np.int64)).all()  # -0.0 and ±inf too


def test_numeric_fast_path_writes_what_pandas_writes(tmp_path):
    rng = np.random.default_rng(3)
    frame = pd.DataFrame({"t": np.arange(5) * 1e-3, "x": rng.normal(size=5),
                          "k": np.arange(5, dtype=np.int64)})  # fmt: skip
    frame.loc[2, "x"] = np.nan
    write_csv(tmp_path / "fast.csv", frame)
    slow = frame.to_csv(index=False, float_format=atomic._repr_float)
    assert (tmp_path / "fast.csv").read_text() == slow


def test_atomic_write_leaves_the_old_file_and_no_temporary_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "summary.csv"
    atomic_write_text(target, "old\n")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises((OSError, ResultsError)):
        atomic_write_text(target, "new\n")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.csv"]


def test_expand_results_finds_the_experiments_of_a_tree(tmp_path):
    for name in ("b", "a"):
        (tmp_path / "tree" / name).mkdir(parents=True)
        (tmp_path / "tree" / name / "summary.csv").write_text("x\n")
    (tmp_path / "tree" / "notes").mkdir()
    single = tmp_path / "single"
    single.mkdir()
    (single / "summary.csv").write_text("x\n")
    found = expand_results([tmp_path / "tree", single])
    assert found == [tmp_path / "tree" / "a", tmp_path / "tree" / "b", single]


def test_read_summary_refuses_what_is_not_a_summary(tmp_path):
    with pytest.raises(ResultsError, match="no summary.csv"):
        read_summary(tmp_path)
    (tmp_path / "summary.csv").write_text("scenario,method\nline,pseudoinverse\n")
    with pytest.raises(ResultsError, match="missing column"):
        read_summary(tmp_path)
    (tmp_path / "metadata.json").write_text(json.dumps({"schema_version": 999}))
    with pytest.raises(ResultsError, match="schema version"):
        read_summary(tmp_path)


def test_committed_reference_results_read_back():
    for path in expand_results(["results/paper"]):
        frame, meta = read_summary(path)
        assert len(frame) and meta["schema_version"] in schema.READABLE_SCHEMA_VERSIONS
        assert set(frame["status"]) <= {"ok", "violated", "inaccurate", "infeasible",
                                        "singular", "unreachable", "no_equilibrium",
                                        "diverged", "error"}  # fmt: skip


ROOT = Path(__file__).resolve().parents[2]


def bits(column: pd.Series) -> np.ndarray:
    """The exact content of a column: float64 as its bit pattern, int64 as is."""
    values = column.to_numpy()
    return values.view(np.uint64) if values.dtype == np.float64 else values


def assert_bit_identical(a: pd.DataFrame, b: pd.DataFrame, nan_bits: bool = True) -> None:
    """Same columns, dtypes and values bit for bit (a NaN's bits too unless `nan_bits` is
    false: CSV writes every NaN as an empty field)."""
    assert list(a.columns) == list(b.columns) and list(a.dtypes) == list(b.dtypes)
    for col in a.columns:
        x, y = bits(a[col]), bits(b[col])
        if not nan_bits and a[col].dtype == np.float64:
            nan = np.isnan(a[col].to_numpy())
            assert np.array_equal(nan, np.isnan(b[col].to_numpy())), col
            x, y = x[~nan], y[~nan]
        assert np.array_equal(x, y), col


@settings(max_examples=60, deadline=None)
@given(values=st.lists(st.lists(floats, min_size=2, max_size=2), min_size=1, max_size=12),
       fmt=st.sampled_from(TIMESERIES_FORMATS))  # fmt: skip
def test_time_series_round_trip_bit_for_bit(tmp_path_factory, values, fmt):
    """Every float64 (NaN, ±0, ±inf, subnormals) and int64 comes back exactly, either format."""
    cols = timeseries_columns(1)
    rows = len(values)
    data = {c: np.array([v[i % 2] for v in values], dtype=float) for i, c in enumerate(cols)}
    data["t_s"] = np.arange(rows) * 0.001  # a time must be finite
    data["solve_time_ns"] = np.arange(rows, dtype=np.int64) * 7919
    frame = pd.DataFrame(data)
    path = tmp_path_factory.mktemp("ts") / f"x.{fmt}"
    write_timeseries(path, frame)
    assert_bit_identical(read_timeseries(path, 1), frame, nan_bits=fmt == "parquet")


def test_run_writes_parquet_and_both_formats_read_the_same(run_dir, tmp_path):
    files = sorted(p.name for p in (run_dir / "timeseries").iterdir())
    assert files == ["line__dual_network.parquet", "line__qp-proxqp.parquet"]
    # The same series as CSV (older results, --timeseries csv) reads back identically.
    as_csv = tmp_path / "csv"
    shutil.copytree(run_dir, as_csv)
    for path in sorted((as_csv / "timeseries").iterdir()):
        write_timeseries(path.with_suffix(".csv"), pd.read_parquet(path))
        path.unlink()
    a, b = load_results(run_dir), load_results(as_csv)
    assert list(a.timeseries) == list(b.timeseries) == [("line", "dual_network"),
                                                        ("line", "qp:proxqp")]  # fmt: skip
    for run in a.timeseries:
        assert_bit_identical(a.timeseries[run], b.timeseries[run])
        assert len(a.timeseries[run]) == 11
    for folder in (run_dir, as_csv):  # plot and compare --plot read either
        copy = tmp_path / f"plot_{folder.name}"
        shutil.copytree(folder, copy)
        assert invoke("plot", copy, "--format", "png", "--kind", "joints").exit_code == 0
        assert (copy / "figures" / "line_joints.png").is_file()


def test_csv_on_request_from_the_command_line_and_the_config(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL.replace("[[scenarios]]", 'timeseries_format = "csv"\n[[scenarios]]', 1))
    assert invoke("run", cfg, "-o", tmp_path / "a", "-q").exit_code == 0
    assert {p.suffix for p in (tmp_path / "a" / "timeseries").iterdir()} == {".csv"}
    # The option wins over the config.
    assert invoke("run", cfg, "-o", tmp_path / "b", "-q", "--timeseries", "parquet").exit_code == 0
    assert {p.suffix for p in (tmp_path / "b" / "timeseries").iterdir()} == {".parquet"}
    one_error_line(invoke("run", cfg, "-o", tmp_path / "c", "--timeseries", "xml"),
                   "--timeseries", "'xml'", "parquet or csv")  # fmt: skip
    assert not (tmp_path / "c").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.replace("[[scenarios]]", 'timeseries_format = "hdf"\n[[scenarios]]', 1))
    one_error_line(invoke("run", bad, "-o", tmp_path / "d"), "simulation.timeseries_format")


def test_malformed_parquet_is_a_one_line_error(run_dir, tmp_path):
    res = tmp_path / "res"
    shutil.copytree(run_dir, res)
    path = res / "timeseries" / "line__qp-proxqp.parquet"
    path.write_bytes(b"PAR1 not really parquet")
    one_error_line(invoke("plot", res), "line__qp-proxqp.parquet", "not a readable Parquet file")
    frame = pd.read_parquet(run_dir / "timeseries" / "line__qp-proxqp.parquet")
    frame["q2_rad"] = "abc"
    frame.to_parquet(path)
    one_error_line(invoke("plot", res), "line__qp-proxqp.parquet", "column 'q2_rad'")
    with pytest.raises(ResultsError, match="column 'q2_rad'"):
        load_results(res).timeseries["line", "qp:proxqp"]


@pytest.mark.parametrize("version", [None, 1, 2])
def test_schema_versions_read(run_dir, tmp_path, version):
    res = tmp_path / "res"
    shutil.copytree(run_dir, res)
    meta = json.loads((res / "metadata.json").read_text())
    assert meta["schema_version"] == schema.SCHEMA_VERSION == 2
    if version is None:  # results written before the field existed
        del meta["schema_version"]
    else:
        meta["schema_version"] = version
    (res / "metadata.json").write_text(json.dumps(meta))
    assert len(read_summary(res)[0]) == 2
    assert invoke("compare", res).exit_code == 0


def test_committed_results_are_read(tmp_path):
    """The committed results/paper (schema 1, CSV time series written by the previous main)."""
    for folder in expand_results([ROOT / "results" / "paper"]):
        loaded = load_results(folder)
        assert loaded.metadata.get("schema_version", 1) in schema.READABLE_SCHEMA_VERSIONS
        assert len(loaded.summary)


@pytest.mark.parametrize("version", [3, 99])
def test_newer_schema_is_refused_in_one_line(run_dir, tmp_path, version):
    res = tmp_path / "res"
    shutil.copytree(run_dir, res)
    meta = json.loads((res / "metadata.json").read_text())
    meta["schema_version"] = version
    (res / "metadata.json").write_text(json.dumps(meta))
    for command in (("compare", res), ("plot", res)):
        one_error_line(invoke(*command), str(res / "metadata.json"), f"version {version}",
                       "versions 1–2", "newer")  # fmt: skip
    with pytest.raises(ResultsError, match=f"version {version} is newer"):
        load_results(res)


def test_every_time_series_column_is_declared(run_dir):
    """The columns runs write match `columns.TIMESERIES`, and every required pattern occurs."""
    seen = set()
    for run, frame in load_results(run_dir).timeseries.items():
        for col in frame.columns:
            pattern = columns.timeseries_column(col)
            seen.add(pattern)
            declared = columns.TIMESERIES[pattern]
            assert declared.kind != "int" or frame[col].dtype == np.int64, (run, col)
            if pattern == "<state>":
                assert run[1] == "dual_network", col  # only a stateful method has more
    required = {k for k, c in columns.TIMESERIES.items() if not c.optional}
    assert required <= seen and "<state>" in seen and "xi_lower<i>_rad_s2" in seen


def test_a_plant_runs_columns_are_declared(tmp_path):
    cfg = tmp_path / "plant.toml"
    cfg.write_text(SMALL.replace('[[methods]]\nname = "dual_network"\n', "")
                   + "[plant]\nenabled = true\npayload_mass = 1.0\n")  # fmt: skip
    assert invoke("run", cfg, "-o", tmp_path / "r", "-q").exit_code == 0
    frame = load_results(tmp_path / "r").timeseries["line", "qp:proxqp"]
    patterns = {columns.timeseries_column(c) for c in frame.columns}
    assert "tau_applied<i>_Nm" in patterns and "<state>" not in patterns


def test_a_parent_folder_read_by_compare_and_plot_skips_hidden_partial_trees(tmp_path):
    # A run killed before its final rename leaves .NAME.partial-…: compare read it as results.
    import shutil

    cfg = _tiny_config(tmp_path)
    parent = tmp_path / "res"
    assert runner.invoke(app, ["run", str(cfg), "-o", str(parent / "good"), "-q"]).exit_code == 0
    shutil.copytree(parent / "good", parent / ".good.partial-deadbeef")
    shutil.copytree(parent / "good", parent / ".good.old-deadbeef")
    result = runner.invoke(app, ["compare", str(parent), "--format", "csv"])
    assert result.exit_code == 0, result.output
    assert "partial" not in result.stdout and "old-" not in result.stdout
    drawn = runner.invoke(app, ["plot", str(parent), "--kind", "path", "-o", str(tmp_path / "f")])
    assert drawn.exit_code == 0, drawn.output
    assert not [p for p in (tmp_path / "f").rglob("*") if "partial" in str(p) or "old-" in str(p)]
